"""Compensation matrix M (paper §4.3, eq. 8): rigid best fit of measured to theoretical points.

Direction of M. The paper: the controller drives the end effector to the datum in frame ℜ
(where the program *assumes* the datum is); pose estimation finds that the datum really is at
ℜ'; "M defines the homogeneous transformation from ℜ to ℜ'", "calculated with the theoretical
and estimated poses of three points on the target marker", and eq. 8, ξ_ℜk = M · ξ_ℜ'k, turns the
known theoretical trajectory (the paper's ξ_ℜ'k, "regarded as known") into the compensated one.

In code, with everything expressed in the robot base frame B:

* ``theoretical``: where the nominal workpiece model puts the marker points (``T_B_P_nominal``);
* ``measured``: where the camera found them (``T_B_E @ X @ T_C_T``, `vision.pose.marker_in_base`);
* ``M`` is the rigid transform with ``measured ≈ M @ theoretical`` (least squares);
* compensated trajectory pose k = ``M @ nominal pose k`` (`apply_compensation`): a trajectory
  written against the nominal model is moved onto the workpiece as it really lies relative to
  the (deviated) robot. With the station deviation D of DESIGN.md (``T_W_B' = T_W_B @ D``) and
  a perfect measurement, M = D⁻¹.

The fit is Kabsch/Umeyama without scale (SVD, reflection excluded); the report gives per-point
residual vectors, their norms, RMS and max, like metrology software does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vision.exceptions import InputError


@dataclass(frozen=True)
class BestFit:
    """Result of a rigid points-to-points best fit.

    Attributes:
        M: 4x4 rigid transform with ``measured ≈ M @ theoretical`` (metres).
        residuals: (N, 3) ``measured − M @ theoretical`` per point (metres).
        distances: (N,) norms of ``residuals`` (metres).
        rms: root mean square of ``distances`` (metres).
        max: largest of ``distances`` (metres).
        datum_index: (N,) which datum each point came from (all 0 for one datum).
    """

    M: np.ndarray
    residuals: np.ndarray
    distances: np.ndarray
    rms: float
    max: float
    datum_index: np.ndarray

    def report_mm(self) -> dict[str, object]:
        """Per-point residuals, RMS and max in millimetres (for tables and the UI)."""
        return {
            "points": [
                {"datum": int(d), "residual_mm": (r * 1e3).tolist(), "distance_mm": float(n * 1e3)}
                for d, r, n in zip(self.datum_index, self.residuals, self.distances, strict=True)
            ],
            "rms_mm": self.rms * 1e3,
            "max_mm": self.max * 1e3,
        }


def _points(a: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name} must be (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} has non-finite values")
    return p


def fit_rigid(
    theoretical: np.ndarray,
    measured: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    datum_index: np.ndarray | None = None,
) -> BestFit:
    """Least-squares rigid transform M with ``measured ≈ M @ theoretical`` (no scale).

    Args:
        theoretical: (N, 3) nominal points, N >= 3, not collinear (metres).
        measured: (N, 3) measured points, same order (metres).
        weights: optional (N,) non-negative weights.
        datum_index: optional (N,) datum label per point, kept in the report.
    """
    P = _points(theoretical, "theoretical")
    Q = _points(measured, "measured")
    if P.shape != Q.shape:
        raise InputError(f"theoretical {P.shape} and measured {Q.shape} differ in shape")
    n = P.shape[0]
    if n < 3:
        raise InputError(f"fit_rigid needs >= 3 points, got {n}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (n,) or np.any(w < 0) or w.sum() <= 0:
        raise InputError(f"weights must be ({n},) non-negative with a positive sum")
    w = w / w.sum()
    pc, qc = w @ P, w @ Q
    A, B = P - pc, Q - qc
    # Collinear (or coincident) points leave the rotation about their line free.
    sv = np.linalg.svd(A * np.sqrt(w)[:, None], compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-12):
        raise InputError("fit_rigid: the theoretical points are collinear")
    U, _, Vt = np.linalg.svd((A * w[:, None]).T @ B)
    d = np.sign(np.linalg.det(Vt.T @ U.T))  # exclude reflections (Umeyama)
    R = Vt.T @ np.diag([1.0, 1.0, d if d != 0 else 1.0]) @ U.T
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = qc - R @ pc
    res = Q - (P @ R.T + M[:3, 3])
    dist = np.linalg.norm(res, axis=1)
    idx = np.zeros(n, dtype=int) if datum_index is None else np.asarray(datum_index, dtype=int)
    return BestFit(
        M=M,
        residuals=res,
        distances=dist,
        rms=float(np.sqrt(np.mean(dist**2))),
        max=float(dist.max()),
        datum_index=idx,
    )


def fit_datums(datums: Sequence[tuple[np.ndarray, np.ndarray]]) -> BestFit:
    """One best fit over several datums: ``datums`` = [(theoretical_j, measured_j), ...]."""
    if not datums:
        raise InputError("fit_datums needs at least one datum")
    P = np.vstack([_points(t, f"datums[{j}] theoretical") for j, (t, _) in enumerate(datums)])
    Q = np.vstack([_points(m, f"datums[{j}] measured") for j, (_, m) in enumerate(datums)])
    idx = np.concatenate([np.full(len(t), j) for j, (t, _) in enumerate(datums)])
    return fit_rigid(P, Q, datum_index=idx)


def apply_compensation(M: np.ndarray, trajectory: np.ndarray) -> np.ndarray:
    """Paper eq. 8: compensated poses ``M @ ξ_k`` for a (4, 4) pose or a (K, 4, 4) trajectory.

    The nominal poses and M are in B (metres); the result is in B too.
    """
    Mm = np.asarray(M, dtype=float)
    if Mm.shape != (4, 4):
        raise InputError(f"M must be (4, 4), got {Mm.shape}")
    xi = np.asarray(trajectory, dtype=float)
    if xi.shape[-2:] != (4, 4) or xi.ndim not in (2, 3):
        raise InputError(f"trajectory must be (4, 4) or (K, 4, 4), got {xi.shape}")
    return Mm @ xi


def apply_to_points(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``M`` applied to (N, 3) points (metres)."""
    p = _points(points, "points")
    return p @ np.asarray(M)[:3, :3].T + np.asarray(M)[:3, 3]
