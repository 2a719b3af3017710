"""Calibration recordings with known truth (issue 26): the printer seen by a camera swinging around it.

The detections are made with the TRUE camera and the TRUE marker positions; the calibration gets the
user's files (``tests/realism.py``'s convention: truth = file + error). :func:`swing_walkaround` is
:func:`vvstrack.sim.scenario.walkaround` with a wider swing (``swing_deg`` of azimuth about the demo's head
camera's view, half of it in elevation, 0.65-0.85 m), a chosen noise, a true camera and true model apart
from the model whose visibility decides which rings are seen.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.geometry import grid_views, marker_visibility
from vvstrack.io.csv_files import DetectionsWriter
from vvstrack.markers_file import write_markers_file
from vvstrack.rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix
from vvstrack.sim.scenario import HEAD_FRONT, HEAD_TARGET, HEAD_UP

from .recordings import Frame


def swing_walkaround(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    frames: int = 600,
    swing_deg: float = 35.0,
    noise_px: float = 0.3,
    seed: int = 0,
    moving_camera: bool = True,
    drawer: tuple[float, float] = (0.0, 0.2),
    distance: float = 0.20,
    fps: float = 30.0,
    pan_deg: float = 12.0,
) -> list[Frame]:
    """Named detections of the printer ``model`` (the truth) through ``camera`` (the truth).

    The camera swings +-``swing_deg`` in azimuth, +-``swing_deg / 2`` in elevation and 0.65-0.85 m in
    distance around the head camera's view (or stands at it), while the drawer travels over ``drawer``
    and back three times, the camera also turning by up to ``pan_deg`` about its own x and y axes (so
    the object crosses the image instead of staying at its centre); Gaussian centre noise ``noise_px``.
    """
    rng = np.random.default_rng(seed)
    rack = 7 + model.joint_names.index("rack")
    recording = []
    for k in range(frames):
        phase = 2 * np.pi * k / frames
        swing = 1.0 if moving_camera else 0.0
        view = grid_views(
            HEAD_TARGET,
            np.array([0.75 + swing * 0.1 * np.sin(3 * phase)]),
            np.array([swing * swing_deg * np.sin(phase)]),
            np.array([swing * 0.5 * swing_deg * np.sin(2 * phase + 0.5)]),
            HEAD_UP,
            HEAD_FRONT,
        )[0]
        q = model.initial_guess.copy()
        q[:7] = view.base_pose()
        turn = matrix_from_rotation_vector(
            np.radians([swing * 0.6 * pan_deg * np.sin(5 * phase + 1.0), swing * pan_deg * np.sin(4 * phase), 0.0])
        )
        q[:3] = turn @ q[:3]
        q[3:7] = quaternion_xyzw_from_matrix(turn @ matrix_from_quaternion_xyzw(q[3:7]))
        q[rack] = drawer[0] + (drawer[1] - drawer[0]) * 0.5 * (1 - np.cos(3 * phase))
        if "drawer_marker_distance" in model.joint_names:
            q[7 + model.joint_names.index("drawer_marker_distance")] = distance
        seen = marker_visibility(model, camera, q).visible
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        detections = {n: (float(u), float(v)) for n, (u, v), ok in zip(model.marker_names, pixels, seen) if ok}
        recording.append(Frame(k / fps, q, detections))
    return recording


def placed(model: vt.ArticulatedModel, positions: dict[str, np.ndarray]) -> vt.ArticulatedModel:
    """``model`` with the named markers at ``positions`` (link frame) [m]."""
    markers = [replace(m, position=np.asarray(positions.get(m.name, m.position), dtype=float)) for m in model.markers]
    return vt.ArticulatedModel(
        model.urdf_path,
        markers,
        base_frame=model.base_frame,
        virtual_joints=model.virtual_joints,
        initial_guess=model.initial_guess,
        package_paths=model.package_paths,
        source=model.source if hasattr(model, "source") else None,
    )


def user_markers(
    folder: Path,
    source: Path,
    positions: dict[str, list[float]],
    calibrate: dict[str, list[float]],
    distance: bool = True,
    position_std: float | None = None,
    name: str = "guess.markers.yaml",
) -> Path:
    """The user's markers file: ``source`` with markers at ``positions`` (the others as in ``source``), those of
    ``calibrate`` at their guess with ``calibrate: true``, the drawer-ring distance calibrated when
    ``distance``, ``defaults.position_std`` when given."""
    data = yaml.safe_load(source.read_text())
    for item in data["markers"]:
        if item["name"] in positions:
            item["xyz"] = [float(x) for x in positions[item["name"]]]
        if item["name"] in calibrate:
            item["xyz"] = [float(x) for x in calibrate[item["name"]]]
            item["calibrate"] = True
    data["virtual_joints"][0]["calibrate"] = distance
    if position_std is not None:
        data["defaults"] = {**(data.get("defaults") or {}), "position_std": float(position_std)}
    path = folder / name
    write_markers_file(data, source, path)
    return path


def write_detections(path: Path, recording: list[Frame]) -> Path:
    with DetectionsWriter(path) as writer:
        for frame in recording:
            writer.write(frame.t, [(name, *uv) for name, uv in frame.detections.items()])
    return path


def glued_case(
    folder: Path, seed: int, frames: int = 240, glued_m: float = 0.005, rings: tuple[str, ...] = ("b3", "d1")
) -> tuple[np.ndarray, np.ndarray]:
    """Two rings glued ``glued_m`` off (``bench/calibrate_honesty.py``): their errors and one-sigmas (6,) [m].

    The cabinet of ``tests/realism.py`` seen by its hand-held camera (0.3 px): every ring placed by hand
    (N(0, 1.5 mm) per axis; the user's markers file declares ``position_std: 0.0015``), the true camera off
    the user's file by :data:`tests.realism.CAMERA_ERROR` (the file gives no ``intrinsics_std``: the
    documented defaults); ``rings`` marked ``calibrate: true`` at their true place + ``glued_m`` in a random
    direction.
    """
    from vvstrack.calibrate import run_calibrate

    from .realism import (
        PLACEMENT_STD,
        handheld_trajectory,
        placed_model,
        record,
        true_camera,
        user_camera,
        write_user_files,
    )

    rng = np.random.default_rng(1000 + seed)
    camera_yaml, markers_yaml = write_user_files(folder, user_camera(), position_std=PLACEMENT_STD)
    truth = placed_model(markers_yaml, PLACEMENT_STD, rng)
    recording = record(truth, true_camera(user_camera()), handheld_trajectory(truth, frames), 0.3, rng)
    document = yaml.safe_load(markers_yaml.read_text())
    true_positions = {m.name: m.position for m in truth.markers}
    for item in document["markers"]:
        if item["name"] in rings:
            direction = rng.normal(size=3)
            item["xyz"] = (true_positions[item["name"]] + glued_m * direction / np.linalg.norm(direction)).tolist()
            item["calibrate"] = True
    markers_yaml.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110))
    result = run_calibrate(markers_yaml, vt.Camera.from_file(camera_yaml),
                           [(f.t, dict(f.detections)) for f in recording], folder)  # fmt: skip
    errors = np.concatenate([result.positions[n] - true_positions[n] for n in rings])
    stds = np.concatenate([result.position_std[n] for n in rings])
    return errors, stds
