"""End to end on rendered images: Tracker (detect -> name -> estimate) and the detect / track commands."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pinocchio as pin
import pytest

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.sim.scenario import oblique_view
from vvstrack.sim.synthetic import model_rings, render_rings

from .conftest import PRINTER_MARKERS, camera_file


def sequence(model: vt.ArticulatedModel, frames: int, seed: int = 0) -> list[np.ndarray]:
    """True configurations: the printer seen obliquely, swaying by millimetres, its drawer moving."""
    rng = np.random.default_rng(seed)
    base = oblique_view(model)
    truth = []
    for k in range(frames):
        q = base.copy()
        q[:3] += 0.002 * np.sin(0.3 * k + np.array([0.0, 1.0, 2.0]))
        R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix() @ pin.exp3(0.003 * rng.normal(size=3))
        q[3:7] = pin.Quaternion(R).coeffs()
        q[7] = 0.06 + 0.04 * np.sin(0.1 * k)
        q[8] = 0.20
        truth.append(q)
    return truth


def render(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return render_rings(camera, model_rings(model, q), blur_px=1.0, noise=2.0, rng=rng)


def test_track_command_reaches_twice_the_cramer_rao_bound_of_the_detector_noise(
    tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera
) -> None:
    """``vvstrack track --input`` on 60 rendered frames: RMS error / CRB < 2 on every tangent component.

    The bound is computed with the detector's noise measured from the same run's detections.csv (named
    centres against the projected truth), so the test checks the naming and the estimation on top of
    whatever the detector gives.
    """
    truth = sequence(printer, 60)
    camera_yaml = camera_file(tmp_path, camera)
    write_frames(tmp_path / "frames", printer, camera, truth)
    out = tmp_path / "out"
    argv = [
        "track",
        "--markers",
        str(PRINTER_MARKERS),
        "--camera",
        str(camera_yaml),
        "--input",
        str(tmp_path / "frames"),
    ]
    assert main([*argv, "--out", str(out)]) == 0
    estimates = read_rows(out / "estimates.csv")
    assert [row["status"] for row in estimates] == ["ok"] * 60
    centre_errors = []
    for row in read_rows(out / "detections.csv"):
        k = int(round(float(row["t"]) * 30))
        true_pixels = camera.project(printer.marker_positions(truth[k]))
        centre_errors.append([float(row["u"]), float(row["v"])] - true_pixels[printer.marker_index[row["marker"]]])
    assert len(centre_errors) == 6 * 60
    sigma = float(np.sqrt(np.mean(np.square(centre_errors))))  # per coordinate
    columns = ["x", "y", "z", "qx", "qy", "qz", "qw", *printer.joint_names]
    errors = [printer.difference(q, [float(row[c]) for c in columns]) for row, q in zip(estimates, truth)]
    bounds = [np.diag(vt.cramer_rao_bound(printer, camera, q, sigma)) for q in truth]
    ratio = np.sqrt(np.mean(np.square(errors), axis=0) / np.mean(bounds, axis=0))
    print(f"detector noise {sigma:.4f} px per coordinate; RMS / CRB per tangent component: {np.round(ratio, 2)}")
    assert sigma < 0.05
    assert np.all(ratio < 2.0)


def write_frames(folder: Path, model: vt.ArticulatedModel, camera: vt.Camera, truth: list[np.ndarray]) -> None:
    folder.mkdir()
    rng = np.random.default_rng(len(truth))
    for k, q in enumerate(truth):
        cv2.imwrite(str(folder / f"frame{k}.png"), render(model, camera, q, rng))


@pytest.fixture()
def files(tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera) -> tuple[Path, Path, list[np.ndarray]]:
    truth = sequence(printer, 12, seed=3)
    write_frames(tmp_path / "frames", printer, camera, truth)
    return tmp_path / "frames", camera_file(tmp_path, camera), truth


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_track_command_on_an_image_folder(
    tmp_path: Path, files: tuple[Path, Path, list], capsys: pytest.CaptureFixture[str]
) -> None:
    frames, camera_yaml, truth = files
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(camera_yaml), "--input", str(frames)]
    assert main([*argv, "--fps", "25", "--out", str(out)]) == 0
    assert "12 frames, 12 ok" in capsys.readouterr().out
    estimates = read_rows(out / "estimates.csv")
    assert [float(row["t"]) for row in estimates] == pytest.approx([k / 25 for k in range(12)])  # natural order
    for row, q in zip(estimates, truth):
        assert row["status"] == "ok"
        assert abs(float(row["rack"]) - q[7]) < 0.002
        assert np.linalg.norm([float(row[c]) - v for c, v in zip("xyz", q[:3])]) < 0.003
    detections = read_rows(out / "detections.csv")
    assert len(detections) == 6 * 12
    assert {row["marker"] for row in detections} == {f"m{i}" for i in range(6)}


def test_track_command_on_a_video(tmp_path: Path, printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    camera_yaml = camera_file(tmp_path, camera)
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (640, 480))
    rng = np.random.default_rng(4)
    truth = sequence(printer, 10, seed=4)
    for q in truth:
        writer.write(cv2.cvtColor(render(printer, camera, q, rng), cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(camera_yaml), "--input", str(video)]
    assert main([*argv, "--out", str(out)]) == 0
    estimates = read_rows(out / "estimates.csv")
    assert len(estimates) == 10
    assert float(estimates[3]["t"]) == pytest.approx(3 / 15.0)  # the video's own frame rate
    for row, q in zip(estimates, truth):
        assert row["status"] == "ok"
        assert abs(float(row["rack"]) - q[7]) < 0.003  # through JPEG compression


def test_detect_command_on_an_image_folder(tmp_path: Path, files: tuple[Path, Path, list]) -> None:
    frames, camera_yaml, truth = files
    out = tmp_path / "out"
    argv = ["detect", "--input", str(frames), "--camera", str(camera_yaml), "--diameter", "0.04", "--out", str(out)]
    assert main(argv) == 0
    rows = read_rows(out / "detections.csv")
    assert len(rows) == 6 * len(truth)
    assert all(row["marker"] == "" for row in rows)
    first = np.array([[float(row[c]) for c in "xyz"] for row in rows if float(row["t"]) == 0.0])
    markers = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS).marker_positions(truth[0])
    assert np.linalg.norm(first[:, None] - markers[None], axis=2).min(axis=1).max() < 0.01


def test_bad_inputs_give_one_line_and_exit_2(
    tmp_path: Path, files: tuple[Path, Path, list], capsys: pytest.CaptureFixture[str]
) -> None:
    frames, camera_yaml, _ = files
    base = ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(camera_yaml)]
    assert main([*base, "--input", str(tmp_path / "nowhere"), "--out", str(tmp_path / "a")]) == 2
    assert "nowhere: --input: does not exist" in capsys.readouterr().err
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "0.png"), np.zeros((240, 320), np.uint8))
    assert main([*base, "--input", str(small), "--out", str(tmp_path / "b")]) == 2
    assert "image size: 320 x 240 px, but the camera file is for 640 x 480" in capsys.readouterr().err
    (frames / "frame5.png").write_bytes(b"not a png")
    out = tmp_path / "c"
    assert main([*base, "--input", str(frames), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "frame5.png: image: cannot be decoded" in error[0]
    assert len(read_rows(out / "estimates.csv")) == 5  # the frames before the damage are kept
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["detect", "--input", str(empty), "--out", str(tmp_path / "d")]) == 2
    assert "no image files" in capsys.readouterr().err


def test_tracker_loses_and_recovers_and_never_guesses(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    truth = sequence(printer, 12, seed=5)
    rng = np.random.default_rng(6)
    tracker = vt.Tracker(printer, camera)
    base_only = list(model_rings(printer, truth[0]))[:4]
    # starting on the four base rings alone: the printer turned by 180 degrees fits as well
    state = tracker.process(render_rings(camera, base_only, rng=rng), 0.0).state
    assert state.status == "ambiguous"
    statuses = []
    for k, q in enumerate(truth, start=1):
        rings = model_rings(printer, q)
        if k in (5, 6):
            rings = rings[:4]  # the drawer rings hidden while tracking: named by prediction
        image = render_rings(camera, rings if k != 8 else [], rng=rng)  # frame 8: nothing at all
        state = tracker.process(image, k / 30.0).state
        statuses.append(state.status)
        if state.status == "ok":
            assert abs(state.joints["rack"] - q[7]) < 0.002
    assert statuses[:4] == ["ok"] * 4
    assert statuses[4:6] == ["degraded"] * 2  # the drawer joints are unobserved
    assert statuses[7] == "lost"
    assert statuses[8:] == ["ok"] * 4  # found again by the start-up search


def _write_detections(path: Path, frames: list, with_3d: bool) -> None:
    """Rows as ``vvstrack detect`` writes them: unnamed, quality and diameter, and the rings' own 3D."""
    from vvstrack.io.csv_files import DetectionsWriter

    extra = ["quality", "diameter_px"] + (["x", "y", "z", "nx", "ny", "nz"] if with_3d else [])
    with DetectionsWriter(path, extra) as sink:
        for t, rings in frames:
            extras = np.column_stack((rings.quality, rings.diameters))
            if with_3d:
                extras = np.column_stack((extras, rings.positions[:, 0], rings.normals[:, 0]))
            sink.write(t, [("", u, v) for u, v in rings.centres], extras.tolist())


def test_a_detections_file_gives_the_naming_the_rings_own_3d(printer: vt.ArticulatedModel, tmp_path: Path) -> None:
    """``track --detections`` reads the columns ``detect`` writes: the printer's six rings among 20 stray ones,
    named right from the first frame with them (the rings' own 3D prunes the search), not named within the
    default budget from the centres of the same file (README: a dozen strays or more, ``lost``)."""
    from vvstrack.io.csv_files import read_detections
    from vvstrack.sim.synthetic import ring_detections

    from .test_associate import clutter_rings

    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(4)
    frames, truths = [], []
    for k, q in enumerate(sequence(printer, 10)):
        strays, stray_normals = clutter_rings(camera, 20, rng)
        centres = np.vstack((printer.marker_positions(q), strays))
        normals = np.vstack((printer.marker_normals(q), stray_normals))
        order = rng.permutation(len(centres))
        frames.append((k / 30, ring_detections(camera, centres[order], normals[order], edge_noise_px=0.05, rng=rng)))
        truths.append(q)
    # read back: the first circle pose as written, the other that of the same cone
    _write_detections(tmp_path / "with3d.csv", frames, with_3d=True)
    back = read_detections(tmp_path / "with3d.csv")
    diameter = printer.markers[0].outer_diameter
    for frame, (_, rings) in zip(back, frames):
        for given in (frame.detections(diameter), frame.detections()):  # the model's diameter, or the file's
            assert given.has_3d
            assert np.allclose(given.positions[:, 0], rings.positions[:, 0], atol=1e-9)
            assert np.allclose(given.normals[:, 0], rings.normals[:, 0], atol=1e-9)
        other = frame.detections(diameter)
        assert np.allclose(other.positions[:, 1], rings.positions[:, 1], atol=1e-6)
        assert np.allclose(np.abs(np.einsum("kd,kd->k", other.normals[:, 1], rings.normals[:, 1])), 1.0, atol=1e-9)
    _write_detections(tmp_path / "centres.csv", frames, with_3d=False)
    assert not read_detections(tmp_path / "centres.csv")[0].detections().has_3d
    cam = camera_file(tmp_path, camera)
    statuses = {}
    for name in ("with3d", "centres"):
        out = tmp_path / f"out_{name}"
        code = main(["track", "--markers", str(PRINTER_MARKERS), "--camera", str(cam), "--detections",
                     str(tmp_path / f"{name}.csv"), "--out", str(out), "--no-bag"])  # fmt: skip
        assert code == 0
        table = vt.io.read_estimates(out / "estimates.csv")
        statuses[name] = list(table.status)
        for q, row, status in zip(truths, table.configurations(), table.status):
            if status == "ok":
                assert np.linalg.norm(row[:3] - q[:3]) < 0.01  # named right
    print(statuses)
    assert statuses["with3d"][0] == "ok" and statuses["with3d"].count("ok") >= 9
    assert statuses["centres"][0] != "ok"
