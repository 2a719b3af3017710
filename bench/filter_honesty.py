"""How honest the filter's and the smoother's velocity uncertainty is, against how the stated maxima are read.

The filter's white acceleration has the spectral density ``limit^2 x ACCELERATION_TIME`` (0.5 s). On the
test cabinet's recordings (``tests/filter_scenes.py``: its smooth motion with its true largest
accelerations stated, and the same cabinet held still), this prints for each ``--times`` value the mean
``(e/std)^2`` over the ``ok`` frames of every velocity component, for the filter and the smoother.
A value below 1 is cautious. Run: ``python -m bench.filter_honesty [--times T ...] [--seeds N]``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402

import numpy as np  # noqa: E402
from tests import filter_scenes as fs  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.estimate import estimator  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--times", type=float, nargs="+", default=[0.5, 0.12, 0.03], help="ACCELERATION_TIME [s]")
    parser.add_argument("--seeds", type=int, default=2, help="recordings per motion")
    arguments = parser.parse_args()
    model, camera = fs.cabinet()
    still = fs.constant_velocity(model)
    motions = {"smooth motion": fs.smooth_motion(model), "held still": lambda t: still(0.0)}
    for label, q_of in motions.items():
        scenes = [fs.record(model, camera, q_of, seconds=20.0, seed=seed) for seed in range(arguments.seeds)]
        for seconds in arguments.times:
            estimator.ACCELERATION_TIME = seconds  # read when an Estimator is made
            for mode in ("filter", "smooth"):
                z: dict[str, list[np.ndarray]] = {}
                for scene in scenes:
                    states = fs.run(
                        vt.Estimator(model, camera, mode=mode, pixel_sigma=0.5, acceleration_limits=fs.SMOOTH_LIMITS,
                                     joint_acceleration_limits=fs.SMOOTH_JOINT_LIMITS), scene,
                    )  # fmt: skip
                    ok = np.array([state.status == "ok" for state in states])
                    std = fs.standard_deviations(model, states)
                    for name, e in fs.velocity_errors(model, states, scene).items():
                        z.setdefault(name, []).append(e[ok] / std[name][ok])
                means = {name: float(np.mean(np.concatenate(parts) ** 2)) for name, parts in z.items()}
                values = " ".join(f"{name} {value:.2f}" for name, value in means.items())
                print(f"{label}, {seconds:g} s, {mode}: {min(means.values()):.2f}-{max(means.values()):.2f} | {values}")


if __name__ == "__main__":
    main()
