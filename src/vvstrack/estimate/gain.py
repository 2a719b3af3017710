"""The paper's adaptive gain: high when the VVS error is small, low when it is large (Sect. V)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..exceptions import InputError


@dataclass(frozen=True)
class AdaptiveGain:
    r"""Exponential gain profile of the error norm.

    .. math:: \\lambda(x) = (\\lambda_{max} - \\lambda_{min})
              \\exp\\left(-\\frac{s}{\\lambda_{max} - \\lambda_{min}} x\\right) + \\lambda_{min}

    so that lambda(0) = lambda_max, lambda(inf) = lambda_min and the slope at 0 is -s.

    Args:
        lambda_max: gain at zero error [1/s] (paper: 5).
        lambda_min: gain at large error [1/s] (paper: 2).
        slope: s, the decrease per pixel of error norm at zero error [1/(s px)]. The default 0.1 puts
            the gain half-way between its bounds at an error norm of about 21 px, so the gain is near
            lambda_min over the paper's start-up transient (hundreds of pixels) and near lambda_max once
            the error is at the noise level (about 1 px).
    """

    lambda_max: float = 5.0
    lambda_min: float = 2.0
    slope: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 < self.lambda_min <= self.lambda_max:
            raise InputError("argument", "gain", "needs 0 < lambda_min <= lambda_max")
        if self.slope < 0.0:
            raise InputError("argument", "gain.slope", "must be non-negative")

    def __call__(self, error_norm: float) -> float:
        """Gain [1/s] for an error norm ||e|| [px]."""
        span = self.lambda_max - self.lambda_min
        if span == 0.0:
            return self.lambda_max
        return span * math.exp(-(self.slope / span) * error_norm) + self.lambda_min
