"""The start-up naming search on many identical rings: two humanoids of boxes (``tests/humanoid.py``).

- The boxman, 34 rings and 14 joints: for a few random poses (rendered, detected with 3D), thread CPU time
  of ``Associator.search`` with its default budget (50 ms) and with none, then the outcomes of 100 more
  poses with a 160 ms budget.
- The humanoid, 61 rings and 32 joints (4 of them ring-less fingers), turned by up to 0.5 rad so that the
  far arm goes behind the chest, its joints uniform in +-0.5 rad: for ``--frames`` random poses (measured
  without rendering, only the rings the model's own geometry leaves in view), the search with a 1 s budget:
  named right (``ok``, no ring named wrongly), ``ok`` with a wrong name, ``lost``; the share of the rings in
  view named; CPU time per search (median, 95th percentile, worst); the process's peak resident memory.
- The same on two published human-scale URDFs (example-robot-data, ``tests/real_models.py``) for
  ``--published`` random poses each: the ISB human (36 joints) with 48 rings and Talos (32 joints, 12
  mimic gripper joints) with 100, facing the camera turned by up to 0.4 rad, joints +-0.4 rad.

The printer's six rings are the peer in the same run (its search on the demo's view, and from its rings'
centres alone: the first search in the process, then the median of ten). Run:
``python bench/naming.py [--frames N] [--seed S] [--published N]``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.detect.detections import Detections  # noqa: E402
from vvstrack.geometry import marker_visibility  # noqa: E402
from vvstrack.naming import Associator  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402
from vvstrack.sim.synthetic import measure_rings, model_rings, render_rings  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent.parent))
from tests import real_models  # noqa: E402
from tests.humanoid import (  # noqa: E402
    boxman_configuration,
    humanoid_configuration,
    write_boxman,
    write_humanoid,
)

POSES = 5
STATISTICS = 100
LARGER = 0.16  # s: the budget that finds a humanoid's first full naming here
HUMANOID_BUDGET = 0.8  # s: the larger humanoid's budget per search (checked between links: within 1 s)


def search(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray, budget: float | None) -> tuple:
    """Render the visible rings at q, detect them, search with ``budget`` [s] (inf: none; None: the default).

    Returns (CPU seconds, association, wrongly named rings, rings seen).
    """
    seen = marker_visibility(model, camera, q).visible
    image = render_rings(camera, [r for r, ok in zip(model_rings(model, q), seen) if ok], rng=np.random.default_rng(0))
    detections = vt.Tracker(model, camera).detector.detect(image, expected=len(model.markers))
    if budget is not None and math.isinf(budget):
        associator = Associator(model, camera, budget_s=1e6, max_hypotheses=10**6)
    elif budget is None:
        associator = Associator(model, camera)
    else:
        associator = Associator(model, camera, budget_s=budget)
    start = time.thread_time()
    association = associator.search(detections)
    elapsed = time.thread_time() - start
    truth = camera.project(model.marker_positions(q))
    wrong = sum(1 for name, c in zip(association.names, detections.centres)
                if name is not None and np.linalg.norm(truth[model.marker_index[name]] - c) > 2.0)  # fmt: skip
    return elapsed, association, wrong, len(detections)


def centres_alone(model: vt.ArticulatedModel, camera: vt.Camera, repeats: int = 10) -> None:
    """The printer's search from its rings' centres alone (PnP hypotheses), each by a new Associator with
    no budget: the first in this process, then the median of ``repeats`` (what the default budget must hold)."""
    detections = Detections.from_centres(camera.project(model.marker_positions(oblique_view(model))))
    times = []
    for _ in range(repeats + 1):
        associator = Associator(model, camera)
        start = time.thread_time()
        found = associator.search(detections, math.inf)
        times.append(time.thread_time() - start)
    print(f"printer from centres alone, no budget: {found.status}; the first search {1e3 * times[0]:.1f} ms, then "
          f"median {1e3 * np.median(times[1:]):.1f} ms, most {1e3 * max(times[1:]):.1f} ms "
          f"(the default budget: {1e3 * associator.budget_s:.0f} ms)")  # fmt: skip


def startup(
    label: str,
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    configuration: Callable[[np.random.Generator], np.ndarray],
    frames: int,
    peer: float,
    seed: int,
) -> None:
    """The start-up naming over ``frames`` random poses drawn with ``seed``: outcomes and CPU time per search."""
    associator = Associator(model, camera, budget_s=HUMANOID_BUDGET, max_hypotheses=10**6)
    rng = np.random.default_rng(seed)
    outcomes: Counter[str] = Counter()
    times, shares, turns = [], [], []
    for _ in range(frames):
        q = configuration(rng)
        seen = marker_visibility(model, camera, q).visible
        detections, truth = measure_rings(model, camera, q, rng, hidden=lambda i, seen=seen: not seen[i])
        normals = model.marker_normals(q)[[model.marker_names.index(name) for name in truth]]
        cosine = np.abs(np.einsum("ksd,kd->ks", detections.normals, normals)).max(axis=1)  # the nearer solution
        turns.extend(np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0))))
        associator.restart()  # independent poses: no search resumes where the last one stopped
        start = time.thread_time()
        found = associator.search(detections)
        times.append(time.thread_time() - start)
        wrong = sum(1 for name, right in zip(found.names, truth) if name is not None and name != right)
        named = sum(name is not None for name in found.names)
        outcomes["ok, a ring named wrongly" if wrong else "right" if found.status == "ok" else str(found.status)] += 1
        if found.status == "ok" and not wrong:
            shares.append(named / len(truth))
    print(f"{label}, {frames} random poses (seed {seed}), {1e3 * HUMANOID_BUDGET:.0f} ms budget: {dict(outcomes)}")
    if shares:
        print(f"  rings in view named when right: median {100 * np.median(shares):.0f} %, "
              f"least {100 * min(shares):.0f} %")  # fmt: skip
    median, p95 = np.percentile(times, [50, 95])
    within = np.mean(np.array(times) <= 1.0)
    print(f"  CPU per search: median {1e3 * median:.0f} ms ({median / peer:.0f} x the printer's), 95th percentile "
          f"{1e3 * p95:.0f} ms, worst {1e3 * max(times):.0f} ms, {within:.0%} within 1 s")  # fmt: skip
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(f"  peak resident memory of this whole process: {peak:.0f} MB")
    tolerance = associator.normal_tolerance_deg
    print(f"  the rings' own normals vs their markers': median {np.median(turns):.1f} deg, "
          f"largest {max(turns):.1f} deg (the naming's tolerance: {tolerance:.0f} deg)")  # fmt: skip


def humanoid(frames: int, peer: float, seed: int = 2) -> None:
    """The 61-ring humanoid's start-up naming over ``frames`` random poses drawn with ``seed``."""
    model = vt.ArticulatedModel.from_markers_file(write_humanoid(Path(tempfile.mkdtemp(prefix="vvstrack-humanoid-"))))
    camera = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)
    startup("humanoid (61 rings, 32 joints)", model, camera, lambda rng: humanoid_configuration(model, rng), frames,
            peer, seed)  # fmt: skip


def published(frames: int, peer: float, seed: int) -> None:
    """The start-up naming on published human-scale URDFs (example-robot-data) with layouts of our own."""
    if real_models.robot_data() is None:
        print(f"published models skipped: {real_models.MISSING}")
        return
    for name, rings in (("human", 48), ("talos", 100)):
        model = real_models.load(Path(tempfile.mkdtemp(prefix=f"vvstrack-{name}-")), name, rings)
        label = f"{name} ({rings} rings, {len(model.joint_names)} joints, {len(model.mimic_joints)} mimic)"
        startup(label, model, real_models.MODELS[name].camera,
                lambda rng, model=model, name=name: real_models.facing_configuration(model, name, rng), frames, peer,
                seed)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50, help="random poses of the 61-ring humanoid")
    parser.add_argument("--seed", type=int, default=2, help="the seed of the humanoid's random poses")
    parser.add_argument("--published", type=int, default=200, help="random poses of each published model (0: none)")
    arguments = parser.parse_args()
    frames = arguments.frames
    printer, xtion = load_printer()
    peer = search(printer, xtion, oblique_view(printer), None)[0]
    centres_alone(printer, xtion)
    camera = vt.Camera(900.0, 900.0, 639.5, 359.5, 1280, 720)
    model = vt.ArticulatedModel.from_markers_file(write_boxman(Path(tempfile.mkdtemp(prefix="vvstrack-boxman-"))))
    budget = Associator(model, camera).budget_s
    rng = np.random.default_rng(1)
    print(f"printer (6 rings), default budget: {1e3 * peer:.1f} ms")
    print(f"boxman (34 rings, 14 joints): with the default budget ({1e3 * budget:.0f} ms), then with none")
    right = 0
    for _ in range(POSES):
        q = boxman_configuration(model, rng)
        elapsed, found, wrong, seen = search(model, camera, q, None)
        unbounded, full, full_wrong, _ = search(model, camera, q, math.inf)
        named = sum(n is not None for n in found.names)
        right += found.status == "ok" and wrong == 0 and named == seen
        print(f"  {seen:2d} rings: {found.status} in {1e3 * elapsed:4.0f} ms ({elapsed / peer:4.0f} x the printer's), "
              f"{named} named, {wrong} wrong | no budget: {full.status} in {unbounded:5.2f} s, {full.hypotheses} "
              f"hypotheses, {sum(n is not None for n in full.names)} named, {full_wrong} wrong")  # fmt: skip
    print(f"every ring named right within the default budget: {right} of {POSES} poses")
    outcomes: Counter[str] = Counter()
    for _ in range(STATISTICS):
        q = boxman_configuration(model, rng)
        _, found, wrong, seen = search(model, camera, q, LARGER)
        named = sum(n is not None for n in found.names)
        outcomes["wrong" if wrong else "right" if found.status == "ok" and named == seen else str(found.status)] += 1
    print(f"{STATISTICS} more poses with a {1e3 * LARGER:.0f} ms budget: {dict(outcomes)}")
    humanoid(frames, peer, arguments.seed)
    if arguments.published:
        published(arguments.published, peer, arguments.seed)


if __name__ == "__main__":
    main()
