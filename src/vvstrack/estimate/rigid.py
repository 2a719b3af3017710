"""The paper's baseline (Sect. V): a rigid SVD (Kabsch) fit of the base markers' 3D positions.

The detector measures each ring's centre in F_c (``c rho_i``); the model gives it in F_o (``o rho_i``).
The pose minimising ``sum ||R o rho_i + p - c rho_i||^2`` (eq. 7) comes from the SVD of the
cross-covariance of the two centred point sets. Joints are then read off markers expressed in F_o: a
prismatic joint's opening is the displacement of a marker on its link along the joint axis, and a
distance between two markers is their Euclidean distance in F_c.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from ..model import ArticulatedModel
from ..rotations import quaternion_xyzw_from_matrix


def kabsch(points_in_base: npt.ArrayLike, points_in_camera: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform (R, p) minimising ``sum ||R o_i + p - c_i||^2`` (eq. 7).

    Args:
        points_in_base: (m, 3) points o_i in F_o [m], m >= 3 not collinear.
        points_in_camera: (m, 3) the same points c_i in F_c [m].

    Returns:
        rotation: (3, 3) R, the orientation of F_o in F_c (det +1).
        position: (3,) p, the origin of F_o in F_c [m].
    """
    R, p, _ = kabsch_batch(
        np.asarray(points_in_base, dtype=float)[None], np.asarray(points_in_camera, dtype=float)[None]
    )
    return R[0], p[0]


def kabsch_batch(model_points: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid fits ``points ~ R model_points + t`` of many small point sets at once (eq. 7 for each).

    With ``H = sum o c^T = U S V^T``, ``R = V U^T``; the sign fix keeps a rotation, not a reflection.

    Args:
        model_points: (N, m, 3).
        points: (N, m, 3).

    Returns:
        R: (N, 3, 3) proper rotations; t: (N, 3); rms: (N,) residual RMS [m].
    """
    a = model_points - model_points.mean(axis=1, keepdims=True)
    b = points - points.mean(axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(a.transpose(0, 2, 1) @ b)
    d = np.sign(np.linalg.det(Vt.transpose(0, 2, 1) @ U.transpose(0, 2, 1)))
    D = np.tile(np.eye(3), (len(a), 1, 1))
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)
    t = points.mean(axis=1) - np.einsum("nij,nj->ni", R, model_points.mean(axis=1))
    residual = points - (np.einsum("nij,nmj->nmi", R, model_points) + t[:, None, :])
    return R, t, np.sqrt(np.mean(np.sum(residual * residual, axis=2), axis=1))


@dataclass(frozen=True)
class RigidEstimate:
    """The baseline's estimate.

    Attributes:
        position: (3,) base origin in F_c [m].
        quaternion_xyzw: (4,) base orientation in F_c.
        joints: joint name -> value read off a marker on the joint's link [m] or [rad].
        distances: (marker a, marker b) -> their distance [m].
        rms_m: RMS distance of the base markers to the fitted model [m].
    """

    position: np.ndarray
    quaternion_xyzw: np.ndarray
    joints: dict[str, float] = field(default_factory=dict)
    distances: dict[tuple[str, str], float] = field(default_factory=dict)
    rms_m: float = 0.0


class RigidBaseline:
    """Kabsch fit of the base markers, with the drawer-opening and marker-distance validations.

    Args:
        model: the articulated model.
        reference: user configuration whose joint values the model points are taken at (default: the
            model's initial guess); openings are measured from there along each joint's axis.
        distance_pairs: marker pairs whose distance is reported; default: for every virtual prismatic
            joint, the parent-side marker at the joint origin and the child-side marker at the child
            origin, whose distance is then the joint value (the paper's q2).
    """

    def __init__(
        self,
        model: ArticulatedModel,
        reference: npt.ArrayLike | None = None,
        distance_pairs: Sequence[tuple[str, str]] | None = None,
    ) -> None:
        self.model = model
        self.reference = model.at_base_origin(reference)  # base pose identity: F_c coincides with F_o
        q = self.reference
        positions, J = model.marker_jacobians(q)
        self.points_in_base = positions
        self.base_markers = model.base_marker_names
        support = model.marker_support
        # A joint's opening is read off a marker that moves with that joint and no other joint.
        self.opening_markers: dict[str, tuple[int, np.ndarray]] = {}
        for name in model.joint_names:
            if model.joint_types[name] != "prismatic":
                continue
            column = model.velocity_index[name]
            for i in range(len(model.marker_names)):
                if support[i, column] and support[i, 6:].sum() == 1:
                    axis = J[i, :, column]
                    self.opening_markers[name] = (i, axis / np.linalg.norm(axis))
                    break
        if distance_pairs is None:
            distance_pairs = self._default_distance_pairs(positions)
        self.distance_pairs = tuple(distance_pairs)

    def _default_distance_pairs(self, positions: np.ndarray) -> list[tuple[str, str]]:
        model = self.model
        pairs = []
        for joint in model.virtual_joints:
            if joint.type != "prismatic":
                continue
            q = self.reference.copy()
            q[7 + model.joint_names.index(joint.name)] = 0.0
            at_zero = model.marker_positions(q)
            column = model.velocity_index[joint.name]
            child = [i for i in range(len(at_zero)) if model.marker_support[i, column]]
            parent = [i for i in range(len(at_zero)) if not model.marker_support[i, column]]
            for c in child:
                for p in parent:
                    if np.linalg.norm(at_zero[c] - at_zero[p]) < 1e-6:
                        pairs.append((model.marker_names[p], model.marker_names[c]))
        return pairs

    def fit(self, points_in_camera: Mapping[str, npt.ArrayLike]) -> RigidEstimate | None:
        """Fit the base markers seen (name -> (3,) centre in F_c [m]); None with fewer than three."""
        names = [name for name in self.base_markers if name in points_in_camera]
        if len(names) < 3:
            return None
        index = self.model.marker_index
        o = self.points_in_base[[index[n] for n in names]]
        c = np.array([np.asarray(points_in_camera[n], dtype=float) for n in names])
        R, p = kabsch(o, c)
        rms = float(np.sqrt(np.mean(np.sum((o @ R.T + p - c) ** 2, axis=1))))
        joints = {}
        for joint, (i, axis) in self.opening_markers.items():
            name = self.model.marker_names[i]
            if name in points_in_camera:
                in_base = R.T @ (np.asarray(points_in_camera[name], dtype=float) - p)
                reference_value = self.reference[7 + self.model.joint_names.index(joint)]
                joints[joint] = float(reference_value + (in_base - self.points_in_base[i]) @ axis)
        distances = {
            (a, b): float(np.linalg.norm(np.asarray(points_in_camera[a]) - np.asarray(points_in_camera[b])))
            for a, b in self.distance_pairs
            if a in points_in_camera and b in points_in_camera
        }
        return RigidEstimate(p, quaternion_xyzw_from_matrix(R), joints, distances, rms)
