"""A humanoid of 100 identical rings, 31 body joints and mimic fingers (issue 27's must-show).

The chest is the floating base. Waist (3 axes), neck (2), shoulders (3), elbows, wrists (2), hips (3),
knees, ankles (2) and toes are body joints: 31 of them. Each hand has four fingers of three phalanges; the
first joint of its index finger is free (the grip), the other eleven follow it as URDF ``<mimic>`` joints
(22 mimic joints). 100 rings of one diameter spread over the links, most on their front faces, some on the
outer sides; the chest's (the base's) all on its front, in one plane. Written as URDF and markers file by
:func:`write_humanoid100`, facing the camera by :func:`humanoid100_configuration`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.rotations import quaternion_xyzw_from_matrix

_FRONT, _LEFT, _RIGHT = (1, 0, 0), (0, 1, 0), (0, -1, 0)
_X, _Y, _Z = (1, 0, 0), (0, 1, 0), (0, 0, 1)
#: The fingers across the hand (y on the hand's width) and each one's share of the grip (mimic multiplier).
_FINGERS = (("index", 0.04, 1.0), ("middle", 0.013, 0.9), ("ring", -0.013, 0.8), ("little", -0.04, 0.7))
_PHALANX = (0.02, 0.02, 0.035)


def _front(half: float, spots: list[tuple[float, float]]) -> list[tuple]:
    """Rings on a box's front face at (y, z)."""
    return [((half + 0.0005, y, z), _FRONT) for y, z in spots]


def _side(half: float, sign: float, normal: tuple, spots: list[tuple[float, float]]) -> list[tuple]:
    """Rings on a box's outer side face at (x, z)."""
    return [((x, (half + 0.0005) * sign, z), normal) for x, z in spots]


def _links() -> list[tuple]:
    """(name, parent, [(axis, origin), ...], size, centre, [(xyz, normal), ...], mimic) of every link."""
    links: list[tuple] = [
        ("chest", None, [], (0.2, 0.34, 0.42), (0.0, 0.0, 0.0),
         _front(0.1, [(-0.12, 0.15), (-0.04, 0.12), (0.05, 0.16), (0.13, 0.13), (-0.1, 0.03), (-0.02, -0.01),
                      (0.07, 0.04), (0.12, -0.03), (-0.13, -0.1), (-0.03, -0.14), (0.04, -0.08), (0.11, -0.15),
                      (-0.15, 0.19), (0.0, 0.19), (-0.07, -0.19), (0.15, 0.05)]), None),
        ("pelvis", "chest", [(_Z, (0.0, 0.0, -0.23)), (_Y, (0.0, 0.0, 0.0)), (_X, (0.0, 0.0, 0.0))],
         (0.18, 0.3, 0.16), (0.0, 0.0, -0.1),
         _front(0.09, [(-0.11, -0.05), (-0.04, -0.13), (0.02, -0.04), (0.07, -0.12), (0.12, -0.07)])
         + _side(0.15, 1.0, _LEFT, [(0.0, -0.1)]) + _side(0.15, -1.0, _RIGHT, [(0.03, -0.08)]), None),
        ("head", "chest", [(_Z, (0.0, 0.0, 0.23)), (_Y, (0.0, 0.0, 0.03))], (0.18, 0.16, 0.22), (0.0, 0.0, 0.12),
         _front(0.09, [(-0.045, 0.17), (0.045, 0.18), (0.0, 0.08), (0.05, 0.05), (-0.05, 0.03)])
         + _side(0.08, 1.0, _LEFT, [(0.0, 0.12)]) + _side(0.08, -1.0, _RIGHT, [(0.02, 0.14)]), None),
    ]  # fmt: skip
    for side, sign, outward in (("l", 1.0, _LEFT), ("r", -1.0, _RIGHT)):
        links += [
            (f"{side}upperarm", "chest",
             [(_Y, (0.0, 0.22 * sign, 0.16)), (_X, (0.0, 0.0, 0.0)), (_Z, (0.0, 0.0, 0.0))],
             (0.09, 0.09, 0.28), (0.0, 0.0, -0.14),
             _front(0.045, [(0.02, -0.04), (-0.02, -0.12), (0.0, -0.22)])
             + _side(0.045, sign, outward, [(0.02, -0.07), (-0.02, -0.17), (0.0, -0.24)]), None),
            (f"{side}forearm", f"{side}upperarm", [(_Y, (0.0, 0.0, -0.28))], (0.09, 0.09, 0.26), (0.0, 0.0, -0.13),
             _front(0.045, [(-0.02, -0.04), (0.02, -0.11), (0.0, -0.21)])
             + _side(0.045, sign, outward, [(0.0, -0.06), (0.02, -0.15), (-0.02, -0.22)]), None),
            (f"{side}hand", f"{side}forearm", [(_Z, (0.0, 0.0, -0.26)), (_Y, (0.0, 0.0, 0.0))],
             (0.04, 0.11, 0.14), (0.0, 0.0, -0.07),
             _front(0.02, [(-0.03, -0.03), (0.03, -0.04), (0.0, -0.1)]) + _side(0.055, sign, outward, [(0.0, -0.07)]),
             None),
        ]  # fmt: skip
        for finger, y, share in _FINGERS:
            parent, origin = f"{side}hand", (0.0, y * sign, -0.14)
            for k in range(3):
                name = f"{side}{finger}{k}"
                rings = _front(0.01, [(0.0, -0.02)]) if (finger, k) in (("middle", 1), ("little", 0)) else []
                mimic = (
                    None if (finger, k) == ("index", 0) else (f"{side}index0_joint", round(share * (1.0 - 0.1 * k), 3))
                )
                links.append((name, parent, [(_Y, origin)], _PHALANX, (0.0, 0.0, -0.0175), rings, mimic))
                parent, origin = name, (0.0, 0.0, -0.035)
        links += [
            (f"{side}thigh", "pelvis",
             [(_Z, (0.0, 0.09 * sign, -0.18)), (_X, (0.0, 0.0, 0.0)), (_Y, (0.0, 0.0, 0.0))],
             (0.12, 0.12, 0.4), (0.0, 0.0, -0.2),
             _front(0.06, [(0.03, -0.06), (-0.03, -0.17), (0.02, -0.3)])
             + _side(0.06, sign, outward, [(0.03, -0.1), (-0.02, -0.22), (0.01, -0.33)]), None),
            (f"{side}shin", f"{side}thigh", [(_Y, (0.0, 0.0, -0.4))], (0.1, 0.1, 0.4), (0.0, 0.0, -0.2),
             _front(0.05, [(-0.025, -0.07), (0.025, -0.19), (0.0, -0.32)])
             + _side(0.05, sign, outward, [(0.02, -0.12), (-0.02, -0.24), (0.0, -0.34)]), None),
            (f"{side}foot", f"{side}shin", [(_Y, (0.0, 0.0, -0.4)), (_X, (0.0, 0.0, 0.0))],
             (0.16, 0.1, 0.08), (0.03, 0.0, -0.04),
             [((0.1105, -0.025, -0.03), _FRONT), ((0.1105, 0.025, -0.05), _FRONT)]
             + _side(0.05, sign, outward, [(0.06, -0.04)]), None),
            (f"{side}toe", f"{side}foot", [(_Y, (0.11, 0.0, -0.04))], (0.06, 0.1, 0.05), (0.03, 0.0, 0.0),
             [((0.0605, -0.025 * sign, 0.0), _FRONT), ((0.0605, 0.03 * sign, 0.01), _FRONT)], None),
        ]  # fmt: skip
    return links


def write_humanoid100(folder: Path, ring_diameter: float = 0.03) -> Path:
    """Write ``humanoid100.urdf`` and ``humanoid100.markers.yaml`` into ``folder``; returns the markers file."""
    text, markers = ['<robot name="humanoid100">'], []
    for name, parent, joints, size, centre, rings, mimic in _links():
        text.append(f'<link name="{name}"><visual><origin xyz="{centre[0]} {centre[1]} {centre[2]}"/><geometry>'
                    f'<box size="{size[0]} {size[1]} {size[2]}"/></geometry></visual></link>')  # fmt: skip
        for k, (axis, origin) in enumerate(joints):
            child = name if k == len(joints) - 1 else f"{name}_{k}"
            joint = f"{name}_joint" if len(joints) == 1 else f"{name}_{'xyz'[axis.index(1)]}"
            if child != name:
                text.append(f'<link name="{child}"/>')
            xyz, direction = " ".join(map(str, origin)), " ".join(map(str, axis))
            follows = f'<mimic joint="{mimic[0]}" multiplier="{mimic[1]}"/>' if mimic else ""
            text.append(f'<joint name="{joint}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                        f'<origin xyz="{xyz}"/><axis xyz="{direction}"/>{follows}'
                        '<limit lower="-1.2" upper="1.2" effort="1" velocity="1"/></joint>')  # fmt: skip
            parent = child
        for k, (xyz, normal) in enumerate(rings):
            markers.append({"name": f"{name}_{k}", "link": name, "xyz": [round(float(v), 4) for v in xyz],
                            "normal": list(normal)})  # fmt: skip
    (folder / "humanoid100.urdf").write_text("\n".join([*text, "</robot>"]))
    path = folder / "humanoid100.markers.yaml"
    defaults = {"outer_diameter": ring_diameter, "inner_diameter": 0.4 * ring_diameter}
    path.write_text(yaml.safe_dump({"urdf": "humanoid100.urdf", "defaults": defaults, "markers": markers}))
    return path


def humanoid100_configuration(
    model: vt.ArticulatedModel, rng: np.random.Generator, spread: float = 0.3, turn: float = 0.2
) -> np.ndarray:
    """The humanoid 3 m ahead of the camera, turned by up to ``turn`` rad about its vertical, its joints
    uniform in +-``spread`` rad (the grips closed by 0.2-0.5 rad)."""
    yaw = rng.uniform(-turn, turn)
    c, s = np.cos(yaw), np.sin(yaw)
    facing = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]) @ np.array(
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    )
    q = model.initial_guess.copy()
    q[:3] = (0.0, -0.42, 3.0)
    q[3:7] = quaternion_xyzw_from_matrix(facing)
    for k, name in enumerate(model.joint_names):
        q[7 + k] = rng.uniform(0.2, 0.5) if name.endswith("index0_joint") else rng.uniform(-spread, spread)
    return q
