"""The naming's acceptance rules (:mod:`vvstrack.naming.rules`): each switched off names a scene wrongly.

A rule is switched off by replacing its predicate with one that always accepts; the scene is one of
``bench/naming.py``'s random poses of the 61-ring humanoid (``tests/humanoid.py``, the rings its own
geometry leaves in view, measured with their 3D), searched with no time budget so that the outcome is
the search's alone. With the rule the scene is named with no wrong name; without it, with some.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect import Detections
from vvstrack.geometry import marker_visibility
from vvstrack.naming import Association, Associator, rules
from vvstrack.sim.synthetic import measure_rings

from .humanoid import humanoid_configuration, write_humanoid

CAMERA = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)  # bench/naming.py's humanoid camera


@pytest.fixture(scope="module")
def humanoid(tmp_path_factory: pytest.TempPathFactory) -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(write_humanoid(Path(tmp_path_factory.mktemp("humanoid"))))


def humanoid_pose(model: vt.ArticulatedModel, seed: int, index: int) -> tuple[Detections, tuple[str, ...]]:
    """The rings in view of ``bench/naming.py``'s random pose ``index`` (from 0) of ``seed``, and their names."""
    rng = np.random.default_rng(seed)
    for _ in range(index + 1):
        q = humanoid_configuration(model, rng)
        seen = marker_visibility(model, CAMERA, q).visible
        detections, truth = measure_rings(model, CAMERA, q, rng, hidden=lambda i, seen=seen: not seen[i])
    return detections, truth


def wrong_names(found: Association, truth: tuple[str, ...]) -> list[tuple[str, str]]:
    """(name given, true name) of every ring named wrongly."""
    return [(name, true) for name, true in zip(found.names, truth) if name is not None and name != true]


def never_refuses(rule: str) -> Callable[..., Any]:
    """The rule's predicate replaced by one that accepts everything it is asked."""
    refusals: dict[str, Callable[..., Any]] = {
        "seen_between": lambda *args: False,  # no link between is ever seen
    }
    return refusals[rule]


@pytest.mark.slow
@pytest.mark.parametrize(
    "rule, seed, index",
    [
        ("seen_between", 2, 22),  # the right shin hidden: the right foot takes the left foot's rings
    ],
)
def test_a_rule_switched_off_names_its_scene_wrongly(
    humanoid: vt.ArticulatedModel, monkeypatch: pytest.MonkeyPatch, rule: str, seed: int, index: int
) -> None:
    detections, truth = humanoid_pose(humanoid, seed, index)

    def search() -> Association:
        return Associator(humanoid, CAMERA, max_hypotheses=3000).search(detections, budget_s=math.inf)

    kept = search()
    assert kept.status == "ok" and not wrong_names(kept, truth)
    monkeypatch.setattr(rules, rule, never_refuses(rule))
    switched_off = search()
    assert wrong_names(switched_off, truth), f"{rule} off: {switched_off.status}, no ring named wrongly"
