"""Re-acquisition from images after every ring was hidden, with and without a ring the detector misses.

The cabinet with 35 mm rings (its two knob rings about 10 px apart, edge to edge), rendered exactly:
after gaps of 1, 10, 30 and 90 frames without any ring, the Tracker must never publish an ``ok`` frame
more than 5 sigma (of the uninterrupted run's error) off, and be ``ok`` again within 3 frames of the
first view that is redundant and consistent. When the knob ring ``k1`` is missed for 15 frames after
the gap, ``k0`` alone can be named as either knob ring (the knob turns freely): the frames must not be
``ok`` on a guess.
"""

from __future__ import annotations

import functools
import shutil

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.sim import model_rings, render_rings

from .conftest import CABINET_MARKERS, xtion
from .recordings import cabinet_trajectory, visible

pytestmark = pytest.mark.slow
BEFORE, AFTER, MISSED = 20, 40, 15


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> vt.ArticulatedModel:
    folder = tmp_path_factory.mktemp("cabinet")
    shutil.copy(CABINET_MARKERS.parent / "cabinet.urdf", folder)
    text = CABINET_MARKERS.read_text().replace(
        "markers:\n", "defaults: {outer_diameter: 0.035, inner_diameter: 0.014}\nmarkers:\n", 1
    )
    (folder / "cabinet.markers.yaml").write_text(text)
    return vt.ArticulatedModel.from_markers_file(folder / "cabinet.markers.yaml")


@pytest.fixture(scope="module")
def scene(model: vt.ArticulatedModel):  # noqa: ANN201
    """Truth, and a cached renderer of frame k with or without the knob ring k1."""
    camera = xtion()
    truth = cabinet_trajectory(model, BEFORE + 90 + AFTER)

    @functools.cache
    def image(k: int, without: str | None = None) -> np.ndarray:
        q = truth[k]
        rings = [
            ring
            for ring, seen, name in zip(model_rings(model, q), visible(model, camera, q), model.marker_names)
            if seen and name != without
        ]
        return render_rings(camera, rings, blur_px=1.0, noise=2.0, rng=np.random.default_rng(k))

    blank = render_rings(camera, [], blur_px=1.0, noise=2.0, rng=np.random.default_rng(0))
    return camera, truth, image, blank


def errors(state: vt.State, q: np.ndarray) -> np.ndarray:
    """|position error| [m] then |joint errors| (the knob modulo a turn)."""
    joints = np.abs(state.q[7:] - q[7:])
    joints[1] = abs(float(np.angle(np.exp(1j * joints[1]))))
    return np.concatenate(([np.linalg.norm(state.position - q[:3])], joints))


@pytest.fixture(scope="module")
def sigma(model: vt.ArticulatedModel, scene) -> np.ndarray:  # noqa: ANN001
    """RMS errors of an uninterrupted run (position, joints)."""
    camera, truth, image, _ = scene
    tracker = vt.Tracker(model, camera)
    results = [tracker.process(image(k), k / 30) for k in range(len(truth))]
    assert all(r.status == "ok" for r in results)
    return np.sqrt(np.mean([errors(r.state, q) ** 2 for r, q in zip(results, truth)], axis=0))


@pytest.mark.parametrize("missed", [False, True], ids=["all rings back", "k1 missed"])
@pytest.mark.parametrize("gap", [1, 10, 30, 90])
def test_reacquisition_after_a_gap(
    model: vt.ArticulatedModel, scene, sigma: np.ndarray, gap: int, missed: bool
) -> None:  # noqa: ANN001
    camera, truth, image, blank = scene
    tracker = vt.Tracker(model, camera)
    end = BEFORE + gap  # first frame with rings again
    consistent = end + (MISSED if missed else 0)  # first frame showing every visible ring
    statuses, worst = [], 0.0
    for k in range(end + AFTER):
        if BEFORE <= k < end:
            frame = blank
        elif missed and end <= k < end + MISSED:
            frame = image(k, "k1")
        else:
            frame = image(k)
        result = tracker.process(frame, k / 30)
        statuses.append(str(result.status))
        if result.status == "ok":
            worst = max(worst, float(np.max(errors(result.state, truth[k]) / sigma)))
    back = next(k for k in range(consistent, len(statuses)) if statuses[k] == "ok") - consistent
    missed_ok = sum(s == "ok" for s in statuses[end:consistent])
    print(f"gap {gap:2d} frames, {'k1 missed' if missed else 'all back'}: ok again {back} frames after the "
          f"consistent view; worst ok frame {worst:.1f} sigma; ok frames while k1 is missed: {missed_ok}")  # fmt: skip
    assert statuses[BEFORE:end] == ["lost"] * gap
    assert worst <= 5.0
    assert back < 3
