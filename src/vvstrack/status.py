"""The status of an estimate, or of a naming: one vocabulary for the estimator, the tracker and the files."""

from __future__ import annotations

from enum import Enum


class Status(str, Enum):
    """What an estimate can be trusted for.

    The members are strings, so ``status == "ok"`` holds and the CSV and bag files carry the value.

    - ``OK``: checked: a redundant, consistent inlier set, every estimated joint observed.
    - ``DEGRADED``: an estimate, but not a checked one (a joint unobserved, no redundancy, a failed
      consistency or innovation test, markers rejected below redundancy, a rank-deficient problem).
    - ``LOST``: no estimate for this frame (too few markers, no fit, an implausible solution).
    - ``AMBIGUOUS``: the rings could be named in two ways that fit equally well: no estimate is given.
    """

    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"
    AMBIGUOUS = "ambiguous"

    def __str__(self) -> str:
        return self.value

    @property
    def has_estimate(self) -> bool:
        """``ok`` and ``degraded`` carry a pose; ``lost`` and ``ambiguous`` do not."""
        return self in (Status.OK, Status.DEGRADED)
