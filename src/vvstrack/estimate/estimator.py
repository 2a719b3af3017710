"""The estimator: detected marker centres of one frame in, the object's configuration out.

The modes share the same error and articulation matrix (:mod:`vvstrack.estimate.problem`):

- ``converge`` (default): Levenberg-Marquardt to a tolerance every frame, warm-started from the last
  estimate (:mod:`vvstrack.estimate.solve`);
- ``paper``: one step of the paper's VVS law per frame (eq. 5, 6; :mod:`vvstrack.estimate.vvs`);
- ``filter``: the converged per-frame fit (warm-started from the prediction) as the measurement of a
  constant-velocity Kalman filter of configuration and velocity (:mod:`vvstrack.estimate.filter`): the
  estimate is causal, smoother than the fit and not late, it carries the velocity and its covariance,
  it predicts through frames without a fit (``degraded``, "predicted: ...") and re-initialises from the
  fit on a jump the motion model does not explain (innovation test);
- ``smooth``: ``filter`` online, and :meth:`Estimator.smooth` gives the Rauch-Tung-Striebel smoothed
  estimates of the whole pass afterwards (offline).

The model's declared uncertainty (``State.model_covariance``) is the same error in every frame: the
filter fuses the pixel noise's part of each fit's covariance only and adds the model's part back to the
published covariance, so it never drops below that floor.

Both start with a converged solve (first frame, and after the estimate was lost) from the initial guess,
the last estimate and PnP solutions of the base markers, so a bad initial guess cannot make them
diverge; set ``startup=False`` to run the paper's law from the initial guess as the paper does.

**Trust** (converged mode). A frame's least-squares fit is tested against the pixel noise (chi-square
of the whole residual and of each marker, :mod:`vvstrack.estimate.checks`). When it fails, a robust
fit (Cauchy M-estimator, iteratively reweighted) from the warm start finds the markers that do not
belong; they are rejected, the rest is fitted again by least squares (so the estimate and its
covariance are those of the inlier set) and tested again, dropping the worst marker while the test
fails. ``ok`` means: a redundant inlier set that passes the test, every estimated joint observed, a
unique choice of rejected markers, no jump of many sigma from the last frame with a marginal fit, and a
plausible solution (rings of a detectable size). Anything less is ``degraded`` with its reasons, or
``lost``. Paper mode weights its law robustly (Comport et al. 2006); its estimate lags by design, so
its status uses the error threshold instead of the chi-square test.
"""

from __future__ import annotations

import math
from collections import deque
from types import MappingProxyType
from typing import Iterator, Mapping, NamedTuple, Sequence

import numpy as np
import numpy.typing as npt

from .. import _core
from ..camera import Camera
from ..exceptions import InputError
from ..model import BASE_PARAMETERS, ArticulatedModel
from ..rotations import matrix_from_quaternion_xyzw
from ..status import Status
from ..threads import single_blas_thread
from .bounds import camera_frame_pose_covariance
from .checks import chi_square_quantile, mahalanobis_squared, residuals_consistent
from .filter import ConstantVelocityFilter, FilterStep, Prior, rts_smooth
from .gain import AdaptiveGain
from .noise import NoiseScale
from .pnp import pnp_poses
from .problem import Problem, Reprojection, Summary, compute_reprojection, core_solver, frame_settings, new_tuple
from .robust import CauchyLoss, RobustLoss
from .solve import CORE_LOSSES, CORE_STATUSES, Solution, SolverStatus, in_front, solve_least_squares
from .vvs import vvs_step


class MarkerResiduals(Mapping[str, tuple[float, float]]):
    """Marker name -> (du, dv) = projected - detected [px] of the markers a frame measured (read-only).

    A view of the core's (p, 2) residuals: a frame builds it without making p tuples (a State is built
    for every frame of a control loop); an entry is made when it is read.
    """

    __slots__ = ("_index", "_names", "_values", "_count")

    def __init__(self, names: tuple[str, ...], index: Mapping[str, int], values: np.ndarray, count: int) -> None:
        self._names, self._index, self._values, self._count = names, index, values, count

    def __getitem__(self, name: str) -> tuple[float, float]:
        du, dv = self._values[self._index[name]].tolist()
        if du != du:  # NaN: not measured this frame
            raise KeyError(name)
        return du, dv

    def __iter__(self) -> Iterator[str]:
        return (name for name, (du, _) in zip(self._names, self._values.tolist()) if du == du)

    def __len__(self) -> int:
        return self._count

    def __repr__(self) -> str:
        return repr(dict(self))


class State(NamedTuple):
    """The estimate after one frame (immutable; ``state._replace(...)`` makes a changed copy).

    A named tuple rather than a frozen dataclass: it is built for every frame of a control loop, and a
    frozen dataclass costs about 2 us more to construct (each field set through ``object.__setattr__``).

    Attributes:
        t: timestamp of the frame [s].
        status: :class:`~vvstrack.Status`: ``ok`` (checked), ``degraded`` (an estimate that is not a
            checked one, see :attr:`reasons`), ``lost`` (no estimate this frame) or, from the
            :class:`vvstrack.Tracker`, ``ambiguous`` (two namings of the rings fit as well).
        q: (7 + n,) configuration (x, y, z, qx, qy, qz, qw, joints...) [m, -, rad or m]; when lost or
            ambiguous, the last estimate (or the initial guess), not a measurement of this frame.
        error_px: RMS reprojection error of the inlier markers [px] (NaN when lost).
        error_norm: ``||e||``, the norm of the stacked VVS error of the inliers [px] (NaN when lost).
        covariance: (6 + n, 6 + n) tangent-space covariance of the estimate (base twist in F_o, then
            joints): the pixel noise's ``sigma^2 (A^T A)^-1`` of the inlier set plus what the declared
            uncertainty of the camera's intrinsics and of the markers' positions gives (first order, see
            :class:`~vvstrack.estimate.problem.Summary`); zero rows for locked joints, infinite variance
            for unobserved ones.
        residuals: marker name -> (du, dv) = projected - detected [px], every named marker (rejected
            ones included).
        rejected: names of the markers left out as inconsistent with the others.
        unobserved: joints no inlier marker depends on (kept at their last value).
        unchecked: parameters (``x``, ..., ``rz`` of the base, joints) that the rings fixing them fix
            exactly, so no residual would show them wrong (a two-axis wrist seen through one ring has two
            solutions); the status is ``degraded``.
        reasons: why the status is not ``ok`` (empty when it is).
        iterations: linear solves done this frame.
        velocity: (6 + n,) tangent velocity estimate [m/s, rad/s] (paper mode: v_k of eq. 5).
        joint_names: names of ``q[7:]``.
        chi2: ``||e||^2 / sigma^2`` of the inliers (NaN when lost).
        dof: redundancy ``2 m - k`` of the inlier set.
        noise_px: the pixel noise sigma the tests and the covariance used [px].
        model_covariance: (6 + n, 6 + n) the part of :attr:`covariance` that the declared uncertainty of
            the camera's intrinsics and of the markers' positions gives: the same error in every frame, a
            floor that no averaging over frames removes (None when lost).
        velocity_covariance: (6 + n, 6 + n) covariance of :attr:`velocity` (filter and smooth modes;
            None in converge and paper modes, whose velocity is a difference of fits or the law's
            command, not an estimate with an uncertainty).
    """

    t: float
    status: Status
    q: np.ndarray
    error_px: float
    error_norm: float
    covariance: np.ndarray
    residuals: Mapping[str, tuple[float, float]] = MappingProxyType({})
    rejected: tuple[str, ...] = ()
    unobserved: tuple[str, ...] = ()
    unchecked: tuple[str, ...] = ()
    reasons: tuple[str, ...] = ()
    iterations: int = 0
    velocity: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    chi2: float = math.nan
    dof: int = 0
    noise_px: float = math.nan
    model_covariance: np.ndarray | None = None
    velocity_covariance: np.ndarray | None = None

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
        """Number of markers used this frame (the inliers)."""
        return len(self.residuals) - len(self.rejected)

    @property
    def n_rejected(self) -> int:
        """Number of named markers rejected this frame."""
        return len(self.rejected)

    @property
    def pose_covariance_camera(self) -> np.ndarray:
        """(6, 6) covariance of (position, rotation vector) in F_c, ROS PoseWithCovariance order."""
        return camera_frame_pose_covariance(self.quaternion, self.covariance)

    @property
    def standard_deviations(self) -> dict[str, float]:
        """One-sigma of x, y, z, rx, ry, rz in F_c [m, rad] and of each joint."""
        pose = np.sqrt(np.maximum(np.diag(self.pose_covariance_camera), 0.0))
        deviations = {name: float(value) for name, value in zip(BASE_PARAMETERS, pose)}
        joints = np.sqrt(np.maximum(np.diag(self.covariance)[6:], 0.0))
        deviations.update({name: float(value) for name, value in zip(self.joint_names, joints)})
        return deviations

    @property
    def velocity_camera(self) -> np.ndarray | None:
        """(6,) velocity of F_o's origin in F_c [m/s], then F_o's angular velocity in F_c [rad/s] (None: no estimate).

        ``(R v, R w)`` of the base twist ``(v, w)`` in F_o, R the orientation of F_o in F_c.
        """
        if self.velocity_covariance is None or self.velocity is None:
            return None
        R = matrix_from_quaternion_xyzw(self.quaternion)
        return np.concatenate([R @ self.velocity[:3], R @ self.velocity[3:6]])

    @property
    def velocity_standard_deviations(self) -> dict[str, float] | None:
        """One-sigma of vx, vy, vz [m/s], wx, wy, wz [rad/s] in F_c and of each joint's rate (None: no estimate)."""
        if self.velocity_covariance is None:
            return None
        R = matrix_from_quaternion_xyzw(self.quaternion)
        C = self.velocity_covariance
        base = np.concatenate(
            [np.einsum("ij,jk,ik->i", R, C[a : a + 3, a : a + 3], R) if np.all(np.isfinite(C[a : a + 3, a : a + 3]))
             else np.full(3, np.inf) for a in (0, 3)]
        )  # fmt: skip
        values = np.sqrt(np.maximum(np.concatenate([base, np.diag(C)[6:]]), 0.0))
        names = ("vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{name}" for name in self.joint_names))
        return {name: float(value) for name, value in zip(names, values)}


#: Iterations a least-squares solve gets when its result is only tested (a consistent one needs 2-4).
_TEST_BUDGET = 8
#: The estimator's modes.
MODES = ("converge", "paper", "filter", "smooth")
#: How long an acceleration at its stated limit lasts [s]: the filter's white acceleration has the
#: spectral density ``limit^2 x ACCELERATION_TIME`` (velocity random walk of ``limit x`` this in this time).
ACCELERATION_TIME = 0.5
#: A second jump within this many frames of a first one restarts the filter's velocity too.
_JUMP_FRAMES = 5
_TOO_FEW = "fewer than 3 markers"


class _Fit(NamedTuple):
    """A frame's fit: the solution on the inlier set and what its state reports."""

    q_pin: np.ndarray
    step: np.ndarray | None  # (nv,) the tangent from the fit's start to q_pin (None for a VVS step)
    cost: float  # ||e||^2 of the inliers [px^2]
    visible: np.ndarray  # (p,) the inliers
    n_visible: int
    n_active: int  # columns estimated
    dof: int  # 2 n_visible - n_active
    rejected: np.ndarray | None  # (p,) markers rejected (None: none)
    consistent: bool  # the inlier set passes the chi-square test
    ambiguous: tuple[str, ...]  # markers that could be rejected instead of the rejected ones
    alternative: np.ndarray | None  # (nv,) the farthest such alternative's solution, as a tangent from q_pin
    iterations: int
    summary: Summary
    noise_sample: tuple[float, int]  # ||e||^2 of every marker seen (rejected ones included) and its dof


class _FilterUndo(NamedTuple):
    """What an update changes in filter and smooth modes, as it was before (see :meth:`Estimator.rename`)."""

    t: float | None
    filter: dict
    since_jump: int
    n_pass: int
    model_floor: np.ndarray | None
    state: State | None


class Estimator:
    """Configuration of an articulated object from its markers' image centres, frame after frame.

    Args:
        model: the articulated model.
        camera: the calibrated camera.
        mode: ``converge``, ``paper``, ``filter`` or ``smooth`` (see the module's docstring).
        gain: adaptive gain of paper mode (default: the paper's lambda_max 5, lambda_min 2).
        feedforward: add the paper's anticipatory term ``A^+ sdot*`` (paper mode), with ``sdot*`` from
            each marker's last two detections.
        initial_guess: user configuration (7 + n,) to start from (default: the model's).
        locked_joints: joint name -> known value (e.g. from an encoder); not estimated, update them with
            ``update(..., joints=...)``. The model's own :attr:`~vvstrack.ArticulatedModel.locked_joints` (virtual
            joints with a known ``value``) are locked too.
        startup: start (and restart after loss) with a converged solve.
        pixel_sigma: the detector's noise per coordinate [px] if known; None (the default) estimates
            it from the residuals (:class:`~vvstrack.estimate.noise.NoiseScale`). It scales the
            covariance and sets the consistency tests.
        loss: the robust loss of the outlier search (default Cauchy).
        false_alarm: probability that a correct frame fails the chi-square test (per test).
        period: sampling time [s] assumed for the first frame of paper mode without start-up.
        max_error_px: above this RMS error an estimate is ``degraded`` [px].
        lost_error_px: a converged solve ending above this RMS error is ``lost`` [px].
        max_iterations: per frame, converged mode.
        tolerance_px: converged mode stops when a step moves no marker by more than this [px].
        min_depth: markers are kept at least this far in front of the camera [m].
        min_ring_px: an estimate whose inlier rings would be smaller than this in the image is not a
            plausible detection: ``lost`` [px].
        motion_limits: (speed [m/s], angular speed [rad/s]) a frame-to-frame change is compared to in
            the innovation test (joints: the first for prismatic, the second for revolute).
        precision_loss: a frame whose rejected markers leave a parameter's standard deviation more than
            this many times its recent level (median over the last ok frames) is not ``ok``.
        acceleration_limits: (linear [m/s^2], angular [rad/s^2]) the largest accelerations of the base
            that the filter's motion model expects (filter, smooth); joints take the first if prismatic,
            the second otherwise. The defaults, (1.0, 4.0), are a hand-moved object's. The white
            acceleration's spectral density is ``a^2 x`` :data:`ACCELERATION_TIME` (0.5 s): an acceleration
            at the limit held for half a second (half a hand's reach) changes the velocity by one sigma.
            Smaller limits smooth more; motion beyond them fails the innovation test and restarts the
            filter.
        joint_acceleration_limits: joint name -> its largest acceleration [m/s^2 or rad/s^2], over the
            defaults of ``acceleration_limits``.
        prediction_horizon: the filter predicts through frames without a fit for at most this long, then
            the estimate is ``lost`` [s].

    The settings are read at construction (the compiled core keeps them for every frame); only
    :attr:`gain` may be replaced afterwards.

    Raises:
        InputError: unknown mode, joint name, or a bad initial guess or setting.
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
        pixel_sigma: float | None = None,
        loss: RobustLoss | None = None,
        false_alarm: float = 1e-4,
        period: float = 1.0 / 30.0,
        max_error_px: float = 5.0,
        lost_error_px: float = 10.0,
        max_iterations: int = 30,
        tolerance_px: float = 1e-2,
        min_depth: float = 0.01,
        min_ring_px: float = 3.0,
        motion_limits: tuple[float, float] = (0.5, 2.0),
        precision_loss: float = 1.5,
        acceleration_limits: tuple[float, float] = (1.0, 4.0),
        joint_acceleration_limits: Mapping[str, float] | None = None,
        prediction_horizon: float = 1.0,
    ) -> None:
        if mode not in MODES:
            raise InputError("argument", "mode", f"must be one of {', '.join(map(repr, MODES))}, got {mode!r}")
        for name, value in (
            ("false_alarm", false_alarm),
            ("period", period),
            ("max_error_px", max_error_px),
            ("lost_error_px", lost_error_px),
            ("tolerance_px", tolerance_px),
            ("min_depth", min_depth),
            ("min_ring_px", min_ring_px),
            ("precision_loss", precision_loss),
            ("prediction_horizon", prediction_horizon),
            *zip(("motion_limits[0]", "motion_limits[1]"), motion_limits),
            *zip(("acceleration_limits[0]", "acceleration_limits[1]"), acceleration_limits),
            *((f"joint_acceleration_limits.{k}", v) for k, v in (joint_acceleration_limits or {}).items()),
        ):
            if not (math.isfinite(float(value)) and float(value) > 0):
                raise InputError("argument", name, f"must be a positive number, got {value}")
        if not false_alarm < 0.5:
            raise InputError("argument", "false_alarm", f"must be below 0.5, got {false_alarm}")
        self.model = model
        self.camera = camera
        self.mode = mode
        self._converging = mode != "paper"  # the per-frame fit of converge, filter and smooth modes
        self._gain = gain or AdaptiveGain()
        self.feedforward = feedforward
        self.startup = startup
        self.noise = NoiseScale(pixel_sigma)
        self.loss = loss or CauchyLoss()
        if getattr(self.loss, "name", None) not in CORE_LOSSES:
            raise InputError("argument", "loss", f"the solver implements the losses {CORE_LOSSES}, got {self.loss!r}")
        self.false_alarm = float(false_alarm)
        self.period = float(period)
        self.max_error_px = float(max_error_px)
        self.lost_error_px = float(lost_error_px)
        self.max_iterations = int(max_iterations)
        self.tolerance_px = float(tolerance_px)
        self.min_depth = float(min_depth)
        self.min_ring_px = float(min_ring_px)
        self.precision_loss = float(precision_loss)
        self.motion_limits = (float(motion_limits[0]), float(motion_limits[1]))
        guess = model.initial_guess if initial_guess is None else model.check_configuration(initial_guess)
        self.initial_guess = model.clip_to_limits(guess)
        self._locked = np.zeros(model.nv, dtype=bool)
        self._locked_values: dict[str, float] = {}
        for name, value in {**model.locked_joints, **(locked_joints or {})}.items():
            self._check_joint(name)
            self._locked[model.velocity_index[name]] = True
            self._locked_values[name] = self._check_value(name, value)
        self._estimated = ~self._locked
        # paper mode: a marker this many robust scales off is an outlier (a one-step residual carries the
        # frame's noise and the estimate's own: twice the variance)
        self._outlier_threshold = math.sqrt(2.0 * chi_square_quantile(2, self.false_alarm))
        self._same_layout = model.nq_pin == model.nq  # no continuous joint: Pinocchio's q is the user's
        self._n_estimated = int(self._estimated.sum())
        self._all_markers = np.ones(len(model.markers), dtype=bool)  # the visible mask of a frame that sees all
        self._all_markers.flags.writeable = False
        self._base_rows, self._base_points = self._base_points_in_base_frame()
        self._ring_diameters = np.array([m.outer_diameter for m in model.markers])
        self._core = core_solver(model, camera)
        self._settings = self._frame_settings()
        self._motion_variance = self._motion_allowance()
        self._precision: deque[np.ndarray] = deque(maxlen=60)  # recent ok frames' sigma / noise per parameter
        # what the model's declared errors add to this frame's residual: per dof, and to one marker [px^2]
        self._model_terms = (0.0, 0.0)
        self.acceleration_limits = (float(acceleration_limits[0]), float(acceleration_limits[1]))
        self.prediction_horizon = float(prediction_horizon)
        self._filter: ConstantVelocityFilter | None = None
        self._model_floor: np.ndarray | None = None  # the last fit's model covariance (for predictions)
        #: smooth mode: every frame's published state and filter step since construction (None: no step)
        self._pass: list[tuple[State, FilterStep | None]] = []
        if mode in ("filter", "smooth"):
            limits = self._acceleration_allowance(joint_acceleration_limits or {})
            self._filter = ConstantVelocityFilter(
                model, limits**2 * ACCELERATION_TIME, np.sqrt(self._motion_variance), self._locked, self.false_alarm
            )
        self.reset()

    @property
    def gain(self) -> AdaptiveGain:
        """The adaptive gain of paper mode."""
        return self._gain

    @gain.setter
    def gain(self, gain: AdaptiveGain) -> None:
        self._gain = gain
        self._settings = self._frame_settings()

    @property
    def pixel_sigma(self) -> float:
        """The pixel noise per coordinate in use now [px] (known, or estimated from the fits)."""
        return self.noise.value

    # -- public -------------------------------------------------------------------------------------

    def reset(self, q: npt.ArrayLike | None = None) -> None:
        """Forget the history; the next update starts again (from ``q`` if given). The noise estimate stays."""
        if q is not None:
            self.initial_guess = self.model.clip_to_limits(self.model.check_configuration(q))
        self._q = self._with_locked(self._pin(self.initial_guess))  # the estimate (Pinocchio layout)
        self._needs_start = True
        self._has_estimate = False
        self._last_t: float | None = None
        self._velocity = np.zeros(self.model.nv)
        self._base_velocity = np.zeros(3)
        self._last_measured: np.ndarray | None = None
        self._last_covariance: np.ndarray | None = None
        self._last_fit: tuple[np.ndarray, np.ndarray, int] | None = None  # inliers, residuals, columns
        self.state: State | None = None
        if self._filter is not None:
            self._filter.reset()  # smooth mode's pass is kept: a reset starts a new segment
        self._since_jump = _JUMP_FRAMES + 1  # frames since the filter restarted on a jump
        self._undo: _FilterUndo | None = None  # the filter before the last update (see rename)
        self._frame_R: tuple[np.ndarray, np.ndarray] | None = None  # the last fit's pixel covariance, observed

    def rename(self, q: npt.ArrayLike) -> None:
        """The last frame's markers were named again (a better naming, configuration ``q``): redo that frame.

        The next :meth:`update` takes the same frame again (its timestamp may repeat). In filter and
        smooth modes, when ``q`` passes the filter's innovation test against the prediction to that
        frame (with the last fit's pixel covariance), only the per-frame fit starts again (a start-up
        from ``q``): the filter is set back to before the frame's update, its velocity and covariance
        kept, and the frame's measurement is replaced. Otherwise (or in converge and paper modes) this
        is :meth:`reset` from ``q``.
        """
        q_user = self.model.clip_to_limits(self.model.check_configuration(q))
        f, undo, frame = self._filter, self._undo, self._frame_R
        if f is None or undo is None or frame is None or undo.filter["q"] is None or self._last_t is None:
            self.reset(q_user)
            return
        last_t = self._last_t
        f.restore(undo.filter)
        R, observed = frame
        d2, limit = f.innovation(f.predict(last_t), self._with_locked(self._pin(q_user)), R, observed)
        if d2 > limit:
            self.reset(q_user)
            return
        self.initial_guess = q_user
        self._q = self._with_locked(self._pin(q_user))
        self._needs_start = True
        self._has_estimate = False
        self._last_t = undo.t
        self._velocity, self._base_velocity = np.zeros(self.model.nv), np.zeros(3)
        self._last_measured = self._last_covariance = self._last_fit = None
        self._since_jump, self._model_floor, self.state = undo.since_jump, undo.model_floor, undo.state
        del self._pass[undo.n_pass :]  # smooth mode: this frame's step is replaced
        self._undo = self._frame_R = None

    def update(
        self,
        detections: Mapping[str, npt.ArrayLike] | npt.ArrayLike,
        t: float,
        *,
        joints: Mapping[str, float] | None = None,
        withheld: Sequence[str] = (),
    ) -> State:
        """Estimate the configuration from one frame's detections.

        Args:
            detections: marker name -> (u, v) [px], or a (p, 2) array in model marker order with NaN
                rows for markers not seen.
            t: the frame's timestamp [s], increasing.
            joints: new values of locked joints (encoder readings).
            withheld: markers seen but left out by the caller (a name the naming could not decide):
                they count as rejected for the precision check and are named in the reasons.

        Raises:
            InputError: unknown marker or joint name, bad array shape, or a timestamp that does not
                increase.
        """
        try:
            t = float(t)
        except (TypeError, ValueError, OverflowError):
            raise InputError("argument", "t", f"timestamp must be a number, got {t!r}") from None
        if not math.isfinite(t):
            raise InputError("argument", "t", f"timestamp must be finite, got {t}")
        if self._last_t is not None and t <= self._last_t:
            raise InputError("argument", "t", f"timestamps must increase: {t} after {self._last_t}")
        measured, visible, n_visible = self._measurement_array(detections)  # visible None: not checked yet
        if joints:
            self._set_locked_values(joints)
        Ts = self.period if self._last_t is None else t - self._last_t
        if self._filter is None:
            self._last_t = t
            return self._measure(t, Ts, measured, visible, n_visible, tuple(withheld))
        self._undo = _FilterUndo(self._last_t, self._filter.snapshot(), self._since_jump, len(self._pass),
                                 self._model_floor, self.state)  # fmt: skip
        self._frame_R = None
        self._last_t = t
        prior = self._filter.predict(t) if self._filter.initialized else None
        if prior is not None:
            self._q = prior.q  # the fit starts from the prediction (and the start-up tries it)
        measurement = self._measure(t, Ts, measured, visible, n_visible, tuple(withheld))
        self.state = self._filtered(measurement, prior)
        return self.state

    def _measure(
        self,
        t: float,
        Ts: float,
        measured: np.ndarray,
        visible: np.ndarray | None,
        n_visible: int,
        withheld: tuple[str, ...],
    ) -> State:
        """The per-frame estimate (converged fit or VVS step) of one frame's measured centres."""
        if self._locked_values:
            self._q = self._with_locked(self._q.copy())

        if n_visible < 3:  # known only for mappings here; the tracker's arrays are counted by the core
            return self._lost(t, _TOO_FEW)
        velocity = None
        previous_q = self._q
        continuing = self._has_estimate and not self._needs_start
        fit: _Fit | None
        if self._needs_start and (self.startup or self._converging):
            if visible is None:
                visible, n_visible = self._seen(measured)
            if n_visible < 3:
                return self._lost(t, _TOO_FEW)
            fit = self._start(measured, visible)
            if fit is None:
                return self._lost(t, "no configuration fits the detections")
            self._velocity, self._base_velocity = np.zeros(self.model.nv), np.zeros(3)
        elif self._converging:
            fit = self._fit(measured, visible, self._q)
            if fit is None:
                return self._lost(t, _TOO_FEW)
            if self._rms(fit) > self.lost_error_px:
                self._needs_start = True
                return self._lost(t, f"the fit ends {self._rms(fit):.1f} px from the detections")
            if self._has_estimate and fit.step is not None:
                velocity = fit.step / Ts  # the fit started from the previous estimate
        else:
            fit = self._paper_step(measured, visible, Ts)
            if fit is None:
                return self._lost(t, _TOO_FEW)
            velocity = self._velocity  # a fresh array each step, never written to
        self._q = fit.q_pin
        implausible = self._implausible(fit.summary.max_ring_px)
        if implausible:
            self._needs_start = True
            return self._lost(t, implausible)
        state = self._make_state(t, fit, velocity, previous_q if continuing else None, Ts, withheld)
        self._needs_start = False
        self._has_estimate = True
        self._last_measured = measured
        self._last_covariance = state.covariance - fit.summary.model_covariance  # the noise's: it changes per frame
        if self._converging and self.noise.known is None:  # every named marker: not the rejections
            self.noise.observe(*fit.noise_sample, self._residual_change(fit))
        self.state = state
        return state

    def smooth(self) -> list[State]:
        """The Rauch-Tung-Striebel smoothed estimate of every frame updated so far (smooth mode; offline).

        One state per :meth:`update` since the estimator was made, in order: each frame's filtered state
        with ``q``, ``covariance``, ``velocity`` and ``velocity_covariance`` replaced by the smoothed
        ones (the status, reasons and residuals are the filter's). The smoother does not cross a frame
        where the filter started again (a reset, a loss, a jump): each segment is smoothed alone. The
        pass is kept in memory: about 2 x (2 (6 + n))^2 floats per frame.

        Raises:
            InputError: the estimator is not in smooth mode.
        """
        if self.mode != "smooth":
            raise InputError("argument", "mode", f"smooth() needs mode='smooth' (this estimator's is {self.mode!r})")
        out: list[State] = [state for state, _ in self._pass]
        run: list[int] = []
        for k in range(len(self._pass) + 1):
            if k < len(self._pass) and self._pass[k][1] is not None:
                run.append(k)
                continue
            if run:
                steps = rts_smooth(self.model, [self._pass[i][1] for i in run], self._locked)  # type: ignore[misc]
                for i, step in zip(run, steps):
                    out[i] = self._published(self._pass[i][0], step)
            run = []
        return out

    def _published(self, filtered: State, step: FilterStep) -> State:
        """``filtered`` with the configuration, velocity and covariances of a (smoothed) filter step."""
        nv = self.model.nv
        P_q, P_v = step.P[:nv, :nv].copy(), step.P[nv:, nv:].copy()
        unknown = ~np.isfinite(np.diag(filtered.covariance))
        for P in (P_q, P_v):
            P[unknown, :] = 0.0
            P[:, unknown] = 0.0
            P[unknown, unknown] = np.inf
        model_covariance = filtered.model_covariance
        covariance = P_q if model_covariance is None else P_q + model_covariance
        return filtered._replace(
            q=self._user(step.q.copy()), covariance=covariance, velocity=step.v.copy(), velocity_covariance=P_v
        )

    @single_blas_thread
    def _filtered(self, measurement: State, prior: Prior | None) -> State:
        """The filter's estimate after this frame's per-frame ``measurement`` (see :mod:`vvstrack.estimate.filter`)."""
        f = self._filter
        assert f is not None
        t, has = measurement.t, measurement.status.has_estimate
        status, reasons = measurement.status, measurement.reasons
        step: FilterStep | None = None
        model_covariance = None
        if has:
            model_covariance = measurement.model_covariance
            if model_covariance is not None:
                model_covariance = np.where(np.isfinite(model_covariance), model_covariance, 0.0)
                R = measurement.covariance - model_covariance  # the pixel noise's part: it changes per frame
            else:
                R = measurement.covariance
            diagonal = np.diag(R)
            observed = np.isfinite(diagonal) & (diagonal > 0) & ~self._locked
            R = np.where(np.isfinite(R), R, 0.0)
            z = self._q  # the fit (Pinocchio layout)
            self._frame_R = (R, observed)
            if prior is None:
                f.initialize(t, z, R, observed)
                step = FilterStep(t, f.q, f.v, f.P, f.q, f.v, f.P, None)  # type: ignore[arg-type]
            else:
                d2, limit = f.innovation(prior, z, R, observed)
                if d2 > limit:  # a jump the motion model does not explain: those parts start again from the fit
                    jumped = f.jumped(prior, z, R, observed)
                    # a displacement keeps the motion; a second jump soon after: the motion changed too
                    keep = self._since_jump > _JUMP_FRAMES
                    prior = f.restart(prior, z, jumped, R, keep_velocity=keep)
                    self._since_jump = 0
                    parts = ["base"] * bool(jumped[:6].any()) + [
                        name for name in self.model.joint_names if jumped[self.model.velocity_index[name]]
                    ]
                    status = Status.DEGRADED
                    jump = (
                        f"re-initialised ({', '.join(parts)}): a jump of {math.sqrt(d2):.0f} sigma the motion model"
                        " does not explain"
                    )
                    reasons = (*reasons, jump)
                f.update(prior, z, R, observed)
                step = FilterStep(t, prior.q, prior.v, prior.P, f.q, f.v, f.P, prior.F)  # type: ignore[arg-type]
            self._model_floor = model_covariance
        elif prior is not None and f.last_measured is not None and t - f.last_measured <= self.prediction_horizon:
            f.coast(prior)
            step = FilterStep(t, prior.q, prior.v, prior.P, prior.q, prior.v, prior.P, prior.F)
            status = Status.DEGRADED
            why = "; ".join(measurement.reasons) or "no fit"
            reasons = (f"predicted: no measurement ({why})",)
            model_covariance = self._model_floor
        else:
            if prior is not None:
                f.reset()
                reasons = (*reasons, f"no measurement for over {self.prediction_horizon:g} s")
            state = measurement._replace(reasons=reasons)
            if self.mode == "smooth":
                self._pass.append((state, None))
            return state
        self._since_jump += 1
        P_q, P_v = f.published_covariance()
        covariance = P_q if model_covariance is None else P_q + model_covariance
        state = measurement._replace(
            status=status,
            q=self._user(f.q.copy()),  # type: ignore[union-attr]
            covariance=covariance,
            reasons=reasons,
            velocity=f.v.copy(),
            model_covariance=model_covariance,
            velocity_covariance=P_v,
        )
        if self.mode == "smooth":
            self._pass.append((state, step))
        return state

    # -- fits ---------------------------------------------------------------------------------------

    def _solve(self, problem: Problem, start: np.ndarray, robust: bool, budget: int | None = None) -> Solution:
        return solve_least_squares(
            self.model,
            self.camera,
            problem,
            start,
            loss=self.loss if robust else None,
            noise_px=self.noise.value,
            max_iterations=budget or self.max_iterations,
            tolerance_px=self.tolerance_px,
            min_depth=self.min_depth,
        )

    def _consistent(self, problem: Problem, solution: Solution) -> bool:
        worst = float(solution.norms.max()) if len(solution.norms) else 0.0
        return residuals_consistent(
            solution.cost, worst, problem.dof, self.noise.value, self.false_alarm, *self._model_terms
        )

    def _problem(self, measured: np.ndarray, visible: np.ndarray) -> Problem:
        """The frame's problem: its markers, and the estimated columns they move."""
        return Problem(measured, visible, self.model.marker_support[visible].any(axis=0) & self._estimated)

    def _fit(
        self, measured: np.ndarray, visible: np.ndarray | None, start: np.ndarray, robust_start: Solution | None = None
    ) -> _Fit | None:
        """Least squares; if inconsistent with the noise, reject the markers a robust fit disowns and refit.

        None when fewer than three markers were measured.

        Args:
            measured: (p, 2) the frame's centres, NaN rows for the markers not seen.
            visible: (p,) the markers seen, or None if not counted yet (the core counts them).
            start: the warm start (Pinocchio layout).
            robust_start: a robust solution already computed from ``start`` (start-up), or None.
        """
        # the whole least-squares frame is one call of the core; a consistent frame converges in a few
        # Gauss-Newton steps, one with a gross error converges slowly (a large-residual problem) and
        # fails the test anyway: it gets a short budget
        noise, nq, nv, p = self.noise.value, len(start), self.model.nv, len(measured)
        block = np.empty(nq + nv + Summary.size(nv, p))  # the core writes q | step | summary into it
        fitted = self._core.fit(start, measured, self._settings, noise, block)
        cost, iterations, status, worst, n_visible, n_active, dof = fitted[:7]
        visible = self._counted(measured, visible, n_visible)
        if n_visible < 3:
            return None
        model_residual = fitted[11]
        self._model_terms = (model_residual / dof if dof > 0 else 0.0, fitted[12])
        ran_out = CORE_STATUSES[status] is SolverStatus.MAX_ITERATIONS
        if not ran_out and residuals_consistent(cost, worst, dof, noise, self.false_alarm, *self._model_terms):
            summary = Summary.from_core(block, nq + nv, nv, p, fitted[7:])
            q_pin, step = block[:nq], block[nq : nq + nv]
            fields = (
                q_pin,
                step,
                cost,
                visible,
                n_visible,
                n_active,
                dof,
                None,
                True,
                (),
                None,
                iterations,
                summary,
                (max(cost - model_residual, 0.0), dof),  # the noise's share: the model's errors are declared
            )
            return new_tuple(_Fit, fields)  # positional, without NamedTuple's keyword handling
        return self._robust_fit(measured, visible, start, robust_start, iterations)

    @single_blas_thread
    def _robust_fit(
        self,
        measured: np.ndarray,
        visible: np.ndarray,
        start: np.ndarray,
        robust_start: Solution | None,
        iterations: int,
    ) -> _Fit:
        """The markers a robust fit from ``start`` disowns rejected, the rest refitted and tested (see :meth:`_fit`)."""
        noise = self.noise.value
        problem = self._problem(measured, visible)
        robust = robust_start or self._solve(problem, start, robust=True)
        iterations += 0 if robust_start is not None else robust.iterations
        per_dof, marker = self._model_terms
        threshold = math.sqrt(chi_square_quantile(2, self.false_alarm) * (noise * noise + marker))
        norms = np.full(len(self.model.markers), -np.inf)
        norms[visible] = problem.marker_errors(robust.reprojection)
        inliers = visible & (norms <= threshold)
        if inliers.sum() < 3:  # the robust fit disowns nearly everything: keep its three best markers
            inliers = visible & (norms <= np.sort(norms[visible])[min(2, problem.n_visible - 1)])
        current = robust.reprojection.q_pin
        while True:
            subset = problem.restricted(inliers, self._locked, self.model.marker_support)
            solution = self._solve(subset, current, robust=False)
            iterations += solution.iterations
            consistent = self._consistent(subset, solution)
            if consistent or subset.dof <= 0 or inliers.sum() <= 3:
                break
            worst_norms = np.full(len(self.model.markers), -np.inf)
            worst_norms[inliers] = subset.marker_errors(solution.reprojection)
            inliers = inliers.copy()
            inliers[int(np.argmax(worst_norms))] = False
            current = solution.reprojection.q_pin
        rejected = visible & ~inliers
        ambiguous: tuple[str, ...] = ()
        alternative = None
        if rejected.any() and consistent:
            ambiguous, alternative, extra = self._alternatives(problem, inliers, rejected, solution)
            iterations += extra
        q_pin = solution.reprojection.q_pin
        summary = self._summarize(q_pin, measured, subset)
        everything = float(np.sum(np.square(summary.residuals[visible])))
        return _Fit(
            q_pin,
            self.model.core.difference(start, q_pin),
            solution.cost,
            subset.visible,
            subset.n_visible,
            subset.n_active,
            subset.dof,
            rejected if rejected.any() else None,
            consistent,
            ambiguous,
            alternative,
            iterations,
            summary,
            (max(everything - per_dof * problem.dof, 0.0), problem.dof),
        )

    def _alternatives(
        self, problem: Problem, inliers: np.ndarray, rejected: np.ndarray, solution: Solution
    ) -> tuple[tuple[str, ...], np.ndarray | None, int]:
        """Markers that could be rejected instead: swapping one for a rejected one passes the test too.

        Returns the markers, the farthest alternative solution (a tangent from ``solution``'s, or None) and
        the iterations spent.
        """
        names = self.model.marker_names
        ambiguous: list[str] = []
        farthest: np.ndarray | None = None
        iterations = 0
        for x in np.flatnonzero(rejected):
            for y in np.flatnonzero(inliers):
                swapped = inliers.copy()
                swapped[x], swapped[y] = True, False
                subset = problem.restricted(swapped, self._locked, self.model.marker_support)
                if subset.dof <= 0 or not self._may_pass(subset, solution.reprojection):
                    continue
                other = self._solve(subset, solution.reprojection.q_pin, robust=False, budget=_TEST_BUDGET)
                iterations += other.iterations
                if other.status is not SolverStatus.MAX_ITERATIONS and self._consistent(subset, other):
                    ambiguous += [names[x], names[y]]
                    d = self.model.core.difference(solution.reprojection.q_pin, other.reprojection.q_pin)
                    if farthest is None or d @ d > farthest @ farthest:
                        farthest = d
        return tuple(dict.fromkeys(ambiguous)), farthest, iterations

    def _may_pass(self, problem: Problem, at: Reprojection) -> bool:
        """Whether one Gauss-Newton step from ``at`` could bring ``problem`` near passing the test (a cheap filter)."""
        e = problem.error(at)
        A = problem.jacobian(at)
        step = np.linalg.lstsq(A, -e, rcond=1e-10)[0]
        predicted = e + A @ step
        limit = 4.0 * chi_square_quantile(problem.dof, self.false_alarm) * (self.noise.value**2 + self._model_terms[0])
        return float(predicted @ predicted) <= limit

    @single_blas_thread
    def _start(self, measured: np.ndarray, visible: np.ndarray) -> _Fit | None:
        """Robust solves from the initial guess, the last estimate and PnP poses; the best one is fitted."""
        problem = self._problem(measured, visible)
        candidates = [self._with_locked(self._pin(self.initial_guess))]
        if self._has_estimate:
            candidates.append(self._q.copy())
        candidates += self._pnp_candidates(problem)
        best: Solution | None = None
        best_objective = math.inf
        iterations = 0
        for q_pin in candidates:
            if not in_front(compute_reprojection(self.model, self.camera, q_pin), self.min_depth):
                continue
            solution = self._solve(problem, q_pin, robust=True, budget=max(self.max_iterations, 50))
            iterations += solution.iterations
            norms = problem.marker_errors(solution.reprojection)
            objective = float(np.sum(self.loss.rho(norms / self.noise.value)))
            if objective < best_objective:
                best, best_objective = solution, objective
        if best is None:
            return None
        fit = self._fit(measured, visible, best.reprojection.q_pin, robust_start=best)
        fit = fit._replace(iterations=fit.iterations + iterations)
        if self._rms(fit) > self.lost_error_px:
            return None
        return fit

    def _frame_settings(self) -> _core.FrameSettings:
        """What the core's frame calls keep from frame to frame (rebuilt when the gain is replaced)."""
        return frame_settings(
            self._estimated,
            self._ring_diameters,
            max_iterations=_TEST_BUDGET,
            tolerance_px=self.tolerance_px,
            min_depth=self.min_depth,
            gain=self._gain,
            loss=self.loss,
            outlier_threshold=self._outlier_threshold,
        )

    def _paper_step(self, measured: np.ndarray, visible: np.ndarray | None, Ts: float) -> _Fit | None:
        """One update of the VVS law (eq. 5), robustly weighted, integrated with eq. 6 (None: under 3 markers)."""
        threshold = self._outlier_threshold
        feedforward = None
        if self.feedforward and self._last_measured is not None:
            feedforward = (measured - self._last_measured) / Ts
        step = vvs_step(
            self._core, self._settings, measured, self._q, self._velocity, self._base_velocity, self.noise.value, Ts,
            feedforward,
        )  # fmt: skip
        n_visible = step.n_visible
        visible = self._counted(measured, visible, n_visible)
        if n_visible < 3:
            return None
        if step.moved:
            self._velocity = step.velocity
            self._base_velocity = step.base_velocity
        # markers the robust weights disown are reported as rejected and left out of the covariance; the
        # residual of a one-step estimate carries this frame's noise and the estimate's own (about as
        # much): the test allows for twice the variance
        if not step.weighted:  # the common case: the core's summary of every visible marker is the state's
            dof = 2 * n_visible - step.n_active
            cost = step.cost_after
            fields = (step.q_pin, None, cost, visible, n_visible, step.n_active, dof, None, True, (), None, 1,
                      step.summary, (cost, dof))  # fmt: skip
            return new_tuple(_Fit, fields)
        rejected = np.zeros(len(self.model.markers), dtype=bool)
        rejected[np.flatnonzero(visible)[step.norms > threshold * step.scale]] = True
        subset = self._problem(measured, visible).restricted(
            visible & ~rejected, self._locked, self.model.marker_support
        )
        e_in = subset.error(compute_reprojection(self.model, self.camera, step.q_pin))
        summary = self._summarize(step.q_pin, measured, subset)
        sample = (step.cost_after, 2 * n_visible - step.n_active)
        cost = float(e_in @ e_in)
        n_inliers, n_active = subset.n_visible, subset.n_active
        return _Fit(
            step.q_pin,
            None,
            cost,
            subset.visible,
            n_inliers,
            n_active,
            subset.dof,
            rejected,
            True,
            (),
            None,
            1,
            summary,
            sample,
        )

    # -- states -------------------------------------------------------------------------------------

    def _residual_change(self, fit: _Fit) -> float | None:
        """``||e_k - e_{k-1}||^2`` of the inliers when the last frame fitted the same markers (else None).

        A camera or placement error moves both frames' residuals alike; the detector's noise does not.
        Keeps ``fit`` as the next frame's last fit (called once per frame that feeds the noise estimate).
        """
        last, self._last_fit = self._last_fit, (fit.visible, fit.summary.residuals, fit.n_active)
        if (
            last is None
            or fit.rejected is not None
            or last[2] != fit.n_active
            or not np.array_equal(last[0], fit.visible)
        ):
            return None
        d = fit.summary.residuals[fit.visible] - last[1][fit.visible]
        return float(np.einsum("ij,ij->", d, d))

    def _implausible(self, max_ring_px: float) -> str:
        """Why a solution cannot be what the camera saw (empty if it can): rings too small to be detected."""
        if not max_ring_px >= self.min_ring_px:  # NaN too: a marker at infinity
            return f"implausible: the rings would be {max_ring_px:.2g} px across"
        return ""

    def _summarize(self, q_pin: np.ndarray, measured: np.ndarray, problem: Problem) -> Summary:
        """Covariance, residuals (of every measured marker) and ring sizes of a problem's markers at q_pin."""
        nv, p = self.model.nv, len(measured)
        block = np.empty(Summary.size(nv, p))
        visible, active = problem.visible, problem.active
        flags = self._core.summarize(
            q_pin, measured, visible, active, self._estimated, self.noise.value, self._ring_diameters, block
        )
        return Summary.from_core(block, 0, nv, p, flags)

    def _make_state(
        self,
        t: float,
        fit: _Fit,
        velocity: np.ndarray | None,
        previous: np.ndarray | None,
        Ts: float,
        withheld: tuple[str, ...] = (),
    ) -> State:
        model = self.model
        summary = fit.summary
        noise = self.noise.value
        covariance = summary.covariance
        reasons: list[str] = []
        unobserved: tuple[str, ...] = ()
        unchecked: tuple[str, ...] = ()
        if fit.n_active < self._n_estimated:
            unobserved_mask = self._estimated & ~model.marker_support[fit.visible].any(axis=0)
            unobserved = tuple(n for n in model.joint_names if unobserved_mask[model.velocity_index[n]])
            if unobserved:
                reasons.append(f"unobserved: {', '.join(unobserved)}")
        names = model.marker_names
        squared_norm, dof = fit.cost, fit.dof
        error_px = math.sqrt(squared_norm / fit.n_visible)
        chi2 = squared_norm / (noise * noise)
        rejected = () if fit.rejected is None else tuple(names[i] for i in np.flatnonzero(fit.rejected))
        residuals = MarkerResiduals(names, model.marker_index, summary.residuals, fit.n_visible + len(rejected))
        if not summary.full_rank:
            reasons.append("rank-deficient: the markers seen do not fix every estimated parameter")
        if dof <= 0:
            reasons.append("no redundant measurement: nothing checks the fit")
        else:
            if not fit.consistent:
                reasons.append(f"residuals inconsistent with {noise:.2g} px noise (chi2 {chi2:.1f}, dof {dof})")
                # a fit that fails its test gets the variance its residuals show, not the noise's
                shown = squared_norm / (dof * (noise * noise + self._model_terms[0]))
                covariance = covariance * max(1.0, shown)
            if not summary.checked:
                columns = np.flatnonzero(summary.checks < _core.CHECKED_REDUNDANCY)
                unchecked = tuple(self.model.parameter_names[j] for j in columns)
                reasons.append(f"nothing checks {', '.join(unchecked)}: the rings that fix them fix nothing else")
        if fit.ambiguous:
            reasons.append(f"which marker to reject is ambiguous ({', '.join(fit.ambiguous)})")
            if fit.alternative is not None:  # the data cannot tell the two apart: the covariance covers both
                covariance = covariance + np.outer(fit.alternative, fit.alternative)
        if error_px > self.max_error_px:
            reasons.append(f"error {error_px:.2f} px above {self.max_error_px:g} px")
        precision = summary.precision  # per unit of pixel noise (0 for the columns not estimated)
        left_out = rejected + tuple(name for name in withheld if name not in rejected) if withheld else rejected
        if left_out and len(self._precision) >= 10:
            usual = np.median(np.array(self._precision), axis=0)
            ratio = np.where(usual > 0, precision / np.where(usual > 0, usual, 1.0), 0.0)
            worst = int(np.argmax(ratio))
            if ratio[worst] > self.precision_loss:
                worse = self.model.parameter_names[worst]
                reasons.append(
                    f"leaving out {', '.join(left_out)} leaves {worse} {ratio[worst]:.1f} x less precise than usual"
                )
        if previous is not None and self.mode == "converge" and self._last_covariance is not None:
            declared = squared_norm / (noise * noise + self._model_terms[0])  # the model's errors allowed for
            marginal = bool(rejected) or dof <= 0 or declared > chi_square_quantile(dof, 0.05)
            noise_part = summary.covariance - summary.model_covariance  # the model's part is the same every frame
            jump = self._innovation(previous, fit.q_pin, noise_part, Ts) if marginal else None
            if jump is not None:
                sigmas, change = jump
                reasons.append(f"a jump of {sigmas:.0f} sigma from the last frame with a marginal fit")
                # the last estimate or this one: the covariance covers both (a swapped name, or a real bump)
                covariance = covariance + np.outer(change, change)
        if not reasons and summary.precision_finite:
            self._precision.append(precision)
        status = Status.DEGRADED if reasons else Status.OK
        q = self._user(fit.q_pin)
        fields = (t, status, q, error_px, math.sqrt(squared_norm), covariance, residuals, rejected, unobserved,
                  unchecked, tuple(reasons), fit.iterations, velocity, model.joint_names, chi2, dof, noise,
                  summary.model_covariance, None)  # fmt: skip
        return new_tuple(State, fields)  # State's fields in order

    @single_blas_thread
    def _innovation(
        self, previous: np.ndarray, current: np.ndarray, covariance: np.ndarray, Ts: float
    ) -> tuple[float, np.ndarray] | None:
        """Sigma and tangent of the change from the last estimate (constant-velocity prediction) if it is a jump."""
        predicted = self.model.integrate_pinocchio(previous, self._velocity_prior * Ts)
        d = self.model.difference_pinocchio(predicted, current)
        d[self._locked] = 0.0  # the encoders move those
        assert self._last_covariance is not None
        total = covariance + self._last_covariance + np.diag(self._motion_variance * Ts * Ts)
        m2 = mahalanobis_squared(d, total)
        if m2 > chi_square_quantile(self.model.nv, self.false_alarm):
            return math.sqrt(m2), d
        return None

    def _lost(self, t: float, reason: str) -> State:
        self._needs_start = True
        self._velocity, self._base_velocity = np.zeros(self.model.nv), np.zeros(3)
        self._last_measured = None
        self._last_covariance = None
        self._last_fit = None
        covariance = np.diag(np.full(self.model.nv, np.inf))
        self.state = State(
            t=t,
            status=Status.LOST,
            q=self._user(self._q),
            error_px=math.nan,
            error_norm=math.nan,
            covariance=covariance,
            reasons=(reason,),
            joint_names=self.model.joint_names,
            noise_px=self.noise.value,
        )
        return self.state

    # -- helpers ------------------------------------------------------------------------------------

    def _acceleration_allowance(self, joints: Mapping[str, float]) -> np.ndarray:
        """(nv,) the largest accelerations the filter's motion model expects [m/s^2, rad/s^2]."""
        linear, angular = self.acceleration_limits
        limits = np.empty(self.model.nv)
        limits[:3], limits[3:6] = linear, angular
        for name in self.model.joint_names:
            kind = self.model.joint_types[name]
            limits[self.model.velocity_index[name]] = linear if kind == "prismatic" else angular
        for name, value in joints.items():
            self._check_joint(name)
            limits[self.model.velocity_index[name]] = float(value)
        return limits

    def _motion_allowance(self) -> np.ndarray:
        """(nv,) variance rates [unit^2/s^2] of the motion the innovation test allows between frames."""
        speed, angular = self.motion_limits
        rates = np.empty(self.model.nv)
        rates[:3] = speed**2
        rates[3:6] = angular**2
        for name in self.model.joint_names:
            kind = self.model.joint_types[name]
            rates[self.model.velocity_index[name]] = (speed if kind == "prismatic" else angular) ** 2
        return rates

    @property
    def _velocity_prior(self) -> np.ndarray:
        state = self.state
        if state is None or state.velocity is None or not np.all(np.isfinite(state.velocity)):
            return np.zeros(self.model.nv)
        return np.asarray(state.velocity)

    def _pin(self, q: np.ndarray) -> np.ndarray:
        return self.model.pinocchio_from_configuration(q)

    def _user(self, q_pin: np.ndarray) -> np.ndarray:
        """The user layout of q_pin, read-only (q_pin itself when the layouts agree: estimates are never written to)."""
        q = q_pin if self._same_layout else self.model.configuration_from_pinocchio(q_pin)
        q.flags.writeable = False
        return q

    @staticmethod
    def _rms(fit: _Fit) -> float:
        return math.sqrt(fit.cost / max(fit.n_visible, 1))

    def _set_locked_values(self, joints: Mapping[str, float]) -> None:
        for name, value in joints.items():
            self._check_joint(name)
            if not self._locked[self.model.velocity_index[name]]:
                raise InputError("argument", f"joints.{name}", "only locked joints take values from outside")
            self._locked_values[name] = self._check_value(name, value)

    def _check_joint(self, name: str) -> None:
        mimic = self.model.mimic_joints.get(name)
        if mimic is not None:
            raise InputError(
                "argument",
                f"joints.{name}",
                f"{name} is a mimic joint that follows {mimic[0]}: give {mimic[0]} instead",
            )
        if name not in self.model.joint_names:
            raise InputError("argument", f"joints.{name}", f"no such joint (joints: {list(self.model.joint_names)})")

    def _check_value(self, name: str, value: object) -> float:
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            raise InputError("argument", f"joints.{name}", f"expected a number, got {value!r}") from None
        if not math.isfinite(number):
            raise InputError("argument", f"joints.{name}", f"must be finite, got {number}")
        return number

    def _with_locked(self, q_pin: np.ndarray) -> np.ndarray:
        if not self._locked_values:
            return q_pin
        q = self.model.configuration_from_pinocchio(q_pin)
        for name, value in self._locked_values.items():
            q[7 + self.model.joint_names.index(name)] = value
        return self._pin(self.model.clip_to_limits(q))

    def _measurement_array(
        self, detections: Mapping[str, npt.ArrayLike] | npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray | None, int]:
        """(p, 2) measured centres in model order (NaN rows for markers not seen), the (p,) seen mask and its count.

        The tracker's (p, 2) array is only copied: its rows are counted by the core's frame call (a numpy
        reduction costs about 0.6 us), so its mask is None and its count p until then.
        """
        p = len(self.model.marker_names)
        if type(detections) is np.ndarray and detections.shape == (p, 2):  # the tracker's: kept cheap
            return detections.astype(float), None, p  # a copy: the caller may reuse its array
        if isinstance(detections, Mapping):
            measured = np.full((p, 2), np.nan)
            for name, uv in detections.items():
                if name not in self.model.marker_index:
                    raise InputError(
                        "argument", "detections", f"unknown marker {name!r} (markers: {list(self.model.marker_names)})"
                    )
                try:
                    measured[self.model.marker_index[name]] = np.asarray(uv, dtype=float).reshape(2)
                except (TypeError, ValueError):
                    raise InputError("argument", f"detections.{name}", f"expected (u, v), got {uv!r}") from None
        else:
            try:
                measured = np.array(detections, dtype=float)
            except (TypeError, ValueError):
                raise InputError("argument", "detections", "expected a (p, 2) array of pixels") from None
            if measured.shape != (p, 2):
                raise InputError("argument", "detections", f"expected shape ({p}, 2), got {measured.shape}")
        return (measured, *self._seen(measured))

    def _counted(self, measured: np.ndarray, visible: np.ndarray | None, n_visible: int) -> np.ndarray:
        """The seen mask once the core has counted the measured rows (``visible`` None: not known before)."""
        if visible is not None:
            return visible
        return self._all_markers if n_visible == len(measured) else self._seen(measured)[0]

    def _seen(self, measured: np.ndarray) -> tuple[np.ndarray, int]:
        """The (p,) mask of the markers measured (finite rows; the others become NaN rows, in place) and its count."""
        if math.isfinite(np.add.reduce(measured, None)):  # a NaN or inf anywhere makes the sum so
            return self._all_markers, len(measured)
        visible = np.isfinite(measured).all(axis=1)
        measured[~visible] = np.nan
        return visible, int(visible.sum())

    def _base_points_in_base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows and F_o coordinates (at the initial guess's joints) of the base markers."""
        positions = self.model.marker_positions(self.model.at_base_origin(self.initial_guess))
        rows = np.array([self.model.marker_index[n] for n in self.model.base_marker_names], dtype=int)
        return rows, positions[rows] if rows.size else np.zeros((0, 3))

    def _pnp_candidates(self, problem: Problem) -> list[np.ndarray]:
        """Base poses from PnP on the visible base markers: all of them, and each set leaving one out."""
        rows = self._base_rows
        seen = problem.visible[rows] if rows.size else np.zeros(0, dtype=bool)
        if seen.sum() < 4:
            return []
        points = self._base_points[seen]
        pixels = problem.measured[rows[seen]]
        poses = pnp_poses(self.camera, points, pixels)
        if not poses or poses[0].error_px > 3.0 * self.noise.value + 1.0:
            for k in range(len(points)):  # one wrong base marker must not spoil every start
                keep = np.arange(len(points)) != k
                poses += pnp_poses(self.camera, points[keep], pixels[keep])
        candidates = []
        for pose in poses:
            q = self.model.configuration_from_pose(pose.rotation, pose.position, self.initial_guess[7:])
            candidates.append(self._with_locked(self._pin(q)))
        return candidates
