"""Robots and humans as their makers publish them (example-robot-data), with ring layouts of our own.

The URDFs are read from the ``example-robot-data`` wheel (a test dependency) as shipped: STL meshes behind
``package://example-robot-data/...``, chains of single-axis joints for 3-DoF shoulders and hips, mimic
gripper joints. :data:`MODELS` names the two human-scale ones used here:

- ``human``: the 36-joint ISB human model (``human_description``): every joint revolute, the arms
  chains of 13 joints from the pelvis (lumbar 2, thoracic 3, clavicle 1, shoulder 3, elbow 2, wrist 2);
  y up, x forward.
- ``talos``: PAL's Talos humanoid (``talos_full_v2.urdf``): 44 joints, 24 of them gripper joints that mimic others;
  z up, x forward.

:func:`write_layout` puts ``rings`` identical rings on the links' meshes, as stickers on the faces a
camera in front of the model sees, spread over the links (six on the root link, one on every other link
with a surface, the rest by area), no two overlapping (:func:`vvstrack.design.far_enough`), and writes
a markers file declared exact (the simulated rings are where the file says).
:func:`facing_configuration` draws a pose in front of the camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

import vvstrack as vt
from vvstrack.design import far_enough
from vvstrack.geometry import marker_visibility
from vvstrack.model import Marker
from vvstrack.rotations import quaternion_xyzw_from_matrix
from vvstrack.urdf import Urdf


@dataclass(frozen=True)
class RealModel:
    """A published URDF: its path in the package, its front and up axes in the root link's frame, how far
    from the camera it stands [m], and the camera looking at it."""

    urdf: str
    front: tuple[float, float, float]
    up: tuple[float, float, float]
    distance: float
    camera: vt.Camera


_CAMERA = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960).declared_exact()
MODELS = {
    "human": RealModel("robots/human_description/robots/human.urdf", (1, 0, 0), (0, 1, 0), 2.6, _CAMERA),
    "talos": RealModel("robots/talos_data/robots/talos_full_v2.urdf", (1, 0, 0), (0, 0, 1), 2.8, _CAMERA),
}
#: The skip reason when the wheel is not installed.
MISSING = "example-robot-data is not installed (pip install -e '.[test]')"


def robot_data() -> Path | None:
    """The folder of example-robot-data's share directory (``robots/...`` below it), None if not installed."""
    try:
        distribution = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        return None
    folder = Path(str(distribution.locate_file("cmeel.prefix/share/example-robot-data")))
    return folder if (folder / "robots").is_dir() else None


def _sites(
    triangles: np.ndarray, count: int, front: np.ndarray, standoff: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` sites spread over a link's mesh where a camera in front sees them: centres of faces turned
    towards ``front`` (3,) (the model's front in the link frame at the neutral pose) or sideways, picked
    farthest-first; a ring stuck on a curved limb, ``standoff`` [m] off the face, along its outward normal.
    """
    centres = triangles.mean(axis=1)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    area = np.linalg.norm(normals, axis=1)
    keep = area > 1e-12
    centres, normals = centres[keep], normals[keep] / area[keep, None]
    middle = centres.mean(axis=0)
    normals = np.where((np.einsum("kd,kd->k", normals, centres - middle) < 0)[:, None], -normals, normals)
    seen = normals @ front > 0.0
    if seen.sum() >= count:
        centres, normals = centres[seen], normals[seen]
    chosen = _farthest_first(centres, min(count, len(centres)), int(np.argmax(centres @ front)))
    return [(centres[k] + standoff * normals[k], normals[k]) for k in chosen]


def _farthest_first(points: np.ndarray, count: int, first: int = 0) -> list[int]:
    """``count`` indices of ``points`` (k, 3), each the farthest from those before it, from ``first``."""
    chosen = [first]
    distance = np.linalg.norm(points - points[first], axis=1)
    while len(chosen) < count:
        k = int(np.argmax(distance))
        chosen.append(k)
        distance = np.minimum(distance, np.linalg.norm(points - points[k], axis=1))
    return chosen


def _counts(areas: dict[str, float], rings: int, root: str, on_root: int) -> dict[str, int]:
    """Rings per link: ``on_root`` on the root link (the naming starts from the base's rings), one for each
    other link with a surface, the rest in proportion to the links' areas."""
    links = sorted((link for link in areas if link != root), key=lambda link: -areas[link])
    counts = {link: 1 for link in links[: rings - on_root]}
    total = sum(areas[link] for link in counts)
    extra = rings - on_root - len(counts)
    shares = {link: extra * areas[link] / total for link in counts}
    for link in counts:
        counts[link] += int(shares[link])
    for link in sorted(counts, key=lambda link: int(shares[link]) - shares[link])[
        : rings - on_root - sum(counts.values())
    ]:
        counts[link] += 1
    return {root: on_root, **counts}


def write_layout(folder: Path, name: str, rings: int, diameter: float = 0.04, on_root: int = 6) -> Path:
    """Write ``<name>.markers.yaml`` into ``folder``: ``rings`` rings of outer ``diameter`` [m] on model ``name``,
    ``on_root`` of them on its root link."""
    root_folder = robot_data()
    assert root_folder is not None, MISSING
    spec = MODELS[name]
    urdf = root_folder / spec.urdf
    packages = {"example-robot-data": root_folder}
    root = Urdf.read(urdf, urdf).root_link
    probe = vt.ArticulatedModel(
        str(urdf), [Marker("probe", root, np.zeros(3), np.array([0.0, 0.0, 1.0]))], base_frame=np.eye(4),
        base_parent=root, package_paths=packages, source=urdf,
    )  # fmt: skip
    surfaces = {link: probe.surfaces.of_link(link) for link in probe.surfaces.links}
    areas = {
        link: float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
        for link, t in surfaces.items() if len(t)
    }  # fmt: skip
    kinematics = pin.buildModelFromUrdf(str(urdf))
    data = kinematics.createData()
    pin.framesForwardKinematics(kinematics, data, pin.neutral(kinematics))
    counts = _counts(areas, rings, root, on_root)
    candidates: list[Marker] = []
    for link, count in sorted(counts.items()):
        front = data.oMf[kinematics.getFrameId(link)].rotation.T @ np.array(spec.front, float)
        for position, normal in _sites(surfaces[link], 6 * count, front, 0.002):
            candidates.append(Marker(f"c{len(candidates)}", link, position, normal, "whycon", diameter, 0.4 * diameter))
    everywhere = probe.with_markers(candidates)
    q = facing_configuration(everywhere, name, np.random.default_rng(0), spread=0.0, turn=0.0)
    seen = marker_visibility(everywhere, spec.camera, q).visible  # where a camera in front sees them
    where = everywhere.marker_positions(q)
    chosen: list[int] = []  # no two rings overlap, on one link or on neighbours (a gripper's links)
    for link, count in sorted(counts.items()):
        mine = [k for k, c in enumerate(candidates) if c.link == link]
        pool = [k for k in mine if seen[k]] if sum(seen[k] for k in mine) >= count else mine
        taken = 0
        for k in (pool[i] for i in _farthest_first(where[pool], len(pool))):
            if taken < count and (not chosen or far_enough(where[[k]], where[chosen], diameter).all()):
                chosen.append(k)
                taken += 1
    rest = sorted((k for k in range(len(candidates)) if k not in chosen), key=lambda k: not seen[k])
    for k in rest:  # what crowded links could not take, elsewhere (rings in view first)
        if len(chosen) < rings and far_enough(where[[k]], where[chosen], diameter).all():
            chosen.append(k)
    assert len(chosen) == rings, f"{name}: room for {len(chosen)} rings of {diameter} m"
    markers = [
        {"name": f"r{i}", "link": candidates[k].link, "xyz": [round(float(v), 5) for v in candidates[k].position],
         "normal": [round(float(v), 5) for v in candidates[k].normal]}
        for i, k in enumerate(chosen)
    ]  # fmt: skip
    document = {
        "urdf": str(urdf),
        "package_paths": {"example-robot-data": str(root_folder)},
        "base_frame": {"parent": root, "xyz": [0, 0, 0], "rpy": [0, 0, 0]},
        "defaults": {"type": "whycon", "outer_diameter": diameter, "inner_diameter": 0.4 * diameter,
                     "position_std": 0.0},
        "markers": markers,
    }  # fmt: skip
    path = folder / f"{name}.markers.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def load(folder: Path, name: str, rings: int, diameter: float = 0.04) -> vt.ArticulatedModel:
    """The model ``name`` with a layout of ``rings`` rings written into ``folder`` (declared exact)."""
    return vt.ArticulatedModel.from_markers_file(write_layout(folder, name, rings, diameter)).declared_exact()


def facing_configuration(
    model: vt.ArticulatedModel, name: str, rng: np.random.Generator, spread: float = 0.4, turn: float = 0.4
) -> np.ndarray:
    """A pose of model ``name`` facing the camera, turned by up to ``turn`` rad about its up axis, each joint
    uniform in +-``spread`` rad about the middle of its limits (within them)."""
    spec = MODELS[name]
    front, up = np.array(spec.front, float), np.array(spec.up, float)
    yaw = rng.uniform(-turn, turn)
    side = np.cross(up, front)
    # the camera's axes (x right, y down, z ahead) in the root link's frame: the model faces the camera
    R_o_c = np.column_stack([side, -up, -front])
    c, s = np.cos(yaw), np.sin(yaw)
    turned = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    R_c_o = turned @ R_o_c.T
    q = model.initial_guess.copy()
    q[:3] = (0.0, 0.0, spec.distance)
    q[3:7] = quaternion_xyzw_from_matrix(R_c_o)
    for k, joint in enumerate(model.joint_names):
        low, high = model.joint_limits[joint] if joint in model.joint_limits else (-np.inf, np.inf)
        middle = 0.0 if low <= 0.0 <= high else 0.5 * (low + high)
        q[7 + k] = float(np.clip(middle + rng.uniform(-spread, spread), low, high))
    return q
