"""The embedded demo: MuJoCo's camera against OpenCV's projection, the controller, the closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.demo import run_demo
from vvstrack.sim.controller import DrawerController

SHORT = ((0.0, 0.0), (1.0, 0.08))  # open to 8 cm once the estimate has converged


def test_mujoco_camera_matches_opencv_projection(gl: str) -> None:
    """Small spheres rendered by MuJoCo land where Camera.project puts them, off-centre principal point."""
    import mujoco

    from vvstrack.sim.scene import camera_attributes

    camera = vt.Camera(570.3422, 570.3422, 330.0, 228.0, 640, 480)
    points = np.array([[0.1, 0.05, 0.8], [-0.2, -0.1, 1.0], [0.0, 0.0, 0.6], [0.25, 0.15, 0.9], [-0.3, 0.2, 1.2]])
    # optical frame (x right, y down, z forward) -> MuJoCo camera frame (x right, y up, z backward)
    spheres = "".join(f"<geom type='sphere' size='0.004' pos='{x} {-y} {-z}' rgba='1 1 1 1'/>" for x, y, z in points)
    attributes = " ".join(f"{k}='{v}'" for k, v in camera_attributes(camera).items())
    xml = f"""<mujoco><visual><global offwidth='640' offheight='480'/><quality offsamples='8'/>
      <headlight ambient='1 1 1' diffuse='0 0 0' specular='0 0 0'/><map znear='0.01'/></visual>
      <worldbody>{spheres}<camera name='c' {attributes}/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, 480, 640) as renderer:
        renderer.update_scene(data, camera="c")
        image = renderer.render()[:, :, 0].astype(float)
    count, labels = cv2.connectedComponents((image > 40).astype(np.uint8))
    centroids = []
    for label in range(1, count):
        v, u = np.nonzero(labels == label)
        weight = image[v, u]
        centroids.append(((u * weight).sum() / weight.sum(), (v * weight).sum() / weight.sum()))
    expected = camera.project(points)
    distance = np.linalg.norm(np.array(centroids)[:, None] - expected[None], axis=2)
    assert count - 1 == len(points)
    assert distance.min(axis=0).max() < 0.1  # pixels


def test_controller_is_critically_damped() -> None:
    """On a perfect plant the drawer settles on its target without overshoot."""
    controller = DrawerController(kp=6.0, max_speed=1.0, max_acceleration=100.0)
    opening, dt = 0.0, 1 / 30
    trace = []
    for _ in range(150):
        opening += controller.update(opening, 0.05, dt) * dt
        trace.append(opening)
    assert max(trace) < 0.05 * 1.01
    assert abs(trace[-1] - 0.05) < 1e-3
    assert controller.update(None, 0.05, dt) == 0.0  # no estimate: the hand brakes


def check_summary(summary: dict, out: Path) -> None:
    converge = summary["converge"]
    assert converge["drawer_mm"] < 3.0
    assert converge["position_mm"] < 5.0
    assert converge["distance_mm"] < 2.0
    assert summary["commands_mm"], "the run must include a command that settles"
    assert max(summary["commands_mm"].values()) < 5.0
    assert math.isfinite(summary["control"]["from_s"])
    for name in ("estimates.csv", "estimates-paper.csv", "estimates-svd.csv", "detections.csv", "truth.csv"):
        assert (out / name).stat().st_size > 0
    for figure in ("fig3_error", "fig4_position", "fig5_orientation", "fig6_joint", "fig7_other_joints"):
        assert cv2.imread(str(out / f"{figure}.png")) is not None


@pytest.mark.slow
def test_rendered_demo_closes_the_loop(gl: str, tmp_path: Path) -> None:
    """5 s rendered: detection on MuJoCo images through the default camera model (noise, vignetting,
    defocus, motion blur), naming, both estimators, control on the estimate."""
    summary = run_demo(tmp_path, seconds=5.0, render=True, schedule=SHORT)
    print({key: summary[key] for key in ("converge", "paper", "svd", "commands_mm")})
    check_summary(summary, tmp_path)
    assert summary["paper"]["position_mm"] < 5.0
    overlay = cv2.imread(str(tmp_path / "overlay.png"))
    assert overlay.shape == (960, 1920, 3)


def test_demo_without_rendering(tmp_path: Path) -> None:
    summary = run_demo(tmp_path, seconds=4.0, render=False, schedule=SHORT)
    check_summary(summary, tmp_path)
    assert not (tmp_path / "overlay.png").exists()


def test_report_command_draws_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run_demo(tmp_path / "run", seconds=2.0, render=False)
    out = tmp_path / "figures"
    argv = ["report", str(tmp_path / "run" / "estimates.csv"), "--truth", str(tmp_path / "run" / "truth.csv")]
    assert main([*argv, "--out", str(out)]) == 0
    assert len(list(out.glob("fig*.png"))) == 5
    assert main(["report", str(tmp_path / "run" / "truth.csv"), "--out", str(out)]) == 2
    assert "header: missing column(s) status" in capsys.readouterr().err
