"""URDF mimic joints: a mimic joint is not a free parameter; it follows its joint in every computation and output.

Truth: finite differences through the coupling, Pinocchio's forward kinematics of the full configuration,
the Cramer-Rao bound of the one free parameter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.estimate.bounds import cramer_rao_bound
from vvstrack.estimate.problem import compute_reprojection
from vvstrack.exceptions import InputError
from vvstrack.io.csv_files import DetectionsWriter, read_table

from .conftest import camera_file

HAND = Path(__file__).parent / "data" / "hand.markers.yaml"


@pytest.fixture(scope="module")
def hand() -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(HAND)


def _configuration(model: vt.ArticulatedModel, grip: float) -> np.ndarray:
    q = model.initial_guess.copy()
    q[:3] = (0.01, -0.02, 0.45)
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(np.pi + 0.3, 0.2, 0.1)).coeffs()
    q[7] = grip
    return q


def test_mimic_joints_are_not_parameters(hand: vt.ArticulatedModel) -> None:
    assert hand.joint_names == ("grip",) and hand.nv == 7 and hand.nq == 8
    assert hand.mimic_joints == {
        "f1_mid": ("grip", 0.8, 0.1),
        "f1_tip": ("grip", 0.5, 0.0),
        "f2_base": ("grip", 1.0, 0.0),
        "f2_slide": ("grip", 0.02, 0.005),
    }
    assert hand.mimic_values(_configuration(hand, 0.5)) == pytest.approx(
        {"f1_mid": 0.5, "f1_tip": 0.25, "f2_base": 0.5, "f2_slide": 0.015}
    )


@pytest.mark.parametrize("grip", [0.0, 0.4, 1.1])
def test_the_coupled_kinematics_match_pinocchio_and_finite_differences(hand: vt.ArticulatedModel, grip: float) -> None:
    q = _configuration(hand, grip)
    # the core's positions against Pinocchio on the full configuration, each mimic joint set by hand
    full = pin.neutral(hand.model)
    full[:7] = q[:7]
    values = {"grip": grip, **hand.mimic_values(q)}
    for name, value in values.items():
        full[hand.model.joints[hand.model.getJointId(name)].idx_q] = value
    data = hand.model.createData()
    pin.forwardKinematics(hand.model, data, full)
    expected = np.array(
        [data.oMi[hand.model.frames[hand.model.getBodyId(m.link)].parentJoint].act(
            hand.model.frames[hand.model.getBodyId(m.link)].placement.act(m.position)) for m in hand.markers]
    )  # fmt: skip
    assert np.abs(hand.marker_positions(q) - expected).max() < 1e-12
    # Jacobians (Pinocchio's path and the core's articulation matrix) against central differences
    camera = vt.Camera(600.0, 600.0, 320.0, 240.0, 640, 480)
    _, J = hand.marker_jacobians(q)
    A = compute_reprojection(hand, camera, hand.pinocchio_from_configuration(q)).A
    h = 1e-6
    for j in range(hand.nv):
        step = np.zeros(hand.nv)
        step[j] = h
        plus, minus = hand.integrate(q, step), hand.integrate(q, -step)
        dP = (hand.marker_positions(plus) - hand.marker_positions(minus)) / (2 * h)
        du = (camera.project(hand.marker_positions(plus)) - camera.project(hand.marker_positions(minus))) / (2 * h)
        assert np.abs(dP - J[:, :, j]).max() < 1e-8, j
        assert np.abs(du - A[:, :, j]).max() < 1e-5 * max(1.0, np.abs(du).max()), j


def test_the_hand_is_estimated_at_its_bound_with_one_parameter(hand: vt.ArticulatedModel, camera: vt.Camera) -> None:
    rng = np.random.default_rng(5)
    errors, variances = [], []
    for trial in range(400):
        q = _configuration(hand, rng.uniform(0.1, 1.1))
        pixels = camera.project(hand.marker_positions(q)) + rng.normal(0.0, 0.5, (len(hand.markers), 2))
        estimator = vt.Estimator(hand, camera, pixel_sigma=0.5)
        estimator.reset(q)
        state = estimator.update(pixels, 0.0)
        assert state.status == "ok", (trial, state.reasons)
        errors.append(hand.difference(q, state.q))
        variances.append(np.diag(cramer_rao_bound(hand, camera, q, 0.5)))
    ratio = np.sqrt(np.mean(np.square(errors), axis=0) / np.mean(variances, axis=0))
    assert np.all((ratio > 0.9) & (ratio < 1.15)), np.round(ratio, 3)


def test_mimic_joints_are_in_the_outputs(
    hand: vt.ArticulatedModel, camera: vt.Camera, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(1)
    detections = tmp_path / "detections.csv"
    with DetectionsWriter(detections) as writer:
        for k in range(20):
            q = _configuration(hand, 0.2 + 0.03 * k)
            pixels = camera.project(hand.marker_positions(q)) + rng.normal(0.0, 0.3, (len(hand.markers), 2))
            writer.write(k / 30, [(name, u, v) for name, (u, v) in zip(hand.marker_names, pixels)])
    code = main(["track", "--markers", str(HAND), "--camera", str(camera_file(tmp_path, camera)), "--detections",
                 str(detections), "--out", str(tmp_path)])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    table = read_table(tmp_path / "estimates.csv", ["grip", "f1_mid", "f2_slide"])
    assert np.allclose(table["f1_mid"], 0.8 * table["grip"] + 0.1) and np.allclose(
        table["f2_slide"], 0.02 * table["grip"] + 0.005
    )
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "rosbag"]) as reader:
        connection = next(c for c in reader.connections if c.topic.endswith("/joint_states"))
        _, _, raw = next(reader.messages(connections=[connection]))
        message = reader.deserialize(raw, connection.msgtype)
    assert list(message.name) == ["grip", "f1_mid", "f1_tip", "f2_base", "f2_slide"]
    grip = message.position[0]
    assert message.position[1:] == pytest.approx([0.8 * grip + 0.1, 0.5 * grip, grip, 0.02 * grip + 0.005])


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        ('<mimic joint="grip" multiplier="0.5"/>', None),
        ('<mimic joint="thumb"/>', "joint f1_tip: mimic: joint='thumb' is not another joint"),
        ('<mimic joint="grip" multiplier="x"/>', "multiplier='x' is not a finite number"),
        ('<mimic joint="f1_mid"/>', "'f1_mid' is itself a mimic joint"),
    ],
)
def test_bad_mimic_tags_are_one_line(tmp_path: Path, edit: str, expected: str | None) -> None:
    text = (HAND.parent / "hand.urdf").read_text().replace('<mimic joint="grip" multiplier="0.5"/>', edit)
    (tmp_path / "hand.urdf").write_text(text)
    (tmp_path / "hand.markers.yaml").write_text(HAND.read_text())
    if expected is None:
        vt.ArticulatedModel.from_markers_file(tmp_path / "hand.markers.yaml")
        return
    with pytest.raises(InputError, match=expected.replace("(", r"\(")):
        vt.ArticulatedModel.from_markers_file(tmp_path / "hand.markers.yaml")


def test_a_fixed_joints_mimic_tag_is_ignored(tmp_path: Path) -> None:
    """Published reduced models (Talos) fix their grippers and keep the joints' <mimic> tags: such a model
    loads as if the tags were not there; a moving joint that follows a fixed one is still one line."""
    urdf = (HAND.parent / "hand.urdf").read_text()
    fixed = urdf.replace('name="f2_base" type="revolute"', 'name="f2_base" type="fixed"')
    for name, text in (
        ("tagged", fixed),
        ("plain", fixed.replace('<mimic joint="grip" multiplier="1.0"/>', "")),
        ("follows", fixed.replace('<mimic joint="grip" multiplier="0.5"/>', '<mimic joint="f2_base"/>')),
    ):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "hand.urdf").write_text(text)
        (folder / "hand.markers.yaml").write_text(HAND.read_text())
    tagged, plain = (
        vt.ArticulatedModel.from_markers_file(tmp_path / n / "hand.markers.yaml") for n in ("tagged", "plain")
    )
    assert "f2_base" not in tagged.mimic_joints and tagged.mimic_joints == plain.mimic_joints
    q = tagged.initial_guess.copy()
    q[7] = 0.6
    np.testing.assert_allclose(tagged.marker_positions(q), plain.marker_positions(q))
    with pytest.raises(InputError, match="joint f1_tip: mimic: 'f2_base' is a fixed joint"):
        vt.ArticulatedModel.from_markers_file(tmp_path / "follows" / "hand.markers.yaml")
