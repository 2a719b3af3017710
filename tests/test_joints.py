"""Joints to estimate: ``locked_joints`` and ``ignored_joints`` in the markers file, ``--lock``, and the one
start-up note for a joint no marker can ever observe."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.io.csv_files import DetectionsWriter, read_estimates
from vvstrack.markers_file import write_markers_file
from vvstrack.sim.scenario import simulate

from .conftest import CAMERA_YAML, PRINTER_MARKERS


def _body_only(folder: Path, **fields: object) -> Path:
    """The printer with its four body rings only: the drawer joint carries no ring."""
    data = yaml.safe_load(PRINTER_MARKERS.read_text())
    data["markers"] = [m for m in data["markers"] if m["link"] == "printer"]
    data.pop("virtual_joints")
    data["initial_guess"]["joints"] = {"rack": 0.03}
    data.update(fields)
    path = folder / "body.markers.yaml"
    write_markers_file(data, PRINTER_MARKERS, path)
    return path


@pytest.fixture()
def detections(tmp_path: Path, printer: vt.ArticulatedModel) -> Path:
    frames = simulate(printer, vt.Camera.from_file(CAMERA_YAML), seconds=1.0, seed=2)
    path = tmp_path / "detections.csv"
    with DetectionsWriter(path) as writer:
        for frame in frames:
            writer.write(frame.t, [(n, *uv) for n, uv in frame.detections.items() if n in ("m0", "m1", "m2", "m3")])
    return path


def _track(markers: Path, detections: Path, out: Path, *extra: str) -> list[str]:
    return ["track", "--markers", str(markers), "--camera", str(CAMERA_YAML), "--detections", str(detections),
            "--no-bag", "--out", str(out), *extra]  # fmt: skip


def test_a_joint_no_marker_observes_is_noted_once(
    tmp_path: Path, detections: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    markers = _body_only(tmp_path)
    assert vt.ArticulatedModel.from_markers_file(markers).unobservable_joints == ("rack",)
    assert main(_track(markers, detections, tmp_path)) == 0
    err = capsys.readouterr().err
    assert err.count("note: no marker moves with rack") == 1 and err.count("\n") == 1
    statuses = set(read_estimates(tmp_path / "estimates.csv").status)
    assert statuses == {"degraded"}


@pytest.mark.parametrize(
    ("fields", "extra", "value"),
    [
        ({"ignored_joints": ["rack"]}, (), 0.03),
        ({"locked_joints": {"rack": 0.05}}, (), 0.05),
        ({}, ("--lock", "rack=0.07"), 0.07),
    ],
    ids=["ignored", "locked", "--lock"],
)
def test_locked_and_ignored_joints_are_kept_and_never_degrade(
    tmp_path: Path, detections: Path, capsys: pytest.CaptureFixture[str], fields: dict, extra: tuple, value: float
) -> None:
    markers = _body_only(tmp_path, **fields)
    assert main(_track(markers, detections, tmp_path, *extra)) == 0
    assert "note:" not in capsys.readouterr().err
    table = read_estimates(tmp_path / "estimates.csv")
    ok = table.status == "ok"
    assert ok.mean() > 0.9
    assert np.all(table["rack"] == value)


def test_bad_joint_fields_are_one_line(tmp_path: Path, detections: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for fields, expected in (
        ({"ignored_joints": ["lid"]}, "ignored_joints.lid: no such joint"),
        ({"locked_joints": {"rack": 1.0}}, "locked_joints.rack: 1.0 is outside the limits"),
        ({"locked_joints": {"rack": 0.0}, "ignored_joints": ["rack"]}, "ignored_joints: ['rack'] are also in"),
        ({"ignored_joints": "rack"}, "ignored_joints: expected a list"),
    ):
        code = main(_track(_body_only(tmp_path, **fields), detections, tmp_path))
        err = capsys.readouterr().err
        assert code == 2 and expected in err and err.count("\n") == 1, err
    code = main(_track(_body_only(tmp_path), detections, tmp_path, "--lock", "rack"))
    err = capsys.readouterr().err
    assert code == 2 and "--lock: expected NAME=VALUE" in err
