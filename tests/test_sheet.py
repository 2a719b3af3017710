"""``vvstrack sheet``: rings printed at 1:1, measured on the PDF rasterised at 600 dpi by poppler."""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from vvstrack.cli import main
from vvstrack.sheet import PAGES, SCALE_BAR_MM

DPI = 600
MM_PER_PX = 25.4 / DPI
URDF = Path(__file__).resolve().parents[1] / "src/vvstrack/data/objects/mc_int_obj_description/urdf/printer.urdf"
#: name -> (outer, inner) diameter [m]: two sizes, inner 0.4 x outer
RINGS = {
    "drawer_left": (0.04, 0.016),
    "drawer_right": (0.04, 0.016),
    "body_top": (0.06, 0.024),
    "body_bottom": (0.06, 0.024),
    "side": (0.06, 0.024),
}

needs_poppler = pytest.mark.skipif(
    shutil.which("pdftoppm") is None or shutil.which("pdftotext") is None,
    reason="poppler's pdftoppm and pdftotext are not installed (Debian: apt-get install poppler-utils; .ci/run does)",
)


def markers_file(folder: Path, rings: dict[str, tuple[float, float]] = RINGS) -> Path:
    lines = [f"urdf: {URDF}", "defaults: {type: whycon, outer_diameter: 0.04, inner_diameter: 0.016}", "markers:"]
    for name, (outer, inner) in rings.items():
        lines.append(f"  - {{name: {name}, link: printer, xyz: [0.2435, 0, 0], normal: [1, 0, 0], "
                     f"outer_diameter: {outer}, inner_diameter: {inner}}}")  # fmt: skip
    path = folder / "rings.markers.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def rasterise(pdf: Path) -> list[np.ndarray]:
    """Every page of the PDF as a grey image at 600 dpi (poppler's pdftoppm, antialiased)."""
    prefix = pdf.with_suffix("")
    subprocess.run(["pdftoppm", "-r", str(DPI), "-gray", str(pdf), str(prefix)], check=True)
    pages = sorted(pdf.parent.glob(prefix.name + "-*.pgm"))
    return [cv2.imread(str(page), cv2.IMREAD_GRAYSCALE) for page in pages]


def measure_rings(image: np.ndarray) -> list[dict[str, float]]:
    """Each ring's outer and inner diameter [mm] from its grey levels, and its roundness from an ellipse fit.

    Contours (threshold at mid-grey) find the rings: large dark regions with one hole. The diameters
    come from areas, to a fraction of a pixel: within a disc of the mean of the two radii, the white
    (1 - darkness, antialiased edge pixels counted by their grey) is the inner disc's area; the darkness
    of the whole pad is the annulus'.
    """
    darkness = 1.0 - image.astype(float) / 255.0
    dark = (image < 128).astype(np.uint8)
    contours, hierarchy = cv2.findContours(dark, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    rings = []
    for k, contour in enumerate(contours):
        hole = hierarchy[0][k][2]
        if hierarchy[0][k][3] != -1 or hole == -1 or cv2.contourArea(contour) < 1e5:
            continue  # a hole, a letter or the scale bar
        (cx, cy), axes_outer, _ = cv2.fitEllipse(contour)
        _, axes_inner, _ = cv2.fitEllipse(contours[hole])
        r_out, r_in = max(axes_outer) / 2, max(axes_inner) / 2
        pad = int(1.2 * r_out)
        y0, x0 = int(cy) - pad, int(cx) - pad
        window = darkness[y0 : y0 + 2 * pad, x0 : x0 + 2 * pad]
        ys, xs = np.mgrid[y0 : y0 + 2 * pad, x0 : x0 + 2 * pad]
        within = np.hypot(xs - cx, ys - cy) < (r_in + r_out) / 2
        inner_area = float(((1.0 - window) * within).sum())
        outer_area = inner_area + float(window.sum())
        rings.append(
            {
                "x": cx * MM_PER_PX,
                "y": cy * MM_PER_PX,
                "outer": 2 * math.sqrt(outer_area / math.pi) * MM_PER_PX,
                "inner": 2 * math.sqrt(inner_area / math.pi) * MM_PER_PX,
                "outer_roundness": (max(axes_outer) - min(axes_outer)) / np.mean(axes_outer),
                "inner_roundness": (max(axes_inner) - min(axes_inner)) / np.mean(axes_inner),
            }
        )
    return rings


def measure_scale_bar(image: np.ndarray) -> float:
    """The scale bar's length [mm]: its darkness divided by its height (the full columns' darkness)."""
    dark = (image < 128).astype(np.uint8)
    contours, _ = cv2.findContours(dark, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    bars = []
    for contour in contours:
        x, y, w, h = cv2.boundingRect(contour)
        if abs(w * MM_PER_PX - SCALE_BAR_MM) < 5 and h * MM_PER_PX < 10:
            bars.append((x, y, w, h))
    assert len(bars) == 1, f"expected one scale bar, found {bars}"
    x, y, w, h = bars[0]
    window = 1.0 - image[y - 10 : y + h + 10, x - 10 : x + w + 10].astype(float) / 255.0
    columns = window.sum(axis=0)
    height = float(np.median(columns[columns > 0.5 * columns.max()]))
    return float(columns.sum() / height * MM_PER_PX)


@needs_poppler
def test_rings_of_two_sizes_print_at_their_size(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    markers = markers_file(tmp_path)
    pdf = tmp_path / "sheet.pdf"
    assert main(["sheet", "--markers", str(markers), "--out", str(pdf)]) == 0
    assert "5 rings on 2 a4 pages" in capsys.readouterr().out
    pages = rasterise(pdf)
    assert len(pages) == 2
    width, height = PAGES["a4"]
    measured = []
    for image in pages:
        assert abs(image.shape[1] * MM_PER_PX - width) < 0.1 and abs(image.shape[0] * MM_PER_PX - height) < 0.1
        assert abs(measure_scale_bar(image) - SCALE_BAR_MM) < 0.1
        measured += measure_rings(image)
        ink = np.argwhere(image < 250) * MM_PER_PX
        assert ink.min() >= 10.0 and (height - ink[:, 0].max()) >= 10.0 and (width - ink[:, 1].max()) >= 10.0
    assert len(measured) == len(RINGS)
    expected = sorted((1e3 * outer, 1e3 * inner) for outer, inner in RINGS.values())
    for (outer, inner), ring in zip(expected, sorted(measured, key=lambda r: (r["outer"], r["inner"]))):
        assert abs(ring["outer"] - outer) < 0.1, ring
        assert abs(ring["inner"] - inner) < 0.1, ring
        assert ring["outer_roundness"] < 0.005 and ring["inner_roundness"] < 0.005, ring
    text = subprocess.run(["pdftotext", str(pdf), "-"], check=True, capture_output=True, text=True).stdout
    for name in RINGS:
        assert name in text
    assert "Print at 100 %" in text and "100 mm" in text


def test_svg_is_the_page_in_points_with_text(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    markers = markers_file(tmp_path, {"a": (0.04, 0.016), "b": (0.05, 0.02)})
    svg = tmp_path / "sheet.svg"
    assert main(["sheet", "--markers", str(markers), "--out", str(svg), "--page", "letter"]) == 0
    text = svg.read_text()
    width, height = PAGES["letter"]
    size = re.search(r'<svg [^>]*width="([0-9.]+)pt" height="([0-9.]+)pt"', text)
    assert size is not None and np.allclose([float(size[1]), float(size[2])], np.array([width, height]) / 25.4 * 72)
    assert ">a</text>" in text and ">b</text>" in text and "Print at 100 %" in text


def test_several_svg_pages_are_numbered_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    markers = markers_file(tmp_path)
    assert main(["sheet", "--markers", str(markers), "--out", str(tmp_path / "s.svg")]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.svg")) == ["s-1.svg", "s-2.svg"]


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("no markers", "markers: expected a non-empty list"),
        ("unwritable", "--out: the folder"),
        ("a folder", "--out: cannot write it"),
        ("extension", "--out: unknown extension '.png'"),
        ("too large", "markers.huge.outer_diameter: a 300 mm ring"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str, message: str
) -> None:
    markers = markers_file(tmp_path, {"huge": (0.3, 0.12)} if case == "too large" else RINGS)
    out = tmp_path / "sheet.pdf"
    if case == "no markers":
        markers.write_text(f"urdf: {URDF}\nmarkers: []\n")
    elif case == "unwritable":
        out = tmp_path / "missing" / "sheet.pdf"
    elif case == "a folder":
        out.mkdir()
    elif case == "extension":
        out = tmp_path / "sheet.png"
    assert main(["sheet", "--markers", str(markers), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert (str(markers) if case in ("no markers", "too large") else str(out)) in err


def test_an_unknown_page_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["sheet", "--markers", str(markers_file(tmp_path)), "--out", str(tmp_path / "s.pdf"), "--page", "a3"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and "--page: invalid choice: 'a3'" in err
