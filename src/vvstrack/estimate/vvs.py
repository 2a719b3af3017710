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
from .problem import Summary, new_tuple

_NO_FEEDFORWARD = np.zeros((0, 2))


class VvsStep(NamedTuple):
    """One update of the law, integrated (views of the one array the core wrote).

    Attributes:
        q_pin: the configuration after the step (the start if no shortened step kept every marker in front).
        velocity: (nv,) the tangent velocity v_k of the step taken (shortened if it was).
        base_velocity: (3,) pdot_k, the base velocity in F_c [m/s], kept for the next trapezoid.
        moved: a step was taken.
        weighted: a marker's residual exceeded the outlier threshold: the law was weighted.
        scale: the robust scale of the weights [px].
        cost_after: ``||e||^2`` after the step [px^2].
        n_visible: m, the markers the frame measured.
        n_active: the number of tangent components the step estimated.
        summary: the core's summary (covariance, residuals, ...) of every visible marker after the step.
        block: the core's array; :attr:`weights`, :attr:`norms` and :attr:`norms_after` are read from it.
    """

    q_pin: np.ndarray
    velocity: np.ndarray
    base_velocity: np.ndarray
    moved: bool
    weighted: bool
    scale: float
    cost_after: float
    n_visible: int
    n_active: int
    summary: Summary
    block: np.ndarray

    def _slot(self, k: int) -> np.ndarray:
        p = len(self.summary.residuals)
        start = len(self.q_pin) + len(self.velocity) + 3 + k * p
        return self.block[start : start + self.n_visible]

    @property
    def weights(self) -> np.ndarray:
        """(m,) the law's weights of the visible markers (1 unless a marker stands out)."""
        return self._slot(0)

    @property
    def norms(self) -> np.ndarray:
        """(m,) the residual norms before the step [px]."""
        return self._slot(1)

    @property
    def norms_after(self) -> np.ndarray:
        """(m,) the residual norms after the step [px]."""
        return self._slot(2)


def vvs_step(
    solver: _core.Solver,
    settings: _core.FrameSettings,
    measured: np.ndarray,
    q_pin: np.ndarray,
    previous_velocity: np.ndarray,
    previous_base_velocity: np.ndarray,
    noise_px: float,
    Ts: float,
    feedforward: np.ndarray | None = None,
) -> VvsStep:
    """Eq. 5 then eq. 6 from ``q_pin`` (in the compiled core), the step halved until every marker is in front.

    The law is weighted (the robust loss at the residuals' median scale) only when a marker's residual
    exceeds the settings' outlier threshold in scales: a large error of every marker, the start-up
    transient, is not an outlier, and the paper's law then runs as printed.

    Args:
        solver: the core solver of the model and camera.
        settings: the estimator's constants (:func:`~vvstrack.estimate.problem.frame_settings`): the
            columns to estimate (those the seen markers move are), the gain, the robust loss, the
            outlier threshold, the minimum depth and the rings' diameters.
        measured: (p, 2) detected centres [px], NaN rows for markers not seen.
        q_pin: the configuration before the step.
        previous_velocity: (nv,) v_{k-1}.
        previous_base_velocity: (3,) pdot_{k-1} in F_c [m/s].
        noise_px: the smallest robust scale [px].
        Ts: the sampling time [s].
        feedforward: (p, 2) ``sdot*`` [px/s] (NaN rows count as zero), or None.
    """
    nq, nv, p = len(q_pin), len(previous_velocity), len(measured)
    # the core writes q | velocity | base velocity | weights, norms, norms after (p slots each) | summary
    block = np.empty(nq + nv + 3 + 3 * p + Summary.size(nv, p))
    flags = solver.vvs_frame(
        q_pin,
        measured,
        _NO_FEEDFORWARD if feedforward is None else feedforward,
        previous_velocity,
        previous_base_velocity,
        Ts,
        noise_px,
        settings,
        block,
    )
    b, c = nq + nv, nq + nv + 3
    summary = Summary.from_core(block, c + 3 * p, nv, p, flags[6:])
    fields = (block[:nq], block[nq:b], block[b:c], *flags[:6], summary, block)
    return new_tuple(VvsStep, fields)  # VvsStep's fields in order, without the keyword handling (a frame's call)
