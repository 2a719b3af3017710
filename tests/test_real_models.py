"""Published robot and human URDFs (example-robot-data) as a user brings them, with layouts of our own.

The ISB human (36 revolute joints, arms 13 joints deep from the pelvis, STL meshes) with 48 rings, and
Talos (32 joints and 12 mimic gripper joints, ``package:///`` mesh URIs, ros_control transmissions)
with 100 rings: they load and track from named detections at their Cramer-Rao bound; the human's
start-up naming from the rings' centres and 3D never names a ring wrongly (``lost`` instead).
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.geometry import marker_visibility
from vvstrack.naming import Associator
from vvstrack.sim.synthetic import measure_rings

from . import real_models as rm

pytestmark = pytest.mark.skipif(rm.robot_data() is None, reason=rm.MISSING)

LAYOUTS = {"human": 48, "talos": 100}
FPS = 30.0


@pytest.fixture(scope="module", params=sorted(LAYOUTS))
def published(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    name = request.param
    return name, rm.load(tmp_path_factory.mktemp(name), name, LAYOUTS[name])


def _motion(model: vt.ArticulatedModel, name: str, rng: np.random.Generator):
    """q(t): a pose facing the camera, every joint swinging by up to 0.15 rad at its own slow rate."""
    q0 = rm.facing_configuration(model, name, rng, spread=0.2, turn=0.2)
    amplitude = rng.uniform(0.05, 0.15, len(model.joint_names))
    rate = rng.uniform(0.5, 1.5, len(model.joint_names))
    low = np.array([model.joint_limits[j][0] for j in model.joint_names])
    high = np.array([model.joint_limits[j][1] for j in model.joint_names])

    def q_of(t: float) -> np.ndarray:
        q = q0.copy()
        q[7:] = np.clip(q0[7:] + amplitude * np.sin(rate * t), low, high)
        return q

    return q_of


def test_published_models_track_at_their_bound_from_named_rings(published) -> None:
    """60 frames at 0.5 px: every frame an estimate (degraded only for what the rings in view leave open:
    joints unobserved or unchecked); after the first second, each parameter's RMS error within 1.25 of its
    Cramer-Rao bound (the parameters the rings in view determine to first order, within 0.02 rad or 2 cm:
    a head on three rings is not), and its published std honest: mean (e/std)^2 <= 2."""
    name, model = published
    camera = rm.MODELS[name].camera
    rng = np.random.default_rng(3)
    q_of = _motion(model, name, rng)
    estimator = vt.Estimator(model, camera, pixel_sigma=0.5, initial_guess=q_of(0.0))  # the naming's start: below
    errors, bounds, normalised = [], [], []
    for k in range(60):
        t = k / FPS
        q = q_of(t)
        seen = marker_visibility(model, camera, q).visible
        pixels = camera.project(model.marker_positions(q)) + rng.normal(0.0, 0.5, (len(model.markers), 2))
        named = {m: (float(u), float(v)) for m, (u, v), s in zip(model.marker_names, pixels, seen) if s}
        state = estimator.update(named, t)
        # degraded only for joints the rings in view leave open (the feet's rings hidden by the legs)
        layout = ("unobserved", "nothing checks")
        assert state.status == "ok" or all(r.startswith(layout) for r in state.reasons), (k, state.reasons)
        if t < 1.0:
            continue
        bound = np.diag(vt.cramer_rao_bound(model, camera, q, 0.5, visible=named))
        error = model.difference(q, state.q)
        errors.append(error)
        bounds.append(bound)
        normalised.append(error / np.sqrt(np.diag(state.covariance)))
    errors, bounds, normalised = np.array(errors), np.array(bounds), np.array(normalised)
    determined = np.all(np.isfinite(bounds), axis=0) & (np.sqrt(bounds.max(axis=0)) < 0.02)
    assert determined.sum() >= 0.5 * model.nv, determined.sum()
    ratio = np.sqrt(np.mean(errors**2, axis=0)[determined] / np.mean(bounds, axis=0)[determined])
    # 30 frames per parameter: the RMS of 30 draws is within 1.25 of sigma unless the fit is not efficient
    assert np.all(ratio <= 1.25), [
        (n, round(r, 2), float(np.mean(bounds[:, i])), float(np.mean(errors[:, i] ** 2)))
        for i, n, r in zip(np.flatnonzero(determined), np.array(model.parameter_names)[determined], ratio)
        if not r <= 1.25
    ]
    assert np.all(np.mean(normalised[:, determined] ** 2, axis=0) <= 2.0)


def test_the_start_up_naming_never_names_a_ring_of_the_human_wrongly(tmp_path) -> None:  # noqa: ANN001
    """Four random poses of the human, rings measured with their 3D (as ``vvstrack detect`` gives them), a
    1 s budget: no ring named wrongly, and within 1 GB of memory (the product of 13 joints' samples once
    took 24 GB). Talos is not held to it yet: 11 of 200 poses name a ring of a neighbouring chain link
    wrongly (docs/benchmarks.md, ``bench/naming.py --published``)."""
    name = "human"
    model = rm.load(tmp_path, name, LAYOUTS[name])
    camera = rm.MODELS[name].camera
    tracemalloc.start()
    associator = Associator(model, camera, budget_s=1.0, max_hypotheses=10**6)
    rng = np.random.default_rng(5)
    for _ in range(4):
        q = rm.facing_configuration(model, name, rng)
        seen = marker_visibility(model, camera, q).visible
        detections, truth = measure_rings(model, camera, q, rng, hidden=lambda i, seen=seen: not seen[i])
        associator.restart()
        found = associator.search(detections)
        wrong = [(a, b) for a, b in zip(found.names, truth) if a is not None and a != b]
        assert not wrong, (found.status, wrong)
        if found.status != "lost":
            assert found.status == "ok"
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 2**30, f"{peak / 2**20:.0f} MB"
