"""The records the naming's stages pass one another: rings, candidates, link groups, loci, the budget."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..detect.detections import Detections


class Rings(NamedTuple):
    """One frame's rings as the search uses them."""

    centres: np.ndarray  # (k, 2) [px]
    positions: np.ndarray | None  # (k, 2, 3) both circle-pose solutions in F_c [m], or None without 3D
    normals: np.ndarray | None = None  # (k, 2, 3) their unit normals in F_c, or None without 3D

    @classmethod
    def of(cls, detections: Detections) -> Rings:
        """A frame's detections, with their own 3D when the detector knew the camera and the ring size."""
        if detections.has_3d and len(detections):
            return cls(detections.centres, detections.positions, detections.normals)
        return cls(detections.centres, None)


@dataclass
class Candidate:
    """A naming solved: its rows, its configuration, its residual and redundancy, its markers left unsure."""

    rows: tuple[int, ...]  # detection index per model marker, -1 when unassigned
    q_pin: np.ndarray
    cost: float
    n: int
    dof: int = 0  # redundancy 2 n - k of the solve
    ambiguous: tuple[str, ...] = ()


class Knowledge(NamedTuple):
    """What a partial naming tells of the unknowns (for drawing the next link's loci)."""

    support: np.ndarray  # (nv,) the unknowns some named ring moves
    columns: np.ndarray  # their indices
    covariance: np.ndarray  # (c, c) their covariance from the named rings, at the detector's noise
    A: np.ndarray  # (p, 2, nv) every marker's d pixel / d v at the solved configuration
    checks: np.ndarray  # (nv,) each unknown's sum of the redundancy numbers of the named rows moving it


class Pose(NamedTuple):
    """A base pose's share of every group's options: the free detections, their 3D, the pose, the gate."""

    free: np.ndarray  # (F,) detection rows not named
    points: np.ndarray | None  # (F, 3) their rings' own 3D in F_c [m]
    tolerance: np.ndarray | None  # (F,) how far a ring's 3D may be from a locus point [m]
    R: np.ndarray  # (3, 3) the base's rotation in F_c
    t: np.ndarray  # (3,) its position [m]
    gate: float  # largest distance of a detection to a marker's locus point [px]


class Match(NamedTuple):
    """Markers' loci over joint samples, and the free detections that may take them."""

    samples: np.ndarray  # (S, c) the samples at which a marker faces the camera
    free: np.ndarray  # (F,) the detection rows that may be assigned
    loci: np.ndarray  # (S, g, 2) the markers in the image [px], NaN where turned away
    centres: np.ndarray  # (F, 2) those detections [px]
    gate: float  # largest distance of a detection to a marker's locus point [px]
    allowed: np.ndarray | None  # (S, g, F) with the rings' 3D: which detections may take each marker


class Curve(NamedTuple):
    """A link's joint values that put its markers exactly on free rings (:meth:`Associator._on_rings`)."""

    columns: list[int]  # the configuration columns of its joints drawn over
    points: np.ndarray  # (M, u) their values, the best ways first
    rows: np.ndarray  # (M, g) the detection row of each of the link's markers at each (-1: none)
    spacing: np.ndarray  # (u,) the loci grid's step per joint
    loose: np.ndarray  # (M,) the point lies on a curve of solutions (fewer coordinates than joints)


@dataclass(frozen=True)
class Group:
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


@dataclass
class Budget:
    """What a search may still spend."""

    hypotheses: int
    seconds: float
    start: float = field(default_factory=time.thread_time)
    truncated: bool = False  # some hypotheses were not generated

    def spent(self) -> bool:
        """Whether no hypothesis or no CPU time is left (then the search is not complete)."""
        if self.hypotheses <= 0 or time.thread_time() - self.start > self.seconds:
            self.truncated = True
            return True
        return False
