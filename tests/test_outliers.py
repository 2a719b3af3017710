"""Never confidently wrong: outliers and wrong names in a recording of our own cabinet, through ``vvstrack track``.

Each corruption of the clean recording (300 frames, 0.5 px noise) must keep the position RMS within 1.2
times the clean run's, never publish as ``ok`` a frame whose error exceeds 5 sigma of the clean run's
error (position and every joint), and report the rejected markers.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

import vvstrack as vt
import vvstrack.detect
from vvstrack.cli import main
from vvstrack.io import DetectionsWriter, read_estimates

from .conftest import CABINET_MARKERS, camera_file, xtion
from .recordings import Frame, cabinet_recording

pytestmark = pytest.mark.slow
FRAMES = 300


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[vt.ArticulatedModel, Path, list[Frame], dict]:
    model = vt.ArticulatedModel.from_markers_file(CABINET_MARKERS)
    folder = tmp_path_factory.mktemp("outliers")
    camera_yaml = camera_file(folder, xtion())
    recording = cabinet_recording(model, xtion(), FRAMES, noise_px=0.5, seed=1)
    clean = errors(
        model, track(folder / "clean", camera_yaml, [named_rows(f.detections) for f in recording]), recording
    )
    return model, camera_yaml, recording, clean


def named_rows(detections: dict[str, tuple[float, float]]) -> list[tuple[str, float, float]]:
    return [(name, u, v) for name, (u, v) in detections.items()]


def track(out: Path, camera_yaml: Path, frames: list[list[tuple[str, float, float]]]):  # noqa: ANN201
    """``vvstrack track --detections`` on the frames' rows; the estimates read back."""
    out.mkdir(parents=True, exist_ok=True)
    with DetectionsWriter(out / "detections.csv") as writer:
        for k, rows in enumerate(frames):
            writer.write(k / 30.0, rows)
    argv = ["track", "--markers", str(CABINET_MARKERS), "--camera", str(camera_yaml), "--detections"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*argv, str(out / "detections.csv"), "--no-bag", "--out", str(out)]) == 0
    return read_estimates(out / "estimates.csv")


def errors(model: vt.ArticulatedModel, table, recording: list[Frame]) -> dict:  # noqa: ANN001
    """Per frame: status, position error [m], |joint errors|, n_rejected; and the RMS over estimated frames."""
    q = table.configurations()
    estimated = table.has_estimate
    position = np.linalg.norm(q[:, :3] - np.array([f.q[:3] for f in recording]), axis=1)
    joints = np.abs(q[:, 7:] - np.array([f.q[7:] for f in recording]))
    joints[:, 1] = np.abs(np.angle(np.exp(1j * joints[:, 1])))  # the continuous knob, modulo a turn
    return {
        "status": table.status,
        "estimated": estimated,
        "position": position,
        "joints": joints,
        "n_rejected": table["n_rejected"],
        "rms": float(np.sqrt(np.mean(position[estimated] ** 2))),
        "joint_rms": np.sqrt(np.mean(joints[estimated] ** 2, axis=0)),
    }


def check(name: str, result: dict, clean: dict, corrupted: np.ndarray) -> None:
    ok = result["status"] == "ok"
    ratio = result["rms"] / clean["rms"]
    worst = np.max(result["position"][ok] / clean["rms"])
    worst_joint = np.max(result["joints"][ok] / clean["joint_rms"])
    reported = np.mean(result["n_rejected"][corrupted] > 0) if corrupted.any() else 0.0
    print(f"{name}: position RMS {1e3 * result['rms']:.2f} mm = {ratio:.2f} x clean ({1e3 * clean['rms']:.2f} mm); "
          f"{ok.sum()} ok, {result['estimated'].sum()} estimated of {len(ok)}; worst ok frame {worst:.1f} sigma "
          f"(joints {worst_joint:.1f}); corrupted frames with a rejection: {100 * reported:.0f} %")  # fmt: skip
    assert ratio <= 1.2
    assert worst <= 5.0 and worst_joint <= 5.0
    assert ok.sum() >= 0.8 * len(ok)


def test_clean_run_is_ok(setup: tuple) -> None:
    _, _, _, clean = setup
    print(f"clean: position RMS {1e3 * clean['rms']:.2f} mm, joints {np.round(clean['joint_rms'], 4)}")
    assert np.all(clean["status"] == "ok")
    assert clean["rms"] < 0.005


def test_one_named_marker_off_by_20_to_50_px_in_5_percent_of_frames(setup: tuple, tmp_path: Path) -> None:
    model, camera_yaml, recording, clean = setup
    rng = np.random.default_rng(2)
    corrupted = rng.random(FRAMES) < 0.05
    frames, moved = [], []
    for frame, bad in zip(recording, corrupted):
        detections = dict(frame.detections)
        if bad:
            name = model.marker_names[rng.integers(len(model.markers))]
            angle, size = rng.uniform(0, 2 * np.pi), rng.uniform(20, 50)
            u, v = detections[name]
            detections[name] = (u + size * np.cos(angle), v + size * np.sin(angle))
            moved.append(name)
        frames.append(named_rows(detections))
    result = errors(model, track(tmp_path, camera_yaml, frames), recording)
    check("one marker off by 20-50 px", result, clean, corrupted)
    assert np.all(result["n_rejected"][corrupted] >= 1)  # every displaced marker is reported


def test_two_named_markers_swapped_in_5_percent_of_frames(setup: tuple, tmp_path: Path) -> None:
    model, camera_yaml, recording, clean = setup
    rng = np.random.default_rng(3)
    corrupted = rng.random(FRAMES) < 0.05
    frames = []
    for frame, bad in zip(recording, corrupted):
        detections = dict(frame.detections)
        if bad:
            a, b = rng.choice(model.marker_names, 2, replace=False)
            detections[a], detections[b] = detections[b], detections[a]
        frames.append(named_rows(detections))
    result = errors(model, track(tmp_path, camera_yaml, frames), recording)
    check("two markers swapped", result, clean, corrupted)
    assert np.all((result["n_rejected"][corrupted] >= 2) | (result["status"][corrupted] != "ok"))


def test_unnamed_detections_with_1_to_3_random_points_per_frame(setup: tuple, tmp_path: Path) -> None:
    model, camera_yaml, recording, clean = setup
    rng = np.random.default_rng(4)
    frames = []
    for frame in recording:
        rows = [("", u, v) for u, v in frame.detections.values()]
        rows += [("", *rng.uniform([0, 0], [640, 480])) for _ in range(rng.integers(1, 4))]
        frames.append([rows[i] for i in rng.permutation(len(rows))])
    result = errors(model, track(tmp_path, camera_yaml, frames), recording)
    check("1-3 random points", result, clean, np.zeros(FRAMES, dtype=bool))


def test_unnamed_detections_with_a_spurious_point_2_to_6_px_from_a_marker(setup: tuple, tmp_path: Path) -> None:
    model, camera_yaml, recording, clean = setup
    rng = np.random.default_rng(5)
    corrupted = rng.random(FRAMES) < 0.2
    frames = []
    for frame, bad in zip(recording, corrupted):
        rows = [("", u, v) for u, v in frame.detections.values()]
        if bad:
            u, v = rows[rng.integers(len(rows))][1:]
            angle, gap = rng.uniform(0, 2 * np.pi), rng.uniform(2, 6)
            rows.append(("", u + gap * np.cos(angle), v + gap * np.sin(angle)))
        frames.append([rows[i] for i in rng.permutation(len(rows))])
    result = errors(model, track(tmp_path, camera_yaml, frames), recording)
    check("a spurious point 2-6 px from a marker", result, clean, corrupted)
    # and through the Python API: the spurious point never takes a name (it is the last row before shuffling)
    tracker = vt.Tracker(model, xtion())
    rng = np.random.default_rng(5)
    for k, frame in enumerate(recording[:60]):
        centres = np.array(list(frame.detections.values()))
        u, v = centres[rng.integers(len(centres))]
        angle, gap = rng.uniform(0, 2 * np.pi), rng.uniform(2, 6)
        spurious = np.array([u + gap * np.cos(angle), v + gap * np.sin(angle)])
        result_k = tracker.process_detections(vt.detect.Detections.from_centres(np.vstack((centres, spurious))), k / 30)
        assert result_k.names[-1] is None
        assert result_k.state.status != "ok" or len(result_k.named()) >= len(centres) - 1
