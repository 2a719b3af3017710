"""The tests behind a status: residuals against the noise (chi-square), a jump against the motion (innovation).

With independent Gaussian pixel noise of standard deviation sigma per coordinate, the squared residual
norm of a least-squares fit with ``dof = 2 m - k`` degrees of freedom, divided by sigma^2, follows a
chi-square law with ``dof`` degrees; one marker's squared residual over sigma^2 follows (at most) a
chi-square law with 2. A fit that exceeds the quantile of a small false-alarm probability is not
consistent with the noise: a marker is wrong (an outlier, a wrong name) or the model is.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.special import chdtri


@lru_cache(maxsize=256)
def chi_square_quantile(dof: int, false_alarm: float) -> float:
    """X such that a chi-square variable with ``dof`` degrees exceeds x with probability ``false_alarm``."""
    if dof <= 0:
        return np.inf
    return float(chdtri(dof, false_alarm))


def residuals_consistent(
    cost: float,
    worst_norm: float,
    dof: int,
    noise_px: float,
    false_alarm: float,
    model_per_dof: float = 0.0,
    model_marker: float = 0.0,
) -> bool:
    """Chi-square test of a fit: the whole residual and every single marker's.

    The residual carries the detector's noise and what the model's declared errors leave in it (a ring
    glued 1 mm off shows in its residual; a focal-length error mostly moves the pose): their variances
    add to the noise's, ``model_per_dof`` to the whole residual's, ``model_marker`` to a marker's.

    Args:
        cost: ``||e||^2`` of the fit [px^2].
        worst_norm: the largest residual norm of a marker [px] (the per-marker test need not see the others).
        dof: ``2 m - k``.
        noise_px: sigma per coordinate [px].
        false_alarm: probability of failing a correct fit (each test).
        model_per_dof: ``E ||e||^2`` the model's errors add, per degree of freedom [px^2].
        model_marker: the largest per-coordinate variance they add to one marker [px^2].

    Returns:
        Whether both tests pass (always, when dof <= 0: nothing can be checked).
    """
    if dof <= 0:
        return True
    variance = noise_px * noise_px
    if cost / (variance + model_per_dof) > chi_square_quantile(dof, false_alarm):
        return False
    return worst_norm * worst_norm / (variance + model_marker) <= chi_square_quantile(2, false_alarm)


def mahalanobis_squared(difference: np.ndarray, covariance: np.ndarray) -> float:
    """``d^T C^-1 d`` over the components with a finite, positive variance (the others are left out)."""
    variance = np.diag(covariance)
    keep = np.isfinite(variance) & (variance > 0)
    if not keep.any():
        return 0.0
    C = covariance[np.ix_(keep, keep)]
    d = difference[keep]
    try:
        return float(d @ np.linalg.solve(C, d))
    except np.linalg.LinAlgError:
        return float(np.sum(d * d / variance[keep]))
