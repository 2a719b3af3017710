"""The naming's public face: :class:`Associator`, today's API over the stages of :mod:`vvstrack.naming`."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..detect.detections import Detections
from ..threads import single_blas_thread
from . import search as searching
from . import tracking
from .context import Context
from .results import Association, Naming


class Associator(Context):
    """Names detections after the model's markers, by prediction while tracking and by search at start.

    Args:
        model: the articulated model.
        camera: the camera.
        pixel_sigma: detector noise per coordinate [px] (sets the ambiguity tests).
        inlier_px: a named marker's residual must stay below this in a start-up solution [px].
        gate_px: largest distance of a detection to its predicted marker while tracking [px].
        ambiguity_chi2: two namings closer than this in ``cost / sigma^2`` are ``ambiguous``.
        max_hypotheses: at most this many namings are solved per start-up search.
        budget_s: at most this much CPU time per start-up search [s] (the thread's own time, so other
            processes do not shorten it). 50 ms: the printer's search from centres alone takes about 10 ms,
            and about 30 ms the first time in a process (``bench/naming.py``): 20 ms lost first frames. Many
            identical rings need more (``bench/naming.py``), but a humanoid's symmetric limbs can then be
            named wrongly: see the README's limits.
        depth_tolerance: relative error of a ring's own 3D distance, for matching base-marker
            distances (about 1 % measured; 3 % by default).
        normal_tolerance_deg: largest angle between a marker's normal and its ring's own (the nearer of the
            two circle-pose solutions) for the ring to be named after it [deg]; twice that for a base pose
            from three rings' 3D. Rings facing the camera within 15 degrees, as their markers do, pass
            (a face-on ring's tilt is measured worst).

    Raises:
        InputError: a non-positive setting.
    """

    def restart(self) -> None:
        """The next start-up search begins from the best base poses, for an unrelated frame.

        A search cut short by its budget otherwise resumes where it stopped (the next frame of a scene).
        """
        self.resume = 0

    def predict(self, q: np.ndarray) -> np.ndarray:
        """(p, 2) pixels of the model's markers at configuration q.

        NaN for a marker the camera cannot see there: behind it, turned away, or hidden by the object's
        own links (:class:`~vvstrack.geometry.ExpectedMarkers`), so that no ring is named after it.
        """
        return tracking.predict(self, q)

    def track(self, centres: np.ndarray, q: np.ndarray, unsure: Sequence[int] = ()) -> Naming:
        """Names of detections (k, 2) [px] by optimal assignment to the markers predicted at q.

        A marker with more than one detection inside its gate is named by the fit of the whole
        configuration, or left unnamed (and listed in ``withheld``) when its candidates fit as well.
        The ``unsure`` markers (indices), whose prediction q does not fix (a joint unobserved), are left
        unnamed: the growth of :meth:`extend` names them when their rings over-determine their joints.
        """
        return tracking.track(self, centres, q, unsure)

    @single_blas_thread
    def search(self, detections: Detections, budget_s: float | None = None, *, strict: bool = False) -> Association:
        """Name detections with no prior: base poses, growth along the kinematic tree, ranking.

        Args:
            detections: the frame's rings (with 3D when the detector had a camera and the ring size).
            budget_s: CPU time allowed [s] (default: :attr:`budget_s`; ``math.inf`` for no limit).
            strict: the budget stops even the first growth (a tracked frame's search for missing rings);
                otherwise a search grows one naming at least, so that one whose base poses alone use up
                the budget still progresses.
        """
        return searching.search(self, detections, budget_s, strict=strict)

    @single_blas_thread
    def extend(self, detections: Detections, names: Sequence[str | None], q: np.ndarray) -> Association | None:
        """Name rings left unnamed while tracking: grow from the estimate q the links with no ring named.

        Such a link's rings all left the view and came back with its joint moved. This is the growth of
        the start-up search started from the tracked naming instead of base poses: each link's
        assignments to the unnamed rings are solved with everything named, and a link is named only if
        one assignment fits clearly better than the others and its rings over-determine the joints they
        newly observe (one ring on a link whose two joints are both unobserved fits under any name).
        Returns the extended naming (``ok``), or None if no ring more was named.
        """
        return searching.extend(self, detections, names, q)
