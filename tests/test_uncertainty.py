"""The model's own errors in every covariance: the camera's intrinsics and the rings' placements (issue 26).

Checked against independent truth: the intrinsics' Jacobian against finite differences of the projection,
the added covariance ``G C G^T`` against a numpy computation from finite differences of rebuilt cameras
and models, and against a Monte-Carlo over sampled camera and ring errors; the files' fields parsed and
refused with one line; the CLI's one note when the defaults apply.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.estimate.problem import Problem, Summary, compute_reprojection, core_solver, frame_settings
from vvstrack.exceptions import InputError
from vvstrack.io import DetectionsWriter
from vvstrack.markers_file import DEFAULT_POSITION_STD, read_markers_file

from .conftest import CABINET_MARKERS, PRINTER_MARKERS, xtion
from .test_camera import OPENCV_1_0

COEFFICIENTS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


def perturbed(camera: vt.Camera, index: int, step: float) -> vt.Camera:
    values = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion])
    values[index] += step
    return camera.with_intrinsics(values)


@settings(max_examples=40, deadline=None)
@given(
    model=st.sampled_from(sorted(COEFFICIENTS)),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_intrinsics_jacobian_is_the_derivative_of_the_projection(model: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    coefficients = (
        rng.uniform(-0.05, 0.05, COEFFICIENTS[model])
        * np.array([1, 0.3, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])[: COEFFICIENTS[model]]
    )
    camera = vt.Camera(600.0, 580.0, 320.0, 240.0, 640, 480, distortion_model=model, distortion=tuple(coefficients))
    points = np.column_stack([rng.uniform(-0.3, 0.3, (6, 2)), rng.uniform(0.6, 2.0, 6)])
    B = camera.core.intrinsics_jacobian(points)
    assert B.shape == (12, 4 + COEFFICIENTS[model])
    for index in range(B.shape[1]):
        step = 1e-3 if index < 4 else 1e-6
        difference = perturbed(camera, index, step).project(points) - perturbed(camera, index, -step).project(points)
        np.testing.assert_allclose(B[:, index], difference.reshape(-1) / (2 * step), rtol=1e-5, atol=1e-6)


def view(model: vt.ArticulatedModel) -> np.ndarray:
    """A view of the model 0.8 m ahead, turned a little, its joints inside their limits."""
    q = model.initial_guess.copy()
    q[:3] = (0.02, 0.05, 0.8)
    q[3:7] = (0.05, 0.2, 0.02, 1.0)
    q[3:7] /= np.linalg.norm(q[3:7])
    for j, name in enumerate(model.joint_names):
        lower, upper = model.joint_limits[name]
        if np.isfinite(lower) and np.isfinite(upper):
            q[7 + j] = lower + 0.4 * (upper - lower)
    return q


def summary_at(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray, sigma: float) -> tuple[Summary, Problem]:
    """The core's summary of every marker, measured where it projects, at q."""
    q_pin = model.pinocchio_from_configuration(q)
    measured = compute_reprojection(model, camera, q_pin).pixels
    visible = np.ones(len(measured), dtype=bool)
    active = model.marker_support.any(axis=0)
    block = np.empty(Summary.size(model.nv, len(measured)))
    flags = core_solver(model, camera).summarize(
        q_pin, measured, visible, active, active, sigma, np.full(len(measured), 0.04), block
    )
    return Summary.from_core(block, 0, model.nv, len(measured), flags), Problem(measured, visible, active)


@pytest.mark.parametrize("markers", [PRINTER_MARKERS, CABINET_MARKERS], ids=["printer", "cabinet"])
def test_the_added_covariance_is_G_C_GT_from_finite_differences(markers: Path) -> None:
    base = vt.ArticulatedModel.from_markers_file(markers)
    rng = np.random.default_rng(4)
    stds = rng.uniform(0.0005, 0.003, (len(base.markers), 3))  # anisotropic, per marker
    model = base.with_markers([dataclasses.replace(m, position_std=tuple(s)) for m, s in zip(base.markers, stds)])
    camera = vt.Camera(
        570.0, 565.0, 322.0, 238.0, 640, 480, distortion=(0.02, -0.01, 0.001, -0.002, 0.0),
        intrinsics_std=(3.0, 2.5, 2.0, 1.5, 0.01, 0.02, 0.001, 0.0005, 0.003),
    )  # fmt: skip
    q = view(model)
    sigma = 0.4
    summary, problem = summary_at(model, camera, q, sigma)
    A = problem.jacobian(compute_reprojection(model, camera, model.pinocchio_from_configuration(q)))
    points = model.marker_positions(q)
    # d pixels / d intrinsics by central differences of rebuilt cameras
    columns = []
    for index in range(4 + len(camera.distortion)):
        step = 1e-3 if index < 4 else 1e-6
        plus, minus = perturbed(camera, index, step).project(points), perturbed(camera, index, -step).project(points)
        columns.append((plus - minus).reshape(-1) / (2 * step))
    B = np.column_stack(columns)
    C = B @ np.diag(np.square(camera.std_intrinsics)) @ B.T
    # d pixels / d marker position (link axes) by central differences of rebuilt models
    for i, marker in enumerate(model.markers):
        rows = slice(2 * i, 2 * i + 2)
        D = np.zeros((2, 3))
        for axis in range(3):
            moved = []
            for sign in (1.0, -1.0):
                position = marker.position + sign * 1e-5 * np.eye(3)[axis]
                markers_moved = list(model.markers)
                markers_moved[i] = dataclasses.replace(marker, position=position)
                other = model.with_markers(markers_moved)
                moved.append(camera.project(other.marker_positions(q))[i])
            D[:, axis] = (moved[0] - moved[1]) / 2e-5
        C[rows, rows] += D @ np.diag(np.square(marker.std)) @ D.T
    G = np.linalg.solve(A.T @ A, A.T)
    expected = G @ C @ G.T
    active = problem.active
    got = summary.model_covariance[np.ix_(active, active)]
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6 * np.abs(expected).max())
    noise_part = sigma**2 * np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(summary.covariance[np.ix_(active, active)], noise_part + expected, rtol=1e-4)
    R = np.eye(len(A)) - A @ G  # what the residual keeps of the pixel errors
    assert summary.model_residual == pytest.approx(np.trace(R @ C), rel=1e-4)
    blocks = [np.linalg.eigvalsh((R @ C @ R.T)[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]).max() for i in range(len(points))]
    assert summary.model_marker == pytest.approx(max(blocks), rel=1e-4)


def test_exact_files_add_nothing(printer: vt.ArticulatedModel) -> None:
    summary, _ = summary_at(printer.declared_exact(), xtion().declared_exact(), view(printer), 0.5)
    assert not summary.model_covariance.any() and summary.model_residual == 0.0 and summary.model_marker == 0.0


def test_the_added_covariance_is_what_sampled_camera_and_ring_errors_do() -> None:
    """Monte-Carlo: 4000 draws of intrinsics and placement errors, noise-free centres, each fitted by least
    squares with the user's files; the spread of the estimates is the added covariance within 10 %."""
    model = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)  # 1 mm per axis: the default
    camera = xtion()  # the defaults of a checkerboard calibration: 0.5 % of f, 2 px, 0.01 on k1 and k2
    assert camera.uses_default_std and all(m.position_std is None for m in model.markers)
    q = view(model)
    q_pin = model.pinocchio_from_configuration(q)
    summary, problem = summary_at(model, camera, q, 1e-3)
    points = model.marker_positions(q)
    rotations = model.marker_link_rotations(q)
    nominal = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion])
    solver = core_solver(model, camera)
    settings_ = frame_settings(problem.active, np.full(len(points), 0.04), max_iterations=20, tolerance_px=1e-8,
                               min_depth=0.01)  # fmt: skip
    rng = np.random.default_rng(11)
    block = np.empty(model.nq_pin + model.nv + Summary.size(model.nv, len(points)))
    errors = []
    for _ in range(4000):
        true_camera = camera.with_intrinsics(nominal + rng.normal(0.0, camera.std_intrinsics))
        offsets = rng.normal(0.0, DEFAULT_POSITION_STD, (len(points), 3))
        measured = true_camera.project(points + np.einsum("pij,pj->pi", rotations, offsets))
        solver.fit(q_pin, measured, settings_, 1e-3, block)
        errors.append(model.core.difference(q_pin, block[: model.nq_pin]))
    spread = np.cov(np.array(errors).T)
    expected = summary.model_covariance
    active = problem.active
    np.testing.assert_allclose(np.diag(spread)[active], np.diag(expected)[active], rtol=0.10)
    # the correlations too: the whitened spread is the identity within the sampling error
    L = np.linalg.cholesky(expected[np.ix_(active, active)])
    whitened = np.linalg.solve(L, np.linalg.solve(L, spread[np.ix_(active, active)]).T)
    assert np.abs(whitened - np.eye(active.sum())).max() < 0.12


# -- the files ---------------------------------------------------------------------------------------------


def ros_camera(folder: Path, extra: str) -> Path:
    path = folder / "camera.yaml"
    path.write_text(xtion().to_ros_yaml() + extra)
    return path


def test_intrinsics_std_is_read_from_both_formats(tmp_path: Path) -> None:
    std = [1.5, 1.4, 0.8, 0.7, 0.004, 0.02, 0.0003, 0.0002, 0.05]
    ros = vt.Camera.from_file(ros_camera(tmp_path, f"intrinsics_std: {std}\n"))
    np.testing.assert_allclose(ros.std_intrinsics, std)
    opencv = tmp_path / "opencv.yaml"
    eighteen = std + [0.0] * 9  # OpenCV's stdDeviationsIntrinsics: 18 entries, thin-prism and tilt ignored
    opencv.write_text(
        OPENCV_1_0 + f"intrinsics_std: !!opencv-matrix\n   rows: 18\n   cols: 1\n   dt: d\n   data: {eighteen}\n"
    )
    np.testing.assert_allclose(vt.Camera.from_file(opencv).std_intrinsics, std)
    exact = vt.Camera.from_file(ros_camera(tmp_path, "intrinsics_std: 0\n"))
    assert not exact.std_intrinsics.any() and not exact.core.uncertain and not exact.uses_default_std
    default = vt.Camera.from_file(ros_camera(tmp_path, ""))
    assert default.uses_default_std
    np.testing.assert_allclose(default.std_intrinsics[:6], [0.005 * 570.3422, 0.005 * 570.3422, 2, 2, 0.01, 0.01])
    assert not default.std_intrinsics[6:].any()
    short = vt.Camera.from_file(ros_camera(tmp_path, "intrinsics_std: [1, 1, 2, 2]\n"))  # trailing ones: zero
    np.testing.assert_allclose(short.std_intrinsics, [1, 1, 2, 2, 0, 0, 0, 0, 0])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.0, 50.0, allow_nan=False), min_size=4, max_size=9))
def test_intrinsics_std_survives_a_round_trip(std: list[float]) -> None:
    camera = dataclasses.replace(xtion(), intrinsics_std=tuple(std))
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "c.yaml"
        path.write_text(camera.to_ros_yaml())
        again = vt.Camera.from_file(path)
    np.testing.assert_allclose(again.std_intrinsics, camera.std_intrinsics, rtol=1e-5, atol=1e-12)


@pytest.mark.parametrize(
    ("extra", "problem"),
    [
        ("intrinsics_std: [1, 1, -2, 2]\n", "finite and non-negative"),
        ("intrinsics_std: 3\n", "can only be 0"),
        ("intrinsics_std: [1, 1]\n", "fx, fy, cx, cy"),
        ("intrinsics_std: [1, 1, 1, 1, x]\n", r"intrinsics_std\[4\]: expected a number"),
        (f"intrinsics_std: {[1.0] * 19}\n", "at most 18"),
    ],
)
def test_a_bad_intrinsics_std_names_the_file_and_the_field(tmp_path: Path, extra: str, problem: str) -> None:
    path = ros_camera(tmp_path, extra)
    with pytest.raises(InputError, match=problem) as error:
        vt.Camera.from_file(path)
    assert str(path) in str(error.value) and "intrinsics_std" in str(error.value)


def markers_file(folder: Path, defaults: str, m0: str = "") -> Path:
    text = PRINTER_MARKERS.read_text()
    text = text.replace("defaults:\n", f"defaults:\n{defaults}")
    text = text.replace("normal: [1, 0, 0]}", f"normal: [1, 0, 0]{m0}}}", 1)
    text = text.replace("urdf: mc_int_obj_description", f"urdf: {PRINTER_MARKERS.parent}/mc_int_obj_description")
    text = text.replace("  mc_int_obj_description: mc_int_obj_description", f"  mc_int_obj_description: "
                        f"{PRINTER_MARKERS.parent}/mc_int_obj_description")  # fmt: skip
    path = folder / "m.markers.yaml"
    path.write_text(text)
    return path


def test_the_markers_file_gives_each_ring_its_std(tmp_path: Path) -> None:
    spec = read_markers_file(markers_file(tmp_path, "  position_std: 0.0015\n", ", std: [0.001, 0.002, 0.0]"))
    np.testing.assert_allclose(spec.markers[0].std, [0.001, 0.002, 0.0])
    np.testing.assert_allclose(spec.markers[1].std, [0.0015] * 3)
    spec = read_markers_file(markers_file(tmp_path, "  position_std: 0\n"))
    assert not any(m.std.any() for m in spec.markers)
    model = vt.ArticulatedModel.from_markers_file(markers_file(tmp_path, "  position_std: 0\n"))
    assert not model.core.uncertain
    spec = read_markers_file(markers_file(tmp_path, ""))
    assert all(m.position_std is None for m in spec.markers)
    np.testing.assert_allclose(spec.markers[0].std, [DEFAULT_POSITION_STD] * 3)


@pytest.mark.parametrize(
    ("defaults", "m0", "field"),
    [
        ("  position_std: -0.001\n", "", "defaults.position_std"),
        ("  position_std: fine\n", "", "defaults.position_std"),
        ("", ", std: [0.001, 0.002]", "markers.m0.std"),
        ("", ", std: [0.001, -1, 0]", "markers.m0.std"),
    ],
)
def test_a_bad_std_names_the_file_and_the_field(tmp_path: Path, defaults: str, m0: str, field: str) -> None:
    path = markers_file(tmp_path, defaults, m0)
    with pytest.raises(InputError) as error:
        read_markers_file(path)
    assert str(path) in str(error.value) and field in str(error.value)


def test_track_says_once_that_the_defaults_apply(tmp_path: Path) -> None:
    model = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)
    camera = xtion()
    pixels = camera.project(model.marker_positions(view(model)))
    detections = tmp_path / "d.csv"
    with DetectionsWriter(detections) as writer:
        for k in range(5):
            writer.write(k / 30, [(name, u, v) for name, (u, v) in zip(model.marker_names, pixels)])
    for extra, defaults, notes in (("", "", 1), ("intrinsics_std: 0\n", "  position_std: 0\n", 0)):
        argv = ["track", "--markers", str(markers_file(tmp_path, defaults)), "--camera"]
        argv += [str(ros_camera(tmp_path, extra)), "--detections", str(detections), "--no-bag", "--out", str(tmp_path)]
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            assert main(argv) == 0
        assert not err.getvalue()  # stderr is for an error's one line
        lines = [line for line in out.getvalue().splitlines() if "note" in line]
        assert len(lines) == notes, out.getvalue()
        if notes:
            assert "camera.yaml gives no intrinsics_std" in lines[0] and "1 mm per axis" in lines[0]
