"""`vision.pose.fuse_views` on any planar target: exact synthetic projections from known poses
(several views, each seeing its own subset of the points) give back T_B_T to 1e-9, for circles
(ellipse-centre model) and corners (radius 0, which is the plain pinhole); its covariance is
the scatter's; distorted circle grids are fused from `vision.targets`' bending-corrected points."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vision.camera import PAPER_CAMERA
from vision.exceptions import InputError
from vision.pose import ellipse_centres, fuse_views, pose_matrix, project_centres
from vision.synth import look_at_pose
from vision.targets.pose import PointSet

CAM = PAPER_CAMERA
# A 6 x 4 grid, 25 mm pitch, origin at a corner like the OpenCV boards (frame T, z_T = 0).
J, I = np.divmod(np.arange(24), 6)
GRID = np.column_stack([I * 0.025, J * 0.025])
MIDDLE = pose_matrix(np.eye(3), [2.5 * 0.025, 1.5 * 0.025, 0.0])


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return pose_matrix(Rotation.random(random_state=rng).as_matrix(), rng.uniform(-1.0, 1.0, 3))


def _scene(rng: np.random.Generator, radius: float, views: int):
    """Truth T_B_T, per-view T_B_C, the per-view point subsets and their exact images."""
    T_B_T = _random_pose(rng)
    T_B_C, sets, images = [], [], []
    for _ in range(views):
        T_C_M = look_at_pose(
            rng.uniform(0.25, 0.4),
            np.radians(rng.uniform(10, 45)),
            rng.uniform(0, 2 * np.pi),
            rng.uniform(-np.pi, np.pi),
            (rng.uniform(-40, 40), rng.uniform(-30, 30)),
            CAM,
        )
        T_C_T = T_C_M @ np.linalg.inv(MIDDLE)
        ids = np.sort(rng.choice(len(GRID), size=int(rng.integers(6, len(GRID) + 1)), replace=False))
        pts = PointSet(GRID[ids], radius)
        T_B_C.append(T_B_T @ np.linalg.inv(T_C_T))
        sets.append(pts)
        images.append(ellipse_centres(T_C_T, CAM.K, pts))
    return T_B_T, T_B_C, sets, images


def _three_views(rng: np.random.Generator, pts: PointSet) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Truth T_B_T, three T_B_C 0.3 m away and 30° off the normal, and the exact images of ``pts``."""
    T_B_T = _random_pose(rng)
    T_B_C, images = [], []
    for k in range(3):
        T_C_T = look_at_pose(0.3, np.radians(30), 2.0 * k, 0.0, (0, 0), CAM) @ np.linalg.inv(MIDDLE)
        T_B_C.append(T_B_T @ np.linalg.inv(T_C_T))
        images.append(ellipse_centres(T_C_T, CAM.K, pts))
    return T_B_T, T_B_C, images


def _errors(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    rot = Rotation.from_matrix(T[:3, :3].T @ T_true[:3, :3]).magnitude()
    return float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), float(rot)


@pytest.mark.parametrize("radius", [0.0, 0.004])
def test_fuse_recovers_the_pose_from_exact_projections_of_each_views_subset(radius: float) -> None:
    rng = np.random.default_rng(11 if radius else 12)
    for trial in range(12):
        T_B_T, T_B_C, sets, images = _scene(rng, radius, views=int(rng.integers(2, 6)))
        # Start 2 mm / 0.5° off, or (every other trial) from the mean of the per-view PnP poses.
        start = None
        if trial % 2:
            start = T_B_T.copy()
            start[:3, :3] = (
                Rotation.from_rotvec(np.radians(0.5) * rng.normal(size=3) / np.sqrt(3)).as_matrix() @ start[:3, :3]
            )
            start[:3, 3] += 2e-3 * rng.normal(size=3) / np.sqrt(3)
        fused = fuse_views(T_B_C, images, CAM, sets, T_B_T_init=start)
        dt, dr = _errors(fused.T_B_T, T_B_T)
        assert dt < 1e-9 and dr < 1e-9, (trial, dt, dr)
        assert fused.rms_px.shape == (len(sets),) and np.all(fused.rms_px < 1e-6)
        assert fused.covariance.shape == (6, 6)


def test_radius_zero_is_the_plain_pinhole_and_circles_are_not() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        T_C_T = look_at_pose(
            0.3, np.radians(rng.uniform(10, 45)), rng.uniform(0, 6.3), rng.uniform(-3, 3), (30, -20), CAM
        )
        T_C_T = T_C_T @ np.linalg.inv(MIDDLE)
        corners = PointSet(GRID, 0.0)
        r, _ = cv2.Rodrigues(T_C_T[:3, :3])
        pinhole, _ = cv2.projectPoints(corners.points_3d, r, T_C_T[:3, 3], CAM.K, None)
        assert np.abs(ellipse_centres(T_C_T, CAM.K, corners) - pinhole.reshape(-1, 2)).max() < 1e-9
        # 4 mm circles at 0.3 m and 10–45° tilt: the ellipse centres sit visibly off the pinhole.
        circles = PointSet(GRID, 0.004)
        ecc = np.linalg.norm(ellipse_centres(T_C_T, CAM.K, circles) - project_centres(T_C_T, CAM.K, circles), axis=1)
        assert ecc.max() > 1e-3


def test_fuse_refuses_mismatched_points_and_boards_off_the_plane() -> None:
    rng = np.random.default_rng(5)
    _, T_B_C, sets, images = _scene(rng, 0.0, views=2)
    with pytest.raises(InputError, match=r"points_px\[1\] must be"):
        fuse_views(T_B_C, [images[0], images[1][:-1]], CAM, sets)
    with pytest.raises(InputError, match="2 views vs 1 point layouts"):
        fuse_views(T_B_C, images, CAM, sets[:1])
    with pytest.raises(InputError, match="2 poses vs 1 point sets"):
        fuse_views(T_B_C, images[:1], CAM, sets)
    bent = np.column_stack([GRID, np.zeros(len(GRID))])
    bent[7, 2] = 1e-4
    with pytest.raises(InputError, match="point 7 has z_T = 0.0001 m"):
        PointSet.from_points_3d(bent, 0.0, "board")
    flat = PointSet.from_points_3d(np.column_stack([GRID, np.zeros(len(GRID))]), 0.0)
    assert np.array_equal(flat.centres, GRID) and np.all(flat.radii == 0)


def test_fuse_of_one_set_for_every_view_matches_per_view_sets() -> None:
    # Our marker's call (one layout for all views) and a board's (one set per view) are one fit.
    rng = np.random.default_rng(8)
    full = PointSet(GRID, 0.003)
    _, T_B_C, exact = _three_views(rng, full)
    images = [p + rng.normal(0, 0.05, p.shape) for p in exact]
    one = fuse_views(T_B_C, images, CAM, full)
    each = fuse_views(T_B_C, images, CAM, [PointSet(GRID, 0.003) for _ in range(3)])
    assert np.allclose(one.T_B_T, each.T_B_T, atol=1e-12) and np.allclose(one.covariance, each.covariance)


def test_fuse_covariance_matches_the_scatter_of_noisy_fits() -> None:
    # 0.05 px noise on 3 views: the error (δθ, δt) of the fit, weighed by its own covariance, is
    # χ² with 6 degrees of freedom: mean 6 (± 0.35 over 100 trials; measured 5.83).
    rng = np.random.default_rng(9)
    full = PointSet(GRID, 0.003)
    T_B_T, T_B_C, exact = _three_views(rng, full)
    chi2 = []
    for _ in range(100):
        f = fuse_views(T_B_C, [p + rng.normal(0, 0.05, p.shape) for p in exact], CAM, full, T_B_T_init=T_B_T)
        e = np.r_[Rotation.from_matrix(f.T_B_T[:3, :3] @ T_B_T[:3, :3].T).as_rotvec(), f.T_B_T[:3, 3] - T_B_T[:3, 3]]
        chi2.append(e @ np.linalg.solve(f.covariance, e))
    assert 4.8 < np.mean(chi2) < 7.2, np.mean(chi2)


def test_fusing_distorted_circles_uses_the_bending_corrected_points() -> None:
    # Strong barrel distortion, large circles (test_vision_targets.test_distortion_is_handled): the
    # undistorted centroid of a circle's distorted image is not the ideal ellipse centre. The
    # points `estimate_target_pose` hands on (`TargetPose.ideal_px`) have that bending removed,
    # so their fusion lands where the views are; the merely undistorted centroids fuse off.
    from vision.camera import CameraModel, SensorModel
    from vision.synth import render_plane_view
    from vision.targets import TargetSpec, board_image, detect_target, estimate_target_pose, object_points

    cam = CameraModel.from_fovy(70.0, 960, 720)
    dist = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    spec = TargetSpec.from_json({"kind": "acircles", "cols": 4, "rows": 11, "spacing": 20}, 1e-3)
    pts = object_points(spec)
    mid = pose_matrix(np.eye(3), np.r_[(pts[:, :2].max(axis=0) + pts[:, :2].min(axis=0)) / 2, 0.0])
    img, A = board_image(spec, 1e-4)
    T_B_C, corrected, undistorted, sets = [], [], [], []
    for tilt, azimuth in ((20.0, 0.5), (25.0, 2.6), (20.0, 4.4)):
        T_C_T = look_at_pose(0.3, np.radians(tilt), azimuth) @ np.linalg.inv(mid)
        view = SensorModel(dist=tuple(dist)).apply(render_plane_view(img, A, T_C_T, cam, background=90), cam)
        pose = estimate_target_pose(detect_target(view, spec), spec, cam.K, dist)
        T_B_C.append(np.linalg.inv(T_C_T))  # B = T here: the truth is the identity
        corrected.append(pose.ideal_px)
        raw = detect_target(view, spec).image_points.reshape(-1, 1, 2)
        undistorted.append(cv2.undistortPoints(raw, cam.K, dist, P=cam.K).reshape(-1, 2))
        sets.append(pose.points)
    good = fuse_views(T_B_C, corrected, cam, sets).T_B_T
    bent = fuse_views(T_B_C, undistorted, cam, sets).T_B_T
    e_good, e_bent = (float(np.linalg.norm(T[:3, 3])) * 1e3 for T in (good, bent))
    # Measured: 0.0091 mm fused from the corrected points, 0.0437 mm from the undistorted centroids.
    assert e_good < 0.03 and e_bent > 3 * e_good, (e_good, e_bent)


def test_robust_fusion_leaves_out_the_view_it_does_not_explain() -> None:
    from vision.pose import OUTLIER_FLOOR_PX

    rng = np.random.default_rng(5)
    T_B_T, T_B_C, sets, images = _scene(rng, 0.004, views=6)
    noisy = [im + rng.normal(0.0, 0.01, im.shape) for im in images]  # detection noise, 0.01 px
    clean = fuse_views(T_B_C, noisy, CAM, sets, reject_outliers=True)
    assert clean.outliers == () and np.allclose(clean.T_B_T, fuse_views(T_B_C, noisy, CAM, sets).T_B_T)
    # One view's centres bent by 0.15 px (a lens model wrong in an image corner): left out.
    bent = list(noisy)
    bent[3] = noisy[3] + 0.15 * np.sign(noisy[3] - noisy[3].mean(axis=0))
    plain, robust = fuse_views(T_B_C, bent, CAM, sets), fuse_views(T_B_C, bent, CAM, sets, reject_outliers=True)
    assert robust.outliers == (3,) and len(robust.rms_px) == 5 and robust.rms_px.max() < OUTLIER_FLOOR_PX
    assert _errors(robust.T_B_T, T_B_T)[0] < 0.2 * _errors(plain.T_B_T, T_B_T)[0]  # measured 1.8 vs 24.7 µm
    # Two views cannot tell which one is wrong: both are kept.
    assert fuse_views(T_B_C[2:4], bent[2:4], CAM, sets[2:4], reject_outliers=True).outliers == ()
