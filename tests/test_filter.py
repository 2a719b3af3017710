"""The filter and the smoother (issue 30) on the test cabinet's smooth motions: accuracy, honesty, lag, bump, gap."""

from __future__ import annotations

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.exceptions import InputError

from . import filter_scenes as fs

POSE = ("x", "y", "z", "rx", "ry", "rz")


def _estimator(model: vt.ArticulatedModel, camera: vt.Camera, mode: str) -> vt.Estimator:
    return vt.Estimator(
        model,
        camera,
        mode=mode,
        pixel_sigma=0.5,
        acceleration_limits=fs.SMOOTH_LIMITS,
        joint_acceleration_limits=fs.SMOOTH_JOINT_LIMITS,
    )


@pytest.fixture(scope="module")
def cabinet() -> tuple[vt.ArticulatedModel, vt.Camera]:
    return fs.cabinet()


@pytest.fixture(scope="module")
def passes(cabinet):
    """Four seeded 20 s recordings at 30 Hz, 0.5 px: converge, filter and smooth states of each."""
    model, camera = cabinet
    out = []
    for seed in range(4):
        scene = fs.record(model, camera, fs.smooth_motion(model), seconds=20.0, seed=seed)
        out.append(
            (scene, {mode: fs.run(_estimator(model, camera, mode), scene) for mode in ("converge", "filter", "smooth")})
        )
    return out


def _ok(states: list[vt.State]) -> np.ndarray:
    return np.array([state.status == "ok" for state in states])


def test_filter_and_smoother_are_more_accurate_than_the_per_frame_fit(cabinet, passes) -> None:
    model, _ = cabinet
    scene, runs = passes[0]
    errors = {mode: fs.errors(model, states, scene) for mode, states in runs.items()}
    observed = {name for name in errors["converge"] if np.mean(np.isfinite(errors["converge"][name])) >= 0.3}
    assert observed >= {*POSE, *model.joint_names}
    for mode, limit in (("filter", 0.75), ("smooth", 0.5)):
        assert np.mean(_ok(runs[mode])) > 0.95, mode
        for name in observed:
            rms = {m: float(np.sqrt(np.nanmean(errors[m][name] ** 2))) for m in ("converge", mode)}
            assert rms[mode] <= limit * rms["converge"], (mode, name, rms)


@pytest.mark.parametrize("mode", ["filter", "smooth"])
def test_the_uncertainty_is_honest(cabinet, passes, mode) -> None:
    """Over the ok frames of four recordings: mean (e/std)^2 and the share beyond 3 std, per component."""
    model, _ = cabinet
    z: dict[str, list[np.ndarray]] = {}
    for scene, runs in passes:
        states = runs[mode]
        ok = _ok(states)
        std = fs.standard_deviations(model, states)
        for name, e in {**fs.errors(model, states, scene), **fs.velocity_errors(model, states, scene)}.items():
            z.setdefault(name, []).append(e[ok] / std[name][ok])
    for name, parts in z.items():
        values = np.concatenate(parts)
        assert np.all(np.isfinite(values)), name
        mean, beyond = float(np.mean(values**2)), float(np.mean(np.abs(values) > 3))
        if name.startswith(("v", "w")):  # velocities: against the analytic truth
            # smooth: 0.22-0.35 with the true maximal accelerations stated (docs/concepts/filter.md)
            low = 0.3 if mode == "filter" else 0.15
            assert low <= mean <= 2.5 and beyond <= 0.03, (name, mean, beyond)
        else:
            assert 0.4 <= mean <= 2.0 and beyond <= 0.02, (name, mean, beyond)


def _best_shift(model, states, scene: fs.Scene, name: str, after: float) -> float:
    """The shift tau [s] with estimate(t) closest to truth(t - tau) for one joint (least squares), after ``after``.

    At constant velocity ``truth(t - tau) = truth(t) - rate tau``: tau = -sum(rate e) / sum(rate^2).
    """
    j = model.joint_names.index(name)
    keep = [k for k, s in enumerate(states) if s.t >= after and s.status.has_estimate]
    e = fs.errors(model, [states[k] for k in keep], fs.Scene(scene.t[keep], scene.q[keep], scene.velocity[keep], []))
    rate = scene.velocity[keep, 6 + j]
    return float(-np.sum(rate * e[name]) / np.sum(rate**2))


def test_no_lag_at_constant_velocity(cabinet) -> None:
    """The door, the knob and the tray at constant rates: the filter's best alignment is within half a frame."""
    model, camera = cabinet
    q_of = fs.constant_velocity(model)
    scene = fs.record(model, camera, q_of, seconds=10.0, seed=5)
    filtered = fs.run(_estimator(model, camera, "filter"), scene)
    paper = fs.run(vt.Estimator(model, camera, mode="paper", pixel_sigma=0.5), scene)
    for name in ("hinge", "knob_turn", "tray"):
        shift = _best_shift(model, filtered, scene, name, after=2.0)
        paper_shift = _best_shift(model, paper, scene, name, after=2.0)
        print(f"{name}: filter {shift * fs.FPS:+.2f} frames, paper {paper_shift * fs.FPS:+.2f} frames")
        assert abs(shift) <= 0.5 / fs.FPS, (name, shift, paper_shift)


def test_a_bump_restarts_the_filter_within_a_few_frames(cabinet) -> None:
    """Displaced by 10 cm and turned by 15 degrees in one frame: back within 3 x its usual error in 5 frames.

    The error of a frame is the RMS over the components of error / the filter's usual RMS error (over
    the settled frames after the bump: the same view of the object).
    """
    model, camera = cabinet
    bump = 150
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=8.0, seed=3, bump=bump)
    states = fs.run(_estimator(model, camera, "filter"), scene)
    errors, std = fs.errors(model, states, scene), fs.standard_deviations(model, states)
    names = (*POSE, *model.joint_names)
    usual = {n: float(np.sqrt(np.mean(errors[n][bump + 60 :] ** 2))) for n in names}
    assert "re-initialised" in states[bump].reasons[-1]
    for k in range(bump, bump + 6):
        if states[k].status == "ok":
            assert all(abs(errors[n][k]) <= 3 * std[n][k] for n in names), (k, states[k].reasons)
    relative = np.sqrt(np.mean([(errors[n] / usual[n]) ** 2 for n in names], axis=0))
    print("error / usual after the bump:", np.round(relative[bump : bump + 10], 1))
    assert np.all(relative[bump + 5 :] <= 3.0), relative[bump:]


def test_a_gap_is_predicted_with_a_growing_uncertainty(cabinet) -> None:
    """Ten frames without markers: predicted (degraded), within 3 std, the std growing; then ok again."""
    model, camera = cabinet
    gap = (150, 160)
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=7.0, seed=4, gap=gap)
    states = fs.run(_estimator(model, camera, "filter"), scene)
    errors, std = fs.errors(model, states, scene), fs.standard_deviations(model, states)
    names = (*POSE, *model.joint_names)
    for k in range(*gap):
        assert states[k].status == "degraded" and states[k].reasons[0].startswith("predicted: no measurement")
        assert all(abs(errors[n][k]) <= 3 * std[n][k] for n in names), k
    for n in names:
        assert np.all(np.diff(std[n][gap[0] - 1 : gap[1]]) > 0), n
    assert all(s.status == "ok" for s in states[gap[1] + 2 : gap[1] + 30])


def test_the_model_floor_is_not_averaged_away(cabinet) -> None:
    """Files with declared uncertainty: the filtered covariance never drops below the model's part."""
    model, camera = cabinet
    declared = vt.ArticulatedModel.from_markers_file(fs.CABINET)  # default position_std
    uncertain_camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)  # default intrinsics_std
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=3.0)
    for mode in ("filter", "smooth"):
        states = fs.run(_estimator(declared, uncertain_camera, mode), scene)
        for state in states[30:]:
            assert state.model_covariance is not None
            floor = state.covariance - state.model_covariance
            assert np.linalg.eigvalsh(0.5 * (floor + floor.T)).min() > -1e-12, mode


def test_converge_and_paper_modes_leave_the_velocity_without_uncertainty(cabinet) -> None:
    model, camera = cabinet
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=0.5)
    for mode in ("converge", "paper"):
        state = fs.run(vt.Estimator(model, camera, mode=mode), scene)[-1]
        assert state.velocity_covariance is None and state.velocity_camera is None
        assert state.velocity_standard_deviations is None
    state = fs.run(_estimator(model, camera, "filter"), scene)[-1]
    assert state.velocity_covariance is not None and state.velocity_covariance.shape == (model.nv, model.nv)
    assert set(state.velocity_standard_deviations) == {"vx", "vy", "vz", "wx", "wy", "wz"} | {
        f"v_{j}" for j in model.joint_names
    }


def test_bad_settings_are_refused(cabinet) -> None:
    model, camera = cabinet
    with pytest.raises(InputError, match="mode"):
        vt.Estimator(model, camera, mode="kalman")
    with pytest.raises(InputError, match="acceleration_limits"):
        vt.Estimator(model, camera, mode="filter", acceleration_limits=(0.0, 1.0))
    with pytest.raises(InputError, match="no such joint"):
        vt.Estimator(model, camera, mode="filter", joint_acceleration_limits={"lid": 1.0})
    with pytest.raises(InputError, match="smooth"):
        vt.Estimator(model, camera, mode="filter").smooth()


def test_smooth_keeps_its_pass_through_a_reset(cabinet) -> None:
    """A reset (the tracker's, on a new naming) starts a new segment; smooth() still gives every frame."""
    model, camera = cabinet
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=2.0)
    estimator = _estimator(model, camera, "smooth")
    for k, (t, detections) in enumerate(zip(scene.t, scene.detections)):
        if k == 30:
            estimator.reset()
        estimator.update(detections, t)
    smoothed = estimator.smooth()
    assert len(smoothed) == len(scene.t) and all(s.status.has_estimate for s in smoothed)
    assert [s.t for s in smoothed] == list(scene.t)


def test_track_writes_the_velocity_columns(cabinet, tmp_path) -> None:
    """``track --mode filter|smooth`` appends vx..wz, v_<joint> and their std_; converge leaves them empty."""
    import csv

    from vvstrack.cli import main

    from .realism import write_user_files

    model, camera = cabinet
    camera_yaml, markers_yaml = write_user_files(tmp_path, camera, intrinsics_std=0, position_std=0)
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=1.0)
    detections = tmp_path / "detections.csv"
    lines = ["t,marker,u,v"] + [
        f"{float(t)!r},{m},{u!r},{v!r}" for t, d in zip(scene.t, scene.detections) for m, (u, v) in d.items()
    ]
    detections.write_text("\n".join(lines) + "\n")
    velocity = ["vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{j}" for j in model.joint_names)]
    for mode in ("converge", "filter", "smooth"):
        out = tmp_path / mode
        args = ["track", "--markers", str(markers_yaml), "--camera", str(camera_yaml), "--detections", str(detections)]
        assert main([*args, "--mode", mode, "--out", str(out), "--no-bag"]) == 0
        with open(out / "estimates.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        header = list(rows[0])
        assert header[-2 * len(velocity) :] == velocity + [f"std_{name}" for name in velocity]
        assert header[: header.index("error_px")][-len(model.joint_names) :] == list(model.joint_names)
        assert len(rows) == len(scene.t)
        filled = [all(row[name] for name in velocity) for row in rows]
        assert all(filled) if mode != "converge" else not any(filled)


@pytest.mark.parametrize("mode", ["filter", "smooth"])
def test_a_close_renaming_keeps_the_filter(cabinet, mode) -> None:
    """rename() with a configuration within the gate redoes the frame: velocity and covariance kept.

    The tracker calls it when a better naming of the frame's markers is found (issue 30): the redone
    frame's estimate is the one without the renaming; a far configuration resets the filter instead.
    """
    model, camera = cabinet
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=3.0, seed=2)
    plain = fs.run(_estimator(model, camera, mode), scene)
    estimator = _estimator(model, camera, mode)
    states = []
    for k, (t, detections) in enumerate(zip(scene.t, scene.detections)):
        state = estimator.update(detections, t)
        if k == 60:
            estimator.rename(state.q)  # the frame's fit: within the gate
            state = estimator.update(detections, t)
        states.append(state)
    if mode == "smooth":
        states = estimator.smooth()
    assert len(states) == len(plain)
    for a, b in zip(states, plain):
        assert a.status == b.status and a.t == b.t
        std = np.sqrt(np.diag(b.velocity_covariance))
        assert np.all(np.abs(a.velocity - b.velocity) <= 0.01 * std)  # the fits converge alike
        np.testing.assert_allclose(a.velocity_covariance, b.velocity_covariance, rtol=1e-3, atol=1e-15)
    far = estimator.state.q.copy()
    far[7] += 0.5  # the door half a radian away: not the same motion
    estimator.rename(far)
    state = estimator.update(scene.detections[-1], scene.t[-1])
    assert np.all(state.velocity == 0.0)  # the filter started again from the fit
