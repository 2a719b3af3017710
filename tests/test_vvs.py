"""The paper's law: eq. 6 against a closed-form motion, eq. 5 (the numpy reference), the core's step, the gain."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.estimate import AdaptiveGain
from vvstrack.rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix

from .reference import integrate_trapezoid, vvs_velocity


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def constant_twist(q0: np.ndarray, v: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed form of a constant body twist (v in F_o, w): R0 exp(w t) and p0 + R0 (int_0^t exp(w s) ds) v."""
    w = v[3:6]
    theta = np.linalg.norm(w) * t
    W = skew(w)
    n = np.linalg.norm(w)
    integral = t * np.eye(3) + (1 - math.cos(theta)) / n**2 * W + (theta - math.sin(theta)) / n**3 * W @ W
    R0 = matrix_from_quaternion_xyzw(q0[3:7])
    return R0 @ matrix_from_rotation_vector(w * t), q0[:3] + R0 @ integral @ v[:3]


def integrate(model: vt.ArticulatedModel, q0: np.ndarray, v: np.ndarray, Ts: float, steps: int) -> np.ndarray:
    q_pin = model.pinocchio_from_configuration(q0)
    previous = np.zeros(model.nv)
    previous_base = matrix_from_quaternion_xyzw(q0[3:7]) @ v[:3]  # moving already at t = 0
    previous[6:] = v[6:]
    for _ in range(steps):
        step = integrate_trapezoid(model, q_pin, v, previous, previous_base, Ts)
        q_pin, previous, previous_base = step.q_pin, step.velocity, step.base_velocity
    return model.configuration_from_pinocchio(q_pin)


def test_eq6_integration_against_a_constant_twist(printer: vt.ArticulatedModel) -> None:
    """Orientation exact (exponential map), joints exact (constant speed), position first order in Ts.

    Eq. 6 as printed averages the base velocities (in F_c) the law gave at this step and the last one,
    each turned into F_c with the orientation the law saw, at the start of its step: for a rotating base
    that average lags by a step, so the position error halves with the step instead of falling by four.
    """
    q0 = printer.initial_guess.copy()
    q0[3:7] = quaternion_xyzw_from_matrix(matrix_from_rotation_vector([0.3, -0.2, 0.1]))
    v = np.array([0.05, -0.02, 0.03, 0.4, -0.3, 0.5, 0.02, -0.01])
    R, p = constant_twist(q0, v, 1.0)
    errors = []
    for fps in (30, 60):
        q = integrate(printer, q0, v, 1.0 / fps, fps)
        angle = np.linalg.norm(
            matrix_from_rotation_vector(np.zeros(3)) @ R.T @ matrix_from_quaternion_xyzw(q[3:7]) - np.eye(3)
        )
        assert angle < 1e-12
        np.testing.assert_allclose(q[7:], q0[7:] + v[6:], atol=1e-12)
        errors.append(np.linalg.norm(q[:3] - p))
    assert errors[0] < 1e-3  # [m] after 1 s at 30 Hz, 0.7 rad/s
    assert 1.8 < errors[0] / errors[1] < 2.2  # first order
    q = integrate(printer, q0, np.concatenate((v[:3], [0.0, 0.0, 0.0], v[6:])), 1.0 / 30, 30)
    np.testing.assert_allclose(q[:3], q0[:3] + matrix_from_quaternion_xyzw(q0[3:7]) @ v[:3], atol=1e-12)  # exact


def test_eq5_drives_the_linearised_error_down_at_the_gain() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(12, 8))
    e = A @ rng.normal(size=8)  # an error the unknowns can explain
    v = vvs_velocity(A, e, 3.0)
    np.testing.assert_allclose(A @ v, -3.0 * e, atol=1e-9)  # e' = A v = -lambda e
    feedforward = rng.normal(size=12)
    v = vvs_velocity(A, e, 3.0, feedforward)
    np.testing.assert_allclose(v, np.linalg.lstsq(A, feedforward - 3.0 * e, rcond=None)[0], atol=1e-9)
    weights = rng.uniform(0.1, 1.0, 6)
    root = np.repeat(np.sqrt(weights), 2)
    expected = np.linalg.lstsq(A * root[:, None], -3.0 * e * root, rcond=None)[0]
    np.testing.assert_allclose(vvs_velocity(A, e, 3.0, weights=weights), expected, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(high=st.floats(0.5, 20.0), low_fraction=st.floats(0.01, 0.9), slope=st.floats(0.0, 5.0), x=st.floats(0.0, 1e4))
def test_adaptive_gain_profile(high: float, low_fraction: float, slope: float, x: float) -> None:
    gain = AdaptiveGain(high, high * low_fraction, slope)
    assert gain(0.0) == pytest.approx(high)
    assert gain.lambda_min - 1e-12 <= gain(x) <= gain.lambda_max + 1e-12
    assert gain(x + 1.0) <= gain(x) + 1e-12  # never increases with the error
    h = 1e-6 * (gain.lambda_max - gain.lambda_min) / max(slope, 1.0)
    assert (gain(h) - gain(0.0)) / h == pytest.approx(-slope, rel=1e-3, abs=1e-6)  # the slope at zero


def test_adaptive_gain_limits_and_bad_settings() -> None:
    gain = AdaptiveGain()
    assert gain(0.0) == 5.0 and gain(1e6) == pytest.approx(2.0)
    assert AdaptiveGain(3.0, 3.0)(10.0) == 3.0
    with pytest.raises(vt.InputError, match="lambda_min"):
        AdaptiveGain(2.0, 5.0)
    with pytest.raises(vt.InputError, match="slope"):
        AdaptiveGain(slope=-1.0)


@pytest.mark.parametrize("model_name", ["printer", "cabinet"])
def test_core_step_equals_the_numpy_law(model_name: str, request: pytest.FixtureRequest) -> None:
    """The core's eq. 5 + 6 (weights, feed-forward, locked columns, unseen markers) equals the numpy reference."""
    from vvstrack.estimate import CauchyLoss
    from vvstrack.estimate.problem import Problem, core_solver, frame_settings
    from vvstrack.estimate.vvs import vvs_step

    from . import reference
    from .test_model import random_configuration
    from .test_problem import CAMERAS

    model = request.getfixturevalue(model_name)
    rng = np.random.default_rng(5)
    gain, loss, noise, threshold, Ts = AdaptiveGain(), CauchyLoss(), 0.5, 4.3, 1.0 / 30.0
    for trial in range(30):
        camera = CAMERAS[sorted(CAMERAS)[trial % len(CAMERAS)]]
        q = random_configuration(model, rng)
        q[:3] = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.8, 1.2))
        q_pin = model.pinocchio_from_configuration(q)
        current = reference.reprojection(model, camera, q_pin)
        measured = current.pixels + rng.normal(0.0, 2.0 if trial % 2 else 20.0, current.pixels.shape)
        if trial % 3 == 0:
            measured[int(rng.integers(len(measured)))] += 40.0  # one marker stands out: weighted law
        visible = rng.random(len(measured)) > 0.15
        if trial % 5 == 4:  # three markers, one of them on a joint: more columns than rows, the minimum-norm solve
            moving = int(rng.choice(np.flatnonzero(model.marker_support[:, 6:].any(axis=1))))
            others = rng.choice(np.setdiff1d(np.arange(len(measured)), [moving]), size=2, replace=False)
            visible = np.isin(np.arange(len(measured)), [moving, *others])
        measured[~visible] = np.nan
        estimated = np.ones(model.nv, dtype=bool)
        if trial % 4 == 1:
            estimated[6 + int(rng.integers(model.nv - 6))] = False  # a locked joint
        active = model.marker_support[visible].any(axis=0) & estimated
        problem = Problem(measured, visible, active)
        rates = rng.normal(0.0, 30.0, measured.shape) if trial % 2 else None
        previous, previous_base = rng.normal(0.0, 0.1, model.nv), rng.normal(0.0, 0.05, 3)

        constants = frame_settings(
            estimated,
            np.full(len(model.markers), 0.04),
            max_iterations=1,
            tolerance_px=1e-2,
            min_depth=0.01,
            gain=gain,
            loss=loss,
            outlier_threshold=threshold,
        )
        solver = core_solver(model, camera)
        ours = vvs_step(solver, constants, measured, q_pin, previous, previous_base, noise, Ts, rates)

        e, A, norms = problem.error(current), problem.jacobian(current), problem.marker_errors(current)
        scale = reference.robust_scale(norms, noise)
        weights = loss.weight(norms / scale) if norms.max() > threshold * scale else np.ones(len(norms))
        feedforward = None if rates is None else np.nan_to_num(rates[visible]).reshape(-1)
        velocity = np.zeros(model.nv)
        weighted = weights if weights.min() < 1.0 else None
        velocity[active] = vvs_velocity(A, e, gain(float(np.linalg.norm(e))), feedforward, weighted)
        step = integrate_trapezoid(model, q_pin, velocity, previous, previous_base, Ts)
        expected = model.clip_pinocchio(step.q_pin)

        assert ours.moved
        np.testing.assert_allclose(ours.weights, weights, atol=1e-12)
        np.testing.assert_allclose(ours.velocity, velocity, atol=1e-9 * max(1.0, np.abs(velocity).max()))
        np.testing.assert_allclose(ours.base_velocity, step.base_velocity, atol=1e-9)
        assert np.abs(model.difference(model.configuration_from_pinocchio(ours.q_pin),
                                       model.configuration_from_pinocchio(expected))).max() < 1e-9  # fmt: skip
        after = reference.reprojection(model, camera, expected)
        np.testing.assert_allclose(ours.norms_after, problem.marker_errors(after), atol=1e-7)
