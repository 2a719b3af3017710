"""Prediction and gating while tracking: the markers projected at the last estimate, assigned to rings.

An optimal assignment (Hungarian, scipy) inside a gate smaller than half the distance between any two
predicted markers, so two markers never swap; a marker with several rings in its gate is named by the
fit of the whole configuration, or left unnamed when its candidates fit as well.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from .assignments import names_of
from .fit import fit
from .records import Rings
from .results import Naming

if TYPE_CHECKING:
    from .context import Context


def predict(ctx: Context, q: np.ndarray) -> np.ndarray:
    """:meth:`Associator.predict`: the markers projected at q, kept for a read-only q (a State's)."""
    last = ctx.last_prediction
    if last is not None and last[0] is q:  # the tracker predicts at one state's q twice a frame
        return last[1].copy()
    q_pin = ctx.model.pinocchio_from_configuration(q)
    positions = ctx.model.core.marker_positions(q_pin)
    pixels = ctx.camera.project(positions)
    pixels[~ctx.expected(q_pin, positions)] = np.nan
    if not q.flags.writeable:  # a State's q never changes: its prediction can be kept
        ctx.last_prediction = (q, pixels.copy())
    return pixels


def track(ctx: Context, centres: np.ndarray, q: np.ndarray, unsure: Sequence[int] = ()) -> Naming:
    """:meth:`Associator.track`: the optimal assignment in the gate, contested markers resolved by fits."""
    centres = np.asarray(centres, float).reshape(-1, 2)
    predicted = predict(ctx, q)
    predicted[list(unsure)] = np.nan
    rows, contested = assign(ctx, centres, predicted)
    withheld = []
    for marker, candidates in contested.items():
        rows = resolve(ctx, centres, rows, marker, candidates, q)
        if rows[marker] < 0:
            withheld.append(ctx.model.marker_names[marker])
    return Naming(names_of(ctx, rows, len(centres)), tuple(withheld))


def tracking_gate(ctx: Context, predicted: np.ndarray) -> float:
    """The tracking gate [px]: ``gate_px``, or less than half the distance between two predicted markers."""
    finite = predicted[np.all(np.isfinite(predicted), axis=1)]
    gate = ctx.gate_px
    if len(finite) > 1:
        separation = np.linalg.norm(finite[:, None] - finite[None], axis=2)
        separation[np.diag_indices(len(finite))] = np.inf
        gate = min(gate, 0.45 * float(separation.min()))
    return gate


def assign(ctx: Context, centres: np.ndarray, predicted: np.ndarray) -> tuple[list[int], dict[int, list[int]]]:
    """Detection per marker (-1: none), and the markers with several detections in their gate."""
    rows = [-1] * len(predicted)
    seen = np.flatnonzero(np.all(np.isfinite(predicted), axis=1))
    if not len(centres) or not len(seen):
        return rows, {}
    gate = tracking_gate(ctx, predicted)
    distance = np.linalg.norm(centres[:, None, :] - predicted[None, seen, :], axis=2)
    inside = distance <= gate
    cost = np.where(inside, distance, 1e6)
    detection, marker = linear_sum_assignment(cost)
    for d, m in zip(detection, marker):
        if inside[d, m]:
            rows[int(seen[m])] = int(d)
    contested = {
        int(seen[m]): [int(d) for d in np.flatnonzero(inside[:, m])] for m in np.flatnonzero(inside.sum(axis=0) > 1)
    }
    return rows, contested


def resolve(
    ctx: Context, centres: np.ndarray, rows: list[int], marker: int, candidates: list[int], q: np.ndarray
) -> list[int]:
    """Name ``marker`` with the candidate detection whose whole-configuration fit is best, if clearly best."""
    taken = {row for m, row in enumerate(rows) if row >= 0 and m != marker}
    costs = []
    start = ctx.model.pinocchio_from_configuration(q)
    for candidate in candidates:
        if candidate in taken:
            continue
        trial = list(rows)
        trial[marker] = candidate
        fitted = fit(ctx, Rings(centres, None), tuple(trial), start, check=False)
        if fitted is not None:
            costs.append((fitted.cost, candidate))
    rows = list(rows)
    costs.sort()
    if not costs or (len(costs) > 1 and (costs[1][0] - costs[0][0]) / ctx.pixel_sigma**2 < ctx.ambiguity_chi2):
        rows[marker] = -1  # two candidates explain the frame as well: no name rather than a guess
    else:
        rows[marker] = costs[0][1]
    return rows


def verify(
    ctx: Context, centres: np.ndarray, rows: tuple[int, ...], q: np.ndarray
) -> tuple[list[int], tuple[str, ...]]:
    """A found naming checked as tracking checks it.

    A marker with another detection in its gate is named by the fit of the whole configuration, or
    left unnamed when both fit as well.
    """
    rows = list(rows)
    _, contested = assign(ctx, centres, predict(ctx, q))
    unsure = []
    for marker, candidates in contested.items():
        if rows[marker] < 0:
            continue
        resolved = resolve(ctx, centres, rows, marker, candidates, q)
        if resolved[marker] != rows[marker]:
            unsure.append(ctx.model.marker_names[marker])
        rows = resolved
    return rows, tuple(unsure)
