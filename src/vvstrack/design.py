"""``vvstrack design``: how well a marker layout can be estimated from given viewpoints, and a better layout.

For each view (a camera placement in F_o) and configuration of the joints, the markers the camera sees
(:mod:`vvstrack.geometry`: in the image, facing it, not hidden by the links) give the Fisher information
``A^T A / sigma^2`` of the configuration; its inverse is the Cramer-Rao bound, here reported as one-sigma
in the estimates file's parameters: position and rotation vector of F_o in F_c, then the joints. A
parameter the visible markers cannot determine is unobservable in that view (empty in ``design.csv``).

That bound is the pixel noise's alone, and averaging over frames shrinks it. The model's own errors do not
average out: the camera's intrinsics (``Camera.intrinsics_std``, the documented defaults without one) and
the markers' placements (``Marker.std``, 1 mm per axis without one) add ``G C G^T`` to the covariance
(``G = (A^T A)^-1 A^T``, C their pixel covariance), computed by the compiled core's ``summarize`` as the
estimator's covariance is (:func:`model_covariances`). ``design`` reports each sigma without and with it
(``std_<parameter>`` and ``std_total_<parameter>``): the second is the floor a layout cannot go below.

A better layout is chosen among candidate ring sites on the links' surfaces
(:func:`vvstrack.geometry.sample_ring_sites`): greedy additions, then swaps while one improves, on the
criterion "worst sigma over views and parameters, each divided by its target". While no layout
determines every parameter, the search adds a weak prior (1000 targets of one-sigma) so that partial
layouts can be compared; the reported criterion has no prior (infinite when a view leaves a parameter
unobservable). Chosen rings keep 1.5 outer diameters between centres, so that they never overlap. The search
minimises the pixel-noise bound; the model's part is reported for the layouts found, not optimised.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence, TextIO

import numpy as np

from ._fields import check_number, check_vector, load_yaml_mapping, require
from .camera import Camera
from .estimate.problem import Summary, compute_reprojection, core_solver
from .exceptions import InputError
from .geometry import View, Visibility, checked_view, circle_points, grid_views, marker_visibility, sample_ring_sites
from .markers_file import Marker, marker_entry, read_markers_file, write_markers_file
from .model import ArticulatedModel
from .rotations import matrix_from_quaternion_xyzw
from .threads import single_blas_thread

__all__ = [
    "View",
    "grid_views",
    "ViewSet",
    "Information",
    "read_views",
    "default_views",
    "layout_information",
    "model_covariances",
    "total_sigmas",
    "run_design",
]

#: Default targets: base position [m], base rotation [rad], prismatic joint [m], revolute joint [rad].
DEFAULT_TARGETS = (1e-3, math.radians(0.1), 1e-3, math.radians(0.2))
#: Weight of the search's prior, relative to the targets' information (one-sigma of 1000 targets).
_PRIOR = 1e-6
#: Smallest centre distance of two chosen rings, in outer diameters.
RING_SEPARATION = 1.5


def far_enough(a: np.ndarray, b: np.ndarray, diameter: float) -> np.ndarray:
    """(len(a), len(b)): whether rings centred at a (m, 3) and b (n, 3) are :data:`RING_SEPARATION` apart."""
    return np.linalg.norm(a[:, None] - b[None], axis=2) >= RING_SEPARATION * diameter


@dataclass(frozen=True)
class ViewSet:
    """The views and joint configurations a layout is judged on (every view at every configuration)."""

    views: tuple[View, ...]
    configurations: tuple[dict[str, float], ...]

    @property
    def is_grid(self) -> bool:
        """The views are a generated grid (figures over azimuth and elevation)."""
        return all(view.grid is not None for view in self.views)


def _range(value: Any, source: Path, field: str) -> np.ndarray:
    low, high, count = check_vector(value, 3, source, field)
    if count < 1 or count != int(count) or count > 1000:
        raise InputError(source, field, f"the count must be a whole number from 1 to 1000, got {count}")
    if high < low:
        raise InputError(source, field, f"expected [min, max, n] with min <= max, got {[low, high, count]}")
    return np.linspace(low, high, int(count))


def read_views(path: str | Path, model: ArticulatedModel) -> ViewSet:
    """Read a views file: ``views: [{eye, target, up}]`` or ``grid: {...}``, and optional ``configurations``.

    Raises:
        InputError: naming the file and the field that is wrong.
    """
    path = Path(path)
    data = load_yaml_mapping(path)
    if ("views" in data) == ("grid" in data):
        raise InputError(path, "views", "give either views: [...] or grid: {...}")
    if "views" in data:
        items = data["views"]
        if not isinstance(items, list) or not items:
            raise InputError(path, "views", "expected a non-empty list of {eye, target, up}")
        views = []
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise InputError(path, f"views[{i}]", "expected a mapping {eye, target, up}")
            eye = check_vector(require(item, "eye", path, f"views[{i}]."), 3, path, f"views[{i}].eye")
            target = check_vector(require(item, "target", path, f"views[{i}]."), 3, path, f"views[{i}].target")
            up = check_vector(item.get("up", [0, 0, 1]), 3, path, f"views[{i}].up")
            views.append(checked_view(eye, target, up, path, f"views[{i}]"))
        views_tuple = tuple(views)
    else:
        grid = data["grid"]
        if not isinstance(grid, dict):
            raise InputError(path, "grid", "expected a mapping {target, distance, azimuth_deg, elevation_deg}")
        views_tuple = grid_views(
            check_vector(grid.get("target", [0, 0, 0]), 3, path, "grid.target"),
            _range(require(grid, "distance", path, "grid."), path, "grid.distance"),
            _range(require(grid, "azimuth_deg", path, "grid."), path, "grid.azimuth_deg"),
            _range(require(grid, "elevation_deg", path, "grid."), path, "grid.elevation_deg"),
            check_vector(grid.get("up", [0, 0, 1]), 3, path, "grid.up"),
            check_vector(grid.get("front", [1, 0, 0]), 3, path, "grid.front"),
            path,
            "grid",
        )
    configurations = default_configurations(model)
    if data.get("configurations") is not None:
        items = data["configurations"]
        if not isinstance(items, list) or not items:
            raise InputError(path, "configurations", "expected a non-empty list of {joint: value}")
        configurations = tuple(_configuration_entry(item, i, path, model) for i, item in enumerate(items))
    return ViewSet(views_tuple, configurations)


def _configuration_entry(item: Any, index: int, path: Path, model: ArticulatedModel) -> dict[str, float]:
    field = f"configurations[{index}]"
    if not isinstance(item, dict):
        raise InputError(path, field, "expected a mapping joint name -> value")
    values = {}
    for name, value in item.items():
        if name not in model.joint_names:
            raise InputError(path, f"{field}.{name}", f"no such joint (joints: {list(model.joint_names)})")
        number = check_number(value, path, f"{field}.{name}")
        lower, upper = model.joint_limits[name]
        if not lower <= number <= upper:
            raise InputError(path, f"{field}.{name}", f"{number} is outside the limits [{lower}, {upper}]")
        values[str(name)] = number
    return values


def default_configurations(model: ArticulatedModel) -> tuple[dict[str, float], ...]:
    """Every object joint at its lower limit, middle and upper limit (together); virtual joints at the guess."""
    virtual = {joint.name for joint in model.virtual_joints}
    joints = [name for name in model.joint_names if name not in virtual]
    if not joints:
        return ({},)
    configurations = []
    for fraction in (0.0, 0.5, 1.0):
        values = {}
        for name in joints:
            lower, upper = model.joint_limits[name]
            if model.joint_types[name] == "continuous":
                values[name] = (fraction - 0.5) * 4.0 * math.pi / 3.0
            else:
                values[name] = lower + fraction * (upper - lower)
        configurations.append(values)
    return tuple(configurations)


def default_views(model: ArticulatedModel, around: np.ndarray | None = None) -> ViewSet:
    """A grid around the markers file's initial guess: 0.8-1.25 x its distance, +-30 deg azimuth, +-20 deg elevation.

    The grid turns about the camera's "up" at the guess (or at configuration ``around``), around the markers'
    centroid.
    """
    q = model.initial_guess if around is None else np.asarray(around, dtype=float)
    R_co = matrix_from_quaternion_xyzw(q[3:7])
    eye = -R_co.T @ q[:3]
    target = (model.marker_positions(q) - q[:3]) @ R_co  # the markers in F_o
    target = target.mean(axis=0)
    up = -R_co.T[:, 1]
    offset = eye - target
    distance = float(np.linalg.norm(offset))
    elevation = math.degrees(math.asin(np.clip(offset @ up / distance, -1.0, 1.0)))
    front = offset - (offset @ up) * up
    if np.linalg.norm(front) < 1e-9:  # looking along up: any horizontal front
        front = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    views = grid_views(
        target,
        np.array([0.8, 1.0, 1.25]) * distance,
        np.linspace(-30, 30, 5),
        np.linspace(elevation - 20, elevation + 20, 5),
        up,
        front,
    )
    return ViewSet(views, default_configurations(model))


def configuration(model: ArticulatedModel, view: View, joints: Mapping[str, float]) -> np.ndarray:
    """The user configuration (7 + n,) of the object seen from ``view`` with ``joints`` (others at the guess)."""
    q = model.initial_guess.copy()
    q[:7] = view.base_pose()
    for name, value in joints.items():
        if name in model.joint_names:  # a layout without a virtual joint ignores its value
            q[7 + model.joint_names.index(name)] = value
    return q


def parameter_targets(model: ArticulatedModel, targets: Sequence[float] = DEFAULT_TARGETS) -> np.ndarray:
    """(6 + n,) target one-sigma of each parameter [m or rad] from (position, rotation, prismatic, revolute)."""
    position, rotation, prismatic, revolute = targets
    joints = [prismatic if model.joint_types[name] == "prismatic" else revolute for name in model.joint_names]
    return np.array([position] * 3 + [rotation] * 3 + joints, dtype=float)


@dataclass(frozen=True)
class Information:
    """The markers' Fisher information in every row (view x configuration) of a design.

    Attributes:
        rows: (view index, joint values) of each row.
        q: (r, 7 + n) configuration of each row.
        per_marker: (r, p, 6 + n, 6 + n) information of each marker in the estimates' parameters, zero
            where the marker is not visible [1 / parameter unit^2].
        visibility: per row, the markers' :class:`~vvstrack.geometry.Visibility`.
    """

    rows: tuple[tuple[int, dict[str, float]], ...]
    q: np.ndarray
    per_marker: np.ndarray
    visibility: tuple[Visibility, ...]

    @property
    def visible(self) -> np.ndarray:
        """(r, p) markers visible in each row."""
        return np.array([v.visible for v in self.visibility], dtype=bool).reshape(len(self.rows), -1)


def layout_information(
    model: ArticulatedModel, camera: Camera, viewset: ViewSet, noise_px: float, max_view_angle_deg: float
) -> Information:
    """The information of each of the model's markers in each view and configuration.

    A tangent step (linear, angular in F_o) moves F_o by ``R`` times it in F_c, so the articulation matrix
    in the estimates' parameters (position and rotation vector in F_c) is ``A diag(R^T, R^T, I)``.
    """
    rows, qs, blocks, visibility = [], [], [], []
    for index, view in enumerate(viewset.views):
        for joints in viewset.configurations:
            q = configuration(model, view, joints)
            seen = marker_visibility(model, camera, q, max_view_angle_deg)
            A = compute_reprojection(model, camera, model.pinocchio_from_configuration(q)).A.copy()  # (p, 2, nv)
            R = matrix_from_quaternion_xyzw(q[3:7])
            A[:, :, :3] = A[:, :, :3] @ R.T
            A[:, :, 3:6] = A[:, :, 3:6] @ R.T
            A *= seen.visible[:, None, None]
            A[~np.isfinite(A)] = 0.0
            blocks.append(np.einsum("pki,pkj->pij", A, A) / noise_px**2)
            rows.append((index, dict(joints)))
            qs.append(q)
            visibility.append(seen)
    return Information(tuple(rows), np.array(qs), np.array(blocks), tuple(visibility))


def _to_parameters(R: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """A tangent covariance (base twist in F_o, joints) in the estimates' parameters: ``T C T^T``, T = diag(R, R, I)."""
    T = np.eye(len(covariance))
    T[:3, :3] = T[3:6, 3:6] = R
    return T @ covariance @ T.T


def model_covariances(model: ArticulatedModel, camera: Camera, information: Information, noise_px: float) -> np.ndarray:
    """(r, 6 + n, 6 + n) covariance the model's declared errors add in each row, in the estimates' parameters.

    The camera's intrinsics uncertainty and the markers' placement uncertainty, propagated to first order
    through the visible markers' least-squares fit (``G C G^T``), by the compiled core's ``summarize`` (the
    estimator's covariance is the same call). Zero where the model is exact; rows with no visible marker are
    zero too (their parameters are unobservable anyway).
    """
    solver = core_solver(model, camera)
    nv, p = model.nv, len(model.markers)
    estimated = np.ones(nv, dtype=bool)
    for name in model.locked_joints:
        estimated[model.velocity_index[name]] = False
    diameters = np.array([m.outer_diameter for m in model.markers], dtype=float)
    block = np.empty(Summary.size(nv, p))
    out = np.zeros((len(information.rows), nv, nv))
    visible_rows = information.visible
    for r, q in enumerate(information.q):
        visible = visible_rows[r]
        if not visible.any():
            continue
        q_pin = model.pinocchio_from_configuration(q)
        pixels = compute_reprojection(model, camera, q_pin).pixels
        measured = np.where(visible[:, None], pixels, np.nan)
        active = model.marker_support[visible].any(axis=0) & estimated
        flags = solver.summarize(q_pin, measured, visible, active, estimated, float(noise_px), diameters, block)
        added = Summary.from_core(block, 0, nv, p, flags).model_covariance
        out[r] = _to_parameters(matrix_from_quaternion_xyzw(q[3:7]), added)
    return out


def total_sigmas(deviations: np.ndarray, model_covariance: np.ndarray) -> np.ndarray:
    """(r, k) one-sigma with the model's errors: ``sqrt(sigma^2 + diag(model))``; inf where unobservable."""
    variance = np.maximum(np.einsum("rii->ri", model_covariance), 0.0)
    finite = np.isfinite(deviations)
    return np.where(finite, np.sqrt(np.where(finite, deviations, 0.0) ** 2 + variance), np.inf)


def sigmas(fisher: np.ndarray) -> np.ndarray:
    """One-sigma (r, k) of each parameter from stacked information matrices (r, k, k); inf where unobservable.

    A parameter is observable when it is orthogonal to the information's null space (found on the
    Jacobi-scaled matrix, so that metres and radians compare); its variance is then the pseudo-inverse's.
    """
    fisher = np.asarray(fisher, dtype=float)
    r, k, _ = fisher.shape
    scale = np.sqrt(np.maximum(np.einsum("rii->ri", fisher), 0.0))
    seen = scale > 0
    safe = np.where(seen, scale, 1.0)
    scaled = fisher / safe[:, :, None] / safe[:, None, :]
    scaled[~seen] = 0.0
    scaled.transpose(0, 2, 1)[~seen] = 0.0
    w, V = np.linalg.eigh(scaled)
    null = w < 1e-10 * np.maximum(w.max(axis=1, keepdims=True), 1e-300)
    inverse = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    covariance = np.einsum("rik,rk,rjk->rij", V, inverse, V)
    variance = np.einsum("rii->ri", covariance) / safe**2
    leaks = np.sqrt(np.einsum("rik,rk->ri", V**2, null.astype(float)))
    observable = seen & (leaks < 1e-6)
    return np.where(observable, np.sqrt(np.maximum(variance, 0.0)), np.inf)


def worst_normalised(
    deviations: np.ndarray, targets: np.ndarray, where: np.ndarray | None = None
) -> tuple[float, int, int]:
    """The criterion: the largest sigma / target, with its (row, parameter).

    Only the entries where ``where`` (r, k) is True count, when it is given.
    """
    normalised = deviations / targets
    if where is not None:
        normalised = np.where(where, normalised, -1.0)
    flat = int(np.argmax(normalised))
    row, parameter = divmod(flat, normalised.shape[1])
    return float(normalised[row, parameter]), row, parameter


# -- the table of a layout ---------------------------------------------------------------------------


def write_design_table(
    path: Path,
    model: ArticulatedModel,
    viewset: ViewSet,
    information: Information,
    deviations: np.ndarray,
    totals: np.ndarray | None = None,
) -> None:
    """``design.csv``: view, joint values, n_visible, std_<parameter>... (empty where unobservable).

    Then the grid's distance, azimuth_deg, elevation_deg, and (``totals``) std_total_<parameter>...: the
    one-sigma with the model's errors, appended last so that readers by name keep working.
    """
    names = model.parameter_names
    header = ["view", *model.joint_names, "n_visible", *(f"std_{name}" for name in names)]
    if viewset.is_grid:
        header += ["distance", "azimuth_deg", "elevation_deg"]
    if totals is not None:
        header += [f"std_total_{name}" for name in names]
    visible = information.visible
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(header)
        for r, (index, _) in enumerate(information.rows):
            row: list[Any] = [index, *(f"{x:.9g}" for x in information.q[r, 7:]), int(visible[r].sum())]
            row += ["" if not math.isfinite(s) else f"{s:.6g}" for s in deviations[r]]
            grid = viewset.views[index].grid
            if grid is not None and viewset.is_grid:
                row += [f"{x:.6g}" for x in grid]
            if totals is not None:
                row += ["" if not math.isfinite(s) else f"{s:.6g}" for s in totals[r]]
            writer.writerow(row)


def _unit(model: ArticulatedModel, name: str) -> tuple[str, float]:
    if name in ("x", "y", "z") or (name in model.joint_types and model.joint_types[name] == "prismatic"):
        return "mm", 1e3
    return "deg", 180.0 / math.pi


def summary_lines(model: ArticulatedModel, deviations: np.ndarray, totals: np.ndarray | None = None) -> list[str]:
    """The stdout table: median and worst sigma per parameter, and how often it is unobservable.

    With ``totals``, the median and worst with the model's errors too (pixel noise only first).
    """

    def statistics(values: np.ndarray, factor: float) -> str:
        finite = values[np.isfinite(values)]
        if not len(finite):
            return f"{'-':>9} {'-':>9}"
        return f"{factor * np.median(finite):9.3f} {factor * finite.max():9.3f}"

    lines = []
    if totals is not None:
        lines.append(f"{'':<29} {'pixel noise only':^19}   {'with model errors':^19}".rstrip())
    lines.append(
        f"{'parameter':<24} {'unit':<4} {'median':>9} {'worst':>9}"
        + (f"   {'median':>9} {'worst':>9}" if totals is not None else "")
        + f" {'unobservable':>13}"
    )
    for j, name in enumerate(model.parameter_names):
        unit, factor = _unit(model, name)
        values = deviations[:, j]
        text = f"{name:<24} {unit:<4} {statistics(values, factor)}"
        if totals is not None:
            text += f"   {statistics(totals[:, j], factor)}"
        lines.append(text + f" {100 * (1 - np.isfinite(values).sum() / len(values)):12.1f}%")
    return lines


def model_errors_text(model: ArticulatedModel, camera: Camera) -> str:
    """Which model errors the totals include: the camera's intrinsics std and the markers' position std."""
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    std = camera.std_intrinsics
    given = ", ".join(f"{n} {s:.3g}" for n, s in zip(names, std) if s > 0) or "exact"
    source = "documented defaults" if camera.uses_default_std else "the camera file's intrinsics_std"
    positions = np.array([m.std for m in model.markers]).reshape(-1, 3)
    if all(m.position_std is None for m in model.markers):
        markers = "1 mm per axis (the default; the markers file gives no std)"
    elif not positions.any():
        markers = "exact (position_std 0)"
    else:
        markers = f"{1e3 * positions.min():.3g}-{1e3 * positions.max():.3g} mm per axis (the markers file)"
    return f"intrinsics std {given} ({source}); markers' position std {markers}"


# -- figures ---------------------------------------------------------------------------------------


def _pyplot():  # noqa: ANN202
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_view(
    path: Path,
    model: ArticulatedModel,
    camera: Camera,
    q: np.ndarray,
    visibility: Visibility,
    title: str,
    highlight: Sequence[str] = (),
) -> None:
    """The model's surfaces (flat-shaded, far to near) and its rings as the camera sees them at q.

    Visible rings are green, the others red with the reason; ``highlight`` names are drawn thicker.
    """
    plt = _pyplot()
    from matplotlib.collections import PolyCollection

    fig, ax = plt.subplots(figsize=(camera.width / 100, camera.height / 100), dpi=100)
    triangles = model.surfaces.placed(model, model.pinocchio_from_configuration(q))
    if len(triangles):
        depth = triangles[:, :, 2].mean(axis=1)
        front = np.all(triangles[:, :, 2] > 1e-3, axis=1)
        order = np.argsort(-depth[front])
        shown = triangles[front][order]
        pixels = camera.project(shown.reshape(-1, 3)).reshape(-1, 3, 2)
        normals = np.cross(shown[:, 1] - shown[:, 0], shown[:, 2] - shown[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        rays = shown.mean(axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        shade = 0.35 + 0.6 * np.abs(np.einsum("tk,tk->t", normals, rays))
        good = np.all(np.isfinite(pixels), axis=(1, 2))
        colours = np.repeat(shade[good, None], 3, axis=1) * [0.85, 0.87, 0.9]
        ax.add_collection(
            PolyCollection(list(pixels[good]), facecolors=colours, edgecolors=(0.3, 0.3, 0.3, 0.25), linewidths=0.3)
        )
    centres, normals = model.marker_positions(q), model.marker_normals(q)
    radii = np.array([m.outer_diameter / 2 for m in model.markers])
    rims = camera.project(circle_points(centres, normals, radii, 32).reshape(-1, 3)).reshape(len(centres), 32, 2)
    for i, name in enumerate(model.marker_names):
        if not np.all(np.isfinite(rims[i])):
            continue
        ok = bool(visibility.visible[i])
        colour = (0.1, 0.65, 0.2) if ok else (0.85, 0.15, 0.1)
        why = (
            ""
            if ok
            else (
                " (hidden)"
                if not visibility.unhidden[i]
                else " (turned away)"
                if not visibility.facing[i]
                else " (off image)"
            )
        )
        ax.fill(
            rims[i, :, 0],
            rims[i, :, 1],
            color=colour,
            alpha=0.8 if ok else 0.35,
            linewidth=2.0 if name in highlight else 0.8,
            edgecolor="k",
        )
        u, v = rims[i].mean(axis=0)
        ax.text(u + 8, v - 8, name + why, fontsize=7, color=colour)
    ax.set_xlim(-0.5, camera.width - 0.5)
    ax.set_ylim(camera.height - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def draw_grid_figures(
    out: Path, model: ArticulatedModel, viewset: ViewSet, information: Information, deviations: np.ndarray
) -> list[Path]:
    """``sigma_<parameter>.png``: the worst sigma over distances and configurations at each azimuth and elevation."""
    plt = _pyplot()
    grids = np.array([viewset.views[index].grid for index, _ in information.rows])
    azimuths, elevations = np.unique(grids[:, 1]), np.unique(grids[:, 2])
    written = []
    for j, name in enumerate(model.parameter_names):
        unit, factor = _unit(model, name)
        worst = np.full((len(elevations), len(azimuths)), -1.0)
        for r in range(len(information.rows)):
            a, e = np.searchsorted(azimuths, grids[r, 1]), np.searchsorted(elevations, grids[r, 2])
            worst[e, a] = max(worst[e, a], deviations[r, j] * factor)
        shown = np.ma.masked_invalid(np.where(np.isinf(worst), np.nan, worst))
        fig, ax = plt.subplots(figsize=(5.0, 3.8))
        step_a = azimuths[1] - azimuths[0] if len(azimuths) > 1 else 1.0
        step_e = elevations[1] - elevations[0] if len(elevations) > 1 else 1.0
        extent = (
            azimuths[0] - step_a / 2,
            azimuths[-1] + step_a / 2,
            elevations[0] - step_e / 2,
            elevations[-1] + step_e / 2,
        )
        image = ax.imshow(shown, origin="lower", extent=extent, aspect="auto", cmap="viridis")
        fig.colorbar(image, ax=ax, label=f"one-sigma of {name} [{unit}]")
        for e in range(len(elevations)):
            for a in range(len(azimuths)):
                if np.isinf(worst[e, a]):
                    ax.text(azimuths[a], elevations[e], "x", ha="center", va="center", color="red")
        ax.set_xlabel("azimuth [deg]")
        ax.set_ylabel("elevation [deg]")
        ax.set_title(
            f"Cramer-Rao one-sigma of {name} (worst over distances and configurations; x: unobservable)", fontsize=7
        )
        fig.tight_layout()
        path = out / f"sigma_{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


# -- a better layout -------------------------------------------------------------------------------


def _search_deviations(fisher: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Sigma (..., k) with the search's weak prior: diag of (F + prior)^-1, F (..., k, k)."""
    regularised = fisher + np.diag(prior)
    return np.sqrt(np.einsum("...ii->...i", np.linalg.inv(regularised)))


def select_layout(
    kept: np.ndarray,
    candidates: np.ndarray,
    count: int,
    targets: np.ndarray,
    compatible: np.ndarray,
    allowed: np.ndarray,
    feasible: np.ndarray,
) -> list[int]:
    """Choose ``count`` candidates that minimise the worst sigma / target (greedy, then improving swaps).

    Args:
        kept: (r, k, k) information of the markers kept in every row.
        candidates: (r, N, k, k) information of each candidate in every row.
        count: how many to choose.
        targets: (k,) target one-sigma per parameter.
        compatible: (N, N) True where two candidates may both be chosen (far enough apart).
        allowed: (N,) True where a candidate does not overlap a kept marker.
        feasible: (r, k) True where some layout of the candidates can observe the parameter (the others
            count for nothing).
    """
    prior = _PRIOR / targets**2

    def criteria(base: np.ndarray, options: np.ndarray) -> np.ndarray:
        if not len(options):
            return np.zeros(0)
        fisher = base[:, None] + candidates[:, options]  # (r, o, k, k)
        normalised = _search_deviations(fisher, prior) / targets * feasible[:, None, :]  # (r, o, k)
        # the worst ratio decides; the mean breaks its ties (while a parameter is still unobservable)
        return normalised.max(axis=(0, 2)) + 1e-3 * normalised.mean(axis=(0, 2))

    def admissible(chosen: list[int]) -> np.ndarray:
        ok = allowed.copy()
        for c in chosen:
            ok &= compatible[c]
            ok[c] = False
        return np.flatnonzero(ok)

    chosen: list[int] = []
    for _ in range(count):
        options = admissible(chosen)
        if not len(options):
            raise InputError("argument", "--select", f"only {len(chosen)} of the candidates fit without overlapping")
        base = kept + candidates[:, chosen].sum(axis=1)
        chosen.append(int(options[np.argmin(criteria(base, options))]))
    best = float(criteria(kept + candidates[:, chosen[:-1]].sum(axis=1), np.array([chosen[-1]]))[0])
    improved = True
    while improved:
        improved = False
        for slot in range(count):
            others = chosen[:slot] + chosen[slot + 1 :]
            options = admissible(others)
            values = criteria(kept + candidates[:, others].sum(axis=1), options)
            k = int(np.argmin(values))
            if values[k] < best * (1 - 1e-9) and options[k] != chosen[slot]:
                chosen[slot], best, improved = int(options[k]), float(values[k]), True
    return chosen


def read_candidates(path: Path, model: ArticulatedModel, defaults: Mapping[str, Any]) -> list[Marker]:
    """Candidates from a YAML file with ``markers: [...]`` (the markers file's schema), links checked."""
    from .markers_file import _marker

    data = load_yaml_mapping(path)
    items = require(data, "markers", path)
    if not isinstance(items, list) or not items:
        raise InputError(path, "markers", "expected a non-empty list of candidate markers")
    markers = [_marker(item, i, {**defaults, **(data.get("defaults") or {})}, path) for i, item in enumerate(items)]
    for marker in markers:
        if marker.link not in model.link_names:
            raise InputError(
                path,
                f"markers.{marker.name}.link",
                f"link {marker.link!r} is not in the model (links: {sorted(model.link_names)})",
            )
    return markers


@dataclass(frozen=True)
class DesignResult:
    """What ``vvstrack design`` found (figures and files are in the output folder)."""

    deviations: np.ndarray
    criterion: float
    designed_criterion: float | None = None
    chosen: tuple[str, ...] = ()
    written: tuple[Path, ...] = ()
    #: (given, designed) criterion on the rows where the given layout sees every parameter.
    on_common_rows: tuple[float, float] | None = None
    #: (r, k) one-sigma of the given layout with the model's errors (camera intrinsics, marker positions).
    total_deviations: np.ndarray | None = None
    #: the criteria with the model's errors: the given layout's, the designed one's, and on the common rows.
    total_criterion: float | None = None
    designed_total_criterion: float | None = None
    total_on_common_rows: tuple[float, float] | None = None


def _criterion_text(model: ArticulatedModel, value: float, row: int, parameter: int, information: Information) -> str:
    name = model.parameter_names[parameter]
    return f"{value:.3g} ({name} in view {information.rows[row][0]})" if math.isfinite(value) else "inf (unobservable)"


@single_blas_thread
def run_design(
    markers: Path,
    camera: Camera,
    out: Path,
    *,
    views: Path | None = None,
    noise_px: float = 0.5,
    max_view_angle_deg: float = 60.0,
    candidates: int | Path | None = None,
    select: int | None = None,
    targets: Sequence[float] = DEFAULT_TARGETS,
    keep: bool = False,
    seed: int = 0,
    stream: TextIO | None = None,
) -> DesignResult:
    """Evaluate the markers file's layout over the views; with ``candidates`` and ``select``, design one.

    Raises:
        InputError: a bad markers, views or candidates file, or ``select`` larger than the candidates.
    """
    say = (lambda text: print(text, file=stream)) if stream is not None else (lambda text: None)
    model = ArticulatedModel.from_markers_file(markers)
    for line in model.surfaces.skipped:
        say(f"note: {line}: that link hides nothing")
    viewset = read_views(views, model) if views is not None else default_views(model)
    information = layout_information(model, camera, viewset, noise_px, max_view_angle_deg)
    deviations = sigmas(information.per_marker.sum(axis=1))
    totals = total_sigmas(deviations, model_covariances(model, camera, information, noise_px))
    goal = parameter_targets(model, targets)
    criterion, row, parameter = worst_normalised(deviations, goal)
    total_criterion, total_row, total_parameter = worst_normalised(totals, goal)
    write_design_table(out / "design.csv", model, viewset, information, deviations, totals)
    written = [out / "design.csv"]
    if viewset.is_grid:
        written += draw_grid_figures(out, model, viewset, information, deviations)
    worst_q = information.q[row]
    draw_view(
        out / "worst_view.png",
        model,
        camera,
        worst_q,
        information.visibility[row],
        f"the layout's worst view {information.rows[row][0]}: "
        + _criterion_text(model, criterion, row, parameter, information),
    )
    written.append(out / "worst_view.png")
    say(
        f"vvstrack design: {len(viewset.views)} views x {len(viewset.configurations)} configurations, "
        f"noise {noise_px} px; Cramer-Rao one-sigma of the layout in {markers.name}, from the pixel noise only "
        "and with the model's errors (a floor no averaging over frames removes):"
    )
    say(f"  model errors: {model_errors_text(model, camera)}")
    for line in summary_lines(model, deviations, totals):
        say("  " + line)
    say(
        f"  worst sigma / target: {_criterion_text(model, criterion, row, parameter, information)}; with model "
        f"errors: {_criterion_text(model, total_criterion, total_row, total_parameter, information)}"
    )
    if candidates is None:
        if select is not None:
            raise InputError("argument", "--select", "needs --candidates")
        return DesignResult(
            deviations, criterion, written=tuple(written), total_deviations=totals, total_criterion=total_criterion
        )
    if select is None:
        raise InputError("argument", "--candidates", "needs --select K (how many rings to choose)")
    return _design(
        model,
        markers,
        camera,
        out,
        viewset,
        noise_px,
        max_view_angle_deg,
        candidates,
        select,
        targets,
        keep,
        seed,
        say,
        deviations,
        totals,
        criterion,
        written,
    )


def _design(
    model: ArticulatedModel,
    markers: Path,
    camera: Camera,
    out: Path,
    viewset: ViewSet,
    noise_px: float,
    max_view_angle_deg: float,
    candidates: int | Path,
    select: int,
    targets: Sequence[float],
    keep: bool,
    seed: int,
    say: Any,
    deviations: np.ndarray,
    totals: np.ndarray,
    criterion: float,
    written: list[Path],
) -> DesignResult:
    spec = read_markers_file(markers)
    data = load_yaml_mapping(markers)
    defaults = data.get("defaults") or {}
    diameter = spec.markers[0].outer_diameter
    taken = {m.name for m in spec.markers} if keep else set()
    if isinstance(candidates, Path):
        sites = read_candidates(candidates, model, defaults)
    else:
        links = [link for link in model.surfaces.links]
        found = sample_ring_sites(model.surfaces, links, candidates, diameter, np.random.default_rng(seed))
        if not found:
            raise InputError(markers, "urdf", "no link has a surface where a ring fits (no mesh or shape to sample)")
        names = [f"c{k}" if f"c{k}" not in taken else f"design_c{k}" for k in range(len(found))]
        sites = [
            Marker(name, link, position, normal, spec.markers[0].type, diameter, spec.markers[0].inner_diameter)
            for name, (link, position, normal) in zip(names, found)
        ]
    if select > len(sites):
        raise InputError("argument", "--select", f"K = {select} is more than the {len(sites)} candidates")
    if select < 1:
        raise InputError("argument", "--select", "must be at least 1")
    clash = sorted({s.name for s in sites} & taken)
    if clash:
        raise InputError(
            candidates if isinstance(candidates, Path) else "argument",
            "markers",
            f"candidate names {clash} are markers of the markers file",
        )
    kept = list(spec.markers) if keep else []
    kept_links = {m.link for m in kept}
    virtual = [j for j in spec.virtual_joints if keep and _carries(j.child, kept_links, spec.virtual_joints)]
    layout = ArticulatedModel(
        spec.urdf,
        kept + list(sites),
        base_frame=spec.base_frame,
        base_parent=spec.base_parent,
        virtual_joints=virtual,
        initial_guess=_guess_without(
            spec.initial_guess, {j.name for j in spec.virtual_joints} - {j.name for j in virtual}
        ),
        package_paths=spec.package_paths,
        source=markers,
    )
    information = layout_information(layout, camera, viewset, noise_px, max_view_angle_deg)
    goal = parameter_targets(layout, targets)
    k = len(kept)
    per_marker = information.per_marker
    middle = information.q[len(viewset.configurations) // 2]
    positions = layout.marker_positions(middle)
    compatible = far_enough(positions[k:], positions[k:], diameter)
    allowed = far_enough(positions[k:], positions[:k], diameter).all(axis=1) if k else np.ones(len(sites), bool)
    feasible = np.isfinite(sigmas(per_marker.sum(axis=1)))
    chosen = select_layout(
        per_marker[:, :k].sum(axis=1), per_marker[:, k:], select, goal, compatible, allowed, feasible
    )
    designed = sigmas(per_marker[:, :k].sum(axis=1) + per_marker[:, [k + c for c in chosen]].sum(axis=1))
    designed_criterion, row, parameter = worst_normalised(designed, goal, feasible)
    # the given layout on the same footing: its own parameters where some layout could see them, and
    # both layouts on the rows where the given one sees everything
    common = [model.parameter_names.index(name) for name in layout.parameter_names if name in model.parameter_names]
    given = deviations[:, common]
    criterion = worst_normalised(given, goal, feasible)[0]
    sees_all = np.all(np.isfinite(deviations), axis=1)

    def on_rows(values: np.ndarray) -> float:
        return worst_normalised(values[sees_all], goal, feasible[sees_all])[0] if sees_all.any() else math.inf

    given_on_rows, designed_on_rows = on_rows(given), on_rows(designed)
    infeasible = int((~feasible).any(axis=1).sum())
    chosen_sites = [sites[c] for c in chosen]
    entries = [marker_entry(m, defaults) for m in sites]
    (out / "candidates.yaml").write_text(_yaml({"markers": entries}))
    document = dict(data)
    document["markers"] = ([item for item in data["markers"]] if keep else []) + [
        marker_entry(m, defaults) for m in chosen_sites
    ]
    if virtual:
        document["virtual_joints"] = [
            item for item in data.get("virtual_joints", []) if item.get("name") in {j.name for j in virtual}
        ]
    else:
        document.pop("virtual_joints", None)
    dropped = {j.name for j in spec.virtual_joints} - {j.name for j in virtual}
    if isinstance(document.get("initial_guess"), dict) and isinstance(document["initial_guess"].get("joints"), dict):
        guess = dict(document["initial_guess"])
        guess["joints"] = {n: v for n, v in guess["joints"].items() if n not in dropped}
        document["initial_guess"] = guess
    write_markers_file(document, markers, out / "designed.markers.yaml")
    designed_model = ArticulatedModel.from_markers_file(out / "designed.markers.yaml")
    designed_info = layout_information(designed_model, camera, viewset, noise_px, max_view_angle_deg)
    designed_deviations = sigmas(designed_info.per_marker.sum(axis=1))
    designed_totals = total_sigmas(
        designed_deviations, model_covariances(designed_model, camera, designed_info, noise_px)
    )
    write_design_table(
        out / "design-designed.csv", designed_model, viewset, designed_info, designed_deviations, designed_totals
    )
    # the same criteria with the model's errors (the designed file's parameters are the layout's)
    designed_common = [designed_model.parameter_names.index(name) for name in layout.parameter_names]
    designed_total = designed_totals[:, designed_common]
    given_total = totals[:, common]
    total_criterion = worst_normalised(given_total, goal, feasible)[0]
    designed_total_criterion, total_row, total_parameter = worst_normalised(designed_total, goal, feasible)
    given_total_on_rows, designed_total_on_rows = on_rows(given_total), on_rows(designed_total)
    with open(out / "criterion.csv", "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(
            [
                "layout",
                "worst_sigma_over_target",
                "on_rows_the_given_layout_sees_whole",
                "markers",
                "worst_total_sigma_over_target",
                "total_on_rows_the_given_layout_sees_whole",
            ]
        )
        writer.writerow(
            [
                markers.name,
                f"{criterion:.6g}",
                f"{given_on_rows:.6g}",
                " ".join(model.marker_names),
                f"{total_criterion:.6g}",
                f"{given_total_on_rows:.6g}",
            ]
        )
        writer.writerow(
            [
                "designed.markers.yaml",
                f"{designed_criterion:.6g}",
                f"{designed_on_rows:.6g}",
                " ".join(designed_model.marker_names),
                f"{designed_total_criterion:.6g}",
                f"{designed_total_on_rows:.6g}",
            ]
        )
    best_row = int(np.argmin(np.where(np.isfinite(designed), designed / goal, np.inf).max(axis=1)))
    draw_view(
        out / "designed.png",
        designed_model,
        camera,
        designed_info.q[best_row],
        designed_info.visibility[best_row],
        f"designed layout ({select} of {len(sites)} candidates), view {designed_info.rows[best_row][0]}",
        highlight=[m.name for m in chosen_sites],
    )
    written += [
        out / "candidates.yaml",
        out / "designed.markers.yaml",
        out / "design-designed.csv",
        out / "criterion.csv",
        out / "designed.png",
    ]
    say(
        f"  candidates: {len(sites)} ring sites on {', '.join(sorted({s.link for s in sites}))}; chose "
        f"{', '.join(m.name for m in chosen_sites)}{' beside the kept markers' if keep else ''}"
    )
    if infeasible:
        say(
            f"  note: in {infeasible} of {len(information.rows)} rows no candidate sees some parameter (left out of "
            "the criterion: no layout of these candidates can help there)"
        )
    say(
        f"  worst sigma / target, pixel noise only (the criterion the search minimises): {criterion:.3g} for "
        f"{markers.name}, {designed_criterion:.3g} for the designed layout "
        f"({_criterion_text(layout, designed_criterion, row, parameter, information)}); on the {int(sees_all.sum())} "
        f"rows where {markers.name} sees every parameter: {given_on_rows:.3g} and {designed_on_rows:.3g}"
    )
    say(
        f"  worst sigma / target with model errors (reported, not optimised): {total_criterion:.3g} for "
        f"{markers.name}, {designed_total_criterion:.3g} for the designed layout "
        f"({_criterion_text(layout, designed_total_criterion, total_row, total_parameter, information)}); on those "
        f"rows: {given_total_on_rows:.3g} and {designed_total_on_rows:.3g}"
    )
    say("  the designed layout's one-sigma (design-designed.csv):")
    for line in summary_lines(designed_model, designed_deviations, designed_totals):
        say("    " + line)
    say(f"  wrote {', '.join(str(p) for p in written)}")
    return DesignResult(
        deviations,
        criterion,
        designed_criterion,
        tuple(m.name for m in chosen_sites),
        tuple(written),
        (given_on_rows, designed_on_rows),
        totals,
        total_criterion,
        designed_total_criterion,
        (given_total_on_rows, designed_total_on_rows),
    )


def _carries(link: str, marker_links: set[str], virtual: Sequence[Any]) -> bool:
    """A marker is on ``link`` or on a virtual link below it."""
    if link in marker_links:
        return True
    return any(j.parent == link and _carries(j.child, marker_links, virtual) for j in virtual)


def _guess_without(guess: Any, dropped: set[str]) -> Any:
    if guess is None or not dropped:
        return guess
    from dataclasses import replace

    return replace(guess, joints={n: v for n, v in guess.joints.items() if n not in dropped})


def _yaml(document: Mapping[str, Any]) -> str:
    import yaml

    return yaml.safe_dump(dict(document), sort_keys=False, default_flow_style=None, width=110)
