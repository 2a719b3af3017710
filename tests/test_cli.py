"""The command line: track on detections end to end, and one clear line with exit 2 on bad input."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.exceptions import InputError
from vvstrack.io import DetectionsWriter, read_detections
from vvstrack.sim import simulate

from .conftest import CAMERA_YAML, PRINTER_MARKERS


@pytest.fixture()
def detections_csv(tmp_path: Path, printer: vt.ArticulatedModel) -> tuple[Path, list]:
    frames = simulate(printer, vt.Camera.from_file(CAMERA_YAML), seconds=2.0, seed=4)
    path = tmp_path / "detections.csv"
    with DetectionsWriter(path) as writer:
        for frame in frames:
            writer.write(frame.t, [(name, *uv) for name, uv in frame.detections.items()])
    return path, frames


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def track_detections(path: Path, out: Path) -> list[str]:
    """The command line tracking a detections CSV into ``out``."""
    return ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(CAMERA_YAML), "--detections", str(path),
            "--out", str(out)]  # fmt: skip


def test_track_detections_end_to_end(
    tmp_path: Path, detections_csv: tuple[Path, list], capsys: pytest.CaptureFixture[str]
) -> None:
    path, frames = detections_csv
    out = tmp_path / "out"
    code, stdout, _ = run(track_detections(path, out), capsys)
    assert code == 0 and "60 frames, 60 ok" in stdout
    rows = list(csv.DictReader((out / "estimates.csv").open()))
    assert len(rows) == len(frames)
    assert list(rows[0])[:13] == [
        "t",
        "status",
        "x",
        "y",
        "z",
        "qx",
        "qy",
        "qz",
        "qw",
        "rack",
        "drawer_marker_distance",
        "error_px",
        "n_markers",
    ]
    for row, frame in zip(rows, frames):
        assert all(value.lower() != "nan" for value in row.values())
        assert abs(float(row["rack"]) - frame.q[7]) < 0.01
        assert np.linalg.norm([float(row[k]) - frame.q[i] for i, k in enumerate("xyz")]) < 0.01
        assert float(row["std_rack"]) > 0.0


def test_frames_with_too_few_markers_are_lost_rows(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "detections.csv"
    path.write_text("t,marker,u,v\n0.0,m0,100,100\n0.0,m1,200,100\n")
    code, stdout, _ = run(track_detections(path, tmp_path), capsys)
    assert code == 0 and "1 lost" in stdout
    row = next(csv.DictReader((tmp_path / "estimates.csv").open()))
    assert row["status"] == "lost" and row["x"] == "" and row["n_markers"] == "0"


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("non_numeric_u", r"detections\.csv: line 3, column u: 'abc' is not a number"),
        ("unknown_marker", r"detections\.csv: line 2, column marker: unknown marker 'm7'"),
        ("missing_column", r"detections\.csv: header: missing column\(s\) v"),
        ("camera_without_matrix", r"camera\.yaml: camera_matrix: missing"),
        ("markers_bad_link", r"markers\.yaml: markers\.m0\.link: link 'nowhere'"),
        ("malformed_urdf", r"printer\.urdf: XML: not valid XML"),
        ("time_goes_back", r"detections\.csv: line 3, column t: time goes back"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, case: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    detections = "t,marker,u,v\n0.0,m0,100,100\n0.0,m1,200,100\n"
    camera = CAMERA_YAML.read_text()
    markers = PRINTER_MARKERS
    if case == "non_numeric_u":
        detections = "t,marker,u,v\n0.0,m0,100,100\n0.0,m1,abc,100\n"
    elif case == "unknown_marker":
        detections = "t,marker,u,v\n0.0,m7,100,100\n"
    elif case == "missing_column":
        detections = "t,marker,u\n0.0,m0,100\n"
    elif case == "time_goes_back":
        detections = "t,marker,u,v\n1.0,m0,100,100\n0.5,m1,200,100\n"
    elif case == "camera_without_matrix":
        camera = camera.replace("camera_matrix:", "matrix:")
    elif case in ("markers_bad_link", "malformed_urdf"):
        folder = tmp_path / "object"
        folder.mkdir()
        urdf = (PRINTER_MARKERS.parent / "mc_int_obj_description" / "urdf" / "printer.urdf").read_text()
        (folder / "printer.urdf").write_text(urdf[:-20] if case == "malformed_urdf" else urdf)
        text = PRINTER_MARKERS.read_text().replace("mc_int_obj_description/urdf/printer.urdf", "printer.urdf")
        if case == "markers_bad_link":
            text = text.replace("{name: m0, link: printer", "{name: m0, link: nowhere")
        markers = write(folder, "printer.markers.yaml", text)
    out = tmp_path / "out"
    out.mkdir()
    (out / "estimates.csv").write_text("precious\n")
    argv = [
        "track",
        "--markers", str(markers),
        "--camera", str(write(tmp_path, "camera.yaml", camera)),
        "--detections", str(write(tmp_path, "detections.csv", detections)),
        "--out", str(out),
    ]  # fmt: skip
    code, _, stderr = run(argv, capsys)
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr
    assert stderr.startswith("vvstrack: ")
    import re

    assert re.search(message, stderr), stderr
    assert (out / "estimates.csv").read_text() == "precious\n"  # nothing written is lost


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["track", "--markers", "m.yaml"])
    assert exit_info.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("argv", "help_line"),
    [
        ([], "(see vvstrack --help)"),
        (["bogus"], "(see vvstrack --help)"),
        (["track", "--markers", "m.yaml"], "(see vvstrack track --help)"),
        (["track", "--markers", "m", "--camera", "c", "--detections", "d", "--bogus"], "(see vvstrack track --help)"),
        (["report", "e.csv", "--bogus"], "(see vvstrack report --help)"),
    ],
)
def test_usage_errors_point_at_the_commands_help(
    argv: list[str], help_line: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    stderr = capsys.readouterr().err
    assert len(stderr.strip().splitlines()) == 1 and stderr.startswith("vvstrack: ")
    assert stderr.rstrip().endswith(help_line), stderr  # not "vvstrack vvstrack --help"


HAND = Path(__file__).parent / "data" / "hand.markers.yaml"


@pytest.mark.parametrize(
    ("case", "field"),
    [
        ("initial_guess", "hand.markers.yaml: initial_guess.joints.f1_tip: f1_tip is a mimic joint that follows grip"),
        ("locked_joints", "hand.markers.yaml: locked_joints.f1_tip: f1_tip is a mimic joint that follows grip"),
        ("--lock", "argument: --lock f1_tip: f1_tip is a mimic joint that follows grip"),
    ],
)
def test_a_mimic_joint_given_a_value_is_one_line_and_exit_2(
    tmp_path: Path, case: str, field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    write(tmp_path, "hand.urdf", (HAND.parent / "hand.urdf").read_text())
    text = HAND.read_text()
    if case == "initial_guess":
        text = text.replace("joints: {grip: 0.3}", "joints: {grip: 0.3, f1_tip: 0.1}")
    elif case == "locked_joints":
        text += "locked_joints: {f1_tip: 0.1}\n"
    argv = [
        "track",
        "--markers", str(write(tmp_path, "hand.markers.yaml", text)),
        "--camera", str(CAMERA_YAML),
        "--detections", str(write(tmp_path, "detections.csv", "t,marker,u,v\n0.0,p0,320,240\n")),
        "--out", str(tmp_path / "out"),
        *(["--lock", "f1_tip=0.1"] if case == "--lock" else []),
    ]  # fmt: skip
    code, _, stderr = run(argv, capsys)
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert field in stderr and "no such joint" not in stderr, stderr
    if case != "--lock":
        assert str(tmp_path / "hand.markers.yaml") in stderr


def test_a_huge_urdf_axis_tracks_as_its_unit_axis(
    tmp_path: Path, detections_csv: tuple[Path, list], capsys: pytest.CaptureFixture[str]
) -> None:
    """``<axis xyz="1e200 0 0"/>``: its norm overflows; the core refused Pinocchio's zero axis with a traceback."""
    path, frames = detections_csv
    outputs = []
    for name, axis in (("unit", "1 0 0"), ("huge", "1e200 0 0")):
        folder = tmp_path / name
        folder.mkdir()
        urdf = (PRINTER_MARKERS.parent / "mc_int_obj_description" / "urdf" / "printer.urdf").read_text()
        assert '<axis xyz="1 0 0"/>' in urdf
        write(folder, "printer.urdf", urdf.replace('<axis xyz="1 0 0"/>', f'<axis xyz="{axis}"/>'))
        text = PRINTER_MARKERS.read_text().replace("mc_int_obj_description/urdf/printer.urdf", "printer.urdf")
        markers = write(folder, "printer.markers.yaml", text)
        argv = ["track", "--markers", str(markers), "--camera", str(CAMERA_YAML), "--detections", str(path),
                "--out", str(folder / "out"), "--no-bag"]  # fmt: skip
        code, stdout, stderr = run(argv, capsys)
        assert code == 0 and "Traceback" not in stderr, stderr
        outputs.append((folder / "out" / "estimates.csv").read_text())
    assert outputs[0] == outputs[1]


def test_console_script_runs() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "vvstrack.cli", "--version"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0 and result.stdout.startswith("vvstrack ")


@settings(max_examples=50, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.floats(0, 1e4, allow_nan=False),
            st.sampled_from(["m0", "m1", "m2", ""]),
            st.floats(-1e4, 1e4, allow_nan=False),
            st.floats(-1e4, 1e4, allow_nan=False),
        ),
        min_size=1,
        max_size=30,
    )
)
def test_detections_csv_round_trip(tmp_path_factory: pytest.TempPathFactory, rows: list) -> None:
    rows = sorted(rows, key=lambda r: r[0])
    frames_in: dict[float, dict[str, tuple[float, float]]] = {}
    kept = []
    for t, name, u, v in rows:
        frame = frames_in.setdefault(t, {})
        if name and name in frame:
            continue
        if name:
            frames_in[t][name] = (u, v)
        kept.append((t, name, u, v))
    path = tmp_path_factory.mktemp("csv") / "detections.csv"
    with DetectionsWriter(path) as writer:
        for t, name, u, v in kept:
            writer.write(t, [(name, u, v)])
    frames = read_detections(path, ["m0", "m1", "m2"])
    assert [f.t for f in frames] == sorted(frames_in)
    for frame in frames:
        assert frame.named == frames_in[frame.t]
        unnamed = [(u, v) for t, name, u, v in kept if t == frame.t and not name]
        assert frame.unnamed.tolist() == [list(x) for x in unnamed] or (not unnamed and frame.unnamed.size == 0)
        assert all(math.isfinite(x) for uv in frame.named.values() for x in uv)


def test_empty_detections_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="the file is empty"):
        read_detections(write(tmp_path, "d.csv", ""))
    with pytest.raises(InputError, match="no detections"):
        read_detections(write(tmp_path, "d.csv", "t,marker,u,v\n"))


def test_track_names_unnamed_detections_of_a_csv(
    tmp_path: Path, printer: vt.ArticulatedModel, capsys: pytest.CaptureFixture[str]
) -> None:
    """A detector that cannot tell the rings apart writes empty names: PnP search, then prediction."""
    frames = simulate(printer, vt.Camera.from_file(CAMERA_YAML), seconds=1.0, noise_px=0.2, seed=5)
    rng = np.random.default_rng(5)
    path = tmp_path / "unnamed.csv"
    with DetectionsWriter(path) as writer:
        for frame in frames:
            rows = [("", *uv) for uv in frame.detections.values()]
            writer.write(frame.t, [rows[i] for i in rng.permutation(len(rows))])
    out = tmp_path / "out"
    argv = ["track", "--markers", str(PRINTER_MARKERS), "--camera", str(CAMERA_YAML), "--detections", str(path)]
    code, stdout, _ = run([*argv, "--out", str(out)], capsys)
    assert code == 0
    rows = list(csv.DictReader((out / "estimates.csv").open()))
    assert len(rows) == len(frames)
    ok = [(row, frame) for row, frame in zip(rows, frames) if row["status"] == "ok"]
    assert len(ok) >= len(frames) - 1
    for row, frame in ok:
        assert abs(float(row["rack"]) - frame.q[7]) < 0.01


def test_a_reader_that_leaves_the_pipe_is_no_traceback(tmp_path: Path) -> None:
    """``vvstrack track ... | head``: the reader closes the pipe first; the command ends quietly, its files written."""
    model = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)
    camera = vt.Camera.from_file(CAMERA_YAML)
    pixels = camera.project(model.marker_positions(model.initial_guess))
    with DetectionsWriter(tmp_path / "d.csv") as writer:
        for k in range(3):
            writer.write(k / 30, [(name, u, v) for name, (u, v) in zip(model.marker_names, pixels)])
    command = (f"'{sys.executable}' -m vvstrack.cli track --markers '{PRINTER_MARKERS}' --camera '{CAMERA_YAML}' "
               f"--detections '{tmp_path / 'd.csv'}' --no-bag --out '{tmp_path}' | head -c 0")  # fmt: skip
    result = subprocess.run(command, shell=True, capture_output=True, text=True, timeout=120)
    assert "Traceback" not in result.stderr and "BrokenPipe" not in result.stderr, result.stderr
    assert (tmp_path / "estimates.csv").exists()
