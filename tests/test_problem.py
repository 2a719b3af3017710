"""The articulation matrix Gauss-Newton uses, against central finite differences through integrate and project.

``compute_reprojection``'s A (p, 2, nv) is d pixels / d v: checked column by column on the printer and on
our cabinet (revolute, continuous, unaligned prismatic and virtual revolute joints), with and without lens
distortion; the rows of markers a joint does not move are exactly zero (the support masks), and a
problem's Jacobian keeps only its visible rows and active columns (locked and unobserved joints out).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import vvstrack as vt
from vvstrack.estimate.problem import Problem, compute_reprojection

from .test_model import random_configuration

CAMERAS = {
    "pinhole": vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480),
    "rational_polynomial": vt.Camera(
        600.0, 590.0, 322.4, 241.7, 640, 480, "rational_polynomial", (0.4, -0.2, 0.001, -0.002, 0.05, 0.7, -0.1, 0.08)
    ),  # fmt: skip
    "equidistant": vt.Camera(400.0, 400.0, 320.0, 240.0, 640, 480, "equidistant", (0.05, -0.01, 0.002, 0.0)),
}


def finite_differences(model: vt.ArticulatedModel, camera: vt.Camera, q_pin: np.ndarray, h: float = 1e-6) -> np.ndarray:
    columns = []
    for j in range(model.nv):
        dv = np.zeros(model.nv)
        dv[j] = h
        plus = compute_reprojection(model, camera, pin.integrate(model.model, q_pin, dv)).pixels
        minus = compute_reprojection(model, camera, pin.integrate(model.model, q_pin, -dv)).pixels
        columns.append((plus - minus) / (2 * h))
    return np.stack(columns, axis=-1)  # (p, 2, nv)


@pytest.mark.parametrize("camera_name", sorted(CAMERAS))
@pytest.mark.parametrize("model_name", ["printer", "cabinet"])
def test_articulation_matrix_equals_finite_differences(
    model_name: str, camera_name: str, request: pytest.FixtureRequest
) -> None:
    model = request.getfixturevalue(model_name)
    camera = CAMERAS[camera_name]
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = random_configuration(model, rng)
        q[:3] = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.8, 1.2))  # in front, in view
        q_pin = model.pinocchio_from_configuration(q)
        A = compute_reprojection(model, camera, q_pin).A
        A_fd = finite_differences(model, camera, q_pin)
        assert np.abs(A - A_fd).max() <= 1e-5 * np.abs(A_fd).max()
        assert np.all(A[~np.repeat(model.marker_support[:, None, :], 2, axis=1)] == 0.0)  # support masks, exactly


def test_problem_jacobian_keeps_visible_rows_and_active_columns(cabinet: vt.ArticulatedModel) -> None:
    camera = CAMERAS["rational_polynomial"]
    rng = np.random.default_rng(8)
    q = random_configuration(cabinet, rng)
    q[:3] = (0.0, 0.0, 1.0)
    reprojection = compute_reprojection(cabinet, camera, cabinet.pinocchio_from_configuration(q))
    visible = np.ones(len(cabinet.markers), dtype=bool)
    visible[[2, 6]] = False  # b2 and the knob's k0 unseen
    active = np.ones(cabinet.nv, dtype=bool)
    active[cabinet.velocity_index["knob_turn"]] = False  # the continuous knob locked
    measured = np.where(visible[:, None], reprojection.pixels + 0.5, np.nan)
    problem = Problem(measured, visible, active)
    J = problem.jacobian(reprojection)
    assert J.shape == (2 * visible.sum(), active.sum())
    np.testing.assert_array_equal(J, reprojection.A[visible][:, :, active].reshape(-1, active.sum()))
    np.testing.assert_allclose(problem.error(reprojection), np.full(2 * visible.sum(), -0.5))  # s(q) - s*
    assert problem.dof == 2 * 8 - 9
    # the continuous joint's column (one angle, Pinocchio's cos/sin inside) is the derivative in that angle
    k = cabinet.velocity_index["knob_turn"]
    h = 1e-6
    plus, minus = q.copy(), q.copy()
    plus[7 + cabinet.joint_names.index("knob_turn")] += h
    minus[7 + cabinet.joint_names.index("knob_turn")] -= h
    derivative = (camera.project(cabinet.marker_positions(plus)) - camera.project(cabinet.marker_positions(minus))) / (
        2 * h
    )
    np.testing.assert_allclose(reprojection.A[:, :, k], derivative, atol=1e-5 * np.abs(derivative).max())
