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
