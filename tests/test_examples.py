"""Every README code block and every example runs, and shows what the README says it shows."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import yaml

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.data import printer_markers_path, xtion_camera_path
from vvstrack.io import DetectionsWriter, read_estimates
from vvstrack.sim import model_rings, oblique_view, render_rings, simulate

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
#: shell lines of the README that are not vvstrack commands, and why they are not run here
NOT_RUN = {
    "make": "the Makefile targets are what CI itself runs",
    ".venv/bin/python -m pytest": "the test suite itself",
    "pip install": "installs are checked by test_installed_wheel",
    "cmake": "the C++ build is run by test_cpp",
}


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, re.S)


def test_readme_python_blocks_print_what_their_comments_say(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The python blocks run in order in one namespace; each ``print(...)  # text`` prints ``text``."""
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    expected: list[str] = []
    output = io.StringIO()
    for block in blocks("python"):
        expected += [line.split("  # ", 1)[1] for line in block.splitlines() if line.startswith("print(")]
        with contextlib.redirect_stdout(output):
            exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
    assert len(expected) >= 4
    assert output.getvalue().splitlines() == expected


@pytest.fixture()
def readme_files(tmp_path: Path) -> Path:
    """The files the README's commands name, in a folder of their own."""
    shutil.copytree(printer_markers_path().parent, tmp_path, dirs_exist_ok=True)
    shutil.copy(xtion_camera_path(), tmp_path / "xtion.yaml")
    model, camera = (
        vt.ArticulatedModel.from_markers_file(tmp_path / "printer.markers.yaml"),
        vt.Camera.from_file(tmp_path / "xtion.yaml"),
    )
    writer = cv2.VideoWriter(str(tmp_path / "run.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (640, 480))
    (tmp_path / "photos").mkdir()
    for k in range(6):
        q = oblique_view(model)
        q[7] = 0.01 * k
        grey = render_rings(camera, model_rings(model, q))
        writer.write(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
        cv2.imwrite(str(tmp_path / "photos" / f"photo{k}.png"), grey)
    writer.release()
    distance = yaml.safe_load((tmp_path / "printer.markers.yaml").read_text())
    distance["virtual_joints"][0]["calibrate"] = True
    (tmp_path / "distance.markers.yaml").write_text(yaml.safe_dump(distance, sort_keys=False))
    with DetectionsWriter(tmp_path / "detections.csv") as csv_file:
        for frame in simulate(model, camera, seconds=1.0, noise_px=0.3):
            csv_file.write(frame.t, [(name, u, v) for name, (u, v) in frame.detections.items()])
    return tmp_path


def test_readme_commands_run(readme_files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every ``vvstrack`` line of the README's shell blocks exits 0 and writes what the README says."""
    monkeypatch.chdir(readme_files)
    commands = []
    for block in blocks("sh"):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if not line:
                continue
            if line.startswith("vvstrack "):
                commands.append(shlex.split(line)[1:])
            else:
                assert any(line.startswith(prefix) for prefix in NOT_RUN), f"README line neither run nor listed: {line}"
    assert len(commands) >= 3
    for argv in commands:
        out = readme_files / argv[argv.index("--out") + 1]
        if out.exists():
            shutil.rmtree(out)
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(argv) == 0, argv
        written = {"detect": "detections.csv", "design": "design.csv", "calibrate": "calibration.csv"}.get(
            argv[0], "estimates.csv"
        )
        assert (out / written).stat().st_size > 0
        if argv[0] == "track":
            table = read_estimates(out / "estimates.csv")
            assert table.has_estimate.all() and "n_rejected" in table


def test_readme_markers_file_is_valid(tmp_path: Path) -> None:
    """The README's markers file, beside the printer's URDF folder, reads into the model it describes."""
    shutil.copytree(printer_markers_path().parent, tmp_path, dirs_exist_ok=True)
    (yaml,) = blocks("yaml")
    (tmp_path / "readme.markers.yaml").write_text(yaml)
    model = vt.ArticulatedModel.from_markers_file(tmp_path / "readme.markers.yaml")
    assert model.marker_names == ("m0", "m5")
    assert model.joint_names == ("rack", "drawer_marker_distance")
    assert model.initial_guess[8] == pytest.approx(0.1)


def run_example(script: Path, *args: str) -> str:
    environment = dict(os.environ, MPLBACKEND="Agg")
    result = subprocess.run(
        [sys.executable, str(script), *args], capture_output=True, text=True, timeout=300, env=environment, check=False
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_every_example_is_tested() -> None:
    names = {path.name for path in EXAMPLES}
    assert names == {"estimate_from_detections.py", "track_video_plot_drawer.py", "bag_read_pose.py"}
    for path in EXAMPLES:
        assert path.read_text().startswith("# /// script"), path  # PEP 723 dependencies
        assert f"examples/{path.name}" in README


def test_example_estimate_from_detections() -> None:
    stdout = run_example(ROOT / "examples" / "estimate_from_detections.py")
    frames = int(re.search(r"frames: (\d+)", stdout).group(1))
    ok = int(re.search(r"ok: (\d+)", stdout).group(1))
    assert frames == 180 and ok >= 175
    opening = float(re.search(r"drawer opening at t = 5.97 s: ([\d.]+) m", stdout).group(1))
    assert abs(opening - 0.10) < 0.01  # the scenario's second command
    assert abs(float(re.search(r"pixel noise: ([\d.]+) px", stdout).group(1)) - 0.5) < 0.05  # it simulated 0.5


def test_example_track_video_plot_drawer(tmp_path: Path) -> None:
    stdout = run_example(ROOT / "examples" / "track_video_plot_drawer.py", "--out", str(tmp_path / "drawer.png"))
    assert "frames: 60, ok: 60" in stdout
    assert "drawer from 0.000 m to 0.100 m" in stdout
    assert cv2.imread(str(tmp_path / "drawer.png")) is not None


def test_example_bag_read_pose(tmp_path: Path) -> None:
    stdout = run_example(ROOT / "examples" / "bag_read_pose.py", "--out", str(tmp_path / "results"))
    assert "poses on /vvstrack/printer/pose: 10, frame camera_optical_frame" in stdout
    assert (tmp_path / "results" / "estimates.csv").exists()
