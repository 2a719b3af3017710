"""Cost per frame of the filter and of the smoother beside the converged mode's, single-threaded (issue 30).

The test cabinet's 20 s smooth recording (tests/filter_scenes.py, 600 frames at 30 Hz, 0.5 px noise,
ten markers, 10-DoF tangent): thread CPU time per ``update`` of each mode (best of several rounds, the
modes taking turns), the smoother's pass (``Estimator.smooth``) per frame, and the ratios to converged
mode. Run: ``.venv/bin/python -m bench.filter`` (or ``make bench``).
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import gc  # noqa: E402
import time  # noqa: E402

from tests import filter_scenes as fs  # noqa: E402

import vvstrack as vt  # noqa: E402

ROUNDS = 5


def main() -> None:
    model, camera = fs.cabinet()
    scene = fs.record(model, camera, fs.smooth_motion(model), seconds=20.0)
    frames = list(zip(scene.t, scene.detections))
    best = dict.fromkeys(("converge", "filter", "smooth pass"), float("inf"))
    options = {"pixel_sigma": 0.5, "acceleration_limits": fs.SMOOTH_LIMITS}
    gc.disable()
    try:
        for _ in range(ROUNDS):
            for mode in ("converge", "filter", "smooth"):
                estimator = vt.Estimator(model, camera, mode=mode, **options)
                start = time.thread_time()
                for t, detections in frames:
                    estimator.update(detections, t)
                elapsed = time.thread_time() - start
                if mode == "smooth":
                    start = time.thread_time()
                    estimator.smooth()
                    best["smooth pass"] = min(best["smooth pass"], (time.thread_time() - start) / len(frames) * 1e6)
                else:
                    best[mode] = min(best[mode], elapsed / len(frames) * 1e6)
    finally:
        gc.enable()
    base = best["converge"]
    print(f"vvstrack filter, cabinet ({model.nv}-DoF tangent, 10 markers), {len(frames)} frames, single thread")
    print(f"  converge update          {base:8.1f} us/frame  1.00 x")
    print(f"  filter update            {best['filter']:8.1f} us/frame  {best['filter'] / base:.2f} x")
    smooth = best["filter"] + best["smooth pass"]
    print(f"  smooth (filter + RTS)    {smooth:8.1f} us/frame  {smooth / base:.2f} x")
    print(f"    of which the RTS pass  {best['smooth pass']:8.1f} us/frame")


if __name__ == "__main__":
    main()
