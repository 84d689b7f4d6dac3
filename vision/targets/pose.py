"""`estimate_target_pose`: target pose in the camera from one detection, for every kind.

One code path, `vision.pose.solve_pnp`: IPPE (both planar solutions) → ``solvePnPRefineLM`` →
Gauss–Newton on the exact image of each point. For circle kinds that image is the centre of the
imaged ellipse (dual-conic model, `vision.pose.ellipse_centres`), which is not the projected circle
centre: the perspective eccentricity is removed by the fit itself. Corners (chessboard, ChArUco)
are points: the same model with radius 0.

Distortion: the measured points are undistorted to ideal pixels first (``cv2.undistortPoints``)
for the fit above. For circles under distortion the pose is then refined once more in the image's
own pixels against the centroid of each circle's distorted image (`_distorted_circle_centroids`),
since distortion bends the imaged region. The reported residuals are measured − model in image
pixels, as ``cv2.projectPoints`` would give them.

Circle radius: from the spec when given; otherwise estimated from the image: the imaged area of
a circle is ``π r² |det J|`` with J the plane→image Jacobian at its centre, so
``r = sqrt(a b / |det J|)`` per circle (median over circles), from a first pose without the
correction. An r off by 10 % changes the (sub-pixel) eccentricity offsets by 20 % of themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.camera import CameraModel
from vision.exceptions import InputError, RefusedView
from vision.pose import PoseEstimate, ellipse_centres, solve_pnp
from vision.targets.detection import TargetDetection
from vision.targets.spec import CIRCLE_KINDS, TargetSpec, object_points


@dataclass(frozen=True, eq=False)  # arrays inside: identity equality and hash (solve_pnp caches by it)
class PointSet:
    """The planar points (circles of ``radii``, 0 for corners) that `vision.pose.solve_pnp` fits.

    Attributes:
        centres: (n, 2) x_T, y_T in metres.
        radii: (n,) metres.
    """

    centres: np.ndarray
    radii: np.ndarray
    name: str = "target"
    _points: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c = np.array(self.centres, dtype=float).reshape(-1, 2)
        r = np.broadcast_to(np.asarray(self.radii, dtype=float), (len(c),)).copy()
        for a in (c, r):
            a.setflags(write=False)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)
        p = np.column_stack([c, np.zeros(len(c))])
        p.setflags(write=False)
        object.__setattr__(self, "_points", p)

    @classmethod
    def from_points_3d(cls, points_T: np.ndarray, radii: np.ndarray | float, name: str = "target") -> PointSet:
        """From (n, 3) points in T that must lie on the plane z_T = 0 (to 1 nm); radii as above.

        Raises:
            InputError: not (n, 3), or a point off the plane (named, with its z).
        """
        p = np.asarray(points_T, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"{name}: points in T must be (n, 3), got {p.shape}")
        if len(p) and float(np.abs(p[:, 2]).max()) > 1e-9:
            k = int(np.argmax(np.abs(p[:, 2])))
            raise InputError(f"{name}: point {k} has z_T = {p[k, 2]:.3g} m; a planar target needs z_T = 0")
        return cls(p[:, :2], radii, name)

    @property
    def count(self) -> int:
        return len(self.centres)

    @property
    def points_3d(self) -> np.ndarray:
        return self._points


@dataclass(frozen=True)
class TargetPose:
    """Pose of the target T in the camera C.

    Attributes:
        T_C_T: 4x4, metres.
        reprojection_rms_px: rms over points of |measured − model| in image pixels.
        residuals_px: (n, 2) measured − model, image pixels (distortion included).
        point_ids: (n,) the points used.
        radius_m: circle radius the eccentricity model used (0 for corners).
        estimate: the underlying `vision.pose.PoseEstimate` (ideal-pixel residuals, covariance,
            planar-twin ratio, eccentricity offsets).
        points: the planar points fitted (``point_ids``' object points, with the radii used).
        ideal_px: (n, 2) the measured points as the ideal-pinhole model of `vision.pose`
            (`ellipse_centres` / `vision.pose.fuse_views`) sees them: undistorted, and for circles
            under distortion less the bending of their imaged regions at ``T_C_T``
            (`_distorted_circle_centroids`; it varies with the pose only to second order).
    """

    T_C_T: np.ndarray
    reprojection_rms_px: float
    residuals_px: np.ndarray
    point_ids: np.ndarray
    radius_m: float
    estimate: PoseEstimate
    points: PointSet
    ideal_px: np.ndarray


def _camera(K: np.ndarray, dist: np.ndarray | None, size: tuple[int, int]) -> CameraModel:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise InputError(f"K must be (3, 3), got {K.shape}")
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float).reshape(-1)
    if d.shape != (5,):
        raise InputError(f"dist must have 5 coefficients (k1, k2, p1, p2, k3), got {d.shape}")
    return CameraModel(size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(d.tolist()))  # type: ignore[arg-type]


def _estimated_radius(est: PoseEstimate, K: np.ndarray, pts: PointSet, ellipses: np.ndarray) -> float:
    T = est.T_C_T
    H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])
    p = H @ np.column_stack([pts.centres, np.ones(pts.count)]).T  # (3, n)
    z = p[2]
    # d(u, v)/d(x, y) of the homography at each centre, (n, 2, 2).
    J = (H[None, :2, :2] * z[:, None, None] - p[:2].T[:, :, None] * H[None, 2:3, :2]) / (z**2)[:, None, None]
    detJ = np.abs(np.linalg.det(J))
    return float(np.median(np.sqrt(ellipses[:, 2] * ellipses[:, 3] / detJ)))


def _distort(ideal_px: np.ndarray, cam: CameraModel) -> np.ndarray:
    if not cam.has_distortion:
        return ideal_px
    xy = (ideal_px - (cam.cx, cam.cy)) / (cam.fx, cam.fy)
    return cam.project(np.column_stack([xy, np.ones(len(xy))]))


def estimate_target_pose(
    det: TargetDetection, spec: TargetSpec, K: np.ndarray, dist: np.ndarray | None = None
) -> TargetPose:
    """PnP + LM + (circles) eccentricity correction; see the module doc.

    Args:
        det: the detection (`detect_target`).
        spec: the target it was detected with.
        K: (3, 3) intrinsics, pixels.
        dist: (5,) OpenCV distortion k1 k2 p1 p2 k3, or None.

    Raises:
        RefusedView("bad_fit"): no finite pose.
    """
    if det.kind != spec.kind:
        raise InputError(f"detection of a {det.kind} target given with a {spec.kind} spec")
    if len(det) < 4:
        raise RefusedView("partial", f"{len(det)} points; a pose needs >= 4")
    cam = _camera(K, dist, det.image_size)
    obj = object_points(spec)[det.point_ids]
    ideal = cam.undistort_pixels(det.image_points) if cam.has_distortion else np.asarray(det.image_points, float)
    circles = spec.kind in CIRCLE_KINDS
    if spec.kind == "trimule-marker":
        radii = spec.layout.radii[det.point_ids]
    elif circles and spec.radius_m is not None:
        radii = np.full(len(det), spec.radius_m)
    elif circles:
        first = solve_pnp(ideal, cam, PointSet(obj[:, :2], 0.0), correct_eccentricity=False)
        radii = np.full(len(det), _estimated_radius(first, cam.K, PointSet(obj[:, :2], 0.0), det.ellipses))
    else:
        radii = np.zeros(len(det))
    pts = PointSet(obj[:, :2], radii, name=spec.kind)
    est = solve_pnp(ideal, cam, pts, correct_eccentricity=circles)
    if not np.all(np.isfinite(est.T_C_T)):
        raise RefusedView("bad_fit", "no finite pose")
    measured = np.asarray(det.image_points, float)
    T = est.T_C_T
    if circles and cam.has_distortion:
        T, res = _refine_distorted_circles(T, measured, cam, pts)
        bend = cam.undistort_pixels(_distorted_circle_centroids(T, cam, pts)) - ellipse_centres(T, cam.K, pts)
        ideal = ideal - bend
    else:
        res = measured - _distort(ideal - est.residuals_px, cam)
    rms = math.sqrt(float(np.sum(res**2)) / len(res))
    return TargetPose(T, rms, res, det.point_ids, float(np.median(radii)), est, pts, ideal)


_PHI = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
_RING = np.column_stack([np.cos(_PHI), np.sin(_PHI)])  # (64, 2) unit circle


def _polygon_centroids(poly: np.ndarray) -> np.ndarray:
    """(n, m, 2) closed polygons → (n, 2) area centroids (shoelace)."""
    x, y = poly[..., 0], poly[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cross = x * yn - xn * y
    a = cross.sum(axis=1)
    return np.column_stack([((x + xn) * cross).sum(axis=1), ((y + yn) * cross).sum(axis=1)]) / (3.0 * a[:, None])


def _distorted_circle_centroids(T: np.ndarray, cam: CameraModel, pts: PointSet) -> np.ndarray:
    """(n, 2) centroids of the circles' images WITH lens distortion, image pixels.

    The grey centroid measures the centroid of the imaged region. Without distortion that is the
    ellipse centre (`vision.pose.ellipse_centres`, exact); distortion bends the region, and its
    centroid is no longer the distorted ellipse centre (0.2 mm at 0.3 m for k1 = −0.3 over a 70°
    field and 20 px circles, measured). The boundary (64 points) is projected with and without
    distortion; the difference of the two polygon centroids, added to the exact ideal centre,
    cancels the polygon's own discretisation error to first order.
    """
    P = pts.centres[:, None, :] + pts.radii[:, None, None] * _RING[None]  # (n, 64, 2) in T
    X = (T[:3, :3] @ np.concatenate([P.reshape(-1, 2), np.zeros((P.shape[0] * 64, 1))], axis=1).T).T + T[:3, 3]
    dist = cam.project(X).reshape(-1, 64, 2)
    ideal = (X[:, :2] / X[:, 2:] * (cam.fx, cam.fy) + (cam.cx, cam.cy)).reshape(-1, 64, 2)
    return _polygon_centroids(dist) - _polygon_centroids(ideal) + ellipse_centres(T, cam.K, pts)


def _refine_distorted_circles(
    T0: np.ndarray, measured: np.ndarray, cam: CameraModel, pts: PointSet
) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of the measured (distorted) centres against `_distorted_circle_centroids`."""
    from scipy.optimize import least_squares

    def pose(x: np.ndarray) -> np.ndarray:
        T = T0.copy()
        T[:3, :3] = cv2.Rodrigues(x[:3].reshape(3, 1))[0] @ T0[:3, :3]
        T[:3, 3] = T0[:3, 3] + x[3:]
        return T

    def resid(x: np.ndarray) -> np.ndarray:
        return (measured - _distorted_circle_centroids(pose(x), cam, pts)).ravel()

    sol = least_squares(resid, np.zeros(6), method="lm", x_scale=np.r_[np.full(3, 1e-3), np.full(3, 1e-4)])
    return pose(sol.x), sol.fun.reshape(-1, 2)


def opencv_baseline_rms(image_points: np.ndarray, obj: np.ndarray, K: np.ndarray, dist: np.ndarray) -> float:
    """Plain ``cv2.solvePnP`` (ITERATIVE) on the given points: rms reprojection error, image pixels.

    The comparison figure for real photos (``cv2.findCirclesGrid`` centres + this).
    """
    ok, r, t = cv2.solvePnP(obj, image_points, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise RefusedView("bad_fit", "solvePnP failed")
    proj, _ = cv2.projectPoints(obj, r, t, K, dist)
    res = image_points.reshape(-1, 2) - proj.reshape(-1, 2)
    return math.sqrt(float(np.sum(res**2)) / len(res))
