"""The version: one number in vvstrack.__version__, the installed metadata and ``vvstrack --version``,
which also names the compiled core's build (compiler, Eigen)."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

import vvstrack
from vvstrack import _core

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_0_3_0_everywhere() -> None:
    assert vvstrack.__version__ == "0.3.0"
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'dynamic = ["version"]' in pyproject and 'metadata.version.input = "src/vvstrack/__init__.py"' in pyproject
    assert importlib.metadata.version("vvstrack") == vvstrack.__version__  # as installed (pip install -e .)


def test_version_names_the_cores_build() -> None:
    result = subprocess.run([sys.executable, "-m", "vvstrack.cli", "--version"], capture_output=True, text=True,
                            check=True)  # fmt: skip
    line = result.stdout.strip()
    match = re.fullmatch(r"vvstrack (\S+) \(core: (gcc|clang|msvc) ([^,]+), Eigen (\d+\.\d+\.\d+), C\+\+ (\d+)\)", line)
    assert match is not None, line
    assert match[1] == vvstrack.__version__
    info = _core.build_info()
    assert set(info) == {"compiler", "eigen", "cplusplus"}
    assert match[4] == info["eigen"] and int(match[5]) == info["cplusplus"] >= 201703


def test_the_eigen_version_is_the_headers() -> None:
    """The core reports the Eigen it was compiled with: cmeel-eigen's headers (the build's requirement)."""
    found = list(
        Path(sys.prefix).glob("lib/python*/site-packages/cmeel.prefix/include/eigen3/Eigen/src/Core/util/Macros.h")
    )
    if not found:
        pytest.skip("cmeel-eigen's headers are not in this environment")
    text = found[0].read_text()
    parts = [re.search(rf"#define EIGEN_{name}_VERSION (\d+)", text)[1] for name in ("WORLD", "MAJOR", "MINOR")]
    assert _core.build_info()["eigen"] == ".".join(parts)
