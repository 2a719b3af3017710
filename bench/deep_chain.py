"""The start-up naming search on the 13-joint, 48-ring chain of ``tests/deep_chain.py`` (the rings' own 3D),
beside the printer's search in the same run; thread CPU time, and the process's peak memory.

    python bench/deep_chain.py [--poses N]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.conftest import PRINTER_MARKERS, random_oblique_view  # noqa: E402
from tests.deep_chain import CAMERA, deep_chain_motion, write_deep_chain  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.geometry import marker_visibility  # noqa: E402
from vvstrack.naming import Associator  # noqa: E402
from vvstrack.sim.synthetic import measure_rings, ring_detections  # noqa: E402


def _spread(times: list[float]) -> str:
    return (f"median {1e3 * np.median(times):.0f} ms, 95th percentile {1e3 * np.percentile(times, 95):.0f} ms, "
            f"worst {1e3 * max(times):.0f} ms")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=20)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        model = vt.ArticulatedModel.from_markers_file(write_deep_chain(Path(folder)))
    printer = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)
    xtion = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(3)
    start = time.thread_time()
    deep = Associator(model, CAMERA, max_hypotheses=10**6)
    assert deep._groups  # the search's tables, built on the first search
    build = time.thread_time() - start
    peer = Associator(printer, xtion)
    deep_times, printer_times, right = [], [], 0
    for k in range(args.poses):
        q = deep_chain_motion(model, 1, seed=100 + k, spread=0.5)[0]
        seen = marker_visibility(model, CAMERA, q).visible
        detections, truth = measure_rings(model, CAMERA, q, rng, hidden=lambda i, seen=seen: not seen[i])
        deep.restart()
        start = time.thread_time()
        found = deep.search(detections, budget_s=10.0)
        deep_times.append(time.thread_time() - start)
        wrong = sum(name is not None and name != true for name, true in zip(found.names, truth))
        right += found.status == "ok" and wrong == 0
        if found.status == "ok" and wrong:
            print(f"pose {k}: {wrong} rings named wrongly")
        q = random_oblique_view(printer, rng)
        rings = ring_detections(xtion, printer.marker_positions(q), printer.marker_normals(q), rng=rng)
        peer.restart()
        start = time.thread_time()
        peer.search(rings)
        printer_times.append(time.thread_time() - start)
    print(f"deep chain (13 joints, 48 rings): search tables built in {1e3 * build:.0f} ms; {args.poses} poses: "
          f"{_spread(deep_times)}; {right} ok and named right")  # fmt: skip
    print(f"printer in the same run: {_spread(printer_times)}")
    print(f"peak resident memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
