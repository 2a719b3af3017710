"""What every stage of the naming reads: the model, the camera, the settings and the tables built from them.

The base markers' tables are built with the context; the link groups' loci (:mod:`vvstrack.naming.loci`)
on the first search, since tracking named or predicted rings never needs them.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from ..camera import Camera
from ..exceptions import InputError
from ..geometry import ExpectedMarkers
from ..model import ArticulatedModel
from .base_poses import affine_frame, conditioned_triples, in_plane
from .loci import marker_groups
from .records import Group


class Context:
    """The model, the camera, the naming's settings (see :class:`~vvstrack.naming.Associator`) and its tables.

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
        budget_s: float = 0.05,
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
        self.normal_cosine = math.cos(math.radians(min(self.normal_tolerance_deg, 90.0)))
        self.pose_cosine = math.cos(math.radians(min(2 * self.normal_tolerance_deg, 90.0)))  # a base pose's
        base = set(model.base_marker_names)
        self.anchors = np.array([i for i, name in enumerate(model.marker_names) if name in base], dtype=np.intp)
        self.anchor_index = {int(m): k for k, m in enumerate(self.anchors)}  # marker -> its row among them
        at_origin = model.at_base_origin()
        self.anchor_points = model.marker_positions(at_origin)[self.anchors]  # in F_o
        self.anchor_normals = model.marker_normals(at_origin)[self.anchors]
        self.anchor_distances = np.linalg.norm(self.anchor_points[:, None] - self.anchor_points[None], axis=2)
        self.anchor_triples = conditioned_triples(self)
        self.affine = affine_frame(self)
        self.plane_coordinates = in_plane(self.anchor_points)
        self.resume = 0  # the base naming the next search begins from (one cut short resumes where it stopped)
        self.expected = ExpectedMarkers(model)
        self.link_chains = {link: model.link_chain(link) for link in model.surfaces.links}
        self.last_prediction: tuple[np.ndarray, np.ndarray] | None = None  # (a read-only q, its pixels)

    # The search's tables, built on its first use. ``_groups`` keeps its private name: the tests and
    # benchmarks check that it is absent from ``__dict__`` until a search needs it.

    def build_tables(self) -> None:
        """Build the search's tables now (the first search does it otherwise, outside its budget)."""
        self.group_centres, self.widest_first, self.parent_chain  # noqa: B018 (each builds _groups, radii)

    @cached_property
    def _groups(self) -> list[Group]:
        return marker_groups(self, self.model.at_base_origin())

    @cached_property
    def group_centres(self) -> np.ndarray:
        """(G, 3) each group's bounding sphere's centre in F_o."""
        return np.array([group.centre for group in self._groups]).reshape(-1, 3)

    @cached_property
    def group_radii(self) -> np.ndarray:
        """(G,) each group's bounding sphere's radius [m]."""
        return np.array([group.radius for group in self._groups])

    @cached_property
    def widest_first(self) -> list[int]:
        """The groups' indices, the widest bounding sphere first."""
        return np.argsort(-self.group_radii, kind="stable").tolist()

    @cached_property
    def parent_chain(self) -> dict[tuple[str, ...], tuple[str, ...] | None]:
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
