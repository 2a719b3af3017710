r"""Robust losses on the per-marker reprojection error: M-estimators for iteratively reweighted least squares.

A loss is applied to each marker's residual norm in units of the noise scale, ``r = ||e_i|| / s``; the
solver minimises :math:`\sum_i s^2 \rho(r_i)` by reweighting the normal equations with
:math:`w(r) = \rho'(r) / r` (Zhang's IRLS; Comport et al. 2006 for virtual visual servoing). The loss
is a wrapper around the squared error, not a branch of the solver. The compiled solver implements the
four losses here by name (:attr:`RobustLoss.name`, :attr:`RobustLoss.parameter`); the Python methods
serve the estimator's own bookkeeping (scores of start-up candidates, paper mode's weights).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..exceptions import InputError


def _check_positive(value: float, name: str) -> None:
    if not value > 0:
        raise InputError("argument", name, f"must be positive, got {value}")


class RobustLoss(ABC):
    """rho(r) of a normalised residual norm r >= 0, with rho(r) ~ r^2 / 2 near 0."""

    #: The loss's name in the compiled solver.
    name: ClassVar[str]

    @property
    @abstractmethod
    def parameter(self) -> float:
        """The loss's one parameter, in noise units (its knee, scale or cut-off)."""

    @abstractmethod
    def rho(self, r: np.ndarray) -> np.ndarray:
        """The loss of each residual (same shape)."""

    @abstractmethod
    def weight(self, r: np.ndarray) -> np.ndarray:
        """IRLS weight ``rho'(r) / r`` in [0, 1] (1 at r = 0)."""


@dataclass(frozen=True)
class SquaredLoss(RobustLoss):
    """Ordinary least squares: rho(r) = r^2 / 2, every weight 1."""

    name: ClassVar[str] = "squared"

    @property
    def parameter(self) -> float:  # noqa: D102
        return 1.0

    def rho(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return 0.5 * r * r

    def weight(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return np.ones_like(r)


@dataclass(frozen=True)
class HuberLoss(RobustLoss):
    """Quadratic up to ``k``, linear beyond: bounded influence, convex.

    Args:
        k: the knee, in noise units (1.345 gives 95 % efficiency on Gaussian noise).
    """

    k: float = 1.345
    name: ClassVar[str] = "huber"

    @property
    def parameter(self) -> float:  # noqa: D102
        return self.k

    def __post_init__(self) -> None:
        _check_positive(self.k, "HuberLoss.k")

    def rho(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return np.where(r <= self.k, 0.5 * r * r, self.k * (r - 0.5 * self.k))

    def weight(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return np.where(r <= self.k, 1.0, self.k / np.maximum(r, 1e-300))


@dataclass(frozen=True)
class CauchyLoss(RobustLoss):
    r"""Cauchy (Lorentzian): :math:`\rho(r) = c^2/2 \log(1 + (r/c)^2)`; gross errors get weight ~ (c/r)^2.

    Args:
        c: the scale, in noise units (2.385 gives 95 % efficiency on Gaussian noise).
    """

    c: float = 2.385
    name: ClassVar[str] = "cauchy"

    @property
    def parameter(self) -> float:  # noqa: D102
        return self.c

    def __post_init__(self) -> None:
        _check_positive(self.c, "CauchyLoss.c")

    def rho(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return 0.5 * self.c * self.c * np.log1p((r / self.c) ** 2)

    def weight(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        return 1.0 / (1.0 + (r / self.c) ** 2)


@dataclass(frozen=True)
class TukeyLoss(RobustLoss):
    """Tukey's biweight: redescending, residuals beyond ``c`` get weight 0.

    Args:
        c: the cut-off, in noise units (4.685 gives 95 % efficiency on Gaussian noise).
    """

    c: float = 4.685
    name: ClassVar[str] = "tukey"

    @property
    def parameter(self) -> float:  # noqa: D102
        return self.c

    def __post_init__(self) -> None:
        _check_positive(self.c, "TukeyLoss.c")

    def rho(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        u = np.minimum(r / self.c, 1.0)
        return self.c * self.c / 6.0 * (1.0 - (1.0 - u * u) ** 3)

    def weight(self, r: np.ndarray) -> np.ndarray:  # noqa: D102
        u = r / self.c
        return np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
