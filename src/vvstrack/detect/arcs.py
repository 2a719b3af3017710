"""Rings partly covered by an occluder (issue 28): measured from the arcs of their two edges that are seen.

A hand on a drawer or a forearm crossing a ring leaves neither a dark region with one elliptical hole
(the normal candidates) nor edges all round (the core's measurement needs three quarters of its rays).
This pass (``RingDetectorOptions(occluded=True)``; off by default, see its cost in bench/detector.py)
runs at the end of the full search on what the other stages left, in one findContours of the search
level:

1. **Candidates**: the light holes of dark regions with dark around them (the white centre, whole or
   cut by a dark occluder: its centroid lies in it), and non-convex dark regions without a hole that
   are light at their smallest enclosing circle's centre (the band cut open by a bright occluder: a
   "C"); screened all at once by a few rays at the nearest pixels (:func:`_plausible`).
2. **Rays** from the candidate's centre, at full resolution, in two passes: on each, the first
   light-to-dark crossing is the inner edge, the next dark-to-light one the outer edge; the first pass
   places them at their window's mid-grey, the second by the profile's integral between the ring's
   own levels (:func:`_edges`: no locking to the pixel grid). A ray whose dark or light level is not
   the ring's (the medians over the rays) or whose contrast is too low sees the occluder: covered.
3. **Arcs**: each edge's ellipse is fitted robustly to the seen points (5-point conics on contiguous
   stretches of rays, the one most points agree with, refined by least squares), every point within
   :data:`_GUARD_PX` of a covered or rejected ray dropped (where the occluder's own blurred edge meets
   the ring, a crossing is pulled without being an outlier), the blur's shrinking of curved edges
   undone, and the ellipses fitted again on what is left (:func:`_arcs`).
4. **Tests**: the normal ones (fit residual, inner/outer ratio, concentricity, shape) on the seen arcs,
   each edge seen over at least :data:`_MIN_ARC_DEG`, residuals within the image's noise
   (:data:`_MAX_FIT_NOISE`, :data:`_MAX_FIT_SPREAD`), and the centre known to
   :data:`_MAX_CENTRE_STD_PX`: both edges are fitted at once as the images of concentric circles
   (:func:`_concentric`), whose centre's covariance grows as the arcs shorten
   (:attr:`Detections.centre_covariance`).

The covered share reported is the part of the outer edge's angle (about the ellipse, in the ring's own
parametrisation) not used (:attr:`Detections.covered`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .conics import ellipses_from_conics, fit_conics, projective_centres
from .detections import Detections

if TYPE_CHECKING:  # pragma: no cover
    from .rings import RingDetector

#: Rays per candidate. 64 puts the outer edge's points 1.2-3 px apart on 24-60 px rings (the
#: covariance's Monte Carlo in tests/test_occlusion_rings.py: more rays only correlate their noise).
_RAYS = 64
#: Step of the first scan along each ray [px].
_STEP_PX = 0.5
#: Grey samples across each edge's sub-pixel window (the core's kSamples).
_SAMPLES = 17
#: A ray's dark and light levels must be within this share of the ring's contrast of the rays'
#: medians, else it sees an occluder (tests/test_occlusion_rings.py: grey occluders 15-70 and 200-250).
_LEVEL_TOLERANCE = 0.1
#: Distance to a 5-point hypothesis within which an edge point agrees with it [px].
_RANSAC_PX = 0.5
#: Smallest inlier distance of the refined fit [px] (else 3 sigma of its residuals).
_MIN_INLIER_PX = 0.25
#: Points this close to a covered or rejected ray's edge are dropped [px], and those of the rays beside
#: one: the occluder's edge (soft 1 px, blurred 0.6 px) pulls them (tests/test_occlusion_rings.py).
_GUARD_PX = 1.5
#: Each edge must be seen over at least this angle (in the ellipse's own parametrisation) [deg].
_MIN_ARC_DEG = 150.0
#: Fewest rays crossing both edges at about the ratio for a candidate to be fitted (a ring 45 % covered
#: has about 30 of 64; the blobs of the real photos' backgrounds that get this far mostly under 20).
_MIN_BOTH = 12
#: Fewest points per fitted edge.
_MIN_POINTS = 12
#: Largest standard deviation of an accepted centre, per axis [px] (a 0.5 px error is 5 sigma).
_MAX_CENTRE_STD_PX = 0.1
#: Largest solidity of a dark region tried as a band cut open: a "C" of 200-300 degrees is 0.7-0.77.
_MAX_SOLIDITY = 0.85
#: Largest RMS residual of an edge's points to its ellipse, in units of the image's noise over the
#: ring's contrast [px]: 2-4 on the occluded rings of tests/test_occlusion_rings.py, 4-22 on most loops
#: of letters (8, B, @ of tests/test_rings.py's distractors) whose outline is no ellipse, which the
#: normal path's relative tolerance (max_fit_error) passes.
_MAX_FIT_NOISE = 6.0
#: Largest ratio of the two edges' RMS residuals: a printed ring's edges are equally sharp and scatter
#: alike (0.7-1.6 on the occluded rings), a letter's loop follows an ellipse on one side only (2-6).
_MAX_FIT_SPREAD = 1.8
#: The smallest relative noise assumed (a noiseless render's quantisation) [1/grey-level contrast].
_MIN_RELATIVE_NOISE = 0.005
#: Fewest of 32 rays crossing the ring's pattern for a candidate to be measured: the occluded rings of
#: tests/test_occlusion_rings.py show 17-25, six in seven of the real photos' background blobs under 12.
_PLAUSIBLE_RAYS = 12
#: Standard deviation added to every centre's, per axis [px]: what the edges' noise does not explain
#: (the image's own edge errors, the choice of rays), as rings measured whole show (their centres'
#: RMS error is 0.02-0.05 px in tests/test_ring_search.py); the Monte Carlo of
#: tests/test_occlusion_rings.py needs it on the rings an occluder barely touches.
_FLOOR_PX = 0.01
#: Gauss-Newton iterations of the concentric fit (it converges in three or four from the free fits).
_ITERATIONS = 8
#: Parameter step of the concentric fit's numerical Jacobians (conics of unit size).
_JACOBIAN_STEP = 1e-7

_ANGLES = 2.0 * np.pi * np.arange(_RAYS) / _RAYS
_DIRECTIONS = np.column_stack((np.cos(_ANGLES), np.sin(_ANGLES)))  # (R, 2)
_SHARES = np.array([1 / 3, 1 / 2, 2 / 3, 1.0])  # of the valid points each hypothesis spans (_robust_conic)
_STARTS = np.arange(8) / 8.0  # where the spans start, as a share of the valid points
_SPREAD = np.linspace(0.0, 1.0, 5)  # the five points across a span
_AROUND_12 = np.array([np.cos(np.arange(12) * np.pi / 6), np.sin(np.arange(12) * np.pi / 6)])  # (2, 12)
_CORE_RAYS = 48  # rays of the core's measurement (the edge radii tracking starts from)
_CORE_ANGLES = 2.0 * np.pi * np.arange(_CORE_RAYS) / _CORE_RAYS


def occluded_rings(
    detector: RingDetector, grey: np.ndarray, image: np.ndarray, threshold: float, scale: float, found: Detections
) -> Detections:
    """The found rings and the partly covered ones a segmentation level shows besides them.

    Args:
        detector: the detector (its ratio, options, camera).
        grey: the full-resolution grey image.
        image: the segmentation image of the search level (dark is at most ``threshold``).
        threshold: the segmentation threshold [grey levels].
        scale: full-resolution pixels per pixel of ``image``.
        found: the rings the normal search found (never measured again).
    """
    radii = 0.4 * found.diameters
    candidates = _candidates(detector, image, threshold, scale, found.centres, radii)
    if not len(candidates):
        return found
    starts = np.array([centre for centre, _ in candidates])
    reaches = np.array([reach for _, reach in candidates])
    likely = np.flatnonzero(_plausible(grey, starts, reaches, threshold, detector.ratio))
    new: list[Detections] = []
    centres = found.centres
    for centre, reach in zip(starts[likely], reaches[likely]):
        if new and _within(centres, radii, centre):
            continue  # inside a ring found by this pass (the others' are no candidates)
        ring = _measure(detector, grey, centre, float(reach), threshold)
        if ring is None:
            continue
        new.append(ring)
        centres = np.concatenate((centres, ring.centres))
        radii = np.concatenate((radii, 0.4 * ring.diameters))
    if not new:
        return found
    return detector._merge(found, Detections.concatenate(new))


# -- candidates -------------------------------------------------------------------------------------


def _plausible(
    grey: np.ndarray, centres: np.ndarray, reaches: np.ndarray, threshold: float, ratio: float
) -> np.ndarray:
    """:func:`_plausible_reach` on the candidates in groups of about the same reach (the longest sets the cost)."""
    plausible = np.zeros(len(centres), bool)
    order = np.argsort(reaches)
    for group in np.array_split(order, max(len(order) // 16, 1)):
        plausible[group] = _plausible_reach(grey, centres[group], reaches[group], threshold, ratio)
    return plausible


def _plausible_reach(
    grey: np.ndarray, centres: np.ndarray, reaches: np.ndarray, threshold: float, ratio: float
) -> np.ndarray:
    """Which candidates (centres (k, 2), ray reaches (k,) [px]) look like rings: a cheap test, all at once.

    A light centre, and :data:`_PLAUSIBLE_RAYS` of 32 rays that cross light, dark, light (at the nearest
    pixels, every pixel along them) with inner and outer crossings at about the ratio and the outer
    ones within 35 % of their median (a ring tilted 50 degrees spans 0.64-1 of its largest radius): a
    texture's blob mostly fails.
    """
    height, width = grey.shape
    inside = (centres[:, 0] >= 0) & (centres[:, 1] >= 0) & (centres[:, 0] <= width - 1) & (centres[:, 1] <= height - 1)
    middle = grey[np.clip(np.rint(centres[:, 1]).astype(np.intp), 0, height - 1),
                  np.clip(np.rint(centres[:, 0]).astype(np.intp), 0, width - 1)]  # fmt: skip
    chosen = np.flatnonzero(inside & (middle > threshold))  # rays start in the white centre
    plausible = np.zeros(len(centres), bool)
    if not len(chosen):
        return plausible
    centres, reaches = centres[chosen], reaches[chosen]
    steps = np.arange(0.0, float(reaches.max()), 2 * _STEP_PX)
    x = np.rint(centres[:, 0, None, None] + _DIRECTIONS[None, ::2, :1] * steps).astype(np.intp)  # (k, 32, S)
    y = np.rint(centres[:, 1, None, None] + _DIRECTIONS[None, ::2, 1:] * steps).astype(np.intp)
    light = grey[np.clip(y, 0, height - 1), np.clip(x, 0, width - 1)] > threshold
    beyond = steps[None, None] >= reaches[:, None, None]
    light |= beyond  # past its reach a ray reads light: no crossing into the dark there
    columns = np.arange(len(steps))
    first_light, lit = np.argmax(light, axis=2), light.any(axis=2)
    dark_after = ~light & (columns > first_light[..., None])
    inner, has_inner = np.argmax(dark_after, axis=2), dark_after.any(axis=2)
    light_after = light & ~beyond & (columns > inner[..., None])
    outer, has_outer = np.argmax(light_after, axis=2), light_after.any(axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        close = lit & has_inner & has_outer & (np.abs(inner / np.maximum(outer, 1) / ratio - 1.0) <= 0.5)
        many = close.sum(axis=1) >= _PLAUSIBLE_RAYS
        typical = np.array([np.median(row[hit]) for row, hit in zip(outer[many], close[many])])
    plausible[chosen[many]] = (close[many] & (np.abs(outer[many] / typical[:, None] - 1.0) <= 0.35)).sum(
        axis=1
    ) >= _PLAUSIBLE_RAYS
    return plausible


def _within(centres: np.ndarray, radii: np.ndarray, point: np.ndarray) -> bool:
    """Whether ``point`` (2,) lies within a radius (k,) of one of the ``centres`` (k, 2) [px]."""
    return bool(len(centres)) and bool(np.any(np.linalg.norm(centres - point, axis=1) < radii))


def _candidates(
    detector: RingDetector,
    image: np.ndarray,
    threshold: float,
    scale: float,
    found: np.ndarray,
    radii: np.ndarray,
) -> list[tuple[np.ndarray, float]]:
    """(centre (2,) [px], ray reach [px]) of each candidate, holes first.

    Holes: every light hole of a ring's centre's size (its centroid lies in the white part) with dark
    around it (half of twelve points on its moment ellipse grown 1.7 times: the band, or an
    occluder that cut it). Bands: dark
    regions of a ring's size without a hole whose outline is not convex (solidity, area over the convex
    hull's, below :data:`_MAX_SOLIDITY`: a band cut open is a "C", a texture's blob mostly convex) and
    light at the centre of its smallest enclosing circle (a "C" of over 180 degrees: the circle is about
    the outer edge), that centre. None whose centroid lies in a found ring
    (``found`` (k, 2) centres and their ``radii`` (k,) [px]). Rings up to 8 times the smallest
    diameter are sought (the rays' reach stays bounded).
    """
    options = detector.options
    ratio = detector.ratio
    _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY_INV)
    contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return []
    children, parents = hierarchy[0][:, 2], hierarchy[0][:, 3]
    height, width = image.shape
    d_min, d_max = options.min_diameter_px / scale, options.max_diameter_px / scale
    top = min(d_max, 8.0 * options.min_diameter_px / scale)  # the reach of the rays stays bounded
    lengths = np.fromiter(map(len, contours), int, len(contours))
    is_hole = (parents >= 0) & (lengths >= 0.25 * math.pi * ratio * d_min) & (lengths <= math.pi * ratio * top)
    is_band = (parents < 0) & (children < 0) & (lengths >= 0.3 * math.pi * d_min) & (lengths <= 1.5 * math.pi * top)
    chosen = np.flatnonzero(is_hole | is_band)
    if not len(chosen):
        return []
    moments = [cv2.moments(contours[i]) for i in chosen]  # in C: a few microseconds each
    area = np.array([m["m00"] for m in moments])
    with np.errstate(divide="ignore", invalid="ignore"):
        middles = np.array([[m["m10"], m["m01"]] for m in moments]) / area[:, None] * scale
    free = area > 0
    if len(found):  # none whose centroid lies in a found ring
        free &= np.all(np.linalg.norm(middles[:, None] - found[None], axis=2) >= radii[None], axis=1)
    holes: list[tuple[np.ndarray, float]] = []
    hole = free & is_hole[chosen]
    if hole.any():  # a light hole: a white centre, whole or cut; dark around it (band or occluder)
        second = np.array([[m["mu20"], m["mu11"], m["mu02"]] for m, h in zip(moments, hole) if h]) / area[hole, None]
        a, b, c = second.T
        half, spread = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
        angle = 0.5 * np.arctan2(2.0 * b, a - c)
        # the moment ellipse (semi-axes twice the roots of the second moments) grown 1.7 times
        major = 3.4 * np.sqrt(half + spread) + 0.5
        minor = 3.4 * np.sqrt(np.maximum(half - spread, 0.0)) + 0.5
        dx, dy = major[:, None] * _AROUND_12[0], minor[:, None] * _AROUND_12[1]
        cosine, sine = np.cos(angle)[:, None], np.sin(angle)[:, None]
        x0, y0 = (middles[hole] / scale).T
        u = np.clip(np.rint(x0[:, None] + dx * cosine - dy * sine).astype(int), 0, width - 1)
        v = np.clip(np.rint(y0[:, None] + dx * sine + dy * cosine).astype(int), 0, height - 1)
        dark = np.sum(image[v, u] <= threshold, axis=1) >= 6
        holes = [(middle, 1.6 * (r / 1.7 + 1.0) * scale / ratio) for middle, r in zip(middles[hole][dark], major[dark])]
    bands = []
    for i in chosen[free & ~is_hole[chosen]]:
        contour = contours[i]
        hull = cv2.contourArea(cv2.convexHull(contour))  # a dark band cut open?
        if not cv2.contourArea(contour) < _MAX_SOLIDITY * hull:
            continue
        (u, v), radius = cv2.minEnclosingCircle(contour)  # in a "C" of over 180 degrees: its white centre
        if (
            0.25 * ratio * d_min <= radius <= 0.6 * top
            and image[min(int(v + 0.5), height - 1), min(int(u + 0.5), width - 1)] > threshold
        ):
            bands.append((np.array([u, v]) * scale, 1.4 * (radius + 1.0) * scale))
    return holes + bands


# -- geometry ---------------------------------------------------------------------------------------


def _distances(conics: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(H, n) first-order geometric distances of points (n,) to conics (H, 3, 3), |x^T C x| / |grad| [px]."""
    a, b, c = conics[:, 0, 0, None], conics[:, 0, 1, None], conics[:, 1, 1, None]
    d, e, f = conics[:, 0, 2, None], conics[:, 1, 2, None], conics[:, 2, 2, None]
    value = a * x * x + 2 * b * x * y + c * y * y + 2 * d * x + 2 * e * y + f
    gx, gy = a * x + b * y + d, b * x + c * y + e
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(value) / (2.0 * np.hypot(gx, gy))


def _fit(x: np.ndarray, y: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(H, 3, 3) least-squares conics through the points ``use`` (H, n) selects (no rejection)."""
    H = len(use)
    conics, _ = fit_conics(np.broadcast_to(x, (H, len(x))), np.broadcast_to(y, (H, len(y))), use, 1e9, 1e9)
    return conics


def _robust_conic(
    x: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    inlier_px: float,
    min_inlier_px: float,
    start: np.ndarray | None = None,
) -> tuple[np.ndarray | None, np.ndarray]:
    """An ellipse through most of the valid points (in order along a curve) and its inliers.

    Hypotheses are 5-point conics through points spread over contiguous stretches (a third, half, two
    thirds, all of the valid points, eight starts each): a ring's seen arc is contiguous along its
    rays or its outline, so some hypothesis lies on it alone. The one with the most points within
    ``inlier_px`` is refined twice by least squares on its inliers (within 3 sigma of the residuals,
    at least ``min_inlier_px``). With a ``start`` conic (the last pass's) it is the only hypothesis.
    """
    index = np.flatnonzero(valid)
    n = len(index)
    kept = np.zeros(len(x), bool)
    if n < 6:
        return None, kept
    if start is not None:
        return _refined(x, y, index, start, _distances(start[None], x[index], y[index])[0] < inlier_px, min_inlier_px)
    spans = np.maximum((_SHARES * n).astype(int), 5)
    offsets = np.round((spans[:, None] - 1) * _SPREAD).astype(int)  # (4, 5)
    starts = (_STARTS * n).astype(int)  # (8,)
    picks = index[(starts[None, :, None] + offsets[:, None, :]).reshape(-1, 5) % n]
    use = np.zeros((len(picks), len(x)), bool)
    np.put_along_axis(use, picks, True, axis=1)
    hypotheses = _fit(x, y, use)
    close = _distances(hypotheses, x[index], y[index]) < inlier_px
    _, axes, _ = ellipses_from_conics(hypotheses)
    score = np.where(np.isfinite(axes[:, 1]), close.sum(axis=1), -1)
    best = int(np.argmax(score))
    if score[best] < 6:
        return None, kept
    return _refined(x, y, index, hypotheses[best], close[best], min_inlier_px)


def _refined(
    x: np.ndarray, y: np.ndarray, index: np.ndarray, conic: np.ndarray, inliers: np.ndarray, min_inlier_px: float
) -> tuple[np.ndarray | None, np.ndarray]:
    """A hypothesis refined twice by least squares on its inliers (``index``'s points it keeps)."""
    kept = np.zeros(len(x), bool)
    if inliers.sum() < 6:
        return None, kept
    for _ in range(2):
        kept[:] = False
        kept[index[inliers]] = True
        conic = _fit(x, y, kept[None])[0]
        distance = _distances(conic[None], x[index], y[index])[0]
        sigma = math.sqrt(float(np.mean(distance[inliers] ** 2)))
        inliers = distance < max(3.0 * sigma, min_inlier_px)
        if inliers.sum() < 6:
            return None, kept
    kept[:] = False
    kept[index[inliers]] = True
    return conic, kept


def _seen_angle(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, angle: float) -> float:
    """The angle an ellipse is seen over by points on it [rad]: 2 pi minus the largest gap between them."""
    phases = np.sort(_phases(points, centre, axes, angle))
    if len(phases) < 2:
        return 0.0
    gaps = np.diff(np.concatenate((phases, phases[:1] + 2 * np.pi)))
    return float(2 * np.pi - gaps.max())


def _phases(points: np.ndarray, centre: np.ndarray, axes: np.ndarray, angle: float) -> np.ndarray:
    """Each point's angle about the ellipse in its own parametrisation (the circle's, up to perspective)."""
    c, s = math.cos(angle), math.sin(angle)
    dx, dy = points[:, 0] - centre[0], points[:, 1] - centre[1]
    return np.arctan2((-s * dx + c * dy) / axes[1], (c * dx + s * dy) / axes[0])


def _radii_along(conic: np.ndarray, centre: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance from ``centre`` (inside the ellipse) to it along unit ``directions`` (R, 2) [px]."""
    Q, g = conic[:2, :2], conic[:2, :2] @ centre + conic[:2, 2]
    value = centre @ Q @ centre + 2 * conic[:2, 2] @ centre + conic[2, 2]
    quadratic = np.einsum("ri,ij,rj->r", directions, Q, directions)
    linear = directions @ g
    with np.errstate(invalid="ignore"):
        return (-linear + np.sqrt(linear * linear - quadratic * value)) / quadratic


# -- measurement ------------------------------------------------------------------------------------


def _bilinear(grey: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Grey levels at (x, y) by bilinear interpolation, coordinates clamped into the image."""
    height, width = grey.shape
    x = np.clip(x, 0.0, width - 1.0)
    y = np.clip(y, 0.0, height - 1.0)
    x0 = np.minimum(x.astype(np.intp), width - 2)
    y0 = np.minimum(y.astype(np.intp), height - 2)
    fx, fy = x - x0, y - y0
    p00, p01 = grey[y0, x0].astype(float), grey[y0, x0 + 1].astype(float)
    p10, p11 = grey[y0 + 1, x0].astype(float), grey[y0 + 1, x0 + 1].astype(float)
    top = p00 + fx * (p01 - p00)
    return top + fy * (p10 + fx * (p11 - p10) - top)


def _first(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the first True column and whether there is one."""
    return np.argmax(mask, axis=1), mask.any(axis=1)


def _edges(
    grey: np.ndarray,
    centre: np.ndarray,
    reach: float,
    threshold: float,
    min_contrast: float,
    levels: tuple[float, float] | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Edge crossings along the rays from ``centre``.

    Returns the radii (2, R) [px] (outer, inner), whether each ray crossed the edge cleanly (2, R), the
    dark and light levels (2, R) [grey levels], and the edge profiles' Gaussian widths (2, R) [px]
    (step over the steepest slope and root 2 pi, as the core).

    The first scan finds each edge where the profile crosses ``threshold``. With ``levels`` (the ring's
    dark and light grey) the edge is then placed where a step between them has the profile's integral
    over a window about it (twice, the second window centred on the first estimate): unlike a
    mid-grey crossing of the interpolated profile, it does not lock to the pixel grid (up to 0.1 px
    on a sharp edge, which a whole ring averages out but an arc does not), nor does a window's end
    an occluder darkens move it. Without, the crossing of each window's own mid-grey (a first guess).
    """
    height, width = grey.shape
    steps = np.arange(0.0, reach, _STEP_PX)
    x = centre[0] + _DIRECTIONS[:, :1] * steps
    y = centre[1] + _DIRECTIONS[:, 1:] * steps
    # the first scan at the nearest pixels (a quarter of the reads): its crossings need be good to 0.5 px
    profile = grey[
        np.clip(np.rint(y).astype(np.intp), 0, height - 1), np.clip(np.rint(x).astype(np.intp), 0, width - 1)
    ]
    profile = profile.astype(float)
    inside = (x >= 0) & (y >= 0) & (x <= width - 1) & (y <= height - 1)
    light = profile > threshold
    columns = np.arange(len(steps))
    first_light, lit = _first(light)
    inner, has_inner = _first(~light & (columns > first_light[:, None]))
    outer, has_outer = _first(light & (columns > inner[:, None]))
    rough_ok = lit & has_inner & has_outer & inside[np.arange(_RAYS), outer]
    rows = np.arange(_RAYS)

    def crossing(index: np.ndarray) -> np.ndarray:
        before, after = profile[rows, np.maximum(index - 1, 0)], profile[rows, index]
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.clip((threshold - before) / (after - before), 0.0, 1.0)
        return steps[np.maximum(index - 1, 0)] + share * _STEP_PX

    rough = np.stack((crossing(outer), crossing(inner)))  # (2, R)
    if rough_ok.sum() < _MIN_POINTS:  # no ring here: not worth the windows
        nothing = np.zeros((2, _RAYS))
        return nothing, nothing.astype(bool), nothing, nothing, nothing
    band = rough[0] - rough[1]
    half = np.stack((np.clip(0.45 * band, 0.8, 4.5), np.minimum(np.clip(0.45 * band, 0.8, 4.5), 0.7 * rough[1])))
    # samples from dark to light: outwards across the outer edge, inwards across the inner one
    sign = np.array([1.0, -1.0])[:, None]
    t = np.linspace(-1.0, 1.0, _SAMPLES)
    du = half * (2.0 / (_SAMPLES - 1))  # (2, R) sample spacing [px]

    def window(middle: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        along = middle[..., None] + (sign * half)[..., None] * t  # (2, R, S)
        xs = centre[0] + _DIRECTIONS[None, :, :1] * along
        ys = centre[1] + _DIRECTIONS[None, :, 1:] * along
        return _bilinear(grey, xs, ys), xs, ys

    samples, xs, ys = window(rough)
    dark = 0.5 * (samples[..., 0] + samples[..., 1])
    bright = 0.5 * (samples[..., -1] + samples[..., -2])
    up = (samples[..., :-1] < 0.5 * (dark + bright)[..., None]) & (samples[..., 1:] >= 0.5 * (dark + bright)[..., None])
    has = up.any(axis=2)
    if levels is None:  # the crossing of each window's own mid-grey
        level = 0.5 * (dark + bright)
        j = np.argmax(up, axis=2)
        p0 = np.take_along_axis(samples, j[..., None], axis=2)[..., 0]
        p1 = np.take_along_axis(samples, j[..., None] + 1, axis=2)[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            offset = -half + du * (j + (level - p0) / (p1 - p0))
        radii = rough + sign * offset
    else:  # the step's position from the profile's integral between the ring's own levels
        ring_dark, ring_light = levels
        radii = rough
        for _ in range(2):  # the second window centred on the first estimate
            samples, xs, ys = window(radii)
            area = du * (samples.sum(axis=2) - 0.5 * (samples[..., 0] + samples[..., -1]))
            offset = (half * (ring_dark + ring_light) - area) / (ring_light - ring_dark)
            radii = radii + sign * offset
        dark = 0.5 * (samples[..., 0] + samples[..., 1])
        bright = 0.5 * (samples[..., -1] + samples[..., -2])
    inside_window = (xs.min(axis=2) >= 0) & (ys.min(axis=2) >= 0)
    inside_window &= (xs.max(axis=2) <= width - 1) & (ys.max(axis=2) <= height - 1)
    valid = rough_ok[None] & has & inside_window & (bright - dark >= min_contrast) & np.isfinite(radii)
    valid &= radii > 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.abs(np.diff(samples, axis=2)).max(axis=2) / du
        width_px = (bright - dark) / (slope * math.sqrt(2 * math.pi))
    return np.where(valid, radii, 0.0), valid, dark, bright, width_px


def _measure(
    detector: RingDetector, grey: np.ndarray, centre: np.ndarray, reach: float, threshold: float
) -> Detections | None:
    """One candidate measured from its seen arcs, or None when it fails a test.

    Two passes of rays: the first from the candidate's centre, each edge at its window's mid-grey, the
    ellipses sought among the points; the second from the centre found, the edges placed by the
    profile's integral between the ring's own levels, from the first pass's ellipses.
    """
    options = detector.options
    fitted = None
    levels = None
    conics = None
    for _ in range(2):
        origin = centre
        radii, valid, dark, bright, widths = _edges(grey, centre, reach, threshold, options.min_contrast, levels)
        if valid.sum(axis=1).min() < _MIN_POINTS:
            return None
        # the ring's own levels: medians over the rays that crossed both edges at about the ratio
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = radii[1] / radii[0]
        both = valid[0] & valid[1] & (np.abs(ratios / detector.ratio - 1.0) <= 2.0 * options.ratio_tolerance)
        if both.sum() < _MIN_BOTH:
            return None
        ring_dark = float(np.median(dark[:, both]))
        ring_light = float(np.median(bright[:, both]))
        contrast = ring_light - ring_dark
        if contrast < options.min_contrast:
            return None
        tolerance = _LEVEL_TOLERANCE * contrast
        valid &= (np.abs(dark - ring_dark) <= tolerance) & (np.abs(bright - ring_light) <= tolerance)
        variances = np.array([np.median(widths[e, valid[e]] ** 2) for e in range(2)]) if levels else np.zeros(2)
        fitted = _arcs(centre, radii, valid, variances, conics)
        if fitted is None:
            return None
        conics, kept, _ = fitted
        blur = float(np.median(widths[0, kept[0]]))
        centre = projective_centres(conics[:1], conics[1:])[0]
        _, axes, _ = ellipses_from_conics(conics[:1])
        if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(axes))):
            return None
        reach = 1.3 * float(axes[0, 0]) + 3.0
        levels = (ring_dark, ring_light)
        threshold = 0.5 * (ring_dark + ring_light)
    assert fitted is not None and levels is not None
    noise = _noise(grey, origin, fitted[1], fitted[2])
    return _accepted(detector, grey, fitted, threshold, blur, noise / (levels[1] - levels[0]))


def _noise(grey: np.ndarray, origin: np.ndarray, kept: np.ndarray, points: np.ndarray) -> float:
    """The image's noise about a ring [grey levels], robustly, from the rays that saw both edges.

    At the nearest pixels of the middle of its white centre, of its band and of its pad (2.5 px out),
    one of each per ray (different pixels: independent), the spread about each median (1.4826 MAD), the
    median of the three. The edges' residuals are tested against it (:data:`_MAX_FIT_NOISE`).
    """
    both = kept[0] & kept[1]
    if both.sum() < 6:
        return math.inf
    outer, inner = points[0, both], points[1, both]
    out = outer - origin
    places = (
        origin + 0.5 * (inner - origin),
        0.5 * (outer + inner),
        outer + 2.5 * out / np.linalg.norm(out, axis=1)[:, None],
    )
    height, width = grey.shape
    spreads = []
    for place in places:
        u = np.clip(np.rint(place[:, 0]).astype(np.intp), 0, width - 1)
        v = np.clip(np.rint(place[:, 1]).astype(np.intp), 0, height - 1)
        values = grey[v, u].astype(float)
        spreads.append(1.4826 * float(np.median(np.abs(values - np.median(values)))))
    return float(np.median(spreads))


def _arcs(
    centre: np.ndarray, radii: np.ndarray, valid: np.ndarray, variances: np.ndarray, previous: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Both edges' ellipses from their seen points: conics (2, 3, 3), kept points (2, R), points (2, R, 2).

    ``variances`` (2,): each edge's blur variance [px^2]. A blur moves a curved edge towards its centre
    of curvature by ``variance * curvature / 2``: nothing on a circle seen whole, but on a tilted ring
    up to a tenth of a pixel at the ends of the inner ellipse's major axis, which an arc that sees one
    end and not the other turns into a shift of the centre. The points are moved back along their rays
    by the first fit's curvature and the ellipse fitted again. ``previous`` (2, 3, 3): the last pass's
    conics, the robust fits' only hypotheses (None: sought among the points).
    """
    points = centre + radii[..., None] * _DIRECTIONS[None]
    conics = np.empty((2, 3, 3))
    kept = np.zeros((2, _RAYS), bool)
    for edge in range(2):
        x, y = points[edge, :, 0], points[edge, :, 1]
        start = None if previous is None else previous[edge]
        conic, inliers = _robust_conic(x, y, valid[edge], _RANSAC_PX, _MIN_INLIER_PX, start)
        if conic is None:
            return None
        # drop the points near a covered or rejected ray's edge (where the occluder's edge pulls them)
        expected = centre + _radii_along(conic, centre, _DIRECTIONS)[:, None] * _DIRECTIONS
        bad = ~inliers & np.all(np.isfinite(expected), axis=1)
        if bad.any():
            near = np.linalg.norm(points[edge, :, None] - expected[None, bad], axis=2).min(axis=1)
            inliers &= (near > _GUARD_PX) & ~np.roll(bad, 1) & ~np.roll(bad, -1)  # and the rays beside
        if inliers.sum() < _MIN_POINTS:
            return None
        conic = _fit(x, y, inliers[None])[0]
        curvature, cosine = _curvature(conic, x, y)
        with np.errstate(invalid="ignore", divide="ignore"):
            moved = radii[edge] + 0.5 * variances[edge] * curvature / np.maximum(cosine, 0.3)
        points[edge] = centre + np.where(inliers, moved, radii[edge])[:, None] * _DIRECTIONS
        conics[edge] = _fit(points[edge, :, 0], points[edge, :, 1], inliers[None])[0]
        kept[edge] = inliers
    return conics, kept, points


def _curvature(conic: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A conic's curvature at points on it [1/px], and the cosine between its normal and each ray there."""
    a, b, c, d, e = conic[0, 0], conic[0, 1], conic[1, 1], conic[0, 2], conic[1, 2]
    gx, gy = a * x + b * y + d, b * x + c * y + e  # half the gradient
    norm = np.hypot(gx, gy)
    with np.errstate(invalid="ignore", divide="ignore"):
        curvature = np.abs(a * gy * gy - 2 * b * gx * gy + c * gx * gx) / norm**3
        cosine = np.abs(gx * _DIRECTIONS[:, 0] + gy * _DIRECTIONS[:, 1]) / norm
    return curvature, cosine


def _accepted(
    detector: RingDetector,
    grey: np.ndarray,
    fitted: tuple[np.ndarray, np.ndarray, np.ndarray],
    threshold: float,
    blur: float,
    relative_noise: float,
) -> Detections | None:
    """The tests of a ring measured from its arcs, and its Detections (one ring) when it passes.

    ``relative_noise``: the image's noise about the ring over its contrast.
    """
    options = detector.options
    conics, kept, points = fitted
    centres, axes, angles = ellipses_from_conics(conics)
    if not np.all(np.isfinite(axes)):
        return None
    rms = np.empty(2)
    seen = np.empty(2)
    for edge in range(2):
        p = points[edge, kept[edge]]
        distance = _distances(conics[edge][None], p[:, 0], p[:, 1])[0]
        rms[edge] = math.sqrt(float(np.mean(distance**2)))
        seen[edge] = _seen_angle(p, centres[edge], axes[edge], angles[edge])
    fit = max(rms[0] / axes[0, 1], rms[1] / (axes[1, 1] + 1.0))
    ratio_error = abs(math.sqrt(axes[1].prod() / axes[0].prod()) / detector.ratio - 1.0)
    offcentre = float(np.linalg.norm(centres[0] - centres[1])) / axes[0, 1]
    shape = abs(axes[1, 1] / axes[1, 0] - axes[0, 1] / axes[0, 0])
    if not (
        fit <= options.max_fit_error
        and ratio_error <= options.ratio_tolerance
        and offcentre <= options.max_offcentre
        and shape <= options.max_shape_mismatch
        and 2 * axes[0, 0] <= options.max_diameter_px
        and seen.min() >= math.radians(_MIN_ARC_DEG)
        and rms.max() <= _MAX_FIT_NOISE * max(relative_noise, _MIN_RELATIVE_NOISE)
        and rms.max() <= _MAX_FIT_SPREAD * rms.min()
    ):
        return None
    sigmas = np.maximum(rms * np.sqrt(kept.sum(axis=1) / np.maximum(kept.sum(axis=1) - 5, 1)), 1e-3)
    joint = _concentric(conics, points[0, kept[0]], points[1, kept[1]], sigmas)
    if joint is None:
        return None
    centre, covariance, conics = joint
    height, width = grey.shape
    if not (
        np.all(np.isfinite(conics))
        and np.sqrt(np.linalg.eigvalsh(covariance).max()) <= _MAX_CENTRE_STD_PX
        and 0 <= centre[0] <= width - 1
        and 0 <= centre[1] <= height - 1
    ):
        return None
    return _detection(detector, conics, kept, points, centre, covariance, fit, ratio_error, threshold, blur, sigmas)


def _concentric(
    conics: np.ndarray, outer: np.ndarray, inner: np.ndarray, sigmas: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Both edges fitted at once as the images of two concentric circles.

    Returns the centre (2,) [px], its covariance (2, 2) [px^2] and the two conics (2, 3, 3), or None.

    The image of a circle's concentric copy is ``C_inner = C_outer + m m^T`` (m the plane's vanishing
    line, scaled), and their common centre is the pole of that line, ``C_outer^-1 m``: eight parameters
    where two free conics have ten, the two arcs constraining one centre. On an arc this matters: the
    free inner conic of a 200 degree arc put the centre 0.02-0.11 px (RMS) from the truth, the
    concentric fit 0.014-0.032 px (25-45 % covered, tests/test_occlusion_rings.py). Gauss-Newton on
    the points' first-order geometric distances over their edge's noise ``sigmas`` (2,) [px], from the
    two free conics; the covariance is the fit's, propagated to the centre, plus :data:`_FLOOR_PX`.

    Args:
        conics: (2, 3, 3) the free fits of the outer and inner edges [px].
        outer: (n, 2) the outer edge's points [px].
        inner: (m, 2) the inner edge's points [px].
        sigmas: (2,) each edge's noise [px].
    """
    middle, axes, _ = ellipses_from_conics(conics[:1])
    shift, scale = middle[0], float(axes[0, 0])
    T = np.array([[scale, 0.0, shift[0]], [0.0, scale, shift[1]], [0.0, 0.0, 1.0]])  # normalised -> px
    normalised = T.T @ conics @ T
    outer_conic = normalised[0] / -normalised[0, 2, 2]
    inner_conic = normalised[1]
    # C_inner / lambda - C_outer is m m^T for the double eigenvalue lambda of C_outer^-1 C_inner
    values = np.linalg.eigvals(np.linalg.solve(outer_conic, inner_conic)).real
    gaps = np.abs(values[:, None] - values[None]) + np.diag(np.full(3, np.inf))
    i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
    spread, vectors = np.linalg.eigh(inner_conic / (0.5 * (values[i] + values[j])) - outer_conic)
    largest = int(np.argmax(np.abs(spread)))
    line = math.sqrt(abs(spread[largest])) * vectors[:, largest]
    p = np.array([outer_conic[0, 0], outer_conic[0, 1], outer_conic[1, 1], outer_conic[0, 2], outer_conic[1, 2], *line])
    points = [np.column_stack(((q - shift) / scale, np.ones(len(q)))) for q in (outer, inner)]
    weights = scale / sigmas  # residuals in units of each edge's noise

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        C = np.array([[p[0], p[1], p[3]], [p[1], p[2], p[4]], [p[3], p[4], -1.0]])
        return C, C + np.outer(p[5:], p[5:])

    design = [np.column_stack((x * x, 2 * x * y, y * y, 2 * x, 2 * y)) for x, y, _ in (h.T for h in points)]

    def residuals(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The points' distances over their noise, and their derivatives.

        The derivatives hold the gradient's norm (Sampson's): exact at the fit, where the values vanish.
        """
        out, rows = [], []
        for edge, (C, h, w) in enumerate(zip(unpack(p), points, weights)):
            Ch = h @ C
            scale_n = w / (2.0 * np.hypot(Ch[:, 0], Ch[:, 1]))
            out.append(scale_n * np.einsum("ni,ni->n", Ch, h))
            along_m = 2.0 * (h @ p[5:])[:, None] * h if edge else np.zeros((len(h), 3))
            rows.append(scale_n[:, None] * np.column_stack((design[edge], along_m)))
        return np.concatenate(out), np.concatenate(rows)

    def centre_of(p: np.ndarray) -> np.ndarray:
        x = np.linalg.solve(unpack(p)[0], p[5:])
        return x[:2] / x[2] * scale + shift

    def jacobian(function, p: np.ndarray, value: np.ndarray) -> np.ndarray:
        steps = np.eye(len(p)) * _JACOBIAN_STEP
        return np.stack([(function(p + step) - value) / _JACOBIAN_STEP for step in steps], axis=-1)

    try:
        for _ in range(_ITERATIONS):
            r, J = residuals(p)
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            p = p + step
            if np.max(np.abs(step)) < 1e-9:
                break
        r, J = residuals(p)
        centre = centre_of(p)
        Jc = jacobian(centre_of, p, centre)
        covariance = Jc @ np.linalg.pinv(J.T @ J) @ Jc.T + _FLOOR_PX**2 * np.eye(2)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(covariance))):
        return None
    inverse = np.linalg.inv(T)
    return centre, covariance, inverse.T @ np.stack(unpack(p)) @ inverse


def _detection(
    detector: RingDetector,
    conics: np.ndarray,
    kept: np.ndarray,
    points: np.ndarray,
    centre: np.ndarray,
    covariance: np.ndarray,
    fit: float,
    ratio_error: float,
    threshold: float,
    blur: float,
    sigmas: np.ndarray,
) -> Detections:
    """The Detections of one ring measured from its arcs (the fields as the core fills them)."""
    options = detector.options
    outer_n = inner_n = camera_matrix = None
    camera = detector.camera
    if camera is not None and detector._undistort:
        # the concentric fit again in undistorted normalised coordinates; the exact centre mapped back
        normalised = camera.normalised(points.reshape(-1, 2)).reshape(2, _RAYS, 2)
        free = np.stack([_fit(normalised[e, :, 0], normalised[e, :, 1], kept[e][None])[0] for e in range(2)])
        joint = _concentric(free, normalised[0, kept[0]], normalised[1, kept[1]], sigmas / camera.fx)
        if joint is not None:
            centre_n, _, refitted = joint
            pixel = camera.project(np.array([[centre_n[0], centre_n[1], 1.0]]))[0]
            if np.all(np.isfinite(pixel)):
                centre, outer_n, inner_n = pixel, refitted[:1], refitted[1:]
        if outer_n is None:
            outer_n, inner_n = free[:1], free[1:]
    elif camera is not None:
        camera_matrix = detector._camera_matrix
    middles, axes, angles = ellipses_from_conics(conics)
    phases = np.sort(_phases(points[0, kept[0]], middles[0], axes[0], angles[0]))
    gaps = np.diff(np.concatenate((phases, phases[:1] + 2 * np.pi)))
    usual = 2 * np.pi / _RAYS
    covered = float(np.clip(1.0 - np.minimum(gaps, 2.5 * usual).sum() / (2 * np.pi), 0.0, 1.0))
    agreement = max(1.0 - fit / options.max_fit_error, 0.0) * max(1.0 - ratio_error / options.ratio_tolerance, 0.0)
    quality = float(kept[0].mean() * kept[1].mean() * math.sqrt(agreement))
    directions = np.column_stack((np.cos(_CORE_ANGLES), np.sin(_CORE_ANGLES)))
    edge_radii = np.stack([_radii_along(conics[e], centre, directions) for e in range(2)])
    radius = None if detector.outer_diameter is None else 0.5 * detector.outer_diameter
    return Detections(
        centre[None],
        conics[None, 0],
        conics[None, 1],
        np.array([quality]),
        np.array([threshold]),
        outer_n,
        inner_n,
        radius,
        np.array([blur]),
        camera_matrix,
        np.nan_to_num(edge_radii, nan=0.0)[None],
        covered=np.array([covered]),
        centre_covariance=covariance[None],
    )
