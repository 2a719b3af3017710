"""A humanoid of our own with 61 identical rings and 32 joints (``tests/humanoid.py``): named from nothing,
then tracked at the Cramer-Rao bound.

Truth: the simulated configurations; the rings the model's own geometry leaves in view
(:func:`~vvstrack.geometry.marker_visibility`, self-occlusion included); the bound at the detector's noise
measured in the same run.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.estimate.bounds import cramer_rao_bound
from vvstrack.geometry import marker_visibility
from vvstrack.naming import Associator
from vvstrack.sim.synthetic import measure_rings

from .humanoid import HUMANOID_IGNORED, humanoid_configuration, write_humanoid

CAMERA = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)
BUDGET_S = 0.8  # the naming search's CPU budget per frame for this many rings: within 1 s (bench/naming.py)
NOISE_PX = 0.3  # the detector's centre noise in the tracking test [px]
FRAMES = 1500  # tracked: some 570 are ok, 3 % of sampling spread on each ratio to the bound


@pytest.fixture(scope="module")
def humanoid(tmp_path_factory: pytest.TempPathFactory) -> vt.ArticulatedModel:
    return vt.ArticulatedModel.from_markers_file(write_humanoid(Path(tmp_path_factory.mktemp("humanoid"))))


def test_the_humanoid_has_its_size(humanoid: vt.ArticulatedModel) -> None:
    assert len(humanoid.joint_names) >= 30 and len(humanoid.markers) >= 60
    assert set(HUMANOID_IGNORED) <= set(humanoid.joint_names)


def test_a_wrist_seen_through_one_ring_is_not_checked(humanoid: vt.ArticulatedModel) -> None:
    """A two-axis wrist seen through one ring has two solutions: both fit every ring exactly, so the frame
    is not ``ok`` and the reason names the wrist's joints; a second ring on the hand checks them.

    Truth: the second solution, found by a least-squares solve of the ring's projection over the two wrist
    joints alone (scipy) from the first solution mirrored.
    """
    from scipy.optimize import least_squares

    q = humanoid_configuration(humanoid, np.random.default_rng(0), spread=0.3, turn=0.2)
    wrist = [7 + humanoid.joint_names.index(name) for name in ("rhand_z", "rhand_y")]
    ring = humanoid.marker_index["rhand_0"]
    pixels = CAMERA.project(humanoid.marker_positions(q))

    def ring_error(angles: np.ndarray) -> np.ndarray:
        other = q.copy()
        other[wrist] = angles
        return CAMERA.project(humanoid.marker_positions(other))[ring] - pixels[ring]

    twins = [least_squares(ring_error, q[wrist] + offset).x for offset in ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))]
    twin = max(twins, key=lambda angles: float(np.abs(angles - q[wrist]).max()))
    assert np.abs(ring_error(twin)).max() < 1e-6 and np.abs(twin - q[wrist]).max() > 0.3  # another solution
    for seen, checked in ((("rhand_0",), False), (("rhand_0", "rhand_1"), True)):
        measured = pixels.copy()
        hidden = [n for n in humanoid.marker_names if n.startswith("rhand") and n not in seen]
        measured[[humanoid.marker_index[n] for n in hidden]] = np.nan
        estimator = vt.Estimator(humanoid, CAMERA, pixel_sigma=0.3)
        estimator.reset(q)
        state = estimator.update(measured, 0.0)
        assert np.abs(humanoid.difference(q, state.q)).max() < 1e-6
        unchecked = [reason for reason in state.reasons if reason.startswith("nothing checks")]
        if checked:
            assert state.status == "ok", state.reasons
        else:
            assert state.status == "degraded" and unchecked == [
                "nothing checks rhand_z, rhand_y: the rings that fix them fix nothing else"
            ], state.reasons


@pytest.mark.slow
def test_random_poses_are_named_from_nothing_and_never_wrongly(humanoid: vt.ArticulatedModel) -> None:
    """Random poses, far arm behind the chest, legs crossing: ``ok`` namings are never wrong, most are ``ok``."""
    associator = Associator(humanoid, CAMERA, budget_s=BUDGET_S, max_hypotheses=10**6)
    rng = np.random.default_rng(11)
    right = 0
    poses = 24
    for _ in range(poses):
        q = humanoid_configuration(humanoid, rng)
        seen = marker_visibility(humanoid, CAMERA, q).visible
        detections, truth = measure_rings(humanoid, CAMERA, q, rng, hidden=lambda i, seen=seen: not seen[i])
        associator.restart()  # independent poses
        found = associator.search(detections)
        if found.status == "ok":
            wrong = [(name, true) for name, true in zip(found.names, truth) if name is not None and name != true]
            assert not wrong
            assert sum(name is not None for name in found.names) >= 0.5 * len(truth)  # decisive
            right += 1
        else:
            assert found.status == "lost" and not found.complete  # the budget, never a guess
    print(f"{right} of {poses} poses named right")
    assert right >= 0.8 * poses  # 23 here; 97.5-99 % over 2 x 200 poses in bench/naming.py, none wrong


def test_a_foot_is_not_named_through_a_hidden_shin_for_the_other_foots_rings(humanoid: vt.ArticulatedModel) -> None:
    """The right shin hidden, its knee free: the right foot fits the left foot's rings, but the shin would be in
    view there and no ring is where it would be, so the foot is left unnamed (``bench/naming.py``'s pose 22,
    seed 2, searched with no budget: without the rule it came out ``ok`` with the feet swapped)."""
    rng = np.random.default_rng(2)
    for _ in range(23):
        q = humanoid_configuration(humanoid, rng)
        seen = marker_visibility(humanoid, CAMERA, q).visible
        detections, truth = measure_rings(humanoid, CAMERA, q, rng, hidden=lambda i, seen=seen: not seen[i])
    assert not any(name.startswith(("rshin", "rfoot")) for name in truth)  # the right leg below the knee hidden
    found = Associator(humanoid, CAMERA, max_hypotheses=10**6).search(detections, budget_s=math.inf)
    assert found.status == "ok"
    assert all(name is None or name == true for name, true in zip(found.names, truth))
    assert sum(name is not None for name in found.names) >= 0.75 * len(truth)


def _motion(humanoid: vt.ArticulatedModel, frames: int) -> list[np.ndarray]:
    """A humanoid swaying slowly, its joints each on its own slow sine (the fingers still).

    It starts from a pose the search names (seed 0; ten of twelve seeds are named on a rendered first frame,
    the other two need the next frames: random poses are the other test's).
    """
    rng = np.random.default_rng(0)
    start = humanoid_configuration(humanoid, rng, spread=0.3, turn=0.2)
    phases = rng.uniform(0, 2 * np.pi, humanoid.nq - 7)
    path = []
    for k in range(frames):
        q = start.copy()
        t = k / 30
        for j, name in enumerate(humanoid.joint_names):
            if name not in HUMANOID_IGNORED:
                q[7 + j] += 0.15 * np.sin(0.8 * t + phases[j])
        q[0] += 0.03 * np.sin(0.5 * t)
        path.append(q)
    return path


@pytest.mark.slow
def test_the_humanoid_is_tracked_at_its_bound(humanoid: vt.ArticulatedModel) -> None:
    """From the naming of the first frame: base and observed joints at their bound, frames ``ok`` once every
    estimated joint is seen (the ring-less fingers are declared ignored).

    The rings are measured with independent centre noise (``measure_rings``) rather than rendered: the
    renderer's errors are below 0.03 px and repeat from frame to frame, which no bound describes.
    """
    path = _motion(humanoid, FRAMES)
    associator = Associator(humanoid, CAMERA, budget_s=BUDGET_S, max_hypotheses=10**6)
    tracker = vt.Tracker(humanoid, CAMERA, associator=associator)
    results = []
    rng = np.random.default_rng(6)
    for k, q in enumerate(path):
        seen = marker_visibility(humanoid, CAMERA, q).visible
        detections, _ = measure_rings(humanoid, CAMERA, q, rng, centre_noise_px=NOISE_PX,
                                      hidden=lambda i, seen=seen: not seen[i])  # fmt: skip
        results.append(tracker.process_detections(detections, k / 30))
    assert all(result.state.status.has_estimate for result in results[5:])
    for result in results:
        assert not any(name in reason for reason in result.state.reasons for name in HUMANOID_IGNORED)
    residuals = []
    for result, q in zip(results, path):
        truth = CAMERA.project(humanoid.marker_positions(q))
        for marker, (u, v) in result.named().items():
            residuals.append(np.array([u, v]) - truth[humanoid.marker_index[marker]])
        assert max((np.linalg.norm(r) for r in residuals[-len(result.named()) :]), default=0.0) < 2.0  # never wrong
    sigma = float(np.sqrt(np.mean(np.square(residuals))))
    errors, variances = [], []
    ok = [result.status == "ok" for result in results]
    for result, q, good in zip(results[10:], path[10:], ok[10:]):
        if good:
            errors.append(humanoid.difference(q, result.state.q))
            bound = cramer_rao_bound(humanoid, CAMERA, q, sigma, visible=result.named(), locked=HUMANOID_IGNORED)
            variances.append(np.diag(bound))
    print(f"{sum(ok)} of {len(ok)} frames ok, detector noise {sigma:.3f} px")
    assert len(errors) >= 400
    estimated = [k for k, name in enumerate(humanoid.joint_names) if name not in HUMANOID_IGNORED]
    columns = list(range(6)) + [6 + k for k in estimated]
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)[columns] / np.mean(variances, axis=0)[columns])
    print("RMS / bound:", np.round(ratio, 2), f"median {np.median(ratio):.2f}")
    assert np.all((ratio > 0.9) & (ratio < 1.15)), np.round(ratio, 3)  # 0.93-1.09 measured
    assert 0.95 < np.median(ratio) < 1.05
