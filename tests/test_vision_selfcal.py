"""Joint self-calibration (vision.selfcal) on synthetic views with known K, dist, X and scale.

The views are made with `vision.pose.ellipse_centres` (imaged circle centres of a target printed
at ``scale``) and `vision.camera.CameraModel.project` (the OpenCV distortion), not with the
solver's own model code; pixel noise is Gaussian.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.camera import PAPER_CAMERA, CameraModel
from vision.exceptions import InputError
from vision.marker import DEFAULT_LAYOUT, scaled_layout
from vision.pose import ellipse_centres
from vision.selfcal import DegenerateCalibration, TargetView, calibrate_eye_in_hand

X_TRUE = np.eye(4)
X_TRUE[:3, :3] = Rotation.from_euler("xyz", [1.0, -0.7, 2.0], degrees=True).as_matrix()
X_TRUE[:3, 3] = [0.061, -0.049, -0.171]
Y_TRUE = np.eye(4)
Y_TRUE[:3, :3] = Rotation.from_euler("xyz", [180.0, 0.0, 5.0], degrees=True).as_matrix()
Y_TRUE[:3, 3] = [0.4, 0.1, -0.9]
NOMINAL = PAPER_CAMERA
TRUE = CameraModel(
    512, 512, NOMINAL.fx * 1.01, NOMINAL.fy * 1.01, NOMINAL.cx + 6.0, NOMINAL.cy - 5.0, (0.04, 0.0, 0.0, 0.0, 0.0)
)
SCALE = 1.0005


def _camera_pose(target: np.ndarray, d: float, tilt: float, az: float, roll: float) -> np.ndarray:
    v = Y_TRUE[:3, :3] @ np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
    x0 = np.cross([0.0, 1.0, 0.0], v)
    x0 /= np.linalg.norm(x0)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x0, np.cross(v, x0), v]) @ Rotation.from_euler("z", roll).as_matrix()
    T[:3, 3] = target - d * v
    return T


def make_views(
    camera: CameraModel = TRUE,
    *,
    scale: float = SCALE,
    noise_px: float = 0.03,
    n: int = 16,
    seed: int = 0,
    distance: tuple[float, float] = (0.25, 0.42),
    tilt_deg: tuple[float, float] = (10.0, 40.0),
    fixed_centre: bool = False,
) -> list[TargetView]:
    """``n`` views of the target (true size ``scale`` × nominal) through ``camera``."""
    rng = np.random.default_rng(seed)
    layout = scaled_layout(DEFAULT_LAYOUT, scale)
    views = []
    centre = None
    for k in range(n):
        d, t = rng.uniform(*distance), math.radians(rng.uniform(*tilt_deg))
        off = Y_TRUE[:3, :3] @ np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), 0.0])
        T_B_C = _camera_pose(Y_TRUE[:3, 3] + off, d, t, rng.uniform(-math.pi, math.pi), rng.uniform(-0.3, 0.3))
        if fixed_centre:  # the camera only turns about its own centre: no metric baseline
            centre = T_B_C[:3, 3] if centre is None else centre
            T_B_C[:3, 3] = centre
        T_C_T = np.linalg.inv(T_B_C) @ Y_TRUE
        ideal = ellipse_centres(T_C_T, camera.ideal().K, layout)
        xy = (ideal - [camera.cx, camera.cy]) / [camera.fx, camera.fy]
        px = camera.project(np.column_stack([xy, np.ones(len(xy))])) + rng.normal(0.0, noise_px, (len(xy), 2))
        views.append(
            TargetView(f"v{k}", px, DEFAULT_LAYOUT.points_3d, T_B_C @ np.linalg.inv(X_TRUE), DEFAULT_LAYOUT.radii)
        )
    return views


def _calibrate(views, **kw):
    return calibrate_eye_in_hand(views, NOMINAL.K, NOMINAL.dist_array, (512, 512), **kw)


def test_recovers_intrinsics_hand_eye_and_scale_from_nominal():
    r = _calibrate(make_views())
    assert abs(r.K[0, 0] / TRUE.fx - 1.0) < 5e-4 and abs(r.K[1, 1] / TRUE.fy - 1.0) < 5e-4
    assert abs(r.K[0, 2] - TRUE.cx) < 0.5 and abs(r.K[1, 2] - TRUE.cy) < 0.5
    assert abs(r.dist[0] - 0.04) < 0.01
    err_mm = np.abs(r.T_E_C[:3, 3] - X_TRUE[:3, 3]) * 1e3
    assert np.all(err_mm < 4 * np.array(r.sigma["X_mm"])) and err_mm.max() < 0.2, (err_mm, r.sigma["X_mm"])
    err_deg = np.abs(np.degrees(Rotation.from_matrix(r.T_E_C[:3, :3] @ X_TRUE[:3, :3].T).as_rotvec()))
    assert np.all(err_deg < 4 * np.array(r.sigma["X_deg"])) and err_deg.max() < 0.1, (err_deg, r.sigma["X_deg"])
    assert r.scale_estimated and abs(r.target_scale - SCALE) < 2e-4
    assert r.reprojection_rms_px < 0.1 and not r.views_rejected
    assert set(r.sigma) >= {"fx", "fy", "cx", "cy", "dist", "X_mm", "X_deg", "target_scale"}
    assert r.camera.fx == pytest.approx(r.K[0, 0])


def test_covariance_matches_the_monte_carlo_spread():
    """σ from σ²(JᵀJ)⁻¹ against the spread of 8 independent noise draws (within 3x; a spread of 8 is
    good to about 30 %)."""
    runs = [_calibrate(_noisy(k)) for k in range(8)]
    for key, value in (
        ("fx", lambda r: r.K[0, 0]),
        ("cx", lambda r: r.K[0, 2]),
        ("target_scale", lambda r: r.target_scale),
    ):
        empirical = float(np.std([value(r) for r in runs], ddof=1))
        predicted = float(np.median([r.sigma[key] for r in runs]))
        assert predicted / 3 < empirical < 3 * predicted, (key, empirical, predicted)
    empirical_tz = float(np.std([r.T_E_C[2, 3] for r in runs], ddof=1)) * 1e3
    predicted_tz = float(np.median([r.sigma["X_mm"][2] for r in runs]))
    assert predicted_tz / 3 < empirical_tz < 3 * predicted_tz


_POSES = make_views(noise_px=0.0)


def _noisy(k: int) -> list[TargetView]:
    """The same poses, a fresh noise draw of 0.05 px."""
    rng = np.random.default_rng(100 + k)
    out = []
    for v in _POSES:
        noisy = v.image_points + rng.normal(0, 0.05, (len(v.image_points), 2))
        out.append(TargetView(v.name, noisy, v.object_points, v.T_B_E, v.radii))
    return out


def test_outlier_view_rejected_with_its_reason():
    views = make_views()
    bad = views[3]
    shifted = bad.image_points.copy()
    shifted[:10] += 1.5  # half the centres displaced: a view whose detection went wrong
    views[3] = TargetView(bad.name, shifted, bad.object_points, bad.T_B_E, bad.radii)
    r = _calibrate(views)
    assert [n for n, _ in r.views_rejected] == ["v3"]
    assert "reprojection rms" in r.views_rejected[0][1]
    assert "v3" not in r.views_used and abs(r.K[0, 0] / TRUE.fx - 1.0) < 5e-4


def test_scale_not_observable_without_camera_translation_is_held_and_said():
    r = _calibrate(make_views(fixed_centre=True, scale=1.0))
    assert not r.scale_estimated and r.target_scale == 1.0 and r.sigma["target_scale"] == 0.0
    assert any("scale not observable" in n for n in r.notes)


def test_near_square_on_views_at_one_distance_are_refused_as_degenerate():
    with pytest.raises(DegenerateCalibration, match="focal length not observable"):
        _calibrate(make_views(distance=(0.3, 0.3), tilt_deg=(0.0, 4.0), noise_px=0.05))


def test_bad_input_named():
    v = make_views(n=6)
    with pytest.raises(InputError, match="dist_model"):
        _calibrate(v, dist_model="fisheye")
    broken = [TargetView("a", v[0].image_points[:3], v[0].object_points[:3], v[0].T_B_E)] + v[1:]
    with pytest.raises(InputError, match="view a: 3 points, need >= 4"):
        _calibrate(broken)
    row = [TargetView("a", v[0].image_points[:5], v[0].object_points[:5], v[0].T_B_E)] + v[1:]
    with pytest.raises(InputError, match="view a: 5 points all on one line"):
        _calibrate(row)
    with pytest.raises(DegenerateCalibration, match="usable views"):
        _calibrate(v[:4])


def test_robot_pose_error_does_not_sink_k_it_is_taken_from_the_images():
    """Robot poses 0.3 mm / 0.03° off (a real arm): the joint fit's σ of fx, scaled by the chain's
    ~1 px residuals, used to exceed the limit, though the images fix fx well. K now comes from
    cv2.calibrateCamera on the same points, and the result says so."""
    rng = np.random.default_rng(5)
    views = []
    for v in make_views():
        d = np.eye(4)
        d[:3, :3] = Rotation.from_rotvec(rng.normal(0, math.radians(0.03), 3)).as_matrix()
        d[:3, 3] = rng.normal(0, 0.3e-3, 3)
        views.append(TargetView(v.name, v.image_points, v.object_points, v.T_B_E @ d, v.radii))
    r = _calibrate(views, max_chain_variance_ratio=1.5)  # as `trimule calibrate --dataset` asks
    assert r.k_source == "calibrateCamera" and r.image_sigma["residual_variance_ratio"] > 1.5
    assert any("K from cv2.calibrateCamera on the images alone" in n for n in r.notes)
    assert abs(r.K[0, 0] / TRUE.fx - 1.0) < 3 * r.sigma["fx"] / TRUE.fx + 1e-4
    assert r.image_sigma["fx_rel"] < 3e-3
    clean = _calibrate(make_views(), max_chain_variance_ratio=1.5)
    assert clean.k_source == "joint"  # exact robot poses: the joint fit with the chain
