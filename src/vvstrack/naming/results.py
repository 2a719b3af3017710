"""What the naming returns: a tracked frame's names, a searched frame's association."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..status import Status


class Naming(NamedTuple):
    """Names of one frame's detections while tracking.

    Attributes:
        names: per detection, the marker it is, or None.
        withheld: markers seen but left unnamed because two detections fit them as well.
    """

    names: tuple[str | None, ...]
    withheld: tuple[str, ...] = ()


@dataclass(frozen=True)
class Association:
    """Names of one frame's detections.

    Attributes:
        names: per detection, the model marker it is, or None (a distractor, an unmodelled ring, or a
            ring whose name is ambiguous).
        status: ``ok`` (one naming explains the detections best), ``ambiguous`` (another naming is as
            good within the margin; ``names`` is then the best but must not be trusted), ``lost`` (no
            naming explains at least three markers, or the budget ran out first).
        q: the configuration solved with the best naming (7 + n,), or None.
        error_px: RMS reprojection error of that solution [px].
        runner_up_chi2: chi-square gap between the best and the best differently-named solution with
            as many markers (inf when there is none).
        hypotheses: how many namings were solved.
        ambiguous_markers: markers left unnamed because two of their namings fit as well.
        complete: False when the budget ran out before every hypothesis was tried.
    """

    names: tuple[str | None, ...]
    status: Status
    q: np.ndarray | None = None
    error_px: float = math.nan
    runner_up_chi2: float = math.inf
    hypotheses: int = 0
    ambiguous_markers: tuple[str, ...] = ()
    complete: bool = True

    def named(self, centres: np.ndarray) -> dict[str, tuple[float, float]]:
        """Marker name -> (u, v) [px] of the named detections."""
        return {name: (float(c[0]), float(c[1])) for name, c in zip(self.names, centres) if name is not None}
