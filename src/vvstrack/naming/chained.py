"""Links in pairs along the tree: a link its own rings cannot fix, named together with its child.

One ring on a shoulder's three joints fits anywhere along a curve, one on a waist's two at a point or
two: the parent's joint values that put its markers exactly on free rings (:func:`on_rings`) each start
the child's loci over the child's own joints (:func:`grow_chained`).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING, Iterator, Sequence

import numpy as np

from ..estimate.problem import Problem
from ..estimate.solve import solve_least_squares
from . import rules
from .assignments import assignments
from .fit import fit_trials
from .links import LINK_OPTIONS, PAIRED_OPTIONS, link_samples, match_loci, sampled_joints, undetermined_directions
from .loci import marker_loci
from .records import Budget, Candidate, Curve, Group, Knowledge, Rings
from .rules import STRONG_REDUNDANCY

if TYPE_CHECKING:
    from .context import Context


#: A parent's joint values on its rings that a link and its child are grown from together: at most this
#: many in all, and so many for each way of putting its markers on rings.
CHAINED_POINTS = 64
POINTS_PER_WAY = 8
#: The coordinates by which a link and its child named together must over-determine their joints at least.
CHAINED_REDUNDANCY = 2


def grow_chained(
    ctx: Context,
    rings: Rings,
    rows: list[int],
    q: np.ndarray,
    pending: list[Group],
    tried: dict,
    knowledge: Knowledge,
    cost: float,
    attempted: set[tuple[int, int, int]],
    budget: Budget | None = None,
) -> tuple[Candidate, int, tuple[int, int], Knowledge] | None:
    """A link its own rings cannot fix named together with a child link (an upper arm and its forearm).

    One ring on a shoulder's three joints fits anywhere along a curve, one on a waist's two at a point or
    two, so the link alone is never named; with the forearm's rings the two links' joints are
    over-determined together. At each of the parent's joint values that put its markers exactly on free
    rings (:func:`on_rings`), the child's loci over its own joints are matched to the rings left; the
    pairs' best assignments are solved with everything named and accepted by the growth's rules over
    the joints of both; ``budget``: stop when it is spent. Returns (the solved naming, solves spent, the
    two links, what it tells), or None.
    """
    named = sum(r >= 0 for r in rows)
    solves = 0
    pairs = []  # (the child's grid size, parent, child, the parent's joints drawn over, the child's own)
    for i, parent in enumerate(pending):
        if i in tried and tried[i] is None:
            continue
        sampled = sampled_joints(ctx, parent, knowledge)
        if not sampled:
            continue
        for j, child in enumerate(pending):
            if j == i or (j in tried and tried[j] is None) or (i, j, named) in attempted:
                continue
            if ctx.parent_chain[child.chain] != parent.chain:
                continue  # not the parent's own child (a hand below an upper arm: the forearm between)
            extra = list(range(len(parent.chain), len(child.chain)))
            if any(knowledge.support[child.velocity[k]] for k in extra):
                continue  # a descendant already named observes the child's joints: the child grows alone
            pairs.append((len(child.suffixes[len(extra)][0]), i, j, sampled, extra))
    curves: dict[int, Curve] = {}
    for _, i, j, sampled, extra in sorted(pairs, key=lambda pair: pair[:3]):  # the cheapest first (an elbow's)
        if budget is not None and budget.spent():
            return None
        parent, child = pending[i], pending[j]
        attempted.add((i, j, named))
        if i not in curves:
            curves[i] = on_rings(ctx, rings, rows, q, parent, sampled)
        curve = curves[i]
        if not len(curve.points):
            continue
        grid, step = child.suffixes[len(extra)]  # the child's own joints, the last of its chain
        child_columns = [child.columns[k] for k in extra]
        along = curve_steps(ctx, q, curve, child.markers)
        markers = np.concatenate([parent.markers, child.markers])
        undetermined = undetermined_directions(ctx, parent, sampled, knowledge) + len(extra)
        options = []  # (score, the pair's naming, its start)
        for point, on, moved in zip(curve.points, curve.rows, along):
            trial, start = list(rows), q.copy()
            for marker, row in zip(parent.markers.tolist(), on.tolist()):
                trial[marker] = row
            start[curve.columns] = point
            match = match_loci(ctx, rings, trial, start, child_columns, grid, child.markers, step + moved)
            if match is None:
                continue
            named_parent = int(np.count_nonzero(on >= 0))
            # too few rings to over-determine the two links' joints are not solved
            least = math.ceil((undetermined + CHAINED_REDUNDANCY) / 2) - named_parent
            found = assignments(match.loci, match.centres, match.gate, match.allowed, least=least, most=PAIRED_OPTIONS)
            for count, total, sample, chosen in found:
                naming = list(trial)
                for marker, index in zip(child.markers, chosen):
                    naming[marker] = int(match.free[index]) if index >= 0 else -1
                at = start.copy()
                at[child_columns] = match.samples[sample]
                options.append((total + match.gate * (len(child.markers) - count), tuple(naming), at))
        options.sort(key=lambda option: option[0])
        fits, spent = fit_trials(ctx, rings, _distinct(options, LINK_OPTIONS), markers)
        solves += spent
        best, rival = rules.best_of(ctx, fits)
        if best is None or rival is not None:
            continue  # none fits, or two namings of the pair fit as well
        if all(best.rows[m] < 0 for m in parent.markers) or all(best.rows[m] < 0 for m in child.markers):
            continue  # one link's rings dropped: not a pair
        added = [m for m in markers if best.rows[m] >= 0]
        redundancy = 2 * len(added) - undetermined
        if redundancy < CHAINED_REDUNDANCY:
            continue  # one coordinate to spare: a hand's ring before a hidden pelvis fits it as well
        taken = [best.rows[m] for m in added]
        others = [g for h, g in enumerate(pending) if h not in (i, j) and tried.get(h, ()) is not None]
        if redundancy < STRONG_REDUNDANCY and rules.is_contested(
            ctx, taken, others, len(sampled) + len(extra), rings, rows, q, knowledge
        ):
            continue  # another link as loose could have these rings
        grown = rules.pair_checked(ctx, best, cost, redundancy, child.velocity)
        if grown is None:
            continue
        return best, solves, (i, j), grown
    return None


def _distinct(options: list[tuple], most: int) -> Iterator[tuple[list[int], np.ndarray]]:
    """The first ``most`` distinct namings of ``options`` (score, naming, start), each with its start."""
    seen = set()
    for _, naming, at in options:
        if naming not in seen:
            seen.add(naming)
            yield list(naming), at
            if len(seen) >= most:
                return


def on_rings(ctx: Context, rings: Rings, rows: Sequence[int], q: np.ndarray, group: Group, sampled: list[int]) -> Curve:
    """Values of a link's ``sampled`` joints that put its markers exactly on free rings.

    Its loci samples are grouped by the way they put the link's markers on rings (each on its nearest
    inside the gate); of each way, up to :data:`POINTS_PER_WAY` samples spread over it (farthest
    first, a grid step and a half apart at least) are moved onto their rings by solving those joints
    alone on the link's markers: points along the curve of solutions (one ring on three joints), or
    the isolated ones (one ring on two). At most :data:`CHAINED_POINTS` in all, the ways whose best
    sample is nearest to its rings first.
    """
    model = ctx.model
    u = len(sampled)
    columns, samples, step = link_samples(ctx, group, sampled)
    spacing = np.array([np.diff(np.unique(samples[:, c])).min(initial=1.0) for c in range(u)])
    g = len(group.markers)
    none = Curve(columns, np.zeros((0, u)), np.zeros((0, g), dtype=np.intp), spacing, np.zeros(0, dtype=bool))
    match = match_loci(ctx, rings, rows, q, columns, samples, group.markers, step)
    if match is None:
        return none
    offset = match.loci[:, :, None, :] - match.centres[None, None, :, :]
    distance = np.sqrt(np.einsum("sgfk,sgfk->sgf", offset, offset))
    distance = np.where(np.isfinite(distance) & (distance <= match.gate), distance, np.inf)
    if match.allowed is not None:
        distance = np.where(match.allowed, distance, np.inf)
    nearest, gap = distance.argmin(axis=2), distance.min(axis=2)  # (S, g)
    on = np.isfinite(gap)
    for a, b in itertools.combinations(range(g), 2):  # two markers on one ring: the nearer keeps it
        clash = on[:, a] & on[:, b] & (nearest[:, a] == nearest[:, b])
        loser = np.where(gap[:, a] <= gap[:, b], b, a)
        on[clash, loser[clash]] = False
    usable = np.flatnonzero(on.any(axis=1))
    if not len(usable):
        return none
    score = np.where(on, gap, match.gate).sum(axis=1)
    assigned = np.where(on, match.free[nearest], -1)[usable]  # (U, g) detection rows
    ways, which = np.unique(assigned, axis=0, return_inverse=True)
    which = which.reshape(-1)
    best = np.full(len(ways), np.inf)
    np.minimum.at(best, which, score[usable])
    active = np.zeros(model.nv, dtype=bool)
    active[[group.velocity[k] for k in sampled]] = True
    points: list[np.ndarray] = []
    point_rows: list[np.ndarray] = []
    for w in np.argsort(best, kind="stable"):
        if len(points) >= CHAINED_POINTS:
            break
        members = usable[which == w]
        X = match.samples[members] / spacing
        chosen = [int(np.argmin(score[members]))]
        apart = np.max(np.abs(X - X[chosen[0]]), axis=1)
        while len(chosen) < POINTS_PER_WAY and apart.max(initial=0.0) >= 1.5:
            chosen.append(int(np.argmax(apart)))
            apart = np.minimum(apart, np.max(np.abs(X - X[chosen[-1]]), axis=1))
        measured = np.full((len(rows), 2), np.nan)
        for marker, row in zip(group.markers, ways[w]):
            if row >= 0:
                measured[marker] = rings.centres[row]
        problem = Problem(measured, np.all(np.isfinite(measured), axis=1), active)
        found: list[np.ndarray] = []
        for c in chosen:
            start = q.copy()
            start[columns] = match.samples[members[c]]
            solution = solve_least_squares(
                model, ctx.camera, problem, model.pinocchio_from_configuration(start),
                noise_px=0.5 * ctx.inlier_px, max_iterations=20, tolerance_px=1e-2,
            )  # fmt: skip
            if float(problem.marker_errors(solution.reprojection).max()) > ctx.inlier_px:
                continue
            point = model.configuration_from_pinocchio(solution.reprojection.q_pin)[columns]
            if not any(np.max(np.abs(point - p) / spacing) < 0.5 for p in found):
                found.append(point)
        points += found
        point_rows += [ways[w]] * len(found)
    loose = np.array([u > 2 * int(np.count_nonzero(r >= 0)) for r in point_rows], dtype=bool)
    return Curve(columns, np.array(points).reshape(-1, u), np.array(point_rows, dtype=np.intp).reshape(-1, g),
                  spacing, loose)  # fmt: skip


def curve_steps(ctx: Context, q: np.ndarray, curve: Curve, markers: np.ndarray) -> np.ndarray:
    """Per point of a curve, how far ``markers`` move [m] to its nearest neighbour along the same way.

    Zero for isolated solutions (a ring's two coordinates fixing the link's joints) and for a way with
    one point; the child's loci from a point cover half of that on either side.
    """
    steps = np.zeros(len(curve.points))
    if not curve.loose.any():
        return steps
    moved = marker_loci(ctx, q, curve.columns, curve.points, markers)[0]  # (M, g, 3)
    X = curve.points / curve.spacing
    for m in np.flatnonzero(curve.loose):
        same = np.flatnonzero(np.all(curve.rows == curve.rows[m], axis=1))
        same = same[same != m]
        if len(same):
            n = same[int(np.argmin(np.max(np.abs(X[same] - X[m]), axis=1)))]
            steps[m] = float(np.linalg.norm(moved[n] - moved[m], axis=1).max())
    return steps
