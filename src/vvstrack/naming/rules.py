"""The acceptance rules: when a naming, a link or a pair of links is trusted, as named predicates.

Each rule was added for a pose where a naming without it came out wrong; each is a predicate here so
that a test can switch it off and show that pose named wrongly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from .. import _core
from ..estimate.checks import chi_square_quantile
from ..geometry import facing_camera
from .assignments import apply_option, same_naming
from .fit import fit
from .links import LINK_OPTIONS, link_options, sampled_joints, what_is_known
from .records import Candidate, Group, Knowledge, Rings

if TYPE_CHECKING:
    from .context import Context


#: A link is named only if each joint of its chain is then checked: the redundancy numbers of the named
#: rows that move it reach the core's threshold (the estimator's rule for ``ok``; two rings fixing a wrist's
#: two axes and a shoulder left loose sum to 0: any naming would fit them).
CHECKED = _core.CHECKED_REDUNDANCY
#: A link whose rings over-determine its new joints by fewer coordinates than this is named only if no
#: other link not yet named can reach its rings.
STRONG_REDUNDANCY = 4
#: With the rings' 3D, a naming of this share of the rings in view, and at least this many, is decisive
#: (when its residual fits the noise).
DECISIVE_SHARE = 0.5
DECISIVE_RINGS = 8
#: Redundant coordinates a naming from centres alone needs to be trusted when the search was cut short.
TRUSTED_DOF = 6


def is_decisive(ctx: Context, candidate: Candidate, rings: Rings) -> bool:
    """A naming that no rival is searched beyond (a few more base poses, :data:`RIVAL_TRIES`).

    Every ring in view named, checked by the rings' 3D or by enough redundant coordinates; or, with the
    rings' 3D, half of them (:data:`DECISIVE_SHARE`, and at least :data:`DECISIVE_RINGS`) with a residual
    that fits the detector's noise: a humanoid
    always shows rings that cannot be named (one ring on a shoulder's three joints), and a rival base pose
    would have to explain as many rings, each where its own 3D puts it.
    """
    k = len(rings.centres)
    if candidate.n == min(k, len(ctx.model.markers)):
        return rings.positions is not None or candidate.dof >= TRUSTED_DOF
    return (
        rings.positions is not None
        and candidate.n >= max(DECISIVE_RINGS, DECISIVE_SHARE * k)
        and fits_the_noise(ctx, candidate)  # a ring of another link forced in within the inlier distance shows
    )


def fits_the_noise(ctx: Context, candidate: Candidate) -> bool:
    """The naming's residual passes the chi-square test with the detector's noise (false alarm 1e-4)."""
    return candidate.cost / ctx.pixel_sigma**2 <= chi_square_quantile(candidate.dof, 1e-4)


def seen_between(ctx: Context, rings: Rings, candidate: Candidate, group: Group) -> bool:
    """Whether a link between the group's and the named ones, none of its rings named, would be seen.

    A foot named through a shin none of whose rings is named has the knee free: the foot's rings fit
    wherever the shin can put them (the other foot's). Then the shin's markers must be hidden or turned
    away at the solution, or one of them have a ring where it is (the shin seen, not named yet: which of
    its markers the camera sees is predicted less surely, by their centres alone).
    """
    rows = candidate.rows
    between = [
        other.markers
        for other in ctx._groups
        if len(other.chain) < len(group.chain)
        and group.chain[: len(other.chain)] == other.chain
        and all(rows[m] < 0 for m in other.markers)
    ]
    if not between:
        return False
    markers = np.concatenate(between)
    expected = ctx.expected(candidate.q_pin)[markers]
    if not expected.any():
        return False
    pixels = ctx.camera.project(ctx.model.core.marker_positions(candidate.q_pin)[markers[expected]])
    gap = np.linalg.norm(pixels[:, None, :] - rings.centres[None, :, :], axis=2).min(axis=1)
    return bool(np.all(gap > ctx.inlier_px))


def hidden_by(ctx: Context, rows: Sequence[int], q_pin: np.ndarray, group: Group) -> list[int]:
    """The named markers of other links that the group's own link hides at q_pin."""
    own = set(group.markers.tolist())
    named = [marker for marker, row in enumerate(rows) if row >= 0 and marker not in own]
    links = [link for link, chain in ctx.link_chains.items() if tuple(chain) == group.chain]
    if not named or not links:
        return []
    positions, _ = ctx.model.marker_poses(q_pin, named)
    hidden = ctx.model.surfaces.hidden(ctx.model, q_pin, positions, links)
    return [marker for marker, behind in zip(named, hidden) if behind]


def seen_part(ctx: Context, rings: Rings, candidate: Candidate) -> Candidate | None:
    """The candidate without the links of its named markers the camera cannot see (:func:`unseen_markers`).

    A marker hidden behind a link the naming places says that one of the two links is named wrongly
    (a hand's ring named for a leg puts the leg before the hand's other ring), and nothing says which:
    both go, the hidden marker's link and the links that hide it (a base marker goes alone, and the
    base stays). The rest is solved again and kept if it still fits and shows no other hidden marker
    (None if not, or if no more than three rings are left).
    """
    unseen = unseen_markers(ctx, candidate)
    if not unseen:
        return candidate
    model = ctx.model
    positions = model.marker_poses(candidate.q_pin, unseen)[0]
    chains = {model.marker_chains[m] for m in unseen}
    for link, chain in ctx.link_chains.items():
        if chain and model.surfaces.hidden(model, candidate.q_pin, positions, [link]).any():
            chains.add(tuple(chain))  # a link before a hidden marker
    chains.discard(())
    dropped = {m for m, chain in enumerate(model.marker_chains) if chain in chains} | set(unseen)
    rows = tuple(-1 if m in dropped else row for m, row in enumerate(candidate.rows))
    if sum(r >= 0 for r in rows) <= 3:
        return None
    fitted = fit(ctx, rings, rows, candidate.q_pin)
    if fitted is None or unseen_markers(ctx, fitted):
        return None
    fitted.ambiguous = candidate.ambiguous
    return fitted


def unseen_markers(ctx: Context, candidate: Candidate) -> list[int]:
    """The named markers the camera cannot see at the candidate's configuration.

    Turned away from it, or hidden by a link the named rings place (every joint of its chain moves a
    named ring): a link whose joints no ring observes is anywhere, and where it is solved says nothing.
    """
    model = ctx.model
    named = [marker for marker, row in enumerate(candidate.rows) if row >= 0]
    observed = {joint for marker in named for joint in model.marker_chains[marker]}
    positions, normals = model.marker_poses(candidate.q_pin, named)
    unseen = ~facing_camera(positions, normals, ctx.expected.max_view_angle_deg)
    placed = [link for link, chain in ctx.link_chains.items() if set(chain) <= observed]
    if placed:
        unseen |= model.surfaces.hidden(model, candidate.q_pin, positions, placed)
    return [marker for marker, hidden in zip(named, unseen) if hidden]


def best_of(ctx: Context, fits: list[Candidate]) -> tuple[Candidate | None, Candidate | None]:
    """The fit naming most markers at the lowest cost, and a rival that names as many as well (or None).

    Most markers first: a link's rings dropped fit better. A rival gives some ring another name and
    fits within the ambiguity margin of the best. (None, None) when nothing fits.
    """
    if not fits:
        return None, None
    fits = sorted(fits, key=lambda c: (-c.n, c.cost))
    best = fits[0]
    rivals = [f for f in fits[1:] if f.n == best.n and not same_naming(best.rows, f.rows)]
    if rivals and (rivals[0].cost - best.cost) / ctx.pixel_sigma**2 < ctx.ambiguity_chi2:
        return best, rivals[0]
    return best, None


def over_determines(redundancy: int) -> bool:
    """Whether rings give more coordinates than the directions they newly fix (``redundancy`` > 0).

    ``redundancy``: twice the link's rings less those directions; one ring on a link whose two joints no
    named ring observes fits under any name.
    """
    return redundancy > 0


def within_the_noise(ctx: Context, best: Candidate, cost: float, redundancy: int) -> bool:
    """Whether a link's rings raise the naming's residual from ``cost`` by no more than the noise allows.

    The chi-square test over their ``redundancy`` (false alarm 1e-4): an arm's ring standing in for a
    hidden hip ring raises it more.
    """
    return (best.cost - cost) / ctx.pixel_sigma**2 <= chi_square_quantile(redundancy, 1e-4)


def every_joint_checked(knowledge: Knowledge, velocity: Sequence[int]) -> bool:
    """Whether each joint (its ``velocity`` columns) is checked by a redundant ring.

    The redundancy numbers of the named rows moving it reach :data:`CHECKED` (two rings fixing a wrist's
    two axes exactly sum to 0: any naming would fit them).
    """
    return not np.any(knowledge.checks[list(velocity)] < CHECKED)


def pair_checked(
    ctx: Context, best: Candidate, cost: float, redundancy: int, velocity: Sequence[int]
) -> Knowledge | None:
    """What two links named together tell, if they pass the growth's rules for a link (None if not).

    Their rings raise the residual from ``cost`` by no more than the noise over their ``redundancy``, no
    named ring is hidden at the naming (nor turned away), and every joint of their chains (``velocity``)
    is then checked by a redundant ring.
    """
    if not over_determines(redundancy) or not within_the_noise(ctx, best, cost, redundancy):
        return None  # rings any naming fits, or that raise the residual beyond the noise (stand-ins)
    if unseen_markers(ctx, best):
        return None  # a ring named where a link the naming places hides its marker, or the two hide one
    grown = what_is_known(ctx, best.rows, best.q_pin)
    if not every_joint_checked(grown, velocity):
        return None  # a joint fixed exactly by these rings: any naming would fit it
    return grown


def is_contested(
    ctx: Context,
    taken: list[int],
    others: Sequence[Group],
    most: int,
    rings: Rings,
    rows: list[int],
    q: np.ndarray,
    knowledge: Knowledge,
) -> bool:
    """Whether one of the ``others`` (links not named yet), drawn over ``most`` joints at most, fits ``taken``.

    Fitting: one of its assignments that takes one of those rings solves with everything named.
    """
    model = ctx.model
    for other in others:
        loose = sampled_joints(ctx, other, knowledge)
        if len(loose) > most:
            continue
        columns, samples, free, options = link_options(ctx, rings, rows, q, other, loose)
        solved = 0
        for option in options:
            trial, start = list(rows), q.copy()
            apply_option(option, other, columns, samples, free, trial, start)
            if not any(trial[marker] in taken for marker in other.markers):
                continue
            if fit(ctx, rings, tuple(trial), model.pinocchio_from_configuration(start)) is not None:
                return True
            solved += 1
            if solved >= LINK_OPTIONS:
                break
    return False
