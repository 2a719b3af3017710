"""Base-pose hypotheses: where the object's base may be, from the rings' own 3D or from centres alone.

From the rings' 3D, triples of rings as far apart as a triple of base markers are fitted rigidly
(Kabsch); from centres alone, quadruples whose fourth ring sits where the affine coordinates of coplanar
base markers put it are solved by PnP. The base markers' tables these need are built once
(:func:`conditioned_triples`, :func:`affine_frame`).
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from ..detect.detections import Detections
from ..estimate.pnp import is_planar, pnp_poses
from ..estimate.rigid import kabsch_batch
from ..rotations import matrix_from_rotation_vector
from .records import Budget
from .sight import cross2, lines_of_sight, turned_alike

if TYPE_CHECKING:
    from .context import Context


#: Largest homography score of a plausible quadruple of coplanar base markers (orthogonality + log norm ratio).
HOMOGRAPHY_TOLERANCE = 0.2


def conditioned_triples(ctx: Context, most: int = 60, smallest: float = 0.05) -> np.ndarray:
    """Triples of base markers (T, 3), largest triangles first (the best conditioned fits).

    Every triple of at least ``smallest`` times the largest area, so that the base is found with any
    three of its markers hidden but a thin triangle's (up to ``most``).
    """
    if len(ctx.anchors) < 3:
        return np.zeros((0, 3), dtype=np.intp)
    triples = np.array(list(itertools.combinations(range(len(ctx.anchors)), 3)), dtype=np.intp)
    P = ctx.anchor_points
    area = np.linalg.norm(np.cross(P[triples[:, 1]] - P[triples[:, 0]], P[triples[:, 2]] - P[triples[:, 0]]), axis=1)
    largest = max(float(area.max(initial=0.0)), 1e-12)
    keep = area > 1e-6 * largest
    order = np.argsort(-area[keep])
    return triples[keep][order][: max(10, min(most, int(np.count_nonzero(area >= smallest * largest))))]


def in_plane(points: np.ndarray) -> np.ndarray:
    """Coordinates (m, 2) of points (m, 3) in the basis of their best-fitting plane [m]."""
    if len(points) < 3:
        return np.zeros((len(points), 2))
    centred = points - points.mean(axis=0)
    basis = np.linalg.svd(centred)[2][:2]  # the two directions of largest spread
    return centred @ basis.T


def affine_frame(ctx: Context) -> tuple[np.ndarray, np.ndarray, float] | None:
    """For coplanar base markers: a base triple, the others' affine coordinates in it, its image orientation.

    Under weak perspective the image of a fourth coplanar point is the same affine combination of the
    images of three others; seen from the front (rings face the camera), the triangle keeps its
    orientation.
    """
    P = ctx.anchor_points
    if len(P) < 4 or not is_planar(P, 1e-3 * max(float(np.ptp(P, axis=0).max()), 1e-9)) or not len(ctx.anchor_triples):
        return None
    a, b, c = ctx.anchor_triples[0]
    basis = np.column_stack((P[b] - P[a], P[c] - P[a]))
    others = np.array([k for k in range(len(P)) if k not in (a, b, c)], dtype=np.intp)
    coordinates = np.linalg.lstsq(basis, (P[others] - P[a]).T, rcond=None)[0].T  # (o, 2)
    # the orientation of (a, b, c) in the image, seen from the side the rings face
    normal = ctx.anchor_normals.mean(axis=0)
    normal /= np.linalg.norm(normal)
    axis = np.cross(normal, [0.0, 0.0, -1.0])
    angle = math.atan2(np.linalg.norm(axis), float(normal @ [0.0, 0.0, -1.0]))
    R = np.eye(3) if np.linalg.norm(axis) < 1e-9 else matrix_from_rotation_vector(axis / np.linalg.norm(axis) * angle)
    if np.linalg.norm(axis) < 1e-9 and normal[2] > 0:
        R = np.diag([1.0, -1.0, -1.0])
    seen = (P - P.mean(axis=0)) @ R.T + [0.0, 0.0, 1.0]
    uv = seen[:, :2] / seen[:, 2:]
    orientation = float(np.sign(cross2(uv[b] - uv[a], uv[c] - uv[a])))
    return np.array([a, b, c, *others], dtype=np.intp), coordinates, orientation


def base_hypotheses(ctx: Context, detections: Detections, budget: Budget) -> tuple[np.ndarray, np.ndarray]:
    """Base poses (H, 3, 3) rotations and (H, 3) positions of F_o that fit base markers, best first."""
    if detections.has_3d:
        return hypotheses_3d(ctx, detections)
    return hypotheses_2d(ctx, detections.centres, budget)


def q_pin_at(ctx: Context, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pinocchio's configuration of a base pose (R, t) of F_o in F_c, the joints at the model's initial guess."""
    return ctx.model.pinocchio_from_configuration(ctx.model.configuration_from_pose(R, t))


def hypotheses_3d(ctx: Context, detections: Detections) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fits of base-marker triples to detection triples whose pairwise distances match."""
    positions = detections.positions[:, 0]
    depth = np.abs(positions[:, 2])
    distances = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    tolerance = pair_tolerance(ctx, positions)
    np.fill_diagonal(distances, np.inf)
    model_sets, triple_of, row_sets = [], [], []
    for t, (a, b, c) in enumerate(ctx.anchor_triples):
        D = ctx.anchor_distances
        ab = np.abs(distances - D[a, b]) <= tolerance
        bc = np.abs(distances - D[b, c]) <= tolerance
        ac = np.abs(distances - D[a, c]) <= tolerance
        i, j = np.nonzero(ab)
        pair, k = np.nonzero(bc[j] & ac[i])
        if not len(pair):
            continue
        rows = np.column_stack((i[pair], j[pair], k))
        row_sets.append(rows)
        model_sets.append(np.broadcast_to(ctx.anchor_points[[a, b, c]], (len(rows), 3, 3)))
        triple_of.append(np.full(len(rows), t))
    if not row_sets:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    rows = np.concatenate(row_sets)  # (n, 3) detection rows of each triple
    R, t, rms = kabsch_batch(np.concatenate(model_sets), positions[rows])
    triples = ctx.anchor_triples[np.concatenate(triple_of)]
    good = rms < 0.01 + 0.02 * float(np.median(depth))
    # the markers face the camera: their normals point back towards it
    normals = np.einsum("nij,nmj->nmi", R, ctx.anchor_normals[triples])
    points = np.einsum("nij,nmj->nmi", R, ctx.anchor_points[triples]) + t[:, None, :]
    good &= np.all(np.einsum("nmi,nmi->nm", normals, points) < 0, axis=1)
    # and the rings are turned as their markers (the pose from three rings' 3D is a few degrees off)
    good &= turned_alike(detections.normals[rows], normals, lines_of_sight(positions[rows]), ctx.pose_cosine).all(
        axis=1
    )
    order = np.flatnonzero(good)[np.argsort(rms[good])]
    return R[order], t[order]


def pair_tolerance(ctx: Context, points: np.ndarray) -> np.ndarray:
    """How far (n, n) the distance between two rings' 3D points (n, 3) may be from their markers' [m].

    A ring's 3D is off along its line of sight (its depth, from its size), hardly across it: the error of
    a distance is each depth's error times how much the pair's direction runs along that line of sight.
    """
    depth = np.abs(points[:, 2])
    rays = lines_of_sight(points)
    pair = points[None, :, :] - points[:, None, :]
    pair /= np.maximum(np.linalg.norm(pair, axis=2, keepdims=True), 1e-12)
    along = np.abs(np.einsum("abk,ak->ab", pair, rays)) * depth[:, None]
    return 0.005 + ctx.depth_tolerance * (along + along.T)


def hypotheses_2d(ctx: Context, centres: np.ndarray, budget: Budget) -> tuple[np.ndarray, np.ndarray]:
    """PnP on base-marker quadruples: affine-predicted ones for coplanar markers, else enumerated."""
    k = len(centres)
    poses = []
    if ctx.affine is not None and k > 4:
        for rows in affine_quadruples(ctx, centres, budget):
            anchors = ctx.affine[0][:4]
            for pose in pnp_poses(ctx.camera, ctx.anchor_points[anchors], centres[rows], max_error_px=ctx.inlier_px):
                poses.append(pose)
    else:
        m = min(len(ctx.anchors), 4)
        for anchors in itertools.combinations(range(len(ctx.anchors)), m):
            for rows in itertools.permutations(range(k), m):
                if len(poses) > 20 * ctx.max_hypotheses or budget.spent():
                    break
                found = pnp_poses(ctx.camera, ctx.anchor_points[list(anchors)], centres[list(rows)],
                                  max_error_px=ctx.inlier_px)  # fmt: skip
                poses += found
    poses.sort(key=lambda pose: pose.error_px)
    if not poses:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    return np.array([pose.rotation for pose in poses]), np.array([pose.position for pose in poses])


def affine_quadruples(ctx: Context, centres: np.ndarray, budget: Budget, most: int = 100) -> list[np.ndarray]:
    """Detection rows for the affine frame's first four markers, the most plausible first.

    Every ordered triple of detections predicts where the fourth coplanar marker is under weak
    perspective; the nearest detection completes it if it lies within a quarter of the triangle's
    size. The quadruples are then ranked by how well their homography from the markers' plane
    factors as a calibrated camera's, ``K [r1 r2 t]`` with r1, r2 orthogonal and of equal norm (the
    two constraints four points give beyond a homography): those within
    :data:`HOMOGRAPHY_TOLERANCE` (true ones score below 0.1 at 0.5 px noise, random ones above 0.45 in
    99 % of cases), the best ``most`` first.
    """
    assert ctx.affine is not None
    _, coordinates, orientation = ctx.affine
    alpha, beta = coordinates[0]
    k = len(centres)
    quadruples = []
    pairs = np.array([(b, c) for b in range(k) for c in range(k) if b != c], dtype=np.intp)
    for i in range(k):
        if budget.spent():
            break
        keep = (pairs[:, 0] != i) & (pairs[:, 1] != i)
        j, m = pairs[keep, 0], pairs[keep, 1]
        e1, e2 = centres[j] - centres[i], centres[m] - centres[i]
        right = np.sign(cross2(e1, e2)) == orientation
        j, m, e1, e2 = j[right], m[right], e1[right], e2[right]
        size = np.maximum(np.linalg.norm(e1, axis=1), np.linalg.norm(e2, axis=1))
        predicted = centres[i] + alpha * e1 + beta * e2
        gap = np.linalg.norm(predicted[:, None, :] - centres[None, :, :], axis=2)
        index = np.arange(len(j))
        gap[index, i] = gap[index, j] = gap[index, m] = np.inf
        nearest = np.argmin(gap, axis=1)
        ok = gap[index, nearest] < 0.25 * np.maximum(size, 1e-9)
        quadruples.append(np.column_stack((np.full(ok.sum(), i), j[ok], m[ok], nearest[ok])))
    if not quadruples or not sum(len(q) for q in quadruples):
        return []
    rows = np.concatenate(quadruples)
    score = homography_scores(ctx, ctx.camera.normalised(centres)[rows])
    plausible = np.flatnonzero(score <= HOMOGRAPHY_TOLERANCE)
    if len(plausible) > most:
        budget.truncated = True  # hypotheses were left out: the search cannot claim to be complete
    return list(rows[plausible[np.argsort(score[plausible])][:most]])


def homography_scores(ctx: Context, image: np.ndarray) -> np.ndarray:
    """How far (T,) homographies from the plane of four markers to points (T, 4, 2) are from a camera's."""
    assert ctx.affine is not None
    order = ctx.affine[0][:4]
    plane = ctx.plane_coordinates[order]  # (4, 2)
    T = len(image)
    A = np.zeros((T, 8, 8))
    X, Y = plane[:, 0], plane[:, 1]
    x, y = image[:, :, 0], image[:, :, 1]
    A[:, 0::2, 0], A[:, 0::2, 1], A[:, 0::2, 2] = X, Y, 1.0
    A[:, 1::2, 3], A[:, 1::2, 4], A[:, 1::2, 5] = X, Y, 1.0
    A[:, 0::2, 6], A[:, 0::2, 7] = -x * X, -x * Y
    A[:, 1::2, 6], A[:, 1::2, 7] = -y * X, -y * Y
    b = image.reshape(T, 8)
    with np.errstate(all="ignore"):
        h = np.linalg.solve(A + 1e-12 * np.eye(8), b[..., None])[..., 0]
    h1 = np.stack((h[:, 0], h[:, 3], h[:, 6]), axis=1)
    h2 = np.stack((h[:, 1], h[:, 4], h[:, 7]), axis=1)
    n1, n2 = np.linalg.norm(h1, axis=1), np.linalg.norm(h2, axis=1)
    with np.errstate(all="ignore"):
        score = np.abs(np.einsum("ti,ti->t", h1, h2)) / (n1 * n2) + np.abs(np.log(n1 / n2))
    return np.where(np.isfinite(score), score, np.inf)
