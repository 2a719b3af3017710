"""The ring detector's full search on what a real camera gives (issue 28): sensor noise, texture, uneven
light, thin oblique rings; checked against the renderer's projected true centres."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect import RingDetector
from vvstrack.detect.rings import flat_margin
from vvstrack.sim.synthetic import facing_ring, render_rings, ring_grid, smooth_texture

from .conftest import xtion


def camera(width: int, height: int) -> vt.Camera:
    return vt.Camera(600.0, 600.0, (width - 1) / 2, (height - 1) / 2, width, height)


def check_rings(found, truth: np.ndarray, worst_px: float = 0.5, rms_px: float = 0.1) -> np.ndarray:
    """Every true ring found within ``worst_px``, no detection that is no ring; the errors [px]."""
    assert len(found) == len(truth), (len(found), len(truth))
    distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
    errors = distance.min(axis=0)
    assert np.all(distance.min(axis=1) < worst_px), "a detection that is no ring"
    assert errors.max() < worst_px, errors.max()
    assert np.sqrt(np.mean(errors**2)) <= rms_px
    return errors


class TracedPoints:
    """Counts the contour points cv2.findContours returns (the search's cost grows with them)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.points = 0
        original = cv2.findContours

        def counted(*args, **kwargs):
            contours, hierarchy = original(*args, **kwargs)
            self.points += sum(len(c) for c in contours)
            return contours, hierarchy

        monkeypatch.setattr(cv2, "findContours", counted)


@pytest.mark.parametrize("noise", [0.0, 2.0, 5.0, 8.0])
def test_sensor_noise_traces_no_speckle(noise: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """A flat grey 800 x 600 frame with white noise: the whole search traces about the image's border
    at the levels above the grey (2100 points), with or without noise (before the noise margin, a
    threshold at the background's grey traced tens of thousands per level), and finds nothing."""
    image = render_rings(camera(800, 600), [], noise=noise, rng=np.random.default_rng(int(noise)))
    traced = TracedPoints(monkeypatch)
    assert len(RingDetector(0.4).detect(image)) == 0
    print(f"noise {noise:.0f}: {traced.points} contour points traced")
    assert traced.points <= 3000


@pytest.mark.parametrize("noise", [2.0, 5.0])
def test_the_search_costs_the_same_with_rings_in_noise(noise: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """Nine rings in noise: the traced points are those of the rings and their pads, not of the noise."""
    cam = camera(800, 600)
    rng = np.random.default_rng(7)
    rings = ring_grid(cam, 9, rng)
    clean = render_rings(cam, rings, noise=0.0)
    noisy = render_rings(cam, rings, noise=noise, rng=rng)
    detector = RingDetector(0.4)
    counts = []
    for image in (clean, noisy):
        traced = TracedPoints(monkeypatch)
        detector.detect(image)
        counts.append(traced.points)
    print(f"noise {noise:.0f}: {counts[1]} contour points traced, {counts[0]} without noise")
    assert counts[1] <= 2.0 * counts[0] + 500


@pytest.mark.parametrize(
    ("width", "height", "count", "noise", "textured"),
    [(800, 600, 9, 0.0, False), (800, 600, 9, 2.0, False), (800, 600, 9, 5.0, False), (800, 600, 9, 2.0, True),
     (1280, 720, 12, 3.0, False)],
)  # fmt: skip
def test_every_ring_of_clean_and_noisy_renders_to_a_tenth_of_a_pixel(
    width: int, height: int, count: int, noise: float, textured: bool
) -> None:
    """Rings 24-60 px across tilted up to 50 degrees, the full search (every pass): all found, each
    within 0.5 px of its projected true centre, RMS at most 0.1 px, nothing else."""
    cam = camera(width, height)
    rng = np.random.default_rng(int(10 * noise) + width + textured)
    detector = RingDetector(0.4)
    errors = []
    for _ in range(3):
        rings = ring_grid(cam, count, rng)
        background = smooth_texture(height, width, rng) if textured else None
        image = render_rings(cam, rings, background=background, noise=noise, rng=rng)
        truth = cam.project(np.array([ring.centre for ring in rings]))
        errors.extend(check_rings(detector.detect(image), truth))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"{width} x {height}, noise {noise}, textured {textured}: RMS {rms:.3f} px, worst {max(errors):.3f} px")


def test_a_ring_in_shadow_is_found_beside_lit_ones() -> None:
    """Four rings in light and one in a shadow that divides every grey level by four: Otsu's threshold
    of the frame lies above the shadowed ring's white; the sequence of levels finds it."""
    cam = xtion()
    rng = np.random.default_rng(3)
    rings = [facing_ring(cam, 100 + 110 * i, 140, 600.0 * 0.04 / 40, 20, 60 * i) for i in range(4)]
    rings.append(facing_ring(cam, 480, 360, 600.0 * 0.04 / 50, 30, 10))
    image = render_rings(cam, rings, blur_px=1.0, noise=0.0).astype(float)
    v, u = np.mgrid[0:480, 0:640]
    image[(u > 380) & (v > 260)] /= 4.0
    image = np.clip(image + rng.normal(0.0, 1.0, image.shape), 0, 255).round().astype(np.uint8)
    truth = cam.project(np.array([ring.centre for ring in rings]))
    found = RingDetector(0.4).detect(image)
    check_rings(found, truth)
    otsu, _ = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    assert otsu > 225 / 4  # the shadowed ring needs a threshold of its own


def test_flat_margin_follows_the_noise_and_spares_edges() -> None:
    """On a pyramid level of a noisy frame nearly every pixel is flat, its margin four noise sigmas (as
    estimated from the 3 x 3 ranges of whole grey levels) plus one, capped at 0.3 x the contrast; near
    an edge of the smallest contrast there is none."""
    rng = np.random.default_rng(1)
    for sigma in (2.0, 5.0, 8.0):
        noisy = np.clip(128 + rng.normal(0.0, sigma, (400, 600)), 0, 255).round().astype(np.uint8)
        level = cv2.pyrDown(noisy)
        margin = flat_margin(level, 25.0)
        assert np.mean(margin == margin.max()) > 0.99  # (nearly) every pixel flat
        assert min(3.0 * np.std(level.astype(float)) + 1, 7.0) <= margin.max() <= 7  # 4 sigma, as estimated
    step = np.full((40, 40), 100, np.uint8)
    step[:, 20:] = 125
    margin = flat_margin(step, 25.0)
    assert np.all(margin[:, 19:21] == 0) and np.all(margin[:, :17] > 0)


def oblique_scenes(trials: int, seed: int, tilt: tuple[float, float]) -> tuple[float, float]:
    """Six rings 20-40 px across tilted ``tilt`` degrees from face-on: recall and worst error [px]."""
    cam = xtion()
    rng = np.random.default_rng(seed)
    detector = RingDetector(0.4)
    hits, worst = 0, 0.0
    for _ in range(trials):
        rings = []
        for i in range(6):
            depth = cam.fx * 0.04 / rng.uniform(20, 40)
            u, v = 110 + (i % 3) * 210 + rng.uniform(-15, 15), 130 + (i // 3) * 220 + rng.uniform(-15, 15)
            rings.append(facing_ring(cam, u, v, depth, rng.uniform(*tilt), rng.uniform(0, 360)))
        image = render_rings(cam, rings, blur_px=0.6, noise=2.0, rng=rng)
        truth = cam.project(np.array([ring.centre for ring in rings]))
        found = detector.detect(image)
        if len(found):
            distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=1)
            assert np.all(distance < 2.0), "a detection that is no ring"
            hits += len(found)
            worst = max(worst, float(distance.max()))
    return hits / (6 * trials), worst


def test_thin_oblique_rings_are_found_to_a_few_tenths_of_a_pixel() -> None:
    """Rings 20-40 px seen 60-75 degrees from face-on (issue 28: recall at least 0.9, worst 0.3 px): the
    coarse level loses their thin white centre; full-resolution windows and the filled dark ellipses
    of the coarse level find them. Up to 60 degrees every ring is found."""
    recall, worst = oblique_scenes(20, 0, (60.0, 75.0))
    print(f"60-75 degrees: recall {recall:.2f}, worst {worst:.3f} px")
    assert recall >= 0.9 and worst <= 0.3
    recall, worst = oblique_scenes(10, 1, (0.0, 60.0))
    print(f"0-60 degrees: recall {recall:.2f}, worst {worst:.3f} px")
    assert recall == 1.0 and worst <= 0.3
