"""Lines of sight and ring normals: the small geometry the naming's stages share."""

from __future__ import annotations

import math

import numpy as np

#: Within this of facing the camera a ring's normal is not told from its marker's [deg] (its tilt is
#: measured worst there: ``bench/naming.py`` reports the rings' normal errors).
FRONTAL_DEG = 15.0
FRONTAL_COSINE = math.cos(math.radians(FRONTAL_DEG))


def along_sight(gap: np.ndarray, points: np.ndarray) -> np.ndarray:
    """|component of ``gap`` (..., 3) along the line of sight of ``points`` (broadcast, ..., 3)| [m].

    A ring's own 3D is off along that line (its depth comes from its size) and hardly across it, where the
    reprojection already checks it.
    """
    return np.abs(np.einsum("...k,...k->...", gap, points)) / np.maximum(np.linalg.norm(points, axis=-1), 1e-12)


def lines_of_sight(points: np.ndarray) -> np.ndarray:
    """Unit lines of sight (..., 3) of points (..., 3) in F_c."""
    return points / np.maximum(np.linalg.norm(points, axis=-1, keepdims=True), 1e-12)


def turned_alike(turned: np.ndarray, normals: np.ndarray, sight: np.ndarray, cosine: float) -> np.ndarray:
    """Whether rings' own normals (..., 2, 3: either circle-pose solution) agree with markers' (..., 3).

    Within the angle of ``cosine``, or both facing the camera along ``sight`` (..., 3) within
    :data:`FRONTAL_DEG`: a face-on ring's tilt is measured worst and in no defined direction. The leading
    dimensions broadcast.
    """
    alike = np.abs(np.einsum("...sk,...k->...s", turned, normals)).max(axis=-1) >= cosine
    marker_frontal = np.abs(np.einsum("...k,...k->...", normals, sight)) >= FRONTAL_COSINE
    ring_frontal = np.abs(np.einsum("...sk,...k->...s", turned, sight)).max(axis=-1) >= FRONTAL_COSINE
    return alike | (marker_frontal & ring_frontal)


def spread_px(predicted: np.ndarray) -> float:
    """The largest extent of the finite pixels (p, 2) along u or v [px] (0 for fewer than two)."""
    finite = predicted[np.all(np.isfinite(predicted), axis=1)]
    return float(np.ptp(finite, axis=0).max()) if len(finite) > 1 else 0.0


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Z of the cross product of 2D vectors (..., 2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
