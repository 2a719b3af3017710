"""The estimator's frame in Python, from independent parts: the reference the compiled core is checked against.

Kinematics from Pinocchio (``computeJointJacobians``), projection and its Jacobian from OpenCV
(``cv2.projectPoints`` and ``cv2.fisheye.projectPoints`` of a point placed by the translation, whose
derivative with respect to the translation is d pixel / d P), and the Levenberg-Marquardt loop and the
covariance as the package computed them before the core (LAPACK's Cholesky). Only the tests use it.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import cv2
import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv, dpotrf, dpotri
from scipy.ndimage import map_coordinates
from scipy.optimize import root

import vvstrack as vt
from vvstrack.estimate import SolverStatus
from vvstrack.estimate.problem import Problem, Reprojection
from vvstrack.estimate.robust import RobustLoss
from vvstrack.estimate.solve import Solution, in_front
from vvstrack.rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix


def robust_scale(norms: np.ndarray, noise_px: float) -> float:
    """The robust loss's scale: the residuals' median spread (median norm / sqrt(2 ln 2)), at least the noise."""
    if not len(norms):
        return noise_px
    return max(noise_px, float(np.median(norms)) / 1.1774100225154747)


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


def blocked_by_limits(model: vt.ArticulatedModel, q_pin: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """(nv,) True for the bounded joints that sit at a limit (Pinocchio q) and that ``dv`` pushes beyond it."""
    blocked = np.zeros(model.nv, dtype=bool)
    for k, name in enumerate(model.joint_names):
        if model.joint_types[name] == "continuous":
            continue
        lower, upper = model.joint_limits[name]
        value, d = q_pin[model._idx_q[k]], dv[model.velocity_index[name]]
        at_lower = value <= lower + 1e-12 * (1.0 + abs(lower))
        at_upper = value >= upper - 1e-12 * (1.0 + abs(upper))
        blocked[model.velocity_index[name]] = (at_lower and d < 0.0) or (at_upper and d > 0.0)
    return blocked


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
        newly = blocked_by_limits(model, current.q_pin, dv)[active] & free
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


# -- ring measurement -------------------------------------------------------------------------------
# The detector's measurement as it was written in numpy, one ring at a time (the core decides the passes,
# the refit and the blur correction per ring), with exact bilinear sampling (scipy) instead of OpenCV's
# remap (1/32 px steps, 8-bit output), and the undistortion solved by scipy's root finder through
# OpenCV's projection.

_RAYS = 48
_SAMPLES = 13
_DIRECTIONS = np.stack(
    (np.cos(np.arange(_RAYS) * 2 * np.pi / _RAYS), np.sin(np.arange(_RAYS) * 2 * np.pi / _RAYS)), axis=1
)
_BLUR_CORRECTION_PX2 = 1.5
_BLUR_FIT_PX2 = 4.0


def bilinear(grey: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Grey levels at (X, Y) by bilinear interpolation, the border replicated (scipy's map_coordinates)."""
    return map_coordinates(grey.astype(float), [Y.ravel(), X.ravel()], order=1, mode="nearest").reshape(X.shape)


def normalised(camera: vt.Camera, pixel: np.ndarray) -> np.ndarray:
    """Undistorted normalised coordinates of a pixel: OpenCV's projection of (x, y, 1) solved by scipy."""
    if not np.all(np.isfinite(pixel)):
        return np.full(2, np.nan)
    guess = ((pixel[0] - camera.cx) / camera.fx, (pixel[1] - camera.cy) / camera.fy)
    result = root(lambda xy: opencv_projection(camera, np.array([[xy[0], xy[1], 1.0]]))[0][0] - pixel, guess,
                  method="hybr", options={"xtol": 1e-15})  # fmt: skip
    return result.x


def measure(detector, grey, centres, conics, passes=1, radii=None):  # noqa: ANN001, ANN201
    """The detector's measurement of k candidate rings, each on its own (see the section's comment)."""
    k = len(centres)
    parts = []
    for i in range(k):
        one = None if radii is None else radii[[i, k + i]]
        parts.append(measure_batch(detector, grey, centres[[i]], conics[[i, k + i]], passes, one))
    return tuple(None if parts[0][n] is None else np.concatenate([p[n] for p in parts]) for n in range(10))


class EdgeSamples(NamedTuple):
    """Sub-pixel edge crossings along the rays of k rings (2k rows: outer edges, then inner edges).

    Attributes:
        x, y: (2k, R) edge points [px].
        valid: (2k, R) rays with a clear crossing.
        level: (2k, R) the mid-grey of each ray [grey levels].
        radius: (2k, R) distance of each crossing from its ring's centre [px].
        slope: (2k, R) grey-level slope at the crossing [grey levels / px] (for the blur).
        contrast: (2k, R) half the difference of the light and dark levels [grey levels].
    """

    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    level: np.ndarray
    radius: np.ndarray
    slope: np.ndarray
    contrast: np.ndarray


def fit_conics(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray, reject: float = 0.5, refit_above: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ellipses through edge points, with one pass of outlier rejection.

    Points are centred and scaled per ring, then ``a x^2 + b xy + c y^2 + d x + e y = 1`` is solved in the
    least-squares sense; with the origin inside the ellipse this algebraic fit is well conditioned and,
    for points all around the ellipse, unbiased to first order. Points farther than
    ``max(reject, 3 sigma)`` from the first fit are dropped and the fit repeated.

    Args:
        x: (k, N) first coordinates of the edge points.
        y: (k, N) second coordinates.
        weights: (k, N) 1 for a point to use, 0 for a missing one.
        reject: smallest rejection distance, in the points' unit.
        refit_above: skip the second fit when no point lies farther than this from the first (the common
            case of a clean ring; 0 always refits).

    Returns:
        conics: (k, 3, 3) in the points' coordinates.
        rms: (k,) RMS geometric distance of the kept points to their ellipse (NaN with under 6 points).
    """
    w = weights.astype(float)
    count = np.maximum(w.sum(axis=1), 1.0)
    mx = np.sum(w * x, axis=1) / count
    my = np.sum(w * y, axis=1) / count
    xc = x - mx[:, None]
    yc = y - my[:, None]
    scale = np.sqrt(np.sum(w * (xc * xc + yc * yc), axis=1) / count)
    scale = np.where(scale > 0, scale, 1.0)
    xc /= scale[:, None]
    yc /= scale[:, None]
    phi = np.stack((xc * xc, xc * yc, yc * yc, xc, yc), axis=1)  # (k, 5, N)
    for attempt in range(2):
        weighted = phi * w[:, None, :]
        normal = weighted @ phi.transpose(0, 2, 1) + 1e-12 * np.eye(5)
        p = np.linalg.solve(normal, weighted.sum(axis=2)[..., None])  # (k, 5, 1)
        a, b, c, d, e = (p[:, i] for i in range(5))
        algebraic = (p.transpose(0, 2, 1) @ phi)[:, 0] - 1.0
        gradient = np.hypot(2 * a * xc + b * yc + d, b * xc + 2 * c * yc + e)
        distance = np.abs(algebraic) / np.maximum(gradient, 1e-12) * scale[:, None]
        sigma = np.sqrt(np.sum(w * distance * distance, axis=1) / np.maximum(w.sum(axis=1), 1.0))
        if attempt == 1 or (refit_above > 0 and np.max(w * distance, initial=0.0) <= refit_above):
            break
        w = w * (distance <= np.maximum(reject, 3.0 * sigma)[:, None])
    kept = w.sum(axis=1)
    rms = np.sqrt(np.sum(w * distance * distance, axis=1) / np.maximum(kept, 1.0))
    rms[kept < 6] = np.nan
    p = p[..., 0]
    # the conic in scaled coordinates x_n = T x, then C = T^T C_n T
    Cn = np.empty((len(p), 3, 3))
    Cn[:, 0, 0], Cn[:, 0, 1], Cn[:, 1, 1] = p[:, 0], p[:, 1] / 2, p[:, 2]
    Cn[:, 0, 2], Cn[:, 1, 2], Cn[:, 2, 2] = p[:, 3] / 2, p[:, 4] / 2, -1.0
    Cn[:, 1, 0], Cn[:, 2, 0], Cn[:, 2, 1] = Cn[:, 0, 1], Cn[:, 0, 2], Cn[:, 1, 2]
    T = np.zeros((len(p), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = 1.0 / scale
    T[:, 0, 2] = -mx / scale
    T[:, 1, 2] = -my / scale
    T[:, 2, 2] = 1.0
    return T.transpose(0, 2, 1) @ Cn @ T, rms


def ellipses_from_conics(conics: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, semi-axes and orientation of ellipse conics (closed form).

    Returns:
        centres: (k, 2); NaN where the conic is not a real ellipse.
        axes: (k, 2) semi-major, semi-minor.
        angles: (k,) angle of the major axis from the u axis [rad].
    """
    a, b, c = conics[:, 0, 0], conics[:, 0, 1], conics[:, 1, 1]
    d, e, f = conics[:, 0, 2], conics[:, 1, 2], conics[:, 2, 2]
    with np.errstate(all="ignore"):
        det = a * c - b * b
        x0 = (b * e - c * d) / det
        y0 = (b * d - a * e) / det
        scale = -1.0 / (f + d * x0 + e * y0)  # (x - x0)^T (scale A) (x - x0) = 1
        mean = 0.5 * (a + c) * scale
        spread = np.hypot(0.5 * (a - c), b) * np.abs(scale)
        small, large = mean - spread, mean + spread  # eigenvalues of scale A
        axes = np.stack((1.0 / np.sqrt(small), 1.0 / np.sqrt(large)), axis=1)
        angles = 0.5 * np.arctan2(2 * b * scale, (a - c) * scale) + 0.5 * np.pi
    centres = np.stack((x0, y0), axis=1)
    bad = ~((det > 0) & (small > 0))
    centres[bad] = np.nan
    axes[bad] = np.nan
    return centres, axes, np.where(angles > 0.5 * np.pi, angles - np.pi, angles)


def ellipse_radii(conics: np.ndarray, centres: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Distance from ``centres`` (k, 2) to the ellipse along unit directions ``(dx, dy)`` (R,): (k, R).

    The centre must be inside the ellipse (true for a ring's centre and both of its ellipses).
    """
    a, b, c = conics[:, 0, 0, None], conics[:, 0, 1, None], conics[:, 1, 1, None]
    d, e, f = conics[:, 0, 2, None], conics[:, 1, 2, None], conics[:, 2, 2, None]
    x, y = centres[:, 0, None], centres[:, 1, None]
    value = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
    quadratic = a * (dx * dx) + 2 * b * (dx * dy) + c * (dy * dy)
    linear = dx * (a * x + b * y + d) + dy * (b * x + c * y + e)
    with np.errstate(invalid="ignore"):
        # quadratic s^2 + 2 linear s + value = 0, the positive root
        return (-linear + np.sqrt(linear * linear - quadratic * value)) / quadratic


def projective_centres(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Image of the common centre of two concentric circles from their image conics: (k, 2).

    With the circles' plane mapped to the image by a homography H, ``C_outer^-1 C_inner`` equals
    ``H diag(1, 1, r_inner^2 / r_outer^2) H^-1`` up to scale, so the eigenvector of its simple
    eigenvalue is ``H (0, 0, 1)``, the projected centre. (With noise the double eigenvalue splits by a
    few percent; the simple one stays apart, which is why the eigenvector is taken rather than a
    rank-one closed form.) The centre differs from the ellipses' centres by tenths of a pixel on
    tilted rings.
    """
    try:
        M = np.linalg.solve(outer, inner)
        bad = None
    except np.linalg.LinAlgError:  # a degenerate fit: answer NaN for it, not for the others
        bad = ~(np.abs(np.linalg.det(outer)) > 1e-300)
        M = np.linalg.solve(np.where(bad[:, None, None], np.eye(3), outer), inner)
    if not np.all(np.isfinite(M)):
        bad = ~np.all(np.isfinite(M), axis=(1, 2)) if bad is None else bad | ~np.all(np.isfinite(M), axis=(1, 2))
        M = np.where(bad[:, None, None], np.eye(3), M)
    eigenvalues, eigenvectors = np.linalg.eig(M)
    eigenvalues = eigenvalues.real
    simple = np.argmax(np.abs(3.0 * eigenvalues - eigenvalues.sum(axis=1, keepdims=True)), axis=1)  # the odd one
    v = eigenvectors.real[np.arange(len(M)), :, simple]
    with np.errstate(all="ignore"):
        centres = v[:, :2] / v[:, 2:3]
    if bad is not None:
        centres[bad] = np.nan
    return centres


def ring_edges(
    detector, grey: np.ndarray, centres: np.ndarray, conics: np.ndarray, radii: np.ndarray | None = None
) -> EdgeSamples:
    """Sub-pixel crossings of the edges with the local mid-grey along rays from the centres.

    Args:
        grey: the image.
        centres: (k, 2) ring centres [px].
        conics: (2k, 3, 3) outer conics, then inner conics (the current estimates of the edges).
        radii: (2k, R) where along each ray the edges are expected [px] (default: from the conics).

    Returns:
        The crossings, outer edges first (:class:`EdgeSamples`).
    """
    k = len(centres)
    R, S = _RAYS, _SAMPLES
    dx, dy = _DIRECTIONS[:, 0], _DIRECTIONS[:, 1]
    both = np.concatenate((centres, centres))
    r = ellipse_radii(conics, both, dx, dy) if radii is None else radii  # (2k, R)
    half_width = np.clip(0.45 * (r[:k] - r[k:]), 0.8, 4.5)
    step = np.concatenate((half_width, -half_width)) * (2.0 / (S - 1))  # profiles run dark to light
    samples = (r - step * (S // 2))[..., None] + step[..., None] * np.arange(S)  # (2k, R, S)
    M = 2 * k * R
    X = both[:, 0, None, None] + samples * dx[:, None]
    Y = both[:, 1, None, None] + samples * dy[:, None]
    profiles = bilinear(grey, X, Y).reshape(M, S)
    height, width = grey.shape
    dark = profiles[:, 0] + profiles[:, 1]
    light = profiles[:, -1] + profiles[:, -2]
    level = 0.25 * (dark + light)
    above = profiles >= level[:, None]
    crossing = ~above[:, :-1] & above[:, 1:]
    j = np.argmax(crossing, axis=1)
    rows = np.arange(M)
    p0 = profiles[rows, j]
    rise = profiles[rows, j + 1] - p0
    steps = step.reshape(M)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = samples.reshape(M, S)[rows, j] + (level - p0) / rise * steps
    contrast = 0.5 * (light - dark)
    valid = crossing[rows, j] & (contrast >= detector.options.min_contrast)
    X, Y = X.reshape(M, S), Y.reshape(M, S)  # rays leaving the image: not edges (every ray checked)
    valid &= (X[:, 0] >= 0) & (X[:, -1] >= 0) & (X[:, 0] <= width - 1) & (X[:, -1] <= width - 1)
    valid &= (Y[:, 0] >= 0) & (Y[:, -1] >= 0) & (Y[:, 0] <= height - 1) & (Y[:, -1] <= height - 1)
    s = np.where(valid, s, 0.0).reshape(2 * k, R)
    shape = (2 * k, R)
    return EdgeSamples(
        both[:, 0, None] + s * dx,
        both[:, 1, None] + s * dy,
        valid.reshape(shape),
        level.reshape(shape),
        s,
        (rise / np.abs(steps)).reshape(shape),
        contrast.reshape(shape),
    )


def deblurred(edges: EdgeSamples, centres: np.ndarray, conics: np.ndarray) -> tuple[EdgeSamples, np.ndarray]:
    """Edge points moved back out by the shrinking a blur causes on curved edges.

    A symmetric blur moves the mid-grey crossing of a curved edge inwards by ``v_t / (2 R)``, with R the
    edge's radius and ``v_t`` the blur's variance along the edge's tangent; blur along the normal only
    widens the edge. Each ring's blur is a 2 x 2 covariance (motion blur is strongly anisotropic),
    fitted to the variances along the rays, ``n^T S n``, that the edge slopes measure (both edges of a
    ring see the same blur). Inner and outer edges, of different radii, shrink differently, which would
    bias the projective centre. Rings blurred by less than :data:`_BLUR_CORRECTION_PX2` keep their points.

    Returns:
        The corrected edges, and each ring's largest blur variance [px^2].
    """
    k = len(centres)
    if not k:
        return edges, np.zeros(0)
    dx, dy = _DIRECTIONS[:, 0], _DIRECTIONS[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        along = (edges.contrast / (edges.slope * np.sqrt(2 * np.pi))) ** 2  # (2k, R) variance along the ray
        usable = edges.valid & (along < 100.0)
        mean = np.sum(np.where(usable, along, 0.0), axis=1) / np.maximum(usable.sum(axis=1), 1)
        mean = np.fmax(mean[:k], mean[k:])
        if not np.any(mean > 0.8 * _BLUR_CORRECTION_PX2):  # sharp rings (the common case): nothing to do
            return edges, mean
        # a ray crossing the edge obliquely (a tilted ring) sees it wider by 1 / cos: back to the normal
        gx = conics[:, 0, 0, None] * edges.x + conics[:, 0, 1, None] * edges.y + conics[:, 0, 2, None]
        gy = conics[:, 1, 0, None] * edges.x + conics[:, 1, 1, None] * edges.y + conics[:, 1, 2, None]
        cosine = np.abs(gx * dx + gy * dy) / np.hypot(gx, gy)
        along = along * np.where(np.isfinite(cosine), cosine, 1.0) ** 2
    use = edges.valid & np.isfinite(along) & (along < 100.0)
    use = np.concatenate((use[:k], use[k:]), axis=1)  # (k, 2R): both edges of each ring
    variance = np.concatenate((along[:k], along[k:]), axis=1)
    basis = np.stack((np.tile(dx * dx, 2), np.tile(2 * dx * dy, 2), np.tile(dy * dy, 2)), axis=1)  # (2R, 3)
    weighted = basis[None] * use[..., None]  # (k, 2R, 3)
    normal = np.einsum("kri,krj->kij", weighted, weighted) + 1e-9 * np.eye(3)
    sxx, sxy, syy = np.linalg.solve(normal, np.einsum("kri,kr->ki", weighted, np.where(use, variance, 0.0))[..., None])[
        ..., 0
    ].T
    largest = 0.5 * (sxx + syy) + np.hypot(0.5 * (sxx - syy), sxy)
    blurred = largest > _BLUR_CORRECTION_PX2
    if not blurred.any():
        return edges, largest
    tangent = np.clip(sxx[:, None] * dy * dy - 2 * sxy[:, None] * dx * dy + syy[:, None] * dx * dx, 0.0, None)
    tangent = np.concatenate((tangent, tangent))  # (2k, R)
    shift = np.where(
        np.concatenate((blurred, blurred))[:, None] & edges.valid,
        tangent / (2.0 * np.maximum(edges.radius, 1.0)),
        0.0,
    )
    radius = edges.radius + shift
    both = np.concatenate((centres, centres))
    return edges._replace(x=both[:, 0, None] + radius * dx, y=both[:, 1, None] + radius * dy, radius=radius), largest


def measure_batch(
    detector,
    grey: np.ndarray,
    centres: np.ndarray,
    conics: np.ndarray,
    passes: int = 1,
    radii: np.ndarray | None = None,
) -> tuple:
    """Measure candidate rings and test them; returns all of them and the mask of accepted ones.

    Args:
        grey: the image.
        centres: (k, 2) first guesses of the centres [px].
        conics: (2k, 3, 3) first guesses of the outer, then inner, edges.
        passes: at most this many measurements, until the centre moves by less than 0.3 px.
        radii: (2k, R) first guesses of the edges along the rays (default: from the conics).
    """
    k = len(centres)
    for _ in range(passes):
        edges, blur_variance = deblurred(ring_edges(detector, grey, centres, conics, radii), centres, conics)
        conics, rms = fit_conics(edges.x, edges.y, edges.valid, refit_above=0.5)
        moved = projective_centres(conics[:k], conics[k:])
        shift = np.linalg.norm(moved - centres, axis=1)
        centres = np.where(np.isfinite(moved), moved, centres)
        radii = None
        if not np.any(shift > 0.3):
            break
    e, axes, _ = ellipses_from_conics(conics)
    R = _RAYS
    valid, level = edges.valid, edges.level
    count = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        outer_axes, inner_axes = axes[:k], axes[k:]
        # per ring: fit residual / size, ratio error, off-centre, shape mismatch (all small for a ring);
        # a blurred ring is not an ellipse any more (motion blur draws a stadium): the fit tolerance
        # grows with the blur measured on the ring's own edges
        fit = np.fmax(rms[:k] / outer_axes[:, 1], rms[k:] / (inner_axes[:, 1] + 1.0))
        options = detector.options
        fit_tolerance = options.max_fit_error * (1.0 + np.clip(blur_variance, 0.0, 16.0) / _BLUR_FIT_PX2)
        ratio_error = np.abs(np.sqrt(np.prod(inner_axes, axis=1) / np.prod(outer_axes, axis=1)) / detector.ratio - 1.0)
        offcentre = np.linalg.norm(e[:k] - e[k:], axis=1) / outer_axes[:, 1]
        shape = np.abs(inner_axes[:, 1] / inner_axes[:, 0] - outer_axes[:, 1] / outer_axes[:, 0])
        fraction = np.fmin(count[:k], count[k:]) / R
        # a blurred ring must be measured nearly all round (where rays fail, the blur outgrew the profiles)
        # and keep its two ellipses concentric to half the usual tolerance
        blurred = blur_variance > _BLUR_CORRECTION_PX2
        needed = np.where(blurred, np.maximum(options.min_edge_fraction, 0.9), options.min_edge_fraction)
        ok = (
            (fraction >= needed)
            & (fit <= fit_tolerance)
            & (ratio_error <= options.ratio_tolerance)
            & (offcentre <= np.where(blurred, 0.5, 1.0) * options.max_offcentre)
            & (shape <= options.max_shape_mismatch)
            & (2 * outer_axes[:, 0] <= options.max_diameter_px)
            & np.all((centres >= 0) & (centres <= (grey.shape[1] - 1, grey.shape[0] - 1)), axis=1)
        )
        agreement = np.clip(1.0 - fit / fit_tolerance, 0.0, 1.0)
        agreement *= np.clip(1.0 - ratio_error / options.ratio_tolerance, 0.0, 1.0)
        quality = (count[:k] * count[k:] / R**2) * np.sqrt(agreement)
        weights = valid[:k] | valid[k:]  # mean mid-grey of the ring's good rays
        thresholds = np.sum(weights * (level[:k] + level[k:]), axis=1) / (2.0 * np.sum(weights, axis=1))
        # a Gaussian-blurred step of contrast C has the largest slope C / (sigma sqrt(2 pi))
        blur_rays = np.where(valid[:k], edges.contrast[:k] / (edges.slope[:k] * np.sqrt(2 * np.pi)), 0.0)
        blur = np.sum(blur_rays, axis=1) / np.maximum(count[:k], 1)
    quality = np.where(quality > 0, quality, 0.0)
    outer_n = inner_n = None
    if detector._undistort:
        centres, outer_n, inner_n = undistorted(detector, edges, centres)
    edge_radii = np.stack((edges.radius[:k], edges.radius[k:]), axis=1)
    return centres, conics[:k], conics[k:], quality, thresholds, blur, edge_radii, ok, outer_n, inner_n


def undistorted(detector, edges: EdgeSamples, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ellipses refitted in undistorted normalised coordinates; the exact centre mapped back to pixels."""
    assert detector.camera is not None
    k = len(centres)
    x, y = edges.x, edges.y
    xy = np.array([normalised(detector.camera, p) for p in np.column_stack((x.reshape(-1), y.reshape(-1)))])
    conics, _ = fit_conics(
        xy[:, 0].reshape(x.shape), xy[:, 1].reshape(x.shape), edges.valid, reject=0.5 / detector.camera.fx
    )
    centre_n = projective_centres(conics[:k], conics[k:])
    pixels = detector.camera.project(np.column_stack((centre_n, np.ones(k))))
    return np.where(np.isfinite(pixels), pixels, centres), conics[:k], conics[k:]


def _conics_from_moments(centres: np.ndarray, covariances: np.ndarray, grow: np.ndarray) -> np.ndarray:
    """Ellipse conics of filled regions from their centroid and second moments, axes grown by ``grow``."""
    eigenvalues, eigenvectors = np.linalg.eigh(covariances)
    axes = 2.0 * np.sqrt(np.maximum(eigenvalues, 1e-6)) + grow[:, None]
    axes = np.maximum(axes, 0.5)
    Q = np.einsum("kij,kj,klj->kil", eigenvectors, 1.0 / axes**2, eigenvectors)
    C = np.empty((len(centres), 3, 3))
    C[:, :2, :2] = Q
    b = -np.einsum("kij,kj->ki", Q, centres)
    C[:, :2, 2] = b
    C[:, 2, :2] = b
    C[:, 2, 2] = np.einsum("ki,kij,kj->k", centres, Q, centres) - 1.0
    return C


def candidates(
    detector, image: np.ndarray, threshold: float, scale: float, offset: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dark regions with one white hole that pass the moment tests; centres and conics in full pixels."""
    _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY_INV)
    contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
    links = hierarchy[0]
    lengths = np.fromiter(map(len, contours), dtype=np.intp, count=len(contours))
    holes = np.flatnonzero(links[:, 3] >= 0)
    parents = links[holes, 3]
    d_min = detector.options.min_diameter_px / scale
    d_max = detector.options.max_diameter_px / scale
    r = detector.ratio
    keep = (
        (lengths[holes] >= max(0.5 * math.pi * r * d_min, 4))
        & (lengths[parents] >= 0.5 * math.pi * d_min)
        & (lengths[parents] <= 1.5 * math.pi * d_max)
        & (lengths[holes] >= 0.4 * r * lengths[parents])
        & (lengths[holes] <= min(2.0 * r, 0.95) * lengths[parents] + 4)
    )
    rows = []
    low_ratio, high_ratio = 0.3 * r * r, min(2.5 * r * r, 0.9)
    for hole, parent in zip(holes[keep].tolist(), parents[keep].tolist()):
        mo = cv2.moments(contours[parent])
        mi = cv2.moments(contours[hole])
        area_o, area_i = mo["m00"], mi["m00"]
        if area_o <= 0 or area_i <= 0 or not low_ratio <= area_i / area_o <= high_ratio:
            continue
        xo, yo = mo["m10"] / area_o, mo["m01"] / area_o
        xi, yi = mi["m10"] / area_i, mi["m01"] / area_i
        a20, a11, a02 = mo["mu20"] / area_o, mo["mu11"] / area_o, mo["mu02"] / area_o
        smallest = 0.5 * (a20 + a02) - math.hypot(0.5 * (a20 - a02), a11)
        minor = 2.0 * math.sqrt(max(smallest, 0.0))
        if minor < 0.25 * d_min or math.hypot(xo - xi, yo - yi) > 0.25 * minor + 1.0:
            continue
        # a filled ellipse's area is 4 pi sqrt(det C): rings and their holes fill theirs
        if not 0.8 < area_o / (4 * math.pi * math.sqrt(max(a20 * a02 - a11 * a11, 1e-12))) < 1.2:
            continue
        rows.append((xo, yo, a20, a11, a02, xi, yi, mi["mu20"] / area_i, mi["mu11"] / area_i, mi["mu02"] / area_i))
    if not rows:
        return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
    m = np.array(rows)
    k = len(rows)
    centres = np.concatenate((m[:, 0:2], m[:, 5:7])) * scale + offset
    covariances = np.concatenate((m[:, 2:5], m[:, 7:10])) * scale**2
    covariances = covariances[:, [0, 1, 1, 2]].reshape(-1, 2, 2)
    # contours run through the dark pixels along each edge: the edges lie half a pixel beyond
    grow = np.concatenate((np.full(k, 0.5 * scale), np.full(k, -0.5 * scale)))
    conics = _conics_from_moments(centres, covariances, grow)
    return centres[:k], conics[:k], conics[k:]
