"""The start-up search's driver: base namings grown along the tree within a budget, then ranked.

It owns the loop over base namings, the budget (solved hypotheses and CPU time) and the early stop, the
second pass that grows the best namings on in pairs, and the ranking; :func:`extend` is the same growth
started from a tracked naming.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..detect.detections import Detections
from ..status import Status
from . import rules
from .assignments import assignments, is_sub_naming, names_of, rows_of, same_naming
from .base_namings import base_namings, fit_base, symmetric_rival
from .base_poses import base_hypotheses, q_pin_at
from .fit import fit
from .growth import grow
from .links import at_pose
from .records import Budget, Candidate, Group, Pose, Rings
from .results import Association
from .tracking import verify

if TYPE_CHECKING:
    from .context import Context


#: The search's pruning bound draws the loci of links this many joints from the base at most (deeper
#: chains' loci over all their joints cost more than they prune).
TIGHTENED_CHAIN = 3
#: Base poses still grown once a decisive naming is found (a rival must name as many rings).
RIVAL_TRIES = 3
#: The share of the budget the search's first pass may use before the best namings are grown on in pairs.
GROWN_SHARE = 0.5


def search(ctx: Context, detections: Detections, budget_s: float | None = None, *, strict: bool = False) -> Association:
    """:meth:`Associator.search`: base namings grown along the tree while the budget lasts, then ranked.

    Base namings are tried the best first (after those tried by a search that ran out, which resumes),
    skipped when they cannot rival a naming found, grown once each; the best namings are then grown on in
    pairs; the naming that explains most rings at the lowest residual, every named ring in view, wins.
    """
    k = len(detections)
    centres = detections.centres
    rings = Rings.of(detections)
    if k < 3 or len(ctx.anchors) < 3:
        return Association((None,) * k, Status.LOST)
    ctx.build_tables()  # once per model: not the frame's search, so not on its budget
    budget = Budget(ctx.max_hypotheses, ctx.budget_s if budget_s is None else float(budget_s))
    # base namings implied by the pose hypotheses, the best first, each once
    R, t = base_hypotheses(ctx, detections, budget)
    ordered = list(base_namings(ctx, rings, R, t).items())  # naming -> its pose in (R, t)
    if ctx.resume and ctx.resume < len(ordered):  # the last search ran out: begin where it stopped
        ordered = ordered[ctx.resume :] + ordered[: ctx.resume]
    candidates: dict[tuple[int, ...], Candidate] = {}
    valid: list[tuple[int, ...]] = []
    consistent: list[tuple[int, ...]] = []  # those of them whose residual fits the detector's noise
    grown_bases: set[tuple[int, ...]] = set()
    best_n = 0
    tried = 0
    grown = strict  # a naming was grown this search: until then the budget does not stop it, so that a
    # search whose base poses alone use up the budget still moves on (the next one resumes after it)
    rivals_left = RIVAL_TRIES  # growths still tried once a decisive naming is found
    limbs_named = False  # a naming named a ring beyond its base's: until then the first pass goes on (a
    # base naming that grew nothing is nearly always a wrong pose's, which pairs do not mend)
    for base_rows, pose in ordered:
        if budget.spent() and grown:
            break
        if limbs_named and not strict and time.thread_time() - budget.start > GROWN_SHARE * budget.seconds:
            budget.truncated = True  # the rest of the budget for growing the best namings on in pairs
            break
        if rivals_left <= 0:
            budget.truncated = True  # the rest is not tried: the best is trusted only if decisive
            break
        tried += 1
        q_pin = q_pin_at(ctx, R[pose], t[pose])
        named = sum(r >= 0 for r in base_rows)
        if named + min(k - named, len(ctx.model.markers) - len(ctx.anchors)) < best_n:
            continue  # cannot name as many markers as a solution already found
        if any(is_sub_naming(base_rows, bigger) for bigger in consistent):
            continue  # its base markers are named within a solution already found that fits the noise
        if best_n and reachable(ctx, rings, base_rows, q_pin, enough=best_n) < best_n:
            continue  # the loci of its joint markers reach too few detections to rival the best
        if budget.spent() and grown:
            break
        grown = True
        if any(rules.is_decisive(ctx, c, rings) for c in candidates.values()):
            rivals_left -= 1
        if named > 3:  # over-determined: the base markers alone must fit the noise
            base, spent = fit_base(ctx, rings, base_rows, q_pin)
            budget.hypotheses -= spent
            if base is None:
                continue
            base_rows, q_pin = base.rows, base.q_pin
        if base_rows in grown_bases:
            continue  # the same base naming as one grown already, once its worst ring was dropped
        grown_bases.add(base_rows)
        # the first growth runs whole; the others stop where the budget runs out (a part of a naming is
        # not a rival of a decisive one)
        candidate = grown_candidate(ctx, rings, base_rows, q_pin, ctx._groups, budget, stop=strict or bool(candidates))
        if candidate is None:
            continue
        rows = candidate.rows
        if rows in candidates or any(is_sub_naming(rows, bigger) for bigger in valid):
            continue
        candidates[rows] = candidate
        limbs_named |= candidate.n > sum(rows[m] >= 0 for m in ctx.anchors)
        valid.append(rows)
        if rules.fits_the_noise(ctx, candidate):
            consistent.append(rows)
        best_n = max(best_n, candidate.n)
    if candidates and not strict:
        grow_on_in_pairs(ctx, rings, candidates, budget)
    solved = ctx.max_hypotheses - budget.hypotheses
    complete = not budget.truncated
    if not candidates:
        ctx.resume = (ctx.resume + tried) % max(len(ordered), 1) if not complete else 0
        return Association((None,) * k, Status.LOST, hypotheses=solved, complete=complete)
    # a naming that gives a ring to a marker the camera could not see there (turned away, or behind a
    # link the naming places: a hand before a hip) loses the links of those markers
    seen = [rules.seen_part(ctx, rings, candidate) for candidate in candidates.values()]
    ranked = sorted((c for c in seen if c is not None), key=lambda c: (-c.n, c.cost))
    if not ranked:
        return Association((None,) * k, Status.LOST, hypotheses=solved, complete=complete)
    best = ranked[0]
    if not complete and not rules.is_decisive(ctx, best, rings):
        # the budget ran out before a rival could be ruled out: only a decisive naming is trusted. The next
        # search begins from the best base poses again (a naming was found there: the next frame may show
        # enough of its rings), unless this one resumed and found nothing better than rings of the base
        ctx.resume = 0 if best.n > len(ctx.anchors) else (ctx.resume + tried) % max(len(ordered), 1)
        return Association((None,) * k, Status.LOST, hypotheses=solved, complete=False)
    ctx.resume = 0
    gap = math.inf
    for other in ranked[1:]:
        if other.n < best.n:
            break
        if same_naming(best.rows, other.rows):
            continue
        gap = (other.cost - best.cost) / ctx.pixel_sigma**2
        break
    gap = min(gap, symmetric_rival(ctx, centres, best))
    q = ctx.model.configuration_from_pinocchio(best.q_pin)
    rows, unsure = verify(ctx, centres, best.rows, q)
    names = names_of(ctx, rows, k)
    status = Status.AMBIGUOUS if gap < ctx.ambiguity_chi2 else Status.OK
    error_px = math.sqrt(best.cost / best.n)
    return Association(names, status, q, error_px, gap, solved, best.ambiguous + unsure, complete)


def extend(ctx: Context, detections: Detections, names: Sequence[str | None], q: np.ndarray) -> Association | None:
    """:meth:`Associator.extend`: the growth from the tracked naming of the links with no ring named.

    The links' rings must then be solved with everything named and seen where they are named.
    """
    rows = rows_of(ctx, names)
    unnamed = sum(name is None for name in names)
    groups = [group for group in ctx._groups if all(rows[m] < 0 for m in group.markers)]
    if not unnamed or not groups or sum(r >= 0 for r in rows) < 3:
        return None
    rings = Rings.of(detections)
    named_before = sum(r >= 0 for r in rows)
    q_pin = ctx.model.pinocchio_from_configuration(q)
    grown, q_pin, ambiguous, _, _ = grow(ctx, rings, tuple(rows), q_pin, groups)
    rows = list(grown)
    if sum(r >= 0 for r in rows) <= named_before:
        return None
    candidate = fit(ctx, rings, tuple(rows), q_pin)
    if candidate is None or rules.unseen_markers(ctx, candidate):
        return None
    q_user = ctx.model.configuration_from_pinocchio(candidate.q_pin)
    error_px = math.sqrt(candidate.cost / candidate.n)
    extended = names_of(ctx, candidate.rows, len(names))
    return Association(extended, Status.OK, q_user, error_px, ambiguous_markers=ambiguous)


def grow_on_in_pairs(ctx: Context, rings: Rings, candidates: dict[tuple[int, ...], Candidate], budget: Budget) -> None:
    """The search's second pass: the namings found grown on with links named in pairs, the best first.

    A link its own rings cannot fix (one ring on a shoulder's three joints) is named with its child's
    rings (:func:`grow_chained`), which costs more than the first pass's links: only the best namings, while
    the budget lasts, and a few more once one is decisive (its rivals). A rival naming fewer than half
    the decisive one's rings is not grown on: it would have to more than double in pairs to rival it, and
    such a rival is nearly always a wrong base pose's naming, which pairs cost the most and gain nothing
    (the median search halved, ``bench/naming.py``). Skipped rivals still count as tried: the search is
    then not complete. A naming grown on replaces the one it grew from in ``candidates``.
    """
    rivals_left = RIVAL_TRIES
    for candidate in sorted(candidates.values(), key=lambda c: (-c.n, c.cost)):
        if budget.spent() or rivals_left <= 0:
            budget.truncated = True
            break
        decisive = [c.n for c in candidates.values() if rules.is_decisive(ctx, c, rings)]
        if decisive:
            rivals_left -= 1
            if 2 * candidate.n < max(decisive):
                continue  # too far behind to rival it
        groups = [group for group in ctx._groups if all(candidate.rows[m] < 0 for m in group.markers)]
        if not groups:
            continue
        grown = grown_candidate(ctx, rings, candidate.rows, candidate.q_pin, groups, budget, stop=True, in_pairs=True)
        if grown is not None and grown.n > candidate.n:
            del candidates[candidate.rows]
            grown.ambiguous = tuple(sorted(set(candidate.ambiguous) | set(grown.ambiguous)))
            candidates[grown.rows] = grown


def group_reach(
    ctx: Context, rings: Rings, rows: list[int] | tuple[int, ...], q: np.ndarray, group: Group, pose: Pose | None = None
) -> int:
    """How many of the group's markers its loci over its whole chain can give free rings at base pose q.

    With the rings' own 3D, a detection whose 3D is outside the sphere bounding the group's loci is not
    free for it (a distractor ring at another depth). ``pose``: :func:`at_pose` of the same rows and q,
    if the caller has it.
    """
    pose = pose or at_pose(ctx, rings, rows, q)
    free = pose.free
    if not len(free):
        return 0
    allowed = None
    in_camera = group.loci @ pose.R.T + pose.t  # (S, g, 3)
    if pose.points is not None and pose.tolerance is not None:  # a ring's 3D must be near its locus point
        offset = pose.points - (pose.R @ group.centre + pose.t)
        near = np.einsum("fk,fk->f", offset, offset) <= (group.radius + pose.tolerance) ** 2
        if not near.any():
            return 0
        free, points, tolerance = free[near], pose.points[near], pose.tolerance[near]
        gap = in_camera[:, :, None, :] - points  # (S, g, F, 3)
        allowed = np.einsum("sgfk,sgfk->sgf", gap, gap) <= tolerance**2
    loci = ctx.camera.project(in_camera.reshape(-1, 3)).reshape(len(group.samples), -1, 2)
    return assignments(loci, rings.centres[free], pose.gate, allowed, most_only=True)


def reachable(ctx: Context, rings: Rings, base_rows: tuple[int, ...], q_pin: np.ndarray, enough: int = 0) -> int:
    """An upper bound of the markers a base naming can grow to: its own and what the loci can reach.

    Each group's bound is first the cheap one, its marker count or the free rings whose own 3D lies
    in the sphere bounding its loci if fewer, then, group by group, what its loci can reach; as soon as
    the bound falls below ``enough`` (the best naming found so far) it is returned: the naming cannot
    rival the best, and the rest need not be computed.
    """
    q = ctx.model.configuration_from_pinocchio(q_pin)
    reach = sum(r >= 0 for r in base_rows)
    pose = at_pose(ctx, rings, base_rows, q)
    cheap = np.array([len(group.markers) for group in ctx._groups])
    if pose.points is not None and pose.tolerance is not None and len(ctx._groups):
        centres = ctx.group_centres @ pose.R.T + pose.t  # (G, 3)
        offset = pose.points[None, :, :] - centres[:, None, :]  # (G, F, 3)
        inside = np.einsum("gfk,gfk->gf", offset, offset) <= (ctx.group_radii[:, None] + pose.tolerance) ** 2
        cheap = np.minimum(cheap, inside.sum(axis=1))
    bound = reach + int(cheap.sum())
    for g in ctx.widest_first:  # the loosest cheap bounds are tightened first
        if bound < enough:
            break
        if cheap[g] and len(ctx._groups[g].chain) <= TIGHTENED_CHAIN:
            exact = group_reach(ctx, rings, base_rows, q, ctx._groups[g], pose=pose)
            bound -= int(cheap[g]) - exact
    return bound


def grown_candidate(
    ctx: Context,
    rings: Rings,
    base_rows: tuple[int, ...],
    q_pin: np.ndarray,
    groups: Sequence[Group],
    budget: Budget,
    stop: bool = False,
    in_pairs: bool = False,
) -> Candidate | None:
    """A base naming grown along ``groups`` and solved (None if it does not fit).

    With ``stop``, the growth ends where the budget runs out; with ``in_pairs``, the links are those tried
    already, and the growth begins with links named together with a child (:func:`grow_chained`).
    """
    rows, q_start, ambiguous, spent, grown = grow(
        ctx, rings, base_rows, q_pin, groups, budget if stop else None, in_pairs=in_pairs
    )
    budget.hypotheses -= spent
    if grown is not None and grown.rows == rows:
        candidate = grown  # the last link's solve was of the whole naming
    else:
        budget.hypotheses -= 1
        candidate = fit(ctx, rings, rows, q_start)
    if candidate is not None and rings.positions is None and not rules.fits_the_noise(ctx, candidate):
        return None  # from centres alone nothing else checks a naming: it must fit the noise
    if candidate is None:
        return None
    candidate.ambiguous = ambiguous
    return candidate
