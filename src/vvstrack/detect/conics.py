"""Conics of ring markers: ellipse fits, the projected centre of concentric circles, circle poses.

A conic is a symmetric 3 x 3 matrix C with ``x^T C x = 0`` for the homogeneous points ``x = (u, v, 1)``
on it. All functions work on batches: a leading axis k, one entry per ring.
"""

from __future__ import annotations

import numpy as np

from .. import _core


def fit_conics(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray, reject: float = 0.5, refit_above: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ellipses through edge points, with one pass of outlier rejection.

    Points are centred and scaled per ring, then ``a x^2 + b xy + c y^2 + d x + e y = 1`` is solved in the
    least-squares sense; with the origin inside the ellipse this algebraic fit is well conditioned and,
    for points all around the ellipse, unbiased to first order. Points farther than
    ``max(reject, 3 sigma)`` from the first fit are dropped and the fit repeated. Each ring is fitted on
    its own, in the compiled core.

    Args:
        x: (k, N) first coordinates of the edge points.
        y: (k, N) second coordinates.
        weights: (k, N) 1 for a point to use, 0 for a missing one.
        reject: smallest rejection distance, in the points' unit.
        refit_above: skip a ring's second fit when none of its points lies farther than this from the
            first (the common case of a clean ring; 0 always refits).

    Returns:
        conics: (k, 3, 3) in the points' coordinates.
        rms: (k,) RMS geometric distance of the kept points to their ellipse (NaN with under 6 points).
    """
    x = np.ascontiguousarray(x, dtype=float)
    k = len(x)
    stack, rms = _core.fit_conics(
        x, np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(weights, dtype=bool), reject, refit_above
    )
    return stack.reshape(k, 3, 3), rms


def ellipses_from_conics(conics: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, semi-axes and orientation of ellipse conics (closed form).

    Returns:
        centres: (k, 2); NaN where the conic is not a real ellipse.
        axes: (k, 2) semi-major, semi-minor.
        angles: (k,) angle of the major axis from the u axis [rad].
    """
    k = len(conics)
    return _core.ellipses_from_conics(np.ascontiguousarray(conics, dtype=float).reshape(3 * k, 3))


def projective_centres(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Image of the common centre of two concentric circles from their image conics: (k, 2).

    With the circles' plane mapped to the image by a homography H, ``C_outer^-1 C_inner`` equals
    ``H diag(1, 1, r_inner^2 / r_outer^2) H^-1`` up to scale, so the eigenvector of its simple
    eigenvalue is ``H (0, 0, 1)``, the projected centre. (With noise the double eigenvalue splits by a
    few percent; the simple one stays apart, which is why the eigenvector is taken rather than a
    rank-one closed form.) The centre differs from the ellipses' centres by tenths of a pixel on
    tilted rings.
    """
    k = len(outer)
    return _core.projective_centres(
        np.ascontiguousarray(outer, dtype=float).reshape(3 * k, 3),
        np.ascontiguousarray(inner, dtype=float).reshape(3 * k, 3),
    )


def circle_poses(conics: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The two poses of a circle of known radius seen as a conic in normalised image coordinates.

    The conic and the camera centre define a cone ``P^T C P = 0``. With C's eigenvalues sorted
    ``l1 >= l2 > 0 > l3`` and eigenvectors e1, e2, e3, the planes cutting the cone in circles have normals
    ``n = +/- sqrt((l1 - l2) / (l1 - l3)) e1 + sqrt((l2 - l3) / (l1 - l3)) e3`` (the two-fold ambiguity);
    the circle's size fixes each plane's distance.

    Args:
        conics: (k, 3, 3) conics in normalised coordinates ``(X/Z, Y/Z, 1)``.
        radius: the circle's radius [m].

    Returns:
        centres: (k, 2, 3) circle centres in F_c [m], the two solutions.
        normals: (k, 2, 3) unit normals facing the camera.
    """
    k = len(conics)
    C = conics / np.abs(np.linalg.det(conics))[:, None, None] ** (1.0 / 3.0)
    eigenvalues, eigenvectors = np.linalg.eigh(C)
    flip = (eigenvalues > 0).sum(axis=1) == 1  # make two eigenvalues positive
    eigenvalues[flip] = -eigenvalues[flip][:, ::-1]
    eigenvectors[flip] = eigenvectors[flip][:, :, ::-1]
    l3, l2, l1 = eigenvalues[:, 0], eigenvalues[:, 1], eigenvalues[:, 2]
    e3, e1 = eigenvectors[:, :, 0], eigenvectors[:, :, 2]
    e3 = e3 * np.sign(e3[:, 2:3])  # the cone's axis points forward
    span = l1 - l3
    along = np.sqrt(np.clip((l2 - l3) / span, 0.0, 1.0))[:, None]
    across = np.sqrt(np.clip((l1 - l2) / span, 0.0, 1.0))[:, None]
    centres = np.empty((k, 2, 3))
    normals = np.empty((k, 2, 3))
    for s, sign in enumerate((1.0, -1.0)):
        n = along * e3 + sign * across * e1  # points away from the camera
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        # orthonormal basis (u, w, n); points of the plane n.P = 1 are n + a u + b w
        u = np.zeros_like(n)  # any unit vector normal to n: (0, n_z, -n_y) or (-n_z, 0, n_x)
        use_x = np.abs(n[:, 0]) < 0.9
        u[:, 1] = np.where(use_x, n[:, 2], 0.0)
        u[:, 2] = np.where(use_x, -n[:, 1], n[:, 0])
        u[:, 0] = np.where(use_x, 0.0, -n[:, 2])
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        w = np.empty_like(n)
        w[:, 0] = n[:, 1] * u[:, 2] - n[:, 2] * u[:, 1]
        w[:, 1] = n[:, 2] * u[:, 0] - n[:, 0] * u[:, 2]
        w[:, 2] = n[:, 0] * u[:, 1] - n[:, 1] * u[:, 0]
        B = np.stack((u, w, n), axis=2)
        M = B.transpose(0, 2, 1) @ C @ B
        A2 = M[:, :2, :2]
        m = M[:, :2, 2]
        centre_2d = -np.linalg.solve(A2, m[..., None])[..., 0]
        f0 = M[:, 2, 2] + np.einsum("ki,ki->k", m, centre_2d)
        with np.errstate(invalid="ignore"):
            rho = np.sqrt(-f0 / (0.5 * np.trace(A2, axis1=1, axis2=2)))
        distance = radius / rho
        centres[:, s] = distance[:, None] * (n + centre_2d[:, :1] * u + centre_2d[:, 1:] * w)
        normals[:, s] = -n
    return centres, normals
