"""The Levenberg-Marquardt solver on problems with a known answer: a minimum, a limit, a stall, a budget."""

from __future__ import annotations

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.estimate import CauchyLoss, HuberLoss, SolverStatus, SquaredLoss, TukeyLoss, solve_least_squares
from vvstrack.estimate.problem import Problem
from vvstrack.sim import oblique_view


def setup(model: vt.ArticulatedModel, camera: vt.Camera, q_true: np.ndarray, offset: np.ndarray):  # noqa: ANN201
    measured = camera.project(model.marker_positions(q_true))
    problem = Problem(measured, np.ones(len(model.markers), dtype=bool), np.ones(model.nv, dtype=bool))

    start = model.pinocchio_from_configuration(model.integrate(q_true, offset))
    return problem, start


def test_a_known_minimum_is_found_and_converged(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = oblique_view(printer)
    q_true[7:] = (0.05, 0.2)
    offset = np.array([0.02, -0.01, 0.03, 0.05, -0.04, 0.03, 0.02, 0.03])
    problem, start = setup(printer, camera, q_true, offset)
    solution = solve_least_squares(printer, camera, problem, start, tolerance_px=1e-6)
    assert solution.status is SolverStatus.CONVERGED and solution.converged
    assert solution.cost < 1e-12
    q = printer.configuration_from_pinocchio(solution.reprojection.q_pin)
    assert np.abs(printer.difference(q_true, q)).max() < 1e-8


def test_a_minimum_beyond_a_limit_converges_at_the_limit(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """The drawer seen 5 cm beyond its upper limit: the solve ends at the limit, converged, not stalled."""
    q_true = oblique_view(printer)
    q_true[7:] = (0.25, 0.2)  # the rack's limit is 0.2 m
    problem, start = setup(printer, camera, q_true, np.zeros(printer.nv))
    start = printer.clip_pinocchio(start.copy())
    solution = solve_least_squares(printer, camera, problem, start)
    q = printer.configuration_from_pinocchio(solution.reprojection.q_pin)
    assert q[7] == pytest.approx(printer.joint_limits["rack"][1], abs=1e-12)
    assert solution.status is SolverStatus.CONVERGED


def test_a_stall_is_not_convergence(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """No step is acceptable (markers must stay 10 m ahead): the damping reaches its cap, STALLED."""
    q_true = oblique_view(printer)
    problem, start = setup(printer, camera, q_true, np.full(printer.nv, 0.02))
    solution = solve_least_squares(printer, camera, problem, start, min_depth=10.0, max_iterations=100)
    assert solution.status is SolverStatus.STALLED and not solution.converged
    assert np.array_equal(solution.reprojection.q_pin, start)


def test_the_iteration_budget(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    problem, start = setup(printer, camera, oblique_view(printer), np.full(printer.nv, 0.05))
    solution = solve_least_squares(printer, camera, problem, start, max_iterations=1)
    assert solution.status is SolverStatus.MAX_ITERATIONS and solution.iterations == 1


def test_a_robust_loss_ignores_a_gross_outlier(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = oblique_view(printer)
    q_true[7:] = (0.05, 0.2)
    problem, start = setup(printer, camera, q_true, np.full(printer.nv, 0.01))
    measured = problem.measured.copy()
    measured[2] += (30.0, -20.0)  # m2 36 px off
    problem = Problem(measured, problem.visible, problem.active)
    squares = solve_least_squares(printer, camera, problem, start, noise_px=0.5)
    robust = solve_least_squares(printer, camera, problem, start, loss=CauchyLoss(), noise_px=0.5)
    error = {}
    for name, solution in (("squares", squares), ("robust", robust)):
        q = printer.configuration_from_pinocchio(solution.reprojection.q_pin)
        error[name] = np.linalg.norm(printer.difference(q_true, q)[:3])
    assert error["robust"] < 0.05 * error["squares"]
    assert robust.weights[2] < 0.01 and robust.weights[[0, 1, 3, 4, 5]].min() > 0.5


@pytest.mark.parametrize("loss", [SquaredLoss(), HuberLoss(), CauchyLoss(), TukeyLoss()])
def test_robust_weights_are_the_derivative_of_the_loss(loss: object) -> None:
    r = np.linspace(0.01, 10.0, 200)
    h = 1e-6
    derivative = (loss.rho(r + h) - loss.rho(r - h)) / (2 * h)  # type: ignore[attr-defined]
    np.testing.assert_allclose(loss.weight(r), derivative / r, rtol=1e-5, atol=1e-9)  # type: ignore[attr-defined]
    np.testing.assert_allclose(loss.rho(np.array([1e-4])), 0.5e-8, rtol=1e-3)  # type: ignore[attr-defined]
