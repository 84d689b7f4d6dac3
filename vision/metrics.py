"""Error metrics of the paper (eq. 9, Fig. 11), scored against ground truth only.

* Position error per hole and axis: ``|p_actual − p_target|`` per axis in the frame both are
  given in (B for the paper's tables), returned in millimetres.
* Eq. 9's ``e = Σ (X_i − X_i0) / n`` is the mean signed error over n points; `mean_error_mm`
  gives it, and the absolute per-axis mean that the paper's Table V reports.
* Orientation error (Fig. 11): the angle between the plate normal and the drilling axis, in
  degrees, as an unsigned line angle (a normal and its negative describe the same plate). It is
  computed with atan2(|n × a|, |n · a|), which keeps full precision at the 0.001° level where
  arccos of a dot product does not.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vision.exceptions import InputError


def _vectors(a: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(a, dtype=float)
    if v.shape[-1] != 3 or v.ndim not in (1, 2):
        raise InputError(f"{name} must be (3,) or (N, 3), got {v.shape}")
    return v


def hole_errors_mm(actual: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(N, 3) absolute per-axis position errors in mm from (N, 3) positions in metres."""
    a = _vectors(actual, "actual")
    t = _vectors(target, "target")
    if a.shape != t.shape:
        raise InputError(f"actual {a.shape} and target {t.shape} differ in shape")
    return np.abs(a - t) * 1e3


def mean_error_mm(actual: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9 over N points: (signed mean error, mean absolute error), each (3,) in mm."""
    a = np.atleast_2d(_vectors(actual, "actual"))
    t = np.atleast_2d(_vectors(target, "target"))
    if a.shape != t.shape:
        raise InputError(f"actual {a.shape} and target {t.shape} differ in shape")
    d = (a - t) * 1e3
    return d.mean(axis=0), np.abs(d).mean(axis=0)


def orientation_error_deg(plate_normal: np.ndarray, drill_axis: np.ndarray) -> np.ndarray:
    """Angle(s) in degrees between plate normal(s) and drilling axis(es) (unsigned lines)."""
    n = _vectors(plate_normal, "plate_normal")
    a = _vectors(drill_axis, "drill_axis")
    n, a = np.broadcast_arrays(n, a)
    cross = np.linalg.norm(np.cross(n, a), axis=-1)
    dot = np.abs(np.sum(n * a, axis=-1))
    if np.any((np.linalg.norm(n, axis=-1) == 0) | (np.linalg.norm(a, axis=-1) == 0)):
        raise InputError("plate_normal and drill_axis must be non-zero")
    return np.degrees(np.arctan2(cross, dot))


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error in mm, rotation error in deg) between two 4x4 poses."""
    A = np.asarray(T_est, dtype=float)
    B = np.asarray(T_true, dtype=float)
    if A.shape != (4, 4) or B.shape != (4, 4):
        raise InputError(f"poses must be (4, 4), got {A.shape} and {B.shape}")
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1e3
    dr = float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))
    return dt, dr
