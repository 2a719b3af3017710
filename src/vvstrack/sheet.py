"""``vvstrack sheet``: the rings of a markers file, printable at 1:1 (PDF or SVG).

Every ring is drawn at the size the markers file says (outer black disc, inner white disc), centred on
the white pad the detector needs around it (:data:`PAD_FACTOR` outer diameters square) with a thin grey
cut guide on the pad's edge, and its name and diameters under the pad. Each page carries a 100 mm scale
bar and a line asking to print at 100 % and to measure the bar: a ring printed 2 % small biases every
depth by 2 %.

Exact size: the figure is the page (in inches), one axes spans it in millimetres with y down from the
top edge, and nothing is cropped (no tight bounding box), so one unit of the axes is one millimetre of
paper. Text stays text (TrueType in the PDF, ``<text>`` in the SVG), so ``pdftotext`` finds the names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .exceptions import InputError
from .markers_file import Marker, read_markers_file

__all__ = ["PAGES", "PAD_FACTOR", "MARGIN_MM", "SCALE_BAR_MM", "RingPlacement", "layout_rings", "write_sheet"]

#: Page sizes (width, height) [mm].
PAGES = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}
#: Side of the white pad around a ring, in outer diameters (a quarter diameter of white on each side).
PAD_FACTOR = 1.5
#: Margin on every edge [mm]: more than the 3-6 mm a printer cannot reach, room for a hand to hold it.
MARGIN_MM = 15.0
#: Length of the scale bar [mm].
SCALE_BAR_MM = 100.0
#: Height of the scale bar [mm].
_BAR_HEIGHT_MM = 4.0
#: Height of the header (title, instruction, scale bar and its labels) below the top margin [mm].
_HEADER_MM = 30.0
#: Gap between two pads [mm].
_GAP_MM = 6.0
#: Room under a pad for its name and diameters [mm].
_LABEL_MM = 9.0
#: Font sizes [pt]: names, and the smaller lines.
_NAME_PT = 11.0
_SMALL_PT = 9.0
_POINTS_PER_MM = 72.0 / 25.4
_CUT_GREY = "0.6"


@dataclass(frozen=True)
class RingPlacement:
    """Where a ring goes: its page and the centre of its pad, in millimetres from the page's top left."""

    marker: Marker
    page: int
    x_mm: float
    y_mm: float

    @property
    def pad_mm(self) -> float:
        """Side of the ring's white pad [mm]."""
        return PAD_FACTOR * 1e3 * self.marker.outer_diameter


def layout_rings(markers: Sequence[Marker], page: str, source: str | Path = "markers") -> list[RingPlacement]:
    """Place the rings on pages in the markers file's order, row by row (a row is as tall as its tallest pad).

    Raises:
        InputError: no ring, or a ring whose pad does not fit within the page's margins.
    """
    width, height = PAGES[page]
    left, right = MARGIN_MM, width - MARGIN_MM
    top, bottom = MARGIN_MM + _HEADER_MM, height - MARGIN_MM
    if not markers:
        raise InputError(source, "markers", "no ring to print")
    placements: list[RingPlacement] = []
    index, x, y, row = 0, left, top, 0.0
    for marker in markers:
        pad = PAD_FACTOR * 1e3 * marker.outer_diameter
        cell_w, cell_h = pad, pad + _LABEL_MM
        if cell_w > right - left or cell_h > bottom - top:
            raise InputError(
                source,
                f"markers.{marker.name}.outer_diameter",
                f"a {1e3 * marker.outer_diameter:g} mm ring on its {pad:g} mm pad does not fit on a {page} page "
                f"({right - left:g} x {bottom - top:g} mm within the margins)",
            )
        if x + cell_w > right + 1e-9:  # next row
            x, y, row = left, y + row + _GAP_MM, 0.0
        if y + cell_h > bottom + 1e-9:  # next page
            index, x, y, row = index + 1, left, top, 0.0
        placements.append(RingPlacement(marker, index, x + pad / 2, y + pad / 2))
        x += cell_w + _GAP_MM
        row = max(row, cell_h)
    return placements


def _figure(page: str):  # noqa: ANN202
    from matplotlib.figure import Figure

    width, height = PAGES[page]
    figure = Figure(figsize=(width / 25.4, height / 25.4))
    axes = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    axes.set_xlim(0.0, width)
    axes.set_ylim(height, 0.0)  # millimetres from the top edge, down
    axes.set_axis_off()
    return figure, axes


def _draw_header(axes, page: str, title: str, number: int, pages: int) -> None:  # noqa: ANN001
    from matplotlib.patches import Rectangle

    width, _ = PAGES[page]
    x, y = MARGIN_MM, MARGIN_MM
    axes.text(x, y, title, fontsize=_NAME_PT, va="top", ha="left")
    axes.text(width - MARGIN_MM, y, f"page {number} of {pages}", fontsize=_SMALL_PT, va="top", ha="right")
    axes.text(x, y + 6.0, "Print at 100 % (actual size: no 'fit to page', no scaling), then measure the bar: "
              "it must be 100 mm.", fontsize=_SMALL_PT, va="top", ha="left")  # fmt: skip
    axes.text(x, y + 10.5, "Cut along the grey lines; glue each ring flat, where its name says in the markers "
              "file.", fontsize=_SMALL_PT, va="top", ha="left")  # fmt: skip
    bar_y = y + 16.0
    axes.add_patch(Rectangle((x, bar_y), SCALE_BAR_MM, _BAR_HEIGHT_MM, facecolor="black", edgecolor="none",
                             linewidth=0))  # fmt: skip
    axes.text(x, bar_y + _BAR_HEIGHT_MM + 1.5, "0", fontsize=_SMALL_PT, va="top", ha="left")
    axes.text(x + SCALE_BAR_MM, bar_y + _BAR_HEIGHT_MM + 1.5, "100 mm", fontsize=_SMALL_PT, va="top", ha="right")


def _draw_ring(axes, placement: RingPlacement) -> None:  # noqa: ANN001
    from matplotlib.patches import Circle, Rectangle

    marker, cx, cy, pad = placement.marker, placement.x_mm, placement.y_mm, placement.pad_mm
    outer, inner = 1e3 * marker.outer_diameter, 1e3 * marker.inner_diameter
    axes.add_patch(Rectangle((cx - pad / 2, cy - pad / 2), pad, pad, facecolor="white", edgecolor=_CUT_GREY,
                             linewidth=0.25 * _POINTS_PER_MM, linestyle=(0, (4, 3))))  # fmt: skip
    # no edge line: the discs' edges are exactly at the diameters
    axes.add_patch(Circle((cx, cy), outer / 2, facecolor="black", edgecolor="none", linewidth=0))
    axes.add_patch(Circle((cx, cy), inner / 2, facecolor="white", edgecolor="none", linewidth=0))
    label_y = cy + pad / 2 + 1.5
    axes.text(cx, label_y, marker.name, fontsize=_NAME_PT, va="top", ha="center")
    axes.text(cx, label_y + 4.5, f"{outer:g} / {inner:g} mm", fontsize=_SMALL_PT - 2, va="top", ha="center",
              color="0.3")  # fmt: skip


def write_sheet(markers_path: str | Path, out: str | Path, page: str = "a4") -> tuple[list[Path], int, int]:
    """Write the rings of a markers file to ``out`` (``.pdf``: one file, every page; ``.svg``: a file per page).

    Several SVG pages are ``NAME-1.svg``, ``NAME-2.svg``...; one page is ``out`` itself.

    Returns:
        The files written, the number of rings and the number of pages.

    Raises:
        InputError: a bad markers file, no ring in it, a ring too large for the page, an unknown page or
            extension, or an output path that cannot be written.
    """
    markers_path, out = Path(markers_path), Path(out)
    if page not in PAGES:
        raise InputError("argument", "--page", f"unknown page {page!r} (pages: {', '.join(PAGES)})")
    suffix = out.suffix.lower()
    if suffix not in (".pdf", ".svg"):
        raise InputError(out, "--out", f"unknown extension {out.suffix or '(none)'!r}: write .pdf or .svg")
    spec = read_markers_file(markers_path)
    rings = [m for m in spec.markers if m.type == "whycon"]
    if not rings:
        kinds = sorted({m.type for m in spec.markers})
        raise InputError(markers_path, "markers", f"no ring (type whycon) to print; the markers are {kinds}")
    placements = layout_rings(rings, page, markers_path)
    pages = placements[-1].page + 1
    if not out.parent.is_dir():
        raise InputError(out, "--out", f"the folder {out.parent} does not exist")
    import matplotlib

    from . import __version__

    title = f"vvstrack rings of {markers_path.name} ({len(rings)} rings)"
    metadata = {"Creator": f"vvstrack {__version__} (vvstrack sheet)", "Title": title}
    settings = {"pdf.fonttype": 42, "svg.fonttype": "none", "svg.hashsalt": "vvstrack", "font.family": "DejaVu Sans"}
    written: list[Path] = []
    try:
        with matplotlib.rc_context(settings):
            figures = []
            for number in range(pages):
                figure, axes = _figure(page)
                _draw_header(axes, page, title, number + 1, pages)
                for placement in placements:
                    if placement.page == number:
                        _draw_ring(axes, placement)
                figures.append(figure)
            if suffix == ".pdf":
                from matplotlib.backends.backend_pdf import PdfPages

                with PdfPages(out, metadata={**metadata, "CreationDate": None}) as document:
                    for figure in figures:
                        document.savefig(figure)
                written.append(out)
            else:
                for number, figure in enumerate(figures):
                    path = out if pages == 1 else out.with_name(f"{out.stem}-{number + 1}{out.suffix}")
                    figure.savefig(path, format="svg", metadata={**metadata, "Date": None})
                    written.append(path)
    except OSError as error:
        raise InputError(out, "--out", f"cannot write it ({error.strerror or error})") from None
    return written, len(rings), pages
