"""The camera model of the rendered demos (vvstrack.sim.sensor): each effect against its own formula, seeded."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vvstrack.cli import main
from vvstrack.sim.sensor import SensorModel, frames_source, largest_motion_px

#: only the noise: no defocus, no vignetting
NOISE_ONLY = SensorModel(vignetting=1.0, defocus_px=0.0)
#: nothing random: the optics alone
NOISELESS = SensorModel(full_well=math.inf, read_noise=0.0, vignetting=1.0, defocus_px=0.0)


@pytest.mark.parametrize("full_well", [6000.0, 1500.0])
def test_noise_variance_is_shot_plus_read_noise(full_well: float) -> None:
    """On flat images the variance is S * 255 / full_well + read^2, plus 1/12 for the rounding, within 3 %."""
    sensor = SensorModel(full_well=full_well, read_noise=1.5, vignetting=1.0, defocus_px=0.0)
    rng = np.random.default_rng(1)
    for level in (30.0, 90.0, 150.0, 200.0):
        frame = sensor.capture(np.full((480, 640), level), rng).astype(float)
        expected = level * 255.0 / full_well + 1.5**2 + 1.0 / 12.0
        assert frame.var() == pytest.approx(expected, rel=0.03), level
        assert abs(frame.mean() - level) < 4.0 * math.sqrt(expected / frame.size)


def test_read_noise_alone_and_colour_frames() -> None:
    """Without shot noise the variance is the read noise's at every level; a BGR frame's channels get the
    same draw (one photosite per pixel), so its grey image has the stated noise."""
    sensor = SensorModel(full_well=math.inf, read_noise=2.0, vignetting=1.0, defocus_px=0.0)
    rng = np.random.default_rng(2)
    for level in (40.0, 180.0):
        frame = sensor.capture(np.full((400, 500, 3), level), rng).astype(float)
        assert frame.shape == (400, 500, 3)
        assert frame[..., 1].var() == pytest.approx(4.0 + 1.0 / 12.0, rel=0.03)
        assert np.corrcoef(frame[..., 0].ravel(), frame[..., 2].ravel())[0, 1] > 0.95


def test_vignetting_follows_the_cos4_law_of_its_corner() -> None:
    """Corner at the stated illumination; halfway to it, cos^4 of the field angle of a lens whose corner
    field angle has cos^4 = the stated value; the centre untouched."""
    corner = 0.7
    sensor = SensorModel(full_well=math.inf, read_noise=0.0, vignetting=corner, defocus_px=0.0)
    frame = sensor.capture(np.full((481, 641), 200.0), np.random.default_rng(0)).astype(float)
    assert frame[240, 320] == 200.0
    for v, u in ((0, 0), (0, 640), (480, 0), (480, 640)):
        assert abs(frame[v, u] - 200.0 * corner) <= 0.5
    half_diagonal = math.hypot(240.0, 320.0)
    focal = half_diagonal / math.tan(math.acos(corner**0.25))  # the lens' equivalent focal length [px]
    expected = 200.0 * math.cos(math.atan(0.5 * half_diagonal / focal)) ** 4
    assert abs(frame[240 + 120, 320 + 160] - expected) <= 0.5
    assert abs(frame[240 - 120, 320 - 160] - expected) <= 0.5


def test_the_default_camera_keeps_the_centres_brightness() -> None:
    """With every default effect, the mean of a flat image's centre is the render's grey level."""
    rng = np.random.default_rng(3)
    frame = SensorModel().capture(np.full((480, 640, 3), 128.0), rng).astype(float)
    patch = frame[220:261, 300:341, 1]
    std = math.sqrt(128.0 * 255.0 / 6000.0 + 1.0)
    assert abs(patch.mean() - 128.0) < 4.0 * std / math.sqrt(patch.size)
    assert patch.std() == pytest.approx(math.sqrt(std**2 + 1 / 12), rel=0.1)


def test_defocus_spreads_a_point_over_its_disc() -> None:
    """A point source through a lens defocused by R pixels lights the disc of radius R around it, evenly."""
    radius = 3.0
    sensor = SensorModel(full_well=math.inf, read_noise=0.0, vignetting=1.0, defocus_px=radius)
    image = np.zeros((41, 41))
    image[20, 20] = 1000.0 * 255.0  # so that the disc's pixels, about 1/28 of it each, stay below 255 but measurable
    image /= 100.0
    frame = sensor.capture(image, np.random.default_rng(0)).astype(float)
    v, u = np.nonzero(frame)
    assert np.hypot(u - 20, v - 20).max() <= radius + math.sqrt(0.5)  # a pixel the disc reaches into
    inside = np.hypot(*np.mgrid[-20:21, -20:21]) <= radius - 0.75  # pixels whole inside the disc
    assert np.allclose(frame[inside], 2550.0 / (math.pi * radius**2), atol=0.51)
    assert frame.sum() == pytest.approx(2550.0, rel=0.02)
    assert np.array_equal(SensorModel(defocus_px=0.0).defocus_kernel(), np.ones((1, 1)))


def test_jpeg_on_and_off() -> None:
    """Off: the 8-bit frame as it is; on: that frame through OpenCV's JPEG, a little changed."""
    scene = np.full((240, 320, 3), 200.0)
    cv2.circle(scene, (160, 120), 40, (20.0, 20.0, 20.0), -1)
    raw = SensorModel().capture(scene, np.random.default_rng(4))
    compressed = SensorModel(jpeg_quality=90).capture(scene, np.random.default_rng(4))
    ok, data = cv2.imencode(".jpg", raw, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok and np.array_equal(compressed, cv2.imdecode(data, cv2.IMREAD_UNCHANGED))
    assert compressed.shape == raw.shape and compressed.dtype == np.uint8
    difference = np.abs(compressed.astype(float) - raw)
    assert 0.0 < difference.mean() < 2.5
    grey = SensorModel(jpeg_quality=80).capture(scene[..., 0], np.random.default_rng(4))
    assert grey.shape == (240, 320)


def test_motion_blur_is_as_long_as_the_motion_during_the_exposure() -> None:
    """A bump moving 27 px per frame, exposed 10 ms of a 1/30 s period: smeared over 8.1 px, centred on
    where it is at the frame's stamp (the middle of the exposure)."""
    sensor = SensorModel(full_well=math.inf, read_noise=0.0, vignetting=1.0, defocus_px=0.0, max_sub_frames=64)
    speed, period, sigma, u0 = 27.0, 1.0 / 30.0, 2.0, 100.3  # [px per frame], [s], [px], [px]
    fractions = sensor.exposure_fractions(speed, period)
    length = speed * sensor.exposure_s / period
    n = len(fractions)
    assert n == math.ceil(length / sensor.motion_step_px)
    assert fractions.mean() == pytest.approx(0.0, abs=1e-12)
    assert speed * np.diff(fractions).max() <= sensor.motion_step_px + 1e-9
    u = np.arange(200.0)
    renders = [np.tile(250.0 * np.exp(-0.5 * ((u - u0 - f * speed) / sigma) ** 2), (8, 1)) for f in fractions]
    profile = sensor.capture(renders, np.random.default_rng(0))[4].astype(float)
    centre = (profile * u).sum() / profile.sum()
    variance = (profile * (u - centre) ** 2).sum() / profile.sum()
    assert centre == pytest.approx(u0, abs=0.05)
    # n instants spread evenly over the exposure: a box of the motion's length, sampled at n points
    assert variance - sigma**2 == pytest.approx(length**2 / 12.0 * (1.0 - 1.0 / n**2), rel=0.03)
    assert len(sensor.exposure_fractions(speed, period)) <= sensor.max_sub_frames
    assert list(sensor.exposure_fractions(1.0, period)) == [0.0]  # 0.3 px in the exposure: one render
    assert list(SensorModel(exposure_s=0.0).exposure_fractions(100.0, period)) == [0.0]
    assert largest_motion_px(np.array([[0.0, 0.0], [5.0, 5.0]]), np.array([[3.0, 4.0], [5.0, 6.0]])) == 5.0
    assert largest_motion_px(np.zeros((2, 2)), None) == 0.0


def test_bad_parameters_are_refused() -> None:
    for bad in ({"vignetting": 0.0}, {"vignetting": 1.2}, {"read_noise": -1.0}, {"jpeg_quality": 101},
                {"full_well": 0.0}, {"max_sub_frames": 0}):  # fmt: skip
        with pytest.raises(ValueError):
            SensorModel(**bad)


def test_clean_flag_reaches_both_scenes(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    """``demo --clean`` hands the demos no sensor; without it they keep their default (the realistic one)."""
    import vvstrack.arm_demo
    import vvstrack.demo

    calls: list[dict] = []
    monkeypatch.setattr(vvstrack.demo, "run_demo", lambda out, **kw: calls.append(kw))
    monkeypatch.setattr(vvstrack.arm_demo, "run_arm_demo", lambda out, **kw: calls.append(kw))
    assert main(["demo", "--clean", "--out", str(tmp_path / "a")]) == 0
    assert main(["demo", "--scene", "arm", "--clean", "--out", str(tmp_path / "b")]) == 0
    assert main(["demo", "--out", str(tmp_path / "c")]) == 0
    assert [call.get("sensor", "default") for call in calls] == [None, None, "default"]
    assert vvstrack.demo.REALISTIC == SensorModel() == vvstrack.arm_demo.REALISTIC
    with pytest.raises(SystemExit) as exit_status:
        main(["demo", "--clean", "--no-render"])
    assert exit_status.value.code == 2
    assert "clean" in frames_source(True, None) and "noise" in frames_source(True, SensorModel())
    assert "JPEG 90" in frames_source(True, SensorModel(jpeg_quality=90))


# -- on MuJoCo's renders of the demos -------------------------------------------------------------------


def _matched(detected: np.ndarray, truth: np.ndarray, within: float = 3.0) -> np.ndarray:
    """For each true centre, the distance to the nearest detected one [px] (inf if none within ``within``)."""
    if len(detected) == 0:
        return np.full(len(truth), np.inf)
    distance = np.linalg.norm(truth[:, None] - detected[None], axis=2).min(axis=1)
    return np.where(distance <= within, distance, np.inf)


def test_the_detector_measures_the_demos_rings_through_the_camera(gl: str) -> None:
    """The printer's six rings in a realistic demo frame: every one found within 0.5 px of its projection."""
    from vvstrack.data import load_printer
    from vvstrack.demo import DISTANCE, DISTANCE_JOINT, printer_hand
    from vvstrack.detect.rings import RingDetector
    from vvstrack.sim.scenario import head_sway, oblique_view
    from vvstrack.sim.scene import DrawerScene

    model, camera = load_printer(exact=True)
    scene = DrawerScene(model, camera, oblique_view(model), printer_hand(), virtual_values={DISTANCE_JOINT: DISTANCE})
    rng = np.random.default_rng(6)
    worst = []
    try:
        for t in (0.0, 2.0):
            scene.set_head(scene.T_w_c_rest * head_sway(t))
            scene.forward()
            truth = camera.project(model.marker_positions(scene.truth()))
            image = scene.capture(SensorModel(), rng)
            assert image.shape == (camera.height, camera.width, 3)
            distance = _matched(RingDetector().detect(image).centres, truth)
            worst.append(distance.max())
        clean = scene.render()
        assert np.array_equal(scene.capture(None, rng), clean)  # clean: the bare render
    finally:
        scene.close()
    print("worst centre error [px]:", worst)
    assert max(worst) < 0.5


def test_motion_blurred_arm_frame_is_measured_at_its_stamp(gl: str) -> None:
    """The arm at its fastest (its hand's rings 7.5 px per frame, 2.5 px in the default 10 ms exposure): the
    sub-frames extrapolate the scene's motion and leave the scene as it was; every ring the detector finds
    in the same frame without the motion blur (the same noise) it finds in the blurred one, where the
    stamp's truth projects it."""
    from vvstrack.arm_demo import EYE, TARGET, UP, arm_motion
    from vvstrack.data import load_arm
    from vvstrack.detect.rings import RingDetector
    from vvstrack.geometry import View, marker_visibility
    from vvstrack.sim.scene import RobotScene

    model, camera = load_arm(exact=True)
    scene = RobotScene(model, camera, View(EYE, TARGET, UP).base_pose())
    sensor = SensorModel()
    t, dt = 7.5, 1.0 / 30.0
    try:
        scene.set_joints(arm_motion(t - dt))
        before = scene.render()
        previous, pixels_before = scene.motion_state(), camera.project(model.marker_positions(scene.truth()))
        scene.set_joints(arm_motion(t))
        q = scene.truth()
        pixels = camera.project(model.marker_positions(q))
        motion = largest_motion_px(pixels, pixels_before)
        # one frame period back is exactly the previous frame: the extrapolation is the motion's own
        assert np.abs(scene.render_moving(previous, np.array([-1.0]))[0].astype(int) - before).max() <= 1
        assert np.array_equal(scene.truth(), q)  # the scene put back
        fractions = sensor.exposure_fractions(motion, dt)
        still = scene.capture(SensorModel(exposure_s=0.0), np.random.default_rng(7))
        image = scene.capture(sensor, np.random.default_rng(7), previous, motion, dt)
        assert np.array_equal(scene.truth(), q)
    finally:
        scene.close()
    seen = marker_visibility(model, camera, q).visible
    in_still = np.isfinite(_matched(RingDetector().detect(still).centres, pixels[seen]))
    distance = _matched(RingDetector().detect(image).centres, pixels[seen])
    moved = np.linalg.norm(pixels - pixels_before, axis=1)[seen]
    print(f"motion {motion:.1f} px/frame, {len(fractions)} sub-frames; errors [px]:", np.round(distance, 3))
    assert motion > 7.0 and len(fractions) == 3  # 2.5 px of blur, sub-frames at most 1 px apart
    found = np.isfinite(distance)
    assert np.all(found[in_still]) and in_still.sum() >= 10
    assert distance[found].max() < 0.5
    assert moved[found].max() > 7.0  # found rings did move: the blur was there to measure through


def test_sub_frame_renders_leave_the_physics_alone(gl: str) -> None:
    """The drawer scene stepped with and without motion-blur sub-frames rendered between its steps: the
    same truth, bit for bit (the closed loop does not depend on the camera model's renders)."""
    from vvstrack.data import load_printer
    from vvstrack.demo import DISTANCE, DISTANCE_JOINT, printer_hand
    from vvstrack.sim.scenario import head_sway, oblique_view
    from vvstrack.sim.scene import DrawerScene

    model, camera = load_printer(exact=True)

    def run(blur: bool) -> np.ndarray:
        scene = DrawerScene(model, camera, oblique_view(model), printer_hand(),
                            virtual_values={DISTANCE_JOINT: DISTANCE})  # fmt: skip
        previous, truths = None, []
        try:
            for k in range(10):
                scene.set_head(scene.T_w_c_rest * head_sway(k / 30.0))
                scene.forward()
                if blur and previous is not None:
                    assert len(scene.render_moving(previous, np.array([-0.3, 0.0, 0.3]))) == 3
                previous = scene.motion_state()
                truths.append(scene.truth())
                scene.step(0.1, 1.0 / 30.0)  # the hand pulls the drawer at 0.1 m/s
        finally:
            scene.close()
        return np.array(truths)

    plain, blurred = run(False), run(True)
    assert plain[-1, 7] - plain[0, 7] > 0.02  # the drawer did move
    assert np.array_equal(plain, blurred)
