"""Joint identification on simulated observations: the D-optimal pose set of station 0, synthetic
projections of the marker points with 0.02 px noise.

1. In-model draw (the identifiable parameters, X and the datum poses all off): the estimate is
   within its covariance (Mahalanobis distance against the chi-square quantile), the outlier view
   is listed, held-out views are predicted at the noise level.
2. The simulator's truth robot (`app.station.true_robot`, 0.5 mm RMS over the workspace, every
   geometric error it has, including those the camera cannot see): held-out views and the holes
   through the compensated joint targets, with and without identification.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from app.station.identify import MAX_VIEWS, IdentificationPlan, plan_identification
from app.station.planning import T_B_datum_nominal
from app.station.true_robot import draw_robot_errors
from robot.camera_mount import T_E_C_MOUNT
from robot.identification.compensate import compensated_joints
from robot.identification.estimate import Camera, View, identify, predict_views, project
from robot.identification.model import IdentificationModel, parameter_scales
from robot.job import drilling_trajectory
from vision.camera import PAPER_CAMERA
from vision.marker import DEFAULT_LAYOUT

MODEL = IdentificationModel()
CAMERA = Camera(PAPER_CAMERA.K, np.zeros(5))
POINTS = DEFAULT_LAYOUT.points_3d
NOISE_PX = 0.02


@lru_cache(maxsize=1)
def station_plan() -> IdentificationPlan:
    return plan_identification(0, T_E_C_MOUNT)


def _perturbed(T: np.ndarray, rng: np.random.Generator, metres: float, radians: float) -> np.ndarray:
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(rng.standard_normal(3) * radians).as_matrix()
    D[:3, 3] = rng.standard_normal(3) * metres
    return D @ T


def _observe(plan, k, T_B_E, X, datums, rng, name) -> View:
    candidate = plan.candidates[k]
    T_C_T = np.linalg.inv(X) @ np.linalg.inv(T_B_E) @ datums[candidate.datum]
    pixels, _, _ = project(POINTS @ T_C_T[:3, :3].T + T_C_T[:3, 3], CAMERA)
    pixels = pixels + rng.normal(0.0, NOISE_PX, pixels.shape)
    return View(candidate.joints.actuated, candidate.datum, POINTS, pixels, name, candidate.joints)


def test_pose_set_is_d_optimal_within_budget_and_spans_the_drilling_joints() -> None:
    plan = station_plan()
    assert len(plan.chosen) == MAX_VIEWS
    assert {plan.candidates[k].datum for k in plan.chosen} == {0, 1}
    assert plan.selection.log_det >= plan.selection.log_det_greedy
    # Measured: every joint's drilling range covered except rho1 (0.81) and l (0.89), whose
    # drilling values sit at the near end where the camera would be closer than its clip range.
    assert min(plan.coverage.values()) > 0.7, plan.coverage
    # Measured 77 s at 50 mm/s and 20 deg/s; the budget is 180 s.
    assert plan.robot_seconds < 180.0
    # A random 40 of the candidates carry less information than the D-optimal 40.
    from app.station.identify import _reduced_rows, candidate_rows
    from robot.identification.selection import information

    views, reduction = candidate_rows(MODEL, list(plan.candidates))
    rows = _reduced_rows(views, reduction, 2)
    rng = np.random.default_rng(0)
    ridge = 1e-9 * float(np.mean([np.trace(A.T @ A) for A in rows])) / rows[0].shape[1]
    for _ in range(5):
        pick = rng.choice(len(rows), MAX_VIEWS, replace=False)
        assert np.linalg.slogdet(information(rows, pick, ridge))[1] < plan.selection.log_det


def test_fewer_reachable_candidates_than_asked_plans_them_all_down_to_the_minimum() -> None:
    """Datums far from nominal can leave fewer reachable views than asked (the 100-trial study
    lost 6 of 300 identifications so): the plan takes them all, and refuses below the minimum."""
    from app.station.identify import MIN_TOUR_VIEWS

    plan = station_plan()
    few = [plan.candidates[k] for k in plan.chosen[:20]]
    smaller = plan_identification(0, T_E_C_MOUNT, count=MAX_VIEWS - 2, candidates=few)
    assert sorted(smaller.chosen) == list(range(20))
    with pytest.raises(ValueError, match=f"needs {MIN_TOUR_VIEWS}"):
        plan_identification(0, T_E_C_MOUNT, count=MAX_VIEWS - 2, candidates=few[: MIN_TOUR_VIEWS - 1])


def test_in_model_draw_is_recovered_within_its_covariance_and_the_outlier_is_listed() -> None:
    plan = station_plan()
    rng = np.random.default_rng(7)
    idx = list(plan.reduction.indices)
    delta = np.zeros(len(parameter_scales()))
    delta[idx] = rng.standard_normal(len(idx)) * parameter_scales()[idx] * 3.0
    X_true = _perturbed(T_E_C_MOUNT, rng, 0.5e-3, math.radians(0.05))
    nominal = [T_B_datum_nominal(0, j) for j in (0, 1)]
    datums = [_perturbed(T, rng, 3e-3, math.radians(0.2)) for T in nominal]
    views = []
    for k in plan.chosen:
        T_B_E = MODEL.tool_pose(plan.candidates[k].joints.actuated, delta, seed=plan.candidates[k].joints)
        views.append(_observe(plan, k, T_B_E, X_true, datums, rng, f"view{k}"))
    bad = views[5]
    views[5] = View(bad.q, bad.datum, bad.object_points, bad.image_points + 1.5, "bad", bad.seed)

    result = identify(MODEL, views, plan.reduction.identifiable, T_E_C_MOUNT, nominal, CAMERA, f_scale_px=0.1)
    assert [o.name for o in result.outliers] == ["bad"]
    assert 0.7 * NOISE_PX < result.rms_px < 1.3 * NOISE_PX
    error = (result.delta - delta)[idx]
    cov = result.covariance[: len(idx), : len(idx)]
    mahalanobis = float(error @ np.linalg.solve(cov, error))
    assert mahalanobis < chi2.ppf(0.999, len(idx)), mahalanobis
    assert np.all(np.abs(error) < 4.5 * result.sigma[idx])
    assert np.all(np.isnan(np.delete(result.sigma, idx)))

    held = [k for k in range(len(plan.candidates)) if k not in plan.chosen][::10]
    held_views = []
    for k in held:
        T_B_E = MODEL.tool_pose(plan.candidates[k].joints.actuated, delta, seed=plan.candidates[k].joints)
        held_views.append(_observe(plan, k, T_B_E, X_true, datums, rng, f"held{k}"))
    predicted = predict_views(MODEL, result, held_views)
    assert max(rms for _, rms in predicted) < 2.0 * NOISE_PX


def _hole_errors(result, errors, T_B_T_true) -> tuple[float, float]:
    """Worst in-plane hole error (mm) and worst normality (deg) of the drill waypoints."""
    worst_mm, worst_deg, C = 0.0, 0.0, None
    for waypoint in drilling_trajectory(0):
        if waypoint.kind != "drill":
            continue
        goal = result.T_B_T[0] @ waypoint.T_T_E
        target = compensated_joints(MODEL, result.delta, goal[:3, 3], goal[:3, 2], C_previous=C)
        assert target.tip_error < 1e-8
        C = target.joints.C
        T_T_E = np.linalg.inv(T_B_T_true) @ errors.tool_pose(target.joints.actuated, seed=target.joints)
        worst_mm = max(worst_mm, float(np.max(np.abs(T_T_E[:2, 3] - waypoint.T_T_E[:2, 3]))) * 1e3)
        worst_deg = max(worst_deg, math.degrees(math.acos(min(1.0, T_T_E[2, 2]))))
    return worst_mm, worst_deg


def test_simulator_truth_robot_held_out_views_and_holes() -> None:
    plan = station_plan()
    rng = np.random.default_rng(4)
    errors = draw_robot_errors(0.5e-3, rng)
    X0 = _perturbed(T_E_C_MOUNT, rng, 0.5e-3, math.radians(0.05))
    nominal = [T_B_datum_nominal(0, j) for j in (0, 1)]
    datums = [_perturbed(T, rng, 3e-3, math.radians(0.2)) for T in nominal]

    def observe(k: int, name: str) -> View:
        c = plan.candidates[k]
        return _observe(plan, k, errors.tool_pose(c.joints.actuated, seed=c.joints), T_E_C_MOUNT, datums, rng, name)

    views = [observe(k, f"view{k}") for k in plan.chosen]
    held = [observe(k, f"held{k}") for k in range(len(plan.candidates)) if k not in plan.chosen][::8]

    identified = identify(MODEL, views, plan.reduction.identifiable, X0, nominal, CAMERA, f_scale_px=0.1)
    without = identify(MODEL, views, (), X0, nominal, CAMERA, f_scale_px=0.1)
    held_id = max(rms for _, rms in predict_views(MODEL, identified, held))
    held_without = max(rms for _, rms in predict_views(MODEL, without, held))
    # Measured: 0.022 px identified, 0.047 px without (the views are local to the datums, where a
    # nominal robot with a re-fitted X and datums already explains much of the error).
    assert held_id < 0.04
    assert held_id < held_without
    hole_id, normal_id = _hole_errors(identified, errors, datums[0])
    hole_without, normal_without = _hole_errors(without, errors, datums[0])
    # Measured: 0.023 mm / 0.004 deg identified, 0.63 mm / 0.010 deg without. Over draws 3, 4, 5:
    # identified 0.038, 0.023, 0.062 mm, without 0.028, 0.63, 0.48 mm (draw 3 happens to leave
    # little for the datum fit to miss; identification is not better there).
    assert hole_id < 0.07
    assert hole_id < 0.5 * hole_without
    assert normal_id < 0.015


def test_print_scale_is_estimated_with_the_robot_and_its_jacobian_column_is_right() -> None:
    """Views measured against a print believed 0.12 % larger than it is (what the self-calibration
    took from the nominal robot's motion at station 0, seed 0): the scale unknown's analytic
    Jacobian column matches central differences, and the joint fit finds the true factor within
    its σ, through the strut encoders' metric motion (the robot parameters, X and datums free)."""
    from robot.identification.estimate import _Problem

    plan = station_plan()
    rng = np.random.default_rng(3)
    idx = list(plan.reduction.indices)
    delta = np.zeros(len(parameter_scales()))
    delta[idx] = rng.standard_normal(len(idx)) * parameter_scales()[idx] * 3.0
    nominal = [T_B_datum_nominal(0, j) for j in (0, 1)]
    datums = [_perturbed(T, rng, 3e-3, math.radians(0.2)) for T in nominal]
    believed = 1.0012
    views = []
    for k in plan.chosen:
        T_B_E = MODEL.tool_pose(plan.candidates[k].joints.actuated, delta, seed=plan.candidates[k].joints)
        v = _observe(plan, k, T_B_E, T_E_C_MOUNT, datums, rng, f"view{k}")
        views.append(View(v.q, v.datum, v.object_points * believed, v.image_points, v.name, v.seed))

    problem = _Problem(MODEL, views, idx, np.zeros(len(delta)), T_E_C_MOUNT, nominal, CAMERA, False, 1.0)
    some = list(range(6))
    x = np.zeros(problem.n)
    x[: len(idx)] = 0.5  # away from the start, so the column is checked at a general point
    x[problem.n_robot + 18] = 3.0  # the scale unknown (0.03 %)
    _, J = problem.evaluate(x, some, True)
    c, h = problem.n_robot + 18, 1e-4
    xp, xm = x.copy(), x.copy()
    xp[c] += h
    xm[c] -= h
    fd = (problem.evaluate(xp, some, False)[0] - problem.evaluate(xm, some, False)[0]) / (2 * h)
    assert np.max(np.abs(J[:, c] - fd)) < 1e-6 * np.max(np.abs(fd))

    result = identify(
        MODEL, views, plan.reduction.identifiable, T_E_C_MOUNT, nominal, CAMERA, f_scale_px=0.1, estimate_scale=True
    )
    assert result.sigma_target_scale is not None and result.sigma_target_scale < 1e-4
    assert abs(result.target_scale * believed - 1.0) < 4.0 * result.sigma_target_scale
    assert 0.7 * NOISE_PX < result.rms_px < 1.3 * NOISE_PX
