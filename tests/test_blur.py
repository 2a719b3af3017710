"""Rings smeared by motion blur (issue 28): found and measured at the middle of the exposure.

Held-out scenes of our own: rings 22-40 px across tilted up to 60 degrees from face-on, each frame smeared
along a random direction by an exact box (:func:`vvstrack.sim.synthetic.blurred_exposure`), then the
sensor's noise of 2 grey levels; the truth is the projection of each ring's centre, where the box is
centred (the middle of the exposure).
"""

from __future__ import annotations

import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect import RingDetector
from vvstrack.sim.synthetic import blurred_exposure, facing_ring, render_rings, smooth_texture

from .conftest import xtion

#: a detection farther than this from every true centre is no ring [px]
FALSE_PX = 2.0
#: the measured blur's median errors: direction [deg] and length [px] (test_the_blur_is_measured_from_each_ring:
#: median 0.6 deg, 18.0 px for 15)
TURN_DEG, LENGTH_PX = 2.0, 3.5
#: the tracked rings' largest centre error through the blurred pan [px] (measured 0.70: above the
#: search's 0.5, test_tracking_keeps_every_ring_through_15_px_of_blur)
TRACKED_PX = 1.0


def blurred_scene(
    camera: vt.Camera, rng: np.random.Generator, length_px: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Six rings 22-40 px across, tilted 0-60 degrees, smeared by ``length_px`` along a random direction.

    Returns:
        The image, the true centres (6, 2) [px] and the blur's direction [rad].
    """
    rings = []
    for i in range(6):
        depth = camera.fx * 0.04 / rng.uniform(22, 40)
        u, v = 110 + (i % 3) * 210 + rng.uniform(-15, 15), 130 + (i // 3) * 220 + rng.uniform(-15, 15)
        rings.append(facing_ring(camera, u, v, depth, rng.uniform(0, 60), rng.uniform(0, 360)))
    angle = float(rng.uniform(0, np.pi))
    image = blurred_exposure(render_rings(camera, rings, blur_px=0.6, noise=0.0), length_px, angle, 2.0, rng)
    return image, camera.project(np.array([ring.centre for ring in rings])), angle


def blurred_recall(length_px: float, trials: int, seed: int) -> tuple[float, float, float, int]:
    """The full search on ``trials`` blurred scenes: recall, worst and RMS centre error [px], false positives."""
    camera = xtion()
    rng = np.random.default_rng(seed)
    detector = RingDetector(0.4)
    errors, false = [], 0
    for _ in range(trials):
        image, truth, _ = blurred_scene(camera, rng, length_px)
        found = detector.detect(image)
        if len(found):
            distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
            nearest = distance.min(axis=1)
            false += int(np.sum(nearest > FALSE_PX))
            errors.extend(nearest[nearest <= FALSE_PX])
    errors = np.array(errors)
    rms = float(np.sqrt(np.mean(errors**2))) if len(errors) else 0.0
    return len(errors) / (6 * trials), float(errors.max(initial=0.0)), rms, false


def test_rings_blurred_15_px_are_found_to_half_a_pixel() -> None:
    """Issue 28's must-show: 15 px of motion blur, recall at least 0.9, worst centre error at most 0.5 px,
    no false positive. Measured 0.91, worst 0.29 px (before: 0.47-0.57; seeds 5, 6, 11 of the same
    scenes: 0.94-0.96, worst 0.31-0.47 px); the rings lost are 22-30 px ones smeared across their band,
    the white centre grey, which the measurement rejects rather than bias."""
    recall, worst, rms, false = blurred_recall(15.0, trials=30, seed=28)
    print(f"motion blur 15 px: recall {recall:.3f}, worst {worst:.3f} px, RMS {rms:.3f} px, false {false}")
    assert recall >= 0.9 and worst <= 0.5 and false == 0


@pytest.mark.parametrize("length_px", [5.0, 10.0])
def test_milder_blur_finds_every_ring(length_px: float) -> None:
    """5 and 10 px of blur: (nearly) every ring, to a few tenths of a pixel (10 px: 0.94)."""
    recall, worst, rms, false = blurred_recall(length_px, trials=15, seed=int(length_px))
    print(f"motion blur {length_px:.0f} px: recall {recall:.3f}, worst {worst:.3f} px, RMS {rms:.3f} px")
    assert recall >= 0.93 and worst <= 0.5 and rms <= 0.15 and false == 0


def test_the_blur_is_measured_from_each_ring() -> None:
    """A ring measured as blurred carries the blur it was measured under, from its own edges' ramps (the
    widths along the edges' normals, fitted as a covariance): direction and length against the frame's."""
    camera = xtion()
    rng = np.random.default_rng(12)
    detector = RingDetector(0.4)
    turns, lengths = [], []
    for _ in range(10):
        image, _, angle = blurred_scene(camera, rng, 15.0)
        found = detector.detect(image)
        assert found.motion_blur_px is not None
        motion = found.motion_blur_px[np.isfinite(found.motion_blur_px[:, 0])]
        lengths.extend(np.linalg.norm(motion, axis=1))
        turn = np.abs(np.arctan2(motion[:, 1], motion[:, 0]) - angle) % np.pi
        turns.extend(np.degrees(np.minimum(turn, np.pi - turn)))
    turns, lengths = np.array(turns), np.array(lengths)
    print(f"{len(turns)} blurred rings: direction off by median {np.median(turns):.1f}, worst {turns.max():.1f} deg; "
          f"length median {np.median(lengths):.1f}, {lengths.min():.1f}-{lengths.max():.1f} px (true 15)")  # fmt: skip
    assert len(turns) >= 30
    # the length comes out long (median 18 px): the ramps' slopes read the optics' blur and the noise
    assert np.median(turns) <= TURN_DEG and np.percentile(turns, 90) <= 2 * TURN_DEG
    assert abs(np.median(lengths) - 15.0) <= LENGTH_PX and np.percentile(np.abs(lengths - 15.0), 90) <= 3 * LENGTH_PX


@pytest.mark.parametrize("textured", [False, True])
def test_blurred_frames_without_rings_give_nothing(textured: bool) -> None:
    """Flat grey or a random texture, smeared 15 px along a direction, with sensor noise: no ring."""
    camera = xtion()
    rng = np.random.default_rng(3 + textured)
    detector = RingDetector(0.4)
    for _ in range(10):
        background = smooth_texture(480, 640, rng, scale_px=rng.uniform(4.0, 12.0)) if textured else None
        clean = render_rings(camera, [], background=background, blur_px=0.0, noise=0.0)
        image = blurred_exposure(clean, 15.0, rng.uniform(0, np.pi), 2.0, rng)
        assert len(detector.detect(image)) == 0


def test_tracking_keeps_every_ring_through_15_px_of_blur() -> None:
    """A camera panning 15 px per frame, the shutter open the whole frame (each frame smeared 15 px along
    the motion, which turns by 15 degrees a frame): ``RingDetector.track`` from the previous frame, the
    rings predicted where they were plus the pan's last step (a tracker's constant-velocity model, from
    the detections), keeps all six rings in every frame, each within TRACKED_PX of its centre at the
    middle of the exposure (before: every frame lost)."""
    camera = xtion()
    rng = np.random.default_rng(30)
    detector = RingDetector(0.4)
    diameters, tilts, azimuths = rng.uniform(26, 40, 6), rng.uniform(0, 50, 6), rng.uniform(0, 360, 6)
    start = np.array([[200 + (i % 3) * 120, 150 + (i // 3) * 120] for i in range(6)], float)
    pan, previous, step, worst = np.zeros(2), None, np.zeros(2), 0.0
    for frame in range(12):
        heading = np.radians(15.0 * frame)
        pan = pan + 15.0 * np.array([np.cos(heading), np.sin(heading)])  # at the middle of the exposure
        rings = [facing_ring(camera, u, v, camera.fx * 0.04 / d, t, a) for (u, v), d, t, a in
                 zip(start + pan, diameters, tilts, azimuths)]  # fmt: skip
        image = blurred_exposure(render_rings(camera, rings, blur_px=0.6, noise=0.0), 15.0, heading, 2.0, rng)
        truth = camera.project(np.array([ring.centre for ring in rings]))
        if previous is None:
            found = detector.detect(image, expected=6)
        else:
            found = detector.track(image, previous, expected=6, predicted=previous.centres + step)
        assert len(found) == 6, (frame, len(found))
        distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
        worst = max(worst, distance.min(axis=1).max())
        assert distance.min(axis=1).max() <= TRACKED_PX, (frame, distance.min(axis=1).max())
        if previous is not None:
            step = found.centres.mean(axis=0) - previous.centres.mean(axis=0)
        previous = found
    print(f"tracked through the 15 px pan: every ring in every frame, worst {worst:.3f} px")
