"""A camera's sensor and optics on a rendered frame: what a real camera adds to the ideal image.

A renderer (MuJoCo, :func:`vvstrack.sim.render_rings`) gives the ideal image: sharp, noise-free, evenly
lit. :class:`SensorModel` turns it into the frame a USB or machine-vision camera would deliver, in the
order light meets them:

1. motion blur: the scene moves while the shutter is open; the caller renders sub-frames over the
   exposure (:meth:`SensorModel.exposure_fractions` says when) and the sensor averages them;
2. defocus: a disc point-spread function (a lens focused a little off the object's distance);
3. vignetting: the lens passes less light towards the corners, a cos^4-like fall-off;
4. photon shot noise (variance proportional to the signal) and read noise (constant), per pixel;
5. 8-bit quantisation, with saturation at 0 and 255;
6. optionally JPEG compression, as a webcam's MJPEG stream delivers it.

The rendered grey levels stand for the irradiance, with a linear response (no gamma): a grey level of
the render is the mean grey level of the frame at the image centre. The stamp of a frame is the middle
of its exposure. ``sensor=None`` wherever a sensor is taken means the bare render (``--clean``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class SensorModel:
    """A camera's optics and sensor, applied by :meth:`capture` to rendered frames.

    The defaults are a mid-range USB camera or an entry machine-vision camera indoors, at 640 x 480 and
    30 Hz; each says why.

    Attributes:
        full_well: electrons that make grey level 255 [e-], the analogue gain included. It sets the shot
            noise: a signal of S grey levels has variance S * 255 / full_well [grey levels^2]. 6000 e-:
            small-pixel CMOS sensors (1.4-3 um) hold 4000-10000 e-, indoor gain lowers it; this gives
            2.3 grey levels of shot noise at mid-grey, 3.1 on a white pad (2.5 and 3.3 with the read
            noise). ``math.inf``: no shot noise.
        read_noise: the signal-independent noise [grey levels, std]: read-out, ADC, residual row noise.
            1.0: a webcam's dark frame has 0.5-2 grey levels.
        vignetting: relative illumination at the image corners [1], 1 for none. The fall-off is
            cos^4-shaped, ``(1 + a r^2)^-2`` with r the distance from the image centre over the centre-
            to-corner distance and ``a = vignetting^-1/2 - 1``; 0.75: the residual shading of a small
            lens after the camera's partial correction (uncorrected: 0.4-0.7).
        defocus_px: radius of the defocus disc [px], 0 for a sharp image. 1.0: a fixed-focus lens focused
            at 1-2 m seeing an object at 0.7-1.7 m, and the lens' own blur at 640 x 480 (a uniform
            disc of radius R has a std of R/2 per axis).
        exposure_s: time the shutter is open [s], the length of the motion blur. 0.010: a camera with
            auto-exposure under indoor light at 30 Hz runs 5-33 ms; 0 for none.
        motion_step_px: largest image motion between consecutive sub-frames [px]. 1.0: the defocus disc
            (2 px across) fills the gaps, so the averaged sub-frames blur like a continuous motion.
        max_sub_frames: most sub-frames rendered per frame (a cap on the cost of fast motion).
        jpeg_quality: OpenCV's JPEG quality (0-100) of the delivered frame, None for none. A webcam's
            MJPEG stream is 80-95; off by default (machine-vision cameras, and webcams in their raw YUYV
            mode, send uncompressed frames).
    """

    full_well: float = 6000.0
    read_noise: float = 1.0
    vignetting: float = 0.75
    defocus_px: float = 1.0
    exposure_s: float = 0.010
    motion_step_px: float = 1.0
    max_sub_frames: int = 8
    jpeg_quality: int | None = None

    def __post_init__(self) -> None:
        if not self.full_well > 0:
            raise ValueError(f"full_well must be positive, not {self.full_well}")
        if self.read_noise < 0 or self.defocus_px < 0 or self.exposure_s < 0:
            raise ValueError("read_noise, defocus_px and exposure_s cannot be negative")
        if not 0 < self.vignetting <= 1:
            raise ValueError(f"vignetting is the corner's relative illumination in (0, 1], not {self.vignetting}")
        if self.motion_step_px <= 0 or self.max_sub_frames < 1:
            raise ValueError("motion_step_px must be positive and max_sub_frames at least 1")
        if self.jpeg_quality is not None and not 0 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality is 0-100 or None, not {self.jpeg_quality}")

    @property
    def gain(self) -> float:
        """Grey levels per electron [1/e-]: the shot noise's variance per grey level of signal."""
        return 255.0 / self.full_well

    def noise_std(self, signal: np.ndarray | float) -> np.ndarray:
        """The noise's std at a signal [grey levels] before quantisation: sqrt(gain S + read^2)."""
        return np.sqrt(self.gain * np.maximum(signal, 0.0) + self.read_noise**2)

    def exposure_fractions(self, motion_px: float, frame_period_s: float) -> np.ndarray:
        """When to render the sub-frames of one frame, in frame periods from its stamp (negative: before).

        Args:
            motion_px: the largest image motion of the scene over one frame period [px] (e.g. the
                rings' projections at this frame against the previous one).
            frame_period_s: time between frames [s].

        Returns:
            (n,) the middles of n equal slices of the exposure, centred on 0; ``[0]`` when the motion
            during the exposure is within one step (or there is no exposure time).
        """
        span = self.exposure_s / frame_period_s  # the exposure in frame periods
        blur_px = abs(motion_px) * span
        n = int(min(max(math.ceil(blur_px / self.motion_step_px), 1), self.max_sub_frames))
        if n == 1 or not math.isfinite(blur_px):
            return np.zeros(1)
        return span * ((np.arange(n) + 0.5) / n - 0.5)

    def vignetting_map(self, height: int, width: int) -> np.ndarray:
        """(H, W) relative illumination [1]: 1 at the image centre, ``vignetting`` at the corners (read-only)."""
        return _vignetting_map(height, width, self.vignetting)

    def defocus_kernel(self) -> np.ndarray:
        """The defocus disc's kernel, each pixel weighted by its area inside the disc (16 x 16 samples)."""
        radius = self.defocus_px
        if radius <= 0:
            return np.ones((1, 1), np.float32)
        half = max(int(math.ceil(radius - 0.5)), 0)  # the pixels the disc reaches into
        sub = (np.arange(16) + 0.5) / 16 - 0.5
        offsets = np.arange(-half, half + 1)
        x = (offsets[:, None] + sub[None, :]).reshape(-1)
        inside = (x[None, :] ** 2 + x[:, None] ** 2 <= radius**2).astype(np.float32)
        size = 2 * half + 1
        kernel = inside.reshape(size, 16, size, 16).mean(axis=(1, 3))
        return (kernel / kernel.sum()).astype(np.float32)

    def capture(self, image: np.ndarray | Sequence[np.ndarray], rng: np.random.Generator) -> np.ndarray:
        """The frame the camera delivers from a render, or from sub-frame renders over the exposure.

        Args:
            image: the ideal (H, W) or (H, W, 3) image [grey levels], or a sequence of them rendered at
                :meth:`exposure_fractions` (averaged: motion blur).
            rng: the noise's generator (seeded by the caller: a run is reproducible).

        Returns:
            uint8, the input's shape.
        """
        frames = [image] if isinstance(image, np.ndarray) else list(image)
        signal = frames[0].astype(np.float32)
        for frame in frames[1:]:
            signal += frame
        signal /= len(frames)
        if self.defocus_px > 0:
            signal = cv2.filter2D(signal, -1, self.defocus_kernel(), borderType=cv2.BORDER_REPLICATE)
        if self.vignetting < 1:
            falloff = self.vignetting_map(*signal.shape[:2])
            signal *= falloff[..., None] if signal.ndim == 3 else falloff
        # one draw per pixel, shared by its colour channels: a colour sensor's pixel is one photosite (its
        # other colours are interpolated from its neighbours), so the grey image has the stated noise
        draw = rng.standard_normal(signal.shape[:2], dtype=np.float32)
        signal += self.noise_std(signal).astype(np.float32) * (draw[..., None] if signal.ndim == 3 else draw)
        out = np.clip(np.round(signal), 0, 255).astype(np.uint8)
        if self.jpeg_quality is not None:
            ok, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
            if not ok:  # pragma: no cover (OpenCV encodes any uint8 image)
                raise RuntimeError("OpenCV could not encode the frame as JPEG")
            out = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        return out


@functools.lru_cache(maxsize=8)
def _vignetting_map(height: int, width: int, corner: float) -> np.ndarray:
    a = corner**-0.5 - 1.0
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    cv, cu = 0.5 * (height - 1), 0.5 * (width - 1)
    r2 = ((u - cu) ** 2 + (v - cv) ** 2) / (cu**2 + cv**2)
    falloff = ((1.0 + a * r2) ** -2).astype(np.float32)
    falloff.flags.writeable = False
    return falloff


def largest_motion_px(pixels: np.ndarray, previous: np.ndarray | None) -> float:
    """The largest displacement of points between two frames [px] (0 without a previous frame).

    Args:
        pixels: (p, 2) the points' projections now [px] (NaN where not projected).
        previous: (p, 2) the same points one frame before, or None.
    """
    if previous is None:
        return 0.0
    moved = np.linalg.norm(np.asarray(pixels, float) - np.asarray(previous, float), axis=1)
    moved = moved[np.isfinite(moved)]
    return float(moved.max()) if len(moved) else 0.0


def frames_source(render: bool, sensor: SensorModel | None) -> str:
    """How a demo's frames were made, for its summary's first line."""
    if not render:
        return "simulated ring measurements (no rendering)"
    if sensor is None:
        return "rendered images (MuJoCo), clean: no sensor model"
    effects = ["shot and read noise", "vignetting" if sensor.vignetting < 1 else "",
               "defocus" if sensor.defocus_px > 0 else "", "motion blur" if sensor.exposure_s > 0 else "",
               f"JPEG {sensor.jpeg_quality}" if sensor.jpeg_quality is not None else ""]  # fmt: skip
    return f"rendered images (MuJoCo) through a camera model ({', '.join(e for e in effects if e)})"
