"""Uncertainty: the covariance of an estimate and the Cramer-Rao bound.

With independent pixel noise of standard deviation sigma on each coordinate, the Fisher information of
the configuration is ``A^T A / sigma^2`` over the visible markers; its inverse,
``sigma^2 (A^T A)^-1``, is the Cramer-Rao bound on the covariance of any unbiased per-frame estimate
and, to first order, the covariance of the least-squares estimate. Both live in the tangent space at q
(base twist in F_o, then joints).
"""

from __future__ import annotations

from typing import Collection

import numpy as np
import numpy.typing as npt

from .. import _core
from ..camera import Camera
from ..model import ArticulatedModel
from ..rotations import matrix_from_quaternion_xyzw
from .problem import compute_reprojection


def covariance_from_jacobian(A: np.ndarray, active: np.ndarray, pixel_sigma: float) -> tuple[np.ndarray, bool]:
    """``sigma^2 (A^T A)^-1`` on the active columns, embedded in (nv, nv) with zeros elsewhere (in the core).

    Args:
        A: (2 m, k) articulation matrix on the k active columns [px per tangent unit].
        active: (nv,) mask of the active columns, k of them True.
        pixel_sigma: pixel noise standard deviation per coordinate [px].

    Returns:
        covariance: (nv, nv) by Cholesky; where A^T A is singular, its pseudo-inverse (the
            unobservable directions then get no variance from the data: check ``full_rank``); infinite
            variances where A is not finite.
        full_rank: A^T A is numerically positive definite (Cholesky pivots within 1e-6 of the largest).
    """
    covariance, full_rank, _ = _core.covariance(
        np.ascontiguousarray(A, dtype=float), np.asarray(active, dtype=bool), float(pixel_sigma)
    )
    return covariance, full_rank


def cramer_rao_bound(
    model: ArticulatedModel,
    camera: Camera,
    q: npt.ArrayLike,
    pixel_sigma: float,
    visible: Collection[str] | None = None,
    locked: Collection[str] = (),
) -> np.ndarray:
    """Cramer-Rao bound (nv, nv) on the tangent-space covariance at configuration q.

    Args:
        model: the articulated model.
        camera: the camera.
        q: user configuration (7 + n,), the true one.
        pixel_sigma: standard deviation of the detector's centre noise per coordinate [px].
        visible: names of the markers seen (default: all).
        locked: joints known exactly (zero variance).

    Returns:
        (nv, nv) ``sigma^2 (A^T A)^-1``; a parameter the markers seen do not determine (no visible marker
        depends on it, or it moves along a direction they do not see) has infinite variance and no
        covariance with the others, as :attr:`State.covariance <vvstrack.State.covariance>` has it.
    """
    reprojection = compute_reprojection(model, camera, model.pinocchio_from_configuration(q))
    rows = np.ones(len(model.marker_names), dtype=bool)
    if visible is not None:
        rows[:] = False
        rows[[model.marker_index[name] for name in visible]] = True
    active = np.ones(model.nv, dtype=bool)
    for name in locked:
        active[model.velocity_index[name]] = False
    A = reprojection.A[rows][:, :, active].reshape(-1, int(active.sum()))
    covariance, full_rank = covariance_from_jacobian(A, active, pixel_sigma)
    if not full_rank:  # the pseudo-inverse gave the undetermined directions no variance: they have no bound
        _, singular, Vt = np.linalg.svd(A, full_matrices=True)
        rank = int(np.sum(singular > 1e-9 * max(float(singular[0]), 1e-300))) if singular.size else 0
        undetermined = np.zeros(model.nv, dtype=bool)
        undetermined[np.flatnonzero(active)] = np.linalg.norm(Vt[rank:], axis=0) > 1e-6
        covariance[undetermined, :] = 0.0
        covariance[:, undetermined] = 0.0
        covariance[undetermined, undetermined] = np.inf
    return covariance


def camera_frame_pose_covariance(
    quaternion_xyzw: npt.ArrayLike, covariance: np.ndarray, offset: npt.ArrayLike | None = None
) -> np.ndarray:
    """The base pose block of a tangent covariance, re-expressed in F_c.

    A tangent error (dp_o, dtheta_o) in F_o moves the base position by ``R dp_o`` and turns it by the
    rotation vector ``R dtheta_o`` in F_c (first order), so the (6, 6) covariance of (position, rotation
    vector) in F_c is ``B C B^T`` with ``B = diag(R, R)``. For a frame rigidly attached to F_o at
    ``offset`` (its origin in F_o, e.g. the URDF root link), the position also moves by
    ``R (dtheta_o x offset)``: ``B = [[R, -R [offset]x], [0, R]]``. This is the order and frame of ROS's
    ``PoseWithCovariance``: (x, y, z, rotation about x, y, z of the parent frame).

    Args:
        quaternion_xyzw: (4,) orientation of F_o in F_c.
        covariance: (6 + n, 6 + n) tangent covariance (base twist in F_o first).
        offset: (3,) origin of the reported frame in F_o [m] (default: F_o itself).
    """
    R = matrix_from_quaternion_xyzw(quaternion_xyzw)
    B = np.zeros((6, 6))
    B[:3, :3] = R
    B[3:, 3:] = R
    if offset is not None:
        ox, oy, oz = np.asarray(offset, dtype=float)
        B[:3, 3:] = -R @ np.array([[0.0, -oz, oy], [oz, 0.0, -ox], [-oy, ox, 0.0]])
    return B @ covariance[:6, :6] @ B.T
