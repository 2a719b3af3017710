"""Does ``vvstrack calibrate`` report a one-sigma that covers its own error? (issue 26)

Two rings of the printer (m3, m4) glued 5 mm off their file positions (a random direction per seed) and
marked ``calibrate: true``; the other rings placed by hand, N(0, 1 mm) per axis off the file (the markers
file's default ``position_std``, which the calibration takes as their floor); the true camera that of
``tests/realism.py`` (fx +0.4 %, fy +0.3 %, cx +1.5 px, cy -1 px, k1 +0.01 over the file, whose
``intrinsics_std`` is left to the documented defaults). The recording: the walkaround of
``tests/recordings.py`` (+-25 degrees, the drawer moving), 0.3 px. Per seed, every calibrated coordinate's
error / its reported one-sigma; pooled: the share within 3 sigma and the mean (error / sigma)^2.

With ``--walkaround`` (issue 26's must-show): ``vvstrack calibrate --intrinsics`` on the cabinet walkaround of
``tests/calibration_scenes.py`` (:func:`cabinet_case`: 20 s, +-35 degrees of azimuth, 0-24 of elevation,
0.6-1.2 m, the cabinet crossing the image, 30 Hz, 0.3 px; three rings calibrated with a 1.5 mm prior, truly
N(0, 1.5 mm) off, the virtual flag angle calibrated; the camera file off as a good calibration is, without
``intrinsics_std``), then ``vvstrack track --detections`` on a second recording with the calibrated files and
with the exact ones. Per seed: each intrinsic's error and reported one-sigma, the rings' worst error and
worst error / one-sigma, the tracking position RMS with both and their ratio.

``--layout wide``: the cabinet of ``tests/data/cabinet_wide.markers.yaml`` (ten more rings: six on the door's
corners, which the door's swing turns out of the front plane, four on the sides); ``--max-view-deg A``: rings
seen only within A degrees of face-on (default 90: any ring facing the camera).

Run: ``python bench/calibrate_honesty.py [--seeds N] [--frames F] [--walkaround [--layout wide]
[--max-view-deg A] [--first-seed S]]``.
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

from tests.calibration_scenes import CABINET_WIDE, cabinet_case, glued_case  # noqa: E402

import vvstrack as vt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--walkaround", action="store_true", help="issue 26's cabinet walkaround, --intrinsics")
    parser.add_argument(
        "--layout",
        choices=("front", "wide"),
        default="front",
        help="the walkaround's cabinet: its ten rings, or twenty (door corners and sides)",
    )
    parser.add_argument("--max-view-deg", type=float, default=90.0, help="rings seen within this of face-on")
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args()
    if args.walkaround:
        markers = CABINET_WIDE if args.layout == "wide" else None
        walkaround(args.seeds, 600 if args.frames == 150 else args.frames, markers, args.max_view_deg, args.first_seed)
        return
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


def walkaround(
    seeds: int, frames: int, markers: Path | None = None, max_view_deg: float = 90.0, first_seed: int = 0
) -> None:
    """Issue 26's must-show, per seed (thresholds: fx, fy 0.1 %, cx, cy 0.5 px, rings 1 mm, tracking 1.3 x)."""
    print("seed | fx err (std) % | fy err (std) % | cx err (std) px | cy err (std) px | k1 err (std) | "
          "rings: worst |err| mm, worst |err|/std | flag err/std | track RMS exact, calibrated mm (ratio)")  # fmt: skip
    z = []
    with tempfile.TemporaryDirectory() as folder:
        for seed in range(first_seed, first_seed + seeds):
            r = cabinet_case(Path(folder) / str(seed), seed, frames=frames, markers=markers, max_view_deg=max_view_deg)
            e, s = r["intrinsics_error"], r["intrinsics_std"]
            true = r["camera"][0]
            rings = np.concatenate(list(r["ring_error"].values()))
            ring_z = rings / np.concatenate(list(r["ring_std"].values()))
            worst = max(np.linalg.norm(v) for v in r["ring_error"].values())
            flag_z = r["flag_error"] / r["flag_std"]
            z.extend([*(e / s), *ring_z, flag_z])
            rms = r["rms"]
            print(f"{seed} | {100 * e[0] / true.fx:+.3f} ({100 * s[0] / true.fx:.3f}) | "
                  f"{100 * e[1] / true.fy:+.3f} ({100 * s[1] / true.fy:.3f}) | {e[2]:+.2f} ({s[2]:.2f}) | "
                  f"{e[3]:+.2f} ({s[3]:.2f}) | {e[4]:+.4f} ({s[4]:.4f}) | {1e3 * worst:.3f}, "
                  f"{np.abs(ring_z).max():.2f} | {flag_z:+.2f} | {1e3 * rms['exact']:.3f}, "
                  f"{1e3 * rms['calibrated']:.3f} ({rms['calibrated'] / rms['exact']:.2f})", flush=True)  # fmt: skip
    z = np.array(z)
    print(f"{len(z)} figures (fx..k2, ring coordinates, flag): within 3 sigma {100 * np.mean(np.abs(z) < 3):.1f} %, "
          f"mean (error/sigma)^2 {np.mean(z**2):.2f}, largest |error|/sigma {np.abs(z).max():.2f}")  # fmt: skip


if __name__ == "__main__":
    _ = vt
    main()
