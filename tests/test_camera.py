"""Camera: projection against OpenCV for every distortion model, Jacobian against finite differences,
and the two calibration file formats."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.exceptions import InputError

COEFFICIENTS = {
    "plumb_bob": (-0.28, 0.09, 0.0012, -0.0008, -0.012),
    "rational_polynomial": (0.4, -0.2, 0.001, -0.002, 0.05, 0.7, -0.1, 0.08),
    "equidistant": (-0.02, 0.01, -0.004, 0.0008),
}


def camera_for(model: str, coefficients: tuple[float, ...] | None = None) -> vt.Camera:
    return vt.Camera(600.0, 590.0, 322.4, 241.7, 640, 480, model, coefficients or COEFFICIENTS[model])


def opencv_projection(camera: vt.Camera, points: np.ndarray) -> np.ndarray:
    K = camera.matrix
    D = np.array(camera.distortion)
    zero = np.zeros(3)
    if camera.distortion_model == "equidistant":
        pixels, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), zero, zero, K, D)
    else:
        pixels, _ = cv2.projectPoints(points, zero, zero, K, D)
    return pixels.reshape(-1, 2)


def points_in_view(rng: np.random.Generator, n: int = 200, spread: float = 0.5) -> np.ndarray:
    z = rng.uniform(0.3, 3.0, n)
    xy = rng.uniform(-spread, spread, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


@pytest.mark.parametrize("model", sorted(COEFFICIENTS))
def test_projection_equals_opencv(model: str) -> None:
    camera = camera_for(model)
    points = points_in_view(np.random.default_rng(0))
    np.testing.assert_allclose(camera.project(points), opencv_projection(camera, points), atol=1e-6)


def test_projection_without_distortion_equals_opencv() -> None:
    camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480)
    points = points_in_view(np.random.default_rng(1))
    np.testing.assert_allclose(camera.project(points), opencv_projection(camera, points), atol=1e-8)


@settings(max_examples=60, deadline=None)
@given(
    model=st.sampled_from(sorted(COEFFICIENTS)),
    scale=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_projection_property_against_opencv(model: str, scale: float, seed: int) -> None:
    camera = camera_for(model, tuple(scale * c for c in COEFFICIENTS[model]))
    points = points_in_view(np.random.default_rng(seed), n=20, spread=0.4)
    np.testing.assert_allclose(camera.project(points), opencv_projection(camera, points), atol=1e-6)


@pytest.mark.parametrize("model", [*sorted(COEFFICIENTS), "none"])
def test_projection_jacobian_equals_finite_differences(model: str) -> None:
    camera = vt.Camera(570.0, 575.0, 319.5, 239.5, 640, 480) if model == "none" else camera_for(model)
    points = points_in_view(np.random.default_rng(2), n=50)
    _, J = camera.project_with_jacobian(points)
    h = 1e-7
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        fd = (camera.project(points + step) - camera.project(points - step)) / (2 * h)
        np.testing.assert_allclose(J[:, :, axis], fd, rtol=1e-6, atol=1e-4)


def test_equidistant_jacobian_on_the_optical_axis() -> None:
    camera = camera_for("equidistant")
    point = np.array([[0.0, 0.0, 1.0]])
    _, J = camera.project_with_jacobian(point)
    h = 1e-6
    fd = (camera.project(point + [h, 0, 0]) - camera.project(point - [h, 0, 0])) / (2 * h)
    np.testing.assert_allclose(J[:, :, 0], fd, rtol=1e-5)


def test_points_behind_the_camera_project_to_nan() -> None:
    camera = vt.Camera(570.0, 570.0, 319.5, 239.5, 640, 480)
    pixels, J = camera.project_with_jacobian([[0.1, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.isnan(pixels[:2]).all() and np.isnan(J[:2, :, 0]).all()
    np.testing.assert_allclose(pixels[2], [319.5, 239.5])


ROS_YAML = """image_width: 640
image_height: 480
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [600.0, 0.0, 322.4, 0.0, 590.0, 241.7, 0.0, 0.0, 1.0]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.4, -0.2, 0.001, -0.002, 0.05, 0.7, -0.1, 0.08]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
"""


def test_ros_camera_info_yaml(tmp_path: Path) -> None:
    path = tmp_path / "camera.yaml"
    path.write_text(ROS_YAML)
    camera = vt.Camera.from_file(path)
    assert camera == camera_for("rational_polynomial").__class__(
        600.0,
        590.0,
        322.4,
        241.7,
        640,
        480,
        "rational_polynomial",
        COEFFICIENTS["rational_polynomial"],
        name="head_camera",
    )
    # and back: our own ROS YAML reads to the same camera
    again = tmp_path / "again.yaml"
    again.write_text(camera.to_ros_yaml())
    assert vt.Camera.from_file(again) == camera


@pytest.mark.parametrize("coefficients", [5, 8])
def test_opencv_filestorage_yaml(tmp_path: Path, coefficients: int) -> None:
    model = "plumb_bob" if coefficients == 5 else "rational_polynomial"
    expected = camera_for(model)
    path = tmp_path / "calibration.yaml"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    storage.write("camera_matrix", expected.matrix)
    storage.write("distortion_coefficients", np.array(expected.distortion).reshape(1, -1))
    storage.release()
    assert "!!opencv-matrix" in path.read_text()
    assert vt.Camera.from_file(path) == expected


OPENCV_1_0 = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 570.3422, 0., 319.5, 0., 570.3422, 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0.1, -0.05, 0., 0., 0. ]
"""


def test_opencv_yaml_1_0_as_written_by_calibration_tools(tmp_path: Path) -> None:
    path = tmp_path / "calibration.yaml"
    path.write_text(OPENCV_1_0)
    camera = vt.Camera.from_file(path)
    assert camera == vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480, "plumb_bob", (0.1, -0.05))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (ROS_YAML.replace("camera_matrix:", "camera_matrixx:"), r"camera_matrix: missing"),
        (
            ROS_YAML.replace("distortion_model: rational_polynomial", "distortion_model: fancy"),
            r"distortion_model: 'fancy' is not one of",
        ),
        (
            ROS_YAML.replace("600.0, 0.0, 322.4", "600.0, 0.0"),
            r"camera_matrix: expected 9 numbers|camera_matrix\.data: expected 9",
        ),
        (ROS_YAML.replace("600.0", "-600.0"), r"fx: must be positive"),
        (ROS_YAML.replace("image_width: 640\n", ""), r"image_width: missing"),
        (ROS_YAML.replace("322.4", "cx"), r"camera_matrix\.data\[2\]: expected a number"),
        ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n", r"camera_matrix: missing"),
        ("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n", r"calibration\.yaml: "),
    ],
)
def test_bad_camera_files(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "calibration.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as error:
        vt.Camera.from_file(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)


def test_missing_camera_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        vt.Camera.from_file(tmp_path / "none.yaml")


def test_bad_arguments() -> None:
    with pytest.raises(InputError, match="fx: must be positive"):
        vt.Camera(0.0, 1.0, 1.0, 1.0, 10, 10)
    with pytest.raises(InputError, match="plumb_bob takes 5 coefficients"):
        vt.Camera(1.0, 1.0, 1.0, 1.0, 10, 10, "plumb_bob", (0.1,) * 6)


@settings(max_examples=40, deadline=None)
@given(
    model=st.sampled_from(sorted(COEFFICIENTS)),
    scale=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_normalised_inverts_the_projection_and_agrees_with_opencv(model: str, scale: float, seed: int) -> None:
    """``normalised`` undoes ``project`` (and the lens) to 1e-9, and matches OpenCV's undistortion."""
    camera = camera_for(model, tuple(scale * c for c in COEFFICIENTS[model]))
    points = points_in_view(np.random.default_rng(seed), n=50, spread=0.4)
    pixels = camera.project(points)
    normalised = camera.normalised(pixels)
    np.testing.assert_allclose(normalised, points[:, :2] / points[:, 2:], atol=1e-9)
    K, D = camera.matrix, np.array(camera.distortion)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if model == "equidistant":
        reference = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), K, D, criteria=criteria)
    else:
        iterated = getattr(cv2, "undistortPointsIter", None)  # OpenCV 4; OpenCV 5 takes criteria directly
        if iterated is not None:
            reference = iterated(pixels.reshape(-1, 1, 2), K, D, None, None, criteria)
        else:
            reference = cv2.undistortPoints(pixels.reshape(-1, 1, 2), K, D, None, None, None, criteria)
    np.testing.assert_allclose(normalised, reference.reshape(-1, 2), atol=1e-6)
