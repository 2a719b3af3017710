"""Converged mode: Levenberg-Marquardt on the VVS error, to a tolerance, warm-started.

Each iteration solves ``(A^T A + mu diag(A^T A)) dv = -A^T e`` on the active columns, moves on the
manifold with ``q <- clip(integrate(q, dv))`` and keeps the step only if it lowers ``||e||^2`` with every
marker still in front of the camera. With mu -> 0 this is Gauss-Newton, the limit of the paper's law
(eq. 5) with an infinite gain.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from ..model import ArticulatedModel
from .problem import Problem, Reprojection


class Solution(NamedTuple):
    """Result of a converged solve.

    Attributes:
        reprojection: at the final configuration (``reprojection.q_pin``).
        cost: ``||e||^2`` there [px^2].
        iterations: linear solves done.
        converged: the last step moved no marker by more than the tolerance.
    """

    reprojection: Reprojection
    cost: float
    iterations: int
    converged: bool


def in_front(reprojection: Reprojection, min_depth: float) -> bool:
    """Every marker of the model at least ``min_depth`` [m] in front of the camera."""
    return bool(reprojection.depths.min() > min_depth)


def solve_normal_equations(H: np.ndarray, g: np.ndarray) -> np.ndarray | None:
    """``H^-1 g`` for a symmetric positive definite H by Cholesky (LAPACK dposv); None if not SPD."""
    _, x, info = dposv(H, g)
    return x if info == 0 else None


def solve_least_squares(
    model: ArticulatedModel,
    evaluate: Callable[[np.ndarray], Reprojection],
    problem: Problem,
    start: Reprojection,
    *,
    max_iterations: int = 30,
    tolerance_px: float = 1e-3,
    min_depth: float = 0.01,
) -> Solution:
    """Minimise ``||s(q) - s*||^2`` from ``start`` (a reprojection at the initial configuration).

    Gauss-Newton converges quadratically near the minimum, so once an accepted step moved no visible
    marker by more than ``tolerance_px`` the next one would move them by about its square: the solve
    stops there without spending another evaluation.

    Args:
        model: the articulated model (for ``integrate`` and the joint limits).
        evaluate: configuration (Pinocchio layout) -> its reprojection.
        problem: measurements, visible rows, active columns.
        start: reprojection at the starting configuration.
        max_iterations: at most this many linear solves.
        tolerance_px: stop after an accepted step that moved no visible marker by more than this [px].
        min_depth: markers must stay this far in front of the camera [m].
    """
    current = start
    e = problem.error(current)
    cost = float(e @ e)
    active = problem.active
    all_active = problem._all_active
    mu = 1e-6
    dv = np.zeros(model.nv)
    converged = False
    iterations = 0
    A = problem.jacobian(current)
    H = A.T @ A
    g = A.T @ e
    diagonal = np.maximum(H.diagonal(), 1e-12 * max(float(H.max()), 1.0))
    while iterations < max_iterations:
        iterations += 1
        damped = H.copy()
        damped.flat[:: H.shape[0] + 1] += mu * diagonal
        step = solve_normal_equations(damped, g)
        if step is None:
            mu *= 10.0
            continue
        moved = float(np.abs(A @ step).max(initial=0.0))
        if moved < 1e-9:
            converged = True  # at the minimum already
            break
        if all_active:
            dv = -step
        else:
            dv[active] = -step
        candidate = evaluate(model._clip_pin(pin.integrate(model.model, current.q_pin, dv)))
        if in_front(candidate, min_depth):
            e_new = problem.error(candidate)
            cost_new = float(e_new @ e_new)
            if cost_new <= cost:
                current, e, cost = candidate, e_new, cost_new
                mu = max(mu * 0.1, 1e-9)
                if moved < tolerance_px:
                    converged = True
                    break
                A = problem.jacobian(current)
                H = A.T @ A
                g = A.T @ e
                diagonal = np.maximum(H.diagonal(), 1e-12 * max(float(H.max()), 1.0))
                continue
        mu *= 10.0
        if mu > 1e8:
            converged = True  # no descent direction left: a (possibly constrained) minimum
            break
    return Solution(current, cost, iterations, converged)
