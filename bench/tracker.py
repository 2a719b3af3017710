"""End to end through the public API: ``Tracker.process`` (detect + name + estimate) per frame, single thread.

Two recordings, rendered before the clock starts:

- the demo's: 300 frames of the paper's printer rendered by MuJoCo (640 x 480, the head swaying, the hand
  pulling the drawer), or, without an OpenGL library, the same motion rendered exactly by
  ``vvstrack.sim.render_rings`` (the script says which);
- a cabinet of ten rings at 800 x 600 (``tests/data/cabinet.*``) swaying so that some rings leave the
  image for stretches: frames with rings missing against frames with all of them.

Every frame goes through the demo's camera model, ``vvstrack.sim.sensor.SensorModel()`` (shot and read
noise, vignetting, defocus, and the motion blur of a 10 ms exposure where the scene moves); ``--clean``
tracks the bare renders instead.

Each is tracked twice, by two new Trackers, to compare a first pass with a second. Prints thread CPU
milliseconds per frame (median and mean) and frames per second, and, as a peer measured in the same
run (absolute times on a shared machine move with its load), ``cv2.aruco.ArucoDetector.detectMarkers``
on the demo's frames. Run: ``make bench``.
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import vvstrack as vt  # noqa: E402
from detector import with_tags  # noqa: E402  (bench/detector.py: ArUco tags of a ring's size)
from vvstrack.data import load_printer  # noqa: E402
from vvstrack.rotations import matrix_from_rotation_vector, quaternion_xyzw_from_matrix  # noqa: E402
from vvstrack.sim.scenario import oblique_view  # noqa: E402
from vvstrack.sim.sensor import SensorModel, largest_motion_px  # noqa: E402
from vvstrack.sim.synthetic import model_rings, render_rings  # noqa: E402

cv2.setNumThreads(1)
FRAMES = 300
CABINET = Path(__file__).parent.parent / "tests" / "data" / "cabinet.markers.yaml"


def _through(sensor: SensorModel | None, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An exact render through the camera model (None: as it is)."""
    return image if sensor is None else sensor.capture(image, rng)


def demo_frames(
    model: vt.ArticulatedModel, camera: vt.Camera, sensor: SensorModel | None
) -> tuple[list[np.ndarray], str]:
    """The demo's scene rendered by MuJoCo (or exact ring renders of the same motion without OpenGL)."""
    rng = np.random.default_rng(0)
    try:
        from vvstrack.demo import head_sway, printer_hand
        from vvstrack.sim.scene import DrawerScene, ensure_gl

        ensure_gl()
        scene = DrawerScene(model, camera, oblique_view(model), printer_hand(), render=True)
    except Exception as reason:  # noqa: BLE001 (no OpenGL, no MuJoCo: say so and render the rings exactly)
        print(f"(MuJoCo rendering unavailable: {reason}; exact ring renders instead)")
        frames = []
        for k in range(FRAMES):
            q = oblique_view(model)
            q[7] = 0.1 + 0.08 * np.sin(k / 30.0)
            frames.append(_through(sensor, render_rings(camera, model_rings(model, q), blur_px=0.0, noise=0.0), rng))
        return frames, "exact ring renders"
    frames = []
    previous, previous_pixels = None, None
    for k in range(FRAMES):
        t = k / 30.0
        scene.set_head(scene.T_w_c_rest * head_sway(t))
        scene.step(0.05 if (k // 90) % 2 == 0 else -0.05, 1.0 / 30.0)
        scene.forward()
        pixels = scene.image_points()
        motion = largest_motion_px(pixels, previous_pixels)
        frames.append(scene.capture(sensor, rng, previous, motion, 1.0 / 30.0))
        previous, previous_pixels = scene.motion_state(), pixels
    scene.close()
    return frames, "MuJoCo renders"


def cabinet_frames(
    sensor: SensorModel | None,
) -> tuple[vt.ArticulatedModel, vt.Camera, list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """The cabinet at 800 x 600, swaying so that rings leave the image; the frames, the rings seen in each,
    and for ArUco the same frames with a tag of each seen ring's size in its place (the same camera model)."""
    model = vt.ArticulatedModel.from_markers_file(CABINET)
    camera = vt.Camera(700.0, 700.0, 399.5, 299.5, 800, 600)
    rng = np.random.default_rng(1)
    body_in_base = np.linalg.inv(model.base_frame)[:3, :3]
    front = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    frames, seen, tagged = [], [], []
    for k in range(FRAMES):
        t = k / 30.0
        q = model.initial_guess.copy()
        q[:3] = (-0.05 + 0.22 * np.sin(0.6 * t), 0.02, 0.8)  # out of the image's side now and then
        tilt = matrix_from_rotation_vector([-0.35, 0.25, 0.0])
        q[3:7] = quaternion_xyzw_from_matrix(tilt @ front @ np.linalg.inv(body_in_base))
        q[7:] = (0.3 + 0.3 * np.sin(0.25 * t), 2.0 + 0.8 * t, 0.15 + 0.1 * np.sin(0.35 * t), 0.4)
        rings = model_rings(model, q)
        frames.append(_through(sensor, render_rings(camera, rings, blur_px=0.0, noise=0.0), rng))
        pixels = camera.project(model.marker_positions(q))
        facing = np.einsum("ij,ij->i", model.marker_normals(q), model.marker_positions(q)) < 0
        inside = np.all((pixels > 25) & (pixels < [camera.width - 25, camera.height - 25]), axis=1)
        seen.append(int((facing & inside).sum()))
        depth = model.marker_positions(q)[:, 2]
        sizes = camera.fx * np.array([m.outer_diameter for m in model.markers]) / depth
        tags = with_tags(np.full((camera.height, camera.width), 128.0), pixels[facing], sizes[facing])
        tagged.append(_through(sensor, render_rings(camera, [], background=tags, blur_px=0.0, noise=0.0), rng))
    return model, camera, frames, np.array(seen), tagged


def track(model: vt.ArticulatedModel, camera: vt.Camera, frames: list[np.ndarray]) -> tuple[np.ndarray, list]:
    """Thread CPU seconds of each ``Tracker.process`` call of a new Tracker, and the statuses."""
    tracker = vt.Tracker(model, camera)
    times, statuses = [], []
    for k, frame in enumerate(frames):
        start = time.thread_time()
        result = tracker.process(frame, k / 30.0)
        times.append(time.thread_time() - start)
        statuses.append(result.state.status)
    return np.array(times), statuses


def report(label: str, times: np.ndarray) -> None:
    median, mean = 1e3 * np.median(times), 1e3 * np.mean(times)
    print(f"  {label:44s}{median:8.3f}{mean:8.3f}{1e3 / median:9.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clean", action="store_true", help="the bare renders, without the camera model")
    sensor = None if parser.parse_args().clean else SensorModel()
    print(f"frames: {'bare renders' if sensor is None else 'through the camera model (SensorModel())'}")
    model, camera = load_printer()
    frames, source = demo_frames(model, camera, sensor)
    print("Tracker.process, single thread: ms per frame (median, mean) and frames/s (from the median)")
    print(f"  {'':44s}{'median':>8s}{'mean':>8s}{'frames/s':>9s}")
    first, statuses = track(model, camera, frames)
    second, _ = track(model, camera, frames)
    report(f"demo, 640 x 480, {source}, first pass", first)
    report("demo, second pass (a new Tracker)", second)
    ok = sum(s == "ok" for s in statuses)
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    grey = [cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame for frame in frames]
    peer = []
    for frame in grey:
        start = time.thread_time()
        aruco.detectMarkers(frame)
        peer.append(time.thread_time() - start)
    report("peer: cv2.aruco detectMarkers, same frames", np.array(peer))
    print(f"  {ok} of {len(frames)} frames ok; Tracker.process / ArUco (medians): "
          f"{np.median(second) / np.median(peer):.2f}")  # fmt: skip

    cabinet, cabinet_camera, cabinet_images, seen, tagged = cabinet_frames(sensor)
    first, _ = track(cabinet, cabinet_camera, cabinet_images)
    second, _ = track(cabinet, cabinet_camera, cabinet_images)
    full = seen == len(cabinet.markers)
    report(f"cabinet, 800 x 600, {len(cabinet.markers)} rings, first pass", first)
    report("cabinet, second pass (a new Tracker)", second)
    report(f"  frames with every ring in view ({int(full.sum())})", second[full])
    report(f"  frames with rings out of view ({int((~full).sum())})", second[~full])
    tags = []
    for frame in tagged:
        start = time.thread_time()
        aruco.detectMarkers(frame)
        tags.append(time.thread_time() - start)
    tags = np.array(tags)
    report("peer: cv2.aruco, the same frames with tags", tags)
    p99 = np.percentile(second, 99)
    print(f"  Tracker.process / ArUco's mean on these frames: mean {np.mean(second) / np.mean(tags):.2f}, "
          f"99th percentile {p99 / np.mean(tags):.2f} ({1e3 * p99:.2f} ms)")  # fmt: skip
    ratio = np.mean(second[~full]) / np.mean(second[full])
    print(f"targets: >= 2000 frames/s on the demo; missing rings <= 1.5 x (mean): now {ratio:.2f} x; "
          "on the cabinet mean <= 0.5 x and 99th percentile <= 1.5 x ArUco's mean")  # fmt: skip


if __name__ == "__main__":
    main()
