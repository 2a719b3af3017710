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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, NamedTuple, Sequence, TextIO

import numpy as np
import pinocchio as pin

from ._fields import load_yaml_mapping
from .camera import Camera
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


class _Layout:
    """Index of the unknowns: per-frame tangent columns, and the shared (structure) parameters."""

    def __init__(self, model: ArticulatedModel, markers: Sequence[str], joints: Sequence[str]) -> None:
        self.model = model
        self.markers = list(markers)
        self.joints = list(joints)
        constant = [model.velocity_index[name] for name in joints]
        self.frame_columns = np.array([j for j in range(model.nv) if j not in constant], dtype=int)
        self.joint_columns = np.array(constant, dtype=int)
        self.size = 3 * len(self.markers) + len(self.joints)

    def marker_slice(self, k: int) -> slice:
        return slice(3 * k, 3 * k + 3)

    def joint_index(self, k: int) -> int:
        return 3 * len(self.markers) + k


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
):
    """One frame's residuals (m, 2) and their Jacobians on the frame's tangent (m, 2, nv) and the structure."""
    J = pin.computeJointJacobians(model.model, data, model.pinocchio_full(q_pin))
    joints = model._marker_joint[rows].tolist()
    local = model._marker_local[rows] + offsets[rows]
    R = np.array([data.oMi[j].rotation for j in joints])
    t = np.array([data.oMi[j].translation for j in joints])
    points = np.einsum("mij,mj->mi", R, local) + t
    pixels, dpix = camera.project_with_jacobian(points)
    point_jacobians = model.point_jacobians(J, rows, points).transpose(0, 2, 1)  # (m, nv, 3)
    A = np.einsum("mkc,mvc->mkv", dpix, point_jacobians)  # (m, 2, nv)
    structure = np.zeros((len(rows), 2, layout.size))
    for i, row in enumerate(rows):
        slot = marker_slot[row]
        if slot >= 0:
            structure[i, :, layout.marker_slice(slot)] = dpix[i] @ R[i]
    for k, column in enumerate(layout.joint_columns):
        structure[:, :, layout.joint_index(k)] = A[:, :, column]
    return pixels - measured, A, structure


def _cauchy_weights(norms: np.ndarray, scale: float) -> np.ndarray:
    return 1.0 / (1.0 + (norms / scale) ** 2)


def _cost(norms: np.ndarray, scale: float, prior_terms: float) -> float:
    return float(np.sum(np.log1p((norms / scale) ** 2)) * scale**2 / 2 + prior_terms)


def calibrate(
    model: ArticulatedModel,
    camera: Camera,
    frames: Sequence[tuple[float, Mapping[str, tuple[float, float]]]],
    source: Path,
) -> CalibrationResult:
    """Bundle adjustment of the calibrated markers and virtual joints over a recording's named detections.

    Args:
        model: the model from the markers file (``calibrate: true`` flags, guessed positions).
        camera: the camera.
        frames: (t, marker name -> (u, v)) per frame.
        source: the markers file (named in errors).

    Raises:
        InputError: nothing is marked calibrate, the fixed markers do not define the gauge, or the
            recording has fewer than :data:`MIN_FRAMES` frames with an estimate.
    """
    markers = [m.name for m in model.markers if m.calibrate]
    joints = [j.name for j in model.virtual_joints if j.calibrate]
    if not markers and not joints:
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
    undetermined: dict[str, str] = {}
    for _ in range(3):  # again without the parameters a pass finds undetermined
        active_markers = [n for n in markers if n not in undetermined]
        active_joints = [n for n in joints if n not in undetermined]
        kept = [{n: uv for n, uv in named.items() if n not in undetermined} for named in observed]
        result = _adjust(model, camera, states, kept, _Layout(model, active_markers, active_joints), values)
        reasons = _undetermined(model, result, active_markers, active_joints, states, observed)
        if not reasons:
            break
        undetermined.update(reasons)
    positions = {name: guesses[name].copy() for name in markers}
    position_std = {name: np.full(3, np.nan) for name in markers}
    joint_values = dict(values)
    joint_std = {name: math.nan for name in joints}
    for name in markers:
        if name in result.positions:
            positions[name] = result.positions[name]
            position_std[name] = result.position_std[name]
    for name in joints:
        if name in result.values:
            joint_values[name] = result.values[name]
            joint_std[name] = result.value_std[name]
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
    )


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
    """The unknowns of a pass: every frame's ``q_pin``, the calibrated markers' offsets, the constant joints."""

    qs: list[np.ndarray]
    offsets: np.ndarray  # (p, 3) offset of each marker in its parent joint frame from the file's place
    values: np.ndarray  # (len(layout.joints),)


class _Adjustment:
    """One pass of the bundle adjustment: the named detections, the unknowns' layout and the priors."""

    def __init__(self, model: ArticulatedModel, camera: Camera, observed: list, layout: _Layout) -> None:
        self.model, self.camera, self.layout = model, camera, layout
        self.data = model.model.createData()
        self.slot = np.full(len(model.markers), -1)  # per marker, its place among the calibrated ones
        for k, name in enumerate(layout.markers):
            self.slot[model.marker_index[name]] = k
        self.rows, self.measured = [], []
        for named in observed:
            rows = np.array(sorted(model.marker_index[n] for n in named if n in model.marker_index), dtype=int)
            self.rows.append(rows)
            self.measured.append(np.array([named[model.marker_names[r]] for r in rows], dtype=float))
        self.priors = np.zeros(layout.size)  # information of each structure parameter's prior [1/m^2]
        for k, name in enumerate(layout.markers):
            std = model.markers[model.marker_index[name]].prior_std
            self.priors[layout.marker_slice(k)] = 0.0 if std is None else 1.0 / std**2
        self._joint_q = [model._idx_q[model.joint_names.index(name)] for name in layout.joints]

    def structure(self, unknowns: _Unknowns) -> np.ndarray:
        """The shared parameters as one vector: the calibrated markers' offsets, then the joints' values."""
        offsets = [unknowns.offsets[self.model.marker_index[name]] for name in self.layout.markers]
        return np.concatenate([*offsets, unknowns.values]) if self.layout.size else np.zeros(0)

    def systems(self, unknowns: _Unknowns) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per frame: residuals (m, 2), their Jacobians on the frame's tangent and on the structure."""
        for q, rows, measured in zip(unknowns.qs, self.rows, self.measured):
            q = q.copy()
            q[self._joint_q] = unknowns.values
            yield _frame_system(self.model, self.camera, self.data, q, unknowns.offsets, rows, measured, self.layout,
                                self.slot)  # fmt: skip

    def norms(self, unknowns: _Unknowns) -> np.ndarray:
        """Every detection's reprojection error [px]."""
        return np.concatenate([np.linalg.norm(e, axis=1) for e, _, _ in self.systems(unknowns)])

    def cost(self, unknowns: _Unknowns, sigma: float) -> float:
        """Cauchy's cost at 2.5 sigma plus the priors' [px^2]."""
        x = self.structure(unknowns)
        return _cost(self.norms(unknowns), _CAUCHY * sigma, float(np.sum(self.priors * x**2)) * sigma**2 / 2)

    def normal_equations(self, unknowns: _Unknowns, scale: float) -> tuple[list, np.ndarray, np.ndarray]:
        """Reweighted normal equations: per frame (U, W, b), and the structure's own block S and gradient g."""
        layout = self.layout
        S, g, blocks = np.zeros((layout.size, layout.size)), np.zeros(layout.size), []
        for e, A, K in self.systems(unknowns):
            w = np.repeat(_cauchy_weights(np.linalg.norm(e, axis=1), scale), 2)
            Jf = A[:, :, layout.frame_columns].reshape(-1, len(layout.frame_columns))
            Kf = K.reshape(len(e) * 2, layout.size)
            ef = e.reshape(-1)
            blocks.append((Jf.T @ (w[:, None] * Jf), Jf.T @ (w[:, None] * Kf), Jf.T @ (w * ef)))
            S += Kf.T @ (w[:, None] * Kf)
            g += Kf.T @ (w * ef)
        return blocks, S, g

    def information(self, unknowns: _Unknowns, scale: float) -> np.ndarray:
        """The structure's information from the detections alone, the frames eliminated (Schur complement)."""
        blocks, S, _ = self.normal_equations(unknowns, scale)
        for U, W, _ in blocks:
            S = S - W.T @ _safe_inverse(U) @ W
        return S

    def levenberg_marquardt(self, unknowns: _Unknowns, sigma: float) -> tuple[_Unknowns, int]:
        """Levenberg-Marquardt at a fixed robust scale; each step eliminates the frames (one small solve each)."""
        model, layout, scale = self.model, self.layout, _CAUCHY * sigma
        cost = self.cost(unknowns, sigma)
        damping, iterations = 1e-3, 0
        for iterations in range(1, 101):  # noqa: B007 (returned)
            blocks, S, g = self.normal_equations(unknowns, scale)
            g = g + self.priors * self.structure(unknowns) * sigma**2
            S = S + np.diag(self.priors) * sigma**2
            reduced = [np.linalg.inv(U + damping * np.diag(np.diag(U)) + 1e-12 * np.eye(len(U))) for U, _, _ in blocks]
            schur, rhs = S + damping * np.diag(np.diag(S)) + 1e-12 * np.eye(layout.size), g.copy()
            for (_, W, b), Ui in zip(blocks, reduced):
                schur -= W.T @ Ui @ W
                rhs -= W.T @ Ui @ b
            step = -np.linalg.solve(schur, rhs) if layout.size else np.zeros(0)
            qs = []
            for q, (_, W, b), Ui in zip(unknowns.qs, blocks, reduced):
                v = np.zeros(model.nv)
                v[layout.frame_columns] = -Ui @ (b + W @ step)
                qs.append(model.clip_pinocchio(model.integrate_pinocchio(q, v)))
            offsets = unknowns.offsets.copy()
            for k, name in enumerate(layout.markers):
                offsets[model.marker_index[name]] += step[layout.marker_slice(k)]
            values = unknowns.values + step[3 * len(layout.markers) :]
            for k, name in enumerate(layout.joints):
                values[k] = min(max(values[k], model.joint_limits[name][0]), model.joint_limits[name][1])
            trial = _Unknowns(qs, offsets, values)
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
    data_covariance: np.ndarray  # of the structure, from the detections alone [m^2, rad^2]
    layout: _Layout
    sigma: float
    after: np.ndarray
    iterations: int


def _adjust(model: ArticulatedModel, camera: Camera, states: list, observed: list, layout: _Layout,
            values: Mapping[str, float]) -> _Pass:  # fmt: skip
    """One bundle adjustment: rounds of robust scale and Levenberg-Marquardt, then the marginal sigmas."""
    problem = _Adjustment(model, camera, observed, layout)
    unknowns = _Unknowns(
        [model.pinocchio_from_configuration(state.q) for state in states],
        np.zeros((len(model.markers), 3)),
        np.array([values[name] for name in layout.joints], dtype=float),
    )
    norms, iterations = problem.norms(unknowns), 0
    for round_ in range(5):  # the robust scale from the residuals, then the fit at that scale, again
        # the median of 2-D Gaussian residual norms is sigma sqrt(2 ln 2); the first round, from a start whose
        # fixed markers fit exactly, is held at 1 px or more so that the guessed markers still pull
        sigma = max(float(np.median(norms)) / math.sqrt(2 * math.log(2)), 1.0 if round_ == 0 else 0.02)
        unknowns, iterations = problem.levenberg_marquardt(unknowns, sigma)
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
    information = problem.information(unknowns, scale)  # Cauchy weights at the solution, no damping
    covariance = np.linalg.pinv(information + np.diag(problem.priors) * sigma**2) * sigma**2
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
    return _Pass(positions, position_std, values_out, value_std, _safe_inverse(information) * sigma**2, layout,
                 sigma, norms, iterations)  # fmt: skip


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
            f"(one-sigma {1e3 * worst:.1f} mm from the recording alone; {', '.join(why)}): {advice}; "
            "left at its guess"
        )
    for k, name in enumerate(layout.joints):
        std = math.sqrt(max(covariance[layout.joint_index(k), layout.joint_index(k)], 0.0))
        limit = UNDETERMINED_M if model.joint_types[name] == "prismatic" else UNDETERMINED_RAD
        if std > limit:
            reasons[name] = (
                f"undetermined (one-sigma {std:.3g} from the recording alone): no fixed marker moved with it "
                "enough; left at its guess"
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
) -> CalibrationResult:
    """Calibrate, then write ``calibrated.markers.yaml``, ``calibration.csv`` and ``residuals.png``."""
    say = (lambda text: print(text, file=stream)) if stream is not None else (lambda text: None)
    model = ArticulatedModel.from_markers_file(markers)
    result = calibrate(model, camera, frames, markers)
    data = load_yaml_mapping(markers)
    document = dict(data)
    items = []
    for item in data["markers"]:
        item = dict(item)
        name = str(item.get("name"))
        if name in result.positions and name not in result.undetermined:
            item["xyz"] = [round(float(x), 7) for x in result.positions[name]]
            item["std"] = [float(f"{s:.3g}") for s in result.position_std[name]]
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
    before, after = np.median(result.residuals_before), np.median(result.residuals_after)
    say(f"  residuals: median {before:.3f} px before, {after:.3f} px after")
    say(f"  wrote {out / 'calibrated.markers.yaml'}, {out / 'calibration.csv'}, {out / 'residuals.png'}")
    return result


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
