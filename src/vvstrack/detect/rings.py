"""Ring markers (black ring, white centre, on white), found and measured to a few hundredths of a pixel.

Written from the published ideas of WhyCon (Krajnik et al., 2014), not from its code: the segmentation
on OpenCV's Python calls, the candidate tests and the measurement in the compiled core
(``cpp/src/rings.cpp``):

1. **Segmentation** at a coarse pyramid level with global thresholds (Otsu's on the frame, then the
   rings' own median mid-grey, then a sequence of levels one pyramid level coarser); flat pixels must
   be darker than a threshold by a noise margin, so sensor noise makes no speckle and the cost does
   not grow with it (:func:`flat_margin`). Dark regions with a hole are candidates, kept by tests of
   size, concentricity and area ratio on their moments; so are dark regions filling an elongated
   ellipse on a light surround (rings seen obliquely, whose thin white centre the level loses).
2. **Measurement** at full resolution: along rays from the centre, the crossing of each edge with the
   local midpoint between dark and light is found to sub-pixel precision, ellipses are fitted to both
   edges (outliers rejected), and the tests are repeated on them (edge fit residual, inner/outer ratio,
   concentricity, contrast). The marker's centre is the projection of the circles' common centre,
   computed projectively from the two ellipses, not the ellipse centre. A candidate that fails and
   looks smeared is measured again as motion-blurred: edges at the ring's own mid-grey, the centre from
   the edges' centres of symmetry, the blur's direction and length from the edges' ramps.
3. **3D** with a camera and the ring's diameter: the two circle poses of the outer ellipse; the inner
   ellipse, coplanar and concentric, picks the true one where perspective is strong enough.
4. **Tracking**: the previous rings are re-measured in place (the rays need no segmentation); only
   what fails is searched in a window around its last position, and the whole image only for what is
   still missing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
import numpy.typing as npt

from .. import _core
from ..camera import Camera
from ..exceptions import InputError
from ..threads import single_opencv_thread
from .arcs import occluded_rings
from .conics import ellipses_from_conics
from .detections import Detections

#: Rays per ring of the measurement (the core's kRays).
_RAYS = 48
_NO_RADII = np.zeros((0, _RAYS))
_AROUND = np.array([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)])  # unit circle
_SQUARE = np.ones((3, 3), np.uint8)
_THIN = 0.6  # minor / major axis of the filled ellipses tried as thin rings (_filled_candidates)
_THRESHOLD_SEQUENCE = (128, 80, 176, 32, 224)  # 48 apart: every ring of a contrast of 55 or more
_BLURRED_PX = 1.5  # rejected candidates with wider edges (Gaussian sigma [px]) are measured as motion-blurred
_BLURRED_MOVE_PX = 3.0  # and those whose centre ran off by more [px]
_BLURRED_MIN_PX = 4.0  # the shortest motion blur a ring is accepted with by the blurred measurement [px]
_BLURRED_PASSES = 1  # measurements of a blurred ring (more drift off: tests/test_blur.py, recall 0.84 at 3, 0.91 at 1)
_BLURRED_TRACKING_PASSES = 3  # and of a tracked one, from its predicted centre
_BLURRED_RISES = (15.0, 8.0)  # blurred rings' candidates: above the rings' mid-grey by these [grey levels]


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
        occluded: whether the full search also measures rings partly covered by an occluder from the
            arcs of their edges it sees (:mod:`.arcs`; a pass over what the other stages left). Off by
            default: on cluttered real photos its candidates cost 2-4 times the rest of the search
            (bench/detector.py), which would break the full search's budget beside ArUco.
    """

    min_diameter_px: float = 20.0
    max_diameter_px: float = math.inf
    ratio_tolerance: float = 0.2
    max_fit_error: float = 0.025
    min_contrast: float = 25.0
    min_edge_fraction: float = 0.75
    max_offcentre: float = 0.1
    max_shape_mismatch: float = 0.2
    occluded: bool = False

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


def _translated(conics: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Conics moved by ``shift`` (k, 2) [px]."""
    T = np.tile(np.eye(3), (len(conics), 1, 1))
    T[:, :2, 2] = -shift
    return T.transpose(0, 2, 1) @ conics @ T


def image_pixels(image: npt.ArrayLike, source: str = "image") -> np.ndarray:
    """An 8-bit view of a grey, BGR or BGRA image (uint8 or uint16), colour kept: H x W or H x W x 3|4.

    The measurement reads colour images as grey itself (OpenCV's weights), so a tracked frame is never
    converted as a whole.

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
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))):
        raise InputError(source, "shape", f"expected H x W, H x W x 3 or H x W x 4, got {image.shape}")
    if min(image.shape[:2]) < 8:
        raise InputError(source, "shape", f"image of {image.shape[1]} x {image.shape[0]} px is too small")
    return np.ascontiguousarray(image)


def grey_image(image: npt.ArrayLike, source: str = "image") -> np.ndarray:
    """An 8-bit single-channel view of a grey, BGR or BGRA image (uint8 or uint16).

    Raises:
        InputError: an image of another shape or type.
    """
    return _grey(image_pixels(image, source))


def _grey(pixels: np.ndarray) -> np.ndarray:
    """The grey image of an :func:`image_pixels` array (converted by OpenCV when in colour)."""
    if pixels.ndim == 2:
        return pixels
    return cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY if pixels.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)


def _conics_from_moments(centres: np.ndarray, moments: np.ndarray, grow: float) -> np.ndarray:
    """The (k, 3, 3) conics of filled regions' moment ellipses about ``centres`` (k, 2) [px].

    ``moments`` (k, 3) holds each region's central second moments per unit area (mu20, mu11, mu02)
    [px^2]; the semi-axes are twice the square roots of their eigenvalues, grown by ``grow`` [px] (as
    the core's conic_from_moments).
    """
    a, b, c = moments.T
    mean, spread = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    angle = 0.5 * np.arctan2(2.0 * b, a - c)  # of the larger eigenvalue's axis
    p = np.maximum(2.0 * np.sqrt(np.maximum(mean + spread, 1e-6)) + grow, 0.5) ** -2.0
    q = np.maximum(2.0 * np.sqrt(np.maximum(mean - spread, 1e-6)) + grow, 0.5) ** -2.0
    cosine, sine = np.cos(angle), np.sin(angle)
    Q = np.empty((len(centres), 2, 2))
    Q[:, 0, 0] = p * cosine**2 + q * sine**2
    Q[:, 0, 1] = Q[:, 1, 0] = (p - q) * cosine * sine
    Q[:, 1, 1] = p * sine**2 + q * cosine**2
    conics = np.zeros((len(centres), 3, 3))
    conics[:, :2, :2] = Q
    conics[:, :2, 2] = conics[:, 2, :2] = -np.einsum("kij,kj->ki", Q, centres)
    conics[:, 2, 2] = np.einsum("ki,ki->k", centres, np.einsum("kij,kj->ki", Q, centres)) - 1.0
    return conics


def _median_grey(found: Detections) -> float:
    """The found rings' median mid-grey between dark and light [grey levels], rounded."""
    return float(np.round(np.median(found.thresholds)))


def flat_margin(image: np.ndarray, min_contrast: float) -> np.ndarray:
    """Per pixel, the noise margin a flat pixel must be darker than a threshold by to count as dark.

    A global threshold near the background's grey level cuts a noisy flat region into thousands of
    specks, each a contour to trace (the cost grew with the sensor's noise). A ring's pixels are either
    near an edge of at least ``min_contrast`` or, inside its dark band or its white centre, at least
    half of that from the midpoint between them. So a pixel whose 3 x 3 neighbourhood spans less than
    half the contrast (flat) counts as dark only when it is darker than the threshold by a margin: four
    times the image's noise (estimated from the flat pixels' mean 3 x 3 range, about 3 sigma for white
    noise, plus one as the threshold is inclusive), at least 3 and at most 0.3 ``min_contrast`` grey levels.
    Other pixels get no margin.

    Args:
        image: (H, W) uint8 grey image (a pyramid level).
        min_contrast: the detector's smallest ring contrast [grey levels].

    Returns:
        (H, W) uint8 margins [grey levels].
    """
    spread = cv2.morphologyEx(image, cv2.MORPH_GRADIENT, _SQUARE)  # 3 x 3 max - min
    gate = 0.5 * min_contrast
    sample = spread[::4, ::4]  # a sixteenth of the pixels is plenty
    flat_sample = sample[sample < gate]
    sigma = float(np.mean(flat_sample)) / 3.0 if flat_sample.size else gate
    margin = int(np.clip(math.ceil(4.0 * sigma) + 1, 3, 0.3 * min_contrast))  # + 1: dark is at most T
    _, flat = cv2.threshold(spread, max(gate - 1.0, 0.0), margin, cv2.THRESH_BINARY_INV)
    return flat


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

    @single_opencv_thread
    def detect(self, image: npt.ArrayLike, expected: int | None = None) -> Detections:
        """All rings in an image (one OpenCV thread, :mod:`vvstrack.threads`).

        Args:
            image: grey, BGR or BGRA image, 8 or 16 bits.
            expected: how many rings there should be: the search stops once they are found (fast); with
                None every threshold of the sequence is tried (thorough, a few milliseconds).
        """
        return self._search(grey_image(image), self._empty(), expected)

    @single_opencv_thread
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
        pixels = image_pixels(image)
        expected = len(previous) if expected is None else expected
        if len(previous) == 0:
            return self._search(_grey(pixels), self._empty(), expected)
        centres = previous.centres if predicted is None else np.asarray(predicted, dtype=float).reshape(-1, 2)
        shift = centres - previous.centres
        shift = np.where(np.isfinite(shift), shift, 0.0)
        conics = np.concatenate((previous.outer, previous.inner))
        if np.any(shift):
            conics = _translated(conics, np.concatenate((shift, shift)))
        radii = None
        if previous.edge_radii is not None and np.all(previous.edge_radii > 0):
            radii = np.concatenate((previous.edge_radii[:, 0], previous.edge_radii[:, 1]))
        # a prediction is a few pixels off where a segmented candidate is not: the blurred measurement
        # iterates (tests/test_blur.py's pan: a ring lost at one pass)
        found, ok = self._measure_any(pixels, previous.centres + shift, conics, 2, radii, _BLURRED_TRACKING_PASSES)
        found = found.subset(ok)
        missing = np.flatnonzero(~ok)
        if len(missing):
            windows = [self._window_search(pixels, previous.subset([i]), shift[i]) for i in missing]
            found = self._merge(found, Detections.concatenate([found.subset([])] + windows))
        if len(found) < expected:
            found = self._search(_grey(pixels), found, expected, exhaustive=False)
        return found

    # -- search -------------------------------------------------------------------------------------

    def _search(self, grey: np.ndarray, found: Detections, expected: int | None, exhaustive: bool = True) -> Detections:
        """Segment the whole image until ``expected`` rings are found.

        In stages, each a few global thresholds at one pyramid level:

        1. the search level, Otsu's threshold, then the found rings' median mid-grey;
        2. (``exhaustive``) one level coarser, a sequence of levels for rings under other lighting (a
           quarter of the pixels to trace at each level), each candidate confirmed by the search level
           in a window around it (:meth:`_confirmed`);
        3. (``exhaustive``) thin rings: the search level's dark regions, as traced in stage 1 at the
           threshold nearest the found rings' median mid-grey, that fill an elongated ellipse
           (:meth:`_filled_candidates`: rings seen obliquely, whose white centre the level loses);
        4. (``exhaustive``, once a ring was measured as motion-blurred) the search level at thresholds
           above that one (``_BLURRED_RISES``), for blurred rings whose band the smear split into
           lobes (:meth:`_blurred_candidates`).

        With ``expected`` None, every stage runs. Flat pixels must be darker than the threshold by the
        noise margin (:func:`flat_margin`), so the sensor's noise makes no speckle and the cost does not
        grow with it; candidates inside a ring already found are not measured again; a threshold within
        8 grey levels of one tried at the same or a finer level is skipped.
        """
        pyramid = [grey]
        segmented: dict[int, np.ndarray] = {}

        def level_image(level: int) -> np.ndarray:
            while len(pyramid) <= level:
                pyramid.append(cv2.pyrDown(pyramid[-1]))
            if level not in segmented:
                segmented[level] = cv2.add(pyramid[level], flat_margin(pyramid[level], self.options.min_contrast))
            return segmented[level]

        coarse = level_image(self.level)
        otsu = float(cv2.threshold(pyramid[self.level], 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)[0])
        sweep_level = self.level + 1 if min(coarse.shape) >= 64 and self.level < 3 else self.level
        stages: list[tuple[int, Callable[[Detections], list[float]]]] = [
            (self.level, lambda found: [otsu]),
            (self.level, lambda found: [_median_grey(found)] if exhaustive and len(found) else []),
        ]
        if exhaustive:
            stages.append((sweep_level, lambda found: [float(t) for t in _THRESHOLD_SEQUENCE]))
        tried: list[tuple[int, float]] = []
        radii = 0.4 * found.diameters  # as _merge's duplicates: within 0.4 diameters of a found centre
        outlines: dict[float, list[np.ndarray]] = {}  # the search level's dark regions, per threshold
        for level, thresholds in stages:
            for threshold in thresholds(found):
                if any(abs(threshold - t) < 8 and done <= level for done, t in tried):
                    continue
                tried.append((level, threshold))
                kept = outlines.setdefault(threshold, []) if level == self.level and exhaustive else None
                centres, outer, inner = self._candidates(level_image(level), threshold, 2.0**level, np.zeros(2), kept)
                new = self._unfound(found.centres, radii, centres)
                if len(new) and level > self.level:
                    centres, outer, inner = self._confirmed(coarse, threshold, centres[new], outer[new])
                    new = self._unfound(found.centres, radii, centres)
                found, radii = self._measured(grey, found, radii, centres[new], outer[new], inner[new], 2)
                if expected is not None and len(found) >= expected:
                    return found
        if exhaustive and outlines:
            median = _median_grey(found) if len(found) else otsu
            nearest = min(outlines, key=lambda t: abs(t - median))
            centres, outer, inner = self._filled_candidates(coarse, outlines[nearest], nearest, 2.0**self.level)
            new = self._unfound(found.centres, radii, centres)
            found, radii = self._measured(grey, found, radii, centres[new], outer[new], inner[new], 3)
            if found.motion_blur_px is not None and np.isfinite(found.motion_blur_px).any():
                for threshold in (nearest + rise for rise in _BLURRED_RISES):
                    centres, outer, inner = self._blurred_candidates(coarse, threshold, 2.0**self.level)
                    new = self._unfound(found.centres, radii, centres)
                    found, radii = self._measured(grey, found, radii, centres[new], outer[new], inner[new], 3)
        if exhaustive and self.options.occluded:  # rings partly covered, from the arcs they show (issue 28)
            threshold = _median_grey(found) if len(found) else otsu
            found = occluded_rings(self, grey, coarse, threshold, 2.0**self.level, found)
        return found

    def _measured(
        self,
        grey: np.ndarray,
        found: Detections,
        radii: np.ndarray,
        centres: np.ndarray,
        outer: np.ndarray,
        inner: np.ndarray,
        passes: int,
    ) -> tuple[Detections, np.ndarray]:
        """The found rings and the candidates that pass the measurement; their duplicate radii [px].

        The candidates: centres (k, 2) [px], outer and inner conics (k, 3, 3); the radii within which a
        candidate duplicates a found ring are 0.4 of its diameter (as :meth:`_merge`).
        """
        if not len(centres):
            return found, radii
        measured, ok = self._measure_any(grey, centres, np.concatenate((outer, inner)), passes=passes)
        if not np.any(ok):
            return found, radii
        found = self._merge(found, measured.subset(ok), radii)
        return found, 0.4 * found.diameters

    def _confirmed(
        self, image: np.ndarray, threshold: float, centres: np.ndarray, outer: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The candidates of a coarser level segmented again at the search level, in a window around each.

        A coarser level sees rings the search level's threshold missed, but its first guesses of a
        strongly blurred ring lead the measurement to a biased centre: only rings that are also
        candidates at the search level, at the same threshold, are measured, from its guesses.

        Args:
            image: the search level's segmentation image.
            threshold: the coarser pass's threshold.
            centres: (k, 2) the coarser candidates' centres [px].
            outer: (k, 3, 3) their outer conics [px].

        Returns:
            The search level's candidates in the windows: centres (m, 2), outer and inner conics (m, 3, 3).
        """
        scale = 2.0**self.level
        _, axes, _ = ellipses_from_conics(outer)
        height, width = image.shape
        results = []
        for (u, v), major in zip(centres / scale, axes[:, 0] / scale):
            if not (np.isfinite(u) and np.isfinite(v) and 0 < major < 0.5 * max(height, width)):
                continue
            half = 1.5 * major + 3.0
            x0, y0 = int(max(u - half, 0)), int(max(v - half, 0))
            x1, y1 = int(min(u + half + 1, width)), int(min(v + half + 1, height))
            if x1 - x0 >= 8 and y1 - y0 >= 8:
                offset = np.array([x0, y0], float) * scale
                results.append(self._candidates(image[y0:y1, x0:x1], threshold, scale, offset))
        if not results:
            return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
        return tuple(np.concatenate(parts) for parts in zip(*results))  # type: ignore[return-value]

    @staticmethod
    def _unfound(found_centres: np.ndarray, found_radii: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """Indices of the candidate centres (k, 2) [px] within no found ring's radius (m,) of its centre (m, 2).

        The rest would be duplicates, refused by :meth:`_merge` after their measurement.
        """
        if not len(found_centres) or not len(centres):
            return np.arange(len(centres))
        distance = np.linalg.norm(centres[:, None] - found_centres[None], axis=2)
        return np.flatnonzero(np.all(distance >= found_radii[None], axis=1))

    def _window_search(self, pixels: np.ndarray, ring: Detections, shift: np.ndarray) -> Detections:
        """Segment a window around where one ring was, at full resolution, with its own threshold."""
        (centre,), (axes,), _ = ring.ellipses()
        centre = centre + shift
        half = 2.0 * axes[0] + 4.0
        height, width = pixels.shape[:2]
        x0, y0 = int(max(centre[0] - half, 0)), int(max(centre[1] - half, 0))
        x1, y1 = int(min(centre[0] + half + 1, width)), int(min(centre[1] + half + 1, height))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return self._empty()
        window = _grey(pixels[y0:y1, x0:x1])
        centres, outer, inner = self._candidates(window, float(ring.thresholds[0]), 1.0, np.array([x0, y0], float))
        if not len(centres):
            return self._empty()
        new, ok = self._measure_any(pixels, centres, np.concatenate((outer, inner)), passes=2)
        return new.subset(ok)

    def _candidates(
        self,
        image: np.ndarray,
        threshold: float,
        scale: float,
        offset: np.ndarray,
        outlines: list[np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dark regions with one white hole that pass the moment tests (in the core); centres and conics in full pixels.

        The tests: contour lengths of a ring of the design ratio between the smallest and largest
        diameters, the hole's area ratio, the two centroids within a quarter of the minor axis, and each
        region filling its moment ellipse (area within 20 % of ``4 pi sqrt(det)``).

        Args:
            image: (H, W) uint8 image to threshold (a segmentation image of :meth:`_search`).
            threshold: dark is at most this [grey levels].
            scale: full-resolution pixels per pixel of ``image``.
            offset: (2,) full-resolution position of ``image``'s top-left pixel [px].
            outlines: when given, receives the outer contours of the dark regions.
        """
        _, binary = cv2.threshold(image, threshold, 255, cv2.THRESH_BINARY_INV)
        contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        if hierarchy is None:
            return np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
        if outlines is not None:
            outlines.extend(contours[i] for i in np.flatnonzero(hierarchy[0][:, 3] < 0))
        centres, outer, inner = _core.ring_candidates(
            list(contours), hierarchy[0], scale, offset, self.options.min_diameter_px, self.options.max_diameter_px,
            self.ratio,
        )  # fmt: skip
        return centres, outer.reshape(-1, 3, 3), inner.reshape(-1, 3, 3)

    def _blurred_candidates(
        self, image: np.ndarray, threshold: float, scale: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidates of motion-blurred rings: dark regions with a hole, or filling an ellipse, at ``threshold``.

        A ring smeared across its band turns its white centre mid-grey and splits its band into two
        dark lobes with grey bridges between them; its light pad, smeared too, stays lighter than its
        surroundings. A threshold above the rings' mid-grey joins lobes and bridges (with or without the
        grey centre) into one dark region inside the pad: a ring with a hole, or a filled ellipse of
        any elongation (:meth:`_filled_candidates`).
        """
        outlines: list[np.ndarray] = []
        rings = self._candidates(image, threshold, scale, np.zeros(2), outlines)
        filled = self._filled_candidates(image, outlines, threshold, scale, 1.0)
        return tuple(np.concatenate(parts) for parts in zip(rings, filled))  # type: ignore[return-value]

    def _filled_candidates(
        self, image: np.ndarray, contours: list[np.ndarray], threshold: float, scale: float, thin: float = _THIN
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Filled dark ellipses of a ring's size: candidates whose white centre is not resolved.

        A ring seen 60-75 degrees from face-on has a white centre a few pixels thin, which the blur
        makes mid-grey: at the rings' mid-grey its band and centre are one dark region filling an
        ellipse. Each outer contour whose major axis (from its moments) is between 0.8 and 6 times the
        smallest diameter, whose minor axis is at most ``thin`` of it (``_THIN``: seen 55 degrees from
        face-on or more, a ring seen closer to face-on keeps its centre) and that fills its moment ellipse (area
        within 20 %), and whose surroundings (8 points at 1.3 times the ellipse) have a median above the
        threshold by half the smallest contrast (the ring's pad), gives that ellipse as the outer edge
        and the same ellipse scaled by the design ratio as the inner; the measurement tests them (a disc
        has no inner edge and fails).

        Args:
            image: (H, W) uint8 image that was thresholded (a segmentation image of :meth:`_search`).
            contours: the outer contours of its dark regions at ``threshold``.
            threshold: dark is at most this [grey levels].
            scale: full-resolution pixels per pixel of ``image``.
            thin: largest minor / major axis (1: any elongation, for motion-blurred rings).
        """
        smallest = 0.8 * self.options.min_diameter_px / scale
        largest = min(6.0 * self.options.min_diameter_px, self.options.max_diameter_px) / scale
        lengths = np.fromiter(map(len, contours), int, len(contours))
        chosen = np.flatnonzero((lengths >= smallest) & (lengths <= 2.0 * math.pi * largest))
        empty = np.empty((0, 2)), np.empty((0, 3, 3)), np.empty((0, 3, 3))
        if not len(chosen):
            return empty
        # (m00, m10, m01, mu20, mu11, mu02) by the core, as cv2.moments (a seventh of its time)
        moments = np.array([_core.polygon_moments(contours[i]) for i in chosen])
        moments = moments[moments[:, 0] > 0]
        area = moments[:, 0]
        u0, v0 = moments[:, 1] / area, moments[:, 2] / area
        a, b, c = moments[:, 3] / area, moments[:, 4] / area, moments[:, 5] / area
        spread = np.hypot(0.5 * (a - c), b)
        small, large = np.maximum(0.5 * (a + c) - spread, 0.0), 0.5 * (a + c) + spread
        major = 4.0 * np.sqrt(large)
        fill = area / (4.0 * math.pi * np.sqrt(np.maximum(a * c - b * b, 1e-12)))
        ok = (smallest <= major) & (major <= largest) & (0.8 < fill) & (fill < 1.2) & (small <= thin**2 * large)
        # a ring lies on its light pad: around the ellipse, at 1.3 times its size, light by half the
        # smallest contrast (a dark blob of a texture is not: its surroundings are mid-grey)
        angle = 0.5 * np.arctan2(2.0 * b, a - c)
        reach_major, reach_minor = 2.6 * np.sqrt(large), 2.6 * np.sqrt(small) + 1.5
        cosine, sine = np.cos(angle)[:, None], np.sin(angle)[:, None]
        us = u0[:, None] + reach_major[:, None] * cosine * _AROUND[0] - reach_minor[:, None] * sine * _AROUND[1]
        vs = v0[:, None] + reach_major[:, None] * sine * _AROUND[0] + reach_minor[:, None] * cosine * _AROUND[1]
        height, width = image.shape
        around = image[np.clip(vs.round().astype(int), 0, height - 1), np.clip(us.round().astype(int), 0, width - 1)]
        ok &= np.median(around, axis=1) >= threshold + 0.5 * self.options.min_contrast
        if not np.any(ok):
            return empty
        centres = np.column_stack((u0[ok], v0[ok])) * scale
        second = np.column_stack((a, b, c))[ok] * scale**2
        outer = _conics_from_moments(centres, second, 0.5 * scale)
        inner = _conics_from_moments(centres, second * self.ratio**2, -0.5 * scale)
        return centres, outer, inner

    def _merge(self, found: Detections, new: Detections, found_radii: np.ndarray | None = None) -> Detections:
        """Add the new rings that are not already found (a centre inside a found ring is a duplicate).

        ``found_radii`` (m,): the found rings' 0.4 diameters [px], when the caller has them.
        """
        if not len(new):
            return found
        order = np.argsort(-new.quality)
        new = new.subset(order)
        if found_radii is None:
            found_radii = 0.4 * found.diameters
        radii = np.concatenate((found_radii, 0.4 * new.diameters))
        centres = np.concatenate((found.centres, new.centres))
        # conflict[i, j]: ring j's centre within the larger of the two radii of new ring i's
        distance = np.linalg.norm(new.centres[:, None] - centres[None], axis=2)
        conflict = distance < np.maximum(radii[len(found) :, None], radii[None])
        conflict[np.arange(len(new)), len(found) + np.arange(len(new))] = False
        if not np.any(conflict):
            return new if not len(found) else Detections.concatenate([found, new])
        accepted = np.zeros(len(centres), bool)
        accepted[: len(found)] = True
        keep: list[int] = []
        for i in range(len(new)):  # in order of quality: the best of overlapping rings stays
            if not np.any(conflict[i] & accepted):
                accepted[len(found) + i] = True
                keep.append(i)
        return Detections.concatenate([found, new.subset(keep)])

    # -- measurement --------------------------------------------------------------------------------

    def _measure_any(
        self,
        grey: np.ndarray,
        centres: np.ndarray,
        conics: np.ndarray,
        passes: int = 1,
        radii: np.ndarray | None = None,
        blurred_passes: int = _BLURRED_PASSES,
    ) -> tuple[Detections, np.ndarray]:
        """:meth:`_measure`, then the rejected candidates that look motion-blurred measured as such.

        A candidate looks blurred when its measurement saw wide edges (``blur_px`` above
        :data:`_BLURRED_PX`) or its centre ran off (the narrow windows of the measurement lose a smeared
        ring's edges); each is measured again from its first guesses by :meth:`_measure_blurred`, in
        ``blurred_passes``. The result keeps the candidates' order.
        """
        measured, ok = self._measure(grey, centres, conics, passes, radii)
        if ok.all():  # tracking's common case, at no cost
            return measured, ok
        k = len(centres)
        moved = np.linalg.norm(measured.centres - centres, axis=1)
        retry = np.flatnonzero(~ok & ((measured.blur_px > _BLURRED_PX) | ~(moved <= _BLURRED_MOVE_PX)))
        if not len(retry):
            return measured, ok
        blurred, good = self._measure_blurred(grey, centres[retry], conics[retry], conics[k + retry], blurred_passes)
        if not np.any(good):
            return measured, ok
        chosen = retry[good]
        order = np.arange(k)
        order[chosen] = k + np.flatnonzero(good)
        ok = ok.copy()
        ok[chosen] = True
        return Detections.concatenate([measured, blurred]).subset(order), ok

    def _measure_blurred(
        self, grey: np.ndarray, centres: np.ndarray, outer: np.ndarray, inner: np.ndarray, passes: int
    ) -> tuple[Detections, np.ndarray]:
        """Measure candidate rings smeared by motion blur (in the compiled core); all and the mask of accepted ones.

        Motion blur is a box of length L along one direction d: an edge whose normal makes the angle phi
        with d is smeared over ``L |cos phi|``, wider than the ring's band near d, so the band and the
        white centre never reach their levels there and the measurement's local mid-grey is lost.
        Per ring, the dark and light levels are the darkest quartile of the band's minima and the
        lightest of the pad's maxima along the rays (reached where the blur runs along the edges); along
        each ray, walking out and in from the band's darkest point, the crossings of their mid-grey are
        the edges (a box-smeared straight edge crosses its mid-grey at the edge itself while the band is
        at least half the smear wide); a ray whose profile does not pass the mid-grey by a tenth of the
        contrast has no edge there. A white centre smeared below the mid-grey on a ray but lighter than
        the band gives the crossing of the grey halfway between the two: no edge, but symmetric.

        The centre: the box is symmetric, so each edge's crossings stay symmetric about its ellipse's
        centre however the blur distorts them (a stadium); each centre of symmetry is solved from the
        midpoints of opposite rays' crossings, and the circles' common centre is ``(e_i - r^2 e_o) /
        (1 - r^2)`` (r the design ratio: perspective moves an ellipse's centre by a shift proportional
        to the circle's area; exact to 1e-4 px on these rings): the ring's centre at the middle of the
        exposure. The ramps' widths (contrast / slope) along the edges' normals give the blur's
        covariance, whose anisotropic part ``L^2 d d^T / 12`` is the blur's length and direction
        (``motion_blur_px``), measured from the ring. The tests: the centred ellipses' fit (tolerance
        grown with the blur), the inner/outer ratio (when the inner edge was measured at the mid-grey),
        the two centres of symmetry within half the usual off-centre tolerance, times the share of
        opposite pairs measured (fewer pairs, less certain centres). No shape test: the blur stretches
        the outer edge along d and squeezes the inner one across it.

        Args:
            grey: the image, grey or BGR(A).
            centres: (k, 2) first guesses of the centres [px].
            outer: (k, 3, 3) first guesses of the outer edges.
            inner: (k, 3, 3) and of the inner edges.
            passes: measurements, each from the last one's centre, until it moves by less than 0.05 px.
        """
        k = len(centres)
        values = _core.measure_blurred_rings(
            grey,
            np.ascontiguousarray(centres, dtype=float).reshape(k, 2),
            np.ascontiguousarray(outer, dtype=float).reshape(3 * k, 3),
            np.ascontiguousarray(inner, dtype=float).reshape(3 * k, 3),
            passes,
            self._thresholds(),
            self.camera.core if self._undistort else None,
        )
        # fewer opposite pairs of rays measured, less certain centres of symmetry: the two edges' must
        # agree closer, by the share of pairs to the power 1.5 (tests/test_blur.py, 15 px on four seeds:
        # worst 0.62 px at the power 1, 0.47 at 1.5), squared where the inner edge gave no ellipse (a
        # grey bar; test_rings.py at 20 px: worst 0.58 -> 0.48 px)
        tests = values[11]
        share = np.minimum(tests[:, 3], tests[:, 4]) / (_RAYS / 2)
        agree = tests[:, 2] <= np.where(tests[:, 1] < 1e-9, share**2, share**1.5)
        # a ring measured blurred is blurred: a sharp one failed the measurement for a reason (a
        # distractor of test_rings.py passed with 0.5 px of "blur")
        smeared = np.linalg.norm(values[10], axis=1) >= _BLURRED_MIN_PX
        return self._detections(k, values), values[7] & agree & smeared

    def _thresholds(self) -> tuple[float, ...]:
        """The options as the core takes them."""
        options = self.options
        return (
            self.ratio,
            options.max_diameter_px,
            options.ratio_tolerance,
            options.max_fit_error,
            options.min_contrast,
            options.min_edge_fraction,
            options.max_offcentre,
            options.max_shape_mismatch,
        )

    def _detections(self, k: int, values: tuple) -> Detections:
        """The Detections of the core's measurement of k rings."""
        centres, outer, inner, quality, levels, blur, edge_radii = values[:7]
        outer_n = inner_n = camera_matrix = None
        if self._undistort:
            outer_n, inner_n = values[8].reshape(k, 3, 3), values[9].reshape(k, 3, 3)
        elif self.camera is not None:
            camera_matrix = self._camera_matrix
        radius = None if self.outer_diameter is None else 0.5 * self.outer_diameter
        motion = values[10] if len(values) > 10 else None  # measured as motion-blurred
        return Detections(centres, outer.reshape(k, 3, 3), inner.reshape(k, 3, 3), quality, levels, outer_n, inner_n,
                          radius, blur, camera_matrix, edge_radii.reshape(k, 2, _RAYS),
                          motion_blur_px=motion)  # fmt: skip

    def _measure(
        self,
        grey: np.ndarray,
        centres: np.ndarray,
        conics: np.ndarray,
        passes: int = 1,
        radii: np.ndarray | None = None,
    ) -> tuple[Detections, np.ndarray]:
        """Measure candidate rings and test them (in the compiled core); all of them and the mask of accepted ones.

        Per ring: along rays from the centre, the crossing of each edge with the local mid-grey between
        the dark and light levels, to sub-pixel precision (exact bilinear interpolation); the crossings
        moved back out by the shrinking a measured blur causes on curved edges (a symmetric blur moves a
        curved edge's mid-grey crossing inwards by ``v_t / (2 R)``, ``v_t`` its variance along the
        tangent, fitted per ring as a 2 x 2 covariance to the edge slopes of both edges); ellipses fitted
        to both edges with outlier rejection; the projective centre; repeated up to ``passes`` times
        until the centre moves by less than 0.3 px. Then the tests of :class:`RingDetectorOptions` (the
        fit tolerance grows with the blur: motion blur draws a stadium, not an ellipse; a blurred ring
        must be measured nearly all round and keep its ellipses concentric to half the usual tolerance).
        With lens distortion the ellipses are refitted in undistorted normalised coordinates so the
        centre stays exact.

        Args:
            grey: the image, grey or BGR(A) (:func:`image_pixels`; colour is read as OpenCV's grey).
            centres: (k, 2) first guesses of the centres [px].
            conics: (2k, 3, 3) first guesses of the outer, then inner, edges.
            passes: at most this many measurements, until the centre moves by less than 0.3 px.
            radii: (2k, R) first guesses of the edges along the rays (default: from the conics).
        """
        k = len(centres)
        values = _core.measure_rings(
            grey,
            np.ascontiguousarray(centres, dtype=float).reshape(k, 2),
            np.ascontiguousarray(conics[:k], dtype=float).reshape(3 * k, 3),
            np.ascontiguousarray(conics[k:], dtype=float).reshape(3 * k, 3),
            _NO_RADII if radii is None else np.ascontiguousarray(radii, dtype=float),
            passes,
            self._thresholds(),
            self.camera.core if self._undistort else None,
        )
        return self._detections(k, values), values[7]
