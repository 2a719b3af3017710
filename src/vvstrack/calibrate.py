"""``vvstrack calibrate``: where the markers really are, from a recording (bundle adjustment).

Unknowns: the configuration of every frame (base pose and the joints that move), the position in its
link of every marker marked ``calibrate: true`` and the value of every virtual joint marked so (constant
over the recording). The markers not marked fix the gauge (where F_o is and what each joint's zero
means); they must determine every frame's configuration alone, or nothing would pin the calibrated ones.

The cost is ``sum rho(|r| / sigma)`` over the detections (``r`` the reprojection error, Cauchy's
``rho`` at 2.5 sigma, so that gross outliers weigh little) plus ``|delta / prior_std|^2`` for the markers
with a prior. It is minimised by Levenberg-Marquardt with iteratively reweighted normal equations,
eliminating the frames (Schur complement): each frame's block is its own (6 + n), only the few calibrated
parameters are solved jointly, so one iteration costs one small solve per frame. The frames start from the
converged per-frame estimates with the guessed positions; sigma is the residuals' robust scale there.

A calibrated parameter is **undetermined** when the recording alone (without the prior) leaves its
one-sigma above 2 mm (0.2 degree for a revolute virtual joint): it is named with the direction the
recording did not see and what motion would have shown it, and left at its guess.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, NamedTuple, Sequence, TextIO

import numpy as np
import pinocchio as pin

from ._fields import load_yaml_mapping
from .camera import DEFAULT_CENTRE_STD_PX, DEFAULT_FOCAL_STD, DEFAULT_RADIAL_STD, Camera
from .estimate import Estimator
from .exceptions import InputError
from .markers_file import read_markers_file, write_markers_file
from .model import ArticulatedModel
from .threads import single_blas_thread

__all__ = ["CalibrationResult", "calibrate", "run_calibrate"]

#: Fewest frames a recording must have.
MIN_FRAMES = 10
#: One-sigma above which the recording does not determine a marker coordinate [m] or a revolute joint [rad].
UNDETERMINED_M = 2e-3
UNDETERMINED_RAD = math.radians(0.2)
#: One-sigma beyond which a figure is not an estimate at all: printed as undetermined, never written [m], [rad].
PLAUSIBLE_STD_M = 1.0
PLAUSIBLE_STD_RAD = math.pi / 2
#: The intrinsics ``--intrinsics`` refines: fx, fy, cx, cy, k1, k2 (indices into the camera's vector).
REFINED_INTRINSICS = (0, 1, 2, 3, 4, 5)
#: Cauchy's scale, in robust sigmas of the residuals.
_CAUCHY = 2.5


@dataclass(frozen=True)
class CalibrationResult:
    """What the recording says about the calibrated markers and joints.

    Attributes:
        positions: marker name -> (3,) position in its link [m] (the guess where undetermined).
        position_std: marker name -> (3,) one-sigma along the link's axes [m].
        values: virtual joint name -> value [m or rad].
        value_std: virtual joint name -> one-sigma.
        undetermined: name -> the one-line reason (marker or virtual joint left at its guess).
        frames: frames used.
        sigma_px: the residuals' robust scale [px].
        residuals_before: (m,) residual norms of tracking the recording with the guessed file [px].
        residuals_after: (m,) residual norms after the adjustment [px].
        iterations: Levenberg-Marquardt iterations (of the last pass).
        camera: the calibrated camera with ``intrinsics_std`` (``intrinsics=True`` only, else None).
        camera_undetermined: intrinsic name -> the one-line reason it was left as given.
        intrinsics: refined intrinsic name -> value (the given one where undetermined).
        intrinsics_std: refined intrinsic name -> one-sigma (the given one where undetermined).
    """

    positions: dict[str, np.ndarray]
    position_std: dict[str, np.ndarray]
    values: dict[str, float]
    value_std: dict[str, float]
    undetermined: dict[str, str]
    frames: int
    sigma_px: float
    residuals_before: np.ndarray
    residuals_after: np.ndarray
    iterations: int
    camera: Camera | None = None
    camera_undetermined: dict[str, str] = field(default_factory=dict)
    intrinsics: dict[str, float] = field(default_factory=dict)
    intrinsics_std: dict[str, float] = field(default_factory=dict)


class _Layout:
    """Index of the unknowns: per-frame tangent columns, and the shared (structure) parameters.

    The structure vector: the calibrated markers' offsets (3 each, parent joint frame), the constant joints'
    values, then the refined camera intrinsics (indices into the camera's (fx, fy, cx, cy, k...) vector).
    """

    def __init__(
        self, model: ArticulatedModel, markers: Sequence[str], joints: Sequence[str], intrinsics: Sequence[int] = ()
    ) -> None:
        self.model = model
        self.markers = list(markers)
        self.joints = list(joints)
        self.intrinsics = [int(k) for k in intrinsics]
        constant = [model.velocity_index[name] for name in joints]
        self.frame_columns = np.array([j for j in range(model.nv) if j not in constant], dtype=int)
        self.joint_columns = np.array(constant, dtype=int)
        self.size = 3 * len(self.markers) + len(self.joints) + len(self.intrinsics)

    def marker_slice(self, k: int) -> slice:
        return slice(3 * k, 3 * k + 3)

    def joint_index(self, k: int) -> int:
        return 3 * len(self.markers) + k

    @property
    def intrinsics_slice(self) -> slice:
        start = 3 * len(self.markers) + len(self.joints)
        return slice(start, start + len(self.intrinsics))


class _Nuisance:
    """What is not calibrated but uncertain: the model floor.

    The fixed markers' positions in their links and the camera intrinsics not refined, with their one-sigma
    (the files' own).
    """

    def __init__(self, model: ArticulatedModel, camera: Camera, layout: _Layout, observed_markers: set[str]) -> None:
        self.slot = np.full(len(model.markers), -1)
        std: list[float] = []
        self.markers: list[str] = []
        for i, marker in enumerate(model.markers):
            if marker.name in layout.markers or marker.name not in observed_markers or not np.any(marker.std > 0):
                continue
            self.slot[i] = len(std)
            self.markers.append(marker.name)
            std.extend(float(x) for x in marker.std)
        # link frame -> parent joint frame, per marker (the offsets' frame)
        self.rotations = [frame.placement.rotation for frame in model._marker_frames]
        camera_std = camera.std_intrinsics
        self.intrinsics = [k for k in range(len(camera_std)) if k not in layout.intrinsics and camera_std[k] > 0]
        self.intrinsics_start = len(std)
        std.extend(float(camera_std[k]) for k in self.intrinsics)
        self.std = np.array(std, dtype=float)
        self.size = len(std)


def _check_gauge(model: ArticulatedModel, layout: _Layout, source: Path) -> None:
    """Refuse when the fixed markers cannot determine a frame's configuration and the constant joints."""
    fixed = [i for i, name in enumerate(model.marker_names) if name not in layout.markers]
    if not fixed:
        raise InputError(source, "markers", "every marker has calibrate: true: leave some fixed to define where F_o is")
    q = model.initial_guess.copy()
    for k, name in enumerate(model.joint_names):  # a generic configuration: away from the limits' special values
        lower, upper = model.joint_limits[name]
        if name not in model.locked_joints and name not in layout.joints:
            q[7 + k] = 0.37 * lower + 0.63 * upper if math.isfinite(lower) else 0.37
    _, jacobians = model.marker_jacobians(q)
    stacked = jacobians[fixed].reshape(-1, model.nv)
    locked = [model.velocity_index[n] for n in model.locked_joints]
    columns = [j for j in range(model.nv) if j not in locked]
    block = stacked[:, columns]
    scale = np.linalg.norm(block, axis=0)
    unseen = [model.parameter_names[columns[j]] for j in np.flatnonzero(scale < 1e-12)]
    if not unseen:
        _, singular, vt = np.linalg.svd(block / scale, full_matrices=False)
        null = vt[singular < 1e-8 * singular[0]]
        if len(null):
            unseen = [model.parameter_names[columns[j]] for j in np.flatnonzero(np.abs(null).max(axis=0) > 0.1)]
    if unseen:
        fixed_names = ", ".join(model.marker_names[i] for i in fixed)
        raise InputError(
            source,
            "markers",
            f"the markers not marked calibrate ({fixed_names}) cannot fix "
            f"{', '.join(unseen)}: leave more markers (on those links) without calibrate: true",
        )


def _frame_system(
    model: ArticulatedModel,
    camera: Camera,
    data: Any,
    q_pin: np.ndarray,
    offsets: np.ndarray,
    rows: np.ndarray,
    measured: np.ndarray,
    layout: _Layout,
    marker_slot: np.ndarray,
    nuisance: _Nuisance | None = None,
    jacobians: bool = True,
):
    """One frame's residuals (m, 2) and their Jacobians.

    On the frame's tangent (m, 2, nv), the structure (m, 2, size) and, when asked, the nuisance parameters
    (m, 2, nuisance.size; else None); without ``jacobians``, the residuals only (the rest None).
    """
    if jacobians:
        J = pin.computeJointJacobians(model.model, data, model.pinocchio_full(q_pin))
    else:
        pin.forwardKinematics(model.model, data, model.pinocchio_full(q_pin))
    joints = model._marker_joint[rows].tolist()
    local = model._marker_local[rows] + offsets[rows]
    R = np.array([data.oMi[j].rotation for j in joints])
    t = np.array([data.oMi[j].translation for j in joints])
    points = np.einsum("mij,mj->mi", R, local) + t
    pixels, dpix = camera.project_with_jacobian(points)
    if not jacobians:
        return pixels - measured, None, None, None
    point_jacobians = model.point_jacobians(J, rows, points).transpose(0, 2, 1)  # (m, nv, 3)
    A = np.einsum("mkc,mvc->mkv", dpix, point_jacobians)  # (m, 2, nv)
    structure = np.zeros((len(rows), 2, layout.size))
    for i, row in enumerate(rows):
        slot = marker_slot[row]
        if slot >= 0:
            structure[i, :, layout.marker_slice(slot)] = dpix[i] @ R[i]
    for k, column in enumerate(layout.joint_columns):
        structure[:, :, layout.joint_index(k)] = A[:, :, column]
    intrinsic = None
    if layout.intrinsics or (nuisance is not None and nuisance.intrinsics):
        intrinsic = camera.core.intrinsics_jacobian(np.ascontiguousarray(points)).reshape(len(rows), 2, -1)
    if layout.intrinsics:
        structure[:, :, layout.intrinsics_slice] = intrinsic[:, :, layout.intrinsics]
    extra = None
    if nuisance is not None:
        extra = np.zeros((len(rows), 2, nuisance.size))
        for i, row in enumerate(rows):
            slot = nuisance.slot[row]
            if slot >= 0:  # the marker's position in its link frame
                extra[i, :, slot : slot + 3] = dpix[i] @ R[i] @ nuisance.rotations[row]
        if nuisance.intrinsics:
            extra[:, :, nuisance.intrinsics_start :] = intrinsic[:, :, nuisance.intrinsics]
    return pixels - measured, A, structure, extra


def _weighted(J: np.ndarray, w: np.ndarray, along: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """``M J`` with, per detection, ``M = w (I - (1 - along) u u^T)`` (2 x 2; ``J`` has two rows each)."""
    J3 = J.reshape(len(w), 2, -1)
    projected = np.einsum("mk,mkc->mc", unit, J3)
    correction = ((1.0 - along)[:, None] * unit)[:, :, None] * projected[:, None, :]
    return (w[:, None, None] * (J3 - correction)).reshape(J.shape)


def _cauchy_weights(norms: np.ndarray, scale: float) -> np.ndarray:
    return 1.0 / (1.0 + (norms / scale) ** 2)


def _cost(norms: np.ndarray, scale: float, prior_terms: float) -> float:
    return float(np.sum(np.log1p((norms / scale) ** 2)) * scale**2 / 2 + prior_terms)


def calibrate(
    model: ArticulatedModel,
    camera: Camera,
    frames: Sequence[tuple[float, Mapping[str, tuple[float, float]]]],
    source: Path,
    intrinsics: bool = False,
) -> CalibrationResult:
    """Bundle adjustment of the calibrated markers and virtual joints over a recording's named detections.

    Args:
        model: the model from the markers file (``calibrate: true`` flags, guessed positions).
        camera: the camera (its ``intrinsics_std`` is the prior of the refined intrinsics, and the floor of
            the calibrated parameters when they are not refined).
        frames: (t, marker name -> (u, v)) per frame.
        source: the markers file (named in errors).
        intrinsics: also refine fx, fy, cx, cy, k1 and k2 (:data:`REFINED_INTRINSICS`), jointly with every
            frame's configuration and the calibrated markers and joints; the fixed markers fix the scale.

    Raises:
        InputError: nothing is marked calibrate (and no ``intrinsics``), the fixed markers do not define the
            gauge, or the recording has fewer than :data:`MIN_FRAMES` frames with an estimate.
    """
    markers = [m.name for m in model.markers if m.calibrate]
    joints = [j.name for j in model.virtual_joints if j.calibrate]
    if not markers and not joints and not intrinsics:
        raise InputError(source, "markers", "no marker or virtual joint has calibrate: true: nothing to calibrate")
    if len(frames) < MIN_FRAMES:
        raise InputError("recording", "frames", f"{len(frames)} frames: calibration needs at least {MIN_FRAMES}")
    layout = _Layout(model, markers, joints)
    _check_gauge(model, layout, source)
    # each frame starts from the fixed markers alone (they determine it: the gauge), so that the guesses
    # being wrong cannot bias the start
    fixed = [m for m in model.markers if not m.calibrate]
    start_model = ArticulatedModel(
        model.urdf_path,
        fixed,
        base_frame=model.base_frame,
        virtual_joints=model.virtual_joints,
        initial_guess=model.initial_guess,
        package_paths=model.package_paths,
        source=source,
    )
    estimator = Estimator(start_model, camera)
    states, observed = [], []
    for t, named in frames:
        state = estimator.update({n: uv for n, uv in named.items() if n in start_model.marker_index}, t)
        if state.status.has_estimate:
            states.append(state)
            observed.append({n: uv for n, uv in named.items() if n in model.marker_index})
    if len(states) < MIN_FRAMES:
        raise InputError(
            "recording",
            "frames",
            f"only {len(states)} frames have an estimate: calibration needs at least {MIN_FRAMES}",
        )
    guesses = {name: model.markers[model.marker_index[name]].position.copy() for name in markers}
    # a constant joint starts where the per-frame estimates put it (the median), the file's guess if unseen
    values = {name: float(np.median([s.q[7 + model.joint_names.index(name)] for s in states])) for name in joints}
    names = intrinsic_names(camera)
    refined = [k for k in REFINED_INTRINSICS if k < len(names)] if intrinsics else []
    undetermined: dict[str, str] = {}
    camera_undetermined: dict[str, str] = {}
    for _ in range(6):  # again without the parameters a pass finds undetermined (the intrinsics first)
        active_markers = [n for n in markers if n not in undetermined]
        active_joints = [n for n in joints if n not in undetermined]
        active_intrinsics = [k for k in refined if names[k] not in camera_undetermined]
        kept = [{n: uv for n, uv in named.items() if n not in undetermined} for named in observed]
        result = _adjust(model, camera, states, kept,
                         _Layout(model, active_markers, active_joints, active_intrinsics), values)  # fmt: skip
        camera_reasons = _undetermined_intrinsics(camera, result)
        if camera_reasons:  # a free intrinsic the recording does not see blurs the markers too: it goes first
            camera_undetermined.update(camera_reasons)
            continue
        reasons = _undetermined(model, result, active_markers, active_joints, states, observed)
        reasons.update(_implausible(model, result))
        if not reasons:
            break
        undetermined.update(reasons)
    positions = {name: guesses[name].copy() for name in markers}
    position_std = {name: np.full(3, np.nan) for name in markers}
    joint_values = dict(values)
    joint_std = {name: math.nan for name in joints}
    for name in markers:
        if name in result.positions and name not in undetermined:
            positions[name] = result.positions[name]
            position_std[name] = result.position_std[name]
    for name in joints:
        if name in result.values and name not in undetermined:
            joint_values[name] = result.values[name]
            joint_std[name] = result.value_std[name]
    calibrated_camera = None
    if intrinsics:
        std = camera.std_intrinsics.copy()
        for index, value in result.intrinsics_std.items():
            std[index] = value
        calibrated_camera = camera.with_intrinsics(result.intrinsics, std)
    return CalibrationResult(
        positions,
        position_std,
        joint_values,
        joint_std,
        undetermined,
        len(states),
        result.sigma,
        _tracking_residuals(model, camera, frames),
        result.after,
        result.iterations,
        calibrated_camera,
        camera_undetermined,
        {names[k]: float(result.intrinsics[k]) for k in refined},
        {names[k]: result.intrinsics_std.get(k, float(camera.std_intrinsics[k])) for k in refined},
    )


def _implausible(model: ArticulatedModel, result: _Pass) -> dict[str, str]:
    """Calibrated parameters whose final one-sigma (the floor included) is beyond any plausible figure."""
    reasons = {}
    for name, std in result.position_std.items():
        if not np.all(np.isfinite(std) & (std <= PLAUSIBLE_STD_M)):
            reasons[name] = "undetermined (one-sigma undetermined, the model floor included): left at its guess"
    for name, value in result.value_std.items():
        bound = PLAUSIBLE_STD_M if model.joint_types[name] == "prismatic" else PLAUSIBLE_STD_RAD
        if not (math.isfinite(value) and value <= bound):
            reasons[name] = "undetermined (one-sigma undetermined, the model floor included): left at its guess"
    return reasons


def _tracking_residuals(
    model: ArticulatedModel, camera: Camera, frames: Sequence[tuple[float, Mapping[str, tuple[float, float]]]]
) -> np.ndarray:
    """Residual norms (m,) [px] of tracking the recording with the guessed file, every measured marker."""
    estimator = Estimator(model, camera)
    norms = []
    for t, named in frames:
        state = estimator.update(dict(named), t)
        if state.status.has_estimate:
            norms.extend(math.hypot(du, dv) for du, dv in state.residuals.values())
    return np.array(norms) if norms else np.zeros(1)


class _Unknowns(NamedTuple):
    """The unknowns of a pass.

    Every frame's ``q_pin``, the calibrated markers' offsets, the constant joints, the camera's
    (fx, fy, cx, cy, k...) vector (only the layout's intrinsics move).
    """

    qs: list[np.ndarray]
    offsets: np.ndarray  # (p, 3) offset of each marker in its parent joint frame from the file's place
    values: np.ndarray  # (len(layout.joints),)
    intrinsics: np.ndarray  # (4 + coefficients,)


def _camera_vector(camera: Camera) -> np.ndarray:
    return np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion], dtype=float)


class _Adjustment:
    """One pass of the bundle adjustment: the named detections, the unknowns' layout and the priors."""

    def __init__(self, model: ArticulatedModel, camera: Camera, observed: list, layout: _Layout) -> None:
        self.model, self.camera, self.layout = model, camera, layout
        self.given = _camera_vector(camera)
        self.data = model.model.createData()
        self.slot = np.full(len(model.markers), -1)  # per marker, its place among the calibrated ones
        for k, name in enumerate(layout.markers):
            self.slot[model.marker_index[name]] = k
        self.rows, self.measured = [], []
        for named in observed:
            rows = np.array(sorted(model.marker_index[n] for n in named if n in model.marker_index), dtype=int)
            self.rows.append(rows)
            self.measured.append(np.array([named[model.marker_names[r]] for r in rows], dtype=float))
        self.priors = np.zeros(layout.size)  # information of each structure parameter's prior [1/m^2, 1/px^2]
        for k, name in enumerate(layout.markers):
            std = model.markers[model.marker_index[name]].prior_std
            self.priors[layout.marker_slice(k)] = 0.0 if std is None else 1.0 / std**2
        given_std = camera.std_intrinsics
        for k, index in enumerate(layout.intrinsics):  # the camera file's calibration is the prior (0: none)
            std = float(given_std[index])
            self.priors[layout.intrinsics_slice.start + k] = 1.0 / std**2 if std > 0 else 0.0
        self._joint_q = [model._idx_q[model.joint_names.index(name)] for name in layout.joints]

    def structure(self, unknowns: _Unknowns) -> np.ndarray:
        """The shared parameters as one vector.

        The calibrated markers' offsets, the joints' values, then the refined intrinsics' departures from
        the camera file's.
        """
        offsets = [unknowns.offsets[self.model.marker_index[name]] for name in self.layout.markers]
        intrinsics = unknowns.intrinsics[self.layout.intrinsics] - self.given[self.layout.intrinsics]
        return np.concatenate([*offsets, unknowns.values, intrinsics]) if self.layout.size else np.zeros(0)

    def camera_of(self, unknowns: _Unknowns) -> Camera:
        if not self.layout.intrinsics:
            return self.camera
        return self.camera.with_intrinsics(unknowns.intrinsics, self.camera.intrinsics_std)

    def systems(
        self, unknowns: _Unknowns, nuisance: _Nuisance | None = None, jacobians: bool = True
    ) -> Iterator[tuple]:
        """Per frame: residuals (m, 2), their Jacobians on the frame's tangent, the structure, the nuisance."""
        camera = self.camera_of(unknowns)
        for q, rows, measured in zip(unknowns.qs, self.rows, self.measured):
            q = q.copy()
            q[self._joint_q] = unknowns.values
            yield _frame_system(self.model, camera, self.data, q, unknowns.offsets, rows, measured, self.layout,
                                self.slot, nuisance, jacobians)  # fmt: skip

    def norms(self, unknowns: _Unknowns) -> np.ndarray:
        """Every detection's reprojection error [px]."""
        return np.concatenate([np.linalg.norm(e, axis=1) for e, _, _, _ in self.systems(unknowns, jacobians=False)])

    def cost(self, unknowns: _Unknowns, sigma: float) -> float:
        """Cauchy's cost at 2.5 sigma plus the priors' [px^2]."""
        x = self.structure(unknowns)
        return _cost(self.norms(unknowns), _CAUCHY * sigma, float(np.sum(self.priors * x**2)) * sigma**2 / 2)

    def normal_equations(
        self, unknowns: _Unknowns, scale: float, nuisance: _Nuisance | None = None, newton: bool = False
    ) -> tuple[list, np.ndarray, np.ndarray, np.ndarray | None]:
        """Reweighted normal equations.

        Per frame (U, W, b[, B]), the structure's own block S and gradient g, and with ``nuisance`` the
        structure's cross term C with the nuisance parameters (else None); a frame's B is its cross term
        with them.
        """
        layout = self.layout
        S, g, blocks = np.zeros((layout.size, layout.size)), np.zeros(layout.size), []
        C = None if nuisance is None else np.zeros((layout.size, nuisance.size))
        for e, A, K, N in self.systems(unknowns, nuisance):
            norms = np.linalg.norm(e, axis=1)
            w1 = _cauchy_weights(norms, scale)
            w = np.repeat(w1, 2)
            Jf = A[:, :, layout.frame_columns].reshape(-1, len(layout.frame_columns))
            Kf = K.reshape(len(e) * 2, layout.size)
            ef = e.reshape(-1)
            if newton:  # the loss's own curvature along each residual (Triggs' correction), kept >= 0
                along = np.maximum(1.0 - 2.0 * w1 * (norms / scale) ** 2, 0.1)
                unit = e / np.maximum(norms, 1e-300)[:, None]
                MJ = _weighted(Jf, w1, along, unit)
                MK = _weighted(Kf, w1, along, unit)
            else:
                MJ, MK = w[:, None] * Jf, w[:, None] * Kf
            block = (Jf.T @ MJ, Jf.T @ MK, Jf.T @ (w * ef))
            S += Kf.T @ MK
            g += Kf.T @ (w * ef)
            if N is not None:
                Nf = N.reshape(len(e) * 2, nuisance.size)
                block = (*block, Jf.T @ (w[:, None] * Nf))
                C += Kf.T @ (w[:, None] * Nf)
            blocks.append(block)
        return blocks, S, g, C

    def information(self, unknowns: _Unknowns, scale: float, nuisance: _Nuisance | None = None):
        """The structure's information from the detections alone, the frames eliminated (Schur complement).

        With ``nuisance``, also the reduced cross term with the nuisance parameters (else None). A direction
        of a frame's own configuration that its detections do not see (a joint whose rings are all out of
        view in that frame) carries no information, and the structure none through it (the normal matrix
        is positive semi-definite, so ``W`` vanishes along it): it is left out (the pseudo-inverse), not
        given an infinite variance, whose product with ``W``'s rounding would swamp ``S``.
        """
        blocks, S, _, C = self.normal_equations(unknowns, scale, nuisance)
        for block in blocks:
            U, W = block[0], block[1]
            Ui = _pseudo_inverse(U)
            S = S - W.T @ Ui @ W
            if C is not None:
                C = C - W.T @ Ui @ block[3]
        return S, C

    def levenberg_marquardt(self, unknowns: _Unknowns, sigma: float, newton: bool = True) -> tuple[_Unknowns, int]:
        """Levenberg-Marquardt at a fixed robust scale; each step eliminates the frames (one small solve each).

        With ``newton``, the normal equations carry the loss's own curvature along each residual (converging
        in a few steps near the solution, not at IRLS's linear rate); without it, plain IRLS weights (robust
        far from it, where many residuals are beyond the scale).
        """
        model, layout, scale = self.model, self.layout, _CAUCHY * sigma
        cost = self.cost(unknowns, sigma)
        damping, iterations = 1e-3, 0
        for iterations in range(1, 101):  # noqa: B007 (returned)
            blocks, S, g, _ = self.normal_equations(unknowns, scale, newton=newton)
            g = g + self.priors * self.structure(unknowns) * sigma**2
            S = S + np.diag(self.priors) * sigma**2
            reduced = [np.linalg.inv(U + damping * np.diag(np.diag(U)) + 1e-12 * np.eye(len(U))) for U, _, _ in blocks]
            schur, rhs = S.copy(), g.copy()
            for (_, W, b), Ui in zip(blocks, reduced):
                schur -= W.T @ Ui @ W
                rhs -= W.T @ Ui @ b
            # damped on the reduced system's own diagonal: a shared parameter that the frames nearly take
            # over (a focal length against every frame's depth) keeps a small reduced information, which a
            # damping on S's diagonal would swamp, slowing the descent to a crawl
            schur += damping * np.diag(np.maximum(np.diag(schur), 0.0)) + 1e-12 * np.eye(layout.size)
            step = -np.linalg.solve(schur, rhs) if layout.size else np.zeros(0)
            qs = []
            for q, (_, W, b), Ui in zip(unknowns.qs, blocks, reduced):
                v = np.zeros(model.nv)
                v[layout.frame_columns] = -Ui @ (b + W @ step)
                # not clipped to the joints' limits: a joint at its limit (a drawer shut) is estimated a
                # little beyond it as often as short of it, and a clipped step breaks Gauss-Newton's model
                qs.append(model.integrate_pinocchio(q, v))
            offsets = unknowns.offsets.copy()
            for k, name in enumerate(layout.markers):
                offsets[model.marker_index[name]] += step[layout.marker_slice(k)]
            values = unknowns.values + step[3 * len(layout.markers) : layout.intrinsics_slice.start]
            for k, name in enumerate(layout.joints):
                values[k] = min(max(values[k], model.joint_limits[name][0]), model.joint_limits[name][1])
            intrinsics = unknowns.intrinsics.copy()
            intrinsics[layout.intrinsics] += step[layout.intrinsics_slice]
            intrinsics[:2] = np.maximum(intrinsics[:2], 1e-3 * self.given[:2])  # focal lengths stay positive
            trial = _Unknowns(qs, offsets, values, intrinsics)
            new_cost = self.cost(trial, sigma)
            if new_cost < cost:
                converged = cost - new_cost < 1e-7 * cost or np.abs(step).max(initial=0.0) < 1e-7
                unknowns, cost, damping = trial, new_cost, max(damping / 3, 1e-9)
                if converged:
                    break
            else:
                damping *= 4
                if damping > 1e8:
                    break
        return unknowns, iterations


class _Pass(NamedTuple):
    """What one pass of the adjustment found."""

    positions: dict[str, np.ndarray]
    position_std: dict[str, np.ndarray]
    values: dict[str, float]
    value_std: dict[str, float]
    intrinsics: np.ndarray  # the camera's (fx, fy, cx, cy, k...) vector at the solution
    intrinsics_std: dict[int, float]  # refined intrinsic (index) -> one-sigma
    data_covariance: np.ndarray  # of the structure from the detections (and the camera file's prior) alone
    intrinsics_data_covariance: np.ndarray  # of the structure from the detections and the markers' priors
    floor: np.ndarray  # the structure's covariance from what is not calibrated (first order)
    layout: _Layout
    sigma: float
    after: np.ndarray
    iterations: int


def _adjust(model: ArticulatedModel, camera: Camera, states: list, observed: list, layout: _Layout,
            values: Mapping[str, float]) -> _Pass:  # fmt: skip
    """One bundle adjustment: rounds of robust scale and Levenberg-Marquardt, then the covariance.

    The covariance of the calibrated parameters is the recording's, ``sigma^2 (H + sigma^2 P)^-1`` with
    ``sigma`` the final residuals' RMS per degree of freedom, plus the model floor: the uncertainty of what
    is not calibrated (the fixed markers' positions, the camera intrinsics not refined), the same in every
    frame, propagated to first order, ``G Sigma_m G^T`` with ``G = -(H + sigma^2 P)^-1 C`` (``C`` the
    reduced cross term of the structure with those parameters): it does not average away over frames.
    """
    problem = _Adjustment(model, camera, observed, layout)
    unknowns = _Unknowns(
        [model.pinocchio_from_configuration(state.q) for state in states],
        np.zeros((len(model.markers), 3)),
        np.array([values[name] for name in layout.joints], dtype=float),
        problem.given.copy(),
    )
    norms, iterations = problem.norms(unknowns), 0
    for round_ in range(5):  # the robust scale from the residuals, then the fit at that scale, again
        # the median of 2-D Gaussian residual norms is sigma sqrt(2 ln 2); the first round, from a start whose
        # fixed markers fit exactly, is held at 1 px or more so that the guessed markers still pull
        sigma = max(float(np.median(norms)) / math.sqrt(2 * math.log(2)), 1.0 if round_ == 0 else 0.02)
        unknowns, iterations = problem.levenberg_marquardt(unknowns, sigma, newton=round_ > 0)
        new_norms = problem.norms(unknowns)
        settled = round_ > 0 and abs(np.median(new_norms) - np.median(norms)) < 0.02 * np.median(norms)
        norms = new_norms
        if settled:
            break
    scale = _CAUCHY * sigma
    # the noise for the covariance: the inliers' sum of squares over their degrees of freedom (each frame
    # takes its own parameters out of the residuals, which the median above does not see)
    inliers = norms < 3.0 * scale
    dof = 2 * int(inliers.sum()) - len(unknowns.qs) * len(layout.frame_columns) - layout.size
    if dof > 0:
        sigma = float(math.sqrt(np.sum(norms[inliers] ** 2) / dof))
    seen = {name for named in observed for name in named}
    nuisance = _Nuisance(model, camera, layout, seen)
    information, cross = problem.information(unknowns, scale, nuisance)  # Cauchy weights at the solution
    priors = problem.priors * sigma**2
    posterior = _safe_inverse(information + np.diag(priors))
    sensitivity = -posterior @ cross  # d structure / d nuisance
    floor = (sensitivity * nuisance.std**2) @ sensitivity.T
    covariance = posterior * sigma**2 + floor
    on_intrinsics = np.zeros(layout.size, dtype=bool)
    on_intrinsics[layout.intrinsics_slice] = True
    data_covariance = _safe_inverse(information + np.diag(np.where(on_intrinsics, priors, 0.0))) * sigma**2
    intrinsics_data_covariance = _safe_inverse(information + np.diag(np.where(on_intrinsics, 0.0, priors))) * sigma**2
    positions, position_std, values_out, value_std = {}, {}, {}, {}
    for k, name in enumerate(layout.markers):
        i = model.marker_index[name]
        positions[name] = _link_position(model, name, model._marker_local[i] + unknowns.offsets[i])
        rotation = _joint_to_link(model, name)
        block = rotation @ covariance[layout.marker_slice(k), layout.marker_slice(k)] @ rotation.T
        position_std[name] = np.sqrt(np.maximum(np.diag(block), 0.0))
    for k, name in enumerate(layout.joints):
        values_out[name] = float(unknowns.values[k])
        value_std[name] = float(math.sqrt(max(covariance[layout.joint_index(k), layout.joint_index(k)], 0.0)))
    diagonal = np.diag(covariance)[layout.intrinsics_slice]
    intrinsics_std = {index: float(math.sqrt(max(d, 0.0))) for index, d in zip(layout.intrinsics, diagonal)}
    return _Pass(positions, position_std, values_out, value_std, unknowns.intrinsics.copy(), intrinsics_std,
                 data_covariance, intrinsics_data_covariance, floor, layout, sigma, norms, iterations)  # fmt: skip


def _pseudo_inverse(matrix: np.ndarray) -> np.ndarray:
    """Inverse on the directions the (symmetric, semi-definite) matrix informs, zero along the others."""
    if not matrix.size:
        return matrix
    w, V = np.linalg.eigh((matrix + matrix.T) / 2)
    tiny = w <= 1e-12 * max(float(w.max()), 1e-300)
    return (V * np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, w))) @ V.T


def _safe_inverse(matrix: np.ndarray) -> np.ndarray:
    """Inverse, with infinite variance along directions the matrix does not inform."""
    if not matrix.size:
        return matrix
    w, V = np.linalg.eigh((matrix + matrix.T) / 2)
    tiny = w <= 1e-12 * max(float(w.max()), 1e-300)
    inverse = np.where(tiny, 1e30, 1.0 / np.where(tiny, 1.0, w))
    return (V * inverse) @ V.T


def _joint_to_link(model: ArticulatedModel, name: str) -> np.ndarray:
    """Rotation from a marker's parent joint frame to its link frame."""
    frame = model._marker_frames[model.marker_index[name]]
    return frame.placement.rotation.T


def _link_position(model: ArticulatedModel, name: str, local: np.ndarray) -> np.ndarray:
    frame = model._marker_frames[model.marker_index[name]]
    return frame.placement.actInv(np.asarray(local, dtype=float))


def _undetermined(
    model: ArticulatedModel,
    result: _Pass,
    markers: Sequence[str],
    joints: Sequence[str],
    states: list,
    observed: list,
) -> dict[str, str]:
    """The calibrated parameters the recording alone leaves above the thresholds, with why."""
    layout = result.layout
    covariance = result.data_covariance
    reasons = {}
    for k, name in enumerate(layout.markers):
        rotation = _joint_to_link(model, name)
        block = rotation @ covariance[layout.marker_slice(k), layout.marker_slice(k)] @ rotation.T
        w, V = np.linalg.eigh(block)
        worst = float(math.sqrt(max(w[-1], 0.0)))
        if worst <= UNDETERMINED_M:
            continue
        direction = V[:, -1]
        seen = [i for i, named in enumerate(observed) if name in named]
        why = [f"seen in {len(seen)} frames"]
        i = model.marker_index[name]
        chain = [j for j in model.marker_chains[i] if j not in model.locked_joints and j not in joints]
        sight = []
        for f in seen:
            q = states[f].q
            frame_rotation = model.marker_link_rotations(q)[i]
            point = model.marker_positions(q)[i]
            sight.append(frame_rotation.T @ (-point / np.linalg.norm(point)))
        if sight:
            sight_arr = np.array(sight)
            mean = sight_arr.mean(axis=0)
            spread = math.degrees(float(np.max(np.arccos(np.clip(sight_arr @ (mean / np.linalg.norm(mean)), -1, 1)))))
            along = abs(float(direction @ mean / np.linalg.norm(mean)))
            why.append(f"from directions within {spread:.1f} deg of each other")
            if along > 0.8:
                why.append("the undetermined direction is its line of sight")
        for joint in chain:
            k_joint = 7 + model.joint_names.index(joint)
            values = [states[f].q[k_joint] for f in seen]
            if values:
                spread_value = max(values) - min(values)
                unit, factor = ("mm", 1e3) if model.joint_types[joint] == "prismatic" else ("deg", 180 / math.pi)
                why.append(f"joint {joint} moved {factor * spread_value:.1f} {unit}")
        advice = "view it from further around" + (f" or move {' and '.join(chain)} more" if chain else "")
        reasons[name] = (
            f"undetermined along {np.round(direction, 2).tolist()} in link {model.markers[i].link} "
            f"({_sigma_text(worst, 1e3, 'mm')} from the recording alone; {', '.join(why)}): {advice}; "
            "left at its guess"
        )
    for k, name in enumerate(layout.joints):
        std = math.sqrt(max(covariance[layout.joint_index(k), layout.joint_index(k)], 0.0))
        prismatic = model.joint_types[name] == "prismatic"
        limit = UNDETERMINED_M if prismatic else UNDETERMINED_RAD
        if not std <= limit:
            text = _sigma_text(std, 1e3, "mm") if prismatic else _sigma_text(std, 180 / math.pi, "deg")
            reasons[name] = (
                f"undetermined ({text} from the recording alone): no fixed marker moved with it "
                "enough; left at its guess"
            )
    return reasons


def _sigma_text(std: float, factor: float, unit: str) -> str:
    """``one-sigma 3.2 mm``, or ``one-sigma undetermined``, never an absurd figure.

    Undetermined beyond a plausible bound (1 m, 90 degrees, or a direction the information matrix does
    not see at all).
    """
    bound = PLAUSIBLE_STD_M if unit == "mm" else PLAUSIBLE_STD_RAD
    if not (math.isfinite(std) and std <= bound):
        return "one-sigma undetermined"
    return f"one-sigma {factor * std:.1f} {unit}"


def intrinsic_names(camera: Camera) -> list[str]:
    """Names of the camera's (fx, fy, cx, cy, coefficients...) vector, in OpenCV's order."""
    coefficients = {
        "plumb_bob": ["k1", "k2", "p1", "p2", "k3"],
        "rational_polynomial": ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"],
        "equidistant": ["k1", "k2", "k3", "k4"],
    }[camera.distortion_model]
    return ["fx", "fy", "cx", "cy", *coefficients[: len(camera.distortion)]]


def _intrinsic_bound(camera: Camera, index: int) -> float:
    """What the camera file says of an intrinsic (its one-sigma), or the documented default when it says 0."""
    given = float(camera.std_intrinsics[index])
    if given > 0:
        return given
    if index < 2:
        return DEFAULT_FOCAL_STD * (camera.fx, camera.fy)[index]
    return DEFAULT_CENTRE_STD_PX if index < 4 else DEFAULT_RADIAL_STD


def _undetermined_intrinsics(camera: Camera, result: _Pass) -> dict[str, str]:
    """The refined intrinsics the recording determines no better than the camera file.

    Their one-sigma from the recording alone (the markers' priors, not the camera file's) is above the
    file's (for an exact file, above a good checkerboard calibration's).
    """
    layout, names, reasons = result.layout, intrinsic_names(camera), {}
    covariance = result.intrinsics_data_covariance
    for k, index in enumerate(layout.intrinsics):
        j = layout.intrinsics_slice.start + k
        std = math.sqrt(max(covariance[j, j], 0.0))
        bound = _intrinsic_bound(camera, index)
        if std <= bound:
            continue
        unit = "px" if index < 4 else ""
        suffix = f" {unit}" if unit else ""
        figure = f"{std:.3g}{suffix}" if math.isfinite(std) and std < 1e3 * bound else "undetermined"
        given = _camera_vector(camera)[index]
        reasons[names[index]] = (
            f"camera {names[index]}: undetermined by the recording (one-sigma {figure} from the recording alone, "
            f"{bound:.3g}{suffix} in the camera file): left as given ({given:.6g}, "
            f"one-sigma {float(camera.std_intrinsics[index]):.3g} as given)"
        )
    return reasons


# -- the command -----------------------------------------------------------------------------------


@single_blas_thread
def run_calibrate(
    markers: Path,
    camera: Camera,
    frames: Sequence[tuple[float, Mapping[str, tuple[float, float]]]],
    out: Path,
    stream: TextIO | None = None,
    intrinsics: bool = False,
    camera_file: Path | None = None,
) -> CalibrationResult:
    """Calibrate, then write ``calibrated.markers.yaml``, ``calibration.csv`` and ``residuals.png``.

    With ``intrinsics``, also ``calibrated.camera.yaml``: the refined camera with its ``intrinsics_std``, in
    ``camera_file``'s format (OpenCV FileStorage YAML when it is one, else ROS ``camera_calibration``).
    """
    say = (lambda text: print(text, file=stream)) if stream is not None else (lambda text: None)
    model = ArticulatedModel.from_markers_file(markers)
    result = calibrate(model, camera, frames, markers, intrinsics=intrinsics)
    notes = []
    data = load_yaml_mapping(markers)
    document = dict(data)
    items = []
    for item in data["markers"]:
        item = dict(item)
        name = str(item.get("name"))
        if name in result.positions and name not in result.undetermined:
            item["xyz"] = [round(float(x), 7) for x in result.positions[name]]
            item["std"] = [float(f"{s:.3g}") for s in result.position_std[name]]
        elif name in result.undetermined:  # never an absurd std: the guess's own, or none
            prior = model.markers[model.marker_index[name]].prior_std
            if prior is not None:
                item["std"] = [float(f"{prior:.3g}")] * 3
                notes.append(f"  {name}: left at its guess with std {prior:.3g} m (its prior_std)")
            else:
                item.pop("std", None)
                notes.append(f"  {name}: left at its guess with no std written (no prior_std to give)")
        items.append(item)
    document["markers"] = items
    if data.get("virtual_joints"):
        joints = []
        for item in data["virtual_joints"]:
            item = dict(item)
            name = str(item.get("name"))
            if name in result.values and name not in result.undetermined:
                item["value"] = round(float(result.values[name]), 7)
                item["std"] = float(f"{result.value_std[name]:.3g}")
            elif name in result.undetermined:
                item.pop("std", None)
                notes.append(f"  {name}: left at its guess with no std written")
            joints.append(item)
        document["virtual_joints"] = joints
    write_markers_file(document, markers, out / "calibrated.markers.yaml")
    read_markers_file(out / "calibrated.markers.yaml")  # what was written reads back
    spec = {m.name: m for m in model.markers}
    with open(out / "calibration.csv", "w", newline="") as stream_csv:
        writer = csv.writer(stream_csv)
        writer.writerow(
            ["name", "old_x", "old_y", "old_z", "new_x", "new_y", "new_z", "shift", "std_x", "std_y", "std_z", "status"]
        )
        for name, position in result.positions.items():
            old = spec[name].position
            status = "undetermined" if name in result.undetermined else "calibrated"
            writer.writerow(
                [
                    name,
                    *(f"{x:.7g}" for x in old),
                    *(f"{x:.7g}" for x in position),
                    f"{np.linalg.norm(position - old):.6g}",
                    *(f"{s:.3g}" for s in result.position_std[name]),
                    status,
                ]
            )
        for name, value in result.values.items():
            old = float(model.initial_guess[7 + model.joint_names.index(name)])
            status = "undetermined" if name in result.undetermined else "calibrated"
            writer.writerow(
                [
                    name,
                    f"{old:.7g}",
                    "",
                    "",
                    f"{value:.7g}",
                    "",
                    "",
                    f"{abs(value - old):.6g}",
                    f"{result.value_std[name]:.3g}",
                    "",
                    "",
                    status,
                ]
            )
        vector = _camera_vector(camera)
        for name, value in result.intrinsics.items():  # the refined intrinsics, one row each
            old = float(vector[intrinsic_names(camera).index(name)])
            status = "undetermined" if name in result.camera_undetermined else "calibrated"
            writer.writerow([name, f"{old:.7g}", "", "", f"{value:.7g}", "", "", f"{abs(value - old):.6g}",
                             f"{result.intrinsics_std[name]:.3g}", "", "", status])  # fmt: skip
    written = [out / "calibrated.markers.yaml", out / "calibration.csv", out / "residuals.png"]
    if result.camera is not None:
        path = out / "calibrated.camera.yaml"
        opencv = camera_file is not None and _is_opencv_yaml(camera_file)
        path.write_text(camera_to_opencv_yaml(result.camera) if opencv else result.camera.to_ros_yaml())
        Camera.from_file(path)  # what was written reads back
        written.insert(1, path)
    _residual_figure(out / "residuals.png", result)
    say(
        f"vvstrack calibrate: {result.frames} frames, residual scale {result.sigma_px:.3f} px, "
        f"{result.iterations} iterations"
    )
    for name, position in result.positions.items():
        if name in result.undetermined:
            say(f"  {name}: {result.undetermined[name]}")
        else:
            shift = 1e3 * np.linalg.norm(position - spec[name].position)
            say(
                f"  {name}: moved {shift:.1f} mm to {np.round(position, 5).tolist()} "
                f"(one-sigma {np.round(1e3 * result.position_std[name], 2).tolist()} mm)"
            )
    for name, value in result.values.items():
        if name in result.undetermined:
            say(f"  {name}: {result.undetermined[name]}")
        else:
            say(f"  {name}: {value:.5f} (one-sigma {result.value_std[name]:.2g}); locked to it when tracking")
    vector = _camera_vector(camera)
    for name, value in result.intrinsics.items():
        if name in result.camera_undetermined:
            say(f"  {result.camera_undetermined[name]}")
        else:
            old = float(vector[intrinsic_names(camera).index(name)])
            say(f"  camera {name}: {value:.6g} (was {old:.6g}; one-sigma {result.intrinsics_std[name]:.2g})")
    for note in notes:
        say(note)
    before, after = np.median(result.residuals_before), np.median(result.residuals_after)
    say(f"  residuals: median {before:.3f} px before, {after:.3f} px after")
    say(f"  wrote {', '.join(str(path) for path in written)}")
    return result


def _is_opencv_yaml(path: Path) -> bool:
    """The camera file is OpenCV FileStorage YAML (the test of :meth:`Camera.from_file`)."""
    head = Path(path).read_text(encoding="utf-8", errors="replace")[:4096]
    return head.lstrip().startswith("%YAML:1.0") or "!!opencv-matrix" in head


def camera_to_opencv_yaml(camera: Camera) -> str:
    """The camera as an OpenCV FileStorage YAML text (``%YAML:1.0``, ``!!opencv-matrix``).

    Both ``cv2.FileStorage`` and :meth:`Camera.from_file` read it; ``intrinsics_std`` is written (an N x 1
    matrix, OpenCV's ``stdDeviationsIntrinsics`` shape) when the camera has one.
    """

    def matrix(name: str, values: Sequence[float], rows: int, cols: int) -> str:
        data = ", ".join(repr(float(x)) for x in values)
        return f"{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {data} ]\n"

    text = f"%YAML:1.0\n---\nimage_width: {camera.width}\nimage_height: {camera.height}\n"
    if camera.name:
        text += f'camera_name: "{camera.name}"\n'
    text += matrix("camera_matrix", camera.matrix.reshape(-1), 3, 3)
    text += f"distortion_model: {camera.distortion_model}\n"
    text += matrix("distortion_coefficients", camera.distortion, 1, len(camera.distortion))
    if camera.intrinsics_std is not None:
        std = [float(f"{x:.6g}") for x in camera.intrinsics_std]
        text += matrix("intrinsics_std", std, len(std), 1)
    return text


def _residual_figure(path: Path, result: CalibrationResult) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    top = max(
        float(np.percentile(result.residuals_before, 99.5)), float(np.percentile(result.residuals_after, 99.5)), 1e-3
    )
    bins = np.linspace(0.0, top, 60)
    ax.hist(np.clip(result.residuals_before, 0, top), bins=bins, alpha=0.6, label="tracked with the guessed file")
    ax.hist(np.clip(result.residuals_after, 0, top), bins=bins, alpha=0.6, label="after the adjustment")
    ax.set_xlabel("reprojection error [px]")
    ax.set_ylabel("detections")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title(
        f"{result.frames} frames; median {np.median(result.residuals_before):.2f} -> "
        f"{np.median(result.residuals_after):.2f} px",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
