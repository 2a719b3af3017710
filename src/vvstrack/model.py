"""The articulated object: a URDF read by Pinocchio with a free-flyer base, plus markers and virtual joints.

Configuration ``q`` (user layout, shape (7 + n,)): ``(x, y, z, qx, qy, qz, qw, joint values...)``, the pose
of the base frame F_o in the camera frame F_c followed by one value per joint, in the model's joint order
(:attr:`ArticulatedModel.joint_names`). It equals Pinocchio's layout except for continuous joints, which
Pinocchio stores as ``(cos, sin)`` and the user sees as one angle [rad].

Tangent ``v`` (shape (6 + n,)): Pinocchio's free-flyer twist ``(linear, angular)`` expressed in F_o, then
joint velocities. ``integrate(q, v)`` is Pinocchio's ``integrate``.

Because the free-flyer is the pose of F_o in F_c, Pinocchio's "world" frame is the camera frame here.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from ._fields import check_matrix, check_number, check_vector, load_yaml_mapping, require
from .exceptions import InputError

#: Name given to the floating base link when the markers file declares a ``base_frame``.
BASE_LINK = "vvstrack_base"

_PRISMATIC = {"JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"}
_REVOLUTE = {"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"}
_CONTINUOUS = {
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
}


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
    """

    name: str
    link: str
    position: np.ndarray
    normal: np.ndarray
    type: str = "whycon"
    outer_diameter: float = 0.04
    inner_diameter: float = 0.016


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
    """

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    limits: tuple[float, float]


def _rotation_from_field(data: Mapping[str, Any], source: Path, prefix: str) -> np.ndarray:
    """Rotation from ``rotation`` (3x3) or ``rpy`` [rad]; identity when neither is given."""
    if data.get("rotation") is not None:
        R = check_matrix(data["rotation"], 3, 3, source, prefix + "rotation")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
            raise InputError(source, prefix + "rotation", "is not a rotation matrix (orthonormal, det +1)")
        U, _, Vt = np.linalg.svd(R)  # re-orthonormalise the printed digits
        return U @ Vt
    if data.get("rpy") is not None:
        return pin.rpy.rpyToMatrix(*check_vector(data["rpy"], 3, source, prefix + "rpy"))
    return np.eye(3)


def _unit(value: Any, source: Path, field: str) -> np.ndarray:
    vector = check_vector(value, 3, source, field)
    norm = float(np.linalg.norm(vector))
    if norm < 1e-12:
        raise InputError(source, field, "must be a non-zero vector")
    return vector / norm


def _origin_element(parent: ET.Element, transform: np.ndarray) -> None:
    rpy = pin.rpy.matrixToRpy(transform[:3, :3])
    ET.SubElement(
        parent,
        "origin",
        xyz=" ".join(repr(float(x)) for x in transform[:3, 3]),
        rpy=" ".join(repr(float(x)) for x in rpy),
    )


class ArticulatedModel:
    """Kinematic model of an articulated object seen by a camera.

    Build it with :meth:`from_markers_file` (the usual way) or directly from a URDF and marker list.

    Args:
        urdf: path of the URDF file.
        markers: the markers, at least one.
        base_frame: (4, 4) placement of the estimated base frame F_o in the root link frame, or None
            to use the root link frame.
        virtual_joints: extra joints for unknown distances or angles.
        initial_guess: user-layout configuration (7 + n,) to start from, or None for
            :meth:`default_guess`.
        package_paths: package name -> folder, to resolve ``package://`` URIs.
        source: the file to name in error messages (the markers file).

    Raises:
        InputError: the URDF is missing or malformed, a link or joint name is unknown, a joint type is
            not supported, or a value is out of range.
    """

    def __init__(
        self,
        urdf: str | Path,
        markers: Sequence[Marker],
        *,
        base_frame: npt.ArrayLike | None = None,
        virtual_joints: Sequence[VirtualJoint] = (),
        initial_guess: npt.ArrayLike | None = None,
        package_paths: Mapping[str, str | Path] | None = None,
        source: str | Path | None = None,
    ) -> None:
        self.package_paths = {k: Path(v) for k, v in (package_paths or {}).items()}
        self.source = Path(source) if source is not None else Path(urdf)
        self.urdf_path = self.resolve_uri(str(urdf))
        self.virtual_joints = tuple(virtual_joints)
        self.markers = tuple(markers)
        if not self.markers:
            raise InputError(self.source, "markers", "at least one marker is needed")
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            duplicate = next(n for n in names if names.count(n) > 1)
            raise InputError(self.source, "markers", f"marker name {duplicate!r} is used twice")

        root, tree = self._read_urdf()
        self.robot_name = str(tree.get("name") or self.urdf_path.stem)
        links = {link.get("name") for link in tree.iter("link")}
        joints = {joint.get("name") for joint in tree.iter("joint")}
        for joint in self.virtual_joints:
            if joint.parent not in links:
                raise InputError(
                    self.source,
                    f"virtual_joints.{joint.name}.parent",
                    f"link {joint.parent!r} is not in {self.urdf_path.name} (links: {sorted(links)})",
                )
            if joint.child in links or joint.name in joints:
                raise InputError(
                    self.source,
                    f"virtual_joints.{joint.name}",
                    f"name {joint.child if joint.child in links else joint.name!r} already in the URDF",
                )
            self._append_virtual_joint(tree, joint)
            links.add(joint.child)
            joints.add(joint.name)
        for marker in self.markers:
            if marker.link not in links:
                raise InputError(
                    self.source,
                    f"markers.{marker.name}.link",
                    f"link {marker.link!r} is not in {self.urdf_path.name} (links: {sorted(links)})",
                )
        self.base_frame = np.eye(4) if base_frame is None else np.asarray(base_frame, dtype=float)
        if base_frame is not None:
            self._reroot(tree, root)
        self.root_link = root
        self.model = self._build(tree)
        self.data = self.model.createData()
        self._index_joints()
        self._index_markers()
        self.initial_guess = self.default_guess() if initial_guess is None else self.check_configuration(initial_guess)

    # -- construction -------------------------------------------------------------------------------

    @classmethod
    def from_markers_file(cls, path: str | Path) -> ArticulatedModel:
        """Read a markers file (DESIGN section 4) and the URDF it names.

        Raises:
            InputError: naming the markers file (or the URDF) and the field that is wrong.
        """
        path = Path(path)
        data = load_yaml_mapping(path)
        folder = path.parent
        urdf_value = require(data, "urdf", path)
        if not isinstance(urdf_value, str):
            raise InputError(path, "urdf", f"expected a path, got {urdf_value!r}")
        package_paths_value = data.get("package_paths") or {}
        if not isinstance(package_paths_value, dict):
            raise InputError(path, "package_paths", "expected a mapping package name -> folder")
        package_paths = {str(k): folder / str(v) for k, v in package_paths_value.items()}
        urdf = urdf_value if urdf_value.startswith("package://") else str(folder / urdf_value)

        defaults = data.get("defaults") or {}
        if not isinstance(defaults, dict):
            raise InputError(path, "defaults", "expected a mapping")
        markers_value = require(data, "markers", path)
        if not isinstance(markers_value, list) or not markers_value:
            raise InputError(path, "markers", "expected a non-empty list of markers")
        markers = [cls._parse_marker(item, i, defaults, path) for i, item in enumerate(markers_value)]

        virtual_value = data.get("virtual_joints") or []
        if not isinstance(virtual_value, list):
            raise InputError(path, "virtual_joints", "expected a list")
        virtual = [cls._parse_virtual_joint(item, i, path) for i, item in enumerate(virtual_value)]

        base_frame = None
        base_parent = None
        if data.get("base_frame") is not None:
            base = data["base_frame"]
            if not isinstance(base, dict):
                raise InputError(path, "base_frame", "expected a mapping (parent, xyz, rotation or rpy)")
            base_parent = require(base, "parent", path, "base_frame.")
            base_frame = np.eye(4)
            base_frame[:3, :3] = _rotation_from_field(base, path, "base_frame.")
            base_frame[:3, 3] = check_vector(base.get("xyz", [0, 0, 0]), 3, path, "base_frame.xyz")

        model = cls(urdf, markers, virtual_joints=virtual, package_paths=package_paths, source=path)
        if base_frame is not None:
            # base_frame is given in its parent link: express it in the root link frame.
            model = cls(
                urdf,
                markers,
                base_frame=model._link_in_root(str(base_parent), "base_frame.parent") @ base_frame,
                virtual_joints=virtual,
                package_paths=package_paths,
                source=path,
            )
        if data.get("initial_guess") is not None:
            model.initial_guess = model._parse_initial_guess(data["initial_guess"], path)
        return model

    @staticmethod
    def _parse_marker(item: Any, index: int, defaults: Mapping[str, Any], path: Path) -> Marker:
        if not isinstance(item, dict):
            raise InputError(path, f"markers[{index}]", "expected a mapping (name, link, xyz, normal)")
        name = require(item, "name", path, f"markers[{index}].")
        field = f"markers.{name}."
        link = require(item, "link", path, field)
        settings = {**defaults, **item}
        outer = check_number(settings.get("outer_diameter", 0.04), path, field + "outer_diameter", positive=True)
        inner = check_number(settings.get("inner_diameter", 0.4 * outer), path, field + "inner_diameter", positive=True)
        if inner >= outer:
            raise InputError(path, field + "inner_diameter", f"must be smaller than outer_diameter ({outer})")
        return Marker(
            name=str(name),
            link=str(link),
            position=check_vector(require(item, "xyz", path, field), 3, path, field + "xyz"),
            normal=_unit(item.get("normal", [0, 0, 1]), path, field + "normal"),
            type=str(settings.get("type", "whycon")),
            outer_diameter=outer,
            inner_diameter=inner,
        )

    @staticmethod
    def _parse_virtual_joint(item: Any, index: int, path: Path) -> VirtualJoint:
        if not isinstance(item, dict):
            raise InputError(path, f"virtual_joints[{index}]", "expected a mapping")
        name = str(require(item, "name", path, f"virtual_joints[{index}]."))
        field = f"virtual_joints.{name}."
        kind = require(item, "type", path, field)
        if kind not in ("prismatic", "revolute"):
            raise InputError(path, field + "type", f"must be prismatic or revolute, got {kind!r}")
        origin = np.eye(4)
        origin[:3, :3] = _rotation_from_field(item, path, field)
        origin[:3, 3] = check_vector(item.get("xyz", [0, 0, 0]), 3, path, field + "xyz")
        limits = check_vector(require(item, "limits", path, field), 2, path, field + "limits")
        if not limits[0] < limits[1]:
            raise InputError(path, field + "limits", f"lower must be below upper, got {list(limits)}")
        return VirtualJoint(
            name=name,
            type=str(kind),
            parent=str(require(item, "parent", path, field)),
            child=str(require(item, "child", path, field)),
            origin=origin,
            axis=_unit(require(item, "axis", path, field), path, field + "axis"),
            limits=(float(limits[0]), float(limits[1])),
        )

    def _parse_initial_guess(self, value: Any, path: Path) -> np.ndarray:
        if not isinstance(value, dict):
            raise InputError(path, "initial_guess", "expected a mapping (position, quaternion_xyzw, joints)")
        q = self.default_guess()
        if value.get("position") is not None:
            q[:3] = check_vector(value["position"], 3, path, "initial_guess.position")
        if value.get("quaternion_xyzw") is not None:
            quaternion = check_vector(value["quaternion_xyzw"], 4, path, "initial_guess.quaternion_xyzw")
            if np.linalg.norm(quaternion) < 1e-9:
                raise InputError(path, "initial_guess.quaternion_xyzw", "must be a non-zero quaternion")
            q[3:7] = quaternion / np.linalg.norm(quaternion)
        joints = value.get("joints") or {}
        if not isinstance(joints, dict):
            raise InputError(path, "initial_guess.joints", "expected a mapping joint name -> value")
        for name, joint_value in joints.items():
            if name not in self.joint_names:
                raise InputError(
                    path, f"initial_guess.joints.{name}", f"no such joint (joints: {list(self.joint_names)})"
                )
            number = check_number(joint_value, path, f"initial_guess.joints.{name}")
            lower, upper = self.joint_limits[name]
            if not lower <= number <= upper:
                raise InputError(
                    path, f"initial_guess.joints.{name}", f"{number} is outside the limits [{lower}, {upper}]"
                )
            q[7 + self.joint_names.index(name)] = number
        return q

    def resolve_uri(self, uri: str) -> Path:
        """Resolve a ``package://name/rest`` URI with :attr:`package_paths`; other paths are returned as is.

        Raises:
            InputError: the package is not in ``package_paths``.
        """
        if uri.startswith("file://"):
            return Path(uri[len("file://") :])
        if not uri.startswith("package://"):
            return Path(uri)
        package, _, rest = uri[len("package://") :].partition("/")
        if package not in self.package_paths:
            raise InputError(
                self.source,
                "package_paths",
                f"no folder for package {package!r} (needed by {uri}); known: {sorted(self.package_paths)}",
            )
        return self.package_paths[package] / rest

    def mesh_files(self) -> dict[str, Path]:
        """Visual mesh of each link that has one, with ``package://`` URIs resolved."""
        _, tree = self._read_urdf()
        meshes = {}
        for link in tree.iter("link"):
            mesh = link.find("visual/geometry/mesh")
            if mesh is not None and mesh.get("filename"):
                meshes[str(link.get("name"))] = self.resolve_uri(str(mesh.get("filename")))
        return meshes

    def _read_urdf(self) -> tuple[str, ET.Element]:
        try:
            tree = ET.parse(self.urdf_path).getroot()
        except FileNotFoundError:
            raise InputError(self.source, "urdf", f"{self.urdf_path} does not exist") from None
        except ET.ParseError as error:
            raise InputError(self.urdf_path, "XML", f"not valid XML ({error})") from None
        if tree.tag != "robot":
            raise InputError(self.urdf_path, "robot", f"the top element is <{tree.tag}>, not <robot>")
        links = [link.get("name") for link in tree.iter("link")]
        children = set()
        for joint in tree.iter("joint"):
            name = joint.get("name")
            kind = joint.get("type")
            if kind in ("floating", "planar"):
                raise InputError(self.urdf_path, f"joint {name}", f"type {kind!r} is not supported")
            child = joint.find("child")
            parent = joint.find("parent")
            if child is None or parent is None or not child.get("link") or not parent.get("link"):
                raise InputError(self.urdf_path, f"joint {name}", "needs <parent link=...> and <child link=...>")
            if child.get("link") not in links or parent.get("link") not in links:
                raise InputError(self.urdf_path, f"joint {name}", "names a link the URDF does not define")
            children.add(child.get("link"))
        roots = [link for link in links if link not in children]
        if len(roots) != 1:
            raise InputError(self.urdf_path, "links", f"expected one root link, found {roots}")
        return str(roots[0]), tree

    @staticmethod
    def _append_virtual_joint(tree: ET.Element, joint: VirtualJoint) -> None:
        ET.SubElement(tree, "link", name=joint.child)
        element = ET.SubElement(tree, "joint", name=joint.name, type=joint.type)
        ET.SubElement(element, "parent", link=joint.parent)
        ET.SubElement(element, "child", link=joint.child)
        _origin_element(element, joint.origin)
        ET.SubElement(element, "axis", xyz=" ".join(repr(float(x)) for x in joint.axis))
        ET.SubElement(
            element, "limit", lower=repr(joint.limits[0]), upper=repr(joint.limits[1]), effort="0", velocity="0"
        )

    def _reroot(self, tree: ET.Element, root: str) -> None:
        """Make F_o the floating link: a new root link with the old root fixed below it."""
        ET.SubElement(tree, "link", name=BASE_LINK)
        element = ET.SubElement(tree, "joint", name=f"{BASE_LINK}_to_{root}", type="fixed")
        ET.SubElement(element, "parent", link=BASE_LINK)
        ET.SubElement(element, "child", link=root)
        _origin_element(element, np.linalg.inv(self.base_frame))

    def _build(self, tree: ET.Element) -> pin.Model:
        try:
            return pin.buildModelFromXML(ET.tostring(tree, encoding="unicode"), pin.JointModelFreeFlyer())
        except (ValueError, RuntimeError) as error:
            raise InputError(self.urdf_path, "URDF", f"Pinocchio cannot read it ({error})") from None

    def _link_in_root(self, link: str, field: str) -> np.ndarray:
        """(4, 4) placement of a link in the root link frame; the link must be fixed to the root."""
        if not self.model.existBodyName(link):
            raise InputError(self.source, field, f"link {link!r} is not in {self.urdf_path.name}")
        frame = self.model.frames[self.model.getBodyId(link)]
        if frame.parentJoint != 1:
            raise InputError(self.source, field, f"link {link!r} must be the root link or fixed to it")
        return frame.placement.homogeneous

    def _index_joints(self) -> None:
        model = self.model
        names, kinds, idx_q, idx_v = [], [], [], []
        lower, upper = [], []
        for joint_id in range(2, model.njoints):
            joint = model.joints[joint_id]
            kind = joint.shortname()
            name = model.names[joint_id]
            if kind in _PRISMATIC:
                kinds.append("prismatic")
            elif kind in _REVOLUTE:
                kinds.append("revolute")
            elif kind in _CONTINUOUS:
                kinds.append("continuous")
            else:
                raise InputError(self.urdf_path, f"joint {name}", f"Pinocchio joint {kind} is not supported")
            names.append(name)
            idx_q.append(joint.idx_q)
            idx_v.append(joint.idx_v)
            if kinds[-1] == "continuous":
                lower.append(-math.inf)
                upper.append(math.inf)
            else:
                lower.append(float(model.lowerPositionLimit[joint.idx_q]))
                upper.append(float(model.upperPositionLimit[joint.idx_q]))
        #: Joint names in the model's order (the order of q[7:] and v[6:]).
        self.joint_names: tuple[str, ...] = tuple(names)
        #: ``prismatic``, ``revolute`` or ``continuous`` for each joint.
        self.joint_types: dict[str, str] = dict(zip(names, kinds))
        #: (lower, upper) of each joint [m] or [rad]; infinite for continuous joints.
        self.joint_limits: dict[str, tuple[float, float]] = {n: (lo, hi) for n, lo, hi in zip(names, lower, upper)}
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.nq = 7 + len(names)
        self.nv = model.nv
        self._idx_q = np.array(idx_q, dtype=int)
        self._continuous = np.array([k == "continuous" for k in kinds], dtype=bool)
        self._bounded_q = self._idx_q[~self._continuous]
        self._bounded_lower = self.lower[~self._continuous]
        self._bounded_upper = self.upper[~self._continuous]
        #: Index in the tangent vector of each joint's velocity.
        self.velocity_index: dict[str, int] = dict(zip(names, idx_v))

    def _index_markers(self) -> None:
        model = self.model
        joint_ids, local = [], []
        mask = np.zeros((len(self.markers), self.nv), dtype=bool)
        for i, marker in enumerate(self.markers):
            frame = model.frames[model.getBodyId(marker.link)]
            joint_ids.append(frame.parentJoint)
            local.append(frame.placement.act(marker.position))
            for support in model.supports[frame.parentJoint]:
                if support > 0:
                    joint = model.joints[support]
                    mask[i, joint.idx_v : joint.idx_v + joint.nv] = True
        #: Marker names in model order (the order of rows of every per-marker array).
        self.marker_names: tuple[str, ...] = tuple(m.name for m in self.markers)
        self.marker_index = {name: i for i, name in enumerate(self.marker_names)}
        #: (p, 6 + n) True where marker i moves with tangent component j.
        self.marker_support = mask
        self._support_rows = mask[:, None, :].astype(float)  # (p, 1, nv), to mask A in place
        self._marker_joint = np.array(joint_ids, dtype=int)
        self._marker_local = np.array(local)  # (p, 3) in the parent joint frame
        self._marker_joints_used = sorted(set(joint_ids))
        self._marker_group = np.array([self._marker_joints_used.index(j) for j in joint_ids], dtype=int)

    # -- configurations -----------------------------------------------------------------------------

    def default_guess(self) -> np.ndarray:
        """Base 1 m ahead of the camera on its axis, identity orientation, joints at 0 clipped to limits."""
        q = np.zeros(self.nq)
        q[2] = 1.0
        q[6] = 1.0
        q[7:] = np.clip(0.0, self.lower, self.upper)
        return q

    def at_base_origin(self, q: npt.ArrayLike | None = None) -> np.ndarray:
        """Configuration q (default: the initial guess) with F_o placed at F_c's origin, unrotated.

        Marker positions and normals computed there are the markers' coordinates in F_o.
        """
        q = self.initial_guess.copy() if q is None else np.array(q, dtype=float)
        q[:7] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        return q

    def check_configuration(self, q: npt.ArrayLike) -> np.ndarray:
        """Validate a user configuration (7 + n,), returned as float64 with a normalised quaternion.

        Raises:
            InputError: wrong size, non-finite values or a zero quaternion.
        """
        q = np.array(q, dtype=float).reshape(-1)
        if q.shape != (self.nq,):
            raise InputError("argument", "q", f"expected {self.nq} values (7 + {self.nq - 7} joints), got {q.size}")
        if not np.all(np.isfinite(q)):
            raise InputError("argument", "q", "contains non-finite values")
        norm = np.linalg.norm(q[3:7])
        if norm < 1e-9:
            raise InputError("argument", "q[3:7]", "the quaternion is zero")
        q[3:7] /= norm
        return q

    def pinocchio_from_configuration(self, q: npt.ArrayLike) -> np.ndarray:
        """Pinocchio configuration (model.nq,) from a user configuration (7 + n,)."""
        q = np.asarray(q, dtype=float)
        if self.model.nq == self.nq:
            return q.copy()
        q_pin = np.empty(self.model.nq)
        q_pin[:7] = q[:7]
        for value, idx, continuous in zip(q[7:], self._idx_q, self._continuous):
            if continuous:
                q_pin[idx : idx + 2] = (math.cos(value), math.sin(value))
            else:
                q_pin[idx] = value
        return q_pin

    def configuration_from_pinocchio(self, q_pin: npt.ArrayLike) -> np.ndarray:
        """User configuration (7 + n,) from a Pinocchio configuration (model.nq,)."""
        q_pin = np.asarray(q_pin, dtype=float)
        if self.model.nq == self.nq:
            return q_pin.copy()
        q = np.empty(self.nq)
        q[:7] = q_pin[:7]
        for k, (idx, continuous) in enumerate(zip(self._idx_q, self._continuous)):
            q[7 + k] = math.atan2(q_pin[idx + 1], q_pin[idx]) if continuous else q_pin[idx]
        return q

    def integrate(self, q: npt.ArrayLike, v: npt.ArrayLike) -> np.ndarray:
        """``q (+) v`` on the configuration manifold (Pinocchio's ``integrate``), user layout."""
        q_pin = pin.integrate(self.model, self.pinocchio_from_configuration(q), np.asarray(v, dtype=float))
        return self.configuration_from_pinocchio(q_pin)

    def difference(self, q0: npt.ArrayLike, q1: npt.ArrayLike) -> np.ndarray:
        """Tangent (6 + n,) ``v`` such that ``integrate(q0, v) == q1`` (Pinocchio's ``difference``)."""
        return pin.difference(self.model, self.pinocchio_from_configuration(q0), self.pinocchio_from_configuration(q1))

    def clip_to_limits(self, q: npt.ArrayLike) -> np.ndarray:
        """User configuration with every bounded joint clipped to its limits."""
        q = np.array(q, dtype=float)
        q[7:] = np.clip(q[7:], self.lower, self.upper)
        return q

    def _clip_pin(self, q_pin: np.ndarray) -> np.ndarray:
        q_pin[self._bounded_q] = np.clip(q_pin[self._bounded_q], self._bounded_lower, self._bounded_upper)
        return q_pin

    # -- kinematics ---------------------------------------------------------------------------------

    def _positions_pin(self, q_pin: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q_pin)
        return self._gather_positions()

    def _gather_positions(self) -> np.ndarray:
        """Marker centres in F_c (p, 3) from the joint placements of the last forward kinematics."""
        oMi = self.data.oMi
        placements = np.array([oMi[j].homogeneous for j in self._marker_joints_used])
        T = placements[self._marker_group]  # (p, 4, 4): placement of each marker's joint
        return np.einsum("pij,pj->pi", T[:, :3, :3], self._marker_local) + T[:, :3, 3]

    def _kinematics_pin(self, q_pin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marker centres (p, 3) in F_c and the (6, nv) Jacobian of every joint in F_c.

        computeJointJacobians runs the forward kinematics and returns every joint's motion subspace
        expressed in the world (= camera) frame at the world origin, so a point P of a body moves with
        ``dP = (J_lin - [P]x J_ang) v`` restricted to the joints that support it
        (:attr:`marker_support`).
        """
        J = pin.computeJointJacobians(self.model, self.data, q_pin)
        return self._gather_positions(), J

    def _jacobians_pin(self, q_pin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        positions, J = self._kinematics_pin(q_pin)
        J_lin = J[:3].T  # (nv, 3)
        J_ang = J[3:].T
        point_jacobians = J_lin[None] + np.cross(J_ang[None], positions[:, None, :])  # (p, nv, 3)
        point_jacobians *= self.marker_support[:, :, None]
        return positions, point_jacobians.transpose(0, 2, 1)

    def marker_positions(self, q: npt.ArrayLike) -> np.ndarray:
        """Marker centres in the camera frame F_c, shape (p, 3) [m], rows in :attr:`marker_names` order."""
        return self._positions_pin(self.pinocchio_from_configuration(q))

    def marker_normals(self, q: npt.ArrayLike) -> np.ndarray:
        """Marker unit normals in the camera frame F_c, shape (p, 3)."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, self.pinocchio_from_configuration(q))
        normals = np.empty((len(self.markers), 3))
        for i, marker in enumerate(self.markers):
            frame = model.frames[model.getBodyId(marker.link)]
            normals[i] = data.oMi[frame.parentJoint].rotation @ frame.placement.rotation @ marker.normal
        return normals

    def marker_jacobians(self, q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Marker centres and their Jacobians.

        Returns:
            positions: (p, 3) marker centres in F_c [m].
            jacobians: (p, 3, 6 + n) ``d P_i / d v``: the velocity of marker i in F_c for a tangent
                velocity v (base twist in F_o, then joint velocities), so that
                ``P_i(integrate(q, dv)) ~= P_i(q) + J_i dv``.
        """
        return self._jacobians_pin(self.pinocchio_from_configuration(q))

    def markers_on_link_of_root(self) -> tuple[str, ...]:
        """Names of the markers rigidly attached to the base (they move with no joint)."""
        return tuple(m for m, joint in zip(self.marker_names, self._marker_joint) if joint == 1)
