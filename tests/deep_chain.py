"""A model with one arm of 13 revolute joints, 48 identical rings (for naming without exponential cost).

A torso (8 rings on its front, not in a line) carries an arm of eight segments on 13 joints: a shoulder of
three axes, an elbow, a wrist of two, and so on (the joints of a segment chained through massless links, as
published human models write 3-DoF joints). Each segment has four rings on its front and one on its outer
side, its front pattern shifted from its neighbours' so that no segment's rings are another's. Written as
URDF and markers file into a folder, facing the camera at 3.2 m by :func:`deep_chain_configuration`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

import vvstrack as vt
from vvstrack.rotations import quaternion_xyzw_from_matrix

#: Joints per segment down the arm (13 in all) and their axes, cycled.
SEGMENT_JOINTS = (3, 1, 2, 1, 2, 1, 2, 1)
_AXES = ((1, 0, 0), (0, 1, 0), (0, 0, 1))
#: Segment box (x toward the camera, y across, z along) [m].
_SEGMENT = (0.08, 0.1, 0.16)
#: The torso's rings (y, z) on its front face.
_TORSO_RINGS = ((-0.12, 0.14), (0.0, 0.16), (0.13, 0.12), (-0.1, 0.0), (0.06, 0.03), (-0.13, -0.15), (0.02, -0.12),
                (0.12, -0.16))  # fmt: skip


def _segment_rings(k: int) -> list[tuple[tuple[float, float, float], tuple[int, int, int]]]:
    """Segment k's rings: four on its front (a zigzag shifted by k), one on its outer (+y) side."""
    x, y, z = _SEGMENT
    shift = 0.006 * (k % 4)
    front = [((x / 2 + 0.0005, s * 0.026, -(0.025 + shift + 0.037 * i)), (1, 0, 0)) for i, s in
             enumerate((-1, 1, -1, 1))]  # fmt: skip
    side = [((0.0, y / 2 + 0.0005, -(0.05 + 0.01 * (k % 3))), (0, 1, 0))]
    return front + side


def write_deep_chain(folder: Path, ring_diameter: float = 0.03) -> Path:
    """Write ``deep_chain.urdf`` and ``deep_chain.markers.yaml`` (13 joints in one chain, 48 rings)."""
    text = ['<robot name="deep_chain">', '<link name="torso"><visual><geometry><box size="0.2 0.34 0.42"/>'
            "</geometry></visual></link>"]  # fmt: skip
    markers = [{"name": f"torso_{k}", "link": "torso", "xyz": [0.1005, y, z], "normal": [1, 0, 0]}
               for k, (y, z) in enumerate(_TORSO_RINGS)]  # fmt: skip
    parent, origin, axis_index = "torso", (0.0, 0.25, 0.16), 0
    for k, joints in enumerate(SEGMENT_JOINTS):
        name = f"segment{k}"
        for j in range(joints):
            child = name if j == joints - 1 else f"{name}_{j}"
            if child != name:
                text.append(f'<link name="{child}"/>')
            axis = _AXES[axis_index % 3]
            axis_index += 1
            text.append(f'<joint name="{child}_joint" type="revolute"><parent link="{parent}"/>'
                        f'<child link="{child}"/><origin xyz="{origin[0]} {origin[1]} {origin[2]}"/>'
                        f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
                        '<limit lower="-0.8" upper="0.8" effort="1" velocity="1"/></joint>')  # fmt: skip
            parent, origin = child, (0.0, 0.0, 0.0)
        x, y, z = _SEGMENT
        text.append(f'<link name="{name}"><visual><origin xyz="0 0 {-z / 2}"/><geometry><box size="{x} {y} {z}"/>'
                    "</geometry></visual></link>")  # fmt: skip
        for r, (xyz, normal) in enumerate(_segment_rings(k)):
            markers.append({"name": f"{name}_{r}", "link": name, "xyz": [round(v, 4) for v in xyz],
                            "normal": list(normal)})  # fmt: skip
        origin = (0.0, 0.0, -z)
    (folder / "deep_chain.urdf").write_text("\n".join([*text, "</robot>"]))
    path = folder / "deep_chain.markers.yaml"
    defaults = {"outer_diameter": ring_diameter, "inner_diameter": 0.4 * ring_diameter}
    data = {"urdf": "deep_chain.urdf", "defaults": defaults, "markers": markers}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def deep_chain_motion(
    model: vt.ArticulatedModel, frames: int, seed: int = 0, spread: float = 0.25, yaw: float = -0.6
) -> list[np.ndarray]:
    """The torso 3.2 m ahead, turned by ``yaw`` about its vertical (the arm's side rings in view), swaying;
    each joint on its own slow sine within +-``spread`` [rad]."""
    rng = np.random.default_rng(seed)
    c, s = np.cos(yaw), np.sin(yaw)
    turned = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    facing = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]) @ turned  # its axes in F_c
    start = model.initial_guess.copy()
    start[:3] = (-0.25, -0.35, 3.2)
    start[3:7] = quaternion_xyzw_from_matrix(facing)
    start[7:] = rng.uniform(-0.5 * spread, 0.5 * spread, model.nq - 7)
    phases = rng.uniform(0, 2 * np.pi, model.nq - 7)
    path = []
    for k in range(frames):
        q = start.copy()
        t = k / 30
        q[7:] += 0.5 * spread * np.sin(0.7 * t + phases)
        q[0] += 0.03 * np.sin(0.5 * t)
        path.append(q)
    return path


CAMERA = vt.Camera(1300.0, 1300.0, 639.5, 479.5, 1280, 960)
NOISE_PX = 0.3  # the detector's centre noise [px], beside the edge noise of ``measure_rings``


def track_deep_chain(folder: Path, named: bool, frames: int, seed: int = 1) -> dict:
    """Track the deep chain's motion from simulated rings, named (the truth's names) or unnamed with their 3D.

    Returns the figures a test checks: the first frame with an estimate, the statuses, the rings named
    wrongly, the RMS over the ``ok`` frames after the first second of each parameter's error in units of its
    Cramer-Rao bound in that frame, the process's CPU time and peak resident memory [MB]
    (``resource.getrusage``: run it in a process of its own, as ``tests/test_associate.py`` does).
    """
    import resource
    import time

    from vvstrack.estimate.bounds import cramer_rao_bound
    from vvstrack.geometry import marker_visibility
    from vvstrack.naming import Associator
    from vvstrack.sim.synthetic import measure_rings

    start = time.process_time()
    model = vt.ArticulatedModel.from_markers_file(write_deep_chain(folder))
    associator = Associator(model, CAMERA, budget_s=2.0, max_hypotheses=10**6)
    tracker = vt.Tracker(model, CAMERA, associator=associator)
    rng = np.random.default_rng(seed)
    path = deep_chain_motion(model, frames)
    results, truths = [], []
    for k, q in enumerate(path):
        seen = marker_visibility(model, CAMERA, q).visible
        detections, truth = measure_rings(model, CAMERA, q, rng, centre_noise_px=NOISE_PX,
                                          hidden=lambda i, seen=seen: not seen[i])  # fmt: skip
        if named:
            results.append(tracker.process_named(dict(zip(truth, map(tuple, detections.centres))), k / 30))
        else:
            results.append(tracker.process_detections(detections, k / 30))
        truths.append(truth)
    cpu = time.process_time() - start
    wrong, residuals = 0, []
    for result, q in zip(results, path):
        pixels = CAMERA.project(model.marker_positions(q))
        for marker, (u, v) in result.named().items():
            residuals.append(np.array([u, v]) - pixels[model.marker_index[marker]])
            wrong += int(np.linalg.norm(residuals[-1]) > 2.0)
    sigma = float(np.sqrt(np.mean(np.square(residuals))))
    errors, variances = [], []
    for result, q in zip(results[30:], path[30:]):
        if result.status == "ok":
            errors.append(model.difference(q, result.state.q))
            variances.append(np.diag(cramer_rao_bound(model, CAMERA, q, sigma, visible=result.named())))
    # each frame's error in units of its own bound: the pooled sqrt(mean e^2 / mean CRB) is swayed by the few
    # frames where a segment shows one ring (the last joint's bound spans 0.012-0.087 rad over the motion)
    ratio = np.sqrt(np.mean(np.square(errors) / np.array(variances), axis=0)) if errors else np.array([])
    first = next((k for k, result in enumerate(results) if result.state.status.has_estimate), None)
    return {
        "first": first,
        "statuses": [str(result.status) for result in results],
        "wrong": wrong,
        "ratio": ratio.tolist(),
        "cpu_s": cpu,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "searched": "_groups" in associator.__dict__,
    }


if __name__ == "__main__":  # python -m tests.deep_chain named|unnamed FRAMES: the figures as JSON
    import json
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        print(json.dumps(track_deep_chain(Path(folder), sys.argv[1] == "named", int(sys.argv[2]))))
