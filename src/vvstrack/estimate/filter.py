r"""A constant-velocity error-state Kalman filter on the configuration manifold, and its RTS smoother.

The state is the configuration ``q`` (Pinocchio layout: the base's SE(3) times the joints) and its
velocity ``v`` (6 + n,): the base twist in F_o (linear, angular), then the joint rates, Pinocchio's
tangent convention. The filter's error is ``dx = (dq, dv)`` (2 nv,) with ``q_true = q (+) dq`` (right
perturbation, Pinocchio's ``integrate``) and ``v_true = v + dv``.

**Motion model** (constant velocity, white acceleration of power spectral density ``S`` per tangent
component):

.. math::

    q_{k+1} = q_k \oplus v_k T, \quad v_{k+1} = v_k + w_k, \quad
    Q = S \begin{pmatrix} T^3/3 & T^2/2 \\ T^2/2 & T \end{pmatrix}

with the error's transition ``F = [[Ad(exp(-v T)), Jr(v T) T], [0, I]]`` on the base (Ad: SE(3)'s adjoint,
Jr: the right Jacobian of exp, Pinocchio's ``Jexp6``) and ``[[I, T I], [0, I]]`` on the joints
(Bar-Shalom, Li, Kirubarajan 2001, Sect. 6.2.2; Sola 2017, "Quaternion kinematics for the error-state
Kalman filter", Sect. 7).

**Measurement**: the per-frame fit ``z`` (a configuration) with the pixel noise's part ``R`` of its
covariance: ``y = z (-) q_prior`` on the observed, estimated components, ``H = [I_m 0]``. An innovation
``y^T (H P H^T + R)^-1 y`` beyond the chi-square quantile is a jump the motion model does not explain:
the caller re-initialises from the fit.

**Smoother** (Rauch, Tung, Striebel 1965) over the recorded pass, segment by segment (a segment starts
at an initialisation):

.. math::

    G_k = P_{k|k} F_{k+1}^T P_{k+1|k}^{-1}, \quad
    x_{k|N} = x_{k|k} \oplus G_k (x_{k+1|N} \ominus x_{k+1|k}), \quad
    P_{k|N} = P_{k|k} + G_k (P_{k+1|N} - P_{k+1|k}) G_k^T.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from ..model import ArticulatedModel
from .checks import chi_square_quantile

#: Internal variance of a component never measured since the filter started [unit^2]: published as inf.
UNKNOWN_VARIANCE = 1e6
#: A restarted component's prior variance, in units of its measurement's variance.
RESTART_FACTOR = 1e4


class FilterStep(NamedTuple):
    """One frame of a filter pass: the prediction and the estimate (what the smoother needs).

    Attributes:
        t: time of the frame [s].
        q_prior, v_prior: predicted configuration (Pinocchio layout, nq_pin,) and velocity (nv,).
        P_prior: (2 nv, 2 nv) covariance of the prediction.
        q, v, P: the filtered configuration, velocity and covariance (equal to the prediction when
            nothing was measured).
        F: (2 nv, 2 nv) error transition from the previous frame's estimate to this prediction (None at
            the start of a segment).
    """

    t: float
    q_prior: np.ndarray
    v_prior: np.ndarray
    P_prior: np.ndarray
    q: np.ndarray
    v: np.ndarray
    P: np.ndarray
    F: np.ndarray | None


class Prior(NamedTuple):
    """A prediction to time ``t``: configuration (nq_pin,), velocity (nv,), covariance and transition (2 nv, 2 nv)."""

    t: float
    q: np.ndarray
    v: np.ndarray
    P: np.ndarray
    F: np.ndarray


class ConstantVelocityFilter:
    """Error-state Kalman filter of configuration and velocity (see the module's docstring).

    Args:
        model: the articulated model (its Lie group: free-flyer base, then joints).
        acceleration_density: (nv,) the white acceleration's power spectral density per tangent
            component [unit^2 / s^3].
        velocity_std: (nv,) one-sigma of the velocity when the filter starts [unit / s].
        fixed: (nv,) components not estimated (locked joints): they take the measurement's value.
        false_alarm: probability that a correct measurement fails the innovation test.
    """

    def __init__(
        self,
        model: ArticulatedModel,
        acceleration_density: np.ndarray,
        velocity_std: np.ndarray,
        fixed: np.ndarray,
        false_alarm: float,
    ) -> None:
        self.model = model
        self.nv = model.nv
        self.S = np.asarray(acceleration_density, dtype=float)
        self.velocity_std = np.asarray(velocity_std, dtype=float)
        self.fixed = np.asarray(fixed, dtype=bool)
        self.false_alarm = float(false_alarm)
        #: the innovation's groups: the base, then each joint (index arrays into the tangent)
        self.groups = [np.arange(6)] + [np.array([i]) for i in range(6, self.nv)]
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next measurement initialises."""
        self.t: float | None = None
        self.q: np.ndarray | None = None
        self.v = np.zeros(self.nv)
        self.P = np.zeros((2 * self.nv, 2 * self.nv))
        self.seen = np.zeros(self.nv, dtype=bool)  # components measured since the start
        self.last_measured: float | None = None

    def snapshot(self) -> dict:
        """The state (time, configuration, velocity, covariance, what was measured), for :meth:`restore`."""
        copy = lambda x: x.copy() if isinstance(x, np.ndarray) else x  # noqa: E731
        return {k: copy(getattr(self, k)) for k in ("t", "q", "v", "P", "seen", "last_measured")}

    def restore(self, snapshot: dict) -> None:
        """Set the state back to a :meth:`snapshot`."""
        for k, value in snapshot.items():
            setattr(self, k, value.copy() if isinstance(value, np.ndarray) else value)

    @property
    def initialized(self) -> bool:
        """Whether the filter holds an estimate."""
        return self.q is not None

    def predict(self, t: float) -> Prior:
        """The prediction to time ``t`` [s] (nothing is changed)."""
        assert self.q is not None and self.t is not None
        nv = self.nv
        T = t - self.t
        step = self.v * T
        q = self.model.integrate_pinocchio(self.q, step)
        F = np.eye(2 * nv)
        F[:nv, nv:] = T * np.eye(nv)
        motion = pin.Motion(step[:6])
        F[:6, :6] = pin.exp6(motion).inverse().action
        F[:6, nv : nv + 6] = pin.Jexp6(motion) * T
        free = ~self.fixed
        S = np.where(free, self.S, 0.0)
        Q = np.zeros_like(F)
        Q[:nv, :nv] = np.diag(S * T**3 / 3.0)
        Q[:nv, nv:] = Q[nv:, :nv] = np.diag(S * T**2 / 2.0)
        Q[nv:, nv:] = np.diag(S * T)
        P = F @ self.P @ F.T + Q
        return Prior(t, q, self.v.copy(), 0.5 * (P + P.T), F)

    def initialize(self, t: float, q: np.ndarray, R: np.ndarray, observed: np.ndarray) -> None:
        """Start from a measurement: configuration ``q`` (nq_pin,), covariance ``R`` (nv, nv), ``observed`` (nv,)."""
        nv = self.nv
        self.t, self.q, self.v = t, np.array(q, dtype=float), np.zeros(nv)
        m = np.flatnonzero(observed & ~self.fixed)
        P = np.zeros((2 * nv, 2 * nv))
        P[np.ix_(m, m)] = R[np.ix_(m, m)]
        unknown = np.flatnonzero(~observed & ~self.fixed)
        P[unknown, unknown] = UNKNOWN_VARIANCE
        free = np.flatnonzero(~self.fixed)
        P[nv + free, nv + free] = self.velocity_std[free] ** 2
        self.P = P
        self.seen = observed & ~self.fixed
        self.last_measured = t

    def jumped(self, prior: Prior, z: np.ndarray, R: np.ndarray, observed: np.ndarray) -> np.ndarray:
        """(nv,) the components of the groups (the base, each joint) whose own innovation fails its test.

        Every observed component when the whole innovation fails but no group's alone does.
        """
        m = observed & ~self.fixed
        y = self.model.difference_pinocchio(prior.q, z)
        out = np.zeros(self.nv, dtype=bool)
        for group in self.groups:
            g = group[m[group]]
            if g.size == 0:
                continue
            S = prior.P[np.ix_(g, g)] + R[np.ix_(g, g)]
            if float(y[g] @ np.linalg.solve(S, y[g])) > chi_square_quantile(int(g.size), self.false_alarm):
                out[group] = True
        return out & m if out.any() else m.copy()

    def restart(self, prior: Prior, z: np.ndarray, jumped: np.ndarray, R: np.ndarray, keep_velocity: bool) -> Prior:
        """The prediction with no knowledge left of the ``jumped`` (nv,) components' configuration.

        Their variance becomes :data:`RESTART_FACTOR` times the measurement's (so the update takes the
        fit's value) and their correlations vanish. ``keep_velocity``: a displacement of the object, not
        of its motion; the base's velocity variance grows by (the turn's angle x the speed)^2. Else the
        jumped components' velocity starts unknown (zero, ``velocity_std``).
        """
        nv = self.nv
        P = prior.P.copy()
        v = prior.v.copy()
        j = np.flatnonzero(jumped)
        P[j, :] = 0.0
        P[:, j] = 0.0
        P[j, j] = RESTART_FACTOR * np.maximum(np.diag(R)[j], 1e-12)
        if keep_velocity:
            angle = float(np.linalg.norm(self.model.difference_pinocchio(prior.q, z)[3:6])) if jumped[:6].any() else 0.0
            for a in (0, 3):
                speed = float(np.linalg.norm(v[a : a + 3]))
                P[nv + a : nv + a + 3, nv + a : nv + a + 3] += np.eye(3) * (angle * speed) ** 2
        else:
            jv = nv + j
            v[j] = 0.0
            P[jv, :] = 0.0
            P[:, jv] = 0.0
            P[jv, jv] = self.velocity_std[j] ** 2
        return prior._replace(P=P, v=v)

    def coast(self, prior: Prior) -> None:
        """Take the prediction as the estimate (nothing measured)."""
        self.t, self.q, self.v, self.P = prior.t, prior.q, prior.v, prior.P

    def innovation(self, prior: Prior, z: np.ndarray, R: np.ndarray, observed: np.ndarray) -> tuple[float, float]:
        """Mahalanobis distance squared of the measurement ``z`` (nq_pin,) from ``prior`` and its chi-square limit."""
        m = np.flatnonzero(observed & ~self.fixed)
        if m.size == 0:
            return 0.0, math.inf
        y = self.model.difference_pinocchio(prior.q, z)[m]
        S = prior.P[np.ix_(m, m)] + R[np.ix_(m, m)]
        try:
            d2 = float(y @ np.linalg.solve(S, y))
        except np.linalg.LinAlgError:
            d2 = math.inf
        return d2, chi_square_quantile(int(m.size), self.false_alarm)

    def update(self, prior: Prior, z: np.ndarray, R: np.ndarray, observed: np.ndarray) -> None:
        """Fuse the measurement ``z`` (nq_pin,) of covariance ``R`` (nv, nv) on the ``observed`` (nv,) components."""
        nv = self.nv
        m = np.flatnonzero(observed & ~self.fixed)
        y_all = self.model.difference_pinocchio(prior.q, z)
        dx = np.zeros(2 * nv)
        P = prior.P
        if m.size:
            y = y_all[m]
            PHt = P[:, m]
            S = P[np.ix_(m, m)] + R[np.ix_(m, m)]
            K = np.linalg.solve(S, PHt.T).T  # (2 nv, m)
            dx = K @ y
            IKH = np.eye(2 * nv)
            IKH[:, m] -= K
            P = IKH @ P @ IKH.T + K @ R[np.ix_(m, m)] @ K.T  # Joseph form
        dx[:nv][self.fixed] = y_all[self.fixed]  # locked joints: the measurement's (encoders') value
        self.t = prior.t
        self.q = self.model.integrate_pinocchio(prior.q, dx[:nv])
        self.v = prior.v + dx[nv:]
        self.P = 0.5 * (P + P.T)
        self.seen |= observed & ~self.fixed
        self.last_measured = prior.t

    def published_covariance(self) -> tuple[np.ndarray, np.ndarray]:
        """(nv, nv) covariances of configuration and velocity, inf variance where never measured."""
        nv = self.nv
        P_q, P_v = self.P[:nv, :nv].copy(), self.P[nv:, nv:].copy()
        unknown = ~self.seen & ~self.fixed
        for P in (P_q, P_v):
            P[unknown, :] = 0.0
            P[:, unknown] = 0.0
            P[unknown, unknown] = np.inf
        return P_q, P_v


def rts_smooth(model: ArticulatedModel, steps: Sequence[FilterStep], fixed: np.ndarray) -> list[FilterStep]:
    """The fixed-interval smoothed estimates of a pass's steps (a step with ``F`` None starts a segment).

    Returns the steps with ``q``, ``v``, ``P`` replaced by the smoothed ones.
    """
    nv = model.nv
    free = np.flatnonzero(np.concatenate([~fixed, ~fixed]))
    out = list(steps)
    for k in range(len(steps) - 2, -1, -1):
        after = steps[k + 1]
        if after.F is None:  # k ends a segment
            continue
        here, smoothed = steps[k], out[k + 1]
        Pp = after.P_prior[np.ix_(free, free)]
        scale = np.sqrt(np.maximum(np.diag(Pp), 1e-300))
        PFt = (here.P @ after.F.T)[np.ix_(free, free)]
        # G = Pf F^T Pp^-1, solved in correlation form (the variances span many decades)
        G_free = np.linalg.solve((Pp / scale[:, None] / scale[None, :]).T, (PFt / scale[None, :]).T).T / scale[None, :]
        G = np.zeros((2 * nv, 2 * nv))
        G[np.ix_(free, free)] = G_free
        dx = np.concatenate([model.difference_pinocchio(after.q_prior, smoothed.q), smoothed.v - after.v_prior])
        delta = G @ dx
        P = here.P + G @ (smoothed.P - after.P_prior) @ G.T
        out[k] = here._replace(
            q=model.integrate_pinocchio(here.q, delta[:nv]), v=here.v + delta[nv:], P=0.5 * (P + P.T)
        )
    return out
