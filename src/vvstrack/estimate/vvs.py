r"""Paper mode: the VVS law (eq. 5) and its integration (eq. 6), one update per image.

.. math:: v_k = -\\lambda(\\|e\\|) A^+ e + A^+ \\dot s^*

The base position and the joints are integrated with the trapezoid rule,
``p_k = p_{k-1} + (pdot_k + pdot_{k-1}) Ts / 2`` with ``pdot`` the base velocity in F_c, and the
orientation with the closed-form exponential map ``R_k = R_{k-1} exp(omega_k Ts)`` (omega in F_o, the
same as ``exp(Omega Ts) sigma`` with Omega in F_c). The base velocity in F_c is the law's twist turned
by the orientation it was computed at (the start of its step), so for a rotating base the position
integrates to first order in Ts. Eq. 6 prints ``Omega_{k-1}``; we read it as ``Omega_k``, since with
the previous velocity the first update would not rotate at all and the orientation would lag the
position by one frame. The step runs in the compiled core (``cpp/src/vvs.cpp``); the tests check it
against this formulation in numpy (``tests/reference.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _core
from .gain import AdaptiveGain
from .problem import Summary
from .robust import RobustLoss

_NO_FEEDFORWARD = np.zeros((0, 2))


class VvsStep(NamedTuple):
    """One update of the law, integrated (views of one array the core returns).

    Attributes:
        q_pin: the configuration after the step (the start if no shortened step kept every marker in front).
        velocity: (nv,) the tangent velocity v_k of the step taken (shortened if it was).
        base_velocity: (3,) pdot_k, the base velocity in F_c [m/s], kept for the next trapezoid.
        moved: a step was taken.
        weighted: a marker's residual exceeded the outlier threshold: the law was weighted.
        weights: (m,) the law's weights of the visible markers (1 unless a marker stands out).
        norms: (m,) the residual norms before the step [px].
        scale: the robust scale of the weights [px].
        norms_after: (m,) the residual norms after the step [px].
        cost_after: ``||e||^2`` after the step [px^2].
        n_active: the number of tangent components the step estimated.
        summary: the core's summary (covariance, residuals, ...) of every visible marker after the step.
    """

    q_pin: np.ndarray
    velocity: np.ndarray
    base_velocity: np.ndarray
    moved: bool
    weighted: bool
    weights: np.ndarray
    norms: np.ndarray
    scale: float
    norms_after: np.ndarray
    cost_after: float
    n_active: int
    summary: Summary


def vvs_step(
    solver: _core.Solver,
    measured: np.ndarray,
    estimated: np.ndarray,
    q_pin: np.ndarray,
    previous_velocity: np.ndarray,
    previous_base_velocity: np.ndarray,
    *,
    gain: AdaptiveGain,
    loss: RobustLoss,
    noise_px: float,
    outlier_threshold: float,
    Ts: float,
    feedforward: np.ndarray | None = None,
    min_depth: float = 0.01,
    ring_diameters: np.ndarray,
) -> VvsStep:
    """Eq. 5 then eq. 6 from ``q_pin`` (in the compiled core), the step halved until every marker is in front.

    The law is weighted (the robust loss at the residuals' median scale) only when a marker's residual
    exceeds ``outlier_threshold`` scales: a large error of every marker, the start-up transient, is not
    an outlier, and the paper's law then runs as printed.

    Args:
        solver: the core solver of the model and camera.
        measured: (p, 2) detected centres [px], NaN rows for markers not seen.
        estimated: (nv,) the tangent columns to estimate (those the seen markers move are).
        q_pin: the configuration before the step.
        previous_velocity: (nv,) v_{k-1}.
        previous_base_velocity: (3,) pdot_{k-1} in F_c [m/s].
        gain: lambda(||e||).
        loss: the robust loss of the weights.
        noise_px: the smallest robust scale [px].
        outlier_threshold: in robust scales.
        Ts: the sampling time [s].
        feedforward: (p, 2) ``sdot*`` [px/s] (NaN rows count as zero), or None.
        min_depth: markers stay this far in front of the camera [m].
        ring_diameters: (p,) the rings' outer diameters [m] (for the summary's ring sizes).
    """
    nq, nv, p = len(q_pin), len(previous_velocity), len(measured)
    # the core writes q | velocity | base velocity | weights, norms, norms after (p slots each) | summary
    block = np.empty(nq + nv + 3 + 3 * p + Summary.size(nv, p))
    moved, weighted, scale, cost, m, n_active, flags = solver.vvs_step(
        q_pin,
        measured,
        estimated,
        _NO_FEEDFORWARD if feedforward is None else feedforward,
        previous_velocity,
        previous_base_velocity,
        (gain.lambda_max, gain.lambda_min, gain.slope),
        loss.name,
        loss.parameter,
        noise_px,
        outlier_threshold,
        Ts,
        min_depth,
        ring_diameters,
        block,
    )
    b = nq + nv
    c = b + 3
    summary = Summary.from_core(block, c + 3 * p, nv, p, flags)
    weights, norms, after = block[c : c + m], block[c + p : c + p + m], block[c + 2 * p : c + 2 * p + m]
    velocity, base_velocity = block[nq:b], block[b:c]
    return VvsStep(
        block[:nq], velocity, base_velocity, moved, weighted, weights, norms, scale, after, cost, n_active, summary
    )
