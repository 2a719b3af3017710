"""Who is who: naming identical ring detections after the model's markers.

- **Tracking** (:meth:`Associator.track`): the model's markers projected at the last estimate are
  matched to the detections by an optimal assignment (Hungarian, scipy) inside a gate smaller than half
  the distance between any two predicted markers, so two markers can never swap.
- **Start-up** (:meth:`Associator.search`), with no initial guess: hypotheses of the base pose come
  from rigid fits (Kabsch) of every triple of base markers to every ordered triple of detections' 3D
  estimates (or from PnP on 2D centres when the detections carry no 3D); each is completed with the
  base markers it predicts, then with the joint-dependent markers whose possible image positions
  (sampled over the joint limits) pass near a detection, and solved by Levenberg-Marquardt. The
  naming whose solution explains most markers with the lowest residual, every named ring facing the
  camera, wins; if another naming
  explains as many markers with a residual within the ambiguity margin (chi-square with the detector's
  noise), the answer is ``ambiguous``, never a guess.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pinocchio as pin
from scipy.optimize import linear_sum_assignment

from .camera import Camera
from .detect.rings import Detections
from .estimate.problem import Problem, compute_reprojection
from .estimate.rigid import kabsch_batch
from .estimate.solve import in_front, solve_least_squares
from .exceptions import InputError
from .model import ArticulatedModel


@dataclass(frozen=True)
class Association:
    """Names of one frame's detections.

    Attributes:
        names: per detection, the model marker it is, or None (a distractor or an unmodelled ring).
        status: ``found`` (one naming explains the detections best), ``ambiguous`` (another naming is
            as good within the margin; ``names`` is then the best but must not be trusted), ``none``
            (no naming explains at least three markers).
        q: the configuration solved with the best naming (7 + n,), or None.
        error_px: RMS reprojection error of that solution [px].
        runner_up_chi2: chi-square gap between the best and the best differently-named solution with
            as many markers (inf when there is none).
        hypotheses: how many namings were solved.
    """

    names: tuple[str | None, ...]
    status: str
    q: np.ndarray | None = None
    error_px: float = math.nan
    runner_up_chi2: float = math.inf
    hypotheses: int = 0

    def named(self, centres: np.ndarray) -> dict[str, tuple[float, float]]:
        """Marker name -> (u, v) [px] of the named detections."""
        return {name: (float(c[0]), float(c[1])) for name, c in zip(self.names, centres) if name is not None}


@dataclass
class _Candidate:
    rows: tuple[int, ...]  # detection index per model marker, -1 when unassigned
    q_pin: np.ndarray
    cost: float
    n: int


class Associator:
    """Names detections after the model's markers, by prediction while tracking and by search at start.

    Args:
        model: the articulated model.
        camera: the camera.
        pixel_sigma: detector noise per coordinate [px] (sets the ambiguity test).
        inlier_px: a named marker's residual must stay below this in a start-up solution [px].
        gate_px: largest distance of a detection to its predicted marker while tracking [px].
        ambiguity_chi2: two namings closer than this in ``cost / sigma^2`` are ``ambiguous``.
        max_hypotheses: at most this many namings are solved per start-up.
    """

    def __init__(
        self,
        model: ArticulatedModel,
        camera: Camera,
        *,
        pixel_sigma: float = 0.5,
        inlier_px: float = 4.0,
        gate_px: float = 25.0,
        ambiguity_chi2: float = 25.0,
        max_hypotheses: int = 200,
    ) -> None:
        if not pixel_sigma > 0:
            raise InputError("argument", "pixel_sigma", f"must be positive, got {pixel_sigma}")
        self.model = model
        self.camera = camera
        self.pixel_sigma = float(pixel_sigma)
        self.inlier_px = float(inlier_px)
        self.gate_px = float(gate_px)
        self.ambiguity_chi2 = float(ambiguity_chi2)
        self.max_hypotheses = int(max_hypotheses)
        base = set(model.markers_on_link_of_root())
        self._anchors = np.array([i for i, name in enumerate(model.marker_names) if name in base], dtype=np.intp)
        self._others = np.array([i for i, name in enumerate(model.marker_names) if name not in base], dtype=np.intp)
        at_origin = model.at_base_origin()
        self._anchor_points = model.marker_positions(at_origin)[self._anchors]  # in F_o
        self._anchor_normals = model.marker_normals(at_origin)[self._anchors]
        self._joint_samples = self._sample_joints(np.random.default_rng(0))
        # where the joint-dependent markers are in F_o over the sampled joint values: (samples, others, 3)
        self._other_loci = np.empty((len(self._joint_samples), len(self._others), 3))
        for s, joints in enumerate(self._joint_samples):
            q_s = at_origin.copy()
            q_s[7:] = joints
            self._other_loci[s] = model.marker_positions(q_s)[self._others]

    # -- tracking -----------------------------------------------------------------------------------

    def predict(self, q: np.ndarray) -> np.ndarray:
        """(p, 2) pixels of the model's markers at configuration q (NaN behind the camera)."""
        return self.camera.project(self.model.marker_positions(q))

    def track(self, centres: np.ndarray, q: np.ndarray) -> tuple[str | None, ...]:
        """Names of detections (k, 2) [px] by optimal assignment to the markers predicted at q."""
        predicted = self.predict(q)
        return self._assign(np.asarray(centres, float).reshape(-1, 2), predicted)

    def _assign(self, centres: np.ndarray, predicted: np.ndarray) -> tuple[str | None, ...]:
        names: list[str | None] = [None] * len(centres)
        seen = np.all(np.isfinite(predicted), axis=1)
        if not len(centres) or not seen.any():
            return tuple(names)
        rows = np.flatnonzero(seen)
        P = predicted[rows]
        gate = self.gate_px
        if len(P) > 1:
            separation = np.linalg.norm(P[:, None] - P[None], axis=2)
            separation[np.diag_indices(len(P))] = np.inf
            gate = min(gate, 0.45 * float(separation.min()))
        distance = np.linalg.norm(centres[:, None, :] - P[None, :, :], axis=2)
        cost = np.where(distance <= gate, distance, 1e6)
        detection, marker = linear_sum_assignment(cost)
        for d, m in zip(detection, marker):
            if cost[d, m] < 1e6:
                names[d] = self.model.marker_names[rows[m]]
        return tuple(names)

    # -- start-up search ----------------------------------------------------------------------------

    def search(self, detections: Detections) -> Association:
        """Name detections with no prior: hypotheses from base-marker fits, solved and compared."""
        k = len(detections)
        centres = detections.centres
        if k < 3 or len(self._anchors) < 3:
            return Association((None,) * k, "none")
        # base namings implied by the pose hypotheses, most base markers first, each once
        namings: dict[tuple[int, ...], np.ndarray] = {}
        for q_pin in self._base_hypotheses(detections):
            rows = self._base_naming(centres, q_pin)
            if rows is not None and rows not in namings:
                namings[rows] = q_pin
        ordered = sorted(namings.items(), key=lambda item: -sum(r >= 0 for r in item[0]))
        candidates: dict[tuple[int, ...], _Candidate] = {}
        solved = 0
        valid: list[tuple[int, ...]] = []
        best_n = 0
        for base_rows, q_pin in ordered:
            if solved >= self.max_hypotheses:
                break
            named = sum(r >= 0 for r in base_rows)
            if named + min(k - named, len(self._others)) < best_n:
                continue  # cannot name as many markers as a solution already found
            if any(self._sub_naming(base_rows, bigger) for bigger in valid):
                continue  # its base markers are named within a solution already found
            if sum(r >= 0 for r in base_rows) > 3:  # over-determined: the base markers alone must fit
                solved += 1
                base = self._solve(centres, base_rows, q_pin)
                if base is None:
                    continue
                q_pin = base.q_pin
            for rows, start in self._complete(centres, base_rows, q_pin):
                if rows in candidates or solved >= self.max_hypotheses or sum(r >= 0 for r in rows) < best_n:
                    continue
                if any(self._sub_naming(rows, bigger) for bigger in valid):
                    continue  # a sub-naming of a solution already found: it can only be as good
                solved += 1
                candidate = self._solve(centres, rows, start)
                if candidate is not None:
                    candidates[rows] = candidate
                    valid.append(rows)
                    best_n = max(best_n, candidate.n)
        if not candidates:
            return Association((None,) * k, "none", hypotheses=solved)
        ranked = sorted(candidates.values(), key=lambda c: (-c.n, c.cost))
        best = ranked[0]
        sigma2 = self.pixel_sigma**2
        gap = math.inf
        for other in ranked[1:]:
            if other.n < best.n:
                break
            if self._same_naming(best.rows, other.rows):
                continue
            gap = (other.cost - best.cost) / sigma2
            break
        names: list[str | None] = [None] * k
        for marker, row in enumerate(best.rows):
            if row >= 0:
                names[row] = self.model.marker_names[marker]
        q = self.model.configuration_from_pinocchio(best.q_pin)
        status = "ambiguous" if gap < self.ambiguity_chi2 else "found"
        error_px = math.sqrt(best.cost / best.n)
        return Association(tuple(names), status, q, error_px, gap, solved)

    @staticmethod
    def _sub_naming(rows: tuple[int, ...], bigger: tuple[int, ...]) -> bool:
        """Every marker ``rows`` names is named the same in ``bigger``."""
        return all(r < 0 or r == b for r, b in zip(rows, bigger))

    @staticmethod
    def _same_naming(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
        """The two namings (detection per marker) give no detection two different names."""
        name_a = {row: marker for marker, row in enumerate(a) if row >= 0}
        name_b = {row: marker for marker, row in enumerate(b) if row >= 0}
        return all(name_b.get(row, marker) == marker for row, marker in name_a.items())

    def _base_hypotheses(self, detections: Detections) -> list[np.ndarray]:
        """Base poses (Pinocchio configurations, joints at the initial guess) that fit base markers."""
        if detections.has_3d:
            return self._hypotheses_3d(detections)
        return self._hypotheses_pnp(detections.centres)

    def _q_pin(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        q = self.model.initial_guess.copy()
        q[:3] = t
        quaternion = pin.Quaternion(R)
        quaternion.normalize()
        q[3:7] = quaternion.coeffs()
        return self.model.pinocchio_from_configuration(q)

    def _hypotheses_3d(self, detections: Detections) -> list[np.ndarray]:
        positions = detections.positions[:, 0]
        k = len(positions)
        triples = np.array(list(itertools.combinations(range(len(self._anchors)), 3)), dtype=np.intp)
        ordered = np.array(list(itertools.permutations(range(k), 3)), dtype=np.intp)
        model_sets = np.repeat(self._anchor_points[triples], len(ordered), axis=0)
        detected_sets = np.tile(positions[ordered], (len(triples), 1, 1))
        R, t, rms = kabsch_batch(model_sets, detected_sets)
        depth = float(np.median(positions[:, 2]))
        good = rms < 0.01 + 0.02 * depth
        # the markers face the camera: their normals point back towards it
        normals = np.einsum("nij,mj->nmi", R, self._anchor_normals)
        points = np.einsum("nij,mj->nmi", R, self._anchor_points) + t[:, None, :]
        facing = np.einsum("nmi,nmi->nm", normals, points)
        triple_of = np.repeat(np.arange(len(triples)), len(ordered))
        used = facing[np.arange(len(R))[:, None], triples[triple_of]]
        good &= np.all(used < 0, axis=1)
        order = np.argsort(rms[good])
        return [self._q_pin(R[i], t[i]) for i in np.flatnonzero(good)[order]]

    def _hypotheses_pnp(self, centres: np.ndarray) -> list[np.ndarray]:
        m = min(len(self._anchors), 4)
        k = len(centres)
        normalised = self.camera.normalised(centres)
        poses = []
        for anchors in itertools.combinations(range(len(self._anchors)), m):
            object_points = self._anchor_points[list(anchors)]
            for rows in itertools.permutations(range(k), m):
                if len(poses) > 20 * self.max_hypotheses:
                    break
                image_points = normalised[list(rows)].reshape(-1, 1, 2)
                try:
                    count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
                        object_points, image_points, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP
                    )
                except cv2.error:
                    continue
                for rvec, tvec, error in zip(rvecs, tvecs, np.asarray(errors).reshape(-1)):
                    if error * self.camera.fx < self.inlier_px:
                        poses.append((float(error), self._q_pin(cv2.Rodrigues(rvec)[0], np.asarray(tvec).reshape(3))))
        return [q for _, q in sorted(poses, key=lambda p: p[0])]

    def _sample_joints(self, rng: np.random.Generator, count: int = 256) -> np.ndarray:
        """Joint configurations (count, n) spread over the limits, for the markers' possible positions."""
        model = self.model
        n = len(model.joint_names)
        if n == 0:
            return np.zeros((1, 0))
        lower = np.where(np.isfinite(model.lower), model.lower, -math.pi)
        upper = np.where(np.isfinite(model.upper), model.upper, math.pi)
        per_joint = max(2, int(round(count ** (1.0 / n))))
        if per_joint**n <= count:
            axes = [np.linspace(lo, hi, per_joint) for lo, hi in zip(lower, upper)]
            return np.array(list(itertools.product(*axes)))
        return rng.uniform(lower, upper, size=(count, n))

    def _base_naming(self, centres: np.ndarray, q_pin: np.ndarray) -> tuple[int, ...] | None:
        """Detection per marker (-1: none) for the base markers predicted at a pose; None under 3."""
        model = self.model
        predicted = self.camera.project(model.marker_positions(model.configuration_from_pinocchio(q_pin)))
        rows = [-1] * len(model.marker_names)
        distance = np.linalg.norm(centres[:, None, :] - predicted[None, self._anchors, :], axis=2)
        distance = np.where(np.isfinite(distance), distance, np.inf)
        cost = np.where(distance <= 3 * self.inlier_px + 0.05 * self._scale_px(predicted), distance, 1e6)
        detection, anchor = linear_sum_assignment(cost)
        for d, a in zip(detection, anchor):
            if cost[d, a] < 1e6:
                rows[self._anchors[a]] = int(d)
        return tuple(rows) if sum(r >= 0 for r in rows) >= 3 else None

    def _complete(
        self, centres: np.ndarray, base_rows: tuple[int, ...], q_pin: np.ndarray
    ) -> list[tuple[tuple[int, ...], np.ndarray]]:
        """Namings extending a base naming with the joint-dependent markers, most markers first.

        A marker may take a free detection its possible image positions (over the joint limits, at
        this base pose) pass near; each naming comes with a starting configuration.
        """
        model = self.model
        rows = list(base_rows)
        free = set(range(len(centres))) - set(base_rows)
        q = model.configuration_from_pinocchio(q_pin)
        predicted = self.camera.project(model.marker_positions(q))
        if not len(self._others) or not free:
            return [(tuple(rows), q_pin)]
        # where each joint-dependent marker can be, over the sampled joint values
        R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
        in_camera = self._other_loci @ R.T + q[:3]
        loci = self.camera.project(in_camera.reshape(-1, 3)).reshape(len(self._joint_samples), len(self._others), 2)
        free_rows = sorted(free)
        gate = 2 * self.inlier_px + 0.1 * self._scale_px(predicted)
        options: list[list[tuple[int, int]]] = []  # per other marker: (detection, best joint sample)
        for j in range(len(self._others)):
            near = []
            for d in free_rows:
                gaps = np.linalg.norm(loci[:, j] - centres[d], axis=1)
                gaps = np.where(np.isfinite(gaps), gaps, np.inf)
                s = int(np.argmin(gaps))
                if gaps[s] <= gate:
                    near.append((d, s))
            options.append([(-1, -1)] + near)
        completions = []
        for choice in itertools.product(*options):
            used = [d for d, _ in choice if d >= 0]
            if len(used) != len(set(used)):
                continue
            full = list(rows)
            for j, (d, _) in enumerate(choice):
                full[self._others[j]] = d
            samples = [s for _, s in choice if s >= 0]
            q_start = q.copy()
            if samples:  # start the joints where the markers' loci met their detections
                q_start[7:] = np.mean(self._joint_samples[samples], axis=0)
            completions.append((len(used), tuple(full), model.pinocchio_from_configuration(q_start)))
        completions.sort(key=lambda c: -c[0])
        return [(rows_, start) for _, rows_, start in completions]

    @staticmethod
    def _scale_px(predicted: np.ndarray) -> float:
        finite = predicted[np.all(np.isfinite(predicted), axis=1)]
        return float(np.ptp(finite, axis=0).max()) if len(finite) > 1 else 0.0

    def _solve(self, centres: np.ndarray, rows: tuple[int, ...], start_pin: np.ndarray) -> _Candidate | None:
        model = self.model
        measured = np.full((len(rows), 2), np.nan)
        for marker, row in enumerate(rows):
            if row >= 0:
                measured[marker] = centres[row]
        visible = np.all(np.isfinite(measured), axis=1)
        if visible.sum() < 3:
            return None
        active = model.marker_support[visible].any(axis=0)
        if 2 * visible.sum() <= active.sum():
            return None  # no redundancy: any naming would fit exactly, nothing is checked
        problem = Problem(measured, visible, active)

        def evaluate(q_pin: np.ndarray):  # noqa: ANN202
            return compute_reprojection(model, self.camera, q_pin)

        start = evaluate(start_pin)
        if not in_front(start, 0.01):
            return None
        solution = solve_least_squares(model, evaluate, problem, start, max_iterations=40, tolerance_px=1e-3)
        e = problem.error(solution.reprojection).reshape(-1, 2)
        if not np.all(np.isfinite(e)) or float(np.max(np.hypot(e[:, 0], e[:, 1]))) > self.inlier_px:
            return None
        q = model.configuration_from_pinocchio(solution.reprojection.q_pin)
        facing = np.einsum("ij,ij->i", model.marker_normals(q), model.marker_positions(q))
        if np.any(facing[visible] >= 0.0):
            return None  # a ring seen from behind: printed on a surface, it would be hidden
        return _Candidate(rows, solution.reprojection.q_pin, solution.cost, int(visible.sum()))
