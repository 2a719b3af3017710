"""The model reprojected on an image: mesh wireframe, predicted markers, detections and their names.

The links' surfaces (:attr:`vvstrack.ArticulatedModel.surfaces`: the URDF's meshes and shapes) are placed
at the estimated configuration with Pinocchio, projected with the camera (lens distortion included).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pinocchio as pin

from ..camera import Camera
from ..detect.detections import Detections
from ..estimate import State
from ..model import ArticulatedModel

GREEN = (60, 200, 60)
RED = (40, 40, 230)
YELLOW = (0, 210, 240)


def _feature_edges(triangles: np.ndarray, angle_deg: float = 20.0) -> np.ndarray:
    """Edges (E, 2, 3) where the surface bends by more than ``angle_deg`` (silhouette-like wireframe)."""
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    faces: dict[tuple, list[int]] = {}
    keyed = np.round(triangles, 6)
    for t, tri in enumerate(keyed):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((tuple(tri[a]), tuple(tri[b]))))
            faces.setdefault(key, []).append(t)
    cosine = np.cos(np.radians(angle_deg))
    edges = [
        key for key, owners in faces.items() if len(owners) != 2 or normals[owners[0]] @ normals[owners[1]] < cosine
    ]
    return np.array(edges, dtype=float).reshape(-1, 2, 3)


class Overlay:
    """Draws the model at an estimate on images.

    Args:
        model: the articulated model (its URDF's visual meshes are drawn).
        camera: the camera.
    """

    def __init__(self, model: ArticulatedModel, camera: Camera) -> None:
        self.model = model
        self.camera = camera
        surfaces = model.surfaces
        self._edges = {link: _feature_edges(surfaces.of_link(link)) for link in surfaces.links}
        self._frames = {link: model.model.getFrameId(link, pin.FrameType.BODY) for link in self._edges}

    def draw(
        self,
        image: np.ndarray,
        state: State | None,
        detections: Detections | None = None,
        names: tuple[str | None, ...] = (),
    ) -> np.ndarray:
        """A BGR copy of ``image`` with the wireframe and markers at ``state`` and the detections."""
        canvas = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
        if state is not None and state.status.has_estimate:
            model = self.model
            q_pin = model.pinocchio_from_configuration(state.q)
            pin.framesForwardKinematics(model.model, model.data, model.pinocchio_full(q_pin))
            for link, edges in self._edges.items():
                placement = model.data.oMf[self._frames[link]]
                points = edges.reshape(-1, 3) @ placement.rotation.T + placement.translation
                pixels = self.camera.project(points).reshape(-1, 2, 2)
                good = np.all(np.isfinite(pixels), axis=(1, 2))
                lines = np.round(pixels[good] * 16).astype(np.int32)
                cv2.polylines(canvas, list(lines), False, GREEN, 1, cv2.LINE_AA, shift=4)
            predicted = self.camera.project(model.marker_positions(state.q))
            for u, v in predicted:
                if np.isfinite(u) and np.isfinite(v):
                    cv2.circle(canvas, (int(round(u * 16)), int(round(v * 16))), 6 * 16, GREEN, 1, cv2.LINE_AA, 4)
        if detections is not None:
            for k, (u, v) in enumerate(detections.centres):
                centre = (int(round(u * 16)), int(round(v * 16)))
                cv2.drawMarker(canvas, (int(round(u)), int(round(v))), RED, cv2.MARKER_CROSS, 8, 1, cv2.LINE_AA)
                name = names[k] if k < len(names) else None
                if name:
                    cv2.putText(canvas, name, (centre[0] // 16 + 7, centre[1] // 16 - 7), cv2.FONT_HERSHEY_SIMPLEX,
                                0.4, YELLOW, 1, cv2.LINE_AA)  # fmt: skip
        if state is not None:
            label = f"t {state.t:.2f} s  {state.status}"
            if state.status.has_estimate:
                label += f"  {state.error_px:.2f} px  " + "  ".join(f"{k} {v:.3f}" for k, v in state.joints.items())
            cv2.rectangle(canvas, (0, 0), (canvas.shape[1], 22), (30, 30, 30), -1)
            cv2.putText(canvas, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (240, 240, 240), 1, cv2.LINE_AA)
        return canvas


class OverlayStrip:
    """Six frames of a run, evenly spaced, drawn with the model reprojected and written as one picture.

    Args:
        overlay: how a frame is drawn.
        frames: the run's length (frames 0 .. frames - 1).
    """

    def __init__(self, overlay: Overlay, frames: int) -> None:
        self.overlay = overlay
        self._at = set(np.linspace(0, max(frames - 1, 0), 6).round().astype(int).tolist())
        self._drawn: list[np.ndarray] = []

    def add(self, k: int, image: np.ndarray, state: State | None, detections: Detections | None, names: tuple) -> None:
        """Draw frame ``k`` if it is one of the six."""
        if k in self._at:
            self._drawn.append(self.overlay.draw(image, state, detections, names))

    def write(self, path: Path) -> None:
        """The drawn frames in two rows of three (nothing if none was drawn)."""
        if len(self._drawn) >= 6:
            cv2.imwrite(str(path), np.vstack([np.hstack(self._drawn[:3]), np.hstack(self._drawn[3:6])]))
        elif self._drawn:
            cv2.imwrite(str(path), np.hstack(self._drawn))


class OverlayVideo:
    """An overlay video (MPEG-4) of the model reprojected on each input frame; closed however the run ends.

    Args:
        path: the video file to write.
        overlay: the drawer.
        fps: frame rate of the video.
    """

    def __init__(self, path: Path, overlay: Overlay, fps: float = 30.0) -> None:
        self.path = Path(path)
        self.overlay = overlay
        self.fps = fps
        self._writer: cv2.VideoWriter | None = None

    def write(self, image: np.ndarray, state: State | None, detections: Detections | None, names: tuple) -> None:
        """Draw and append one frame."""
        canvas = self.overlay.draw(image, state, detections, names)
        if self._writer is None:
            height, width = canvas.shape[:2]
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (width, height))
        self._writer.write(canvas)

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> OverlayVideo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
