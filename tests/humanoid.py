"""A humanoid of our own made of boxes, with identical rings on every segment (for naming at scale).

Torso (6 rings on its front), a head of two segments, two arms and two legs of three segments each
(2 rings on each segment's front): 14 revolute joints, 34 rings. Written as URDF and markers file into a
folder, facing the camera at 2.6 m by :func:`boxman_configuration`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.rotations import quaternion_xyzw_from_matrix

#: Torso and limb segments: name -> box size (x, y, z) [m].
_SEGMENTS = {"torso": (0.3, 0.2, 0.5)}
#: Chains: prefix, attachment on the torso, joint axes (down the chain), segment size, hanging down.
_CHAINS = (
    ("larm", (0.0, 0.19, 0.22), ((0, 1, 0), (1, 0, 0), (0, 1, 0)), (0.08, 0.08, 0.28), True),
    ("rarm", (0.0, -0.19, 0.22), ((0, 1, 0), (1, 0, 0), (0, 1, 0)), (0.08, 0.08, 0.28), True),
    ("lleg", (0.0, 0.09, -0.27), ((0, 1, 0), (1, 0, 0), (0, 1, 0)), (0.1, 0.1, 0.4), True),
    ("rleg", (0.0, -0.09, -0.27), ((0, 1, 0), (1, 0, 0), (0, 1, 0)), (0.1, 0.1, 0.4), True),
    ("head", (0.0, 0.0, 0.27), ((0, 0, 1), (0, 1, 0)), (0.15, 0.15, 0.2), False),
)


def write_boxman(folder: Path) -> Path:
    """Write ``boxman.urdf`` and ``boxman.markers.yaml`` into ``folder``; returns the markers file."""
    segments = dict(_SEGMENTS)
    joints, links, markers = [], [], []
    for prefix, attach, axes, size, down in _CHAINS:
        parent, origin = "torso", attach
        for k, axis in enumerate(axes):
            name = f"{prefix}{k}"
            segments[name] = size
            joints.append((f"{name}_joint", parent, name, origin, axis))
            parent, origin = name, (0.0, 0.0, -size[2] if down else size[2])
    for name, (x, y, z) in segments.items():
        centre = 0.0 if name == "torso" else (z / 2 if name.startswith("head") else -z / 2)
        links.append(f'<link name="{name}"><visual><origin xyz="0 0 {centre}"/><geometry><box size="{x} {y} {z}"/>'
                     "</geometry></visual></link>")  # fmt: skip
        spots = [(-0.06, c) for c in (-0.15, 0.0, 0.15)] + [(0.06, c) for c in (-0.15, 0.0, 0.15)]
        if name != "torso":
            spots = [(0.0, centre - z / 5), (0.0, centre + z / 5)]
        for k, (y_at, z_at) in enumerate(spots):
            markers.append({"name": f"{name}_{k}", "link": name, "xyz": [x / 2 + 0.0005, y_at, round(z_at, 4)],
                            "normal": [1, 0, 0]})  # fmt: skip
    text = ['<robot name="boxman">', *links]
    for name, parent, child, origin, axis in joints:
        text.append(f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                    f'<origin xyz="{origin[0]} {origin[1]} {origin[2]}"/><axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
                    '<limit lower="-1.2" upper="1.2" effort="1" velocity="1"/></joint>')  # fmt: skip
    (folder / "boxman.urdf").write_text("\n".join([*text, "</robot>"]))
    path = folder / "boxman.markers.yaml"
    data = {"urdf": "boxman.urdf", "defaults": {"outer_diameter": 0.04, "inner_diameter": 0.016}, "markers": markers}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def boxman_configuration(model: vt.ArticulatedModel, rng: np.random.Generator, spread: float = 0.5) -> np.ndarray:
    """The boxman facing the camera 2.6 m ahead, its joints uniform in +-``spread`` rad."""
    facing = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])  # its axes in the camera frame
    q = model.initial_guess.copy()
    q[:3] = (0.0, 0.1, 2.6)
    q[3:7] = quaternion_xyzw_from_matrix(facing)
    q[7:] = rng.uniform(-spread, spread, model.nq - 7)
    return q


# -- a larger humanoid: 32 joints (4 of them fingers without rings), 61 rings, side faces ------------------

#: Rings on the front face (normal +x) or on the outer side face (+y for the left, -y for the right). A limb's
#: side rings are spaced differently from its front rings, and the pelvis's are not in a line: a pattern that
#: the limb's own rotation maps onto another (front onto side by the hip's yaw) could be named either way.
_FRONT, _LEFT, _RIGHT = (1, 0, 0), (0, 1, 0), (0, -1, 0)


#: The pelvis's four rings (y, z) on its front face, not in a line.
_PELVIS_RINGS = ((-0.1, -0.06), (-0.03, -0.13), (0.05, -0.06), (0.1, -0.13))
#: A finger: box size, box centre, no ring.
_FINGER = ((0.02, 0.02, 0.05), (0.0, 0.0, -0.025), [])


def _leg_rings(half: float, sign: float, outward: tuple) -> list[tuple]:
    """A thigh's or shin's rings: two on the front face, two on the outer side spaced differently."""
    front = [((half, 0.0, z), _FRONT) for z in (-0.09, -0.3)]
    return front + [((0.0, half * sign, z), outward) for z in (-0.15, -0.25)]


def _humanoid_links() -> list[tuple]:
    """(name, parent, [(axis, origin), ...], size, centre, [(xyz, normal), ...]) of the larger humanoid."""
    chest = (0.2, 0.34, 0.42)
    links: list[tuple] = [
        ("chest", None, [], chest, (0.0, 0.0, 0.0),
         [((0.1005, y, z), _FRONT) for y in (-0.09, 0.09) for z in (-0.14, 0.0, 0.14)]
         + [((0.0, 0.1705, 0.05), _LEFT), ((0.0, -0.1705, 0.05), _RIGHT)]),
        ("pelvis", "chest", [((0, 0, 1), (0.0, 0.0, -0.23)), ((0, 1, 0), (0.0, 0.0, 0.0))], (0.18, 0.3, 0.16),
         (0.0, 0.0, -0.1), [((0.0905, y, z), _FRONT) for y, z in _PELVIS_RINGS]),
        ("head", "chest", [((0, 0, 1), (0.0, 0.0, 0.23)), ((0, 1, 0), (0.0, 0.0, 0.03))], (0.18, 0.16, 0.22),
         (0.0, 0.0, 0.12), [((0.0905, y, 0.17), _FRONT) for y in (-0.045, 0.045)] + [((0.0905, 0.0, 0.08), _FRONT)]
         + [((0.0, 0.0805, 0.12), _LEFT), ((0.0, -0.0805, 0.12), _RIGHT)]),
    ]  # fmt: skip
    for side, sign, outward in (("l", 1.0, _LEFT), ("r", -1.0, _RIGHT)):
        o = 0.0455 * sign  # the outer face of a 9 cm limb, half a millimetre out
        links += [
            (f"{side}upperarm", "chest",
             [((0, 1, 0), (0.0, 0.22 * sign, 0.16)), ((1, 0, 0), (0.0, 0.0, 0.0)), ((0, 0, 1), (0.0, 0.0, 0.0))],
             (0.09, 0.09, 0.28), (0.0, 0.0, -0.14),
             [((0.0455, 0.0, z), _FRONT) for z in (-0.06, -0.2)] + [((0.0, o, z), outward) for z in (-0.08, -0.15)]),
            (f"{side}forearm", f"{side}upperarm", [((0, 1, 0), (0.0, 0.0, -0.28))], (0.09, 0.09, 0.26),
             (0.0, 0.0, -0.13),
             [((0.0455, 0.0, z), _FRONT) for z in (-0.05, -0.19)] + [((0.0, o, z), outward) for z in (-0.09, -0.16)]),
            (f"{side}hand", f"{side}forearm", [((0, 0, 1), (0.0, 0.0, -0.26)), ((0, 1, 0), (0.0, 0.0, 0.0))],
             (0.04, 0.11, 0.14), (0.0, 0.0, -0.07),
             [((0.0205, -0.027, -0.035), _FRONT), ((0.0205, 0.027, -0.035), _FRONT), ((0.0205, 0.0, -0.105), _FRONT)]),
            (f"{side}finger", f"{side}hand", [((0, 1, 0), (0.0, 0.03, -0.14))], *_FINGER),
            (f"{side}thumb", f"{side}hand", [((0, 1, 0), (0.0, -0.03, -0.14))], *_FINGER),
            (f"{side}thigh", "pelvis",
             [((0, 0, 1), (0.0, 0.09 * sign, -0.18)), ((1, 0, 0), (0.0, 0.0, 0.0)), ((0, 1, 0), (0.0, 0.0, 0.0))],
             (0.12, 0.12, 0.4), (0.0, 0.0, -0.2),
             _leg_rings(0.0605, sign, outward)),
            (f"{side}shin", f"{side}thigh", [((0, 1, 0), (0.0, 0.0, -0.4))], (0.1, 0.1, 0.4), (0.0, 0.0, -0.2),
             _leg_rings(0.0505, sign, outward)),
            (f"{side}foot", f"{side}shin", [((0, 1, 0), (0.0, 0.0, -0.4)), ((1, 0, 0), (0.0, 0.0, 0.0))],
             (0.22, 0.1, 0.08), (0.05, 0.0, -0.04),
             [((0.1605, y, -0.04), _FRONT) for y in (-0.026, 0.026)] + [((0.06, 0.0505 * sign, -0.04), outward)]),
        ]  # fmt: skip
    return links


#: The fingers carry no ring: declared ignored, they keep the frame's status ``ok``.
HUMANOID_IGNORED = ("lfinger_joint", "lthumb_joint", "rfinger_joint", "rthumb_joint")


def box_mesh(size: tuple, cells: int) -> np.ndarray:
    """Triangles (12 cells^2, 3, 3) of a box centred at the origin, each face a grid of cells x cells squares,
    wound outwards (a mesh as dense as a scanned robot's, with the box's shape)."""
    half = np.asarray(size, dtype=float) / 2
    grid = np.linspace(-1.0, 1.0, cells + 1)
    a, b = np.meshgrid(grid[:-1], grid[:-1], indexing="ij")
    step = grid[1] - grid[0]
    corners = np.stack([np.stack([a, b], -1), np.stack([a + step, b], -1), np.stack([a + step, b + step], -1),
                        np.stack([a, b + step], -1)], axis=2).reshape(-1, 4, 2)  # fmt: skip
    faces = []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        for sign in (-1.0, 1.0):
            square = np.zeros((len(corners), 4, 3))
            square[..., axis] = sign
            square[..., u], square[..., v] = corners[..., 0], corners[..., 1]
            order = [0, 1, 2, 0, 2, 3] if sign > 0 else [0, 2, 1, 0, 3, 2]
            faces.append(square[:, order].reshape(-1, 3, 3))
    return np.concatenate(faces) * half


def _write_stl(path: Path, triangles: np.ndarray) -> None:
    """A binary STL file of the triangles (T, 3, 3)."""
    record = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    data = np.zeros(len(triangles), dtype=record)
    data["v"] = triangles
    path.write_bytes(b"\0" * 80 + np.uint32(len(triangles)).tobytes() + data.tobytes())


def write_humanoid(folder: Path, ring_diameter: float = 0.04, mesh_cells: int = 0) -> Path:
    """Write ``humanoid.urdf`` and ``humanoid.markers.yaml`` (32 joints, 61 rings) into ``folder``.

    The chest is the floating base; waist, neck, shoulders, hips, wrists and ankles are joints of two or
    three axes (chains of massless links); the fingers are ignored joints. With ``mesh_cells``, each box
    is an STL mesh of 12 ``mesh_cells``^2 triangles instead of a URDF box (the same surfaces).
    """
    text, markers = ['<robot name="humanoid">'], []
    for name, parent, joints, size, centre, rings in _humanoid_links():
        geometry = f'<box size="{size[0]} {size[1]} {size[2]}"/>'
        if mesh_cells:
            _write_stl(folder / f"{name}.stl", box_mesh(size, mesh_cells))
            geometry = f'<mesh filename="{name}.stl"/>'
        text.append(f'<link name="{name}"><visual><origin xyz="{centre[0]} {centre[1]} {centre[2]}"/><geometry>'
                    f"{geometry}</geometry></visual></link>")  # fmt: skip
        for k, (axis, origin) in enumerate(joints):
            child = name if k == len(joints) - 1 else f"{name}_{k}"
            joint = f"{name}_joint" if len(joints) == 1 else f"{name}_{'xyz'[axis.index(1)]}"
            if child != name:
                text.append(f'<link name="{child}"/>')
            xyz, direction = " ".join(map(str, origin)), " ".join(map(str, axis))
            text.append(f'<joint name="{joint}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                        f'<origin xyz="{xyz}"/><axis xyz="{direction}"/>'
                        '<limit lower="-1.2" upper="1.2" effort="1" velocity="1"/></joint>')  # fmt: skip
            parent = child
        for k, (xyz, normal) in enumerate(rings):
            markers.append({"name": f"{name}_{k}", "link": name, "xyz": [round(float(v), 4) for v in xyz],
                            "normal": list(normal)})  # fmt: skip
    (folder / "humanoid.urdf").write_text("\n".join([*text, "</robot>"]))
    path = folder / "humanoid.markers.yaml"
    defaults = {"outer_diameter": ring_diameter, "inner_diameter": 0.4 * ring_diameter}
    data = {"urdf": "humanoid.urdf", "defaults": defaults, "ignored_joints": list(HUMANOID_IGNORED), "markers": markers}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def humanoid_configuration(
    model: vt.ArticulatedModel, rng: np.random.Generator, spread: float = 0.5, turn: float = 0.5
) -> np.ndarray:
    """The humanoid 2.8 m ahead of the camera, turned by up to ``turn`` rad about its vertical (so the far
    arm goes behind the chest), its estimated joints uniform in +-``spread`` rad (the fingers at zero)."""
    yaw = rng.uniform(-turn, turn)
    c, s = np.cos(yaw), np.sin(yaw)
    turned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    facing = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]) @ turned
    q = model.initial_guess.copy()
    q[:3] = (0.0, -0.3, 2.8)
    q[3:7] = quaternion_xyzw_from_matrix(facing)
    for k, name in enumerate(model.joint_names):
        q[7 + k] = 0.0 if name in HUMANOID_IGNORED else rng.uniform(-spread, spread)
    return q
