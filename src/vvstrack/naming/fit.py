"""Solving a naming: the configuration that puts the named markers on their rings, and whether it fits.

Every hypothesis of the search ends here: a Levenberg-Marquardt solve with everything named
(:func:`fit`), robust and unchecked to tell which rings another link lent (:func:`robust_errors`), or
dropping a link's worst ring until it fits (:func:`fit_link`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Iterable, Sequence

import numpy as np

from ..estimate.problem import Problem, compute_reprojection
from ..estimate.robust import CauchyLoss, RobustLoss
from ..estimate.solve import in_front, solve_least_squares
from .records import Candidate, Rings
from .sight import along_sight, lines_of_sight, turned_alike

if TYPE_CHECKING:
    from .context import Context


#: The loss of a link's unchecked solve, whose residuals tell which of its rings were taken from another link.
LINK_LOSS = CauchyLoss()


def robust_errors(
    ctx: Context, rings: Rings, rows: Sequence[int], start_pin: np.ndarray, own: list[int]
) -> tuple[Candidate | None, np.ndarray]:
    """A robust, unchecked solve of a naming, and each marker of ``own``'s distance to its ring there [px].

    The rings another link lent the naming stand out of it.
    """
    loose = fit(ctx, rings, tuple(rows), start_pin, check=False, loss=LINK_LOSS)
    if loose is None:
        return None, np.zeros(0)
    predicted = ctx.camera.project(ctx.model.core.marker_positions(loose.q_pin)[own])
    return loose, np.linalg.norm(predicted - rings.centres[[rows[m] for m in own]], axis=1)


def fit_link(
    ctx: Context, rings: Rings, rows: list[int], start_pin: np.ndarray, markers: np.ndarray
) -> tuple[Candidate | None, int]:
    """Solve a naming whose link ``markers`` were just assigned, dropping the worst of them until it fits.

    A link's loci also pass near rings of other links (a hand in front of a hidden hip ring): the
    assignment that explains most markers can take one of those. Each solve that does not fit drops the
    link's marker farthest from its ring at the unchecked solution. Returns the candidate (None if none
    fits) and the number of solves spent.
    """
    rows = list(rows)
    solves = 0
    while True:
        solves += 1
        fitted = fit(ctx, rings, tuple(rows), start_pin)
        own = [m for m in markers if rows[m] >= 0]
        if fitted is not None or len(own) <= 1:
            return fitted, solves
        solves += 1
        loose, errors = robust_errors(ctx, rings, rows, start_pin, own)
        if loose is None:
            return None, solves
        outliers = [m for m, error in zip(own, errors) if error > ctx.inlier_px]
        for m in outliers or [own[int(np.argmax(errors))]]:
            rows[m] = -1


def fit_trials(
    ctx: Context, rings: Rings, trials: Iterable[tuple[list[int], np.ndarray]], markers: np.ndarray
) -> tuple[list[Candidate], int]:
    """Each trial naming (rows, the user configuration to start from) solved by :func:`fit_link`.

    Returns the fits (those that fit, in the trials' order) and the number of solves spent.
    """
    fits, solves = [], 0
    for rows, start in trials:
        fitted, spent = fit_link(ctx, rings, rows, ctx.model.pinocchio_from_configuration(start), markers)
        solves += spent
        if fitted is not None:
            fits.append(fitted)
    return fits, solves


def fit(
    ctx: Context,
    rings: Rings,
    rows: tuple[int, ...],
    start_pin: np.ndarray,
    check: bool = True,
    loss: RobustLoss | None = None,
) -> Candidate | None:
    """Solve a naming (robustly with ``loss``); with ``check``, None unless every named ring fits.

    Fitting means: within ``inlier_px``, facing the camera and, with the rings' own 3D, where its
    marker is and turned as it is (either circle-pose solution).
    """
    model = ctx.model
    measured = np.full((len(rows), 2), np.nan)
    for marker, row in enumerate(rows):
        if row >= 0:
            measured[marker] = rings.centres[row]
    visible = np.all(np.isfinite(measured), axis=1)
    if visible.sum() < 3:
        return None
    active = model.marker_support[visible].any(axis=0)
    if check and 2 * visible.sum() <= active.sum():
        return None  # no redundancy: any naming would fit exactly, nothing is checked
    problem = Problem(measured, visible, active)
    if not in_front(compute_reprojection(model, ctx.camera, start_pin), 0.01):
        return None
    solution = solve_least_squares(
        model, ctx.camera, problem, start_pin, loss=loss, noise_px=0.5 * ctx.inlier_px, max_iterations=40,
        tolerance_px=1e-2,
    )  # fmt: skip
    norms = problem.marker_errors(solution.reprojection)
    if not np.all(np.isfinite(norms)):
        return None
    if check:
        if float(norms.max()) > ctx.inlier_px:
            return None
        positions, normals = model.marker_poses(solution.reprojection.q_pin)
        facing = np.einsum("ij,ij->i", normals, positions)
        if np.any(facing[visible] >= 0.0):
            return None  # a ring seen from behind: printed on a surface, it would be hidden
        if rings.positions is not None:
            named = np.flatnonzero(visible)
            own = rings.positions[[rows[m] for m in named]]  # (m, 2, 3)
            gap = along_sight(own - positions[named, None, :], own).min(axis=1)
            if np.any(gap > 0.01 + ctx.depth_tolerance * np.abs(own[:, 0, 2])):
                return None  # a ring whose own 3D is elsewhere: another ring in the line of sight
            turned = None if rings.normals is None else rings.normals[[rows[m] for m in named]]
            if (
                turned is not None
                and not turned_alike(turned, normals[named], lines_of_sight(own[:, 0]), ctx.normal_cosine).all()
            ):
                return None  # a ring turned otherwise than its marker: another link's ring
    return Candidate(rows, solution.reprojection.q_pin, solution.cost, int(visible.sum()), problem.dof)
