"""CSV files of DESIGN section 4: detections in and out, estimates out.

Detections: ``t,marker,u,v`` one row per detected marker per frame (extra columns allowed).
Estimates: ``t,status,x,y,z,qx,qy,qz,qw,<joints>,error_px,n_markers`` then standard deviations
``std_x,std_y,std_z,std_rx,std_ry,std_rz,std_<joint>`` (position and rotation vector in F_c). Lost frames
(and ambiguous ones) keep their row, with empty pose and error columns. Every row is flushed as it is written, so an
interrupted run leaves a valid file.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Iterator, Sequence

import numpy as np

from ..estimate import State
from ..exceptions import InputError

DETECTION_COLUMNS = ("t", "marker", "u", "v")


@dataclass(frozen=True)
class DetectionFrame:
    """The detections of one frame.

    Attributes:
        t: timestamp [s].
        named: marker name -> (u, v) [px].
        unnamed: (k, 2) centres of detections with no marker name [px].
    """

    t: float
    named: dict[str, tuple[float, float]]
    unnamed: np.ndarray


def _number(text: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(path, f"line {line}, column {column}", f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(path, f"line {line}, column {column}", f"{text!r} is not a finite number")
    return value


def read_detections(path: str | Path, marker_names: Sequence[str] | None = None) -> list[DetectionFrame]:
    """Read a detections CSV into frames, in file order (timestamps must not decrease).

    Args:
        path: the CSV file.
        marker_names: known marker names; a row naming another marker is an error.

    Raises:
        InputError: naming the file, the line and the column that is wrong.
    """
    path = Path(path)
    try:
        handle = path.open(newline="")
    except FileNotFoundError:
        raise InputError(path, "file", "does not exist") from None
    except OSError as error:
        raise InputError(path, "file", f"cannot be read ({error})") from None
    known = set(marker_names) if marker_names is not None else None
    frames: list[DetectionFrame] = []
    with handle:
        reader = csv.reader(handle)
        try:
            header = [name.strip() for name in next(reader)]
        except StopIteration:
            raise InputError(path, "header", "the file is empty") from None
        except (csv.Error, UnicodeDecodeError) as error:
            raise InputError(path, "line 1", f"not a CSV file ({error})") from None
        missing = [column for column in DETECTION_COLUMNS if column not in header]
        if missing:
            raise InputError(path, "header", f"missing column(s) {', '.join(missing)} (need t,marker,u,v)")
        column = {name: header.index(name) for name in DETECTION_COLUMNS}
        t_now: float | None = None
        named: dict[str, tuple[float, float]] = {}
        unnamed: list[tuple[float, float]] = []
        try:
            for row in reader:
                line = reader.line_num
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) < len(header):
                    raise InputError(path, f"line {line}", f"expected {len(header)} columns, got {len(row)}")
                t = _number(row[column["t"]], path, line, "t")
                u = _number(row[column["u"]], path, line, "u")
                v = _number(row[column["v"]], path, line, "v")
                name = row[column["marker"]].strip()
                if t_now is None or t != t_now:
                    if t_now is not None:
                        if t < t_now:
                            raise InputError(path, f"line {line}, column t", f"time goes back ({t} after {t_now})")
                        frames.append(DetectionFrame(t_now, named, np.array(unnamed).reshape(-1, 2)))
                    t_now, named, unnamed = t, {}, []
                if not name:
                    unnamed.append((u, v))
                    continue
                if known is not None and name not in known:
                    raise InputError(
                        path, f"line {line}, column marker", f"unknown marker {name!r} (markers: {sorted(known)})"
                    )
                if name in named:
                    raise InputError(path, f"line {line}, column marker", f"marker {name!r} twice at t = {t}")
                named[name] = (u, v)
        except (csv.Error, UnicodeDecodeError) as error:
            raise InputError(path, f"line {reader.line_num}", f"not a valid CSV row ({error})") from None
        if t_now is not None:
            frames.append(DetectionFrame(t_now, named, np.array(unnamed).reshape(-1, 2)))
    if not frames:
        raise InputError(path, "rows", "no detections in the file")
    return frames


class DetectionsWriter:
    """Write detections CSV rows (``t,marker,u,v`` plus extra columns), flushed per frame."""

    def __init__(self, path: str | Path, extra_columns: Sequence[str] = ()) -> None:
        self.path = Path(path)
        self.extra_columns = tuple(extra_columns)
        self._handle: IO[str] = self.path.open("w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(DETECTION_COLUMNS + self.extra_columns)

    def write(self, t: float, rows: Sequence[tuple[str, float, float]], extras: Sequence[Sequence[float]] = ()) -> None:
        """Write one frame: rows of (marker name or "", u, v), and per row the extra values."""
        for k, (name, u, v) in enumerate(rows):
            extra = [repr(float(x)) for x in extras[k]] if extras else []
            self._writer.writerow([repr(float(t)), name, repr(float(u)), repr(float(v)), *extra])
        self._handle.flush()

    def close(self) -> None:
        """Close the file."""
        self._handle.close()

    def __enter__(self) -> DetectionsWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def estimate_columns(joint_names: Sequence[str]) -> list[str]:
    """Header of an estimates CSV for these joints."""
    return [
        "t",
        "status",
        "x",
        "y",
        "z",
        "qx",
        "qy",
        "qz",
        "qw",
        *joint_names,
        "error_px",
        "n_markers",
        "std_x",
        "std_y",
        "std_z",
        "std_rx",
        "std_ry",
        "std_rz",
        *(f"std_{name}" for name in joint_names),
    ]


def _cell(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else ""


class EstimatesWriter:
    """Write one estimates CSV row per frame, flushed as written."""

    def __init__(self, path: str | Path, joint_names: Sequence[str]) -> None:
        self.path = Path(path)
        self.joint_names = tuple(joint_names)
        self._handle: IO[str] = self.path.open("w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(estimate_columns(self.joint_names))
        self._handle.flush()

    def write(self, state: State) -> None:
        """Write a state; a lost or ambiguous one keeps t, status and n_markers only."""
        if state.status in ("lost", "ambiguous"):
            empty = [""] * (7 + len(self.joint_names) + 1)
            row = [repr(state.t), state.status, *empty, "0", *[""] * (6 + len(self.joint_names))]
        else:
            deviations = state.standard_deviations
            row = [
                repr(state.t),
                state.status,
                *(_cell(x) for x in state.q),
                _cell(state.error_px),
                str(state.n_markers),
                *(_cell(deviations[key]) for key in ("x", "y", "z", "rx", "ry", "rz")),
                *(_cell(deviations[name]) for name in self.joint_names),
            ]
        self._writer.writerow(row)
        self._handle.flush()

    def close(self) -> None:
        """Close the file."""
        self._handle.close()

    def __enter__(self) -> EstimatesWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_estimates(path: str | Path) -> Iterator[dict[str, str]]:
    """Rows of an estimates CSV as dictionaries of strings (for reports and tests)."""
    with Path(path).open(newline="") as handle:
        yield from csv.DictReader(handle)
