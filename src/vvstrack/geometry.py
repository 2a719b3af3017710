"""The object's own surfaces, placed by the kinematics, and which of its rings a camera can see.

A link's surface is the triangles of its URDF geometry (:meth:`vvstrack.urdf.Urdf.shapes`: visual, else
collision): STL (binary or ASCII) and Wavefront OBJ meshes, boxes, cylinders and spheres. A mesh in another
format is left out and listed in :attr:`Surfaces.skipped`, for the caller to say once.

A ring is **visible** from the camera at a configuration when

- it is in front of the camera and its whole outer circle (16 points of it) projects inside the image;
- it faces the camera: its outward normal is within ``max_view_angle_deg`` of the line to the camera's
  centre;
- it is not hidden: the segments from its centre and from 8 points of its outer circle to the camera's
  centre cross no link's surface, its own link's included (a ring partly covered counts as hidden).

The segments are cast in the compiled core (:class:`vvstrack._core.Occluders`): each link's triangles
are a bounding-volume hierarchy in its own frame, built once, and a query moves the segments into the
links' frames, so a mesh of many triangles costs the logarithm of its size
(:func:`hidden_from_camera` is the reference, over every triangle in numpy).

What is approximated: a ring is a flat disc at its marker's place; occlusion is tested along 9 lines to
the camera's centre (a pinhole), so a sliver of cover between them is missed; a mesh is taken as the
surface it draws (a hole in it is seen through, a missing mesh hides nothing).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator, NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from . import _core
from .exceptions import InputError
from .rotations import quaternion_xyzw_from_matrix

if TYPE_CHECKING:
    from .camera import Camera
    from .model import ArticulatedModel
    from .urdf import Shape

__all__ = [
    "ExpectedMarkers",
    "Surfaces",
    "View",
    "Visibility",
    "grid_views",
    "read_mesh",
    "ring_visibility",
    "marker_visibility",
]

#: Points of a ring's outer circle projected for the image test, and traced for the occlusion test.
_IMAGE_POINTS = 16
_OCCLUSION_POINTS = 8
#: A surface closer than this to a segment's start does not hide it (the ring's own backing) [m].
_START_MARGIN = 1e-4
#: Ray-triangle pairs per batch of the intersection test (bounds its memory).
_BATCH = 400_000


def read_mesh(path: Path) -> np.ndarray:
    """Triangles (T, 3, 3) of an STL (binary or ASCII) or OBJ file, in the file's units.

    Raises:
        InputError: the file is missing or not a mesh of a supported format.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise InputError(path, "mesh", f"cannot be read ({error.strerror or error})") from None
    suffix = Path(path).suffix.lower()
    if suffix == ".stl":
        if len(data) >= 84:
            count = struct.unpack_from("<I", data, 80)[0]
            if len(data) == 84 + 50 * count:
                record = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
                return np.frombuffer(data, dtype=record, count=count, offset=84)["v"].astype(float)
        lines = data.decode("ascii", "replace").splitlines()
        numbers = [line.split()[1:4] for line in lines if line.strip().startswith("vertex")]
        try:
            triangles = np.array(numbers, dtype=float).reshape(-1, 3, 3)
        except ValueError:
            raise InputError(path, "mesh", "is neither a binary nor an ASCII STL file") from None
    elif suffix == ".obj":
        triangles = _read_obj(data, path)
    else:
        raise InputError(path, "mesh", f"format {suffix or '(none)'} is not read (STL and OBJ are)")
    if not len(triangles) or not np.all(np.isfinite(triangles)):
        raise InputError(path, "mesh", "has no finite triangle")
    return triangles


def _read_obj(data: bytes, path: Path) -> np.ndarray:
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        for line in data.decode("utf-8", "replace").splitlines():
            fields = line.split()
            if not fields:
                continue
            if fields[0] == "v":
                vertices.append([float(x) for x in fields[1:4]])
            elif fields[0] == "f":
                index = [int(item.split("/")[0]) for item in fields[1:]]
                index = [i - 1 if i > 0 else len(vertices) + i for i in index]
                faces.extend([index[0], index[k], index[k + 1]] for k in range(1, len(index) - 1))
        points = np.array(vertices, dtype=float).reshape(-1, 3)
        return points[np.array(faces, dtype=int).reshape(-1, 3)]
    except (ValueError, IndexError):
        raise InputError(path, "mesh", "is not a readable OBJ file (v and f lines)") from None


def _box(size: np.ndarray) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * size / 2
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([corners[[a, b, c]] for a, b, c, d in quads] + [corners[[a, c, d]] for a, b, c, d in quads])


def _cylinder(radius: float, length: float, sides: int = 24) -> np.ndarray:
    angles = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(sides)], axis=1)
    bottom, top = ring - [0, 0, length / 2], ring + [0, 0, length / 2]
    triangles = []
    for k in range(sides):
        j = (k + 1) % sides
        triangles += [[bottom[k], bottom[j], top[j]], [bottom[k], top[j], top[k]]]
        triangles += [[[0, 0, -length / 2], bottom[j], bottom[k]], [[0, 0, length / 2], top[k], top[j]]]
    return np.array(triangles, dtype=float)


def _sphere(radius: float, rings: int = 12, sides: int = 24) -> np.ndarray:
    theta = np.linspace(0.0, math.pi, rings + 1)
    phi = np.linspace(0.0, 2 * math.pi, sides + 1)
    grid = radius * np.stack(
        [
            np.outer(np.sin(theta), np.cos(phi)),
            np.outer(np.sin(theta), np.sin(phi)),
            np.outer(np.cos(theta), np.ones_like(phi)),
        ],
        axis=-1,
    )
    triangles = []
    for i in range(rings):
        for j in range(sides):
            a, b, c, d = grid[i, j], grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]
            triangles += [[a, b, c], [a, c, d]]
    return np.array(triangles, dtype=float)


def shape_triangles(shape: Shape) -> np.ndarray:
    """Triangles (T, 3, 3) of one URDF shape in its link frame [m]."""
    if shape.kind == "mesh":
        assert shape.path is not None
        local = read_mesh(shape.path) * shape.size
    elif shape.kind == "box":
        local = _box(shape.size)
    elif shape.kind == "cylinder":
        local = _cylinder(float(shape.size[0]), float(shape.size[1]))
    elif shape.kind == "sphere":
        local = _sphere(float(shape.size[0]))
    else:
        raise InputError(f"link {shape.link}", f"<{shape.kind}>", "is not a URDF shape (box, cylinder, sphere, mesh)")
    return local @ shape.placement[:3, :3].T + shape.placement[:3, 3]


@dataclass(frozen=True)
class Surfaces:
    """The links' surfaces as triangles in their link frames (read once per model).

    Attributes:
        links: the links that have a surface.
        triangles: per link, (T, 3, 3) in the link frame [m].
        skipped: one line per mesh left out (unreadable or of another format).
    """

    links: tuple[str, ...]
    triangles: tuple[np.ndarray, ...]
    skipped: tuple[str, ...]

    @classmethod
    def from_shapes(cls, shapes: Sequence[Shape]) -> Surfaces:
        """The surfaces of a URDF's shapes; a mesh that cannot be read is skipped and listed."""
        per_link: dict[str, list[np.ndarray]] = {}
        skipped = []
        for shape in shapes:
            try:
                per_link.setdefault(shape.link, []).append(shape_triangles(shape))
            except InputError as error:
                skipped.append(f"link {shape.link}: {error}")
        links = tuple(link for link, parts in per_link.items() if parts)
        return cls(links, tuple(np.concatenate(per_link[link]) for link in links), tuple(skipped))

    def placed(self, model: ArticulatedModel, q_pin: np.ndarray, links: Sequence[str] | None = None) -> np.ndarray:
        """Every triangle (T, 3, 3) in the camera frame at Pinocchio configuration ``q_pin`` (of ``links`` only)."""
        if not self.links or (links is not None and not set(links) & set(self.links)):
            return np.zeros((0, 3, 3))
        placements = self._placements(model, q_pin)
        placed = [
            triangles @ placement[:9].reshape(3, 3).T + placement[9:]
            for link, triangles, placement in zip(self.links, self.triangles, placements)
            if links is None or link in links
        ]
        return np.concatenate(placed)

    def hidden(
        self, model: ArticulatedModel, q_pin: np.ndarray, points: np.ndarray, links: Sequence[str] | None = None
    ) -> np.ndarray:
        """(m,) True where the segment from a point (camera frame) to the camera's centre crosses a surface.

        The surfaces of ``links`` only (default: every link's) at Pinocchio configuration ``q_pin``, cast in
        the compiled core through each link's bounding-volume hierarchy (as :func:`hidden_from_camera`
        over :meth:`placed`, in a time that grows with the logarithm of the meshes' sizes).
        """
        points = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
        if not self.links or not len(points) or (links is not None and not set(links) & set(self.links)):
            return np.zeros(len(points), dtype=bool)
        used = np.array([links is None or link in links for link in self.links])
        return self._occluders.hidden(points, self._placements(model, q_pin), used, _START_MARGIN)

    @cached_property
    def _occluders(self) -> _core.Occluders:
        """The links' triangles as the core's hierarchies (built on first use, then kept)."""
        return _core.Occluders([np.ascontiguousarray(triangles.reshape(-1, 9)) for triangles in self.triangles])

    def _placements(self, model: ArticulatedModel, q_pin: np.ndarray) -> np.ndarray:
        """(L, 12) each link's rotation (row-major) and translation in the camera frame at ``q_pin``."""
        data = model.data  # the model's own (a new one costs about a millisecond on a humanoid)
        pin.framesForwardKinematics(model.model, data, model.pinocchio_full(q_pin))
        frames = self._frame_ids(model)
        homogeneous = np.array([data.oMf[frame].homogeneous for frame in frames]).reshape(len(frames), 16)
        return np.ascontiguousarray(homogeneous[:, [0, 1, 2, 4, 5, 6, 8, 9, 10, 3, 7, 11]])

    def _frame_ids(self, model: ArticulatedModel) -> list[int]:
        """The links' frames in the model's Pinocchio model (looked up once per model)."""
        known = self.__dict__.get("_frames")  # a frozen dataclass's cache, as cached_property's
        if known is None or known[0] is not model.model:
            known = (model.model, [model.model.getFrameId(link, pin.FrameType.BODY) for link in self.links])
            self.__dict__["_frames"] = known
        return known[1]

    def of_link(self, link: str) -> np.ndarray:
        """The triangles (T, 3, 3) of one link in its frame (empty if it has none)."""
        return self.triangles[self.links.index(link)] if link in self.links else np.zeros((0, 3, 3))


def _intersections(
    origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray
) -> Iterator[tuple[slice, np.ndarray]]:
    """Ray parameters t (r, T) of every ray-triangle hit (Moller-Trumbore), inf for a miss, by batches of rays."""
    v0 = triangles[:, 0]
    e1 = triangles[:, 1] - v0
    e2 = triangles[:, 2] - v0
    step = max(1, _BATCH // max(len(triangles), 1))
    for start in range(0, len(origins), step):
        rows = slice(start, start + step)
        d = directions[rows, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("tk,rtk->rt", e1, p)
        ok = np.abs(det) > 1e-15
        inverse = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = origins[rows, None, :] - v0[None]
        u = np.einsum("rtk,rtk->rt", s, p) * inverse
        q = np.cross(s, e1[None])
        v = np.einsum("rtk,rtk->rt", d, q) * inverse
        t = np.einsum("tk,rtk->rt", e2, q) * inverse
        hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
        yield rows, np.where(hit, t, np.inf)


def nearest_hit(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray, t_min: float = 0.0) -> np.ndarray:
    """Distance (r,) along each unit ray to the first surface beyond ``t_min`` (inf where none)."""
    nearest = np.full(len(origins), np.inf)
    if not len(triangles):
        return nearest
    for rows, t in _intersections(origins, directions, triangles):
        nearest[rows] = np.where(t > t_min, t, np.inf).min(axis=1)
    return nearest


def crossings(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray, t_min: float = 0.0) -> np.ndarray:
    """Number of surfaces (r,) each ray crosses beyond ``t_min`` (odd: it starts inside a closed mesh)."""
    count = np.zeros(len(origins), dtype=int)
    if not len(triangles):
        return count
    for rows, t in _intersections(origins, directions, triangles):
        count[rows] = ((t > t_min) & np.isfinite(t)).sum(axis=1)
    return count


def circle_points(centres: np.ndarray, normals: np.ndarray, radii: np.ndarray, count: int) -> np.ndarray:
    """(n, count, 3) points on the circles of given centres, normals and radii."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(normals, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normals, u)
    angles = np.linspace(0.0, 2 * math.pi, count, endpoint=False)
    offsets = np.cos(angles)[None, :, None] * u[:, None] + np.sin(angles)[None, :, None] * v[:, None]
    return centres[:, None, :] + radii[:, None, None] * offsets


def facing_camera(centres: np.ndarray, normals: np.ndarray, max_view_angle_deg: float) -> np.ndarray:
    """(n,) True where a ring (centre and unit normal in the camera frame) is within the angle of face-on."""
    distance = np.linalg.norm(centres, axis=1)
    cosine = -np.einsum("nk,nk->n", normals, centres)
    return cosine >= math.cos(math.radians(max_view_angle_deg)) * np.maximum(distance, 1e-12)


def hidden_from_camera(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(m,) True where the segment from a point (camera frame) to the camera's centre crosses a surface."""
    lengths = np.linalg.norm(points, axis=1)
    return nearest_hit(points, -points / lengths[:, None], triangles, _START_MARGIN) < lengths


class Visibility(NamedTuple):
    """Which rings the camera sees, and why not (each (n,) bool).

    Attributes:
        in_image: in front of the camera, whole outer circle inside the image.
        facing: turned towards the camera within the maximum view angle.
        unhidden: no link's surface between it and the camera (tested where in image and facing).
        visible: all three.
    """

    in_image: np.ndarray
    facing: np.ndarray
    unhidden: np.ndarray
    visible: np.ndarray


def ring_visibility(
    camera: Camera,
    centres: np.ndarray,
    normals: np.ndarray,
    diameters: np.ndarray,
    hidden: Callable[[np.ndarray], np.ndarray] | None,
    max_view_angle_deg: float = 60.0,
) -> Visibility:
    """Visibility of rings in front of surfaces, all in the camera frame.

    Rings: centres (n, 3), unit normals (n, 3), outer diameters (n,); the surfaces: ``hidden`` says of
    points (m, 3) which they hide from the camera (:meth:`Surfaces.hidden`; None: no surface).
    """
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    radii = np.asarray(diameters, dtype=float).reshape(-1) / 2.0
    n = len(centres)
    rim = circle_points(centres, normals, radii, _IMAGE_POINTS)
    pixels = camera.project(rim.reshape(-1, 3)).reshape(n, _IMAGE_POINTS, 2)
    inside = (pixels[..., 0] >= 0) & (pixels[..., 0] <= camera.width - 1) & (pixels[..., 1] >= 0)
    inside &= pixels[..., 1] <= camera.height - 1
    in_image = np.all(inside & (rim[..., 2] > 1e-3), axis=1)
    facing = facing_camera(centres, normals, max_view_angle_deg)
    unhidden = np.ones(n, dtype=bool)
    tested = np.flatnonzero(in_image & facing)
    if len(tested) and hidden is not None:
        starts = np.concatenate(
            [
                centres[tested, None, :],
                circle_points(centres[tested], normals[tested], radii[tested], _OCCLUSION_POINTS),
            ],
            axis=1,
        ).reshape(-1, 3)
        unhidden[tested] = ~hidden(starts).reshape(len(tested), -1).any(axis=1)
    return Visibility(in_image, facing, unhidden, in_image & facing & unhidden)


def marker_visibility(
    model: ArticulatedModel, camera: Camera, q: np.ndarray, max_view_angle_deg: float = 60.0
) -> Visibility:
    """Visibility of the model's markers (rows in ``model.marker_names`` order) at user configuration q."""
    q_pin = model.pinocchio_from_configuration(q)
    diameters = np.array([marker.outer_diameter for marker in model.markers])
    return ring_visibility(
        camera,
        model.marker_positions(q),
        model.marker_normals(q),
        diameters,
        lambda points: model.surfaces.hidden(model, q_pin, points),
        max_view_angle_deg,
    )


class ExpectedMarkers:
    """Which markers the camera can see at a configuration, cheaply enough for every tracked frame.

    A marker is expected unless it is turned away (more than ``max_view_angle_deg`` from face-on) or the
    line from its centre to the camera's centre crosses a link (one line per marker: its centre, not its
    rim, as the detector needs the centre region to find a ring). The answer is cached and computed
    again only when a marker has moved more than ``tolerance`` [m] in the camera frame, or a joint or the
    base's orientation by more than ``tolerance`` [m, rad, quaternion units] (the links that hide rings
    move with the joints, not only the rings), so a slowly moving scene costs microseconds per frame.
    """

    def __init__(self, model: ArticulatedModel, max_view_angle_deg: float = 85.0, tolerance: float = 0.005) -> None:
        self.model = model
        self.max_view_angle_deg = float(max_view_angle_deg)
        self.tolerance = float(tolerance)
        self._positions: np.ndarray | None = None
        self._q_pin = np.zeros(0)
        self._expected = np.ones(len(model.markers), dtype=bool)
        self._occluders = bool(model.surfaces.links)

    def __call__(self, q_pin: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(p,) True for the markers expected in view at ``q_pin`` (a read-only array; do not modify).

        ``positions``: the markers in the camera frame at ``q_pin``, when the caller has them already.
        """
        model = self.model
        positions = model.core.marker_positions(q_pin) if positions is None else positions
        if (
            self._positions is not None
            and np.abs(positions - self._positions).max() <= self.tolerance
            and np.abs(q_pin[3:] - self._q_pin[3:]).max() <= self.tolerance
        ):
            return self._expected
        normals = model.marker_poses(q_pin)[1]
        expected = facing_camera(positions, normals, self.max_view_angle_deg) & (positions[:, 2] > 1e-3)
        if self._occluders and expected.any():
            rows = np.flatnonzero(expected)
            expected[rows[model.surfaces.hidden(model, q_pin, positions[rows])]] = False
        expected.flags.writeable = False
        self._positions, self._q_pin, self._expected = positions, np.array(q_pin, dtype=float), expected
        return expected


def sample_ring_sites(
    surfaces: Surfaces,
    links: Sequence[str],
    count: int,
    diameter: float,
    rng: np.random.Generator,
    flatness: float = 5e-4,
    standoff: float = 5e-4,
    max_tries: int = 50,
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Up to ``count`` places on the links' surfaces where a flat ring of outer ``diameter`` fits.

    Points are drawn uniformly over the surface area; a point is kept when the ring's footprint (its
    outer circle and a circle of half its radius) lies on the surface within ``flatness`` [m], with nothing
    of the link above it. The normal is the triangle's, turned outwards (a ray along it leaves the closed
    mesh); the ring is placed ``standoff`` [m] off the surface, as a sticker is.

    Returns:
        (link, position in the link frame (3,), outward unit normal (3,)) per site.
    """
    pool = [(link, surfaces.of_link(link)) for link in links if len(surfaces.of_link(link))]
    if not pool:
        return []
    areas = np.concatenate(
        [0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) for _, t in pool]
    )
    owner = np.concatenate([np.full(len(t), k) for k, (_, t) in enumerate(pool)])
    # each triangle's bounding sphere: only those near a footprint can decide it (published meshes: 10^4 each)
    spheres = [(t.mean(axis=1), np.linalg.norm(t - t.mean(axis=1)[:, None], axis=2).max(axis=1)) for _, t in pool]
    first = np.concatenate([[0], np.cumsum([len(t) for _, t in pool])[:-1]])
    sites: list[tuple[str, np.ndarray, np.ndarray]] = []
    height = 4.0 * flatness + 1e-3
    for _ in range(max_tries):
        if len(sites) >= count:
            break
        draw = rng.choice(len(areas), size=4 * (count - len(sites)), p=areas / areas.sum())
        for index in draw:
            link_index = owner[index]
            link, triangles = pool[link_index]
            triangle = triangles[index - first[link_index]]
            a, b = rng.random(2)
            if a + b > 1.0:
                a, b = 1.0 - a, 1.0 - b
            point = triangle[0] + a * (triangle[1] - triangle[0]) + b * (triangle[2] - triangle[0])
            normal = np.cross(triangle[1] - triangle[0], triangle[2] - triangle[0])
            if np.linalg.norm(normal) < 1e-12:
                continue
            normal /= np.linalg.norm(normal)
            if crossings(point[None] + 1e-6 * normal, normal[None], triangles)[0] % 2:
                normal = -normal  # the winding pointed inwards
            footprint = np.concatenate(
                [circle_points(point[None], normal[None], np.array([r]), 12)[0] for r in (diameter / 2, diameter / 4)]
            )
            above = footprint + height * normal
            centres, radii = spheres[link_index]
            reach = diameter / 2 + height + flatness  # the footprint's rays stay within this of the point
            near = np.linalg.norm(centres - point, axis=1) <= radii + reach  # farther hits fail the test anyway
            depth = nearest_hit(above, np.repeat(-normal[None], len(above), axis=0), triangles[near])
            if np.all(np.abs(depth - height) <= flatness):
                sites.append((link, point + standoff * normal, normal))
                if len(sites) >= count:
                    break
    return sites


# -- where a camera is ---------------------------------------------------------------------------


@dataclass(frozen=True)
class View:
    """A camera placement in F_o: at ``eye``, looking at ``target``, image "up" towards ``up``.

    Attributes:
        eye: (3,) camera centre in F_o [m].
        target: (3,) the point it looks at, in F_o [m].
        up: (3,) the direction that appears up in the image (image "down" is opposite).
        grid: (distance [m], azimuth [deg], elevation [deg]) for a view of a grid, else None.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    grid: tuple[float, float, float] | None = None

    def base_pose(self) -> np.ndarray:
        """(7,) position and quaternion (x, y, z, w) of F_o in the camera frame F_c."""
        z = self.target - self.eye
        z = z / np.linalg.norm(z)
        down = -(self.up - (self.up @ z) * z)
        y = down / np.linalg.norm(down)
        R_oc = np.stack([np.cross(y, z), y, z], axis=1)  # camera axes in F_o
        return np.concatenate([-R_oc.T @ self.eye, quaternion_xyzw_from_matrix(R_oc.T)])


def checked_view(
    eye: np.ndarray,
    target: np.ndarray,
    up: np.ndarray,
    source: str | Path,
    field: str,
    grid: tuple[float, float, float] | None = None,
) -> View:
    direction = target - eye
    if np.linalg.norm(direction) < 1e-6:
        raise InputError(source, field, "the eye is at the target: a view needs a direction")
    if np.linalg.norm(up) < 1e-12 or np.linalg.norm(np.cross(up, direction)) < 1e-9 * np.linalg.norm(
        up
    ) * np.linalg.norm(direction):
        raise InputError(source, field, "up is zero or along the line of sight: the image's orientation is undefined")
    return View(eye, target, up / np.linalg.norm(up), grid)


def grid_views(
    target: np.ndarray,
    distances: np.ndarray,
    azimuths_deg: np.ndarray,
    elevations_deg: np.ndarray,
    up: np.ndarray,
    front: np.ndarray,
    source: str | Path = "argument",
    field: str = "grid",
) -> tuple[View, ...]:
    """Views on a sphere around ``target``: azimuth about ``up`` from ``front``, elevation towards ``up``.

    The order is distance, then azimuth, then elevation (the last varies fastest).
    """
    up = up / np.linalg.norm(up)
    front = front - (front @ up) * up
    if np.linalg.norm(front) < 1e-9:
        raise InputError(source, field + ".front", "must not be along up")
    front = front / np.linalg.norm(front)
    side = np.cross(up, front)
    views = []
    for distance in distances:
        if distance <= 0:
            raise InputError(source, field + ".distance", f"must be positive, got {distance}")
        for azimuth in azimuths_deg:
            for elevation in elevations_deg:
                a, e = math.radians(azimuth), math.radians(elevation)
                direction = math.cos(e) * (math.cos(a) * front + math.sin(a) * side) + math.sin(e) * up
                eye = target + distance * direction
                views.append(
                    checked_view(eye, target, up, source, field, (float(distance), float(azimuth), float(elevation)))
                )
    return tuple(views)
