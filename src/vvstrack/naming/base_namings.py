"""Base namings: the base markers' rings that a base pose implies, checked before the tree is grown.

Each pose names the base markers after the nearest rings; an over-determined naming must fit the noise,
or leave out one ring or two (a base ring hidden behind an arm); a naming of base markers alone may have
a symmetric twin (:func:`symmetric_rival`).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..estimate.pnp import pnp_poses
from . import rules
from .base_poses import pair_tolerance
from .fit import fit, robust_errors
from .records import Candidate, Rings
from .sight import lines_of_sight, turned_alike

if TYPE_CHECKING:
    from .context import Context


def symmetric_rival(ctx: Context, centres: np.ndarray, best: Candidate) -> float:
    """Chi-square gap to the best other naming of the same rings among the base markers (inf if none).

    A naming of base markers alone may have a twin: the layout turned onto itself (a rectangle turned by
    180 degrees). Each permutation of the named rings among those markers is solved by PnP.
    """
    named = [m for m in ctx.anchors if best.rows[m] >= 0]
    if best.n != len(named) or len(named) < 4 or len(named) > 6:
        return math.inf  # joint markers named too: they break any symmetry of the base
    index = [ctx.anchor_index[m] for m in named]
    points = ctx.anchor_points[index]
    pixels = centres[[best.rows[m] for m in named]]
    gap = math.inf
    for permutation in itertools.permutations(range(len(named))):
        if permutation == tuple(range(len(named))):
            continue
        for pose in pnp_poses(ctx.camera, points, pixels[list(permutation)], max_error_px=ctx.inlier_px):
            normals = ctx.anchor_normals[index] @ pose.rotation.T
            if np.all(np.einsum("ij,ij->i", normals, points @ pose.rotation.T + pose.position) < 0):
                cost = len(named) * pose.error_px**2
                gap = min(gap, (cost - best.cost) / ctx.pixel_sigma**2)
    return gap


def base_namings(ctx: Context, rings: Rings, R: np.ndarray, t: np.ndarray) -> dict[tuple[int, ...], int]:
    """The distinct base namings the poses predict (detection per marker, -1: none; 3 named at least).

    Each pose names a base marker after the nearest detection inside a gate around its predicted
    pixel (and, with the rings' own 3D, near its predicted 3D), every detection once. Returns naming ->
    the index of its best pose in (R, t), the best first.
    """
    namings: dict[tuple[int, ...], int] = {}
    if not len(R):
        return namings
    H, a = len(R), len(ctx.anchors)
    points = np.einsum("nij,aj->nai", R, ctx.anchor_points) + t[:, None, :]  # (H, a, 3)
    pixels = ctx.camera.project(points.reshape(-1, 3)).reshape(H, a, 2)
    dx = rings.centres[None, :, None, 0] - pixels[:, None, :, 0]  # (H, k, a)
    dy = rings.centres[None, :, None, 1] - pixels[:, None, :, 1]
    distance = np.sqrt(dx * dx + dy * dy)
    distance[~np.isfinite(distance)] = np.inf
    spread = np.ptp(np.nan_to_num(pixels), axis=1).max(axis=1)  # (H,) the base's size in the image
    inside = distance <= (3 * ctx.inlier_px + 0.05 * spread)[:, None, None]
    if rings.positions is not None:
        own = rings.positions[:, 0]  # (k, 3)
        reach = np.linalg.norm(own, axis=1)
        sight = lines_of_sight(own)
        along = (points.reshape(-1, 3) @ sight.T).reshape(H, a, -1).transpose(0, 2, 1)  # (H, k, a)
        inside &= (
            np.abs(reach[None, :, None] - along) <= (0.01 + 2 * ctx.depth_tolerance * np.abs(own[:, 2]))[None, :, None]
        )
        if rings.normals is not None:  # turned as the marker is at the pose: an arm's ring before the chest
            turned = np.einsum("nij,aj->nai", R, ctx.anchor_normals)  # (H, a, 3)
            inside &= turned_alike(rings.normals[None, :, None], turned[:, None], sight[None, :, None], ctx.pose_cosine)
    cost = np.where(inside, distance, np.inf)
    nearest = np.argmin(cost, axis=1)  # (H, a)
    found = np.isfinite(np.take_along_axis(cost, nearest[:, None, :], axis=1)[:, 0, :])
    chosen = np.where(found, nearest, -1)
    ordered = np.sort(np.where(chosen >= 0, chosen, -1 - np.arange(a)), axis=1)
    for h in np.flatnonzero(np.any(ordered[:, 1:] == ordered[:, :-1], axis=1)):
        # two markers on one detection: the optimal assignment decides
        detection, anchor = linear_sum_assignment(np.where(inside[h], distance[h], 1e6))
        keep = inside[h][detection, anchor]
        chosen[h] = -1
        chosen[h, anchor[keep]] = detection[keep]
    valid = np.flatnonzero((chosen >= 0).sum(axis=1) >= 3)
    if not len(valid):
        return namings
    # each naming once, from its best pose, the best first: by its markers' distances to their rings plus
    # twice the inlier distance per base marker it leaves unnamed (a base ring hidden behind an arm is not
    # outranked by a naming that gives its marker the arm's ring next to it)
    count = (chosen[valid] >= 0).sum(axis=1)
    near = np.take_along_axis(distance[valid], np.maximum(chosen[valid], 0)[:, None, :], axis=1)[:, 0, :]
    score = np.where(chosen[valid] >= 0, near, 0.0).sum(axis=1) + 2 * ctx.inlier_px * (a - count)
    order = np.lexsort((score, -count))
    _, first = np.unique(chosen[valid][order], axis=0, return_index=True)
    best = valid[order[np.sort(first)]]
    table = np.full((len(best), len(ctx.model.marker_names)), -1)
    table[:, ctx.anchors] = chosen[best]
    for h, rows in zip(best.tolist(), table.tolist()):
        namings[tuple(rows)] = h
    return namings


def fit_base(ctx: Context, rings: Rings, rows: tuple[int, ...], start_pin: np.ndarray) -> tuple[Candidate | None, int]:
    """Solve an over-determined base naming, or the best of it with one ring left out, or two.

    The first that fits the noise, down to four rings (a base ring hidden behind an arm has the arm's ring
    next to where it would be named after it), else the whole naming if it fits within the inlier
    distance (a marker a little off its model, before calibration). With the rings' own 3D, only the
    subsets whose rings are as far apart as their markers are solved (most base namings are wrong, and
    the distances rule out nearly all of their subsets without a solve). Returns the candidate (None if
    none fits) and the number of solves spent.
    """
    own = [m for m in ctx.anchors if rows[m] >= 0]
    solves = 1
    whole = fit(ctx, rings, rows, start_pin)
    if whole is not None and rules.fits_the_noise(ctx, whole):
        return whole, solves
    agree = rigid_pairs(ctx, rings, rows, own)
    for left_out in (1, 2):
        if len(own) - left_out < 4:  # three rings would fit any naming: nothing checks them
            if left_out == 1 and whole is None:  # four: leave out the one a robust solve puts farthest
                return three_of_four(ctx, rings, rows, start_pin, own, agree), solves + 1
            break
        best = None
        for dropped in itertools.combinations(range(len(own)), left_out):
            kept = [k for k in range(len(own)) if k not in dropped]
            if agree is not None and not agree[np.ix_(kept, kept)].all():
                continue  # two of its rings closer or farther apart than their markers
            trial = tuple(-1 if m in [own[k] for k in dropped] else row for m, row in enumerate(rows))
            solves += 1
            fitted = fit(ctx, rings, trial, start_pin)
            if fitted is not None and rules.fits_the_noise(ctx, fitted) and (best is None or fitted.cost < best.cost):
                best = fitted
        if best is not None:
            return best, solves
    return whole, solves  # within the inlier distance, if not the noise (a marker a little off its model)


def rigid_pairs(ctx: Context, rings: Rings, rows: Sequence[int], own: list[int]) -> np.ndarray | None:
    """Which pairs of the base markers ``own`` have rings as far apart as they are (None without 3D).

    The tolerance of :func:`hypotheses_3d`: a ring's 3D is off along its line of sight.
    """
    if rings.positions is None:
        return None
    points = rings.positions[[rows[m] for m in own], 0]  # (m, 3)
    apart = np.linalg.norm(points[:, None] - points[None], axis=2)
    index = [ctx.anchor_index[m] for m in own]
    return np.abs(apart - ctx.anchor_distances[np.ix_(index, index)]) <= pair_tolerance(ctx, points)


def three_of_four(
    ctx: Context, rings: Rings, rows: tuple[int, ...], start_pin: np.ndarray, own: list[int], agree: np.ndarray | None
) -> Candidate | None:
    """Of four base rings that do not fit together, the three left without the worst of a robust solve.

    Unchecked, as a naming of three base rings is (the growth checks it): a marker a little off its
    model, before calibration, or a stand-in for a hidden one. With the rings' 3D (``agree``, of
    :func:`rigid_pairs`), only a ring whose three others are as far apart as their markers may be left
    out (a stand-in on its marker's pixel, an arm's ring before the chest, is off in depth, not in the
    image): None if no three are.
    """
    loose, errors = robust_errors(ctx, rings, rows, start_pin, own)
    if loose is None:
        return None
    if agree is not None:
        rigid = [
            k for k in range(4) if agree[np.ix_([j for j in range(4) if j != k], [j for j in range(4) if j != k])].all()
        ]
        if not rigid:
            return None
        errors = np.where(np.isin(np.arange(4), rigid), errors, -np.inf)
    worst = own[int(np.argmax(errors))]
    three = tuple(-1 if m == worst else row for m, row in enumerate(rows))
    return Candidate(three, loose.q_pin, math.inf, 3)
