"""The link groups and their loci: where each chain's markers can be over its joints' ranges.

Built once, on the first search (tracking never needs them). Polynomial in the chain's length: a chain's
full grid up to :data:`MOST_SAMPLES` samples, quasi-random samples within the limits beyond.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import numpy as np
import pinocchio as pin
from scipy.stats import qmc

from .records import Group

if TYPE_CHECKING:
    from .context import Context


#: About how many samples of a link's unobserved joints its loci are drawn at while growing a naming.
SUFFIX_SAMPLES = 1000
#: At most this many samples of one joint in a link's loci (a 2.4 rad range in steps of 0.05 rad).
MOST_PER_JOINT = 48
#: At most this many samples in any loci grid: a chain's full grid up to eight joints of four samples (the
#: humanoid's foot, chest to toe), quasi-random samples within the limits beyond (a 13-joint arm's full
#: grid would be 4^13 rows, 24 GB: ``tests/test_associate.py`` builds such a model under 1 GB).
MOST_SAMPLES = 4**8


def marker_groups(ctx: Context, at_origin: np.ndarray) -> list[Group]:
    """The joint-dependent markers grouped by their chain of joints, shortest chain first."""
    chains: dict[tuple[str, ...], list[int]] = {}
    for i, chain in enumerate(ctx.model.marker_chains):
        if chain:
            chains.setdefault(chain, []).append(i)
    ordered = sorted(chains.items(), key=lambda item: (len(item[0]), item[0]))
    return [link_group(ctx, chain, markers, at_origin) for chain, markers in ordered]


def link_group(
    ctx: Context, chain: tuple[str, ...], markers: Sequence[int], at_origin: np.ndarray, samples_per_group: int = 256
) -> Group:
    """Markers moved by ``chain``, with their loci over it and over each of its suffixes."""
    model = ctx.model
    columns = [7 + model.joint_names.index(name) for name in chain]
    axes = joint_axes(ctx, chain, samples_per_group, least=4)
    samples = sample_grid(axes)
    loci = marker_loci(ctx, at_origin, columns, samples, markers)[0]
    points = loci.reshape(-1, 3)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    radius = float(np.linalg.norm(points - centre, axis=1).max())
    if not is_full_grid(axes):  # samples, not a grid: the sphere must bound what they miss too
        reach = reach_sphere(ctx, markers, at_origin)
        if reach is not None:
            centre = reach[0]
            radius = max(reach[1], float(np.linalg.norm(points - centre, axis=1).max()))
    suffixes = []
    for u in range(len(chain) + 1):
        axes = joint_axes(ctx, chain[len(chain) - u :], SUFFIX_SAMPLES, least=2)
        grid = sample_grid(axes)
        suffix_columns = columns[len(columns) - u :]
        moved = marker_loci(ctx, at_origin, suffix_columns, grid, markers)[0]
        step = 0.0
        if is_full_grid(axes):
            shape = (*(len(axis) for axis in axes), len(markers), 3)
            for axis in range(u):  # neighbours along each joint of the grid
                step = max(step, float(np.linalg.norm(np.diff(moved.reshape(shape), axis=axis), axis=-1).max()))
        else:
            step = sample_step(ctx, at_origin, suffix_columns, grid, axes, markers)
        suffixes.append((grid, step))
    return Group(chain, np.array(markers, dtype=np.intp), samples, loci, centre, radius, tuple(columns),
                  tuple(model.velocity_index[name] for name in chain), tuple(suffixes))  # fmt: skip


def reach_sphere(ctx: Context, markers: Sequence[int], at_origin: np.ndarray) -> tuple[np.ndarray, float] | None:
    """A sphere in F_o holding the markers (of one chain) at any values of its joints, or None.

    Centred on the chain's first joint's origin; its radius adds, down the chain, each joint's offset
    from the previous one and a prismatic joint's travel, and the marker's offset from its joint
    (the triangle inequality: a revolute joint keeps its subtree's distances to its axis). None when a
    joint's kind or travel is unknown (the samples' own sphere then stands).
    """
    pin_model = ctx.model.model
    q_pin = ctx.model.pinocchio_from_configuration(at_origin)
    root = pin.XYZQUATToSE3(q_pin[:7])
    centre, radius = None, 0.0
    for marker in markers:
        joint = int(ctx.model._marker_joint[marker])
        path = [j for j in pin_model.supports[joint] if j >= 2]
        if not path:
            return None
        total = float(np.linalg.norm(ctx.model._marker_local[marker]))
        for k, j in enumerate(path):
            kind = pin_model.joints[j].shortname()
            if kind.startswith("JointModelP"):  # prismatic: its travel
                idx = pin_model.joints[j].idx_q
                travel = max(abs(pin_model.lowerPositionLimit[idx]), abs(pin_model.upperPositionLimit[idx]))
                if not math.isfinite(travel) or travel > 1e3:
                    return None
                total += float(travel)
            elif not kind.startswith("JointModelR"):
                return None
            if k:
                total += float(np.linalg.norm(pin_model.jointPlacements[j].translation))
        first = root.act(pin_model.jointPlacements[path[0]].translation)
        if centre is None:
            centre = first
        elif not np.allclose(centre, first):
            return None
        radius = max(radius, total)
    return None if centre is None else (np.asarray(centre, dtype=float), radius)


def sample_step(
    ctx: Context, q: np.ndarray, columns: Sequence[int], samples: np.ndarray, axes: Sequence, markers: Sequence[int]
) -> float:
    """The step of quasi-random samples: the gate a grid's neighbours give [m].

    How far a marker moves when each joint moves by the samples' spacing along it (its range over
    S^(1/u)) in turn, summed over the joints, at the worst of 32 samples.
    """
    u = len(columns)
    spacing = np.array([float(np.ptp(axis)) for axis in axes]) / len(samples) ** (1.0 / u)
    base = samples[:: max(1, len(samples) // 32)][:32]
    moved = np.repeat(base[:, None, :], u, axis=1) + np.diag(spacing)[None]  # (B, u, u)
    ends = marker_loci(ctx, q, columns, moved.reshape(-1, u), markers)[0].reshape(len(base), u, len(markers), 3)
    starts = marker_loci(ctx, q, columns, base, markers)[0]
    return float(np.linalg.norm(ends - starts[:, None], axis=-1).sum(axis=1).max())


def joint_axes(ctx: Context, chain: Sequence[str], total: int, least: int) -> list[np.ndarray]:
    """Values of each joint of ``chain`` for a grid of about ``total`` samples (``least`` to 48 each)."""
    per_joint = min(MOST_PER_JOINT, max(least, int(round(total ** (1.0 / len(chain)))))) if chain else 1
    axes = []
    for name in chain:
        lower, upper = ctx.model.joint_limits[name]
        if math.isinf(lower) or math.isinf(upper):  # continuous: a full turn
            axes.append(np.linspace(-math.pi, math.pi, per_joint, endpoint=False))
        else:
            axes.append(np.linspace(lower, upper, per_joint))
    return axes


def marker_loci(
    ctx: Context, q: np.ndarray, columns: Sequence[int], samples: np.ndarray, markers: Sequence[int]
) -> tuple[np.ndarray, np.ndarray]:
    """(S, g, 3) positions and normals in F_c of ``markers`` at q with its ``columns`` set to each sample."""
    return ctx.model.marker_loci(ctx.model.pinocchio_from_configuration(q), columns, samples, markers)


def sample_grid(axes: Sequence[np.ndarray], most: int = MOST_SAMPLES) -> np.ndarray:
    """(S, len(axes)) every combination of the axes' values, or ``most`` samples within their ranges.

    The combinations in the order of ``itertools.product`` (one empty sample for no axis); when there would
    be more than ``most``, ``most`` quasi-random samples (a scrambled Halton sequence, seeded) spread over
    the axes' ranges instead, so that a long chain costs what a chain of eight joints does, never the
    product of its axes.
    """
    if not axes:
        return np.zeros((1, 0))
    if is_full_grid(axes, most):
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes)).astype(float)
    lower = np.array([float(axis.min()) for axis in axes])
    upper = np.array([float(axis.max()) for axis in axes])
    unit = qmc.Halton(d=len(axes), scramble=True, seed=0).random(most)
    return lower + unit * (upper - lower)


def is_full_grid(axes: Sequence[np.ndarray], most: int = MOST_SAMPLES) -> bool:
    """Whether :func:`sample_grid` of these axes is their full product (at most ``most`` samples)."""
    return math.prod(len(axis) for axis in axes) <= most
