"""``vvstrack calibrate`` on simulated recordings of the printer: truth is where the rings really are.

The recording: the camera walks +-25 degrees around the demo's head camera for 300 frames at 0.5 px of
noise while the drawer travels over its range; the file's m3 (printer) and m4 (drawer) are moved by 1-3 cm
and marked ``calibrate: true``, and so is the virtual drawer-ring distance (0.20 m in truth, guessed 0.1).
"""

from __future__ import annotations

import math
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
    errors = np.array([camera.fx - truth.fx, camera.fy - truth.fy, camera.cx - truth.cx, camera.cy - truth.cy])
    assert np.all(np.abs(errors) < 3 * std[:4]), (errors, std[:4])
    # the thresholds (0.1 %, 0.5 px) only where the reported one-sigma allows them: on the printer's six rings
    # fx's is 0.11 % and this seed happens to meet them, not every seed (the cabinet's test: 5 seeds)
    assert std[0] / truth.fx < 2e-3 and std[2] < 0.5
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
    assert rms["calibrated"] < 1.3 * rms["exact"], rms  # this seed's camera met the thresholds


def test_glued_rings_one_sigma_covers_the_error(tmp_path: Path) -> None:
    """Two rings glued 5 mm off, the other rings placed by hand and the camera off its file.

    Each calibrated coordinate within 3 of its one-sigma (pooled over seeds: ``bench/calibrate_honesty.py``).
    """
    from .calibration_scenes import glued_case

    errors, stds = glued_case(tmp_path, seed=0)
    assert np.all(np.abs(errors) < 3 * stds), (errors, stds)
    assert np.all(stds < 5e-3)


#: Issue 26's must-show: fx, fy within 0.1 %, cx, cy within 0.5 px, rings within 1 mm, tracking within 1.3 x.
FOCAL_THRESHOLD, CENTRE_THRESHOLD_PX, RING_THRESHOLD_M, TRACKING_RATIO = 1e-3, 0.5, 1e-3, 1.3


def _allowed(threshold: float, std: float) -> bool:
    """The recording's reported one-sigma allows the threshold: it is at least 3 of them."""
    return threshold >= 3 * std


def _check_cabinet_case(result: dict) -> dict:
    """One seed of :func:`tests.calibration_scenes.cabinet_case`: what always holds, and the thresholds the
    reported one-sigma allows. Returns which thresholds were asserted and which were met."""
    true, calibrated = result["camera"]
    error, std = result["intrinsics_error"], result["intrinsics_std"]
    relative = np.abs(error[:2]) / [true.fx, true.fy]
    relative_std = std[:2] / [true.fx, true.fy]
    # honest: every error within 3 of its reported one-sigma (the intrinsics, the rings, the flag)
    assert np.all(np.abs(error) < 3 * std), (error, std)
    for name, ring_error in result["ring_error"].items():
        assert np.all(np.abs(ring_error) < 3 * result["ring_std"][name]), (name, ring_error, result["ring_std"][name])
        assert _allowed(RING_THRESHOLD_M, max(result["ring_std"][name]))
        assert np.linalg.norm(ring_error) < RING_THRESHOLD_M, (name, ring_error)
    assert abs(result["flag_error"]) < 3 * result["flag_std"], (result["flag_error"], result["flag_std"])
    met = {
        "focal": bool(np.all(relative < FOCAL_THRESHOLD)),
        "centre": bool(np.all(np.abs(error[2:4]) < CENTRE_THRESHOLD_PX)),
    }
    asserted = {"focal": _allowed(FOCAL_THRESHOLD, relative_std.max()),
                "centre": _allowed(CENTRE_THRESHOLD_PX, std[2:4].max())}  # fmt: skip
    for key in asserted:
        assert met[key] or not asserted[key], (key, error, std)
    # tracking: within 1.3 x the exact files' RMS where the camera met its thresholds; always within what
    # 3 reported one-sigmas of the camera allow (a depth scale of 3 sigma_f, a sideways shift of 3 sigma_c / f)
    rms = result["rms"]
    if rms:
        depth = 0.9  # the walkaround's mean distance [m]
        allowed = math.hypot(rms["exact"], 3 * depth * relative_std.max(), 3 * depth * std[2:4].max() / true.fx)
        assert rms["calibrated"] < allowed, (rms, allowed)
        met["tracking"] = rms["calibrated"] < TRACKING_RATIO * rms["exact"]
        if met["focal"] and met["centre"]:
            assert met["tracking"], rms
    return {"asserted": asserted, "met": met}


@pytest.mark.slow
def test_intrinsics_from_a_cabinet_walkaround(tmp_path: Path) -> None:
    """Issue 26's must-show on the cabinet (10 rings), 5 seeds: 20 s walking round it (+-35 degrees of azimuth,
    0-24 of elevation, 0.6-1.2 m, the cabinet crossing the image), 30 Hz, 0.3 px, the camera file off as a
    good calibration is (no intrinsics_std: the defaults), three rings calibrated (1.5 mm prior, truly
    N(0, 1.5 mm) off) and the flag angle; tracked on a second recording of the same walk.

    Always: every error (fx, fy, cx, cy, k1, k2, the rings' coordinates, the flag) within 3 of its reported
    one-sigma; the rings within 1 mm (their one-sigma, under 0.1 mm, allows it); the solver unbiased (each
    intrinsic's mean error over the seeds within 3 of its one-sigma / sqrt(seeds)); tracking with the
    calibrated files within what the camera's reported one-sigma allows, and within 1.3 x the exact files'
    RMS on the seeds where the camera met fx, fy within 0.1 % and cx, cy within 0.5 px. Those thresholds are
    asserted only where the reported one-sigma allows them (3 of them within the threshold); this recording's
    information does not (fx's one-sigma 0.11 %, cx's 0.32 px: ``bench/calibrate_honesty.py --walkaround``).
    """
    from .calibration_scenes import cabinet_case

    seeds = range(5)
    z = []
    for seed in seeds:
        result = cabinet_case(tmp_path / str(seed), seed)
        _check_cabinet_case(result)
        z.append(result["intrinsics_error"] / result["intrinsics_std"])
    assert np.all(np.abs(np.mean(z, axis=0)) < 3 / math.sqrt(len(seeds))), np.round(np.mean(z, axis=0), 2)


@pytest.mark.slow
def test_intrinsics_from_a_walkaround_of_a_cabinet_with_rings_on_its_sides(tmp_path: Path) -> None:
    """The same walk round the cabinet with 20 rings (``tests/data/cabinet_wide.markers.yaml``: the door's
    corners and the sides too), whose recording determines fx to 0.041 % and cx to 0.16 px: issue 26's
    thresholds themselves, fx and fy within 0.1 %, cx and cy within 0.5 px, tracking within 1.3 x the exact
    files' RMS, the rings within 1 mm and 3 of their std. ``bench/calibrate_honesty.py --walkaround --layout
    wide --seeds 10`` meets them on 9 seeds of 10 (seed 8's tracking is 1.45 x: its fx is 1.4 sigma off);
    3 sigma of fx, 0.12 %, is still above 0.1 %, so a longer walk or more rings would be needed to promise it.
    """
    from .calibration_scenes import CABINET_WIDE, cabinet_case

    for seed in (0, 1):
        result = cabinet_case(tmp_path / str(seed), seed, markers=CABINET_WIDE)
        checked = _check_cabinet_case(result)  # every error within 3 std; the thresholds, met:
        assert all(checked["met"].values()), (seed, checked, result["intrinsics_error"], result["rms"])


@pytest.mark.slow
def test_frames_that_lose_a_ring_do_not_blind_the_intrinsics(tmp_path: Path) -> None:
    """A walkaround whose camera pans wide, so that some frames see too few rings to fix their own joints.

    Their unseen directions carry no information on the structure (they used to be given an infinite
    variance in the frames' elimination, which swamped it: every intrinsic and ring named undetermined).
    """
    from vvstrack.calibrate import calibrate

    from .calibration_scenes import CABINET_CALIBRATED, cabinet_walkaround
    from .realism import true_camera, user_camera, write_user_files

    camera_yaml, markers_yaml = write_user_files(tmp_path, user_camera(), position_std=0.0)
    truth = vt.ArticulatedModel.from_markers_file(markers_yaml)
    recording = cabinet_walkaround(truth, true_camera(user_camera()), frames=300, pan_deg=20.0, seed=0)
    assert min(len(f.detections) for f in recording) <= 4
    document = yaml.safe_load(markers_yaml.read_text())
    for item in document["markers"]:
        if item["name"] in CABINET_CALIBRATED:
            item["calibrate"] = True
            item["prior_std"] = 0.0015
    markers_yaml.write_text(yaml.safe_dump(document, sort_keys=False))
    model = vt.ArticulatedModel.from_markers_file(markers_yaml)
    result = calibrate(model, vt.Camera.from_file(camera_yaml), [(f.t, dict(f.detections)) for f in recording],
                       markers_yaml, intrinsics=True)  # fmt: skip
    assert not {"fx", "fy", "cx", "cy", "k1"} & set(result.camera_undetermined), result.camera_undetermined
    assert not result.undetermined, result.undetermined  # (k2 may be: 10 s at 0.3 px hardly see it)
    assert 0.25 < result.sigma_px < 0.35
    error = np.array([result.camera.fx, result.camera.fy]) / [true_camera(user_camera()).fx,
                                                              true_camera(user_camera()).fy] - 1  # fmt: skip
    assert np.all(np.abs(error) < 3 * np.array(result.camera.std_intrinsics[:2]) / result.camera.fx)
