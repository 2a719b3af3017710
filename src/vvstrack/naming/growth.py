"""Growth along the kinematic tree: the joint-dependent markers added a link at a time.

From a base naming (or the tracked naming), the link with the fewest unknown joints first: its loci are
matched to the free rings, its best assignments solved with everything named, and the link named only
if it passes the acceptance rules (:mod:`vvstrack.naming.rules`). Two links that could each have the
other's rings are named together (:func:`contested_pair`), a link its rings cannot fix with its child
(:mod:`vvstrack.naming.chained`).
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING, Sequence

import numpy as np

from . import rules
from .assignments import applied, apply_option
from .chained import grow_chained
from .fit import fit, fit_trials
from .links import (
    LINK_OPTIONS,
    PAIRED_OPTIONS,
    link_options,
    sampled_joints,
    undetermined_directions,
    what_is_known,
    witnesses,
)
from .records import Budget, Candidate, Group, Knowledge, Rings
from .rules import STRONG_REDUNDANCY

if TYPE_CHECKING:
    from .context import Context


def grow(
    ctx: Context,
    rings: Rings,
    base_rows: tuple[int, ...],
    q_pin: np.ndarray,
    groups: Sequence[Group] | None = None,
    budget: Budget | None = None,
    in_pairs: bool = False,
) -> tuple[tuple[int, ...], np.ndarray, tuple[str, ...], int, Candidate | None]:
    """Add the joint-dependent markers a link at a time, the link with the fewest unobserved joints first.

    A link's loci are drawn over its joints that no named ring observes yet, the others at the
    configuration solved so far, so a limb's segment is found along its own joint alone once its
    parent is named, however deep in the tree it is. Each of the link's distinct assignments that
    explain most of its markers is solved with everything named; the link is named only if one fits
    clearly better than the others and its rings over-determine the joints they newly observe (one ring
    on two unobserved joints fits under any name). A link left unnamed is tried again when a joint of its
    chain becomes observed. ``groups``: the links to grow, in the order that breaks ties (default: the
    tree's); ``budget``: stop when it is spent. With ``in_pairs``, a link its own rings cannot fix is also
    named together with a child link (:func:`grow_chained`), and ``groups`` were each tried already at q_pin
    (a naming grown on from the first pass of the search): they are tried again only once more is known.

    Returns:
        The naming, the configuration to solve it from, the markers left unnamed as ambiguous, the
        number of solves spent, and the solved candidate of the last link added (None if none was).
    """
    model = ctx.model
    rows = list(base_rows)
    unsure: dict[int, list[str]] = {}
    solves = 0
    last: Candidate | None = None
    q = model.configuration_from_pinocchio(q_pin)
    pending = list(ctx._groups if groups is None else groups)
    knowledge = what_is_known(ctx, rows, q_pin)
    initial = fit(ctx, rings, tuple(rows), q_pin, check=False) if sum(r >= 0 for r in rows) >= 3 else None
    cost = initial.cost if initial is not None else 0.0  # of the naming so far [px^2]
    # link -> (joints its loci were drawn over, named rings moved by its joints) when last tried; None: named
    tried: dict[int, tuple[int, int] | None] = {}
    contested: dict[int, list[int]] = {}  # links left unnamed because another link could have their rings
    paired: set[tuple[int, int, int]] = set()  # pairs of them solved together, with so many rings named
    chained: set[tuple[int, int, int]] = set()  # (parent, child, rings named) grown together already
    if in_pairs:  # each link tried already with what is known now
        for i, group in enumerate(pending):
            tried[i] = (len(sampled_joints(ctx, group, knowledge)), -witnesses(ctx, rows, group))
    while True:
        choice = None
        if budget is not None and budget.spent():
            break  # what is named so far
        for i, group in enumerate(pending):
            if i in tried and tried[i] is None:
                continue
            sampled = sampled_joints(ctx, group, knowledge)
            state = (len(sampled), -witnesses(ctx, rows, group))
            if (i not in tried or state < tried[i]) and (choice is None or len(sampled) < len(choice[1])):
                choice = (i, sampled, state)  # not tried yet, or tried before with less known
        if choice is None:
            pair = contested_pair(ctx, rings, rows, q, pending, contested, paired, knowledge, cost)
            if pair is None and in_pairs:
                pair = grow_chained(ctx, rings, rows, q, pending, tried, knowledge, cost, chained, budget)
            if pair is None:
                break
            best, spent, members, knowledge = pair
            solves += spent
            for i in members:
                tried[i] = None
                unsure.pop(i, None)
                contested.pop(i, None)
            rows = list(best.rows)
            q = model.configuration_from_pinocchio(best.q_pin)
            last = best
            cost = best.cost
            continue
        i, sampled, tried[i] = choice
        group = pending[i]
        undetermined = undetermined_directions(ctx, group, sampled, knowledge)
        columns, samples, free, options = link_options(ctx, rings, rows, q, group, sampled)
        # an assignment of too few rings to over-determine what they newly observe is never named, nor a
        # rival of one that is (a rival names as many): not solved
        options = [option for option in options if rules.over_determines(2 * option[0] - undetermined)]
        trials = (applied(option, group, columns, samples, free, rows, q) for option in options[:LINK_OPTIONS])
        fits, spent = fit_trials(ctx, rings, trials, group.markers)  # the best distinct assignments
        solves += spent
        best, rival = rules.best_of(ctx, fits)
        if best is None:
            continue
        if rival is not None:
            either = [m for m in group.markers if best.rows[m] >= 0 or rival.rows[m] >= 0]
            unsure[i] = [model.marker_names[m] for m in either]
            continue  # two namings of this link fit as well: leave its rings unnamed
        added = [m for m in group.markers if best.rows[m] >= 0]
        redundancy = 2 * len(added) - undetermined
        if not rules.over_determines(redundancy):
            continue  # rings that any naming would fit: no redundancy for the joints they newly observe
        if not rules.within_the_noise(ctx, best, cost, redundancy):
            continue  # the rings raise the residual beyond the noise: a stand-in (an arm's ring before a hip)
        if rules.seen_between(ctx, rings, best, group):
            continue  # named through a link none of whose rings is named, that the camera would see there
        taken = [best.rows[m] for m in added]
        others = [g for h, g in enumerate(pending) if h != i and tried.get(h, ()) is not None]  # not named yet
        if redundancy < STRONG_REDUNDANCY and rules.is_contested(
            ctx, taken, others, len(sampled), rings, rows, q, knowledge
        ):
            unsure[i] = [model.marker_names[m] for m in added]
            contested[i] = sampled
            continue  # another link as loose, not named yet, could have these rings (a leg crossing the other)
        grown = what_is_known(ctx, best.rows, best.q_pin)
        if not rules.every_joint_checked(grown, group.velocity):
            continue  # a joint of its chain fixed exactly by these rings: any naming would fit it
        unsure.pop(i, None)
        contested.pop(i, None)
        tried[i] = None
        rows = list(best.rows)
        q = model.configuration_from_pinocchio(best.q_pin)
        knowledge = grown
        last = best
        cost = best.cost
        hidden = rules.hidden_by(ctx, rows, best.q_pin, group)
        if hidden:  # named after another link's rings where they would be: the link now hides them
            for marker in [*hidden, *group.markers]:
                rows[marker] = -1
            refit = fit(ctx, rings, tuple(rows), best.q_pin)
            solves += 1
            if refit is None:
                break
            tried.pop(i)  # the link again, the rings it stands before freed
            cost = refit.cost
            q = model.configuration_from_pinocchio(refit.q_pin)
            knowledge = what_is_known(ctx, rows, refit.q_pin)
            last = None
    ambiguous = tuple(name for names in unsure.values() for name in names)
    return tuple(rows), model.pinocchio_from_configuration(q), ambiguous, solves, last


def contested_pair(
    ctx: Context,
    rings: Rings,
    rows: list[int],
    q: np.ndarray,
    pending: list[Group],
    contested: dict[int, list[int]],
    paired: set[tuple[int, int, int]],
    knowledge: Knowledge,
    cost: float,
) -> tuple[Candidate, int, tuple[int, int], Knowledge] | None:
    """Two links that could each have the other's rings (two thighs), named together if clearly best.

    Their best assignments are solved in pairs that share no ring; the pair is named only if no other
    pairing with as many rings fits as well and the rings of both over-determine the joints they newly
    observe. Returns (the solved naming, solves spent, the two links, what it tells), or None.
    """
    named = sum(r >= 0 for r in rows)
    solves = 0
    for i, j in itertools.combinations(sorted(contested), 2):
        if (i, j, named) in paired or len(pending[i].chain) != len(pending[j].chain):
            continue  # tried already, or not two limbs' corresponding segments
        paired.add((i, j, named))
        links = []
        for h in (i, j):
            group = pending[h]
            columns, samples, free, options = link_options(ctx, rings, rows, q, group, contested[h])
            links.append((group, columns, samples, free, options[:PAIRED_OPTIONS]))
        trials = []
        for first, second in itertools.product(links[0][4], links[1][4]):
            trial, start = list(rows), q.copy()
            for (group, columns, samples, free, _), option in zip(links, (first, second)):
                apply_option(option, group, columns, samples, free, trial, start)
            taken = [trial[m] for g in (links[0][0], links[1][0]) for m in g.markers if trial[m] >= 0]
            if len(taken) == len(set(taken)):  # not the same ring for both links
                trials.append((trial, start))
        fits, spent = fit_trials(ctx, rings, trials, np.concatenate([links[0][0].markers, links[1][0].markers]))
        solves += spent
        best, rival = rules.best_of(ctx, fits)
        if best is None or rival is not None:
            continue
        added = [m for g in (links[0][0], links[1][0]) for m in g.markers if best.rows[m] >= 0]
        columns = {g.velocity[k] for h, (g, *_) in zip((i, j), links) for k in contested[h]}
        redundancy = 2 * len(added) - sum(not knowledge.support[c] for c in columns)
        grown = rules.pair_checked(ctx, best, cost, redundancy, (*pending[i].velocity, *pending[j].velocity))
        if grown is None:
            continue
        return best, solves, (i, j), grown
    return None
