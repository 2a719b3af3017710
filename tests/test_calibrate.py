"""``vvstrack calibrate`` on simulated recordings of the printer: truth is where the rings really are.

The recording: the camera walks +-25 degrees around the demo's head camera for 300 frames at 0.5 px of
noise while the drawer travels over its range; the file's m3 (printer) and m4 (drawer) are moved by 1-3 cm
and marked ``calibrate: true``, and so is the virtual drawer-ring distance (0.20 m in truth, guessed 0.1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import vvstrack as vt
from vvstrack.calibrate import run_calibrate
from vvstrack.cli import main
from vvstrack.estimate.bounds import cramer_rao_bound
from vvstrack.io.csv_files import DetectionsWriter
from vvstrack.markers_file import write_markers_file

from .conftest import CAMERA_YAML, PRINTER_MARKERS
from .recordings import printer_walkaround

DISPLACED = {"m3": [0.2435, 0.18, -0.015], "m4": [0.1405, -0.09, 0.012]}  # 2.5 and 2.9 cm off


def _guessed_file(folder: Path, displaced: dict = DISPLACED, distance: bool = True) -> Path:
    """The printer's file with ``displaced`` markers to calibrate; the others exact (the simulation's truth)."""
    data = yaml.safe_load(PRINTER_MARKERS.read_text())
    data["defaults"]["position_std"] = 0.0
    for item in data["markers"]:
        if item["name"] in displaced:
            item["xyz"] = displaced[item["name"]]
            item["calibrate"] = True
    data["virtual_joints"][0]["calibrate"] = distance
    path = folder / "guess.markers.yaml"
    write_markers_file(data, PRINTER_MARKERS, path)
    return path


@pytest.fixture(scope="module")
def walkaround(printer: vt.ArticulatedModel) -> list:
    return printer_walkaround(printer, vt.Camera.from_file(CAMERA_YAML), frames=300, seed=11)


def _frames(recording: list) -> list:
    return [(frame.t, dict(frame.detections)) for frame in recording]


@pytest.mark.slow
def test_calibrate_recovers_the_rings_and_the_distance(
    walkaround: list, printer: vt.ArticulatedModel, camera: vt.Camera, tmp_path: Path
) -> None:
    result = run_calibrate(_guessed_file(tmp_path), camera, _frames(walkaround), tmp_path)
    truth = {m.name: m.position for m in printer.markers}
    for name in DISPLACED:
        assert np.linalg.norm(result.positions[name] - truth[name]) < 1e-3, name
        assert np.all(result.position_std[name] < 5e-4)
    assert abs(result.values["drawer_marker_distance"] - 0.20) < 5e-4
    assert not result.undetermined
    table = (tmp_path / "calibration.csv").read_text().splitlines()
    assert table[0].startswith("name,old_x") and len(table) == 4
    # tracking the same recording with the calibrated file: back at the Cramer-Rao bound
    model = vt.ArticulatedModel.from_markers_file(tmp_path / "calibrated.markers.yaml")
    assert model.locked_joints == {"drawer_marker_distance": pytest.approx(result.values["drawer_marker_distance"])}
    estimator = vt.Estimator(model, camera, pixel_sigma=0.5)
    errors, variances, drawer_seen = [], [], []
    for frame in walkaround:
        state = estimator.update(frame.detections, frame.t)
        assert state.status.has_estimate
        errors.append(model.difference(frame.q, state.q)[:7])
        bound = cramer_rao_bound(
            model, camera, frame.q, 0.5, visible=frame.detections, locked=["drawer_marker_distance"]
        )
        variances.append(np.diag(bound)[:7])
        drawer_seen.append("m4" in frame.detections or "m5" in frame.detections)
    errors, variances, seen = np.array(errors), np.array(variances), np.array(drawer_seen)
    ratio = np.sqrt(np.mean(np.square(errors[:, :6]), axis=0) / np.mean(variances[:, :6], axis=0))
    rack = np.sqrt(np.mean(np.square(errors[seen, 6])) / np.mean(variances[seen, 6]))  # where a drawer ring is seen
    assert seen.mean() > 0.5
    assert np.all((ratio > 0.9) & (ratio < 1.15)) and 0.9 < rack < 1.15, (np.round(ratio, 3), rack)


@pytest.mark.slow
def test_calibrate_shrugs_off_two_percent_gross_outliers(walkaround: list, camera: vt.Camera, tmp_path: Path) -> None:
    clean = run_calibrate(_guessed_file(tmp_path), camera, _frames(walkaround), tmp_path)
    rng = np.random.default_rng(5)
    frames = _frames(walkaround)
    for _, detections in frames:
        for name in list(detections):
            if rng.random() < 0.02:
                u, v = detections[name]
                detections[name] = (u + rng.choice([-1, 1]) * rng.uniform(10, 60), v + rng.uniform(-60, 60))
    (tmp_path / "outliers").mkdir()
    dirty = run_calibrate(_guessed_file(tmp_path), camera, frames, tmp_path / "outliers")
    for name in DISPLACED:
        assert np.linalg.norm(dirty.positions[name] - clean.positions[name]) < 2e-4, name


@pytest.mark.slow
def test_a_ring_whose_joint_never_moves_is_undetermined(
    printer: vt.ArticulatedModel, camera: vt.Camera, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    still = printer_walkaround(printer, camera, frames=60, moving_camera=False, drawer=(0.05, 0.05), seed=2)
    guessed = _guessed_file(tmp_path, {"m4": DISPLACED["m4"]}, distance=False)
    detections = tmp_path / "detections.csv"
    with DetectionsWriter(detections) as writer:
        for frame in still:
            writer.write(frame.t, [(name, *uv) for name, uv in frame.detections.items()])
    code = main(["calibrate", "--markers", str(guessed), "--camera", str(CAMERA_YAML), "--detections", str(detections),
                 "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0
    line = next(line for line in out.splitlines() if line.strip().startswith("m4:"))
    assert "undetermined" in line and "line of sight" in line and "left at its guess" in line
    assert "one-sigma undetermined" in line or float(line.split("one-sigma ")[1].split(" mm")[0]) < 1e3  # no 4e17
    moved = float(line.split("joint rack moved ")[1].split(" mm")[0])  # the per-frame estimates' jitter only
    assert moved < 15.0
    calibrated = yaml.safe_load((tmp_path / "calibrated.markers.yaml").read_text())
    m4 = next(item for item in calibrated["markers"] if item["name"] == "m4")
    assert m4["xyz"] == DISPLACED["m4"] and "std" not in m4


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


def test_calibrate_bad_input_is_one_line(walkaround: list, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    detections = tmp_path / "detections.csv"
    with DetectionsWriter(detections) as writer:
        for frame in walkaround[:8]:
            writer.write(frame.t, [(name, *uv) for name, uv in frame.detections.items()])
    base = ["calibrate", "--camera", str(CAMERA_YAML), "--detections", str(detections), "--out", str(tmp_path)]
    code, err = _cli([*base, "--markers", str(_guessed_file(tmp_path))], capsys)
    assert code == 2 and "frames" in err and "at least 10" in err and err.count("\n") == 1
    with DetectionsWriter(detections) as writer:
        for frame in walkaround[:20]:
            writer.write(frame.t, [(name, *uv) for name, uv in frame.detections.items()])
    code, err = _cli([*base, "--markers", str(PRINTER_MARKERS)], capsys)
    assert code == 2 and "no marker or virtual joint has calibrate: true" in err and err.count("\n") == 1
    gauge = _guessed_file(tmp_path, {"m4": DISPLACED["m4"], "m5": [0.0, 0.0, 0.0]}, distance=False)
    code, err = _cli([*base, "--markers", str(gauge)], capsys)
    assert code == 2 and "cannot fix rack" in err and "m0, m1, m2, m3" in err and err.count("\n") == 1


@pytest.mark.slow
def test_calibrate_from_images(printer: vt.ArticulatedModel, camera: vt.Camera, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    """The image path: rendered frames of the walkaround, detected and named by the Tracker, then calibrated."""
    import cv2

    from vvstrack.geometry import marker_visibility
    from vvstrack.sim.synthetic import model_rings, render_rings

    rng = np.random.default_rng(4)
    frames = tmp_path / "frames"
    frames.mkdir()
    for k, frame in enumerate(printer_walkaround(printer, camera, frames=60, seed=3)):
        seen = marker_visibility(printer, camera, frame.q).visible
        rings = [ring for ring, ok in zip(model_rings(printer, frame.q), seen) if ok]
        cv2.imwrite(str(frames / f"{k:04d}.png"), render_rings(camera, rings, rng=rng))
    guessed = _guessed_file(tmp_path, {"m3": DISPLACED["m3"]}, distance=True)
    code = main(["calibrate", "--markers", str(guessed), "--camera", str(CAMERA_YAML), "--input", str(frames),
                 "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    calibrated = vt.ArticulatedModel.from_markers_file(tmp_path / "calibrated.markers.yaml")
    m3 = calibrated.markers[calibrated.marker_index["m3"]].position
    assert np.linalg.norm(m3 - printer.markers[printer.marker_index["m3"]].position) < 1e-3
    assert abs(calibrated.locked_joints["drawer_marker_distance"] - 0.20) < 5e-4


# -- issue 26: --intrinsics, honest one-sigmas, undetermined figures ---------------------------------------


def test_opencv_camera_file_reads_back_with_cv2_and_vvstrack(tmp_path: Path) -> None:
    import cv2

    from vvstrack.calibrate import camera_to_opencv_yaml

    camera = vt.Camera(571.2, 570.9, 320.7, 238.4, 640, 480, distortion=(0.011, -0.002, 0.0, 0.0, 0.0))
    camera = camera.with_intrinsics([571.2, 570.9, 320.7, 238.4, 0.011, -0.002, 0, 0, 0],
                                    [0.6, 0.6, 0.5, 0.5, 0.003, 0.01, 0, 0, 0])  # fmt: skip
    path = tmp_path / "camera.yaml"
    path.write_text(camera_to_opencv_yaml(camera))
    back = vt.Camera.from_file(path)
    assert back.matrix == pytest.approx(camera.matrix) and back.distortion == pytest.approx(camera.distortion)
    assert back.std_intrinsics == pytest.approx(camera.std_intrinsics)
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert storage.getNode("camera_matrix").mat() == pytest.approx(camera.matrix)
    assert storage.getNode("distortion_coefficients").mat().ravel() == pytest.approx(camera.distortion)
    assert storage.getNode("intrinsics_std").mat().ravel() == pytest.approx(camera.std_intrinsics)
    assert storage.getNode("image_width").real() == 640
    storage.release()


def test_intrinsics_from_a_still_camera_are_named_undetermined(
    printer: vt.ArticulatedModel, camera: vt.Camera, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A camera that does not move: the focal lengths (against depth) and k2 are named, left as given."""
    from .calibration_scenes import swing_walkaround, write_detections

    still = swing_walkaround(printer, camera, frames=40, moving_camera=False, seed=2)
    guessed = _guessed_file(tmp_path, {"m4": [0.1655, -0.10, 0.0]}, distance=True)
    detections = write_detections(tmp_path / "detections.csv", still)
    opencv = tmp_path / "opencv.yaml"
    from vvstrack.calibrate import camera_to_opencv_yaml

    opencv.write_text(camera_to_opencv_yaml(camera))
    code = main(["calibrate", "--markers", str(guessed), "--camera", str(opencv), "--detections", str(detections),
                 "--out", str(tmp_path), "--intrinsics"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    lines = [line for line in out.splitlines() if line.strip().startswith("camera ")]
    named = {line.split()[1].rstrip(":") for line in lines if "undetermined" in line and "left as given" in line}
    assert {"fx", "fy", "k2"} <= named, out
    assert "e+" not in out  # no absurd figure anywhere
    written = vt.Camera.from_file(tmp_path / "calibrated.camera.yaml")
    assert (tmp_path / "calibrated.camera.yaml").read_text().startswith("%YAML:1.0")
    assert written.fx == camera.fx and written.std_intrinsics[0] == pytest.approx(camera.std_intrinsics[0])
    assert np.all(written.std_intrinsics < 10.0)


@pytest.mark.slow
def test_intrinsics_from_a_walkaround(printer: vt.ArticulatedModel, tmp_path: Path) -> None:
    """20 s around the printer (+-35 degrees, 30 Hz, 0.3 px), the camera file off as a good calibration is."""
    from vvstrack.io import read_estimates

    from .calibration_scenes import swing_walkaround, user_markers, write_detections
    from .realism import true_camera

    user = vt.Camera.from_file(CAMERA_YAML)
    truth = true_camera(user)
    recording = swing_walkaround(printer, truth, frames=600, seed=1)
    guessed = user_markers(tmp_path, PRINTER_MARKERS, {}, {"m4": [0.1405, -0.09, 0.012]}, position_std=0.0)
    detections = write_detections(tmp_path / "detections.csv", recording)
    out = tmp_path / "calibration"
    code = main(["calibrate", "--markers", str(guessed), "--camera", str(CAMERA_YAML), "--detections",
                 str(detections), "--out", str(out), "--intrinsics"])  # fmt: skip
    assert code == 0
    camera = vt.Camera.from_file(out / "calibrated.camera.yaml")
    std = camera.std_intrinsics
    assert abs(camera.fx / truth.fx - 1) < 1e-3 and abs(camera.fy / truth.fy - 1) < 1e-3, (camera, truth)
    assert abs(camera.cx - truth.cx) < 0.5 and abs(camera.cy - truth.cy) < 0.5, (camera, truth)
    errors = np.array([camera.fx - truth.fx, camera.fy - truth.fy, camera.cx - truth.cx, camera.cy - truth.cy])
    assert np.all(np.abs(errors) < 3 * std[:4])
    model = vt.ArticulatedModel.from_markers_file(out / "calibrated.markers.yaml")
    m4 = model.markers[model.marker_index["m4"]]
    error = m4.position - printer.markers[printer.marker_index["m4"]].position
    assert np.linalg.norm(error) < 1e-3 and np.all(np.abs(error) < 3 * m4.std), (error, m4.std)
    # tracking with the calibrated files against the exact ones
    exact = tmp_path / "exact.camera.yaml"
    exact.write_text(truth.to_ros_yaml())
    rms = {}
    runs = [
        ("exact", PRINTER_MARKERS, exact),
        ("calibrated", out / "calibrated.markers.yaml", out / "calibrated.camera.yaml"),
    ]
    for name, markers_file, camera_file in runs:
        code = main(["track", "--markers", str(markers_file), "--camera", str(camera_file), "--detections",
                     str(detections), "--out", str(tmp_path / name)])  # fmt: skip
        assert code == 0
        table = read_estimates(tmp_path / name / "estimates.csv")
        position = np.column_stack([table["x"], table["y"], table["z"]])
        true = np.array([frame.q[:3] for frame in recording])
        ok = np.all(np.isfinite(position), axis=1)
        assert ok.mean() > 0.7
        rms[name] = float(np.sqrt(np.mean(np.sum((position[ok] - true[ok]) ** 2, axis=1))))
    assert rms["calibrated"] < 1.3 * rms["exact"], rms


def test_glued_rings_one_sigma_covers_the_error(tmp_path: Path) -> None:
    """Two rings glued 5 mm off, the other rings placed by hand and the camera off its file.

    Each calibrated coordinate within 3 of its one-sigma (pooled over seeds: ``bench/calibrate_honesty.py``).
    """
    from .calibration_scenes import glued_case

    errors, stds = glued_case(tmp_path, seed=0)
    assert np.all(np.abs(errors) < 3 * stds), (errors, stds)
    assert np.all(stds < 5e-3)
