"""The demo's world in MuJoCo: the object from its URDF, its rings, a swaying head camera, a robot hand.

The object is read from its URDF by MuJoCo's own importer (meshes kept: ``discardvisual="false"``,
``fusestatic="false"``), standing on a table; each marker becomes a real ring (black ring, white
centre, on a white pad) on its link; markers on virtual links are placed at the physical value of the
virtual joint. The drawer joint gets damping, dry friction and its URDF limits. A hand (a kinematic
mocap body driven by the controller) holds the drawer handle between two fingers with a few
millimetres of play (the backlash), through soft contacts (the compliant grasp); its forearm passes in
front of a drawer ring at times. The camera has the given intrinsics (MuJoCo's principal pixel
``((W - 1) / 2 - cx, (H - 1) / 2 - cy)`` reproduces OpenCV's (cx, cy)) and sits on a head that sways by
millimetres and tenths of a degree like a standing humanoid's.

Rendering uses MuJoCo's OpenGL renderer; set ``MUJOCO_GL=egl`` (or ``osmesa``) for software rendering
without a display. :func:`ensure_gl` picks one.
"""

from __future__ import annotations

import ctypes.util
import os
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from ..camera import Camera
from ..exceptions import VvstrackError
from ..model import ArticulatedModel
from ..rotations import (
    matrix_from_quaternion_xyzw,
    matrix_from_rotation_vector,
    quaternion_wxyz_from_xyzw,
    quaternion_xyzw_from_matrix,
    quaternion_xyzw_from_wxyz,
)
from .sensor import SensorModel


def ensure_gl() -> str:
    """Choose a headless OpenGL backend for MuJoCo (EGL, else OSMesa) unless MUJOCO_GL is set.

    Raises:
        VvstrackError: neither library is installed (with the Debian packages to install).
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    raise VvstrackError(
        "rendering needs software OpenGL: install the Debian packages libegl1 libegl-mesa0 libgl1-mesa-dri "
        "(or libosmesa6), or run 'vvstrack demo --no-render'"
    )


@dataclass(frozen=True)
class Hand:
    """Where the hand grasps: the handle on the drawer link and the play of the grasp.

    Attributes:
        link: the moving link the handle is fixed to (the caller's object decides).
        handle_xyz: (3,) centre of the handle bar in that link [m].
        axis: (3,) the motion axis of the link's joint in that link (the bar lies across it).
        backlash: play between the fingers and the bar along the axis, each side [m].
    """

    link: str
    handle_xyz: tuple[float, float, float]
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    backlash: float = 0.002


def _quaternion_wxyz(R: np.ndarray) -> str:
    """MJCF text ``"w x y z"`` of a rotation matrix."""
    return " ".join(repr(float(v)) for v in quaternion_wxyz_from_xyzw(quaternion_xyzw_from_matrix(R)))


def _vector(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def camera_attributes(camera: Camera) -> dict[str, str]:
    """MJCF attributes of a camera with these intrinsics (no distortion: MuJoCo renders pinhole images).

    MuJoCo's principal pixel is the offset of the principal point from the image centre, with the
    centre of the top-left pixel at (0, 0) as in OpenCV: ``((W - 1) / 2 - cx, (H - 1) / 2 - cy)``.
    """
    pixel = 5e-6  # any sensor size: with focalpixel and resolution only the ratio matters
    return {
        "resolution": f"{camera.width} {camera.height}",
        "focalpixel": f"{camera.fx!r} {camera.fy!r}",
        "principalpixel": f"{(camera.width - 1) / 2 - camera.cx!r} {(camera.height - 1) / 2 - camera.cy!r}",
        "sensorsize": f"{camera.width * pixel!r} {camera.height * pixel!r}",
    }


# MuJoCo cameras look along -z with y up; the optical frame looks along +z with y down
_OPTICAL_FROM_MUJOCO = np.diag([1.0, -1.0, -1.0])


def _urdf_as_mjcf(model: ArticulatedModel) -> str:
    """The object's URDF with absolute mesh paths and MuJoCo's compiler options, compiled and saved as MJCF."""
    import mujoco

    tree = ET.parse(model.urdf_path)
    root = tree.getroot()
    for mesh in root.iter("mesh"):
        path = model.resolve_uri(str(mesh.get("filename")))
        if not path.is_absolute():
            path = model.urdf_path.parent / path
        mesh.set("filename", str(path.resolve()))
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(extension, "compiler", discardvisual="false", fusestatic="false", strippath="false")
    compiled = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "object.xml"
        mujoco.mj_saveLastXML(str(path), compiled)
        return path.read_text()


def _add_look(root: ET.Element, camera: Camera) -> None:
    """Render options for the camera's image size, a headlight, and the scene's materials."""
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth=str(camera.width), offheight=str(camera.height))
    ET.SubElement(visual, "quality", offsamples="8", numslices="96")
    ET.SubElement(visual, "headlight", ambient="0.45 0.45 0.45", diffuse="0.35 0.35 0.35", specular="0 0 0")
    ET.SubElement(visual, "map", znear="0.01", zfar="20")
    asset = root.find("asset")
    if asset is None:
        asset = ET.SubElement(root, "asset")
    ET.SubElement(asset, "texture", name="floor", type="2d", builtin="checker", rgb1="0.35 0.33 0.3",
                  rgb2="0.45 0.43 0.4", width="256", height="256")  # fmt: skip
    ET.SubElement(asset, "material", name="floor", texture="floor", texrepeat="8 8")
    ET.SubElement(asset, "material", name="white", rgba="0.93 0.93 0.93 1", specular="0", shininess="0")
    ET.SubElement(asset, "material", name="black", rgba="0.04 0.04 0.04 1", specular="0", shininess="0")
    ET.SubElement(asset, "material", name="skin", rgba="0.25 0.27 0.3 1", specular="0.1")


def _add_rings(bodies: dict[str | None, ET.Element], model: ArticulatedModel, placement: Callable) -> None:
    """Each marker as a real ring on its link: a white pad, the black ring, the white centre (thin discs).

    ``placement(link, position, normal)`` gives the URDF link and the centre and normal there (a marker
    on a virtual link is placed on its physical parent).
    """
    for marker in model.markers:
        link, position, normal = placement(marker.link, marker.position, marker.normal)
        body = bodies[link]
        normal = normal / np.linalg.norm(normal)
        radius = 0.5 * marker.outer_diameter
        # three discs 50 um apart, the top face of the white centre exactly at the marker's point
        for k, (size, material) in enumerate(
            ((1.5 * radius, "white"), (radius, "black"), (0.5 * marker.inner_diameter, "white"))
        ):
            ET.SubElement(
                body,
                "geom",
                name=f"vvstrack_{marker.name}_{k}",
                type="cylinder",
                size=f"{size!r} 0.00002",
                pos=_vector(position - normal * (0.00002 + 0.00005 * (2 - k))),
                zaxis=_vector(normal),
                material=material,
                contype="0",
                conaffinity="0",
            )


def _add_head(world: ET.Element, T_w_c: pin.SE3, camera: Camera) -> None:
    """The camera on a mocap body (its optical frame at ``T_w_c``) and a light above it."""
    R_mj = T_w_c.rotation @ _OPTICAL_FROM_MUJOCO
    head = ET.SubElement(world, "body", name="vvstrack_head", mocap="true",
                         pos=_vector(T_w_c.translation), quat=_quaternion_wxyz(R_mj))  # fmt: skip
    ET.SubElement(head, "camera", name="vvstrack_camera", **camera_attributes(camera))
    ET.SubElement(world, "light", pos=_vector(T_w_c.translation + [0.0, 0.0, 1.0]), dir="0 0 -1",
                  diffuse="0.5 0.5 0.5", specular="0 0 0", castshadow="false")  # fmt: skip


def _renderer(mj: object, camera: Camera) -> object:
    """MuJoCo's offscreen renderer at the camera's size, or one line saying why OpenGL is missing."""
    import mujoco

    try:
        return mujoco.Renderer(mj, camera.height, camera.width)
    except Exception as error:  # no usable OpenGL context (driver, display, library)
        backend = os.environ.get("MUJOCO_GL", "default")
        raise VvstrackError(
            f"MuJoCo cannot render with MUJOCO_GL={backend} ({error}); try MUJOCO_GL=osmesa "
            "with libosmesa6, or 'vvstrack demo --no-render'"
        ) from None


class _RenderedScene:
    """What both scenes share: MuJoCo's model and data, the camera, its offscreen renderer."""

    mj: Any
    data: Any
    renderer: Any
    _camera_id: int
    _mujoco: Any
    camera: Camera

    def render(self) -> np.ndarray:
        """The camera image (H, W, 3), BGR uint8 as OpenCV expects."""
        if self.renderer is None:
            raise VvstrackError("this scene was built without a renderer")
        self.renderer.update_scene(self.data, camera=self._camera_id)
        return np.ascontiguousarray(self.renderer.render()[:, :, ::-1])

    def image_points(self, margin_px: float = 50.0) -> np.ndarray:
        """(8 g, 2) the corners of every geom's bounding box in the image now [px], to measure the motion.

        Planes (the floor) are left out; a corner nearer than 5 cm, behind the camera or farther than
        ``margin_px`` outside the image is NaN.
        """
        mujoco, mj, data = self._mujoco, self.mj, self.data
        keep = np.flatnonzero(mj.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
        aabb = mj.geom_aabb[keep]  # centre and half sizes in the geom's frame
        signs = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
        local = aabb[:, None, :3] + signs[None] * aabb[:, None, 3:]
        rotations = data.geom_xmat[keep].reshape(-1, 3, 3)
        world = data.geom_xpos[keep][:, None] + np.einsum("gij,gkj->gki", rotations, local)
        R = data.cam_xmat[self._camera_id].reshape(3, 3) @ _OPTICAL_FROM_MUJOCO
        optical = (world.reshape(-1, 3) - data.cam_xpos[self._camera_id]) @ R
        pixels = self.camera.project(optical)
        width, height = self.camera.width, self.camera.height
        outside = (
            (pixels < -margin_px).any(axis=1) | (pixels[:, 0] > width + margin_px) | (pixels[:, 1] > height + margin_px)
        )
        pixels[(optical[:, 2] < 0.05) | outside] = np.nan
        return pixels

    def motion_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What moves the picture: copies of the joints' ``qpos`` and the mocap bodies' positions and quaternions."""
        return self.data.qpos.copy(), self.data.mocap_pos.copy(), self.data.mocap_quat.copy()

    def render_moving(
        self, previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None, fractions: np.ndarray
    ) -> list[np.ndarray]:
        """Renders at times around now, for a motion-blurred frame (:meth:`SensorModel.exposure_fractions`).

        The scene at ``now + f`` frame periods is extrapolated linearly from its motion since the
        ``previous`` frame's :meth:`motion_state`: every joint, the head, the hand and the forearm move
        on as they moved over the last frame period (a few milliseconds of a smooth motion). The scene
        is put back as it was afterwards. Without a previous state, one render of now.
        """
        if previous is None or len(fractions) == 1 and fractions[0] == 0.0:
            return [self.render()]
        mujoco = self._mujoco
        now = self.motion_state()
        qpos0, pos0, quat0 = previous
        quat0 = np.where(np.sum(quat0 * now[2], axis=1, keepdims=True) < 0, -quat0, quat0)  # same hemisphere
        frames = []
        for f in fractions:
            self.data.qpos[:] = now[0] + f * (now[0] - qpos0)
            mujoco.mj_normalizeQuat(self.mj, self.data.qpos)
            self.data.mocap_pos[:] = now[1] + f * (now[1] - pos0)
            quat = now[2] + f * (now[2] - quat0)
            self.data.mocap_quat[:] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
            mujoco.mj_forward(self.mj, self.data)
            frames.append(self.render())
        self.data.qpos[:], self.data.mocap_pos[:], self.data.mocap_quat[:] = now
        mujoco.mj_forward(self.mj, self.data)
        return frames

    def capture(
        self,
        sensor: SensorModel | None,
        rng: np.random.Generator,
        previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        motion_px: float = 0.0,
        frame_period_s: float = 1.0 / 30.0,
    ) -> np.ndarray:
        """The camera's frame now: the render through ``sensor`` (None: the bare render, BGR uint8).

        Args:
            sensor: the camera's optics and sensor, or None.
            rng: the sensor noise's generator.
            previous: the previous frame's :meth:`motion_state`, for the motion blur (None: none).
            motion_px: the scene's largest image motion since the previous frame [px]; it sets how many
                sub-frames the exposure is rendered in.
            frame_period_s: time between frames [s].
        """
        if sensor is None:
            return self.render()
        fractions = sensor.exposure_fractions(motion_px, frame_period_s)
        return sensor.capture(self.render_moving(previous, fractions), rng)

    def close(self) -> None:
        """Free the renderer's OpenGL context."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


class DrawerScene(_RenderedScene):
    """Physics and rendering of the drawer experiment.

    Args:
        model: the object (URDF and markers).
        camera: intrinsics and image size of the head camera.
        view: (7 + n,) the pose of F_o in the camera frame at rest (joints ignored): where the head
            looks from.
        hand: the grasp (which link, where its handle is).
        virtual_values: physical value of each virtual joint (e.g. the true marker distance) [m, rad].
        damping: viscous damping of the object's joints [N s/m].
        friction: dry friction of the object's joints [N].
        timestep: physics step [s].
        render: build the renderer (False for physics only).
    """

    def __init__(
        self,
        model: ArticulatedModel,
        camera: Camera,
        view: np.ndarray,
        hand: Hand,
        *,
        virtual_values: dict[str, float] | None = None,
        damping: float = 15.0,
        friction: float = 1.5,
        timestep: float = 1.0 / 600.0,
        render: bool = True,
    ) -> None:
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.camera = camera
        self.hand = hand
        self.virtual_values = dict(virtual_values or {})
        self.timestep = timestep
        # where F_o and the camera are in the world: the object's root link is the world origin
        T_c_o = pin.XYZQUATToSE3(np.asarray(view, float)[:7])
        self._T_w_o = model.base_in_root
        self.T_w_c_rest = self._T_w_o * T_c_o.inverse()
        xml = self._build_xml(damping, friction)
        self.mj = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.mj)
        self._joint_addresses = {
            name: int(self.mj.joint(name).qposadr[0])
            for name in model.joint_names
            if name not in {j.name for j in model.virtual_joints}
        }
        self._hand_mocap = int(self.mj.body("vvstrack_hand").mocapid[0])
        self._arm_mocap = int(self.mj.body("vvstrack_arm").mocapid[0])
        self._head_mocap = int(self.mj.body("vvstrack_head").mocapid[0])
        self._root_body = int(self.mj.body(model.root_link).id)
        self._drawer_body = int(self.mj.body(self.hand.link).id)
        self._camera_id = int(self.mj.camera("vvstrack_camera").id)
        mujoco.mj_forward(self.mj, self.data)
        self.hand_rest = self.data.mocap_pos[self._hand_mocap].copy()
        self._hand_rotation = matrix_from_quaternion_xyzw(
            quaternion_xyzw_from_wxyz(self.data.mocap_quat[self._hand_mocap])
        )
        self.time = 0.0
        self.hand_offset = 0.0  # along the drawer axis from the rest position [m]
        self._place_forearm()  # as every step places it (the first frame's forearm does not jump after it)
        mujoco.mj_forward(self.mj, self.data)
        self.renderer = _renderer(self.mj, camera) if render else None

    # -- building -----------------------------------------------------------------------------------

    def _marker_placement(
        self, link: str, position: np.ndarray, normal: np.ndarray
    ) -> tuple[str, np.ndarray, np.ndarray]:
        """The URDF link a marker is on, and its centre and normal there (virtual joints at their value)."""
        for joint in self.model.virtual_joints:
            if joint.child != link:
                continue
            value = self.virtual_values.get(joint.name, 0.5 * (joint.limits[0] + joint.limits[1]))
            R = joint.origin[:3, :3]
            if joint.type == "prismatic":
                local_R, local_p = np.eye(3), joint.axis * value
            else:
                local_R, local_p = matrix_from_rotation_vector(joint.axis * value), np.zeros(3)
            p = joint.origin[:3, 3] + R @ (local_p + local_R @ position)
            return self._marker_placement(joint.parent, p, R @ local_R @ normal)
        return link, position, normal

    def _build_xml(self, damping: float, friction: float) -> str:
        object_xml = _urdf_as_mjcf(self.model)
        root = ET.fromstring(object_xml)
        model, camera, hand = self.model, self.camera, self.hand
        ET.SubElement(root, "option", timestep=repr(self.timestep), integrator="implicitfast")
        _add_look(root, camera)
        for joint in root.iter("joint"):
            joint.set("damping", repr(damping))
            joint.set("frictionloss", repr(friction))
            joint.set("armature", "0.05")
        bodies = {body.get("name"): body for body in root.iter("body")}
        _add_rings(bodies, model, self._marker_placement)
        # handle on the drawer: a bar across the axis on two standoffs
        drawer = bodies[hand.link]
        axis = np.asarray(hand.axis, float) / np.linalg.norm(hand.axis)
        across = np.cross(axis, [0.0, 0.0, 1.0])
        across = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-6 else np.array([0.0, 1.0, 0.0])
        up = np.cross(across, axis)
        R_bar = np.column_stack((axis, across, up))
        centre = np.asarray(hand.handle_xyz, float)
        ET.SubElement(drawer, "geom", name="vvstrack_handle", type="box", size="0.005 0.04 0.005",
                      pos=_vector(centre), quat=_quaternion_wxyz(R_bar), material="skin", contype="2",
                      conaffinity="2", friction="0.8 0.01 0.001", solref="0.01 1")  # fmt: skip
        for side in (-1.0, 1.0):
            ET.SubElement(drawer, "geom", type="box", size="0.0125 0.003 0.003",
                          pos=_vector(centre - axis * 0.0125 + side * 0.035 * across), quat=_quaternion_wxyz(R_bar),
                          material="skin", contype="0", conaffinity="0")  # fmt: skip
        world = root.find("worldbody")
        assert world is not None
        # table and floor under the object, a wall behind it
        self._add_surroundings(world, object_xml)
        # the hand: mocap body at the handle, fingers on both sides of the bar with play
        mujoco = self._mujoco
        compiled = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        data = mujoco.MjData(compiled)
        mujoco.mj_forward(compiled, data)
        handle = compiled.geom("vvstrack_handle")
        handle_world = data.geom_xpos[handle.id].copy()
        R_world = data.geom_xmat[handle.id].reshape(3, 3).copy()
        self._axis_world = R_world[:, 0].copy()
        hand_body = ET.SubElement(world, "body", name="vvstrack_hand", mocap="true", pos=_vector(handle_world),
                                  quat=_quaternion_wxyz(R_world))  # fmt: skip
        gap = 0.005 + hand.backlash + 0.004  # bar half-thickness + play + finger half-thickness
        for side, name in ((1.0, "front"), (-1.0, "back")):
            ET.SubElement(hand_body, "geom", name=f"vvstrack_finger_{name}", type="box", size="0.004 0.03 0.012",
                          pos=f"{side * gap!r} 0 0.004", material="skin", contype="2", conaffinity="2",
                          solref="0.015 1", solimp="0.9 0.95 0.002", friction="0.8 0.01 0.001")  # fmt: skip
        ET.SubElement(hand_body, "geom", type="box", size="0.02 0.035 0.006", pos="0.005 0 0.022", material="skin",
                      contype="0", conaffinity="0")  # fmt: skip
        # the forearm reaches the hand from the robot's side; as the elbow swings it passes in front of a
        # drawer ring at times (a mocap body turned about the hand's vertical axis, see step())
        arm = ET.SubElement(world, "body", name="vvstrack_arm", mocap="true", pos=_vector(handle_world),
                            quat=_quaternion_wxyz(R_world))  # fmt: skip
        ET.SubElement(arm, "geom", name="vvstrack_forearm", type="capsule", size="0.02",
                      fromto="0.0 0.0 0.035 0.22 0.0 0.13", material="skin", contype="0", conaffinity="0")  # fmt: skip
        _add_head(world, self.T_w_c_rest, camera)
        return ET.tostring(root, encoding="unicode")

    def _add_surroundings(self, world: ET.Element, object_xml: str) -> None:
        """A table under the object (at its lowest point), a floor and a wall behind."""
        mujoco = self._mujoco
        compiled = mujoco.MjModel.from_xml_string(object_xml)
        data = mujoco.MjData(compiled)
        mujoco.mj_forward(compiled, data)
        lowest = np.inf
        for g in range(compiled.ngeom):
            R = data.geom_xmat[g].reshape(3, 3)
            if compiled.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                mesh = compiled.geom_dataid[g]
                start, count = compiled.mesh_vertadr[mesh], compiled.mesh_vertnum[mesh]
                lowest = min(
                    lowest, float(np.min(data.geom_xpos[g, 2] + compiled.mesh_vert[start : start + count] @ R[2]))
                )
            else:
                centre, half = compiled.geom_aabb[g, :3], compiled.geom_aabb[g, 3:]
                lowest = min(lowest, data.geom_xpos[g, 2] + R[2] @ centre - np.abs(R[2]) @ half)
        top = float(lowest) - 0.001
        ET.SubElement(world, "geom", name="vvstrack_table", type="box", size="0.5 0.6 0.02",
                      pos=f"0 0 {top - 0.02!r}", rgba="0.55 0.42 0.3 1", contype="0", conaffinity="0")  # fmt: skip
        ET.SubElement(world, "geom", name="vvstrack_floor", type="plane", size="4 4 0.1", pos=f"0 0 {top - 0.75!r}",
                      material="floor", contype="0", conaffinity="0")  # fmt: skip
        ET.SubElement(world, "geom", name="vvstrack_wall", type="box", size="0.02 3 1.5", pos=f"-1.2 0 {top!r}",
                      rgba="0.7 0.72 0.74 1", contype="0", conaffinity="0")  # fmt: skip

    # -- running ------------------------------------------------------------------------------------

    def set_head(self, T_w_c: pin.SE3) -> None:
        """Place the camera (optical frame) in the world."""
        self.data.mocap_pos[self._head_mocap] = T_w_c.translation
        R_mj = T_w_c.rotation @ _OPTICAL_FROM_MUJOCO
        self.data.mocap_quat[self._head_mocap] = quaternion_wxyz_from_xyzw(quaternion_xyzw_from_matrix(R_mj))

    def step(self, hand_velocity: float, duration: float) -> None:
        """Advance the physics by ``duration`` [s], the hand moving along the drawer axis [m/s]."""
        mujoco = self._mujoco
        steps = max(1, int(round(duration / self.timestep)))
        for _ in range(steps):
            self.hand_offset += hand_velocity * self.timestep
            self.data.mocap_pos[self._hand_mocap] = self.hand_rest + self.hand_offset * self._axis_world
            mujoco.mj_step(self.mj, self.data)
            self.time += self.timestep
        self._place_forearm()

    def _place_forearm(self) -> None:
        """The forearm on the hand, turned about the hand's vertical axis by the elbow's swing now."""
        self.data.mocap_pos[self._arm_mocap] = self.data.mocap_pos[self._hand_mocap]
        swing = self.arm_swing(self.time)
        R = self._hand_rotation @ matrix_from_rotation_vector(np.array([0.0, 0.0, swing]))
        self.data.mocap_quat[self._arm_mocap] = quaternion_wxyz_from_xyzw(quaternion_xyzw_from_matrix(R))

    @staticmethod
    def arm_swing(t: float) -> float:
        """Angle of the forearm about the hand's vertical axis at time t [rad].

        Still for the first 4 s (the robot waits for the estimate), then a slow elbow swing that
        brings the forearm in front of the right drawer ring about a fifth of the time.
        """
        if t < 4.0:
            return 0.3
        return 0.45 + 0.28 * np.sin(2 * np.pi * (t - 4.0) / 6.0 - 0.565)

    def forward(self) -> None:
        """Update MuJoCo's derived quantities (placements) after the head or the hand moved."""
        self._mujoco.mj_forward(self.mj, self.data)

    def hides(self, marker: str, point: np.ndarray) -> bool:
        """Whether something other than the marker's own ring lies between the camera and ``point`` (F_c) [m]."""
        mujoco = self._mujoco
        T_w_c = self.camera_pose()
        start = T_w_c.translation
        direction = T_w_c.act(np.asarray(point, dtype=float)) - start
        length = float(np.linalg.norm(direction))
        geom = np.array([-1], dtype=np.int32)
        distance = mujoco.mj_ray(self.mj, self.data, start, direction / length, None, 1, -1, geom)
        name = mujoco.mj_id2name(self.mj, mujoco.mjtObj.mjOBJ_GEOM, int(geom[0])) or ""
        return bool(0 <= distance < length - 1e-3 and not name.startswith(f"vvstrack_{marker}_"))

    def camera_pose(self) -> pin.SE3:
        """The camera's optical frame in the world."""
        R_mj = self.data.cam_xmat[self._camera_id].reshape(3, 3)
        return pin.SE3(R_mj @ _OPTICAL_FROM_MUJOCO, self.data.cam_xpos[self._camera_id].copy())

    def truth(self) -> np.ndarray:
        """The true configuration (7 + n,): F_o in the camera frame, the joints, virtual ones at their value."""
        R = self.data.xmat[self._root_body].reshape(3, 3)
        T_w_root = pin.SE3(R.copy(), self.data.xpos[self._root_body].copy())
        T_c_o = self.camera_pose().inverse() * T_w_root * self._T_w_o
        q = np.empty(7 + len(self.model.joint_names))
        q[:7] = pin.SE3ToXYZQUAT(T_c_o)
        for i, name in enumerate(self.model.joint_names):
            if name in self._joint_addresses:
                q[7 + i] = self.data.qpos[self._joint_addresses[name]]
            else:
                q[7 + i] = self.virtual_values.get(name, 0.0)
        return q


class RobotScene(_RenderedScene):
    """A robot on the floor seen by a still camera, moved kinematically (joint values set, no physics).

    The robot is read from its URDF as for :class:`DrawerScene`, with its rings; its root link stands in
    the world and its joints take the values :meth:`set_joints` gives (a recorded or commanded motion),
    so the truth is exact. For the robot demo scene (``vvstrack demo --scene arm``).

    Args:
        model: the robot (URDF and markers; no virtual joints).
        camera: intrinsics and image size.
        view: (7,) the pose of F_o in the camera frame (x, y, z, qx, qy, qz, qw).
        render: build the renderer (False: configurations and ray casts only).
    """

    def __init__(self, model: ArticulatedModel, camera: Camera, view: np.ndarray, *, render: bool = True) -> None:
        import mujoco

        if model.virtual_joints:
            raise VvstrackError(f"{model.robot_name}: the robot scene places rings on physical links only")
        self._mujoco = mujoco
        self.model = model
        self.camera = camera
        self._view = np.asarray(view, dtype=float)[:7].copy()
        T_w_c = model.base_in_root * pin.XYZQUATToSE3(self._view).inverse()
        root = ET.fromstring(_urdf_as_mjcf(model))
        _add_look(root, camera)
        bodies = {body.get("name"): body for body in root.iter("body")}
        bodies[model.root_link] = bodies.get(model.root_link, root.find("worldbody"))
        _add_rings(bodies, model, lambda link, position, normal: (link, position, normal))
        world = root.find("worldbody")
        assert world is not None
        ET.SubElement(world, "geom", name="vvstrack_floor", type="plane", size="4 4 0.1", pos="0 0 -0.001",
                      material="floor", contype="0", conaffinity="0")  # fmt: skip
        ET.SubElement(world, "geom", name="vvstrack_wall", type="box", size="0.02 3 1.5", pos="-1.5 0 1.0",
                      rgba="0.7 0.72 0.74 1", contype="0", conaffinity="0")  # fmt: skip
        _add_head(world, T_w_c, camera)
        self.mj = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        self.data = mujoco.MjData(self.mj)
        self._addresses = {name: int(self.mj.joint(name).qposadr[0]) for name in model.joint_names}
        self._camera_id = int(self.mj.camera("vvstrack_camera").id)
        self.renderer = _renderer(self.mj, camera) if render else None
        self.set_joints(dict(zip(model.joint_names, model.initial_guess[7:])))

    def set_joints(self, values: dict[str, float]) -> None:
        """Put the joints at ``values`` (name -> rad or m) and update the placements."""
        for name, value in values.items():
            self.data.qpos[self._addresses[name]] = value
        self._mujoco.mj_forward(self.mj, self.data)

    def truth(self) -> np.ndarray:
        """(7 + n,) the configuration the camera sees: F_o in the camera frame, the joints."""
        joints = [float(self.data.qpos[self._addresses[name]]) for name in self.model.joint_names]
        return np.concatenate([self._view, joints])
