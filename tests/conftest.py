"""Shared fixtures: the paper's printer (the packaged copy), a test cabinet of our own, the paper's camera.

Only the third-party photos are read from ``../shared/data``; every other test runs from a clone alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.data import printer_markers_path, xtion_camera_path
from vvstrack.rotations import (
    angle_between,
    matrix_from_quaternion_xyzw,
    matrix_from_rotation_vector,
    quaternion_xyzw_from_matrix,
)

HERE = Path(__file__).parent
SHARED = HERE.parent.parent / "shared" / "data"
PRINTER_MARKERS = printer_markers_path()
CAMERA_YAML = xtion_camera_path()
CABINET_MARKERS = HERE / "data" / "cabinet.markers.yaml"


def camera_file(folder: Path, camera: vt.Camera) -> Path:
    """The camera written as a ROS camera_calibration YAML file in ``folder``."""
    path = folder / "camera.yaml"
    path.write_text(camera.to_ros_yaml())
    return path


def xtion() -> vt.Camera:
    """The paper's Asus Xtion camera: 640 x 480, fx = fy = 570.3422, no distortion."""
    return vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)


def exact_camera(camera: vt.Camera) -> vt.Camera:
    """The same camera declared exact (``intrinsics_std: 0``): its simulated images were made with it."""
    return camera.declared_exact()


def exact_model(model: vt.ArticulatedModel) -> vt.ArticulatedModel:
    """The same model with every marker declared exact (``position_std: 0``)."""
    return model.declared_exact()


@pytest.fixture(scope="session")
def printer() -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)


@pytest.fixture(scope="session")
def cabinet() -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(CABINET_MARKERS)


@pytest.fixture()
def camera() -> vt.Camera:
    return xtion()


def random_oblique_view(model: vt.ArticulatedModel, rng: np.random.Generator, max_tilt_deg: float = 45.0) -> np.ndarray:
    """A random configuration of the printer in front of the camera, tilted by up to ``max_tilt_deg``.

    Joints are drawn inside their limits; the virtual marker distance near its physical 0.20 m.
    """
    q = model.initial_guess.copy()
    tilt = np.deg2rad(rng.uniform(10.0, max_tilt_deg))
    direction = rng.uniform(0.0, 2.0 * np.pi)
    axis = np.array([np.cos(direction), np.sin(direction), 0.0])
    R = matrix_from_rotation_vector(tilt * axis) @ matrix_from_rotation_vector([0.0, 0.0, rng.uniform(-0.3, 0.3)])
    q[:3] = (rng.uniform(-0.08, 0.08), rng.uniform(0.0, 0.15), rng.uniform(0.55, 0.9))
    q[3:7] = quaternion_xyzw_from_matrix(R)
    q[7] = rng.uniform(0.0, 0.15)
    q[8] = rng.uniform(0.17, 0.23)
    return q


def rotation_angle(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle [rad] between the orientations of two configurations (double cover allowed for)."""
    return angle_between(matrix_from_quaternion_xyzw(q_a[3:7]), matrix_from_quaternion_xyzw(q_b[3:7]))


@pytest.fixture(scope="session")
def gl() -> str:
    """The OpenGL backend MuJoCo renders with; the test skips, saying why, on a machine without one."""
    from vvstrack.exceptions import VvstrackError
    from vvstrack.sim.scene import ensure_gl

    try:
        return ensure_gl()
    except VvstrackError as error:
        pytest.skip(f"no software OpenGL on this machine: {error}")
