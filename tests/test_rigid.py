"""SVD baseline: Kabsch against random rigid transforms, and the printer's drawer and distance checks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.estimate import kabsch

from .conftest import random_oblique_view


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), count=st.integers(3, 12))
def test_kabsch_recovers_a_rigid_transform(seed: int, count: int) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(0.0, 0.2, (count, 3))
    R = pin.exp3(rng.normal(0.0, 1.5, 3))
    p = rng.normal(0.0, 1.0, 3)
    R_hat, p_hat = kabsch(points, points @ R.T + p)
    np.testing.assert_allclose(R_hat, R, atol=1e-9)
    np.testing.assert_allclose(p_hat, p, atol=1e-9)
    assert np.linalg.det(R_hat) > 0.0


def test_baseline_on_the_printer(printer: vt.ArticulatedModel) -> None:
    baseline = vt.RigidBaseline(printer)
    assert baseline.base_markers == ("m0", "m1", "m2", "m3")
    assert baseline.distance_pairs == (("m4", "m5"),)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = random_oblique_view(printer, rng)
        positions = printer.marker_positions(q)
        estimate = baseline.fit(dict(zip(printer.marker_names, positions)))
        np.testing.assert_allclose(estimate.position, q[:3], atol=1e-9)
        assert abs(abs(estimate.quaternion_xyzw @ q[3:7]) - 1.0) < 1e-9
        assert estimate.joints["rack"] == np.float64(estimate.joints["rack"])
        assert abs(estimate.joints["rack"] - q[7]) < 1e-9
        assert abs(estimate.distances[("m4", "m5")] - q[8]) < 1e-9
        assert estimate.rms_m < 1e-9


def test_baseline_needs_three_base_markers(printer: vt.ArticulatedModel) -> None:
    positions = printer.marker_positions(printer.initial_guess)
    assert vt.RigidBaseline(printer).fit({"m0": positions[0], "m1": positions[1], "m4": positions[4]}) is None
