"""Deprecated: the naming moved to :mod:`vvstrack.naming`; this module re-exports its public names.

``from vvstrack.associate import Associator`` keeps working, with a ``PendingDeprecationWarning`` naming
the replacement (``from vvstrack.naming import Associator``): pending, silent outside tests, until the
benchmarks and test helpers that still import this module have moved (a ``DeprecationWarning`` would be
printed by the scripts they run as ``__main__``).
"""

from __future__ import annotations

import warnings

from .naming import Association, Associator, Naming

__all__ = ["Association", "Associator", "Naming"]

warnings.warn(
    "vvstrack.associate is deprecated: import Associator, Association and Naming from vvstrack.naming",
    PendingDeprecationWarning,
    stacklevel=2,
)
