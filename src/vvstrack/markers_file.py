"""The markers file (DESIGN section 4): where the rings are on a URDF, and what else to estimate.

Reading checks every field and raises :class:`~vvstrack.exceptions.InputError` naming the file and the
field; what needs the URDF (link and joint names, limits) is checked by
:class:`~vvstrack.model.ArticulatedModel`, which builds the model from a :class:`MarkersFile`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ._fields import check_matrix, check_name, check_number, check_vector, load_yaml_mapping, require
from .exceptions import InputError
from .rotations import matrix_from_rpy
from .urdf import unit_axis

#: Largest plausible distance or size in a markers file [m]: beyond it a value is a typo, not a layout.
MAX_LENGTH_M = 1000.0
#: One-sigma of a marker's position along each axis of its link when the file says nothing [m]: a ring
#: glued where a drawing says, measured with a ruler.
DEFAULT_POSITION_STD = 0.001


@dataclass(frozen=True)
class Marker:
    """A marker: a point of interest on a link, with its outward normal.

    Attributes:
        name: marker name, as detections name it.
        link: the link it is fixed to.
        position: (3,) its centre in the link frame [m].
        normal: (3,) unit normal in the link frame, pointing out of the surface.
        type: marker type (``whycon`` rings by default).
        outer_diameter: outer diameter of the ring [m].
        inner_diameter: inner (white) diameter of the ring [m].
        calibrate: its position is only a guess, for ``vvstrack calibrate`` to refine.
        prior_std: one-sigma of that guess [m], or None (no prior: the recording alone decides).
        position_std: (3,) one-sigma of ``position`` along the link's axes [m] (zeros: exact), or None for
            :data:`DEFAULT_POSITION_STD` on each axis; it enters every covariance (:attr:`std`).
    """

    name: str
    link: str
    position: np.ndarray
    normal: np.ndarray
    type: str = "whycon"
    outer_diameter: float = 0.04
    inner_diameter: float = 0.016
    calibrate: bool = False
    prior_std: float | None = None
    position_std: tuple[float, float, float] | None = None

    @property
    def std(self) -> np.ndarray:
        """(3,) one-sigma of the position along the link's axes [m] (the default when none was given)."""
        if self.position_std is None:
            return np.full(3, DEFAULT_POSITION_STD)
        return np.array(self.position_std, dtype=float)


@dataclass(frozen=True)
class VirtualJoint:
    """An unknown distance or angle modelled as an extra joint (paper, Sect. IV).

    Attributes:
        name: joint name.
        type: ``prismatic`` or ``revolute``.
        parent: existing link the joint hangs from.
        child: new link the joint creates (markers may be fixed to it).
        origin: (4, 4) placement of the joint in the parent link frame.
        axis: (3,) unit axis in the joint frame.
        limits: (lower, upper) [m] or [rad].
        value: its known value: the joint is then locked to it when tracking (None: estimated).
        calibrate: constant over a recording, for ``vvstrack calibrate`` to estimate once.
    """

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    limits: tuple[float, float]
    value: float | None = None
    calibrate: bool = False


@dataclass(frozen=True)
class InitialGuess:
    """The markers file's ``initial_guess``: any part may be left out (the model's default is used).

    Attributes:
        position: (3,) of F_o in F_c [m], or None.
        quaternion_xyzw: (4,) unit orientation of F_o in F_c, or None.
        joints: joint name -> value [m] or [rad].
    """

    position: np.ndarray | None = None
    quaternion_xyzw: np.ndarray | None = None
    joints: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class MarkersFile:
    """A markers file, read and checked field by field.

    Attributes:
        path: the file.
        urdf: the URDF path (relative paths resolved from the file's folder) or a ``package://`` URI.
        package_paths: package name -> folder.
        markers: the markers, at least one.
        virtual_joints: the virtual joints.
        base_parent: the link ``base_frame`` is given in, or None when F_o is the root link frame.
        base_frame: (4, 4) placement of F_o in ``base_parent``, or None.
        initial_guess: the initial guess, or None.
        locked_joints: joint name -> the value it is kept at (not estimated).
        ignored_joints: joints not estimated, kept at the initial guess (or the URDF's zero).
    """

    path: Path
    urdf: str
    package_paths: dict[str, Path]
    markers: tuple[Marker, ...]
    virtual_joints: tuple[VirtualJoint, ...] = ()
    base_parent: str | None = None
    base_frame: np.ndarray | None = None
    initial_guess: InitialGuess | None = None
    locked_joints: Mapping[str, float] = field(default_factory=dict)
    ignored_joints: tuple[str, ...] = ()


def read_markers_file(path: str | Path) -> MarkersFile:
    """Read and check a markers file.

    Raises:
        InputError: naming the file and the field that is wrong.
    """
    path = Path(path)
    data = load_yaml_mapping(path)
    folder = path.parent
    urdf = require(data, "urdf", path)
    if not isinstance(urdf, str) or not urdf.strip():
        raise InputError(path, "urdf", f"expected a path, got {urdf!r}")
    package_paths_value = data.get("package_paths") or {}
    if not isinstance(package_paths_value, dict):
        raise InputError(path, "package_paths", "expected a mapping package name -> folder")
    package_paths = {}
    for key, value in package_paths_value.items():
        if not isinstance(value, str):
            raise InputError(path, f"package_paths.{key}", f"expected a folder, got {value!r}")
        package_paths[str(key)] = folder / value
    if not urdf.startswith(("package://", "file://")):
        urdf = str(folder / urdf)

    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise InputError(path, "defaults", "expected a mapping")
    markers_value = require(data, "markers", path)
    if not isinstance(markers_value, list) or not markers_value:
        raise InputError(path, "markers", "expected a non-empty list of markers")
    markers = tuple(_marker(item, i, defaults, path) for i, item in enumerate(markers_value))
    names = [m.name for m in markers]
    for name in names:
        if names.count(name) > 1:
            raise InputError(path, "markers", f"marker name {name!r} is used twice")

    virtual_value = data.get("virtual_joints") or []
    if not isinstance(virtual_value, list):
        raise InputError(path, "virtual_joints", "expected a list")
    virtual = tuple(_virtual_joint(item, i, path) for i, item in enumerate(virtual_value))
    for joint in virtual:
        if sum(j.name == joint.name for j in virtual) > 1 or sum(j.child == joint.child for j in virtual) > 1:
            raise InputError(path, f"virtual_joints.{joint.name}", "name or child link used twice")

    base_parent = base_frame = None
    if data.get("base_frame") is not None:
        base = data["base_frame"]
        if not isinstance(base, dict):
            raise InputError(path, "base_frame", "expected a mapping (parent, xyz, rotation or rpy)")
        base_parent = check_name(require(base, "parent", path, "base_frame."), path, "base_frame.parent")
        base_frame = _placement(base, path, "base_frame.")

    initial_guess = None
    if data.get("initial_guess") is not None:
        initial_guess = _initial_guess(data["initial_guess"], path)
    locked_value = data.get("locked_joints") or {}
    if not isinstance(locked_value, dict):
        raise InputError(path, "locked_joints", "expected a mapping joint name -> value")
    locked = {
        check_name(k, path, "locked_joints"): check_number(v, path, f"locked_joints.{k}")
        for k, v in locked_value.items()
    }
    ignored_value = data.get("ignored_joints") or []
    if not isinstance(ignored_value, list):
        raise InputError(path, "ignored_joints", "expected a list of joint names")
    ignored = tuple(check_name(name, path, f"ignored_joints[{i}]") for i, name in enumerate(ignored_value))
    both = sorted(set(locked) & set(ignored))
    if both:
        raise InputError(path, "ignored_joints", f"{both} are also in locked_joints: a joint is one or the other")
    return MarkersFile(
        path, urdf, package_paths, markers, virtual, base_parent, base_frame, initial_guess, locked, ignored
    )


def _length(value: Any, path: Path, field: str) -> float:
    number = check_number(value, path, field, positive=True)
    if number > MAX_LENGTH_M:
        raise InputError(path, field, f"{number} m is not a plausible size")
    return number


def _position(value: Any, path: Path, field: str) -> np.ndarray:
    vector = check_vector(value, 3, path, field)
    if np.abs(vector).max() > MAX_LENGTH_M:
        raise InputError(path, field, f"{list(vector)} is not a plausible position [m]")
    return vector


def _unit(value: Any, path: Path, field: str) -> np.ndarray:
    vector = unit_axis(check_vector(value, 3, path, field))  # scaled first: 1e200 does not overflow
    if vector is None:
        raise InputError(path, field, "must be a non-zero vector")
    return vector


def _rotation(data: Mapping[str, Any], path: Path, prefix: str) -> np.ndarray:
    """Rotation from ``rotation`` (3 x 3) or ``rpy`` [rad]; identity when neither is given."""
    if data.get("rotation") is not None:
        R = check_matrix(data["rotation"], 3, 3, path, prefix + "rotation")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
            raise InputError(path, prefix + "rotation", "is not a rotation matrix (orthonormal, det +1)")
        U, _, Vt = np.linalg.svd(R)  # re-orthonormalise the printed digits
        return U @ Vt
    if data.get("rpy") is not None:
        return matrix_from_rpy(check_vector(data["rpy"], 3, path, prefix + "rpy"))
    return np.eye(3)


def _placement(data: Mapping[str, Any], path: Path, prefix: str) -> np.ndarray:
    placement = np.eye(4)
    placement[:3, :3] = _rotation(data, path, prefix)
    placement[:3, 3] = _position(data.get("xyz", [0, 0, 0]), path, prefix + "xyz")
    return placement


def _marker(item: Any, index: int, defaults: Mapping[str, Any], path: Path) -> Marker:
    if not isinstance(item, dict):
        raise InputError(path, f"markers[{index}]", "expected a mapping (name, link, xyz, normal)")
    name = check_name(require(item, "name", path, f"markers[{index}]."), path, f"markers[{index}].name")
    field = f"markers.{name}."
    link = check_name(require(item, "link", path, field), path, field + "link")
    settings = {**defaults, **item}
    outer = _length(settings.get("outer_diameter", 0.04), path, field + "outer_diameter")
    inner = _length(settings.get("inner_diameter", 0.4 * outer), path, field + "inner_diameter")
    if inner >= outer:
        raise InputError(path, field + "inner_diameter", f"must be smaller than outer_diameter ({outer})")
    kind = settings.get("type", "whycon")
    if not isinstance(kind, str):
        raise InputError(path, field + "type", f"expected a name, got {kind!r}")
    prior = item.get("prior_std")
    return Marker(
        name=name,
        link=link,
        position=_position(require(item, "xyz", path, field), path, field + "xyz"),
        normal=_unit(item.get("normal", [0, 0, 1]), path, field + "normal"),
        type=kind,
        outer_diameter=outer,
        inner_diameter=inner,
        calibrate=_flag(item.get("calibrate", False), path, field + "calibrate"),
        prior_std=None if prior is None else _length(prior, path, field + "prior_std"),
        position_std=_position_std(item, defaults, path, field),
    )


def _position_std(item: Mapping[str, Any], defaults: Mapping[str, Any], path: Path, field: str) -> tuple | None:
    """A marker's ``std`` ([sx, sy, sz] or one number, link frame [m]), else ``defaults.position_std``, else None."""
    if item.get("std") is not None:
        value, where = item["std"], field + "std"
    elif defaults.get("position_std") is not None:
        value, where = defaults["position_std"], "defaults.position_std"
    else:
        return None
    if isinstance(value, (list, tuple)):
        std = check_vector(value, 3, path, where)
    else:
        std = np.full(3, check_number(value, path, where))
    if np.any(std < 0) or np.any(std > MAX_LENGTH_M):
        raise InputError(path, where, f"{[float(x) for x in std]} is not a standard deviation [m] (0 to 1000)")
    return (float(std[0]), float(std[1]), float(std[2]))


def _flag(value: Any, path: Path, field: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(path, field, f"expected true or false, got {value!r}")
    return value


def _virtual_joint(item: Any, index: int, path: Path) -> VirtualJoint:
    if not isinstance(item, dict):
        raise InputError(path, f"virtual_joints[{index}]", "expected a mapping")
    name = check_name(require(item, "name", path, f"virtual_joints[{index}]."), path, f"virtual_joints[{index}].name")
    field = f"virtual_joints.{name}."
    kind = require(item, "type", path, field)
    if kind not in ("prismatic", "revolute"):
        raise InputError(path, field + "type", f"must be prismatic or revolute, got {kind!r}")
    limits = check_vector(require(item, "limits", path, field), 2, path, field + "limits")
    if not limits[0] < limits[1]:
        raise InputError(path, field + "limits", f"lower must be below upper, got {list(limits)}")
    if np.abs(limits).max() > MAX_LENGTH_M:
        raise InputError(path, field + "limits", f"{list(limits)} are not plausible limits")
    value = None
    if item.get("value") is not None:
        value = check_number(item["value"], path, field + "value")
        if not limits[0] <= value <= limits[1]:
            raise InputError(path, field + "value", f"{value} is outside the limits {list(limits)}")
    return VirtualJoint(
        name=name,
        type=str(kind),
        parent=check_name(require(item, "parent", path, field), path, field + "parent"),
        child=check_name(require(item, "child", path, field), path, field + "child"),
        origin=_placement(item, path, field),
        axis=_unit(require(item, "axis", path, field), path, field + "axis"),
        limits=(float(limits[0]), float(limits[1])),
        value=value,
        calibrate=_flag(item.get("calibrate", False), path, field + "calibrate"),
    )


def _initial_guess(value: Any, path: Path) -> InitialGuess:
    if not isinstance(value, dict):
        raise InputError(path, "initial_guess", "expected a mapping (position, quaternion_xyzw, joints)")
    position = quaternion = None
    if value.get("position") is not None:
        position = _position(value["position"], path, "initial_guess.position")
    if value.get("quaternion_xyzw") is not None:
        quaternion = check_vector(value["quaternion_xyzw"], 4, path, "initial_guess.quaternion_xyzw")
        norm = float(np.linalg.norm(quaternion))
        if not 1e-9 < norm < 1e9:
            raise InputError(path, "initial_guess.quaternion_xyzw", "must be a non-zero quaternion")
        quaternion = quaternion / norm
    joints = value.get("joints") or {}
    if not isinstance(joints, dict):
        raise InputError(path, "initial_guess.joints", "expected a mapping joint name -> value")
    values = {str(k): check_number(v, path, f"initial_guess.joints.{k}") for k, v in joints.items()}
    return InitialGuess(position, quaternion, values)


def marker_entry(marker: Marker, defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """A marker as a markers file's ``markers:`` entry (sizes only where they differ from ``defaults``)."""
    entry: dict[str, Any] = {
        "name": marker.name,
        "link": marker.link,
        "xyz": [round(float(x), 6) for x in marker.position],
        "normal": [round(float(x), 6) for x in marker.normal],
    }
    defaults = defaults or {}
    for key in ("type", "outer_diameter", "inner_diameter"):
        value = getattr(marker, key)
        if defaults.get(key) != value:
            entry[key] = value
    if marker.position_std is not None:
        entry["std"] = [float(f"{x:.3g}") for x in marker.position_std]
    return entry


def write_markers_file(data: Mapping[str, Any], source: Path, path: Path) -> None:
    """Write a markers file's fields ``data`` (as read from ``source``) to ``path``.

    The URDF and package folders, relative to ``source``'s folder in ``data``, are rewritten relative to
    ``path``'s folder so that the new file finds them too.
    """
    import os

    import yaml

    document = dict(data)

    def moved(value: str) -> str:
        if value.startswith(("package://", "file://")) or Path(value).is_absolute():
            return value
        return os.path.relpath((source.parent / value).resolve(), path.parent.resolve())

    document["urdf"] = moved(str(document["urdf"]))
    if document.get("package_paths"):
        document["package_paths"] = {k: moved(str(v)) for k, v in document["package_paths"].items()}
    path.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=110))
