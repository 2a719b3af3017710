"""The compiled core against independent references: Pinocchio, OpenCV and the Python solver it replaced.

Random kinematic trees (every joint type the package supports, fixed joints merged, unaligned axes) are
written as URDF and read by Pinocchio; the core's marker pixels and articulation matrix must equal
Pinocchio's Jacobians chained with OpenCV's projection Jacobian, its ``integrate`` Pinocchio's, and its
Levenberg-Marquardt solve and covariance the reference of :mod:`tests.reference` to 1e-9.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.estimate import CauchyLoss, HuberLoss, SquaredLoss, TukeyLoss, covariance_from_jacobian
from vvstrack.estimate.problem import Problem, compute_reprojection
from vvstrack.estimate.solve import CORE_STATUSES, solve_least_squares

from . import reference
from .test_model import random_configuration
from .test_problem import CAMERAS


def random_tree_urdf(seed: int, n_joints: int) -> str:
    """A URDF with ``n_joints`` joints of random type, parent, origin and axis (some aligned, some not)."""
    rng = np.random.default_rng(seed)
    links = ["base"]
    joints = []
    for k in range(n_joints):
        kind = rng.choice(["revolute", "prismatic", "continuous", "fixed"])
        parent = links[int(rng.integers(len(links)))]
        child = f"l{k}"
        xyz = rng.uniform(-0.2, 0.2, 3)
        rpy = rng.uniform(-np.pi, np.pi, 3)
        axis = np.eye(3)[int(rng.integers(3))] if rng.random() < 0.5 else rng.normal(size=3)
        axis = axis / np.linalg.norm(axis)
        limit = ""
        if kind in ("revolute", "prismatic"):
            lower = -rng.uniform(0.1, 1.5)
            limit = f'<limit lower="{lower}" upper="{rng.uniform(0.1, 1.5)}" effort="1" velocity="1"/>'
        joints.append(
            f'<joint name="j{k}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(map(str, xyz))}" rpy="{" ".join(map(str, rpy))}"/>'
            f'<axis xyz="{" ".join(map(str, axis))}"/>{limit}</joint>'
        )
        links.append(child)
    body = "".join(f'<link name="{name}"/>' for name in links) + "".join(joints)
    return f'<?xml version="1.0"?><robot name="tree">{body}</robot>'


def random_tree(tmp_path: Path, seed: int, n_joints: int) -> vt.ArticulatedModel:
    rng = np.random.default_rng(seed + 1)
    urdf = tmp_path / f"tree{seed}.urdf"
    urdf.write_text(random_tree_urdf(seed, n_joints))
    links = ["base", *(f"l{k}" for k in range(n_joints))]
    markers = [
        vt.Marker(f"m{i}", link, rng.uniform(-0.1, 0.1, 3), np.array([0.0, 0.0, 1.0]))
        for i, link in enumerate(links + links[1:])
    ]
    return vt.ArticulatedModel(urdf, markers)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), n_joints=st.integers(1, 7))
def test_marker_loci_equal_pinocchio_at_every_sample(tmp_path: Path, seed: int, n_joints: int) -> None:
    """The core's loci (only the sampled markers' chains recomputed per sample) are Pinocchio's positions."""
    model = random_tree(tmp_path, seed, n_joints)
    assume(model.joint_names)  # fixed joints only: nothing to sample
    rng = np.random.default_rng(seed)
    q = random_configuration(model, rng)
    joints = rng.choice(len(model.joint_names), size=int(rng.integers(1, len(model.joint_names) + 1)), replace=False)
    columns = [7 + int(k) for k in joints]
    samples = np.array([random_configuration(model, rng)[columns] for _ in range(5)])
    markers = rng.choice(len(model.markers), size=int(rng.integers(1, len(model.markers) + 1)), replace=False)
    positions, normals = model.marker_loci(model.pinocchio_from_configuration(q), columns, samples, markers)
    for s, sample in enumerate(samples):
        at = q.copy()
        at[columns] = sample
        at_pin = model.pinocchio_from_configuration(at)
        expected = model._jacobians_pin(at_pin)[0][markers]
        np.testing.assert_allclose(positions[s], expected, atol=1e-12)
        np.testing.assert_allclose(normals[s], model.marker_poses(at_pin, list(markers))[1], atol=1e-12)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), n_joints=st.integers(0, 7), camera_name=st.sampled_from(sorted(CAMERAS)))
def test_reprojection_equals_pinocchio_and_opencv(tmp_path: Path, seed: int, n_joints: int, camera_name: str) -> None:
    model = random_tree(tmp_path, seed, n_joints)
    camera = CAMERAS[camera_name]
    rng = np.random.default_rng(seed)
    for _ in range(3):
        q = random_configuration(model, rng)
        q[:3] = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 3.0)  # every marker in front
        q_pin = model.pinocchio_from_configuration(q)
        core = compute_reprojection(model, camera, q_pin)
        expected = reference.reprojection(model, camera, q_pin)
        assert np.abs(core.pixels - expected.pixels).max() < 1e-9
        assert np.abs(core.depths - expected.depths).max() < 1e-12
        assert np.abs(core.A - expected.A).max() <= 1e-9 * max(1.0, np.abs(expected.A).max())
        v = rng.normal(0.0, 0.5, model.nv)
        assert np.abs(model.core.integrate(q_pin, v) - pin.integrate(model.model, q_pin, v)).max() < 1e-12


LOSSES = {
    "least squares": None,
    "squared": SquaredLoss(),
    "huber": HuberLoss(),
    "cauchy": CauchyLoss(),
    "tukey": TukeyLoss(),
}


def random_view(
    model: vt.ArticulatedModel, camera: vt.Camera, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A random configuration about 1 m ahead, and its markers' pixels (the reference's) with 0.5 px noise."""
    q_true = random_configuration(model, rng)
    q_true[:3] = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.8, 1.2))
    measured = reference.reprojection(model, camera, model.pinocchio_from_configuration(q_true)).pixels
    return q_true, measured + rng.normal(0.0, 0.5, measured.shape)


def offset_start(model: vt.ArticulatedModel, q_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A start about 0.03 (tangent units) from ``q_true``, clipped to the limits, in Pinocchio's layout."""
    start = model.pinocchio_from_configuration(model.integrate(q_true, rng.normal(0.0, 0.03, model.nv)))
    model.clip_pinocchio(start)
    return start


@pytest.mark.parametrize("loss_name", sorted(LOSSES))
@pytest.mark.parametrize("model_name", ["printer", "cabinet"])
def test_solver_agrees_with_the_python_reference(
    model_name: str, loss_name: str, request: pytest.FixtureRequest
) -> None:
    """Random problems (noise, an outlier, unseen markers, locked joints, starts beyond limits): same end."""
    model = request.getfixturevalue(model_name)
    loss = LOSSES[loss_name]
    rng = np.random.default_rng(sorted(LOSSES).index(loss_name))
    for trial in range(25):
        camera = CAMERAS[sorted(CAMERAS)[trial % len(CAMERAS)]]
        q_true, measured = random_view(model, camera, rng)
        if trial % 3 == 0:
            measured[int(rng.integers(len(measured)))] += rng.normal(0.0, 30.0, 2)  # a gross error
        visible = np.ones(len(model.markers), dtype=bool)
        visible[rng.choice(len(visible), size=int(rng.integers(0, 3)), replace=False)] = False
        measured[~visible] = np.nan
        active = model.marker_support[visible].any(axis=0)
        if trial % 4 == 1:
            active[6 + int(rng.integers(model.nv - 6))] = False  # a locked joint
        problem = Problem(measured, visible, active)
        start = offset_start(model, q_true, rng)
        options = dict(loss=loss, noise_px=0.5, max_iterations=int(rng.integers(3, 40)), tolerance_px=1e-3)
        ours = solve_least_squares(model, camera, problem, start, **options)  # type: ignore[arg-type]
        theirs = reference.solve(
            model,
            lambda q, camera=camera: reference.reprojection(model, camera, q),
            problem,
            reference.reprojection(model, camera, start),
            **options,  # type: ignore[arg-type]
        )
        assert (ours.status, ours.iterations) == (theirs.status, theirs.iterations), trial
        assert np.abs(pin.difference(model.model, ours.reprojection.q_pin, theirs.reprojection.q_pin)).max() < 1e-9
        assert abs(ours.cost - theirs.cost) <= 1e-9 * max(1.0, theirs.cost)
        assert np.abs(ours.weights - theirs.weights).max(initial=0.0) < 1e-9
        assert np.abs(ours.norms - theirs.norms).max(initial=0.0) < 1e-9


@pytest.mark.parametrize("model_name", ["printer", "cabinet"])
def test_a_whole_frame_fit_equals_the_reference(model_name: str, request: pytest.FixtureRequest) -> None:
    """``Solver.fit`` (one call per frame): the reference solve, the LAPACK covariance, residuals, counts, step."""
    from vvstrack.estimate.problem import Summary, core_solver, frame_settings

    model = request.getfixturevalue(model_name)
    rng = np.random.default_rng(11)
    nq, nv, p = model.model.nq, model.nv, len(model.markers)
    diameters = np.array([m.outer_diameter for m in model.markers])
    for trial in range(30):
        camera = CAMERAS[sorted(CAMERAS)[trial % len(CAMERAS)]]
        q_true, measured = random_view(model, camera, rng)
        unseen = rng.choice(p, size=int(rng.integers(0, 3)), replace=False)
        measured[unseen] = np.nan
        if trial % 5 == 2 and p - len(unseen) > 3:  # a half-measured row counts as not seen
            seen = np.setdiff1d(np.arange(p), unseen)
            measured[seen[0], 1] = np.inf
        visible = np.isfinite(measured).all(axis=1)
        estimated = np.ones(nv, dtype=bool)
        if trial % 4 == 1:
            estimated[6 + int(rng.integers(nv - 6))] = False  # a locked joint
        active = model.marker_support[visible].any(axis=0) & estimated
        start = offset_start(model, q_true, rng)
        block = np.empty(nq + nv + Summary.size(nv, p))
        constants = frame_settings(estimated, diameters, max_iterations=20, tolerance_px=1e-3, min_depth=0.01)
        fitted = core_solver(model, camera).fit(start, measured, constants, 0.5, block)
        cost, iterations, status, worst, n_visible, n_active, dof = fitted[:7]
        problem = Problem(np.where(visible[:, None], measured, np.nan), visible, active)
        theirs = reference.solve(
            model,
            lambda q, camera=camera: reference.reprojection(model, camera, q),
            problem,
            reference.reprojection(model, camera, start),
            noise_px=0.5,
            max_iterations=20,
            tolerance_px=1e-3,
        )
        q_pin, step = block[:nq], block[nq : nq + nv]
        summary = Summary.from_core(block, nq + nv, nv, p, fitted[7:])
        assert (n_visible, n_active, dof) == (visible.sum(), active.sum(), 2 * visible.sum() - active.sum())
        assert (iterations, CORE_STATUSES[status]) == (theirs.iterations, theirs.status)
        assert np.abs(pin.difference(model.model, q_pin, theirs.reprojection.q_pin)).max() < 1e-9
        assert abs(cost - theirs.cost) <= 1e-9 * max(1.0, theirs.cost)
        assert worst == pytest.approx(theirs.norms.max(), abs=1e-9)
        np.testing.assert_allclose(step, pin.difference(model.model, start, q_pin), atol=1e-9)
        at = reference.reprojection(model, camera, q_pin)
        expected, full_rank = reference.covariance(problem.jacobian(at), active, 0.5)
        unobserved = estimated & ~active
        expected[unobserved, unobserved] = np.inf
        assert summary.full_rank == full_rank
        finite = np.isfinite(expected)
        assert np.array_equal(np.isfinite(summary.covariance), finite)
        noise_part = summary.covariance - summary.model_covariance  # the model's part: tests/test_uncertainty.py
        assert np.abs(noise_part[finite] - expected[finite]).max() <= 1e-9 * np.abs(expected[finite]).max()
        residuals = np.where(np.isfinite(measured).all(axis=1)[:, None], at.pixels - measured, np.nan)
        np.testing.assert_allclose(summary.residuals, residuals, atol=1e-7)
        assert summary.max_ring_px == pytest.approx((camera.fx * diameters / at.depths)[visible].max(), rel=1e-9)
        A = problem.jacobian(at)  # on the active columns; Baarda's redundancy numbers: 1 - the hat matrix's diagonal
        redundancy = 1.0 - np.einsum("ij,jk,ik->i", A, np.linalg.pinv(A.T @ A, hermitian=True), A)
        checks = np.full(nv, np.inf)
        checks[active] = (np.maximum(redundancy, 0.0)[:, None] * (A != 0.0)).sum(axis=0)
        np.testing.assert_allclose(summary.checks, checks, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.sampled_from([1e-6, 0.1, 1.0, 3.0]))
def test_difference_equals_pinocchio(seed: int, scale: float, tmp_path_factory: pytest.TempPathFactory) -> None:
    """The core's ``difference`` (the fit's step, the estimator's velocity) is Pinocchio's, and undoes ``integrate``."""
    model = random_tree(tmp_path_factory.mktemp("difference"), seed % 7, 4)
    rng = np.random.default_rng(seed)
    q0 = model.pinocchio_from_configuration(random_configuration(model, rng))
    v = rng.normal(0.0, scale, model.nv)
    v[3:6] = np.clip(v[3:6], -1.0, 1.0)  # rotations below pi: the logarithm's principal branch
    q1 = pin.integrate(model.model, q0, v)
    ours = model.core.difference(q0, q1)
    np.testing.assert_allclose(ours, pin.difference(model.model, q0, q1), atol=1e-9)
    np.testing.assert_allclose(model.core.integrate(q0, ours), q1, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), rank_loss=st.integers(0, 2), n_active=st.integers(1, 9))
def test_covariance_equals_lapack(seed: int, rank_loss: int, n_active: int) -> None:
    rng = np.random.default_rng(seed)
    nv = 9
    active = np.zeros(nv, dtype=bool)
    active[rng.choice(nv, size=n_active, replace=False)] = True
    A = rng.normal(0.0, 300.0, (2 * 6, n_active))
    for k in range(min(rank_loss, n_active - 1)):
        A[:, k] = A[:, k + 1] * 2.0  # a repeated column: singular information
    ours, full_rank = covariance_from_jacobian(A, active, 0.7)
    theirs, expected_full_rank = reference.covariance(A, active, 0.7)
    assert full_rank == expected_full_rank
    assert np.abs(ours - theirs).max() <= 1e-9 * np.abs(theirs).max()
    assert np.all(ours[~active] == 0.0) and np.all(ours[:, ~active] == 0.0)


def test_covariance_of_a_degenerate_matrix_is_infinite() -> None:
    A = np.full((4, 2), np.inf)
    covariance, full_rank = covariance_from_jacobian(A, np.array([True, False, True]), 1.0)
    assert not full_rank
    assert np.all(np.isinf(np.diag(covariance)[[0, 2]])) and covariance[1, 1] == 0.0


def test_core_rejects_inconsistent_sizes(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    from vvstrack.estimate.problem import core_solver

    with pytest.raises(ValueError, match="wrong size"):
        core_solver(printer, camera).reproject(np.zeros(3))


def ring_scene(camera: vt.Camera, rng: np.random.Generator, kind: str) -> np.ndarray:
    """Six rings 20-80 px across tilted up to 60 degrees; blurred by motion, or cut by the image border."""
    from vvstrack.sim.synthetic import facing_ring, motion_blur, render_rings

    rings = []
    for i in range(6):
        diameter_px = rng.uniform(20.0, 80.0)
        u = 100 + (i % 3) * 220 + rng.uniform(-20, 20)
        v = 120 + (i // 3) * 240 + rng.uniform(-20, 20)
        if kind == "border" and i < 2:
            u = rng.uniform(-5.0, 15.0) if i == 0 else 640 - rng.uniform(-5.0, 15.0)
        depth = camera.fx * 0.04 / diameter_px
        rings.append(facing_ring(camera, u, v, depth, rng.uniform(0.0, 60.0), rng.uniform(0, 360)))
    image = render_rings(camera, rings, blur_px=0.7, noise=2.0, rng=rng)
    if kind == "blurred":
        image = motion_blur(image, rng.uniform(4.0, 12.0), rng.uniform(0, np.pi))
    return image


@pytest.mark.parametrize("kind", ["sharp", "blurred", "border", "distorted"])
def test_ring_measurement_agrees_with_the_numpy_reference(kind: str) -> None:
    """Candidates from the detector's segmentation, measured by the core and by the numpy reference."""
    from vvstrack.detect import RingDetector

    camera = CAMERAS["pinhole"]
    if kind == "distorted":
        camera = vt.Camera(570.3422, 570.3422, 319.5, 239.5, 640, 480, "plumb_bob", (-0.3, 0.1, 0.001, -0.001, 0.0))
    detector = RingDetector(0.4, camera=camera, outer_diameter=0.04)
    rng = np.random.default_rng(["sharp", "blurred", "border", "distorted"].index(kind))
    compared = accepted = 0
    for _ in range(4):
        image = ring_scene(CAMERAS["pinhole"], rng, kind)
        centres, outer, inner = detector._candidates(image, 128.0, 1.0, np.zeros(2))
        if not len(centres):
            continue
        conics = np.concatenate((outer, inner))
        for passes, radii in ((2, None), (1, None)):
            found, ok = detector._measure(image, centres, conics, passes=passes, radii=radii)
            expected = reference.measure(detector, image, centres, conics, passes, radii)
            e_centres, e_outer, e_inner, e_quality, e_thresholds, e_blur, e_radii, e_ok = expected[:8]
            assert np.array_equal(ok, e_ok)
            np.testing.assert_allclose(found.centres, e_centres, atol=1e-6, rtol=0)
            for ours, theirs in ((found.outer, e_outer), (found.inner, e_inner)):
                scale = np.abs(theirs).max(axis=(1, 2), keepdims=True)
                np.testing.assert_allclose(ours / scale, theirs / scale, atol=1e-9, rtol=0)
            np.testing.assert_allclose(found.quality, e_quality, atol=1e-9, rtol=0)
            np.testing.assert_allclose(found.thresholds, e_thresholds, atol=1e-9, rtol=0)
            np.testing.assert_allclose(found.blur_px, e_blur, atol=1e-9, rtol=0)
            np.testing.assert_allclose(found.edge_radii, e_radii, atol=1e-6, rtol=0)
            compared += len(ok)
            accepted += int(ok.sum())
        # tracking: the measured edges handed back as the next frame's first guesses
        radii = np.concatenate((found.edge_radii[:, 0], found.edge_radii[:, 1]))
        guesses = np.concatenate((found.outer, found.inner))
        again, ok = detector._measure(image, found.centres, guesses, 2, radii)
        expected = reference.measure(detector, image, found.centres, guesses, 2, radii)
        np.testing.assert_allclose(again.centres, expected[0], atol=1e-6, rtol=0)
        assert np.array_equal(ok, expected[7])
    assert compared >= 20 and accepted >= 10, (compared, accepted)


@pytest.mark.parametrize("kind", ["sharp", "blurred", "border"])
def test_contour_candidates_and_moments_agree_with_opencv_and_the_reference(kind: str) -> None:
    """The core's polygon moments equal cv2.moments; its candidates (tests and conics) the numpy reference's."""
    import cv2

    from vvstrack import _core
    from vvstrack.detect import RingDetector

    detector = RingDetector(0.4)
    rng = np.random.default_rng(10 + ["sharp", "blurred", "border"].index(kind))
    compared = 0
    for _ in range(3):
        image = ring_scene(CAMERAS["pinhole"], rng, kind)
        level = cv2.pyrDown(image)
        for threshold, picture, scale in ((128.0, image, 1.0), (100.0, level, 2.0), (170.0, level, 2.0)):
            _, binary = cv2.threshold(picture, threshold, 255, cv2.THRESH_BINARY_INV)
            contours, _ = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
            for contour in contours[:40]:
                ours = _core.polygon_moments(contour)
                theirs = cv2.moments(contour)
                expected = [theirs[key] for key in ("m00", "m10", "m01", "mu20", "mu11", "mu02")]
                np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-9)
            offset = np.array([3.0, -2.0])
            centres, outer, inner = detector._candidates(picture, threshold, scale, offset)
            e_centres, e_outer, e_inner = reference.candidates(detector, picture, threshold, scale, offset)
            assert centres.shape == e_centres.shape
            np.testing.assert_allclose(centres, e_centres, atol=1e-9, rtol=0)
            np.testing.assert_allclose(outer, e_outer, atol=1e-12, rtol=1e-9)
            np.testing.assert_allclose(inner, e_inner, atol=1e-12, rtol=1e-9)
            compared += len(centres)
    assert compared >= 30
