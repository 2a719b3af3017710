"""The start-up naming search on many identical rings: a humanoid of boxes with 34 rings (``tests/humanoid.py``).

For a few random poses (rendered, detected with 3D), thread CPU seconds of ``Associator.search`` with no
budget, its hypotheses and whether the naming is right, and what the default budget (20 ms) answers;
the printer's six rings in the same run as the peer (its search on the demo's view). A baseline for the
robots-and-humans issue: the search is right but far from 1 s per frame. Run: ``python bench/naming.py``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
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


def search(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray, budget: float) -> tuple[float, object, int]:
    """Render the visible rings at q, detect them, search; (CPU seconds, association, rings seen)."""
    seen = marker_visibility(model, camera, q).visible
    image = render_rings(camera, [r for r, ok in zip(model_rings(model, q), seen) if ok], rng=np.random.default_rng(0))
    detections = vt.Tracker(model, camera).detector.detect(image, expected=len(model.markers))
    unlimited = math.isinf(budget)
    associator = Associator(
        model, camera, budget_s=1e6 if unlimited else budget, max_hypotheses=10**6 if unlimited else 200
    )
    start = time.thread_time()
    association = associator.search(detections)
    elapsed = time.thread_time() - start
    truth = camera.project(model.marker_positions(q))
    wrong = sum(1 for name, c in zip(association.names, detections.centres)
                if name is not None and np.linalg.norm(truth[model.marker_index[name]] - c) > 2.0)  # fmt: skip
    return elapsed, (association, wrong), len(detections)


def main() -> None:
    printer, xtion = load_printer()
    peer, _, _ = search(printer, xtion, oblique_view(printer), math.inf)
    camera = vt.Camera(900.0, 900.0, 639.5, 359.5, 1280, 720)
    model = vt.ArticulatedModel.from_markers_file(write_boxman(Path(tempfile.mkdtemp(prefix="vvstrack-boxman-"))))
    rng = np.random.default_rng(1)
    print(f"printer (6 rings), no budget: {1e3 * peer:.1f} ms")
    print("boxman (34 rings, 14 joints): rings seen, no budget (s, hypotheses, named, wrong), default budget")
    for _ in range(POSES):
        q = boxman_configuration(model, rng)
        elapsed, (full, wrong), seen = search(model, camera, q, math.inf)
        _, (default, _), _ = search(model, camera, q, 0.02)
        named = sum(n is not None for n in full.names)
        print(f"  {seen:2d} rings: {elapsed:6.2f} s = {elapsed / peer:6.0f} x the printer's, {full.hypotheses} "
              f"hypotheses, {named} named, {wrong} wrong, {full.status}; 20 ms budget: {default.status}")  # fmt: skip


if __name__ == "__main__":
    main()
