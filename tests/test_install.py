"""The built wheel, installed with no extras in a fresh virtual environment, tracks images and bags.

The runtime dependencies must match the imports: a command that needs an extra says which, in one
line, with exit status 2.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
from pathlib import Path

import cv2
import pytest

import vvstrack as vt
from vvstrack.data import printer_markers_path
from vvstrack.sim import model_rings, oblique_view, render_rings

from .conftest import camera_file, xtion

ROOT = Path(__file__).parent.parent
pytestmark = pytest.mark.slow


def run(command: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, capture_output=True, text=True, timeout=900, check=False, **kw)  # type: ignore[call-overload]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``bin`` folder of a fresh venv with the wheel built from this checkout and its core dependencies."""
    folder = tmp_path_factory.mktemp("install")
    build = run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--quiet",
            "-w",
            str(folder / "dist"),
            f"--config-settings=build-dir={folder / 'build'}",
            str(ROOT),
        ]
    )  # fmt: skip  (a build folder of its own: the checkout's belongs to the editable install)
    assert build.returncode == 0, build.stderr
    (wheel,) = (folder / "dist").glob("vvstrack-*.whl")
    venv.EnvBuilder(with_pip=True).create(folder / "venv")
    bin_dir = folder / "venv" / ("Scripts" if sys.platform == "win32" else "bin")
    install = run([str(bin_dir / "python"), "-m", "pip", "install", "--quiet", str(wheel)])
    assert install.returncode == 0, install.stderr
    return bin_dir


def test_no_extra_is_installed(installed: Path) -> None:
    for module in ("mujoco", "matplotlib", "pytest"):
        probe = run([str(installed / "python"), "-c", f"import {module}"])
        assert probe.returncode != 0, f"{module} came with the core install"


def test_installed_wheel_tracks_an_image_folder_and_a_bag(installed: Path, tmp_path: Path) -> None:
    camera = xtion()
    model = vt.ArticulatedModel.from_markers_file(printer_markers_path())
    frames = tmp_path / "frames"
    frames.mkdir()
    recording = []
    for k in range(5):
        q = oblique_view(model)
        q[7], q[8] = 0.01 * k, 0.20
        image = render_rings(camera, model_rings(model, q))
        cv2.imwrite(str(frames / f"{k}.png"), image)
        recording.append((1_700_000_000_000_000_000 + k * 33_333_333, cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), q))
    markers = str(printer_markers_path())
    vvstrack = str(installed / "vvstrack")
    folder_run = run([vvstrack, "track", "--markers", markers, "--camera", str(camera_file(tmp_path, camera)),
                      "--input", str(frames), "--out", str(tmp_path / "a")])  # fmt: skip
    assert folder_run.returncode == 0, folder_run.stderr
    assert "5 frames, 5 ok" in folder_run.stdout
    from .test_ros import write_ros2_bag

    write_ros2_bag(tmp_path / "bag", camera, recording)
    bag_run = run(
        [vvstrack, "track", "--markers", markers, "--input", str(tmp_path / "bag"), "--out", str(tmp_path / "b")]
    )
    assert bag_run.returncode == 0, bag_run.stderr
    assert "5 frames, 5 ok" in bag_run.stdout and (tmp_path / "b" / "rosbag" / "metadata.yaml").exists()
    # a cut MCAP file is read with the mcap package, a core dependency: one line, not an ImportError
    (mcap_file,) = (tmp_path / "bag").glob("*.mcap")
    data = mcap_file.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    cut = run(
        [vvstrack, "track", "--markers", markers, "--input", str(tmp_path / "cut.mcap"), "--out", str(tmp_path / "c")]
    )
    assert cut.returncode == 2 and len(cut.stderr.strip().splitlines()) == 1 and "cut short" in cut.stderr


@pytest.mark.parametrize("command", [["demo", "--no-render"], ["report", "estimates.csv"]])
def test_a_missing_extra_is_named_in_one_line(installed: Path, tmp_path: Path, command: list[str]) -> None:
    result = run([str(installed / "vvstrack"), *command, "--out", str(tmp_path)], cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert "pip install 'vvstrack[demo]'" in result.stderr and "Traceback" not in result.stderr
    assert shutil.which("vvstrack", path=str(installed))


def test_ros2_without_the_ros_extra_is_named_in_one_line(installed: Path, tmp_path: Path) -> None:
    command = ["ros", "--markers", str(printer_markers_path()), "--image-topic", "/camera/image_raw", "--ros", "2"]
    result = run([str(installed / "vvstrack"), *command], cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert "pip install 'vvstrack[ros]'" in result.stderr and "Traceback" not in result.stderr
