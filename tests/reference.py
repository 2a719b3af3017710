"""The estimator's frame in Python, from independent parts: the reference the compiled core is checked against.

Kinematics from Pinocchio (``computeJointJacobians``), projection and its Jacobian from OpenCV
(``cv2.projectPoints`` and ``cv2.fisheye.projectPoints`` of a point placed by the translation, whose
derivative with respect to the translation is d pixel / d P), and the Levenberg-Marquardt loop and the
covariance as the package computed them before the core (LAPACK's Cholesky). Only the tests use it.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import cv2
import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv, dpotrf, dpotri

import vvstrack as vt
from vvstrack.estimate import SolverStatus
from vvstrack.estimate.problem import Problem, Reprojection
from vvstrack.estimate.robust import RobustLoss
from vvstrack.estimate.solve import Solution, in_front, robust_scale
from vvstrack.rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix


def opencv_projection(camera: vt.Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and d(u, v)/dP (N, 2, 3) of points in F_c, by OpenCV."""
    pixels = np.empty((len(points), 2))
    jacobians = np.empty((len(points), 2, 3))
    K = camera.matrix
    for i, P in enumerate(points):
        if camera.distortion_model == "equidistant":
            uv, J = cv2.fisheye.projectPoints(
                np.zeros((1, 1, 3)), np.zeros(3), P.reshape(3, 1), K, np.array(camera.distortion)
            )
            d_translation = J[:, 11:14]  # columns: focal 2, centre 2, k 4, rotation 3, translation 3, skew
        else:
            uv, J = cv2.projectPoints(np.zeros((1, 3)), np.zeros(3), P.reshape(3, 1), K, np.array(camera.distortion))
            d_translation = J[:, 3:6]
        pixels[i] = uv.reshape(2)
        jacobians[i] = d_translation
    return pixels, jacobians


def reprojection(model: vt.ArticulatedModel, camera: vt.Camera, q_pin: np.ndarray) -> Reprojection:
    """Pixels, A = (d pixel / d P)(d P / d v) and depths: Pinocchio's Jacobians, OpenCV's projection."""
    positions, point_jacobians = model._jacobians_pin(q_pin)  # (p, 3), (p, 3, nv), masked by the supports
    pixels, D = opencv_projection(camera, positions)
    A = np.einsum("pij,pjk->pik", D, point_jacobians)
    return Reprojection(q_pin, pixels, A, positions[:, 2])


def covariance(A: np.ndarray, active: np.ndarray, sigma: float) -> tuple[np.ndarray, bool]:
    """``sigma^2 (A^T A)^-1`` by LAPACK's Cholesky (pseudo-inverse if singular), embedded in (nv, nv)."""
    nv = active.shape[0]
    information = A.T @ A
    factor, info = dpotrf(information, lower=0)
    diagonal = np.abs(factor.diagonal())
    full_rank = info == 0 and diagonal.min() > 1e-6 * diagonal.max()
    if full_rank:
        inverse, _ = dpotri(factor, lower=0)
        below = np.tril_indices(len(inverse), -1)
        inverse[below] = inverse.T[below]
    else:
        inverse = np.linalg.pinv(information, hermitian=True)
    out = np.zeros((nv, nv))
    out[np.ix_(active, active)] = sigma**2 * inverse
    return out, bool(full_rank)


def solve(
    model: vt.ArticulatedModel,
    evaluate: Callable[[np.ndarray], Reprojection],
    problem: Problem,
    start: Reprojection,
    *,
    loss: RobustLoss | None = None,
    noise_px: float = 1.0,
    max_iterations: int = 30,
    tolerance_px: float = 1e-3,
    min_depth: float = 0.01,
) -> Solution:
    """The projected Levenberg-Marquardt loop of :func:`vvstrack.estimate.solve.solve_least_squares`."""
    current = start
    if not problem.n_active:
        e = problem.error(current)
        n = problem.n_visible
        return Solution(current, float(e @ e), 0, SolverStatus.CONVERGED, np.ones(n), problem.marker_errors(current))
    scale = robust_scale(problem.marker_errors(current), noise_px) if loss is not None else noise_px

    def terms(r: Reprojection, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        e = problem.error(r)
        if loss is None:
            return e, np.empty(0), np.empty(0), float(e @ e)
        norms = problem.marker_errors(r)
        return e, norms, loss.weight(norms / s), float(2.0 * s * s * np.sum(loss.rho(norms / s)))

    def normal_equations(r: Reprojection, t: tuple) -> tuple[np.ndarray, ...]:
        A = problem.jacobian(r)
        e, _, w, _ = t
        WA = A * np.repeat(w, 2)[:, None] if len(w) else A
        H = A.T @ WA
        g = WA.T @ e
        return A, H, g, np.maximum(H.diagonal(), 1e-12 * max(float(H.max(initial=0.0)), 1.0))

    t = terms(current, scale)
    active = np.flatnonzero(problem.active)
    mu, iterations, status = 1e-6, 0, SolverStatus.MAX_ITERATIONS
    blocked = np.zeros(len(active), dtype=bool)
    A, H, g, diagonal = normal_equations(current, t)
    while iterations < max_iterations:
        iterations += 1
        free = ~blocked
        damped = H[np.ix_(free, free)].copy()
        damped.flat[:: damped.shape[0] + 1] += mu * diagonal[free]
        _, step, info = dposv(damped, g[free])
        if info != 0:
            mu *= 10.0
            if mu > 1e8:
                status = SolverStatus.STALLED
                break
            continue
        dv = np.zeros(model.nv)
        dv[active[free]] = -step
        newly = model.blocked_by_limits(current.q_pin, dv)[active] & free
        if newly.any():
            blocked |= newly
            continue
        moved = float(np.abs(A[:, free] @ step).max(initial=0.0))
        if moved < 1e-9:
            status = SolverStatus.CONVERGED
            break
        candidate = evaluate(model.clip_pinocchio(pin.integrate(model.model, current.q_pin, dv)))
        if in_front(candidate, min_depth):
            new = terms(candidate, scale)
            if new[3] <= t[3]:
                current = candidate
                mu = max(mu * 0.1, 1e-9)
                if moved < tolerance_px:
                    t = new
                    status = SolverStatus.CONVERGED
                    break
                if loss is not None:
                    scale = robust_scale(new[1], noise_px)
                    new = terms(current, scale)
                t = new
                blocked[:] = False
                A, H, g, diagonal = normal_equations(current, t)
                continue
        mu *= 10.0
        if mu > 1e8:
            status = SolverStatus.STALLED
            break
    weights = t[2] if loss is not None else np.ones(problem.n_visible)
    return Solution(current, float(t[0] @ t[0]), iterations, status, weights, problem.marker_errors(current))


class VvsStep(NamedTuple):
    """One integration step.

    Attributes:
        q_pin: configuration after the step (Pinocchio layout, joints not yet clipped).
        velocity: (nv,) the tangent velocity v_k of eq. 5.
        base_velocity: (3,) pdot_k, the base velocity in F_c [m/s], kept for the next trapezoid.
    """

    q_pin: np.ndarray
    velocity: np.ndarray
    base_velocity: np.ndarray


def vvs_velocity(
    A: np.ndarray,
    e: np.ndarray,
    gain: float,
    feedforward: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 5 on the active columns: ``-gain A^+ e (+ A^+ sdot*)``, robustly weighted when asked.

    With per-marker weights W (IRLS weights of a robust loss) the pseudo-inverse is the weighted one,
    ``(W^1/2 A)^+ W^1/2``, as in robust virtual visual servoing (Comport et al. 2006).

    Args:
        A: (2 m, k) articulation matrix.
        e: (2 m,) error ``s(q) - s*`` [px].
        gain: lambda [1/s].
        feedforward: (2 m,) ``sdot*`` [px/s], or None.
        weights: (m,) marker weights in [0, 1], or None for all 1.
    """
    target = -gain * e if feedforward is None else feedforward - gain * e
    if weights is not None:
        root = np.repeat(np.sqrt(weights), 2)
        A = A * root[:, None]
        target = target * root
    return np.linalg.lstsq(A, target, rcond=1e-10)[0]


def integrate_trapezoid(
    model: vt.ArticulatedModel,
    q_pin: np.ndarray,
    velocity: np.ndarray,
    previous_velocity: np.ndarray,
    previous_base_velocity: np.ndarray,
    Ts: float,
) -> VvsStep:
    """Eq. 6: trapezoid for position and joints, exponential map for the orientation."""
    R = matrix_from_quaternion_xyzw(q_pin[3:7])
    base_velocity = R @ velocity[:3]
    new = np.array(q_pin)
    new[:3] = q_pin[:3] + (base_velocity + previous_base_velocity) * (Ts / 2.0)
    new[3:7] = quaternion_xyzw_from_matrix(R @ matrix_from_rotation_vector(velocity[3:6] * Ts))
    joint_step = np.zeros(model.nv)
    joint_step[6:] = (velocity[6:] + previous_velocity[6:]) * (Ts / 2.0)
    if model.nv > 6:
        joints = pin.integrate(model.model, q_pin, joint_step)
        new[7:] = joints[7:]
    return VvsStep(new, velocity, base_velocity)
