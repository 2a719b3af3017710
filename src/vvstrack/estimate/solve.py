r"""Converged mode: Levenberg-Marquardt on the VVS error, to a tolerance, warm-started; robust when asked.

Each iteration solves ``(A^T W A + mu diag(A^T W A)) dv = -A^T W e`` on the active columns, moves on
the manifold with ``q <- clip(integrate(q, dv))`` and keeps the step only if it lowers the objective with
every marker still in front of the camera. With mu -> 0 and W = I this is Gauss-Newton, the limit of
the paper's law (eq. 5) with an infinite gain.

The objective is :math:`\sum_i 2 s^2 \rho(\|e_i\| / s)` over the visible markers: the sum of squares
``||e||^2`` for the default squared loss; with a robust loss (:mod:`vvstrack.estimate.robust`) W holds
the IRLS weights ``w(||e_i|| / s)``, recomputed after every accepted step, and the scale ``s`` starts
from the residuals' own spread (median) and shrinks to the noise as the fit converges, so a poor start
does not freeze the weights. A joint held at a limit by the step is taken out of the step (projected
LM), so a constrained minimum converges instead of stalling.
"""

from __future__ import annotations

from enum import Enum
from typing import Callable, NamedTuple

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from ..model import ArticulatedModel
from .problem import Problem, Reprojection
from .robust import RobustLoss

#: Median of the norm of a 2D standard Gaussian, sqrt(2 ln 2): median residual norm / this ~ sigma.
_MEDIAN_NORM = 1.1774100225154747
_MAX_DAMPING = 1e8


class SolverStatus(str, Enum):
    """How a solve ended."""

    CONVERGED = "converged"  # the last step moved no marker by more than the tolerance (or none was needed)
    MAX_ITERATIONS = "max_iterations"  # the iteration budget ran out first
    STALLED = "stalled"  # no step lowered the objective any more, the damping reached its cap

    def __str__(self) -> str:
        return self.value


class Solution(NamedTuple):
    """Result of a converged solve.

    Attributes:
        reprojection: at the final configuration (``reprojection.q_pin``).
        cost: ``||e||^2`` there, unweighted [px^2].
        iterations: linear solves done.
        status: how it ended (:class:`SolverStatus`).
        weights: (m,) the final weight of each visible marker (all 1 without a robust loss).
    """

    reprojection: Reprojection
    cost: float
    iterations: int
    status: SolverStatus
    weights: np.ndarray

    @property
    def converged(self) -> bool:
        """The solve reached its tolerance (not a stall, not the iteration budget)."""
        return self.status is SolverStatus.CONVERGED


def in_front(reprojection: Reprojection, min_depth: float) -> bool:
    """Every marker of the model at least ``min_depth`` [m] in front of the camera."""
    return bool(reprojection.depths.min() > min_depth)


def solve_normal_equations(H: np.ndarray, g: np.ndarray) -> np.ndarray | None:
    """``H^-1 g`` for a symmetric positive definite H by Cholesky (LAPACK dposv); None if not SPD."""
    _, x, info = dposv(H, g)
    return x if info == 0 else None


class _Terms(NamedTuple):
    e: np.ndarray  # (2m,) error
    norms: np.ndarray  # (m,) per-marker residual norms
    weights: np.ndarray  # (m,)
    objective: float


def _terms(problem: Problem, reprojection: Reprojection, loss: RobustLoss | None, scale: float) -> _Terms:
    e = problem.error(reprojection)
    if loss is None:
        return _Terms(e, np.empty(0), np.empty(0), float(e @ e))
    norms = problem.marker_errors(reprojection)
    r = norms / scale
    return _Terms(e, norms, loss.weight(r), float(2.0 * scale * scale * np.sum(loss.rho(r))))


def robust_scale(norms: np.ndarray, noise_px: float) -> float:
    """The scale of the robust loss: the residuals' median spread, never below the pixel noise [px]."""
    if not len(norms):
        return noise_px
    return max(noise_px, float(np.median(norms)) / _MEDIAN_NORM)


def solve_least_squares(
    model: ArticulatedModel,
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
    """Minimise the (robust) reprojection objective from ``start`` (a reprojection at the initial configuration).

    Gauss-Newton converges quadratically near the minimum, so once an accepted step moved no visible
    marker by more than ``tolerance_px`` the next one would move them by about its square: the solve
    stops there without spending another evaluation.

    Args:
        model: the articulated model (for ``integrate`` and the joint limits).
        evaluate: configuration (Pinocchio layout) -> its reprojection.
        problem: measurements, visible rows, active columns.
        start: reprojection at the starting configuration.
        loss: a robust loss on the per-marker residual, or None for least squares.
        noise_px: the pixel noise [px], the smallest scale of the robust loss.
        max_iterations: at most this many linear solves.
        tolerance_px: stop after an accepted step that moved no visible marker by more than this [px].
        min_depth: markers must stay this far in front of the camera [m].
    """
    current = start
    if not problem.n_active:  # every column locked or unobserved: nothing to move
        e = problem.error(current)
        return Solution(current, float(e @ e), 0, SolverStatus.CONVERGED, np.ones(problem.n_visible))
    scale = noise_px
    if loss is not None:
        scale = robust_scale(problem.marker_errors(current), noise_px)
    terms = _terms(problem, current, loss, scale)
    active = np.flatnonzero(problem.active)
    mu = 1e-6
    blocked = np.zeros(len(active), dtype=bool)  # joints held at a limit by the current step
    iterations = 0
    status = SolverStatus.MAX_ITERATIONS
    A, H, g, diagonal = _normal_equations(problem, current, terms)
    while iterations < max_iterations:
        iterations += 1
        free = ~blocked
        if free.all():
            damped = H.copy()
            damped.flat[:: H.shape[0] + 1] += mu * diagonal
            step = solve_normal_equations(damped, g)
        else:
            damped = H[np.ix_(free, free)].copy()
            damped.flat[:: damped.shape[0] + 1] += mu * diagonal[free]
            step = solve_normal_equations(damped, g[free])
        if step is None:
            mu *= 10.0
            if mu > _MAX_DAMPING:
                status = SolverStatus.STALLED
                break
            continue
        dv = np.zeros(model.nv)
        dv[active[free]] = -step
        newly = model.blocked_by_limits(current.q_pin, dv)[active] & free
        if newly.any():
            blocked |= newly  # these joints sit at a limit the step pushes through: solve without them
            continue
        moved = float(np.abs(A[:, free] @ step).max(initial=0.0))
        if moved < 1e-9:
            status = SolverStatus.CONVERGED  # at the minimum already
            break
        candidate = evaluate(model.clip_pinocchio(pin.integrate(model.model, current.q_pin, dv)))
        if in_front(candidate, min_depth):
            new_terms = _terms(problem, candidate, loss, scale)
            if new_terms.objective <= terms.objective:
                current = candidate
                mu = max(mu * 0.1, 1e-9)
                if moved < tolerance_px:
                    terms = new_terms
                    status = SolverStatus.CONVERGED
                    break
                if loss is not None:  # the scale follows the fit down to the noise
                    scale = robust_scale(new_terms.norms, noise_px)
                    new_terms = _terms(problem, current, loss, scale)
                terms = new_terms
                blocked[:] = False
                A, H, g, diagonal = _normal_equations(problem, current, terms)
                continue
        mu *= 10.0
        if mu > _MAX_DAMPING:
            status = SolverStatus.STALLED
            break
    e = terms.e
    weights = terms.weights if loss is not None else np.ones(problem.n_visible)
    return Solution(current, float(e @ e), iterations, status, weights)


def _normal_equations(
    problem: Problem, reprojection: Reprojection, terms: _Terms
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A, ``A^T W A``, ``A^T W e`` and the LM scaling diagonal."""
    A = problem.jacobian(reprojection)
    if len(terms.weights):
        rows = np.repeat(terms.weights, 2)
        WA = A * rows[:, None]
        H = A.T @ WA
        g = WA.T @ terms.e
    else:
        H = A.T @ A
        g = A.T @ terms.e
    diagonal = np.maximum(H.diagonal(), 1e-12 * max(float(H.max(initial=0.0)), 1.0))
    return A, H, g, diagonal
