"""Calibration recordings with known truth (issue 26): the printer seen by a camera swinging around it.

The detections are made with the TRUE camera and the TRUE marker positions; the calibration gets the
user's files (``tests/realism.py``'s convention: truth = file + error). :func:`swing_walkaround` is
:func:`vvstrack.sim.scenario.walkaround` with a wider swing (``swing_deg`` of azimuth about the demo's head
camera's view, half of it in elevation, 0.65-0.85 m), a chosen noise, a true camera and true model apart
from the model whose visibility decides which rings are seen.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.geometry import grid_views
from vvstrack.io.csv_files import DetectionsWriter
from vvstrack.markers_file import write_markers_file
from vvstrack.rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix
from vvstrack.sim.scenario import walkaround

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

    :func:`vvstrack.sim.scenario.walkaround` swinging +-``swing_deg`` in azimuth and +-``swing_deg / 2``
    in elevation, panning by up to ``pan_deg`` (the object crosses the image instead of staying at its
    centre); Gaussian centre noise ``noise_px``.
    """
    recording = walkaround(model, camera, frames, noise_px, seed, moving_camera, drawer, distance, fps,
                           azimuth_deg=swing_deg, elevation_deg=0.5 * swing_deg, pan_deg=pan_deg)  # fmt: skip
    return [Frame(f.t, f.q, f.detections) for f in recording]


def placed(model: vt.ArticulatedModel, positions: dict[str, np.ndarray]) -> vt.ArticulatedModel:
    """``model`` with the named markers at ``positions`` (link frame) [m]."""
    return model.with_markers(
        [replace(m, position=np.asarray(positions.get(m.name, m.position), dtype=float)) for m in model.markers]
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


#: The cabinet rings ``cabinet_case`` marks ``calibrate: true`` (one per link that keeps a fixed ring).
CABINET_CALIBRATED = ("b3", "d1", "k1")
#: The cabinet with ten more rings out of its front plane: six on the (swinging) door, four on the sides.
#: Its walkaround's reported fx one-sigma is 0.041 % (the ten front rings': 0.11 %), short of the 0.033 % that
#: 0.1 % at 3 sigma needs (``bench/calibrate_honesty.py --walkaround --layout wide``).
CABINET_WIDE = Path(__file__).parent / "data" / "cabinet_wide.markers.yaml"


def cabinet_walkaround(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    frames: int = 600,
    swing_deg: float = 35.0,
    noise_px: float = 0.3,
    seed: int = 0,
    fps: float = 30.0,
    pan_deg: float = 14.0,
    distances: tuple[float, float] = (0.6, 1.2),
    elevations_deg: tuple[float, float] = (0.0, 24.0),
    max_view_deg: float = 90.0,
) -> list[Frame]:
    """Named detections of the cabinet ``model`` (the truth) through ``camera`` (the truth): a user walking round it.

    The eye on a sphere about the rings' centre: +-``swing_deg`` of azimuth about the cabinet's up from its
    front (one sweep left and right), elevation over ``elevations_deg`` (0-24), distance over ``distances``
    (0.6-1.2 m: the depth variation that separates the focal lengths from the distances); the camera also
    turning by up to ``pan_deg`` about its own x and y axes and rolling by up to 8 degrees, so that the
    cabinet crosses the image and its rings reach the edges (which the principal point and k1 need). The
    door swings 0.1-0.8 rad and back, the knob turns, the tray slides, the virtual flag stays at 0.4 rad
    (``tests/realism.py``'s joints); Gaussian centre noise ``noise_px``; visibility as
    ``tests/recordings.py``'s (in the image by 20 px, facing the camera), a ring also seen only within
    ``max_view_deg`` of face-on (90: any ring facing the camera).
    """
    from .recordings import visible

    rng = np.random.default_rng(seed)
    body_in_o = np.linalg.inv(model.base_frame)  # the body's pose in F_o
    up, front = body_in_o[:3, :3] @ [0.0, 0.0, 1.0], body_in_o[:3, :3] @ [1.0, 0.0, 0.0]
    at_origin = model.initial_guess.copy()
    at_origin[:7] = (0, 0, 0, 0, 0, 0, 1)
    target = model.marker_positions(at_origin).mean(axis=0)
    recording = []
    for k in range(frames):
        t, phase = k / fps, 2 * np.pi * k / frames
        view = grid_views(
            target,
            np.array([np.mean(distances) + 0.5 * np.ptp(distances) * np.sin(3 * phase + 1.0)]),
            np.array([swing_deg * np.sin(phase)]),
            np.array([np.mean(elevations_deg) + 0.5 * np.ptp(elevations_deg) * np.sin(2 * phase + 0.5)]),
            up,
            front,
        )[0]
        q = model.initial_guess.copy()
        q[:7] = view.base_pose()
        turn = matrix_from_rotation_vector(np.radians([
            0.7 * pan_deg * np.sin(5 * phase + 1.0), pan_deg * np.sin(4 * phase), 8.0 * np.sin(2 * phase + 2.0)
        ]))  # fmt: skip
        q[:3] = turn @ q[:3]
        q[3:7] = quaternion_xyzw_from_matrix(turn @ matrix_from_quaternion_xyzw(q[3:7]))
        q[7:] = (0.45 - 0.35 * np.cos(0.5 * t), 0.5 + 0.6 * t, 0.14 - 0.11 * np.cos(0.8 * t), 0.4)
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, noise_px, (len(model.markers), 2))
        seen = visible(model, camera, q)
        if max_view_deg < 90.0:
            positions = model.marker_positions(q)
            cosine = -np.einsum("ij,ij->i", model.marker_normals(q), positions) / np.linalg.norm(positions, axis=1)
            seen &= cosine > np.cos(np.radians(max_view_deg))
        detections = {n: (float(u), float(v)) for n, (u, v), ok in zip(model.marker_names, pixels, seen) if ok}
        recording.append(Frame(t, q, detections))
    return recording


def cabinet_case(
    folder: Path,
    seed: int,
    frames: int = 600,
    noise_px: float = 0.3,
    track: bool = True,
    markers: Path | None = None,
    max_view_deg: float = 90.0,
) -> dict:
    """Issue 26's must-show on the cabinet: ``vvstrack calibrate --intrinsics`` on a :func:`cabinet_walkaround`.

    The user's camera file is :func:`tests.realism.user_camera` (no ``intrinsics_std``: the documented
    defaults are the prior), the true camera :func:`tests.realism.true_camera` (fx +0.4 %, fy +0.3 %,
    cx +1.5 px, cy -1 px, k1 +0.01). The user's markers file has the rings of :data:`CABINET_CALIBRATED`
    marked ``calibrate: true`` with ``prior_std`` :data:`tests.realism.PLACEMENT_STD`, truly N(0, 1.5 mm) per
    axis off it, the others exact (``position_std: 0``), and the virtual flag angle marked ``calibrate: true``
    (guess 0, truly 0.4 rad). With ``track``, a second recording of the same walk (other noise) is tracked
    (``vvstrack track --detections``) with the calibrated files and with the exact ones (the true camera and
    rings, the flag locked at its true angle; neither declares an uncertainty).

    Returns a dict: ``truth``, ``camera`` (the true and calibrated cameras), ``intrinsics_error`` and
    ``intrinsics_std`` (fx, fy, cx, cy, k1, k2), ``ring_error`` and ``ring_std`` (name -> (3,) [m]),
    ``flag_error``, ``flag_std`` [rad], ``rms`` (``exact``, ``calibrated``: the base's position RMS [m]) and
    ``printed`` (the commands' standard output, a StringIO).

    ``markers``: the cabinet's markers file (default ``tests/data/cabinet.markers.yaml``; e.g.
    :data:`CABINET_WIDE`, rings also on the door's corners and the sides); ``max_view_deg``: that of
    :func:`cabinet_walkaround`.
    """
    from vvstrack.cli import main
    from vvstrack.io import read_estimates

    from .realism import CABINET_MARKERS, PLACEMENT_STD, true_camera, user_camera, write_user_files

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(2600 + seed)
    camera_yaml, exact_yaml = write_user_files(folder, user_camera(), markers or CABINET_MARKERS, position_std=0.0)
    spec = vt.ArticulatedModel.from_markers_file(exact_yaml)
    file_positions = {m.name: m.position for m in spec.markers}
    true_positions = {n: file_positions[n] + (rng.normal(0.0, PLACEMENT_STD, 3) if n in CABINET_CALIBRATED else 0.0)
                      for n in spec.marker_names}  # fmt: skip
    truth = placed(spec, true_positions)
    camera = true_camera(user_camera())
    document = yaml.safe_load(exact_yaml.read_text())
    for item in document["markers"]:
        item["xyz"] = [float(x) for x in true_positions[item["name"]]]
    document["virtual_joints"][0]["value"] = 0.4  # locked at its true angle, as a calibrated file would have it
    exact_yaml.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110))
    document = yaml.safe_load(exact_yaml.read_text())
    document["virtual_joints"][0].pop("value")
    document["virtual_joints"][0]["calibrate"] = True
    for item in document["markers"]:
        item["xyz"] = [float(x) for x in file_positions[item["name"]]]
        if item["name"] in CABINET_CALIBRATED:
            item["calibrate"] = True
            item["prior_std"] = PLACEMENT_STD
    guess_yaml = folder / "guess.markers.yaml"
    guess_yaml.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110))
    exact_camera = folder / "exact.camera.yaml"
    exact_camera.write_text(camera.declared_exact().to_ros_yaml())
    recording = cabinet_walkaround(
        truth, camera, frames=frames, noise_px=noise_px, seed=seed, max_view_deg=max_view_deg
    )
    detections = write_detections(folder / "detections.csv", recording)
    out = folder / "calibration"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["calibrate", "--markers", str(guess_yaml), "--camera", str(camera_yaml), "--detections",
                     str(detections), "--out", str(out), "--intrinsics"])  # fmt: skip
    assert code == 0, printed.getvalue()
    calibrated = vt.Camera.from_file(out / "calibrated.camera.yaml")
    model = vt.ArticulatedModel.from_markers_file(out / "calibrated.markers.yaml")
    given = np.array([calibrated.fx, calibrated.fy, calibrated.cx, calibrated.cy, *calibrated.distortion[:2]])
    true = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion[:2]])
    rings = {m.name: m for m in model.markers}
    result = {
        "truth": truth,
        "camera": (camera, calibrated),
        "intrinsics_error": given - true,
        "intrinsics_std": np.array(calibrated.std_intrinsics[:6], dtype=float),
        "ring_error": {n: rings[n].position - true_positions[n] for n in CABINET_CALIBRATED},
        "ring_std": {n: np.array(rings[n].std, dtype=float) for n in CABINET_CALIBRATED},
        "flag_error": model.locked_joints["flag_angle"] - 0.4,
        "flag_std": float(next(j for j in yaml.safe_load((out / "calibrated.markers.yaml").read_text())
                               ["virtual_joints"] if j["name"] == "flag_angle")["std"]),
        "rms": {},
        "printed": printed,
    }  # fmt: skip
    if track:
        other = cabinet_walkaround(
            truth, camera, frames=frames, noise_px=noise_px, seed=seed + 500, max_view_deg=max_view_deg
        )
        tracked = write_detections(folder / "other.csv", other)
        true_base = np.array([frame.q[:3] for frame in other])
        runs = {"exact": (exact_yaml, exact_camera),
                "calibrated": (out / "calibrated.markers.yaml", out / "calibrated.camera.yaml")}  # fmt: skip
        for name, (markers_file, camera_file) in runs.items():
            with contextlib.redirect_stdout(printed):
                code = main(["track", "--markers", str(markers_file), "--camera", str(camera_file), "--detections",
                             str(tracked), "--out", str(folder / name)])  # fmt: skip
            assert code == 0, printed.getvalue()
            table = read_estimates(folder / name / "estimates.csv")
            position = np.column_stack([table["x"], table["y"], table["z"]])
            ok = np.all(np.isfinite(position), axis=1)
            assert ok.mean() > 0.9, (name, ok.mean())
            result["rms"][name] = float(np.sqrt(np.mean(np.sum((position[ok] - true_base[ok]) ** 2, axis=1))))
    return result
