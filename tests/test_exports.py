"""Every public name resolves (``from vvstrack import *`` works), in every package."""

from __future__ import annotations

import importlib

import pytest


@pytest.mark.parametrize(
    "module", ["vvstrack", "vvstrack.data", "vvstrack.detect", "vvstrack.estimate", "vvstrack.io", "vvstrack.sim"]
)
def test_all_names_resolve(module: str) -> None:
    package = importlib.import_module(module)
    for name in package.__all__:
        assert getattr(package, name) is not None, name
