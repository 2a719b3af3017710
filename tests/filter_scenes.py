"""Recordings for the filter and the smoother (issue 30): the test cabinet moving smoothly, with its true velocity.

The cabinet (``tests/data/cabinet.*``: a hinged door, a knob on it, a tray (drawer) on a slide, a
virtual flag) is seen by the paper's Xtion, both files declared exact (the recordings are made with
them). Every motion is a sum of slow sinusoids, so its accelerations are known: :data:`SMOOTH_LIMITS`
states them for the estimator's ``acceleration_limits``. The truth's velocity (F_c: the origin's
velocity and F_o's angular velocity; the joints' rates) is the trajectory's derivative (central
differences of the analytic trajectory, step 1e-5 s: exact to about 1e-9).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import vvstrack as vt
from vvstrack.rotations import (
    matrix_from_quaternion_xyzw,
    matrix_from_rotation_vector,
    quaternion_xyzw_from_matrix,
    rotation_vector_from_matrix,
)

from .realism import user_camera
from .recordings import FRONT, visible

CABINET = Path(__file__).parent / "data" / "cabinet.markers.yaml"
FPS = 30.0
#: Acceleration limits of :func:`smooth_motion` (base linear [m/s^2], angular [rad/s^2]) and per joint:
#: the recording's true largest accelerations per tangent component (base in F_o), from the analytic
#: trajectory (the flag does not move: 0.001).
SMOOTH_LIMITS = (0.0072, 0.0098)
SMOOTH_JOINT_LIMITS = {"hinge": 0.0525, "knob_turn": 0.0175, "tray": 0.0268, "flag_angle": 0.001}


@dataclass(frozen=True)
class Scene:
    """A recording: times (N,), true configurations (N, 7 + n), true velocities (N, 6 + n) in F_c, detections."""

    t: np.ndarray
    q: np.ndarray
    velocity: np.ndarray
    detections: list[dict[str, tuple[float, float]]]


def cabinet() -> tuple[vt.ArticulatedModel, vt.Camera]:
    """The cabinet and the camera, both declared exact."""
    model = vt.ArticulatedModel.from_markers_file(CABINET).declared_exact()
    return model, user_camera().declared_exact()


def smooth_motion(model: vt.ArticulatedModel) -> Callable[[float], np.ndarray]:
    """q(t): the cabinet 0.9 m ahead swaying by a centimetre and a few degrees, the door, knob and tray moving."""
    body_in_base = np.linalg.inv(model.base_frame)[:3, :3]

    def q_of(t: float) -> np.ndarray:
        s = np.sin
        tilt = matrix_from_rotation_vector(
            [-0.35 + 0.03 * s(0.4 * t) + 0.002 * s(1.6 * t), 0.25 + 0.02 * s(0.3 * t + 1) + 0.002 * s(1.9 * t), 0.0]
        )
        q = model.initial_guess.copy()
        q[:3] = (
            -0.05 + 0.012 * s(0.5 * t) + 0.001 * s(1.7 * t + 0.4),
            0.02 + 0.008 * s(0.6 * t) + 0.001 * s(1.5 * t),
            0.9 + 0.03 * s(0.35 * t) + 0.001 * s(1.8 * t + 2.0),
        )
        q[3:7] = quaternion_xyzw_from_matrix(tilt @ FRONT @ np.linalg.inv(body_in_base))
        q[7:] = (
            0.3 + 0.3 * s(0.3 * t) + 0.01 * s(1.6 * t),
            2.0 + 0.5 * t + 0.1 * s(0.3 * t) + 0.003 * s(1.7 * t),
            0.15 + 0.1 * s(0.4 * t) + 0.005 * s(1.5 * t + 1.0),
            0.4,
        )
        return q

    return q_of


def constant_velocity(model: vt.ArticulatedModel) -> Callable[[float], np.ndarray]:
    """q(t): the cabinet still, the door opening at 0.12 rad/s, the knob at 0.5 rad/s, the tray at 2 cm/s."""
    body_in_base = np.linalg.inv(model.base_frame)[:3, :3]

    def q_of(t: float) -> np.ndarray:
        q = model.initial_guess.copy()
        q[:3] = (-0.05, 0.02, 0.9)
        q[3:7] = quaternion_xyzw_from_matrix(
            matrix_from_rotation_vector([-0.35, 0.25, 0.0]) @ FRONT @ np.linalg.inv(body_in_base)
        )
        q[7:] = (-0.5 + 0.12 * t, 1.0 + 0.5 * t, 0.03 + 0.02 * t, 0.4)
        return q

    return q_of


def velocity_camera(q_of: Callable[[float], np.ndarray], t: float, h: float = 1e-5) -> np.ndarray:
    """(6 + n,) true velocity at ``t``: origin's [m/s] and angular [rad/s] in F_c, then the joints' rates."""
    a, b = q_of(t - h), q_of(t + h)
    Ra, Rb = (matrix_from_quaternion_xyzw(q[3:7]) for q in (a, b))
    dR = Rb @ Ra.T  # the rotation over 2 h, in F_c
    w = rotation_vector_from_matrix(dR) / (2 * h)
    return np.concatenate([(b[:3] - a[:3]) / (2 * h), w, (b[7:] - a[7:]) / (2 * h)])


def record(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    q_of: Callable[[float], np.ndarray],
    seconds: float = 20.0,
    noise_px: float = 0.5,
    seed: int = 0,
    gap: tuple[int, int] | None = None,
    bump: int | None = None,
) -> Scene:
    """Named detections with Gaussian centre noise [px]; ``gap`` (first, end) frames without markers;
    ``bump``: from this frame on the object is displaced by 10 cm and turned by 15 degrees."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * FPS))
    ts, qs, vs, frames = [], [], [], []
    shift = 0.1 * np.array([-0.6, 0.5, 0.6]) / np.linalg.norm([-0.6, 0.5, 0.6])  # 10 cm
    turn = matrix_from_rotation_vector(np.radians(15.0) * np.array([0.0, -0.6, 0.8]))  # about F_o's origin
    for k in range(n):
        t = k / FPS
        q = q_of(t)
        v = velocity_camera(q_of, t)
        if bump is not None and k >= bump:
            R = matrix_from_quaternion_xyzw(q[3:7])
            q = q.copy()
            q[:3] = q[:3] + shift
            q[3:7] = quaternion_xyzw_from_matrix(turn @ R)
            v = v.copy()
            v[3:6] = turn @ v[3:6]
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        seen = visible(model, camera, q)
        if gap is not None and gap[0] <= k < gap[1]:
            seen[:] = False
        frames.append({m: (float(u), float(w)) for m, (u, w), s in zip(model.marker_names, pixels, seen) if s})
        ts.append(t)
        qs.append(q)
        vs.append(v)
    return Scene(np.array(ts), np.array(qs), np.array(vs), frames)


def run(estimator: vt.Estimator, scene: Scene) -> list[vt.State]:
    """The estimator over a scene, one state per frame (smooth mode: the smoothed states)."""
    states = [estimator.update(detections, t) for t, detections in zip(scene.t, scene.detections)]
    return estimator.smooth() if estimator.mode == "smooth" else states


def errors(model: vt.ArticulatedModel, states: list[vt.State], scene: Scene) -> dict[str, np.ndarray]:
    """Per frame (N,) estimate - truth: x, y, z [m], rx, ry, rz [rad] in F_c, each joint; NaN without estimate."""
    names = ("x", "y", "z", "rx", "ry", "rz", *model.joint_names)
    out = {name: np.full(len(states), np.nan) for name in names}
    for k, (state, truth) in enumerate(zip(states, scene.q)):
        if not state.status.has_estimate:
            continue
        R_est = matrix_from_quaternion_xyzw(state.q[3:7])
        R_true = matrix_from_quaternion_xyzw(truth[3:7])
        r = rotation_vector_from_matrix(R_est @ R_true.T)  # in F_c, as pose_covariance_camera
        d = model.difference(truth, state.q)[6:]
        for name, value in zip(names, [*(state.q[:3] - truth[:3]), *r, *d]):
            out[name][k] = value
    return out


def velocity_errors(model: vt.ArticulatedModel, states: list[vt.State], scene: Scene) -> dict[str, np.ndarray]:
    """Per frame (N,) velocity estimate - truth of vx..wz (F_c) and v_<joint>; NaN without a velocity estimate."""
    names = ("vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{j}" for j in model.joint_names))
    out = {name: np.full(len(states), np.nan) for name in names}
    for k, (state, truth) in enumerate(zip(states, scene.velocity)):
        if not state.status.has_estimate or state.velocity_camera is None:
            continue
        estimate = np.concatenate([state.velocity_camera, state.velocity[6:]])
        for name, value in zip(names, estimate - truth):
            out[name][k] = value
    return out


def standard_deviations(model: vt.ArticulatedModel, states: list[vt.State]) -> dict[str, np.ndarray]:
    """Per frame (N,) one-sigma of every component of :func:`errors` and :func:`velocity_errors` (NaN: none)."""
    out: dict[str, list[float]] = {}
    for state in states:
        values: dict[str, float] = {}
        if state.status.has_estimate:
            values.update(state.standard_deviations)
            values.update(state.velocity_standard_deviations or {})
        for name in (
            "x", "y", "z", "rx", "ry", "rz", *model.joint_names,
            "vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{j}" for j in model.joint_names),
        ):  # fmt: skip
            out.setdefault(name, []).append(values.get(name, np.nan))
    return {name: np.array(values) for name, values in out.items()}
