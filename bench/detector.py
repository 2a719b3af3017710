"""Speed of the ring detector beside OpenCV's ArUco detector, measured in the same run, single-threaded.

A 640 x 480 grey frame of the paper's printer with its six rings (rendered exactly, blur 1 px, noise 2
grey levels; rings 30-35 px across), and a frame of the same size with six ArUco tags of the same size
on the same background. Prints milliseconds per frame for the full search (``detect``), the tracking
mode (``track`` from the previous frame) and ``cv2.aruco.ArucoDetector.detectMarkers``, the ratios,
and the detector's centre RMS error against the projected true centres. Run: ``make bench``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.detect import RingDetector  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402
from vvstrack.sim.synthetic import model_rings, render_rings  # noqa: E402

cv2.setNumThreads(1)
FRAMES = 200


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
    main()
