"""``vvstrack design`` and ``vvstrack calibrate`` on the printer: their time, and the figures of the README.

- design: the paper's layout evaluated over ``examples/printer.views.yaml`` (the demo's head camera +-20
  degrees, 75 rows of view x drawer opening), then a layout of 6 rings chosen among 200 candidate sites;
  thread CPU seconds of each, and per row; both layouts' worst sigma / target without and with the model's
  errors (the camera's intrinsics std, the markers' position std), and the time of the latter per row;
- calibrate: a 300-frame walkaround (``vvstrack.sim.scenario.walkaround``, 0.5 px) with m3 and m4 moved
  2.5-2.9 cm in the file and the drawer-ring distance unknown; thread CPU milliseconds per frame of
  recording, and the errors against the truth.

The peer, measured in the same run: a converged ``Estimator.update`` on the same frames (what tracking
one frame costs), so that both tools' times read as "so many frames of tracking". One BLAS thread.
``--figures DIR`` also writes the README's pictures there. Run: ``make bench``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.calibrate import run_calibrate  # noqa: E402
from vvstrack.data import load_printer, printer_markers_path, xtion_camera_path  # noqa: E402
from vvstrack.design import layout_information, model_covariances, read_views, run_design, sigmas  # noqa: E402
from vvstrack.markers_file import write_markers_file  # noqa: E402
from vvstrack.sim.scenario import walkaround  # noqa: E402

VIEWS = Path(__file__).parent.parent / "examples" / "printer.views.yaml"
DISPLACED = {"m3": [0.2435, 0.18, -0.015], "m4": [0.1405, -0.09, 0.012]}


def estimator_ms(model: vt.ArticulatedModel, camera: vt.Camera, frames: list) -> float:
    """Thread CPU milliseconds of a converged Estimator.update, median over the frames (twice, the best)."""
    best = []
    for _ in range(2):
        estimator = vt.Estimator(model, camera, pixel_sigma=0.5)
        times = []
        for frame in frames:
            start = time.thread_time()
            estimator.update(frame.detections, frame.t)
            times.append(time.thread_time() - start)
        best.append(float(np.median(times)) * 1e3)
    return min(best)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--figures", type=Path, help="write the README's pictures in this folder")
    args = parser.parse_args()
    model, camera = load_printer()
    camera_file = xtion_camera_path()
    recording = walkaround(model, camera, frames=300, seed=11)
    peer = estimator_ms(model, camera, recording)
    folder = Path(tempfile.mkdtemp(prefix="vvstrack-bench-"))
    try:
        for name in ("evaluate", "design", "calibrate"):
            (folder / name).mkdir()
        viewset = read_views(VIEWS, model)
        start = time.thread_time()
        information = layout_information(model, camera, viewset, 0.5, 60.0)
        sigmas(information.per_marker.sum(axis=1))
        compute_s = time.thread_time() - start
        start = time.thread_time()
        evaluated = run_design(
            printer_markers_path(), vt.Camera.from_file(camera_file), folder / "evaluate", views=VIEWS
        )
        evaluate_s = time.thread_time() - start
        rows = len(evaluated.deviations)
        start = time.thread_time()
        designed = run_design(printer_markers_path(), camera, folder / "design", views=VIEWS, candidates=200, select=6)
        design_s = time.thread_time() - start
        print(
            f"design, the paper's layout over {rows} rows: the bounds {1e3 * compute_s / rows:.2f} ms per row "
            f"(visibility, Jacobian, information) = {1e3 * compute_s / rows / peer:.0f} estimator frames of "
            f"{peer:.3f} ms; the whole command with its figures {evaluate_s:.2f} s"
        )
        print(
            f"design, 6 of 200 candidates: {design_s:.1f} s; worst sigma / target: paper {designed.criterion:.3g}, "
            f"designed {designed.designed_criterion:.3g}; on the rows where the paper's layout sees every "
            f"parameter: {designed.on_common_rows[0]:.3g} and {designed.on_common_rows[1]:.3g} (pixel noise only, "
            f"the criterion the search minimises); with the model's errors (camera intrinsics std, marker positions "
            f"std): paper {designed.total_criterion:.3g}, designed {designed.designed_total_criterion:.3g}, on those "
            f"rows {designed.total_on_common_rows[0]:.3g} and {designed.total_on_common_rows[1]:.3g}"
        )
        start = time.thread_time()
        model_covariances(model, camera, information, 0.5)
        floor_s = time.thread_time() - start
        print(f"design, the model errors' floor (the core's summarize per row): {1e3 * floor_s / rows:.2f} ms per row")
        data = yaml.safe_load(printer_markers_path().read_text())
        for item in data["markers"]:
            if item["name"] in DISPLACED:
                item["xyz"], item["calibrate"] = DISPLACED[item["name"]], True
        data["virtual_joints"][0]["calibrate"] = True
        guess = folder / "guess.markers.yaml"
        write_markers_file(data, printer_markers_path(), guess)
        frames = [(frame.t, frame.detections) for frame in recording]
        start = time.thread_time()
        result = run_calibrate(guess, camera, frames, folder / "calibrate")
        calibrate_s = time.thread_time() - start
        truth = {m.name: m.position for m in model.markers}
        errors = ", ".join(f"{n} {1e3 * np.linalg.norm(result.positions[n] - truth[n]):.2f} mm" for n in DISPLACED)
        per_frame = 1e3 * calibrate_s / len(frames)
        print(
            f"calibrate, {len(frames)} frames: {calibrate_s:.1f} s, {per_frame:.1f} ms per frame = "
            f"{per_frame / peer:.0f} estimator frames; errors {errors}, distance "
            f"{1e3 * abs(result.values['drawer_marker_distance'] - 0.2):.3f} mm from 0.20 m"
        )
        if args.figures is not None:
            args.figures.mkdir(parents=True, exist_ok=True)
            for source, name in (
                (folder / "evaluate" / "sigma_rx.png", "design-sigma-rx.png"),
                (folder / "design" / "designed.png", "design-layout.png"),
                (folder / "evaluate" / "worst_view.png", "design-worst-view.png"),
                (folder / "calibrate" / "residuals.png", "calibrate-residuals.png"),
            ):
                shutil.copy(source, args.figures / name)
            print(f"wrote the figures in {args.figures}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
