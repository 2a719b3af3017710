"""The model's geometry (meshes, primitives, ray cast), visibility, and ``vvstrack design``.

Truth: analytic volumes and ray-box intersections for the geometry; a ring placed where the open drawer
covers it; the Monte-Carlo RMS of the converged estimator for the predicted sigmas.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.cli import main
from vvstrack.design import (
    View,
    ViewSet,
    default_views,
    layout_information,
    parameter_targets,
    read_views,
    run_design,
    sigmas,
    worst_normalised,
)
from vvstrack.geometry import _box, _cylinder, _sphere, marker_visibility, nearest_hit
from vvstrack.markers_file import Marker, write_markers_file
from vvstrack.rotations import matrix_from_quaternion_xyzw, rotation_vector_from_matrix
from vvstrack.sim.scenario import oblique_view

from .conftest import CABINET_MARKERS, CAMERA_YAML, PRINTER_MARKERS
from .recordings import cabinet_trajectory

HERE = Path(__file__).parent
PRINTER_VIEWS = HERE.parent / "examples" / "printer.views.yaml"


def _volume(triangles: np.ndarray) -> float:
    """Signed volume by the divergence theorem: positive for a closed mesh with outward winding."""
    return float(np.einsum("ti,ti->t", triangles[:, 0], np.cross(triangles[:, 1], triangles[:, 2])).sum() / 6)


def test_primitives_are_closed_and_wound_outwards() -> None:
    assert _volume(_box(np.array([0.1, 0.2, 0.3]))) == pytest.approx(0.006, rel=1e-12)
    assert _volume(_cylinder(0.05, 0.2)) == pytest.approx(math.pi * 0.05**2 * 0.2, rel=0.02)
    assert _volume(_sphere(0.1)) == pytest.approx(4 / 3 * math.pi * 0.1**3, rel=0.05)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda d: np.linalg.norm(d) > 0.1),
)
def test_ray_cast_matches_the_slab_method_on_a_box(origin: list[float], direction: list[float]) -> None:
    size = np.array([0.2, 0.3, 0.4])
    o, d = np.array(origin) + [0.0, 0.0, 1.0], np.array(direction) / np.linalg.norm(direction)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t1, t2 = (-size / 2 - o) / d, (size / 2 - o) / d
    near, far = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
    expected = math.inf if near > far or far < 0 else (near if near > 0 else far)
    got = nearest_hit(o[None], d[None], _box(size))[0]
    if math.isfinite(expected) and abs(near - far) > 1e-9:
        assert got == pytest.approx(expected, abs=1e-9)
    elif not math.isfinite(expected):
        assert got == math.inf


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), links=st.integers(1, 4), size=st.sampled_from([1, 3, 40, 400]))
def test_the_cores_ray_cast_is_the_reference_one(seed: int, links: int, size: int) -> None:
    """``Occluders.hidden`` (bounding-volume hierarchies in the link frames) against
    ``hidden_from_camera`` over every placed triangle (numpy), on random triangle soups and placements."""
    from vvstrack import _core
    from vvstrack.geometry import _START_MARGIN, hidden_from_camera
    from vvstrack.rotations import matrix_from_rotation_vector

    rng = np.random.default_rng(seed)
    # per link, triangles of some 5 cm about centres spread over 20 cm, in the link frame
    local = [rng.normal(0.0, 0.2, (size, 1, 3)) + rng.normal(0.0, 0.05, (size, 3, 3)) for _ in range(links)]
    placements = np.empty((links, 12))
    placed = []
    for row, triangles in zip(placements, local):
        R, t = matrix_from_rotation_vector(rng.normal(0.0, 1.0, 3)), rng.normal([0.0, 0.0, 1.5], 0.3)
        row[:9], row[9:] = R.reshape(-1), t
        placed.append(triangles @ R.T + t)
    used = rng.random(links) < 0.8
    points = rng.normal([0.0, 0.0, 2.0], 0.4, (200, 3))
    occluders = _core.Occluders([np.ascontiguousarray(triangles.reshape(-1, 9)) for triangles in local])
    got = occluders.hidden(points, placements, used, _START_MARGIN)
    chosen = [triangles for triangles, use in zip(placed, used) if use]
    expected = hidden_from_camera(points, np.concatenate(chosen)) if chosen else np.zeros(len(points), dtype=bool)
    assert np.array_equal(got, expected), np.flatnonzero(got != expected)


def test_the_humanoids_visibility_is_the_reference_one(tmp_path: Path) -> None:
    """The model's own cast (``Surfaces.hidden``) equals numpy's over every placed triangle, its links and
    a subset of them, on the 61-ring humanoid in random poses (a third of its rings hidden by its limbs)."""
    from vvstrack.geometry import hidden_from_camera

    from .humanoid import humanoid_configuration, write_humanoid

    model = vt.ArticulatedModel.from_markers_file(write_humanoid(tmp_path))
    rng = np.random.default_rng(3)
    limbs = [link for link in model.surfaces.links if "arm" in link or "hand" in link]
    hidden_in_all = 0
    for _ in range(10):
        q_pin = model.pinocchio_from_configuration(humanoid_configuration(model, rng))
        points = model.core.marker_positions(q_pin)
        for links in (None, limbs):
            got = model.surfaces.hidden(model, q_pin, points, links)
            expected = hidden_from_camera(points, model.surfaces.placed(model, q_pin, links))
            assert np.array_equal(got, expected)
        hidden_in_all += int(got.sum())
    assert hidden_in_all > 0


def test_printer_surfaces_are_its_meshes(printer: vt.ArticulatedModel) -> None:
    surfaces = printer.surfaces
    assert surfaces.links == ("printer", "rack") and not surfaces.skipped
    printer_box = surfaces.of_link("printer").reshape(-1, 3)
    assert printer_box.max(axis=0)[0] == pytest.approx(0.243)  # the front face, as the markers file says


def _ring_above_drawer(printer: vt.ArticulatedModel) -> vt.ArticulatedModel:
    """A ring of our own on the printer's front face just above the drawer."""
    ring = Marker("h", "printer", np.array([0.2435, 0.0, -0.05]), np.array([1.0, 0.0, 0.0]))
    return vt.ArticulatedModel(
        printer.urdf_path, [ring], base_frame=printer.base_frame, package_paths=printer.package_paths
    )


def test_a_ring_behind_the_open_drawer_is_hidden(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    model = _ring_above_drawer(printer)
    root_to_base = np.linalg.inv(model.base_frame)
    # a camera below and in front of the printer, looking up at the ring (in the printer's link frame)
    eye, target = np.array([0.9, 0.0, -0.6]), np.array([0.24, 0.0, -0.05])
    view = View(root_to_base[:3, :3] @ eye + root_to_base[:3, 3], root_to_base[:3, :3] @ target + root_to_base[:3, 3],
                root_to_base[:3, :3] @ np.array([0.0, 0.0, 1.0]))  # fmt: skip
    q = np.concatenate([view.base_pose(), [0.0]])
    closed = marker_visibility(model, camera, q)
    assert closed.visible.all()
    q[7] = 0.2
    opened = marker_visibility(model, camera, q)
    assert opened.in_image.all() and opened.facing.all() and not opened.unhidden.any() and not opened.visible.any()


def test_the_views_file_grid_centre_is_the_demo_head_camera(printer: vt.ArticulatedModel) -> None:
    viewset = read_views(PRINTER_VIEWS, printer)
    centre = viewset.views[len(viewset.views) // 2]
    assert centre.grid == (0.75, 0.0, 0.0)
    head = oblique_view(printer)
    pose = centre.base_pose()
    assert np.linalg.norm(pose[:3] - head[:3]) < 1e-3  # the file's rounding
    relative = matrix_from_quaternion_xyzw(pose[3:7]) @ matrix_from_quaternion_xyzw(head[3:7]).T
    assert np.degrees(np.linalg.norm(rotation_vector_from_matrix(relative))) < 0.05


def _parameter_errors(model: vt.ArticulatedModel, estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Errors in the estimates file's parameters: position and rotation vector in F_c, then joints."""
    relative = matrix_from_quaternion_xyzw(estimate[3:7]) @ matrix_from_quaternion_xyzw(truth[3:7]).T
    return np.concatenate([estimate[:3] - truth[:3], rotation_vector_from_matrix(relative), estimate[7:] - truth[7:]])


@pytest.mark.parametrize("markers", [PRINTER_MARKERS, CABINET_MARKERS], ids=["printer", "cabinet"])
def test_predicted_sigmas_are_the_monte_carlo_rms(markers: Path, camera: vt.Camera, tmp_path: Path) -> None:
    model = vt.ArticulatedModel.from_markers_file(markers)
    reference = oblique_view(model) if markers == PRINTER_MARKERS else cabinet_trajectory(model, 1)[0]
    grid = default_views(model, reference).views
    views = (grid[0], grid[len(grid) // 2], grid[-1])  # three corners of the default grid: near, middle, far
    configuration = {n: 0.5 * sum(model.joint_limits[n]) if model.joint_types[n] != "continuous" else 0.3
                     for n in model.joint_names}  # fmt: skip
    if "drawer_marker_distance" in configuration:
        configuration["drawer_marker_distance"] = 0.2
    viewset = ViewSet(views, (configuration,))
    information = layout_information(model, camera, viewset, 0.5, 75.0)
    predicted = sigmas(information.per_marker.sum(axis=1))
    rng = np.random.default_rng(7)
    for r, q_true in enumerate(information.q):
        visible = information.visible[r]
        assert visible.sum() >= 5
        estimator = vt.Estimator(model, camera, pixel_sigma=0.5)
        pixels = camera.project(model.marker_positions(q_true))
        errors = []
        for _ in range(1000):
            noisy = np.where(visible[:, None], pixels + rng.normal(0.0, 0.5, pixels.shape), np.nan)
            estimator.reset(q_true)
            state = estimator.update(noisy, 0.0)
            errors.append(_parameter_errors(model, state.q, q_true))
        rms = np.sqrt(np.mean(np.square(errors), axis=0))
        ratio = rms / predicted[r]
        assert np.all((ratio > 0.9) & (ratio < 1.1)), (markers.name, r, np.round(ratio, 3))


def test_design_chooses_a_better_layout_than_the_papers(camera: vt.Camera, tmp_path: Path) -> None:
    result = run_design(PRINTER_MARKERS, camera, tmp_path, views=PRINTER_VIEWS, candidates=200, select=6)
    # the paper's layout loses the drawer rings (turned away, out of the image) in part of this range
    assert math.isinf(result.criterion)
    assert math.isfinite(result.designed_criterion)
    for name in ("design.csv", "candidates.yaml", "designed.markers.yaml", "criterion.csv", "designed.png",
                 "worst_view.png", "sigma_rx.png"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0
    # against 1000 random 6-subsets of the same candidates
    candidates = yaml.safe_load((tmp_path / "candidates.yaml").read_text())["markers"]
    spec = yaml.safe_load(PRINTER_MARKERS.read_text())
    spec["markers"] = candidates
    spec.pop("virtual_joints")
    spec["initial_guess"]["joints"] = {"rack": 0.0}
    write_markers_file(spec, PRINTER_MARKERS, tmp_path / "all.markers.yaml")
    model = vt.ArticulatedModel.from_markers_file(tmp_path / "all.markers.yaml")
    viewset = read_views(PRINTER_VIEWS, vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS))
    information = layout_information(model, camera, viewset, 0.5, 60.0)
    goal = parameter_targets(model)
    feasible = np.isfinite(sigmas(information.per_marker.sum(axis=1)))
    rng = np.random.default_rng(3)
    random = [
        worst_normalised(
            sigmas(information.per_marker[:, rng.choice(len(candidates), 6, replace=False)].sum(axis=1)), goal, feasible
        )[0]  # fmt: skip
        for _ in range(1000)
    ]
    assert np.mean(np.array(random) > result.designed_criterion) >= 0.99
    # the designed file works as it is
    designed = vt.ArticulatedModel.from_markers_file(tmp_path / "designed.markers.yaml")
    assert len(designed.markers) == 6 and "drawer_marker_distance" not in designed.joint_names
    estimator = vt.Estimator(designed, camera, pixel_sigma=0.5)
    q = designed.initial_guess.copy()
    q[:7] = viewset.views[12].base_pose()
    q[7] = 0.1
    seen = marker_visibility(designed, camera, q).visible
    pixels = camera.project(designed.marker_positions(q)) + np.random.default_rng(1).normal(0, 0.5, (6, 2))
    state = estimator.update(np.where(seen[:, None], pixels, np.nan), 0.0)
    assert state.status == "ok" and abs(state.joints["rack"] - 0.1) < 0.01


def test_design_halves_the_worst_sigma_on_the_default_grid(camera: vt.Camera, tmp_path: Path) -> None:
    result = run_design(PRINTER_MARKERS, camera, tmp_path, candidates=100, select=6)
    given, designed = result.on_common_rows
    assert designed <= 0.5 * given


def _design_table(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as stream:
        return list(csv.DictReader(stream))


def _model_with_markers(model: vt.ArticulatedModel, markers: list[Marker]) -> vt.ArticulatedModel:
    from vvstrack.markers_file import read_markers_file

    spec = read_markers_file(model.source)
    return vt.ArticulatedModel(spec.urdf, markers, base_frame=spec.base_frame, base_parent=spec.base_parent,
                               virtual_joints=spec.virtual_joints, initial_guess=spec.initial_guess,
                               package_paths=spec.package_paths, source=spec.path, locked_joints=spec.locked_joints,
                               ignored_joints=spec.ignored_joints)  # fmt: skip


def _model_covariance_by_finite_differences(
    model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray, visible: np.ndarray
) -> np.ndarray:
    """``G C G^T`` in the estimates' parameters, in numpy: A, the intrinsics' and the markers' pixel Jacobians
    all by central differences (A: position and rotation vector of F_o in F_c, then the joints)."""
    from vvstrack.rotations import matrix_from_rotation_vector, quaternion_xyzw_from_matrix

    def pixels(model: vt.ArticulatedModel, camera: vt.Camera, q: np.ndarray) -> np.ndarray:
        return camera.project(model.marker_positions(q))[visible].reshape(-1)

    def moved(delta: np.ndarray) -> np.ndarray:
        out = q.copy()
        out[:3] += delta[:3]
        rotation = matrix_from_rotation_vector(delta[3:6]) @ matrix_from_quaternion_xyzw(q[3:7])
        out[3:7] = quaternion_xyzw_from_matrix(rotation)
        out[7:] += delta[6:]
        return out

    k, h = 6 + len(model.joint_names), 1e-6
    A = np.column_stack([(pixels(model, camera, moved(h * e)) - pixels(model, camera, moved(-h * e))) / (2 * h)
                         for e in np.eye(k)])  # fmt: skip
    values = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion])
    steps = np.array([1e-3, 1e-3, 1e-3, 1e-3] + [1e-6] * len(camera.distortion))
    B = np.column_stack([(pixels(model, camera.with_intrinsics(values + d), q)
                          - pixels(model, camera.with_intrinsics(values - d), q)) / (2 * d.sum())
                         for d in np.diag(steps)])  # fmt: skip
    C = B @ np.diag(np.square(camera.std_intrinsics)) @ B.T
    for i, marker in enumerate(model.markers):
        for axis in range(3):
            shift = np.eye(3)[axis] * 1e-5
            plus, minus = list(model.markers), list(model.markers)
            plus[i] = dataclasses.replace(marker, position=marker.position + shift)
            minus[i] = dataclasses.replace(marker, position=marker.position - shift)
            column = (pixels(_model_with_markers(model, plus), camera, q)
                      - pixels(_model_with_markers(model, minus), camera, q)) / 2e-5  # fmt: skip
            C += marker.std[axis] ** 2 * np.outer(column, column)
    G = np.linalg.solve(A.T @ A, A.T)
    return G @ C @ G.T


def test_design_reports_the_model_errors_floor(tmp_path: Path) -> None:
    """Issue 26: design's sigmas with and without the model's errors (camera intrinsics, marker positions).

    (a) An exact camera and exact markers: the two agree. (b) The defaults (xtion.yaml gives no
    intrinsics_std, the printer's file no std): the total is larger, and its variance is the pixel noise's
    plus ``G C G^T`` computed here by finite differences of the projection (within 1 %)."""
    camera = vt.Camera.from_file(CAMERA_YAML)
    assert camera.uses_default_std and len(camera.distortion) == 5  # k1, k2 have a default std too
    spec = yaml.safe_load(PRINTER_MARKERS.read_text())
    spec["defaults"] = {**spec["defaults"], "position_std": 0}
    write_markers_file(spec, PRINTER_MARKERS, tmp_path / "exact.markers.yaml")
    (tmp_path / "exact").mkdir()
    exact = run_design(tmp_path / "exact.markers.yaml", dataclasses.replace(camera, intrinsics_std=0),
                       tmp_path / "exact", views=PRINTER_VIEWS)  # fmt: skip
    finite = np.isfinite(exact.deviations)
    assert finite.any() and np.array_equal(finite, np.isfinite(exact.total_deviations))
    np.testing.assert_allclose(exact.total_deviations[finite], exact.deviations[finite], rtol=1e-12)
    for row in _design_table(tmp_path / "exact" / "design.csv"):
        for name in ("x", "rx", "rack"):
            assert row[f"std_total_{name}"] == row[f"std_{name}"]

    (tmp_path / "defaults").mkdir()
    result = run_design(PRINTER_MARKERS, camera, tmp_path / "defaults", views=PRINTER_VIEWS)
    noise, total = result.deviations, result.total_deviations
    finite = np.isfinite(noise)
    assert np.array_equal(finite, np.isfinite(total)) and np.all(total[finite] > noise[finite])
    table = _design_table(tmp_path / "defaults" / "design.csv")
    assert list(table[0])[: 4 + len(noise[0])] == ["view", "rack", "drawer_marker_distance", "n_visible",
                                                    *(f"std_{n}" for n in ("x", "y", "z", "rx", "ry", "rz", "rack",
                                                                           "drawer_marker_distance"))]  # fmt: skip
    assert float(table[0]["std_total_x"]) == pytest.approx(total[0, 0], rel=1e-5)
    model = vt.ArticulatedModel.from_markers_file(PRINTER_MARKERS)
    information = layout_information(model, camera, read_views(PRINTER_VIEWS, model), 0.5, 60.0)
    rows = np.flatnonzero(finite.all(axis=1))
    for r in rows[[0, len(rows) // 2, -1]]:
        expected = np.diag(_model_covariance_by_finite_differences(model, camera, information.q[r],
                                                                   information.visible[r]))  # fmt: skip
        np.testing.assert_allclose(total[r] ** 2, noise[r] ** 2 + expected, rtol=0.01)
        np.testing.assert_allclose(total[r] ** 2 - noise[r] ** 2, expected, rtol=0.01)


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


def test_design_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["design", "--markers", str(PRINTER_MARKERS), "--camera", str(CAMERA_YAML),
            "--out", str(tmp_path)]  # fmt: skip
    views = tmp_path / "views.yaml"
    views.write_text("views:\n  - {eye: [0, 0, -0.5], target: [0, 0, -0.5], up: [0, -1, 0]}\n")
    code, err = _cli([*base, "--views", str(views)], capsys)
    assert code == 2 and "views[0]" in err and "eye is at the target" in err and err.count("\n") == 1
    candidates = tmp_path / "candidates.yaml"
    candidates.write_text("markers:\n  - {name: c0, link: lid, xyz: [0, 0, 0], normal: [1, 0, 0]}\n")
    code, err = _cli([*base, "--candidates", str(candidates), "--select", "1"], capsys)
    assert code == 2 and "markers.c0.link" in err and "'lid'" in err and err.count("\n") == 1
    code, err = _cli([*base, "--candidates", "5", "--select", "9"], capsys)
    assert code == 2 and "--select" in err and "K = 9" in err and err.count("\n") == 1


def test_the_tracker_expects_no_ring_the_drawer_hides(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """Prediction while tracking: a marker hidden by the object's own links is not expected, so a ring seen
    where it would be is not named after it."""
    from vvstrack.naming import Associator

    model = _ring_above_drawer(printer)
    root_to_base = np.linalg.inv(model.base_frame)
    eye, target = np.array([0.9, 0.0, -0.6]), np.array([0.24, 0.0, -0.05])
    view = View(root_to_base[:3, :3] @ eye + root_to_base[:3, 3], root_to_base[:3, :3] @ target + root_to_base[:3, 3],
                root_to_base[:3, :3] @ np.array([0.0, 0.0, 1.0]))  # fmt: skip
    associator = Associator(model, camera)
    closed = np.concatenate([view.base_pose(), [0.0]])
    opened = np.concatenate([view.base_pose(), [0.2]])
    at = camera.project(model.marker_positions(opened))  # where the hidden ring would be
    assert np.isfinite(associator.predict(closed)).all()
    assert np.isnan(associator.predict(opened)).all()
    assert associator.track(at, opened).names == (None,)
    assert associator.track(camera.project(model.marker_positions(closed)), closed).names == ("h",)


def test_unknown_shapes_hide_nothing_and_are_named(tmp_path: Path) -> None:
    text = (Path(PRINTER_MARKERS).parent / "mc_int_obj_description/urdf/printer.urdf").read_text()
    text = text.replace(
        '<mesh filename="package://mc_int_obj_description/meshes/printer/rack.stl" />',
        '<capsule radius="0.1" length="0.2"/>',
    )
    folder = tmp_path / "mc_int_obj_description" / "urdf"
    folder.mkdir(parents=True)
    (folder / "printer.urdf").write_text(text)
    (tmp_path / "printer.markers.yaml").write_text(Path(PRINTER_MARKERS).read_text())
    import shutil

    shutil.copytree(
        Path(PRINTER_MARKERS).parent / "mc_int_obj_description/meshes", tmp_path / "mc_int_obj_description/meshes"
    )
    model = vt.ArticulatedModel.from_markers_file(tmp_path / "printer.markers.yaml")
    assert model.surfaces.links == ("printer",)
    assert len(model.surfaces.skipped) == 1 and "<capsule>" in model.surfaces.skipped[0]
