"""The articulated object: a URDF read by Pinocchio with a free-flyer base, plus markers and virtual joints.

Configuration ``q`` (user layout, shape (7 + n,)): ``(x, y, z, qx, qy, qz, qw, joint values...)``, the pose
of the base frame F_o in the camera frame F_c followed by one value per joint, in the model's joint order
(:attr:`ArticulatedModel.joint_names`). It equals Pinocchio's layout except for continuous joints, which
Pinocchio stores as ``(cos, sin)`` and the user sees as one angle [rad].

Tangent ``v`` (shape (6 + n,)): Pinocchio's free-flyer twist ``(linear, angular)`` expressed in F_o, then
joint velocities. ``integrate(q, v)`` is Pinocchio's ``integrate``.

Because the free-flyer is the pose of F_o in F_c, Pinocchio's "world" frame is the camera frame here.
The markers file is read by :mod:`vvstrack.markers_file`, the URDF checked and edited by
:mod:`vvstrack.urdf`; this module owns the layout and the kinematics.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from . import _core
from ._fields import check_name
from .exceptions import InputError
from .geometry import Surfaces
from .markers_file import MAX_LENGTH_M, InitialGuess, Marker, VirtualJoint, read_markers_file
from .rotations import quaternion_xyzw_from_matrix
from .urdf import Urdf, build_pinocchio_model, resolve_uri, unit_axis

__all__ = ["BASE_LINK", "RESERVED_NAMES", "ArticulatedModel", "Marker", "VirtualJoint"]

#: Name given to the floating base link when the markers file declares a ``base_frame``.
BASE_LINK = "vvstrack_base"

#: Names the outputs use for other quantities (``State.standard_deviations``, the estimates file's
#: columns): a joint cannot take them, nor any name starting with ``std_``.
RESERVED_NAMES = frozenset(
    ("t", "status", "x", "y", "z", "qx", "qy", "qz", "qw", "rx", "ry", "rz", "error_px", "n_markers", "n_rejected")
)

#: The floating base's six tangent parameters in the outputs' names (translation, then rotation vector).
BASE_PARAMETERS = ("x", "y", "z", "rx", "ry", "rz")

_PRISMATIC = {"JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned"}
_REVOLUTE = {"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"}
_CONTINUOUS = {
    "JointModelRUBX",
    "JointModelRUBY",
    "JointModelRUBZ",
    "JointModelRevoluteUnboundedUnaligned",
}


class ArticulatedModel:
    """Kinematic model of an articulated object seen by a camera.

    Build it with :meth:`from_markers_file` (the usual way) or directly from a URDF and marker list. The
    URDF is read, checked and edited once (virtual joints added, re-rooted at F_o), and Pinocchio's model
    built once from the edited XML (:attr:`urdf_xml`).

    Args:
        urdf: path of the URDF file (or a ``package://`` URI).
        markers: the markers, at least one.
        base_frame: (4, 4) placement of the estimated base frame F_o in ``base_parent`` (default: the
            root link), or None to use the root link frame.
        base_parent: the link ``base_frame`` is given in; it must be the root link or fixed to it.
        virtual_joints: extra joints for unknown distances or angles.
        initial_guess: user-layout configuration (7 + n,) or the markers file's :class:`InitialGuess`;
            None for :meth:`default_guess`.
        package_paths: package name -> folder, to resolve ``package://`` URIs.
        source: the file to name in error messages (the markers file).
        locked_joints: joint name -> value it is kept at, never estimated (see :attr:`locked_joints`).
        ignored_joints: joints never estimated, kept at the initial guess (or the URDF's zero clipped to
            the limits): joints nobody needs, e.g. a hand's fingers that carry no ring.

    Raises:
        InputError: the URDF is missing or malformed, a link or joint name is unknown or reserved, a
            joint type is not supported, or a value is out of range.
    """

    def __init__(
        self,
        urdf: str | Path,
        markers: Sequence[Marker],
        *,
        base_frame: npt.ArrayLike | None = None,
        base_parent: str | None = None,
        virtual_joints: Sequence[VirtualJoint] = (),
        initial_guess: npt.ArrayLike | InitialGuess | None = None,
        package_paths: Mapping[str, str | Path] | None = None,
        source: str | Path | None = None,
        locked_joints: Mapping[str, float] | None = None,
        ignored_joints: Sequence[str] = (),
    ) -> None:
        self._arguments = {
            "urdf": urdf, "base_frame": base_frame, "base_parent": base_parent, "virtual_joints": virtual_joints,
            "initial_guess": initial_guess, "package_paths": package_paths, "source": source,
            "locked_joints": locked_joints, "ignored_joints": ignored_joints,
        }  # fmt: skip
        self.package_paths = {k: Path(v) for k, v in (package_paths or {}).items()}
        self.source = Path(source) if source is not None else Path(urdf)
        self.virtual_joints = tuple(virtual_joints)
        self.markers = tuple(markers)
        if not self.markers:
            raise InputError(self.source, "markers", "at least one marker is needed")
        for marker in self.markers:
            check_name(marker.name, self.source, "markers.name")
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            duplicate = next(n for n in names if names.count(n) > 1)
            raise InputError(self.source, "markers", f"marker name {duplicate!r} is used twice")

        document = Urdf.read(self.resolve_uri(str(urdf)), self.source)
        self.urdf_path = document.path
        self.robot_name = document.name
        #: The URDF's own root link (F_o is placed relative to it by :attr:`base_frame`).
        self.root_link = document.root_link
        self._document = document
        self._surfaces: Surfaces | None = None
        self._add_virtual_joints(document)
        for marker in self.markers:
            if marker.link not in document.links:
                raise InputError(
                    self.source,
                    f"markers.{marker.name}.link",
                    f"link {marker.link!r} is not in {self.urdf_path.name} (links: {sorted(document.links)})",
                )
        #: (4, 4) placement of F_o in the root link frame.
        self.base_frame = self._base_in_root(document, base_frame, base_parent)
        if base_frame is not None:
            document.add_root(BASE_LINK, np.linalg.inv(self.base_frame))
        #: The edited URDF that Pinocchio reads (virtual joints, F_o as the root link).
        self.urdf_xml = document.to_xml()
        document.mimics()  # checked (one line naming the joint) before urdfdom reads them
        self.model = build_pinocchio_model(document)
        self.data = self.model.createData()
        self._index_joints()
        self._index_markers()
        #: The joint tree handed to the compiled core (:mod:`vvstrack._core`), checked against
        #: Pinocchio by the tests.
        self.core = self._core_model()
        self._normals_in_joints: np.ndarray | None = None  # (p, 3) marker normals in their joints' frames
        if isinstance(initial_guess, InitialGuess):
            self.initial_guess = self._configuration_from_guess(initial_guess)
        elif initial_guess is None:
            self.initial_guess = self.default_guess()
        else:
            self.initial_guess = self.check_configuration(initial_guess)
        self._locked: dict[str, float] = {}
        for field, names in (("locked_joints", list(locked_joints or {})), ("ignored_joints", list(ignored_joints))):
            for name in names:
                verbs = ("be locked", "lock") if field == "locked_joints" else ("be left out", "leave out")
                self._refuse_mimic(f"{field}.{name}", name, "it cannot {} on its own: {} {{}} instead".format(*verbs))
                if name not in self.joint_names:
                    raise InputError(
                        self.source, f"{field}.{name}", f"no such joint (joints: {list(self.joint_names)})"
                    )
        for name, value in (locked_joints or {}).items():
            lower, upper = self.joint_limits[name]
            if not lower <= value <= upper:
                raise InputError(
                    self.source, f"locked_joints.{name}", f"{value} is outside the limits [{lower}, {upper}]"
                )
            self._locked[name] = float(value)
        for name in ignored_joints:
            self._locked[name] = float(self.initial_guess[7 + self.joint_names.index(name)])
        for name, value in self.locked_joints.items():
            self.initial_guess[7 + self.joint_names.index(name)] = value
        #: Joints no marker can ever observe (none in their subtree) and nobody locked: always unobserved.
        self.unobservable_joints: tuple[str, ...] = tuple(
            name
            for name in self.joint_names
            if name not in self.locked_joints and not self.marker_support[:, self.velocity_index[name]].any()
        )

    # -- construction -------------------------------------------------------------------------------

    @classmethod
    def from_markers_file(cls, path: str | Path) -> ArticulatedModel:
        """Read a markers file (DESIGN section 4) and the URDF it names.

        Raises:
            InputError: naming the markers file (or the URDF) and the field that is wrong.
        """
        spec = read_markers_file(path)
        return cls(
            spec.urdf,
            spec.markers,
            base_frame=spec.base_frame,
            base_parent=spec.base_parent,
            virtual_joints=spec.virtual_joints,
            initial_guess=spec.initial_guess,
            package_paths=spec.package_paths,
            source=spec.path,
            locked_joints=spec.locked_joints,
            ignored_joints=spec.ignored_joints,
        )

    def with_markers(self, markers: Sequence[Marker]) -> ArticulatedModel:
        """The same object with other markers (built anew: every per-marker table follows them)."""
        return ArticulatedModel(markers=tuple(markers), **self._arguments)

    def declared_exact(self) -> ArticulatedModel:
        """The same object with every marker's position declared exact (``position_std: 0``).

        For simulations whose rings are placed by this very model; a real object's rings are not.
        """
        return self.with_markers([dataclasses.replace(m, position_std=(0.0, 0.0, 0.0)) for m in self.markers])

    def _add_virtual_joints(self, document: Urdf) -> None:
        for joint in self.virtual_joints:
            field = f"virtual_joints.{joint.name}"
            links = document.links
            if joint.parent not in links:
                raise InputError(
                    self.source,
                    f"{field}.parent",
                    f"link {joint.parent!r} is not in {self.urdf_path.name} (links: {sorted(links)})",
                )
            if joint.child in links or joint.name in document.joints:
                taken = joint.child if joint.child in links else joint.name
                raise InputError(self.source, field, f"name {taken!r} already in the URDF")
            axis = unit_axis(np.asarray(joint.axis, dtype=float))
            if axis is None:  # zero, or a huge axis whose norm overflowed into a zero vector
                raise InputError(self.source, f"{field}.axis", "is zero or too large to normalise: write a unit vector")
            document.add_joint(joint.name, joint.type, joint.parent, joint.child, joint.origin, axis, joint.limits)

    def _base_in_root(self, document: Urdf, base_frame: npt.ArrayLike | None, base_parent: str | None) -> np.ndarray:
        if base_frame is None:
            return np.eye(4)
        placement = np.asarray(base_frame, dtype=float)
        if placement.shape != (4, 4) or not np.all(np.isfinite(placement)):
            raise InputError(self.source, "base_frame", "expected a finite 4 x 4 placement")
        if base_parent is None:
            return placement
        if base_parent not in document.links:
            raise InputError(self.source, "base_frame.parent", f"link {base_parent!r} is not in {self.urdf_path.name}")
        parent_in_root = document.fixed_placement_in_root(base_parent)
        if parent_in_root is None:
            raise InputError(
                self.source, "base_frame.parent", f"link {base_parent!r} must be the root link or fixed to it"
            )
        return parent_in_root @ placement

    def resolve_uri(self, uri: str) -> Path:
        """Resolve a ``package://name/rest`` URI with :attr:`package_paths`; other paths are returned as is.

        Raises:
            InputError: the package is not in ``package_paths``.
        """
        return resolve_uri(uri, self.package_paths, self.source)

    def mesh_files(self) -> dict[str, Path]:
        """Visual mesh of each link that has one, ``package://`` URIs and relative paths resolved."""
        return self._document.mesh_files(self.package_paths)

    @property
    def locked_joints(self) -> dict[str, float]:
        """Joints the model keeps at a value, never estimated: name -> value.

        The markers file's ``locked_joints`` and ``ignored_joints`` (at the initial guess) and its virtual
        joints with a ``value:`` (e.g. from ``vvstrack calibrate``). Every :class:`~vvstrack.Estimator` of
        the model keeps them there; they never make a frame ``degraded``.
        """
        virtual = {joint.name: joint.value for joint in self.virtual_joints if joint.value is not None}
        return {**virtual, **self._locked}

    @property
    def link_names(self) -> frozenset[str]:
        """Every link of the model (the URDF's, the virtual joints' children and F_o's own if added)."""
        return frozenset(self._document.links)

    @property
    def surfaces(self) -> Surfaces:
        """The links' surfaces from the URDF's geometry (read on first use, then kept), for visibility.

        Raises:
            InputError: a link's geometry is malformed (an unreadable mesh is skipped and listed instead).
        """
        if self._surfaces is None:
            self._surfaces = Surfaces.from_shapes(self._document.shapes(self.package_paths))
        return self._surfaces

    @property
    def base_in_root(self) -> pin.SE3:
        """Placement of F_o in the URDF's root link frame (:attr:`base_frame` as an SE3)."""
        return pin.SE3(self.base_frame[:3, :3].copy(), self.base_frame[:3, 3].copy())

    def _index_joints(self) -> None:
        """Joint names, types, limits and layouts.

        Pinocchio's model has every URDF joint, mimic joints included (``mimic=False``: Pinocchio 4.1
        couples a joint only to one of its ancestors, and a gripper's fingers mimic a sibling). The package's
        configuration (``q_pin``, the compiled core's layout) leaves the mimic joints out: Pinocchio's
        layout without them. :meth:`pinocchio_full` expands it for Pinocchio's own calls, and
        ``_extended_to_tangent`` maps Pinocchio's tangent back (a mimic joint moves the joint it follows,
        ``multiplier`` times).
        """
        model = self.model
        #: URDF mimic joints: name -> (the joint it follows, multiplier, offset). Not free parameters: their
        #: value is ``multiplier * value(followed) + offset`` (:meth:`mimic_values`), in every output.
        self.mimic_joints: dict[str, tuple[str, float, float]] = self._document.mimics()
        names, kinds, idx_q, idx_v, full_q, full_v = [], [], [], [], [], []
        lower, upper = [], []
        nq, nv = 7, 6
        for joint_id in range(2, model.njoints):
            joint = model.joints[joint_id]
            kind = joint.shortname()
            name = model.names[joint_id]
            if name in RESERVED_NAMES or name.startswith("std_"):
                raise InputError(
                    self.urdf_path if name not in {j.name for j in self.virtual_joints} else self.source,
                    f"joint {name}",
                    "the name is taken by an output column (t, status, x ... qw, rx, ry, rz, error_px, n_markers, "
                    "n_rejected, std_*): rename the joint",
                )
            if kind in _PRISMATIC:
                type_name = "prismatic"
            elif kind in _REVOLUTE:
                type_name = "revolute"
            elif kind in _CONTINUOUS:
                type_name = "continuous"
            else:
                raise InputError(self.urdf_path, f"joint {name}", f"Pinocchio joint {kind} is not supported")
            if name in self.mimic_joints:
                continue
            kinds.append(type_name)
            names.append(name)
            idx_q.append(nq)
            idx_v.append(nv)
            full_q.append(joint.idx_q)
            full_v.append(joint.idx_v)
            nq += joint.nq
            nv += joint.nv
            if type_name == "continuous":
                lower.append(-math.inf)
                upper.append(math.inf)
            else:
                lower.append(float(model.lowerPositionLimit[joint.idx_q]))
                upper.append(float(model.upperPositionLimit[joint.idx_q]))
        #: Joint names in the model's order (the order of q[7:] and v[6:]); mimic joints are not among them.
        self.joint_names: tuple[str, ...] = tuple(names)
        #: The name of each tangent column (v): the base's six (:data:`BASE_PARAMETERS`), then the joints.
        self.parameter_names: tuple[str, ...] = (*BASE_PARAMETERS, *names)
        #: ``prismatic``, ``revolute`` or ``continuous`` for each joint.
        self.joint_types: dict[str, str] = dict(zip(names, kinds))
        #: (lower, upper) of each joint [m] or [rad]; infinite for continuous joints.
        self.joint_limits: dict[str, tuple[float, float]] = {n: (lo, hi) for n, lo, hi in zip(names, lower, upper)}
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.nq = 7 + len(names)
        #: Size of ``q_pin``: Pinocchio's configuration without the mimic joints (the core's).
        self.nq_pin = nq
        self.nv = nv
        self._idx_q = np.array(idx_q, dtype=int)
        self._continuous = np.array([k == "continuous" for k in kinds], dtype=bool)
        #: Index in the tangent vector of each joint's velocity.
        self.velocity_index: dict[str, int] = dict(zip(names, idx_v))
        self._extended_to_tangent: np.ndarray | None = None
        if self.mimic_joints:
            for name, (driver, _, _) in self.mimic_joints.items():
                if driver not in self.joint_types or self.joint_types[driver] == "continuous":
                    raise InputError(self.urdf_path, f"joint {name}: mimic", f"{driver!r} is not a revolute or "
                                     "prismatic joint of the model (a mimic joint follows one)")  # fmt: skip
            own_q = [np.arange(f, f + n) for f, n in zip(full_q, [2 if c else 1 for c in self._continuous])]
            self._full_q_index = np.concatenate([np.arange(7), *own_q]) if own_q else np.arange(7)
            E = np.zeros((model.nv, nv))
            E[:6, :6] = np.eye(6)
            for k, column in enumerate(full_v):
                E[column, idx_v[k]] = 1.0
            self._mimic_full: list[tuple[int, int, float, float]] = []  # (full q index, q_pin index of driver, s, o)
            for name, (driver, scaling, offset) in self.mimic_joints.items():
                joint = model.joints[model.getJointId(name)]
                E[joint.idx_v, self.velocity_index[driver]] = scaling
                self._mimic_full.append((joint.idx_q, int(self._idx_q[names.index(driver)]), scaling, offset))
            self._extended_to_tangent = E

    def pinocchio_full(self, q_pin: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (``model.nq``) from ``q_pin``: the mimic joints filled in."""
        if self._extended_to_tangent is None:
            return q_pin
        full = pin.neutral(self.model)
        full[self._full_q_index] = q_pin
        for index, driver, scaling, offset in self._mimic_full:
            full[index] = scaling * q_pin[driver] + offset
        return full

    def _index_markers(self) -> None:
        model = self.model
        joint_ids, local = [], []
        mask = np.zeros((len(self.markers), self.nv), dtype=bool)
        full = np.zeros((len(self.markers), model.nv), dtype=bool)  # in Pinocchio's tangent (mimic joints in)
        for i, marker in enumerate(self.markers):
            frame = model.frames[model.getBodyId(marker.link)]
            joint_ids.append(frame.parentJoint)
            local.append(frame.placement.act(marker.position))
            for support in model.supports[frame.parentJoint]:
                if support > 0:
                    joint = model.joints[support]
                    full[i, joint.idx_v : joint.idx_v + joint.nv] = True
                if support > 1:
                    column = self.velocity_index[self._free(model.names[support])]
                    mask[i, column : column + 1] = True
                elif support == 1:
                    mask[i, :6] = True
        self._full_support = full
        #: Marker names in model order (the order of rows of every per-marker array).
        self.marker_names: tuple[str, ...] = tuple(m.name for m in self.markers)
        self.marker_index = {name: i for i, name in enumerate(self.marker_names)}
        #: (p, 6 + n) True where marker i moves with tangent component j.
        self.marker_support = mask
        self._marker_joint = np.array(joint_ids, dtype=int)
        #: Names of the markers rigidly attached to the base (they move with no joint).
        self.base_marker_names: tuple[str, ...] = tuple(
            m for m, joint in zip(self.marker_names, self._marker_joint) if joint == 1
        )
        self._marker_local = np.array(local)  # (p, 3) in the parent joint frame
        self._marker_joints_used = sorted(set(joint_ids))
        self._marker_group = np.array([self._marker_joints_used.index(j) for j in joint_ids], dtype=int)
        self._marker_frames = [model.frames[model.getBodyId(m.link)] for m in self.markers]
        #: Per marker, the joints that move it, root first (empty for the base markers).
        self.marker_chains: tuple[tuple[str, ...], ...] = tuple(
            tuple(dict.fromkeys(self._free(model.names[j]) for j in model.supports[joint] if j >= 2))
            for joint in joint_ids
        )

    def link_chain(self, link: str) -> tuple[str, ...]:
        """The joints that move a link, root first (as :attr:`marker_chains` for a marker on it)."""
        joint = self.model.frames[self.model.getBodyId(link)].parentJoint
        return tuple(dict.fromkeys(self._free(self.model.names[j]) for j in self.model.supports[joint] if j >= 2))

    def _free(self, name: str) -> str:
        """The free joint that moves a joint: itself, or the one a mimic joint follows."""
        return self.mimic_joints[name][0] if name in self.mimic_joints else name

    def _refuse_mimic(self, field: str, name: str, consequence: str) -> None:
        """One line for a mimic joint named where only a free joint can be: it follows another joint.

        Raises:
            InputError: ``name`` is a mimic joint: naming the markers file, ``field``, the joint it follows
                and ``consequence`` (its ``{}`` filled with that joint's name).
        """
        if name in self.mimic_joints:
            driver, scaling, offset = self.mimic_joints[name]
            coupling = f"{scaling:g} * {driver}" + (f" {'+-'[offset < 0]} {abs(offset):g}" if offset else "")
            problem = f"{name} is a mimic joint that follows {driver} ({name} = {coupling}); {consequence}"
            raise InputError(self.source, field, problem.format(driver))

    def mimic_values(self, q: npt.ArrayLike) -> dict[str, float]:
        """The mimic joints' values at user configuration q: ``multiplier * followed + offset``."""
        q = np.asarray(q, dtype=float)
        return {
            name: scaling * float(q[7 + self.joint_names.index(driver)]) + offset
            for name, (driver, scaling, offset) in self.mimic_joints.items()
        }

    def _core_model(self) -> _core.Model:
        """The compiled core's joint tree: Pinocchio's joint placements, axes and limits, and the markers.

        Each joint's axis is read from its motion subspace in its own frame (angular part for a
        revolute or continuous joint, linear for a prismatic one), whatever joint class Pinocchio chose.
        """
        model = self.model
        data = model.createData()
        pin.computeJointJacobians(model, data, pin.neutral(model))
        names = [model.names[joint_id] for joint_id in range(2, model.njoints)]  # mimic joints included
        rotations, translations, axes, parents, kinds = [], [], [], [], []
        mimic, scaling, offset, lower, upper = [], [], [], [], []
        for joint_id, name in enumerate(names, start=2):
            placement = model.jointPlacements[joint_id]
            rotations.append(placement.rotation)
            translations.append(placement.translation)
            parents.append(model.parents[joint_id] - 2)  # the free flyer (id 1) is the core's base, -1
            kind = model.joints[joint_id].shortname()
            kinds.append("prismatic" if kind in _PRISMATIC else "continuous" if kind in _CONTINUOUS else "revolute")
            subspace = pin.getJointJacobian(model, data, joint_id, pin.LOCAL)[:, model.joints[joint_id].idx_v]
            axes.append(subspace[:3] if kinds[-1] == "prismatic" else subspace[3:])
            driver, factor, shift = self.mimic_joints.get(name, (None, 1.0, 0.0))
            mimic.append(-1 if driver is None else names.index(driver))
            scaling.append(factor)
            offset.append(shift)
            lower.append(-math.inf if driver is not None else self.joint_limits[name][0])
            upper.append(math.inf if driver is not None else self.joint_limits[name][1])
        n = len(names)
        return _core.Model(
            names,
            np.array(parents, dtype=np.int32),
            np.vstack(rotations) if n else np.zeros((0, 3)),
            np.array(translations).reshape(n, 3),
            kinds,
            np.array(axes, dtype=float).reshape(n, 3),
            np.array(lower, dtype=float),
            np.array(upper, dtype=float),
            (self._marker_joint - 2).astype(np.int32),
            self._marker_local,
            np.array(mimic if self.mimic_joints else [], dtype=np.int32),
            np.array(scaling if self.mimic_joints else [], dtype=float),
            np.array(offset if self.mimic_joints else [], dtype=float),
            self._marker_covariances(),
        )

    def _marker_covariances(self) -> np.ndarray:
        """(3p, 3) each marker position's covariance in its joint's frame [m^2] (from the link frame's ``std``)."""
        blocks = []
        for marker, frame in zip(self.markers, self._marker_frames):
            R = frame.placement.rotation  # link axes in the joint frame
            blocks.append(R @ np.diag(np.square(marker.std)) @ R.T)
        return np.vstack(blocks)

    def _configuration_from_guess(self, guess: InitialGuess) -> np.ndarray:
        q = self.default_guess()
        if guess.position is not None:
            q[:3] = guess.position
        if guess.quaternion_xyzw is not None:
            q[3:7] = guess.quaternion_xyzw
        for name, value in guess.joints.items():
            field = f"initial_guess.joints.{name}"
            self._refuse_mimic(field, name, "a value of its own would be ignored: give {} one instead")
            if name not in self.joint_names:
                raise InputError(self.source, field, f"no such joint (joints: {list(self.joint_names)})")
            lower, upper = self.joint_limits[name]
            if not lower <= value <= upper:
                raise InputError(self.source, field, f"{value} is outside the limits [{lower}, {upper}]")
            if not abs(value) <= MAX_LENGTH_M:
                raise InputError(self.source, field, f"{value} is not a plausible joint value")
            q[7 + self.joint_names.index(name)] = value
        return q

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
        if np.abs(q[:3]).max() > MAX_LENGTH_M or (q.size > 7 and np.abs(q[7:]).max() > MAX_LENGTH_M):
            raise InputError("argument", "q", f"values beyond {MAX_LENGTH_M:g} m are not a plausible configuration")
        norm = np.linalg.norm(q[3:7])
        if norm < 1e-9:
            raise InputError("argument", "q[3:7]", "the quaternion is zero")
        q[3:7] /= norm
        return q

    def pinocchio_from_configuration(self, q: npt.ArrayLike) -> np.ndarray:
        """Pinocchio configuration ``q_pin`` (:attr:`nq_pin`,) from a user configuration (7 + n,).

        Continuous joints become (cos, sin); mimic joints are not in it (:meth:`pinocchio_full` adds them).
        """
        q = np.asarray(q, dtype=float)
        if self.nq_pin == self.nq:
            return q.copy()
        q_pin = np.empty(self.nq_pin)
        q_pin[:7] = q[:7]
        for value, idx, continuous in zip(q[7:], self._idx_q, self._continuous):
            if continuous:
                q_pin[idx : idx + 2] = (math.cos(value), math.sin(value))
            else:
                q_pin[idx] = value
        return q_pin

    def marker_loci(
        self, q_pin: np.ndarray, columns: Sequence[int], samples: np.ndarray, markers: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres and unit normals (S, g, 3) in F_c of ``markers`` at q_pin with joints set to samples.

        ``columns`` are joints' columns of the user configuration, ``samples`` (S, c) their values; one call
        to the compiled core for all samples.
        """
        if self._normals_in_joints is None:
            self._normals_in_joints = np.array(
                [frame.placement.rotation @ marker.normal for frame, marker in zip(self._marker_frames, self.markers)]
            ).reshape(-1, 3)
        samples = np.asarray(samples, dtype=float).reshape(len(samples), -1)
        pin_columns, values = self.pinocchio_samples(columns, samples)
        rows = np.asarray(markers, dtype=np.int32)
        positions, normals = self.core.marker_loci(
            np.asarray(q_pin, dtype=float), pin_columns, values, rows, self._normals_in_joints[rows]
        )
        return positions.reshape(len(samples), len(rows), 3), normals.reshape(len(samples), len(rows), 3)

    def pinocchio_samples(self, columns: Sequence[int], samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Pinocchio columns and values (S, c') of user joint ``columns`` set to ``samples`` (S, c).

        A continuous joint's value becomes its (cos, sin).
        """
        pin_columns, values = [], []
        for k, column in enumerate(columns):
            joint = column - 7
            if joint < 0:
                raise ValueError("pinocchio_samples: columns must be joints (7 and beyond)")
            idx = int(self._idx_q[joint])
            if self._continuous[joint]:
                pin_columns += [idx, idx + 1]
                values += [np.cos(samples[:, k]), np.sin(samples[:, k])]
            else:
                pin_columns.append(idx)
                values.append(samples[:, k])
        stacked = np.column_stack(values) if values else np.zeros((len(samples), 0))
        return np.array(pin_columns, dtype=np.int32), stacked

    def configuration_from_pinocchio(self, q_pin: npt.ArrayLike) -> np.ndarray:
        """User configuration (7 + n,) from a Pinocchio configuration ``q_pin`` (:attr:`nq_pin`,)."""
        q_pin = np.asarray(q_pin, dtype=float)
        if self.nq_pin == self.nq:
            return q_pin.copy()
        q = np.empty(self.nq)
        q[:7] = q_pin[:7]
        for k, (idx, continuous) in enumerate(zip(self._idx_q, self._continuous)):
            q[7 + k] = math.atan2(q_pin[idx + 1], q_pin[idx]) if continuous else q_pin[idx]
        return q

    def integrate(self, q: npt.ArrayLike, v: npt.ArrayLike) -> np.ndarray:
        """``q (+) v`` on the configuration manifold (Pinocchio's ``integrate``), user layout."""
        return self.configuration_from_pinocchio(self.integrate_pinocchio(self.pinocchio_from_configuration(q), v))

    def integrate_pinocchio(self, q_pin: np.ndarray, v: npt.ArrayLike) -> np.ndarray:
        """``q_pin (+) v`` in Pinocchio's layout (Pinocchio's ``integrate``; with mimic joints, the core's)."""
        v = np.asarray(v, dtype=float)
        if self._extended_to_tangent is None:
            return pin.integrate(self.model, q_pin, v)
        return self.core.integrate(np.asarray(q_pin, dtype=float), v)

    def difference_pinocchio(self, q0_pin: np.ndarray, q1_pin: np.ndarray) -> np.ndarray:
        """Tangent v with ``integrate_pinocchio(q0_pin, v) == q1_pin`` (Pinocchio's ``difference``)."""
        if self._extended_to_tangent is None:
            return pin.difference(self.model, q0_pin, q1_pin)
        return self.core.difference(np.asarray(q0_pin, dtype=float), np.asarray(q1_pin, dtype=float))

    def difference(self, q0: npt.ArrayLike, q1: npt.ArrayLike) -> np.ndarray:
        """Tangent (6 + n,) ``v`` such that ``integrate(q0, v) == q1`` (Pinocchio's ``difference``)."""
        return self.difference_pinocchio(self.pinocchio_from_configuration(q0), self.pinocchio_from_configuration(q1))

    def clip_to_limits(self, q: npt.ArrayLike) -> np.ndarray:
        """User configuration with every bounded joint clipped to its limits."""
        q = np.array(q, dtype=float)
        q[7:] = np.clip(q[7:], self.lower, self.upper)
        return q

    def clip_pinocchio(self, q_pin: np.ndarray) -> np.ndarray:
        """Clip the bounded joints of a Pinocchio configuration to their limits, in place; returns it."""
        q_pin[:] = self.core.clip(q_pin)
        return q_pin

    def configuration_from_pose(
        self, rotation: npt.ArrayLike, position: npt.ArrayLike, joints: npt.ArrayLike | None = None
    ) -> np.ndarray:
        """User configuration (7 + n,) with F_o at ``rotation`` (3, 3) and ``position`` (3,) [m] in F_c.

        Joints (n,) are taken from ``joints``, or from the initial guess.
        """
        q = self.initial_guess.copy()
        q[:3] = np.asarray(position, dtype=float).reshape(3)
        q[3:7] = quaternion_xyzw_from_matrix(rotation)
        if joints is not None:
            q[7:] = np.asarray(joints, dtype=float).reshape(-1)
        return q

    # -- kinematics ---------------------------------------------------------------------------------

    def marker_positions_pinocchio(self, q_pin: np.ndarray) -> np.ndarray:
        """Marker centres (p, 3) in F_c [m] at a Pinocchio configuration (model.nq,), by Pinocchio."""
        pin.forwardKinematics(self.model, self.data, self.pinocchio_full(q_pin))
        return self._gather_positions()

    def _gather_positions(self) -> np.ndarray:
        """Marker centres in F_c (p, 3) from the joint placements of the last forward kinematics."""
        oMi = self.data.oMi
        placements = np.array([oMi[j].homogeneous for j in self._marker_joints_used])
        T = placements[self._marker_group]  # (p, 4, 4): placement of each marker's joint
        return np.einsum("pij,pj->pi", T[:, :3, :3], self._marker_local) + T[:, :3, 3]

    def compute_marker_kinematics(self, q_pin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marker centres (p, 3) in F_c and Pinocchio's (6, model.nv) joint Jacobians in F_c, at ``q_pin``.

        computeJointJacobians runs the forward kinematics and returns every joint's motion subspace
        expressed in the world (= camera) frame at the world origin, so a point P of a body moves with
        ``dP = (J_lin - [P]x J_ang) v`` restricted to the joints that support it (:meth:`point_jacobians`).
        """
        J = pin.computeJointJacobians(self.model, self.data, self.pinocchio_full(q_pin))
        return self._gather_positions(), J

    def point_jacobians(self, J: np.ndarray, rows: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``d P / d v`` (m, 3, nv) of points ``points`` (m, 3) in F_c fixed to the links of markers ``rows``.

        ``J`` is :meth:`compute_marker_kinematics`'s; each point moves with the joints that support its
        marker, and a mimic joint's motion is folded into the joint it follows, ``multiplier`` times.
        """
        J_lin, J_ang = J[:3].T, J[3:].T  # (model.nv, 3)
        point = (J_lin[None] + np.cross(J_ang[None], points[:, None, :])) * self._full_support[rows][:, :, None]
        if self._extended_to_tangent is not None:
            point = np.einsum("mfc,fv->mvc", point, self._extended_to_tangent)
        return point.transpose(0, 2, 1)

    def _jacobians_pin(self, q_pin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        positions, J = self.compute_marker_kinematics(q_pin)
        return positions, self.point_jacobians(J, np.arange(len(self.markers)), positions)

    def marker_positions(self, q: npt.ArrayLike) -> np.ndarray:
        """Marker centres in the camera frame F_c, shape (p, 3) [m], rows in :attr:`marker_names` order (the core)."""
        return self.core.marker_positions(self.pinocchio_from_configuration(q))

    def marker_normals(self, q: npt.ArrayLike) -> np.ndarray:
        """Marker unit normals in the camera frame F_c, shape (p, 3)."""
        return self.marker_poses(self.pinocchio_from_configuration(q))[1]

    def marker_poses(self, q_pin: np.ndarray, markers: Sequence[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Centres and unit normals (g, 3) in F_c of ``markers`` (default: all) at Pinocchio configuration q_pin."""
        rows = np.arange(len(self.markers)) if markers is None else markers
        positions, normals = self.marker_loci(q_pin, [], np.zeros((1, 0)), rows)
        return positions[0], normals[0]

    def marker_link_rotations(self, q: npt.ArrayLike) -> np.ndarray:
        """(p, 3, 3) rotation of each marker's link frame in the camera frame F_c at user configuration q."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, self.pinocchio_full(self.pinocchio_from_configuration(q)))
        return np.array(
            [data.oMi[frame.parentJoint].rotation @ frame.placement.rotation for frame in self._marker_frames]
        )

    def marker_jacobians(self, q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Marker centres and their Jacobians.

        Returns:
            positions: (p, 3) marker centres in F_c [m].
            jacobians: (p, 3, 6 + n) ``d P_i / d v``: the velocity of marker i in F_c for a tangent
                velocity v (base twist in F_o, then joint velocities), so that
                ``P_i(integrate(q, dv)) ~= P_i(q) + J_i dv``.
        """
        return self._jacobians_pin(self.pinocchio_from_configuration(q))
