"""The pixel noise that the tests and the covariance assume: given by the user, or measured from the fits.

A known detector noise (``pixel_sigma``) is used as is. Otherwise the noise is estimated from the
residuals of the recent frames. Each frame with redundancy gives two estimates of sigma^2:

- ``(||e||^2 - E_model) / dof``, the residual net of what the declared errors of the camera and the
  markers leave in it (unbiased for sigma^2 when they are as declared; larger when the files are worse
  than they say, and then it takes their excess as noise, which keeps the tests and the covariance
  honest);
- ``||e_k - e_{k-1}||^2 / (2 dof)`` when the same markers were fitted in the last frame: a camera or
  placement error is the same in both frames and cancels, the detector's noise does not. It keeps the
  estimate from falling below the detector's noise when the declared errors are larger than the real ones.

Each is divided by the median of ``chi2_dof / dof`` so that its running median over the last frames
estimates sigma^2 without bias; the larger of the two medians is the estimate. A median over frames
ignores the frames a wrong marker spoils (as long as they are fewer than half); the estimate never goes
below a floor. Until enough frames are seen the prior is used.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

from ..exceptions import InputError
from .checks import chi_square_quantile


class _RunningMedian:
    """The median of the last ``window`` values, kept sorted so that each frame costs a bisection."""

    def __init__(self, window: int) -> None:
        self._values: deque[float] = deque(maxlen=window)  # in arrival order
        self._sorted: list[float] = []

    def __len__(self) -> int:
        return len(self._sorted)

    def add(self, value: float) -> None:
        if len(self._values) == self._values.maxlen:
            del self._sorted[bisect.bisect_left(self._sorted, self._values[0])]
        self._values.append(value)
        bisect.insort(self._sorted, value)

    @property
    def median(self) -> float:
        n = len(self._sorted)
        return self._sorted[n // 2] if n % 2 else 0.5 * (self._sorted[n // 2 - 1] + self._sorted[n // 2])


class NoiseScale:
    """Pixel noise per coordinate [px]: known, or a running robust estimate from the fits' residuals.

    Args:
        known: the detector noise if known [px]; None to estimate it.
        prior: the estimate before ``min_frames`` frames are seen [px].
        floor: the estimate never goes below this [px] (noise-free synthetic data would make it zero).
        window: frames the running medians are taken over.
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
        self._residuals = _RunningMedian(int(window))  # sigma^2 from each frame's residual, net of the model's
        self._changes = _RunningMedian(int(window))  # sigma^2 from the change of the residual between frames
        self._value = self.known if self.known is not None else self.prior

    @property
    def value(self) -> float:
        """The noise to use now [px] (known, the prior, or the running estimate as of the last frame)."""
        return self._value

    def observe(self, cost: float, dof: int, change: float | None = None) -> None:
        """Add one frame's fit.

        Args:
            cost: ``||e||^2`` of its markers net of what the model's declared errors leave in it [px^2].
            dof: its redundancy ``2 m - k``.
            change: ``||e_k - e_{k-1}||^2`` [px^2] if the last frame fitted the same markers, else None.
        """
        if self.known is not None or dof < 1:
            return
        unbiased = chi_square_quantile(dof, 0.5) / dof  # the median of chi2_dof / dof
        variance = cost / dof / unbiased
        if not math.isfinite(variance):
            return
        self._residuals.add(variance)
        if change is not None and math.isfinite(change):
            self._changes.add(0.5 * change / dof / unbiased)
        if len(self._residuals) >= self.min_frames:
            median = self._residuals.median
            if len(self._changes) >= self.min_frames:
                median = max(median, self._changes.median)
            self._value = max(self.floor, math.sqrt(median))
