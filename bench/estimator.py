"""Speed of the estimator beside OpenCV's pose solvers, measured in the same run, single-threaded.

Prints microseconds per update of each mode (converged mode: per frame and per iteration) on the
paper's 8-DoF printer with six markers, the compiled core's parts of a frame called from Python (the
solve; the solve and the covariance summary; one VVS step: what a C++ control loop pays, plus the
calls), and OpenCV's
``solvePnP`` (SQPNP) and ``solvePnPRefineVVS`` on the same six points treated as a rigid object, as
ratios. Run: ``make bench``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import gc  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.estimate.problem import Summary, core_solver, frame_settings  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402

cv2.setNumThreads(1)
NOISE_PX = 0.5
FRAMES = 3000


def best_of_rounds(functions: dict, rounds: int = 7) -> dict[str, float]:
    """Best mean thread CPU time per call [us] of each function over ``rounds`` runs of FRAMES calls.

    The functions take turns within each round, so a disturbance of the shared machine hits them alike
    and the ratios stay put; the garbage collector is off while timing (as ``timeit`` does).
    """
    best = dict.fromkeys(functions, float("inf"))
    gc.disable()
    try:
        for _ in range(rounds):
            for name, function in functions.items():
                start = time.thread_time()
                function()
                best[name] = min(best[name], (time.thread_time() - start) / FRAMES * 1e6)
    finally:
        gc.enable()
    return best


def main() -> None:
    model, camera = load_printer()
    rng = np.random.default_rng(0)
    q = oblique_view(model)
    truth = camera.project(model.marker_positions(q))
    detections = [truth + rng.normal(0.0, NOISE_PX, truth.shape) for _ in range(FRAMES)]

    timed = {}
    iterations = {}
    for mode in ("converge", "paper"):
        estimator = vt.Estimator(model, camera, mode=mode, pixel_sigma=NOISE_PX)
        estimator.update(detections[0], 0.0)
        clock = [1.0]

        def run(estimator: vt.Estimator = estimator, clock: list[float] = clock, mode: str = mode) -> None:
            count = 0
            for frame in detections:
                clock[0] += 1.0 / 30.0
                count += estimator.update(frame, clock[0]).iterations
            iterations[mode] = count / FRAMES

        timed[mode] = run

    # OpenCV on the same six points as a rigid object (their model points at the true joint values).
    q_base = q.copy()
    q_base[:7] = (0, 0, 0, 0, 0, 0, 1)
    object_points = model.marker_positions(q_base)
    K, D = camera.matrix, np.zeros(5)
    rvec0, tvec0 = cv2.solvePnP(object_points, truth, K, D, flags=cv2.SOLVEPNP_SQPNP)[1:]

    def sqpnp() -> None:
        for frame in detections:
            cv2.solvePnP(object_points, frame, K, D, flags=cv2.SOLVEPNP_SQPNP)

    def refine_vvs() -> None:
        for frame in detections:
            cv2.solvePnPRefineVVS(object_points, frame, K, D, rvec0.copy(), tvec0.copy())

    solver = core_solver(model, camera)
    start = model.pinocchio_from_configuration(q)
    visible, active = np.ones(len(model.markers), dtype=bool), np.ones(model.nv, dtype=bool)

    diameters = np.full(len(model.markers), 0.04)

    estimated = np.ones(model.nv, dtype=bool)

    def core_solve() -> None:
        for frame in detections:
            solver.solve(start, frame, visible, active, "none", 1.0, NOISE_PX, 8, 1e-2, 0.01)

    nq, nv, p = len(start), model.nv, len(model.markers)
    summary_size = Summary.size(nv, p)

    constants = frame_settings(estimated, diameters, max_iterations=8, tolerance_px=1e-2, min_depth=0.01)

    def core_frame() -> None:
        for frame in detections:
            solver.fit(start, frame, constants, NOISE_PX, np.empty(nq + nv + summary_size))

    previous, previous_base, no_feedforward = np.zeros(model.nv), np.zeros(3), np.zeros((0, 2))

    def core_vvs() -> None:
        for frame in detections:
            solver.vvs_frame(start, frame, no_feedforward, previous, previous_base, 1.0 / 30.0, NOISE_PX, constants,
                             np.empty(nq + nv + 3 + 3 * p + summary_size))  # fmt: skip

    # a frame's summary (covariance, residuals, checks) with the files' default uncertainty, and declared
    # exact: the difference is what the model's part (G C G^T) costs
    exact_model, exact_camera = load_printer(exact=True)
    exact_solver = core_solver(exact_model, exact_camera)
    summary_block = np.empty(summary_size)

    def summarize(solver: object = solver) -> None:
        for frame in detections:
            solver.summarize(start, frame, visible, active, estimated, NOISE_PX, diameters, summary_block)

    def summarize_exact() -> None:
        summarize(exact_solver)

    timed.update(core=core_solve, core_frame=core_frame, core_vvs=core_vvs, sqpnp=sqpnp, refine_vvs=refine_vvs,
                 summary=summarize, summary_exact=summarize_exact)  # fmt: skip
    results = best_of_rounds(timed)

    converge = results["converge"]
    print(f"vvstrack estimator, {model.nv}-DoF printer, 6 markers, {NOISE_PX} px noise, single thread")
    print(f"{'what':<44}{'us':>9}{'x RefineVVS':>13}")
    rows = [
        (f"converged mode, per frame ({iterations['converge']:.2f} iterations)", converge),
        ("converged mode, per iteration", converge / iterations["converge"]),
        ("paper mode, per frame (one VVS step)", results["paper"]),
        ("core: the solve alone (no State)", results["core"]),
        ("core: a whole fit (solve + covariance, residuals)", results["core_frame"]),
        ("core: one VVS step and its summary (no State)", results["core_vvs"]),
        ("core: a summary, the files' default uncertainty", results["summary"]),
        ("core: a summary, the files declared exact", results["summary_exact"]),
        ("cv2.solvePnP SQPNP (6-DoF rigid)", results["sqpnp"]),
        ("cv2.solvePnPRefineVVS (6-DoF rigid)", results["refine_vvs"]),
    ]
    for label, value in rows:
        print(f"{label:<44}{value:>9.1f}{value / results['refine_vvs']:>13.2f}")
    refine = results["refine_vvs"]
    print(
        f"targets: converged frame <= 0.5 x RefineVVS (now {converge / refine:.2f} x), "
        f"paper frame <= 0.3 x (now {results['paper'] / refine:.2f} x)"
    )


if __name__ == "__main__":
    main()
