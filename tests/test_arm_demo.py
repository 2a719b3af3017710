"""The robot demo scene: a four-joint arm with identical rings, named with no initial guess, tracked."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from vvstrack.cli import main
from vvstrack.data import load_arm
from vvstrack.io import read_estimates
from vvstrack.io.csv_files import read_table


@pytest.fixture(autouse=True, scope="module")
def gl() -> str | None:
    """The OpenGL backend, chosen before MuJoCo is first imported (it binds one at import)."""
    from vvstrack.exceptions import VvstrackError
    from vvstrack.sim.scene import ensure_gl

    try:
        return ensure_gl()
    except VvstrackError:
        return None


def wrongly_named(out: Path, ok_only: bool = False) -> tuple[int, int]:
    """(named rings farther than 2 px from their marker's projection at the truth, named rings) in the files.

    ``ok_only``: of the frames whose estimate is ``ok`` only.
    """
    estimates = read_estimates(out / "estimates.csv")
    ok = {round(float(t), 6) for t, status in zip(estimates["t"], estimates["status"]) if status == "ok"}
    model, camera = load_arm()
    truth = read_table(out / "truth.csv", ["t", "x", "y", "z", "qx", "qy", "qz", "qw", *model.joint_names])
    at = {round(float(t), 6): k for k, t in enumerate(truth["t"])}
    columns = ["x", "y", "z", "qx", "qy", "qz", "qw", *model.joint_names]
    with (out / "detections.csv").open(newline="") as handle:
        rows = [(float(r["t"]), r["marker"], float(r["u"]), float(r["v"])) for r in csv.DictReader(handle)]
    wrong = named = 0
    for t, marker, u, v in rows:
        if not marker or (ok_only and round(t, 6) not in ok):
            continue
        q = np.array([truth[c][at[round(float(t), 6)]] for c in columns])
        projected = camera.project(model.marker_positions(q))[model.marker_index[marker]]
        named += 1
        wrong += bool(np.linalg.norm(projected - (u, v)) > 2.0)
    return wrong, named


def test_the_arm_from_measured_rings_no_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``vvstrack demo --scene arm --no-render``: named from nothing, tracked through the turns, no ring named
    wrong in an ok frame."""
    assert main(["demo", "--scene", "arm", "--no-render", "--seconds", "10", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "vvstrack demo --scene arm" in printed and "no initial guess" in printed
    for name in ("estimates.csv", "detections.csv", "truth.csv", "fig_arm_joints.png", "fig_arm_rings.png"):
        assert (tmp_path / name).stat().st_size > 0
    estimates = read_estimates(tmp_path / "estimates.csv")
    statuses = list(estimates.columns["status"])
    # the naming search has a CPU-time budget per frame: on a slower machine the start-up takes more frames
    assert statuses.count("ok") >= 0.5 * len(statuses) and "lost" not in statuses[len(statuses) // 2 :]
    wrong, named = wrongly_named(tmp_path, ok_only=True)
    assert named > 1000 and wrong == 0
    assert wrongly_named(tmp_path)[0] <= 3  # in frames that are not ok, at the start-up (see below)


@pytest.mark.slow
def test_the_arm_from_rendered_images_at_the_bound(tmp_path: Path, gl: str | None) -> None:
    """From MuJoCo's images through the default camera model (noise, vignetting, defocus, the motion blur of
    a 10 ms exposure): no ring named wrong in an ok frame, each joint's error at the estimator's own sigma.

    (During the start-up a lone forearm ring can be given its neighbour's name for a frame or two, with
    the elbow unobserved: those frames are degraded, never ok.)
    """
    if gl is None:
        pytest.skip("no software OpenGL on this machine")
    from vvstrack.arm_demo import run_arm_demo

    summary = run_arm_demo(tmp_path, seconds=10.0)
    assert summary["ok"] >= 0.5 * summary["frames"] and summary["first_ok_s"] < 5.0
    assert summary["position_mm"] < 2.0 and summary["angle_deg"] < 0.3
    for name in load_arm()[0].joint_names:
        assert 0.7 <= summary[f"{name}_per_sigma"] <= 1.5, (name, summary[f"{name}_per_sigma"])
        assert math.isfinite(summary[f"{name}_deg"])
    wrong, named = wrongly_named(tmp_path, ok_only=True)
    assert named > 2000 and wrong == 0
    assert (tmp_path / "overlay.png").stat().st_size > 0


def test_the_arms_start_up_search_names_every_ring_in_view_of_each_pose() -> None:
    """The scene's start-up search, from no prior, on poses along its motion: every ring in view named right.

    The camera sees which rings by their rims (:func:`marker_visibility`); the naming predicts what it sees
    by the rings' centres alone, so it may expect a ring the detector does not find (a turret ring
    half behind the upper arm): that must not stop a link from being named.
    """
    from vvstrack.arm_demo import EYE, SEARCH_BUDGET_S, TARGET, UP, arm_motion
    from vvstrack.geometry import View, marker_visibility
    from vvstrack.naming import Associator
    from vvstrack.sim.scene import RobotScene
    from vvstrack.sim.synthetic import measure_rings

    model, camera = load_arm()
    scene = RobotScene(model, camera, View(EYE, TARGET, UP).base_pose(), render=False)
    associator = Associator(model, camera, budget_s=SEARCH_BUDGET_S)
    rng = np.random.default_rng(5)
    right = 0
    times = np.arange(0.0, 10.0, 0.5)
    for t in times:
        scene.set_joints(arm_motion(float(t)))
        q = scene.truth()
        seen = marker_visibility(model, camera, q).visible
        detections, truth = measure_rings(model, camera, q, rng, hidden=lambda i, seen=seen: not seen[i])
        associator.restart()
        found = associator.search(detections)
        assert all(name is None or name == real for name, real in zip(found.names, truth)), t
        right += found.status == "ok" and list(found.names) == list(truth)
    scene.close()
    # 16 of the 20 here; the four from 5.5 s to 7 s (9-10 rings, the arm turned) are lost with the budget, never
    # named wrongly (a centre-only expectation that stopped links from being named left 8)
    assert right >= 15, right
