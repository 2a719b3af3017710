"""The core from C++: the CMake project builds its example and test program, which must pass and agree with Pinocchio.

The test program reads a URDF (the XML the Python side edited: virtual joints, F_o as the root) and the
markers, prints the joint order and the marker positions at a configuration, and checks its own
Jacobian, solve and covariance; the positions must equal Pinocchio's to 1e-12 m, on the printer, the
cabinet and random trees whose joint names are out of file order.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.data import printer_markers_path

from .test_core import random_tree
from .test_model import random_configuration

ROOT = Path(__file__).parent.parent
pytestmark = pytest.mark.skipif(shutil.which("cmake") is None, reason="CMake is not installed")


@pytest.fixture(scope="module")
def programs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The build folder of cpp/ configured and built by CMake (Eigen and tinyxml2 from the cmeel wheels)."""
    build = tmp_path_factory.mktemp("cpp-build")
    prefix = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix"
    configure = subprocess.run(
        ["cmake", "-S", str(ROOT / "cpp"), "-B", str(build), f"-DPython_EXECUTABLE={sys.executable}",
         f"-DCMAKE_PREFIX_PATH={prefix}"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert configure.returncode == 0, configure.stdout + configure.stderr
    compile_ = subprocess.run(["cmake", "--build", str(build), "-j2"], capture_output=True, text=True, check=False)
    assert compile_.returncode == 0, compile_.stdout + compile_.stderr
    return build


def run_core_test(programs: Path, model: vt.ArticulatedModel, q_pin: np.ndarray, folder: Path) -> str:
    urdf = folder / "model.urdf"
    urdf.write_text(model.urdf_xml)
    markers = folder / "markers.txt"
    lines = [f"{m.name} {m.link} {' '.join(repr(float(x)) for x in m.position)}" for m in model.markers]
    markers.write_text("\n".join(lines) + "\n")
    result = subprocess.run(
        [str(programs / "vvstrack_core_test"), str(urdf), str(markers), *map(repr, map(float, q_pin))],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def check_against_pinocchio(output: str, model: vt.ArticulatedModel, q_pin: np.ndarray) -> None:
    joints = [line.split()[1] for line in output.splitlines() if line.startswith("joint ")]
    assert tuple(joints) == model.joint_names
    mimics = [line.split()[1] for line in output.splitlines() if line.startswith("mimic ")]
    assert set(mimics) == set(model.mimic_joints)
    rows = [line.split() for line in output.splitlines() if line.startswith("marker ")]
    assert [row[1] for row in rows] == list(model.marker_names)
    positions = np.array([[float(x) for x in row[2:]] for row in rows])
    assert np.abs(positions - model.marker_positions_pinocchio(q_pin)).max() < 1e-12


@pytest.mark.parametrize("name", ["printer", "cabinet", "hand"])
def test_test_program_passes_and_agrees_with_pinocchio(
    programs: Path, name: str, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    if name == "hand":  # mimic joints, one following from a sibling branch
        model = vt.ArticulatedModel.from_markers_file(ROOT / "tests" / "data" / "hand.markers.yaml")
    else:
        model = request.getfixturevalue(name)
    q = random_configuration(model, np.random.default_rng(3))
    q[:3] = (0.02, -0.03, 1.0)
    q_pin = model.pinocchio_from_configuration(q)
    output = run_core_test(programs, model, q_pin, tmp_path)
    check_against_pinocchio(output, model, q_pin)
    assert "ok covariance equals sigma^2 (A^T A)^-1" in output  # both models fix every parameter


def test_test_program_reads_random_trees_in_pinocchio_order(programs: Path, tmp_path: Path) -> None:
    for seed in range(8):
        model = random_tree(tmp_path, seed, 6)
        renamed = model.urdf_xml
        for k, new in zip(range(6), ["zeta", "alpha", "mu", "beta", "omega", "kappa"]):
            renamed = renamed.replace(f'name="j{k}"', f'name="{new}"')
        path = tmp_path / f"renamed{seed}.urdf"
        path.write_text(renamed)
        model = vt.ArticulatedModel(path, model.markers)
        q = random_configuration(model, np.random.default_rng(seed))
        q[:3] = (0.0, 0.0, 3.0)
        q_pin = model.pinocchio_from_configuration(q)
        check_against_pinocchio(run_core_test(programs, model, q_pin, tmp_path), model, q_pin)


def test_example_estimates_the_printer(programs: Path, tmp_path: Path) -> None:
    model = vt.ArticulatedModel.from_markers_file(printer_markers_path())
    urdf = tmp_path / "printer.urdf"
    urdf.write_text(model.urdf_xml)
    arguments = [f"{m.name}={m.link}:{','.join(repr(float(x)) for x in m.position)}" for m in model.markers]
    result = subprocess.run(
        [str(programs / "vvstrack_estimate_frame"), str(urdf), *arguments], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    lines = {line.split()[1]: line for line in result.stdout.splitlines() if line.startswith("joint ")}
    assert set(lines) == set(model.joint_names)
    for name, line in lines.items():  # the truth is the neutral configuration: joints at 0 (clipped)
        value, sigma = float(line.split("=")[1].split()[0]), float(line.split("sigma ")[1].rstrip(")"))
        lower, upper = model.joint_limits[name]
        assert abs(value - np.clip(0.0, lower, upper)) < 5 * sigma + 1e-9
    bad = subprocess.run(
        [str(programs / "vvstrack_estimate_frame"), str(urdf), "m=nowhere:0,0,0"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "nowhere" in bad.stderr and len(bad.stderr.splitlines()) == 1
