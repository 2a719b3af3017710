"""The naming package's public face: what ``vvstrack.naming`` exports, and the deprecated ``vvstrack.associate``."""

from __future__ import annotations

import importlib

import pytest

import vvstrack.naming as naming


def test_every_name_in_all_resolves() -> None:
    assert naming.__all__ == ["Association", "Associator", "Naming"]
    for name in naming.__all__:
        assert getattr(naming, name).__module__.startswith("vvstrack.naming.")


def test_the_old_module_warns_with_the_replacement_and_re_exports_the_same_objects() -> None:
    import vvstrack.associate as associate

    with pytest.warns(PendingDeprecationWarning, match="Associator, Association and Naming from vvstrack.naming"):
        associate = importlib.reload(associate)
    assert associate.__all__ == naming.__all__
    for name in naming.__all__:
        assert getattr(associate, name) is getattr(naming, name)
