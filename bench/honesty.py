"""Is the published covariance honest when the user's camera and markers files are not the truth? (issue 26)

Recordings of our own test cabinet (``tests/data/cabinet.*``: a revolute door with a continuous knob, a
prismatic tray on an unaligned axis, a virtual revolute flag), seen by a hand-held camera for 12 s at
30 Hz (``tests/realism.py``: the camera sways by centimetres and degrees, the door opens and closes, the
tray slides), 0.3 px Gaussian centre noise, named detections ``t,marker,u,v`` through
``vvstrack track --detections`` (the CLI, in-process). The detections are simulated with the TRUE camera
and marker positions; the tracker gets the USER's files (truth = file + error):

1. ``exact``: the files are the truth;
2. ``camera``: the true camera has fx +0.4 %, fy +0.3 %, cx +1.5 px, cy -1 px, k1 +0.01 over the file's;
3. ``placement``: each ring's true position is the file's + N(0, 1.5 mm) per axis of its link frame,
   drawn per recording;
4. ``both``.

Each seed is a new noise draw and a new placement draw (the same for every case). Pooled over the seeds,
per case: the share of frames ``ok`` (and its ratio to the exact files'), the position RMS over the ok
frames [mm], and for every parameter (x, y, z, rx, ry, rz of F_o in F_c, then each joint) the mean of
``(error / published std)^2`` over the ok frames (1 when honest) and the share of ok frames beyond 3 std
(0.27 % when honest and Gaussian); the worst parameter of each. The rotation error is the rotation vector
of ``R_est R_true^T`` in F_c, the convention of the estimates' ``std_rx..std_rz`` (the tangent error
``dtheta`` in F_o is ``R dtheta`` in F_c: ``bounds.camera_frame_pose_covariance``).

``--declare`` writes the files' uncertainty in them (the keys of issue 26, which the readers of before it
ignore): ``intrinsics_std: 0`` when the camera file is exact (when it is off it gives none, as a user's
file: the documented defaults of a checkerboard calibration apply, ``tests.realism.calibration_std``) and
``defaults: {position_std: ...}`` (0 or 1.5 mm). Without it the files carry no such key: the estimator's
defaults apply.

The outlier suite (same cabinet and motion, 4 recordings of 300 frames pooled, 0.5 px, exact files): one
named marker off by 20-50 px in 5 % of frames, two marker names swapped in 5 %, and unnamed detections
(the tracker names them) with a spurious point 2-6 px beside a ring in 5 %, as in
``tests/test_outliers.py``. Per case, over every published frame with an estimate (``ok`` and
``degraded``): the largest ``|error| / own std`` per parameter, the frames beyond 5 own std (any
parameter; how many of them ``ok``) and the position RMS / the clean run's.

Single recordings mislead: the placement draw moves a case's worst mean (e/std)^2 between 1.3 and 26 from
one recording to the next, hence the pooling. Issue 26's table was made at 0.5 px (``--noise 0.5``
reproduces its camera row).

Run: ``python bench/honesty.py [--seeds N] [--frames F] [--declare] [--noise PX] [--motion handheld|gentle]
[--outlier-seeds N] [--outlier-frames F] [--no-outliers]`` (about 10 s here). Importable (``import
bench.honesty`` from the repository's root): :func:`honesty` and :func:`outliers` return the figures the
tables print.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.cli import main as vvstrack  # noqa: E402
from vvstrack.io import DetectionsWriter, EstimatesTable, read_estimates  # noqa: E402
from vvstrack.rotations import matrices_from_quaternions_xyzw, rotation_vector_from_matrix  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from tests.realism import (  # noqa: E402
    CABINET_MARKERS,
    PLACEMENT_STD,
    handheld_trajectory,
    placed_model,
    record,
    true_camera,
    user_camera,
    write_user_files,
)
from tests.recordings import Frame, cabinet_trajectory  # noqa: E402

FPS = 30.0
NOISE_PX = 0.3
OUTLIER_NOISE_PX = 0.5
POSE = ("x", "y", "z", "rx", "ry", "rz")
#: case -> (camera file off, markers placed by hand)
CASES = {"exact": (False, False), "camera": (True, False), "placement": (False, True), "both": (True, True)}
#: motion -> trajectory(model, frames, fps): the hand-held camera's, or tests/recordings.py's gentle sway
MOTIONS = {"handheld": handheld_trajectory, "gentle": cabinet_trajectory}


@dataclass(frozen=True)
class Errors:
    """A run's errors against the truth, per frame.

    Attributes:
        parameters: names of the columns: x, y, z, rx, ry, rz, then the joints.
        status: (N,) published status.
        error: (N, 6 + n) estimate - truth (position [m], rotation vector of R_est R_true^T in F_c [rad],
            joints [m or rad], continuous joints modulo a turn); NaN where lost.
        std: (N, 6 + n) the published one-sigma of each (the estimates' std_ columns).
        error_px: (N,) the fit's RMS reprojection error [px] (NaN where lost).
    """

    parameters: tuple[str, ...]
    status: np.ndarray
    error: np.ndarray
    std: np.ndarray
    error_px: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """(N,) frames published ``ok``."""
        return self.status == "ok"

    @property
    def estimated(self) -> np.ndarray:
        """(N,) frames with an estimate (``ok`` and ``degraded``)."""
        return np.isin(self.status, ("ok", "degraded"))

    @property
    def ratio(self) -> np.ndarray:
        """(N, 6 + n) error / published std."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.error / self.std

    def position_norm(self) -> np.ndarray:
        """(N,) |position error| [m]."""
        return np.linalg.norm(self.error[:, :3], axis=1)

    @staticmethod
    def pooled(runs: list[Errors]) -> Errors:
        """The frames of several runs as one."""
        return Errors(
            runs[0].parameters,
            np.concatenate([r.status for r in runs]),
            np.vstack([r.error for r in runs]),
            np.vstack([r.std for r in runs]),
            np.concatenate([r.error_px for r in runs]),
        )


@dataclass(frozen=True)
class CaseFigures:
    """One case of :func:`honesty`, pooled over its recordings.

    Attributes:
        case: ``exact``, ``camera``, ``placement`` or ``both``.
        frames: frames pooled (recordings x frames each).
        ok_share: share of frames ``ok``.
        ok_vs_exact: ok_share / the exact files' (NaN when that case was not run).
        position_rms_mm: RMS of |position error| over the ok frames [mm].
        error_px: median RMS reprojection error of the ok frames [px] (what the files' errors add to the noise).
        mean_z2: parameter -> mean of (error / std)^2 over the ok frames.
        beyond_3: parameter -> share of ok frames with |error| > 3 std.
    """

    case: str
    frames: int
    ok_share: float
    ok_vs_exact: float
    position_rms_mm: float
    error_px: float
    mean_z2: dict[str, float]
    beyond_3: dict[str, float]

    @property
    def worst_mean_z2(self) -> tuple[str, float]:
        """(parameter, value) of the largest mean (error / std)^2."""
        name = max(self.mean_z2, key=lambda k: self.mean_z2[k])
        return name, self.mean_z2[name]

    @property
    def worst_beyond_3(self) -> tuple[str, float]:
        """(parameter, share) of the largest share beyond 3 std."""
        name = max(self.beyond_3, key=lambda k: self.beyond_3[k])
        return name, self.beyond_3[name]


@dataclass(frozen=True)
class OutlierFigures:
    """One case of :func:`outliers`, over every frame with an estimate.

    Attributes:
        case: the corruption.
        corrupted: frames corrupted.
        ok: frames ``ok``.
        estimated: frames with an estimate (``ok`` and ``degraded``).
        max_ratio: parameter -> largest |error| / own std over the estimated frames.
        beyond_5: estimated frames with some parameter beyond 5 own std.
        beyond_5_ok: of them, frames ``ok``.
        rms_vs_clean: position RMS over the estimated frames / the clean run's.
    """

    case: str
    corrupted: int
    ok: int
    estimated: int
    max_ratio: dict[str, float]
    beyond_5: int
    beyond_5_ok: int
    rms_vs_clean: float

    @property
    def worst(self) -> tuple[str, float]:
        """(parameter, value) of the largest |error| / own std."""
        name = max(self.max_ratio, key=lambda k: self.max_ratio[k])
        return name, self.max_ratio[name]


def track(
    out: Path, camera_yaml: Path, markers_yaml: Path, frames: list[list[tuple[str, float, float]]]
) -> EstimatesTable:
    """``vvstrack track --detections`` (in-process) on the frames' rows (marker or "", u, v); the estimates."""
    out.mkdir(parents=True, exist_ok=True)
    with DetectionsWriter(out / "detections.csv") as writer:
        for k, rows in enumerate(frames):
            writer.write(k / FPS, rows)
    argv = ["track", "--markers", str(markers_yaml), "--camera", str(camera_yaml)]
    argv += ["--detections", str(out / "detections.csv"), "--no-bag", "--out", str(out)]
    messages = io.StringIO()
    with contextlib.redirect_stdout(messages), contextlib.redirect_stderr(messages):
        status = vvstrack(argv)
    if status != 0:
        raise RuntimeError(f"vvstrack {' '.join(argv)} exited with {status}: {messages.getvalue().strip()}")
    return read_estimates(out / "estimates.csv")


def errors(model: vt.ArticulatedModel, table: EstimatesTable, recording: list[Frame]) -> Errors:
    """The table's errors against the recording's truth, and its published one-sigma."""
    q = table.configurations()
    truth = np.array([f.q for f in recording])
    n = len(model.joint_names)
    error = np.full((len(truth), 6 + n), np.nan)
    error[:, :3] = q[:, :3] - truth[:, :3]
    estimated = np.all(np.isfinite(q[:, :7]), axis=1)
    R_est = matrices_from_quaternions_xyzw(np.where(estimated[:, None], q[:, 3:7], [0.0, 0.0, 0.0, 1.0]))
    R_true = matrices_from_quaternions_xyzw(truth[:, 3:7])
    for k in np.flatnonzero(estimated):
        error[k, 3:6] = rotation_vector_from_matrix(R_est[k] @ R_true[k].T)  # F_c, as std_rx..std_rz
    error[:, 6:] = q[:, 7:] - truth[:, 7:]
    for j, name in enumerate(model.joint_names):
        if model.joint_types[name] == "continuous":
            error[:, 6 + j] = np.angle(np.exp(1j * error[:, 6 + j]))
    parameters = (*POSE, *model.joint_names)
    std = np.column_stack([table[f"std_{name}"] for name in parameters])
    return Errors(parameters, np.asarray(table.status), error, std, np.asarray(table["error_px"], dtype=float))


def _rows(detections: dict[str, tuple[float, float]]) -> list[tuple[str, float, float]]:
    return [(name, u, v) for name, (u, v) in detections.items()]


def run_case(
    case: str,
    seed: int,
    frames: int,
    declare: bool,
    folder: Path,
    user_model: vt.ArticulatedModel,
    motion: str = "handheld",
    noise_px: float = NOISE_PX,
) -> Errors:
    """One recording of ``case`` (see the module docstring) with ``seed``'s noise and placement draws."""
    camera_off, placed = CASES[case]
    camera = user_camera()
    truth_camera = true_camera(camera) if camera_off else camera
    place = np.random.default_rng([seed, 1])
    truth_model = placed_model(CABINET_MARKERS, PLACEMENT_STD, place) if placed else user_model
    trajectory = MOTIONS[motion](user_model, frames, FPS)
    recording = record(truth_model, truth_camera, trajectory, noise_px, np.random.default_rng([seed, 0]), FPS)
    declared = {}
    if declare:
        declared = {
            # the camera that is off gives no intrinsics_std, as a user's file: the estimator's defaults apply
            "intrinsics_std": None if camera_off else 0.0,
            "position_std": PLACEMENT_STD if placed else 0.0,
        }
    camera_yaml, markers_yaml = write_user_files(folder, camera, CABINET_MARKERS, **declared)
    table = track(folder / "out", camera_yaml, markers_yaml, [_rows(f.detections) for f in recording])
    return errors(user_model, table, recording)


def figures(case: str, pooled: Errors, exact_ok_share: float = float("nan")) -> CaseFigures:
    """A case's figures from its pooled frames (see :class:`CaseFigures`)."""
    ok = pooled.ok
    z = pooled.ratio[ok]
    mean_z2 = {
        p: float(np.nanmean(z[:, i] ** 2)) if ok.any() else float("nan") for i, p in enumerate(pooled.parameters)
    }
    beyond = {
        p: float(np.mean(np.abs(z[:, i]) > 3.0)) if ok.any() else float("nan") for i, p in enumerate(pooled.parameters)
    }
    share = float(np.mean(ok))
    rms = float(np.sqrt(np.mean(pooled.position_norm()[ok] ** 2))) if ok.any() else float("nan")
    residual = float(np.median(pooled.error_px[ok])) if ok.any() else float("nan")
    return CaseFigures(case, len(ok), share, share / exact_ok_share, 1e3 * rms, residual, mean_z2, beyond)


def honesty(
    seeds: int = 8,
    frames: int = 360,
    declare: bool = False,
    cases: tuple[str, ...] = tuple(CASES),
    workdir: Path | None = None,
    motion: str = "handheld",
    noise_px: float = NOISE_PX,
) -> list[CaseFigures]:
    """The honesty table: per case, ``seeds`` recordings of ``frames`` frames, pooled.

    Args:
        seeds: recordings per case (seeds 0 .. seeds - 1: noise and placement draws).
        frames: frames per recording (30 Hz).
        declare: write the files' uncertainty in them (``intrinsics_std``, ``position_std``).
        cases: which of :data:`CASES`, in order.
        workdir: where the files and estimates go (default: a temporary folder, removed).
        motion: a key of :data:`MOTIONS`.
        noise_px: Gaussian noise of the centres, per coordinate [px].
    """
    with tempfile.TemporaryDirectory(prefix="vvstrack-honesty-") as scratch:
        root = Path(workdir or scratch)
        user_model = vt.ArticulatedModel.from_markers_file(CABINET_MARKERS)
        pooled = {
            case: Errors.pooled(
                [
                    run_case(case, s, frames, declare, root / case / f"seed{s}", user_model, motion, noise_px)
                    for s in range(seeds)
                ]
            )
            for case in cases
        }
    exact_share = float(np.mean(pooled["exact"].ok)) if "exact" in pooled else float("nan")
    return [figures(case, pooled[case], exact_share) for case in cases]


def corrupted_streams(recording: list[Frame], seed: int) -> dict[str, tuple[np.ndarray, list]]:
    """The outlier suite's streams of a recording: case -> ((N,) frames corrupted, rows per frame).

    As in ``tests/test_outliers.py``: one named marker moved by 20-50 px in a random direction, two named
    markers' names swapped, or (names left empty, the tracker names them) a spurious point 2-6 px beside
    a ring; each in 5 % of the frames, drawn from ``seed`` + 1, 2, 3.
    """
    frames = len(recording)
    streams: dict[str, tuple[np.ndarray, list]] = {
        "clean": (np.zeros(frames, dtype=bool), [_rows(f.detections) for f in recording])
    }
    rng = np.random.default_rng([seed, 1])
    corrupted, rows = rng.random(frames) < 0.05, []
    for frame, bad in zip(recording, corrupted):
        detections = dict(frame.detections)
        if bad:
            name = sorted(detections)[rng.integers(len(detections))]
            angle, size = rng.uniform(0, 2 * np.pi), rng.uniform(20, 50)
            u, v = detections[name]
            detections[name] = (u + size * np.cos(angle), v + size * np.sin(angle))
        rows.append(_rows(detections))
    streams["one marker off 20-50 px"] = (corrupted, rows)

    rng = np.random.default_rng([seed, 2])
    corrupted, rows = rng.random(frames) < 0.05, []
    for frame, bad in zip(recording, corrupted):
        detections = dict(frame.detections)
        if bad:
            a, b = rng.choice(sorted(detections), 2, replace=False)
            detections[a], detections[b] = detections[b], detections[a]
        rows.append(_rows(detections))
    streams["two names swapped"] = (corrupted, rows)

    rng = np.random.default_rng([seed, 3])
    corrupted, rows = rng.random(frames) < 0.05, []
    for frame, bad in zip(recording, corrupted):
        unnamed = [("", u, v) for u, v in frame.detections.values()]
        if bad:
            u, v = unnamed[rng.integers(len(unnamed))][1:]
            angle, gap = rng.uniform(0, 2 * np.pi), rng.uniform(2, 6)
            unnamed.append(("", u + gap * np.cos(angle), v + gap * np.sin(angle)))
        rows.append([unnamed[i] for i in rng.permutation(len(unnamed))])
    streams["unnamed + spurious point 2-6 px"] = (corrupted, rows)
    return streams


def outliers(
    frames: int = 300, declare: bool = False, seeds: int = 4, workdir: Path | None = None
) -> list[OutlierFigures]:
    """The outlier suite (see the module docstring) on ``seeds`` recordings of ``frames`` frames, pooled.

    Args:
        frames: frames per recording (30 Hz).
        declare: write ``intrinsics_std: 0`` and ``position_std: 0`` (the files are exact) in the files.
        seeds: recordings (seeds 0 .. seeds - 1: the noise draw and the corruptions' draws).
        workdir: where the files and estimates go (default: a temporary folder, removed).
    """
    model = vt.ArticulatedModel.from_markers_file(CABINET_MARKERS)
    camera = user_camera()
    trajectory = handheld_trajectory(model, frames, FPS)
    declared = {"intrinsics_std": 0.0, "position_std": 0.0} if declare else {}
    runs: dict[str, list[Errors]] = {}
    corrupted: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="vvstrack-outliers-") as scratch:
        root = Path(workdir or scratch)
        for seed in range(seeds):
            recording = record(model, camera, trajectory, OUTLIER_NOISE_PX, np.random.default_rng([seed, 0]), FPS)
            for k, (case, (bad, rows)) in enumerate(corrupted_streams(recording, seed).items()):
                folder = root / f"seed{seed}" / f"case{k}"
                camera_yaml, markers_yaml = write_user_files(folder, camera, CABINET_MARKERS, **declared)
                table = track(folder / "out", camera_yaml, markers_yaml, rows)
                runs.setdefault(case, []).append(errors(model, table, recording))
                corrupted[case] = corrupted.get(case, 0) + int(bad.sum())
    results, clean_rms = [], float("nan")
    for case, case_runs in runs.items():
        run = Errors.pooled(case_runs)
        estimated = run.estimated
        rms = float(np.sqrt(np.mean(run.position_norm()[estimated] ** 2)))
        clean_rms = rms if case == "clean" else clean_rms
        ratio = np.abs(run.ratio[estimated])
        beyond = np.any(ratio > 5.0, axis=1)
        results.append(
            OutlierFigures(
                case,
                corrupted[case],
                int(run.ok.sum()),
                int(estimated.sum()),
                {p: float(np.nanmax(ratio[:, i])) for i, p in enumerate(run.parameters)},
                int(beyond.sum()),
                int((beyond & run.ok[estimated]).sum()),
                rms / clean_rms,
            )
        )
    return results


def _percent(share: float) -> str:
    return f"{100 * share:.1f} %"


def print_honesty(table: list[CaseFigures]) -> None:
    """The summary table and the per-parameter one."""
    print(f"{'case':<10} {'frames':>6} {'ok':>8} {'ok/exact':>8} {'pos RMS':>9} {'e_px':>5}  "
          f"{'worst mean (e/std)^2':>24}  {'worst share > 3 std':>24}")  # fmt: skip
    for c in table:
        (zn, zv), (bn, bv) = c.worst_mean_z2, c.worst_beyond_3
        print(f"{c.case:<10} {c.frames:>6} {_percent(c.ok_share):>8} {c.ok_vs_exact:>8.3f} "
              f"{c.position_rms_mm:>6.2f} mm "
              f"{c.error_px:>5.2f}  {zv:>12.2f} ({zn:>10})  {_percent(bv):>12} ({bn:>10})")  # fmt: skip
    parameters = list(table[0].mean_z2)
    print("\nper parameter, mean (e/std)^2 | share > 3 std, over the ok frames:")
    print(f"{'case':<10} " + " ".join(f"{p:>17}" for p in parameters))
    for c in table:
        cells = (f"{c.mean_z2[p]:>7.2f} | {_percent(c.beyond_3[p]):>7}" for p in parameters)
        print(f"{c.case:<10} " + " ".join(f"{cell:>17}" for cell in cells))


def print_outliers(table: list[OutlierFigures]) -> None:
    """The outlier suite's table."""
    print(f"{'case':<32} {'corrupt':>7} {'ok':>4} {'est':>4} {'worst |e|/std':>24} {'> 5 std':>8} "
          f"{'(ok)':>5} {'RMS/clean':>9}")  # fmt: skip
    for c in table:
        name, value = c.worst
        print(f"{c.case:<32} {c.corrupted:>7} {c.ok:>4} {c.estimated:>4} {value:>11.1f} ({name:>10}) "
              f"{c.beyond_5:>8} {c.beyond_5_ok:>5} {c.rms_vs_clean:>9.2f}")  # fmt: skip
    parameters = list(table[0].max_ratio)
    print("\nper parameter, largest |e|/std over the frames with an estimate:")
    print(f"{'case':<32} " + " ".join(f"{p:>10}" for p in parameters))
    for c in table:
        print(f"{c.case:<32} " + " ".join(f"{c.max_ratio[p]:>10.1f}" for p in parameters))


def _revision() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="recordings per case (default 8)")
    parser.add_argument("--frames", type=int, default=360, help="frames per recording, 30 Hz (default 360: 12 s)")
    parser.add_argument("--declare", action="store_true", help="write intrinsics_std and position_std in the files")
    parser.add_argument("--motion", choices=tuple(MOTIONS), default="handheld",
                        help="handheld (default) or gentle (tests/recordings.py's nearly still view)")  # fmt: skip
    parser.add_argument("--noise", type=float, default=NOISE_PX, help=f"centre noise [px] (default {NOISE_PX})")
    parser.add_argument("--outlier-frames", type=int, default=300, help="frames of the outlier suite (default 300)")
    parser.add_argument("--outlier-seeds", type=int, default=4, help="recordings of the outlier suite (default 4)")
    parser.add_argument("--no-outliers", action="store_true", help="skip the outlier suite")
    args = parser.parse_args(argv)
    command = "python bench/honesty.py " + " ".join(sys.argv[1:] if argv is None else argv)
    where = Path(vt.__file__).parent
    print(f"$ {command.strip()}\n(vvstrack {vt.__version__} from {where}; this repository at {_revision()})\n")
    start = time.perf_counter()
    declaring = "declaring" if args.declare else "not declaring"
    print(f"Honesty: {args.seeds} recordings x {args.frames} frames per case, {args.motion} motion, "
          f"{args.noise} px noise, files {declaring} their uncertainty")  # fmt: skip
    print_honesty(honesty(args.seeds, args.frames, args.declare, motion=args.motion, noise_px=args.noise))
    print("(honest: mean (e/std)^2 = 1, 0.27 % beyond 3 std)")
    if not args.no_outliers:
        print(f"\nOutliers: {args.outlier_seeds} recordings x {args.outlier_frames} frames, {OUTLIER_NOISE_PX} px "
              "noise, exact files, pooled")  # fmt: skip
        print_outliers(outliers(args.outlier_frames, args.declare, args.outlier_seeds))
    print(f"\n({time.perf_counter() - start:.0f} s wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
