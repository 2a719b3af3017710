"""The robot demo scene: a four-joint arm with 19 identical rings, watched by a still camera as it moves.

``vvstrack demo --scene arm``. The arm (``vvstrack.data.load_arm``: boxes, so that the model's
geometry and the rendering agree) follows a smooth motion of every joint; MuJoCo renders each frame
(30 Hz, the paper's Asus Xtion). The tracker has no initial guess: it names the rings by its start-up
search, then by prediction, and estimates in converged mode. As the turret yaws and the links pitch,
rings turn away from the camera, are hidden by the arm itself and come back. Everything is compared
with the simulator's truth, and each joint's error with the estimator's own standard deviation.

Writes in ``out``: ``estimates.csv``, ``truth.csv``, ``detections.csv``, ``fig_arm_joints.png``
(estimates and truth), ``fig_arm_rings.png`` (rings the camera can see, detected, named; statuses),
``overlay.png`` (frames with the model reprojected), and prints a summary table. ``render=False``
measures the rings without OpenGL (projected circles with edge noise, visibility from the model).
"""

from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from .data import load_arm
from .estimate import Estimator, State
from .geometry import View, marker_visibility
from .io.csv_files import DetectionsWriter, EstimatesWriter
from .io.progress import Progress
from .model import ArticulatedModel
from .naming import Associator
from .rotations import angle_between, matrix_from_quaternion_xyzw
from .sim.scene import RobotScene, ensure_gl
from .sim.sensor import SensorModel, frames_source, largest_motion_px
from .sim.synthetic import measure_rings
from .track import Tracker, TrackResult

FPS = 30.0
#: the camera the rendered scene is seen through by default
REALISTIC = SensorModel()
#: the naming search's CPU budget per frame [s]. This arm's whole search takes 70-90 ms here; a search
#: cut short names nothing unless it names every ring in view, and at the start-up some ring in view
#: usually cannot be named, so with the default 20 ms the start-up would depend on the machine's speed
SEARCH_BUDGET_S = 0.25
#: where the camera stands in the arm's base frame: 1.7 m in front, a little to its left, above the base
EYE, TARGET, UP = np.array([1.6, 0.45, 0.75]), np.array([0.0, 0.0, 0.55]), np.array([0.0, 0.0, 1.0])


def arm_motion(t: float) -> dict[str, float]:
    """The joints at time t [s]: slow sines of different periods, so that every pose differs."""
    return {
        "yaw": 0.9 * math.sin(2.0 * math.pi * t / 8.0),
        "shoulder": 0.25 + 0.3 * math.sin(2.0 * math.pi * t / 5.3),
        "elbow": 0.3 + 0.5 * math.sin(2.0 * math.pi * t / 6.1 + 1.0),
        "wrist": 0.5 * math.sin(2.0 * math.pi * t / 4.3),
    }


def run_arm_demo(
    out: Path,
    seconds: float = 10.0,
    *,
    render: bool = True,
    stream: TextIO | None = None,
    progress: TextIO | None = None,
    seed: int = 0,
    sensor: SensorModel | None = REALISTIC,
) -> dict[str, float]:
    """Run the scene, write the files and figures, print the summary; returns the summary.

    ``sensor``: the camera's optics and sensor the rendered frames go through (default: a real
    camera's, :class:`vvstrack.sim.sensor.SensorModel`); None renders the bare MuJoCo frames
    (``vvstrack demo --scene arm --clean``).

    Raises:
        VvstrackError: rendering asked for but no OpenGL library available.
    """
    if render:
        ensure_gl()
    model, camera = load_arm(exact=True)  # the simulation places the rings and renders with these files
    out.mkdir(parents=True, exist_ok=True)
    view = View(EYE, TARGET, UP).base_pose()
    scene = RobotScene(model, camera, view, render=render)
    associator = Associator(model, camera, budget_s=SEARCH_BUDGET_S)
    tracker = Tracker(model, camera, estimator=Estimator(model, camera), associator=associator)
    rng = np.random.default_rng(seed)
    frames = int(round(seconds * FPS))
    strip = None
    if render:
        from .io.overlay import Overlay, OverlayStrip

        strip = OverlayStrip(Overlay(model, camera), frames)
    states: list[State] = []
    truths: list[np.ndarray] = []
    counts: list[tuple[int, int, int]] = []  # rings the camera can see, detected, named
    frame_times: list[float] = []  # CPU time of each frame's tracking [s]
    bar = Progress(frames, progress)
    previous_state, previous_pixels = None, None  # the last frame's, for the motion blur
    with (
        EstimatesWriter(out / "estimates.csv", model.joint_names) as estimates_file,
        DetectionsWriter(out / "detections.csv", TrackResult.DETECTION_COLUMNS) as detections_file,
        (out / "truth.csv").open("w", newline="") as truth_handle,
    ):
        truth_csv = csv.writer(truth_handle)
        truth_csv.writerow(["t", "x", "y", "z", "qx", "qy", "qz", "qw", *model.joint_names])
        for k in range(frames):
            t = k / FPS
            scene.set_joints(arm_motion(t))
            q_true = scene.truth()
            seen = marker_visibility(model, camera, q_true).visible
            start = time.thread_time()
            if render:
                pixels = scene.image_points()  # everything that moves: the rings, the links, the hand
                motion = largest_motion_px(pixels, previous_pixels)
                image = scene.capture(sensor, rng, previous_state, motion, 1.0 / FPS)
                previous_state, previous_pixels = scene.motion_state(), pixels
                start = time.thread_time()
                result = tracker.process(image, t)
            else:
                rings, _ = measure_rings(model, camera, q_true, rng, hidden=lambda i, seen=seen: not seen[i])
                start = time.thread_time()
                result = tracker.process_detections(rings, t)
            frame_times.append(time.thread_time() - start)
            state = result.state
            estimates_file.write(state)
            if len(result.detections):
                detections_file.write(t, *result.detection_rows())
            truth_csv.writerow([repr(t), *(repr(float(x)) for x in q_true)])
            states.append(state)
            truths.append(q_true)
            counts.append((int(seen.sum()), len(result.detections), sum(n is not None for n in result.names)))
            if strip is not None:
                strip.add(k, image, state, result.detections, result.names)
            bar.update(k + 1, f"t={t:5.2f}s {state.status}")
    scene.close()
    if strip is not None:
        strip.write(out / "overlay.png")
    summary = arm_summary(states, truths, model)
    first = int(summary["startup_frames"])
    summary["startup_ms"] = 1e3 * sum(frame_times[: first + 1])
    after = frame_times[first + 1 :]
    summary["median_ms"] = 1e3 * float(np.median(after)) if after else math.nan
    summary["mean_ms"] = 1e3 * float(np.mean(after)) if after else math.nan
    _figures(out, states, truths, counts, model)
    if stream is not None:
        _print_summary(summary, model, stream, out, seconds, frames_source(render, sensor), render)
    return summary


def arm_summary(states: list[State], truths: list[np.ndarray], model: ArticulatedModel) -> dict[str, float]:
    """Statuses, the start-up, and the RMS errors of the ``ok`` frames (also per unit of predicted sigma)."""
    statuses = [str(state.status) for state in states]
    first = next((k for k, status in enumerate(statuses) if status == "ok"), len(states))
    summary: dict[str, float] = {
        "frames": float(len(states)),
        "ok": float(statuses.count("ok")),
        "degraded": float(statuses.count("degraded")),
        "lost": float(statuses.count("lost")),
        "startup_frames": float(first),
        "first_ok_s": states[first].t if first < len(states) else math.inf,
    }
    position, angle = [], []
    joints: dict[str, list[float]] = {name: [] for name in model.joint_names}
    normalised: dict[str, list[float]] = {name: [] for name in model.joint_names}
    for state, q in zip(states, truths):
        if state.status != "ok":
            continue
        position.append(float(np.linalg.norm(state.q[:3] - q[:3])))
        angle.append(angle_between(matrix_from_quaternion_xyzw(q[3:7]), matrix_from_quaternion_xyzw(state.q[3:7])))
        for j, name in enumerate(model.joint_names):
            error = float(state.q[7 + j] - q[7 + j])
            sigma = math.sqrt(max(float(state.covariance[6 + j, 6 + j]), 0.0))
            joints[name].append(error)
            if sigma > 0 and math.isfinite(sigma):
                normalised[name].append(error / sigma)
    summary["position_mm"] = 1e3 * _rms(position)
    summary["angle_deg"] = math.degrees(_rms(angle))
    for name in model.joint_names:
        summary[f"{name}_deg"] = math.degrees(_rms(joints[name]))
        summary[f"{name}_per_sigma"] = _rms(normalised[name])
    return summary


def _rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else math.nan


def _figures(
    out: Path,
    states: list[State],
    truths: list[np.ndarray],
    counts: list[tuple[int, int, int]],
    model: ArticulatedModel,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([state.t for state in states])
    truth = np.array(truths)
    estimate = np.array([state.q for state in states])
    colours = {"ok": "tab:green", "degraded": "tab:orange", "lost": "tab:red", "ambiguous": "tab:purple"}
    status = [colours.get(str(state.status), "k") for state in states]
    has = np.array([state.status.has_estimate for state in states])
    figure, axes = plt.subplots(len(model.joint_names), 1, figsize=(8, 2.0 * len(model.joint_names)), sharex=True)
    for j, (axis, name) in enumerate(zip(np.atleast_1d(axes), model.joint_names)):
        # a joint no named ring observes keeps its last value: not an estimate of this frame, not drawn
        observed = has & np.array([np.isfinite(state.covariance[6 + j, 6 + j]) for state in states])
        axis.plot(t, np.degrees(truth[:, 7 + j]), "k-", lw=1.0, label="truth (simulator)")
        axis.scatter(t[observed], np.degrees(estimate[observed, 7 + j]), s=4, c=np.array(status)[observed],
                     label="estimate (observed)")  # fmt: skip
        axis.set_ylabel(f"{name} [deg]")
    np.atleast_1d(axes)[0].legend(loc="upper right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t [s] (estimates: green ok, orange degraded)")
    figure.suptitle("arm joints: estimates from the rendered images against the truth")
    figure.tight_layout()
    figure.savefig(out / "fig_arm_joints.png", dpi=110)
    plt.close(figure)
    seen, detected, named = np.array(counts).T
    figure, axis = plt.subplots(figsize=(8, 3))
    axis.plot(t, seen, "k-", lw=1.0, label="the camera can see (model geometry)")
    axis.plot(t, detected, "b.", ms=2, label="detected")
    axis.plot(t, named, "g.", ms=2, label="named")
    axis.scatter(t, np.full(len(t), -1.0), s=6, c=status, marker="s")
    axis.set_xlabel("t [s] (bottom: status)")
    axis.set_ylabel(f"rings of {len(model.markers)}")
    axis.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    figure.savefig(out / "fig_arm_rings.png", dpi=110)
    plt.close(figure)


def _print_summary(
    summary: dict[str, float],
    model: ArticulatedModel,
    stream: TextIO,
    out: Path,
    seconds: float,
    source: str,
    render: bool,
) -> None:
    print(f"vvstrack demo --scene arm: {seconds:g} s at 30 Hz, {source}; {len(model.markers)} identical rings, "
          f"{len(model.joint_names)} joints, no initial guess", file=stream)  # fmt: skip
    print(f"statuses: {summary['ok']:.0f} ok, {summary['degraded']:.0f} degraded, {summary['lost']:.0f} lost of "
          f"{summary['frames']:.0f}; first ok at t = {summary['first_ok_s']:.2f} s (start-up: "
          f"{summary['startup_ms']:.0f} ms of CPU until then)", file=stream)  # fmt: skip
    print("RMS error against the truth over the ok frames, and in units of the estimator's own sigma:", file=stream)
    print(f"  base position {summary['position_mm']:.2f} mm, orientation {summary['angle_deg']:.3f} deg", file=stream)
    for name in model.joint_names:
        print(f"  {name:<10}{summary[f'{name}_deg']:>8.3f} deg{summary[f'{name}_per_sigma']:>8.2f} sigma", file=stream)
    print(f"tracking after the start-up (detect, name, estimate), CPU per frame: median {summary['median_ms']:.2f} "
          f"ms, mean {summary['mean_ms']:.2f} ms (searches when a ring is left unnamed)", file=stream)  # fmt: skip
    print(f"files in {out}/: estimates.csv, detections.csv, truth.csv, fig_arm_joints.png, fig_arm_rings.png"
          f"{', overlay.png' if render else ''}", file=stream)  # fmt: skip


if __name__ == "__main__":
    run_arm_demo(Path("vvstrack-demo-arm"), stream=sys.stdout, progress=sys.stderr)
