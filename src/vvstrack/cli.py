"""The ``vvstrack`` command (DESIGN section 5).

Exit status 0 on success, 2 on bad input with one line on stderr naming the file and what is wrong,
130 when interrupted (files written so far stay valid).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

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
    detect.add_argument("--input", required=True)
    detect.add_argument("--camera", type=Path)
    detect.add_argument("--out", type=Path, default=Path("."))

    report = commands.add_parser("report", help="the paper's figures from an estimates file")
    report.add_argument("estimates", type=Path)
    report.add_argument("--truth", type=Path)
    report.add_argument("--out", type=Path, default=Path("."))
    return parser


def _output_folder(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(path, "--out", f"cannot create the folder ({error.strerror})") from None
    return path


def _track_detections(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .estimate import Estimator
    from .io.csv_files import EstimatesWriter, read_detections
    from .model import ArticulatedModel

    model = ArticulatedModel.from_markers_file(args.markers)
    camera = Camera.from_file(args.camera)
    frames = read_detections(args.detections, model.marker_names)
    out = _output_folder(args.out)
    estimator = Estimator(model, camera, mode=args.mode)
    counts = {"ok": 0, "degraded": 0, "lost": 0}
    unnamed = sum(len(frame.unnamed) for frame in frames)
    if unnamed:
        print(
            f"vvstrack: {args.detections}: {unnamed} detections have no marker name and were not used "
            "(naming unnamed detections is not available for CSV input yet)",
            file=sys.stderr,
        )
    start = time.perf_counter()
    with EstimatesWriter(out / "estimates.csv", model.joint_names) as sink:
        for frame in frames:
            state = estimator.update(frame.named, frame.t)
            counts[state.status] += 1
            sink.write(state)
    elapsed = time.perf_counter() - start
    print(
        f"vvstrack track: {len(frames)} frames, {counts['ok']} ok, {counts['degraded']} degraded, "
        f"{counts['lost']} lost; {1e6 * elapsed / len(frames):.0f} us per frame; wrote {out / 'estimates.csv'}"
    )
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.command == "demo":
        from .sim.demo import run_demo

        if args.seconds <= 0:
            raise InputError("argument", "--seconds", f"must be positive, got {args.seconds}")
        run_demo(_output_folder(args.out), seconds=args.seconds, stream=sys.stdout)
        return 0
    if args.command == "track":
        if args.fps <= 0:
            raise InputError("argument", "--fps", f"must be positive, got {args.fps}")
        if args.detections is not None:
            return _track_detections(args)
        raise InputError(args.input, "--input", "tracking from images needs the ring detector, not in this version")
    if args.command == "detect":
        raise InputError(args.input, "--input", "the ring detector is not in this version")
    raise InputError(args.estimates, "report", "figures are not in this version")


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
