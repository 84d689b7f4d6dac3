"""A drilled test spot in an image: its centre on the plate and its rim radius, in metres.

A test spot is the conical mark a drill's point leaves in the plate face; it shows as a dark disc
on the brighter plate. Its position is read in the frame of a datum marker seen in the SAME image
(``T_C_T``, the marker's pose, e.g. `vision.pose.measure_marker`), on the marker's plane z_T = 0,
so that no robot or hand–eye calibration enters the measurement.

Method (sub-pixel without an edge model): in a window around the expected spot, each pixel's
darkness ``w = clip((background - I) / (background - dark), 0, 1)`` is its covered fraction. Blur
and the sensor's point spread move darkness between pixels but keep its sum, so the sum is the
disc's area and the darkness-weighted mean its centre. The window's median is the background (the
plate), the spot's core the dark level. Pixels map to the plane through the camera model
(distortion removed) and ``T_C_T``; the area by the local Jacobian of that map.

Frames: C the camera (OpenCV), T the marker (x right, y down, z into the plate). Metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from vision.camera import CameraModel
from vision.exceptions import DetectionError, InputError

MIN_CONTRAST = 0.35
"""A spot must be darker than the plate around it by this fraction of the plate's grey level."""

MIN_RADIUS_PX = 2.0
"""Smallest rim radius measured, px: below it the disc is a few pixels and its area is noise."""


class SpotNotFound(DetectionError):
    """No readable mark where the spot was expected: no dark disc there (the point did not reach
    the face) or one too small to measure. The message names the window and what was found."""


class SpotUnreadable(DetectionError):
    """The view cannot show the spot: its window is outside the image or behind the camera, or a
    dark shape there is not a spot (it reaches the window's edge: a marker, a hole, an edge)."""


@dataclass(frozen=True)
class SpotMeasurement:
    """One test spot as measured in an image.

    Attributes:
        centre_T: (2,) the rim's centre on the marker plane (x_T, y_T), m.
        radius: the rim's radius on the plane, m (from the dark area, ``sqrt(area / pi)``).
        centre_px: (2,) the centre in the image's (distorted) pixels.
        radius_px: the rim's radius in pixels.
        contrast: (background - dark) / background.
    """

    centre_T: np.ndarray
    radius: float
    centre_px: np.ndarray
    radius_px: float
    contrast: float


Normalise = Callable[[np.ndarray], np.ndarray]
"""(N, 2) image pixels → (N, 2) normalised image coordinates (x/z, y/z), distortion removed."""


def _plane_point(pixel: np.ndarray, normalise: Normalise, T_C_T: np.ndarray) -> np.ndarray:
    """(2,) point of the marker plane z_T = 0 that a (distorted) pixel sees, m."""
    xy = normalise(np.asarray(pixel, dtype=float).reshape(1, 2))[0]
    ray_C = np.array([xy[0], xy[1], 1.0])
    R, t = T_C_T[:3, :3], T_C_T[:3, 3]
    # The ray s·ray_C meets the plane where z_T = 0: R^T (s·ray_C - t) has zero z.
    n = R[:, 2]
    s = float(n @ t) / float(n @ ray_C)
    p_T = R.T @ (s * ray_C - t)
    return p_T[:2]


def measure_spot(
    image: np.ndarray,
    camera: CameraModel,
    T_C_T: np.ndarray,
    expected_T: tuple[float, float] | np.ndarray,
    *,
    search_radius: float = 0.006,
    max_radius: float = 0.005,
    normalise: Normalise | None = None,
) -> SpotMeasurement:
    """The test spot nearest ``expected_T`` (x_T, y_T in m, on the marker plane) in ``image``.

    Args:
        image: (H, W) or (H, W, 3) uint8 image of ``camera`` (with its distortion).
        T_C_T: the marker's pose in this image (4x4, m).
        search_radius: how far from ``expected_T`` the spot's centre may be, m.
        max_radius: the largest rim the spot can have (the drill's radius), m.
        normalise: the pixels' rays (default ``camera.normalise``): finer intrinsics than
            ``camera``'s, e.g. those identified with the robot; ``camera`` then only finds the window.

    Raises:
        InputError: a bad image or pose.
        SpotNotFound: no dark disc in the window, or one too small (named with what was found).
        SpotUnreadable: the window is not in the image, or the dark shape is not a spot.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = img.mean(axis=2)
    if img.ndim != 2 or img.size == 0:
        raise InputError(f"image: expected (H, W) or (H, W, 3), got shape {np.shape(image)}")
    T = np.asarray(T_C_T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"T_C_T: expected a finite 4x4 pose, got shape {T.shape}")
    grey = img.astype(float)
    centre_C = T @ np.array([expected_T[0], expected_T[1], 0.0, 1.0])
    if centre_C[2] <= 0:
        raise SpotUnreadable(f"the spot at {tuple(np.round(expected_T, 4))} m is behind the camera")
    u0, v0 = camera.project(centre_C[:3][None])[0]
    px_per_m = camera.fx / centre_C[2]
    half = int(np.ceil((search_radius + 2 * max_radius) * px_per_m)) + 3
    h, w = grey.shape
    r0, r1 = int(round(v0)) - half, int(round(v0)) + half + 1
    c0, c1 = int(round(u0)) - half, int(round(u0)) + half + 1
    if r0 < 0 or c0 < 0 or r1 > h or c1 > w:
        raise SpotUnreadable(f"the spot's window at ({u0:.0f}, {v0:.0f}) px is not wholly in the {w}x{h} image")
    roi = grey[r0:r1, c0:c1]
    background = float(np.median(roi))
    smooth = cv2.GaussianBlur(roi, (3, 3), 0.8)
    vv, uu = np.mgrid[r0:r1, c0:c1].astype(float)
    near = np.hypot(uu - u0, vv - v0) <= search_radius * px_per_m
    darkest = float(smooth[near].min())
    contrast = (background - darkest) / max(background, 1.0)
    if contrast < MIN_CONTRAST:
        raise SpotNotFound(
            f"no dark mark within {search_radius * 1e3:.1f} mm of ({expected_T[0]:.4f}, {expected_T[1]:.4f}) m: "
            f"contrast {contrast:.2f} < {MIN_CONTRAST}"
        )
    # The connected dark blob around the darkest pixel near the expected centre, then its
    # darkness-weighted area and centre within a band around it (the blur's tails).
    threshold = 0.5 * (background + darkest)
    mask = (smooth < threshold).astype(np.uint8)
    _, labels = cv2.connectedComponents(mask, connectivity=8)
    seed = np.unravel_index(np.argmin(np.where(near, smooth, np.inf)), smooth.shape)
    blob = labels == labels[seed]
    ys, xs = np.nonzero(blob)
    if ys.min() == 0 or xs.min() == 0 or ys.max() == roi.shape[0] - 1 or xs.max() == roi.shape[1] - 1:
        raise SpotUnreadable("the dark mark reaches the window's edge: not a spot (an edge or a marker?)")
    r_blob = float(np.sqrt(blob.sum() / np.pi))
    cu, cv = float(xs.mean()), float(ys.mean())
    core = np.hypot(xs - cu, ys - cv) <= max(0.5 * r_blob - 1.0, 0.75)
    dark = float(np.median(roi[ys[core], xs[core]])) if core.any() else darkest
    dist = np.hypot(np.arange(roi.shape[1])[None, :] - cu, np.arange(roi.shape[0])[:, None] - cv)
    band = dist <= r_blob + 3.0
    weight = np.clip((background - roi) / max(background - dark, 1e-6), 0.0, 1.0) * band
    area_px = float(weight.sum())
    radius_px = float(np.sqrt(area_px / np.pi))
    if radius_px < MIN_RADIUS_PX:
        raise SpotNotFound(f"the mark is {radius_px:.1f} px in radius, below {MIN_RADIUS_PX} px: too small to measure")
    centre_px = np.array([(weight * uu).sum(), (weight * vv).sum()]) / area_px
    # Pixel -> plane: the centre, and the area by the map's local Jacobian (1 px steps).
    rays = normalise or camera.normalise
    p = _plane_point(centre_px, rays, T)
    du = _plane_point(centre_px + (1.0, 0.0), rays, T) - p
    dv = _plane_point(centre_px + (0.0, 1.0), rays, T) - p
    m2_per_px = abs(du[0] * dv[1] - du[1] * dv[0])
    return SpotMeasurement(
        centre_T=p,
        radius=float(np.sqrt(area_px * m2_per_px / np.pi)),
        centre_px=centre_px,
        radius_px=radius_px,
        contrast=contrast,
    )
