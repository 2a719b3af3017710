"""Every public name resolves (``from vvstrack import *`` works), in every package."""

from __future__ import annotations

import importlib

import pytest


@pytest.mark.parametrize("module", ["vvstrack", "vvstrack.detect", "vvstrack.estimate", "vvstrack.io", "vvstrack.sim"])
def test_all_names_resolve(module: str) -> None:
    package = importlib.import_module(module)
    for name in package.__all__:
        assert getattr(package, name) is not None, name


def test_demo_runs_and_writes_its_files(tmp_path) -> None:
    from vvstrack.demo import run_demo

    summary = run_demo(tmp_path, seconds=4.0, render=False)
    for name in ("estimates.csv", "estimates-paper.csv", "detections.csv", "truth.csv"):
        assert (tmp_path / name).stat().st_size > 0
    assert summary["converge"]["position_mm"] < 10.0
    assert summary["converge"]["distance_mm"] < 5.0
