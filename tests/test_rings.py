"""Ring detector against exact synthetic renders (ray-cast, supersampled) and the real WhyCon photos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import vvstrack as vt
from vvstrack.detect import RingDetector, RingDetectorOptions, grey_image
from vvstrack.detect.conics import ellipses_from_conics
from vvstrack.sim.synthetic import facing_ring, motion_blur, render_rings, ring_detections

from .conftest import SHARED, xtion

PHOTOS = SHARED / "images" / "whycon-real"
F = 570.3422


def six_ring_scene(camera: vt.Camera, rng: np.random.Generator, max_tilt_deg: float) -> list:
    """Six rings on a 3 x 2 grid, outer diameters 20-80 px, tilted up to ``max_tilt_deg``."""
    rings = []
    for i in range(6):
        diameter_px = rng.uniform(20.0, 80.0)
        depth = F * 0.04 / diameter_px
        u = 100 + (i % 3) * 220 + rng.uniform(-20, 20)
        v = 120 + (i // 3) * 240 + rng.uniform(-20, 20)
        rings.append(facing_ring(camera, u, v, depth, rng.uniform(0.0, max_tilt_deg), rng.uniform(0, 360)))
    return rings


def centre_errors(max_tilt_deg: float, scenes: int, seed: int) -> np.ndarray:
    camera = xtion()
    rng = np.random.default_rng(seed)
    detector = RingDetector(0.4)
    errors = []
    for _ in range(scenes):
        rings = six_ring_scene(camera, rng, max_tilt_deg)
        image = render_rings(camera, rings, blur_px=1.0, noise=2.0, rng=rng)
        found = detector.detect(image, expected=6)
        assert len(found) == 6
        truth = camera.project(np.array([ring.centre for ring in rings]))
        distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
        errors.extend(distance.min(axis=0))
    return np.array(errors)


def test_centre_facing_the_camera_within_five_hundredths_of_a_pixel() -> None:
    errors = centre_errors(0.0, scenes=15, seed=1)
    rms = float(np.sqrt(np.mean(errors**2)))
    print(f"facing: centre RMS {rms:.4f} px over {len(errors)} rings")
    assert rms <= 0.05


def test_centre_tilted_up_to_60_degrees_within_a_tenth_of_a_pixel() -> None:
    errors = centre_errors(60.0, scenes=15, seed=2)
    rms = float(np.sqrt(np.mean(errors**2)))
    print(f"tilted: centre RMS {rms:.4f} px over {len(errors)} rings")
    assert rms <= 0.10


def test_the_centre_is_the_projected_centre_not_the_ellipse_centre() -> None:
    """On a ring tilted 60 degrees near the camera the two differ by far more than the detector's error."""
    camera = xtion()
    ring = facing_ring(camera, 320, 240, 0.25, tilt_deg=60.0, azimuth_deg=30.0)
    image = render_rings(camera, [ring], blur_px=1.0, noise=2.0, rng=np.random.default_rng(0))
    found = RingDetector(0.4).detect(image, expected=1)
    truth = camera.project(ring.centre[None])[0]
    ellipse_centre = ellipses_from_conics(found.outer)[0][0]
    assert np.linalg.norm(ellipse_centre - truth) > 0.3
    assert np.linalg.norm(found.centres[0] - truth) < 0.05


def distractor_image(rng: np.random.Generator) -> np.ndarray:
    """Discs, square rings, rings of wrong ratios, lines and text on a light background."""
    image = np.full((480, 640), 200, np.uint8)
    cv2.circle(image, (60, 60), 25, 30, -1, cv2.LINE_AA)  # plain disc
    cv2.ellipse(image, (60, 140), (30, 15), 20, 0, 360, 30, -1, cv2.LINE_AA)  # plain ellipse
    cv2.rectangle(image, (120, 30), (180, 90), 30, -1)  # square ring
    cv2.rectangle(image, (138, 48), (162, 72), 220, -1)
    square = cv2.boxPoints(((150, 150), (50, 50), 30)).astype(np.int32)  # rotated square ring
    cv2.fillPoly(image, [square], 30, cv2.LINE_AA)
    cv2.fillPoly(image, [cv2.boxPoints(((150, 150), (20, 20), 30)).astype(np.int32)], 220, cv2.LINE_AA)
    for x, inner in ((250, 20), (340, 5), (430, 24)):  # rings of ratio 0.67, 0.17, 0.8
        outer = 30
        cv2.circle(image, (x, 60), outer, 30, -1, cv2.LINE_AA)
        cv2.circle(image, (x, 60), inner, 220, -1, cv2.LINE_AA)
    for i in range(5):
        cv2.line(image, (480, 110 + 15 * i), (630, 130 + 15 * i), 30, 3, cv2.LINE_AA)
    for i, size in enumerate((0.8, 1.2, 1.8, 2.5)):
        cv2.putText(image, "Oo0@ eadgpq 8B", (10, 220 + i * 60), cv2.FONT_HERSHEY_SIMPLEX, size, 30, 2 * i + 1)
    image = cv2.GaussianBlur(image.astype(float), (0, 0), 1.0) + rng.normal(0.0, 2.0, image.shape)
    return np.clip(image, 0, 255)


def test_no_false_positive_among_distractors_and_the_real_rings_found() -> None:
    camera = xtion()
    for seed in range(3):
        rng = np.random.default_rng(seed)
        background = distractor_image(rng)
        rings = [facing_ring(camera, 560, 400, F * 0.04 / 40), facing_ring(camera, 420, 420, F * 0.04 / 25, 40, 10)]
        image = render_rings(camera, rings, background=background, blur_px=0.0, noise=0.0)
        found = RingDetector(0.4).detect(image)  # thorough search: every threshold
        truth = camera.project(np.array([ring.centre for ring in rings]))
        assert len(found) == 2, found.centres
        assert np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=1).max() < 0.1
        assert len(RingDetector(0.4).detect(background.astype(np.uint8))) == 0


def photo(name: str) -> np.ndarray:
    path = PHOTOS / name
    if not path.exists():
        pytest.skip(f"the shared data folder is absent ({path})")
    return cv2.imread(str(path))


@pytest.mark.parametrize(
    ("name", "count"),
    [
        ("handheld-0000.png", 1),
        ("handheld-0001.png", 1),
        ("clean-synthetic.png", 1),
        ("black-frame.png", 0),
        # counted by eye: 47 rings pasted on the photo and the one held by the person
        ("many-markers.png", 48),
    ],
)
def test_real_photos(name: str, count: int) -> None:
    found = RingDetector(0.4).detect(photo(name))
    assert len(found) == count
    if count:
        assert found.quality.min() > 0.3
        height, width = photo(name).shape[:2]
        assert np.all((found.centres >= 0) & (found.centres <= (width - 1, height - 1)))


def test_many_markers_rings_are_distinct_and_whole() -> None:
    found = RingDetector(0.4).detect(photo("many-markers.png"))
    distance = np.linalg.norm(found.centres[:, None] - found.centres[None], axis=2)
    np.fill_diagonal(distance, np.inf)
    assert distance.min() > 0.5 * found.diameters.min()  # no ring reported twice
    assert found.diameters.min() > 20


def test_3d_position_within_one_percent_of_the_distance() -> None:
    """40 mm rings 0.5-1.5 m away (45 to 15 px), tilted up to 45 degrees."""
    camera = xtion()
    rng = np.random.default_rng(4)
    detector = RingDetector(0.4, camera=camera, outer_diameter=0.04, options=RingDetectorOptions(min_diameter_px=12))
    worst = 0.0
    for _ in range(12):
        rings = [
            facing_ring(camera, 120 + 200 * i, rng.uniform(140, 340), rng.uniform(0.5, 1.5), rng.uniform(0, 45), 90 * i)
            for i in range(3)
        ]
        image = render_rings(camera, rings, blur_px=0.7, noise=2.0, rng=rng)
        found = detector.detect(image, expected=3)
        assert len(found) == 3
        for ring in rings:
            i = int(np.argmin(np.linalg.norm(found.positions[:, 0] - ring.centre, axis=1)))
            error = np.linalg.norm(found.positions[:, :, :] - ring.centre, axis=2)[i].min()
            worst = max(worst, error / np.linalg.norm(ring.centre))
            angle = np.degrees(np.arccos(np.clip(np.abs(found.normals[i] @ ring.normal).max(), 0, 1)))
            assert angle < 10.0
    print(f"worst 3D error {100 * worst:.2f} % of the distance")
    assert worst < 0.01


def test_the_pose_ambiguity_is_resolved_only_where_the_data_decide() -> None:
    """The inner circle tells the two poses apart at close range; elsewhere it never claims to."""
    camera = xtion()
    close = facing_ring(camera, 200, 300, 0.15, tilt_deg=60.0, azimuth_deg=70.0)
    exact = ring_detections(camera, close.centre[None], close.normal[None], edge_noise_px=0.0)
    assert exact.resolved[0]
    assert np.degrees(np.arccos(min(exact.normals[0, 0] @ close.normal, 1.0))) < 0.1
    rng = np.random.default_rng(6)
    claimed = 0
    spread = 0.0
    for _ in range(100):
        ring = facing_ring(
            camera, rng.uniform(100, 540), rng.uniform(100, 380), rng.uniform(0.3, 1.2), rng.uniform(0, 60)
        )
        found = ring_detections(camera, ring.centre[None], ring.normal[None], edge_noise_px=0.03, rng=rng)
        distance = np.linalg.norm(found.positions[0, 0] - found.positions[0, 1]) / np.linalg.norm(ring.centre)
        spread = max(spread, distance)
        if found.resolved[0]:
            claimed += 1
            assert np.degrees(np.arccos(min(found.normals[0, 0] @ ring.normal, 1.0))) < 3.0
    assert claimed < 100
    assert spread < 5e-3  # either way the positions agree to 0.5 %: the SVD baseline hardly cares


def test_tracking_follows_moving_rings_and_searches_for_the_missing() -> None:
    camera = xtion()
    rng = np.random.default_rng(5)
    detector = RingDetector(0.4)
    rings = [facing_ring(camera, 150 + 170 * i, 240, 0.6, 20, 40 * i) for i in range(3)]
    found = detector.detect(render_rings(camera, rings, rng=rng), expected=3)
    searched = []
    original = detector._search
    detector._search = lambda *a, **k: searched.append(1) or original(*a, **k)  # type: ignore[method-assign]
    for step in range(1, 6):  # 1.5 px per frame: re-measured in place, no search
        moved = [facing_ring(camera, 150 + 170 * i + 1.5 * step, 240 - step, 0.6, 20, 40 * i) for i in range(3)]
        found = detector.track(render_rings(camera, moved, rng=rng), found)
        truth = camera.project(np.array([ring.centre for ring in moved]))
        assert len(found) == 3
        assert np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=1).max() < 0.1
    assert not searched
    # one ring jumps 15 px (window search), a new ring appears (whole-image search)
    jumped = moved[:2] + [facing_ring(camera, 150 + 170 * 2 + 7.5 + 15, 235, 0.6, 20, 80)]
    jumped.append(facing_ring(camera, 320, 400, 0.6))
    found = detector.track(render_rings(camera, jumped, rng=rng), found, expected=4)
    truth = camera.project(np.array([ring.centre for ring in jumped]))
    assert len(found) == 4
    assert np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=0).max() < 0.1


def test_lens_distortion_is_undone_before_fitting() -> None:
    """A ring rendered through a strongly distorting lens: centre at the distorted projection."""
    ideal = xtion()
    lens = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480, "plumb_bob", (-0.35, 0.15, 0.001, -0.001, 0.0))
    ring = facing_ring(ideal, 560, 420, 0.3, tilt_deg=30.0)
    undistorted = render_rings(ideal, [ring], supersample=6, blur_px=0.0, noise=0.0).astype(np.float32)
    v, u = np.mgrid[0:480, 0:640]
    xy = lens.normalised(np.column_stack((u.ravel(), v.ravel())).astype(float))
    map_x = (ideal.fx * xy[:, 0] + ideal.cx).reshape(480, 640).astype(np.float32)
    map_y = (ideal.fy * xy[:, 1] + ideal.cy).reshape(480, 640).astype(np.float32)
    image = cv2.remap(undistorted, map_x, map_y, cv2.INTER_LINEAR, borderValue=128)
    image = cv2.GaussianBlur(image, (0, 0), 0.7).round().astype(np.uint8)
    found = RingDetector(0.4, camera=lens, outer_diameter=0.04).detect(image, expected=1)
    truth = lens.project(ring.centre[None])[0]
    assert np.linalg.norm(found.centres[0] - truth) < 0.05
    assert np.linalg.norm(found.positions[0, 0] - ring.centre) < 0.01 * np.linalg.norm(ring.centre)


def test_images_of_other_types_are_refused_with_a_clear_error() -> None:
    with pytest.raises(vt.InputError, match="dtype: expected an 8- or 16-bit image"):
        grey_image(np.zeros((20, 20), dtype=np.float32))
    with pytest.raises(vt.InputError, match="shape"):
        grey_image(np.zeros((20, 20, 2), dtype=np.uint8))
    assert grey_image(np.full((20, 20), 65535, dtype=np.uint16)).max() == 255
    with pytest.raises(vt.InputError, match="ratio"):
        RingDetector(1.2)


def blurred_scenes(length_px: float, trials: int, seed: int, jpeg: int | None = None) -> tuple[float, float, float]:
    """Six rings 22-40 px across, tilted up to 60 degrees, smeared by ``length_px`` of motion blur in a
    random direction (and JPEG-compressed at quality ``jpeg``): recall, centre RMS and worst error [px]."""
    camera = xtion()
    rng = np.random.default_rng(seed)
    detector = RingDetector(0.4)
    errors, found = [], 0
    for _ in range(trials):
        rings = []
        for i in range(6):
            depth = F * 0.04 / rng.uniform(22, 40)
            u, v = 110 + (i % 3) * 210 + rng.uniform(-15, 15), 130 + (i // 3) * 220 + rng.uniform(-15, 15)
            rings.append(facing_ring(camera, u, v, depth, rng.uniform(0, 60), rng.uniform(0, 360)))
        image = render_rings(camera, rings, blur_px=0.6, noise=2.0, rng=rng)
        if length_px:
            image = motion_blur(image, length_px, rng.uniform(0, np.pi))
        if jpeg is not None:
            image = cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg])[1], cv2.IMREAD_GRAYSCALE)
        detections = detector.detect(image, expected=6)
        truth = camera.project(np.array([ring.centre for ring in rings]))
        if len(detections):
            distance = np.linalg.norm(detections.centres[:, None] - truth[None], axis=2).min(axis=1)
            assert np.all(distance < 5.0), "a detection that is no ring"
            errors += list(distance)
            found += len(distance)
    errors = np.array(errors)
    return (
        found / (6 * trials),
        float(np.sqrt(np.mean(errors**2))) if len(errors) else 0.0,
        float(errors.max(initial=0)),
    )


@pytest.mark.slow
def test_motion_blur_of_7_px_is_measured_and_stronger_blur_never_biases() -> None:
    """7 px of motion blur: nearly every ring found, to a tenth of a pixel; up to 20 px: what is
    accepted is within half a pixel (a ring that cannot be measured is rejected, not biased)."""
    recall, rms, worst = blurred_scenes(7.0, trials=40, seed=3)
    print(f"motion blur 7 px: recall {recall:.2f}, centre RMS {rms:.3f} px, worst {worst:.3f} px")
    assert recall >= 0.95 and rms <= 0.1 and worst <= 0.5
    for length in (10.0, 15.0, 20.0):
        recall, rms, worst = blurred_scenes(length, trials=30, seed=4)
        print(f"motion blur {length:.0f} px: recall {recall:.2f}, centre RMS {rms:.3f} px, worst {worst:.3f} px")
        assert worst <= 0.5


def test_strong_jpeg_compression() -> None:
    recall, rms, worst = blurred_scenes(0.0, trials=20, seed=5, jpeg=30)
    print(f"JPEG quality 30: recall {recall:.2f}, centre RMS {rms:.3f} px, worst {worst:.3f} px")
    assert recall == 1.0 and rms <= 0.08 and worst <= 0.5


@pytest.mark.parametrize("gap_px", [5.0, 8.0, 11.0])
def test_two_rings_a_few_pixels_apart_are_both_found(gap_px: float) -> None:
    camera = xtion()
    rng = np.random.default_rng(int(gap_px))
    for _ in range(10):
        diameter = rng.uniform(26, 34)
        depth = F * 0.04 / diameter
        angle = rng.uniform(0, np.pi)
        u, v = 320 + rng.uniform(-50, 50), 240 + rng.uniform(-50, 50)
        step = diameter + gap_px
        rings = [facing_ring(camera, u + s * step * np.cos(angle), v + s * step * np.sin(angle), depth,
                             rng.uniform(0, 30), rng.uniform(0, 360), pad=1.2) for s in (0, 1)]  # fmt: skip
        found = RingDetector(0.4).detect(render_rings(camera, rings, rng=rng), expected=2)
        truth = camera.project(np.array([ring.centre for ring in rings]))
        assert len(found) == 2
        assert np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=0).max() < 0.25


@pytest.mark.parametrize("channels", [3, 4])
def test_colour_frames_are_measured_as_opencvs_grey(channels: int) -> None:
    """Tracking reads BGR(A) as grey itself: exactly the detections of the frame converted by OpenCV."""
    camera = xtion()
    rng = np.random.default_rng(4)
    rings = six_ring_scene(camera, rng, 40.0)
    grey = render_rings(camera, rings, blur_px=1.0, noise=2.0, rng=rng)
    colour = np.dstack([grey, np.roll(grey, 1, axis=1), np.roll(grey, -1, axis=0)] + [grey] * (channels - 3))
    detector = RingDetector(0.4)
    code = cv2.COLOR_BGR2GRAY if channels == 3 else cv2.COLOR_BGRA2GRAY
    previous = detector.detect(cv2.cvtColor(colour, code), expected=6)
    assert len(previous) == 6
    ours = detector.track(colour, previous)
    theirs = detector.track(cv2.cvtColor(colour, code), previous)
    assert np.array_equal(ours.centres, theirs.centres) and np.array_equal(ours.quality, theirs.quality)
