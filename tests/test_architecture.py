"""The import rule of the README's architecture: data flows one way, and the core needs no application."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).parent.parent / "src" / "vvstrack"
CORE = ["model", "markers_file", "urdf", "geometry", "camera", "rotations", "status", "exceptions", "_fields",
        "threads", "detect", "naming", "associate", "estimate", "track"]  # fmt: skip
APPLICATIONS = {"cli", "demo", "arm_demo", "report", "ros_node", "design", "calibrate"}


def imported(path: Path) -> set[str]:
    """The vvstrack modules a file imports (their first component below vvstrack)."""
    names = set()
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(parts[: len(parts) - node.level])
            target = base + (node.module.split(".") if node.module else [])
            if target:
                names.add(target[0])
            else:  # "from . import x" at the top level
                names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("vvstrack."):
            names.add(node.module.split(".")[1])
    return names


def files(name: str) -> list[Path]:
    folder = PACKAGE / name
    return sorted(folder.rglob("*.py")) if folder.is_dir() else [PACKAGE / f"{name}.py"]


@pytest.mark.parametrize("name", CORE)
def test_the_core_imports_no_sink_simulation_or_application(name: str) -> None:
    for path in files(name):
        assert not imported(path) & ({"io", "sim", "data"} | APPLICATIONS), path


@pytest.mark.parametrize("name", ["model", "markers_file", "urdf", "geometry", "camera", "estimate"])
def test_model_camera_and_estimation_import_no_detector(name: str) -> None:
    for path in files(name):
        assert not imported(path) & {"detect", "naming", "associate", "track"}, path


@pytest.mark.parametrize("path", files("naming"), ids=lambda path: path.name)
def test_the_naming_imports_neither_the_tracker_nor_its_deprecated_alias(path: Path) -> None:
    """The naming comes before the tracker in the flow; ``associate`` only re-exports it."""
    assert not imported(path) & {"track", "associate"}, path


def test_the_deprecated_associate_module_only_re_exports_the_naming() -> None:
    assert imported(PACKAGE / "associate.py") == {"naming"}


@pytest.mark.parametrize("path", files("naming"), ids=lambda path: path.name)
def test_every_module_of_the_naming_fits_500_lines(path: Path) -> None:
    """Issue 27: the naming is a package of small stages, none over 500 lines."""
    assert len(path.read_text().splitlines()) <= 500, path


@pytest.mark.parametrize("name", ["io", "sim"])
def test_sources_sinks_and_simulations_import_no_application(name: str) -> None:
    for path in files(name):
        assert not imported(path) & APPLICATIONS, path


def test_the_top_level_import_needs_no_optional_dependency() -> None:
    import subprocess
    import sys

    code = "import sys, vvstrack, vvstrack.io, vvstrack.sim; print(sorted({'mujoco', 'matplotlib'} & set(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
