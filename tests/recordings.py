"""Recordings of our own test cabinet (hinged door, knob, unaligned slide, virtual flag): truth and detections.

The cabinet (``tests/data/cabinet.*``) is an object the package never shipped: ten markers on every
link, a revolute hinge, a continuous knob on the door, a prismatic tray whose axis is no frame axis and a
virtual revolute joint. The camera sways slowly in front of it while the door opens, the knob turns and
the tray slides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import vvstrack as vt
from vvstrack.rotations import matrix_from_rotation_vector, quaternion_xyzw_from_matrix


@dataclass(frozen=True)
class Frame:
    """One frame: time [s], true configuration, named detections (markers in the image and facing)."""

    t: float
    q: np.ndarray
    detections: dict[str, tuple[float, float]]


#: The cabinet's front (its body's x axis) towards the camera, its z axis up: body axes in the camera frame.
FRONT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def cabinet_trajectory(model: vt.ArticulatedModel, frames: int, fps: float = 30.0) -> list[np.ndarray]:
    """True configurations: the cabinet's front 0.9 m ahead, seen from above and aside, its joints moving."""
    truth = []
    body_in_base = np.linalg.inv(model.base_frame)[:3, :3]  # the rotation of the body in F_o
    for k in range(frames):
        t = k / fps
        tilt = matrix_from_rotation_vector([-0.35 + 0.02 * np.sin(0.4 * t), 0.25, 0.03 * np.sin(0.3 * t)])
        q = model.initial_guess.copy()
        q[:3] = (-0.05 + 0.01 * np.sin(0.5 * t), 0.02 + 0.005 * np.sin(0.7 * t), 0.9 + 0.02 * np.sin(0.3 * t))
        q[3:7] = quaternion_xyzw_from_matrix(tilt @ FRONT @ np.linalg.inv(body_in_base))
        q[7:] = (0.3 + 0.3 * np.sin(0.25 * t), 2.0 + 0.8 * t, 0.15 + 0.1 * np.sin(0.35 * t), 0.4)
        truth.append(q)
    return truth


def visible(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray) -> np.ndarray:
    """(p,) markers whose ring is in the image and faces the camera."""
    positions = model.marker_positions(q)
    pixels = camera.project(positions)
    facing = np.einsum("ij,ij->i", model.marker_normals(q), positions) < 0
    inside = np.all((pixels > 20) & (pixels < [camera.width - 20, camera.height - 20]), axis=1)
    return facing & inside


def cabinet_recording(
    model: vt.ArticulatedModel, camera: vt.Camera, frames: int = 300, noise_px: float = 0.5, seed: int = 0
) -> list[Frame]:
    """Named detections of the cabinet with Gaussian pixel noise (``noise_px`` per coordinate)."""
    rng = np.random.default_rng(seed)
    recording = []
    for k, q in enumerate(cabinet_trajectory(model, frames)):
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        seen = visible(model, camera, q)
        named = {name: (float(u), float(v)) for name, (u, v), s in zip(model.marker_names, pixels, seen) if s}
        recording.append(Frame(k / 30.0, q, named))
    return recording


def printer_walkaround(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    frames: int = 300,
    noise_px: float = 0.5,
    seed: int = 0,
    moving_camera: bool = True,
    drawer: tuple[float, float] = (0.0, 0.2),
    distance: float = 0.20,
) -> list[Frame]:
    """The printer seen by a camera walking +-25 deg around the demo's head camera (or standing at it) while
    the drawer travels over ``drawer`` [m]; the markers visible by the model's geometry are detected with
    ``noise_px`` of Gaussian noise on each coordinate."""
    from vvstrack.design import grid_views
    from vvstrack.geometry import marker_visibility

    rng = np.random.default_rng(seed)
    target = np.array([-0.02928, -0.10702, 0.05458])
    up = np.array([0.0, -0.86603, 0.5])
    front = np.array([0.15588, -0.36680, -0.63532])
    recording = []
    for k in range(frames):
        phase = 2 * np.pi * k / frames
        azimuth = 25.0 * np.sin(phase) if moving_camera else 0.0
        elevation = 15.0 * np.sin(2 * phase + 0.5) if moving_camera else 0.0
        view = grid_views(target, np.array([0.75 + (0.1 * np.sin(3 * phase) if moving_camera else 0.0)]),
                          np.array([azimuth]), np.array([elevation]), up, front)[0]  # fmt: skip
        q = model.initial_guess.copy()
        q[:7] = view.base_pose()
        q[7 + model.joint_names.index("rack")] = drawer[0] + (drawer[1] - drawer[0]) * 0.5 * (1 - np.cos(phase * 3))
        if "drawer_marker_distance" in model.joint_names:
            q[7 + model.joint_names.index("drawer_marker_distance")] = distance
        seen = marker_visibility(model, camera, q).visible
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        detections = {name: (float(u), float(v)) for name, (u, v), ok in zip(model.marker_names, pixels, seen) if ok}
        recording.append(Frame(k / 30.0, q, detections))
    return recording
