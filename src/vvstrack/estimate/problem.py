"""One frame's estimation problem: measured marker centres against the model's projected ones.

Error ``e = s(q) - s*`` stacks ``(u, v)`` of the visible markers, and the articulation matrix
``A = d s / d v`` (DESIGN section 3; the paper's ``A_i = -L_i J_i``) has row block
``(d proj / d P)(P_i) J_i(q)``. Rows of markers not seen in this frame are left out; columns of joints
that are locked or that no visible marker depends on are left out too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple
from weakref import WeakKeyDictionary

import numpy as np

from .. import _core
from ..camera import Camera
from ..model import ArticulatedModel
from .gain import AdaptiveGain
from .robust import CauchyLoss, RobustLoss


class Reprojection(NamedTuple):
    """The model's markers seen through the camera at one configuration (all markers, visible or not).

    Attributes:
        q_pin: Pinocchio configuration it was computed at.
        pixels: (p, 2) projected marker centres [px].
        A: (p, 2, nv) ``d pixels / d v`` [px per unit of tangent].
        depths: (p,) z of each marker in F_c [m].
    """

    q_pin: np.ndarray
    pixels: np.ndarray
    A: np.ndarray
    depths: np.ndarray

    @classmethod
    def from_core(cls, values: tuple[np.ndarray, ...]) -> Reprojection:
        """From the compiled core's ``(q, pixels, A (2p, nv), depths)``."""
        q, pixels, A, depths = values
        return cls(q, pixels, A.reshape(pixels.shape[0], 2, -1), depths)


class Summary(NamedTuple):
    """What a fit reports beyond its configuration, at its solution (computed by the core).

    Attributes:
        covariance: (nv, nv) ``sigma^2 (A^T A)^-1`` of the markers fitted, on the columns estimated, plus
            :attr:`model_covariance`; zero rows for locked columns, infinite variance for unobserved ones.
        full_rank: ``A^T A`` was invertible (else the covariance is its pseudo-inverse).
        residuals: (p, 2) projected - measured of every measured marker (NaN rows for the others) [px].
        max_ring_px: the largest fitted ring's outer diameter in the image (NaN if not finite) [px].
        precision: (nv,) each estimated parameter's sigma per pixel of noise (0 for the others).
        precision_finite: every entry of ``precision`` is finite.
        checks: (nv,) the redundancy numbers ``1 - a_i^T (A^T A)^-1 a_i`` (Baarda's) of the rows that move
            each parameter, summed (infinite for the others): near 0, the rows that fix a parameter fix nothing
            else, no residual shows them wrong (a two-axis wrist seen through one ring has two solutions).
        checked: every estimated parameter's checks reach ``_core.CHECKED_REDUNDANCY`` (the core's test).
        model_covariance: (nv, nv) the part of :attr:`covariance` that the camera's intrinsics and the
            markers' positions give through their declared uncertainty (first order, ``G C G^T`` with
            ``G = (A^T A)^-1 A^T``): a floor no averaging over frames removes.
        model_residual: ``E ||e||^2`` those errors add to the residual, ``tr((I - A G) C)`` [px^2].
        model_marker: the largest variance they add to one fitted marker's residual, in any direction [px^2].
    """

    covariance: np.ndarray
    full_rank: bool
    residuals: np.ndarray
    max_ring_px: float
    precision: np.ndarray
    precision_finite: bool
    checks: np.ndarray
    checked: bool
    model_covariance: np.ndarray
    model_residual: float
    model_marker: float

    @staticmethod
    def size(nv: int, p: int) -> int:
        """Elements of a summary in the core's buffer: covariance, residuals, precision, checks, model covariance."""
        return nv * (2 * nv + 2) + 2 * p

    @classmethod
    def from_core(cls, block: np.ndarray, start: int, nv: int, p: int, flags: tuple) -> Summary:
        """Views of the summary the core wrote at ``block[start:]``, with the flags it returned.

        ``flags``: (full rank, largest ring [px], precision finite, checked, model residual [px^2], model
        marker variance [px^2]), as the core returns them.
        """
        middle = start + nv * nv
        end = middle + 2 * p
        last = end + nv
        model = last + nv
        full_rank, max_ring_px, precision_finite, checked, model_residual, model_marker = flags
        fields = (block[start:middle].reshape(nv, nv), full_rank, block[middle:end].reshape(p, 2), max_ring_px,
                  block[end:last], precision_finite, block[last:model], checked,
                  block[model : model + nv * nv].reshape(nv, nv), model_residual, model_marker)  # fmt: skip
        return new_tuple(cls, fields)


def frame_settings(
    estimated: np.ndarray,
    ring_diameters: np.ndarray,
    *,
    max_iterations: int,
    tolerance_px: float,
    min_depth: float,
    gain: AdaptiveGain | None = None,
    loss: RobustLoss | None = None,
    outlier_threshold: float = 4.3,
) -> _core.FrameSettings:
    """An estimator's per-frame constants for the core's frame calls (``fit``, ``vvs_frame``), built once.

    Args:
        estimated: (nv,) the tangent columns estimated (not locked).
        ring_diameters: (p,) the rings' outer diameters [m] (for the summary's ring sizes).
        max_iterations: the least-squares fit's budget.
        tolerance_px: the fit stops when a step moves no marker by more than this [px].
        min_depth: markers stay this far in front of the camera [m].
        gain: the VVS law's adaptive gain (default: the paper's).
        loss: the robust loss that weights the VVS law (default Cauchy).
        outlier_threshold: the VVS law is weighted when a marker is this many robust scales off.
    """
    gain = gain or AdaptiveGain()
    loss = loss or CauchyLoss()
    return _core.FrameSettings(
        np.asarray(estimated, dtype=bool),
        np.asarray(ring_diameters, dtype=float),
        int(max_iterations),
        float(tolerance_px),
        float(min_depth),
        (float(gain.lambda_max), float(gain.lambda_min), float(gain.slope)),
        loss.name,
        float(loss.parameter),
        float(outlier_threshold),
    )


#: a named tuple built from its fields in order: ``tuple.__new__`` skips the keyword handling of
#: ``Summary(...)``, ``State(...)`` and the like (about 0.8 us for a State, built every control cycle)
new_tuple = tuple.__new__

_solvers: WeakKeyDictionary[ArticulatedModel, dict[Camera, _core.Solver]] = WeakKeyDictionary()


def core_solver(model: ArticulatedModel, camera: Camera) -> _core.Solver:
    """The compiled solver of a model seen by a camera (one per pair, reused: it holds its buffers)."""
    per_camera = _solvers.setdefault(model, {})
    solver = per_camera.get(camera)
    if solver is None:
        solver = per_camera[camera] = _core.Solver(model.core, camera.core)
    return solver


def compute_reprojection(model: ArticulatedModel, camera: Camera, q_pin: np.ndarray) -> Reprojection:
    """Project the markers at ``q_pin`` and chain the camera and kinematic Jacobians (in the core).

    With ``d`` a row of ``d pixels / d P`` and the point velocity ``dP = v + w x P`` of a spatial twist
    (v, w) in F_c, ``d . dP = [d, P x d] . (v, w)``: the classic interaction matrix of a point, applied
    to the joint Jacobians of the joints that move each marker.
    """
    return Reprojection.from_core(core_solver(model, camera).reproject(np.asarray(q_pin, dtype=float)))


@dataclass(frozen=True)
class Problem:
    """Measurements of one frame, and which unknowns they can move.

    Attributes:
        measured: (p, 2) detected centres [px], rows in model marker order (NaN where unseen).
        visible: (p,) True for markers detected in this frame.
        active: (nv,) True for tangent components estimated in this frame.
    """

    measured: np.ndarray
    visible: np.ndarray
    active: np.ndarray

    def __post_init__(self) -> None:
        n_visible, n_active = np.count_nonzero(self.visible), np.count_nonzero(self.active)
        object.__setattr__(self, "_n_visible", n_visible)
        object.__setattr__(self, "_n_active", n_active)
        object.__setattr__(self, "_all_visible", n_visible == len(self.visible))
        object.__setattr__(self, "_all_active", n_active == len(self.active))

    @property
    def n_visible(self) -> int:
        """m, the number of markers measured in this frame."""
        return self._n_visible

    @property
    def n_active(self) -> int:
        """k, the number of tangent components estimated in this frame."""
        return self._n_active

    @property
    def dof(self) -> int:
        """Redundancy ``2 m - k``: the degrees of freedom of the residual (0 or less: nothing is checked)."""
        return 2 * self._n_visible - self._n_active

    def restricted(self, visible: np.ndarray, locked: np.ndarray, support: np.ndarray) -> Problem:
        """The same measurements with only ``visible`` markers, and the columns they can move.

        Args:
            visible: (p,) markers to keep.
            locked: (nv,) columns never estimated.
            support: (p, nv) the model's marker support.
        """
        measured = np.where(visible[:, None], self.measured, np.nan)
        return Problem(measured, visible, support[visible].any(axis=0) & ~locked)

    def marker_errors(self, reprojection: Reprojection) -> np.ndarray:
        """Residual norm of each visible marker, shape (m,) [px]."""
        e = self.error(reprojection).reshape(-1, 2)
        return np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])

    def error(self, reprojection: Reprojection) -> np.ndarray:
        """Stacked error ``s(q) - s*`` of the visible markers, shape (2 m,) [px]."""
        if self._all_visible:
            return (reprojection.pixels - self.measured).reshape(-1)
        return (reprojection.pixels[self.visible] - self.measured[self.visible]).reshape(-1)

    def jacobian(self, reprojection: Reprojection) -> np.ndarray:
        """Articulation matrix of the visible markers on the active columns, shape (2 m, n_active)."""
        A = reprojection.A if self._all_visible else reprojection.A[self.visible]
        if not self._all_active:
            A = A[:, :, self.active]
        return A.reshape(-1, self._n_active)
