"""The ``vvstrack`` command (DESIGN section 5).

Exit status 0 on success, 2 on bad input with one line on stderr naming the file and what is wrong,
130 when interrupted (files written so far stay valid).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np

from .exceptions import InputError, VvstrackError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for any bad input
        self.exit(2, f"vvstrack: {message} (see vvstrack {self.prog.split()[-1]} --help)\n")


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vvstrack", description="Configuration of articulated objects from ring markers.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"vvstrack {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    demo = commands.add_parser("demo", help="the paper's drawer experiment, simulated")
    demo.add_argument("--out", type=Path, default=Path("vvstrack-demo"), help="output folder")
    demo.add_argument("--seconds", type=float, default=15.0, help="length of the run [s]")
    demo.add_argument("--no-render", action="store_true", help="projected centres with noise, no OpenGL")

    track = commands.add_parser("track", help="estimate the configuration frame by frame")
    track.add_argument("--markers", type=Path, required=True, help="markers file (YAML)")
    track.add_argument("--camera", type=Path, required=True, help="camera file (ROS or OpenCV YAML)")
    source = track.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", help="video, image folder or bag")
    source.add_argument("--detections", type=Path, help="detections CSV (t,marker,u,v)")
    track.add_argument("--mode", choices=("converge", "paper"), default="converge")
    track.add_argument("--fps", type=float, default=30.0, help="frame rate when frames carry no timestamps")
    track.add_argument("--out", type=Path, default=Path("."), help="output folder")

    detect = commands.add_parser("detect", help="detect ring markers")
    detect.add_argument("--input", required=True, help="image, image folder or video")
    detect.add_argument("--camera", type=Path, help="camera file: undistorted fits, and 3D with --diameter")
    detect.add_argument("--ratio", type=float, default=0.4, help="inner / outer diameter of the rings")
    detect.add_argument("--diameter", type=float, help="outer diameter of the rings [m] (3D columns)")
    detect.add_argument("--fps", type=float, default=30.0, help="frame rate when frames carry no timestamps")
    detect.add_argument("--out", type=Path, default=Path("."), help="output folder")

    report = commands.add_parser("report", help="the paper's figures from estimates files")
    report.add_argument("estimates", type=Path, nargs="+", help="estimates CSV (several: one series each)")
    report.add_argument("--truth", type=Path, help="truth CSV (t, pose, joints[, command]) to draw beside")
    report.add_argument("--out", type=Path, default=Path("."), help="output folder")
    return parser


def _output_folder(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(path, "--out", f"cannot create the folder ({error.strerror})") from None
    return path


def _track_detections(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .detect.rings import Detections
    from .estimate import Estimator
    from .io.csv_files import EstimatesWriter, read_detections
    from .model import ArticulatedModel
    from .track import Tracker

    model = ArticulatedModel.from_markers_file(args.markers)
    camera = Camera.from_file(args.camera)
    frames = read_detections(args.detections, model.marker_names)
    out = _output_folder(args.out)
    estimator = Estimator(model, camera, mode=args.mode)
    tracker: Tracker | None = None  # names frames of unnamed detections (prediction, then PnP search)
    counts: Counter[str] = Counter()
    start = time.perf_counter()
    with EstimatesWriter(out / "estimates.csv", model.joint_names) as sink:
        for frame in frames:
            if frame.named or not len(frame.unnamed):
                state = estimator.update(frame.named, frame.t)
            else:
                tracker = tracker or Tracker(model, camera, mode=args.mode)
                state = tracker.process_detections(Detections.from_centres(frame.unnamed), frame.t)
            counts[state.status] += 1
            sink.write(state)
    elapsed = time.perf_counter() - start
    summary = ", ".join(f"{counts[s]} {s}" for s in ("ok", "degraded", "lost", "ambiguous") if counts[s] or s == "ok")
    print(
        f"vvstrack track: {len(frames)} frames, {summary}; {1e6 * elapsed / len(frames):.0f} us per frame; "
        f"wrote {out / 'estimates.csv'}"
    )
    return 0


def _check_size(camera: object, image: object, source: str) -> None:
    height, width = image.shape[:2]  # type: ignore[attr-defined]
    if (width, height) != (camera.width, camera.height):  # type: ignore[attr-defined]
        raise InputError(
            source,
            "image size",
            f"{width} x {height} px, but the camera file is for {camera.width} x {camera.height}",  # type: ignore[attr-defined]
        )


def _detect(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .detect.rings import RingDetector
    from .io.csv_files import DetectionsWriter
    from .io.sources import FrameSource

    source = FrameSource(args.input, args.fps)
    camera = Camera.from_file(args.camera) if args.camera is not None else None
    if args.diameter is not None and camera is None:
        raise InputError("argument", "--diameter", "3D positions need the camera too (--camera)")
    detector = RingDetector(args.ratio, camera=camera, outer_diameter=args.diameter)
    with_3d = camera is not None and args.diameter is not None
    extra = ["quality", "diameter_px"] + (["x", "y", "z", "nx", "ny", "nz"] if with_3d else [])
    out = _output_folder(args.out)
    counts = []
    start = time.perf_counter()
    with DetectionsWriter(out / "detections.csv", extra) as sink:
        for frame in source:
            if camera is not None:
                _check_size(camera, frame.image, frame.name)
            rings = detector.detect(frame.image)
            extras = np.column_stack((rings.quality, rings.diameters))
            if with_3d:
                extras = np.column_stack((extras, rings.positions[:, 0], rings.normals[:, 0]))
            sink.write(frame.t, [("", u, v) for u, v in rings.centres], extras.tolist())
            counts.append(len(rings))
    elapsed = time.perf_counter() - start
    print(
        f"vvstrack detect: {len(counts)} frames, {sum(counts)} rings ({min(counts)} to {max(counts)} per frame); "
        f"{1e3 * elapsed / len(counts):.1f} ms per frame; wrote {out / 'detections.csv'}"
    )
    return 0


def _track_images(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .io.csv_files import DetectionsWriter, EstimatesWriter
    from .io.sources import FrameSource
    from .model import ArticulatedModel
    from .track import Tracker

    model = ArticulatedModel.from_markers_file(args.markers)
    camera = Camera.from_file(args.camera)
    source = FrameSource(args.input, args.fps)
    tracker = Tracker(model, camera, mode=args.mode)
    out = _output_folder(args.out)
    counts: Counter[str] = Counter()
    start = time.perf_counter()
    with (
        EstimatesWriter(out / "estimates.csv", model.joint_names) as estimates,
        DetectionsWriter(out / "detections.csv", ["quality", "x", "y", "z"]) as detections,
    ):
        for frame in source:
            _check_size(camera, frame.image, frame.name)
            state = tracker.process(frame.image, frame.t)
            counts[state.status] += 1
            estimates.write(state)
            rings = tracker.detections
            if rings is not None and len(rings):
                rows = [(name or "", u, v) for name, (u, v) in zip(tracker.names, rings.centres)]
                extras = np.column_stack((rings.quality, rings.positions[:, 0]))
                detections.write(frame.t, rows, extras.tolist())
    frames = sum(counts.values())
    elapsed = time.perf_counter() - start
    summary = ", ".join(f"{counts[s]} {s}" for s in ("ok", "degraded", "lost", "ambiguous") if counts[s] or s == "ok")
    print(
        f"vvstrack track: {frames} frames, {summary}; {1e3 * elapsed / max(frames, 1):.1f} ms per frame; "
        f"wrote {out / 'estimates.csv'} and {out / 'detections.csv'}"
    )
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.command == "demo":
        from .sim.demo import run_demo

        if args.seconds <= 0:
            raise InputError("argument", "--seconds", f"must be positive, got {args.seconds}")
        run_demo(_output_folder(args.out), seconds=args.seconds, render=not args.no_render, stream=sys.stdout,
                 progress=sys.stderr)  # fmt: skip
        return 0
    if args.command == "track":
        if args.fps <= 0:
            raise InputError("argument", "--fps", f"must be positive, got {args.fps}")
        if args.detections is not None:
            return _track_detections(args)
        return _track_images(args)
    if args.command == "detect":
        return _detect(args)
    from .report import report

    written = report(args.estimates, _output_folder(args.out), args.truth)
    print(f"vvstrack report: wrote {', '.join(str(path) for path in written)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vvstrack`` command; returns the exit status."""
    args = _build_parser().parse_args(argv)
    try:
        return _run(args)
    except InputError as error:
        print(f"vvstrack: {error}", file=sys.stderr)
        return 2
    except VvstrackError as error:
        print(f"vvstrack: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("vvstrack: interrupted; the files written so far are complete up to the last frame", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
