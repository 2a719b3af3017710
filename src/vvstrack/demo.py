"""The embedded default: the paper's drawer experiment (Sect. V), simulated in MuJoCo, closed loop.

Each frame (30 Hz): the head camera renders the scene -> the ring detector -> naming -> the estimator in
converged mode (the Tracker) and the paper's law from the paper's q0 and gains on the same named rings
-> the SVD baseline on the rings' own 3D -> the controller (eq. 8), which moves the hand on the
converged estimate, never on the simulator's truth, once it has converged. ``render=False`` runs the
same loop on simulated ring measurements (projected circles with edge noise, occlusions by ray casting)
without OpenGL.

Writes in ``out``: ``estimates.csv`` (converged mode), ``estimates-paper.csv``, ``estimates-svd.csv``,
``truth.csv``, ``detections.csv``, the figures ``fig3..fig7*.png``, ``overlay.png`` (a strip of frames
with the model reprojected) and prints a summary table.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from .camera import Camera
from .data import load_printer
from .estimate import Estimator, RigidBaseline, State
from .estimate.rigid import RigidEstimate
from .io.csv_files import DetectionsWriter, EstimatesWriter, read_estimates, read_table
from .io.progress import Progress
from .model import ArticulatedModel
from .rotations import angle_between, matrix_from_quaternion_xyzw
from .sim.controller import DrawerController
from .sim.scenario import DEFAULT_SCHEDULE, command_at, head_sway, oblique_view
from .sim.scene import DrawerScene, Hand, ensure_gl
from .sim.sensor import SensorModel, frames_source, largest_motion_px
from .sim.synthetic import measure_rings
from .status import Status
from .track import Tracker, TrackResult

if TYPE_CHECKING:
    from .detect.detections import Detections

FPS = 30.0
FEEDFORWARD = True  # the paper's law in full: eq. 5 with its anticipatory term A+ s*'
DISTANCE = 0.20  # the physical distance of the two drawer rings [m]
DRAWER_JOINT = "rack"
DISTANCE_JOINT = "drawer_marker_distance"
#: the camera the rendered demo sees through by default
REALISTIC = SensorModel()


def printer_hand() -> Hand:
    """The grasp of the printer's drawer: the handle bar on the ``rack`` link, 2 mm of play each side."""
    return Hand(link=DRAWER_JOINT, handle_xyz=(0.1905, 0.0, 0.0), axis=(1.0, 0.0, 0.0), backlash=0.002)


def _svd_state(t: float, fit: RigidEstimate | None, used: list[str], baseline: RigidBaseline) -> State:
    """The SVD baseline's estimate as a State.

    Pose from the fit, joints read off their markers, each virtual prismatic joint as the distance of
    its two markers.
    """
    model = baseline.model
    nv = model.nv
    unknown = np.full((nv, nv), np.nan)
    if fit is None:
        return State(
            t, Status.LOST, model.initial_guess.copy(), math.nan, math.nan, unknown, joint_names=model.joint_names
        )
    q = model.initial_guess.copy()
    q[:3] = fit.position
    q[3:7] = fit.quaternion_xyzw
    values = dict(fit.joints)
    virtual = [j.name for j in model.virtual_joints if j.type == "prismatic"]
    for name, pair in zip(virtual, baseline.distance_pairs):  # the default pairs, one per virtual prismatic joint
        values[name] = fit.distances.get(tuple(pair), math.nan)
    for i, name in enumerate(model.joint_names):
        q[7 + i] = values.get(name, math.nan)
    residuals = {name: (math.nan, math.nan) for name in used}
    return State(t, Status.OK, q, math.nan, math.nan, unknown, residuals, joint_names=model.joint_names)


def _rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else math.nan


def _errors(states: list[State], truths: list[np.ndarray], model: ArticulatedModel, after: float) -> dict[str, float]:
    drawer = 7 + model.joint_names.index(DRAWER_JOINT)
    distance = 7 + model.joint_names.index(DISTANCE_JOINT)
    position, angle, opening, gap = [], [], [], []
    for state, q in zip(states, truths):
        if not state.status.has_estimate or state.t < after:
            continue
        position.append(float(np.linalg.norm(state.q[:3] - q[:3])))
        angle.append(angle_between(matrix_from_quaternion_xyzw(q[3:7]), matrix_from_quaternion_xyzw(state.q[3:7])))
        if math.isfinite(state.q[drawer]):
            opening.append(state.q[drawer] - q[drawer])
        if math.isfinite(state.q[distance]):
            gap.append(state.q[distance] - DISTANCE)
    return {
        "position_mm": 1e3 * _rms(position),
        "angle_deg": math.degrees(_rms(angle)),
        "drawer_mm": 1e3 * _rms(opening),
        "distance_mm": 1e3 * _rms(gap),
        "frames": float(len(position)),
    }


def convergence_time(states: list[State], threshold_px: float = 1.0) -> float:
    """Time from the first frame to the first estimate whose RMS error is below ``threshold_px`` [s]."""
    for state in states:
        if state.status.has_estimate and state.error_px < threshold_px:
            return state.t - states[0].t
    return math.inf


def _simulated_rings(
    scene: DrawerScene, model: ArticulatedModel, camera: Camera, q: np.ndarray, rng: np.random.Generator
) -> Detections:
    """Rings as the detector would measure them: in the image, facing the camera, not hidden in the scene."""
    positions = model.marker_positions(q)
    detections, _ = measure_rings(
        model, camera, q, rng, hidden=lambda i: scene.hides(model.marker_names[i], positions[i])
    )
    return detections


def run_demo(
    out: Path,
    seconds: float = 15.0,
    *,
    render: bool = True,
    stream: TextIO | None = None,
    progress: TextIO | None = None,
    schedule: tuple[tuple[float, float], ...] = DEFAULT_SCHEDULE,
    seed: int = 0,
    sensor: SensorModel | None = REALISTIC,
) -> dict[str, dict[str, float]]:
    """Run the experiment, write the files and figures, print the summary; returns the summary.

    ``sensor``: the camera's optics and sensor the rendered frames go through (default: a real
    camera's noise, vignetting, defocus and motion blur, :class:`vvstrack.sim.sensor.SensorModel`);
    None renders the bare MuJoCo frames (``vvstrack demo --clean``).

    Raises:
        VvstrackError: rendering asked for but no OpenGL library available.
    """
    if render:
        ensure_gl()
    model, camera = load_printer(exact=True)  # the simulation places the rings and renders with these files
    out.mkdir(parents=True, exist_ok=True)
    scene = DrawerScene(model, camera, oblique_view(model), printer_hand(), virtual_values={DISTANCE_JOINT: DISTANCE},
                        render=render)  # fmt: skip
    tracker = Tracker(model, camera, estimator=Estimator(model, camera, pixel_sigma=0.1 if render else 0.05))
    # the paper's law (eq. 5 with its feed-forward term, eq. 6) from the paper's q0, with its gains
    paper = Estimator(model, camera, mode="paper", startup=False, feedforward=FEEDFORWARD, pixel_sigma=0.1)
    baseline = RigidBaseline(model)
    controller = DrawerController()
    rng = np.random.default_rng(seed)
    frames = int(round(seconds * FPS))
    strip = None
    if render:
        from .io.overlay import Overlay, OverlayStrip

        strip = OverlayStrip(Overlay(model, camera), frames)
    timing = {"render": 0.0, "paper": 0.0, "svd": 0.0, "physics": 0.0}
    states: dict[str, list[State]] = {"converge": [], "paper": [], "svd": []}
    truths: list[np.ndarray] = []
    commands: list[float] = []
    control_from = math.inf
    settled = 0
    bar = Progress(frames, progress)
    drawer = 7 + model.joint_names.index(DRAWER_JOINT)
    dt = 1.0 / FPS
    previous_state, previous_pixels = None, None  # the last frame's, for the motion blur
    with (
        EstimatesWriter(out / "estimates.csv", model.joint_names) as converge_file,
        EstimatesWriter(out / "estimates-paper.csv", model.joint_names) as paper_file,
        EstimatesWriter(out / "estimates-svd.csv", model.joint_names) as svd_file,
        DetectionsWriter(out / "detections.csv", TrackResult.DETECTION_COLUMNS) as detections_file,
        (out / "truth.csv").open("w", newline="") as truth_handle,
    ):
        truth_csv = csv.writer(truth_handle)
        truth_csv.writerow(["t", "x", "y", "z", "qx", "qy", "qz", "qw", *model.joint_names, "command", "hand"])
        for k in range(frames):
            t = k * dt
            scene.set_head(scene.T_w_c_rest * head_sway(t))
            scene.forward()
            q_true = scene.truth()
            start = time.perf_counter()
            if render:
                pixels = scene.image_points()  # everything that moves: the rings, the links, the hand
                motion = largest_motion_px(pixels, previous_pixels)
                image = scene.capture(sensor, rng, previous_state, motion, dt)
                previous_state, previous_pixels = scene.motion_state(), pixels
                timing["render"] += time.perf_counter() - start
                result = tracker.process(image, t)
            else:
                result = tracker.process_detections(_simulated_rings(scene, model, camera, q_true, rng), t)
            state, rings, names = result.state, result.detections, result.names
            named = result.named()
            start = time.perf_counter()
            paper_state = paper.update(named, t)
            timing["paper"] += time.perf_counter() - start
            start = time.perf_counter()
            points = {n: p for n, p in zip(names, rings.positions[:, 0]) if n is not None} if len(rings) else {}
            svd_state = _svd_state(t, baseline.fit(points) if len(points) >= 3 else None, list(points), baseline)
            timing["svd"] += time.perf_counter() - start
            # control on the converged estimate, once it has converged
            converged = state.status.has_estimate and state.error_px < 1.0
            settled = settled + 1 if converged else 0
            if settled >= 15 and not math.isfinite(control_from):
                control_from = t
            target = command_at(schedule, t)
            opening = float(state.q[drawer]) if state.status.has_estimate else None
            velocity = controller.update(opening, target, dt) if math.isfinite(control_from) else 0.0
            start = time.perf_counter()
            scene.step(velocity, dt)
            timing["physics"] += time.perf_counter() - start
            # files
            for sink, s, key in ((converge_file, state, "converge"), (paper_file, paper_state, "paper"),
                                 (svd_file, svd_state, "svd")):  # fmt: skip
                sink.write(s)
                states[key].append(s)
            if len(rings):
                detections_file.write(t, *result.detection_rows())
            truth_csv.writerow([repr(t), *(repr(float(x)) for x in q_true), repr(target), repr(scene.hand_offset)])
            truths.append(q_true)
            commands.append(target)
            if strip is not None:
                strip.add(k, image, state, rings, names)
            bar.update(k + 1, f"t={t:5.2f}s {state.status}")
    scene.close()
    if strip is not None:
        strip.write(out / "overlay.png")
    summary = _summary(states, truths, commands, schedule, control_from, timing, tracker, frames, model)
    from .report import write_figures

    series = {
        "VVS converged": read_estimates(out / "estimates.csv"),
        "VVS paper law": read_estimates(out / "estimates-paper.csv"),
        "SVD baseline": read_estimates(out / "estimates-svd.csv"),
    }
    write_figures(series, out, read_table(out / "truth.csv", ["t", "x", "y", "z", "qx", "qy", "qz", "qw"]))
    if stream is not None:
        _print_summary(summary, stream, out, seconds, frames_source(render, sensor), control_from, render)
    return summary


def _summary(
    states: dict[str, list[State]],
    truths: list[np.ndarray],
    commands: list[float],
    schedule: tuple[tuple[float, float], ...],
    control_from: float,
    timing: dict[str, float],
    tracker: Tracker,
    frames: int,
    model: ArticulatedModel,
) -> dict[str, dict[str, float]]:
    summary: dict[str, dict[str, float]] = {}
    for key, series in states.items():
        converged_at = convergence_time(series) if key != "svd" else 0.0
        after = max(converged_at, 1.0) if math.isfinite(converged_at) else math.inf
        summary[key] = _errors(series, truths, model, after)
        summary[key]["convergence_s"] = converged_at if key != "svd" else math.nan
    drawer = 7 + model.joint_names.index(DRAWER_JOINT)
    times = np.arange(frames) / FPS
    reached = {}
    starts = [start for start, _ in schedule] + [math.inf]
    for (start, target), end in zip(schedule, starts[1:]):
        if start < control_from:
            continue
        inside = np.flatnonzero((times >= start) & (times < end))
        if len(inside) < 2 or end == math.inf and times[-1] - start < 2.5:
            continue  # the run ends before this command could settle
        final = truths[int(inside[-1])][drawer]
        reached[f"{target:.3f}"] = 1e3 * abs(final - target)
    summary["commands_mm"] = reached
    stages = {**timing, **tracker.timing}
    rates = {stage: frames / seconds for stage, seconds in stages.items() if seconds > 0}  # stages that ran
    summary["fps"] = rates
    summary["control"] = {"from_s": control_from}
    return summary


def _print_summary(
    summary: dict[str, dict[str, float]],
    stream: TextIO,
    out: Path,
    seconds: float,
    source: str,
    control_from: float,
    render: bool,
) -> None:
    print(f"vvstrack demo: {seconds:g} s at 30 Hz, {source}; control on the converged estimate from t = "
          f"{control_from:.2f} s", file=stream)  # fmt: skip
    print("RMS error against the truth after each estimate's convergence (below 1 px, at least 1 s):", file=stream)
    print(f"{'estimate':<24}{'position':>10}{'angle':>9}{'drawer':>9}{'distance':>10}{'converged':>11}", file=stream)
    print(f"{'':<24}{'[mm]':>10}{'[deg]':>9}{'[mm]':>9}{'- 0.2 m':>10}{'at [s]':>11}", file=stream)
    labels = {"converge": "VVS converged (control)", "paper": "VVS paper law, paper q0", "svd": "SVD rigid baseline"}
    for key, label in labels.items():
        row = summary[key]
        print(f"{label:<24}{row['position_mm']:>10.2f}{row['angle_deg']:>9.3f}{row['drawer_mm']:>9.2f}"
              f"{row['distance_mm']:>10.2f}{row['convergence_s']:>11.2f}", file=stream)  # fmt: skip
    commands = summary["commands_mm"]
    if commands:
        print("drawer at the end of each command, distance to the target [mm]: "
              + ", ".join(f"{target} m: {error:.1f}" for target, error in commands.items()), file=stream)  # fmt: skip
    print("frames per second of each stage: " + ", ".join(f"{k} {v:.0f}" for k, v in summary["fps"].items()),
          file=stream)  # fmt: skip
    print(f"files in {out}/: estimates.csv, estimates-paper.csv, estimates-svd.csv, detections.csv, truth.csv, "
          f"fig3..fig7 PNG{', overlay.png' if render else ''}", file=stream)  # fmt: skip


if __name__ == "__main__":
    run_demo(Path("vvstrack-demo"), stream=sys.stdout, progress=sys.stderr)
