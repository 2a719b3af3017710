"""Conics of ring markers: the projective centre of two concentric circles, against the projected centre."""

from __future__ import annotations

import numpy as np
import pytest

from vvstrack.detect.conics import ellipses_from_conics, projective_centres
from vvstrack.rotations import matrix_from_rotation_vector

from .conftest import xtion


def circle_conic(K: np.ndarray, R: np.ndarray, t: np.ndarray, radius: float) -> np.ndarray:
    """The image conic of a circle of ``radius`` at the origin of a plane (R, t) seen through K: exact."""
    H = K @ np.column_stack((R[:, 0], R[:, 1], t))  # plane (x, y, 1) -> image
    C = np.diag([1.0, 1.0, -(radius**2)])
    H_inv = np.linalg.inv(H)
    return H_inv.T @ C @ H_inv


@pytest.mark.parametrize("tilt_deg", [0, 15, 30, 45, 60, 75])
def test_projective_centre_is_the_projected_centre(tilt_deg: float) -> None:
    camera = xtion()
    K = camera.matrix
    rng = np.random.default_rng(tilt_deg)
    for _ in range(20):
        axis = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0])
        R = matrix_from_rotation_vector(np.radians(tilt_deg) * axis) @ matrix_from_rotation_vector(
            [0, 0, rng.uniform(0, 6)]
        )
        t = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), rng.uniform(0.25, 1.0)])
        outer, inner = circle_conic(K, R, t, 0.02), circle_conic(K, R, t, 0.008)
        centre = projective_centres(outer[None], inner[None])[0]
        truth = camera.project(t[None])[0]
        np.testing.assert_allclose(centre, truth, atol=1e-7)
        if tilt_deg >= 45:  # and the ellipse centre is not it
            ellipse_centre = ellipses_from_conics(outer[None])[0][0]
            assert np.linalg.norm(ellipse_centre - truth) > 1e-3
