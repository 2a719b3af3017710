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
    """From MuJoCo's images: no ring named wrong in an ok frame, each joint's error at the estimator's own sigma.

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
