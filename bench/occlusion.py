"""Self-occlusion on a humanoid: which of its 61 rings its own links hide, per frame.

The humanoid of ``tests/humanoid.py`` in random poses, its links as URDF boxes (12 triangles each) and as
STL meshes of the same boxes with ``--cells`` x ``--cells`` squares per face (91 200 triangles at 20).
For each, thread CPU time per frame (one BLAS thread, the median of ``--frames`` random poses) of

- the compiled core's cast (``Surfaces.hidden``: bounding-volume hierarchies in the link frames, the
  links' placements by Pinocchio included), and
- the numpy reference in the same run (``hidden_from_camera`` over every triangle ``Surfaces.placed``
  puts in the camera frame), as the ratio core / numpy; both give the same answer (checked each frame).

Run: ``python bench/occlusion.py [--frames N] [--cells C]``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.geometry import hidden_from_camera  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent.parent))
from tests.humanoid import humanoid_configuration, write_humanoid  # noqa: E402


def timed(function: Callable[..., np.ndarray], *args: object) -> tuple[float, np.ndarray]:
    """Thread CPU seconds of one call, and its result."""
    start = time.thread_time()
    result = function(*args)
    return time.thread_time() - start, result


def reference(model: vt.ArticulatedModel, q_pin: np.ndarray, points: np.ndarray) -> np.ndarray:
    """numpy's answer: every triangle placed in the camera frame, every segment against each."""
    return hidden_from_camera(points, model.surfaces.placed(model, q_pin))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100, help="random poses")
    parser.add_argument("--cells", type=int, default=20, help="squares along each box face's side in the meshes")
    options = parser.parse_args()
    for label, cells in (("boxes", 0), (f"meshes, {options.cells} x {options.cells} per face", options.cells)):
        folder = Path(tempfile.mkdtemp(prefix="vvstrack-occlusion-"))
        model = vt.ArticulatedModel.from_markers_file(write_humanoid(folder, mesh_cells=cells))
        triangles = sum(len(t) for t in model.surfaces.triangles)
        rng = np.random.default_rng(0)
        model.surfaces.hidden(model, model.pinocchio_from_configuration(model.initial_guess), np.ones((1, 3)))
        cores, references, hidden = [], [], []
        for _ in range(options.frames):
            q_pin = model.pinocchio_from_configuration(humanoid_configuration(model, rng))
            points = model.core.marker_positions(q_pin)
            core, ours = timed(model.surfaces.hidden, model, q_pin, points)
            peer, theirs = timed(reference, model, q_pin, points)
            assert np.array_equal(ours, theirs)
            cores.append(core)
            references.append(peer)
            hidden.append(int(np.count_nonzero(ours)))
        core, peer = float(np.median(cores)), float(np.median(references))
        print(f"{label} ({triangles} triangles), {options.frames} poses, {np.mean(hidden):.1f} of 61 rings hidden "
              f"on average: core {1e3 * core:.3f} ms per frame (most {1e3 * max(cores):.3f}), numpy "
              f"{1e3 * peer:.2f} ms, ratio {core / peer:.3g}")  # fmt: skip


if __name__ == "__main__":
    main()
