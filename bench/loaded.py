"""Per-frame time of tracking a humanoid and the printer, on an idle machine and with every core busy.

Two objects in the same run: the printer (6 rings, 8 DoF) and the humanoid of ``tests/humanoid.py`` (61
identical rings, 32 joints of which 4 ring-less fingers declared ignored), each moving smoothly for 200
frames seen from a fixed camera, rendered with the rings the model's own geometry lets the camera see.
``Tracker.process`` detects, names the rings by prediction and estimates; the rings are named at
start-up with no initial guess (the humanoid's search with 0.8 s per frame; the start-up time, until the
first estimate, is printed). Each object is timed idle, then
with one busy process per core (a pure-Python loop, as another program on the robot's computer), then
idle again; the ratio loaded / idle of the median wall time per frame is what a control loop feels.

The environment's BLAS threads are left as they are (no ``OPENBLAS_NUM_THREADS``): the package limits
its own solves to one thread (:mod:`vvstrack.threads`). Run: ``python bench/loaded.py``.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import vvstrack as vt
from vvstrack.data import load_printer
from vvstrack.geometry import marker_visibility
from vvstrack.sim.scenario import oblique_view
from vvstrack.sim.synthetic import model_rings, render_rings

sys.path.insert(0, str(Path(__file__).parent.parent))
from tests.humanoid import humanoid_configuration, write_humanoid  # noqa: E402

from vvstrack.naming import Associator  # noqa: E402

FRAMES = 200


def _spin() -> None:  # another program's work on one core
    while True:
        pass


def motion(model: vt.ArticulatedModel, q0: np.ndarray, amplitude: float, rng: np.random.Generator) -> list[np.ndarray]:
    """FRAMES configurations at 30 Hz: every joint a slow sine around q0 (within its limits), the base still."""
    phases = rng.uniform(0.0, 2.0 * np.pi, model.nq - 7)
    frames = []
    for k in range(FRAMES):
        q = q0.copy()
        q[7:] = q0[7:] + amplitude * np.sin(2.0 * np.pi * 0.3 * k / 30.0 + phases)
        frames.append(model.clip_to_limits(q))
    return frames


def images(model: vt.ArticulatedModel, camera: vt.Camera, frames: list[np.ndarray], rng: np.random.Generator) -> list:
    """Each frame rendered: the rings the model's geometry lets the camera see, blurred and noisy."""
    out = []
    for q in frames:
        seen = marker_visibility(model, camera, q).visible
        rings = [ring for ring, ok in zip(model_rings(model, q), seen) if ok]
        out.append(render_rings(camera, rings, supersample=2, rng=rng))
    return out


def run(model: vt.ArticulatedModel, camera: vt.Camera, frames: list, budget_s: float | None) -> tuple:
    """Per-frame wall times [s] of a tracker over the frames after its start-up, the start-up's time (until the
    first estimate), frames tracked (ok or degraded: a joint whose rings are all hidden is unobserved)."""
    associator = None if budget_s is None else Associator(model, camera, budget_s=budget_s, max_hypotheses=10**6)
    tracker = vt.Tracker(model, camera, associator=associator)
    start = time.perf_counter()
    first = 0
    while first < len(frames) and not tracker.process(frames[first], first / 30.0).state.status.has_estimate:
        first += 1
    startup = time.perf_counter() - start
    times, ok = [], 0
    for k, image in enumerate(frames[first + 1 :], start=first + 1):
        tick = time.perf_counter()
        result = tracker.process(image, k / 30.0)
        times.append(time.perf_counter() - tick)
        ok += result.state.status.has_estimate
    return np.array(times), startup, ok


def main() -> None:
    rng = np.random.default_rng(3)
    printer, xtion = load_printer()
    folder = Path(tempfile.mkdtemp(prefix="vvstrack-humanoid-"))
    humanoid = vt.ArticulatedModel.from_markers_file(write_humanoid(folder))
    camera = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)
    standing = humanoid_configuration(humanoid, np.random.default_rng(0), spread=0.3, turn=0.2)
    scenes = {
        "printer (6 rings, 8 DoF)": (printer, xtion, motion(printer, oblique_view(printer), 0.05, rng), None),
        "humanoid (61 rings, 34 DoF)": (humanoid, camera, motion(humanoid, standing, 0.15, rng), 0.8),
    }
    inputs = {name: (m, c, images(m, c, frames, rng), b) for name, (m, c, frames, b) in scenes.items()}
    cores = os.cpu_count() or 1
    print(f"per-frame wall time of Tracker.process, median (95 %), {FRAMES} frames; {cores} cores")
    for name, (model, cam, detections, budget_s) in inputs.items():
        rows = {}
        for label in ("idle", "loaded", "idle again"):
            busy = []
            if label == "loaded":
                busy = [multiprocessing.Process(target=_spin, daemon=True) for _ in range(cores)]
                for process in busy:
                    process.start()
                time.sleep(0.5)
            try:
                times, startup, ok = run(model, cam, detections, budget_s)
            finally:
                for process in busy:
                    process.terminate()
                    process.join()
            rows[label] = median = np.median(times)
            print(f"  {name:28s} {label:10s}: {1e3 * median:6.2f} ms ({1e3 * np.percentile(times, 95):6.2f}), "
                  f"start-up {1e3 * startup:7.1f} ms, {ok} of {len(times)} tracked")  # fmt: skip
        idle = min(rows["idle"], rows["idle again"])
        print(f"  {name:28s} loaded / idle: {rows['loaded'] / idle:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
