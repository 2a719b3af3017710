"""Estimator: convergence of both modes from the paper's initial guess, robustness over many random
views, efficiency against the Cramer-Rao bound, virtual joints, unobserved and locked joints, statuses."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.exceptions import InputError

from .conftest import exact_camera, exact_model, random_oblique_view, rotation_angle, xtion

NOISE_PX = 0.5


def paper_test_view(model: vt.ArticulatedModel) -> np.ndarray:
    """The true configuration 0.10 m and 15 degrees away from the paper's q0, seen obliquely."""
    q = model.initial_guess.copy()
    q[:3] += np.array([0.06, -0.048, 0.064])  # |offset| = 0.10 m
    q[3:7] = pin.Quaternion(pin.exp3(np.deg2rad(15.0) * np.array([-0.8, 0.6, 0.0]))).coeffs()
    q[7] = 0.05
    q[8] = 0.20
    return q


def noisy(pixels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return pixels + rng.normal(0.0, NOISE_PX, pixels.shape)


def test_paper_view_is_what_the_issue_asks(printer: vt.ArticulatedModel) -> None:
    q = paper_test_view(printer)
    assert np.linalg.norm(q[:3] - printer.initial_guess[:3]) == pytest.approx(0.10, abs=1e-9)
    assert np.rad2deg(rotation_angle(q, printer.initial_guess)) == pytest.approx(15.0)


def true_error_px(model: vt.ArticulatedModel, camera: vt.Camera, state: vt.State, truth: np.ndarray) -> float:
    """RMS distance of the estimate's projected markers to the noise-free ones [px]."""
    return float(np.sqrt(np.mean(np.sum((camera.project(model.marker_positions(state.q)) - truth) ** 2, axis=1))))


def test_paper_mode_converges_below_one_pixel_and_stays(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """The paper's law alone from the paper's q0 (no start-up solve), 30 Hz, 0.5 px noise, 10 s.

    Its error against the noise-free projections goes below 1 px and stays there; the error it
    reports (against the noisy detections, the paper's Fig. 3) settles at the noise level.
    """
    rng = np.random.default_rng(0)
    truth = camera.project(printer.marker_positions(paper_test_view(printer)))
    estimator = vt.Estimator(printer, camera, mode="paper", startup=False)
    states = [estimator.update(noisy(truth, rng), k / 30.0) for k in range(300)]
    errors = np.array([true_error_px(printer, camera, s, truth) for s in states])
    frame = int(np.flatnonzero(errors >= 1.0)[-1]) + 1
    print(f"paper law from q0: below 1 px for good from frame {frame} ({frame / 30:.2f} s)")
    assert errors[0] > 20.0  # a real transient
    assert frame < 60  # within 2 s at 30 Hz, then for the remaining 8 s
    reported = np.array([s.error_px for s in states[frame:]])
    assert np.median(reported) < 1.0 and reported.max() < 1.5
    # With the start-up solve, paper mode is below 1 px from the first frame on.
    estimator = vt.Estimator(printer, camera, mode="paper")
    states = [estimator.update(noisy(truth, rng), k / 30.0) for k in range(300)]
    assert max(true_error_px(printer, camera, s, truth) for s in states) < 1.0


def test_converged_mode_converges_on_the_first_frame(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    rng = np.random.default_rng(1)
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    estimator = vt.Estimator(printer, camera)
    state = estimator.update(noisy(truth, rng), 0.0)
    assert state.status == "ok" and state.error_px < 1.0
    assert true_error_px(printer, camera, state, truth) < 1.0
    assert np.linalg.norm(state.position - q_true[:3]) < 0.01
    assert abs(state.joints["rack"] - 0.05) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["converge", "paper"])
def test_no_divergence_over_1000_random_oblique_views(
    printer: vt.ArticulatedModel, camera: vt.Camera, mode: str
) -> None:
    rng = np.random.default_rng(2024)
    failures = []
    for trial in range(1000):
        q_true = random_oblique_view(printer, rng)
        truth = camera.project(printer.marker_positions(q_true))
        estimator = vt.Estimator(printer, camera, mode=mode, pixel_sigma=NOISE_PX)
        for k in range(3):
            detections = noisy(truth, rng)
            state = estimator.update(detections, k / 30.0)
        # Diverged, or off the true configuration: the estimate must reproject within a pixel of the true
        # markers and, in converged mode (the per-frame optimum), fit this frame's detections at least
        # as well as the true configuration does: no solver failure, whatever the view.
        cost_truth = float(np.sum((truth - detections) ** 2))
        worse_than_truth = mode == "converge" and state.error_norm**2 > cost_truth + 1e-9
        if state.status != "ok" or true_error_px(printer, camera, state, truth) > 1.0 or worse_than_truth:
            failures.append((trial, state.status, state.error_px))
    assert failures == []


def crb_ratios(
    model: vt.ArticulatedModel, camera: vt.Camera, q_true: np.ndarray, trials: int, seed: int
) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    truth = camera.project(model.marker_positions(q_true))
    bound = vt.cramer_rao_bound(model, camera, q_true, NOISE_PX)
    position, angle, joints = [], [], []
    estimator = vt.Estimator(model, camera, pixel_sigma=NOISE_PX)
    for _k in range(trials):
        estimator.reset()
        state = estimator.update(noisy(truth, rng), 0.0)
        assert state.status == "ok"
        position.append(np.sum((state.position - q_true[:3]) ** 2))
        angle.append(rotation_angle(state.q, q_true) ** 2)
        joints.append((state.q[7:] - q_true[7:]) ** 2)
    joints_rms = np.sqrt(np.mean(joints, axis=0))
    return {
        "position": np.sqrt(np.mean(position)) / np.sqrt(np.trace(bound[:3, :3])),
        "orientation": np.sqrt(np.mean(angle)) / np.sqrt(np.trace(bound[3:6, 3:6])),
        "rack": joints_rms[0] / np.sqrt(bound[6, 6]),
        "drawer_marker_distance": joints_rms[1] / np.sqrt(bound[7, 7]),
    }


@pytest.mark.slow
def test_converged_mode_is_efficient(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """RMS error over 1200 noisy trials within [0.9, 1.15] of the Cramer-Rao bound."""
    q_true = paper_test_view(printer)
    ratios = crb_ratios(printer, camera, q_true, trials=1200, seed=7)
    print("RMS / CRB:", {k: round(v, 3) for k, v in ratios.items()})
    for name, ratio in ratios.items():
        assert 0.9 <= ratio <= 1.15, (name, ratio)


def test_covariance_matches_the_bound(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    state = vt.Estimator(printer, camera, pixel_sigma=NOISE_PX).update(truth, 0.0)
    bound = vt.cramer_rao_bound(printer, camera, q_true, NOISE_PX)
    np.testing.assert_allclose(state.covariance - state.model_covariance, bound, rtol=1e-6, atol=1e-14)
    exact = vt.Estimator(exact_model(printer), exact_camera(camera), pixel_sigma=NOISE_PX)
    np.testing.assert_allclose(exact.update(truth, 0.0).covariance, bound, rtol=1e-6, atol=1e-14)


def test_virtual_distance_joint_converges_to_the_physical_distance(
    printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    rng = np.random.default_rng(3)
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    assert printer.initial_guess[8] == 0.1
    for mode, startup in (("converge", True), ("paper", False)):
        estimator = vt.Estimator(printer, camera, mode=mode, startup=startup)
        values = [estimator.update(noisy(truth, rng), k / 30.0).joints["drawer_marker_distance"] for k in range(240)]
        assert abs(np.mean(values[-60:]) - 0.20) < 0.002, mode


def test_unseen_markers_leave_rows_out_and_joints_unobserved(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    estimator = vt.Estimator(printer, camera)
    estimator.update(truth, 0.0)
    hidden = truth.copy()
    hidden[5] = np.nan  # m5 hidden: the distance joint is unobserved, kept at its last value
    state = estimator.update(hidden, 1 / 30)
    assert state.unobserved == ("drawer_marker_distance",)
    assert state.status == "degraded"
    assert state.joints["drawer_marker_distance"] == pytest.approx(0.20, abs=1e-6)
    assert set(state.residuals) == {"m0", "m1", "m2", "m3", "m4"} and len(state.residuals) == 5
    assert "m5" not in state.residuals and "m4" in state.residuals
    with pytest.raises(KeyError):
        state.residuals["m5"]
    projected = camera.project(printer.marker_positions(state.q))
    assert dict(state.residuals) == {n: tuple(projected[i] - truth[i]) for i, n in enumerate(printer.marker_names[:5])}
    assert np.isinf(state.covariance[7, 7])
    with pytest.raises(AttributeError):
        state.status = vt.Status.OK  # type: ignore[misc]  # a State is immutable
    assert not state.q.flags.writeable
    both_hidden = {name: tuple(truth[i]) for i, name in enumerate(printer.marker_names) if name not in ("m4", "m5")}
    state = estimator.update(both_hidden, 2 / 30)
    assert set(state.unobserved) == {"rack", "drawer_marker_distance"}
    assert state.joints["rack"] == pytest.approx(0.05, abs=1e-6)


def test_locked_joint_follows_the_encoder(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    estimator = vt.Estimator(printer, camera, locked_joints={"rack": 0.0})
    truth = camera.project(printer.marker_positions(q_true))
    state = estimator.update(truth, 0.0, joints={"rack": 0.05})
    assert state.joints["rack"] == 0.05 and state.status == "ok" and state.error_px < 1e-6
    assert state.covariance[6, 6] == 0.0
    with pytest.raises(InputError, match="only locked joints"):
        estimator.update(truth, 1.0, joints={"drawer_marker_distance": 0.2})


def test_too_few_markers_is_lost_then_recovers(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    estimator = vt.Estimator(printer, camera)
    assert estimator.update({"m0": truth[0], "m1": truth[1]}, 0.0).status == "lost"
    state = estimator.update(truth, 0.1)
    assert state.status == "ok"
    three = {"m0": truth[0], "m1": truth[1], "m2": truth[2]}
    state = estimator.update(three, 0.2)
    assert state.status == "degraded" and np.all(np.isfinite(state.q))


@pytest.mark.parametrize("mode", ["converge", "paper"])
def test_an_array_with_too_few_finite_rows_is_lost_and_changes_nothing(
    printer: vt.ArticulatedModel, camera: vt.Camera, mode: str
) -> None:
    """The tracker's (p, 2) arrays are counted by the core: under three finite rows is lost, as for a mapping."""
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    estimator = vt.Estimator(printer, camera, mode=mode, pixel_sigma=0.5)
    first = estimator.update(truth, 0.0)
    assert first.status == "ok"
    few = np.full_like(truth, np.nan)
    few[:2] = truth[:2]
    few[2, 0] = truth[2, 0]  # a half-measured row is not a measurement
    for k, frame in enumerate((few, np.full_like(truth, np.nan))):
        state = estimator.update(frame, 0.1 * (k + 1))
        assert (state.status, state.reasons) == ("lost", ("fewer than 3 markers",))
        np.testing.assert_array_equal(state.q, first.q)
    half = truth.copy()
    half[5, 1] = np.inf  # one half-measured row of six: five markers, the rest as a mapping of five gives
    state = estimator.update(half, 0.3)
    reference = vt.Estimator(printer, camera, mode=mode, pixel_sigma=0.5)
    reference.update(truth, 0.0)
    reference.update(dict(zip(printer.marker_names[:5], truth[:5])), 0.3)
    assert state.n_markers == 5 and "m5" not in state.residuals
    np.testing.assert_allclose(state.q, reference.state.q, atol=1e-12)


def test_gain_replaced_after_construction_is_used(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """The paper law's gain is in the core's settings: replacing it rebuilds them (a smaller gain, a shorter step)."""
    truth = camera.project(printer.marker_positions(paper_test_view(printer)))
    moved = []
    for gain in (vt.AdaptiveGain(), vt.AdaptiveGain(lambda_max=1.0, lambda_min=0.5)):
        estimator = vt.Estimator(printer, camera, mode="paper", pixel_sigma=0.5)
        start = estimator.update(truth, 0.0).q
        estimator.gain = gain
        after = estimator.update(truth + 3.0, 1.0 / 30.0).q
        moved.append(float(np.linalg.norm(printer.difference(start, after))))
    assert moved[1] < 0.5 * moved[0]


def test_markers_stay_in_front_of_the_camera(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    rng = np.random.default_rng(5)
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    for mode in ("converge", "paper"):
        estimator = vt.Estimator(printer, camera, mode=mode, startup=False)
        for k in range(30):
            scrambled = truth[rng.permutation(6)] + rng.normal(0, 50.0, truth.shape)  # nonsense detections
            state = estimator.update(scrambled, k / 30.0)
            if state.status != "lost":
                assert np.all(printer.marker_positions(state.q)[:, 2] > 0.0)
            assert np.all(np.isfinite(state.q))


def test_joints_stay_within_limits(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    q_true[7] = 0.2  # drawer fully open, at its limit
    truth = camera.project(printer.marker_positions(q_true))
    pushed = truth.copy()
    pushed[4:] += (truth[4:] - truth[:2].mean(axis=0)) * 0.1  # detections asking for more than the limit
    for mode in ("converge", "paper"):
        estimator = vt.Estimator(printer, camera, mode=mode)
        for k in range(10):
            state = estimator.update(pushed, k / 30.0)
        lower, upper = printer.joint_limits["rack"]
        assert lower <= state.joints["rack"] <= upper


def test_cabinet_with_revolute_and_continuous_joints(cabinet: vt.ArticulatedModel) -> None:
    camera = xtion()
    rng = np.random.default_rng(11)
    q_true = cabinet.initial_guess.copy()
    q_true[:3] = (0.02, -0.03, 0.9)
    q_true[3:7] = pin.Quaternion(pin.exp3(np.array([0.2, -0.3, 0.1]))).coeffs()
    q_true[7:] = (0.5, 2.8, 0.2, 0.4)
    truth = camera.project(cabinet.marker_positions(q_true))
    estimator = vt.Estimator(cabinet, camera, pixel_sigma=0.1)
    for k in range(5):
        state = estimator.update(truth + rng.normal(0, 0.1, truth.shape), k / 30.0)
    assert state.status == "ok"
    error = cabinet.difference(q_true, state.q)
    assert np.all(np.abs(error) < 5 * np.sqrt(np.diag(state.covariance)) + 1e-9)


def test_bad_arguments(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    with pytest.raises(InputError, match="mode"):
        vt.Estimator(printer, camera, mode="fast")
    estimator = vt.Estimator(printer, camera)
    with pytest.raises(InputError, match="unknown marker 'm9'"):
        estimator.update({"m9": (1.0, 2.0)}, 0.0)
    with pytest.raises(InputError, match=r"expected shape \(6, 2\)"):
        estimator.update(np.zeros((5, 2)), 0.0)
    estimator.update(np.full((6, 2), np.nan), 1.0)
    with pytest.raises(InputError, match="timestamps must increase"):
        estimator.update(np.full((6, 2), np.nan), 1.0)
    with pytest.raises(InputError, match="no such joint"):
        vt.Estimator(printer, camera, locked_joints={"door": 0.0})


def test_state_is_read_only(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    truth = camera.project(printer.marker_positions(paper_test_view(printer)))
    state = vt.Estimator(printer, camera).update(truth, 0.0)
    with pytest.raises(ValueError):
        state.q[0] = 1.0


def test_feedforward_reduces_the_lag_on_a_moving_object(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """The paper's anticipatory term A^+ sdot* removes most of the lag of the law on a steady motion."""
    base = paper_test_view(printer)

    def truth_at(t: float) -> tuple[np.ndarray, np.ndarray]:
        q = base.copy()
        q[0] += 0.05 * t  # 5 cm/s sideways
        q[7] = 0.02 + 0.03 * t  # drawer opening at 3 cm/s
        return q, camera.project(printer.marker_positions(q))

    lags = {}
    for feedforward in (False, True):
        estimator = vt.Estimator(printer, camera, mode="paper", feedforward=feedforward)
        errors = []
        for k in range(90):
            t = k / 30.0
            q, pixels = truth_at(t)
            state = estimator.update(pixels, t)
            errors.append(abs(state.joints["rack"] - q[7]) + abs(state.position[0] - q[0]))
        lags[feedforward] = float(np.mean(errors[-30:]))
    assert lags[True] < 0.3 * lags[False]


@pytest.mark.slow
def test_the_noise_is_measured_from_the_fits(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """With no pixel_sigma, the noise comes from the residuals: within 10 % of the truth over 1000 trials."""
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    for noise in (0.1, 0.5, 2.0):
        rng = np.random.default_rng(int(10 * noise))
        estimator = vt.Estimator(printer, camera)
        for k in range(300):
            estimator.update(truth + rng.normal(0.0, noise, truth.shape), k / 30)
        assert estimator.pixel_sigma == pytest.approx(noise, rel=0.1)
    assert vt.Estimator(printer, camera, pixel_sigma=0.3).pixel_sigma == 0.3


def test_a_rejected_marker_is_named_and_the_covariance_is_the_inliers(
    printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    # declared exact: 1 mm of placement (the default) is 0.9 px here, and six rings cannot then tell m1 from m3
    estimator = vt.Estimator(exact_model(printer), exact_camera(camera), pixel_sigma=0.5)
    estimator.update(truth, 0.0)
    bad = truth.copy()
    bad[1] += (25.0, -10.0)
    state = estimator.update(bad, 1 / 30)
    assert state.rejected == ("m1",) and state.n_rejected == 1 and state.n_markers == 5
    assert state.status == "ok" and state.reasons == ()
    assert np.linalg.norm(state.position - q_true[:3]) < 1e-6
    assert np.hypot(*state.residuals["m1"]) > 20  # the rejected marker's residual is reported too
    bound = vt.cramer_rao_bound(printer, camera, q_true, 0.5, visible=["m0", "m2", "m3", "m4", "m5"])
    np.testing.assert_allclose(state.covariance, bound, rtol=1e-5, atol=1e-14)


def test_the_bound_of_a_parameter_nothing_in_view_determines_is_infinite(
    printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    """The rack's rings hidden: the rack joint has no bound (infinite, uncorrelated), as an estimate's
    covariance has it; the base's bound is the one with the rack locked (the pseudo-inverse gave 0)."""
    q_true = paper_test_view(printer)
    j = printer.velocity_index["rack"]
    on_base = [name for k, name in enumerate(printer.marker_names) if not printer.marker_support[k, j]]
    assert 3 <= len(on_base) < len(printer.marker_names)
    bound = vt.cramer_rao_bound(printer, camera, q_true, 0.5, visible=on_base)
    assert bound[j, j] == np.inf and np.all(np.delete(bound[j], j) == 0.0)
    locked = vt.cramer_rao_bound(printer, camera, q_true, 0.5, visible=on_base, locked=["rack"])
    np.testing.assert_allclose(bound[:6, :6], locked[:6, :6], rtol=1e-9)
    assert np.all(np.isfinite(vt.cramer_rao_bound(printer, camera, q_true, 0.5)))


def test_a_frame_that_cannot_be_checked_is_not_ok(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    estimator = vt.Estimator(printer, camera, pixel_sigma=0.5)
    assert estimator.update(truth, 0.0).status == "ok"
    four = {name: tuple(truth[i]) for i, name in enumerate(printer.marker_names) if name != "m5" and name != "m1"}
    state = estimator.update(four, 1 / 30)
    assert state.status == "degraded" and any("unobserved" in reason for reason in state.reasons)
    # two markers wrong among six: the rest cannot outvote them with a check to spare
    bad = truth.copy()
    bad[0] += (30.0, 5.0)
    bad[4] += (-20.0, 25.0)
    state = estimator.update(bad, 2 / 30)
    assert state.status != "ok" or np.linalg.norm(state.position - q_true[:3]) < 0.005


def test_every_marker_at_one_pixel_is_lost_not_far_away(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    state = vt.Estimator(printer, camera).update(np.full((6, 2), 320.0), 0.0)
    assert state.status == "lost" and state.error_px != state.error_px  # NaN: no estimate
    assert any("implausible" in reason or "fit" in reason for reason in state.reasons)


def test_a_jump_with_a_marginal_fit_is_flagged(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """Tracking, then detections of the object 6 cm away with a marker to reject: degraded, not ok."""
    q_true = paper_test_view(printer)
    truth = camera.project(printer.marker_positions(q_true))
    rng = np.random.default_rng(1)
    estimator = vt.Estimator(printer, camera, pixel_sigma=0.5)
    for k in range(20):
        estimator.update(truth + rng.normal(0, 0.5, truth.shape), k / 30)
    jumped = q_true.copy()
    jumped[0] += 0.06
    pixels = camera.project(printer.marker_positions(jumped)) + rng.normal(0, 0.5, truth.shape)
    pixels[2] += (30.0, 0.0)
    state = estimator.update(pixels, 20 / 30)
    assert state.rejected == ("m2",)
    assert state.status == "degraded" and any("jump" in r or "precise" in r for r in state.reasons), state.reasons


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.01, 5.0), min_size=1, max_size=200), st.integers(1, 40))
def test_the_running_noise_is_the_median_of_the_window(costs: list[float], window: int) -> None:
    """The noise scale's running median (kept sorted as frames come) equals numpy's over the last frames."""
    from vvstrack.estimate.checks import chi_square_quantile
    from vvstrack.estimate.noise import NoiseScale

    noise = NoiseScale(window=window, min_frames=1, floor=1e-9)
    dof = 4
    for k, cost in enumerate(costs):
        noise.observe(cost, dof)
        recent = np.array(costs[max(0, k + 1 - window) : k + 1]) / dof / (chi_square_quantile(dof, 0.5) / dof)
        assert noise.value == pytest.approx(math.sqrt(float(np.median(recent))), rel=1e-12)
