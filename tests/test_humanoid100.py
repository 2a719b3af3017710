"""Issue 27's must-show: a humanoid of 100 identical rings, 31 body joints and 22 mimic finger joints
(``tests/humanoid100.py``), tracked from centres alone: never a wrong name in a frame with an estimate.

Truth: the simulated configurations; the rings the model's own geometry leaves in view
(:func:`~vvstrack.geometry.marker_visibility`, self-occlusion included) and inside the image; which marker
each detected centre is the projection of.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect.detections import Detections
from vvstrack.geometry import marker_visibility
from vvstrack.naming import Associator

from .humanoid100 import humanoid100_configuration, write_humanoid100

CAMERA = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)
NOISE_PX = 0.3  # the detector's centre noise [px]
FRAMES = 80


@pytest.fixture(scope="module")
def humanoid100(tmp_path_factory: pytest.TempPathFactory) -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(write_humanoid100(Path(tmp_path_factory.mktemp("humanoid100"))))


def test_the_humanoid_has_its_size(humanoid100: vt.ArticulatedModel) -> None:
    body = [name for name in humanoid100.joint_names if not name.endswith("index0_joint")]
    assert len(body) == 31 and len(humanoid100.mimic_joints) == 22 and len(humanoid100.markers) == 100
    assert len({marker.outer_diameter for marker in humanoid100.markers}) == 1  # identical rings


def _motion(model: vt.ArticulatedModel, frames: int, seed: int) -> list[np.ndarray]:
    """A slow sway: each free joint on its own slow sine about a random start, the body drifting sideways."""
    rng = np.random.default_rng(seed)
    start = humanoid100_configuration(model, rng)
    phases = rng.uniform(0, 2 * np.pi, model.nq - 7)
    path = []
    for k in range(frames):
        t = k / 30
        q = start.copy()
        q[7:] += 0.15 * np.sin(0.8 * t + phases)
        q[0] += 0.03 * np.sin(0.5 * t)
        path.append(q)
    return path


def _centres(model: vt.ArticulatedModel, q: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, list[str]]:
    """The centres of the rings in view (whole inside the image, facing the camera, not hidden), shuffled,
    with 0.3 px of noise; and the marker each one is."""
    pixels = CAMERA.project(model.marker_positions(q))
    seen = marker_visibility(model, CAMERA, q).visible
    margin = 10.0
    inside = (pixels[:, 0] > margin) & (pixels[:, 0] < CAMERA.width - margin)
    inside &= (pixels[:, 1] > margin) & (pixels[:, 1] < CAMERA.height - margin)
    rows = rng.permutation(np.flatnonzero(seen & inside))
    centres = pixels[rows] + rng.normal(0.0, NOISE_PX, (len(rows), 2))
    return centres, [model.marker_names[i] for i in rows]


def track_from_centres(
    model: vt.ArticulatedModel, frames: int = FRAMES, seed: int = 0, budget_s: float = 0.02, named: int = 0
) -> dict[str, int]:
    """Frames ``ok`` / ``degraded`` / ``lost`` and the wrong names in the frames with an estimate, from
    centres alone after the first ``named`` frames (given named: the tracker then follows and grows the
    naming from centres alone; those frames are not counted).

    A ring named m is wrong unless it is m's projection: m is the marker it was simulated from, its centre
    within 3 px of m's true projection and no other ring in view projected closer (a hidden ring's
    projection may lie nearer: it is not in the image).
    """
    tracker = vt.Tracker(model, CAMERA, associator=Associator(model, CAMERA, budget_s=budget_s, max_hypotheses=10**6))
    rng = np.random.default_rng(seed + 100)
    counts = {"ok": 0, "degraded": 0, "lost": 0, "wrong": 0, "named": 0}
    for k, q in enumerate(_motion(model, frames, seed)):
        centres, truth = _centres(model, q, rng)
        if k < named:
            tracker.process_named(dict(zip(truth, map(tuple, centres))), k / 30)
            continue
        result = tracker.process_detections(Detections.from_centres(centres), k / 30)
        status = str(result.status)
        counts[status if status in counts else "lost"] += 1
        if not result.state.status.has_estimate:
            continue
        in_view = [model.marker_index[true] for true in truth]
        projected = CAMERA.project(model.marker_positions(q))[in_view]
        for name, centre, true in zip(result.names, centres, truth):
            if name is None:
                continue
            counts["named"] += 1
            distances = np.linalg.norm(projected - centre, axis=1)
            nearest = truth[int(np.argmin(distances))]
            counts["wrong"] += not (name == true == nearest and distances[truth.index(name)] < 3.0)
    return counts


@pytest.mark.slow
def test_the_100_ring_humanoid_from_centres_alone_is_never_named_wrongly(humanoid100: vt.ArticulatedModel) -> None:
    """From centres alone, no ``ok`` or ``degraded`` frame has a wrong name: ``lost`` instead.

    From nothing, the search finds no naming it can claim: every frame ``lost`` here (also seeds 3 and 4 at
    a 0.3 s budget per search, and lone start-up searches of seeds 0-5 at 1 s). After ten named frames the
    tracker follows and grows the naming from centres alone: every frame has an estimate, none a wrong name
    (seeds 0-7, 70-90 frames each: 0 wrong of 37,292 names).
    """
    counts = track_from_centres(humanoid100)
    print("from nothing:", counts)
    assert counts["ok"] + counts["degraded"] + counts["lost"] == FRAMES
    assert counts["wrong"] == 0, counts
    for seed in (3, 4, 5):
        counts = track_from_centres(humanoid100, frames=100, seed=seed, named=10)
        print(f"after 10 named frames, seed {seed}:", counts)
        assert counts["wrong"] == 0, counts
        assert counts["ok"] + counts["degraded"] == 90 and counts["named"] >= 40 * 90, counts
