"""The ``vvstrack`` command (DESIGN section 5).

Exit status 0 on success, 2 on bad input with one line on stderr naming the file and what is wrong,
130 when interrupted (files written so far stay valid).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from .exceptions import InputError, VvstrackError

if TYPE_CHECKING:
    from .camera import Camera
    from .estimate import Estimator, State
    from .io.sources import Frame
    from .model import ArticulatedModel

#: What each optional command needs beyond the core install, and the extra that brings it.
EXTRAS = {
    "demo": ("demo", ("mujoco", "matplotlib")),
    "report": ("demo", ("matplotlib",)),
    "design": ("demo", ("matplotlib",)),
    "calibrate": ("demo", ("matplotlib",)),
    "sheet": ("demo", ("matplotlib",)),
}


class _Parser(argparse.ArgumentParser):
    """One line and exit 2 on a bad argument, as for any bad input, pointing at the command's help."""

    def error(self, message: str) -> None:  # self.prog: "vvstrack", or "vvstrack track" for a command's parser
        self.exit(2, f"vvstrack: {message} (see {self.prog} --help)\n")

    def parse_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:  # found by this top parser, after the command's: point at the command's help
            command = getattr(namespace, "command", None)
            prog = f"{self.prog} {command}" if command else self.prog
            self.exit(2, f"vvstrack: unrecognized arguments: {' '.join(extras)} (see {prog} --help)\n")
        return namespace


def _number(low: float, high: float, unit: str) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is not a number") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"{text[:40]} is not between {low:g} and {high:g} {unit}")
        return value

    return parse


def version_text() -> str:
    """``vvstrack 0.3.0 (core: gcc 12.2.0, Eigen 3.4.1, C++ 201703)``: the package and its compiled core's build."""
    from . import __version__, _core

    info = _core.build_info()
    return f"vvstrack {__version__} (core: {info['compiler']}, Eigen {info['eigen']}, C++ {info['cplusplus']})"


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vvstrack", description="Configuration of articulated objects from ring markers.")
    parser.add_argument("--version", action="version", version=version_text())
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    demo = commands.add_parser("demo", help="the paper's drawer experiment (or a robot arm), simulated")
    demo.add_argument("--scene", choices=("printer", "arm"), default="printer",
                      help="printer: the paper's closed-loop drawer; arm: a robot arm, identical rings")  # fmt: skip
    demo.add_argument("--out", type=Path, default=None, help="output folder (default: vvstrack-demo[-arm])")
    demo.add_argument("--seconds", type=_number(1 / 30, 3600, "s"), default=None,
                      help="length of the run [s] (default: 15 for the printer, 10 for the arm)")  # fmt: skip
    frames = demo.add_mutually_exclusive_group()
    frames.add_argument("--no-render", action="store_true", help="projected centres with noise, no OpenGL")
    frames.add_argument("--clean", action="store_true",
                        help="the bare renders, without the camera model (by default each frame gets a real camera's "
                        "shot and read noise, vignetting, a slight defocus and the motion blur of a 10 ms exposure: "
                        "vvstrack.sim.sensor.SensorModel)")  # fmt: skip

    track = commands.add_parser("track", help="estimate the configuration frame by frame")
    track.add_argument("--markers", type=Path, required=True, action="append",
                       help="markers file (YAML); repeat it for several objects in one stream")  # fmt: skip
    track.add_argument("--camera", type=Path, help="camera file (ROS or OpenCV YAML); default: the bag's CameraInfo")
    source = track.add_mutually_exclusive_group(required=True)
    source.add_argument("--input", help="video, image folder, image, ROS 1/2 bag (.bag, .mcap, folder) or camera index")
    source.add_argument("--detections", type=Path, help="detections CSV (t,marker,u,v)")
    track.add_argument("--mode", choices=("converge", "paper", "filter", "smooth"), default="converge")
    track.add_argument("--fps", type=_number(1e-3, 1e5, "frames/s"), default=30.0,
                       help="frame rate when frames carry no timestamps")  # fmt: skip
    track.add_argument("--pixel-sigma", type=_number(1e-4, 100, "px"), default=None,
                       help="the detector's noise per coordinate [px], if known (default: measured)")  # fmt: skip
    track.add_argument("--lock", action="append", metavar="NAME=VALUE",
                       help="keep a joint at a value, not estimated (repeat for several)")  # fmt: skip
    track.add_argument("--image-topic", help="image topic of the bag (when it has several)")
    track.add_argument("--camera-frame", help="frame_id of the camera in the output bag (default: the input's)")
    track.add_argument("--overlay", action="store_true", help="also write overlay.mp4: the model on the frames")
    track.add_argument("--no-bag", action="store_true", help="do not write the ROS 2 bag of the estimates")
    track.add_argument("--out", type=Path, default=Path("."), help="output folder")

    detect = commands.add_parser("detect", help="detect ring markers")
    detect.add_argument("--input", required=True, help="image, image folder, video, bag or camera index")
    detect.add_argument("--camera", type=Path, help="camera file: undistorted fits, and 3D with --diameter")
    detect.add_argument(
        "--ratio", type=_number(0.06, 0.94, ""), default=0.4, help="inner / outer diameter of the rings"
    )
    detect.add_argument("--diameter", type=_number(1e-4, 100, "m"), help="outer diameter of the rings [m] (3D columns)")
    detect.add_argument("--fps", type=_number(1e-3, 1e5, "frames/s"), default=30.0,
                        help="frame rate when frames carry no timestamps")  # fmt: skip
    detect.add_argument("--image-topic", help="image topic of the bag (when it has several)")
    detect.add_argument("--out", type=Path, default=Path("."), help="output folder")

    ros = commands.add_parser("ros", help="a live node: images from a ROS topic in, estimates out")
    ros.add_argument("--markers", type=Path, required=True, help="markers file (YAML)")
    ros.add_argument("--camera", type=Path, help="camera file (ROS or OpenCV YAML); default: the CameraInfo topic")
    ros.add_argument("--image-topic", required=True, help="sensor_msgs Image or CompressedImage topic")
    ros.add_argument("--camera-info-topic", help="CameraInfo topic (default: camera_info beside the image topic)")
    ros.add_argument("--ros", type=int, choices=(1, 2), default=1, help="ROS 1 (a ROS master) or ROS 2 (DDS)")
    ros.add_argument("--mode", choices=("converge", "paper", "filter"), default="converge",
                     help="filter: also the twist topic and the joint rates (smooth is offline: track)")  # fmt: skip
    ros.add_argument("--pixel-sigma", type=_number(1e-4, 100, "px"), default=None,
                     help="detector noise per coordinate [px] if known; default: estimated")  # fmt: skip
    ros.add_argument("--lock", action="append", metavar="NAME=VALUE",
                     help="keep a joint at a value, not estimated (repeat for several)")  # fmt: skip
    ros.add_argument("--record", type=Path, help="also write the CSV files and the bag of 'vvstrack track' here")
    ros.add_argument("--seconds", type=_number(1e-3, 1e9, "s"), default=None, help="stop after this long [s]")
    ros.add_argument("--node-name", default="vvstrack", help="the node's name (ROS 1)")

    design = commands.add_parser("design", help="how well a marker layout can be estimated; a better layout")
    design.add_argument("--markers", type=Path, required=True, help="markers file (YAML)")
    design.add_argument("--camera", type=Path, required=True, help="camera file (ROS or OpenCV YAML)")
    design.add_argument("--views", type=Path, help="views file (views: [...] or grid: {...}); default: a grid "
                        "around the markers file's initial guess")  # fmt: skip
    design.add_argument("--noise", type=_number(1e-4, 100, "px"), default=0.5, help="pixel noise per coordinate [px]")
    design.add_argument("--max-view-angle", type=_number(1, 89.9, "deg"), default=60.0,
                        help="largest angle from face-on at which a ring is detected [deg]")  # fmt: skip
    design.add_argument("--candidates", help="N candidate ring sites to sample on the meshes, or a YAML file of them")
    design.add_argument("--select", type=int, help="how many rings to choose among the candidates")
    design.add_argument("--targets", type=float, nargs=4, metavar=("POS_MM", "ROT_DEG", "PRISMATIC_MM", "REVOLUTE_DEG"),
                        default=(1.0, 0.1, 1.0, 0.2), help="target one-sigma of each kind of parameter")  # fmt: skip
    design.add_argument("--keep", action="store_true", help="keep the markers file's own markers in the design")
    design.add_argument("--seed", type=int, default=0, help="seed of the candidate sampling")
    design.add_argument("--out", type=Path, default=Path("."), help="output folder")

    calibrate = commands.add_parser("calibrate", help="where the markers really are, from a recording")
    calibrate.add_argument("--markers", type=Path, required=True, help="markers file with calibrate: true on some")
    calibrate.add_argument(
        "--camera", type=Path, help="camera file (ROS or OpenCV YAML); default: the bag's CameraInfo"
    )
    recording = calibrate.add_mutually_exclusive_group(required=True)
    recording.add_argument("--input", help="video, image folder or ROS 1/2 bag of the recording")
    recording.add_argument("--detections", type=Path, help="detections CSV (t,marker,u,v)")
    calibrate.add_argument("--fps", type=_number(1e-3, 1e5, "frames/s"), default=30.0,
                           help="frame rate when frames carry no timestamps")  # fmt: skip
    calibrate.add_argument("--image-topic", help="image topic of the bag (when it has several)")
    calibrate.add_argument("--intrinsics", action="store_true",
                           help="also refine fx, fy, cx, cy, k1, k2: writes DIR/calibrated.camera.yaml")  # fmt: skip
    calibrate.add_argument("--out", type=Path, default=Path("."), help="output folder")

    sheet = commands.add_parser("sheet", help="the markers file's rings at 1:1, to print (PDF or SVG)")
    sheet.add_argument("--markers", type=Path, required=True, help="markers file (YAML)")
    sheet.add_argument("--out", type=Path, required=True, help="sheet.pdf (every page) or sheet.svg (a file per page)")
    sheet.add_argument("--page", choices=("a4", "letter"), default="a4", help="paper size (default: a4)")

    init = commands.add_parser("init", help="a first markers file from a URDF: ring sites chosen by the designer")
    init.add_argument("--urdf", type=Path, required=True, help="the object's URDF")
    init.add_argument("--camera", type=Path, required=True, help="camera file (ROS or OpenCV YAML)")
    init.add_argument("--rings", type=int, help="how many rings (default: 4 + 2 per joint of the object)")
    init.add_argument("--views", type=Path, help="views file in the root link's frame (views: [...] or grid: {...}); "
                      "default: in front, +-30 deg, three distances, the joints over their ranges")  # fmt: skip
    init.add_argument("--out", type=Path, required=True, help="the markers file to write (YAML)")
    init.add_argument("--diameter", type=_number(1e-3, 10, "m"), default=0.04, help="outer diameter of the rings [m]")
    init.add_argument("--ratio", type=_number(0.06, 0.94, ""), default=0.4, help="inner / outer diameter of the rings")
    init.add_argument("--package-path", action="append", metavar="NAME=DIR",
                      help="folder of a package:// package (default: found as ROS finds it)")  # fmt: skip
    init.add_argument("--front", type=float, nargs=3, default=(1.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                      help="the object's front in its root link's frame, for the default views")  # fmt: skip
    init.add_argument("--up", type=float, nargs=3, default=(0.0, 0.0, 1.0), metavar=("X", "Y", "Z"),
                      help="the object's up in its root link's frame (default: +z)")  # fmt: skip
    init.add_argument("--candidates", type=int, default=200, help="candidate ring sites to sample on the surfaces")
    init.add_argument("--prior-std", type=_number(1e-5, 1, "m"), default=0.005,
                      help="one-sigma of a ring placed by hand [m] (each ring's prior_std and std)")  # fmt: skip
    init.add_argument("--seed", type=int, default=0, help="seed of the candidate sampling")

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


def _status_summary(counts: Counter[str]) -> str:
    """``"58 ok, 2 lost"``: the count of each status that occurred (ok always)."""
    return ", ".join(f"{counts[s]} {s}" for s in ("ok", "degraded", "lost", "ambiguous") if counts[s] or s == "ok")


def _in_order(source: Iterable[Frame]) -> Iterator[Frame]:
    """The source's frames, refusing one whose timestamp does not come after the previous one's."""
    last = -math.inf
    for frame in source:
        if not (math.isfinite(frame.t) and frame.t > last):
            where = getattr(source, "path", "input")
            raise InputError(
                where, frame.name, f"timestamp {frame.t!r} s does not come after the frame before ({last} s)"
            )
        last = frame.t
        yield frame


def _require_extra(command: str) -> None:
    """Refuse a command whose optional dependencies are not installed, naming the extra."""
    if command not in EXTRAS:
        return
    extra, modules = EXTRAS[command]
    missing = [module for module in modules if importlib.util.find_spec(module) is None]
    if missing:
        raise InputError(
            "install", f"vvstrack {command}", f"needs {', '.join(missing)}: pip install 'vvstrack[{extra}]'"
        )


def _locks(pairs: Sequence[str] | None) -> dict[str, float]:
    """``--lock NAME=VALUE`` pairs as joint name -> value."""
    locks: dict[str, float] = {}
    for pair in pairs or ():
        name, equals, text = pair.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not equals or not name or not math.isfinite(value):
            raise InputError("argument", "--lock", f"expected NAME=VALUE with a finite number, got {pair!r}")
        locks[name] = value
    return locks


def _model_locks(model: ArticulatedModel, pairs: Sequence[str] | None) -> dict[str, float]:
    """``--lock`` pairs as :func:`_locks`, a mimic joint refused in one line (the estimator knows no such joint)."""
    locks = _locks(pairs)
    for name in locks:
        if name in model.mimic_joints:
            driver = model.mimic_joints[name][0]
            raise InputError("argument", f"--lock {name}", f"{name} is a mimic joint that follows {driver}; it cannot "
                             f"be locked on its own: lock {driver} instead")  # fmt: skip
    return locks


def _note_unobservable(model: ArticulatedModel, locks: Mapping[str, float]) -> None:
    """One line, once, for the joints no marker can ever observe (and ``--lock`` did not lock)."""
    joints = [name for name in model.unobservable_joints if name not in locks]
    if joints:
        _say(
            f"vvstrack: note: no marker moves with {', '.join(joints)}: never observable, so every "
            "frame is degraded; lock them (locked_joints, --lock) or leave them out (ignored_joints) in the markers"
            " file"
        )


def _uncertainty_note(model: ArticulatedModel, camera: Camera | None, camera_file: Path | str | None) -> str:
    """The line saying which documented defaults stand for the camera's or the rings' uncertainty ("" if none).

    ``track`` prints it with its summary on stdout (stderr is for the one line of an error), the ROS node
    on stderr when it starts.
    """
    from .camera import DEFAULT_CENTRE_STD_PX, DEFAULT_FOCAL_STD, DEFAULT_RADIAL_STD
    from .markers_file import DEFAULT_POSITION_STD

    parts = []
    if camera is None or camera.uses_default_std:
        where = Path(camera_file).name if camera_file is not None else "the CameraInfo"
        parts.append(
            f"{where} gives no intrinsics_std: a checkerboard calibration's one-sigma is assumed (fx, fy "
            f"{100 * DEFAULT_FOCAL_STD:g} %, cx, cy {DEFAULT_CENTRE_STD_PX:g} px, k1, k2 {DEFAULT_RADIAL_STD:g})"
        )
    if any(marker.position_std is None for marker in model.markers):
        parts.append(f"{model.source.name} gives no marker std: {1e3 * DEFAULT_POSITION_STD:g} mm per axis is assumed")
    if not parts:
        return ""
    return f"vvstrack: note: {'; '.join(parts)} (write intrinsics_std, defaults.position_std; 0 means exact)"


def _estimator(args: argparse.Namespace, model: ArticulatedModel, camera: Camera) -> Estimator:
    """The estimator ``track`` asks for: mode, noise, locked joints; the unobservable joints noted once."""
    from .estimate import Estimator

    locks = _model_locks(model, args.lock)
    _note_unobservable(model, locks)
    return Estimator(model, camera, mode=args.mode, pixel_sigma=args.pixel_sigma, locked_joints=locks)


def _track_detections(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    from .camera import Camera
    from .io.csv_files import EstimatesWriter, read_detections
    from .model import ArticulatedModel
    from .track import Tracker

    model = ArticulatedModel.from_markers_file(args.markers)
    if args.camera is None:
        raise InputError(args.detections, "--camera", "needed with --detections (a CSV carries no camera)")
    camera = Camera.from_file(args.camera)
    frames = read_detections(args.detections, model.marker_names)
    diameters = {marker.outer_diameter for marker in model.markers}  # the rings' own 3D's other circle pose
    diameter = diameters.pop() if len(diameters) == 1 else None
    out = _output_folder(args.out)
    tracker = Tracker(model, camera, estimator=_estimator(args, model, camera))
    counts: Counter[str] = Counter()
    start = time.perf_counter()
    with ExitStack() as files:
        bag = None
        if not args.no_bag:
            from .io.ros_bag import PoseBagWriter

            camera_frame = args.camera_frame or "camera_optical_frame"
            bag = files.enter_context(PoseBagWriter(out / "rosbag", model, camera_frame))
        sink = files.enter_context(EstimatesWriter(out / "estimates.csv", model.joint_names, model.mimic_joints))
        passed: list[State] = []  # smooth mode: the filter's states, written once the pass is smoothed
        for frame in frames:
            if frame.named or not len(frame.unnamed):  # a detector that names its rings
                state = tracker.process_named(frame.named, frame.t).state
            else:  # unnamed rings (with their own 3D if the file has it): prediction, else the start-up search
                state = tracker.process_detections(frame.detections(diameter), frame.t).state
            counts[state.status] += 1
            if args.mode == "smooth":
                passed.append(state)
                continue
            sink.write(state)
            if bag is not None:
                bag.write(state)
        for state in _smoothed(tracker.estimator, passed):
            sink.write(state)
            if bag is not None:
                bag.write(state)
    elapsed = time.perf_counter() - start
    summary = _status_summary(counts)
    written = ", ".join(str(out / name) for name in ["estimates.csv"] + ([] if args.no_bag else ["rosbag/"]))
    print(
        f"vvstrack track: {len(frames)} frames, {summary}; {1e6 * elapsed / len(frames):.0f} us per frame; "
        f"wrote {written}"
    )
    _print_note(_uncertainty_note(model, camera, args.camera))
    return 0


def _track_objects(args: argparse.Namespace) -> int:
    """``track`` with several ``--markers``: one stream, an estimate, a CSV file and topics per object."""
    from contextlib import ExitStack

    from .camera import Camera
    from .detect.detections import Detections
    from .io.csv_files import DetectionsWriter, EstimatesWriter, read_detections
    from .model import ArticulatedModel
    from .track import ObjectsTracker, check_object_names

    if args.mode != "converge" or args.lock or args.overlay:
        option = "--mode paper" if args.mode != "converge" else "--lock" if args.lock else "--overlay"
        raise InputError("argument", option, "works with one --markers file only")
    models = [ArticulatedModel.from_markers_file(path) for path in args.markers]
    check_object_names(models)
    for model in models:
        _note_unobservable(model, {})
    if args.detections is not None:
        if args.camera is None:
            raise InputError(args.detections, "--camera", "needed with --detections (a CSV carries no camera)")
        camera = Camera.from_file(args.camera)
        owner: dict[str, str] = {}
        for model in models:
            for marker in model.marker_names:
                if marker in owner:
                    problem = f"also a marker of {owner[marker]}: name the rings apart, or leave the CSV's names empty"
                    raise InputError(args.markers[models.index(model)], f"markers.{marker}", problem)
                owner[marker] = model.robot_name
        frames: Iterable[Any] = read_detections(args.detections, list(owner))
        source = None
    else:
        from .io.sources import open_source

        source = open_source(args.input, args.fps, args.image_topic)
        camera = _camera_for(args, source)
        frames = _in_order(source)
    tracker = ObjectsTracker(models, camera, pixel_sigma=args.pixel_sigma)
    out = _output_folder(args.out)
    counts: dict[str, Counter[str]] = {model.robot_name: Counter() for model in models}
    start = time.perf_counter()
    n = 0
    with ExitStack() as files:
        bag = None
        if not args.no_bag:
            from .io.ros_bag import PoseBagWriter

            camera_frame = args.camera_frame or getattr(source, "frame_id", "") or "camera_optical_frame"
            bag = files.enter_context(PoseBagWriter(out / "rosbag", models, camera_frame))
        sinks = {
            m.robot_name: files.enter_context(
                EstimatesWriter(out / f"estimates-{m.robot_name}.csv", m.joint_names, m.mimic_joints)
            )
            for m in models
        }
        rings = None if source is None else files.enter_context(DetectionsWriter(out / "detections.csv"))
        for frame in frames:
            if source is None:
                if frame.named:
                    named = {name: {} for name in tracker.trackers}
                    for marker, uv in frame.named.items():
                        if marker in owner:
                            named[owner[marker]][marker] = uv
                    results = tracker.process_named(named, frame.t)
                else:
                    results = tracker.process_detections(Detections.from_centres(frame.unnamed), frame.t)
                stamp = None
            else:
                _check_size(camera, frame.image, frame.name)
                results = tracker.process(frame.image, frame.t)
                stamp = frame.stamp_ns
            n += 1
            for name, result in results.items():
                counts[name][result.state.status] += 1
                sinks[name].write(result.state)
                if bag is not None:
                    bag.write(result.state, stamp, name)
            if rings is not None:
                rows = [(f"{name}/{marker}", float(u), float(v)) for name, result in results.items()
                        for marker, (u, v) in result.named().items()]  # fmt: skip
                rings.write(frame.t, rows)
    elapsed = time.perf_counter() - start
    summary = "; ".join(f"{name}: {_status_summary(count)}" for name, count in counts.items())
    print(f"vvstrack track: {n} frames, {summary}; {1e3 * elapsed / max(n, 1):.1f} ms per frame; wrote "
          f"{', '.join(str(out / f'estimates-{name}.csv') for name in counts)}"
          f"{'' if args.no_bag else ', ' + str(out / 'rosbag/')}")  # fmt: skip
    for note in dict.fromkeys(_uncertainty_note(model, camera, args.camera) for model in models):
        if note:
            print(note)
    return 0


def _check_size(camera: Camera, image: np.ndarray, source: str) -> None:
    height, width = image.shape[:2]
    if (width, height) != (camera.width, camera.height):
        raise InputError(
            source, "image size", f"{width} x {height} px, but the camera file is for {camera.width} x {camera.height}"
        )


def _detect(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .detect.rings import RingDetector
    from .io.csv_files import DetectionsWriter
    from .io.sources import open_source

    source = open_source(args.input, args.fps, args.image_topic)
    camera = Camera.from_file(args.camera) if args.camera is not None else getattr(source, "camera", None)
    if args.diameter is not None and camera is None:
        raise InputError("argument", "--diameter", "3D positions need the camera too (--camera)")
    detector = RingDetector(args.ratio, camera=camera, outer_diameter=args.diameter)
    with_3d = camera is not None and args.diameter is not None
    extra = ["quality", "diameter_px"] + (["x", "y", "z", "nx", "ny", "nz"] if with_3d else [])
    out = _output_folder(args.out)
    counts = []
    start = time.perf_counter()
    with DetectionsWriter(out / "detections.csv", extra) as sink:
        for frame in _in_order(source):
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


def _camera_for(args: argparse.Namespace, source: object) -> Camera:
    from .camera import Camera

    if args.camera is not None:
        return Camera.from_file(args.camera)
    camera = getattr(source, "camera", None)
    if camera is None:
        raise InputError(args.input or args.detections, "--camera", "needed: the input carries no CameraInfo")
    return camera


def _smoothed(estimator: Estimator, states: list[State]) -> list[State]:
    """The smoothed estimates of a pass's states (smooth mode); the tracker's states without estimate kept."""
    if not states:
        return []
    smoothed = {state.t: state for state in estimator.smooth()}
    return [smoothed.get(state.t, state) if state.status.has_estimate else state for state in states]


def _track_images(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    from .io.csv_files import DetectionsWriter, EstimatesWriter
    from .io.progress import Progress
    from .io.sources import open_source
    from .model import ArticulatedModel
    from .track import Tracker, TrackResult

    model = ArticulatedModel.from_markers_file(args.markers)
    source = open_source(args.input, args.fps, args.image_topic)
    camera = _camera_for(args, source)
    tracker = Tracker(model, camera, estimator=_estimator(args, model, camera))
    out = _output_folder(args.out)
    camera_frame = args.camera_frame or getattr(source, "frame_id", "") or "camera_optical_frame"
    counts: Counter[str] = Counter()
    progress = Progress(len(source), sys.stderr, "vvstrack track")
    start = time.perf_counter()
    with ExitStack() as files:
        bag = None
        if not args.no_bag:  # first: it is the one output that can refuse its path
            from .io.ros_bag import PoseBagWriter

            bag = files.enter_context(PoseBagWriter(out / "rosbag", model, camera_frame))
        estimates = files.enter_context(EstimatesWriter(out / "estimates.csv", model.joint_names, model.mimic_joints))
        detections = files.enter_context(DetectionsWriter(out / "detections.csv", TrackResult.DETECTION_COLUMNS))
        passed: list[tuple[State, int | None]] = []
        video = None
        if args.overlay:
            from .io.overlay import Overlay, OverlayVideo

            video = files.enter_context(OverlayVideo(out / "overlay.mp4", Overlay(model, camera), args.fps))
        for frame in _in_order(source):
            _check_size(camera, frame.image, frame.name)
            result = tracker.process(frame.image, frame.t)
            state, rings = result.state, result.detections
            counts[state.status] += 1
            if args.mode == "smooth":  # written once the pass is smoothed
                passed.append((state, frame.stamp_ns))
            else:
                estimates.write(state)
            if len(rings):
                detections.write(frame.t, *result.detection_rows())
            if bag is not None and args.mode != "smooth":
                bag.write(state, frame.stamp_ns)
            if video is not None:
                video.write(frame.image, state, rings, result.names)
            progress.update(sum(counts.values()), str(state.status))
        for state, (_, stamp_ns) in zip(_smoothed(tracker.estimator, [s for s, _ in passed]), passed):
            estimates.write(state)
            if bag is not None:
                bag.write(state, stamp_ns)
    frames = sum(counts.values())
    elapsed = time.perf_counter() - start
    summary = _status_summary(counts)
    written = (
        ["estimates.csv", "detections.csv"]
        + ([] if args.no_bag else ["rosbag/"])
        + (["overlay.mp4"] if args.overlay else [])
    )
    print(
        f"vvstrack track: {frames} frames, {summary}; {1e3 * elapsed / max(frames, 1):.1f} ms per frame; "
        f"wrote {', '.join(str(out / name) for name in written)}"
    )
    _print_note(_uncertainty_note(model, camera, args.camera))
    return 0


def _ros(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .model import ArticulatedModel
    from .ros_node import RosNode

    model = ArticulatedModel.from_markers_file(args.markers)
    camera = Camera.from_file(args.camera) if args.camera is not None else None
    info_topic = args.camera_info_topic or f"{args.image_topic.rsplit('/', 1)[0]}/camera_info"
    has_virtual = bool(model.virtual_joints)
    if args.ros == 1:
        from .io.ros1 import Ros1Transport

        transport = Ros1Transport(args.node_name, args.image_topic, info_topic, model.robot_name, has_virtual)
    else:
        from .io.ros2_dds import Ros2Transport

        transport = Ros2Transport(args.image_topic, info_topic, model.robot_name, has_virtual)
    locks = _model_locks(model, args.lock)
    _note_unobservable(model, locks)
    if note := _uncertainty_note(model, camera, args.camera):
        _say(note)
    node = RosNode(model, transport, camera, mode=args.mode, pixel_sigma=args.pixel_sigma,
                   locked_joints=locks, record=args.record,
                   log=sys.stderr)  # fmt: skip
    return node.run(args.seconds)


def _design(args: argparse.Namespace) -> int:
    import math

    from .camera import Camera
    from .design import run_design

    camera = Camera.from_file(args.camera)
    candidates: int | Path | None = None
    if args.candidates is not None:
        text = str(args.candidates)
        if text.isdigit():
            candidates = int(text)
            if candidates < 1:
                raise InputError("argument", "--candidates", "must be at least 1")
        else:
            candidates = Path(text)
    position, rotation, prismatic, revolute = args.targets
    if not all(math.isfinite(x) and x > 0 for x in args.targets):
        raise InputError("argument", "--targets", f"must be four positive numbers, got {list(args.targets)}")
    targets = (position * 1e-3, math.radians(rotation), prismatic * 1e-3, math.radians(revolute))
    run_design(args.markers, camera, _output_folder(args.out), views=args.views, noise_px=args.noise,
               max_view_angle_deg=args.max_view_angle, candidates=candidates, select=args.select, targets=targets,
               keep=args.keep, seed=args.seed, stream=sys.stdout)  # fmt: skip
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from .calibrate import run_calibrate
    from .camera import Camera
    from .detect.detections import Detections
    from .model import ArticulatedModel
    from .track import Tracker

    model = ArticulatedModel.from_markers_file(args.markers)
    frames: list[tuple[float, dict[str, tuple[float, float]]]] = []
    if args.detections is not None:
        from .io.csv_files import read_detections

        if args.camera is None:
            raise InputError(args.detections, "--camera", "needed with --detections (a CSV carries no camera)")
        camera = Camera.from_file(args.camera)
        tracker = Tracker(model, camera)
        for frame in read_detections(args.detections, model.marker_names):
            if frame.named or not len(frame.unnamed):
                frames.append((frame.t, dict(frame.named)))
            else:  # unnamed rings: named as track names them
                frames.append(
                    (frame.t, tracker.process_detections(Detections.from_centres(frame.unnamed), frame.t).named())
                )
    else:
        from .io.sources import open_source

        source = open_source(args.input, args.fps, args.image_topic)
        camera = _camera_for(args, source)
        tracker = Tracker(model, camera)
        for frame in _in_order(source):
            _check_size(camera, frame.image, frame.name)
            frames.append((frame.t, tracker.process(frame.image, frame.t).named()))
    if len(frames) < 10:
        raise InputError(
            args.detections or args.input, "frames", f"{len(frames)} frames: calibration needs at least 10"
        )
    run_calibrate(args.markers, camera, frames, _output_folder(args.out), stream=sys.stdout,
                  intrinsics=args.intrinsics, camera_file=args.camera)  # fmt: skip
    return 0


def _sheet(args: argparse.Namespace) -> int:
    from .sheet import write_sheet

    written, rings, pages = write_sheet(args.markers, args.out, args.page)
    print(f"vvstrack sheet: {rings} rings on {pages} {args.page} page{'s' if pages > 1 else ''}; wrote "
          f"{', '.join(str(p) for p in written)}; print at 100 % and measure the 100 mm bar")  # fmt: skip
    return 0


def _init(args: argparse.Namespace) -> int:
    from .camera import Camera
    from .layout_init import init_markers_file

    packages = {}
    for pair in args.package_path or ():
        name, equals, folder = pair.partition("=")
        if not equals or not name or not folder:
            raise InputError("argument", "--package-path", f"expected NAME=DIR, got {pair!r}")
        if not Path(folder).is_dir():
            raise InputError(folder, f"--package-path {name}", "is not a folder")
        packages[name] = Path(folder)
    for option, vector in (("--front", args.front), ("--up", args.up)):
        if not all(math.isfinite(x) for x in vector) or math.hypot(*vector) < 1e-9:
            raise InputError("argument", option, f"must be a non-zero direction, got {list(vector)}")
    if args.candidates < 1:
        raise InputError("argument", "--candidates", "must be at least 1")
    command = f"vvstrack init --urdf {args.urdf} --camera {args.camera}"
    command += "".join(f" {option} {value}" for option, value in (("--rings", args.rings), ("--views", args.views))
                       if value is not None) + f" --out {args.out}"  # fmt: skip
    result = init_markers_file(args.urdf, Camera.from_file(args.camera), args.out, rings=args.rings, views=args.views,
                               package_paths=packages, diameter=args.diameter, ratio=args.ratio, front=args.front,
                               up=args.up, candidates=args.candidates, prior_std=args.prior_std, seed=args.seed,
                               command=command)  # fmt: skip
    views, configurations = result.rows
    worst = min(result.coverage, key=lambda name: result.coverage[name])
    links = sorted({marker.link for marker in result.markers})
    print(f"vvstrack init: {len(result.markers)} rings of {result.candidates} candidate sites on {', '.join(links)}, "
          f"chosen over {views} views x {configurations} configurations; each parameter observable in at least "
          f"{100 * result.coverage[worst]:.0f} % of them (least: {worst}); worst sigma / target "
          f"{result.criterion:.3g}; wrote {args.out}")  # fmt: skip
    for note in result.notes:
        print(note)
    print(f"next: vvstrack sheet --markers {args.out} --out sheet.pdf; glue and measure as its comments say")
    return 0


def _run(args: argparse.Namespace) -> int:
    _require_extra(args.command)
    if args.command == "demo":
        sensor = {"sensor": None} if args.clean else {}  # the default: the realistic camera
        if args.scene == "arm":
            from .arm_demo import run_arm_demo

            out = _output_folder(args.out or Path("vvstrack-demo-arm"))
            run_arm_demo(out, seconds=args.seconds or 10.0, render=not args.no_render, stream=sys.stdout,
                         progress=sys.stderr, **sensor)  # fmt: skip
            return 0
        from .demo import run_demo

        run_demo(_output_folder(args.out or Path("vvstrack-demo")), seconds=args.seconds or 15.0,
                 render=not args.no_render, stream=sys.stdout, progress=sys.stderr, **sensor)  # fmt: skip
        return 0
    if args.command == "track":
        if len(args.markers) > 1:
            return _track_objects(args)
        args.markers = args.markers[0]
        if args.detections is not None:
            return _track_detections(args)
        return _track_images(args)
    if args.command == "detect":
        return _detect(args)
    if args.command == "ros":
        return _ros(args)
    if args.command == "design":
        return _design(args)
    if args.command == "calibrate":
        return _calibrate(args)
    if args.command == "sheet":
        return _sheet(args)
    if args.command == "init":
        return _init(args)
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
        _say(f"vvstrack: {error}")
        return 2
    except VvstrackError as error:
        _say(f"vvstrack: {error}")
        return 1
    except KeyboardInterrupt:
        _say("vvstrack: interrupted; the files written so far are complete up to the last frame")
        return 130
    except BrokenPipeError:  # `vvstrack track ... | head`: the reader left; the files are written
        with contextlib.suppress(OSError):  # stdout's buffer would fail again when Python flushes it
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _print_note(note: str) -> None:
    if note:
        print(note)


def _say(message: str) -> None:
    """One line on stderr (after clearing a progress bar on a terminal)."""
    prefix = "\r\033[K" if sys.stderr.isatty() else ""
    print(prefix + message, file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
