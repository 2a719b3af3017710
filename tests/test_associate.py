"""Naming identical rings: prediction gating while tracking, start-up search with no initial guess."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vvstrack as vt
from vvstrack.detect import Detections
from vvstrack.estimate import kabsch_batch
from vvstrack.naming import Associator
from vvstrack.sim.synthetic import ring_detections

from .conftest import random_oblique_view


def shuffled_detections(
    model: vt.ArticulatedModel,
    camera: vt.Camera,
    q: np.ndarray,
    rng: np.random.Generator,
    keep: list[int] | None = None,
) -> tuple[Detections, tuple[str, ...]]:
    positions = model.marker_positions(q)
    normals = model.marker_normals(q)
    rows = np.array(keep if keep is not None else range(len(positions)))
    rows = rows[rng.permutation(len(rows))]
    detections = ring_detections(camera, positions[rows], normals[rows], edge_noise_px=0.05, rng=rng)
    return detections, tuple(model.marker_names[i] for i in rows)


def seen_view(model: vt.ArticulatedModel, camera: vt.Camera, rng: np.random.Generator) -> np.ndarray:
    """A random oblique view (``random_oblique_view``) in which the object's own links hide none of its rings.

    The naming does not name a ring the camera cannot see (``vvstrack.naming.rules.unseen_markers``); these tests
    put every ring in the image, so their views must be ones where every ring can be seen.
    """
    from vvstrack.geometry import marker_visibility

    while True:
        q = random_oblique_view(model, rng)
        if marker_visibility(model, camera, q, max_view_angle_deg=85.0).visible.all():
            return q


@pytest.mark.slow
def test_naming_with_no_initial_guess_over_1000_random_views(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """All six rings visible, in random order: right in >= 99.5 % of views, never wrong and 'found'.

    The views are those where the printer's own geometry hides none of the six (the open drawer hides
    the rings above it from below): a ring the camera cannot see is not named (``unseen_markers``).
    """
    associator = Associator(printer, camera)
    rng = np.random.default_rng(11)
    right = wrong_but_flagged = 0
    for _ in range(1000):
        q = seen_view(printer, camera, rng)
        detections, truth = shuffled_detections(printer, camera, q, rng)
        association = associator.search(detections)
        if association.names == truth and association.status == "ok":
            right += 1
            assert abs(association.q[7] - q[7]) < 0.01  # and its solution is the configuration
        else:
            assert association.status != "ok", (association.names, truth)
            wrong_but_flagged += 1
    print(f"naming: {right} / 1000 right, {wrong_but_flagged} flagged ambiguous or none")
    assert right >= 995


def test_base_markers_alone_are_ambiguous(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """The four base rings form a rectangle: turned by 180 degrees it fits as well, so no guess."""
    rng = np.random.default_rng(2)
    q = seen_view(printer, camera, rng)
    detections, _ = shuffled_detections(printer, camera, q, rng, keep=[0, 1, 2, 3])
    association = Associator(printer, camera).search(detections)
    assert association.status == "ambiguous"
    assert association.runner_up_chi2 < 25


def test_distractor_rings_are_left_unnamed(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    rng = np.random.default_rng(3)
    associator = Associator(printer, camera)
    for _ in range(20):
        q = seen_view(printer, camera, rng)
        positions = printer.marker_positions(q)
        normals = printer.marker_normals(q)
        extra = positions[:2] + np.array([[0.05, -0.12, 0.02], [-0.2, 0.1, 0.05]])  # two stray rings
        rows = rng.permutation(8)
        detections = ring_detections(
            camera, np.vstack((positions, extra))[rows], np.vstack((normals, normals[:2]))[rows], rng=rng
        )
        association = associator.search(detections)
        truth = tuple(printer.marker_names[i] if i < 6 else None for i in rows)
        assert association.status == "ok"
        assert association.names == truth


def test_naming_from_centres_alone_uses_pnp(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """Detections without 3D (e.g. from a CSV): PnP hypotheses instead of rigid fits.

    In 2D alone the printer seen from behind, its rings mirrored, fits as well; rings face the camera,
    which rules it out.
    """
    rng = np.random.default_rng(4)
    associator = Associator(printer, camera, budget_s=1.0)  # a PnP search takes 10-30 ms: the default 50 ms is
    for _ in range(20):  # the load's to spend on a shared machine, and what is tested here is the naming
        q = seen_view(printer, camera, rng)
        full, truth = shuffled_detections(printer, camera, q, rng)
        bare = Detections(full.centres, full.outer, full.inner, full.quality, full.thresholds)
        assert not bare.has_3d
        association = associator.search(bare)
        assert association.status == "ok"
        assert association.names == truth


def test_tracking_assignment_follows_the_prediction(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    rng = np.random.default_rng(5)
    associator = Associator(printer, camera)
    q = seen_view(printer, camera, rng)
    moved = q.copy()
    moved[0] += 0.004  # 3 px between frames
    pixels = camera.project(printer.marker_positions(moved))
    order = rng.permutation(6)
    centres = np.vstack((pixels[order], [[5.0, 5.0]]))  # and a stray detection far from any marker
    names = associator.track(centres, q).names
    assert names == tuple(printer.marker_names[i] for i in order) + (None,)


def test_kabsch_batch_recovers_rigid_transforms() -> None:
    rng = np.random.default_rng(6)
    points = rng.normal(size=(50, 5, 3))
    R = np.array([pin.exp3(rng.normal(size=3)) for _ in range(50)])
    t = rng.normal(size=(50, 3))
    moved = np.einsum("nij,nmj->nmi", R, points) + t[:, None]
    R_fit, t_fit, rms = kabsch_batch(points, moved)
    np.testing.assert_allclose(R_fit, R, atol=1e-9)
    np.testing.assert_allclose(t_fit, t, atol=1e-9)
    assert rms.max() < 1e-9


def test_bad_noise_is_refused(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    with pytest.raises(vt.InputError, match="pixel_sigma"):
        Associator(printer, camera, pixel_sigma=0.0)


def clutter_rings(camera: vt.Camera, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` rings at random places in view, 0.4-1.5 m away, roughly facing the camera: (centres, normals)."""
    centres, normals = [], []
    for _ in range(count):
        ray = np.linalg.inv(camera.matrix) @ [rng.uniform(20, 620), rng.uniform(20, 460), 1.0]
        centre = ray * rng.uniform(0.4, 1.5)
        normal = -centre / np.linalg.norm(centre) + rng.normal(0, 0.3, 3)
        centres.append(centre)
        normals.append(normal / np.linalg.norm(normal))
    return np.array(centres).reshape(-1, 3), np.array(normals).reshape(-1, 3)


@pytest.mark.slow
def test_start_up_search_in_clutter_is_bounded_and_right(printer: vt.ArticulatedModel, camera: vt.Camera) -> None:
    """40 stray rings and the printer's six in one frame: named right within the default budget (CPU time)."""
    import time

    associator = Associator(printer, camera)
    rng = np.random.default_rng(5)
    for count in (0, 10, 20, 40):
        times, right, lost = [], 0, 0
        for _ in range(20):
            q = seen_view(printer, camera, rng)
            stray_centres, stray_normals = clutter_rings(camera, count, rng)
            centres = np.vstack((printer.marker_positions(q), stray_centres))
            normals = np.vstack((printer.marker_normals(q), stray_normals))
            order = rng.permutation(len(centres))
            detections = ring_detections(camera, centres[order], normals[order], rng=rng)
            truth = tuple(printer.marker_names[i] if i < 6 else None for i in order)
            start = time.thread_time()
            association = associator.search(detections)
            times.append(time.thread_time() - start)
            if association.status == "ok":
                wrong = [(got, true) for got, true in zip(association.names, truth) if got is not None and got != true]
                assert not wrong  # never a wrong name (a name may be withheld when a stray ring competes for it)
                right += association.names == truth
            else:
                assert association.status == "lost" and not association.complete  # only the budget stops it
                lost += 1
        print(f"{count} stray rings + 6: median {1e3 * np.median(times):.1f} ms, worst {1e3 * max(times):.1f} ms "
              f"(budget {1e3 * associator.budget_s:.0f} ms); {right} named right, {lost} out of budget")  # fmt: skip
        # the budget is checked between hypotheses: a search ends within it plus the hypothesis under way
        assert np.median(times) < associator.budget_s and max(times) < 2 * associator.budget_s
        assert right >= 17


def test_the_reach_bound_equals_the_groups_and_prunes_only_what_they_would(tmp_path) -> None:  # noqa: ANN001
    """The search's pruning bound (cheap sphere counts, tightened group by group) against every group's loci."""
    from vvstrack.naming.base_namings import base_namings
    from vvstrack.naming.base_poses import base_hypotheses, q_pin_at
    from vvstrack.naming.records import Budget, Rings
    from vvstrack.naming.search import group_reach, reachable
    from vvstrack.sim.synthetic import measure_rings

    from .humanoid import boxman_configuration, write_boxman

    model = vt.ArticulatedModel.from_markers_file(write_boxman(tmp_path))
    camera = vt.Camera(900.0, 900.0, 639.5, 359.5, 1280, 720)
    associator = Associator(model, camera)
    rng = np.random.default_rng(4)
    checked = pruned = 0
    for _ in range(2):
        q = boxman_configuration(model, rng)
        detections, _ = measure_rings(model, camera, q, rng)
        rings = Rings.of(detections)
        R, t = base_hypotheses(associator, detections, Budget(10**6, 1e6))
        for base_rows, pose in list(base_namings(associator, rings, R, t).items())[:40]:
            q_pin = q_pin_at(associator, R[pose], t[pose])
            q_user = model.configuration_from_pinocchio(q_pin)
            exact = sum(r >= 0 for r in base_rows) + sum(
                group_reach(associator, rings, base_rows, q_user, group) for group in associator._groups
            )
            assert reachable(associator, rings, base_rows, q_pin) == exact
            for enough in (exact - 3, exact, exact + 1, exact + 6):
                bound = reachable(associator, rings, base_rows, q_pin, enough=enough)
                assert (bound < enough) == (exact < enough) and bound >= exact
                pruned += bound < enough
            checked += 1
    assert checked >= 40 and pruned > 0


def test_a_link_that_came_back_is_grown_from_the_estimate_and_a_lone_ring_is_not_guessed() -> None:
    """Associator.extend names the rings of a link none of whose rings was named (its joint moved while
    they were hidden), from the tracked naming, and leaves a ring that any name would fit unnamed."""
    from vvstrack.data import load_arm
    from vvstrack.geometry import View
    from vvstrack.sim.synthetic import measure_rings

    model, camera = load_arm()
    associator = Associator(model, camera)
    rng = np.random.default_rng(8)
    grown = 0
    for _ in range(6):
        q = model.initial_guess.copy()
        q[:7] = View(np.array([1.6, 0.45, 0.75]), np.array([0.0, 0.0, 0.55]), np.array([0.0, 0.0, 1.0])).base_pose()
        q[7:] = (rng.uniform(-0.6, 0.6), rng.uniform(0.0, 0.5), rng.uniform(-0.2, 0.8), rng.uniform(-0.5, 0.5))
        detections, truth = measure_rings(model, camera, q, rng)
        later = {n for n in truth if n[0] in "fh"}  # the forearm and hand: hidden, then back elsewhere
        if not any(n.startswith("f") for n in later):
            continue
        names = tuple(None if n in later else n for n in truth)
        estimate = q.copy()
        estimate[7 + model.joint_names.index("elbow")] += 0.35  # where the forearm was when last seen
        estimate[7 + model.joint_names.index("wrist")] -= 0.3
        extended = associator.extend(detections, names, estimate)
        if extended is not None:  # None: the link's assignments fit alike, nothing is guessed
            assert extended.status == "ok"
            for name, right in zip(extended.names, truth):
                assert name is None or name == right  # never a wrong name
            assert sum(n is not None for n in extended.names) > sum(n is not None for n in names)
            grown += 1
        # the hand's ring alone, the forearm out of view: elbow and wrist both unobserved, any name fits
        keep = [k for k, n in enumerate(truth) if not n.startswith("f")]
        hand = [k for k in keep if truth[k].startswith("h")][:1]
        rest = [k for k in keep if not truth[k].startswith("h")]
        lone = detections.subset(rest + hand)
        names = tuple(truth[k] for k in rest) + (None,) * len(hand)
        if hand:
            assert associator.extend(lone, names, estimate) is None
    assert grown >= 3


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.0, 89.0),
    st.floats(0.0, 80.0),
    st.floats(0.0, 2 * np.pi),
    st.floats(0.0, 2 * np.pi),
    st.floats(1.0, 30.0),
)
def test_rings_are_turned_alike_within_the_angle_or_both_face_on(
    tilt: float, turn: float, azimuth: float, towards: float, tolerance: float
) -> None:
    """A ring's normal agrees with its marker's within the tolerance, either circle-pose solution, or when
    both face the camera within 15 degrees; the angles are built independently of the test's arithmetic."""
    from vvstrack.naming.sight import FRONTAL_DEG, turned_alike

    sight = np.array([0.0, 0.0, 1.0])

    def towards_camera(tilt_deg: float, around: float) -> np.ndarray:  # a normal tilt_deg off -sight
        t = np.radians(tilt_deg)
        return np.array([np.sin(t) * np.cos(around), np.sin(t) * np.sin(around), -np.cos(t)])

    marker = towards_camera(tilt, azimuth)
    axis = np.cross(marker, towards_camera(tilt + 45.0, towards))  # any direction off the marker's normal
    axis /= np.linalg.norm(axis)
    ring = pin.exp3(np.radians(turn) * axis) @ marker
    other = towards_camera(tilt, azimuth + np.pi)  # the other solution: no help unless it is the marker's
    angle = min(
        np.degrees(np.arccos(np.clip(abs(ring @ marker), 0.0, 1.0))),
        np.degrees(np.arccos(np.clip(abs(other @ marker), 0.0, 1.0))),
    )
    face_on = max(tilt, min(np.degrees(np.arccos(np.clip(-v @ sight, -1.0, 1.0))) for v in (ring, other)))
    if abs(angle - tolerance) < 1e-4 or abs(face_on - FRONTAL_DEG) < 1e-4:
        return  # not asserted at the boundaries themselves (rounding)
    expected = angle <= tolerance or face_on <= FRONTAL_DEG
    cosine = float(np.cos(np.radians(tolerance)))
    assert bool(turned_alike(np.array([ring, other]), marker, sight, cosine)) == expected


def test_a_long_chains_loci_are_bounded_samples_and_its_sphere_holds_them(tmp_path) -> None:  # noqa: ANN001
    """A 13-joint chain: its loci are at most ``MOST_SAMPLES`` samples (the product of four samples per joint
    would be 4^13 rows, 24 GB), within the joints' limits, and the sphere bounding its markers holds them at
    any values of its joints, not only at the samples."""
    from vvstrack.naming import loci

    from .deep_chain import CAMERA, write_deep_chain

    model = vt.ArticulatedModel.from_markers_file(write_deep_chain(tmp_path))
    associator = Associator(model, CAMERA)
    assert "_groups" not in associator.__dict__  # built on the first search only
    deepest = max(associator._groups, key=lambda group: len(group.chain))
    assert len(deepest.chain) == 13 and len(deepest.samples) == loci.MOST_SAMPLES
    limits = np.array([model.joint_limits[name] for name in deepest.chain])
    assert np.all((deepest.samples >= limits[:, 0]) & (deepest.samples <= limits[:, 1]))
    rng = np.random.default_rng(0)
    at_origin = model.at_base_origin()
    values = rng.uniform(limits[:, 0], limits[:, 1], (5000, len(deepest.chain)))
    values[:64] = limits[:, rng.integers(0, 2, (64, len(deepest.chain)))].diagonal(axis1=0, axis2=2)  # corners
    points = loci.marker_loci(associator, at_origin, deepest.columns, values, deepest.markers)[0].reshape(-1, 3)
    assert np.linalg.norm(points - deepest.centre, axis=1).max() <= deepest.radius + 1e-9
    # a short chain keeps its full grid: the product of its axes, as before
    shortest = min(associator._groups, key=lambda group: len(group.chain))
    assert len(shortest.samples) == 6**3


@pytest.mark.parametrize("named", [True, False], ids=["named", "unnamed"])
def test_a_13_joint_chain_with_48_rings_is_tracked_in_under_1_gb(named: bool, tmp_path) -> None:  # noqa: ANN001
    """The 13-joint arm of ``tests/deep_chain.py`` tracked over 5 s, named (the naming search is never built)
    and unnamed with the rings' own 3D, each in a process of its own: peak memory under 1 GB, an estimate by
    the 15th frame, no ring named wrongly, no frame lost after the first second, every parameter within 1.25
    of its Cramer-Rao bound; the unnamed run scores as the named one (the same RMS error / Cramer-Rao bound
    per parameter within 2 %) in at most 5 s more."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    figures = {}
    for mode in ("named", "unnamed") if not named else ("named",):
        run = subprocess.run([sys.executable, "-m", "tests.deep_chain", mode, "150"], cwd=root, capture_output=True,
                             text=True, check=True, timeout=300)  # fmt: skip
        assert "Warning" not in run.stderr, run.stderr
        figures[mode] = json.loads(run.stdout)
    this = figures["named" if named else "unnamed"]
    print({mode: (f["peak_mb"], f["cpu_s"], f["first"], np.round(f["ratio"], 2).tolist()) for mode, f in
           figures.items()})  # fmt: skip
    assert this["peak_mb"] < 1024
    assert this["first"] is not None and this["first"] < 15
    assert this["wrong"] == 0
    assert "lost" not in this["statuses"][30:]
    assert this["searched"] is not named  # named rings never build the search's tables
    assert np.all(np.array(this["ratio"]) <= 1.25), np.round(this["ratio"], 2)  # at the bound, 0.87-1.06 measured
    if not named:
        assert np.allclose(this["ratio"], figures["named"]["ratio"], rtol=0.02)
        assert this["cpu_s"] <= figures["named"]["cpu_s"] + 5.0


def test_a_negative_variance_leaves_its_joint_loose_and_warns_nothing(tmp_path) -> None:  # noqa: ANN001
    """The inverse of a nearly singular information can leave a joint's variance negative: that joint is
    drawn over (nothing fixes it), with no ``RuntimeWarning`` from a square root (seen on a 100-ring humanoid)."""
    import warnings

    from vvstrack.naming.links import sampled_joints, what_is_known

    from .deep_chain import CAMERA, deep_chain_motion, write_deep_chain

    model = vt.ArticulatedModel.from_markers_file(write_deep_chain(tmp_path))
    associator = Associator(model, CAMERA)
    q = deep_chain_motion(model, 1)[0]
    group = min(associator._groups, key=lambda group: len(group.chain))  # the shoulder's link: three joints
    rows = [0 if m == group.markers[0] else -1 for m in range(len(model.marker_names))]  # one of its rings
    knowledge = what_is_known(associator, rows, model.pinocchio_from_configuration(q))
    where = np.searchsorted(knowledge.columns, list(group.velocity))
    covariance = np.eye(len(knowledge.columns))  # every unknown loose to 1 (rad, m) ...
    covariance[where[1], where[1]] = -1e-9  # ... but the second joint's variance negative
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sampled = sampled_joints(associator, group, knowledge._replace(covariance=covariance))
    assert sampled == [0, 1, 2]
