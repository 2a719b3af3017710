"""Exact synthetic images of ring markers: ray-cast, supersampled, then blurred and noised.

Used to measure the detector against known truth (the projected true centre, the 3D pose) and by the
benchmarks. Rings lie on planar white pads; everything is computed by intersecting each sub-pixel's
viewing ray with the pad's plane, so perspective is exact.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from ..camera import Camera
from ..detect.conics import fit_conics, projective_centres
from ..detect.detections import Detections
from ..model import ArticulatedModel


@dataclass(frozen=True)
class RingPose:
    """A ring in F_c: centre [m], unit normal facing the camera, outer diameter [m], inner/outer ratio."""

    centre: np.ndarray
    normal: np.ndarray
    outer_diameter: float = 0.04
    ratio: float = 0.4
    pad: float = 1.5  # white pad diameter / outer diameter


def render_rings(
    camera: Camera,
    rings: list[RingPose],
    *,
    background: np.ndarray | None = None,
    supersample: int = 4,
    blur_px: float = 1.0,
    noise: float = 2.0,
    dark: float = 25.0,
    light: float = 225.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """A grey uint8 image of rings seen by a distortion-free camera.

    Args:
        camera: intrinsics and image size (distortion is not rendered).
        rings: the rings; later ones are drawn over earlier ones.
        background: (H, W) float grey levels (default: mid grey 128).
        supersample: sub-pixels per pixel side (area sampling of the ideal image).
        blur_px: Gaussian blur sigma [px] (optics), 0 for none.
        noise: Gaussian noise sigma [grey levels].
        dark: grey level of the ring.
        light: grey level of the centre and the pad.
        rng: noise generator.
    """
    H, W = camera.height, camera.width
    image = np.full((H, W), 128.0) if background is None else background.astype(float).copy()
    n = supersample
    sub = (np.arange(n) + 0.5) / n - 0.5
    K_inv = np.linalg.inv(camera.matrix)
    for ring in rings:
        centre = np.asarray(ring.centre, float)
        normal = np.asarray(ring.normal, float) / np.linalg.norm(ring.normal)
        r_pad = 0.5 * ring.outer_diameter * ring.pad
        helper = np.array([1.0, 0, 0]) if abs(normal[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(normal, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(normal, e1)
        angles = np.linspace(0, 2 * np.pi, 64)
        rim = centre + r_pad * (np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2)
        uv = camera.project(rim)
        if not np.all(np.isfinite(uv)):
            continue
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W), min(v1, H)
        if u0 >= u1 or v0 >= v1:
            continue
        us = (np.arange(u0, u1)[:, None] + sub).reshape(-1)
        vs = (np.arange(v0, v1)[:, None] + sub).reshape(-1)
        U, V = np.meshgrid(us, vs)
        rays = np.stack((U, V, np.ones_like(U)), axis=-1) @ K_inv.T
        depth = (normal @ centre) / (rays @ normal)
        P = rays * depth[..., None] - centre
        radius = np.linalg.norm(P, axis=-1) / (0.5 * ring.outer_diameter)
        patch = image[v0:v1, u0:u1]
        ideal = np.repeat(np.repeat(patch, n, axis=0), n, axis=1)
        ideal = np.where(radius <= ring.pad, light, ideal)
        ideal = np.where((radius <= 1.0) & (radius > ring.ratio), dark, ideal)
        image[v0:v1, u0:u1] = ideal.reshape(v1 - v0, n, u1 - u0, n).mean(axis=(1, 3))
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    if noise > 0:
        image = image + (rng or np.random.default_rng(0)).normal(0.0, noise, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def motion_blur(image: np.ndarray, length_px: float, angle: float) -> np.ndarray:
    """The image smeared along a line of ``length_px`` [px] at ``angle`` [rad] (a moving camera's blur).

    The kernel is the line sampled finely and splatted bilinearly, centred on its middle pixel, so the
    blur moves nothing (its centroid is the kernel's centre).
    """
    half = int(np.ceil(length_px / 2)) + 1
    kernel = np.zeros((2 * half + 1, 2 * half + 1))
    s = np.linspace(-length_px / 2, length_px / 2, 401)
    x, y = half + s * np.cos(angle), half + s * np.sin(angle)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), w)
    return cv2.filter2D(image, -1, (kernel / kernel.sum()).astype(np.float32), borderType=cv2.BORDER_REPLICATE)


def blurred_exposure(
    image: np.ndarray, length_px: float, angle: float, noise: float, rng: np.random.Generator
) -> np.ndarray:
    """A noise-free render as a camera moving during the exposure records it: grey uint8.

    The image is smeared by :func:`motion_blur` (a box of ``length_px`` [px] at ``angle`` [rad], centred:
    what it shows is where things were at the middle of the exposure), then the sensor's noise of
    ``noise`` [grey levels] is added, unsmeared, and the result quantised.
    """
    smeared = motion_blur(np.asarray(image, float), length_px, angle) if length_px > 0 else np.asarray(image, float)
    return np.clip(np.round(smeared + rng.normal(0.0, noise, smeared.shape)), 0, 255).astype(np.uint8)


def facing_ring(
    camera: Camera, u: float, v: float, depth: float, tilt_deg: float = 0.0, azimuth_deg: float = 0.0, **kw
) -> RingPose:
    """A ring centred on pixel (u, v) at ``depth`` [m], its normal tilted from the viewing ray by ``tilt_deg``."""
    ray = np.linalg.inv(camera.matrix) @ np.array([u, v, 1.0])
    centre = ray * depth
    towards = -ray / np.linalg.norm(ray)
    helper = np.array([0.0, 1.0, 0.0]) if abs(towards[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(towards, helper)
    a /= np.linalg.norm(a)
    b = np.cross(towards, a)
    azimuth = np.radians(azimuth_deg)
    axis = np.cos(azimuth) * a + np.sin(azimuth) * b
    tilt = np.radians(tilt_deg)
    normal = np.cos(tilt) * towards + np.sin(tilt) * np.cross(axis, towards)
    return RingPose(centre=centre, normal=normal, **kw)


def ring_detections(
    camera: Camera,
    centres: np.ndarray,
    normals: np.ndarray,
    *,
    outer_diameter: float = 0.04,
    ratio: float = 0.4,
    edge_noise_px: float = 0.05,
    rng: np.random.Generator | None = None,
) -> Detections:
    """Detections of rings as the detector measures them, without rendering an image.

    Edge points are the exact projections of 48 points of each circle plus Gaussian noise
    (``edge_noise_px``, about what the detector's sub-pixel edges have), fitted and measured by the same
    code as :class:`vvstrack.detect.rings.RingDetector` (conics, projective centre, 3D).

    Args:
        camera: a distortion-free camera.
        centres: (k, 3) ring centres in F_c [m].
        normals: (k, 3) ring normals.
        outer_diameter: [m].
        ratio: inner / outer diameter.
        edge_noise_px: noise of each edge point [px].
        rng: noise generator.
    """
    rng = rng or np.random.default_rng(0)
    centres = np.asarray(centres, float).reshape(-1, 3)
    normals = np.asarray(normals, float).reshape(-1, 3)
    k = len(centres)
    angles = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    x = np.empty((2 * k, 48))
    y = np.empty((2 * k, 48))
    for i, (c, n) in enumerate(zip(centres, normals)):
        n = n / np.linalg.norm(n)
        helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        for j, radius in enumerate((0.5 * outer_diameter, 0.5 * outer_diameter * ratio)):
            rim = c + radius * (np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2)
            uv = camera.project(rim) + rng.normal(0.0, edge_noise_px, (48, 2))
            x[j * k + i], y[j * k + i] = uv[:, 0], uv[:, 1]
    conics, _ = fit_conics(x, y, np.ones_like(x, dtype=bool))
    pixels = projective_centres(conics[:k], conics[k:])
    K = camera.matrix
    normalised = K.T @ conics @ K
    quality = np.ones(k)
    thresholds = np.full(k, 128.0)
    return Detections(
        pixels, conics[:k], conics[k:], quality, thresholds, normalised[:k], normalised[k:], 0.5 * outer_diameter
    )


def measure_rings(
    model: ArticulatedModel,
    camera: Camera,
    q: np.ndarray,
    rng: np.random.Generator,
    *,
    centre_noise_px: float = 0.0,
    edge_noise_px: float = 0.05,
    hidden: Callable[[int], bool] | None = None,
) -> tuple[Detections, tuple[str, ...]]:
    """The model's rings at configuration q as a detector measures them, without rendering.

    A ring is measured when it lies whole inside the image, faces the camera and ``hidden(i)`` (marker
    index) is not true; the rings come in a random order, as a detector gives them, measured by
    :func:`ring_detections` (edge-point noise), with optional extra noise on the centres (a detector
    noisier than ours).

    Returns:
        detections: the measured rings, with their 3D.
        names: the marker each ring is (the truth, for tests).
    """
    positions = model.marker_positions(q)
    normals = model.marker_normals(q)
    pixels = camera.project(positions)
    keep = []
    for i, marker in enumerate(model.markers):
        u, v = pixels[i]
        radius_px = camera.fx * 0.5 * marker.outer_diameter / positions[i, 2]
        inside = radius_px <= u <= camera.width - 1 - radius_px and radius_px <= v <= camera.height - 1 - radius_px
        if inside and normals[i] @ positions[i] < 0.0 and not (hidden is not None and hidden(i)):
            keep.append(i)
    rows = [keep[k] for k in rng.permutation(len(keep))]
    marker = model.markers[0]
    detections = ring_detections(
        camera,
        positions[rows],
        normals[rows],
        outer_diameter=marker.outer_diameter,
        ratio=marker.inner_diameter / marker.outer_diameter,
        edge_noise_px=edge_noise_px,
        rng=rng,
    )
    if centre_noise_px > 0 and len(rows):
        detections = dataclasses.replace(
            detections, centres=detections.centres + rng.normal(0.0, centre_noise_px, detections.centres.shape)
        )
    return detections, tuple(model.marker_names[i] for i in rows)


def model_rings(model: ArticulatedModel, q: np.ndarray) -> list[RingPose]:
    """The model's markers at configuration q as rings (centre, normal, size from the markers file)."""
    positions = model.marker_positions(q)
    normals = model.marker_normals(q)
    return [
        RingPose(p, n, marker.outer_diameter, marker.inner_diameter / marker.outer_diameter)
        for p, n, marker in zip(positions, normals, model.markers)
    ]


def camera_image(image: np.ndarray, rng: np.random.Generator, blur_px: float = 0.6, noise: float = 2.0) -> np.ndarray:
    """A rendered frame as a camera gives it: optics blur and sensor noise [grey levels]."""
    blurred = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur_px)
    noisy = blurred + rng.normal(0.0, noise, blurred.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).round().astype(np.uint8)


def ring_grid(
    camera: Camera,
    count: int,
    rng: np.random.Generator,
    *,
    diameters_px: tuple[float, float] = (24.0, 60.0),
    max_tilt_deg: float = 50.0,
    outer_diameter: float = 0.04,
) -> list[RingPose]:
    """``count`` rings facing the camera on a grid over the image, one per cell, jittered by 10 px.

    Each ring's outer diameter is drawn in ``diameters_px`` [px] (at its depth, face-on), its normal
    tilted from the viewing ray by up to ``max_tilt_deg`` [deg] about a random axis.
    """
    columns = max(int(np.ceil(np.sqrt(count * camera.width / camera.height))), 1)
    rows = int(np.ceil(count / columns))
    rings = []
    for i in range(count):
        diameter_px = rng.uniform(*diameters_px)
        u = (i % columns + 0.5) * camera.width / columns + rng.uniform(-10, 10)
        v = (i // columns + 0.5) * camera.height / rows + rng.uniform(-10, 10)
        depth = camera.fx * outer_diameter / diameter_px
        tilt, azimuth = rng.uniform(0.0, max_tilt_deg), rng.uniform(0.0, 360.0)
        rings.append(facing_ring(camera, u, v, depth, tilt, azimuth, outer_diameter=outer_diameter))
    return rings


def smooth_texture(height: int, width: int, rng: np.random.Generator, scale_px: float = 12.0) -> np.ndarray:
    """A random low-frequency grey texture (H, W) [grey levels].

    White noise blurred by ``scale_px`` [px], scaled to mean 128 and standard deviation 45, clipped to 0-255.
    """
    texture = cv2.GaussianBlur(rng.normal(0.0, 1.0, (height, width)), (0, 0), scale_px)
    return np.clip(128.0 + 45.0 * texture / texture.std(), 0.0, 255.0)
