"""URDF files: read and checked, edited in XML (virtual joints, a new root for F_o), read by Pinocchio.

Every check names the file and the element at fault, so a bad URDF gives one line instead of a C++
parser's messages or a Pinocchio exception: links and joints named once, supported joint types, a
parent and a child per joint that exist and differ, one parent per link, one root and no cycle, finite
origins, non-zero axes (made unit in the XML, for Pinocchio), limits in order. Pinocchio's (urdfdom's)
own messages on stderr are captured into the error line.
"""

from __future__ import annotations

import math
import os
import tempfile
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
import pinocchio as pin

from .exceptions import InputError
from .rotations import matrix_from_rpy, rpy_from_matrix

#: Joint types vvstrack models (``floating`` and ``planar`` joints are refused: the base is the free-flyer).
SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")


def resolve_uri(uri: str, package_paths: Mapping[str, Path], source: str | Path) -> Path:
    """The file a URDF URI names: ``package://name/rest`` through ``package_paths``, ``file://`` or a path.

    ``package:///name/rest`` (a slash too many) is read as ``package://name/rest``, as Pinocchio reads it.

    Raises:
        InputError: the package is not in ``package_paths`` (naming ``source``).
    """
    if uri.startswith("file://"):
        return Path(uri[len("file://") :])
    if not uri.startswith("package://"):
        return Path(uri)
    # package:///name/rest (an empty authority, as Talos's published URDFs write it) names package "name"
    package, _, rest = uri[len("package://") :].lstrip("/").partition("/")
    if package not in package_paths:
        raise InputError(
            source,
            "package_paths",
            f"no folder for package {package!r} (needed by {uri}); known: {sorted(package_paths)}",
        )
    return Path(package_paths[package]) / rest


def _numbers(element: ET.Element, attribute: str, default: str, path: Path, where: str) -> np.ndarray:
    text = element.get(attribute, default)
    try:
        values = np.array([float(x) for x in text.split()])
    except ValueError:
        raise InputError(path, where, f"{attribute}={text!r} is not three numbers") from None
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise InputError(path, where, f"{attribute}={text!r} is not three finite numbers")
    return values


def unit_axis(xyz: np.ndarray) -> np.ndarray | None:
    """The unit vector along ``xyz``, None if it is zero or not finite.

    Scaled by its largest component first, so that no square overflows (``1e200``) or underflows
    (``1e-200``): Eigen's ``normalized()``, which Pinocchio applies to a URDF axis, makes the first zero
    and leaves the second unnormalised.
    """
    largest = float(np.max(np.abs(xyz)))
    if not (largest > 0.0 and math.isfinite(largest)):  # NaN fails both
        return None
    scaled = np.asarray(xyz, dtype=float) / largest
    return scaled / math.sqrt(float(scaled @ scaled))


def origin_placement(element: ET.Element, path: Path, where: str | None = None) -> np.ndarray:
    """(4, 4) placement given by an element's ``<origin xyz rpy>``.

    A joint's frame in its parent link, or a visual or collision geometry in its link; ``where`` names the
    element in errors.
    """
    placement = np.eye(4)
    origin = element.find("origin")
    if origin is not None:
        where = (where or f"joint {element.get('name')}") + ": origin"
        placement[:3, 3] = _numbers(origin, "xyz", "0 0 0", path, where)
        placement[:3, :3] = matrix_from_rpy(_numbers(origin, "rpy", "0 0 0", path, where))
    return placement


def _add_origin(element: ET.Element, placement: np.ndarray) -> None:
    ET.SubElement(
        element,
        "origin",
        xyz=" ".join(repr(float(x)) for x in placement[:3, 3]),
        rpy=" ".join(repr(float(x)) for x in rpy_from_matrix(placement[:3, :3])),
    )


@dataclass(frozen=True)
class Shape:
    """A link's geometry as the URDF gives it.

    Attributes:
        link: the link.
        placement: (4, 4) of the geometry in the link frame (its ``<origin>``).
        kind: ``mesh``, ``box``, ``cylinder`` or ``sphere``.
        size: mesh scale (3,), box size (3,), cylinder (radius, length) or sphere (radius,) [m].
        path: the mesh file (resolved), None for a primitive.
        visual: from ``<visual>`` (True) or ``<collision>``.
    """

    link: str
    placement: np.ndarray
    kind: str
    size: np.ndarray
    path: Path | None
    visual: bool


@dataclass
class Urdf:
    """A checked URDF as an XML tree, to be edited before Pinocchio reads it.

    Attributes:
        path: the file.
        tree: its ``<robot>`` element.
        name: the robot name (the file's stem if the URDF has none).
        root_link: the one link that no joint moves.
        parent_joint: link name -> the ``<joint>`` element whose child it is.
    """

    path: Path
    tree: ET.Element
    name: str
    root_link: str
    parent_joint: dict[str, ET.Element]

    @classmethod
    def read(cls, path: str | Path, source: str | Path) -> Urdf:
        """Read and check a URDF file; ``source`` is the file that names it (for a missing file).

        Raises:
            InputError: naming the URDF and what is wrong with it.
        """
        path = Path(path)
        if path.is_dir():
            raise InputError(source, "urdf", f"{path} is a folder, not a URDF file")
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise InputError(source, "urdf", f"{path} does not exist") from None
        except OSError as error:
            raise InputError(path, "file", f"cannot be read ({error.strerror or error})") from None
        try:
            tree = ET.fromstring(data)
        except ET.ParseError as error:
            raise InputError(path, "XML", f"not valid XML ({error})") from None
        if tree.tag != "robot":
            raise InputError(path, "robot", f"the top element is <{tree.tag}>, not <robot>")
        links: list[str] = []
        for link in tree.findall("link"):
            name = link.get("name")
            if not name:
                raise InputError(path, "link", "a <link> has no name")
            if name in links:
                raise InputError(path, f"link {name}", "is defined twice")
            links.append(name)
        if not links:
            raise InputError(path, "links", "the URDF has no <link>")
        parent_joint: dict[str, ET.Element] = {}
        joint_names: set[str] = set()
        for joint in tree.findall("joint"):
            cls._check_joint(joint, path, set(links), joint_names, parent_joint)
        roots = [link for link in links if link not in parent_joint]
        if len(roots) != 1:
            raise InputError(path, "links", f"expected one root link, found {roots} (a cycle, or separate trees)")
        unreachable = set(links) - cls._descendants(roots[0], parent_joint)
        if unreachable:
            raise InputError(path, "links", f"joints form a cycle through {sorted(unreachable)}")
        return cls(path, tree, str(tree.get("name") or path.stem), roots[0], parent_joint)

    @staticmethod
    def _check_joint(
        joint: ET.Element, path: Path, links: set[str], names: set[str], parent_joint: dict[str, ET.Element]
    ) -> None:
        name = joint.get("name")
        if not name:
            raise InputError(path, "joint", "a <joint> has no name")
        where = f"joint {name}"
        if name in names:
            raise InputError(path, where, "is defined twice")
        names.add(name)
        kind = joint.get("type")
        if kind not in SUPPORTED_JOINT_TYPES:
            raise InputError(
                path, where, f"type {kind!r} is not supported (use one of {', '.join(SUPPORTED_JOINT_TYPES)})"
            )
        child = joint.find("child")
        parent = joint.find("parent")
        if child is None or parent is None or not child.get("link") or not parent.get("link"):
            raise InputError(path, where, "needs <parent link=...> and <child link=...>")
        child_link, parent_link = str(child.get("link")), str(parent.get("link"))
        if child_link not in links or parent_link not in links:
            raise InputError(path, where, "names a link the URDF does not define")
        if child_link == parent_link:
            raise InputError(path, where, f"link {child_link!r} is its own parent")
        if child_link in parent_joint:
            other = parent_joint[child_link].get("name")
            raise InputError(path, where, f"link {child_link!r} already has the parent joint {other!r}")
        parent_joint[child_link] = joint
        origin_placement(joint, path)
        if kind == "fixed":
            return
        axis = joint.find("axis")  # URDF's default axis is x
        if axis is not None:
            xyz = _numbers(axis, "xyz", "1 0 0", path, f"{where}: axis")
            unit = unit_axis(xyz)
            if unit is None:
                raise InputError(path, f"{where}: axis", "is zero: a joint needs a direction")
            if not np.array_equal(unit, xyz):  # Eigen, in Pinocchio, makes a huge axis 0 and leaves a tiny one
                axis.set("xyz", " ".join(repr(float(x)) for x in unit))
        if kind in ("revolute", "prismatic"):
            limit = joint.find("limit")
            if limit is None:
                raise InputError(path, f"{where}: limit", f"a {kind} joint needs <limit lower=... upper=...>")
            bounds = []
            for key in ("lower", "upper"):
                text = limit.get(key, "0")
                try:
                    bounds.append(float(text))
                except ValueError:
                    raise InputError(path, f"{where}: limit", f"{key}={text!r} is not a number") from None
            if not all(math.isfinite(b) for b in bounds):
                raise InputError(path, f"{where}: limit", f"limits must be finite, got {bounds}")
            if bounds[0] > bounds[1]:
                raise InputError(path, f"{where}: limit", f"lower {bounds[0]} is above upper {bounds[1]}")

    @staticmethod
    def _descendants(root: str, parent_joint: Mapping[str, ET.Element]) -> set[str]:
        children: dict[str, list[str]] = {}
        for child, joint in parent_joint.items():
            parent = joint.find("parent")
            assert parent is not None
            children.setdefault(str(parent.get("link")), []).append(child)
        seen, stack = {root}, [root]
        while stack:
            for child in children.get(stack.pop(), []):
                if child not in seen:
                    seen.add(child)
                    stack.append(child)
        return seen

    # -- queries ------------------------------------------------------------------------------------

    @property
    def links(self) -> set[str]:
        """Names of every link."""
        return {str(link.get("name")) for link in self.tree.findall("link")}

    @property
    def joints(self) -> set[str]:
        """Names of every joint."""
        return {str(joint.get("name")) for joint in self.tree.findall("joint")}

    def mimics(self) -> dict[str, tuple[str, float, float]]:
        """The ``<mimic joint multiplier offset>`` of every joint: name -> (followed joint, multiplier, offset).

        Raises:
            InputError: a mimic names no joint, a fixed joint, another mimic joint or itself, or its numbers
                are not finite. A fixed joint's own ``<mimic>`` is ignored: it moves nothing (published
                reduced models fix their grippers and keep the tags).
        """
        joints = {str(joint.get("name")): joint for joint in self.tree.findall("joint")}
        mimics = {}
        for name, joint in joints.items():
            element = joint.find("mimic")
            if element is None or joint.get("type") == "fixed":  # a fixed joint's mimic moves nothing (Talos)
                continue
            where = f"joint {name}: mimic"
            followed = element.get("joint")
            if not followed or followed not in joints or followed == name:
                raise InputError(self.path, where, f"joint={followed!r} is not another joint of the URDF")
            if joints[followed].get("type") == "fixed":
                raise InputError(self.path, where, f"{followed!r} is a fixed joint: there is nothing to follow")
            numbers = []
            for key, default in (("multiplier", "1"), ("offset", "0")):
                try:
                    numbers.append(float(element.get(key, default)))
                except ValueError:
                    numbers.append(math.nan)
                if not math.isfinite(numbers[-1]):
                    raise InputError(self.path, where, f"{key}={element.get(key)!r} is not a finite number")
            mimics[name] = (followed, numbers[0], numbers[1])
        for name, (followed, _, _) in mimics.items():
            if followed in mimics:
                raise InputError(self.path, f"joint {name}: mimic", f"{followed!r} is itself a mimic joint")
        return mimics

    def fixed_placement_in_root(self, link: str) -> np.ndarray | None:
        """(4, 4) placement of ``link`` in the root link frame, or None if a moving joint is in between."""
        placement = np.eye(4)
        while link != self.root_link:
            joint = self.parent_joint[link]
            if joint.get("type") != "fixed":
                return None
            placement = origin_placement(joint, self.path) @ placement
            parent = joint.find("parent")
            assert parent is not None
            link = str(parent.get("link"))
        return placement

    def mesh_files(self, package_paths: Mapping[str, Path]) -> dict[str, Path]:
        """Visual mesh of each link that has one, ``package://`` resolved, relative paths from the URDF."""
        meshes: dict[str, Path] = {}
        for shape in self.shapes(package_paths):
            if shape.kind == "mesh" and shape.visual and shape.path is not None:
                meshes.setdefault(shape.link, shape.path)
        return meshes

    def shapes(self, package_paths: Mapping[str, Path]) -> tuple[Shape, ...]:
        """The surface of every link: its ``<visual>`` geometries, or its ``<collision>`` ones if it has none.

        Visual geometry is what the camera sees, so it is what hides a marker; collision geometry (often
        coarser) stands in for a link drawn by none.

        Raises:
            InputError: a geometry without a usable shape or with sizes that are not positive numbers.
        """
        shapes: list[Shape] = []
        for link in self.tree.findall("link"):
            name = str(link.get("name"))
            elements = link.findall("visual") or link.findall("collision")
            for k, element in enumerate(elements):
                where = f"link {name}: {element.tag}[{k}]"
                placement = origin_placement(element, self.path, where)
                geometry = element.find("geometry")
                shape = None if geometry is None else next(iter(geometry), None)
                if shape is None:
                    raise InputError(self.path, where, "has no <geometry> shape")
                visual = element.tag == "visual"
                if shape.tag == "mesh":
                    filename = shape.get("filename")
                    if not filename:
                        raise InputError(self.path, where + ": mesh", "has no filename")
                    path = resolve_uri(filename, package_paths, self.path)
                    if not filename.startswith(("package://", "file://")) and not path.is_absolute():
                        path = self.path.parent / path  # a plain relative path is relative to the URDF
                    scale = _numbers(shape, "scale", "1 1 1", self.path, where + ": mesh")
                    shapes.append(Shape(name, placement, "mesh", scale, path, visual))
                    continue
                sizes = {"box": ("size",), "cylinder": ("radius", "length"), "sphere": ("radius",)}.get(shape.tag)
                if sizes is None:  # not URDF (a <capsule> of some exporters): kept, and skipped by its reader
                    shapes.append(Shape(name, placement, shape.tag, np.zeros(0), None, visual))
                    continue
                if shape.tag == "box":
                    size = _numbers(shape, "size", "", self.path, where + ": box")
                else:
                    try:
                        size = np.array([float(shape.get(key, "")) for key in sizes])
                    except ValueError:
                        raise InputError(self.path, where, f"<{shape.tag}> needs numbers {', '.join(sizes)}") from None
                if not np.all(np.isfinite(size)) or not np.all(size > 0):
                    raise InputError(self.path, where, f"<{shape.tag}> sizes must be positive, got {size.tolist()}")
                shapes.append(Shape(name, placement, shape.tag, size, None, visual))
        return tuple(shapes)

    # -- edits --------------------------------------------------------------------------------------

    def add_joint(
        self, name: str, kind: str, parent: str, child: str, origin: np.ndarray, axis: np.ndarray, limits: tuple
    ) -> None:
        """Append a joint and its new child link (a virtual joint of the markers file)."""
        ET.SubElement(self.tree, "link", name=child)
        element = ET.SubElement(self.tree, "joint", name=name, type=kind)
        ET.SubElement(element, "parent", link=parent)
        ET.SubElement(element, "child", link=child)
        _add_origin(element, origin)
        ET.SubElement(element, "axis", xyz=" ".join(repr(float(x)) for x in axis))
        ET.SubElement(element, "limit", lower=repr(float(limits[0])), upper=repr(float(limits[1])), effort="0",
                      velocity="0")  # fmt: skip
        self.parent_joint[child] = element

    def add_root(self, link: str, old_root_in_new: np.ndarray) -> None:
        """Make ``link`` the new root, with the old root fixed below it at ``old_root_in_new`` (4, 4)."""
        ET.SubElement(self.tree, "link", name=link)
        element = ET.SubElement(self.tree, "joint", name=f"{link}_to_{self.root_link}", type="fixed")
        ET.SubElement(element, "parent", link=link)
        ET.SubElement(element, "child", link=self.root_link)
        _add_origin(element, old_root_in_new)
        self.parent_joint[self.root_link] = element
        self.root_link = link

    def to_xml(self) -> str:
        """The (edited) URDF as text."""
        return ET.tostring(self.tree, encoding="unicode")


@contextmanager
def captured_native_stderr() -> Iterator[list[str]]:
    """Capture what C and C++ code writes to file descriptor 2 (urdfdom's messages) into a list of lines.

    Python's own ``sys.stderr`` is untouched; the captured lines are yielded for an error message.
    """
    lines: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # no file descriptor 2 (an embedded interpreter): nothing to capture
        yield lines
        return
    with tempfile.TemporaryFile(mode="w+b") as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            lines.extend(
                line.strip() for line in capture.read().decode("utf-8", "replace").splitlines() if line.strip()
            )


def build_pinocchio_model(urdf: Urdf) -> pin.Model:
    """Pinocchio's model of the (edited) URDF with a free-flyer root joint.

    Raises:
        InputError: Pinocchio refuses it; its own message (and urdfdom's) in the line.
    """
    with captured_native_stderr() as chatter:
        try:
            model = pin.buildModelFromXML(urdf.to_xml(), pin.JointModelFreeFlyer())
            error = None
        except (ValueError, RuntimeError) as caught:
            model, error = None, caught
    if model is None:
        detail = "; ".join([str(error).strip(), *chatter][:3])
        raise InputError(urdf.path, "URDF", f"Pinocchio cannot read it ({detail})")
    return model
