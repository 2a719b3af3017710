"""Ring markers (black ring, white centre, on white), found and measured to a few hundredths of a pixel.

Written from the published ideas of WhyCon (Krajnik et al., 2014) on OpenCV and numpy, not from its code:

1. **Segmentation** at a coarse pyramid level with an adaptive threshold (Otsu's on the frame, then the
   rings' own dark/light midpoints, then a sequence of levels when rings are missing); dark regions with
   a hole are candidates, kept by tests of size, concentricity and area ratio on their moments.
2. **Measurement** at full resolution: along rays from the centre, the crossing of each edge with the
   local midpoint between dark and light is found to sub-pixel precision, ellipses are fitted to both
   edges (outliers rejected), and the tests are repeated on them (edge fit residual, inner/outer ratio,
   concentricity, contrast). The marker's centre is the projection of the circles' common centre,
   computed projectively from the two ellipses, not the ellipse centre.
3. **3D** with a camera and the ring's diameter: the two circle poses of the outer ellipse; the inner
   ellipse, coplanar and concentric, picks the true one where perspective is strong enough.
4. **Tracking**: the previous rings are re-measured in place (the rays need no segmentation); only
   what fails is searched in a window around its last position, and the whole image only for what is
   still missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import numpy.typing as npt

from ..camera import Camera
from ..exceptions import InputError
from .conics import ellipse_radii, ellipses_from_conics, fit_conics, projective_centres
from .detections import Detections

_RAYS = 48
_SAMPLES = 13
_DIRECTIONS = np.stack(
    (np.cos(np.arange(_RAYS) * 2 * np.pi / _RAYS), np.sin(np.arange(_RAYS) * 2 * np.pi / _RAYS)), axis=1
)
_THRESHOLD_SEQUENCE = (128, 64, 192, 96, 160, 32, 224)
#: Rings whose blur variance exceeds this along some direction [px^2] get their edge points corrected.
_BLUR_CORRECTION_PX2 = 1.5
#: The fit tolerance doubles for every this much blur variance [px^2] (up to 16 px^2, 5 times).
_BLUR_FIT_PX2 = 4.0


@dataclass(frozen=True)
class RingDetectorOptions:
    """What the detector accepts as a ring: every acceptance threshold, named.

    Attributes:
        min_diameter_px: smallest outer diameter found by segmentation [px]; it sets the pyramid level
            of the search (tracking measures smaller rings too).
        max_diameter_px: largest outer diameter [px].
        ratio_tolerance: accepted relative deviation of the measured inner/outer ratio from the design.
        max_fit_error: largest RMS distance of edge points to their ellipse, relative to its semi-minor
            axis (a square ring is about 0.05, a printed ring below 0.01).
        min_contrast: smallest difference between a ring's dark and light grey levels [grey levels].
        min_edge_fraction: fraction of the rays that must cross each edge cleanly.
        max_offcentre: largest distance between the two ellipses' centres, relative to the outer
            semi-minor axis.
        max_shape_mismatch: largest difference of the two ellipses' axis ratios (concentric circles on
            one plane have nearly the same).
    """

    min_diameter_px: float = 20.0
    max_diameter_px: float = math.inf
    ratio_tolerance: float = 0.2
    max_fit_error: float = 0.025
    min_contrast: float = 25.0
    min_edge_fraction: float = 0.75
    max_offcentre: float = 0.1
    max_shape_mismatch: float = 0.2

    def __post_init__(self) -> None:
        if not self.min_diameter_px >= 6:
            raise InputError("argument", "min_diameter_px", f"must be at least 6 px, got {self.min_diameter_px}")
        if not self.max_diameter_px > self.min_diameter_px:
            raise InputError("argument", "max_diameter_px", "must be above min_diameter_px")
        for name in ("ratio_tolerance", "max_fit_error", "min_contrast", "max_offcentre", "max_shape_mismatch"):
            if not getattr(self, name) > 0:
                raise InputError("argument", name, f"must be positive, got {getattr(self, name)}")
        if not 0 < self.min_edge_fraction <= 1:
            raise InputError("argument", "min_edge_fraction", f"must be in (0, 1], got {self.min_edge_fraction}")


class EdgeSamples(NamedTuple):
    """Sub-pixel edge crossings along the rays of k rings (2k rows: outer edges, then inner edges).

    Attributes:
        x, y: (2k, R) edge points [px].
        valid: (2k, R) rays with a clear crossing.
        level: (2k, R) the mid-grey of each ray [grey levels].
        radius: (2k, R) distance of each crossing from its ring's centre [px].
        slope: (2k, R) grey-level slope at the crossing [grey levels / px] (for the blur).
        contrast: (2k, R) half the difference of the light and dark levels [grey levels].
    """

    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    level: np.ndarray
    radius: np.ndarray
    slope: np.ndarray
    contrast: np.ndarray


def _translated(conics: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Conics moved by ``shift`` (k, 2) [px]."""
    T = np.tile(np.eye(3), (len(conics), 1, 1))
    T[:, :2, 2] = -shift
    return T.transpose(0, 2, 1) @ conics @ T


def _conics_from_moments(centres: np.ndarray, covariances: np.ndarray, grow: np.ndarray) -> np.ndarray:
    """Ellipse conics of filled regions from their centroid and second moments, axes grown by ``grow``."""
    eigenvalues, eigenvectors = np.linalg.eigh(covariances)
    axes = 2.0 * np.sqrt(np.maximum(eigenvalues, 1e-6)) + grow[:, None]
    axes = np.maximum(axes, 0.5)
    Q = np.einsum("kij,kj,klj->kil", eigenvectors, 1.0 / axes**2, eigenvectors)
    C = np.empty((len(centres), 3, 3))
    C[:, :2, :2] = Q
    b = -np.einsum("kij,kj->ki", Q, centres)
    C[:, :2, 2] = b
    C[:, 2, :2] = b
    C[:, 2, 2] = np.einsum("ki,kij,kj->k", centres, Q, centres) - 1.0
    return C


def grey_image(image: npt.ArrayLike, source: str = "image") -> np.ndarray:
    """An 8-bit single-channel view of a grey, BGR or BGRA image (uint8 or uint16).

    Raises:
        InputError: an image of another shape or type.
    """
    image = np.asarray(image)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.dtype != np.uint8:
        raise InputError(source, "dtype", f"expected an 8- or 16-bit image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(image, code)
    if image.ndim != 2:
        raise InputError(source, "shape", f"expected H x W, H x W x 3 or H x W x 4, got {image.shape}")
    if min(image.shape) < 8:
        raise InputError(source, "shape", f"image of {image.shape[1]} x {image.shape[0]} px is too small")
    return np.ascontiguousarray(image)


class RingDetector:
    """Finds and measures ring markers in images.

    Args:
        ratio: inner / outer diameter of the rings (the markers file's, default 0.4).
        camera: the camera; with ``outer_diameter``, each ring also gets its 3D position, and with
            lens distortion the ellipses are fitted in undistorted coordinates (so the centre stays
            exact).
        outer_diameter: the rings' outer diameter [m].
        options: the acceptance thresholds (:class:`RingDetectorOptions`).
    """

    def __init__(
        self,
        ratio: float = 0.4,
        *,
        camera: Camera | None = None,
        outer_diameter: float | None = None,
        options: RingDetectorOptions | None = None,
    ) -> None:
        if not 0.05 < ratio < 0.95:
            raise InputError("argument", "ratio", f"inner/outer diameter ratio must be in (0.05, 0.95), got {ratio}")
        if outer_diameter is not None and not (outer_diameter > 0 and math.isfinite(outer_diameter)):
            raise InputError("argument", "outer_diameter", f"must be positive, got {outer_diameter}")
        self.ratio = float(ratio)
        self.camera = camera
        self.outer_diameter = outer_diameter
        self.options = options or RingDetectorOptions()
        # coarsest level where the smallest white centre still spans about 4 pixels
        self.level = int(np.clip(math.floor(math.log2(max(self.options.min_diameter_px * ratio / 4.0, 1.0))), 0, 3))
        self._undistort = camera is not None and not camera._distortion_free
        self._camera_matrix = None if camera is None else camera.matrix

    def _empty(self) -> Detections:
        radius = None if self.outer_diameter is None else 0.5 * self.outer_diameter
        return Detections.empty(self.camera is not None, radius)

    # -- public -------------------------------------------------------------------------------------

    def detect(self, image: npt.ArrayLike, expected: int | None = None) -> Detections:
        """All rings in an image.

        Args:
            image: grey, BGR or BGRA image, 8 or 16 bits.
            expected: how many rings there should be: the search stops once they are found (fast); with
                None every threshold of the sequence is tried (thorough, a few milliseconds).
        """
        grey = grey_image(image)
        return self._search(grey, self._empty(), expected)

    def track(
        self,
        image: npt.ArrayLike,
        previous: Detections,
        expected: int | None = None,
        predicted: npt.ArrayLike | None = None,
    ) -> Detections:
        """Rings of an image near those of the previous one, then anywhere for what is missing.

        Args:
            image: the new image.
            previous: the last frame's detections.
            expected: how many rings there should be (default: as many as before).
            predicted: (k, 2) where each previous ring should be now [px] (default: where it was).
        """
        grey = grey_image(image)
        expected = len(previous) if expected is None else expected
        if len(previous) == 0:
            return self._search(grey, self._empty(), expected)
        centres = previous.centres if predicted is None else np.asarray(predicted, dtype=float).reshape(-1, 2)
        shift = centres - previous.centres
        shift = np.where(np.isfinite(shift), shift, 0.0)
        conics = np.concatenate((previous.outer, previous.inner))
        if np.any(shift):
            conics = _translated(conics, np.concatenate((shift, shift)))
        radii = None
        if previous.edge_radii is not None and np.all(previous.edge_radii > 0):
            radii = np.concatenate((previous.edge_radii[:, 0], previous.edge_radii[:, 1]))
        found, ok = self._measure(grey, previous.centres + shift, conics, passes=2, radii=radii)
        found = found.subset(ok)
        missing = np.flatnonzero(~ok)
        if len(missing):
            windows = [self._window_search(grey, previous.subset([i]), shift[i]) for i in missing]
            found = self._merge(found, Detections.concatenate([found.subset([])] + windows))
        if len(found) < expected:
            found = self._search(grey, found, expected, exhaustive=False)
        return found

    # -- search -------------------------------------------------------------------------------------

    def _search(self, grey: np.ndarray, found: Detections, expected: int | None, exhaustive: bool = True) -> Detections:
        """Segment the whole image with adaptive thresholds until ``expected`` rings are found.

        First at the search level with Otsu's threshold, then (``exhaustive``) with the found rings' own
        mid-greys and a sequence of levels, and at full resolution for rings too small or too tilted for
        the coarse level. With ``expected`` None, every threshold is tried.
        """
        levels = [self.level] + ([0] if self.level > 0 and exhaustive else [])
        for level in levels:
            level_image = grey
            for _ in range(level):
                level_image = cv2.pyrDown(level_image)
            otsu, _ = cv2.threshold(level_image, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            thresholds = [float(otsu)]
            if exhaustive:
                thresholds += [float(t) for t in np.unique(np.round(found.thresholds))]
                thresholds += [float(t) for t in _THRESHOLD_SEQUENCE] if level == self.level else []
            tried: list[float] = []
            for threshold in thresholds:
                if any(abs(threshold - t) < 8 for t in tried):
                    continue
                tried.append(threshold)
                centres, outer, inner = self._candidates(level_image, threshold, 2.0**level, np.zeros(2))
                if len(centres):
                    new, ok = self._measure(grey, centres, np.concatenate((outer, inner)), passes=2)
                    found = self._merge(found, new.subset(ok))
                if expected is not None and len(found) >= expected:
                    return found
        return found

    def _window_search(self, grey: np.ndarray, ring: Detections, shift: np.ndarray) -> Detections:
        """Segment a window around where one ring was, at full resolution, with its own threshold."""
        (centre,), (axes,), _ = ring.ellipses()
        centre = centre + shift
        half = 2.0 * axes[0] + 4.0
        height, width = grey.shape
        x0, y0 = int(max(centre[0] - half, 0)), int(max(centre[1] - half, 0))
        x1, y1 = int(min(centre[0] + half + 1, width)), int(min(centre[1] + half + 1, height))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return self._empty()
        window = grey[y0:y1, x0:x1]
        centres, outer, inner = self._candidates(window, float(ring.thresholds[0]), 1.0, np.array([x0, y0], float))
        if not len(centres):
            return self._empty()
        new, ok = self._measure(grey, centres, np.concatenate((outer, inner)), passes=2)
        return new.subset(ok)

    def _candidates(
        self, image: np.ndarray, threshold: float, scale: float, offset: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dark regions with one white hole that pass the moment tests; centres and conics in full pixels."""
        _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY_INV)
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hierarchy is None:
            return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
        links = hierarchy[0]
        lengths = np.fromiter(map(len, contours), dtype=np.intp, count=len(contours))
        holes = np.flatnonzero(links[:, 3] >= 0)
        parents = links[holes, 3]
        d_min = self.options.min_diameter_px / scale
        d_max = self.options.max_diameter_px / scale
        r = self.ratio
        keep = (
            (lengths[holes] >= max(0.5 * math.pi * r * d_min, 4))
            & (lengths[parents] >= 0.5 * math.pi * d_min)
            & (lengths[parents] <= 1.5 * math.pi * d_max)
            & (lengths[holes] >= 0.4 * r * lengths[parents])
            & (lengths[holes] <= min(2.0 * r, 0.95) * lengths[parents] + 4)
        )
        rows = []
        low_ratio, high_ratio = 0.3 * r * r, min(2.5 * r * r, 0.9)
        for hole, parent in zip(holes[keep].tolist(), parents[keep].tolist()):
            mo = cv2.moments(contours[parent])
            mi = cv2.moments(contours[hole])
            area_o, area_i = mo["m00"], mi["m00"]
            if area_o <= 0 or area_i <= 0 or not low_ratio <= area_i / area_o <= high_ratio:
                continue
            xo, yo = mo["m10"] / area_o, mo["m01"] / area_o
            xi, yi = mi["m10"] / area_i, mi["m01"] / area_i
            a20, a11, a02 = mo["mu20"] / area_o, mo["mu11"] / area_o, mo["mu02"] / area_o
            smallest = 0.5 * (a20 + a02) - math.hypot(0.5 * (a20 - a02), a11)
            minor = 2.0 * math.sqrt(max(smallest, 0.0))
            if minor < 0.25 * d_min or math.hypot(xo - xi, yo - yi) > 0.25 * minor + 1.0:
                continue
            # a filled ellipse's area is 4 pi sqrt(det C): rings and their holes fill theirs
            if not 0.8 < area_o / (4 * math.pi * math.sqrt(max(a20 * a02 - a11 * a11, 1e-12))) < 1.2:
                continue
            rows.append((xo, yo, a20, a11, a02, xi, yi, mi["mu20"] / area_i, mi["mu11"] / area_i, mi["mu02"] / area_i))
        if not rows:
            return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
        m = np.array(rows)
        k = len(rows)
        centres = np.concatenate((m[:, 0:2], m[:, 5:7])) * scale + offset
        covariances = np.concatenate((m[:, 2:5], m[:, 7:10])) * scale**2
        covariances = covariances[:, [0, 1, 1, 2]].reshape(-1, 2, 2)
        # contours run through the dark pixels along each edge: the edges lie half a pixel beyond
        grow = np.concatenate((np.full(k, 0.5 * scale), np.full(k, -0.5 * scale)))
        conics = _conics_from_moments(centres, covariances, grow)
        return centres[:k], conics[:k], conics[k:]

    def _merge(self, found: Detections, new: Detections) -> Detections:
        """Add the new rings that are not already found (a centre inside a found ring is a duplicate)."""
        if not len(new):
            return found
        new = new.subset(np.argsort(-new.quality))
        centres = np.concatenate((found.centres, new.centres)).tolist()
        radii = (0.4 * np.concatenate((found.diameters, new.diameters))).tolist()
        accepted = list(range(len(found)))
        keep: list[int] = []
        for i in range(len(new)):
            j = len(found) + i
            (u, v), radius = centres[j], radii[j]
            if all(math.hypot(u - centres[a][0], v - centres[a][1]) >= max(radius, radii[a]) for a in accepted):
                accepted.append(j)
                keep.append(i)
        if len(keep) == len(new) and not len(found):
            return new
        return Detections.concatenate([found, new.subset(keep)])

    # -- measurement --------------------------------------------------------------------------------

    def _edges(
        self, grey: np.ndarray, centres: np.ndarray, conics: np.ndarray, radii: np.ndarray | None = None
    ) -> EdgeSamples:
        """Sub-pixel crossings of the edges with the local mid-grey along rays from the centres.

        Args:
            grey: the image.
            centres: (k, 2) ring centres [px].
            conics: (2k, 3, 3) outer conics, then inner conics (the current estimates of the edges).
            radii: (2k, R) where along each ray the edges are expected [px] (default: from the conics).

        Returns:
            The crossings, outer edges first (:class:`EdgeSamples`).
        """
        k = len(centres)
        R, S = _RAYS, _SAMPLES
        dx, dy = _DIRECTIONS[:, 0], _DIRECTIONS[:, 1]
        both = np.concatenate((centres, centres))
        r = ellipse_radii(conics, both, dx, dy) if radii is None else radii  # (2k, R)
        half_width = np.clip(0.45 * (r[:k] - r[k:]), 0.8, 4.5)
        step = np.concatenate((half_width, -half_width)) * (2.0 / (S - 1))  # profiles run dark to light
        samples = (r - step * (S // 2))[..., None] + step[..., None] * np.arange(S)  # (2k, R, S)
        M = 2 * k * R
        X = (both[:, 0, None, None] + samples * dx[:, None]).astype(np.float32)
        Y = (both[:, 1, None, None] + samples * dy[:, None]).astype(np.float32)
        # long rows of maps (remap costs per row; at most 32767 columns); 1/32 px interpolation steps
        profiles = cv2.remap(grey, X.reshape(2 * k, R * S), Y.reshape(2 * k, R * S), cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE).reshape(M, S).astype(np.float64)  # fmt: skip
        reach = float(np.max(r[:k] + half_width)) if k else 0.0
        height, width = grey.shape
        near_border = np.any(
            (centres < reach + 1.0) | (centres > np.array([width, height]) - 2.0 - reach)
        )  # fmt: skip
        dark = profiles[:, 0] + profiles[:, 1]
        light = profiles[:, -1] + profiles[:, -2]
        level = 0.25 * (dark + light)
        above = profiles >= level[:, None]
        crossing = ~above[:, :-1] & above[:, 1:]
        j = np.argmax(crossing, axis=1)
        rows = np.arange(M)
        p0 = profiles[rows, j]
        rise = profiles[rows, j + 1] - p0
        steps = step.reshape(M)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = samples.reshape(M, S)[rows, j] + (level - p0) / rise * steps
        contrast = 0.5 * (light - dark)
        valid = crossing[rows, j] & (contrast >= self.options.min_contrast)
        if near_border:  # rays leaving the image sample the replicated border: not edges
            X, Y = X.reshape(M, S), Y.reshape(M, S)
            valid &= (X[:, 0] >= 0) & (X[:, -1] >= 0) & (X[:, 0] <= width - 1) & (X[:, -1] <= width - 1)
            valid &= (Y[:, 0] >= 0) & (Y[:, -1] >= 0) & (Y[:, 0] <= height - 1) & (Y[:, -1] <= height - 1)
        s = np.where(valid, s, 0.0).reshape(2 * k, R)
        shape = (2 * k, R)
        return EdgeSamples(
            both[:, 0, None] + s * dx,
            both[:, 1, None] + s * dy,
            valid.reshape(shape),
            level.reshape(shape),
            s,
            (rise / np.abs(steps)).reshape(shape),
            contrast.reshape(shape),
        )

    def _deblurred(self, edges: EdgeSamples, centres: np.ndarray, conics: np.ndarray) -> tuple[EdgeSamples, np.ndarray]:
        """Edge points moved back out by the shrinking a blur causes on curved edges.

        A symmetric blur moves the mid-grey crossing of a curved edge inwards by ``v_t / (2 R)``, with R the
        edge's radius and ``v_t`` the blur's variance along the edge's tangent; blur along the normal only
        widens the edge. Each ring's blur is a 2 x 2 covariance (motion blur is strongly anisotropic),
        fitted to the variances along the rays, ``n^T S n``, that the edge slopes measure (both edges of a
        ring see the same blur). Inner and outer edges, of different radii, shrink differently, which would
        bias the projective centre. Rings blurred by less than :data:`_BLUR_CORRECTION_PX2` keep their points.

        Returns:
            The corrected edges, and each ring's largest blur variance [px^2].
        """
        k = len(centres)
        if not k:
            return edges, np.zeros(0)
        dx, dy = _DIRECTIONS[:, 0], _DIRECTIONS[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            along = (edges.contrast / (edges.slope * np.sqrt(2 * np.pi))) ** 2  # (2k, R) variance along the ray
            usable = edges.valid & (along < 100.0)
            mean = np.sum(np.where(usable, along, 0.0), axis=1) / np.maximum(usable.sum(axis=1), 1)
            mean = np.fmax(mean[:k], mean[k:])
            if not np.any(mean > 0.8 * _BLUR_CORRECTION_PX2):  # sharp rings (the common case): nothing to do
                return edges, mean
            # a ray crossing the edge obliquely (a tilted ring) sees it wider by 1 / cos: back to the normal
            gx = conics[:, 0, 0, None] * edges.x + conics[:, 0, 1, None] * edges.y + conics[:, 0, 2, None]
            gy = conics[:, 1, 0, None] * edges.x + conics[:, 1, 1, None] * edges.y + conics[:, 1, 2, None]
            cosine = np.abs(gx * dx + gy * dy) / np.hypot(gx, gy)
            along = along * np.where(np.isfinite(cosine), cosine, 1.0) ** 2
        use = edges.valid & np.isfinite(along) & (along < 100.0)
        use = np.concatenate((use[:k], use[k:]), axis=1)  # (k, 2R): both edges of each ring
        variance = np.concatenate((along[:k], along[k:]), axis=1)
        basis = np.stack((np.tile(dx * dx, 2), np.tile(2 * dx * dy, 2), np.tile(dy * dy, 2)), axis=1)  # (2R, 3)
        weighted = basis[None] * use[..., None]  # (k, 2R, 3)
        normal = np.einsum("kri,krj->kij", weighted, weighted) + 1e-9 * np.eye(3)
        sxx, sxy, syy = np.linalg.solve(
            normal, np.einsum("kri,kr->ki", weighted, np.where(use, variance, 0.0))[..., None]
        )[..., 0].T
        largest = 0.5 * (sxx + syy) + np.hypot(0.5 * (sxx - syy), sxy)
        blurred = largest > _BLUR_CORRECTION_PX2
        if not blurred.any():
            return edges, largest
        tangent = np.clip(sxx[:, None] * dy * dy - 2 * sxy[:, None] * dx * dy + syy[:, None] * dx * dx, 0.0, None)
        tangent = np.concatenate((tangent, tangent))  # (2k, R)
        shift = np.where(
            np.concatenate((blurred, blurred))[:, None] & edges.valid,
            tangent / (2.0 * np.maximum(edges.radius, 1.0)),
            0.0,
        )
        radius = edges.radius + shift
        both = np.concatenate((centres, centres))
        return edges._replace(
            x=both[:, 0, None] + radius * dx, y=both[:, 1, None] + radius * dy, radius=radius
        ), largest

    def _measure(
        self,
        grey: np.ndarray,
        centres: np.ndarray,
        conics: np.ndarray,
        passes: int = 1,
        radii: np.ndarray | None = None,
    ) -> tuple[Detections, np.ndarray]:
        """Measure candidate rings and test them; returns all of them and the mask of accepted ones.

        Args:
            grey: the image.
            centres: (k, 2) first guesses of the centres [px].
            conics: (2k, 3, 3) first guesses of the outer, then inner, edges.
            passes: at most this many measurements, until the centre moves by less than 0.3 px.
            radii: (2k, R) first guesses of the edges along the rays (default: from the conics).
        """
        k = len(centres)
        for _ in range(passes):
            edges, blur_variance = self._deblurred(self._edges(grey, centres, conics, radii), centres, conics)
            conics, rms = fit_conics(edges.x, edges.y, edges.valid, refit_above=0.5)
            moved = projective_centres(conics[:k], conics[k:])
            shift = np.linalg.norm(moved - centres, axis=1)
            centres = np.where(np.isfinite(moved), moved, centres)
            radii = None
            if not np.any(shift > 0.3):
                break
        e, axes, _ = ellipses_from_conics(conics)
        R = _RAYS
        valid, level = edges.valid, edges.level
        count = valid.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            outer_axes, inner_axes = axes[:k], axes[k:]
            # per ring: fit residual / size, ratio error, off-centre, shape mismatch (all small for a ring);
            # a blurred ring is not an ellipse any more (motion blur draws a stadium): the fit tolerance
            # grows with the blur measured on the ring's own edges
            fit = np.fmax(rms[:k] / outer_axes[:, 1], rms[k:] / (inner_axes[:, 1] + 1.0))
            options = self.options
            fit_tolerance = options.max_fit_error * (1.0 + np.clip(blur_variance, 0.0, 16.0) / _BLUR_FIT_PX2)
            ratio_error = np.abs(np.sqrt(np.prod(inner_axes, axis=1) / np.prod(outer_axes, axis=1)) / self.ratio - 1.0)
            offcentre = np.linalg.norm(e[:k] - e[k:], axis=1) / outer_axes[:, 1]
            shape = np.abs(inner_axes[:, 1] / inner_axes[:, 0] - outer_axes[:, 1] / outer_axes[:, 0])
            fraction = np.fmin(count[:k], count[k:]) / R
            # a blurred ring must be measured nearly all round (where rays fail, the blur outgrew the profiles)
            # and keep its two ellipses concentric to half the usual tolerance
            blurred = blur_variance > _BLUR_CORRECTION_PX2
            needed = np.where(blurred, np.maximum(options.min_edge_fraction, 0.9), options.min_edge_fraction)
            ok = (
                (fraction >= needed)
                & (fit <= fit_tolerance)
                & (ratio_error <= options.ratio_tolerance)
                & (offcentre <= np.where(blurred, 0.5, 1.0) * options.max_offcentre)
                & (shape <= options.max_shape_mismatch)
                & (2 * outer_axes[:, 0] <= options.max_diameter_px)
                & np.all((centres >= 0) & (centres <= (grey.shape[1] - 1, grey.shape[0] - 1)), axis=1)
            )
            agreement = np.clip(1.0 - fit / fit_tolerance, 0.0, 1.0)
            agreement *= np.clip(1.0 - ratio_error / options.ratio_tolerance, 0.0, 1.0)
            quality = (count[:k] * count[k:] / R**2) * np.sqrt(agreement)
            weights = valid[:k] | valid[k:]  # mean mid-grey of the ring's good rays
            thresholds = np.sum(weights * (level[:k] + level[k:]), axis=1) / (2.0 * np.sum(weights, axis=1))
            # a Gaussian-blurred step of contrast C has the largest slope C / (sigma sqrt(2 pi))
            blur_rays = np.where(valid[:k], edges.contrast[:k] / (edges.slope[:k] * np.sqrt(2 * np.pi)), 0.0)
            blur = np.sum(blur_rays, axis=1) / np.maximum(count[:k], 1)
        quality = np.where(quality > 0, quality, 0.0)
        outer_n = inner_n = camera_matrix = None
        if self.camera is not None:
            if self._undistort:
                centres, outer_n, inner_n = self._undistorted(edges, centres)
            else:
                camera_matrix = self._camera_matrix
        radius = None if self.outer_diameter is None else 0.5 * self.outer_diameter
        edge_radii = np.stack((edges.radius[:k], edges.radius[k:]), axis=1)
        detections = Detections(centres, conics[:k], conics[k:], quality, thresholds, outer_n, inner_n, radius, blur,
                                camera_matrix, edge_radii)  # fmt: skip
        return detections, ok

    def _undistorted(self, edges: EdgeSamples, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ellipses refitted in undistorted normalised coordinates; the exact centre mapped back to pixels."""
        assert self.camera is not None
        k = len(centres)
        x, y = edges.x, edges.y
        xy = self.camera.normalised(np.column_stack((x.reshape(-1), y.reshape(-1))))
        conics, _ = fit_conics(
            xy[:, 0].reshape(x.shape), xy[:, 1].reshape(x.shape), edges.valid, reject=0.5 / self.camera.fx
        )
        centre_n = projective_centres(conics[:k], conics[k:])
        pixels = self.camera.project(np.column_stack((centre_n, np.ones(k))))
        return np.where(np.isfinite(pixels), pixels, centres), conics[:k], conics[k:]
