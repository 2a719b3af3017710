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

The loop runs in the compiled core (``cpp/src/solve.cpp``), on the core's reprojection of every
candidate; this module is its Python face.
"""

from __future__ import annotations

from enum import Enum
from typing import NamedTuple

import numpy as np

from ..camera import Camera
from ..model import ArticulatedModel
from .problem import Problem, Reprojection, core_solver
from .robust import RobustLoss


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
        norms: (m,) the final residual norm of each visible marker [px].
    """

    reprojection: Reprojection
    cost: float
    iterations: int
    status: SolverStatus
    weights: np.ndarray
    norms: np.ndarray

    @property
    def converged(self) -> bool:
        """The solve reached its tolerance (not a stall, not the iteration budget)."""
        return self.status is SolverStatus.CONVERGED


def in_front(reprojection: Reprojection, min_depth: float) -> bool:
    """Every marker of the model at least ``min_depth`` [m] in front of the camera."""
    return bool(reprojection.depths.min() > min_depth)


#: The losses the compiled solver implements.
CORE_LOSSES = ("squared", "huber", "cauchy", "tukey")


def solve_least_squares(
    model: ArticulatedModel,
    camera: Camera,
    problem: Problem,
    start: np.ndarray,
    *,
    loss: RobustLoss | None = None,
    noise_px: float = 1.0,
    max_iterations: int = 30,
    tolerance_px: float = 1e-3,
    min_depth: float = 0.01,
) -> Solution:
    """Minimise the (robust) reprojection objective from the configuration ``start`` (in the compiled core).

    Gauss-Newton converges quadratically near the minimum, so once an accepted step moved no visible
    marker by more than ``tolerance_px`` the next one would move them by about its square: the solve
    stops there without spending another evaluation.

    Args:
        model: the articulated model (its joint limits bound the solution).
        camera: the camera.
        problem: measurements, visible rows, active columns.
        start: the starting configuration (Pinocchio layout).
        loss: a robust loss on the per-marker residual, or None for least squares.
        noise_px: the pixel noise [px], the smallest scale of the robust loss.
        max_iterations: at most this many linear solves.
        tolerance_px: stop after an accepted step that moved no visible marker by more than this [px].
        min_depth: markers must stay this far in front of the camera [m].
    """
    name, parameter = ("none", 1.0) if loss is None else (loss.name, loss.parameter)
    values = core_solver(model, camera).solve(
        np.asarray(start, dtype=float),
        problem.measured,
        problem.visible,
        problem.active,
        name,
        parameter,
        noise_px,
        max_iterations,
        tolerance_px,
        min_depth,
    )
    return solution_from_core(values)


def solution_from_core(values: tuple) -> Solution:
    """A :class:`Solution` from the core's ``(reprojection, cost, iterations, status, weights, norms)``."""
    reprojection, cost, iterations, status, weights, norms = values
    return Solution(Reprojection.from_core(reprojection), cost, iterations, CORE_STATUSES[status], weights, norms)


#: :class:`SolverStatus` by the core's status number (``vvstrack::SolverStatus``).
CORE_STATUSES = (SolverStatus.CONVERGED, SolverStatus.MAX_ITERATIONS, SolverStatus.STALLED)
