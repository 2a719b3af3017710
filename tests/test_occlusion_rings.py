"""Rings partly covered by an occluder (issue 28): found from the arcs of their edges that are seen, never
accepted off by more than 0.5 px, with an honest covariance; checked against the projected true centres.

The held-out scenes (:func:`occluded_scene`, seeded): nine rings 24-60 px across tilted up to 50 degrees
on an 800 x 600 frame, each crossed by an occluder (a hand, a forearm) whose edge, straight or gently
curved, covers a drawn share of the ring's area; dark (15-70) or bright (200-250), its edge soft over
1 px; then an optics blur of 0.6 px and sensor noise of 2 grey levels. Rendered with 8 x 8 sub-pixels:
at the renderer's default 4 x 4 the rings' own edges are stepped by up to 0.1 px, which a whole ring
averages out but an arc does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect import Detections, RingDetector, RingDetectorOptions
from vvstrack.detect.conics import ellipses_from_conics, fit_conics
from vvstrack.sim.synthetic import RingPose, camera_image, render_rings, ring_grid, smooth_texture

CAMERA = vt.Camera(600.0, 600.0, 399.5, 299.5, 800, 600)
OCCLUDED = RingDetectorOptions(occluded=True)  # the pass over rings partly covered (off by default)
BANDS = ((0.0, 0.25), (0.25, 0.45), (0.45, 0.6))
_GOLDEN = 2.399963229728653  # golden angle [rad]: an even spread of points over the unit disc
_DISC = np.sqrt((np.arange(4000) + 0.5) / 4000)[:, None] * np.column_stack(
    (np.cos(_GOLDEN * np.arange(4000)), np.sin(_GOLDEN * np.arange(4000)))
)


@dataclass
class Scene:
    """An occluded frame, its noiseless image, the projected true centres and the true covered shares."""

    image: np.ndarray
    ideal: np.ndarray
    truth: np.ndarray  # (k, 2) [px]
    area: np.ndarray  # (k,) share of each ring's area under its occluder
    arc: np.ndarray  # (k,) share of each ring's outer edge under it
    diameters: np.ndarray  # (k,) each ring's outer diameter along its major axis [px]


def _rim(ring: RingPose, radius: float, count: int = 64) -> np.ndarray:
    """(count, 2) pixels of a circle of ``radius`` [m] about the ring's centre, in its plane."""
    n = ring.normal / np.linalg.norm(ring.normal)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    t = 2 * np.pi * np.arange(count) / count
    return CAMERA.project(ring.centre + radius * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2))


def _depth(x: np.ndarray, y: np.ndarray, centre: np.ndarray, normal: np.ndarray, bend: float, offset: float):
    """Signed distance [px] of points (x, y) into an occluder whose edge passes ``offset`` [px] from
    ``centre`` along ``normal``, straight or bent to a circle of radius ``bend`` [px]."""
    along = (x - centre[0]) * normal[0] + (y - centre[1]) * normal[1] - offset
    if np.isinf(bend):
        return along
    middle = centre + normal * (offset + bend)
    return bend - np.hypot(x - middle[0], y - middle[1])


def occluded_scene(
    rng: np.random.Generator, band: tuple[float, float], rings: bool = True, background: np.ndarray | None = None
) -> Scene:
    """Nine rings, each under its own occluder covering a share of its area drawn in ``band``.

    Half the occluders have a straight edge (a half-plane), half a gently curved one (a disc 4-8 times
    the ring's radius); each is cut off three ring radii from the ring's centre, so it covers no other
    ring. With ``rings`` False only the rings' white pads are drawn under the occluders.
    """
    poses = ring_grid(CAMERA, 9, rng)
    ideal = render_rings(CAMERA, poses, background=background, blur_px=0.0, noise=0.0, supersample=8,
                         dark=25.0 if rings else 225.0).astype(float)  # fmt: skip
    height, width = ideal.shape
    v, u = np.mgrid[0:height, 0:width].astype(float)
    area, arc, diameters = [], [], []
    for ring in poses:
        rim = _rim(ring, 0.5 * ring.outer_diameter)
        conic, _ = fit_conics(rim[None, :, 0], rim[None, :, 1], np.ones((1, len(rim)), bool))
        (centre,), ((a, b),), (angle,) = ellipses_from_conics(conic)
        diameters.append(2.0 * a)
        axes = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]) * [a, b]
        inside = centre + _DISC @ axes.T  # points evenly over the ring's image
        theta = rng.uniform(0.0, 2 * np.pi)
        normal = np.array([np.cos(theta), np.sin(theta)])
        bend = rng.uniform(4.0, 8.0) * a if rng.random() < 0.5 else np.inf  # radius of the occluder's edge [px]

        def depth(x: np.ndarray, y: np.ndarray, offset: float, occluder=(centre, normal, bend)) -> np.ndarray:
            return _depth(x, y, *occluder, offset)

        share = rng.uniform(*band)
        low, high = -1.2 * a, 1.2 * a  # the edge's offset for that share of the area, by bisection
        for _ in range(40):
            offset = 0.5 * (low + high)
            low, high = (offset, high) if np.mean(depth(*inside.T, offset) > 0) > share else (low, offset)
        area.append(np.mean(depth(*inside.T, offset) > 0))
        arc.append(np.mean(depth(*rim.T, offset) > 0))
        level = rng.uniform(15.0, 70.0) if rng.random() < 0.5 else rng.uniform(200.0, 250.0)
        alpha = np.clip(0.5 + depth(u, v, offset), 0.0, 1.0)  # a soft 1 px edge
        alpha *= np.clip(3.0 * a - np.hypot(u - centre[0], v - centre[1]), 0.0, 1.0)
        ideal = ideal * (1.0 - alpha) + level * alpha
    image = camera_image(ideal, rng, blur_px=0.6, noise=2.0)
    truth = CAMERA.project(np.array([ring.centre for ring in poses]))
    return Scene(image, ideal, truth, np.array(area), np.array(arc), np.array(diameters))


def matched(found: Detections, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each detection, the true ring nearest it and the distance to its centre [px]."""
    if not len(found):
        return np.empty(0, int), np.empty(0)
    distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
    return distance.argmin(axis=1), distance.min(axis=1)


def band_figures(band: tuple[float, float], scenes: int, seed: int) -> tuple[float, float, float, int]:
    """Recall, worst and RMS error of the found rings [px], and detections that are no ring, over ``scenes``."""
    detector = RingDetector(0.4, options=OCCLUDED)
    rng = np.random.default_rng(seed)
    errors, false, total = [], 0, 0
    for _ in range(scenes):
        scene = occluded_scene(rng, band)
        ring, distance = matched(detector.detect(scene.image), scene.truth)
        false += int(np.sum(distance > 2.0))
        assert len(set(ring[distance <= 2.0])) == np.sum(distance <= 2.0), "a ring found twice"
        errors.extend(distance[distance <= 2.0])
        total += len(scene.truth)
    errors = np.array(errors)
    worst = float(errors.max()) if len(errors) else 0.0
    rms = float(np.sqrt(np.mean(errors**2))) if len(errors) else 0.0
    return len(errors) / total, worst, rms, false


@pytest.mark.parametrize(("band", "recall_at_least"), [(BANDS[0], 0.9), (BANDS[1], 0.8), (BANDS[2], 0.0)])
def test_occluded_rings_are_found_and_never_off_by_half_a_pixel(
    band: tuple[float, float], recall_at_least: float
) -> None:
    """Issue 28: 25-45 % covered, at least 80 % found; in every band none accepted off by more than 0.5 px
    and no detection that is no ring (before the arcs' pass: 4 of 14 found up to 25 %, none above)."""
    recall, worst, rms, false = band_figures(band, 4, 28 + int(100 * band[0]))
    print(f"covered {band[0]:.0%}-{band[1]:.0%}: recall {recall:.2f}, worst {worst:.3f} px, RMS {rms:.3f} px")
    assert recall >= recall_at_least
    assert worst <= 0.5
    assert false == 0


def test_the_covered_share_is_reported() -> None:
    """A ring measured from its arcs reports the share of its outer edge it did not use: the true
    covered share plus the few rays beside the occluder it leaves out; a ring seen whole reports 0."""
    rng = np.random.default_rng(5)
    detector = RingDetector(0.4, options=OCCLUDED)
    reported, true = [], []
    for band in BANDS[:2]:
        scene = occluded_scene(rng, band)
        found = detector.detect(scene.image)
        ring, distance = matched(found, scene.truth)
        assert found.covered is not None and found.centre_covariance is not None
        for j in np.flatnonzero(distance <= 2.0):
            if np.isnan(found.centre_covariance[j, 0, 0]):  # measured whole by the core
                assert found.covered[j] == 0.0
            else:
                reported.append(found.covered[j])
                true.append(scene.arc[ring[j]])
    reported, true = np.array(reported), np.array(true)
    print(f"{len(reported)} rings from their arcs: reported - true covered share {np.round(reported - true, 2)}")
    assert len(reported) >= 10
    assert np.all(reported >= true - 0.05) and np.all(reported <= true + 0.15)


@pytest.mark.slow
def test_the_covariance_of_an_occluded_centre_is_honest() -> None:
    """Monte Carlo over the sensor noise on fixed scenes (25-45 % covered): the centres' Mahalanobis
    errors against the truth by their own covariance, (e^T C^-1 e) / 2, average near 1 (the free
    conics' Jacobian alone gave 1.5-2.3: their arcs' systematic errors did not enter it), and the
    covariance shrinks as the arcs lengthen."""
    detector = RingDetector(0.4, options=OCCLUDED)
    rng = np.random.default_rng(30)
    normalised, spread = [], {}
    for band in BANDS[:2]:
        scene = occluded_scene(rng, band)
        for _ in range(12):
            found = detector.detect(camera_image(scene.ideal, rng, blur_px=0.6, noise=2.0))
            ring, distance = matched(found, scene.truth)
            for j in np.flatnonzero((distance <= 2.0) & np.isfinite(found.centre_covariance[:, 0, 0])):
                error = found.centres[j] - scene.truth[ring[j]]
                C = found.centre_covariance[j]
                normalised.append(error @ np.linalg.solve(C, error) / 2)
                spread.setdefault(band, []).append(np.sqrt(np.trace(C) / 2))
    mean = float(np.mean(normalised))
    print(f"{len(normalised)} centres: mean (e^T C^-1 e) / 2 = {mean:.2f}; median std per band "
          f"{ {band: round(float(np.median(s)), 3) for band, s in spread.items()} } px")  # fmt: skip
    assert len(normalised) >= 150
    assert 0.7 <= mean <= 1.4
    assert np.median(spread[BANDS[0]]) < np.median(spread[BANDS[1]])


@pytest.mark.parametrize("textured", [False, True])
def test_occluders_alone_are_no_rings(textured: bool) -> None:
    """The same occluders over the rings' white pads with no ring, on grey or a texture: nothing found."""
    rng = np.random.default_rng(40 + textured)
    detector = RingDetector(0.4, options=OCCLUDED)
    for band in BANDS:
        background = smooth_texture(600, 800, rng) if textured else None
        scene = occluded_scene(rng, band, rings=False, background=background)
        found = detector.detect(scene.image)
        assert len(found) == 0, found.centres


def test_the_pass_changes_nothing_for_rings_seen_whole() -> None:
    """On frames of unoccluded rings (noise, texture) the full search finds the same rings, to the bit,
    with the arcs' pass as without it (the default); their covariance field stays None."""
    rng = np.random.default_rng(50)
    with_arcs, without = RingDetector(0.4, options=OCCLUDED), RingDetector(0.4)
    for textured in (False, True):
        rings = ring_grid(CAMERA, 9, rng)
        background = smooth_texture(600, 800, rng) if textured else None
        image = render_rings(CAMERA, rings, background=background, noise=2.0, rng=rng)
        a, b = with_arcs.detect(image), without.detect(image)
        assert len(a) == len(b) == 9
        np.testing.assert_array_equal(a.centres, b.centres)
        assert a.covered is None and a.centre_covariance is None


def test_detections_keep_the_covered_share_through_subset_and_concatenate() -> None:
    """Rings measured whole and rings from arcs joined: the whole ones get 0 and a NaN covariance."""
    whole = Detections.from_centres([[10.0, 20.0], [30.0, 40.0]])
    arcs = Detections.from_centres([[50.0, 60.0]])
    arcs = Detections(arcs.centres, arcs.outer, arcs.inner, arcs.quality, arcs.thresholds,
                      covered=np.array([0.4]), centre_covariance=np.array([0.01 * np.eye(2)]))  # fmt: skip
    joined = Detections.concatenate([whole, arcs])
    np.testing.assert_array_equal(joined.covered, [0.0, 0.0, 0.4])
    assert np.all(np.isnan(joined.centre_covariance[:2])) and joined.centre_covariance[2, 0, 0] == 0.01
    picked = joined.subset([2, 0])
    np.testing.assert_array_equal(picked.covered, [0.4, 0.0])
    assert Detections.concatenate([whole, whole]).covered is None
