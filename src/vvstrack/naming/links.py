"""A link's options while growing a naming: what the named rings tell, its loci, its assignments.

What is known of the unknowns (:func:`what_is_known`) decides which joints of a link its loci are drawn
over (:func:`sampled_joints`) and how many directions its rings must over-determine
(:func:`undetermined_directions`); the loci over those joints are matched to the free rings
(:func:`match_loci`, :func:`link_options`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .. import _core
from ..estimate.problem import compute_reprojection
from ..rotations import matrix_from_quaternion_xyzw
from .assignments import assignments
from .loci import SUFFIX_SAMPLES, joint_axes, marker_loci, sample_grid
from .records import Group, Knowledge, Match, Pose, Rings
from .sight import lines_of_sight, spread_px

if TYPE_CHECKING:
    from .context import Context


#: A joint is known while growing a naming when the named rings give it a standard deviation below this
#: [rad, m]; the loci are drawn over the others.
KNOWN_SIGMA = 0.02
#: ... when the joints the named rings move leave a link's markers uncertain by more than this [px] (half
#: the gate a link's loci get for the error of what is solved so far).
KNOWN_PX = 6.0
#: A link's best assignments solved while growing a naming.
LINK_OPTIONS = 16
#: Each link's best assignments solved in pairs when two links could each have the other's rings.
PAIRED_OPTIONS = 4
#: A marker more than acos(this) from face-on (85 degrees) is not expected to be detected.
FACING_COSINE = math.cos(math.radians(85.0))


def at_pose(ctx: Context, rings: Rings, rows: list[int] | tuple[int, ...], q: np.ndarray) -> Pose:
    """What every group's options at base pose q with ``rows`` named share (computed once for all groups)."""
    taken = set(rows)
    free = np.array([d for d in range(len(rings.centres)) if d not in taken], dtype=np.intp)
    points = tolerance = None
    if rings.positions is not None and len(free):
        points = rings.positions[free, 0]  # (F, 3)
        tolerance = 0.01 + ctx.depth_tolerance * np.abs(points[:, 2])
    R = matrix_from_quaternion_xyzw(q[3:7])
    gate = 2 * ctx.inlier_px + 0.1 * spread_px(ctx.camera.project(ctx.model.marker_positions(q)))
    return Pose(free, points, tolerance, R, np.asarray(q[:3], dtype=float), gate)


def what_is_known(ctx: Context, rows: Sequence[int], q_pin: np.ndarray) -> Knowledge:
    """What the named rings tell of the unknowns at q_pin: which they move, and the covariance of those."""
    model = ctx.model
    named = [m for m, row in enumerate(rows) if row >= 0]
    support = model.marker_support[named].any(axis=0) if named else np.zeros(model.nv, dtype=bool)
    A = compute_reprojection(model, ctx.camera, q_pin).A  # (p, 2, nv)
    columns = np.flatnonzero(support)
    rows_A = A[named].reshape(-1, model.nv)[:, columns]
    information = rows_A.T @ rows_A / ctx.pixel_sigma**2
    scale = np.sqrt(np.maximum(np.diag(information), 1e-300))
    try:  # Jacobi-scaled, so that metres and radians compare
        covariance = np.linalg.inv(information / np.outer(scale, scale)) / np.outer(scale, scale)
    except np.linalg.LinAlgError:
        covariance = np.full((len(columns), len(columns)), np.inf)
    checks = np.zeros(model.nv)
    if len(rows_A):  # Baarda's redundancy numbers of the rows moving each unknown (the estimator's, the core's)
        active = np.ones(len(columns), dtype=bool)
        checks[columns] = _core.covariance(np.ascontiguousarray(rows_A), active, ctx.pixel_sigma)[2]
    return Knowledge(support, columns, covariance, A, checks)


def witnesses(ctx: Context, rows: Sequence[int], group: Group) -> int:
    """How many named rings move with a joint of the group's chain (they pin its loci)."""
    named = [m for m, row in enumerate(rows) if row >= 0]
    return int(np.count_nonzero(ctx.model.marker_support[np.ix_(named, list(group.velocity))].any(axis=1)))


def sampled_joints(ctx: Context, group: Group, knowledge: Knowledge) -> list[int]:
    """Indices in ``group.chain`` of the joints its loci are drawn over.

    The joints no named ring moves; and, when those the named rings do move leave the link's markers
    uncertain by more than :data:`KNOWN_PX` in the image, also the ones among them known to no better
    than :data:`KNOWN_SIGMA` (a thigh's four rings alone leave the waist's and the hip's vertical axes
    nearly aligned: fixing the waist's angle there would put the pelvis's loci off its rings).
    """
    unobserved = [k for k, column in enumerate(group.velocity) if not knowledge.support[column]]
    observed = [k for k, column in enumerate(group.velocity) if knowledge.support[column]]
    if not observed:
        return unobserved
    # the base and the observed joints together: their errors are correlated (the rings fix the link's image)
    moved = ctx.model.marker_support[group.markers].any(axis=0) & knowledge.support
    where = np.searchsorted(knowledge.columns, np.flatnonzero(moved))
    covariance = knowledge.covariance[np.ix_(where, where)]
    if not np.all(np.isfinite(covariance)):
        return sorted(unobserved + observed)
    J = knowledge.A[group.markers][:, :, moved].reshape(-1, len(where))
    spread = np.einsum("ij,jk,ik->i", J, covariance, J)  # variance of each pixel coordinate [px^2]
    if float(spread.max(initial=0.0)) <= KNOWN_PX**2:
        return unobserved
    # a variance the inverse of a nearly singular information leaves negative: nothing fixes that joint
    variance = np.diag(knowledge.covariance)
    sigma = np.sqrt(np.where(variance > 0, variance, np.inf))
    loose = [k for k in observed if sigma[np.searchsorted(knowledge.columns, group.velocity[k])] > KNOWN_SIGMA]
    return sorted(unobserved + loose)


def undetermined_directions(ctx: Context, group: Group, sampled: list[int], knowledge: Knowledge) -> int:
    """How many directions of a link's sampled joints the named rings leave free.

    The joints no named ring moves, and the directions of the others that the named rings fix to no
    better than the joints' whole range (a waist seen only through a leg it turns with; one ring on a
    shoulder's three joints leaves one): the link's rings must over-determine those.
    """
    observed = [k for k in sampled if knowledge.support[group.velocity[k]]]
    free = len(sampled) - len(observed)
    if observed:
        where = np.searchsorted(knowledge.columns, [group.velocity[k] for k in observed])
        spans = []
        for k in observed:
            lower, upper = ctx.model.joint_limits[group.chain[k]]
            spans.append(upper - lower if math.isfinite(upper - lower) else 2 * math.pi)
        scale = np.array(spans)
        covariance = knowledge.covariance[np.ix_(where, where)] / np.outer(scale, scale)
        if not np.all(np.isfinite(covariance)):
            return len(sampled)
        free += int(np.count_nonzero(np.linalg.eigvalsh(covariance) > 1.0))
    return free


def link_options(
    ctx: Context, rings: Rings, rows: list[int], q: np.ndarray, group: Group, unobserved: list[int]
) -> tuple[list[int], np.ndarray, np.ndarray, list]:
    """A link's loci over its chain's joints ``unobserved`` (the rest at q) matched to the free detections.

    Returns the configuration columns sampled, their samples (S, u), the free detection rows, and the
    distinct assignments, best first (as :func:`assignments`).
    """
    columns, samples, step = link_samples(ctx, group, unobserved)
    match = match_loci(ctx, rings, rows, q, columns, samples, group.markers, step)
    if match is None:  # no assignment: no detection row is ever looked up
        return columns, samples, np.zeros(0, dtype=np.intp), []
    return columns, match.samples, match.free, assignments(match.loci, match.centres, match.gate, match.allowed)


def link_samples(ctx: Context, group: Group, sampled: list[int]) -> tuple[list[int], np.ndarray, float]:
    """Columns, loci grid (S, u) and step of a link's joints ``sampled`` (indices in its chain).

    The step is the largest move of its markers between neighbouring samples [m]. The chain's last
    joints have their grid built with the group; other subsets get one of about :data:`SUFFIX_SAMPLES`
    samples, with the step of the suffix as long.
    """
    u = len(sampled)
    samples, step = group.suffixes[u]
    if sampled != list(range(len(group.chain) - u, len(group.chain))):  # not the chain's last joints
        axes = joint_axes(ctx, [group.chain[k] for k in sampled], SUFFIX_SAMPLES, least=2)
        samples = sample_grid(axes)
    return [group.columns[k] for k in sampled], samples, step


def match_loci(
    ctx: Context,
    rings: Rings,
    rows: Sequence[int],
    q: np.ndarray,
    columns: list[int],
    samples: np.ndarray,
    markers: np.ndarray,
    step: float,
) -> Match | None:
    """Loci of ``markers`` over ``samples`` of the configuration's ``columns``, and the rings they can take.

    The other columns stay at q; None when no free detection can take a marker. A marker turned away
    from the camera at a sample takes no ring there (its locus point is NaN); the gate is half of
    ``step`` [m], the largest move of a marker between neighbouring samples, in the image, plus the
    error of the joints solved so far; with the rings' own 3D, a detection may take a marker only where
    its depth along the line of sight is the locus point's.
    """
    pose = at_pose(ctx, rings, rows, q)
    if not len(pose.free):
        return None
    in_camera, normals = marker_loci(ctx, q, columns, samples, markers)  # (S, g, 3) in F_c
    facing = np.einsum("sgk,sgk->sg", normals, in_camera) < -FACING_COSINE * np.linalg.norm(in_camera, axis=2)
    keep = facing.any(axis=1)
    if not keep.any():
        return None
    samples, in_camera, facing = samples[keep], in_camera[keep], facing[keep]
    depth = max(float(in_camera[..., 2].min()), 1e-3)
    gate = 3 * ctx.inlier_px + 0.5 * step * max(ctx.camera.fx, ctx.camera.fy) / depth
    loci = ctx.camera.project(in_camera.reshape(-1, 3)).reshape(len(samples), -1, 2)
    loci[~facing] = np.nan
    # only the detections inside the loci's box (widened by the gate) can be assigned
    finite = loci[np.all(np.isfinite(loci), axis=2)]
    centres = rings.centres[pose.free]
    inside = np.all((centres >= finite.min(axis=0) - gate) & (centres <= finite.max(axis=0) + gate), axis=1)
    if not inside.any():
        return None
    allowed = None
    if pose.points is not None and pose.tolerance is not None:  # a ring's depth must be its locus point's
        points = pose.points[inside]
        rays = lines_of_sight(points)
        along = in_camera.reshape(-1, 3) @ rays.T - np.einsum("fk,fk->f", points, rays)  # (S g, F)
        allowed = (np.abs(along) <= pose.tolerance[inside]).reshape(len(samples), len(markers), -1)
    return Match(samples, pose.free[inside], loci, centres[inside], gate, allowed)
