"""Rotation conversions, named ``<target>_from_<source>`` (pytransform3d's convention).

Conventions: rotation matrices are active and map vectors of the rotated frame into the reference
frame (``R_c_o`` maps F_o coordinates to F_c); quaternions are ``(x, y, z, w)`` (Pinocchio, ROS) unless
the name says ``wxyz`` (MuJoCo); a rotation vector is the unit axis times the angle [rad]; roll, pitch,
yaw are URDF's ``R = Rz(yaw) Ry(pitch) Rx(roll)`` [rad]. Batches take a leading axis and plural names.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pinocchio as pin


def matrix_from_quaternion_xyzw(quaternion_xyzw: npt.ArrayLike) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion ``(x, y, z, w)`` (normalised first)."""
    x, y, z, w = np.asarray(quaternion_xyzw, dtype=float).reshape(4) / np.linalg.norm(quaternion_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrices_from_quaternions_xyzw(quaternions_xyzw: npt.ArrayLike) -> np.ndarray:
    """(N, 3, 3) rotation matrices of quaternions (N, 4) ``(x, y, z, w)``, each normalised first."""
    q = np.asarray(quaternions_xyzw, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quaternion_xyzw_from_matrix(rotation: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (4,) ``(x, y, z, w)`` of a rotation matrix (3, 3) (Pinocchio's conversion)."""
    quaternion = pin.Quaternion(np.asarray(rotation, dtype=float))
    quaternion.normalize()
    return np.array(quaternion.coeffs())


def matrix_from_rotation_vector(rotation_vector: npt.ArrayLike) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (3,) [rad] (the exponential map of SO(3))."""
    return pin.exp3(np.asarray(rotation_vector, dtype=float).reshape(3))


def rotation_vector_from_matrix(rotation: npt.ArrayLike) -> np.ndarray:
    """Rotation vector (3,) [rad] of a rotation matrix (3, 3) (the logarithm of SO(3)), angle in [0, pi]."""
    return pin.log3(np.asarray(rotation, dtype=float))


def quaternion_xyzw_from_rotation_vector(rotation_vector: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (4,) ``(x, y, z, w)`` of a rotation vector (3,) [rad]."""
    return quaternion_xyzw_from_matrix(matrix_from_rotation_vector(rotation_vector))


def quaternion_wxyz_from_xyzw(quaternion_xyzw: npt.ArrayLike) -> np.ndarray:
    """``(w, x, y, z)`` (MuJoCo's order) from ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(quaternion_xyzw, dtype=float).reshape(4)
    return np.array([w, x, y, z])


def quaternion_xyzw_from_wxyz(quaternion_wxyz: npt.ArrayLike) -> np.ndarray:
    """``(x, y, z, w)`` from MuJoCo's ``(w, x, y, z)``."""
    w, x, y, z = np.asarray(quaternion_wxyz, dtype=float).reshape(4)
    return np.array([x, y, z, w])


def rpy_from_matrix(rotation: npt.ArrayLike) -> np.ndarray:
    """Roll, pitch, yaw (3,) [rad] with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF's convention)."""
    return np.asarray(pin.rpy.matrixToRpy(np.asarray(rotation, dtype=float)))


def matrix_from_rpy(rpy: npt.ArrayLike) -> np.ndarray:
    """(3, 3) rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` of roll, pitch, yaw (3,) [rad]."""
    roll, pitch, yaw = np.asarray(rpy, dtype=float).reshape(3)
    return pin.rpy.rpyToMatrix(roll, pitch, yaw)


def angle_between(rotation_a: npt.ArrayLike, rotation_b: npt.ArrayLike) -> float:
    """Angle [rad] of the rotation taking ``rotation_a`` to ``rotation_b`` (two (3, 3) matrices)."""
    R_a = np.asarray(rotation_a, dtype=float)
    R_b = np.asarray(rotation_b, dtype=float)
    return float(np.linalg.norm(rotation_vector_from_matrix(R_a.T @ R_b)))
