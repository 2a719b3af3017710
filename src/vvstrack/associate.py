"""Who is who: naming identical ring detections after the model's markers.

- **Tracking** (:meth:`Associator.track`): the model's markers projected at the last estimate are
  matched to the detections by an optimal assignment (Hungarian, scipy) inside a gate smaller than half
  the distance between any two predicted markers, so two markers can never swap. When a marker has
  several detections inside its gate (a spurious point next to a ring), distance does not decide: each
  candidate is fitted with the other named markers and the best fit wins; if another fits as well
  (chi-square margin with the detector's noise), the marker is left unnamed rather than guessed.
- **Start-up** (:meth:`Associator.search`), with no initial guess, in time and memory polynomial in
  the number of detections:

  1. *base poses*: from the rings' own 3D, ordered triples of detections whose pairwise distances
     match those of a triple of base markers (tolerance from the rings' depth) are fitted rigidly
     (Kabsch); from centres alone (no 3D), quadruples whose fourth point sits where the affine
     coordinates of coplanar base markers put it, solved by PnP. The base namings they imply are tried
     those naming most markers first, then by their markers' distances to their rings (a marker left
     out costing twice the inlier distance); an over-determined one leaves one ring out, or two, until
     it fits the noise (a base ring hidden behind an arm, with the arm's ring where it would be), only
     the subsets whose rings' own 3D distances match their markers' being solved.
  2. *growth along the kinematic tree*: from each base pose, the joint-dependent markers are added a
     link at a time, the link with the fewest unknown joints first: its loci are drawn (in the compiled
     core) over the joints no named ring observes, and over those the named rings leave loose (their
     covariance spreads the link's markers by more than 6 px), the others at the solution so far, so a
     limb's segment is found along its own joint once its parent is named. The link's assignments to
     the free rings (facing the camera, at their own depth, a missing marker costing the gate) are each
     solved with everything named (Levenberg-Marquardt), dropping the link's rings a robust solve puts
     off; the link is named only if one assignment fits clearly better than the others, its rings
     over-determine the joints they newly observe or that the named rings fix to no better than their
     range (a waist seen only through a leg), they raise the residual by no more than the noise over
     that redundancy (chi-square: an arm's ring before a hip does not stand in for a hidden pelvis
     ring), every joint of its chain is then checked by a redundant ring, and, when they over-determine
     it barely, no other link not named yet and as loose fits them (a leg crossing the other). A named
     link unnames the other links' markers it hides and is tried again with their rings (the chest's
     hidden marker named after the forearm's ring before it). A link left unnamed is tried again when
     more is known of its chain.
  3. *links in pairs*: after half the budget, the best namings found are grown on, the best first. A
     link its own rings cannot fix (one ring on a shoulder's three joints fits anywhere along a curve,
     one on a waist's two at a point or two) is named with its child's rings: the parent's joint values
     that put its markers exactly on free rings (a few spread over each way of putting them there,
     solved onto them) each start the child's loci over the child's own joints, and the pair is named
     when it over-determines the joints of both by two coordinates at least and passes the rules of a
     link (clearly best, chi-square, not contested, no named ring hidden, every joint checked).
  4. *ranking*: the naming that explains most markers with the lowest residual, every named ring
     facing the camera, wins; if another naming explains as many markers within the ambiguity margin
     the answer is ``ambiguous``.

  The search stops at a budget of solved hypotheses and of CPU time per frame, or a few base poses after
  a decisive naming (every ring in view named, or with the rings' 3D half of them at least, fitting the
  noise); a frame whose budget ran out before a decisive naming was found is ``lost``, and the next
  search resumes with the hypotheses that were not tried.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, NamedTuple, Sequence

import numpy as np
import pinocchio as pin
from scipy.optimize import linear_sum_assignment
from scipy.stats import qmc

from . import _core
from .camera import Camera
from .detect.detections import Detections
from .estimate.checks import chi_square_quantile
from .estimate.pnp import is_planar, pnp_poses
from .estimate.problem import Problem, compute_reprojection
from .estimate.rigid import kabsch_batch
from .estimate.robust import CauchyLoss, RobustLoss
from .estimate.solve import in_front, solve_least_squares
from .exceptions import InputError
from .geometry import ExpectedMarkers, facing_camera
from .model import ArticulatedModel
from .rotations import matrix_from_quaternion_xyzw, matrix_from_rotation_vector
from .status import Status
from .threads import single_blas_thread

#: Largest homography score of a plausible quadruple of coplanar base markers (orthogonality + log norm ratio).
_HOMOGRAPHY_TOLERANCE = 0.2

#: About how many samples of a link's unobserved joints its loci are drawn at while growing a naming.
_SUFFIX_SAMPLES = 1000

#: A joint is known while growing a naming when the named rings give it a standard deviation below this
#: [rad, m]; the loci are drawn over the others.
_KNOWN_SIGMA = 0.02

#: ... when the joints the named rings move leave a link's markers uncertain by more than this [px] (half
#: the gate a link's loci get for the error of what is solved so far).
_KNOWN_PX = 6.0

#: A link is named only if each joint of its chain is then checked: the redundancy numbers of the named
#: rows that move it reach the core's threshold (the estimator's rule for ``ok``; two rings fixing a wrist's
#: two axes and a shoulder left loose sum to 0: any naming would fit them).
_CHECKED = _core.CHECKED_REDUNDANCY

#: A link's best assignments solved while growing a naming.
_LINK_OPTIONS = 16

#: Each link's best assignments solved in pairs when two links could each have the other's rings.
_PAIRED_OPTIONS = 4

#: A parent's joint values on its rings that a link and its child are grown from together: at most this
#: many in all, and so many for each way of putting its markers on rings.
_CHAINED_POINTS = 64
_POINTS_PER_WAY = 8

#: The coordinates by which a link and its child named together must over-determine their joints at least.
_CHAINED_REDUNDANCY = 2

#: A link whose rings over-determine its new joints by fewer coordinates than this is named only if no
#: other link not yet named can reach its rings.
_STRONG_REDUNDANCY = 4

#: At most this many samples of one joint in a link's loci (a 2.4 rad range in steps of 0.05 rad).
_MOST_PER_JOINT = 48

#: At most this many samples in any loci grid: a chain's full grid up to eight joints of four samples (the
#: humanoid's foot, chest to toe), quasi-random samples within the limits beyond (a 13-joint arm's full
#: grid would be 4^13 rows, 24 GB: ``tests/test_associate.py`` builds such a model under 1 GB).
_MOST_SAMPLES = 4**8

#: A marker more than acos(this) from face-on (85 degrees) is not expected to be detected.
_FACING_COSINE = math.cos(math.radians(85.0))

#: The loss of a link's unchecked solve, whose residuals tell which of its rings were taken from another link.
_LINK_LOSS = CauchyLoss()

#: With the rings' 3D, a naming of this share of the rings in view, and at least this many, is decisive
#: (when its residual fits the noise).
_DECISIVE_SHARE = 0.5
_DECISIVE_RINGS = 8

#: The search's pruning bound draws the loci of links this many joints from the base at most (deeper
#: chains' loci over all their joints cost more than they prune).
_TIGHTENED_CHAIN = 3

#: Base poses still grown once a decisive naming is found (a rival must name as many rings).
_RIVAL_TRIES = 3

#: The share of the budget the search's first pass may use before the best namings are grown on in pairs.
_GROWN_SHARE = 0.5

#: Redundant coordinates a naming from centres alone needs to be trusted when the search was cut short.
_TRUSTED_DOF = 6
#: Within this of facing the camera a ring's normal is not told from its marker's [deg] (its tilt is
#: measured worst there: ``bench/naming.py`` reports the rings' normal errors).
_FRONTAL_DEG = 15.0
_FRONTAL_COSINE = math.cos(math.radians(_FRONTAL_DEG))


class Naming(NamedTuple):
    """Names of one frame's detections while tracking.

    Attributes:
        names: per detection, the marker it is, or None.
        withheld: markers seen but left unnamed because two detections fit them as well.
    """

    names: tuple[str | None, ...]
    withheld: tuple[str, ...] = ()


@dataclass(frozen=True)
class Association:
    """Names of one frame's detections.

    Attributes:
        names: per detection, the model marker it is, or None (a distractor, an unmodelled ring, or a
            ring whose name is ambiguous).
        status: ``ok`` (one naming explains the detections best), ``ambiguous`` (another naming is as
            good within the margin; ``names`` is then the best but must not be trusted), ``lost`` (no
            naming explains at least three markers, or the budget ran out first).
        q: the configuration solved with the best naming (7 + n,), or None.
        error_px: RMS reprojection error of that solution [px].
        runner_up_chi2: chi-square gap between the best and the best differently-named solution with
            as many markers (inf when there is none).
        hypotheses: how many namings were solved.
        ambiguous_markers: markers left unnamed because two of their namings fit as well.
        complete: False when the budget ran out before every hypothesis was tried.
    """

    names: tuple[str | None, ...]
    status: Status
    q: np.ndarray | None = None
    error_px: float = math.nan
    runner_up_chi2: float = math.inf
    hypotheses: int = 0
    ambiguous_markers: tuple[str, ...] = ()
    complete: bool = True

    def named(self, centres: np.ndarray) -> dict[str, tuple[float, float]]:
        """Marker name -> (u, v) [px] of the named detections."""
        return {name: (float(c[0]), float(c[1])) for name, c in zip(self.names, centres) if name is not None}


class _Rings(NamedTuple):
    """One frame's rings as the search uses them."""

    centres: np.ndarray  # (k, 2) [px]
    positions: np.ndarray | None  # (k, 2, 3) both circle-pose solutions in F_c [m], or None without 3D
    normals: np.ndarray | None = None  # (k, 2, 3) their unit normals in F_c, or None without 3D

    @classmethod
    def of(cls, detections: Detections) -> _Rings:
        """A frame's detections, with their own 3D when the detector knew the camera and the ring size."""
        if detections.has_3d and len(detections):
            return cls(detections.centres, detections.positions, detections.normals)
        return cls(detections.centres, None)


@dataclass
class _Candidate:
    rows: tuple[int, ...]  # detection index per model marker, -1 when unassigned
    q_pin: np.ndarray
    cost: float
    n: int
    dof: int = 0  # redundancy 2 n - k of the solve
    ambiguous: tuple[str, ...] = ()


class _Knowledge(NamedTuple):
    """What a partial naming tells of the unknowns (for drawing the next link's loci)."""

    support: np.ndarray  # (nv,) the unknowns some named ring moves
    columns: np.ndarray  # their indices
    covariance: np.ndarray  # (c, c) their covariance from the named rings, at the detector's noise
    A: np.ndarray  # (p, 2, nv) every marker's d pixel / d v at the solved configuration
    checks: np.ndarray  # (nv,) each unknown's sum of the redundancy numbers of the named rows moving it


class _Pose(NamedTuple):
    """A base pose's share of every group's options: the free detections, their 3D, the pose, the gate."""

    free: np.ndarray  # (F,) detection rows not named
    points: np.ndarray | None  # (F, 3) their rings' own 3D in F_c [m]
    tolerance: np.ndarray | None  # (F,) how far a ring's 3D may be from a locus point [m]
    R: np.ndarray  # (3, 3) the base's rotation in F_c
    t: np.ndarray  # (3,) its position [m]
    gate: float  # largest distance of a detection to a marker's locus point [px]


class _Match(NamedTuple):
    """Markers' loci over joint samples, and the free detections that may take them."""

    samples: np.ndarray  # (S, c) the samples at which a marker faces the camera
    free: np.ndarray  # (F,) the detection rows that may be assigned
    loci: np.ndarray  # (S, g, 2) the markers in the image [px], NaN where turned away
    centres: np.ndarray  # (F, 2) those detections [px]
    gate: float  # largest distance of a detection to a marker's locus point [px]
    allowed: np.ndarray | None  # (S, g, F) with the rings' 3D: which detections may take each marker


class _Curve(NamedTuple):
    """A link's joint values that put its markers exactly on free rings (:meth:`Associator._on_rings`)."""

    columns: list[int]  # the configuration columns of its joints drawn over
    points: np.ndarray  # (M, u) their values, the best ways first
    rows: np.ndarray  # (M, g) the detection row of each of the link's markers at each (-1: none)
    spacing: np.ndarray  # (u,) the loci grid's step per joint
    loose: np.ndarray  # (M,) the point lies on a curve of solutions (fewer coordinates than joints)


@dataclass(frozen=True)
class _Group:
    """Joint-dependent markers moved by the same chain of joints, with their loci in F_o."""

    chain: tuple[str, ...]
    markers: np.ndarray  # (g,) marker indices
    samples: np.ndarray  # (S, len(chain)) joint values
    loci: np.ndarray  # (S, g, 3) marker positions in F_o at each sample
    centre: np.ndarray  # (3,) centre of the loci's bounding sphere in F_o
    radius: float  # its radius [m]
    columns: tuple[int, ...]  # the chain's columns in the user configuration
    velocity: tuple[int, ...]  # and in the velocity (the columns of ``marker_support``)
    suffixes: tuple[tuple[np.ndarray, float], ...]  # per u: samples (S, u) of the chain's last u joints, and
    # the largest distance a marker moves between neighbouring samples [m] (the same at any configuration
    # of the joints before them, which move the whole subtree rigidly)


@dataclass
class _Budget:
    """What a search may still spend."""

    hypotheses: int
    seconds: float
    start: float = field(default_factory=time.thread_time)
    truncated: bool = False  # some hypotheses were not generated

    def spent(self) -> bool:
        if self.hypotheses <= 0 or time.thread_time() - self.start > self.seconds:
            self.truncated = True
            return True
        return False


class Associator:
    """Names detections after the model's markers, by prediction while tracking and by search at start.

    Args:
        model: the articulated model.
        camera: the camera.
        pixel_sigma: detector noise per coordinate [px] (sets the ambiguity tests).
        inlier_px: a named marker's residual must stay below this in a start-up solution [px].
        gate_px: largest distance of a detection to its predicted marker while tracking [px].
        ambiguity_chi2: two namings closer than this in ``cost / sigma^2`` are ``ambiguous``.
        max_hypotheses: at most this many namings are solved per start-up search.
        budget_s: at most this much CPU time per start-up search [s] (the thread's own time, so other
            processes do not shorten it). Many identical rings need more (``bench/naming.py``), but a
            humanoid's symmetric limbs can then be named wrongly: see the README's limits.
        depth_tolerance: relative error of a ring's own 3D distance, for matching base-marker
            distances (about 1 % measured; 3 % by default).
        normal_tolerance_deg: largest angle between a marker's normal and its ring's own (the nearer of the
            two circle-pose solutions) for the ring to be named after it [deg]; twice that for a base pose
            from three rings' 3D. Rings facing the camera within 15 degrees, as their markers do, pass
            (a face-on ring's tilt is measured worst).

    Raises:
        InputError: a non-positive setting.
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
        budget_s: float = 0.02,
        depth_tolerance: float = 0.03,
        normal_tolerance_deg: float = 10.0,
    ) -> None:
        for name, value in (
            ("pixel_sigma", pixel_sigma),
            ("inlier_px", inlier_px),
            ("gate_px", gate_px),
            ("ambiguity_chi2", ambiguity_chi2),
            ("max_hypotheses", max_hypotheses),
            ("budget_s", budget_s),
            ("depth_tolerance", depth_tolerance),
            ("normal_tolerance_deg", normal_tolerance_deg),
        ):
            if not (math.isfinite(value) and value > 0):
                raise InputError("argument", name, f"must be positive, got {value}")
        self.model = model
        self.camera = camera
        self.pixel_sigma = float(pixel_sigma)
        self.inlier_px = float(inlier_px)
        self.gate_px = float(gate_px)
        self.ambiguity_chi2 = float(ambiguity_chi2)
        self.max_hypotheses = int(max_hypotheses)
        self.budget_s = float(budget_s)
        self.depth_tolerance = float(depth_tolerance)
        self.normal_tolerance_deg = float(normal_tolerance_deg)
        self._normal_cosine = math.cos(math.radians(min(self.normal_tolerance_deg, 90.0)))
        self._pose_cosine = math.cos(math.radians(min(2 * self.normal_tolerance_deg, 90.0)))  # a base pose's
        base = set(model.base_marker_names)
        self._anchors = np.array([i for i, name in enumerate(model.marker_names) if name in base], dtype=np.intp)
        self._anchor_index = {int(m): k for k, m in enumerate(self._anchors)}  # marker -> its row among them
        at_origin = model.at_base_origin()
        self._anchor_points = model.marker_positions(at_origin)[self._anchors]  # in F_o
        self._anchor_normals = model.marker_normals(at_origin)[self._anchors]
        self._anchor_distances = np.linalg.norm(self._anchor_points[:, None] - self._anchor_points[None], axis=2)
        self._anchor_triples = self._conditioned_triples()
        self._affine = self._affine_frame()
        self._plane_coordinates = self._in_plane(self._anchor_points)
        self._resume = 0
        self._expected = ExpectedMarkers(model)
        self._link_chains = {link: model.link_chain(link) for link in model.surfaces.links}
        self._last_prediction: tuple[np.ndarray, np.ndarray] | None = None  # (a read-only q, its pixels)

    # -- construction -------------------------------------------------------------------------------
    # The search's tables (the groups' loci) are built on the first search: tracking named or predicted
    # rings never needs them.

    @cached_property
    def _groups(self) -> list[_Group]:
        return self._marker_groups(self.model.at_base_origin())

    @cached_property
    def _group_centres(self) -> np.ndarray:
        return np.array([group.centre for group in self._groups]).reshape(-1, 3)

    @cached_property
    def _group_radii(self) -> np.ndarray:
        return np.array([group.radius for group in self._groups])

    @cached_property
    def _widest_first(self) -> list[int]:
        return np.argsort(-self._group_radii, kind="stable").tolist()

    @cached_property
    def _parent_chain(self) -> dict[tuple[str, ...], tuple[str, ...] | None]:
        """Each group's chain -> the chain of the nearest group above it in the tree (None at the base)."""
        return {
            group.chain: max(
                (
                    other.chain
                    for other in self._groups
                    if len(other.chain) < len(group.chain) and group.chain[: len(other.chain)] == other.chain
                ),
                key=len,
                default=None,
            )
            for group in self._groups
        }

    def _conditioned_triples(self, most: int = 60, smallest: float = 0.05) -> np.ndarray:
        """Triples of base markers (T, 3), largest triangles first (the best conditioned fits).

        Every triple of at least ``smallest`` times the largest area, so that the base is found with any
        three of its markers hidden but a thin triangle's (up to ``most``).
        """
        if len(self._anchors) < 3:
            return np.zeros((0, 3), dtype=np.intp)
        triples = np.array(list(itertools.combinations(range(len(self._anchors)), 3)), dtype=np.intp)
        P = self._anchor_points
        area = np.linalg.norm(
            np.cross(P[triples[:, 1]] - P[triples[:, 0]], P[triples[:, 2]] - P[triples[:, 0]]), axis=1
        )
        largest = max(float(area.max(initial=0.0)), 1e-12)
        keep = area > 1e-6 * largest
        order = np.argsort(-area[keep])
        return triples[keep][order][: max(10, min(most, int(np.count_nonzero(area >= smallest * largest))))]

    def _marker_groups(self, at_origin: np.ndarray) -> list[_Group]:
        """The joint-dependent markers grouped by their chain of joints, shortest chain first."""
        chains: dict[tuple[str, ...], list[int]] = {}
        for i, chain in enumerate(self.model.marker_chains):
            if chain:
                chains.setdefault(chain, []).append(i)
        ordered = sorted(chains.items(), key=lambda item: (len(item[0]), item[0]))
        return [self._group(chain, markers, at_origin) for chain, markers in ordered]

    def _group(
        self, chain: tuple[str, ...], markers: Sequence[int], at_origin: np.ndarray, samples_per_group: int = 256
    ) -> _Group:
        """Markers moved by ``chain``, with their loci over it and over each of its suffixes."""
        model = self.model
        columns = [7 + model.joint_names.index(name) for name in chain]
        axes = self._joint_axes(chain, samples_per_group, least=4)
        samples = _grid(axes)
        loci = self._loci(at_origin, columns, samples, markers)[0]
        points = loci.reshape(-1, 3)
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        radius = float(np.linalg.norm(points - centre, axis=1).max())
        if not _is_full(axes):  # samples, not a grid: the sphere must bound what they miss too
            reach = self._reach(markers, at_origin)
            if reach is not None:
                centre = reach[0]
                radius = max(reach[1], float(np.linalg.norm(points - centre, axis=1).max()))
        suffixes = []
        for u in range(len(chain) + 1):
            axes = self._joint_axes(chain[len(chain) - u :], _SUFFIX_SAMPLES, least=2)
            grid = _grid(axes)
            suffix_columns = columns[len(columns) - u :]
            moved = self._loci(at_origin, suffix_columns, grid, markers)[0]
            step = 0.0
            if _is_full(axes):
                shape = (*(len(axis) for axis in axes), len(markers), 3)
                for axis in range(u):  # neighbours along each joint of the grid
                    step = max(step, float(np.linalg.norm(np.diff(moved.reshape(shape), axis=axis), axis=-1).max()))
            else:
                step = self._sample_step(at_origin, suffix_columns, grid, axes, markers)
            suffixes.append((grid, step))
        return _Group(chain, np.array(markers, dtype=np.intp), samples, loci, centre, radius, tuple(columns),
                      tuple(model.velocity_index[name] for name in chain), tuple(suffixes))  # fmt: skip

    def _reach(self, markers: Sequence[int], at_origin: np.ndarray) -> tuple[np.ndarray, float] | None:
        """A sphere in F_o holding the markers (of one chain) at any values of its joints, or None.

        Centred on the chain's first joint's origin; its radius adds, down the chain, each joint's offset
        from the previous one and a prismatic joint's travel, and the marker's offset from its joint
        (the triangle inequality: a revolute joint keeps its subtree's distances to its axis). None when a
        joint's kind or travel is unknown (the samples' own sphere then stands).
        """
        pin_model = self.model.model
        q_pin = self.model.pinocchio_from_configuration(at_origin)
        root = pin.XYZQUATToSE3(q_pin[:7])
        centre, radius = None, 0.0
        for marker in markers:
            joint = int(self.model._marker_joint[marker])
            path = [j for j in pin_model.supports[joint] if j >= 2]
            if not path:
                return None
            total = float(np.linalg.norm(self.model._marker_local[marker]))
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

    def _sample_step(
        self, q: np.ndarray, columns: Sequence[int], samples: np.ndarray, axes: Sequence, markers: Sequence[int]
    ) -> float:
        """The step of quasi-random samples: the gate a grid's neighbours give [m].

        How far a marker moves when each joint moves by the samples' spacing along it (its range over
        S^(1/u)) in turn, summed over the joints, at the worst of 32 samples.
        """
        u = len(columns)
        spacing = np.array([float(np.ptp(axis)) for axis in axes]) / len(samples) ** (1.0 / u)
        base = samples[:: max(1, len(samples) // 32)][:32]
        moved = np.repeat(base[:, None, :], u, axis=1) + np.diag(spacing)[None]  # (B, u, u)
        ends = self._loci(q, columns, moved.reshape(-1, u), markers)[0].reshape(len(base), u, len(markers), 3)
        starts = self._loci(q, columns, base, markers)[0]
        return float(np.linalg.norm(ends - starts[:, None], axis=-1).sum(axis=1).max())

    def _joint_axes(self, chain: Sequence[str], total: int, least: int) -> list[np.ndarray]:
        """Values of each joint of ``chain`` for a grid of about ``total`` samples (``least`` to 48 each)."""
        per_joint = min(_MOST_PER_JOINT, max(least, int(round(total ** (1.0 / len(chain)))))) if chain else 1
        axes = []
        for name in chain:
            lower, upper = self.model.joint_limits[name]
            if math.isinf(lower) or math.isinf(upper):  # continuous: a full turn
                axes.append(np.linspace(-math.pi, math.pi, per_joint, endpoint=False))
            else:
                axes.append(np.linspace(lower, upper, per_joint))
        return axes

    def _loci(
        self, q: np.ndarray, columns: Sequence[int], samples: np.ndarray, markers: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(S, g, 3) positions and normals in F_c of ``markers`` at q with its ``columns`` set to each sample."""
        return self.model.marker_loci(self.model.pinocchio_from_configuration(q), columns, samples, markers)

    @staticmethod
    def _in_plane(points: np.ndarray) -> np.ndarray:
        """Coordinates (m, 2) of points (m, 3) in the basis of their best-fitting plane [m]."""
        if len(points) < 3:
            return np.zeros((len(points), 2))
        centred = points - points.mean(axis=0)
        basis = np.linalg.svd(centred)[2][:2]  # the two directions of largest spread
        return centred @ basis.T

    def _affine_frame(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """For coplanar base markers: a base triple, the others' affine coordinates in it, its image orientation.

        Under weak perspective the image of a fourth coplanar point is the same affine combination of the
        images of three others; seen from the front (rings face the camera), the triangle keeps its
        orientation.
        """
        P = self._anchor_points
        if (
            len(P) < 4
            or not is_planar(P, 1e-3 * max(float(np.ptp(P, axis=0).max()), 1e-9))
            or not len(self._anchor_triples)
        ):
            return None
        a, b, c = self._anchor_triples[0]
        basis = np.column_stack((P[b] - P[a], P[c] - P[a]))
        others = np.array([k for k in range(len(P)) if k not in (a, b, c)], dtype=np.intp)
        coordinates = np.linalg.lstsq(basis, (P[others] - P[a]).T, rcond=None)[0].T  # (o, 2)
        # the orientation of (a, b, c) in the image, seen from the side the rings face
        normal = self._anchor_normals.mean(axis=0)
        normal /= np.linalg.norm(normal)
        axis = np.cross(normal, [0.0, 0.0, -1.0])
        angle = math.atan2(np.linalg.norm(axis), float(normal @ [0.0, 0.0, -1.0]))
        R = (
            np.eye(3)
            if np.linalg.norm(axis) < 1e-9
            else matrix_from_rotation_vector(axis / np.linalg.norm(axis) * angle)
        )
        if np.linalg.norm(axis) < 1e-9 and normal[2] > 0:
            R = np.diag([1.0, -1.0, -1.0])
        seen = (P - P.mean(axis=0)) @ R.T + [0.0, 0.0, 1.0]
        uv = seen[:, :2] / seen[:, 2:]
        orientation = float(np.sign(_cross2(uv[b] - uv[a], uv[c] - uv[a])))
        return np.array([a, b, c, *others], dtype=np.intp), coordinates, orientation

    def restart(self) -> None:
        """The next start-up search begins from the best base poses, for an unrelated frame.

        A search cut short by its budget otherwise resumes where it stopped (the next frame of a scene).
        """
        self._resume = 0

    # -- tracking -----------------------------------------------------------------------------------

    def predict(self, q: np.ndarray) -> np.ndarray:
        """(p, 2) pixels of the model's markers at configuration q.

        NaN for a marker the camera cannot see there: behind it, turned away, or hidden by the object's
        own links (:class:`~vvstrack.geometry.ExpectedMarkers`), so that no ring is named after it.
        """
        last = self._last_prediction
        if last is not None and last[0] is q:  # the tracker predicts at one state's q twice a frame
            return last[1].copy()
        q_pin = self.model.pinocchio_from_configuration(q)
        positions = self.model.core.marker_positions(q_pin)
        pixels = self.camera.project(positions)
        pixels[~self._expected(q_pin, positions)] = np.nan
        if not q.flags.writeable:  # a State's q never changes: its prediction can be kept
            self._last_prediction = (q, pixels.copy())
        return pixels

    def track(self, centres: np.ndarray, q: np.ndarray, unsure: Sequence[int] = ()) -> Naming:
        """Names of detections (k, 2) [px] by optimal assignment to the markers predicted at q.

        A marker with more than one detection inside its gate is named by the fit of the whole
        configuration, or left unnamed (and listed in ``withheld``) when its candidates fit as well.
        The ``unsure`` markers (indices), whose prediction q does not fix (a joint unobserved), are left
        unnamed: the growth of :meth:`extend` names them when their rings over-determine their joints.
        """
        centres = np.asarray(centres, float).reshape(-1, 2)
        predicted = self.predict(q)
        predicted[list(unsure)] = np.nan
        rows, contested = self._assign(centres, predicted)
        withheld = []
        for marker, candidates in contested.items():
            rows = self._resolve(centres, rows, marker, candidates, q)
            if rows[marker] < 0:
                withheld.append(self.model.marker_names[marker])
        return Naming(self._names_of(rows, len(centres)), tuple(withheld))

    def _gate(self, predicted: np.ndarray) -> float:
        finite = predicted[np.all(np.isfinite(predicted), axis=1)]
        gate = self.gate_px
        if len(finite) > 1:
            separation = np.linalg.norm(finite[:, None] - finite[None], axis=2)
            separation[np.diag_indices(len(finite))] = np.inf
            gate = min(gate, 0.45 * float(separation.min()))
        return gate

    def _assign(self, centres: np.ndarray, predicted: np.ndarray) -> tuple[list[int], dict[int, list[int]]]:
        """Detection per marker (-1: none), and the markers with several detections in their gate."""
        rows = [-1] * len(predicted)
        seen = np.flatnonzero(np.all(np.isfinite(predicted), axis=1))
        if not len(centres) or not len(seen):
            return rows, {}
        gate = self._gate(predicted)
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

    def _resolve(
        self, centres: np.ndarray, rows: list[int], marker: int, candidates: list[int], q: np.ndarray
    ) -> list[int]:
        """Name ``marker`` with the candidate detection whose whole-configuration fit is best, if clearly best."""
        taken = {row for m, row in enumerate(rows) if row >= 0 and m != marker}
        costs = []
        start = self.model.pinocchio_from_configuration(q)
        for candidate in candidates:
            if candidate in taken:
                continue
            trial = list(rows)
            trial[marker] = candidate
            fitted = self._fit(_Rings(centres, None), tuple(trial), start, check=False)
            if fitted is not None:
                costs.append((fitted.cost, candidate))
        rows = list(rows)
        costs.sort()
        if not costs or (len(costs) > 1 and (costs[1][0] - costs[0][0]) / self.pixel_sigma**2 < self.ambiguity_chi2):
            rows[marker] = -1  # two candidates explain the frame as well: no name rather than a guess
        else:
            rows[marker] = costs[0][1]
        return rows

    # -- start-up search ----------------------------------------------------------------------------

    @single_blas_thread
    def search(self, detections: Detections, budget_s: float | None = None, *, strict: bool = False) -> Association:
        """Name detections with no prior: base poses, growth along the kinematic tree, ranking.

        Args:
            detections: the frame's rings (with 3D when the detector had a camera and the ring size).
            budget_s: CPU time allowed [s] (default: :attr:`budget_s`; ``math.inf`` for no limit).
            strict: the budget stops even the first growth (a tracked frame's search for missing rings);
                otherwise a search grows one naming at least, so that one whose base poses alone use up
                the budget still progresses.
        """
        k = len(detections)
        centres = detections.centres
        rings = _Rings.of(detections)
        budget = _Budget(self.max_hypotheses, self.budget_s if budget_s is None else float(budget_s))
        if k < 3 or len(self._anchors) < 3:
            return Association((None,) * k, Status.LOST)
        # base namings implied by the pose hypotheses, the best first, each once
        R, t = self._base_hypotheses(detections, budget)
        ordered = list(self._base_namings(rings, R, t).items())  # naming -> its pose in (R, t)
        if self._resume and self._resume < len(ordered):  # the last search ran out: begin where it stopped
            ordered = ordered[self._resume :] + ordered[: self._resume]
        candidates: dict[tuple[int, ...], _Candidate] = {}
        valid: list[tuple[int, ...]] = []
        consistent: list[tuple[int, ...]] = []  # those of them whose residual fits the detector's noise
        grown_bases: set[tuple[int, ...]] = set()
        best_n = 0
        tried = 0
        grown = strict  # a naming was grown this search: until then the budget does not stop it, so that a
        # search whose base poses alone use up the budget still moves on (the next one resumes after it)
        rivals_left = _RIVAL_TRIES  # growths still tried once a decisive naming is found
        limbs_named = False  # a naming named a ring beyond its base's: until then the first pass goes on (a
        # base naming that grew nothing is nearly always a wrong pose's, which pairs do not mend)
        for base_rows, pose in ordered:
            if budget.spent() and grown:
                break
            if limbs_named and not strict and time.thread_time() - budget.start > _GROWN_SHARE * budget.seconds:
                budget.truncated = True  # the rest of the budget for growing the best namings on in pairs
                break
            if rivals_left <= 0:
                budget.truncated = True  # the rest is not tried: the best is trusted only if decisive
                break
            tried += 1
            q_pin = self._q_pin(R[pose], t[pose])
            named = sum(r >= 0 for r in base_rows)
            if named + min(k - named, len(self.model.markers) - len(self._anchors)) < best_n:
                continue  # cannot name as many markers as a solution already found
            if any(_sub_naming(base_rows, bigger) for bigger in consistent):
                continue  # its base markers are named within a solution already found that fits the noise
            if best_n and self._reachable(rings, base_rows, q_pin, enough=best_n) < best_n:
                continue  # the loci of its joint markers reach too few detections to rival the best
            if budget.spent() and grown:
                break
            grown = True
            if any(self._decisive(c, rings) for c in candidates.values()):
                rivals_left -= 1
            if named > 3:  # over-determined: the base markers alone must fit the noise
                base, spent = self._fit_base(rings, base_rows, q_pin)
                budget.hypotheses -= spent
                if base is None:
                    continue
                base_rows, q_pin = base.rows, base.q_pin
            if base_rows in grown_bases:
                continue  # the same base naming as one grown already, once its worst ring was dropped
            grown_bases.add(base_rows)
            # the first growth runs whole; the others stop where the budget runs out (a part of a naming is
            # not a rival of a decisive one)
            candidate = self._grown_candidate(
                rings, base_rows, q_pin, self._groups, budget, stop=strict or bool(candidates)
            )
            if candidate is None:
                continue
            rows = candidate.rows
            if rows in candidates or any(_sub_naming(rows, bigger) for bigger in valid):
                continue
            candidates[rows] = candidate
            limbs_named |= candidate.n > sum(rows[m] >= 0 for m in self._anchors)
            valid.append(rows)
            if self._consistent(candidate):
                consistent.append(rows)
            best_n = max(best_n, candidate.n)
        if candidates and not strict:
            self._grow_on_in_pairs(rings, candidates, budget)
        solved = self.max_hypotheses - budget.hypotheses
        complete = not budget.truncated
        if not candidates:
            self._resume = (self._resume + tried) % max(len(ordered), 1) if not complete else 0
            return Association((None,) * k, Status.LOST, hypotheses=solved, complete=complete)
        # a naming that gives a ring to a marker the camera could not see there (turned away, or behind a
        # link the naming places: a hand before a hip) loses the links of those markers
        seen = [self._seen_part(rings, candidate) for candidate in candidates.values()]
        ranked = sorted((c for c in seen if c is not None), key=lambda c: (-c.n, c.cost))
        if not ranked:
            return Association((None,) * k, Status.LOST, hypotheses=solved, complete=complete)
        best = ranked[0]
        if not complete and not self._decisive(best, rings):
            # the budget ran out before a rival could be ruled out: only a decisive naming is trusted. The next
            # search begins from the best base poses again (a naming was found there: the next frame may show
            # enough of its rings), unless this one resumed and found nothing better than rings of the base
            self._resume = 0 if best.n > len(self._anchors) else (self._resume + tried) % max(len(ordered), 1)
            return Association((None,) * k, Status.LOST, hypotheses=solved, complete=False)
        self._resume = 0
        gap = math.inf
        for other in ranked[1:]:
            if other.n < best.n:
                break
            if _same_naming(best.rows, other.rows):
                continue
            gap = (other.cost - best.cost) / self.pixel_sigma**2
            break
        gap = min(gap, self._symmetric_rival(centres, best))
        q = self.model.configuration_from_pinocchio(best.q_pin)
        rows, unsure = self._verify(centres, best.rows, q)
        names = self._names_of(rows, k)
        status = Status.AMBIGUOUS if gap < self.ambiguity_chi2 else Status.OK
        error_px = math.sqrt(best.cost / best.n)
        return Association(names, status, q, error_px, gap, solved, best.ambiguous + unsure, complete)

    @single_blas_thread
    def extend(self, detections: Detections, names: Sequence[str | None], q: np.ndarray) -> Association | None:
        """Name rings left unnamed while tracking: grow from the estimate q the links with no ring named.

        Such a link's rings all left the view and came back with its joint moved. This is the growth of
        the start-up search started from the tracked naming instead of base poses: each link's
        assignments to the unnamed rings are solved with everything named, and a link is named only if
        one assignment fits clearly better than the others and its rings over-determine the joints they
        newly observe (one ring on a link whose two joints are both unobserved fits under any name).
        Returns the extended naming (``ok``), or None if no ring more was named.
        """
        rows = self._rows_of(names)
        unnamed = sum(name is None for name in names)
        groups = [group for group in self._groups if all(rows[m] < 0 for m in group.markers)]
        if not unnamed or not groups or sum(r >= 0 for r in rows) < 3:
            return None
        rings = _Rings.of(detections)
        named_before = sum(r >= 0 for r in rows)
        q_pin = self.model.pinocchio_from_configuration(q)
        grown, q_pin, ambiguous, _, _ = self._grow(rings, tuple(rows), q_pin, groups)
        rows = list(grown)
        if sum(r >= 0 for r in rows) <= named_before:
            return None
        candidate = self._fit(rings, tuple(rows), q_pin)
        if candidate is None or self._unseen(candidate):
            return None
        q_user = self.model.configuration_from_pinocchio(candidate.q_pin)
        error_px = math.sqrt(candidate.cost / candidate.n)
        extended = self._names_of(candidate.rows, len(names))
        return Association(extended, Status.OK, q_user, error_px, ambiguous_markers=ambiguous)

    def _grow_on_in_pairs(self, rings: _Rings, candidates: dict[tuple[int, ...], _Candidate], budget: _Budget) -> None:
        """The search's second pass: the namings found grown on with links named in pairs, the best first.

        A link its own rings cannot fix (one ring on a shoulder's three joints) is named with its child's
        rings (:meth:`_chained`), which costs more than the first pass's links: only the best namings, while
        the budget lasts, and a few more once one is decisive (its rivals). A rival naming fewer than half
        the decisive one's rings is not grown on: it would have to more than double in pairs to rival it, and
        such a rival is nearly always a wrong base pose's naming, which pairs cost the most and gain nothing
        (the median search halved, ``bench/naming.py``). Skipped rivals still count as tried: the search is
        then not complete. A naming grown on replaces the one it grew from in ``candidates``.
        """
        rivals_left = _RIVAL_TRIES
        for candidate in sorted(candidates.values(), key=lambda c: (-c.n, c.cost)):
            if budget.spent() or rivals_left <= 0:
                budget.truncated = True
                break
            decisive = [c.n for c in candidates.values() if self._decisive(c, rings)]
            if decisive:
                rivals_left -= 1
                if 2 * candidate.n < max(decisive):
                    continue  # too far behind to rival it
            groups = [group for group in self._groups if all(candidate.rows[m] < 0 for m in group.markers)]
            if not groups:
                continue
            grown = self._grown_candidate(
                rings, candidate.rows, candidate.q_pin, groups, budget, stop=True, in_pairs=True
            )
            if grown is not None and grown.n > candidate.n:
                del candidates[candidate.rows]
                grown.ambiguous = tuple(sorted(set(candidate.ambiguous) | set(grown.ambiguous)))
                candidates[grown.rows] = grown

    def _rows_of(self, names: Sequence[str | None]) -> list[int]:
        """Detection row per model marker (-1: not named) of per-detection names."""
        rows = [-1] * len(self.model.marker_names)
        for row, name in enumerate(names):
            if name is not None:
                rows[self.model.marker_index[name]] = row
        return rows

    def _names_of(self, rows: Sequence[int], k: int) -> tuple[str | None, ...]:
        """Per-detection names (None: unnamed) of ``k`` detections from a row per model marker."""
        names: list[str | None] = [None] * k
        for marker, row in enumerate(rows):
            if row >= 0:
                names[row] = self.model.marker_names[marker]
        return tuple(names)

    def _decisive(self, candidate: _Candidate, rings: _Rings) -> bool:
        """A naming that no rival is searched beyond (a few more base poses, :data:`_RIVAL_TRIES`).

        Every ring in view named, checked by the rings' 3D or by enough redundant coordinates; or, with the
        rings' 3D, half of them (:data:`_DECISIVE_SHARE`, and at least :data:`_DECISIVE_RINGS`) with a residual
        that fits the detector's noise: a humanoid
        always shows rings that cannot be named (one ring on a shoulder's three joints), and a rival base pose
        would have to explain as many rings, each where its own 3D puts it.
        """
        k = len(rings.centres)
        if candidate.n == min(k, len(self.model.markers)):
            return rings.positions is not None or candidate.dof >= _TRUSTED_DOF
        return (
            rings.positions is not None
            and candidate.n >= max(_DECISIVE_RINGS, _DECISIVE_SHARE * k)
            and self._consistent(candidate)  # a ring of another link forced in within the inlier distance shows
        )

    def _symmetric_rival(self, centres: np.ndarray, best: _Candidate) -> float:
        """Chi-square gap to the best other naming of the same rings among the base markers (inf if none).

        A naming of base markers alone may have a twin: the layout turned onto itself (a rectangle turned by
        180 degrees). Each permutation of the named rings among those markers is solved by PnP.
        """
        named = [m for m in self._anchors if best.rows[m] >= 0]
        if best.n != len(named) or len(named) < 4 or len(named) > 6:
            return math.inf  # joint markers named too: they break any symmetry of the base
        index = [self._anchor_index[m] for m in named]
        points = self._anchor_points[index]
        pixels = centres[[best.rows[m] for m in named]]
        gap = math.inf
        for permutation in itertools.permutations(range(len(named))):
            if permutation == tuple(range(len(named))):
                continue
            for pose in pnp_poses(self.camera, points, pixels[list(permutation)], max_error_px=self.inlier_px):
                normals = self._anchor_normals[index] @ pose.rotation.T
                if np.all(np.einsum("ij,ij->i", normals, points @ pose.rotation.T + pose.position) < 0):
                    cost = len(named) * pose.error_px**2
                    gap = min(gap, (cost - best.cost) / self.pixel_sigma**2)
        return gap

    def _consistent(self, candidate: _Candidate) -> bool:
        """The naming's residual passes the chi-square test with the detector's noise (false alarm 1e-4)."""
        return candidate.cost / self.pixel_sigma**2 <= chi_square_quantile(candidate.dof, 1e-4)

    def _verify(self, centres: np.ndarray, rows: tuple[int, ...], q: np.ndarray) -> tuple[list[int], tuple[str, ...]]:
        """A found naming checked as tracking checks it.

        A marker with another detection in its gate is named by the fit of the whole configuration, or
        left unnamed when both fit as well.
        """
        rows = list(rows)
        _, contested = self._assign(centres, self.predict(q))
        unsure = []
        for marker, candidates in contested.items():
            if rows[marker] < 0:
                continue
            resolved = self._resolve(centres, rows, marker, candidates, q)
            if resolved[marker] != rows[marker]:
                unsure.append(self.model.marker_names[marker])
            rows = resolved
        return rows, tuple(unsure)

    def _base_hypotheses(self, detections: Detections, budget: _Budget) -> tuple[np.ndarray, np.ndarray]:
        """Base poses (H, 3, 3) rotations and (H, 3) positions of F_o that fit base markers, best first."""
        if detections.has_3d:
            return self._hypotheses_3d(detections)
        return self._hypotheses_2d(detections.centres, budget)

    def _q_pin(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self.model.pinocchio_from_configuration(self.model.configuration_from_pose(R, t))

    def _hypotheses_3d(self, detections: Detections) -> tuple[np.ndarray, np.ndarray]:
        """Rigid fits of base-marker triples to detection triples whose pairwise distances match."""
        positions = detections.positions[:, 0]
        depth = np.abs(positions[:, 2])
        distances = np.linalg.norm(positions[:, None] - positions[None], axis=2)
        tolerance = self._pair_tolerance(positions)
        np.fill_diagonal(distances, np.inf)
        model_sets, triple_of, row_sets = [], [], []
        for t, (a, b, c) in enumerate(self._anchor_triples):
            D = self._anchor_distances
            ab = np.abs(distances - D[a, b]) <= tolerance
            bc = np.abs(distances - D[b, c]) <= tolerance
            ac = np.abs(distances - D[a, c]) <= tolerance
            i, j = np.nonzero(ab)
            pair, k = np.nonzero(bc[j] & ac[i])
            if not len(pair):
                continue
            rows = np.column_stack((i[pair], j[pair], k))
            row_sets.append(rows)
            model_sets.append(np.broadcast_to(self._anchor_points[[a, b, c]], (len(rows), 3, 3)))
            triple_of.append(np.full(len(rows), t))
        if not row_sets:
            return np.zeros((0, 3, 3)), np.zeros((0, 3))
        rows = np.concatenate(row_sets)  # (n, 3) detection rows of each triple
        R, t, rms = kabsch_batch(np.concatenate(model_sets), positions[rows])
        triples = self._anchor_triples[np.concatenate(triple_of)]
        good = rms < 0.01 + 0.02 * float(np.median(depth))
        # the markers face the camera: their normals point back towards it
        normals = np.einsum("nij,nmj->nmi", R, self._anchor_normals[triples])
        points = np.einsum("nij,nmj->nmi", R, self._anchor_points[triples]) + t[:, None, :]
        good &= np.all(np.einsum("nmi,nmi->nm", normals, points) < 0, axis=1)
        # and the rings are turned as their markers (the pose from three rings' 3D is a few degrees off)
        good &= _turned_alike(detections.normals[rows], normals, _sight(positions[rows]), self._pose_cosine).all(axis=1)
        order = np.flatnonzero(good)[np.argsort(rms[good])]
        return R[order], t[order]

    def _pair_tolerance(self, points: np.ndarray) -> np.ndarray:
        """How far (n, n) the distance between two rings' 3D points (n, 3) may be from their markers' [m].

        A ring's 3D is off along its line of sight (its depth, from its size), hardly across it: the error of
        a distance is each depth's error times how much the pair's direction runs along that line of sight.
        """
        depth = np.abs(points[:, 2])
        rays = _sight(points)
        pair = points[None, :, :] - points[:, None, :]
        pair /= np.maximum(np.linalg.norm(pair, axis=2, keepdims=True), 1e-12)
        along = np.abs(np.einsum("abk,ak->ab", pair, rays)) * depth[:, None]
        return 0.005 + self.depth_tolerance * (along + along.T)

    def _hypotheses_2d(self, centres: np.ndarray, budget: _Budget) -> tuple[np.ndarray, np.ndarray]:
        """PnP on base-marker quadruples: affine-predicted ones for coplanar markers, else enumerated."""
        k = len(centres)
        poses = []
        if self._affine is not None and k > 4:
            for rows in self._affine_quadruples(centres, budget):
                anchors = self._affine[0][:4]
                for pose in pnp_poses(
                    self.camera, self._anchor_points[anchors], centres[rows], max_error_px=self.inlier_px
                ):
                    poses.append(pose)
        else:
            m = min(len(self._anchors), 4)
            for anchors in itertools.combinations(range(len(self._anchors)), m):
                for rows in itertools.permutations(range(k), m):
                    if len(poses) > 20 * self.max_hypotheses or budget.spent():
                        break
                    found = pnp_poses(self.camera, self._anchor_points[list(anchors)], centres[list(rows)],
                                      max_error_px=self.inlier_px)  # fmt: skip
                    poses += found
        poses.sort(key=lambda pose: pose.error_px)
        if not poses:
            return np.zeros((0, 3, 3)), np.zeros((0, 3))
        return np.array([pose.rotation for pose in poses]), np.array([pose.position for pose in poses])

    def _affine_quadruples(self, centres: np.ndarray, budget: _Budget, most: int = 100) -> list[np.ndarray]:
        """Detection rows for the affine frame's first four markers, the most plausible first.

        Every ordered triple of detections predicts where the fourth coplanar marker is under weak
        perspective; the nearest detection completes it if it lies within a quarter of the triangle's
        size. The quadruples are then ranked by how well their homography from the markers' plane
        factors as a calibrated camera's, ``K [r1 r2 t]`` with r1, r2 orthogonal and of equal norm (the
        two constraints four points give beyond a homography): those within
        :data:`_HOMOGRAPHY_TOLERANCE` (true ones score below 0.1 at 0.5 px noise, random ones above 0.45 in
        99 % of cases), the best ``most`` first.
        """
        assert self._affine is not None
        _, coordinates, orientation = self._affine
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
            right = np.sign(_cross2(e1, e2)) == orientation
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
        score = self._homography_scores(self.camera.normalised(centres)[rows])
        plausible = np.flatnonzero(score <= _HOMOGRAPHY_TOLERANCE)
        if len(plausible) > most:
            budget.truncated = True  # hypotheses were left out: the search cannot claim to be complete
        return list(rows[plausible[np.argsort(score[plausible])][:most]])

    def _homography_scores(self, image: np.ndarray) -> np.ndarray:
        """How far (T,) homographies from the plane of four markers to points (T, 4, 2) are from a camera's."""
        assert self._affine is not None
        order = self._affine[0][:4]
        plane = self._plane_coordinates[order]  # (4, 2)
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

    def _base_namings(self, rings: _Rings, R: np.ndarray, t: np.ndarray) -> dict[tuple[int, ...], int]:
        """The distinct base namings the poses predict (detection per marker, -1: none; 3 named at least).

        Each pose names a base marker after the nearest detection inside a gate around its predicted
        pixel (and, with the rings' own 3D, near its predicted 3D), every detection once. Returns naming ->
        the index of its best pose in (R, t), the best first.
        """
        namings: dict[tuple[int, ...], int] = {}
        if not len(R):
            return namings
        H, a = len(R), len(self._anchors)
        points = np.einsum("nij,aj->nai", R, self._anchor_points) + t[:, None, :]  # (H, a, 3)
        pixels = self.camera.project(points.reshape(-1, 3)).reshape(H, a, 2)
        dx = rings.centres[None, :, None, 0] - pixels[:, None, :, 0]  # (H, k, a)
        dy = rings.centres[None, :, None, 1] - pixels[:, None, :, 1]
        distance = np.sqrt(dx * dx + dy * dy)
        distance[~np.isfinite(distance)] = np.inf
        spread = np.ptp(np.nan_to_num(pixels), axis=1).max(axis=1)  # (H,) the base's size in the image
        inside = distance <= (3 * self.inlier_px + 0.05 * spread)[:, None, None]
        if rings.positions is not None:
            own = rings.positions[:, 0]  # (k, 3)
            reach = np.linalg.norm(own, axis=1)
            sight = _sight(own)
            along = (points.reshape(-1, 3) @ sight.T).reshape(H, a, -1).transpose(0, 2, 1)  # (H, k, a)
            inside &= (
                np.abs(reach[None, :, None] - along)
                <= (0.01 + 2 * self.depth_tolerance * np.abs(own[:, 2]))[None, :, None]
            )
            if rings.normals is not None:  # turned as the marker is at the pose: an arm's ring before the chest
                turned = np.einsum("nij,aj->nai", R, self._anchor_normals)  # (H, a, 3)
                inside &= _turned_alike(
                    rings.normals[None, :, None], turned[:, None], sight[None, :, None], self._pose_cosine
                )
        cost = np.where(inside, distance, np.inf)
        nearest = np.argmin(cost, axis=1)  # (H, a)
        found = np.isfinite(np.take_along_axis(cost, nearest[:, None, :], axis=1)[:, 0, :])
        chosen = np.where(found, nearest, -1)
        ordered = np.sort(np.where(chosen >= 0, chosen, -1 - np.arange(a)), axis=1)
        for h in np.flatnonzero(np.any(ordered[:, 1:] == ordered[:, :-1], axis=1)):
            # two markers on one detection: the optimal assignment decides
            detection, anchor = linear_sum_assignment(np.where(inside[h], distance[h], 1e6))
            keep = inside[h][detection, anchor]
            chosen[h] = -1
            chosen[h, anchor[keep]] = detection[keep]
        valid = np.flatnonzero((chosen >= 0).sum(axis=1) >= 3)
        if not len(valid):
            return namings
        # each naming once, from its best pose, the best first: by its markers' distances to their rings plus
        # twice the inlier distance per base marker it leaves unnamed (a base ring hidden behind an arm is not
        # outranked by a naming that gives its marker the arm's ring next to it)
        count = (chosen[valid] >= 0).sum(axis=1)
        near = np.take_along_axis(distance[valid], np.maximum(chosen[valid], 0)[:, None, :], axis=1)[:, 0, :]
        score = np.where(chosen[valid] >= 0, near, 0.0).sum(axis=1) + 2 * self.inlier_px * (a - count)
        order = np.lexsort((score, -count))
        _, first = np.unique(chosen[valid][order], axis=0, return_index=True)
        best = valid[order[np.sort(first)]]
        table = np.full((len(best), len(self.model.marker_names)), -1)
        table[:, self._anchors] = chosen[best]
        for h, rows in zip(best.tolist(), table.tolist()):
            namings[tuple(rows)] = h
        return namings

    def _at_pose(self, rings: _Rings, rows: list[int] | tuple[int, ...], q: np.ndarray) -> _Pose:
        """What every group's options at base pose q with ``rows`` named share (computed once for all groups)."""
        taken = set(rows)
        free = np.array([d for d in range(len(rings.centres)) if d not in taken], dtype=np.intp)
        points = tolerance = None
        if rings.positions is not None and len(free):
            points = rings.positions[free, 0]  # (F, 3)
            tolerance = 0.01 + self.depth_tolerance * np.abs(points[:, 2])
        R = matrix_from_quaternion_xyzw(q[3:7])
        gate = 2 * self.inlier_px + 0.1 * _scale_px(self.camera.project(self.model.marker_positions(q)))
        return _Pose(free, points, tolerance, R, np.asarray(q[:3], dtype=float), gate)

    def _group_reach(
        self, rings: _Rings, rows: list[int] | tuple[int, ...], q: np.ndarray, group: _Group, pose: _Pose | None = None
    ) -> int:
        """How many of the group's markers its loci over its whole chain can give free rings at base pose q.

        With the rings' own 3D, a detection whose 3D is outside the sphere bounding the group's loci is not
        free for it (a distractor ring at another depth). ``pose``: :meth:`_at_pose` of the same rows and q,
        if the caller has it.
        """
        pose = pose or self._at_pose(rings, rows, q)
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
        loci = self.camera.project(in_camera.reshape(-1, 3)).reshape(len(group.samples), -1, 2)
        return _assignments(loci, rings.centres[free], pose.gate, allowed, most_only=True)

    def _reachable(self, rings: _Rings, base_rows: tuple[int, ...], q_pin: np.ndarray, enough: int = 0) -> int:
        """An upper bound of the markers a base naming can grow to: its own and what the loci can reach.

        Each group's bound is first the cheap one, its marker count or the free rings whose own 3D lies
        in the sphere bounding its loci if fewer, then, group by group, what its loci can reach; as soon as
        the bound falls below ``enough`` (the best naming found so far) it is returned: the naming cannot
        rival the best, and the rest need not be computed.
        """
        q = self.model.configuration_from_pinocchio(q_pin)
        reach = sum(r >= 0 for r in base_rows)
        pose = self._at_pose(rings, base_rows, q)
        cheap = np.array([len(group.markers) for group in self._groups])
        if pose.points is not None and pose.tolerance is not None and len(self._groups):
            centres = self._group_centres @ pose.R.T + pose.t  # (G, 3)
            offset = pose.points[None, :, :] - centres[:, None, :]  # (G, F, 3)
            inside = np.einsum("gfk,gfk->gf", offset, offset) <= (self._group_radii[:, None] + pose.tolerance) ** 2
            cheap = np.minimum(cheap, inside.sum(axis=1))
        bound = reach + int(cheap.sum())
        for g in self._widest_first:  # the loosest cheap bounds are tightened first
            if bound < enough:
                break
            if cheap[g] and len(self._groups[g].chain) <= _TIGHTENED_CHAIN:
                exact = self._group_reach(rings, base_rows, q, self._groups[g], pose=pose)
                bound -= int(cheap[g]) - exact
        return bound

    def _grown_candidate(
        self,
        rings: _Rings,
        base_rows: tuple[int, ...],
        q_pin: np.ndarray,
        groups: Sequence[_Group],
        budget: _Budget,
        stop: bool = False,
        in_pairs: bool = False,
    ) -> _Candidate | None:
        """A base naming grown along ``groups`` and solved (None if it does not fit).

        With ``stop``, the growth ends where the budget runs out; with ``in_pairs``, the links are those tried
        already, and the growth begins with links named together with a child (:meth:`_chained`).
        """
        rows, q_start, ambiguous, spent, grown = self._grow(
            rings, base_rows, q_pin, groups, budget if stop else None, in_pairs=in_pairs
        )
        budget.hypotheses -= spent
        if grown is not None and grown.rows == rows:
            candidate = grown  # the last link's solve was of the whole naming
        else:
            budget.hypotheses -= 1
            candidate = self._fit(rings, rows, q_start)
        if candidate is not None and rings.positions is None and not self._consistent(candidate):
            return None  # from centres alone nothing else checks a naming: it must fit the noise
        if candidate is None:
            return None
        candidate.ambiguous = ambiguous
        return candidate

    def _seen_between(self, rings: _Rings, candidate: _Candidate, group: _Group) -> bool:
        """Whether a link between the group's and the named ones, none of its rings named, would be seen.

        A foot named through a shin none of whose rings is named has the knee free: the foot's rings fit
        wherever the shin can put them (the other foot's). Then the shin's markers must be hidden or turned
        away at the solution, or one of them have a ring where it is (the shin seen, not named yet: which of
        its markers the camera sees is predicted less surely, by their centres alone).
        """
        rows = candidate.rows
        between = [
            other.markers
            for other in self._groups
            if len(other.chain) < len(group.chain)
            and group.chain[: len(other.chain)] == other.chain
            and all(rows[m] < 0 for m in other.markers)
        ]
        if not between:
            return False
        markers = np.concatenate(between)
        expected = self._expected(candidate.q_pin)[markers]
        if not expected.any():
            return False
        pixels = self.camera.project(self.model.core.marker_positions(candidate.q_pin)[markers[expected]])
        gap = np.linalg.norm(pixels[:, None, :] - rings.centres[None, :, :], axis=2).min(axis=1)
        return bool(np.all(gap > self.inlier_px))

    def _hidden_by(self, rows: Sequence[int], q_pin: np.ndarray, group: _Group) -> list[int]:
        """The named markers of other links that the group's own link hides at q_pin."""
        own = set(group.markers.tolist())
        named = [marker for marker, row in enumerate(rows) if row >= 0 and marker not in own]
        links = [link for link, chain in self._link_chains.items() if tuple(chain) == group.chain]
        if not named or not links:
            return []
        positions, _ = self.model.marker_poses(q_pin, named)
        hidden = self.model.surfaces.hidden(self.model, q_pin, positions, links)
        return [marker for marker, behind in zip(named, hidden) if behind]

    def _seen_part(self, rings: _Rings, candidate: _Candidate) -> _Candidate | None:
        """The candidate without the links of its named markers the camera cannot see (:meth:`_unseen`).

        A marker hidden behind a link the naming places says that one of the two links is named wrongly
        (a hand's ring named for a leg puts the leg before the hand's other ring), and nothing says which:
        both go, the hidden marker's link and the links that hide it (a base marker goes alone, and the
        base stays). The rest is solved again and kept if it still fits and shows no other hidden marker
        (None if not, or if no more than three rings are left).
        """
        unseen = self._unseen(candidate)
        if not unseen:
            return candidate
        model = self.model
        positions = model.marker_poses(candidate.q_pin, unseen)[0]
        chains = {model.marker_chains[m] for m in unseen}
        for link, chain in self._link_chains.items():
            if chain and model.surfaces.hidden(model, candidate.q_pin, positions, [link]).any():
                chains.add(tuple(chain))  # a link before a hidden marker
        chains.discard(())
        dropped = {m for m, chain in enumerate(model.marker_chains) if chain in chains} | set(unseen)
        rows = tuple(-1 if m in dropped else row for m, row in enumerate(candidate.rows))
        if sum(r >= 0 for r in rows) <= 3:
            return None
        fitted = self._fit(rings, rows, candidate.q_pin)
        if fitted is None or self._unseen(fitted):
            return None
        fitted.ambiguous = candidate.ambiguous
        return fitted

    def _unseen(self, candidate: _Candidate) -> list[int]:
        """The named markers the camera cannot see at the candidate's configuration.

        Turned away from it, or hidden by a link the named rings place (every joint of its chain moves a
        named ring): a link whose joints no ring observes is anywhere, and where it is solved says nothing.
        """
        model = self.model
        named = [marker for marker, row in enumerate(candidate.rows) if row >= 0]
        observed = {joint for marker in named for joint in model.marker_chains[marker]}
        positions, normals = model.marker_poses(candidate.q_pin, named)
        unseen = ~facing_camera(positions, normals, self._expected.max_view_angle_deg)
        placed = [link for link, chain in self._link_chains.items() if set(chain) <= observed]
        if placed:
            unseen |= model.surfaces.hidden(model, candidate.q_pin, positions, placed)
        return [marker for marker, hidden in zip(named, unseen) if hidden]

    def _grow(
        self,
        rings: _Rings,
        base_rows: tuple[int, ...],
        q_pin: np.ndarray,
        groups: Sequence[_Group] | None = None,
        budget: _Budget | None = None,
        in_pairs: bool = False,
    ) -> tuple[tuple[int, ...], np.ndarray, tuple[str, ...], int, _Candidate | None]:
        """Add the joint-dependent markers a link at a time, the link with the fewest unobserved joints first.

        A link's loci are drawn over its joints that no named ring observes yet, the others at the
        configuration solved so far, so a limb's segment is found along its own joint alone once its
        parent is named, however deep in the tree it is. Each of the link's distinct assignments that
        explain most of its markers is solved with everything named; the link is named only if one fits
        clearly better than the others and its rings over-determine the joints they newly observe (one ring
        on two unobserved joints fits under any name). A link left unnamed is tried again when a joint of its
        chain becomes observed. ``groups``: the links to grow, in the order that breaks ties (default: the
        tree's); ``budget``: stop when it is spent. With ``in_pairs``, a link its own rings cannot fix is also
        named together with a child link (:meth:`_chained`), and ``groups`` were each tried already at q_pin
        (a naming grown on from the first pass of the search): they are tried again only once more is known.

        Returns:
            The naming, the configuration to solve it from, the markers left unnamed as ambiguous, the
            number of solves spent, and the solved candidate of the last link added (None if none was).
        """
        model = self.model
        rows = list(base_rows)
        unsure: dict[int, list[str]] = {}
        solves = 0
        last: _Candidate | None = None
        q = model.configuration_from_pinocchio(q_pin)
        pending = list(self._groups if groups is None else groups)
        knowledge = self._knowledge(rows, q_pin)
        initial = self._fit(rings, tuple(rows), q_pin, check=False) if sum(r >= 0 for r in rows) >= 3 else None
        cost = initial.cost if initial is not None else 0.0  # of the naming so far [px^2]
        # link -> (joints its loci were drawn over, named rings moved by its joints) when last tried; None: named
        tried: dict[int, tuple[int, int] | None] = {}
        contested: dict[int, list[int]] = {}  # links left unnamed because another link could have their rings
        paired: set[tuple[int, int, int]] = set()  # pairs of them solved together, with so many rings named
        chained: set[tuple[int, int, int]] = set()  # (parent, child, rings named) grown together already
        if in_pairs:  # each link tried already with what is known now
            for i, group in enumerate(pending):
                tried[i] = (len(self._sampled(group, knowledge)), -self._witnesses(rows, group))
        while True:
            choice = None
            if budget is not None and budget.spent():
                break  # what is named so far
            for i, group in enumerate(pending):
                if i in tried and tried[i] is None:
                    continue
                sampled = self._sampled(group, knowledge)
                state = (len(sampled), -self._witnesses(rows, group))
                if (i not in tried or state < tried[i]) and (choice is None or len(sampled) < len(choice[1])):
                    choice = (i, sampled, state)  # not tried yet, or tried before with less known
            if choice is None:
                pair = self._contested_pair(rings, rows, q, pending, contested, paired, knowledge, cost)
                if pair is None and in_pairs:
                    pair = self._chained(rings, rows, q, pending, tried, knowledge, cost, chained, budget)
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
            undetermined = self._undetermined(group, sampled, knowledge)
            columns, samples, free, options = self._link_options(rings, rows, q, group, sampled)
            # an assignment of too few rings to over-determine what they newly observe is never named, nor a
            # rival of one that is (a rival names as many): not solved
            options = [option for option in options if 2 * option[0] > undetermined]
            fits = []
            for option in options[:_LINK_OPTIONS]:  # the best distinct assignments
                trial, start = list(rows), q.copy()
                _apply(option, group, columns, samples, free, trial, start)
                fitted, spent = self._fit_link(rings, trial, model.pinocchio_from_configuration(start), group.markers)
                solves += spent
                if fitted is not None:
                    fits.append(fitted)
            if not fits:
                continue
            best, rival = self._best_of(fits)
            if rival is not None:
                either = [m for m in group.markers if best.rows[m] >= 0 or rival.rows[m] >= 0]
                unsure[i] = [model.marker_names[m] for m in either]
                continue  # two namings of this link fit as well: leave its rings unnamed
            added = [m for m in group.markers if best.rows[m] >= 0]
            redundancy = 2 * len(added) - undetermined
            if redundancy <= 0:
                continue  # rings that any naming would fit: no redundancy for the joints they newly observe
            if (best.cost - cost) / self.pixel_sigma**2 > chi_square_quantile(redundancy, 1e-4):
                continue  # the rings raise the residual beyond the noise: a stand-in (an arm's ring before a hip)
            if self._seen_between(rings, best, group):
                continue  # named through a link none of whose rings is named, that the camera would see there
            taken = [best.rows[m] for m in added]
            if redundancy < _STRONG_REDUNDANCY and self._contested(
                rings, rows, q, pending, tried, (i,), len(sampled), knowledge, taken
            ):
                unsure[i] = [model.marker_names[m] for m in added]
                contested[i] = sampled
                continue  # another link as loose, not named yet, could have these rings (a leg crossing the other)
            grown = self._knowledge(best.rows, best.q_pin)
            if np.any(grown.checks[list(group.velocity)] < _CHECKED):
                continue  # a joint of its chain fixed exactly by these rings: any naming would fit it
            unsure.pop(i, None)
            contested.pop(i, None)
            tried[i] = None
            rows = list(best.rows)
            q = model.configuration_from_pinocchio(best.q_pin)
            knowledge = grown
            last = best
            cost = best.cost
            hidden = self._hidden_by(rows, best.q_pin, group)
            if hidden:  # named after another link's rings where they would be: the link now hides them
                for marker in [*hidden, *group.markers]:
                    rows[marker] = -1
                refit = self._fit(rings, tuple(rows), best.q_pin)
                solves += 1
                if refit is None:
                    break
                tried.pop(i)  # the link again, the rings it stands before freed
                cost = refit.cost
                q = model.configuration_from_pinocchio(refit.q_pin)
                knowledge = self._knowledge(rows, refit.q_pin)
                last = None
        ambiguous = tuple(name for names in unsure.values() for name in names)
        return tuple(rows), model.pinocchio_from_configuration(q), ambiguous, solves, last

    def _knowledge(self, rows: Sequence[int], q_pin: np.ndarray) -> _Knowledge:
        """What the named rings tell of the unknowns at q_pin: which they move, and the covariance of those."""
        model = self.model
        named = [m for m, row in enumerate(rows) if row >= 0]
        support = model.marker_support[named].any(axis=0) if named else np.zeros(model.nv, dtype=bool)
        A = compute_reprojection(model, self.camera, q_pin).A  # (p, 2, nv)
        columns = np.flatnonzero(support)
        rows_A = A[named].reshape(-1, model.nv)[:, columns]
        information = rows_A.T @ rows_A / self.pixel_sigma**2
        scale = np.sqrt(np.maximum(np.diag(information), 1e-300))
        try:  # Jacobi-scaled, so that metres and radians compare
            covariance = np.linalg.inv(information / np.outer(scale, scale)) / np.outer(scale, scale)
        except np.linalg.LinAlgError:
            covariance = np.full((len(columns), len(columns)), np.inf)
        checks = np.zeros(model.nv)
        if len(rows_A):  # Baarda's redundancy numbers of the rows moving each unknown (the estimator's, the core's)
            active = np.ones(len(columns), dtype=bool)
            checks[columns] = _core.covariance(np.ascontiguousarray(rows_A), active, self.pixel_sigma)[2]
        return _Knowledge(support, columns, covariance, A, checks)

    def _witnesses(self, rows: Sequence[int], group: _Group) -> int:
        """How many named rings move with a joint of the group's chain (they pin its loci)."""
        named = [m for m, row in enumerate(rows) if row >= 0]
        return int(np.count_nonzero(self.model.marker_support[np.ix_(named, list(group.velocity))].any(axis=1)))

    def _sampled(self, group: _Group, knowledge: _Knowledge) -> list[int]:
        """Indices in ``group.chain`` of the joints its loci are drawn over.

        The joints no named ring moves; and, when those the named rings do move leave the link's markers
        uncertain by more than :data:`_KNOWN_PX` in the image, also the ones among them known to no better
        than :data:`_KNOWN_SIGMA` (a thigh's four rings alone leave the waist's and the hip's vertical axes
        nearly aligned: fixing the waist's angle there would put the pelvis's loci off its rings).
        """
        unobserved = [k for k, column in enumerate(group.velocity) if not knowledge.support[column]]
        observed = [k for k, column in enumerate(group.velocity) if knowledge.support[column]]
        if not observed:
            return unobserved
        # the base and the observed joints together: their errors are correlated (the rings fix the link's image)
        moved = self.model.marker_support[group.markers].any(axis=0) & knowledge.support
        where = np.searchsorted(knowledge.columns, np.flatnonzero(moved))
        covariance = knowledge.covariance[np.ix_(where, where)]
        if not np.all(np.isfinite(covariance)):
            return sorted(unobserved + observed)
        J = knowledge.A[group.markers][:, :, moved].reshape(-1, len(where))
        spread = np.einsum("ij,jk,ik->i", J, covariance, J)  # variance of each pixel coordinate [px^2]
        if float(spread.max(initial=0.0)) <= _KNOWN_PX**2:
            return unobserved
        # a variance the inverse of a nearly singular information leaves negative: nothing fixes that joint
        variance = np.diag(knowledge.covariance)
        sigma = np.sqrt(np.where(variance > 0, variance, np.inf))
        loose = [k for k in observed if sigma[np.searchsorted(knowledge.columns, group.velocity[k])] > _KNOWN_SIGMA]
        return sorted(unobserved + loose)

    def _undetermined(self, group: _Group, sampled: list[int], knowledge: _Knowledge) -> int:
        """How many directions of a link's sampled joints the named rings leave free.

        The joints no named ring moves, and the directions of the others that the named rings fix to no
        better than the joints' whole range (a waist seen only through a leg it turns with; one ring on a
        shoulder's three joints leaves one): the link's rings must over-determine those.
        """
        observed = [k for k in sampled if knowledge.support[group.velocity[k]]]
        free = len(sampled) - len(observed)
        if observed:
            where = np.searchsorted(knowledge.columns, [group.velocity[k] for k in observed])
            spans = []
            for k in observed:
                lower, upper = self.model.joint_limits[group.chain[k]]
                spans.append(upper - lower if math.isfinite(upper - lower) else 2 * math.pi)
            scale = np.array(spans)
            covariance = knowledge.covariance[np.ix_(where, where)] / np.outer(scale, scale)
            if not np.all(np.isfinite(covariance)):
                return len(sampled)
            free += int(np.count_nonzero(np.linalg.eigvalsh(covariance) > 1.0))
        return free

    def _fit_base(self, rings: _Rings, rows: tuple[int, ...], start_pin: np.ndarray) -> tuple[_Candidate | None, int]:
        """Solve an over-determined base naming, or the best of it with one ring left out, or two.

        The first that fits the noise, down to four rings (a base ring hidden behind an arm has the arm's ring
        next to where it would be named after it), else the whole naming if it fits within the inlier
        distance (a marker a little off its model, before calibration). With the rings' own 3D, only the
        subsets whose rings are as far apart as their markers are solved (most base namings are wrong, and
        the distances rule out nearly all of their subsets without a solve). Returns the candidate (None if
        none fits) and the number of solves spent.
        """
        own = [m for m in self._anchors if rows[m] >= 0]
        solves = 1
        whole = self._fit(rings, rows, start_pin)
        if whole is not None and self._consistent(whole):
            return whole, solves
        agree = self._rigid_pairs(rings, rows, own)
        for left_out in (1, 2):
            if len(own) - left_out < 4:  # three rings would fit any naming: nothing checks them
                if left_out == 1 and whole is None:  # four: leave out the one a robust solve puts farthest
                    return self._three_of_four(rings, rows, start_pin, own, agree), solves + 1
                break
            best = None
            for dropped in itertools.combinations(range(len(own)), left_out):
                kept = [k for k in range(len(own)) if k not in dropped]
                if agree is not None and not agree[np.ix_(kept, kept)].all():
                    continue  # two of its rings closer or farther apart than their markers
                trial = tuple(-1 if m in [own[k] for k in dropped] else row for m, row in enumerate(rows))
                solves += 1
                fitted = self._fit(rings, trial, start_pin)
                if fitted is not None and self._consistent(fitted) and (best is None or fitted.cost < best.cost):
                    best = fitted
            if best is not None:
                return best, solves
        return whole, solves  # within the inlier distance, if not the noise (a marker a little off its model)

    def _rigid_pairs(self, rings: _Rings, rows: Sequence[int], own: list[int]) -> np.ndarray | None:
        """Which pairs of the base markers ``own`` have rings as far apart as they are (None without 3D).

        The tolerance of :meth:`_hypotheses_3d`: a ring's 3D is off along its line of sight.
        """
        if rings.positions is None:
            return None
        points = rings.positions[[rows[m] for m in own], 0]  # (m, 3)
        apart = np.linalg.norm(points[:, None] - points[None], axis=2)
        index = [self._anchor_index[m] for m in own]
        return np.abs(apart - self._anchor_distances[np.ix_(index, index)]) <= self._pair_tolerance(points)

    def _three_of_four(
        self, rings: _Rings, rows: tuple[int, ...], start_pin: np.ndarray, own: list[int], agree: np.ndarray | None
    ) -> _Candidate | None:
        """Of four base rings that do not fit together, the three left without the worst of a robust solve.

        Unchecked, as a naming of three base rings is (the growth checks it): a marker a little off its
        model, before calibration, or a stand-in for a hidden one. With the rings' 3D (``agree``, of
        :meth:`_rigid_pairs`), only a ring whose three others are as far apart as their markers may be left
        out (a stand-in on its marker's pixel, an arm's ring before the chest, is off in depth, not in the
        image): None if no three are.
        """
        loose, errors = self._robust_errors(rings, rows, start_pin, own)
        if loose is None:
            return None
        if agree is not None:
            rigid = [
                k
                for k in range(4)
                if agree[np.ix_([j for j in range(4) if j != k], [j for j in range(4) if j != k])].all()
            ]
            if not rigid:
                return None
            errors = np.where(np.isin(np.arange(4), rigid), errors, -np.inf)
        worst = own[int(np.argmax(errors))]
        three = tuple(-1 if m == worst else row for m, row in enumerate(rows))
        return _Candidate(three, loose.q_pin, math.inf, 3)

    def _robust_errors(
        self, rings: _Rings, rows: Sequence[int], start_pin: np.ndarray, own: list[int]
    ) -> tuple[_Candidate | None, np.ndarray]:
        """A robust, unchecked solve of a naming, and each marker of ``own``'s distance to its ring there [px].

        The rings another link lent the naming stand out of it.
        """
        loose = self._fit(rings, tuple(rows), start_pin, check=False, loss=_LINK_LOSS)
        if loose is None:
            return None, np.zeros(0)
        predicted = self.camera.project(self.model.core.marker_positions(loose.q_pin)[own])
        return loose, np.linalg.norm(predicted - rings.centres[[rows[m] for m in own]], axis=1)

    def _fit_link(
        self, rings: _Rings, rows: list[int], start_pin: np.ndarray, markers: np.ndarray
    ) -> tuple[_Candidate | None, int]:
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
            fitted = self._fit(rings, tuple(rows), start_pin)
            own = [m for m in markers if rows[m] >= 0]
            if fitted is not None or len(own) <= 1:
                return fitted, solves
            solves += 1
            loose, errors = self._robust_errors(rings, rows, start_pin, own)
            if loose is None:
                return None, solves
            outliers = [m for m, error in zip(own, errors) if error > self.inlier_px]
            for m in outliers or [own[int(np.argmax(errors))]]:
                rows[m] = -1

    def _contested_pair(
        self,
        rings: _Rings,
        rows: list[int],
        q: np.ndarray,
        pending: list[_Group],
        contested: dict[int, list[int]],
        paired: set[tuple[int, int, int]],
        knowledge: _Knowledge,
        cost: float,
    ) -> tuple[_Candidate, int, tuple[int, int], _Knowledge] | None:
        """Two links that could each have the other's rings (two thighs), named together if clearly best.

        Their best assignments are solved in pairs that share no ring; the pair is named only if no other
        pairing with as many rings fits as well and the rings of both over-determine the joints they newly
        observe. Returns (the solved naming, solves spent, the two links, what it tells), or None.
        """
        model = self.model
        named = sum(r >= 0 for r in rows)
        solves = 0
        for i, j in itertools.combinations(sorted(contested), 2):
            if (i, j, named) in paired or len(pending[i].chain) != len(pending[j].chain):
                continue  # tried already, or not two limbs' corresponding segments
            paired.add((i, j, named))
            links = []
            for h in (i, j):
                group = pending[h]
                columns, samples, free, options = self._link_options(rings, rows, q, group, contested[h])
                links.append((group, columns, samples, free, options[:_PAIRED_OPTIONS]))
            fits = []
            for first, second in itertools.product(links[0][4], links[1][4]):
                trial, start = list(rows), q.copy()
                for (group, columns, samples, free, _), option in zip(links, (first, second)):
                    _apply(option, group, columns, samples, free, trial, start)
                taken = [trial[m] for g in (links[0][0], links[1][0]) for m in g.markers if trial[m] >= 0]
                if len(taken) != len(set(taken)):
                    continue  # the same ring for both links
                markers = np.concatenate([links[0][0].markers, links[1][0].markers])
                fitted, spent = self._fit_link(rings, trial, model.pinocchio_from_configuration(start), markers)
                solves += spent
                if fitted is not None:
                    fits.append(fitted)
            if not fits:
                continue
            best, rival = self._best_of(fits)
            if rival is not None:
                continue
            added = [m for g in (links[0][0], links[1][0]) for m in g.markers if best.rows[m] >= 0]
            columns = {g.velocity[k] for h, (g, *_) in zip((i, j), links) for k in contested[h]}
            redundancy = 2 * len(added) - sum(not knowledge.support[c] for c in columns)
            grown = self._pair_checked(best, cost, redundancy, (*pending[i].velocity, *pending[j].velocity))
            if grown is None:
                continue
            return best, solves, (i, j), grown
        return None

    def _chained(
        self,
        rings: _Rings,
        rows: list[int],
        q: np.ndarray,
        pending: list[_Group],
        tried: dict,
        knowledge: _Knowledge,
        cost: float,
        attempted: set[tuple[int, int, int]],
        budget: _Budget | None = None,
    ) -> tuple[_Candidate, int, tuple[int, int], _Knowledge] | None:
        """A link its own rings cannot fix named together with a child link (an upper arm and its forearm).

        One ring on a shoulder's three joints fits anywhere along a curve, one on a waist's two at a point or
        two, so the link alone is never named; with the forearm's rings the two links' joints are
        over-determined together. At each of the parent's joint values that put its markers exactly on free
        rings (:meth:`_on_rings`), the child's loci over its own joints are matched to the rings left; the
        pairs' best assignments are solved with everything named and accepted by the growth's rules over
        the joints of both; ``budget``: stop when it is spent. Returns (the solved naming, solves spent, the
        two links, what it tells), or None.
        """
        model = self.model
        named = sum(r >= 0 for r in rows)
        solves = 0
        pairs = []  # (the child's grid size, parent, child, the parent's joints drawn over, the child's own)
        for i, parent in enumerate(pending):
            if i in tried and tried[i] is None:
                continue
            sampled = self._sampled(parent, knowledge)
            if not sampled:
                continue
            for j, child in enumerate(pending):
                if j == i or (j in tried and tried[j] is None) or (i, j, named) in attempted:
                    continue
                if self._parent_chain[child.chain] != parent.chain:
                    continue  # not the parent's own child (a hand below an upper arm: the forearm between)
                extra = list(range(len(parent.chain), len(child.chain)))
                if any(knowledge.support[child.velocity[k]] for k in extra):
                    continue  # a descendant already named observes the child's joints: the child grows alone
                pairs.append((len(child.suffixes[len(extra)][0]), i, j, sampled, extra))
        curves: dict[int, _Curve] = {}
        for _, i, j, sampled, extra in sorted(pairs, key=lambda pair: pair[:3]):  # the cheapest first (an elbow's)
            if budget is not None and budget.spent():
                return None
            parent, child = pending[i], pending[j]
            attempted.add((i, j, named))
            if i not in curves:
                curves[i] = self._on_rings(rings, rows, q, parent, sampled)
            curve = curves[i]
            if not len(curve.points):
                continue
            grid, step = child.suffixes[len(extra)]  # the child's own joints, the last of its chain
            child_columns = [child.columns[k] for k in extra]
            along = self._curve_steps(q, curve, child.markers)
            markers = np.concatenate([parent.markers, child.markers])
            undetermined = self._undetermined(parent, sampled, knowledge) + len(extra)
            options = []  # (score, the pair's naming, its start)
            for point, on, moved in zip(curve.points, curve.rows, along):
                trial, start = list(rows), q.copy()
                for marker, row in zip(parent.markers.tolist(), on.tolist()):
                    trial[marker] = row
                start[curve.columns] = point
                match = self._match(rings, trial, start, child_columns, grid, child.markers, step + moved)
                if match is None:
                    continue
                named_parent = int(np.count_nonzero(on >= 0))
                # too few rings to over-determine the two links' joints are not solved
                least = math.ceil((undetermined + _CHAINED_REDUNDANCY) / 2) - named_parent
                found = _assignments(
                    match.loci, match.centres, match.gate, match.allowed, least=least, most=_PAIRED_OPTIONS
                )
                for count, total, sample, chosen in found:
                    naming = list(trial)
                    for marker, index in zip(child.markers, chosen):
                        naming[marker] = int(match.free[index]) if index >= 0 else -1
                    at = start.copy()
                    at[child_columns] = match.samples[sample]
                    options.append((total + match.gate * (len(child.markers) - count), tuple(naming), at))
            options.sort(key=lambda option: option[0])
            fits, seen = [], set()
            for _, naming, at in options:
                if naming in seen:
                    continue
                seen.add(naming)
                fitted, spent = self._fit_link(rings, list(naming), model.pinocchio_from_configuration(at), markers)
                solves += spent
                if fitted is not None:
                    fits.append(fitted)
                if len(seen) >= _LINK_OPTIONS:
                    break
            if not fits:
                continue
            best, rival = self._best_of(fits)
            if rival is not None:
                continue  # two namings of the pair fit as well
            if all(best.rows[m] < 0 for m in parent.markers) or all(best.rows[m] < 0 for m in child.markers):
                continue  # one link's rings dropped: not a pair
            added = [m for m in markers if best.rows[m] >= 0]
            redundancy = 2 * len(added) - undetermined
            if redundancy < _CHAINED_REDUNDANCY:
                continue  # one coordinate to spare: a hand's ring before a hidden pelvis fits it as well
            taken = [best.rows[m] for m in added]
            if redundancy < _STRONG_REDUNDANCY and self._contested(
                rings, rows, q, pending, tried, (i, j), len(sampled) + len(extra), knowledge, taken
            ):
                continue  # another link as loose could have these rings
            grown = self._pair_checked(best, cost, redundancy, child.velocity)
            if grown is None:
                continue
            return best, solves, (i, j), grown
        return None

    def _best_of(self, fits: list[_Candidate]) -> tuple[_Candidate, _Candidate | None]:
        """The fit naming most markers at the lowest cost, and a rival that names as many as well (or None).

        Most markers first: a link's rings dropped fit better. A rival gives some ring another name and
        fits within the ambiguity margin of the best.
        """
        fits = sorted(fits, key=lambda c: (-c.n, c.cost))
        best = fits[0]
        rivals = [f for f in fits[1:] if f.n == best.n and not _same_naming(best.rows, f.rows)]
        if rivals and (rivals[0].cost - best.cost) / self.pixel_sigma**2 < self.ambiguity_chi2:
            return best, rivals[0]
        return best, None

    def _pair_checked(
        self, best: _Candidate, cost: float, redundancy: int, velocity: Sequence[int]
    ) -> _Knowledge | None:
        """What two links named together tell, if they pass the growth's rules for a link (None if not).

        Their rings raise the residual from ``cost`` by no more than the noise over their ``redundancy``, no
        named ring is hidden at the naming (nor turned away), and every joint of their chains (``velocity``)
        is then checked by a redundant ring.
        """
        if redundancy <= 0 or (best.cost - cost) / self.pixel_sigma**2 > chi_square_quantile(redundancy, 1e-4):
            return None  # rings any naming fits, or that raise the residual beyond the noise (stand-ins)
        if self._unseen(best):
            return None  # a ring named where a link the naming places hides its marker, or the two hide one
        grown = self._knowledge(best.rows, best.q_pin)
        if np.any(grown.checks[list(velocity)] < _CHECKED):
            return None  # a joint fixed exactly by these rings: any naming would fit it
        return grown

    def _on_rings(self, rings: _Rings, rows: Sequence[int], q: np.ndarray, group: _Group, sampled: list[int]) -> _Curve:
        """Values of a link's ``sampled`` joints that put its markers exactly on free rings.

        Its loci samples are grouped by the way they put the link's markers on rings (each on its nearest
        inside the gate); of each way, up to :data:`_POINTS_PER_WAY` samples spread over it (farthest
        first, a grid step and a half apart at least) are moved onto their rings by solving those joints
        alone on the link's markers: points along the curve of solutions (one ring on three joints), or
        the isolated ones (one ring on two). At most :data:`_CHAINED_POINTS` in all, the ways whose best
        sample is nearest to its rings first.
        """
        model = self.model
        u = len(sampled)
        columns, samples, step = self._link_samples(group, sampled)
        spacing = np.array([np.diff(np.unique(samples[:, c])).min(initial=1.0) for c in range(u)])
        g = len(group.markers)
        none = _Curve(columns, np.zeros((0, u)), np.zeros((0, g), dtype=np.intp), spacing, np.zeros(0, dtype=bool))
        match = self._match(rings, rows, q, columns, samples, group.markers, step)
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
            if len(points) >= _CHAINED_POINTS:
                break
            members = usable[which == w]
            X = match.samples[members] / spacing
            chosen = [int(np.argmin(score[members]))]
            apart = np.max(np.abs(X - X[chosen[0]]), axis=1)
            while len(chosen) < _POINTS_PER_WAY and apart.max(initial=0.0) >= 1.5:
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
                    model, self.camera, problem, model.pinocchio_from_configuration(start),
                    noise_px=0.5 * self.inlier_px, max_iterations=20, tolerance_px=1e-2,
                )  # fmt: skip
                if float(problem.marker_errors(solution.reprojection).max()) > self.inlier_px:
                    continue
                point = model.configuration_from_pinocchio(solution.reprojection.q_pin)[columns]
                if not any(np.max(np.abs(point - p) / spacing) < 0.5 for p in found):
                    found.append(point)
            points += found
            point_rows += [ways[w]] * len(found)
        loose = np.array([u > 2 * int(np.count_nonzero(r >= 0)) for r in point_rows], dtype=bool)
        return _Curve(columns, np.array(points).reshape(-1, u), np.array(point_rows, dtype=np.intp).reshape(-1, g),
                      spacing, loose)  # fmt: skip

    def _curve_steps(self, q: np.ndarray, curve: _Curve, markers: np.ndarray) -> np.ndarray:
        """Per point of a curve, how far ``markers`` move [m] to its nearest neighbour along the same way.

        Zero for isolated solutions (a ring's two coordinates fixing the link's joints) and for a way with
        one point; the child's loci from a point cover half of that on either side.
        """
        steps = np.zeros(len(curve.points))
        if not curve.loose.any():
            return steps
        moved = self._loci(q, curve.columns, curve.points, markers)[0]  # (M, g, 3)
        X = curve.points / curve.spacing
        for m in np.flatnonzero(curve.loose):
            same = np.flatnonzero(np.all(curve.rows == curve.rows[m], axis=1))
            same = same[same != m]
            if len(same):
                n = same[int(np.argmin(np.max(np.abs(X[same] - X[m]), axis=1)))]
                steps[m] = float(np.linalg.norm(moved[n] - moved[m], axis=1).max())
        return steps

    def _contested(
        self,
        rings: _Rings,
        rows: list[int],
        q: np.ndarray,
        pending: list[_Group],
        tried: dict,
        links: Sequence[int],
        most: int,
        knowledge: _Knowledge,
        taken: list[int],
    ) -> bool:
        """Whether a link not named yet other than ``links``, drawn over ``most`` joints at most, fits ``taken``.

        Fitting: one of its assignments that takes one of those rings solves with everything named.
        """
        model = self.model
        for h, other in enumerate(pending):
            if h in links or (h in tried and tried[h] is None):
                continue
            loose = self._sampled(other, knowledge)
            if len(loose) > most:
                continue
            columns, samples, free, options = self._link_options(rings, rows, q, other, loose)
            solved = 0
            for option in options:
                trial, start = list(rows), q.copy()
                _apply(option, other, columns, samples, free, trial, start)
                if not any(trial[marker] in taken for marker in other.markers):
                    continue
                if self._fit(rings, tuple(trial), model.pinocchio_from_configuration(start)) is not None:
                    return True
                solved += 1
                if solved >= _LINK_OPTIONS:
                    break
        return False

    def _link_options(
        self, rings: _Rings, rows: list[int], q: np.ndarray, group: _Group, unobserved: list[int]
    ) -> tuple[list[int], np.ndarray, np.ndarray, list]:
        """A link's loci over its chain's joints ``unobserved`` (the rest at q) matched to the free detections.

        Returns the configuration columns sampled, their samples (S, u), the free detection rows, and the
        distinct assignments, best first (as :func:`_assignments`).
        """
        columns, samples, step = self._link_samples(group, unobserved)
        match = self._match(rings, rows, q, columns, samples, group.markers, step)
        if match is None:  # no assignment: no detection row is ever looked up
            return columns, samples, np.zeros(0, dtype=np.intp), []
        return columns, match.samples, match.free, _assignments(match.loci, match.centres, match.gate, match.allowed)

    def _link_samples(self, group: _Group, sampled: list[int]) -> tuple[list[int], np.ndarray, float]:
        """Columns, loci grid (S, u) and step of a link's joints ``sampled`` (indices in its chain).

        The step is the largest move of its markers between neighbouring samples [m]. The chain's last
        joints have their grid built with the group; other subsets get one of about :data:`_SUFFIX_SAMPLES`
        samples, with the step of the suffix as long.
        """
        u = len(sampled)
        samples, step = group.suffixes[u]
        if sampled != list(range(len(group.chain) - u, len(group.chain))):  # not the chain's last joints
            axes = self._joint_axes([group.chain[k] for k in sampled], _SUFFIX_SAMPLES, least=2)
            samples = _grid(axes)
        return [group.columns[k] for k in sampled], samples, step

    def _match(
        self,
        rings: _Rings,
        rows: Sequence[int],
        q: np.ndarray,
        columns: list[int],
        samples: np.ndarray,
        markers: np.ndarray,
        step: float,
    ) -> _Match | None:
        """Loci of ``markers`` over ``samples`` of the configuration's ``columns``, and the rings they can take.

        The other columns stay at q; None when no free detection can take a marker. A marker turned away
        from the camera at a sample takes no ring there (its locus point is NaN); the gate is half of
        ``step`` [m], the largest move of a marker between neighbouring samples, in the image, plus the
        error of the joints solved so far; with the rings' own 3D, a detection may take a marker only where
        its depth along the line of sight is the locus point's.
        """
        pose = self._at_pose(rings, rows, q)
        if not len(pose.free):
            return None
        in_camera, normals = self._loci(q, columns, samples, markers)  # (S, g, 3) in F_c
        facing = np.einsum("sgk,sgk->sg", normals, in_camera) < -_FACING_COSINE * np.linalg.norm(in_camera, axis=2)
        keep = facing.any(axis=1)
        if not keep.any():
            return None
        samples, in_camera, facing = samples[keep], in_camera[keep], facing[keep]
        depth = max(float(in_camera[..., 2].min()), 1e-3)
        gate = 3 * self.inlier_px + 0.5 * step * max(self.camera.fx, self.camera.fy) / depth
        loci = self.camera.project(in_camera.reshape(-1, 3)).reshape(len(samples), -1, 2)
        loci[~facing] = np.nan
        # only the detections inside the loci's box (widened by the gate) can be assigned
        finite = loci[np.all(np.isfinite(loci), axis=2)]
        centres = rings.centres[pose.free]
        inside = np.all((centres >= finite.min(axis=0) - gate) & (centres <= finite.max(axis=0) + gate), axis=1)
        if not inside.any():
            return None
        allowed = None
        if pose.points is not None and pose.tolerance is not None:  # a ring's depth must be its locus point's
            points = pose.points[inside]
            rays = _sight(points)
            along = in_camera.reshape(-1, 3) @ rays.T - np.einsum("fk,fk->f", points, rays)  # (S g, F)
            allowed = (np.abs(along) <= pose.tolerance[inside]).reshape(len(samples), len(markers), -1)
        return _Match(samples, pose.free[inside], loci, centres[inside], gate, allowed)

    def _fit(
        self,
        rings: _Rings,
        rows: tuple[int, ...],
        start_pin: np.ndarray,
        check: bool = True,
        loss: RobustLoss | None = None,
    ) -> _Candidate | None:
        """Solve a naming (robustly with ``loss``); with ``check``, None unless every named ring fits.

        Fitting means: within ``inlier_px``, facing the camera and, with the rings' own 3D, where its
        marker is and turned as it is (either circle-pose solution).
        """
        model = self.model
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
        if not in_front(compute_reprojection(model, self.camera, start_pin), 0.01):
            return None
        solution = solve_least_squares(
            model, self.camera, problem, start_pin, loss=loss, noise_px=0.5 * self.inlier_px, max_iterations=40,
            tolerance_px=1e-2,
        )  # fmt: skip
        norms = problem.marker_errors(solution.reprojection)
        if not np.all(np.isfinite(norms)):
            return None
        if check:
            if float(norms.max()) > self.inlier_px:
                return None
            positions, normals = model.marker_poses(solution.reprojection.q_pin)
            facing = np.einsum("ij,ij->i", normals, positions)
            if np.any(facing[visible] >= 0.0):
                return None  # a ring seen from behind: printed on a surface, it would be hidden
            if rings.positions is not None:
                named = np.flatnonzero(visible)
                own = rings.positions[[rows[m] for m in named]]  # (m, 2, 3)
                gap = _along_sight(own - positions[named, None, :], own).min(axis=1)
                if np.any(gap > 0.01 + self.depth_tolerance * np.abs(own[:, 0, 2])):
                    return None  # a ring whose own 3D is elsewhere: another ring in the line of sight
                turned = None if rings.normals is None else rings.normals[[rows[m] for m in named]]
                if (
                    turned is not None
                    and not _turned_alike(turned, normals[named], _sight(own[:, 0]), self._normal_cosine).all()
                ):
                    return None  # a ring turned otherwise than its marker: another link's ring
        return _Candidate(rows, solution.reprojection.q_pin, solution.cost, int(visible.sum()), problem.dof)


def _assignments(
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


def _apply(
    option: tuple,
    group: _Group,
    columns: list[int],
    samples: np.ndarray,
    free: np.ndarray,
    rows: list[int],
    start: np.ndarray,
) -> None:
    """Write a link's assignment (an :func:`_assignments` entry) into ``rows``, its sample into ``start``."""
    _, _, sample, chosen = option
    for marker, index in zip(group.markers, chosen):
        rows[marker] = int(free[index]) if index >= 0 else -1
    start[columns] = samples[sample]


def _along_sight(gap: np.ndarray, points: np.ndarray) -> np.ndarray:
    """|component of ``gap`` (..., 3) along the line of sight of ``points`` (broadcast, ..., 3)| [m].

    A ring's own 3D is off along that line (its depth comes from its size) and hardly across it, where the
    reprojection already checks it.
    """
    return np.abs(np.einsum("...k,...k->...", gap, points)) / np.maximum(np.linalg.norm(points, axis=-1), 1e-12)


def _sight(points: np.ndarray) -> np.ndarray:
    """Unit lines of sight (..., 3) of points (..., 3) in F_c."""
    return points / np.maximum(np.linalg.norm(points, axis=-1, keepdims=True), 1e-12)


def _turned_alike(turned: np.ndarray, normals: np.ndarray, sight: np.ndarray, cosine: float) -> np.ndarray:
    """Whether rings' own normals (..., 2, 3: either circle-pose solution) agree with markers' (..., 3).

    Within the angle of ``cosine``, or both facing the camera along ``sight`` (..., 3) within
    :data:`_FRONTAL_DEG`: a face-on ring's tilt is measured worst and in no defined direction. The leading
    dimensions broadcast.
    """
    alike = np.abs(np.einsum("...sk,...k->...s", turned, normals)).max(axis=-1) >= cosine
    marker_frontal = np.abs(np.einsum("...k,...k->...", normals, sight)) >= _FRONTAL_COSINE
    ring_frontal = np.abs(np.einsum("...sk,...k->...s", turned, sight)).max(axis=-1) >= _FRONTAL_COSINE
    return alike | (marker_frontal & ring_frontal)


def _grid(axes: Sequence[np.ndarray], most: int = _MOST_SAMPLES) -> np.ndarray:
    """(S, len(axes)) every combination of the axes' values, or ``most`` samples within their ranges.

    The combinations in the order of ``itertools.product`` (one empty sample for no axis); when there would
    be more than ``most``, ``most`` quasi-random samples (a scrambled Halton sequence, seeded) spread over
    the axes' ranges instead, so that a long chain costs what a chain of eight joints does, never the
    product of its axes.
    """
    if not axes:
        return np.zeros((1, 0))
    if _is_full(axes, most):
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes)).astype(float)
    lower = np.array([float(axis.min()) for axis in axes])
    upper = np.array([float(axis.max()) for axis in axes])
    unit = qmc.Halton(d=len(axes), scramble=True, seed=0).random(most)
    return lower + unit * (upper - lower)


def _is_full(axes: Sequence[np.ndarray], most: int = _MOST_SAMPLES) -> bool:
    """Whether :func:`_grid` of these axes is their full product (at most ``most`` samples)."""
    return math.prod(len(axis) for axis in axes) <= most


def _sub_naming(rows: tuple[int, ...], bigger: tuple[int, ...]) -> bool:
    """Every marker ``rows`` names is named the same in ``bigger``."""
    return all(r < 0 or r == b for r, b in zip(rows, bigger))


def _same_naming(a: tuple[int, ...], b: tuple[int, ...]) -> bool:
    """The two namings (detection per marker) give no detection two different names."""
    name_a = {row: marker for marker, row in enumerate(a) if row >= 0}
    name_b = {row: marker for marker, row in enumerate(b) if row >= 0}
    return all(name_b.get(row, marker) == marker for row, marker in name_a.items())


def _scale_px(predicted: np.ndarray) -> float:
    finite = predicted[np.all(np.isfinite(predicted), axis=1)]
    return float(np.ptp(finite, axis=0).max()) if len(finite) > 1 else 0.0


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Z of the cross product of 2D vectors (..., 2)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
