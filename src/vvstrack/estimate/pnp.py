"""Base poses from the base markers alone, by OpenCV's PnP solvers: where the start-up solves begin.

The estimator's start-up and the naming's hypotheses both ask the same question, "which poses of F_o
put these model points (in F_o) on these pixels?", and answer it here: IPPE for coplanar points (both
solutions of the planar ambiguity), SQPNP otherwise, on undistorted normalised coordinates (so every
lens model is handled by :meth:`vvstrack.Camera.normalised`).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from ..camera import Camera
from ..rotations import matrix_from_rotation_vector


class PnpPose(NamedTuple):
    """One solution of a PnP problem.

    Attributes:
        rotation: (3, 3) orientation of F_o in F_c.
        position: (3,) origin of F_o in F_c [m].
        error_px: RMS reprojection error of the points [px] (approximate: normalised error times fx).
    """

    rotation: np.ndarray
    position: np.ndarray
    error_px: float


def is_planar(points: np.ndarray, tolerance: float = 1e-6) -> bool:
    """Whether points (m, 3) lie on one plane (to ``tolerance`` [m])."""
    centred = points - points.mean(axis=0)
    return bool(np.linalg.svd(centred, compute_uv=False)[-1] < tolerance)


def pnp_poses(
    camera: Camera, object_points: npt.ArrayLike, pixels: npt.ArrayLike, *, max_error_px: float = np.inf
) -> list[PnpPose]:
    """Poses of F_o from points (m, 3) in F_o seen at pixels (m, 2), best first.

    Args:
        camera: the camera (its distortion is undone first).
        object_points: (m, 3) points in F_o [m], m >= 3 (IPPE needs 4 coplanar ones).
        pixels: (m, 2) where they are seen [px].
        max_error_px: keep only solutions whose RMS reprojection error is below this [px].

    Returns:
        The solutions, smallest error first (none when OpenCV finds none).
    """
    points = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 3:
        return []
    normalised = camera.normalised(np.asarray(pixels, dtype=float)).reshape(-1, 1, 2)
    if not np.all(np.isfinite(normalised)):
        return []
    method = cv2.SOLVEPNP_IPPE if len(points) >= 4 and is_planar(points) else cv2.SOLVEPNP_SQPNP
    try:
        _, rvecs, tvecs, errors = cv2.solvePnPGeneric(points, normalised, np.eye(3), None, flags=method)
    except cv2.error:
        return []
    poses = []
    for rvec, tvec, error in zip(rvecs, tvecs, np.asarray(errors).reshape(-1)):
        error_px = float(error) * camera.fx
        position = np.asarray(tvec, dtype=float).reshape(3)
        if error_px <= max_error_px and np.all(np.isfinite(position)):
            poses.append(PnpPose(matrix_from_rotation_vector(np.asarray(rvec).reshape(3)), position, error_px))
    return sorted(poses, key=lambda pose: pose.error_px)
