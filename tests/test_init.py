"""``vvstrack init``: a first markers file from a URDF alone, that ``design`` and ``track`` take as it is."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.design import configuration
from vvstrack.geometry import checked_view, marker_visibility
from vvstrack.io import DetectionsWriter
from vvstrack.layout_init import find_package_paths

from .conftest import CAMERA_YAML

DATA = Path(__file__).resolve().parents[1] / "src/vvstrack/data/objects"
PRINTER_URDF = DATA / "mc_int_obj_description/urdf/printer.urdf"

#: The printer's range in its root link's frame (x out of the front face at x = 0.243, z up): in front,
#: +-30 degrees, 0.7 to 1.0 m from the body's centre; the drawer over its range.
PRINTER_VIEWS = """\
grid:
  target: [0.1, 0.0, 0.0]
  front: [1, 0, 0]
  up: [0, 0, 1]
  distance: [0.7, 1.0, 2]
  azimuth_deg: [-30, 30, 5]
  elevation_deg: [-30, 30, 5]
configurations:
  - {rack: -0.02}
  - {rack: 0.09}
  - {rack: 0.2}
"""

#: A cabinet (root: body, front face at x = 0.2) with a door on a vertical hinge (opening outwards for
#: positive angles) and a drawer sliding out along +x; boxes only.
CABINET_URDF = """\
<robot name="cabinet">
  <link name="body">
    <visual><origin xyz="0 0 0.4"/><geometry><box size="0.4 0.6 0.8"/></geometry></visual>
  </link>
  <link name="door">
    <visual><origin xyz="0.006 0.14 0.16"/><geometry><box size="0.012 0.28 0.32"/></geometry></visual>
  </link>
  <link name="drawer">
    <visual><origin xyz="-0.17 0 0"/><geometry><box size="0.36 0.5 0.2"/></geometry></visual>
  </link>
  <joint name="door_hinge" type="revolute">
    <parent link="body"/><child link="door"/>
    <origin xyz="0.2 -0.29 0.44"/><axis xyz="0 0 -1"/>
    <limit lower="0" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="drawer_slide" type="prismatic">
    <parent link="body"/><child link="drawer"/>
    <origin xyz="0.21 0 0.17"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.3" effort="1" velocity="1"/>
  </joint>
</robot>
"""

#: The user's range for the cabinet: in front, +-30 degrees; the door open up to 0.6 rad, the drawer
#: over its range (each with the other at both ends).
CABINET_VIEWS = """\
grid:
  target: [0.2, 0.0, 0.4]
  front: [1, 0, 0]
  up: [0, 0, 1]
  distance: [0.9, 1.2, 2]
  azimuth_deg: [-30, 30, 5]
  elevation_deg: [-30, 30, 5]
configurations:
  - {door_hinge: 0.0, drawer_slide: 0.0}
  - {door_hinge: 0.3, drawer_slide: 0.15}
  - {door_hinge: 0.6, drawer_slide: 0.3}
  - {door_hinge: 0.6, drawer_slide: 0.0}
  - {door_hinge: 0.0, drawer_slide: 0.3}
"""


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def coverage(design_csv: Path) -> dict[str, float]:
    """Share of design.csv's rows where each parameter is observable (its std_ cell not empty)."""
    rows = list(csv.DictReader(design_csv.open()))
    names = [key for key in rows[0] if key.startswith("std_") and not key.startswith("std_total_")]
    return {name[4:]: sum(row[name] != "" for row in rows) / len(rows) for name in names}


def simulated_detections(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    path: Path,
    target: np.ndarray,
    distance: float,
    joints: dict[str, tuple[float, float]],
    azimuths_deg: tuple[float, float] = (-20.0, 20.0),
    frames: int = 40,
    seed: int = 0,
) -> None:
    """A camera sweeping ``azimuths_deg`` and 15..-15 degrees of elevation while the joints go over their
    ranges; the visible markers projected with 0.3 px of noise per coordinate, written as t,marker,u,v."""
    rng = np.random.default_rng(seed)
    with DetectionsWriter(path) as writer:
        for k in range(frames):
            s = k / (frames - 1)
            a = math.radians(azimuths_deg[0] + s * (azimuths_deg[1] - azimuths_deg[0]))
            e = math.radians(15 - 30 * s)
            eye = target + distance * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
            view = checked_view(eye, target, np.array([0.0, 0.0, 1.0]), "test", "view")
            q = configuration(model, view, {name: lo + s * (hi - lo) for name, (lo, hi) in joints.items()})
            seen = marker_visibility(model, camera, q, 60.0).visible
            pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, 0.3, (len(model.markers), 2))
            writer.write(k / 30, [(name, *pixels[i]) for i, name in enumerate(model.marker_names) if seen[i]])


def check_layout(
    urdf: Path,
    views: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    target: np.ndarray,
    distance: float,
    joints: dict[str, tuple[float, float]],
    azimuths_deg: tuple[float, float] = (-20.0, 20.0),
) -> tuple[dict[str, float], str]:
    """init with the views, then design on the result with the same views, then track on simulated detections."""
    out = tmp_path / "object.markers.yaml"
    code, stdout, err = run(["init", "--urdf", urdf, "--camera", CAMERA_YAML, "--views", views, "--out", out], capsys)
    assert code == 0, err
    assert "vvstrack init:" in stdout
    text = out.read_text()
    assert "# What to do:" in text and "calibrate: true" in text
    data = yaml.safe_load(text)
    assert data["base_frame"]["parent"] and all(m["calibrate"] and m["prior_std"] == 0.005 for m in data["markers"])
    code, _, err = run(["design", "--markers", out, "--camera", CAMERA_YAML, "--views", views,
                        "--out", tmp_path / "design"], capsys)  # fmt: skip
    assert code == 0, err
    observed = coverage(tmp_path / "design" / "design.csv")
    assert min(observed.values()) >= 0.8, observed
    model = vt.ArticulatedModel.from_markers_file(out)
    detections = tmp_path / "detections.csv"
    simulated_detections(model, vt.Camera.from_file(CAMERA_YAML), detections, target, distance, joints, azimuths_deg)
    code, stdout, err = run(["track", "--markers", out, "--camera", CAMERA_YAML, "--detections", detections,
                             "--no-bag", "--out", tmp_path / "track"], capsys)  # fmt: skip
    assert code == 0, err
    return observed, stdout


def test_init_on_the_printer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    views = tmp_path / "printer.views.yaml"
    views.write_text(PRINTER_VIEWS)
    observed, stdout = check_layout(
        PRINTER_URDF, views, tmp_path, capsys, np.array([0.1, 0.0, 0.0]), 0.75, {"rack": (-0.02, 0.2)}
    )
    assert "40 frames, 40 ok" in stdout, (stdout, observed)
    data = yaml.safe_load((tmp_path / "object.markers.yaml").read_text())
    assert len(data["markers"]) == 6  # 4 + 2 per joint
    assert (tmp_path / data["urdf"]).resolve() == PRINTER_URDF.resolve()  # relative to the file
    folder = (tmp_path / data["package_paths"]["mc_int_obj_description"]).resolve()
    assert folder == (DATA / "mc_int_obj_description").resolve()


def test_init_on_a_cabinet_with_a_door_and_a_drawer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    urdf = tmp_path / "cabinet.urdf"
    urdf.write_text(CABINET_URDF)
    views = tmp_path / "cabinet.views.yaml"
    views.write_text(CABINET_VIEWS)
    # the camera moves to the side the door opens towards (from the other side, the open door's rings turn
    # more than 60 degrees away: the rows where design finds the hinge unobservable)
    observed, stdout = check_layout(
        urdf, views, tmp_path, capsys, np.array([0.2, 0.0, 0.4]), 1.05,
        {"door_hinge": (0.0, 0.6), "drawer_slide": (0.0, 0.3)}, (20.0, -20.0),
    )  # fmt: skip
    assert "40 frames, 40 ok" in stdout, (stdout, observed)
    data = yaml.safe_load((tmp_path / "object.markers.yaml").read_text())
    links = {m["link"] for m in data["markers"]}
    assert len(data["markers"]) == 8 and links == {"body", "door", "drawer"}


def test_default_views_without_a_views_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "printer.markers.yaml"
    code, stdout, err = run(["init", "--urdf", PRINTER_URDF, "--camera", CAMERA_YAML, "--rings", 5,
                             "--candidates", 80, "--out", out], capsys)  # fmt: skip
    assert code == 0, err
    assert "5 rings of 80 candidate sites" in stdout and "75 views x 3 configurations" in stdout
    assert len(vt.ArticulatedModel.from_markers_file(out).markers) == 5


def test_packages_are_found_as_ros_finds_them(tmp_path: Path) -> None:
    workspace = tmp_path / "ws" / "src"
    shutil.copytree(DATA / "mc_int_obj_description", workspace / "printer_description")  # folder name differs
    urdf = workspace / "printer_description" / "urdf" / "printer.urdf"
    assert find_package_paths(urdf) == {"mc_int_obj_description": workspace / "printer_description"}
    elsewhere = tmp_path / "elsewhere.urdf"
    elsewhere.write_text(urdf.read_text())
    with pytest.raises(vt.InputError, match="package://mc_int_obj_description: .* --package-path"):
        find_package_paths(elsewhere)
    given = {"mc_int_obj_description": workspace / "printer_description"}
    assert find_package_paths(elsewhere, given) == given


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--rings", "0"], "--rings: must be at least 1"),
        (["--package-path", "nonsense"], "--package-path: expected NAME=DIR"),
        (["--front", "0", "0", "1"], "--front: must not be along --up"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    out = tmp_path / "m.yaml"
    code, _, err = run(["init", "--urdf", PRINTER_URDF, "--camera", CAMERA_YAML, "--out", out, *extra], capsys)
    assert code == 2 and err.count("\n") == 1 and message in err, err


def test_bad_files_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.urdf"
    code, _, err = run(["init", "--urdf", missing, "--camera", CAMERA_YAML, "--out", tmp_path / "m.yaml"], capsys)
    assert code == 2 and err.count("\n") == 1 and str(missing) in err
    code, _, err = run(["init", "--urdf", PRINTER_URDF, "--camera", CAMERA_YAML, "--out", tmp_path / "no/m.yaml"],
                       capsys)  # fmt: skip
    assert code == 2 and "--out: the folder" in err
