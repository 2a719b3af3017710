"""The paper's drawer experiment as a trajectory: the view, the head's sway, the commands, the drawer.

It stands for the paper's Sect. V set-up: the printer seen obliquely from above by a 30 Hz camera on a
swaying head, the drawer opened, closed and opened again, the two drawer rings 0.20 m apart. The demo
(:mod:`vvstrack.demo`) drives the same view, sway and commands in MuJoCo, closed loop;
:func:`simulate` gives the open-loop frames with the rings measured by
:func:`vvstrack.sim.synthetic.measure_rings`, for tests and benchmarks that need no physics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..camera import Camera
from ..detect.detections import Detections
from ..model import ArticulatedModel
from ..rotations import (
    matrix_from_quaternion_xyzw,
    matrix_from_rotation_vector,
    matrix_from_rpy,
    quaternion_xyzw_from_matrix,
)
from .synthetic import measure_rings

#: The drawer commands of the default scenario: (time [s], target opening [m]).
DEFAULT_SCHEDULE = ((0.0, 0.0), (3.0, 0.10), (7.0, 0.03), (11.0, 0.12))


@dataclass(frozen=True)
class SimulatedFrame:
    """One frame of the scenario.

    Attributes:
        t: timestamp [s].
        q: (7 + n,) true configuration.
        rings: the measured rings (random order, with 3D).
        names: the marker each ring is (the truth).
        command: drawer target at that time [m].
    """

    t: float
    q: np.ndarray
    rings: Detections
    names: tuple[str, ...]
    command: float

    @property
    def detections(self) -> dict[str, tuple[float, float]]:
        """Marker name -> measured (u, v) [px], as a detector that names its rings would give."""
        return {name: (float(u), float(v)) for name, (u, v) in zip(self.names, self.rings.centres)}


def oblique_view(model: ArticulatedModel, distance: float = 0.75, pitch_deg: float = 30.0) -> np.ndarray:
    """A configuration seen obliquely from above: base ``distance`` [m] ahead, tilted by ``pitch_deg``.

    The camera looks down at the printer's front face: F_o is turned about its x axis (to the right)
    so that its y axis (down) leans towards the camera's z axis, i.e. the camera is above, and
    slightly yawed.
    """
    q = model.initial_guess.copy()
    q[:3] = (0.03, 0.12, distance)
    q[3:7] = quaternion_xyzw_from_matrix(matrix_from_rpy(np.deg2rad([pitch_deg, 12.0, 0.0])))
    return q


def command_at(schedule: tuple[tuple[float, float], ...], t: float) -> float:
    """The drawer target in force at time t [m]."""
    times = [start for start, _ in schedule]
    return schedule[max(int(np.searchsorted(times, t, side="right")) - 1, 0)][1]


def head_sway(t: float) -> pin.SE3:
    """Motion of a standing humanoid's head about its rest pose at time t: millimetres, 0.2 degree."""
    translation = 0.003 * np.array([np.sin(0.7 * t), np.sin(0.5 * t + 1.0), 0.5 * np.sin(0.3 * t)])
    rotation = matrix_from_rotation_vector(np.deg2rad(0.2) * np.array([np.sin(0.6 * t), np.sin(0.4 * t + 2.0), 0.0]))
    return pin.SE3(rotation, translation)


def drawer_trajectory(t: np.ndarray, schedule: tuple[tuple[float, float], ...], tau: float = 0.6) -> np.ndarray:
    """Drawer opening [m] following each command with a first-order lag of time constant ``tau`` [s]."""
    opening = np.zeros_like(t)
    value = schedule[0][1]
    dt = np.diff(t, prepend=t[0])
    targets = np.array([target for _, target in schedule])
    starts = np.array([start for start, _ in schedule])
    for k, (time, step) in enumerate(zip(t, dt)):
        target = targets[np.searchsorted(starts, time, side="right") - 1]
        value += (target - value) * (1.0 - np.exp(-step / tau))
        opening[k] = value
    return opening


def simulate(
    model: ArticulatedModel,
    camera: Camera,
    seconds: float = 15.0,
    fps: float = 30.0,
    noise_px: float = 0.5,
    seed: int = 0,
    schedule: tuple[tuple[float, float], ...] = DEFAULT_SCHEDULE,
    drawer_joint: str = "rack",
    distance_joint: str | None = "drawer_marker_distance",
    distance: float = 0.20,
) -> list[SimulatedFrame]:
    """Frames of the drawer experiment, open loop (the markers of ``model`` must include the printer's).

    The rings are measured with ``noise_px`` [px] of Gaussian noise on each centre coordinate.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(seconds * fps))) / fps
    opening = drawer_trajectory(t, schedule)
    base = oblique_view(model)
    rotation = matrix_from_quaternion_xyzw(base[3:7])
    drawer_index = 7 + model.joint_names.index(drawer_joint)
    frames = []
    for k, time in enumerate(t):
        q = base.copy()
        sway = head_sway(float(time))
        q[:3] += sway.translation
        q[3:7] = quaternion_xyzw_from_matrix(sway.rotation @ rotation)
        q[drawer_index] = opening[k]
        if distance_joint is not None:
            q[7 + model.joint_names.index(distance_joint)] = distance
        rings, names = measure_rings(model, camera, q, rng, centre_noise_px=noise_px)
        frames.append(SimulatedFrame(float(time), q, rings, names, command_at(schedule, float(time))))
    return frames


@dataclass(frozen=True)
class NamedFrame:
    """One frame of named detections with its truth.

    Attributes:
        t: timestamp [s].
        q: (7 + n,) true configuration.
        detections: marker name -> measured (u, v) [px], the markers the camera sees.
    """

    t: float
    q: np.ndarray
    detections: dict[str, tuple[float, float]]


#: The demo's head camera as a view of F_o (:func:`oblique_view` rounded; ``examples/printer.views.yaml``).
HEAD_TARGET = np.array([-0.02928, -0.10702, 0.05458])
HEAD_UP = np.array([0.0, -0.86603, 0.5])
HEAD_FRONT = np.array([0.15588, -0.36680, -0.63532])


def walkaround(
    model: ArticulatedModel,
    camera: Camera,
    frames: int = 300,
    noise_px: float = 0.5,
    seed: int = 0,
    moving_camera: bool = True,
    drawer: tuple[float, float] = (0.0, 0.2),
    distance: float = 0.20,
    fps: float = 30.0,
    azimuth_deg: float = 25.0,
    elevation_deg: float = 15.0,
    pan_deg: float = 0.0,
) -> list[NamedFrame]:
    """A calibration recording of the printer: the camera walks around the demo's head camera.

    Over ``frames`` frames the camera swings +-``azimuth_deg`` in azimuth, +-``elevation_deg`` in
    elevation and 0.65-0.85 m in distance around the head camera's view (or stands at it), turning by up
    to ``pan_deg`` about its own y axis (0.6 of it about x) so that the object crosses the image, while
    the drawer travels over ``drawer`` [m] and back three times; the markers visible by the model's geometry
    (:func:`vvstrack.geometry.marker_visibility`) are measured with ``noise_px`` of Gaussian noise per
    coordinate. ``model`` must be the printer's (joints ``rack`` and, optionally, ``drawer_marker_distance``).
    """
    from ..geometry import grid_views, marker_visibility

    rng = np.random.default_rng(seed)
    rack = 7 + model.joint_names.index("rack")
    recording = []
    for k in range(frames):
        phase = 2 * np.pi * k / frames
        swing = 1.0 if moving_camera else 0.0
        view = grid_views(
            HEAD_TARGET,
            np.array([0.75 + swing * 0.1 * np.sin(3 * phase)]),
            np.array([swing * azimuth_deg * np.sin(phase)]),
            np.array([swing * elevation_deg * np.sin(2 * phase + 0.5)]),
            HEAD_UP,
            HEAD_FRONT,
        )[0]
        q = model.initial_guess.copy()
        q[:7] = view.base_pose()
        if pan_deg:
            turn = matrix_from_rotation_vector(
                np.radians([swing * 0.6 * pan_deg * np.sin(5 * phase + 1.0), swing * pan_deg * np.sin(4 * phase), 0])
            )
            q[:3] = turn @ q[:3]
            q[3:7] = quaternion_xyzw_from_matrix(turn @ matrix_from_quaternion_xyzw(q[3:7]))
        q[rack] = drawer[0] + (drawer[1] - drawer[0]) * 0.5 * (1 - np.cos(3 * phase))
        if "drawer_marker_distance" in model.joint_names:
            q[7 + model.joint_names.index("drawer_marker_distance")] = distance
        seen = marker_visibility(model, camera, q).visible
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        detections = {n: (float(u), float(v)) for n, (u, v), ok in zip(model.marker_names, pixels, seen) if ok}
        recording.append(NamedFrame(k / fps, q, detections))
    return recording
