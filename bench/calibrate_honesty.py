"""Does ``vvstrack calibrate`` report a one-sigma that covers its own error? (issue 26)

Two rings of the printer (m3, m4) glued 5 mm off their file positions (a random direction per seed) and
marked ``calibrate: true``; the other rings placed by hand, N(0, 1 mm) per axis off the file (the markers
file's default ``position_std``, which the calibration takes as their floor); the true camera that of
``tests/realism.py`` (fx +0.4 %, fy +0.3 %, cx +1.5 px, cy -1 px, k1 +0.01 over the file, whose
``intrinsics_std`` is left to the documented defaults). The recording: the walkaround of
``tests/recordings.py`` (+-25 degrees, the drawer moving), 0.3 px. Per seed, every calibrated coordinate's
error / its reported one-sigma; pooled: the share within 3 sigma and the mean (error / sigma)^2.

Run: ``python bench/calibrate_honesty.py [--seeds N] [--frames F]``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.calibration_scenes import glued_case  # noqa: E402

import vvstrack as vt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--frames", type=int, default=150)
    args = parser.parse_args()
    z = []
    with tempfile.TemporaryDirectory() as folder:
        for seed in range(args.seeds):
            errors, stds = glued_case(Path(folder) / str(seed), seed, frames=args.frames)
            z.extend((errors / stds).tolist())
            print(f"seed {seed}: |error| {np.round(1e3 * np.abs(errors), 2).tolist()} mm, "
                  f"one-sigma {np.round(1e3 * stds, 2).tolist()} mm")  # fmt: skip
    z = np.array(z)
    print(f"{len(z)} coordinates: within 3 sigma {100 * np.mean(np.abs(z) < 3):.1f} %, "
          f"mean (error/sigma)^2 {np.mean(z**2):.2f}, largest |error|/sigma {np.abs(z).max():.2f}")  # fmt: skip


if __name__ == "__main__":
    _ = vt
    main()
