"""The estimator: detected marker centres of one frame in, the object's configuration out.

Two modes share the same error and articulation matrix (:mod:`vvstrack.estimate.problem`):

- ``converge`` (default): Levenberg-Marquardt to a tolerance every frame, warm-started from the last
  estimate (:mod:`vvstrack.estimate.solve`);
- ``paper``: one step of the paper's VVS law per frame (eq. 5, 6; :mod:`vvstrack.estimate.vvs`).

Both start with a converged solve (first frame, and after the estimate was lost) from the initial guess
and from PnP solutions of the base markers, so a bad initial guess cannot make them diverge; set
``startup=False`` to run the paper's law from the initial guess as the paper does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ..camera import Camera
from ..exceptions import InputError
from ..model import ArticulatedModel
from .bounds import camera_frame_pose_covariance, covariance_from_jacobian
from .gain import AdaptiveGain
from .problem import Problem, Reprojection, compute_reprojection
from .solve import in_front, solve_least_squares
from .vvs import integrate_trapezoid, vvs_velocity

#: Statuses an estimate can have (``ambiguous`` comes from the Tracker: two namings of the rings fit).
STATUSES = ("ok", "degraded", "lost", "ambiguous")


@dataclass(frozen=True)
class State:
    """The estimate after one frame.

    Attributes:
        t: timestamp of the frame [s].
        status: ``ok``; ``degraded`` (fewer constraints than needed for a checked estimate: a joint is
            unobserved, no redundant measurement, a rank-deficient A, or a large error); ``lost`` (no
            estimate this frame: fewer than 3 markers, or the solve did not fit the detections).
        q: (7 + n,) configuration (x, y, z, qx, qy, qz, qw, joints...) [m, -, rad or m]; when lost, the
            last estimate (or the initial guess), not a measurement of this frame. The
            :class:`vvstrack.Tracker` adds ``ambiguous``: the rings could be named in two ways that fit
            equally well, so no estimate is given (q as for ``lost``).
        error_px: RMS reprojection error of the visible markers [px] (NaN when lost).
        error_norm: ``||e||``, the norm of the stacked VVS error [px] (NaN when lost).
        covariance: (6 + n, 6 + n) tangent-space covariance ``sigma^2 (A^T A)^-1`` (base twist in F_o,
            then joints); zero rows for locked joints, infinite variance for unobserved ones.
        residuals: marker name -> (du, dv) = projected - detected [px], visible markers only.
        unobserved: joints no visible marker depends on (kept at their last value).
        iterations: linear solves done this frame.
        velocity: (6 + n,) tangent velocity estimate [m/s, rad/s] (paper mode: v_k of eq. 5).
        joint_names: names of ``q[7:]``.
    """

    t: float
    status: str
    q: np.ndarray
    error_px: float
    error_norm: float
    covariance: np.ndarray
    residuals: dict[str, tuple[float, float]] = field(default_factory=dict)
    unobserved: tuple[str, ...] = ()
    iterations: int = 0
    velocity: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()

    @property
    def position(self) -> np.ndarray:
        """(3,) origin of F_o in F_c [m]."""
        return self.q[:3]

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) orientation of F_o in F_c, ``(x, y, z, w)``."""
        return self.q[3:7]

    @property
    def joints(self) -> dict[str, float]:
        """Joint name -> value [m] or [rad]."""
        return {name: float(value) for name, value in zip(self.joint_names, self.q[7:])}

    @property
    def n_markers(self) -> int:
        """Number of markers used this frame."""
        return len(self.residuals)

    @property
    def pose_covariance_camera(self) -> np.ndarray:
        """(6, 6) covariance of (position, rotation vector) in F_c, ROS PoseWithCovariance order."""
        return camera_frame_pose_covariance(self.quaternion, self.covariance)

    @property
    def standard_deviations(self) -> dict[str, float]:
        """One-sigma of x, y, z, rx, ry, rz in F_c [m, rad] and of each joint."""
        pose = np.sqrt(np.maximum(np.diag(self.pose_covariance_camera), 0.0))
        names = ("x", "y", "z", "rx", "ry", "rz")
        deviations = {name: float(value) for name, value in zip(names, pose)}
        joints = np.sqrt(np.maximum(np.diag(self.covariance)[6:], 0.0))
        deviations.update({name: float(value) for name, value in zip(self.joint_names, joints)})
        return deviations


class Estimator:
    """Configuration of an articulated object from its markers' image centres, frame after frame.

    Args:
        model: the articulated model.
        camera: the calibrated camera.
        mode: ``converge`` or ``paper``.
        gain: adaptive gain of paper mode (default: the paper's lambda_max 5, lambda_min 2).
        feedforward: add the paper's anticipatory term ``A^+ sdot*`` (paper mode), with ``sdot*`` from
            each marker's last two detections.
        initial_guess: user configuration (7 + n,) to start from (default: the model's).
        locked_joints: joint name -> known value (e.g. from an encoder); not estimated, update them with
            ``update(..., joints=...)``.
        startup: start (and restart after loss) with a converged solve.
        pixel_sigma: detector noise per coordinate [px], scales the covariance.
        period: sampling time [s] assumed for the first frame of paper mode without start-up.
        max_error_px: above this RMS error an estimate is ``degraded`` [px].
        lost_error_px: a converged solve ending above this RMS error is ``lost`` [px].
        max_iterations: per frame, converged mode.
        tolerance_px: converged mode stops when a step moves no marker by more than this [px].
        min_depth: markers are kept at least this far in front of the camera [m].

    Raises:
        InputError: unknown mode, joint name, or a bad initial guess.
    """

    def __init__(
        self,
        model: ArticulatedModel,
        camera: Camera,
        mode: str = "converge",
        *,
        gain: AdaptiveGain | None = None,
        feedforward: bool = False,
        initial_guess: npt.ArrayLike | None = None,
        locked_joints: Mapping[str, float] | None = None,
        startup: bool = True,
        pixel_sigma: float = 1.0,
        period: float = 1.0 / 30.0,
        max_error_px: float = 5.0,
        lost_error_px: float = 10.0,
        max_iterations: int = 30,
        tolerance_px: float = 1e-2,
        min_depth: float = 0.01,
    ) -> None:
        if mode not in ("converge", "paper"):
            raise InputError("argument", "mode", f"must be 'converge' or 'paper', got {mode!r}")
        self.model = model
        self.camera = camera
        self.mode = mode
        self.gain = gain or AdaptiveGain()
        self.feedforward = feedforward
        self.startup = startup
        self.pixel_sigma = float(pixel_sigma)
        self.period = float(period)
        self.max_error_px = float(max_error_px)
        self.lost_error_px = float(lost_error_px)
        self.max_iterations = int(max_iterations)
        self.tolerance_px = float(tolerance_px)
        self.min_depth = float(min_depth)
        guess = model.initial_guess if initial_guess is None else model.check_configuration(initial_guess)
        self.initial_guess = model.clip_to_limits(guess)
        self._locked = np.zeros(model.nv, dtype=bool)
        self._locked_values: dict[str, float] = {}
        for name, value in (locked_joints or {}).items():
            self._check_joint(name)
            self._locked[model.velocity_index[name]] = True
            self._locked_values[name] = float(value)
        self._base_points = self._base_points_in_base_frame()
        self.reset()

    # -- public -------------------------------------------------------------------------------------

    def reset(self, q: npt.ArrayLike | None = None) -> None:
        """Forget the history; the next update starts again (from ``q`` if given)."""
        if q is not None:
            self.initial_guess = self.model.clip_to_limits(self.model.check_configuration(q))
        self._current: Reprojection = self._evaluate(self._with_locked(self._pin(self.initial_guess)))
        self._needs_start = True
        self._has_estimate = False
        self._last_t: float | None = None
        self._velocity = np.zeros(self.model.nv)
        self._base_velocity = np.zeros(3)
        self._last_measured: np.ndarray | None = None
        self.state: State | None = None

    def update(
        self,
        detections: Mapping[str, npt.ArrayLike] | npt.ArrayLike,
        t: float,
        *,
        joints: Mapping[str, float] | None = None,
    ) -> State:
        """Estimate the configuration from one frame's detections.

        Args:
            detections: marker name -> (u, v) [px], or a (p, 2) array in model marker order with NaN
                rows for markers not seen.
            t: the frame's timestamp [s], increasing.
            joints: new values of locked joints (encoder readings).

        Raises:
            InputError: unknown marker or joint name, bad array shape, or a timestamp that does not
                increase.
        """
        t = float(t)
        if not math.isfinite(t):
            raise InputError("argument", "t", f"timestamp must be finite, got {t}")
        if self._last_t is not None and t <= self._last_t:
            raise InputError("argument", "t", f"timestamps must increase: {t} after {self._last_t}")
        measured = self._measurement_array(detections)
        for name in joints or {}:
            self._check_joint(name)
            if not self._locked[self.model.velocity_index[name]]:
                raise InputError("argument", f"joints.{name}", "only locked joints take values from outside")
        self._locked_values.update({name: float(value) for name, value in (joints or {}).items()})
        Ts = self.period if self._last_t is None else t - self._last_t
        self._last_t = t
        visible = np.all(np.isfinite(measured), axis=1)
        if self._locked_values:
            self._current = self._evaluate(self._with_locked(self._current.q_pin.copy()))

        if visible.sum() < 3:
            return self._lost(t, measured)
        observed = self.model.marker_support[visible].any(axis=0)
        problem = Problem(measured, visible, observed & ~self._locked)
        iterations = 0
        velocity = None
        previous_q = self._current.q_pin
        if self._needs_start and (self.startup or self.mode == "converge"):
            solution = self._start(problem)
            if solution is None:
                return self._lost(t, measured)
            self._current, iterations = solution
            self._velocity[:] = 0.0
            self._base_velocity[:] = 0.0
        elif self.mode == "converge":
            solution = solve_least_squares(
                self.model,
                self._evaluate,
                problem,
                self._current,
                max_iterations=self.max_iterations,
                tolerance_px=self.tolerance_px,
                min_depth=self.min_depth,
            )
            self._current, iterations = solution.reprojection, solution.iterations
            if self._rms(problem, self._current) > self.lost_error_px:
                self._needs_start = True
                return self._lost(t, measured)
            if self._has_estimate:
                velocity = pin.difference(self.model.model, previous_q, self._current.q_pin) / Ts
        else:
            velocity = self._paper_step(problem, Ts)
            iterations = 1
        self._needs_start = False
        self._has_estimate = True
        self._last_measured = measured
        self.state = self._make_state(t, problem, iterations, velocity)
        return self.state

    # -- steps --------------------------------------------------------------------------------------

    def _start(self, problem: Problem) -> tuple[Reprojection, int] | None:
        """Converged solves from the initial guess, the last estimate and PnP poses; keep the best."""
        candidates = [self._with_locked(self._pin(self.initial_guess))]
        if self._has_estimate:
            candidates.append(self._current.q_pin.copy())
        candidates += self._pnp_candidates(problem)
        best = None
        iterations = 0
        for q_pin in candidates:
            start = self._evaluate(q_pin)
            if not in_front(start, self.min_depth):
                continue
            solution = solve_least_squares(
                self.model,
                self._evaluate,
                problem,
                start,
                max_iterations=max(self.max_iterations, 50),
                tolerance_px=self.tolerance_px,
                min_depth=self.min_depth,
            )
            iterations += solution.iterations
            if best is None or solution.cost < best.cost:
                best = solution
        if best is None or self._rms(problem, best.reprojection) > self.lost_error_px:
            return None
        return best.reprojection, iterations

    def _paper_step(self, problem: Problem, Ts: float) -> np.ndarray:
        """One update of the VVS law (eq. 5) integrated with eq. 6."""
        e = problem.error(self._current)
        A = problem.jacobian(self._current)
        feedforward = None
        if self.feedforward and self._last_measured is not None:
            rate = (problem.measured - self._last_measured) / Ts
            feedforward = np.nan_to_num(rate[problem.visible]).reshape(-1)
        velocity = np.zeros(self.model.nv)
        velocity[problem.active] = vvs_velocity(A, e, self.gain(float(np.linalg.norm(e))), feedforward)
        scale = 1.0
        for _ in range(12):  # shorten the step until every marker stays in front of the camera
            step = integrate_trapezoid(
                self.model, self._current.q_pin, scale * velocity, self._velocity, self._base_velocity, Ts
            )
            candidate = self._evaluate(self.model._clip_pin(step.q_pin))
            if in_front(candidate, self.min_depth):
                self._current = candidate
                self._velocity = step.velocity
                self._base_velocity = step.base_velocity
                break
            scale *= 0.5
        return self._velocity.copy()

    def _lost(self, t: float, measured: np.ndarray) -> State:
        self._needs_start = True
        self._velocity[:] = 0.0
        self._base_velocity[:] = 0.0
        self._last_measured = None
        covariance = np.diag(np.full(self.model.nv, np.inf))
        self.state = State(
            t=t,
            status="lost",
            q=self._user(self._current.q_pin),
            error_px=math.nan,
            error_norm=math.nan,
            covariance=covariance,
            joint_names=self.model.joint_names,
        )
        return self.state

    def _make_state(self, t: float, problem: Problem, iterations: int, velocity: np.ndarray | None) -> State:
        model = self.model
        e = problem.error(self._current)
        A = problem.jacobian(self._current)
        covariance, full_rank = covariance_from_jacobian(A, problem.active, self.pixel_sigma)
        unobserved_mask = ~problem.active & ~self._locked
        unobserved: tuple[str, ...] = ()
        if unobserved_mask.any():
            covariance[unobserved_mask, unobserved_mask] = np.inf
            unobserved = tuple(n for n in model.joint_names if unobserved_mask[model.velocity_index[n]])
        residual_rows = e.reshape(-1, 2)
        visible_names = [name for name, seen in zip(model.marker_names, problem.visible) if seen]
        residuals = dict(zip(visible_names, map(tuple, residual_rows.tolist())))
        squared_norm = float(e @ e)
        error_px = math.sqrt(squared_norm / len(visible_names))
        redundant = A.shape[0] > A.shape[1]
        degraded = bool(unobserved) or not full_rank or not redundant or error_px > self.max_error_px
        return State(
            t=t,
            status="degraded" if degraded else "ok",
            q=self._user(self._current.q_pin),
            error_px=error_px,
            error_norm=math.sqrt(squared_norm),
            covariance=covariance,
            residuals=residuals,
            unobserved=unobserved,
            iterations=iterations,
            velocity=velocity,
            joint_names=model.joint_names,
        )

    # -- helpers ------------------------------------------------------------------------------------

    def _evaluate(self, q_pin: np.ndarray) -> Reprojection:
        return compute_reprojection(self.model, self.camera, q_pin)

    def _pin(self, q: np.ndarray) -> np.ndarray:
        return self.model.pinocchio_from_configuration(q)

    def _user(self, q_pin: np.ndarray) -> np.ndarray:
        q = self.model.configuration_from_pinocchio(q_pin)
        q.flags.writeable = False
        return q

    def _rms(self, problem: Problem, reprojection: Reprojection) -> float:
        e = problem.error(reprojection).reshape(-1, 2)
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))

    def _check_joint(self, name: str) -> None:
        if name not in self.model.joint_names:
            raise InputError("argument", f"joints.{name}", f"no such joint (joints: {list(self.model.joint_names)})")

    def _with_locked(self, q_pin: np.ndarray) -> np.ndarray:
        if not self._locked_values:
            return q_pin
        q = self.model.configuration_from_pinocchio(q_pin)
        for name, value in self._locked_values.items():
            q[7 + self.model.joint_names.index(name)] = value
        return self._pin(q)

    def _measurement_array(self, detections: Mapping[str, npt.ArrayLike] | npt.ArrayLike) -> np.ndarray:
        p = len(self.model.marker_names)
        if isinstance(detections, Mapping):
            measured = np.full((p, 2), np.nan)
            for name, uv in detections.items():
                if name not in self.model.marker_index:
                    raise InputError(
                        "argument", "detections", f"unknown marker {name!r} (markers: {list(self.model.marker_names)})"
                    )
                measured[self.model.marker_index[name]] = np.asarray(uv, dtype=float).reshape(2)
        else:
            measured = np.array(detections, dtype=float)
            if measured.shape != (p, 2):
                raise InputError("argument", "detections", f"expected shape ({p}, 2), got {measured.shape}")
        measured[~np.all(np.isfinite(measured), axis=1)] = np.nan
        return measured

    def _base_points_in_base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Indices and F_o coordinates (at the initial guess's joints) of the base markers."""
        positions = self.model.marker_positions(self.model.at_base_origin(self.initial_guess))
        rows = np.array([self.model.marker_index[n] for n in self.model.markers_on_link_of_root()], dtype=int)
        return rows, positions[rows] if rows.size else np.zeros((0, 3))

    def _pnp_candidates(self, problem: Problem) -> list[np.ndarray]:
        """Base poses from OpenCV's PnP on the visible base markers (both planar solutions)."""
        import cv2

        rows, points = self._base_points
        seen = problem.visible[rows] if rows.size else np.zeros(0, dtype=bool)
        if seen.sum() < 4:
            return []
        object_points = points[seen]
        normalised = self.camera.normalised(problem.measured[rows[seen]]).reshape(-1, 1, 2)
        centred = object_points - object_points.mean(axis=0)
        planar = np.linalg.svd(centred, compute_uv=False)[-1] < 1e-6
        method = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(object_points, normalised, np.eye(3), None, flags=method)
        except cv2.error:
            return []
        candidates = []
        for rvec, tvec in zip(rvecs, tvecs):
            q = self.initial_guess.copy()
            q[:3] = np.asarray(tvec).reshape(3)
            quaternion = pin.Quaternion(cv2.Rodrigues(np.asarray(rvec))[0])
            quaternion.normalize()
            q[3:7] = quaternion.coeffs()
            candidates.append(self._with_locked(self._pin(q)))
        return candidates
