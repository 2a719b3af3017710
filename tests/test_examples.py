"""Every README and docs code block and every example runs, and shows what the page says it shows.

The pages' blocks, by language: ``python`` blocks run in order in one namespace per page, and each
``print(...)  # text`` line prints ``text``; ``sh`` blocks' ``vvstrack`` lines run in a folder holding
the files they name (other lines are listed in NOT_RUN with the reason); ``yaml`` blocks are markers
files or views files and are read as such; ``text`` blocks are outputs and synopses; a ``cpp`` block is
a file of ``cpp/`` included whole (``--8<--``), built and run by tests/test_cpp.py.
"""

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
#: the README and every page of the documentation site, by path relative to the repository
PAGES = {"README.md": README} | {
    str(path.relative_to(ROOT)): path.read_text() for path in sorted((ROOT / "docs").rglob("*.md"))
}
LANGUAGES = {"python", "sh", "yaml", "text", "cpp"}
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
#: shell lines of the README that are not vvstrack commands, and why they are not run here
NOT_RUN = {
    "make": "the Makefile targets are what CI itself runs",
    ".venv/bin/python -m pytest": "the test suite itself",
    "pip install": "installs are checked by test_installed_wheel",
    "cmake": "the C++ build is run by test_cpp",
    "vvstrack ros": "needs a ROS master or DDS peers: tests/test_ros_node.py and tests/test_ros2_node.py run it",
}


def fenced(text: str) -> list[tuple[str, str]]:
    """The fenced code blocks of a Markdown text: (language, body) in order."""
    found, language, body = [], None, []
    for line in text.splitlines(keepends=True):
        if language is None and line.startswith("```"):
            language, body = line[3:].strip(), []
        elif language is not None and line.rstrip() == "```":
            found.append((language, "".join(body)))
            language = None
        elif language is not None:
            body.append(line)
    assert language is None, "a code block is not closed"
    return found


def blocks(language: str, text: str = README) -> list[str]:
    return [body for kind, body in fenced(text) if kind == language]


def test_every_code_block_has_a_known_language() -> None:
    """A block in another language would be run by nothing; a cpp block only includes a tested file."""
    for name, text in PAGES.items():
        for language, _ in fenced(text):
            assert language in LANGUAGES, f"{name}: a ```{language} block is run by no test"
        for block in blocks("cpp", text):
            (include,) = re.findall(r'^--8<-- "(cpp/examples/[^"]+)"$', block.strip(), re.M)
            assert (ROOT / include).exists(), include


def python_pages() -> list[str]:
    return [name for name, text in PAGES.items() if blocks("python", text)]


@pytest.mark.parametrize("page", python_pages())
def test_python_blocks_print_what_their_comments_say(
    page: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A page's python blocks run in order in one namespace; each ``print(...)  # text`` prints ``text``."""
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    expected: list[str] = []
    output = io.StringIO()
    for block in blocks("python", PAGES[page]):
        expected += [line.split("  # ", 1)[1] for line in block.splitlines() if line.startswith("print(")]
        with contextlib.redirect_stdout(output):
            exec(compile(block, page, "exec"), namespace)  # noqa: S102
    assert expected, f"{page}: no print(...)  # expected line"
    assert output.getvalue().splitlines() == expected


@pytest.fixture()
def readme_files(tmp_path: Path) -> Path:
    """The files the pages' commands name, in a folder of their own."""
    shutil.copytree(printer_markers_path().parent, tmp_path, dirs_exist_ok=True)
    shutil.copy(xtion_camera_path(), tmp_path / "xtion.yaml")
    shutil.copy(ROOT / "examples" / "printer.views.yaml", tmp_path / "printer.views.yaml")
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


def commands_of(text: str, page: str) -> list[list[str]]:
    """The ``vvstrack`` command lines of a page's shell blocks (their arguments), in order."""
    commands = []
    for block in blocks("sh", text):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if not line:
                continue
            if any(line.startswith(prefix) for prefix in NOT_RUN):
                continue
            assert line.startswith("vvstrack "), f"{page} line neither run nor listed: {line}"
            commands.append(shlex.split(line)[1:])
    return commands


def test_readme_commands_are_enough() -> None:
    assert len(commands_of(README, "README.md")) >= 3


@pytest.mark.parametrize("page", [name for name, text in PAGES.items() if blocks("sh", text)])
def test_commands_run(page: str, readme_files: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every ``vvstrack`` line of a page's shell blocks exits 0, in order, and writes what the page says."""
    monkeypatch.chdir(readme_files)
    for argv in commands_of(PAGES[page], page):
        out = readme_files / argv[argv.index("--out") + 1]
        if out.is_dir():
            shutil.rmtree(out)
        elif out.exists():  # init's markers file, sheet's PDF: a file, not a folder
            out.unlink()
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(argv) == 0, argv
        if argv[0] in ("init", "sheet"):
            written = out
        else:
            written = out / {"detect": "detections.csv", "design": "design.csv", "calibrate": "calibration.csv"}.get(
                argv[0], "estimates.csv"
            )
        assert written.stat().st_size > 0
        if argv[0] == "track":
            table = read_estimates(out / "estimates.csv")
            assert table.has_estimate.all() and "n_rejected" in table


YAML_BLOCKS = [(name, k, block) for name, text in PAGES.items() for k, block in enumerate(blocks("yaml", text))]


@pytest.mark.parametrize(("page", "index", "block"), YAML_BLOCKS, ids=[f"{n}-{k}" for n, k, _ in YAML_BLOCKS])
def test_yaml_blocks_are_valid_files(page: str, index: int, block: str, tmp_path: Path) -> None:
    """A markers file, beside the printer's URDF folder, reads into the model it lists; a views file reads."""
    shutil.copytree(printer_markers_path().parent, tmp_path, dirs_exist_ok=True)
    content = yaml.safe_load(block)
    if "urdf" in content:
        (tmp_path / "page.markers.yaml").write_text(block)
        model = vt.ArticulatedModel.from_markers_file(tmp_path / "page.markers.yaml")
        assert model.marker_names == tuple(marker["name"] for marker in content["markers"])
        for joint in content.get("virtual_joints", []):
            assert joint["name"] in model.joint_names
        for name, value in content.get("initial_guess", {}).get("joints", {}).items():
            assert model.initial_guess[7 + model.joint_names.index(name)] == pytest.approx(value)
    else:
        from vvstrack.design import read_views

        assert "grid" in content or "views" in content, f"{page}: a yaml block that is no file the package reads"
        (tmp_path / "page.views.yaml").write_text(block)
        views = read_views(tmp_path / "page.views.yaml", vt.ArticulatedModel.from_markers_file(printer_markers_path()))
        assert views.views


def test_readme_markers_file_describes_the_printer() -> None:
    """The markers file of the files reference is the printer's, with its virtual joint and initial guess."""
    (block,) = blocks("yaml", PAGES["docs/reference/files.md"])
    content = yaml.safe_load(block)
    assert [marker["name"] for marker in content["markers"]] == ["m0", "m5"]
    assert content["initial_guess"]["joints"]["drawer_marker_distance"] == pytest.approx(0.1)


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
        assert any(f"examples/{path.name}" in text for text in PAGES.values()), path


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
