"""The Tracker: images in, configurations out (detector -> associator -> estimator), over a stream.

While the estimate holds, each frame re-measures the last rings where the model predicts them, names
them by prediction and updates the estimator. At the start, and whenever the estimate is lost or
ambiguous, it searches the whole image, names the rings with no prior (start-up search) and restarts
the estimator from that solution. An ``ambiguous`` naming is reported as such and not used.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np
import numpy.typing as npt

from .associate import Association, Associator
from .camera import Camera
from .detect.rings import Detections, RingDetector
from .estimate import Estimator, State
from .exceptions import InputError
from .model import ArticulatedModel


class Tracker:
    """Configuration of an articulated object from images, frame after frame.

    Args:
        model: the articulated model (its markers file gives the rings' size and ratio).
        camera: the calibrated camera.
        mode: estimator mode, ``converge`` or ``paper``.
        detector: ring detector (default: one for the model's rings, with 3D).
        associator: naming (default: :class:`Associator` with the same pixel noise).
        pixel_sigma: detector noise per coordinate [px]; scales the covariance and the ambiguity test.
        **estimator_options: passed to :class:`vvstrack.Estimator` (gain, feedforward, ...).

    Raises:
        InputError: markers of different types or sizes (one detector serves one ring design), or a
            marker type other than ``whycon`` rings.
    """

    def __init__(
        self,
        model: ArticulatedModel,
        camera: Camera,
        *,
        mode: str = "converge",
        detector: RingDetector | None = None,
        associator: Associator | None = None,
        pixel_sigma: float = 0.1,
        **estimator_options: object,
    ) -> None:
        self.model = model
        self.camera = camera
        if detector is None:
            designs = Counter((m.type, m.outer_diameter, m.inner_diameter) for m in model.markers)
            if len(designs) > 1:
                raise InputError(model.source, "markers", f"one ring design is supported, found {sorted(designs)}")
            kind, outer, inner = next(iter(designs))
            if kind != "whycon":
                raise InputError(model.source, "markers.type", f"the ring detector reads 'whycon' rings, not {kind!r}")
            detector = RingDetector(inner / outer, camera=camera, outer_diameter=outer)
        self.detector = detector
        self.associator = associator or Associator(model, camera, pixel_sigma=max(pixel_sigma, 0.3))
        self.estimator = Estimator(model, camera, mode=mode, pixel_sigma=pixel_sigma, **estimator_options)  # type: ignore[arg-type]
        self.detections: Detections | None = None
        self.names: tuple[str | None, ...] = ()
        self.association: Association | None = None
        self.state: State | None = None
        #: seconds spent in each stage since construction: detect, name, estimate
        self.timing = {"detect": 0.0, "name": 0.0, "estimate": 0.0}
        #: while rings are left unnamed and markers missing, search again at most this often [frames]
        self.reacquire_frames = 15
        #: while tracking, the whole image is searched for missing rings every this many frames
        self.search_every = 5
        self._frame = 0
        self._since_search = 0
        self._was_missing = False

    def reset(self) -> None:
        """Forget the stream; the next frame starts with a full search."""
        self.estimator.reset()
        self.detections = None
        self.names = ()
        self.association = None
        self.state = None

    def process(self, image: npt.ArrayLike, t: float) -> State:
        """Detect, name and estimate on one image taken at time ``t`` [s].

        After the call, :attr:`detections` and :attr:`names` hold this frame's rings and their names.
        """
        p = len(self.model.marker_names)
        start = time.perf_counter()
        if self._tracking() and self.detections is not None and np.all(np.isfinite(self.detections.outer)):
            predicted = self.associator.predict(self.state.q)  # type: ignore[union-attr]
            where = [
                predicted[self.model.marker_index[name]] if name is not None else centre
                for name, centre in zip(self.names, self.detections.centres)
            ]
            # rings not seen last frame are looked for in the whole image every few frames only
            self._frame += 1
            expected = p if self._frame % self.search_every == 0 else len(self.detections)
            detections = self.detector.track(image, self.detections, expected=expected, predicted=np.array(where))
        else:
            detections = self.detector.detect(image, expected=p)
        self.timing["detect"] += time.perf_counter() - start
        return self.process_detections(detections, t)

    def process_detections(self, detections: Detections, t: float) -> State:
        """Name and estimate from one frame's unnamed detections (e.g. :meth:`Detections.from_centres`)."""
        if self._tracking():
            start = time.perf_counter()
            names = self.associator.track(detections.centres, self.state.q)  # type: ignore[union-attr]
            named = {n: c for n, c in zip(names, detections.centres) if n is not None}
            self.timing["name"] += time.perf_counter() - start
            if len(named) >= 3:
                self.detections, self.names = detections, names
                start = time.perf_counter()
                self.state = self.estimator.update(named, t)
                self.timing["estimate"] += time.perf_counter() - start
                if self.state.status != "lost":
                    self._reacquire(detections, names, t)
                    return self.state
                self.estimator.reset()  # a tracked naming that no longer fits: search this very frame
        return self._search(detections, t)

    def _reacquire(self, detections: Detections, names: tuple[str | None, ...], t: float) -> None:
        """Search again when rings are left unnamed while markers are missing.

        A marker may have come back far from its prediction (its joint moved while it was hidden). On
        the first such frame, then every ``reacquire_frames`` frames, the start-up search runs on the
        frame; a naming that explains more markers replaces the tracked one.
        """
        self._since_search += 1
        missing = len(self.model.marker_names) - sum(name is not None for name in names)
        unnamed = sum(name is None for name in names)
        first = not self._was_missing
        self._was_missing = bool(missing and unnamed)
        if not self._was_missing or (not first and self._since_search < self.reacquire_frames):
            return
        self._since_search = 0
        start = time.perf_counter()
        association = self.associator.search(detections)
        self.timing["name"] += time.perf_counter() - start
        better = sum(n is not None for n in association.names) > sum(n is not None for n in names)
        if association.status == "found" and association.q is not None and better:
            start = time.perf_counter()
            self.estimator.reset(association.q)
            self.association = association
            self.names = association.names
            self.state = self.estimator.update(association.named(detections.centres), t)
            self.timing["estimate"] += time.perf_counter() - start

    def _tracking(self) -> bool:
        return self.state is not None and self.state.status in ("ok", "degraded")

    def _search(self, detections: Detections, t: float) -> State:
        self._since_search = 0
        start = time.perf_counter()
        association = self.associator.search(detections)
        self.timing["name"] += time.perf_counter() - start
        self.association = association
        self.detections = detections
        start = time.perf_counter()
        try:
            if association.status == "found" and association.q is not None:
                self.names = association.names
                self.estimator.reset(association.q)
                self.state = self.estimator.update(association.named(detections.centres), t)
                return self.state
            self.names = (None,) * len(detections)
            state = self.estimator.update({}, t)
            if association.status == "ambiguous":
                state = dataclasses.replace(state, status="ambiguous")
            self.state = state
            return state
        finally:
            self.timing["estimate"] += time.perf_counter() - start
