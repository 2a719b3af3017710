"""Recordings of the test cabinet where the user's files are not the truth (issue 26), for ``bench/honesty.py``.

The detections are simulated with the TRUE camera and the TRUE marker positions; the tracker is handed
the USER's files. Sign convention: **truth = user's file + error**. The camera's error is that of a good
checkerboard calibration (:data:`CAMERA_ERROR`: the true fx is 0.4 % above the file's, fy 0.3 %, cx 1.5 px
right, cy 1 px up, k1 0.01 above the file's zero); the markers' error that of rings placed by hand: each
marker's true position is the file's plus N(0, ``std``) per axis of its link frame, drawn per recording.

The motion (:func:`handheld_trajectory`) is the cabinet of ``tests/recordings.py`` seen by a hand-held
camera that sways by several centimetres and degrees, the door swinging open and back, the knob
turning, the tray sliding in and out, the virtual flag at a constant unknown angle.

The user's files can declare their uncertainty (the estimator's keys of issue 26): the camera file's
``intrinsics_std`` (OpenCV's stdDeviationsIntrinsics order, ``0`` = exact), the markers file's
``defaults: {position_std: m}``. :func:`write_user_files` writes them only when asked, so the files
also suit readers that do not know these keys.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.rotations import matrix_from_rotation_vector, quaternion_xyzw_from_matrix

from .recordings import FRONT, Frame, visible

HERE = Path(__file__).parent
CABINET_MARKERS = HERE / "data" / "cabinet.markers.yaml"

#: truth - file, on the camera: relative on the focal lengths, [px] on the principal point, k1.
CAMERA_ERROR = {"fx": 0.004, "fy": 0.003, "cx": 1.5, "cy": -1.0, "k1": 0.01}
#: One-sigma of a hand-placed ring's position, per axis of its link frame [m].
PLACEMENT_STD = 0.0015


def user_camera() -> vt.Camera:
    """The camera file the user has: the paper's Xtion (640 x 480, fx = fy = 570.3422, no distortion)."""
    return vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))


def true_camera(camera: vt.Camera, scale: float = 1.0) -> vt.Camera:
    """The camera as it is: ``camera`` plus ``scale`` times :data:`CAMERA_ERROR` (plumb_bob)."""
    e = {key: scale * value for key, value in CAMERA_ERROR.items()}
    k = np.zeros(5)
    k[: len(camera.distortion)] = camera.distortion
    k[0] += e["k1"]
    return replace(
        camera,
        fx=camera.fx * (1.0 + e["fx"]),
        fy=camera.fy * (1.0 + e["fy"]),
        cx=camera.cx + e["cx"],
        cy=camera.cy + e["cy"],
        distortion_model="plumb_bob",
        distortion=tuple(float(c) for c in k),
    )


def calibration_std(camera: vt.Camera) -> list[float]:
    """The intrinsics_std a good calibration of ``camera`` reports (OpenCV's order, fx..k3).

    The estimator's documented defaults: 0.5 % of the focal lengths, 2 px on cx and cy, 0.01 on k1 and
    k2 (so :data:`CAMERA_ERROR` is 0.8, 0.6, 0.75, 0.5 and 1 sigma on fx, fy, cx, cy, k1).
    """
    return [0.005 * camera.fx, 0.005 * camera.fy, 2.0, 2.0, 0.01, 0.01, 0.0, 0.0, 0.0]


def placed_model(path: str | Path, std: float, rng: np.random.Generator) -> vt.ArticulatedModel:
    """The model of the markers file ``path`` with every marker moved by N(0, ``std``) per link axis [m]."""
    model = vt.ArticulatedModel.from_markers_file(path)
    return model.with_markers([replace(m, position=m.position + rng.normal(0.0, std, 3)) for m in model.markers])


def handheld_trajectory(model: vt.ArticulatedModel, frames: int = 360, fps: float = 30.0) -> list[np.ndarray]:
    """True configurations (7 + n,): the cabinet 0.8-1.0 m ahead, a hand-held camera's sway, joints moving.

    The base moves by up to 6 cm sideways, 4 cm vertically, 10 cm in depth and turns by up to 0.1 rad
    about each axis (periods 7-16 s); the door swings 0.1-0.8 rad and back, the knob turns 0.6 rad/s,
    the tray slides 0.03-0.25 m, the virtual flag stays at 0.4 rad.
    """
    body_in_base = np.linalg.inv(model.base_frame)[:3, :3]
    truth = []
    for k in range(frames):
        t = k / fps
        sway = [-0.35 + 0.1 * np.sin(0.9 * t + 0.3), 0.25 + 0.1 * np.sin(0.6 * t), 0.06 * np.sin(1.1 * t + 1.0)]
        q = model.initial_guess.copy()
        q[:3] = (-0.12 + 0.06 * np.sin(0.7 * t), 0.02 + 0.04 * np.sin(0.5 * t + 1.0), 0.9 + 0.1 * np.sin(0.4 * t))
        q[3:7] = quaternion_xyzw_from_matrix(matrix_from_rotation_vector(sway) @ FRONT @ np.linalg.inv(body_in_base))
        q[7:] = (0.45 - 0.35 * np.cos(0.5 * t), 0.5 + 0.6 * t, 0.14 - 0.11 * np.cos(0.8 * t), 0.4)
        truth.append(q)
    return truth


def record(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    trajectory: list[np.ndarray],
    noise_px: float,
    rng: np.random.Generator,
    fps: float = 30.0,
) -> list[Frame]:
    """Named detections of ``model`` through ``camera`` (the truth) with Gaussian centre noise [px]."""
    recording = []
    for k, q in enumerate(trajectory):
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        seen = visible(model, camera, q)
        named = {name: (float(u), float(v)) for name, (u, v), s in zip(model.marker_names, pixels, seen) if s}
        recording.append(Frame(k / fps, q, named))
    return recording


def write_user_files(
    folder: Path,
    camera: vt.Camera,
    markers: str | Path = CABINET_MARKERS,
    intrinsics_std: float | list[float] | None = None,
    position_std: float | None = None,
) -> tuple[Path, Path]:
    """The user's camera file and markers file in ``folder``; the uncertainty keys only where not None.

    Returns:
        (camera YAML, markers YAML) paths; the markers file names its URDF by absolute path.
    """
    folder.mkdir(parents=True, exist_ok=True)
    camera_yaml = folder / "camera.yaml"
    text = camera.to_ros_yaml()
    if intrinsics_std is not None:
        values = np.atleast_1d(np.asarray(intrinsics_std, dtype=float))
        written = (
            repr(float(values[0])) if np.ndim(intrinsics_std) == 0 else f"[{', '.join(map(repr, values.tolist()))}]"
        )
        text += f"intrinsics_std: {written}\n"
    camera_yaml.write_text(text)
    markers = Path(markers)
    document = yaml.safe_load(markers.read_text())
    document["urdf"] = str((markers.parent / document["urdf"]).resolve())
    if position_std is not None:
        document["defaults"] = {**(document.get("defaults") or {}), "position_std": float(position_std)}
    markers_yaml = folder / "object.markers.yaml"
    markers_yaml.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110))
    return camera_yaml, markers_yaml
