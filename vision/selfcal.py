"""Self-calibration: intrinsics, distortion, hand–eye X and the target's true scale, jointly.

Eye-in-hand camera, target fixed in the robot base B during the calibration. Unknowns:

* K = (fx, fy, cx, cy) in px and OpenCV distortion (k1, k2, p1, p2, k3), of which the model
  chosen (``dist_model``) is estimated and the rest held at 0;
* X = T_E_C (camera in the end-effector frame), and Y = T_B_T (the target in B, a nuisance);
* s, the target's true size over its nominal size (a print at 100.05 % has s = 1.0005). A target
  scaled by s at distance d images like the nominal one at d / s, so images alone cannot tell s;
  the robot's motion is metric and can (`Strobl & Hirzinger 2006`, notes/error-budget.md).

Model of a measured centre in view i (metres inside):

    T_C_T_i = (T_B_E_i X)⁻¹ Y,  point P = s · p (nominal object point p, z_T = 0),
    x = centre of the image of P in normalised coordinates (for circles of radius s · ρ: the
        centre of the imaged ellipse, dual-conic formula as in `vision.pose.ellipse_centres`;
        for point features x = P_xy / P_z),
    u = K · distort(x)  (the OpenCV model, so ``image_points`` are the raw, distorted detections).

`calibrate_eye_in_hand` minimises Σ |u − measured|² over all views with
``scipy.optimize.least_squares`` (LM), started from ``cv2.calibrateCamera`` (nominal K as the
guess, ``CALIB_USE_INTRINSIC_GUESS``) and ``vision.handeye.calibrate_hand_eye`` on the poses it
gives. Views whose reprojection rms stands out are dropped with their reason and the fit is
repeated. The covariance of the parameters is ``σ² (JᵀJ)⁻¹`` with σ² the residual variance
(dof-corrected). A set that leaves the focal length or principal point unobservable is refused
(`DegenerateCalibration`); when the scale is not observable it is held at 1 and the result says
so (`JointCalibration.notes`).

Units: px for K and residuals; X and Y in metres; the ``sigma`` report in px, mm and deg.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vision.camera import CameraModel
from vision.exceptions import InputError, VisionError
from vision.handeye import calibrate_hand_eye, check_motion_diversity, consistency
from vision.rigid import invert_poses

DIST_MODELS: dict[str, tuple[int, ...]] = {
    "none": (),
    "k1": (0,),
    "k1k2": (0, 1),
    "k1k2p1p2": (0, 1, 2, 3),
    "k1k2p1p2k3": (0, 1, 2, 3, 4),
}
"""Distortion models: which of OpenCV's (k1, k2, p1, p2, k3) are estimated (the rest stay 0)."""

DEFAULT_DIST_MODEL = "k1k2p1p2"
"""Radial k1, k2 and tangential p1, p2; k3 stays 0. Measured on synthetic views (16 views,
0.25–0.42 m, true focal 1 % off, principal point (+6, −5) px, k1 0.05, k2 0.01; 15 draws, p95):

* true p1 = −p2 = 5e-4 (a decentred lens, the realistic profile's level), 0.02 px noise: k1k2
  leaves a principal-point error of 0.64 px (the decentring looks like a shifted centre),
  k1k2p1p2 0.32 px; the camera-frame position error of a held-out 0.30 m view 0.55 → 0.27 mm;
* no tangential distortion: k1k2 0.12 px, k1k2p1p2 0.32 px (0.10 → 0.27 mm);
* at 0.05 px noise, k1 0.05 only: focal error p95 none 0.235 %, k1 0.045 %, k1k2 0.050 %,
  k1k2p1p2 0.050 %, k1k2p1p2k3 0.062 % (k3 only adds variance over a small target).

k1k2p1p2 is the one that keeps the principal point within 0.5 px either way."""


class DegenerateCalibration(VisionError):
    """A view set that leaves what was asked unobservable (names the parameter and its σ)."""


@dataclass(frozen=True)
class TargetView:
    """One calibration view.

    Attributes:
        name: view id (image file name or index).
        image_points: (n, 2) px, detected centres/corners as imaged (distorted).
        object_points: (n, 3) m, the same points in the target frame T, NOMINAL geometry, z_T = 0.
        T_B_E: (4, 4) m, the flange/tool pose the controller reports.
        radii: (n,) m nominal circle radii when the points are centres of circles (the model then
            predicts the centres of the imaged ellipses); None for point features (corners).
    """

    name: str
    image_points: np.ndarray
    object_points: np.ndarray
    T_B_E: np.ndarray
    radii: np.ndarray | None = None


@dataclass(frozen=True)
class JointCalibration:
    """Result of `calibrate_eye_in_hand`.

    Attributes:
        K: (3, 3) px; dist: (5,) OpenCV order k1 k2 p1 p2 k3.
        width, height: image size, px.
        T_E_C: (4, 4) m, the hand–eye X; T_B_T: (4, 4) m, the target in B (nuisance).
        target_scale: true / nominal target size (1.0 when not estimated).
        scale_estimated: whether ``target_scale`` was estimated.
        sigma: 1-σ of fx, fy, cx, cy (px), dist (5,), X_mm / X_deg (3,), T_B_T_mm / T_B_T_deg
            (3,), target_scale; 0 for what was held fixed.
        covariance: of the parameter vector (``parameter_names`` order; rotations in rad,
            translations in m).
        parameter_names: names of the estimated parameters.
        reprojection_rms_px: rms of the residual norms over the used views.
        per_view_rms_px: by view name.
        views_used: names; views_rejected: (name, reason).
        dist_model: the distortion model estimated.
        notes: what was held fixed and why, and which K was used.
        k_source: ``joint`` (K, dist from the joint fit with the chain) or ``calibrateCamera``
            (from the images alone, when the chain adds error; T_E_C then is the hand–eye start
            on those poses and the caller should choose X by prediction).
        image_sigma: ``fx_rel``, ``principal_px`` (calibrateCamera's 1-σ), ``residual_variance_ratio``
            (joint / images), ``images_rms_px``.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_E_C: np.ndarray
    T_B_T: np.ndarray
    target_scale: float
    scale_estimated: bool
    sigma: dict[str, list[float] | float]
    covariance: np.ndarray
    parameter_names: tuple[str, ...]
    reprojection_rms_px: float
    per_view_rms_px: dict[str, float]
    views_used: list[str]
    views_rejected: list[tuple[str, str]]
    dist_model: str = DEFAULT_DIST_MODEL
    notes: list[str] = field(default_factory=list)
    k_source: str = "joint"
    image_sigma: dict[str, float] = field(default_factory=dict)

    @property
    def camera(self) -> CameraModel:
        """The calibrated camera (intrinsics and distortion) as a `CameraModel`."""
        K = self.K
        return CameraModel(
            self.width,
            self.height,
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]),
            float(K[1, 2]),
            tuple(float(v) for v in self.dist),  # type: ignore[arg-type]
        )


# --------------------------------------------------------------------------------- the model


def _exp(rv: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(rv).as_matrix()


def _perturbed(T0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``T0`` turned by rotation vector ``p[:3]`` (left, parent frame), shifted by ``p[3:6]``."""
    T = T0.copy()
    T[:3, :3] = _exp(p[:3]) @ T0[:3, :3]
    T[:3, 3] = T0[:3, 3] + p[3:6]
    return T


def distort(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's distortion (k1, k2, p1, p2, k3) on (M, 2) normalised coordinates."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([xd, yd])


def normalised_centres(T_C_T: np.ndarray, ab: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(M, 2) normalised images of planar points ``ab`` (M, 2) m with poses ``T_C_T`` (M, 4, 4).

    Where ``radii`` (M,) > 0 the point is the centre of a circle and the result is the centre of
    its imaged ellipse: with H = [r1 r2 t] and h3 its third row, centre = (p_xy p_z − ρ² H₂ h3) /
    (p_z² − ρ² |h3_xy|²), p = H (a, b, 1) (the dual conic, `vision.pose.ellipse_centres`).
    """
    R, t = T_C_T[:, :3, :3], T_C_T[:, :3, 3]
    p = R[:, :, 0] * ab[:, :1] + R[:, :, 1] * ab[:, 1:2] + t  # (M, 3)
    h3 = R[:, 2, :2]  # (M, 2)
    q = R[:, :2, 0] * h3[:, :1] + R[:, :2, 1] * h3[:, 1:]  # (M, 2) = H[:2, :2] @ h3
    r2 = radii**2
    num = p[:, :2] * p[:, 2:3] - r2[:, None] * q
    den = p[:, 2] ** 2 - r2 * np.sum(h3 * h3, axis=1)
    return num / den[:, None]


@dataclass(frozen=True)
class _Problem:
    """The stacked views: per point its view index, nominal (a, b), radius and measurement."""

    names: tuple[str, ...]
    T_B_E: np.ndarray  # (N, 4, 4)
    view: np.ndarray  # (M,) int
    ab: np.ndarray  # (M, 2)
    radii: np.ndarray  # (M,)
    measured: np.ndarray  # (M, 2)

    def subset(self, keep: Sequence[int]) -> _Problem:
        keep = list(keep)
        remap = -np.ones(len(self.names), dtype=int)
        remap[keep] = np.arange(len(keep))
        sel = np.isin(self.view, keep)
        return _Problem(
            tuple(self.names[k] for k in keep),
            self.T_B_E[keep],
            remap[self.view[sel]],
            self.ab[sel],
            self.radii[sel],
            self.measured[sel],
        )

    def object_points(self, k: int) -> np.ndarray:
        sel = self.view == k
        return np.column_stack([self.ab[sel], np.zeros(int(sel.sum()))]).astype(np.float32)

    def image_points(self, k: int) -> np.ndarray:
        return self.measured[self.view == k].astype(np.float32)


def _problem(views: Sequence[TargetView]) -> _Problem:
    if len(views) == 0:
        raise InputError("calibrate_eye_in_hand: no views")
    names, poses, vi, ab, rad, meas = [], [], [], [], [], []
    for k, v in enumerate(views):
        img = np.asarray(v.image_points, dtype=float)
        obj = np.asarray(v.object_points, dtype=float)
        T = np.asarray(v.T_B_E, dtype=float)
        if img.ndim != 2 or img.shape[1] != 2 or obj.shape != (img.shape[0], 3):
            raise InputError(
                f"view {v.name}: image_points (n, 2) and object_points (n, 3) must match, "
                f"got {img.shape} and {obj.shape}"
            )
        if img.shape[0] < 4:  # a homography (calibrateCamera's start) and solvePnP need 4
            raise InputError(f"view {v.name}: {img.shape[0]} points, need >= 4")
        spread = np.linalg.svd(obj[:, :2] - obj[:, :2].mean(axis=0), compute_uv=False)
        if spread[1] <= 1e-6 * spread[0]:  # on one line: no homography, no pose
            raise InputError(f"view {v.name}: {img.shape[0]} points all on one line of the target")
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"view {v.name}: T_B_E must be a finite (4, 4) pose, got shape {T.shape}")
        if not (np.all(np.isfinite(img)) and np.all(np.isfinite(obj))):
            raise InputError(f"view {v.name}: non-finite points")
        if np.abs(obj[:, 2]).max() > 1e-9:
            raise InputError(f"view {v.name}: object_points must be planar (z_T = 0)")
        r = np.zeros(len(img)) if v.radii is None else np.asarray(v.radii, dtype=float).reshape(-1)
        if r.shape != (len(img),) or np.any(r < 0):
            raise InputError(f"view {v.name}: radii must be ({len(img)},) and >= 0")
        names.append(str(v.name))
        poses.append(T)
        vi.append(np.full(len(img), k))
        ab.append(obj[:, :2])
        rad.append(r)
        meas.append(img)
    if len(set(names)) != len(names):
        raise InputError("calibrate_eye_in_hand: view names must be unique")
    return _Problem(
        tuple(names), np.array(poses), np.concatenate(vi), np.vstack(ab), np.concatenate(rad), np.vstack(meas)
    )


@dataclass(frozen=True)
class _Layout:
    """Where each unknown sits in the parameter vector."""

    dist_idx: tuple[int, ...]
    scale: bool

    @property
    def names(self) -> tuple[str, ...]:
        d = ("k1", "k2", "p1", "p2", "k3")
        return (
            ("fx", "fy", "cx", "cy")
            + tuple(d[i] for i in self.dist_idx)
            + tuple(f"X_{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz"))
            + tuple(f"T_B_T_{c}" for c in ("rx", "ry", "rz", "tx", "ty", "tz"))
            + (("target_scale",) if self.scale else ())
        )

    def unpack(self, p: np.ndarray, X0: np.ndarray, Y0: np.ndarray):
        nd = len(self.dist_idx)
        dist = np.zeros(5)
        dist[list(self.dist_idx)] = p[4 : 4 + nd]
        X = _perturbed(X0, p[4 + nd : 10 + nd])
        Y = _perturbed(Y0, p[10 + nd : 16 + nd])
        s = float(p[16 + nd]) if self.scale else 1.0
        return p[:4], dist, X, Y, s


def _residuals(prob: _Problem, k4: np.ndarray, dist: np.ndarray, X: np.ndarray, Y: np.ndarray, s: float) -> np.ndarray:
    T_C_T = invert_poses(prob.T_B_E @ X) @ Y  # (N, 4, 4)
    xy = distort(normalised_centres(T_C_T[prob.view], s * prob.ab, s * prob.radii), dist)
    u = np.column_stack([k4[0] * xy[:, 0] + k4[2], k4[1] * xy[:, 1] + k4[3]])
    return (u - prob.measured).reshape(-1)


# --------------------------------------------------------------------------------- initialisation


def _initial_camera(
    prob: _Problem, K0: np.ndarray, dist0: np.ndarray, size: tuple[int, int], dist_idx: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """cv2.calibrateCamera from the nominal K (intrinsic guess); returns K, dist, T_C_T (N, 4, 4)
    and the per-view rms (N,) px of that fit."""
    K, dist, T, rms, _ = _images_camera(prob, K0, dist0, size, dist_idx)
    return K, dist, T, rms


def _images_camera(
    prob: _Problem, K0: np.ndarray, dist0: np.ndarray, size: tuple[int, int], dist_idx: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """`_initial_camera` plus OpenCV's own 1-σ of (fx, fy, cx, cy, k1, k2, p1, p2, k3) from the
    images alone (``calibrateCameraExtended``), or None when it had to fall back to the nominal K."""
    flags = cv2.CALIB_USE_INTRINSIC_GUESS
    if 2 not in dist_idx:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    for k, flag in ((0, cv2.CALIB_FIX_K1), (1, cv2.CALIB_FIX_K2), (4, cv2.CALIB_FIX_K3)):
        if k not in dist_idx:
            flags |= flag
    n = len(prob.names)
    obj = [prob.object_points(k) for k in range(n)]
    img = [prob.image_points(k) for k in range(n)]
    d0 = np.zeros(5)
    d0[list(dist_idx)] = np.asarray(dist0, dtype=float)[list(dist_idx)]
    std: np.ndarray | None = None
    try:
        _, K, dist, rvecs, tvecs, std_i, _, _ = cv2.calibrateCameraExtended(
            obj, img, size, K0.copy(), d0.copy(), flags=flags
        )
        K, dist = np.asarray(K, dtype=float), np.asarray(dist, dtype=float).reshape(-1)[:5]
        std = np.asarray(std_i, dtype=float).reshape(-1)[:9]
        ok = np.all(np.isfinite(K)) and abs(K[0, 0] / K0[0, 0] - 1.0) < 0.2 and abs(K[1, 1] / K0[1, 1] - 1.0) < 0.2
    except cv2.error:
        ok = False
    if not ok:  # a weak set can send calibrateCamera astray: start from the nominal camera instead
        K, dist, std = K0.copy(), d0, None
        rvecs, tvecs = [], []
        for o, i in zip(obj, img, strict=True):
            _, r, t = cv2.solvePnP(o, i, K, dist, flags=cv2.SOLVEPNP_IPPE)
            rvecs.append(r)
            tvecs.append(t)
    T = np.tile(np.eye(4), (n, 1, 1))
    rms = np.zeros(n)
    for k, (r, t) in enumerate(zip(rvecs, tvecs, strict=True)):
        T[k, :3, :3] = cv2.Rodrigues(np.asarray(r, dtype=float).reshape(3, 1))[0]
        T[k, :3, 3] = np.asarray(t, dtype=float).reshape(3)
        proj, _ = cv2.projectPoints(obj[k], r, t, K, dist)
        rms[k] = math.sqrt(float(np.mean(np.sum((proj.reshape(-1, 2) - img[k]) ** 2, axis=1))))
    return K, dist, T, rms, std


def _images_bundle(
    prob: _Problem, K: np.ndarray, dist: np.ndarray, T_C_T: np.ndarray, dist_idx: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """K, dist and one pose per view from the images alone (no robot chain), on the same
    imaged-centre model as the joint fit (ellipse centres for circles). Returns K, dist (5,), the
    per-view rms (N,) px and the 1-σ (9,) of fx, fy, cx, cy, k1, k2, p1, p2, k3 (0 where fixed)."""
    n, nd = len(prob.names), len(dist_idx)
    k0 = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])

    def unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = np.zeros(5)
        d[list(dist_idx)] = p[4 : 4 + nd]
        q = p[4 + nd :].reshape(n, 6)
        T = T_C_T.copy()
        T[:, :3, :3] = Rotation.from_rotvec(q[:, :3]).as_matrix() @ T_C_T[:, :3, :3]
        T[:, :3, 3] += q[:, 3:]
        return p[:4], d, T

    def fun(p: np.ndarray) -> np.ndarray:
        k4, d, T = unpack(p)
        xy = distort(normalised_centres(T[prob.view], prob.ab, prob.radii), d)
        u = np.column_stack([k4[0] * xy[:, 0] + k4[2], k4[1] * xy[:, 1] + k4[3]])
        return (u - prob.measured).reshape(-1)

    p0 = np.concatenate([k0, np.asarray(dist, dtype=float)[list(dist_idx)], np.zeros(6 * n)])
    # Dense LM: 4 + nd + 6 N unknowns of cheap residuals (a sparse trust region crawled here).
    sol = least_squares(fun, p0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    r = sol.fun
    cov = float(r @ r) / max(r.size - len(p0), 1) * _inverse_normal_matrix(J)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    k4, d, _ = unpack(sol.x)
    std = np.zeros(9)
    std[:4] = sd[:4]
    std[4 + np.array(dist_idx, dtype=int)] = sd[4 : 4 + nd]
    Kb = np.array([[k4[0], 0.0, k4[2]], [0.0, k4[1], k4[3]], [0.0, 0.0, 1.0]])
    return Kb, d, _per_view_rms(prob, r.reshape(-1, 2)), std


# --------------------------------------------------------------------------------- the solve


@dataclass(frozen=True)
class _Fit:
    p: np.ndarray
    cov: np.ndarray
    residuals: np.ndarray  # (M, 2)
    rms: float


def _solve(prob: _Problem, lay: _Layout, p0: np.ndarray, X0: np.ndarray, Y0: np.ndarray) -> _Fit:
    def fun(p: np.ndarray) -> np.ndarray:
        return _residuals(prob, *lay.unpack(p, X0, Y0))

    sol = least_squares(fun, p0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400 * len(p0))
    J = _jacobian(fun, sol.x)
    r = sol.fun
    dof = max(r.size - len(p0), 1)
    cov = float(r @ r) / dof * _inverse_normal_matrix(J)
    res = r.reshape(-1, 2)
    return _Fit(sol.x, cov, res, math.sqrt(float(np.mean(np.sum(res**2, axis=1)))))


def _inverse_normal_matrix(J: np.ndarray) -> np.ndarray:
    """(JᵀJ)⁻¹ by SVD of the column-normalised J; a direction the data do not fix (singular value
    below 1e-10 of the largest) gets a variance of 1e20 instead of a meaningless inverse."""
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    _, sv, Vt = np.linalg.svd(J / norms, full_matrices=False)
    inv_s2 = np.where(sv > 1e-10 * sv[0], 1.0 / np.maximum(sv, 1e-300) ** 2, 1e20)
    return (Vt.T * inv_s2) @ Vt / np.outer(norms, norms)


def _jacobian(fun, p: np.ndarray) -> np.ndarray:
    """Central differences with steps matched to each parameter's scale (px, rad/m, 1)."""
    steps = np.where(np.abs(p) > 1.0, 1e-6 * np.abs(p), 1e-7)
    cols = []
    for k, h in enumerate(steps):
        e = np.zeros_like(p)
        e[k] = h
        cols.append((fun(p + e) - fun(p - e)) / (2.0 * h))
    return np.column_stack(cols)


def _per_view_rms(prob: _Problem, res: np.ndarray) -> np.ndarray:
    n = len(prob.names)
    d2 = np.bincount(prob.view, weights=np.sum(res**2, axis=1), minlength=n)
    return np.sqrt(d2 / np.bincount(prob.view, minlength=n))


def calibrate_eye_in_hand(
    views: Sequence[TargetView],
    K0: np.ndarray,
    dist0: np.ndarray,
    image_size: tuple[int, int],
    *,
    estimate_scale: bool = True,
    dist_model: str = DEFAULT_DIST_MODEL,
    min_views: int = 6,
    outlier_factor: float = 4.0,
    outlier_floor_px: float = 0.15,
    max_focal_sigma_rel: float = 3e-3,
    max_principal_sigma_px: float = 2.0,
    max_scale_sigma: float = 2e-3,
    max_chain_variance_ratio: float = math.inf,
) -> JointCalibration:
    """Estimate K, distortion, X = T_E_C, T_B_T and the target scale from calibration views.

    Args:
        views: the views (`TargetView`), target fixed in B, camera on the flange.
        K0, dist0: the nominal (datasheet) camera: the start of the search, (3, 3) px and (5,).
        image_size: (width, height) px.
        estimate_scale: also estimate the target's true scale (held at 1 when the views do not
            determine it: see ``max_scale_sigma``).
        dist_model: a key of `DIST_MODELS`.
        min_views: fewer usable views are refused.
        outlier_factor, outlier_floor_px: a view whose rms exceeds ``max(factor × median,
            floor)`` is rejected (worst first, one at a time) and the fit repeated.
        max_focal_sigma_rel / max_principal_sigma_px: images whose ``cv2.calibrateCamera`` 1-σ of
            fx, fy (relative) or cx, cy (px) is larger are refused as degenerate (views too alike:
            square-on, one distance); the images' own σ, not the joint fit's, which the robot
            chain's error inflates.
        max_chain_variance_ratio: when the joint fit's residual variance exceeds the images' own
            (calibrateCamera, per-view poses) by more than this, the chain adds error the images
            do not have: K and dist are then the images' own (``k_source``), X the hand–eye on
            their poses. Default inf (always the joint fit, as the simulated station and the
            Monte-Carlo study use it); `trimule calibrate --dataset` passes 1.5 for real robots.
        max_scale_sigma: above this 1-σ the scale counts as not observable: it is held at 1.

    Raises:
        DegenerateCalibration: too few usable views, or focal length / principal point not
            observable from them.
        vision.exceptions.DegenerateMotion: the robot poses leave X unobservable.
        InputError: malformed views.
    """
    if dist_model not in DIST_MODELS:
        raise InputError(f"dist_model: expected one of {', '.join(DIST_MODELS)}, got {dist_model!r}")
    K0 = np.asarray(K0, dtype=float)
    if K0.shape != (3, 3):
        raise InputError(f"K0 must be (3, 3), got {K0.shape}")
    dist0 = np.asarray(dist0, dtype=float).reshape(-1)
    if dist0.shape != (5,):
        raise InputError(f"dist0 must have 5 coefficients, got {dist0.shape}")
    size = (int(image_size[0]), int(image_size[1]))
    full = _problem(views)
    check_motion_diversity(full.T_B_E)  # one-axis or translation-only sets leave X free whatever else
    dist_idx = DIST_MODELS[dist_model]
    rejected: list[tuple[str, str]] = []
    keep = list(range(len(full.names)))
    notes: list[str] = []
    scale = estimate_scale
    while True:
        if len(keep) < min_views:
            raise DegenerateCalibration(
                f"{len(keep)} usable views (need >= {min_views}); rejected: "
                + ("; ".join(f"{n}: {r}" for n, r in rejected) or "none")
            )
        prob = full.subset(keep)
        K, dist, T_C_T, rms0 = _initial_camera(prob, K0, dist0, size, dist_idx)
        # A view the plain camera calibration cannot fit (point-model rms, eccentricity and all)
        # would also spoil the hand–eye start: drop it first, by the same rule as below.
        worst = int(np.argmax(rms0))
        limit = max(outlier_factor * float(np.median(rms0)), 10 * outlier_floor_px)
        if rms0[worst] > limit and len(keep) > min_views:
            rejected.append(
                (prob.names[worst], f"initial fit rms {rms0[worst]:.3f} px > limit {limit:.3f} px (outlier view)")
            )
            keep.pop(worst)
            continue
        he = calibrate_hand_eye(
            prob.T_B_E, T_C_T, refine=True, leave_one_out=False, max_angle_mismatch_rad=math.radians(3.0)
        )
        X0 = he.X
        Y0 = consistency(X0, prob.T_B_E, T_C_T).T_B_T
        lay = _Layout(dist_idx, scale)
        p0 = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist[list(dist_idx)], np.zeros(12)])
        if scale:
            p0 = np.append(p0, 1.0)
        fit = _solve(prob, lay, p0, X0, Y0)
        if scale:
            s_sigma = math.sqrt(max(fit.cov[-1, -1], 0.0))
            if not s_sigma <= max_scale_sigma:
                notes.append(
                    f"target scale not observable from these views (1-σ {s_sigma:.2e} > {max_scale_sigma:.0e}): "
                    "held at 1; add views at several distances with larger robot translations"
                )
                scale = False
                continue
        rms_v = _per_view_rms(prob, fit.residuals)
        limit = max(outlier_factor * float(np.median(rms_v)), outlier_floor_px)
        worst = int(np.argmax(rms_v))
        if rms_v[worst] > limit and len(keep) > min_views:
            rejected.append(
                (prob.names[worst], f"reprojection rms {rms_v[worst]:.3f} px > limit {limit:.3f} px (outlier view)")
            )
            keep.pop(worst)
            continue
        break
    k4, dist, X, Y, s = lay.unpack(fit.p, X0, Y0)
    sd = np.sqrt(np.maximum(np.diag(fit.cov), 0.0))
    nd = len(dist_idx)
    # Observability from the images alone: cv2.calibrateCamera's own σ on the same points. The
    # joint fit's σ scales with the chain's residual, which on real robots (pose error ~0.1–1 mm,
    # ~2 px) is the robot's, not the images': it refused sets whose images fix fx to 0.06 %.
    K_img, dist_img, T_img, rms_img, std_img = _images_camera(prob, K0, dist0, size, dist_idx)
    if std_img is not None and np.any(prob.radii > 0):
        # Circle centres: calibrateCamera's point model is biased by the ellipse-centre offset;
        # the same images-only fit (K, dist, a pose per view) on the ellipse model instead.
        K_img, dist_img, rms_img, std_img = _images_bundle(prob, K_img, dist_img, T_img, dist_idx)
    n_pts = np.bincount(prob.view, minlength=len(prob.names))
    dof_img = max(2 * int(n_pts.sum()) - (4 + nd) - 6 * len(prob.names), 1)
    var_img = float(np.sum(n_pts * rms_img**2)) / dof_img
    var_joint = float(np.sum(fit.residuals**2)) / max(fit.residuals.size - len(fit.p), 1)
    ratio = var_joint / max(var_img, 1e-300)
    if std_img is not None:
        f_rel_img = max(std_img[0] / K_img[0, 0], std_img[1] / K_img[1, 1])
        pp_img = max(std_img[2], std_img[3])
    else:  # calibrateCamera went astray: only the joint fit's σ is there
        f_rel_img, pp_img = max(sd[0] / k4[0], sd[1] / k4[1]), max(sd[2], sd[3])
    if not f_rel_img <= max_focal_sigma_rel:
        raise DegenerateCalibration(
            f"focal length not observable from the images: cv2.calibrateCamera 1-σ {f_rel_img * 100:.3f} % "
            f"(limit {max_focal_sigma_rel * 100:.2f} %); add views tilted 20–40° in several directions and at "
            "several distances"
        )
    if not pp_img <= max_principal_sigma_px:
        raise DegenerateCalibration(
            f"principal point not observable from the images: cv2.calibrateCamera 1-σ {pp_img:.2f} px "
            f"(limit {max_principal_sigma_px} px); add views that put the target in different parts of the image, "
            "tilted both ways"
        )
    image_sigma = {
        "fx_rel": float(f_rel_img),
        "principal_px": float(pp_img),
        "residual_variance_ratio": ratio,
        "images_rms_px": math.sqrt(float(np.sum(n_pts * rms_img**2)) / int(n_pts.sum())),
    }
    k_source = "joint"
    if std_img is not None and ratio > max_chain_variance_ratio:
        # The chain adds error the images do not have: K from the images, where it is determined.
        k_source = "calibrateCamera"
        k4 = np.array([K_img[0, 0], K_img[1, 1], K_img[0, 2], K_img[1, 2]])
        dist = np.zeros(5)
        dist[list(dist_idx)] = dist_img[list(dist_idx)]
        sd = sd.copy()
        sd[:4] = std_img[:4]
        sd[4 : 4 + nd] = std_img[4:9][list(dist_idx)]
        notes.append(
            f"K from cv2.calibrateCamera on the images alone: the robot chain adds error (joint residual variance "
            f"{ratio:.1f}x the images' own, limit {max_chain_variance_ratio:g}x); fx 1-σ {f_rel_img * 100:.3f} %"
        )
    else:
        notes.append(
            f"K from the joint fit with the robot chain (its residual variance {ratio:.2f}x the images' own); "
            f"cv2.calibrateCamera fx 1-σ {f_rel_img * 100:.3f} %"
        )
    dist_sd = np.zeros(5)
    dist_sd[list(dist_idx)] = sd[4 : 4 + nd]
    o = 4 + nd
    sigma: dict[str, list[float] | float] = {
        "fx": float(sd[0]),
        "fy": float(sd[1]),
        "cx": float(sd[2]),
        "cy": float(sd[3]),
        "dist": dist_sd.tolist(),
        "X_deg": np.degrees(sd[o : o + 3]).tolist(),
        "X_mm": (sd[o + 3 : o + 6] * 1e3).tolist(),
        "T_B_T_deg": np.degrees(sd[o + 6 : o + 9]).tolist(),
        "T_B_T_mm": (sd[o + 9 : o + 12] * 1e3).tolist(),
        "target_scale": float(sd[-1]) if scale else 0.0,
    }
    if not estimate_scale:
        notes.append("target scale not estimated (held at 1 by request)")
    Kc = np.array([[k4[0], 0.0, k4[2]], [0.0, k4[1], k4[3]], [0.0, 0.0, 1.0]])
    rms_v = _per_view_rms(prob, fit.residuals) if k_source == "joint" else rms_img
    return JointCalibration(
        K=Kc,
        dist=dist,
        width=size[0],
        height=size[1],
        T_E_C=X,
        T_B_T=Y,
        target_scale=s,
        scale_estimated=scale,
        sigma=sigma,
        covariance=fit.cov,
        parameter_names=lay.names,
        reprojection_rms_px=fit.rms if k_source == "joint" else image_sigma["images_rms_px"],
        per_view_rms_px={n: float(r) for n, r in zip(prob.names, rms_v, strict=True)},
        views_used=list(prob.names),
        views_rejected=rejected,
        dist_model=dist_model,
        notes=notes,
        k_source=k_source,
        image_sigma=image_sigma,
    )
