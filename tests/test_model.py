"""ArticulatedModel: Jacobians against finite differences, frames, layout, and bad markers files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.exceptions import InputError

from .conftest import CABINET_MARKERS, PRINTER_MARKERS, SHARED

HAND = Path(__file__).parent / "data" / "hand.markers.yaml"


def random_configuration(model: vt.ArticulatedModel, rng: np.random.Generator) -> np.ndarray:
    q = model.initial_guess.copy()
    q[:3] += rng.normal(0.0, 0.05, 3)
    q[3:7] = pin.Quaternion(pin.exp3(rng.normal(0.0, 0.4, 3))).coeffs()
    for k, name in enumerate(model.joint_names):
        lower, upper = model.joint_limits[name]
        q[7 + k] = rng.uniform(-3.0, 3.0) if np.isinf(lower) else rng.uniform(lower, upper)
    return q


def finite_difference_jacobian(model: vt.ArticulatedModel, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central differences of the marker positions along each tangent direction, through integrate."""
    columns = []
    for j in range(model.nv):
        dv = np.zeros(model.nv)
        dv[j] = h
        plus = model.marker_positions(model.integrate(q, dv))
        minus = model.marker_positions(model.integrate(q, -dv))
        columns.append((plus - minus) / (2 * h))
    return np.stack(columns, axis=-1)  # (p, 3, nv)


@pytest.mark.parametrize("model_name", ["printer", "cabinet"])
def test_marker_jacobians_equal_finite_differences(model_name: str, request: pytest.FixtureRequest) -> None:
    model = request.getfixturevalue(model_name)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = random_configuration(model, rng)
        _, J = model.marker_jacobians(q)
        J_fd = finite_difference_jacobian(model, q)
        relative = np.abs(J - J_fd).max() / np.abs(J_fd).max()
        assert relative < 1e-6


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_cabinet_jacobian_property(cabinet: vt.ArticulatedModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = random_configuration(cabinet, rng)
    _, J = cabinet.marker_jacobians(q)
    assert np.abs(J - finite_difference_jacobian(cabinet, q)).max() < 1e-6 * max(1.0, np.abs(J).max())


def test_printer_layout_and_base_frame(printer: vt.ArticulatedModel) -> None:
    assert printer.joint_names == ("rack", "drawer_marker_distance")
    assert printer.nq == 9 and printer.nv == 8
    assert printer.joint_limits["rack"] == (-0.02, 0.2)
    assert printer.joint_limits["drawer_marker_distance"] == (0.0, 0.35)
    # Paper's q0: the printer front 0.6 m ahead, 0.1 m below the axis, drawer closed, rings 0.1 m apart.
    q0 = printer.initial_guess
    np.testing.assert_allclose(q0, [0, 0.1, 0.6, 0, 0, 0, 1, 0.0, 0.1])
    P = printer.marker_positions(q0)
    names = printer.marker_names
    # F_o: x to the right, y down, z into the printer; markers 0.5 mm proud of the front face.
    # F_o's origin is at the drawer's height, 0.11 m below m2/m3 and 0.22 m below m0/m1.
    np.testing.assert_allclose(P[names.index("m0")], [-0.16, 0.1 - 0.22, 0.6 - 0.0005], atol=1e-7)
    np.testing.assert_allclose(P[names.index("m3")], [0.16, 0.1 - 0.11, 0.6 - 0.0005], atol=1e-7)
    np.testing.assert_allclose(P[names.index("m4")], [-0.10, 0.1, 0.6 - 0.0005], atol=1e-7)
    np.testing.assert_allclose(P[names.index("m5")] - P[names.index("m4")], [0.1, 0, 0], atol=1e-7)
    # Opening the drawer brings its markers towards the camera (-z_o), not the body's.
    q = q0.copy()
    q[7] = 0.1
    moved = printer.marker_positions(q) - P
    np.testing.assert_allclose(moved[:4], 0.0, atol=1e-12)
    np.testing.assert_allclose(moved[4:], [[0, 0, -0.1]] * 2, atol=1e-7)
    normals = printer.marker_normals(q0)
    np.testing.assert_allclose(normals, [[0, 0, -1]] * 6, atol=1e-9)
    assert printer.base_marker_names == ("m0", "m1", "m2", "m3")


def test_continuous_joint_is_one_angle(cabinet: vt.ArticulatedModel) -> None:
    assert cabinet.joint_types["knob_turn"] == "continuous"
    assert cabinet.model.nq == cabinet.nq + 1  # Pinocchio keeps (cos, sin)
    q = cabinet.initial_guess.copy()
    q[8] = 3.0
    v = np.zeros(cabinet.nv)
    v[cabinet.velocity_index["knob_turn"]] = 0.5  # crosses pi: wraps to 3.5 - 2 pi
    q_next = cabinet.integrate(q, v)
    assert q_next[8] == pytest.approx(3.5 - 2 * np.pi)
    np.testing.assert_allclose(cabinet.difference(q, q_next), v, atol=1e-12)
    # A full turn of the knob changes nothing.
    q_turned = q.copy()
    q_turned[8] += 2 * np.pi
    np.testing.assert_allclose(cabinet.marker_positions(q_turned), cabinet.marker_positions(q), atol=1e-12)


def test_clip_to_limits(cabinet: vt.ArticulatedModel) -> None:
    q = cabinet.initial_guess.copy()
    q[7:] = [5.0, 10.0, -1.0, 2.0]
    clipped = cabinet.clip_to_limits(q)
    np.testing.assert_allclose(clipped[7:], [1.5, 10.0, 0.0, 1.0])


def test_package_uri_resolution(printer: vt.ArticulatedModel) -> None:
    meshes = printer.mesh_files()
    assert set(meshes) == {"printer", "rack"}
    assert all(path.exists() for path in meshes.values())
    with pytest.raises(InputError, match="no folder for package 'unknown'"):
        printer.resolve_uri("package://unknown/x.stl")
    # a slash too many (Talos's published URDFs): the same file, as Pinocchio finds it
    assert printer.resolve_uri("package:///mc_int_obj_description/meshes/printer/printer.stl") == printer.resolve_uri(
        "package://mc_int_obj_description/meshes/printer/printer.stl"
    )


def write_markers(tmp_path: Path, text: str, urdf: str | None = None) -> Path:
    if urdf is not None:
        (tmp_path / "object.urdf").write_text(urdf)
    path = tmp_path / "object.markers.yaml"
    path.write_text(text)
    return path


URDF_OK = (
    '<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="prismatic"><parent link="a"/>'
    '<child link="b"/><axis xyz="1 0 0"/><limit lower="0" upper="1" effort="0" velocity="1"/></joint></robot>'
)
MARKERS_OK = "urdf: object.urdf\nmarkers:\n  - {name: m, link: a, xyz: [0, 0, 0]}\n"


@pytest.mark.parametrize(
    ("markers", "urdf", "message"),
    [
        (
            MARKERS_OK.replace("link: a", "link: nowhere"),
            URDF_OK,
            r"markers\.m\.link: link 'nowhere' is not in object\.urdf",
        ),
        (MARKERS_OK, URDF_OK.replace("</robot>", ""), r"object\.urdf: XML: not valid XML"),
        (MARKERS_OK, URDF_OK.replace('child link="b"', 'child link="c"'), r"joint j: names a link"),
        (MARKERS_OK, URDF_OK.replace('"prismatic"', '"floating"'), r"joint j: type 'floating' is not supported"),
        (
            MARKERS_OK.replace("urdf: object.urdf", "urdf: missing.urdf"),
            URDF_OK,
            r"urdf: .*missing\.urdf does not exist",
        ),
        ("markers: []\nurdf: object.urdf\n", URDF_OK, r"markers: expected a non-empty list"),
        (
            MARKERS_OK.replace("xyz: [0, 0, 0]", "xyz: [0, zero, 0]"),
            URDF_OK,
            r"markers\.m\.xyz\[1\]: expected a number",
        ),
        (MARKERS_OK + "  - {name: m, link: b, xyz: [0, 0, 0]}\n", URDF_OK, r"marker name 'm' is used twice"),
        (
            MARKERS_OK
            + "virtual_joints:\n  - {name: v, type: helical, parent: a, child: c, axis: [1, 0, 0], limits: [0, 1]}\n",
            URDF_OK,
            r"virtual_joints\.v\.type: must be prismatic or revolute",
        ),
        (
            MARKERS_OK
            + "virtual_joints:\n  - {name: v, type: prismatic, parent: a, child: b, axis: [1, 0, 0], limits: [0, 1]}\n",
            URDF_OK,
            r"virtual_joints\.v: name 'b' already in the URDF",
        ),
        (
            MARKERS_OK
            + "virtual_joints:\n  - {name: v, type: prismatic, parent: a, child: c, axis: [0, 0, 0], limits: [0, 1]}\n",
            URDF_OK,
            r"virtual_joints\.v\.axis: must be a non-zero vector",
        ),
        (
            MARKERS_OK + "base_frame: {parent: a, rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}\n",
            URDF_OK,
            r"base_frame\.rotation: is not a rotation matrix",
        ),
        (MARKERS_OK + "base_frame: {parent: b}\n", URDF_OK, r"base_frame\.parent: link 'b' must be the root link"),
        (
            MARKERS_OK + "initial_guess: {joints: {j: 3.0}}\n",
            URDF_OK,
            r"initial_guess\.joints\.j: 3\.0 is outside the limits",
        ),
        (MARKERS_OK + "initial_guess: {joints: {k: 0.0}}\n", URDF_OK, r"initial_guess\.joints\.k: no such joint"),
        (  # a huge axis is a direction (scaled before its norm), a zero one is refused
            MARKERS_OK + "virtual_joints:\n  - {name: v, type: prismatic, parent: a, child: c, axis: [0, 0, 0], "
            "limits: [0, 1]}\n",
            URDF_OK,
            r"virtual_joints\.v\.axis: must be a non-zero vector",
        ),
        ("urdf: object.urdf\nmarkers: [\n", URDF_OK, r"line \d+: not valid YAML"),
    ],
)
def test_bad_markers_files_name_file_and_field(tmp_path: Path, markers: str, urdf: str, message: str) -> None:
    path = write_markers(tmp_path, markers, urdf)
    with pytest.raises(InputError, match=message) as error:
        vt.ArticulatedModel.from_markers_file(path)
    assert "\n" not in str(error.value)
    assert str(tmp_path) in str(error.value)


def test_malformed_urdf_that_is_xml(tmp_path: Path) -> None:
    path = write_markers(
        tmp_path, MARKERS_OK, "<robot name='r'><link name='a'/><joint name='j' type='revolute'></joint></robot>"
    )
    with pytest.raises(InputError, match=r"joint j: needs <parent link=\.\.\.> and <child link=\.\.\.>"):
        vt.ArticulatedModel.from_markers_file(path)


@pytest.mark.parametrize(
    ("kind", "axis", "unit"),
    [
        ("prismatic", "1e200 0 0", "1 0 0"),  # the norm overflows: Eigen's normalized() gave a zero axis
        ("revolute", "1e308 1e308 0", "1 1 0"),
        ("continuous", "0 1e-200 -1e-200", "0 1 -1"),  # the squares underflow: left unnormalised
        ("prismatic", "0 0 5e-324", "0 0 1"),
    ],
)
def test_a_huge_or_tiny_urdf_axis_is_its_direction(tmp_path: Path, kind: str, axis: str, unit: str) -> None:
    models = []
    for name, xyz in (("given", axis), ("unit", unit)):
        folder = tmp_path / name
        folder.mkdir()
        urdf = URDF_OK.replace('"prismatic"', f'"{kind}"').replace('xyz="1 0 0"', f'xyz="{xyz}"')
        markers = MARKERS_OK + "  - {name: n, link: b, xyz: [0.1, 0.2, 0.3]}\n"
        models.append(vt.ArticulatedModel.from_markers_file(write_markers(folder, markers, urdf)))
    given, reference = models
    q = reference.initial_guess.copy()
    q[7] = 0.7
    np.testing.assert_allclose(given.marker_positions(q), reference.marker_positions(q), atol=1e-12)
    for ours, theirs in zip(given.marker_jacobians(q), reference.marker_jacobians(q)):
        np.testing.assert_allclose(ours, theirs, atol=1e-12)


def test_a_transmission_naming_its_joint_is_not_a_second_joint(tmp_path: Path) -> None:
    """ros_control's <transmission> names its joint in a nested <joint> (Talos, PR2 as published); only
    <robot>'s own children are links and joints, as urdfdom reads them."""
    transmission = (
        '<transmission name="t"><type>transmission_interface/SimpleTransmission</type><joint name="j">'
        "<hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>"
        '<actuator name="motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>'
        '<gazebo reference="b"><link name="a"/></gazebo>'
    )
    folders = [tmp_path / "plain", tmp_path / "published"]
    models = []
    for folder, urdf in zip(folders, (URDF_OK, URDF_OK.replace("</robot>", transmission + "</robot>"))):
        folder.mkdir()
        models.append(vt.ArticulatedModel.from_markers_file(write_markers(folder, MARKERS_OK, urdf)))
    plain, published = models
    assert published.joint_names == plain.joint_names == ("j",)
    q = plain.initial_guess.copy()
    q[7] = 0.4
    np.testing.assert_allclose(published.marker_positions(q), plain.marker_positions(q))


def test_a_zero_urdf_axis_is_refused(tmp_path: Path) -> None:
    path = write_markers(tmp_path, MARKERS_OK, URDF_OK.replace('xyz="1 0 0"', 'xyz="0 0 0"'))
    with pytest.raises(InputError, match=r"object\.urdf: joint j: axis: is zero: a joint needs a direction"):
        vt.ArticulatedModel.from_markers_file(path)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("joints: {grip: 0.3}", "joints: {grip: 0.3, f1_mid: 0.2}"),
            "initial_guess.joints.f1_mid: f1_mid is a mimic joint that follows grip (f1_mid = 0.8 * grip + 0.1); "
            "a value of its own would be ignored: give grip one instead",
        ),
        (
            ("", "locked_joints: {f2_slide: 0.01}\n"),
            "locked_joints.f2_slide: f2_slide is a mimic joint that follows grip (f2_slide = 0.02 * grip + 0.005); "
            "it cannot be locked on its own: lock grip instead",
        ),
        (
            ("", "ignored_joints: [f1_tip]\n"),
            "ignored_joints.f1_tip: f1_tip is a mimic joint that follows grip (f1_tip = 0.5 * grip); "
            "it cannot be left out on its own: leave out grip instead",
        ),
    ],
)
def test_a_mimic_joint_named_in_the_markers_file_is_one_line(
    tmp_path: Path, edit: tuple[str, str], message: str
) -> None:
    (tmp_path / "hand.urdf").write_text((HAND.parent / "hand.urdf").read_text())
    old, new = edit
    text = HAND.read_text()
    path = write_markers(tmp_path, text.replace(old, new) if old else text + new)
    with pytest.raises(InputError) as error:
        vt.ArticulatedModel.from_markers_file(path)
    assert str(error.value) == f"{path}: {message}"


def test_shared_markers_file_is_the_embedded_one() -> None:
    shared = SHARED / "objects" / "printer.markers.yaml"
    if not shared.exists():
        pytest.skip(f"the shared data folder is absent ({shared})")
    assert shared.read_text() == PRINTER_MARKERS.read_text()
    assert CABINET_MARKERS.exists()
