"""Marker pose from one detection: PnP on circle centres, or the paper's pinhole + depth method.

Frames: ``T_C_T`` is the pose of the marker frame T in the camera frame C (OpenCV camera,
`vision.camera`; marker frame, `vision.marker`). Metres and radians.

(b) PnP, the default (`solve_pnp`):

1. ``solvePnPGeneric(SOLVEPNP_IPPE)`` gives both planar solutions. Square-on, OpenCV's IPPE can
   return NaN rotation vectors (notes: rosys PR #479); non-finite solutions are dropped and
   ``SOLVEPNP_SQPNP`` seeds the refinement instead.
2. Each solution is refined with ``solvePnPRefineLM`` on the raw centres.
3. Perspective eccentricity: the detector measures the centre of the *imaged ellipse*, which is
   not the image of the circle centre. The pose is refined by Gauss–Newton on the exact model
   ``|measured − ellipse_centre(pose)|`` (dual-conic projection, `ellipse_centres`), started
   from the LM pose: the correction is iterated from the estimated pose until it stops moving
   (2–3 steps). Measured on synthetic renders: 0.3 m, 40° tilt, position error 0.10 mm →
   0.001 mm and rotation 0.034° → 0.0004° (tests).
4. The second planar solution is refined the same way when its fit is anywhere near; a small
   ratio of the two reprojection errors with a visibly different pose means ``ambiguous``.
5. Covariance of (δθ, δt) — a rotation perturbation ``R = exp([δθ]×) R_C_T`` and a translation
   offset, both in C — from the reprojection Jacobian: ``σ² (JᵀJ)⁻¹`` with σ the a-priori pixel
   sigma if given, else the residual rms (dof-corrected).

(a) The paper's method, eq. 3–7 (`pose_from_depth`): pixel → angular position (eq. 4), depth,
3D points in C (eq. 5), plate normal by a cross product (eq. 7). Eq. 5 as printed,
``Z_C = (Z_far − Z_near)·ε``, drops ``Z_near`` and treats the depth buffer as linear; MuJoCo
returns metric z-depth, so ``Z_C`` is that depth directly. Eq. 4 with pixel indices u from 0 is
``tan β_x = (2(u + 0.5)/r_x − 1)·tan(α/2) = (u − c_x)/f`` for the paper's centred principal
point: the +0.5 puts pixel centres where the intrinsics have them. Depth is read at the
sub-pixel centre by bilinear interpolation of 1/z, which is exact on a plane (inverse depth is
affine in pixel coordinates there). A full pose is then the best rigid fit of the layout to the
3D points (`vision.compensation.fit_rigid`). It does not correct eccentricity (the paper does
not), so it keeps a 0.1 mm-class bias that PnP removes (tests).

Then eq. 6 of the paper with DESIGN.md's names: ``T_B_T = T_B_E @ X @ T_C_T`` (`marker_in_base`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, Protocol

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vision.camera import DEPTH_RANGE, CameraModel
from vision.compensation import fit_rigid
from vision.detect import Detection, DetectorConfig, detect_marker, identify, to_grey
from vision.exceptions import InputError, RefusedView
from vision.marker import DEFAULT_LAYOUT, MarkerLayout


class PlanarPoints(Protocol):
    """A planar target's points in its frame T (z_T = 0): `vision.marker.MarkerLayout`, or
    `vision.targets.pose.PointSet` for the OpenCV boards and any subset of their points.

    Attributes:
        count: n.
        centres: (n, 2) x_T, y_T in metres.
        radii: (n,) circle radii in metres; 0 for corners, which are then plain pinhole points.
        points_3d: (n, 3) the centres with z_T = 0.
    """

    @property
    def count(self) -> int: ...

    @property
    def centres(self) -> np.ndarray: ...

    @property
    def radii(self) -> np.ndarray: ...

    @property
    def points_3d(self) -> np.ndarray: ...


def _check_pose(T: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(T, dtype=float)
    if a.shape != (4, 4):
        raise InputError(f"{name} must be (4, 4), got {a.shape}")
    return a


def pose_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix from a 3x3 rotation and a 3-vector."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def _rt_to_T(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    return pose_matrix(cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))[0], tvec)


def project_centres(T_C_T: np.ndarray, K: np.ndarray, layout: PlanarPoints) -> np.ndarray:
    """(N, 2) ideal-pinhole images of the circle *centres* (not the ellipse centres)."""
    return _ellipse_centres_many(np.asarray(T_C_T, dtype=float)[None], K, layout, 0.0)[0]


def ellipse_centres(T_C_T: np.ndarray, K: np.ndarray, layout: PlanarPoints) -> np.ndarray:
    """(N, 2) exact centres of the ellipses that the layout's circles image to (ideal pinhole).

    With H = K [r1 r2 t] the plane-to-image homography, a circle (centre m = (a, b, 1), radius
    ρ) has the dual conic Q* = m mᵀ − ρ² diag(1, 1, 0); the image dual conic is H Q* Hᵀ and
    the ellipse centre is its last column, normalised. Written out (p = H m, h3 = 3rd row of H):
    centre = (p_xy p_z − ρ² H[:2, :2] h3[:2]) / (p_z² − ρ² |h3[:2]|²).
    """
    return _ellipse_centres_many(np.asarray(T_C_T, dtype=float)[None], K, layout, 1.0)[0]


def _ellipse_centres_many(Ts: np.ndarray, K: np.ndarray, layout: PlanarPoints, radius_scale: float) -> np.ndarray:
    # (P, 4, 4) poses → (P, N, 2); radius_scale 0 gives the projected circle centres. Plain
    # batched matmuls: this runs ~10 times per frame inside Gauss–Newton.
    M = K @ Ts[:, :3]  # (P, 3, 4); with z_T = 0 its columns 0, 1, 3 are the plane → image homography
    p = M @ _plane_points_h(layout)  # (P, 3, N)
    h3 = M[:, 2, :2]  # (P, 2)
    q = M[:, :2, 0] * h3[:, :1] + M[:, :2, 1] * h3[:, 1:]  # (P, 2) = H[:2, :2] @ h3
    r2 = (radius_scale * layout.radii) ** 2  # (N,)
    num = p[:, :2, :] * p[:, 2:3, :] - r2 * q[:, :, None]
    den = p[:, 2, :] ** 2 - r2 * np.sum(h3 * h3, axis=1)[:, None]
    return (num / den[:, None, :]).transpose(0, 2, 1)


@lru_cache(maxsize=32)
def _plane_points_h(layout: PlanarPoints) -> np.ndarray:
    """(4, N) circle centres (x_T, y_T, 0, 1), read-only."""
    a = np.vstack([layout.centres.T, np.zeros(layout.count), np.ones(layout.count)])
    a.setflags(write=False)
    return a


_STEP = 1e-6
_DROT = np.array([Rotation.from_rotvec(s * _STEP * e).as_matrix() for e in np.eye(3) for s in (1.0, -1.0)])
_DT = np.array([s * _STEP * e for e in np.eye(3) for s in (1.0, -1.0)])  # (6, 3) translation steps


def _model_and_jacobian(
    T: np.ndarray, K: np.ndarray, layout: PlanarPoints, radius_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Model centres (2N,) at T and their Jacobian (2N, 6) w.r.t. (δθ, δt) in C.

    Perturbation: ``R = exp([δθ]×) R_C_T``, ``t = t_C_T + δt``. Central differences, batched over
    the 12 perturbed poses: the model is smooth and cheap, and this keeps the exp map exact.
    """
    Ts = np.repeat(T[None], 13, axis=0)
    Ts[1:7, :3, :3] = _DROT @ T[:3, :3]
    Ts[7:, :3, 3] += _DT
    c = _ellipse_centres_many(Ts, K, layout, radius_scale).reshape(13, -1)
    return c[0], ((c[1::2] - c[2::2]) / (2 * _STEP)).T


def _apply_delta(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, :3] = cv2.Rodrigues(d[:3].reshape(3, 1))[0] @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + d[3:]
    return out


def _gauss_newton(
    T: np.ndarray,
    img: np.ndarray,
    K: np.ndarray,
    layout: PlanarPoints,
    radius_scale: float,
    max_iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimise |img − model(T)| from a close start; returns T, residuals (N, 2), Jacobian.

    The Jacobian returned is the one of the last step; at convergence it differs from the one
    at the final T only to second order, which the covariance does not resolve.
    """
    obs = img.reshape(-1)
    J = None
    last = math.inf
    for _ in range(max(1, max_iterations)):
        f, J = _model_and_jacobian(T, K, layout, radius_scale)
        d = np.linalg.solve(J.T @ J, J.T @ (obs - f))
        T = _apply_delta(T, d)
        step = float(abs(d).max())
        # Done below 1 nm / 1 nrad (far below any measurable effect), or once convergence is
        # visibly quadratic (a step < 1 µm and 100x smaller than the last): the next step would
        # be ~step²/last, below 1e-10.
        if step < 1e-9 or (step < 1e-6 and step < 1e-2 * last):
            break
        last = step
    res = img - _ellipse_centres_many(T[None], K, layout, radius_scale)[0]
    return T, res, J


@dataclass(frozen=True)
class PoseEstimate:
    """One marker pose estimate.

    Attributes:
        T_C_T: pose of the marker in the camera (4x4, metres).
        method: ``"pnp"``, ``"depth"`` (paper eq. 3–7) or ``"stock"``.
        residuals_px: (N, 2) measured − modelled centre per circle (ideal pixels).
        rms_px: rms of ``residuals_px`` (per point, 2D).
        covariance: 6x6 covariance of (δθ [rad], δt [m]), both in C; None for "stock".
        tilt_rad: angle between the line of sight to the marker origin and the plate normal.
        ambiguity_ratio: rms of the second planar solution / rms of the chosen one (inf when
            IPPE returned only one finite solution).
        T_C_T_alt: the second planar solution, or None.
        eccentricity_px: (N, 2) ellipse-centre minus circle-centre offsets that were removed.
        normal_C: unit plate normal +z_T in C (for "depth": the eq. 7 cross product).
        points_C: (N, 3) measured 3D circle centres in C ("depth" only), else None.
    """

    T_C_T: np.ndarray
    method: str
    residuals_px: np.ndarray
    rms_px: float
    covariance: np.ndarray | None
    tilt_rad: float
    ambiguity_ratio: float
    T_C_T_alt: np.ndarray | None
    eccentricity_px: np.ndarray
    normal_C: np.ndarray
    points_C: np.ndarray | None = None

    @property
    def std_translation_m(self) -> np.ndarray:
        """1-sigma translation uncertainty along x, y, z of C (metres)."""
        if self.covariance is None:
            return np.full(3, np.nan)
        return np.sqrt(np.diag(self.covariance)[3:])

    @property
    def std_rotation_rad(self) -> np.ndarray:
        """1-sigma rotation uncertainty about x, y, z of C (radians)."""
        if self.covariance is None:
            return np.full(3, np.nan)
        return np.sqrt(np.diag(self.covariance)[:3])


def _single_solution(
    T: np.ndarray, method: str, residuals_px: np.ndarray, *, normal_C: np.ndarray, points_C: np.ndarray | None = None
) -> PoseEstimate:
    """A `PoseEstimate` of a method with one solution, no covariance and no eccentricity model."""
    return PoseEstimate(
        T_C_T=T,
        method=method,
        residuals_px=residuals_px,
        rms_px=_rms(residuals_px),
        covariance=None,
        tilt_rad=_tilt(T),
        ambiguity_ratio=math.inf,
        T_C_T_alt=None,
        eccentricity_px=np.zeros_like(residuals_px),
        normal_C=normal_C,
        points_C=points_C,
    )


def _rms(res: np.ndarray) -> float:
    r = res.reshape(-1)
    return math.sqrt(float(r @ r) / len(res))


def _tilt(T_C_T: np.ndarray) -> float:
    # Angle between the line of sight to the origin and the plate normal: atan2(|s × n|, |s · n|).
    s0, s1, s2 = T_C_T[:3, 3].tolist()
    n0, n1, n2 = T_C_T[:3, 2].tolist()
    cross = math.sqrt((s1 * n2 - s2 * n1) ** 2 + (s2 * n0 - s0 * n2) ** 2 + (s0 * n1 - s1 * n0) ** 2)
    return math.atan2(cross, abs(s0 * n0 + s1 * n1 + s2 * n2))


def solve_pnp(
    points_px: np.ndarray,
    camera: CameraModel,
    layout: PlanarPoints = DEFAULT_LAYOUT,
    *,
    correct_eccentricity: bool = True,
    max_iterations: int = 5,
    pixel_sigma: float | None = None,
) -> PoseEstimate:
    """Planar PnP on measured ellipse centres (ideal pixels), with eccentricity correction.

    Args:
        points_px: (N, 2) measured centres in *ideal* (undistorted) pixels, ordered by id.
        camera: the camera (only K is used: the points are already undistorted).
        layout: the marker layout, or any planar set of circles / points (`PlanarPoints`: radii 0
            for corners, `vision.targets.pose.PointSet`).
        correct_eccentricity: remove the perspective offset of ellipse centres (iterated).
        max_iterations: cap on correction iterations (it converges in 2–3).
        pixel_sigma: a-priori centre sigma in pixels for the covariance; None → from residuals.

    Returns:
        The estimate. Ambiguity and tilt are reported, not judged: see `check_pose`.
    """
    img = np.asarray(points_px, dtype=float)
    if img.shape != (layout.count, 2):
        raise InputError(f"points_px must be ({layout.count}, 2), got {img.shape}")
    K = camera.K
    obj = layout.points_3d
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
    seeds = [
        (r.reshape(3), t.reshape(3))
        for r, t in zip(rvecs, tvecs, strict=True)
        if np.all(np.isfinite(r)) and np.all(np.isfinite(t)) and t.reshape(3)[2] > 0
    ]
    if not seeds:  # NaN guard: IPPE square-on
        ok, r, t = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok or not np.all(np.isfinite(r)):
            raise RefusedView("bad_fit", "no finite PnP solution")
        seeds = [(r.reshape(3), t.reshape(3))]

    def refine(r: np.ndarray, t: np.ndarray) -> np.ndarray:
        r2, t2 = cv2.solvePnPRefineLM(obj, img, K, None, r.reshape(3, 1).copy(), t.reshape(3, 1).copy())
        return _rt_to_T(r2.reshape(3), t2.reshape(3))

    # Both planar solutions are kept. Rank them by their raw fit; LM-refine the better one, and
    # the other only when it is anywhere near (a clearly worse twin only needs its score).
    proj = _ellipse_centres_many(np.array([_rt_to_T(r, t) for r, t in seeds]), K, layout, 0.0)
    raw = sorted(((_rms(img - p), r, t) for p, (r, t) in zip(proj, seeds, strict=True)), key=lambda s: s[0])
    sols = [(raw[0][0], refine(raw[0][1], raw[0][2]))]
    if len(raw) > 1:
        twin = _rt_to_T(raw[1][1], raw[1][2])
        near = raw[1][0] <= 20 * max(raw[0][0], 1e-3)
        sols.append((raw[1][0], refine(raw[1][1], raw[1][2]) if near else twin))
        sols.sort(key=lambda s: s[0])
    scale = 1.0 if correct_eccentricity else 0.0
    # Eccentricity: Gauss-Newton on the exact ellipse-centre model (the offsets change with the
    # pose only to second order, so 2–3 steps from the LM pose converge).
    T, res, J = _gauss_newton(sols[0][1], img, K, layout, scale, max_iterations)
    rms = _rms(res)
    ratio, T_alt = math.inf, None
    # The other planar solution: only worth refining when its raw fit is anywhere near.
    if len(sols) > 1 and sols[1][0] > 20 * max(sols[0][0], 1e-3):
        T_alt = sols[1][1]
        alt_model = _ellipse_centres_many(T_alt[None], K, layout, scale)[0]
        ratio = _rms(img - alt_model) / max(rms, 1e-12)
    elif len(sols) > 1:
        T_alt, res_alt, _ = _gauss_newton(sols[1][1], img, K, layout, scale, min(max_iterations, 3))
        ratio = _rms(res_alt) / max(rms, 1e-12)
        if ratio < 1.0:  # the other planar solution explains the ellipses better
            T, T_alt, res = T_alt, T, res_alt
            rms, ratio = _rms(res), 1.0 / ratio
            J = _model_and_jacobian(T, K, layout, scale)[1]
    # Offsets removed: ellipse centres (the model at T is img − res when it includes them).
    model = img - res if correct_eccentricity else ellipse_centres(T, K, layout)
    ecc = model - project_centres(T, K, layout)
    dof = 2 * layout.count - 6
    sigma = pixel_sigma if pixel_sigma is not None else max(math.sqrt(float(np.sum(res**2)) / dof), 1e-4)
    cov = sigma**2 * np.linalg.inv(J.T @ J)
    return PoseEstimate(
        T_C_T=T,
        method="pnp",
        residuals_px=res,
        rms_px=rms,
        covariance=cov,
        tilt_rad=_tilt(T),
        ambiguity_ratio=ratio,
        T_C_T_alt=T_alt,
        eccentricity_px=ecc,
        normal_C=T[:3, 2].copy(),
    )


def _sample_inverse_depth(depth: np.ndarray, px: np.ndarray) -> np.ndarray:
    # Bilinear interpolation of 1/z (affine on a plane → exact there).
    h, w = depth.shape
    u, v = px[:, 0], px[:, 1]
    u0 = np.floor(u).astype(int)
    v0 = np.floor(v).astype(int)
    if np.any(u0 < 0) or np.any(v0 < 0) or np.any(u0 + 1 >= w) or np.any(v0 + 1 >= h):
        raise RefusedView("no_depth", "a circle centre lies outside the depth map")
    fu, fv = u - u0, v - v0
    inv = 1.0 / depth.astype(float)
    z_inv = (
        inv[v0, u0] * (1 - fu) * (1 - fv)
        + inv[v0, u0 + 1] * fu * (1 - fv)
        + inv[v0 + 1, u0] * (1 - fu) * fv
        + inv[v0 + 1, u0 + 1] * fu * fv
    )
    return 1.0 / z_inv


def pose_from_depth(
    points_px: np.ndarray,
    depth: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    *,
    depth_px: np.ndarray | None = None,
    depth_range: tuple[float, float] = DEPTH_RANGE,
) -> PoseEstimate:
    """The paper's method (eq. 3–7) on measured centres and a metric z-depth map.

    Args:
        points_px: (N, 2) measured centres in ideal (undistorted) pixels, ordered by id; they
            give the angular positions of eq. 4.
        depth: (H, W) metric z-depth in metres (MuJoCo's depth render).
        camera: the camera; fovy and image size give eq. 3–4.
        layout: the marker layout.
        depth_px: where to read ``depth`` for each centre, default ``points_px``. Pass the
            centres as imaged when the depth map is distorted like the image (the station does
            that when its sensor model distorts).
        depth_range: (near, far) in metres; depths at or beyond them are refused.
    """
    px = np.asarray(points_px, dtype=float)
    if px.shape != (layout.count, 2):
        raise InputError(f"points_px must be ({layout.count}, 2), got {px.shape}")
    at = px if depth_px is None else np.asarray(depth_px, dtype=float)
    if at.shape != px.shape:
        raise InputError(f"depth_px must be {px.shape}, got {at.shape}")
    dep = np.asarray(depth)
    if dep.shape != (camera.height, camera.width):
        raise InputError(f"depth must be {(camera.height, camera.width)}, got {dep.shape}")
    z = _sample_inverse_depth(dep, at)
    near, far = depth_range
    if not np.all((z > near) & (z < far - 1e-6)):
        raise RefusedView("no_depth", f"depth at a circle centre outside ({near}, {far}) m")
    # Eq. 3–4: alpha = 2 atan((d/2)/F), tan(beta_x) = (2 (u + 0.5)/r_x − 1) tan(alpha/2). With
    # the principal point at the image centre (W/2 − 0.5) that is exactly (u − c_x)/f_x, the
    # form used here so that any principal point works.
    tan_bx = (px[:, 0] - camera.cx) / camera.fx
    tan_by = (px[:, 1] - camera.cy) / camera.fy
    pts = np.column_stack([z * tan_bx, z * tan_by, z])  # eq. 5 with metric depth Z_C = z
    fit = fit_rigid(layout.points_3d, pts)
    T = fit.M
    c = list(layout.corner_ids)
    tau1 = pts[c[1]] - pts[c[0]]  # along +x_T
    tau2 = pts[c[3]] - pts[c[0]]  # along +y_T
    n = np.cross(tau1, tau2)  # eq. 7: +z_T (into the plate)
    n /= np.linalg.norm(n)
    res = camera.K @ (T[:3, :3] @ layout.points_3d.T + T[:3, 3:4])
    res_px = px - (res[:2] / res[2]).T
    return _single_solution(T, "depth", res_px, normal_C=n, points_C=pts)


@dataclass(frozen=True)
class PoseLimits:
    """Acceptance limits on a pose estimate.

    Attributes:
        max_tilt_rad: grazing limit between line of sight and plate normal.
        max_rms_px: rms reprojection limit (after eccentricity correction).
        max_residual_px: per-circle residual limit (a displaced centre = occlusion/defect).
        min_ambiguity_ratio: second planar solution must be at least this much worse ...
        ambiguity_rotation_rad: ... unless both solutions are closer than this (square-on).
        max_std_rotation_rad / max_std_translation_m: 1-sigma limits from the covariance;
            a weakly determined pose (far, square-on, noisy centres) is ``ambiguous`` even
            when IPPE's two solutions have merged.
    """

    max_tilt_rad: float = math.radians(65.0)
    max_rms_px: float = 0.25
    max_residual_px: float = 0.6
    min_ambiguity_ratio: float = 3.0
    ambiguity_rotation_rad: float = math.radians(0.5)
    max_std_rotation_rad: float = math.radians(0.05)
    max_std_translation_m: float = 0.1e-3


def _check_tilt(est: PoseEstimate, lim: PoseLimits) -> None:
    if est.tilt_rad > lim.max_tilt_rad:
        raise RefusedView(
            "too_oblique",
            f"view is {math.degrees(est.tilt_rad):.1f}° off the plate normal "
            f"(limit {math.degrees(lim.max_tilt_rad):.0f}°)",
        )


def check_pose(est: PoseEstimate, limits: PoseLimits | None = None) -> None:
    """Refuse an estimate that is too oblique, fits badly or is ambiguous (raises RefusedView)."""
    lim = limits or PoseLimits()
    _check_tilt(est, lim)
    dist = np.linalg.norm(est.residuals_px, axis=1)
    worst = float(dist.max())
    k = int(np.argmax(dist))
    if worst > lim.max_residual_px:
        others = np.sqrt(np.mean(np.delete(dist, k) ** 2))
        if others <= lim.max_rms_px:  # one displaced circle among good ones: partly covered
            raise RefusedView(
                "occluded",
                f"circle {k} is {worst:.2f} px off the fit of the others (limit "
                f"{lim.max_residual_px} px): partly covered or damaged?",
            )
    if est.rms_px > lim.max_rms_px or worst > lim.max_residual_px:
        raise RefusedView(
            "bad_fit",
            f"reprojection rms {est.rms_px:.3f} px, circle {k} off by {worst:.3f} px "
            f"(limits {lim.max_rms_px}/{lim.max_residual_px} px)",
        )
    if est.T_C_T_alt is not None and est.ambiguity_ratio < lim.min_ambiguity_ratio:
        d = Rotation.from_matrix(est.T_C_T[:3, :3].T @ est.T_C_T_alt[:3, :3]).magnitude()
        if d > lim.ambiguity_rotation_rad:
            raise RefusedView(
                "ambiguous",
                f"the two planar solutions fit {est.ambiguity_ratio:.2f}x apart and differ by "
                f"{math.degrees(d):.1f}°; tilt the camera 20–40° to the plate",
            )
    if est.covariance is not None:
        sr, st = float(est.std_rotation_rad.max()), float(est.std_translation_m.max())
        if sr > lim.max_std_rotation_rad or st > lim.max_std_translation_m:
            raise RefusedView(
                "ambiguous",
                f"pose uncertainty {math.degrees(sr):.3f}° / {st * 1e3:.3f} mm (1 sigma) exceeds "
                f"{math.degrees(lim.max_std_rotation_rad):.3f}° / "
                f"{lim.max_std_translation_m * 1e3:.3f} mm; move closer or tilt 20–40°",
            )


@dataclass(frozen=True)
class Measurement:
    """A detection with its accepted pose."""

    detection: Detection
    pose: PoseEstimate

    def report(self) -> dict[str, object]:
        """Quality report for the UI and logs (px, mm, deg): detection figures, residuals, tilt,
        uncertainty and the planar-twin ratio."""
        res = np.linalg.norm(self.pose.residuals_px, axis=1)
        p = self.pose
        return {
            **self.detection.quality.as_dict(),
            "method": p.method,
            "residual_rms_px": p.rms_px,
            "residual_max_px": float(res.max()),
            "residuals_px": res.tolist(),
            "tilt_deg": math.degrees(p.tilt_rad),
            "distance_mm": float(np.linalg.norm(p.T_C_T[:3, 3])) * 1e3,
            "std_translation_mm": (p.std_translation_m * 1e3).tolist(),
            "std_rotation_deg": np.degrees(p.std_rotation_rad).tolist(),
            "ambiguity_ratio": p.ambiguity_ratio,
            "eccentricity_max_px": float(np.max(np.linalg.norm(p.eccentricity_px, axis=1))),
        }


def measure_marker(
    image: np.ndarray,
    camera: CameraModel,
    *,
    depth: np.ndarray | None = None,
    method: Literal["pnp", "depth"] = "pnp",
    layout: MarkerLayout = DEFAULT_LAYOUT,
    detector: DetectorConfig | None = None,
    limits: PoseLimits | None = None,
    correct_eccentricity: bool = True,
    pixel_sigma: float | None = None,
    expected_px: tuple[float, float] | None = None,
) -> Measurement:
    """Detect, estimate and check: the one call for an image (raises `RefusedView`).

    Args:
        image: uint8 grey or RGB image of ``camera``.
        camera: camera model (with the distortion the image has).
        depth: metric z-depth map, required for ``method="depth"``.
        method: ``"pnp"`` (default, accurate) or ``"depth"`` (the paper's eq. 3–7).
        layout, detector, limits: marker layout and acceptance limits.
        correct_eccentricity: PnP only.
        pixel_sigma: PnP only, a-priori centre sigma for the covariance.
        expected_px: (u, v) pixel near which the wanted marker is expected when several whole
            markers are in view (`detect_marker`); default the image centre.
    """
    det = detect_marker(image, camera, layout, detector, expected_px=expected_px)
    if method == "pnp":
        est = solve_pnp(
            det.centres_ideal_px,
            camera,
            layout,
            correct_eccentricity=correct_eccentricity,
            pixel_sigma=pixel_sigma,
        )
        check_pose(est, limits)
    elif method == "depth":
        if depth is None:
            raise InputError("measure_marker(method='depth') needs depth")
        est = pose_from_depth(det.centres_ideal_px, depth, camera, layout, depth_px=det.centres_px)
        # Only the tilt limit applies: the residuals of this method are dominated by its own
        # uncorrected eccentricity, and it has no covariance or planar twin.
        _check_tilt(est, limits or PoseLimits())
    else:
        raise InputError(f"method must be 'pnp' or 'depth', got {method!r}")
    return Measurement(det, est)


def marker_in_base(T_B_E: np.ndarray, X: np.ndarray, T_C_T: np.ndarray) -> np.ndarray:
    """Paper eq. 6 with DESIGN.md's names: ``T_B_T = T_B_E @ X @ T_C_T`` (X = T_E_C)."""
    return _check_pose(T_B_E, "T_B_E") @ _check_pose(X, "X") @ _check_pose(T_C_T, "T_C_T")


@dataclass(frozen=True)
class FusedPose:
    """Target pose fused over several views.

    Attributes:
        T_B_T: pose of the target in B (4x4, metres).
        covariance: 6x6 covariance of (δθ, δt) in B (rad, m): ``T_B_T = (exp([δθ]×) R, t + δt)``.
        rms_px: (views,) per-view rms reprojection residual (ideal pixels; the ellipse-centre
            model for circles, the pinhole for corners).
    """

    T_B_T: np.ndarray
    covariance: np.ndarray
    rms_px: np.ndarray
    outliers: tuple[int, ...] = ()
    """Indices of the input views left out (``fuse_views(reject_outliers=True)``; ``rms_px``
    covers the others)."""


OUTLIER_FACTOR = 3.0
"""``fuse_views(reject_outliers=True)`` leaves out a view whose rms residual exceeds this many times the median."""

OUTLIER_FLOOR_PX = 0.02
"""... and this many pixels: below it a view is as good as detection gets (ideal station ~0.007 px)."""


def fuse_views(
    T_B_C: Sequence[np.ndarray],
    points_px: Sequence[np.ndarray],
    camera: CameraModel,
    layout: PlanarPoints | Sequence[PlanarPoints] = DEFAULT_LAYOUT,
    *,
    T_B_T_init: np.ndarray | None = None,
    reject_outliers: bool = False,
) -> FusedPose:
    """One target pose from several views: least squares on all views' reprojection residuals.

    The model of each point is the exact image of what the detector measures, in ideal pixels:
    the centre of the imaged ellipse for a circle (`ellipse_centres`, radius > 0) and the pinhole
    projection for a corner (radius 0), so the perspective eccentricity of circles is removed by
    the fit itself, as in `solve_pnp`.

    Args:
        T_B_C: per view, the camera pose in B (``T_B_E @ X``), metres.
        points_px: per view, (n_i, 2) measured points in ideal (undistorted) pixels.
        camera: the camera (K; the points are already undistorted).
        layout: the target's planar points (`PlanarPoints`): one for every view (our marker, all
            points seen) or one per view, each with that view's own points in the order of its
            ``points_px`` (a board's detected subset: ChArUco corners by id).
        T_B_T_init: start value; default the chordal mean of the per-view PnP poses.
        reject_outliers: fit once more without the views the fused pose does not explain: rms
            residual above `OUTLIER_FACTOR` × the median and `OUTLIER_FLOOR_PX` (a marker in the
            image corner where the lens model is least sure, a disturbed detection); they are in
            ``outliers``. It needs 3 views to judge and keeps at least 2. Measured (S2, camera
            noise 2 grey levels, k1 -0.05: one of 7 views with the marker in the image corner,
            0.069 px against a median 0.019 px): datum error along the line of sight 0.022 → 0.0024 mm.

    Raises:
        InputError: counts or shapes that do not match (named).
    """
    n = len(T_B_C)
    if n != len(points_px) or not n:
        raise InputError(f"fuse_views: {n} poses vs {len(points_px)} point sets")
    targets = [layout] * n if hasattr(layout, "centres") else list(layout)  # type: ignore[arg-type]
    if len(targets) != n:
        raise InputError(f"fuse_views: {n} views vs {len(targets)} point layouts")
    K = camera.K
    Ts = [_check_pose(T, "T_B_C") for T in T_B_C]
    obs = [np.asarray(p, dtype=float) for p in points_px]
    for k, (o, t) in enumerate(zip(obs, targets, strict=True)):
        if o.shape != (t.count, 2):
            raise InputError(f"fuse_views: points_px[{k}] must be ({t.count}, 2), got {o.shape}")
    if T_B_T_init is None:
        per = [Ts[i] @ solve_pnp(obs[i], camera, targets[i]).T_C_T for i in range(n)]
        R0 = Rotation.from_matrix(np.array([T[:3, :3] for T in per])).mean().as_matrix()
        T0 = pose_matrix(R0, np.mean([T[:3, 3] for T in per], axis=0))
    else:
        T0 = _check_pose(T_B_T_init, "T_B_T_init")
    inv = [np.linalg.inv(T) for T in Ts]
    split = np.cumsum([2 * t.count for t in targets])[:-1]

    def apply(x: np.ndarray) -> np.ndarray:
        return pose_matrix(Rotation.from_rotvec(x[:3]).as_matrix() @ T0[:3, :3], T0[:3, 3] + x[3:])

    def resid(x: np.ndarray) -> np.ndarray:
        T = apply(x)
        return np.concatenate(
            [
                (_ellipse_centres_many((Ti @ T)[None], K, t, 1.0)[0] - o).ravel()
                for Ti, t, o in zip(inv, targets, obs, strict=True)
            ]
        )

    sol = least_squares(resid, np.zeros(6), method="lm", xtol=1e-14, ftol=1e-14)
    T = apply(sol.x)
    rms = np.array([_rms(r.reshape(-1, 2)) for r in np.split(sol.fun, split)])
    dof = max(sol.fun.size - 6, 1)
    s2 = max(float(sol.fun @ sol.fun) / dof, 1e-8)
    cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
    fused = FusedPose(T_B_T=T, covariance=cov, rms_px=rms)
    if not reject_outliers or n < 3:
        return fused
    limit = max(OUTLIER_FACTOR * float(np.median(rms)), OUTLIER_FLOOR_PX)
    keep = [k for k in range(n) if rms[k] <= limit] if rms.max() > limit else list(range(n))
    if len(keep) == n:
        return fused
    if len(keep) < 2:
        keep = sorted(np.argsort(rms)[:2].tolist())
    again = fuse_views([Ts[k] for k in keep], [obs[k] for k in keep], camera, [targets[k] for k in keep], T_B_T_init=T)
    return FusedPose(again.T_B_T, again.covariance, again.rms_px, tuple(k for k in range(n) if k not in keep))


def stock_baseline(
    image: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    *,
    assist: Detection | None = None,
) -> PoseEstimate:
    """The stock OpenCV baseline of issue 4: default SimpleBlobDetector + solvePnP ITERATIVE.

    ``cv2.SimpleBlobDetector_create()`` with default parameters finds dark blobs and gives their
    centres; ``cv2.solvePnP(..., flags=SOLVEPNP_ITERATIVE)`` with the camera's distortion gives
    the pose. The baseline needs correspondences, which are bookkeeping, not measurement: with
    exactly ``layout.count`` blobs they come from `identify`. Any other blob count is the stock
    pipeline's failure (`RefusedView`), as it would be for someone using it alone.

    ``assist``: our own detection of the same image, for accuracy comparisons only (Table V):
    when the scene adds other dark blobs (a drilled hole beside the marker), each circle then takes
    the keypoint nearest to where ``assist`` identified it, so only keypoint centres enter the
    pose. Timings and failure rates of the stock pipeline are measured without it (`trimule bench`).
    """
    grey = to_grey(image)
    kps = cv2.SimpleBlobDetector_create().detect(grey)
    pts = np.array([k.pt for k in kps], dtype=float).reshape(-1, 2)
    sizes = np.array([k.size for k in kps], dtype=float) ** 2
    img = None
    if len(kps) == layout.count:
        try:
            order, _, _ = identify(pts, sizes, layout, max_homography_rms_px=5.0)
            img = pts[order]
        except RefusedView:
            img = None
    if img is None:
        if assist is None or len(kps) < layout.count:
            raise RefusedView(
                "not_identified", f"SimpleBlobDetector found {len(kps)} blobs, not the marker's {layout.count}"
            )
        d = np.linalg.norm(assist.centres_px[:, None, :] - pts[None, :, :], axis=2)
        pick = np.argmin(d, axis=1)
        near = d[np.arange(layout.count), pick]
        if len(set(pick.tolist())) != layout.count or np.any(near > assist.ellipses[:, 3]):
            raise RefusedView("not_identified", "SimpleBlobDetector missed some marker circles")
        img = pts[pick]
    ok, r, t = cv2.solvePnP(layout.points_3d, img, camera.K, camera.dist_array, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or not np.all(np.isfinite(r)):
        raise RefusedView("bad_fit", "solvePnP ITERATIVE failed")
    T = _rt_to_T(r, t)
    proj, _ = cv2.projectPoints(layout.points_3d, r, t, camera.K, camera.dist_array)
    res = img - proj.reshape(-1, 2)
    return _single_solution(T, "stock", res, normal_C=T[:3, 2].copy())
