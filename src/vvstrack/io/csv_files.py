"""CSV files of DESIGN section 4: detections in and out, estimates out and back in.

Detections: ``t,marker,u,v`` one row per detected marker per frame (extra columns allowed; those
``vvstrack detect`` writes, ``quality,diameter_px,x,y,z,nx,ny,nz``, are read: the rings' own 3D).
Estimates: ``t,status,x,y,z,qx,qy,qz,qw,<joints>,error_px,n_markers`` then standard deviations
``std_x,std_y,std_z,std_rx,std_ry,std_rz,std_<joint>`` (position and rotation vector in F_c), then
``n_rejected`` (markers the estimator left out). Lost frames (and ambiguous ones) keep their row, with
empty pose and error columns; a value that is not finite is written as an empty cell. Every row is
flushed as it is written, so an interrupted run leaves a valid file. :func:`read_estimates` is the one
reader of that file (reports, the demo, tests).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Mapping, Sequence

import numpy as np

from .._fields import read_text_file
from ..detect.detections import Detections
from ..estimate import State
from ..exceptions import InputError

DETECTION_COLUMNS = ("t", "marker", "u", "v")

#: The optional columns ``vvstrack detect`` writes of each ring, read when present: its quality, its outer
#: diameter along the major axis [px], and its own 3D (the more likely circle pose: centre in F_c [m] and
#: unit normal facing the camera).
RING_COLUMNS = ("quality", "diameter_px", "x", "y", "z", "nx", "ny", "nz")


@dataclass(frozen=True)
class DetectionFrame:
    """The detections of one frame.

    Attributes:
        t: timestamp [s].
        named: marker name -> (u, v) [px].
        unnamed: (k, 2) centres of detections with no marker name [px].
        rings: per optional column of :data:`RING_COLUMNS` the file has, the unnamed detections' values
            (k,) (NaN in empty cells).
    """

    t: float
    named: dict[str, tuple[float, float]]
    unnamed: np.ndarray
    rings: Mapping[str, np.ndarray] = field(default_factory=dict)

    def detections(self, outer_diameter: float | None = None) -> Detections:
        """The unnamed detections as the naming takes them: with the rings' own 3D when every one has it.

        The file holds one circle pose per ring (the detector's more likely one); the other solution of
        the circle-pose ambiguity, which the naming also weighs, is that of the same circle's cone: its
        radius is half ``outer_diameter`` [m] (the model's rings), or else the one the ring's
        ``diameter_px`` gives at its distance. Without ``x, y, z, nx, ny, nz`` (or with a cell empty), the
        centres alone (:meth:`Detections.from_centres`).
        """
        if not all(name in self.rings for name in RING_COLUMNS[2:]) or not len(self.unnamed):
            return Detections.from_centres(self.unnamed)
        centres = np.column_stack([self.rings[name] for name in "xyz"])
        normals = np.column_stack([self.rings[name] for name in ("nx", "ny", "nz")])
        length = np.linalg.norm(normals, axis=1)
        if not (np.all(np.isfinite(centres)) and np.all(length > 0.5) and np.all(centres[:, 2] > 0)):
            return Detections.from_centres(self.unnamed)
        normals = normals / length[:, None]
        if outer_diameter is not None:
            radii = np.full(len(centres), 0.5 * outer_diameter)
        elif "diameter_px" in self.rings and np.all(self.rings["diameter_px"] > 0):
            # the major axis is the circle's diameter seen across the line of sight, undistorted
            radii = 0.5 * self.rings["diameter_px"] / _pixels_per_metre(self.unnamed, centres)
        else:
            radii = None
        quality = self.rings.get("quality")
        return MeasuredDetections.from_poses(self.unnamed, centres, normals, radii, quality)


def _pixels_per_metre(pixels: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(k,) how many pixels a metre across the line of sight spans at each ring's distance.

    The focal length fitted to the file's own rows (u, v against x / z, y / z, least squares) over the
    ring's distance.
    """
    x = centres[:, :2] / centres[:, 2:]
    if len(x) >= 2 and np.ptp(x[:, 0]) > 1e-6 and np.ptp(x[:, 1]) > 1e-6:
        f = 0.5 * (abs(np.polyfit(x[:, 0], pixels[:, 0], 1)[0]) + abs(np.polyfit(x[:, 1], pixels[:, 1], 1)[0]))
    else:  # one ring: its pixel offset over its angle (a camera centred on the image)
        f = float(np.median(np.linalg.norm(pixels, axis=1) / np.maximum(np.linalg.norm(x, axis=1), 1e-9)))
    return f / np.linalg.norm(centres, axis=1)


@dataclass(frozen=True)
class MeasuredDetections(Detections):
    """Detections known by their centres and their own 3D (both circle poses), with no conics.

    What a detections file gives (:meth:`DetectionFrame.detections`).

    Attributes:
        given_positions: (k, 2, 3) the two circle-pose centres in F_c [m], the file's first.
        given_normals: (k, 2, 3) their unit normals facing the camera.
    """

    given_positions: np.ndarray | None = None
    given_normals: np.ndarray | None = None

    _PER_RING = (*Detections._PER_RING, "given_positions", "given_normals")

    @classmethod
    def from_poses(
        cls,
        pixels: np.ndarray,
        centres: np.ndarray,
        normals: np.ndarray,
        radii: np.ndarray | None,
        quality: np.ndarray | None = None,
    ) -> MeasuredDetections:
        """From centres (k, 2) [px] and one circle pose per ring (centres (k, 3) [m], unit normals (k, 3)).

        The other pose is the same cone's at the rings' radii (k,) [m] (None: the one given twice).
        """
        k = len(pixels)
        positions = np.repeat(centres[:, None], 2, axis=1)
        turned = np.repeat(normals[:, None], 2, axis=1)
        if radii is not None:
            other_positions, other_normals = _other_pose(centres, normals, radii)
            positions[:, 1], turned[:, 1] = other_positions, other_normals
        turned = np.where((np.einsum("kd,kd->k", normals, centres) > 0)[:, None, None], -turned, turned)
        conics = np.full((k, 3, 3), np.nan)
        score = np.ones(k) if quality is None else np.where(np.isfinite(quality), quality, 1.0)
        return cls(np.asarray(pixels, float).reshape(-1, 2), conics, conics.copy(), score, np.full(k, np.nan),
                   given_positions=positions, given_normals=turned)  # fmt: skip

    @property
    def has_3d(self) -> bool:
        """Always: the file gave each ring's 3D."""
        return self.given_positions is not None

    @property
    def positions(self) -> np.ndarray:
        """(k, 2, 3) ring centres in F_c [m], the two circle-pose solutions, the file's first."""
        assert self.given_positions is not None
        return self.given_positions

    @property
    def normals(self) -> np.ndarray:
        """(k, 2, 3) unit ring normals facing the camera, in the order of :attr:`positions`."""
        assert self.given_normals is not None
        return self.given_normals

    @property
    def resolved(self) -> np.ndarray:
        """(k,) False: no inner ellipse decided between the two poses (the model does)."""
        return np.zeros(len(self), dtype=bool)


def _other_pose(centres: np.ndarray, normals: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The other circle pose (centres (k, 3), normals (k, 3)) of the cone the given one sees.

    The conic of the circle's image at ``radii`` (k,) [m], then its two solutions (the one nearer the
    given normal is the given pose).
    """
    from ..detect.conics import circle_poses

    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    a = np.cross(normals, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(normals, a)
    H = np.stack([radii[:, None] * a, radii[:, None] * b, centres], axis=2)  # unit circle -> rays
    inverse = np.linalg.inv(H)
    conics = np.transpose(inverse, (0, 2, 1)) @ np.diag([1.0, 1.0, -1.0]) @ inverse
    positions, turned = circle_poses(conics, 1.0)
    rows = np.arange(len(centres))
    given = np.argmax(np.abs(np.einsum("ksd,kd->ks", turned, normals)), axis=1)
    scale = np.linalg.norm(centres, axis=1) / np.linalg.norm(positions[rows, given], axis=1)  # 1 m -> radii
    return positions[rows, 1 - given] * scale[:, None], turned[rows, 1 - given]


def _number(text: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(path, f"line {line}, column {column}", f"{text[:40]!r} is not a number") from None
    if not math.isfinite(value) or abs(value) > 1e12:
        raise InputError(path, f"line {line}, column {column}", f"{text[:40]!r} is not a finite, plausible number")
    return value


def read_detections(path: str | Path, marker_names: Sequence[str] | None = None) -> list[DetectionFrame]:
    """Read a detections CSV into frames, in file order (timestamps must not decrease).

    The optional columns of :data:`RING_COLUMNS` (what ``vvstrack detect`` writes) are kept for the
    unnamed rows: :meth:`DetectionFrame.detections` gives the naming their own 3D.

    Args:
        path: the CSV file.
        marker_names: known marker names; a row naming another marker is an error.

    Raises:
        InputError: naming the file, the line and the column that is wrong.
    """
    path = Path(path)
    text = read_text_file(path)
    known = set(marker_names) if marker_names is not None else None
    frames: list[DetectionFrame] = []
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = [name.strip() for name in next(reader)]
    except StopIteration:
        raise InputError(path, "header", "the file is empty") from None
    except csv.Error as error:
        raise InputError(path, "line 1", f"not a CSV file ({error})") from None
    missing = [column for column in DETECTION_COLUMNS if column not in header]
    if missing:
        raise InputError(path, "header", f"missing column(s) {', '.join(missing)} (need t,marker,u,v)")
    for name in DETECTION_COLUMNS:
        if header.count(name) > 1:
            raise InputError(path, "header", f"column {name!r} is named twice")
    column = {name: header.index(name) for name in DETECTION_COLUMNS}
    extra = {name: header.index(name) for name in RING_COLUMNS if header.count(name) == 1}
    t_now: float | None = None
    named: dict[str, tuple[float, float]] = {}
    unnamed: list[tuple[float, float]] = []
    rings: list[list[float]] = []

    def frame() -> DetectionFrame:
        assert t_now is not None
        values = np.array(rings, dtype=float).reshape(len(rings), len(extra))
        columns = {name: values[:, k] for k, name in enumerate(extra)}
        return DetectionFrame(t_now, named, np.array(unnamed).reshape(-1, 2), columns)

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
                    frames.append(frame())
                t_now, named, unnamed, rings = t, {}, [], []
            if not name:
                unnamed.append((u, v))
                rings.append([_number(row[k], path, line, key) if row[k].strip() else math.nan
                              for key, k in extra.items()])  # fmt: skip
                continue
            if known is not None and name not in known:
                raise InputError(
                    path, f"line {line}, column marker", f"unknown marker {name[:40]!r} (markers: {sorted(known)})"
                )
            if name in named:
                raise InputError(path, f"line {line}, column marker", f"marker {name!r} twice at t = {t}")
            named[name] = (u, v)
    except csv.Error as error:
        raise InputError(path, f"line {reader.line_num}", f"not a valid CSV row ({error})") from None
    if t_now is not None:
        frames.append(frame())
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
            extra = [_cell(x) for x in extras[k]] if extras else []
            self._writer.writerow([repr(float(t)), name, repr(float(u)), repr(float(v)), *extra])
        self._handle.flush()

    def close(self) -> None:
        """Close the file."""
        self._handle.close()

    def __enter__(self) -> DetectionsWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def estimate_columns(joint_names: Sequence[str], mimic_names: Sequence[str] = ()) -> list[str]:
    """Header of an estimates CSV for these joints (the mimic joints' values appended at the end)."""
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
        "n_rejected",
        *mimic_names,
        *velocity_columns(joint_names),
    ]


def velocity_columns(joint_names: Sequence[str]) -> list[str]:
    """The velocity columns at the end of an estimates CSV (filter and smooth modes; empty in the others).

    ``vx,vy,vz``: velocity of F_o's origin in F_c [m/s]; ``wx,wy,wz``: angular velocity of F_o in F_c
    [rad/s]; ``v_<joint>`` [m/s or rad/s]; then the one-sigma ``std_`` of each.
    """
    names = ["vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{name}" for name in joint_names)]
    return [*names, *(f"std_{name}" for name in names)]


def _cell(value: float) -> str:
    return repr(float(value)) if math.isfinite(value) else ""


class EstimatesWriter:
    """Write one estimates CSV row per frame, flushed as written."""

    def __init__(
        self,
        path: str | Path,
        joint_names: Sequence[str],
        mimic_joints: Mapping[str, tuple[str, float, float]] | None = None,
    ) -> None:
        """Open the file and write its header.

        ``mimic_joints``: the model's (:attr:`~vvstrack.ArticulatedModel.mimic_joints`), written as columns
        after ``n_rejected``.
        """
        self.path = Path(path)
        self.joint_names = tuple(joint_names)
        self.mimic_joints = dict(mimic_joints or {})
        columns = estimate_columns(self.joint_names, tuple(self.mimic_joints))
        for name in columns:
            if columns.count(name) > 1:  # checked before the file is opened: nothing written is lost
                raise InputError(self.path, "header", f"column {name!r} would be written twice: rename the joint")
        self._handle: IO[str] = self.path.open("w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(columns)
        self._handle.flush()

    def write(self, state: State) -> None:
        """Write a state; a lost or ambiguous one keeps t, status and the counts only."""
        if not state.status.has_estimate:
            empty = [""] * (7 + len(self.joint_names) + 1)
            row = [repr(state.t), str(state.status), *empty, "0", *[""] * (6 + len(self.joint_names)), "0"]
            row += [""] * len(self.mimic_joints)
            row += [""] * (2 * (6 + len(self.joint_names)))
        else:
            deviations = state.standard_deviations
            row = [
                repr(state.t),
                str(state.status),
                *(_cell(x) for x in state.q),
                _cell(state.error_px),
                str(state.n_markers),
                *(_cell(deviations[key]) for key in ("x", "y", "z", "rx", "ry", "rz")),
                *(_cell(deviations[name]) for name in self.joint_names),
                str(state.n_rejected),
            ]
            joints = state.joints
            row += [_cell(s * joints[driver] + o) for driver, s, o in self.mimic_joints.values()]
            row += self._velocity_cells(state)
        self._writer.writerow(row)
        self._handle.flush()

    def _velocity_cells(self, state: State) -> list[str]:
        """The velocity columns of a state: empty when it carries no velocity estimate (converge, paper)."""
        velocity, deviations = state.velocity_camera, state.velocity_standard_deviations
        if velocity is None or deviations is None or state.velocity is None:
            return [""] * (2 * (6 + len(self.joint_names)))
        values = [*velocity, *(state.velocity[6 + state.joint_names.index(name)] for name in self.joint_names)]
        names = ("vx", "vy", "vz", "wx", "wy", "wz", *(f"v_{name}" for name in self.joint_names))
        return [*(_cell(float(x)) for x in values), *(_cell(deviations[name]) for name in names)]

    def close(self) -> None:
        """Close the file."""
        self._handle.close()

    def __enter__(self) -> EstimatesWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_table(path: str | Path, required: Sequence[str]) -> dict[str, np.ndarray]:
    """A CSV file as columns of floats (empty cells NaN; a ``status`` column kept as text).

    Raises:
        InputError: the file is missing or unreadable, a required column is absent, a column is named
            twice, or a cell is not a number.
    """
    path = Path(path)
    text = read_text_file(path)
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as error:
        raise InputError(path, "file", f"not a CSV file ({error})") from None
    if not rows:
        raise InputError(path, "header", "the file is empty")
    header = [name.strip() for name in rows[0]]
    for name in header:
        if header.count(name) > 1:
            raise InputError(path, "header", f"column {name!r} is named twice")
    missing = [column for column in required if column not in header]
    if missing:
        raise InputError(path, "header", f"missing column(s) {', '.join(missing)}")
    body = [row for row in rows[1:] if any(cell.strip() for cell in row)]
    if not body:
        raise InputError(path, "rows", "the file has a header but no data")
    table: dict[str, np.ndarray] = {}
    for c, column in enumerate(header):
        cells = [(row[c] if c < len(row) else "").strip() for row in body]
        if column == "status":
            table[column] = np.array(cells)
            continue
        values = np.empty(len(body))
        for line, cell in enumerate(cells, start=2):
            try:
                values[line - 2] = float(cell) if cell else math.nan
            except ValueError:
                raise InputError(path, f"line {line}, column {column}", f"{cell[:40]!r} is not a number") from None
        table[column] = values
    return table


POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


@dataclass(frozen=True)
class EstimatesTable:
    """An estimates CSV read back: its columns, and which of them are joints.

    Attributes:
        columns: column name -> values (N,) (NaN in empty cells; ``status`` as text).
        joint_names: the joint columns, in file order (between ``qw`` and ``error_px``).
    """

    columns: dict[str, np.ndarray]
    joint_names: tuple[str, ...]

    def __getitem__(self, column: str) -> np.ndarray:
        return self.columns[column]

    def __contains__(self, column: object) -> bool:
        return column in self.columns

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def t(self) -> np.ndarray:
        """(N,) timestamps [s]."""
        return self.columns["t"]

    @property
    def status(self) -> np.ndarray:
        """(N,) status of each row, as text."""
        return self.columns["status"]

    @property
    def has_estimate(self) -> np.ndarray:
        """(N,) rows that carry a pose (``ok`` and ``degraded``)."""
        return np.isin(self.status, ("ok", "degraded"))

    def configurations(self) -> np.ndarray:
        """(N, 7 + n) configurations ``(x, y, z, qx, qy, qz, qw, joints...)``; NaN rows where lost."""
        return np.column_stack([self.columns[c] for c in (*POSE_COLUMNS, *self.joint_names)])


def read_estimates(path: str | Path) -> EstimatesTable:
    """Read an estimates CSV (DESIGN section 4) written by vvstrack or any tool that follows it.

    Raises:
        InputError: naming the file, and the column or line that is wrong.
    """
    table = read_table(path, ["t", "status", *POSE_COLUMNS, "error_px", "n_markers"])
    names = list(table)
    if names.index("error_px") < names.index("qw"):
        raise InputError(path, "header", "the joint columns lie between qw and error_px: error_px comes first")
    return EstimatesTable(table, tuple(names[names.index("qw") + 1 : names.index("error_px")]))
