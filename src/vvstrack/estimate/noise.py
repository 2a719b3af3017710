"""The pixel noise that the tests and the covariance assume: given by the user, or measured from the fits.

A known detector noise (``pixel_sigma``) is used as is. Otherwise the noise is estimated from the
residuals of the recent frames, because on a real object the calibration and the measured marker
positions add their own errors to the detector's, and no number fixed in advance fits every set-up:
each frame with redundancy gives ``||e||^2 / dof`` (unbiased for sigma^2), divided by the median of
``chi2_dof / dof`` so that the running median over the last frames estimates sigma^2 without bias. The
median over frames ignores the frames a wrong marker spoils (as long as they are fewer than half); it
never goes below a floor. Until enough frames are seen the prior is used.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

from ..exceptions import InputError
from .checks import chi_square_quantile


class NoiseScale:
    """Pixel noise per coordinate [px]: known, or a running robust estimate from the fits' residuals.

    Args:
        known: the detector noise if known [px]; None to estimate it.
        prior: the estimate before ``min_frames`` frames are seen [px].
        floor: the estimate never goes below this [px] (noise-free synthetic data would make it zero).
        window: frames the running median is taken over.
        min_frames: frames needed before the estimate replaces the prior.

    Raises:
        InputError: a non-positive or non-finite value.
    """

    def __init__(
        self,
        known: float | None = None,
        *,
        prior: float = 0.5,
        floor: float = 0.02,
        window: int = 90,
        min_frames: int = 10,
    ) -> None:
        for name, value in (("pixel_sigma", known), ("noise prior", prior), ("noise floor", floor)):
            if value is not None and not (math.isfinite(value) and value > 0):
                raise InputError("argument", name, f"must be a positive number of pixels, got {value}")
        self.known = None if known is None else float(known)
        self.prior = float(prior)
        self.floor = float(floor)
        self.min_frames = int(min_frames)
        self._samples: deque[float] = deque(maxlen=int(window))  # in arrival order
        self._sorted: list[float] = []  # the same, sorted: the median each frame without sorting again
        self._value = self.known if self.known is not None else self.prior

    @property
    def value(self) -> float:
        """The noise to use now [px] (known, the prior, or the running estimate as of the last frame)."""
        return self._value

    def observe(self, cost: float, dof: int) -> None:
        """Add one frame's fit: ``||e||^2`` [px^2] of its markers and its redundancy ``2 m - k``."""
        if self.known is not None or dof < 1:
            return
        variance = cost / dof / (chi_square_quantile(dof, 0.5) / dof)
        if math.isfinite(variance):
            if len(self._samples) == self._samples.maxlen:
                del self._sorted[bisect.bisect_left(self._sorted, self._samples[0])]
            self._samples.append(variance)
            bisect.insort(self._sorted, variance)
            n = len(self._sorted)
            if n >= self.min_frames:
                median = self._sorted[n // 2] if n % 2 else 0.5 * (self._sorted[n // 2 - 1] + self._sorted[n // 2])
                self._value = max(self.floor, math.sqrt(median))
