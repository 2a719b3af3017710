"""Fuzzing every input the command line reads: bad input is one line and exit 2, never a traceback or a hang.

A seeded mutator damages each kind of input file (markers file, URDF, ROS and OpenCV camera files,
detections CSV, an image folder's timestamps.csv) and the numeric arguments: values replaced by
adversarial ones, lines deleted, duplicated or swapped, bytes that are not UTF-8, files cut short; plus
the cases a careful user hit (a joint that is its own parent, reversed limits, a joint named ``x``,
every marker at one pixel, ...). Each case runs ``vvstrack`` in-process under a time limit and must exit
0 or 2, with exactly one line on stderr when 2 and none when 0 (what C++ code prints included), no
traceback, and write no NaN, no infinity and no duplicate column in any CSV file.
"""

from __future__ import annotations

import csv
import random
import re
import shutil
import signal
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
import pytest

from vvstrack.cli import main
from vvstrack.data import printer_markers_path, xtion_camera_path
from vvstrack.io import DetectionsWriter

from .test_camera import OPENCV_1_0

pytestmark = pytest.mark.slow
CASES = 80  # per kind; seven kinds
LIMIT_S = 20  # per case

PRINTER = printer_markers_path().parent
ADVERSARIAL = ["1e308", "-1e308", "nan", ".inf", "-.inf", "0", "-0", "1e-300", "-1", "abc", "[]", "{}", "~", "''",
               "800.5", "1e20", "[1, 2]", "'x'", "true", "99999999999999999999999"]  # fmt: skip
XML_VALUES = ["0 0 0", "nan 0 0", "1e308 0 0", "a b c", "", "1 2", "x", "-1", "1e309"]
CSV_VALUES = ["nan", "inf", "-inf", "1e308", "", "x", "1e400", "-1e12", "\x00", "m9", " m0 ", "0x10"]


@contextmanager
def time_limit(seconds: int) -> Iterator[None]:
    def hang(signum: int, frame: object) -> None:
        raise TimeoutError(f"a case ran for more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def check_outputs(folder: Path) -> None:
    """Every CSV written: a header without duplicates, no NaN or infinite cell."""
    for path in folder.rglob("*.csv"):
        if path.name in ("detections_in.csv", "timestamps.csv"):
            continue
        rows = list(csv.reader(path.open(newline="")))
        if not rows:
            continue
        assert len(set(rows[0])) == len(rows[0]), f"{path}: a column twice in {rows[0]}"
        for row in rows[1:]:
            for cell in row:
                assert cell.strip().lower() not in ("nan", "inf", "-inf", "+inf"), f"{path}: {cell!r} in {row}"


def run_case(argv: list[str], out: Path, capfd: pytest.CaptureFixture[str], what: str) -> int:
    capfd.readouterr()
    try:
        with time_limit(LIMIT_S):
            code = main(argv)
    except SystemExit as stop:  # argparse's usage errors
        code = int(stop.code or 0)
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert "Traceback" not in captured.err, (what, captured.err)
    assert code in (0, 2), (what, code, captured.err)
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith("vvstrack: "), (what, captured.err)
    else:
        assert not lines, (what, captured.err)
    if out.exists():
        check_outputs(out)
    return code


def mutate_text(text: str, rng: random.Random, values: list[str]) -> str | bytes:
    """One random damage of a text file."""
    lines = text.splitlines()
    kind = rng.randrange(8)
    if kind == 0 and lines:  # a value replaced
        numbers = [m for m in re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?|\b[a-z_]+\b", text)]
        if numbers:
            match = rng.choice(numbers)
            return text[: match.start()] + rng.choice(values) + text[match.end() :]
    if kind == 1 and lines:  # a line deleted
        del lines[rng.randrange(len(lines))]
    elif kind == 2 and lines:  # a line duplicated
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
    elif kind == 3 and len(lines) > 1:  # two lines swapped
        i, j = rng.sample(range(len(lines)), 2)
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == 4:  # bytes that are not UTF-8
        data = text.encode()
        i = rng.randrange(len(data) + 1)
        return data[:i] + bytes([0xFF, 0xFE, 0xC3]) + data[i:]
    elif kind == 5:  # cut short
        return text[: rng.randrange(len(text) + 1)]
    elif kind == 6 and lines:  # a value replaced on a chosen line
        i = rng.randrange(len(lines))
        lines[i] = re.sub(r"-?\d+(\.\d+)?", lambda _: rng.choice(values), lines[i], count=1)
    else:  # two edits
        once = mutate_text(text, rng, values)
        return mutate_text(once, rng, values) if isinstance(once, str) else once
    return "\n".join(lines) + "\n"


def write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The printer's files and a short detections file, in a folder the cases point at."""
    folder = tmp_path_factory.mktemp("fuzz-base")
    shutil.copytree(PRINTER, folder / "objects")
    camera = xtion_camera_path().read_text()
    (folder / "camera.yaml").write_text(camera)
    rng = np.random.default_rng(0)
    pixels = np.array([[193.4, 180.4], [472.8, 173.3], [211.8, 259.2], [470.0, 261.2], [259.4, 353.4], [418.2, 360.3]])
    with DetectionsWriter(folder / "detections_in.csv") as writer:
        for k in range(4):
            moved = pixels + rng.normal(0, 0.3, pixels.shape)
            writer.write(k / 30, [(f"m{i}", u, v) for i, (u, v) in enumerate(moved)])
    return folder


def track_argv(markers: Path, camera: Path, detections: Path, out: Path, *extra: str) -> list[str]:
    return ["track", "--markers", str(markers), "--camera", str(camera), "--detections", str(detections),
            "--out", str(out), *extra]  # fmt: skip


def fuzz(kind: str, base: Path, tmp: Path, capfd: pytest.CaptureFixture[str], make: Callable) -> dict[int, int]:  # noqa: ANN001
    rng = random.Random(kind)
    codes = {0: 0, 2: 0}
    for case in range(CASES):
        folder = tmp / f"{kind}-{case}"
        folder.mkdir()
        argv = make(rng, folder)
        codes[run_case(argv, folder / "out", capfd, f"{kind} case {case}: {argv}")] += 1
    print(f"{kind}: {CASES} cases, exit 0: {codes[0]}, exit 2: {codes[2]}")
    return codes


def markers_text(base: Path) -> str:
    """The printer's markers file, its URDF and package found by absolute path."""
    text = (base / "objects" / "printer.markers.yaml").read_text()
    text = text.replace(
        "urdf: mc_int_obj_description/urdf/printer.urdf",
        f"urdf: {base}/objects/mc_int_obj_description/urdf/printer.urdf",
    )
    return text.replace(
        "mc_int_obj_description: mc_int_obj_description",
        f"mc_int_obj_description: {base}/objects/mc_int_obj_description",
    )


def test_fuzz_markers_files(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    text = markers_text(base)

    def make(rng: random.Random, folder: Path) -> list[str]:
        markers = write(folder / "printer.markers.yaml", mutate_text(text, rng, ADVERSARIAL))
        return track_argv(markers, base / "camera.yaml", base / "detections_in.csv", folder / "out")

    fuzz("markers file", base, tmp_path, capfd, make)


def test_fuzz_urdf(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    urdf = (base / "objects" / "mc_int_obj_description" / "urdf" / "printer.urdf").read_text()
    markers = markers_text(base)

    def make(rng: random.Random, folder: Path) -> list[str]:
        if rng.random() < 0.5:
            damaged = mutate_text(urdf, rng, XML_VALUES)
        else:  # an attribute value replaced: xyz, rpy, axis, limits, names, types
            matches = list(re.finditer(r'(xyz|rpy|lower|upper|name|type|link)="([^"]*)"', urdf))
            match = rng.choice(matches)
            value = rng.choice([*XML_VALUES, "continuous", "floating", "printer", "rack", "fixed", "planar"])
            damaged = urdf[: match.start(2)] + value + urdf[match.end(2) :]
        write(folder / "printer.urdf", damaged)
        marker_file = write(
            folder / "m.yaml",
            markers.replace(f"{base}/objects/mc_int_obj_description/urdf/printer.urdf", str(folder / "printer.urdf")),
        )
        return track_argv(marker_file, base / "camera.yaml", base / "detections_in.csv", folder / "out")

    fuzz("URDF", base, tmp_path, capfd, make)


def test_fuzz_ros_camera_files(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    camera = (base / "camera.yaml").read_text()

    def make(rng: random.Random, folder: Path) -> list[str]:
        damaged = write(folder / "camera.yaml", mutate_text(camera, rng, ADVERSARIAL))
        return track_argv(
            base / "objects" / "printer.markers.yaml", damaged, base / "detections_in.csv", folder / "out"
        )

    fuzz("ROS camera file", base, tmp_path, capfd, make)


def test_fuzz_opencv_camera_files(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    def make(rng: random.Random, folder: Path) -> list[str]:
        damaged = write(
            folder / "camera.yaml", mutate_text(OPENCV_1_0, rng, [*ADVERSARIAL, "f", "u", "!!opencv-matrix"])
        )
        return track_argv(
            base / "objects" / "printer.markers.yaml", damaged, base / "detections_in.csv", folder / "out"
        )

    fuzz("OpenCV camera file", base, tmp_path, capfd, make)


def test_fuzz_detections_csv(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    detections = (base / "detections_in.csv").read_text()

    def make(rng: random.Random, folder: Path) -> list[str]:
        if rng.random() < 0.5:
            damaged = mutate_text(detections, rng, CSV_VALUES)
        else:  # a cell replaced
            rows = [line.split(",") for line in detections.splitlines()]
            i, j = rng.randrange(len(rows)), rng.randrange(4)
            rows[i][j] = rng.choice([*CSV_VALUES, "t", "marker", "u", "v", ""])
            damaged = "\n".join(",".join(row) for row in rows) + "\n"
        damaged_path = write(folder / "detections_in.csv", damaged)
        return track_argv(base / "objects" / "printer.markers.yaml", base / "camera.yaml", damaged_path, folder / "out")

    fuzz("detections CSV", base, tmp_path, capfd, make)


def test_fuzz_timestamps_and_image_folders(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """An image folder with a damaged timestamps.csv, a small camera, and damaged or odd images."""
    camera = (base / "camera.yaml").read_text().replace("640", "64").replace("480", "48")
    camera = camera.replace("319.5", "31.5").replace("239.5", "23.5")
    stamps = "file,t\n0.png,0.0\n1.png,0.033\n2.png,0.066\n"

    def make(rng: random.Random, folder: Path) -> list[str]:
        frames = folder / "frames"
        frames.mkdir()
        for k in range(3):
            cv2.imwrite(str(frames / f"{k}.png"), np.full((48, 64), 128, np.uint8))
        if rng.random() < 0.7:
            write(frames / "timestamps.csv", mutate_text(stamps, rng, [*CSV_VALUES, "0.0", "1.png", "9.png"]))
        else:  # a damaged or odd image
            image = frames / f"{rng.randrange(3)}.png"
            choice = rng.randrange(3)
            if choice == 0:
                image.write_bytes(image.read_bytes()[: rng.randrange(60)])
            elif choice == 1:
                cv2.imwrite(str(image), np.zeros((rng.randrange(1, 60), rng.randrange(1, 80)), np.uint8))
            else:
                cv2.imwrite(str(image), np.zeros((48, 64, 3), np.uint16))
        camera_file = write(folder / "camera.yaml", camera)
        return ["track", "--markers", str(base / "objects" / "printer.markers.yaml"), "--camera", str(camera_file),
                "--input", str(frames), "--out", str(folder / "out")]  # fmt: skip

    fuzz("image folder", base, tmp_path, capfd, make)


def test_fuzz_numeric_arguments(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    values = ["1e-300", "0", "-1", "nan", "inf", "1e308", "abc", "", "30", "0.5", "1e6", "1e-3", "-0"]

    def make(rng: random.Random, folder: Path) -> list[str]:
        option = rng.choice(["--fps", "--pixel-sigma", "--mode"])
        value = rng.choice(values + (["paper", "fast"] if option == "--mode" else []))
        argv = track_argv(base / "objects" / "printer.markers.yaml", base / "camera.yaml", base / "detections_in.csv",
                          folder / "out", option, value)  # fmt: skip
        if rng.random() < 0.3:
            detect_option = rng.choice(["--ratio", "--diameter", "--fps"])
            argv = [
                "detect",
                "--input",
                str(base / "objects"),
                detect_option,
                rng.choice(values),
                "--out",
                str(folder / "out"),
            ]
        return argv

    fuzz("numeric arguments", base, tmp_path, capfd, make)


# the inputs a careful user tried, each named
URDF_CHILD_IS_PARENT = (
    '<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="prismatic"><parent link="b"/>'
    '<child link="b"/><axis xyz="1 0 0"/><limit lower="0" upper="1"/></joint></robot>'
)
ONE_PIXEL = "t,marker,u,v\n" + "".join(f"0.0,m{i},320,240\n" for i in range(6))


def targeted(base: Path) -> list[tuple[str, str, str, str]]:
    """(what, file to replace: markers|urdf|camera|detections, old text or '*' for all, new text)."""
    return [
        ("initial guess of 1e308", "markers", "position: [0.0, 0.1, 0.6]", "position: [1e308, 0.1, 0.6]"),
        ("urdf: .", "markers", f"urdf: {base}/objects/mc_int_obj_description/urdf/printer.urdf", "urdf: ."),
        (
            "urdf is a folder",
            "markers",
            f"urdf: {base}/objects/mc_int_obj_description/urdf/printer.urdf",
            f"urdf: {base}",
        ),
        ("a joint whose child is its parent", "urdf", "*", URDF_CHILD_IS_PARENT),
        ("zero joint axis", "urdf", '<axis xyz="1 0 0"/>', '<axis xyz="0 0 0"/>'),
        ("reversed limits", "urdf", 'lower="-0.02" upper="0.2"', 'lower="0.2" upper="-0.02"'),
        (
            "a link with two parents",
            "urdf",
            "</robot>",
            '<joint name="again" type="fixed"><parent link="printer"/><child link="rack"/></joint></robot>',
        ),
        ("a joint named x", "urdf", 'joint name="rack"', 'joint name="x"'),
        ("a joint named status", "urdf", 'joint name="rack"', 'joint name="status"'),
        ("a joint named std_x", "urdf", 'joint name="rack"', 'joint name="std_x"'),
        ("a joint named t", "urdf", 'joint name="rack"', 'joint name="t"'),
        ("image_width 800.5", "camera", "image_width: 640", "image_width: 800.5"),
        (
            "plumb_bob with 3 coefficients",
            "camera",
            "cols: 5\n  data: [0.0, 0.0, 0.0, 0.0, 0.0]",
            "cols: 3\n  data: [0.1, 0.0, 0.0]",
        ),
        ("non-UTF-8 camera file", "camera", "camera_name: xtion_rgb", "camera_name: \udcff"),
        (
            "every marker at one pixel",
            "detections",
            "*",
            "t,marker,u,v\n" + "".join(f"0.0,m{i},320,240\n" for i in range(6)),
        ),
    ]


def test_fuzz_targeted_cases(base: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    sources = {
        "markers": markers_text(base),
        "urdf": (base / "objects" / "mc_int_obj_description" / "urdf" / "printer.urdf").read_text(),
        "camera": (base / "camera.yaml").read_text(),
        "detections": (base / "detections_in.csv").read_text(),
    }
    for index, (what, kind, old, new) in enumerate(targeted(base)):
        folder = tmp_path / f"case{index}"
        folder.mkdir()
        texts = dict(sources)
        if old == "*":
            texts[kind] = new
        else:
            assert old in texts[kind], (what, old)
            texts[kind] = texts[kind].replace(old, new)
        urdf = write(folder / "printer.urdf", texts["urdf"])
        texts["markers"] = texts["markers"].replace(
            f"{base}/objects/mc_int_obj_description/urdf/printer.urdf", str(urdf)
        )
        markers = write(folder / "m.yaml", texts["markers"])
        camera = write(folder / "camera.yaml", texts["camera"].encode("utf-8", "surrogateescape"))
        detections = write(folder / "detections_in.csv", texts["detections"])
        code = run_case(track_argv(markers, camera, detections, folder / "out"), folder / "out", capfd, what)
        if what != "every marker at one pixel":
            assert code == 2, what
        else:
            rows = list(csv.DictReader((folder / "out" / "estimates.csv").open()))
            assert rows[0]["status"] != "ok", rows[0]
