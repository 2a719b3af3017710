"""Several objects in one stream with identical rings: the printer and the test cabinet side by side.

Truth: the simulated configurations; the Cramer-Rao bound at the detector's noise measured in the same
run; a second run in which the cabinet disappears for 30 frames.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.estimate.bounds import cramer_rao_bound
from vvstrack.geometry import marker_visibility
from vvstrack.io.csv_files import read_estimates
from vvstrack.rotations import matrix_from_rpy, quaternion_xyzw_from_matrix
from vvstrack.sim.synthetic import model_rings, render_rings

from .conftest import CABINET_MARKERS, PRINTER_MARKERS, camera_file
from .recordings import cabinet_trajectory

CAMERA = vt.Camera(900.0, 900.0, 639.5, 359.5, 1280, 720)
FRAMES = 150
GONE = range(30, 60)  # frames without the cabinet in the second run


@pytest.fixture(scope="module")
def objects() -> tuple[vt.ArticulatedModel, vt.ArticulatedModel]:
    return vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS), vt.ArticulatedModel.from_markers_file(
        CABINET_MARKERS
    )


def _truth(printer: vt.ArticulatedModel, cabinet: vt.ArticulatedModel, cabinet_path: list, k: int) -> tuple:
    qp = printer.initial_guess.copy()
    qp[:3] = (-0.35, 0.05 + 0.01 * np.sin(k / 11), 1.1)
    qp[3:7] = quaternion_xyzw_from_matrix(matrix_from_rpy(np.deg2rad([25.0, 15.0 + 3.0 * np.sin(k / 20), 0.0])))
    qp[7] = 0.05 + 0.05 * np.sin(k / 15)
    qp[8] = 0.2
    qc = cabinet_path[k].copy()
    qc[:3] += (0.35, 0.0, 0.2)
    return qp, qc


def _frames(objects: tuple, without_cabinet: range = range(0)) -> tuple[list[np.ndarray], list[tuple]]:
    printer, cabinet = objects
    path = cabinet_trajectory(cabinet, FRAMES)
    images, truths = [], []
    for k in range(FRAMES):
        qp, qc = _truth(printer, cabinet, path, k)
        rings = []
        for model, q in ((printer, qp), (cabinet, qc)):
            if model is cabinet and k in without_cabinet:
                continue
            seen = marker_visibility(model, CAMERA, q).visible
            rings += [ring for ring, ok in zip(model_rings(model, q), seen) if ok]
        images.append(render_rings(CAMERA, rings, rng=np.random.default_rng(k)))
        truths.append((qp, qc))
    return images, truths


@pytest.fixture(scope="module")
def runs(objects: tuple) -> dict:
    """Both objects throughout, then the cabinet gone for 30 frames: each frame's results."""
    results = {}
    for label, gone in (("both", range(0)), ("gone", GONE)):
        images, truths = _frames(objects, gone)
        tracker = vt.Tracker(list(objects), CAMERA)
        assert isinstance(tracker, vt.ObjectsTracker)
        results[label] = ([tracker.process(image, k / 30) for k, image in enumerate(images)], truths)
    return results


@pytest.mark.slow
def test_each_object_is_at_its_bound_and_no_ring_is_named_twice(objects: tuple, runs: dict) -> None:
    printer, cabinet = objects
    frames, truths = runs["both"]
    residuals = {"printer": [], "cabinet": []}
    for results, (qp, qc) in zip(frames, truths):
        named = [tuple(np.round(c, 6)) for r in results.values() for n, c in zip(r.names, r.detections.centres) if n]
        assert len(named) == len(set(named))  # no ring named for both
        for name, model, q in (("printer", printer, qp), ("cabinet", cabinet, qc)):
            result = results[name]
            assert result.state.status.has_estimate, (name, result.state.reasons)
            truth = CAMERA.project(model.marker_positions(q))
            for marker, (u, v) in result.named().items():
                residuals[name].append(np.array([u, v]) - truth[model.marker_index[marker]])
    for name, model in (("printer", printer), ("cabinet", cabinet)):
        sigma = float(np.sqrt(np.mean(np.square(residuals[name]))))  # the detector's noise on its rings [px]
        assert sigma < 0.1
        errors, variances = [], []
        ok = [results[name].status == "ok" for results in frames]
        assert np.mean(ok) > 0.5  # the others: a joint whose only ring is turned away, "degraded"
        for results, truth, good in zip(frames[10:], truths[10:], ok[10:]):
            if not good:
                continue
            q = truth[0] if name == "printer" else truth[1]
            result = results[name]
            errors.append(model.difference(q, result.state.q))
            variances.append(np.diag(cramer_rao_bound(model, CAMERA, q, sigma, visible=result.named())))
        ratio = np.sqrt(np.mean(np.square(errors), axis=0) / np.mean(variances, axis=0))
        print(name, np.round(ratio, 3))
        assert np.all((ratio > 0.85) & (ratio < 1.2)), (name, np.round(ratio, 3))


@pytest.mark.slow
def test_losing_one_object_leaves_the_other_unchanged(objects: tuple, runs: dict) -> None:
    printer, _ = objects
    both, _ = runs["both"]
    gone, truths = runs["gone"]
    for k, (a, b) in enumerate(zip(both, gone)):
        assert b["printer"].status == "ok"
        if k in GONE:
            assert b["cabinet"].status == "lost"
        elif k >= GONE.stop + 3:
            assert b["cabinet"].state.status.has_estimate  # found again
        sigma = np.sqrt(np.diag(a["printer"].state.covariance))
        change = np.abs(printer.difference(a["printer"].state.q, b["printer"].state.q)) / sigma
        assert change.max() < 0.05, (k, change.max())


def test_track_several_markers_files(objects: tuple, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    images, _ = _frames(objects)
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, image in enumerate(images[:12]):
        cv2.imwrite(str(folder / f"{k:03d}.png"), image)
    code = main(["track", "--markers", str(PRINTER_MARKERS), "--markers", str(CABINET_MARKERS), "--camera",
                 str(camera_file(tmp_path, CAMERA)), "--input", str(folder), "--out", str(tmp_path)])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "printer: 12 ok" in out and "cabinet: 12 ok" in out, out
    for name in ("printer", "cabinet"):
        assert set(read_estimates(tmp_path / f"estimates-{name}.csv").status) == {"ok"}
    rows = (tmp_path / "detections.csv").read_text().splitlines()
    assert any(",printer/m0," in row for row in rows) and any(",cabinet/b0," in row for row in rows)
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "rosbag"]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert topics["/vvstrack/printer/pose"] == 12 and topics["/vvstrack/cabinet/pose"] == 12
    assert topics["/tf"] == 24


def test_two_objects_with_one_name_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["track", "--markers", str(PRINTER_MARKERS), "--markers", str(PRINTER_MARKERS), "--camera",
                 str(camera_file(tmp_path, CAMERA)), "--input", str(tmp_path), "--out", str(tmp_path)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "two objects are named 'printer'" in err and err.count("\n") == 1
