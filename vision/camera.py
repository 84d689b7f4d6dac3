"""Pinhole camera (OpenCV convention) and the optional sensor model.

Frame C: +z along the optical axis, +x right, +y down (OpenCV). MuJoCo's camera looks down −z with
+y up; ``T_E_C = T_E_Cmj @ diag(1, −1, −1, 1)`` (DESIGN.md).

Intrinsics follow the MuJoCo render measured in notes/stack-recipes.md §2: f = (H/2)/tan(fovy/2)
and principal point (W/2 − 0.5, H/2 − 0.5), i.e. pixel centres at integer coordinates and the
optical axis through the geometric image centre. For fovy 60° and 512²: f = 443.405 px,
c = 255.5 px.

Distortion uses OpenCV's (k1, k2, p1, p2, k3) model on normalised coordinates. An ideal render has
none; ``SensorModel`` can add a known one, and the detector undoes it on the measured centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from vision.exceptions import InputError

Distortion = tuple[float, float, float, float, float]
_NO_DISTORTION: Distortion = (0.0, 0.0, 0.0, 0.0, 0.0)


def _as_points(a: np.ndarray, dim: int, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=float)
    if p.ndim == 1 and p.shape[0] == dim:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != dim:
        raise InputError(f"{name} must be (N, {dim}), got {np.shape(a)}")
    return p


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics in pixels plus OpenCV distortion coefficients.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (pixel centres are integers).
        dist: (k1, k2, p1, p2, k3), zeros for an ideal pinhole.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: Distortion = _NO_DISTORTION

    @classmethod
    def from_fovy(
        cls,
        fovy_deg: float = 60.0,
        width: int = 512,
        height: int = 512,
        dist: Distortion | None = None,
    ) -> CameraModel:
        """MuJoCo-style camera: square pixels, f = (H/2)/tan(fovy/2), c = (W/2−0.5, H/2−0.5)."""
        if not 0.0 < fovy_deg < 180.0:
            raise InputError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
        if width <= 0 or height <= 0:
            raise InputError(f"image size must be positive, got {width} x {height}")
        f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
        d = _NO_DISTORTION if dist is None else tuple(float(v) for v in dist)
        if len(d) != 5:
            raise InputError(f"dist must have 5 coefficients (k1, k2, p1, p2, k3), got {len(d)}")
        return cls(width, height, f, f, width / 2.0 - 0.5, height / 2.0 - 0.5, d)  # type: ignore[arg-type]

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        """Distortion coefficients as a float64 (5,) array for OpenCV."""
        return np.asarray(self.dist, dtype=float)

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in self.dist)

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    def ideal(self) -> CameraModel:
        """The same camera without distortion."""
        return replace(self, dist=_NO_DISTORTION)

    def project(self, points_C: np.ndarray) -> np.ndarray:
        """Project (N, 3) points in C (metres) to (N, 2) pixels, distortion included.

        Points must be in front of the camera (z > 0).
        """
        p = _as_points(points_C, 3, "points_C")
        if np.any(p[:, 2] <= 0):
            raise InputError("project: every point needs z_C > 0")
        if not self.has_distortion:
            xy = p[:, :2] / p[:, 2:3]
            return np.column_stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy])
        px, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), self.K, self.dist_array)
        return px.reshape(-1, 2)

    def normalise(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) pixels → (N, 2) normalised image coordinates (x/z, y/z), distortion removed."""
        px = _as_points(pixels, 2, "pixels")
        if not self.has_distortion:
            return np.column_stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy])
        # OpenCV's default runs 5 fixed iterations (its docstring); iterate to convergence.
        und = cv2.undistortPoints(
            px.reshape(-1, 1, 2),
            self.K,
            self.dist_array,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        )
        return und.reshape(-1, 2)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) measured pixels → (N, 2) pixels of the ideal (distortion-free) camera."""
        xy = self.normalise(pixels)
        return np.column_stack([self.fx * xy[:, 0] + self.cx, self.fy * xy[:, 1] + self.cy])

    def backproject(self, pixels: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N, 2) pixels and (N,) z-depths in metres → (N, 3) points in C (metres)."""
        xy = self.normalise(pixels)
        zz = np.asarray(z, dtype=float).reshape(-1)
        if zz.shape[0] != xy.shape[0]:
            raise InputError(f"backproject: z must be ({xy.shape[0]},), got {np.shape(z)}")
        return np.column_stack([xy * zz[:, None], zz])


@lru_cache(maxsize=8)
def _distortion_maps(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, dist: Distortion
) -> tuple[np.ndarray, np.ndarray]:
    # For every pixel of the *distorted* output, the ideal-image pixel it shows: undistort the
    # output pixel grid. (initUndistortRectifyMap computes the opposite direction.)
    cam = CameraModel(width, height, fx, fy, cx, cy, dist)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    src = cam.undistort_pixels(np.column_stack([u.ravel(), v.ravel()]))
    return (
        src[:, 0].reshape(height, width).astype(np.float32),
        src[:, 1].reshape(height, width).astype(np.float32),
    )


@dataclass(frozen=True)
class SensorModel:
    """Optional image degradations applied to an ideal render: distortion → blur → noise.

    Attributes:
        noise_sigma: Gaussian noise standard deviation in grey levels (0–255), 0 = off.
        blur_sigma_px: Gaussian blur sigma in pixels (defocus stand-in), 0 = off.
        dist: radial/tangential distortion (k1, k2, p1, p2, k3) to apply, None = off. The
            camera model of the degraded image is ``camera_for(ideal)``.
        seed: seed of the noise generator used when ``apply`` gets no ``rng``.
    """

    noise_sigma: float = 0.0
    blur_sigma_px: float = 0.0
    dist: Distortion | None = None
    seed: int | None = 0

    def __post_init__(self) -> None:
        if self.noise_sigma < 0 or self.blur_sigma_px < 0:
            raise InputError(
                f"SensorModel noise_sigma/blur_sigma_px must be >= 0, got {self.noise_sigma}/{self.blur_sigma_px}"
            )
        if self.dist is not None and len(self.dist) != 5:
            raise InputError(f"SensorModel.dist needs 5 coefficients, got {len(self.dist)}")

    def camera_for(self, ideal: CameraModel) -> CameraModel:
        """The camera model that describes images produced by ``apply``."""
        if self.dist is None:
            return ideal.ideal()
        return replace(ideal, dist=tuple(float(v) for v in self.dist))  # type: ignore[arg-type]

    def apply(
        self,
        image: np.ndarray,
        ideal: CameraModel,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Degrade an ideal uint8 image (H, W) or (H, W, 3) rendered with camera ``ideal``.

        Without ``rng`` the noise comes from ``seed`` and is the same on every call; pass one
        generator per sequence for independent noise per frame.
        """
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise InputError(f"image must be uint8 (H, W[, 3]), got {img.dtype} {img.shape}")
        if img.shape[:2] != (ideal.height, ideal.width):
            raise InputError(f"image is {img.shape[:2]}, camera is {(ideal.height, ideal.width)}")
        out = img
        if self.dist is not None and any(self.dist):
            mx, my = _distortion_maps(
                ideal.width,
                ideal.height,
                ideal.fx,
                ideal.fy,
                ideal.cx,
                ideal.cy,
                tuple(float(v) for v in self.dist),  # type: ignore[arg-type]
            )
            out = cv2.remap(out, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.blur_sigma_px > 0:
            out = cv2.GaussianBlur(out, (0, 0), self.blur_sigma_px)
        if self.noise_sigma > 0:
            g = rng if rng is not None else np.random.default_rng(self.seed)
            noisy = out.astype(np.float32) + g.normal(0.0, self.noise_sigma, out.shape).astype(np.float32)
            out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return out if out is not img else img.copy()


PAPER_CAMERA = CameraModel.from_fovy(60.0, 512, 512)
"""The paper's camera (§5.2.1): fovy 60°, 512 x 512, near 0.2 m, far 0.6 m (near/far: DEPTH_RANGE)."""

DEPTH_RANGE = (0.2, 0.6)
"""Near and far clipping planes of the paper's camera in metres (metric z-depth)."""
