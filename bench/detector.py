"""Speed of the ring detector beside OpenCV's ArUco detector, measured in the same run, single-threaded.

First (issue 28) the full search, ``RingDetector().detect(image)`` (every pass, no ``expected``), on
scenes a real camera gives: 800 x 600 with sensor noise of 2 and 5 grey levels, with nine rings and
with none, a textured background, 1280 x 720 with 12 rings, and the real WhyCon photos of
``../shared/data/images/whycon-real`` (skipped, saying so, when absent). ArUco's detector runs in the
same rounds on an image of the same size and background: the same render with a 4x4 tag of the
ring's size in place of each ring, and the photos (colour, as given) with a tag pasted over each
ring. Thread CPU time, one OpenCV thread, rounds interleaved; the best round of each detector gives the ratio, and the
spread of the per-round ratios says how noisy the timing was. The rendered rings' centres are
checked against their projected truth, the photos' rings counted.

Then motion blur: six rings 22-40 px tilted up to 60 degrees, smeared by 0, 5, 10 and 15 px along a
random direction per frame before the sensor's noise; recall, worst and RMS centre error against the
projected centres (the middle of the exposure), false positives, and the full search's time per frame.

Then partial occlusion: the held-out scenes of ``tests/test_occlusion_rings.py`` (nine rings each under
an occluder covering 0-25, 25-45, 45-60 % of it); recall, worst and RMS error, false positives, and the
full search's time with and without the occlusion pass beside ArUco (``--occlusion-only``).

Then a 640 x 480 grey frame of the paper's printer with its six rings (rendered exactly, blur 1 px, noise 2
grey levels; rings 30-35 px across), and a frame of the same size with six ArUco tags of the same size
on the same background. Prints milliseconds per frame for the full search (``detect``), the tracking
mode (``track`` from the previous frame) and ``cv2.aruco.ArucoDetector.detectMarkers``, the ratios,
and the detector's centre RMS error against the projected true centres. Run: ``make bench``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.detect import RingDetector, RingDetectorOptions  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402
from vvstrack.sim.synthetic import (  # noqa: E402
    blurred_exposure,
    facing_ring,
    model_rings,
    render_rings,
    ring_grid,
    smooth_texture,
)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests.test_occlusion_rings import occluded_scene  # noqa: E402

cv2.setNumThreads(1)
FRAMES = 200
PHOTOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "images" / "whycon-real"
#: the real photos and their rings, counted by eye (tests/test_rings.py); the geometric mean is over
#: the rendered scenes and these three photos
REAL = {"handheld-0000.png": 1, "handheld-0001.png": 1, "many-markers.png": 48}
#: timed too, outside the mean: a clean render and an all-black frame
OTHER = {"clean-synthetic.png": 1, "black-frame.png": 0}


def best_of(function, frames: list[np.ndarray], repeats: int = 5) -> float:
    """Best mean thread CPU time per frame [ms] over ``repeats`` passes (the least disturbed one)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.thread_time()
        for frame in frames:
            function(frame)
        best = min(best, (time.thread_time() - start) / len(frames) * 1e3)
    return best


def aruco_frame(size_px: int, rng: np.random.Generator) -> np.ndarray:
    """Six 4x4 ArUco tags of ``size_px`` on a mid-grey background, blurred and noised like the rings."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    image = np.full((480, 640), 128, np.uint8)
    for i in range(6):
        tag = cv2.aruco.generateImageMarker(dictionary, i, size_px)
        pad = cv2.copyMakeBorder(
            tag, size_px // 4, size_px // 4, size_px // 4, size_px // 4, cv2.BORDER_CONSTANT, value=225
        )
        x, y = 60 + (i % 3) * 200, 80 + (i // 3) * 220
        image[y : y + pad.shape[0], x : x + pad.shape[1]] = pad
    image = cv2.GaussianBlur(image.astype(float), (0, 0), 1.0) + rng.normal(0.0, 2.0, image.shape)
    return np.clip(image, 0, 255).round().astype(np.uint8)


def tag(size_px: int, index: int) -> np.ndarray:
    """A 4x4 ArUco tag of ``size_px`` with a light border of a quarter of it on each side."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    quarter = max(size_px // 4, 2)
    image = cv2.aruco.generateImageMarker(dictionary, index % 50, size_px)
    return cv2.copyMakeBorder(image, quarter, quarter, quarter, quarter, cv2.BORDER_CONSTANT, value=225)


def with_tags(background: np.ndarray, centres: np.ndarray, diameters: np.ndarray) -> np.ndarray:
    """The background with a tag of each ring's outer diameter pasted centred on it (clipped to the image)."""
    image = background.copy()
    for i, ((u, v), diameter) in enumerate(zip(centres, diameters)):
        pad = tag(int(round(diameter)), i).astype(image.dtype)
        x, y = int(round(u)) - pad.shape[1] // 2, int(round(v)) - pad.shape[0] // 2
        x0, y0 = max(x, 0), max(y, 0)
        x1, y1 = min(x + pad.shape[1], image.shape[1]), min(y + pad.shape[0], image.shape[0])
        if x1 > x0 and y1 > y0:  # not wholly out of view
            image[y0:y1, x0:x1] = pad[y0 - y : y1 - y, x0 - x : x1 - x]
    return image


@dataclass
class Scene:
    """Frames for the ring detector and for ArUco (same size, background and noise), and the truth."""

    name: str
    frames: list[np.ndarray]
    tags: list[np.ndarray]
    truth: np.ndarray | None  # (k, 2) projected true centres [px] of rendered rings
    count: int  # rings in the scene
    in_mean: bool = True


def rendered_scene(
    name: str, width: int, height: int, rings: int, noise: float, rng: np.random.Generator, textured: bool = False
) -> Scene:
    """Rings 24-60 px across tilted up to 50 degrees on a grid, on mid-grey (or a texture), blur 1 px,
    four frames of white noise of ``noise`` grey levels; the ArUco frames the same with tags."""
    camera = vt.Camera(600.0, 600.0, (width - 1) / 2, (height - 1) / 2, width, height)
    poses = ring_grid(camera, rings, rng)
    background = smooth_texture(height, width, rng) if textured else np.full((height, width), 128.0)
    truth = camera.project(np.array([ring.centre for ring in poses]).reshape(-1, 3))
    diameters = np.array([camera.fx * ring.outer_diameter / ring.centre[2] for ring in poses])
    tagged = with_tags(background, truth, diameters)
    frames = [render_rings(camera, poses, background=background, noise=noise, rng=rng) for _ in range(4)]
    tags = [render_rings(camera, [], background=tagged, noise=noise, rng=rng) for _ in range(4)]
    return Scene(name, frames, tags, truth, rings)


def scenes(rng: np.random.Generator) -> list[Scene]:
    """The issue's scenes, the real photos last (when the shared data folder is there)."""
    out = [
        rendered_scene("800 x 600, noise 2, 9 rings", 800, 600, 9, 2.0, rng),
        rendered_scene("800 x 600, noise 5, 9 rings", 800, 600, 9, 5.0, rng),
        rendered_scene("800 x 600, noise 2, no ring", 800, 600, 0, 2.0, rng),
        rendered_scene("800 x 600, noise 5, no ring", 800, 600, 0, 5.0, rng),
        rendered_scene("800 x 600, texture, noise 2, 9 rings", 800, 600, 9, 2.0, rng, textured=True),
        rendered_scene("1280 x 720, noise 3, 12 rings", 1280, 720, 12, 3.0, rng),
    ]
    if not PHOTOS.is_dir():
        print(f"the real photos are skipped: {PHOTOS} is absent")
        return out
    for name, count in {**REAL, **OTHER}.items():
        photo = cv2.imread(str(PHOTOS / name))
        found = RingDetector(0.4).detect(photo)
        grey = cv2.cvtColor(photo, cv2.COLOR_BGR2GRAY)
        tagged = with_tags(grey, found.centres, found.diameters) if len(found) else grey
        tagged = cv2.cvtColor(tagged, cv2.COLOR_GRAY2BGR)  # colour, as the photo: both convert it
        out.append(Scene(name, [photo], [tagged], None, count, in_mean=name in REAL))
    return out


def check(scene: Scene, detector: RingDetector) -> str:
    """Found / expected, and for rendered rings the centre RMS and worst error [px] and false positives."""
    errors, false, found_total = [], 0, 0
    for frame in scene.frames:
        found = detector.detect(frame)
        found_total += len(found)
        if scene.truth is None or not len(scene.truth):
            false += len(found) if scene.truth is not None else 0
            continue
        distance = np.linalg.norm(found.centres[:, None] - scene.truth[None], axis=2) if len(found) else None
        if distance is not None:
            false += int(np.sum(distance.min(axis=1) > 2.0))
            errors.extend(distance.min(axis=0)[distance.min(axis=0) <= 2.0])
    found_mean = found_total / len(scene.frames)
    text = f"{found_mean:.0f}/{scene.count}"
    if errors:
        errors = np.array(errors)
        missed = scene.count * len(scene.frames) - len(errors)
        text += f", RMS {np.sqrt(np.mean(errors**2)):.3f}, worst {errors.max():.3f} px, missed {missed}"
    if scene.truth is not None:
        text += f", false {false}"
    return text


def noisy_scenes(rounds: int, repeats: int) -> None:
    """The issue-28 table: full search / ArUco per scene, interleaved rounds, and the geometric mean."""
    rng = np.random.default_rng(28)
    detector = RingDetector(0.4)
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    table = scenes(rng)
    ours = {scene.name: [] for scene in table}
    theirs = {scene.name: [] for scene in table}
    for _ in range(rounds):
        for scene in table:
            ours[scene.name].append(best_of(detector.detect, scene.frames, repeats))
            theirs[scene.name].append(best_of(aruco.detectMarkers, scene.tags, repeats))
    print(f"full search, RingDetector(0.4).detect(image), beside cv2.aruco on the same background; "
          f"{rounds} interleaved rounds, each the best of {repeats}, thread CPU time, one thread")  # fmt: skip
    print(f"  {'scene':38s}{'rings ms':>9s}{'ArUco ms':>9s}{'ratio':>7s}{'rounds':>13s}  found")
    ratios = []
    for scene in table:
        a, b = min(ours[scene.name]), min(theirs[scene.name])
        per_round = np.array(ours[scene.name]) / np.array(theirs[scene.name])
        if scene.in_mean:
            ratios.append(a / b)
        tag_count = len(aruco.detectMarkers(scene.tags[0])[0])
        mark = "" if scene.in_mean else " (not in the mean)"
        print(f"  {scene.name:38s}{a:9.2f}{b:9.2f}{a / b:7.2f}  {per_round.min():5.2f}-{per_round.max():4.2f}  "
              f"{check(scene, detector)}; ArUco {tag_count} tags{mark}")  # fmt: skip
    print(f"  geometric mean of the ratios over {len(ratios)} scenes: {np.exp(np.mean(np.log(ratios))):.2f} "
          f"(largest {max(ratios):.2f}); targets: each <= 1.0, mean <= 0.5")  # fmt: skip


def tracking_sequence(frames: int, passes: int) -> None:
    """``RingDetector.track`` frame after frame on noisy 800 x 600 frames where rings leave the view.

    Ten rings 30-50 px across, tilted up to 40 degrees, swing left and right by 300 px (a period of 480
    frames, each its own phase), so some are out of view for stretches; noise 2 grey levels, blur
    1 px. Each frame is tracked from the previous frame's rings with ``expected=10``, so every frame
    with a ring missing searches the whole image (the Tracker searches every third such frame: this
    is its detector's worst case). ArUco on the same frames with tags. Per-frame thread CPU time, the
    least of ``passes`` passes per frame.
    """
    width, height = 800, 600
    cam = vt.Camera(600.0, 600.0, (width - 1) / 2, (height - 1) / 2, width, height)
    rng = np.random.default_rng(3)
    count = 10
    us, vs = rng.uniform(150, 650, count), np.linspace(60, 540, count)
    depths = cam.fx * 0.04 / rng.uniform(30, 50, count)
    tilts, azimuths, phases = rng.uniform(0, 40, count), rng.uniform(0, 360, count), rng.uniform(0, 2 * np.pi, count)
    images, tagged = [], []
    for k in range(frames):
        u = us + 300.0 * np.sin(2 * np.pi * k / 480 + phases)  # at most 4 px per frame
        rings = [facing_ring(cam, *args) for args in zip(u, vs, depths, tilts, azimuths)]
        images.append(render_rings(cam, rings, noise=2.0, rng=rng))
        truth = cam.project(np.array([ring.centre for ring in rings]))
        background = with_tags(np.full((height, width), 128.0), truth, cam.fx * 0.04 / depths)
        tagged.append(render_rings(cam, [], background=background, noise=2.0, rng=rng))
    detector = RingDetector(0.4)
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    ours = np.full(frames, np.inf)
    theirs = np.full(frames, np.inf)
    seen = np.zeros(frames, int)
    for _ in range(passes):
        previous = detector.detect(images[0], expected=count)
        for k in range(frames):
            start = time.thread_time()
            previous = detector.track(images[k], previous, expected=count)
            ours[k] = min(ours[k], time.thread_time() - start)
            seen[k] = len(previous)
            start = time.thread_time()
            aruco.detectMarkers(tagged[k])
            theirs[k] = min(theirs[k], time.thread_time() - start)
    ours, theirs = 1e3 * ours, 1e3 * theirs
    missing = seen < count
    print(f"tracking 10 rings on {frames} noisy 800 x 600 frames, rings leaving the view ({missing.sum()} frames "
          f"with some out of view, each searched), the least of {passes} passes per frame")  # fmt: skip
    print(f"  {'':34s}{'mean':>8s}{'p90':>8s}{'p99':>8s}{'worst':>8s}  [ms]")
    for name, values in (("RingDetector.track", ours), ("cv2.aruco detectMarkers", theirs)):
        p90, p99 = np.percentile(values, [90, 99])
        print(f"  {name:34s}{values.mean():8.3f}{p90:8.3f}{p99:8.3f}{values.max():8.3f}")
    in_view = f"{ours[~missing].mean():.3f} ms" if np.any(~missing) else "no such frame"
    print(f"  track / ArUco's mean: mean {ours.mean() / theirs.mean():.2f}, p99 "
          f"{np.percentile(ours, 99) / theirs.mean():.2f}; frames with every ring in view {in_view}, "
          f"with some out of view {ours[missing].mean():.3f} ms")  # fmt: skip


def blurred_scenes(trials: int) -> None:
    """Motion blur (issue 28): the full search on rings smeared along one direction per frame.

    Six rings 22-40 px across, tilted 0-60 degrees from face-on, on the paper's 640 x 480 camera; each
    frame smeared by an exact box of 0, 5, 10 or 15 px along a random direction, then the sensor's noise
    of 2 grey levels (:func:`vvstrack.sim.synthetic.blurred_exposure`); the truth is each ring's projected
    centre (the middle of the exposure). Prints recall, worst and RMS centre error, false positives (a
    detection 2 px or more from every ring) and the full search's thread CPU time per frame.
    """
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    detector = RingDetector(0.4)
    print(f"motion blur: {trials} frames of six rings 22-40 px, tilted up to 60 degrees, noise 2, full search")
    print(f"  {'blur px':>8s}{'recall':>8s}{'worst px':>10s}{'RMS px':>8s}{'false':>7s}{'ms':>7s}")
    for length in (0.0, 5.0, 10.0, 15.0):
        rng = np.random.default_rng(2800 + int(length))
        errors, false, spent = [], 0, 0.0
        for _ in range(trials):
            rings = []
            for i in range(6):
                depth = camera.fx * 0.04 / rng.uniform(22, 40)
                u, v = 110 + (i % 3) * 210 + rng.uniform(-15, 15), 130 + (i // 3) * 220 + rng.uniform(-15, 15)
                rings.append(facing_ring(camera, u, v, depth, rng.uniform(0, 60), rng.uniform(0, 360)))
            clean = render_rings(camera, rings, blur_px=0.6, noise=0.0)
            image = blurred_exposure(clean, length, rng.uniform(0, np.pi), 2.0, rng)
            truth = camera.project(np.array([ring.centre for ring in rings]))
            start = time.thread_time()
            found = detector.detect(image)
            spent += time.thread_time() - start
            if len(found):
                nearest = np.linalg.norm(found.centres[:, None] - truth[None], axis=2).min(axis=1)
                false += int(np.sum(nearest > 2.0))
                errors.extend(nearest[nearest <= 2.0])
        errors = np.array(errors)
        rms = np.sqrt(np.mean(errors**2)) if len(errors) else float("nan")
        print(f"  {length:8.0f}{len(errors) / (6 * trials):8.3f}{errors.max(initial=0):10.3f}{rms:8.3f}{false:7d}"
              f"{1e3 * spent / trials:7.2f}")  # fmt: skip
    print("  targets at 15 px: recall >= 0.9, worst <= 0.5 px, no false positive")


def occluded_scenes(per_band: int, repeats: int) -> None:
    """Partial occlusion (issue 28): the full search on rings each crossed by an occluder.

    The held-out scenes of ``tests/test_occlusion_rings.py`` (:func:`occluded_scene`): nine rings 24-60
    px across tilted up to 50 degrees on 800 x 600, each under its own occluder's edge (straight or
    gently curved, dark or bright, soft over 1 px) covering 0-25, 25-45 or 45-60 % of its area, blur
    0.6 px, noise 2 grey levels. Per band: recall, worst and RMS error of the found rings' centres
    against their projected truth, detections that are no ring, the median covered share the rings
    measured from their arcs report; then the full search's thread CPU time with and without the
    occlusion pass (``RingDetectorOptions(occluded=True)``, off by default) beside ArUco on the same
    frames with a tag pasted over each ring, best of ``repeats``; ``per_band`` frames per band. Last,
    the same two times on the issue's scenes of the first table (no occluder: what the pass costs where
    it finds nothing).
    """
    with_pass = RingDetector(0.4, options=RingDetectorOptions(occluded=True))
    without = RingDetector(0.4)
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    print(f"partial occlusion: {per_band} frames of nine rings per band, each under an occluder, full search")
    print(f"  {'covered':>9s}{'recall':>8s}{'worst px':>10s}{'RMS px':>8s}{'false':>7s}{'share':>7s}"
          f"{'ms':>7s}{'ms no pass':>11s}{'ArUco':>7s}{'ratio':>7s}{'no pass':>8s}")  # fmt: skip
    for band in ((0.0, 0.25), (0.25, 0.45), (0.45, 0.6)):
        rng = np.random.default_rng(2828 + int(100 * band[0]))
        made = [occluded_scene(rng, band) for _ in range(per_band)]
        frames = [scene.image for scene in made]
        tagged = [with_tags(scene.image, scene.truth, scene.diameters) for scene in made]
        errors, false, shares = [], 0, []
        for scene in made:
            found = with_pass.detect(scene.image)
            if not len(found):
                continue
            nearest = np.linalg.norm(found.centres[:, None] - scene.truth[None], axis=2).min(axis=1)
            false += int(np.sum(nearest > 2.0))
            errors.extend(nearest[nearest <= 2.0])
            if found.covered is not None:
                shares.extend(found.covered[(nearest <= 2.0) & (found.covered > 0)])
        errors = np.array(errors)
        ours, plain = best_of(with_pass.detect, frames, repeats), best_of(without.detect, frames, repeats)
        theirs = best_of(aruco.detectMarkers, tagged, repeats)
        rms = np.sqrt(np.mean(errors**2)) if len(errors) else float("nan")
        share = np.median(shares) if shares else float("nan")
        print(f"  {band[0]:4.0%}-{band[1]:3.0%}{len(errors) / (9 * per_band):8.3f}{errors.max(initial=0):10.3f}"
              f"{rms:8.3f}{false:7d}{share:7.2f}{ours:7.2f}{plain:11.2f}{theirs:7.2f}{ours / theirs:7.2f}"
              f"{plain / theirs:8.2f}")  # fmt: skip
    print("  targets: 25-45 % covered, recall >= 0.8; every band, worst <= 0.5 px, no false positive")
    print("  the issue's scenes (no occluder): full search with and without the pass, / ArUco on their tags")
    for scene in scenes(np.random.default_rng(28)):
        ours, plain = best_of(with_pass.detect, scene.frames, repeats), best_of(without.detect, scene.frames, repeats)
        theirs = best_of(aruco.detectMarkers, scene.tags, repeats)
        print(f"  {scene.name:38s}{ours:7.2f}{plain:7.2f} ms, ArUco {theirs:6.2f} ms: {ours / theirs:5.2f} "
              f"and {plain / theirs:5.2f} x ArUco")  # fmt: skip


def main() -> None:
    model, camera = load_printer()
    rng = np.random.default_rng(0)
    q = oblique_view(model)
    rings = model_rings(model, q)
    frames = [render_rings(camera, rings, blur_px=1.0, noise=2.0, rng=rng) for _ in range(FRAMES)]
    truth = camera.project(model.marker_positions(q))

    detector = RingDetector(0.4, camera=camera, outer_diameter=0.04)
    first = detector.detect(frames[0], expected=6)
    assert len(first) == 6, "the bench scene must show six rings"
    sizes = first.diameters
    errors, turns, depths = [], [], []
    normals, points = model.marker_normals(q), model.marker_positions(q)
    for frame in frames[:50]:
        found = detector.track(frame, first, expected=6)
        distance = np.linalg.norm(found.centres[:, None] - truth[None], axis=2)
        errors.extend(distance.min(axis=1))
        marker = distance.argmin(axis=1)  # the ring's own normal and depth (the nearer circle-pose solution)
        cosine = np.abs(np.einsum("ksd,kd->ks", found.normals, normals[marker])).max(axis=1)
        turns.extend(np.degrees(np.arccos(np.clip(cosine, 0.0, 1.0))))
        reach = np.linalg.norm(points[marker], axis=1)
        depths.extend(np.abs(np.linalg.norm(found.positions[:, 0], axis=1) - reach) / reach)
    rms = float(np.sqrt(np.mean(np.square(errors))))

    full = best_of(lambda frame: detector.detect(frame, expected=6), frames)
    tracking = best_of(lambda frame: detector.track(frame, first, expected=6), frames)
    colour = [cv2.cvtColor(frames[0], cv2.COLOR_GRAY2BGR)] * FRAMES
    full_colour = best_of(lambda frame: detector.detect(frame, expected=6), colour)

    tags = [aruco_frame(int(round(sizes.mean())), rng) for _ in range(20)] * (FRAMES // 20)
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    assert len(aruco.detectMarkers(tags[0])[0]) == 6, "the ArUco scene must show six tags"
    aruco_ms = best_of(lambda frame: aruco.detectMarkers(frame), tags)
    subpixel = cv2.aruco.DetectorParameters()
    subpixel.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    aruco_subpixel = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), subpixel)
    aruco_subpixel_ms = best_of(lambda frame: aruco_subpixel.detectMarkers(frame), tags)

    print(f"640 x 480 grey frame, six rings {sizes.min():.0f}-{sizes.max():.0f} px across, single thread")
    print(f"  ring centre RMS error vs projected truth: {rms:.4f} px")
    print(f"  ring normal error: median {np.median(turns):.2f} deg, largest {max(turns):.2f} deg; "
          f"depth error: largest {100 * max(depths):.2f} %")  # fmt: skip
    print(f"  {'':34s}{'ms/frame':>10s}{'/ ArUco':>10s}")
    rows = [
        ("vvstrack full search", full),
        ("vvstrack full search (BGR input)", full_colour),
        ("vvstrack tracking", tracking),
        ("cv2.aruco detectMarkers", aruco_ms),
        ("cv2.aruco detectMarkers + subpix", aruco_subpixel_ms),
    ]
    for name, value in rows:
        print(f"  {name:34s}{value:10.3f}{value / aruco_ms:10.2f}")
    print(f"  targets: full search <= 0.6 ms, tracking <= 0.2 ms: full {full:.2f} ms, tracking {tracking:.2f} ms")

    hd = vt.Camera(3 * camera.fx, 3 * camera.fy, 959.5, 539.5, 1920, 1080)
    hd_frames = [render_rings(hd, rings, blur_px=1.0, noise=2.0, rng=rng) for _ in range(FRAMES // 4)]
    hd_detector = RingDetector(0.4, camera=hd, outer_diameter=0.04)
    hd_first = hd_detector.detect(hd_frames[0], expected=6)
    assert len(hd_first) == 6, "the 1080p bench scene must show six rings"
    hd_full = best_of(lambda frame: hd_detector.detect(frame, expected=6), hd_frames)
    hd_tracking = best_of(lambda frame: hd_detector.track(frame, hd_first, expected=6), hd_frames)
    sizes = hd_first.diameters
    print(f"1920 x 1080 grey frame, the same rings {sizes.min():.0f}-{sizes.max():.0f} px across")
    print(f"  {'vvstrack full search':34s}{hd_full:10.3f}")
    print(f"  {'vvstrack tracking':34s}{hd_tracking:10.3f}")
    print(f"  targets: full search <= 3 ms, tracking <= 0.4 ms: full {hd_full:.2f} ms, tracking {hd_tracking:.2f} ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds of the scenes' table")
    parser.add_argument("--repeats", type=int, default=3, help="passes per round, the best kept")
    parser.add_argument("--scenes-only", action="store_true", help="only the issue-28 table")
    parser.add_argument("--occlusion-only", action="store_true", help="only the partial-occlusion table")
    parser.add_argument("--occlusion-frames", type=int, default=4, help="frames per occlusion band")
    parser.add_argument("--blur-only", action="store_true", help="only the motion-blur table")
    parser.add_argument("--blur-frames", type=int, default=30, help="frames per blur length")
    arguments = parser.parse_args()
    if arguments.occlusion_only:
        occluded_scenes(arguments.occlusion_frames, arguments.repeats)
        raise SystemExit
    if arguments.blur_only:
        blurred_scenes(arguments.blur_frames)
        raise SystemExit
    noisy_scenes(arguments.rounds, arguments.repeats)
    if not arguments.scenes_only:
        occluded_scenes(arguments.occlusion_frames, arguments.repeats)
        blurred_scenes(arguments.blur_frames)
        tracking_sequence(120, 3)
        main()
