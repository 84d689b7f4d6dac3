"""Joint estimation: identifiable robot parameters, hand-eye X, intrinsics and the datum poses,
by reprojection error over every view (scipy ``least_squares``, robust loss, outlier loop).

Model of one view (frames as in DESIGN.md, metres and radians)::

    p_C = inv(X) · inv(T_B_E(q; delta)) · T_B_T_j · p_T        (each marker point p_T, in T)
    pixel = K · distort(p_C.xy / p_C.z)                           (OpenCV k1, k2, p1, p2, k3)

Unknowns: the robot parameter errors of the identifiable subset (`reduction.reduce_parameters`;
the others stay at the starting value, zero), X (a twist on the starting X, in C), each datum's
pose T_B_T_j (a twist on its start, in B) and, optionally, fx, fy, cx, cy, k1, k2, p1, p2. The
datum poses carry the base-to-workpiece transform, so the estimate is in the workpiece frame: the
rigid-base gauge was removed from the robot set by the reduction and sits in the datum poses.

The Jacobian is analytic (chain rule through the complex-step body Jacobian of the model), the
covariance ``s^2 (J^T J)^-1`` is taken at the rebased solution, with ``s^2`` the residual variance
per degree of freedom of the inlier views.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from robot.identification.model import PARAMETER_NAMES, PARAMETERS, IdentificationModel
from robot.identification.reduction import adjoint
from robot.kinematics import JointState

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
"""Intrinsics estimated with ``estimate_intrinsics`` (k3 stays at its start)."""

OUTLIER_MAD_FACTOR = 5.0
"""A view whose RMS exceeds median + this x 1.4826 MAD of the views' RMS (and the floor) is an outlier."""

REBASE_ROUNDS = 6
"""Most solve-and-relinearise rounds per outlier round (each is one ``least_squares`` call)."""

SCALE_UNIT = 1e-4
"""Unit of the print-scale unknown (a relative factor): 0.01 %, the order of a good print's error."""

OUTLIER_FLOOR_PX = 0.05
"""Views below this RMS are never outliers, px (the MAD of very clean data is tiny)."""


@dataclass(frozen=True)
class View:
    """One image of a datum marker with the controller's joints.

    Attributes:
        q: (5,) actuated joints ``(rho1, rho2, rho3, A, C)`` the controller reported, m and rad.
        datum: index of the datum seen (0-based over the datums estimated).
        object_points: (N, 3) marker points in the marker frame T, m.
        image_points: (N, 2) their measured pixels (distorted, as detected).
        name: a label for reports.
        seed: a nearby joint state for the FK's assembly mode (default: the nominal FK of q).
    """

    q: np.ndarray
    datum: int
    object_points: np.ndarray
    image_points: np.ndarray
    name: str = ""
    seed: JointState | None = None


@dataclass(frozen=True)
class Camera:
    """Intrinsics: K (3x3, px) and OpenCV distortion (k1, k2, p1, p2, k3)."""

    K: np.ndarray
    dist: np.ndarray


def _exp(twist: np.ndarray) -> np.ndarray:
    """4x4 pose of a twist (v, omega) (first-order convention: translation v, rotation vector omega)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(twist[3:]).as_matrix()
    T[:3, 3] = twist[:3]
    return T


def project(points_C: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N, 2), d pixel / d p_C (N, 2, 3) and d pixel / d intrinsics (N, 2, 8).

    Intrinsics order: `INTRINSIC_NAMES`.
    """
    X, Y, Z = points_C[:, 0], points_C[:, 1], points_C[:, 2]
    x, y = X / Z, Y / Z
    k1, k2, p1, p2, k3 = (float(v) for v in camera.dist)
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    pixels = np.column_stack([fx * xd + camera.K[0, 2], fy * yd + camera.K[1, 2]])
    dr = 2.0 * (k1 + 2 * k2 * r2 + 3 * k3 * r2 * r2)  # d radial / d (r2) times 2
    dxd_dx = radial + x * x * dr + 2 * p1 * y + 6 * p2 * x
    dxd_dy = x * y * dr + 2 * p1 * x + 2 * p2 * y
    dyd_dx = x * y * dr + 2 * p1 * x + 2 * p2 * y
    dyd_dy = radial + y * y * dr + 6 * p1 * y + 2 * p2 * x
    n = len(points_C)
    dxy_dp = np.zeros((n, 2, 3))
    dxy_dp[:, 0, 0] = 1.0 / Z
    dxy_dp[:, 0, 2] = -X / Z**2
    dxy_dp[:, 1, 1] = 1.0 / Z
    dxy_dp[:, 1, 2] = -Y / Z**2
    ddist = np.stack([np.stack([dxd_dx, dxd_dy], -1), np.stack([dyd_dx, dyd_dy], -1)], -2)
    dpix_dp = (np.array([fx, fy])[None, :, None] * ddist) @ dxy_dp
    dpix_dk = np.zeros((n, 2, 8))
    dpix_dk[:, 0, 0] = xd
    dpix_dk[:, 1, 1] = yd
    dpix_dk[:, 0, 2] = 1.0
    dpix_dk[:, 1, 3] = 1.0
    dpix_dk[:, 0, 4], dpix_dk[:, 1, 4] = fx * x * r2, fy * y * r2
    dpix_dk[:, 0, 5], dpix_dk[:, 1, 5] = fx * x * r2 * r2, fy * y * r2 * r2
    dpix_dk[:, 0, 6], dpix_dk[:, 1, 6] = fx * 2 * x * y, fy * (r2 + 2 * y * y)
    dpix_dk[:, 0, 7], dpix_dk[:, 1, 7] = fx * (r2 + 2 * x * x), fy * 2 * x * y
    return pixels, dpix_dp, dpix_dk


def _camera_with(camera: Camera, k: np.ndarray) -> Camera:
    K = np.array([[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])
    dist = np.array([k[4], k[5], k[6], k[7], camera.dist[4]])
    return Camera(K, dist)


def _intrinsics(camera: Camera) -> np.ndarray:
    K, d = camera.K, camera.dist
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], d[0], d[1], d[2], d[3]])


@dataclass(frozen=True)
class OutlierView:
    """A view left out of the fit: its name, RMS at the time it was removed (px) and the threshold."""

    name: str
    rms_px: float
    threshold_px: float


@dataclass(frozen=True)
class IdentificationResult:
    """The joint estimate.

    Attributes:
        delta: (n,) robot parameter errors, m and rad (unidentified ones at their start, zero).
        sigma: (n,) their standard deviations (NaN where not estimated).
        identified: names of the estimated robot parameters.
        X: 4x4 hand-eye ``T_E_C``; sigma_X: (6,) σ of its twist (m, m, m, rad, rad, rad), in C.
        T_B_T: per datum, the 4x4 pose in B; sigma_datums: (D, 6) σ of each twist in B.
        camera: the intrinsics used or estimated; sigma_intrinsics: (8,) or None.
        rms_px: RMS reprojection error of the inlier views.
        view_rms_px: per view (inliers and outliers) at the final solution, by name.
        outliers: the views removed by the outlier loop.
        covariance: covariance of every estimated unknown (robot in m/rad, then X, datums, intrinsics).
        iterations: total function evaluations of least_squares.
        seconds: wall-clock compute time.
        cpu_seconds: process CPU time over the same span (all threads; the machine may be shared).
    """

    delta: np.ndarray
    sigma: np.ndarray
    identified: tuple[str, ...]
    X: np.ndarray
    sigma_X: np.ndarray
    T_B_T: tuple[np.ndarray, ...]
    sigma_datums: np.ndarray
    camera: Camera
    sigma_intrinsics: np.ndarray | None
    rms_px: float
    view_rms_px: dict[str, float]
    outliers: tuple[OutlierView, ...]
    covariance: np.ndarray = field(repr=False)
    iterations: int = 0
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    target_scale: float = 1.0
    """The print-scale factor on the views' object points (1 unless ``estimate_scale``)."""
    sigma_target_scale: float | None = None


class _Problem:
    def __init__(
        self,
        model: IdentificationModel,
        views: Sequence[View],
        indices: Sequence[int],
        delta0: np.ndarray,
        X0: np.ndarray,
        datums0: Sequence[np.ndarray],
        camera0: Camera,
        estimate_intrinsics: bool,
        scale0: float | None = None,
    ) -> None:
        self.model, self.views = model, list(views)
        self.indices = np.asarray(indices, dtype=int)
        self.scales = np.array([PARAMETERS[i].scale for i in self.indices])
        self.delta0, self.X0 = np.asarray(delta0, float), np.asarray(X0, float)
        self.datums0 = [np.asarray(T, float) for T in datums0]
        self.camera0, self.estimate_intrinsics = camera0, estimate_intrinsics
        self.n_robot = len(self.indices)
        # The marker's print scale (a factor on the views' object points): estimated when scale0
        # is given (one unknown after the datums, in units of SCALE_UNIT), else held at 1.
        self.scale0 = scale0
        self.n_scale = 0 if scale0 is None else 1
        self.n = self.n_robot + 6 + 6 * len(self.datums0) + self.n_scale + (8 if estimate_intrinsics else 0)
        # The intrinsics are unknowns in their own units; scale them so that the solver's steps are
        # comparable (px for fx..cy, 1e-3 for the distortion coefficients).
        self.k_scale = np.array([1.0, 1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3, 1e-3])
        self.seeds = [v.seed if v.seed is not None else model.nominal.forward(v.q) for v in self.views]
        self.prior_weight: np.ndarray | None = None
        """(r,) px per m (or rad) of each estimated parameter's prior row, or None (no prior)."""

    def scale(self, x: np.ndarray) -> float:
        """The print-scale factor at ``x`` (1 when not estimated)."""
        if self.scale0 is None:
            return 1.0
        return self.scale0 * (1.0 + SCALE_UNIT * float(x[self.n_robot + 6 + 6 * len(self.datums0)]))

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], Camera]:
        r = self.n_robot
        delta = self.delta0.copy()
        delta[self.indices] += x[:r] * self.scales
        X = self.X0 @ _exp(x[r : r + 6])
        datums = [_exp(x[r + 6 + 6 * j : r + 12 + 6 * j]) @ T for j, T in enumerate(self.datums0)]
        camera = self.camera0
        if self.estimate_intrinsics:
            k0 = _intrinsics(self.camera0)
            camera = _camera_with(self.camera0, k0 + x[-8:] * self.k_scale)
        return delta, X, datums, camera

    def evaluate(
        self, x: np.ndarray, views: Sequence[int], with_jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals (pixel minus measured, px; views in the given order, points in order, u then
        v) and, if asked, their Jacobian in the solver's units. Vectorised over all views."""
        delta, X, datums, camera = self.unpack(x)
        X_inv = np.linalg.inv(X)
        r = self.n_robot
        views = list(views)
        q = np.array([self.views[k].q for k in views])
        seeds = [self.seeds[k] for k in views]
        if with_jacobian and r > 0:
            poses, jacobians = self.model.pose_jacobians(q, delta, seeds=seeds, columns=self.indices)
        else:
            poses, jacobians = self.model.tool_poses(q, delta, seeds=seeds), None
        T_C_B = X_inv[None] @ np.linalg.inv(poses)  # (k, 4, 4)
        datum_of = np.array([self.views[k].datum for k in views])
        T_C_T = T_C_B @ np.array(datums)[datum_of]
        counts = [len(self.views[k].object_points) for k in views]
        owner = np.repeat(np.arange(len(views)), counts)  # view (position in `views`) of each point
        scale = self.scale(x)
        P = np.vstack([self.views[k].object_points for k in views]) * scale
        RP = np.einsum("nij,nj->ni", T_C_T[owner, :3, :3], P)
        p_C = RP + T_C_T[owner, :3, 3]
        pixels, dpix_dp, dpix_dk = project(p_C, camera)
        residual = (pixels - np.vstack([self.views[k].image_points for k in views])).ravel()
        prior = None
        if self.prior_weight is not None:
            prior = self.prior_weight * delta[self.indices]
            residual = np.concatenate([residual, prior])
        if not with_jacobian:
            return residual, None
        # d p_C / d eps_C for a left twist eps_C = (v, omega) on T_C_T: [I, -[p_C]x].
        dp_deps = np.zeros((len(P), 3, 6))
        dp_deps[:, :, :3] = np.eye(3)
        px, py, pz = p_C[:, 0], p_C[:, 1], p_C[:, 2]
        zero = np.zeros_like(px)
        dp_deps[:, :, 3:] = -np.stack(
            [np.stack([zero, -pz, py], -1), np.stack([pz, zero, -px], -1), np.stack([-py, px, zero], -1)], -2
        )
        dpix_deps = dpix_dp @ dp_deps  # (N, 2, 6)
        # d eps_C / d unknowns per view (k, 6, n).
        G = np.zeros((len(views), 6, self.n))
        # robot: eps_C = -Ad(inv X) J_p d_delta
        if r > 0:
            G[:, :, :r] = -adjoint(X_inv)[None] @ (jacobians * self.scales)
        # X = X0 exp(xi): to first order at the current X, eps_C = -xi (right twist, in C)
        G[:, :, r : r + 6] = -np.eye(6)
        # datum j: T_B_T = exp(gamma) T0 -> eps_C = Ad(T_C_B) gamma
        for i, j in enumerate(datum_of):
            c = r + 6 + 6 * int(j)
            G[i, :, c : c + 6] = adjoint(T_C_B[i])
        jac = dpix_deps @ G[owner]  # (N, 2, n)
        if self.scale0 is not None:
            # p_C = R s P + t: d p_C / d x_s = R P (s0 SCALE_UNIT / s), the current s already in RP.
            c = r + 6 + 6 * len(self.datums0)
            jac[:, :, c] = np.einsum("nij,nj->ni", dpix_dp, RP) * (self.scale0 * SCALE_UNIT / scale)
        if self.estimate_intrinsics:
            jac[:, :, -8:] = dpix_dk * self.k_scale
        jac = jac.reshape(-1, self.n)
        if prior is not None:
            rows = np.zeros((r, self.n))
            rows[:, :r] = np.diag(self.prior_weight * self.scales)
            jac = np.vstack([jac, rows])
        return residual, jac

    def rebased(self, x: np.ndarray) -> _Problem:
        delta, X, datums, camera = self.unpack(x)
        scale0 = None if self.scale0 is None else self.scale(x)
        out = _Problem(self.model, [], self.indices, delta, X, datums, camera, self.estimate_intrinsics, scale0)
        out.views, out.seeds, out.prior_weight = self.views, self.seeds, self.prior_weight
        return out


def _view_rms(res: np.ndarray, views: Sequence[View], which: Sequence[int]) -> dict[int, float]:
    out, start = {}, 0
    for k in which:
        m = 2 * len(views[k].object_points)
        out[k] = float(np.sqrt(np.mean(res[start : start + m] ** 2)))
        start += m
    return out


def identify(
    model: IdentificationModel,
    views: Sequence[View],
    parameters: Sequence[str],
    X0: np.ndarray,
    datums0: Sequence[np.ndarray],
    camera0: Camera,
    *,
    delta0: np.ndarray | None = None,
    estimate_intrinsics: bool = False,
    loss: str = "soft_l1",
    f_scale_px: float = 0.5,
    outlier_rounds: int = 3,
    prior_sigma: np.ndarray | None = None,
    pixel_sigma: float = 0.02,
    estimate_scale: bool = False,
) -> IdentificationResult:
    """Estimate the robot parameters ``parameters`` with X, the datum poses (and the intrinsics).

    Args:
        model: the identification model (nominal geometry of the controller).
        views: the images with the controller's joints.
        parameters: names of the robot parameters to estimate (the reduction's identifiable set).
        X0: starting hand-eye ``T_E_C`` (the current self-calibration).
        datums0: starting ``T_B_T`` of each datum (e.g. fused from the views with the nominal model).
        camera0: starting intrinsics (the current self-calibration).
        delta0: starting robot parameter errors (default zero, the nominal robot).
        estimate_intrinsics: also estimate fx, fy, cx, cy, k1, k2, p1, p2.
        loss, f_scale_px: the robust loss of ``least_squares`` and its scale (px).
        outlier_rounds: rounds of the outlier loop (remove views past median + k MAD, refit).
        prior_sigma: (n,) prior standard deviation of every robot parameter's error (m, rad), or
            None. With it the estimate is the MAP one: a parameter the views barely see stays
            near its prior instead of wandering along a near-null direction and spoiling poses the
            views do not cover (the drilling poses lie partly outside them). Each prior is one
            extra residual ``pixel_sigma · delta_i / prior_sigma_i`` (px).
        pixel_sigma: the image noise the prior rows are weighed against, px.
        estimate_scale: also estimate the marker's print scale, a factor on every view's object
            points (their start is the self-calibration's scale). The self-calibration takes the
            scale from the NOMINAL robot's motion, which the robot's own errors bias (0.12 % at
            0.5 mm RMS, station 0 seed 0: 0.36 mm of depth at 0.3 m); here the strut encoders'
            metric motion through the identified model fixes it.
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    indices = [PARAMETER_NAMES.index(n) for n in parameters]
    delta0 = np.zeros(len(PARAMETERS)) if delta0 is None else np.asarray(delta0, float)
    problem = _Problem(
        model, views, indices, delta0, X0, datums0, camera0, estimate_intrinsics, 1.0 if estimate_scale else None
    )
    if prior_sigma is not None and indices:
        problem.prior_weight = pixel_sigma / np.asarray(prior_sigma, dtype=float)[indices]
    active = list(range(len(views)))
    evaluations = 0
    for round_ in range(outlier_rounds + 1):
        # The twists on X and the datums are exact to first order at zero only: solve, move the
        # linearisation point to the solution, and solve again until the step vanishes.
        for _ in range(REBASE_ROUNDS):
            sol = least_squares(
                lambda x, p=problem, a=active: p.evaluate(x, a, False)[0],
                np.zeros(problem.n),
                jac=lambda x, p=problem, a=active: p.evaluate(x, a, True)[1],
                loss=loss,
                f_scale=f_scale_px,
                method="trf",
                x_scale="jac",
                max_nfev=40,
            )
            evaluations += sol.nfev
            problem = problem.rebased(sol.x)
            if np.max(np.abs(sol.x)) < 1e-3:
                break
        # Outliers are judged at each solution over every view, so that a view removed while a
        # worse one still pulled the fit comes back once that one is gone.
        every = list(range(len(views)))
        all_res, _ = problem.evaluate(np.zeros(problem.n), every, False)
        rms = _view_rms(all_res, views, every)
        values = np.array([rms[k] for k in active])
        median = float(np.median(values))
        mad = float(np.median(np.abs(values - median))) * 1.4826
        threshold = max(median + OUTLIER_MAD_FACTOR * mad, OUTLIER_FLOOR_PX)
        keep = [k for k in every if rms[k] <= threshold]
        if keep == active or round_ == outlier_rounds or len(keep) < 3:
            break
        active = keep
    outliers = [OutlierView(views[k].name or str(k), rms[k], threshold) for k in range(len(views)) if k not in active]

    res, J = problem.evaluate(np.zeros(problem.n), active, True)
    dof = max(len(res) - problem.n, 1)
    s2 = float(res @ res) / dof
    # (J^T J)^-1 through the SVD of the column-equilibrated J: forming J^T J would square a
    # condition number of ~1e8 (weakly seen parameters next to datum poses) to the edge of double
    # precision.
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    _, sv, Vt = np.linalg.svd(J / norms, full_matrices=False)
    inv_sv2 = np.where(sv > sv[0] * 1e-12, 1.0 / sv**2, 0.0)
    cov_scaled = s2 * ((Vt.T * inv_sv2) @ Vt) / np.outer(norms, norms)
    # Back to physical units: robot parameters were in units of their scale, intrinsics of k_scale.
    unit = np.ones(problem.n)
    unit[: problem.n_robot] = problem.scales
    if estimate_intrinsics:
        unit[-8:] = problem.k_scale
    if estimate_scale:
        unit[problem.n_robot + 6 + 6 * len(datums0)] = SCALE_UNIT
    cov = cov_scaled * np.outer(unit, unit)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    r = problem.n_robot
    sigma = np.full(len(PARAMETERS), math.nan)
    sigma[problem.indices] = std[:r]
    D = len(datums0)
    all_res, _ = problem.evaluate(np.zeros(problem.n), range(len(views)), False)
    rms_all = _view_rms(all_res, views, range(len(views)))
    return IdentificationResult(
        delta=problem.delta0.copy(),
        sigma=sigma,
        identified=tuple(parameters),
        X=problem.X0.copy(),
        sigma_X=std[r : r + 6],
        T_B_T=tuple(T.copy() for T in problem.datums0),
        sigma_datums=std[r + 6 : r + 6 + 6 * D].reshape(D, 6),
        camera=problem.camera0,
        sigma_intrinsics=std[-8:] if estimate_intrinsics else None,
        target_scale=problem.scale(np.zeros(problem.n)),
        sigma_target_scale=float(std[r + 6 + 6 * D]) if estimate_scale else None,
        rms_px=float(np.sqrt(np.mean(res[: sum(2 * len(views[k].object_points) for k in active)] ** 2))),
        view_rms_px={views[k].name or str(k): v for k, v in rms_all.items()},
        outliers=tuple(outliers),
        covariance=cov,
        iterations=evaluations,
        seconds=time.perf_counter() - start,
        cpu_seconds=time.process_time() - cpu_start,
    )


def predict_views(
    model: IdentificationModel, result: IdentificationResult, views: Sequence[View]
) -> list[tuple[np.ndarray, float]]:
    """For views not used in the fit: predicted ``T_C_T`` (4x4) and the RMS pixel error (px)."""
    out: list[tuple[np.ndarray, float]] = []
    if not views:
        return out
    poses = model.tool_poses(np.array([v.q for v in views]), result.delta, seeds=[v.seed for v in views])
    for view, T_B_E in zip(views, poses, strict=True):
        T_C_T = np.linalg.inv(result.X) @ np.linalg.inv(T_B_E) @ result.T_B_T[view.datum]
        p_C = (view.object_points * result.target_scale) @ T_C_T[:3, :3].T + T_C_T[:3, 3]
        pixels, _, _ = project(p_C, result.camera)
        out.append((T_C_T, float(np.sqrt(np.mean((pixels - view.image_points) ** 2)))))
    return out


def fit_view_pose(view: View, camera: Camera, T_C_T0: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The marker pose ``T_C_T`` (4x4, m) that this view's pixels alone give through ``camera``,
    from the start ``T_C_T0`` (e.g. the prediction): the measured pose a prediction is compared
    with, in the same intrinsics (a PnP in other intrinsics differs by their depth scale)."""

    points = view.object_points * scale  # the print scale the prediction used

    def residual(x: np.ndarray) -> np.ndarray:
        T = _exp(x) @ T_C_T0
        p_C = points @ T[:3, :3].T + T[:3, 3]
        return (project(p_C, camera)[0] - view.image_points).ravel()

    sol = least_squares(residual, np.zeros(6), method="lm", xtol=1e-14, ftol=1e-14)
    return _exp(sol.x) @ T_C_T0
