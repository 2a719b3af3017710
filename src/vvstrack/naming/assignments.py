"""Namings as rows: which detection each model marker takes, and a link's assignments to free rings.

A naming is a row per model marker (the detection it takes, -1 for none); the per-detection names the
API returns are converted from and to it at the package's edge (:func:`rows_of`, :func:`names_of`).
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .records import Group

if TYPE_CHECKING:
    from .context import Context


def rows_of(ctx: Context, names: Sequence[str | None]) -> list[int]:
    """Detection row per model marker (-1: not named) of per-detection names."""
    rows = [-1] * len(ctx.model.marker_names)
    for row, name in enumerate(names):
        if name is not None:
            rows[ctx.model.marker_index[name]] = row
    return rows


def names_of(ctx: Context, rows: Sequence[int], k: int) -> tuple[str | None, ...]:
    """Per-detection names (None: unnamed) of ``k`` detections from a row per model marker."""
    names: list[str | None] = [None] * k
    for marker, row in enumerate(rows):
        if row >= 0:
            names[row] = ctx.model.marker_names[marker]
    return tuple(names)


def assignments(
    loci: np.ndarray,
    free: np.ndarray,
    gate: float,
    allowed: np.ndarray | None = None,
    most_only: bool = False,
    *,
    least: int = 1,
    most: int | None = None,
) -> Any:
    """Distinct assignments of a group's markers to free detections over the joint samples, best first.

    At each sample every marker takes its nearest detection inside the gate (the nearer of two markers
    keeps a detection both want), and, one marker at a time, its second nearest: between coarse samples the
    nearest detection of a marker can be a ring of another link passing close to the right one.

    Args:
        loci: (S, g, 2) the group's markers in the image at each joint sample [px].
        free: (F, 2) the free detections [px].
        gate: largest distance of a detection to a marker's locus point [px].
        allowed: (S, g, F) which detections may take each marker at each sample (their own 3D agrees).
        most_only: return only the largest number of markers matched (an int).
        least: only assignments matching this many markers at least.
        most: at most this many assignments (the best).

    Returns:
        (markers matched, their total distance, the best sample, detection index per marker or -1), each
        assignment once, best first: by total distance plus the gate for each marker left unmatched.
    """
    S, g = loci.shape[:2]
    offset = loci[:, :, None, :] - free[None, None, :, :]
    distance = np.sqrt(np.einsum("sgfk,sgfk->sgf", offset, offset))  # (S, g, F)
    distance = np.where(np.isfinite(distance), distance, np.inf)
    if allowed is not None:
        distance = np.where(allowed, distance, np.inf)
    distance = np.where(distance <= gate, distance, np.inf)
    if distance.shape[2] > 1:
        two = np.argpartition(distance, 1, axis=2)[..., :2]  # (S, g, 2) the two nearest, unordered
        near = np.take_along_axis(distance, two, axis=2)
        swap = near[..., 1] < near[..., 0]
        two[swap] = two[swap][:, ::-1]
        near[swap] = near[swap][:, ::-1]
    else:
        two = np.zeros((S, g, 1), dtype=np.intp)
        near = distance[..., :1]
    chosen = np.where(np.isfinite(near[..., 0]), two[..., 0], -1)
    gap = near[..., 0]
    variants = [(np.arange(S), chosen, gap)]
    if not most_only and near.shape[2] > 1:
        for m in range(g):  # marker m on its second nearest
            second = np.flatnonzero(np.isfinite(near[:, m, 1]))
            if len(second):
                other, other_gap = chosen[second].copy(), gap[second].copy()
                other[:, m], other_gap[:, m] = two[second, m, 1], near[second, m, 1]
                variants.append((second, other, other_gap))
    samples = np.concatenate([v[0] for v in variants])
    chosen = np.concatenate([v[1] for v in variants])
    gap = np.concatenate([v[2] for v in variants])
    # two markers of the group on one detection: the nearer keeps it
    for a, b in itertools.combinations(range(g), 2):
        clash = (chosen[:, a] >= 0) & (chosen[:, a] == chosen[:, b])
        loser = np.where(gap[:, a] <= gap[:, b], b, a)
        chosen[clash, loser[clash]] = -1
    count = (chosen >= 0).sum(axis=1)
    if most_only:
        return int(count.max(initial=0))
    total = np.where(chosen >= 0, gap, 0.0).sum(axis=1)
    # a marker left without a ring costs as much as one at the gate's edge (a gated assignment's miss cost):
    # a link half hidden behind another is not outranked by an assignment that gives its hidden markers the
    # other link's rings
    score = total + gate * (g - count)
    best = np.flatnonzero(count >= max(least, 1))
    best = best[np.argsort(score[best], kind="stable")]
    if most is not None:  # the first distinct ones in order: fewer than all of them, and no sort of the rows
        found: dict[tuple[int, ...], tuple] = {}
        for r in best:
            key = tuple(int(x) for x in chosen[r])
            if key not in found:
                found[key] = (int(count[r]), float(total[r]), int(samples[r]), key)
                if len(found) >= most:
                    break
        return list(found.values())
    _, first = np.unique(chosen[best], axis=0, return_index=True)
    return [(int(count[r]), float(total[r]), int(samples[r]), tuple(int(x) for x in chosen[r]))
            for r in best[np.sort(first)]]  # fmt: skip


def applied(
    option: tuple,
    group: Group,
    columns: list[int],
    samples: np.ndarray,
    free: np.ndarray,
    rows: Sequence[int],
    q: np.ndarray,
) -> tuple[list[int], np.ndarray]:
    """A copy of ``rows`` and of the user configuration q with a link's assignment written in (:func:`apply_option`)."""
    trial, start = list(rows), q.copy()
    apply_option(option, group, columns, samples, free, trial, start)
    return trial, start


def apply_option(
    option: tuple,
    group: Group,
    columns: list[int],
    samples: np.ndarray,
    free: np.ndarray,
    rows: list[int],
    start: np.ndarray,
) -> None:
    """Write a link's assignment (an :func:`assignments` entry) into ``rows``, its sample into ``start``."""
    _, _, sample, chosen = option
    for marker, index in zip(group.markers, chosen):
        rows[marker] = int(free[index]) if index >= 0 else -1
    start[columns] = samples[sample]


def is_sub_naming(rows: tuple[int, ...], bigger: tuple[int, ...]) -> bool:
    """Every marker ``rows`` names is named the same in ``bigger``."""
    return all(r < 0 or r == b for r, b in zip(rows, bigger))


def same_naming(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
    """The two namings (detection per marker) give no detection two different names."""
    name_a = {row: marker for marker, row in enumerate(a) if row >= 0}
    name_b = {row: marker for marker, row in enumerate(b) if row >= 0}
    return all(name_b.get(row, marker) == marker for row, marker in name_a.items())
