"""The start-up naming search on many identical rings: a humanoid of boxes with 34 rings (``tests/humanoid.py``).

For a few random poses (rendered, detected with 3D), thread CPU time of ``Associator.search`` with its
default budget (20 ms) and with none (hypotheses, rings named, rings named wrongly), then the outcomes
of 100 more poses with a 160 ms budget; the printer's six rings in the same run as the peer (its search
on the demo's view). A baseline for the robots-and-humans issue. Run: ``python bench/naming.py``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.associate import Associator  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.geometry import marker_visibility  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402
from vvstrack.sim.synthetic import model_rings, render_rings  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent.parent))
from tests.humanoid import boxman_configuration, write_boxman  # noqa: E402

POSES = 5
STATISTICS = 100
LARGER = 0.16  # s: the budget that finds a humanoid's first full naming here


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


def main() -> None:
    printer, xtion = load_printer()
    peer = search(printer, xtion, oblique_view(printer), None)[0]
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


if __name__ == "__main__":
    main()
