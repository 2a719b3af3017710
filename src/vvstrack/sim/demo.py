"""The embedded demo: the paper's drawer experiment on simulated detections, both modes and the baseline.

Writes ``detections.csv``, ``truth.csv``, ``estimates.csv`` (converged mode), ``estimates-paper.csv``
(the paper's law from the paper's q0, without the start-up solve, as in the paper) and prints a summary
of each estimate's RMS error against the truth after convergence.
"""

from __future__ import annotations

import csv
import time
from importlib import resources
from pathlib import Path
from typing import TextIO

import numpy as np
import pinocchio as pin

from ..camera import Camera
from ..estimate import Estimator, RigidBaseline, State
from ..io.csv_files import DetectionsWriter, EstimatesWriter
from ..model import ArticulatedModel
from .scenario import SimulatedFrame, simulate


def default_files() -> tuple[Path, Path]:
    """The markers file of the paper's printer and the Xtion camera file shipped with the package."""
    data = Path(str(resources.files("vvstrack") / "data"))
    return data / "objects" / "printer.markers.yaml", data / "xtion.yaml"


def _errors(
    states: list[State], frames: list[SimulatedFrame], model: ArticulatedModel, after: float
) -> dict[str, float]:
    drawer = 7 + model.joint_names.index("rack")
    distance = 7 + model.joint_names.index("drawer_marker_distance")
    pos, ang, dr, di = [], [], [], []
    for state, frame in zip(states, frames):
        if state.status == "lost" or frame.t < after:
            continue
        pos.append(np.linalg.norm(state.position - frame.q[:3]))
        R_hat = pin.Quaternion(*np.roll(state.quaternion, 1)).toRotationMatrix()
        R_true = pin.Quaternion(*np.roll(frame.q[3:7], 1)).toRotationMatrix()
        ang.append(np.linalg.norm(pin.log3(R_true.T @ R_hat)))
        dr.append(state.q[drawer] - frame.q[drawer])
        di.append(state.q[distance] - frame.q[distance])

    def rms(values: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(values)))) if values else float("nan")

    return {
        "position_mm": 1e3 * rms(pos),
        "angle_deg": np.rad2deg(rms(ang)),
        "drawer_mm": 1e3 * rms(dr),
        "distance_mm": 1e3 * rms(di),
    }


def convergence_time(states: list[State], threshold_px: float = 1.0) -> float:
    """Time from the first frame to the first estimate whose error is below ``threshold_px`` [s]."""
    for state in states:
        if state.status != "lost" and state.error_px < threshold_px:
            return state.t - states[0].t
    return float("inf")


def run_demo(out: Path, seconds: float = 15.0, stream: TextIO | None = None) -> dict[str, dict[str, float]]:
    """Simulate, estimate with both modes and the SVD baseline, write the files, print the summary."""
    markers_file, camera_file = default_files()
    model = ArticulatedModel.from_markers_file(markers_file)
    camera = Camera.from_file(camera_file)
    out.mkdir(parents=True, exist_ok=True)
    frames = simulate(model, camera, seconds=seconds)
    converge = Estimator(model, camera, mode="converge", pixel_sigma=0.5)
    paper = Estimator(model, camera, mode="paper", startup=False, pixel_sigma=0.5)
    baseline = RigidBaseline(model)
    results: dict[str, list[State]] = {"converge": [], "paper": []}
    svd = []
    timing = {"converge": 0.0, "paper": 0.0}
    with (
        EstimatesWriter(out / "estimates.csv", model.joint_names) as converge_file,
        EstimatesWriter(out / "estimates-paper.csv", model.joint_names) as paper_file,
        DetectionsWriter(out / "detections.csv", ("x", "y", "z")) as detections_file,
        (out / "truth.csv").open("w", newline="") as truth_handle,
    ):
        truth = csv.writer(truth_handle)
        truth.writerow(["t", "x", "y", "z", "qx", "qy", "qz", "qw", *model.joint_names, "command"])
        for frame in frames:
            names = list(frame.detections)
            detections_file.write(frame.t, [(n, *frame.detections[n]) for n in names], [frame.points[n] for n in names])
            truth.writerow([repr(frame.t), *(repr(float(x)) for x in frame.q), repr(frame.command)])
            for mode, estimator, sink in (("converge", converge, converge_file), ("paper", paper, paper_file)):
                start = time.perf_counter()
                state = estimator.update(frame.detections, frame.t)
                timing[mode] += time.perf_counter() - start
                results[mode].append(state)
                sink.write(state)
            svd.append(baseline.fit(frame.points))
    after = 3.0 if seconds > 6.0 else seconds / 2.0
    summary = {mode: _errors(states, frames, model, after) for mode, states in results.items()}
    svd_position = [np.linalg.norm(e.position - f.q[:3]) for e, f in zip(svd, frames) if e is not None and f.t >= after]
    drawer = 7 + model.joint_names.index("rack")
    svd_drawer = [e.joints["rack"] - f.q[drawer] for e, f in zip(svd, frames) if e is not None and f.t >= after]
    svd_distance = [
        next(iter(e.distances.values())) - 0.20
        for e, f in zip(svd, frames)
        if e is not None and e.distances and f.t >= after
    ]
    summary["svd"] = {
        "position_mm": 1e3 * float(np.sqrt(np.mean(np.square(svd_position)))),
        "angle_deg": float(
            np.rad2deg(
                np.sqrt(
                    np.mean(
                        [
                            (2.0 * np.arccos(min(1.0, abs(float(e.quaternion_xyzw @ f.q[3:7]))))) ** 2
                            for e, f in zip(svd, frames)
                            if e is not None and f.t >= after
                        ]
                    )
                )
            )
        ),
        "drawer_mm": 1e3 * float(np.sqrt(np.mean(np.square(svd_drawer)))),
        "distance_mm": 1e3 * float(np.sqrt(np.mean(np.square(svd_distance)))),
    }
    for mode in ("converge", "paper"):
        summary[mode]["convergence_s"] = convergence_time(results[mode])
        summary[mode]["us_per_frame"] = 1e6 * timing[mode] / len(frames)
    summary["svd"]["convergence_s"] = float("nan")
    summary["svd"]["us_per_frame"] = float("nan")
    if stream is not None:
        print(
            f"vvstrack demo: {len(frames)} frames ({seconds:g} s at 30 Hz), simulated detections, "
            f"0.5 px noise; RMS error against the truth after t = {after:g} s",
            file=stream,
        )
        header = (
            f"{'estimate':<26}{'position':>10}{'angle':>9}{'drawer':>9}{'distance':>10}{'below 1 px':>11}{'time':>11}"
        )
        print(header, file=stream)
        print(f"{'':<26}{'[mm]':>10}{'[deg]':>9}{'[mm]':>9}{'[mm]':>10}{'at [s]':>11}{'[us/frame]':>11}", file=stream)
        labels = {
            "converge": "VVS converged (default)",
            "paper": "VVS paper law, paper q0",
            "svd": "SVD rigid baseline",
        }
        for key, label in labels.items():
            row = summary[key]
            print(
                f"{label:<26}{row['position_mm']:>10.2f}{row['angle_deg']:>9.3f}{row['drawer_mm']:>9.2f}"
                f"{row['distance_mm']:>10.2f}{row['convergence_s']:>11.2f}{row['us_per_frame']:>11.0f}",
                file=stream,
            )
        print(f"files in {out}/: estimates.csv, estimates-paper.csv, detections.csv, truth.csv", file=stream)
    return summary
