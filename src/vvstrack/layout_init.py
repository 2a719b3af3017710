"""``vvstrack init``: a first markers file from a URDF alone, its ring sites chosen by the layout designer.

The URDF's ``package://`` packages are found as ROS finds them (a folder with a ``package.xml`` of that
name among the URDF's folders, their subfolders, or ``ROS_PACKAGE_PATH``), unless given. F_o is the root
link's frame (written as an explicit ``base_frame``, so that it can be moved). Candidate ring sites are
sampled on the links' meshes or shapes (:func:`vvstrack.geometry.sample_ring_sites`) and K of them chosen
by :func:`vvstrack.design.select_layout` over a range of views (a views file, or the default: in front of
the object, +-30 degrees of azimuth and elevation at three distances, every joint at its lower limit,
middle and upper limit), as ``vvstrack design --candidates N --select K`` chooses them. Each ring is
written with ``calibrate: true`` and the ``prior_std`` of a hand placement, and comments say where it goes
and what to measure; the YAML text is written here, so the comments survive.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .camera import Camera
from .design import (
    DEFAULT_TARGETS,
    ViewSet,
    default_configurations,
    far_enough,
    layout_information,
    parameter_targets,
    read_views,
    select_layout,
    sigmas,
    worst_normalised,
)
from .exceptions import InputError
from .geometry import grid_views, sample_ring_sites
from .markers_file import Marker
from .model import ArticulatedModel
from .threads import single_blas_thread

__all__ = ["InitResult", "find_package_paths", "default_ring_count", "init_views", "init_markers_file"]

#: One-sigma of a ring glued by hand where a drawing says, before it is measured [m].
HAND_PLACEMENT_STD = 0.005
#: Candidate ring sites sampled on the links' surfaces.
DEFAULT_CANDIDATES = 200
#: Share of the smaller image side the object spans at the default views' middle distance.
_FILL = 0.8
#: Smallest ring in the image at the farthest view before ``init`` says the rings are small [px].
_SMALL_RING_PX = 25.0


@dataclass(frozen=True)
class InitResult:
    """What ``vvstrack init`` chose and how well it sees the object over the views.

    Attributes:
        markers: the chosen rings, in the written file's order.
        candidates: how many candidate sites were sampled.
        rows: (views, configurations) of the range the layout was chosen over.
        coverage: parameter name -> share of the rows where the layout observes it.
        criterion: worst one-sigma / target over the rows where some candidate layout observes it.
        notes: lines worth printing (small rings, unread meshes).
    """

    markers: tuple[Marker, ...]
    candidates: int
    rows: tuple[int, int]
    coverage: Mapping[str, float]
    criterion: float
    notes: tuple[str, ...] = ()


def _package_name(folder: Path) -> str | None:
    """The ``<name>`` of a folder's ``package.xml``, or None."""
    manifest = folder / "package.xml"
    if not manifest.is_file():
        return None
    try:
        element = ET.parse(manifest).getroot().find("name")
    except (ET.ParseError, OSError):
        return None
    return None if element is None or not element.text else element.text.strip()


def find_package_paths(urdf: Path, given: Mapping[str, Path] | None = None) -> dict[str, Path]:
    """The folder of every package the URDF's ``package://`` URIs name, as ROS resolves them.

    ``given`` first; then, for each folder from the URDF's up to the file system's root, the folder itself
    and its subfolders whose ``package.xml`` names the package; then the ``ROS_PACKAGE_PATH`` entries and
    their subfolders.

    Raises:
        InputError: a package found nowhere (naming it and ``--package-path``).
    """
    given = dict(given or {})
    try:
        text = urdf.read_text(encoding="utf-8", errors="replace")
    except OSError as error:
        raise InputError(urdf, "file", f"cannot be read ({error.strerror or error})") from None
    names = sorted(set(re.findall(r"package://([^/\"'\s]+)/", text)))
    ancestors = [urdf.resolve().parent, *urdf.resolve().parent.parents]
    ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    found = {}
    for name in names:
        if name in given:
            found[name] = Path(given[name])
            continue
        for root in [*ancestors, *ros]:
            hits = [root] if _package_name(root) == name else []
            if not hits and root.is_dir() and root not in ancestors[-1:]:  # not every folder under /
                try:
                    hits = [
                        child for child in sorted(root.iterdir()) if child.is_dir() and _package_name(child) == name
                    ]
                except OSError:
                    hits = []
            if hits:
                found[name] = hits[0]
                break
        else:
            raise InputError(
                urdf,
                f"package://{name}",
                "no folder with a package.xml of that name among the URDF's folders, their subfolders or "
                f"ROS_PACKAGE_PATH: give --package-path {name}=DIR",
            )
    return found


def default_ring_count(model: ArticulatedModel) -> int:
    """Four rings for the base, two for each joint of the object (six for the printer, as in the paper)."""
    return 4 + 2 * len(model.joint_names)


def _object_box(model: ArticulatedModel, configurations: Sequence[Mapping[str, float]]) -> tuple[np.ndarray, ...]:
    """(lower, upper) corners (3,) of the object's surfaces in F_o over the configurations [m]."""
    corners = []
    for joints in configurations:
        q = model.initial_guess.copy()
        q[:7] = [0, 0, 0, 0, 0, 0, 1]  # F_c = F_o: the surfaces in F_o
        for name, value in joints.items():
            q[7 + model.joint_names.index(name)] = value
        triangles = model.surfaces.placed(model, model.pinocchio_from_configuration(q)).reshape(-1, 3)
        corners += [triangles.min(axis=0), triangles.max(axis=0)]
    corners = np.array(corners)
    return corners.min(axis=0), corners.max(axis=0)


def init_views(
    model: ArticulatedModel, camera: Camera, front: Sequence[float] = (1, 0, 0), up: Sequence[float] = (0, 0, 1)
) -> ViewSet:
    """The default range: the object's box centre seen from ``front``, +-30 degrees, at 0.8, 1, 1.25 x d.

    d puts the camera where the object's box, seen face-on, spans 80 % of the smaller image side
    (beyond the box's front face). Every joint at its lower limit, middle and upper limit.
    """
    configurations = default_configurations(model)
    lower, upper = _object_box(model, configurations)
    up_axis = np.asarray(up, dtype=float) / np.linalg.norm(up)
    front_axis = np.asarray(front, dtype=float)
    front_axis = front_axis - (front_axis @ up_axis) * up_axis
    if np.linalg.norm(front_axis) < 1e-9:
        raise InputError("argument", "--front", "must not be along --up")
    front_axis /= np.linalg.norm(front_axis)
    side = np.cross(up_axis, front_axis)
    half = (upper - lower) / 2
    extent = lambda axis: 2 * float(np.abs(axis) @ half)  # noqa: E731 - the box's width along an axis
    distance = extent(front_axis) / 2 + max(
        extent(side) * camera.fx / (_FILL * camera.width), extent(up_axis) * camera.fy / (_FILL * camera.height)
    )
    views = grid_views(
        (lower + upper) / 2,
        np.array([0.8, 1.0, 1.25]) * distance,
        np.linspace(-30, 30, 5),
        np.linspace(-30, 30, 5),
        up_axis,
        front_axis,
    )
    return ViewSet(views, configurations)


def _probe(urdf: Path, package_paths: Mapping[str, Path], markers: Sequence[Marker], source: Path) -> ArticulatedModel:
    """The URDF with the given markers, F_o on the root link (as the written file has it)."""
    from .urdf import Urdf

    root = Urdf.read(urdf, source).root_link
    return ArticulatedModel(
        str(urdf), markers, base_frame=np.eye(4), base_parent=root, package_paths=package_paths, source=source
    )


def _middle_row(viewset: ViewSet) -> int:
    """The view closest to the views' mean eye, at the middle configuration (the initial guess)."""
    eyes = np.array([view.eye for view in viewset.views])
    return int(np.argmin(np.linalg.norm(eyes - eyes.mean(axis=0), axis=1)))


@single_blas_thread
def init_markers_file(
    urdf: str | Path,
    camera: Camera,
    out: str | Path,
    *,
    rings: int | None = None,
    views: str | Path | None = None,
    package_paths: Mapping[str, Path] | None = None,
    diameter: float = 0.04,
    ratio: float = 0.4,
    front: Sequence[float] = (1, 0, 0),
    up: Sequence[float] = (0, 0, 1),
    candidates: int = DEFAULT_CANDIDATES,
    prior_std: float = HAND_PLACEMENT_STD,
    noise_px: float = 0.5,
    max_view_angle_deg: float = 60.0,
    seed: int = 0,
    command: str = "",
) -> InitResult:
    """Write a first markers file for ``urdf`` to ``out``: K ring sites chosen over the views.

    Raises:
        InputError: a bad URDF, camera or views file, a package not found, no surface to put a ring on,
            fewer sites than rings, or an output that cannot be written.
    """
    urdf, out = Path(urdf), Path(out)
    if not out.parent.is_dir():
        raise InputError(out, "--out", f"the folder {out.parent} does not exist")
    if not out.name.endswith((".yaml", ".yml")):
        raise InputError(out, "--out", "a markers file is YAML: name it .yaml")
    packages = find_package_paths(urdf, package_paths)
    from .urdf import Urdf

    root = Urdf.read(urdf, urdf).root_link
    placeholder = Marker("init_probe", root, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    probe = _probe(urdf, packages, [placeholder], urdf)
    notes = [f"{line}: that link has no ring site and hides nothing" for line in probe.surfaces.skipped]
    viewset = read_views(views, probe) if views is not None else init_views(probe, camera, front, up)
    count = default_ring_count(probe) if rings is None else rings
    if count < 1:
        raise InputError("argument", "--rings", f"must be at least 1, got {count}")
    rng = np.random.default_rng(seed)
    found = sample_ring_sites(probe.surfaces, list(probe.surfaces.links), candidates, diameter, rng)
    if not found:
        raise InputError(urdf, "geometry", f"no link has a surface where a {1e3 * diameter:g} mm ring lies flat")
    sites = [
        Marker(f"c{k}", link, position, normal, "whycon", diameter, ratio * diameter)
        for k, (link, position, normal) in enumerate(found)
    ]
    layout = _probe(urdf, packages, sites, urdf)
    information = layout_information(layout, camera, viewset, noise_px, max_view_angle_deg)
    per_marker = information.per_marker
    goal = parameter_targets(layout, DEFAULT_TARGETS)
    middle = information.q[len(viewset.configurations) // 2]
    positions = layout.marker_positions(middle)
    compatible = far_enough(positions, positions, diameter)
    feasible = np.isfinite(sigmas(per_marker.sum(axis=1)))
    if count > len(sites):
        raise InputError("argument", "--rings", f"K = {count} is more than the {len(sites)} ring sites found")
    nothing = np.zeros(per_marker.shape[:1] + per_marker.shape[2:])
    try:
        chosen = select_layout(nothing, per_marker, count, goal, compatible, np.ones(len(sites), bool), feasible)
    except InputError as error:
        raise InputError("argument", "--rings", error.problem) from None
    deviations = sigmas(per_marker[:, chosen].sum(axis=1))
    criterion = worst_normalised(deviations, goal, feasible)[0]
    coverage = {name: float(np.isfinite(deviations[:, j]).mean()) for j, name in enumerate(layout.parameter_names)}
    links = list(probe.surfaces.links)
    order = sorted(chosen, key=lambda c: (links.index(sites[c].link), *np.round(sites[c].position, 4)))
    markers = tuple(
        Marker(
            f"m{k}",
            sites[c].link,
            sites[c].position,
            sites[c].normal,
            "whycon",
            diameter,
            ratio * diameter,
            True,
            prior_std,
            (prior_std,) * 3,
        )  # fmt: skip
        for k, c in enumerate(order)
    )
    row = _middle_row(viewset) * len(viewset.configurations) + len(viewset.configurations) // 2
    far = max(float(np.linalg.norm(view.eye - view.target)) for view in viewset.views)
    smallest = camera.fx * diameter / far
    if smallest < _SMALL_RING_PX:
        notes.append(
            f"note: a {1e3 * diameter:g} mm ring is about {smallest:.0f} px across at the farthest view ({far:.2f} m);"
            f" the detector wants {_SMALL_RING_PX:g} px or more: larger rings (--diameter) or closer views"
        )
    text = _markers_yaml(urdf, packages, out, root, markers, probe, information.q[row], prior_std, command)
    try:
        out.write_text(text)
    except OSError as error:
        raise InputError(out, "--out", f"cannot write it ({error.strerror or error})") from None
    ArticulatedModel.from_markers_file(out)  # the file reads back as track reads it
    return InitResult(
        markers,
        len(sites),
        (len(viewset.views), len(viewset.configurations)),
        coverage,
        criterion,
        tuple(notes),
    )


def _number(value: float) -> str:
    text = f"{value:.4f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def _vector(values: Sequence[float]) -> str:
    return "[" + ", ".join(_number(float(v)) for v in values) + "]"


def _where(marker: Marker, triangles: np.ndarray) -> str:
    """Where a ring is on its link, from the link's bounding box: which face, and how far from its edges."""
    if not len(triangles):
        return ""
    points = triangles.reshape(-1, 3)
    lower, upper = points.min(axis=0), points.max(axis=0)
    axis = int(np.argmax(np.abs(marker.normal)))
    sign = "+" if marker.normal[axis] > 0 else "-"
    names = "xyz"
    if abs(marker.normal[axis]) > 0.99:
        face = f"on its {sign}{names[axis]} face ({names[axis]} = {_number(marker.position[axis])} m)"
    else:
        face = f"facing {_vector(marker.normal)}"
    parts = []
    for k in range(3):
        if k == axis and abs(marker.normal[axis]) > 0.99:
            continue
        below, above = marker.position[k] - lower[k], upper[k] - marker.position[k]
        edge = f"-{names[k]}" if below <= above else f"+{names[k]}"
        parts.append(f"{1e3 * min(below, above):.0f} mm from its {edge} edge")
    return f"{face}, centre {', '.join(parts)}"


def _markers_yaml(
    urdf: Path,
    packages: Mapping[str, Path],
    out: Path,
    root: str,
    markers: Sequence[Marker],
    model: ArticulatedModel,
    q: np.ndarray,
    prior_std: float,
    command: str,
) -> str:
    from . import __version__

    def relative(path: Path) -> str:
        return os.path.relpath(Path(path).resolve(), out.parent.resolve())

    outer, inner = markers[0].outer_diameter, markers[0].inner_diameter
    lines = [
        f"# A first markers file for {urdf.name}, from the URDF alone (vvstrack init, vvstrack {__version__}).",
        *([f"#   {command}"] if command else []),
        "# The ring sites were chosen by the layout designer (as vvstrack design --candidates N --select K).",
        "#",
        "# What to do:",
        f"#   1. Print the rings at their size: vvstrack sheet --markers {out.name} --out sheet.pdf",
        "#      (print at 100 %, no 'fit to page'; the sheet's bar must measure 100 mm).",
        "#   2. Glue each ring flat where its comment says, facing along its normal: xyz and normal are in",
        "#      its link's frame (the URDF's <link>: origin and axes of that link).",
        "#   3. Measure where each ring's centre really is (from the same edges, with a ruler) and write it",
        "#      in xyz [m]; then std: 0.001 (a ruler's one-sigma) instead of the hand placement's.",
        "#   4. Measure the printed rings' diameters (the black outer edge, the white centre) and write them",
        "#      in defaults if they differ.",
        "#   5. Optionally refine the places from a recording: vvstrack calibrate --markers THIS --camera C.yaml",
        "#      --input run.mp4 --out calibrated/  (calibrate: true marks xyz as a guess, prior_std its one-sigma).",
        "#   vvstrack track takes this file as it is, before or after these steps.",
        f"urdf: {relative(urdf)}",
    ]
    if packages:
        lines.append("package_paths:                     # where package:// URIs point (relative to this file)")
        lines += [f"  {name}: {relative(path)}" for name, path in sorted(packages.items())]
    lines += [
        "# F_o, the frame the estimates (x, y, z, qx, qy, qz, qw) are in: the root link's own frame here;",
        "# move it with xyz [m] and rpy [rad]. Views files (vvstrack design --views) are in F_o too.",
        "base_frame:",
        f"  parent: {root}",
        "  xyz: [0, 0, 0]",
        "  rpy: [0, 0, 0]",
        "defaults:",
        "  type: whycon",
        f"  outer_diameter: {_number(outer)}     # metres: the black ring's outer edge, as printed (measure it)",
        f"  inner_diameter: {_number(inner)}    # metres: the white centre",
        "markers:",
    ]
    for marker in markers:
        where = _where(marker, model.surfaces.of_link(marker.link))
        joint = _joint_of(model, marker.link)
        moves = f" (moves with joint {joint})" if joint else ""
        lines.append(f"  # {marker.name}: on link {marker.link}{moves}, {where}")
        lines.append(
            f"  - {{name: {marker.name}, link: {marker.link}, xyz: {_vector(marker.position)}, "
            f"normal: {_vector(marker.normal)},"
        )
        lines.append(f"     calibrate: true, prior_std: {_number(prior_std)}, std: {_number(prior_std)}}}")
    position, quaternion = q[:3], q[3:7]
    joints = ", ".join(f"{name}: {_number(q[7 + k])}" for k, name in enumerate(model.joint_names))
    lines += [
        "# Where the object is at the start, seen from the middle of the views (F_o in the camera frame).",
        "initial_guess:",
        f"  position: {_vector(position)}",
        f"  quaternion_xyzw: {_vector(quaternion)}",
        f"  joints: {{{joints}}}",
    ]
    return "\n".join(lines) + "\n"


def _joint_of(model: ArticulatedModel, link: str) -> str:
    """The nearest movable joint above a link (empty for the root's rigid part)."""
    document = model._document  # noqa: SLF001 - the checked URDF's tree
    while link in document.parent_joint:
        joint = document.parent_joint[link]
        if joint.get("type") != "fixed" and joint.get("name") in model.joint_names:
            return str(joint.get("name"))
        parent = joint.find("parent")
        link = "" if parent is None else str(parent.get("link"))
    return ""
