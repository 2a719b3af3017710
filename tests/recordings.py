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


def printer_walkaround(model: vt.ArticulatedModel, camera: vt.Camera, **options: object) -> list[Frame]:
    """:func:`vvstrack.sim.scenario.walkaround` as test frames."""
    from vvstrack.sim.scenario import walkaround

    return [Frame(frame.t, frame.q, frame.detections) for frame in walkaround(model, camera, **options)]
