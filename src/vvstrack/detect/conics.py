"""Conics of ring markers: ellipse fits, the projected centre of concentric circles, circle poses.

A conic is a symmetric 3 x 3 matrix C with ``x^T C x = 0`` for the homogeneous points ``x = (u, v, 1)``
on it. All functions work on batches: a leading axis k, one entry per ring.
"""

from __future__ import annotations

import numpy as np


def fit_conics(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray, reject: float = 0.5, refit_above: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ellipses through edge points, with one pass of outlier rejection.

    Points are centred and scaled per ring, then ``a x^2 + b xy + c y^2 + d x + e y = 1`` is solved in the
    least-squares sense; with the origin inside the ellipse this algebraic fit is well conditioned and,
    for points all around the ellipse, unbiased to first order. Points farther than
    ``max(reject, 3 sigma)`` from the first fit are dropped and the fit repeated.

    Args:
        x: (k, N) first coordinates of the edge points.
        y: (k, N) second coordinates.
        weights: (k, N) 1 for a point to use, 0 for a missing one.
        reject: smallest rejection distance, in the points' unit.
        refit_above: skip the second fit when no point lies farther than this from the first (the common
            case of a clean ring; 0 always refits).

    Returns:
        conics: (k, 3, 3) in the points' coordinates.
        rms: (k,) RMS geometric distance of the kept points to their ellipse (NaN with under 6 points).
    """
    w = weights.astype(float)
    count = np.maximum(w.sum(axis=1), 1.0)
    mx = np.sum(w * x, axis=1) / count
    my = np.sum(w * y, axis=1) / count
    xc = x - mx[:, None]
    yc = y - my[:, None]
    scale = np.sqrt(np.sum(w * (xc * xc + yc * yc), axis=1) / count)
    scale = np.where(scale > 0, scale, 1.0)
    xc /= scale[:, None]
    yc /= scale[:, None]
    phi = np.stack((xc * xc, xc * yc, yc * yc, xc, yc), axis=1)  # (k, 5, N)
    for attempt in range(2):
        weighted = phi * w[:, None, :]
        normal = weighted @ phi.transpose(0, 2, 1) + 1e-12 * np.eye(5)
        p = np.linalg.solve(normal, weighted.sum(axis=2)[..., None])  # (k, 5, 1)
        a, b, c, d, e = (p[:, i] for i in range(5))
        algebraic = (p.transpose(0, 2, 1) @ phi)[:, 0] - 1.0
        gradient = np.hypot(2 * a * xc + b * yc + d, b * xc + 2 * c * yc + e)
        distance = np.abs(algebraic) / np.maximum(gradient, 1e-12) * scale[:, None]
        sigma = np.sqrt(np.sum(w * distance * distance, axis=1) / np.maximum(w.sum(axis=1), 1.0))
        if attempt == 1 or (refit_above > 0 and np.max(w * distance, initial=0.0) <= refit_above):
            break
        w = w * (distance <= np.maximum(reject, 3.0 * sigma)[:, None])
    kept = w.sum(axis=1)
    rms = np.sqrt(np.sum(w * distance * distance, axis=1) / np.maximum(kept, 1.0))
    rms[kept < 6] = np.nan
    p = p[..., 0]
    # the conic in scaled coordinates x_n = T x, then C = T^T C_n T
    Cn = np.empty((len(p), 3, 3))
    Cn[:, 0, 0], Cn[:, 0, 1], Cn[:, 1, 1] = p[:, 0], p[:, 1] / 2, p[:, 2]
    Cn[:, 0, 2], Cn[:, 1, 2], Cn[:, 2, 2] = p[:, 3] / 2, p[:, 4] / 2, -1.0
    Cn[:, 1, 0], Cn[:, 2, 0], Cn[:, 2, 1] = Cn[:, 0, 1], Cn[:, 0, 2], Cn[:, 1, 2]
    T = np.zeros((len(p), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = 1.0 / scale
    T[:, 0, 2] = -mx / scale
    T[:, 1, 2] = -my / scale
    T[:, 2, 2] = 1.0
    return T.transpose(0, 2, 1) @ Cn @ T, rms


def ellipses_from_conics(conics: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, semi-axes and orientation of ellipse conics (closed form).

    Returns:
        centres: (k, 2); NaN where the conic is not a real ellipse.
        axes: (k, 2) semi-major, semi-minor.
        angles: (k,) angle of the major axis from the u axis [rad].
    """
    a, b, c = conics[:, 0, 0], conics[:, 0, 1], conics[:, 1, 1]
    d, e, f = conics[:, 0, 2], conics[:, 1, 2], conics[:, 2, 2]
    with np.errstate(all="ignore"):
        det = a * c - b * b
        x0 = (b * e - c * d) / det
        y0 = (b * d - a * e) / det
        scale = -1.0 / (f + d * x0 + e * y0)  # (x - x0)^T (scale A) (x - x0) = 1
        mean = 0.5 * (a + c) * scale
        spread = np.hypot(0.5 * (a - c), b) * np.abs(scale)
        small, large = mean - spread, mean + spread  # eigenvalues of scale A
        axes = np.stack((1.0 / np.sqrt(small), 1.0 / np.sqrt(large)), axis=1)
        angles = 0.5 * np.arctan2(2 * b * scale, (a - c) * scale) + 0.5 * np.pi
    centres = np.stack((x0, y0), axis=1)
    bad = ~((det > 0) & (small > 0))
    centres[bad] = np.nan
    axes[bad] = np.nan
    return centres, axes, np.where(angles > 0.5 * np.pi, angles - np.pi, angles)


def ellipse_radii(conics: np.ndarray, centres: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """Distance from ``centres`` (k, 2) to the ellipse along unit directions ``(dx, dy)`` (R,): (k, R).

    The centre must be inside the ellipse (true for a ring's centre and both of its ellipses).
    """
    a, b, c = conics[:, 0, 0, None], conics[:, 0, 1, None], conics[:, 1, 1, None]
    d, e, f = conics[:, 0, 2, None], conics[:, 1, 2, None], conics[:, 2, 2, None]
    x, y = centres[:, 0, None], centres[:, 1, None]
    value = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
    quadratic = a * (dx * dx) + 2 * b * (dx * dy) + c * (dy * dy)
    linear = dx * (a * x + b * y + d) + dy * (b * x + c * y + e)
    with np.errstate(invalid="ignore"):
        # quadratic s^2 + 2 linear s + value = 0, the positive root
        return (-linear + np.sqrt(linear * linear - quadratic * value)) / quadratic


def projective_centres(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """Image of the common centre of two concentric circles from their image conics: (k, 2).

    With the circles' plane mapped to the image by a homography H, ``C_outer^-1 C_inner`` equals
    ``H diag(1, 1, r_inner^2 / r_outer^2) H^-1`` up to scale, so the eigenvector of its simple
    eigenvalue is ``H (0, 0, 1)``, the projected centre. (With noise the double eigenvalue splits by a
    few percent; the simple one stays apart, which is why the eigenvector is taken rather than a
    rank-one closed form.) The centre differs from the ellipses' centres by tenths of a pixel on
    tilted rings.
    """
    try:
        M = np.linalg.solve(outer, inner)
        bad = None
    except np.linalg.LinAlgError:  # a degenerate fit: answer NaN for it, not for the others
        bad = ~(np.abs(np.linalg.det(outer)) > 1e-300)
        M = np.linalg.solve(np.where(bad[:, None, None], np.eye(3), outer), inner)
    if not np.all(np.isfinite(M)):
        bad = ~np.all(np.isfinite(M), axis=(1, 2)) if bad is None else bad | ~np.all(np.isfinite(M), axis=(1, 2))
        M = np.where(bad[:, None, None], np.eye(3), M)
    eigenvalues, eigenvectors = np.linalg.eig(M)
    eigenvalues = eigenvalues.real
    simple = np.argmax(np.abs(3.0 * eigenvalues - eigenvalues.sum(axis=1, keepdims=True)), axis=1)  # the odd one
    v = eigenvectors.real[np.arange(len(M)), :, simple]
    with np.errstate(all="ignore"):
        centres = v[:, :2] / v[:, 2:3]
    if bad is not None:
        centres[bad] = np.nan
    return centres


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
