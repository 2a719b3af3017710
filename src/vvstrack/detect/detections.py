"""What every detector returns: the rings found in one image, their conics, and their 3D on demand.

The centres are what the estimator uses; the conics give each ring's size and its two circle poses (3D
position and normal, from the ring's known diameter), which the naming uses to form hypotheses.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
import numpy.typing as npt

from .conics import circle_poses, ellipses_from_conics


@dataclass(frozen=True)
class Detections:
    """Rings found in one image (k of them, in no particular order; the rings are identical).

    Attributes:
        centres: (k, 2) projected centres of the rings ``(u, v)`` [px].
        outer: (k, 3, 3) conics of the outer edges, pixel coordinates.
        inner: (k, 3, 3) conics of the inner edges, pixel coordinates.
        quality: (k,) in [0, 1]: fraction of good edge rays times the agreement of fit and ratio.
        thresholds: (k,) grey level midway between each ring's dark and light levels.
        outer_normalised: (k, 3, 3) outer conics in undistorted normalised coordinates ``(X/Z, Y/Z)``;
            None without a camera, or computed from ``camera_matrix`` when needed.
        inner_normalised: the inner ones likewise.
        outer_radius: the rings' outer radius [m], None if unknown (then no 3D).
        blur_px: (k,) width (Gaussian sigma) of the outer edge's profile [px], None if not measured; it
            corrects the apparent size for the shrinking of a blurred disc, ``sigma^2 / (2 R)``.
        camera_matrix: (3, 3) K of a distortion-free camera, to normalise the conics on demand.
        edge_radii: (k, 2, R) distance from each centre to the outer and inner edge along the detector's
            rays [px] (where the next frame's measurement starts).
        covered: (k,) share of each ring's outer edge not seen (an occluder over it; 0 for a ring
            measured all round), None when no ring was measured from its arcs (:mod:`.arcs`).
        centre_covariance: (k, 2, 2) covariance of each centre [px^2] where the detector measured it
            (rings measured from their arcs: it grows as the arcs shorten); NaN for a ring measured all
            round (the estimator's pixel noise applies), None when no ring has one.
        motion_blur_px: (k, 2) the motion blur each ring was measured under, measured from the ring: its
            length along its direction [px] (the sign is arbitrary); NaN for a ring measured as sharp,
            None when no ring was measured as blurred.
    """

    centres: np.ndarray
    outer: np.ndarray
    inner: np.ndarray
    quality: np.ndarray
    thresholds: np.ndarray
    outer_normalised: np.ndarray | None = None
    inner_normalised: np.ndarray | None = None
    outer_radius: float | None = None
    blur_px: np.ndarray | None = None
    camera_matrix: np.ndarray | None = None
    edge_radii: np.ndarray | None = None
    covered: np.ndarray | None = None
    centre_covariance: np.ndarray | None = None
    motion_blur_px: np.ndarray | None = None

    _PER_RING = ("centres", "outer", "inner", "quality", "thresholds", "outer_normalised", "inner_normalised",
                 "blur_px", "edge_radii", "covered", "centre_covariance", "motion_blur_px")  # fmt: skip
    #: per-ring fields a part may lack when parts are concatenated, and the value its rings get
    _FILLED = {"covered": 0.0, "centre_covariance": math.nan, "motion_blur_px": math.nan}

    def __len__(self) -> int:
        return len(self.centres)

    @classmethod
    def empty(cls, normalised: bool = False, outer_radius: float | None = None) -> Detections:
        """No ring."""
        conics = np.empty((0, 3, 3))
        n = (conics, conics) if normalised else (None, None)
        return cls(np.empty((0, 2)), conics, conics, np.empty(0), np.empty(0), *n, outer_radius, np.empty(0))

    @classmethod
    def from_centres(cls, centres: npt.ArrayLike) -> Detections:
        """Detections known only by their centres (k, 2) [px], e.g. read from a CSV file (no ellipses, no 3D)."""
        centres = np.asarray(centres, dtype=float).reshape(-1, 2)
        k = len(centres)
        conics = np.full((k, 3, 3), np.nan)
        return cls(centres, conics, conics.copy(), np.ones(k), np.full(k, np.nan))

    def subset(self, index: npt.ArrayLike) -> Detections:
        """The rings at ``index`` (integer indices or a boolean mask)."""
        index = np.asarray(index)
        if index.dtype == bool:
            if index.all():
                return self
        else:
            index = index.astype(np.intp)
        picked = {name: getattr(self, name) for name in self._PER_RING}
        picked = {name: None if value is None else value[index] for name, value in picked.items()}
        return dataclasses.replace(self, **picked)

    @staticmethod
    def concatenate(parts: Sequence[Detections]) -> Detections:
        """One Detections from several of the same detector."""
        parts = [part for part in parts if len(part)] or list(parts[:1])
        if len(parts) == 1:
            return parts[0]
        joined = {}
        for name in Detections._PER_RING:
            values = [getattr(part, name) for part in parts]
            if name in Detections._FILLED and any(v is not None for v in values):
                given = next(v for v in values if v is not None)
                fill = Detections._FILLED[name]
                values = [np.full((len(p), *given.shape[1:]), fill) if v is None else v for p, v in zip(parts, values)]
            joined[name] = None if any(v is None for v in values) else np.concatenate(values)
        return dataclasses.replace(parts[0], **joined)

    def ellipses(self, which: str = "outer") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (k, 2), semi-axes (major, minor) (k, 2) [px] and major-axis angles (k,) [rad]."""
        return ellipses_from_conics(self.outer if which == "outer" else self.inner)

    @property
    def diameters(self) -> np.ndarray:
        """(k,) outer diameter along the major axis [px]."""
        return 2.0 * self.ellipses()[1][:, 0]

    @property
    def has_3d(self) -> bool:
        """Whether :attr:`positions` and :attr:`normals` are available (camera and ring size known)."""
        known = self.outer_normalised is not None or self.camera_matrix is not None
        return known and self.outer_radius is not None

    @cached_property
    def _normalised(self) -> tuple[np.ndarray, np.ndarray]:
        if self.outer_normalised is not None and self.inner_normalised is not None:
            return self.outer_normalised, self.inner_normalised
        K = self.camera_matrix
        assert K is not None
        return K.T @ self.outer @ K, K.T @ self.inner @ K

    @cached_property
    def _poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.has_3d:
            raise ValueError("3D needs the detector's camera and the rings' outer diameter")
        if not len(self):
            return np.empty((0, 2, 3)), np.empty((0, 2, 3)), np.empty(0, dtype=bool)
        assert self.outer_radius is not None
        outer_normalised, inner_normalised = self._normalised
        positions, normals = circle_poses(outer_normalised, self.outer_radius)
        if self.blur_px is not None:  # a blurred disc looks smaller by sigma^2 / (2 R): it is nearer
            radius_px = np.sqrt(np.prod(ellipses_from_conics(self.outer)[1], axis=1))
            positions = positions * (radius_px / (radius_px + 0.5 * self.blur_px**2 / radius_px))[:, None, None]
        _, inner_normals = circle_poses(inner_normalised, self.outer_radius)  # (the radius only scales)
        # the inner circle is concentric and coplanar: the true normal is one of its solutions too, while
        # the false ones differ, but only by tenths of a degree even at close range: rarely decisive
        cosines = np.abs(np.einsum("kad,kbd->kab", normals, inner_normals)).max(axis=2)
        angles = np.arccos(np.clip(cosines, -1.0, 1.0))  # (k, 2)
        order = np.where((angles[:, 1] < angles[:, 0])[:, None], [1, 0], [0, 1])
        positions = np.take_along_axis(positions, order[..., None], axis=1)
        normals = np.take_along_axis(normals, order[..., None], axis=1)
        chosen = np.take_along_axis(angles, order, axis=1)
        between = np.arccos(np.clip(np.abs(np.einsum("kd,kd->k", normals[:, 0], normals[:, 1])), 0.0, 1.0))
        resolved = (chosen[:, 1] > 3.0 * chosen[:, 0] + np.radians(0.2)) & (between > np.radians(2.0))
        return positions, normals, resolved

    @property
    def positions(self) -> np.ndarray:
        """(k, 2, 3) ring centres in F_c [m], the two solutions of the circle-pose ambiguity.

        The more likely comes first; the two differ by a few tenths of a percent of the distance.

        Raises:
            ValueError: without a camera and a ring diameter.
        """
        return self._poses[0]

    @property
    def normals(self) -> np.ndarray:
        """(k, 2, 3) unit ring normals facing the camera, in the order of :attr:`positions`."""
        return self._poses[1]

    @property
    def resolved(self) -> np.ndarray:
        """(k,) whether the inner ellipse decided between the two poses (else the order is a guess).

        Only strong perspective (a ring large in the image and tilted) decides; otherwise the model
        (the other markers, :mod:`vvstrack.naming`) does.
        """
        return self._poses[2]
