r"""Paper mode: the VVS law (eq. 5) and its integration (eq. 6), one update per image.

.. math:: v_k = -\\lambda(\\|e\\|) A^+ e + A^+ \\dot s^*

The base position and the joints are integrated with the trapezoid rule,
``p_k = p_{k-1} + (pdot_k + pdot_{k-1}) Ts / 2`` with ``pdot`` the base velocity in F_c, and the
orientation with the closed-form exponential map ``R_k = R_{k-1} exp(omega_k Ts)`` (omega in F_o, the
same as ``exp(Omega Ts) sigma`` with Omega in F_c). The base velocity in F_c is the law's twist turned
by the orientation it was computed at (the start of its step), so for a rotating base the position
integrates to first order in Ts. Eq. 6 prints ``Omega_{k-1}``; we read it as ``Omega_k``, since with
the previous velocity the first update would not rotate at all and the orientation would lag the
position by one frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..model import ArticulatedModel
from ..rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector, quaternion_xyzw_from_matrix


class VvsStep(NamedTuple):
    """One integration step.

    Attributes:
        q_pin: configuration after the step (Pinocchio layout, joints not yet clipped).
        velocity: (nv,) the tangent velocity v_k of eq. 5.
        base_velocity: (3,) pdot_k, the base velocity in F_c [m/s], kept for the next trapezoid.
    """

    q_pin: np.ndarray
    velocity: np.ndarray
    base_velocity: np.ndarray


def vvs_velocity(
    A: np.ndarray,
    e: np.ndarray,
    gain: float,
    feedforward: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 5 on the active columns: ``-gain A^+ e (+ A^+ sdot*)``, robustly weighted when asked.

    With per-marker weights W (IRLS weights of a robust loss) the pseudo-inverse is the weighted one,
    ``(W^1/2 A)^+ W^1/2``, as in robust virtual visual servoing (Comport et al. 2006).

    Args:
        A: (2 m, k) articulation matrix.
        e: (2 m,) error ``s(q) - s*`` [px].
        gain: lambda [1/s].
        feedforward: (2 m,) ``sdot*`` [px/s], or None.
        weights: (m,) marker weights in [0, 1], or None for all 1.
    """
    target = -gain * e if feedforward is None else feedforward - gain * e
    if weights is not None:
        root = np.repeat(np.sqrt(weights), 2)
        A = A * root[:, None]
        target = target * root
    return np.linalg.lstsq(A, target, rcond=1e-10)[0]


def integrate_trapezoid(
    model: ArticulatedModel,
    q_pin: np.ndarray,
    velocity: np.ndarray,
    previous_velocity: np.ndarray,
    previous_base_velocity: np.ndarray,
    Ts: float,
) -> VvsStep:
    """Eq. 6: trapezoid for position and joints, exponential map for the orientation."""
    R = matrix_from_quaternion_xyzw(q_pin[3:7])
    base_velocity = R @ velocity[:3]
    new = np.array(q_pin)
    new[:3] = q_pin[:3] + (base_velocity + previous_base_velocity) * (Ts / 2.0)
    new[3:7] = quaternion_xyzw_from_matrix(R @ matrix_from_rotation_vector(velocity[3:6] * Ts))
    joint_step = np.zeros(model.nv)
    joint_step[6:] = (velocity[6:] + previous_velocity[6:]) * (Ts / 2.0)
    if model.nv > 6:
        joints = pin.integrate(model.model, q_pin, joint_step)
        new[7:] = joints[7:]
    return VvsStep(new, velocity, base_velocity)
