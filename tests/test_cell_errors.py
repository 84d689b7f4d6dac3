"""The truth-side error model: levels and profiles parse or are refused by key; draws are seeded;
the true robot's NON-RIGID RMS error matches the requested level; the base offset is rigid and per
station; compliance, backlash and thermal drift move the executed pose as modelled; the markers sit
at their true placement; the true camera, print, light and depth behave as drawn; the ideal levels
reproduce the ideal station exactly."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.pipeline.compensate import theoretical_trajectory
from app.pipeline.datum import T_B_T_nominal
from app.station import ScenarioError, SimStation, load_scenario
from app.station.cell_errors import (
    KEYS,
    ErrorLevels,
    builtin_profiles,
    draw_cell_errors,
    load_profile,
    parse_errors,
)
from app.station.imaging import TrueImaging
from app.station.planning import plan_look_at
from app.station.scoring import executed_in_world
from app.station.true_robot import (
    ExecutionState,
    RobotExecution,
    gravity_B,
    joint_stiffness,
    tcp_nonrigid_rms_error,
    workspace_sample,
)
from robot.camera_mount import T_E_C_MOUNT
from robot.kinematics import TriMule
from vision.camera import PAPER_CAMERA
from vision.detect import detect_marker
from vision.marker import DEFAULT_LAYOUT

DESIGN_MINIMUM = {
    "robot_geometric_rms_mm": 0.05,
    "robot_repeatability_mm": 0.01,
    "robot_repeatability_deg": 0.001,
    "focal_error_pct": 1.0,
    "principal_point_px": 8,
    "distortion_k1": 0.05,
    "image_noise_grey": 1.5,
    "marker_scale_pct": 0.05,
    "depth_noise_mm_at_300": 0.5,
    "lighting_variation_pct": 20,
}
"""DESIGN.md "Error model": the realistic profile's minimum level per key."""

CITED = {
    "robot_base_offset_mm": 0.1,
    "robot_base_offset_deg": 0.01,
    "robot_stiffness_N_per_um": 2.0,
    "drill_thrust_N": 150.0,
    "thermal_drift_um_per_min": 1.0,
    "marker_placement_mm": 0.02,
    "marker_placement_deg": 0.005,
    "backlash_um": 2.0,
}
"""The second edition's keys at the levels notes/error-sources.md cites (the realistic profile may
be harsher, never softer; a stiffer robot is the softer model, so stiffness must not exceed it)."""


# ---------------------------------------------------------------------- levels and profiles


def test_profiles_ship_ideal_all_zero_and_realistic_at_least_design_minimum() -> None:
    assert {"ideal", "realistic"} <= set(builtin_profiles())
    name, ideal = load_profile("ideal")
    assert name == "ideal" and ideal.is_ideal and ideal == ErrorLevels()
    name, real = load_profile("realistic")
    assert name == "realistic"
    for key, minimum in DESIGN_MINIMUM.items():
        assert getattr(real, key) >= minimum, key
    assert all(getattr(real, k) > 0 for k in KEYS), "every source is on in the realistic profile"
    assert set(real.as_dict()) == set(KEYS)
    for key, cited in CITED.items():
        if key == "robot_stiffness_N_per_um":
            assert getattr(real, key) <= cited, key
        else:
            assert getattr(real, key) >= cited, key
    name, unc = load_profile("uncalibrated")
    assert name == "uncalibrated" and unc.robot_geometric_rms_mm == 0.5
    assert unc == ErrorLevels(**{**real.as_dict(), "robot_geometric_rms_mm": 0.5})


@pytest.mark.parametrize(
    ("table", "needle"),
    [
        ({"focal_error_pct": -1.0}, "errors.focal_error_pct"),
        ({"focal_error_pct": "1"}, "errors.focal_error_pct: expected a number"),
        ({"image_noise_grey": True}, "errors.image_noise_grey: expected a number"),
        ({"distortion_k1": float("nan")}, "errors.distortion_k1"),
        ({"principal_point_px": 1e6}, "errors.principal_point_px: = 1000000.0 is outside"),
        ({"focal_error": 1.0}, "errors.focal_error: unknown key"),
        ({"profile": "nonesuch"}, "errors.profile"),
        ({"profile": 3}, "errors.profile: expected"),
    ],
)
def test_bad_errors_table_is_refused_naming_the_key(table: dict, needle: str) -> None:
    with pytest.raises(ScenarioError, match="^here: ") as info:
        parse_errors(table, "here")
    assert needle in str(info.value)


def test_errors_table_in_a_scenario_file(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text('seed = 3\n[errors]\nprofile = "realistic"\nfocal_error_pct = 2.5\nimage_noise_grey = 0\n')
    sc = load_scenario(path)
    real = load_profile("realistic")[1]
    assert sc.errors.focal_error_pct == 2.5 and sc.errors.image_noise_grey == 0.0
    assert sc.errors.principal_point_px == real.principal_point_px
    assert sc.as_dict()["errors"]["focal_error_pct"] == 2.5
    assert sc.cell_errors() is not None and sc.cell_errors().seed == 3
    path.write_text("[errors]\nmarker_scale_pct = -0.1\n")
    with pytest.raises(ScenarioError, match=r"s\.toml: errors\.marker_scale_pct"):
        load_scenario(path)
    path.write_text("seed = 1\n")
    assert load_scenario(path).errors.is_ideal and load_scenario(path).cell_errors() is None


def test_bad_profile_files_are_refused_naming_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "p.toml"
    bad.write_text("[errors]\nfocal_error_pct = 1.0\nvignetting = 3\n")
    with pytest.raises(ScenarioError, match=r"p\.toml: errors\.vignetting: unknown key"):
        load_profile(str(bad))
    bad.write_text("focal_error_pct = [1]\n")
    with pytest.raises(ScenarioError, match=r"errors\.focal_error_pct: expected a number"):
        load_profile(str(bad))
    bad.write_text("focal_error_pct = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_profile(str(bad))
    bad.write_text('profile = "realistic"\n')  # profiles do not chain
    with pytest.raises(ScenarioError, match=r"errors\.profile: unknown key"):
        load_profile(str(bad))
    with pytest.raises(ScenarioError, match="not a built-in profile"):
        load_profile("no-such-profile")
    good = tmp_path / "mine.toml"
    good.write_text("focal_error_pct = 0.3\n")
    assert load_profile(str(good)) == ("mine", ErrorLevels(focal_error_pct=0.3))


def test_only_and_scaled_switch_and_scale_sources() -> None:
    real = load_profile("realistic")[1]
    only = real.only("focal_error_pct")
    assert only.focal_error_pct == real.focal_error_pct and only.as_dict()["image_noise_grey"] == 0.0
    assert real.scaled(2.0).principal_point_px == 2 * real.principal_point_px
    assert real.scaled(0.0).is_ideal
    with pytest.raises(ScenarioError, match="errors.nope"):
        real.only("nope")
    # the thrust deflects the robot only through its compliance: alone it keeps the stiffness on
    thrust = real.only("drill_thrust_N")
    assert thrust.drill_thrust_N == real.drill_thrust_N
    assert thrust.robot_stiffness_N_per_um == real.robot_stiffness_N_per_um and thrust.backlash_um == 0.0


# ---------------------------------------------------------------------- draws


def test_same_levels_and_seed_give_the_same_draw_and_another_seed_another() -> None:
    real = load_profile("realistic")[1]
    a, b, c = draw_cell_errors(real, 5), draw_cell_errors(real, 5), draw_cell_errors(real, 6)
    assert a.summary() == b.summary() and a.camera == b.camera and a.marker.bow_m == b.marker.bow_m
    assert np.array_equal(a.robot.delta, b.robot.delta)
    assert a.photometry(3) == b.photometry(3) and a.photometry(3) != a.photometry(4)
    assert a.summary() != c.summary() and not np.array_equal(a.robot.delta, c.robot.delta)
    # drawn within the levels
    assert abs(a.camera.focal_scale - 1.0) <= real.focal_error_pct / 100
    assert max(map(abs, a.camera.principal_point_px)) <= real.principal_point_px
    assert abs(a.marker.scale - 1.0) <= real.marker_scale_pct / 100
    assert max(a.marker.bow_m.values()) <= real.marker_flatness_mm * 1e-3
    # a source alone has the value it has with every other source on (error budgets rely on it)
    assert draw_cell_errors(real.only("focal_error_pct"), 5).camera.focal_scale == a.camera.focal_scale
    assert draw_cell_errors(real.only("marker_scale_pct"), 5).marker.scale == a.marker.scale
    assert draw_cell_errors(real.only("distortion_p12"), 5).camera.p2 == a.camera.p2 != 0.0
    alone = draw_cell_errors(real.only("robot_geometric_rms_mm"), 5).robot
    assert np.array_equal(alone.delta, a.robot.delta)


@pytest.mark.parametrize("level_mm", [0.05, 0.5])
def test_robot_geometric_error_has_the_requested_nonrigid_rms_over_the_workspace(level_mm: float) -> None:
    # The level is the RMS after the best rigid fit. On 200 poses independent of the scaling
    # sample it is 0.93..1.07 x the level (3 draws); the raw RMS is 3-5x the level (the draw's
    # rigid part, which datum compensation removes).
    poses = workspace_sample(200, seed=99)
    for seed in range(3):
        robot = draw_cell_errors(ErrorLevels(robot_geometric_rms_mm=level_mm), seed).robot
        assert robot.nonrigid_rms_mm == pytest.approx(level_mm, rel=1e-5)
        nonrigid = tcp_nonrigid_rms_error(robot, poses) * 1e3
        assert 0.8 * level_mm < nonrigid < 1.25 * level_mm, (seed, nonrigid)
        err = [np.linalg.norm(robot.tool_pose(js.actuated, seed=js)[:3, 3] - tip) for js, tip in poses]
        raw = math.sqrt(np.mean(np.square(err))) * 1e3
        assert raw > 1.5 * nonrigid and robot.rms_mm == pytest.approx(raw, rel=0.25), (seed, raw)


def test_base_offset_is_rigid_and_drawn_per_station_and_moves_the_true_base() -> None:
    levels = ErrorLevels(robot_base_offset_mm=0.1, robot_base_offset_deg=0.01)
    errors = draw_cell_errors(levels, 7)
    offsets = [errors.base_offset(k) for k in range(4)]
    t = np.array([o[:3, 3] for o in offsets]) * 1e3
    assert np.all(np.abs(t) < 0.5) and len({tuple(np.round(v, 9)) for v in t}) == 4  # four independent draws
    assert np.allclose(offsets[0][:3, :3] @ offsets[0][:3, :3].T, np.eye(3))
    with SimStation(1, seed=7, errors=errors) as st:
        gt = st.truth()
        assert np.allclose(gt.T_W_B_true, gt.T_W_B_nominal @ gt.deviation.matrix @ offsets[1])


def test_compliance_deflects_under_weight_everywhere_and_under_thrust_when_drilling() -> None:
    robot = TriMule()
    k = joint_stiffness(2.0e6)  # 2 N/um in the weakest direction, workspace mean
    loaded = RobotExecution(robot, None, stiffness=k, gravity_N=gravity_B(), thrust_N=150.0)
    rigid = RobotExecution(robot, None)
    poses = [js for js, _ in workspace_sample(12, seed=5)]
    sag = np.array([(loaded.execute(js) - rigid.execute(js))[:3, 3] for js in poses]) * 1e6
    push = np.array([(loaded.execute(js, drilling=True) - loaded.execute(js))[:3, 3] for js in poses]) * 1e6
    # The weight (294 N) and the thrust (150 N) over a >= 2 N/um tip: at most ~150 and ~75 um
    # (measured sag 30-45 um, thrust 5-25 um); both depend on the pose.
    assert 5 < np.linalg.norm(sag, axis=1).min() and np.linalg.norm(sag, axis=1).max() < 160
    assert 1 < np.linalg.norm(push, axis=1).min() and np.linalg.norm(push, axis=1).max() < 80
    assert np.ptp(sag, axis=0).max() > 3  # pose-dependent: it does not cancel between poses
    axes = np.array([robot.tool_pose(js)[:3, 2] for js in poses])
    assert np.all(np.sum(push * axes, axis=1) < 0)  # the work pushes the tool back along -z_E


def test_backlash_shifts_a_reversing_strut_and_drift_grows_with_time() -> None:
    robot = TriMule()
    ex = RobotExecution(robot, None, backlash_m=2e-6, drift_m_per_s=np.array([1e-6 / 60, 0.0, 0.0]))
    a, b = [js for js, _ in workspace_sample(2, seed=8)]
    state = ExecutionState()
    state = ex.advance(state, a)
    forward = ex.advance(state, b)  # arrived at b from a
    back = ex.advance(ex.advance(forward, a), b)  # a -> b -> a -> b: same direction as `forward`
    assert np.array_equal(forward.direction, back.direction)
    T_from_a = ex.execute(b, state=state)
    # the same commanded pose reached from the other side of every strut lands elsewhere
    other = ExecutionState(b.actuated + np.array([1e-3, 1e-3, 1e-3, 0.0, 0.0]), np.zeros(5))
    T_from_other = ex.execute(b, state=other)
    shift = np.linalg.norm(T_from_a[:3, 3] - T_from_other[:3, 3]) * 1e6
    assert 0.5 < shift < 10, shift  # a few um for 2 um of strut backlash
    # thermal drift: v * t, in B
    later = ex.execute(b, state=state, time_s=600.0)
    assert np.allclose((later - T_from_a)[:3, 3], [10e-6, 0.0, 0.0], atol=1e-12)


def test_markers_sit_at_their_true_placement_and_the_holes_where_the_job_has_them() -> None:
    import mujoco

    from app.station.station import marker_poses_W
    from robot.job import T_W_P, T_P_datum

    levels = ErrorLevels(marker_placement_mm=0.02, marker_placement_deg=0.005)
    errors = draw_cell_errors(levels, 9)
    true_W = marker_poses_W(errors)
    for key in ((0, 0), (2, 1)):
        E = errors.marker.placement_of(key)
        assert 1e-7 < np.linalg.norm(E[:3, 3]) < 2e-4 and not np.array_equal(E, np.eye(4))
        assert np.allclose(true_W[key], T_W_P @ T_P_datum(*key) @ E)

    def geom_pose(st: SimStation, name: str) -> np.ndarray:
        gid = mujoco.mj_name2id(st.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        T = np.eye(4)
        T[:3, :3] = st.data.geom_xmat[gid].reshape(3, 3)
        T[:3, 3] = st.data.geom_xpos[gid]
        return T

    with SimStation(2, seed=9) as st:
        nominal_marker, nominal_hole = geom_pose(st, "marker2_1"), geom_pose(st, "hole2_1")
    with SimStation(2, seed=9, errors=errors) as st:
        gt = st.truth()
        moved = geom_pose(st, "marker2_1") @ np.linalg.inv(nominal_marker)
        # the scene's marker moved by exactly the true-vs-nominal placement; the hole did not move
        assert np.allclose(moved, gt.T_W_T[(2, 1)] @ np.linalg.inv(T_W_P @ T_P_datum(2, 1)), atol=1e-9)
        assert np.allclose(geom_pose(st, "hole2_1"), nominal_hole, atol=1e-12)


# ---------------------------------------------------------------------- the station with errors


def _view(station: SimStation) -> None:
    plan = plan_look_at(T_B_T_nominal(0), 0.30, math.radians(30), math.pi, T_E_C_MOUNT)
    station.set_joints(plan.joints)


def test_ideal_levels_reproduce_the_ideal_station_exactly() -> None:
    ideal = draw_cell_errors(ErrorLevels(), 0)
    path = theoretical_trajectory(0)[1]
    captures = []
    for errors in (None, ideal):
        with SimStation(0, seed=0, errors=errors) as st:
            _view(st)
            cap, gt = st.capture_with_truth()
            captures.append((cap, gt))
            assert np.array_equal(gt.executed_B(path), path)
            assert np.array_equal(gt.T_B_E_true, cap.T_B_E) and gt.camera_true == cap.camera
    (a, ga), (b, gb) = captures
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    assert np.array_equal(ga.T_W_C, gb.T_W_C)


def test_true_robot_holds_the_camera_and_executes_the_path() -> None:
    levels = ErrorLevels(robot_geometric_rms_mm=0.05, robot_repeatability_mm=0.01, robot_repeatability_deg=0.001)
    errors = draw_cell_errors(levels, 4)
    with SimStation(0, seed=4, errors=errors) as st:
        _view(st)
        cap, gt = st.capture_with_truth()
        # The controller reports nominal FK; the camera sits where the TRUE robot holds it.
        assert np.array_equal(cap.T_B_E, TriMule().tool_pose(cap.joints))
        assert np.abs(gt.T_W_B_true @ gt.T_B_E_true @ gt.T_E_C - gt.T_W_C).max() < 1e-9
        off = np.linalg.norm(gt.T_B_E_true[:3, 3] - cap.T_B_E[:3, 3]) * 1e3
        assert 0.005 < off < 1.0, off  # raw error: the non-rigid 0.05 mm plus the draw's rigid part
        # Every move is a new execution: the same joints again land elsewhere (repeatability).
        st.set_joints(cap.joints)
        again = st.truth().T_B_E_true
        assert 0 < np.linalg.norm(again[:3, 3] - gt.T_B_E_true[:3, 3]) * 1e3 < 0.2
    path = theoretical_trajectory(0)[1]
    done = gt.executed_B(path, key=0)
    assert np.array_equal(done, gt.executed_B(path, key=0)), "seeded by (trial, key)"
    assert not np.array_equal(done, gt.executed_B(path, key=1))
    dev = np.linalg.norm(done[:, :3, 3] - path[:, :3, 3], axis=1) * 1e3
    assert 0.005 < dev.max() < 1.0
    assert np.allclose(executed_in_world(path, gt), gt.T_W_B_true @ done)


def test_true_camera_and_print_are_what_the_images_show() -> None:
    # Exaggerated print errors so that they stand out of the centroid's ~0.1 px perspective bias.
    levels = ErrorLevels(
        focal_error_pct=1.0, principal_point_px=8, distortion_k1=0.05, marker_scale_pct=2.0, marker_flatness_mm=2.0
    )
    errors = draw_cell_errors(levels, 1)
    with SimStation(0, seed=1, errors=errors) as st:
        _view(st)
        cap, gt = st.capture_with_truth()
    assert cap.camera == PAPER_CAMERA, "the capture carries the nominal camera only"
    assert gt.camera_true != cap.camera and gt.marker_scale == errors.marker.scale
    det = detect_marker(cap.rgb, cap.camera)
    T_C_T = np.linalg.inv(gt.T_W_C) @ gt.T_W_T[(0, 0)]

    def in_image(points_T: np.ndarray, camera) -> np.ndarray:
        p = (T_C_T @ np.column_stack([points_T, np.ones(len(points_T))]).T).T[:, :3]
        return np.abs(det.centres_px - camera.project(p)).max()

    true_points = errors.marker.points_T((0, 0), DEFAULT_LAYOUT.points_3d, DEFAULT_LAYOUT.plate_size)
    # measured: 0.13 px for the truth, 5-8 px for the nominal camera, 0.9 px for the nominal print
    truth_px = in_image(true_points, gt.camera_true)
    assert truth_px < 0.3
    assert in_image(true_points, cap.camera) > 2.0
    assert in_image(DEFAULT_LAYOUT.points_3d, gt.camera_true) > max(0.5, 3 * truth_px)


def test_image_noise_on_the_grey_image_has_the_stated_sigma() -> None:
    sigma = 1.5
    errors = draw_cell_errors(ErrorLevels(image_noise_grey=sigma), 0)
    with SimStation(0, seed=0, errors=errors) as st:
        _view(st)
        grey = [cv2.cvtColor(st.capture().rgb, cv2.COLOR_RGB2GRAY).astype(float) for _ in range(2)]
        ideal = cv2.cvtColor(st.render_ideal(depth=False)[0], cv2.COLOR_RGB2GRAY).astype(float)
    mid = (slice(100, 400), slice(100, 400))
    diff = (grey[0] - grey[1])[mid]
    # two independent draws, each rounded to integers: var = 2 (σ² + 1/12)
    assert np.std(diff) == pytest.approx(math.sqrt(2 * (sigma**2 + 1 / 12)), rel=0.05)
    assert abs(np.mean(grey[0][mid] - ideal[mid])) < 0.1


def test_light_vignetting_defocus_change_the_image_as_drawn() -> None:
    levels = ErrorLevels(lighting_variation_pct=20, vignetting_pct=15, defocus_blur_px=0.5)
    errors = draw_cell_errors(levels, 2)
    with SimStation(0, seed=2, errors=errors) as st:
        _view(st)
        img = st.capture().rgb.astype(float)
        ideal = st.render_ideal(depth=False)[0].astype(float)
    light = errors.photometry(1)
    assert 0.8 <= light.gain <= 1.2 and light.vignetting == 0.15
    ratio_centre = img[240:272, 240:272].mean() / ideal[240:272, 240:272].mean()
    ratio_corner = img[:24, :24].mean() / ideal[:24, :24].mean()
    assert ratio_centre == pytest.approx(light.gain, rel=0.05)
    assert ratio_corner < ratio_centre * 0.93  # the corner loses ~15 %


def test_depth_noise_grows_with_z_squared_and_is_quantised() -> None:
    levels = ErrorLevels(depth_noise_mm_at_300=0.5, depth_quantisation_mm_at_300=0.1)
    imaging = TrueImaging(PAPER_CAMERA, PAPER_CAMERA, draw_cell_errors(levels, 0).camera, levels)
    rng = np.random.default_rng(0)
    for z0 in (0.3, 0.45):
        z = np.full((400, 400), z0, dtype=np.float32)
        out = imaging.depth(z, rng).astype(float)
        assert np.std(out) * 1e3 == pytest.approx(0.5 * (z0 / 0.3) ** 2, rel=0.05)
        assert abs(np.mean(out) - z0) * 1e3 < 0.02
        d = out - z0  # stereo-like: neighbours share most of their error (measured 0.89 at 1.5 px)
        assert np.corrcoef(d[:, :-1].ravel(), d[:, 1:].ravel())[0, 1] > 0.7
        steps = np.diff(np.unique(out))
        assert np.median(steps) * 1e3 == pytest.approx(0.1 * (z0 / 0.3) ** 2, rel=0.05)
    far = np.full((4, 4), 0.6, dtype=np.float32)
    assert np.array_equal(imaging.depth(far, rng), far), "no return stays exactly 'far'"


def test_realistic_depth_never_is_the_exact_z_buffer() -> None:
    errors = draw_cell_errors(load_profile("realistic")[1], 0)
    with SimStation(0, seed=0, errors=errors) as st:
        _view(st)
        z = st.capture().depth
    seen = z < 0.6
    assert seen.mean() > 0.5
    # distinct noisy values everywhere the sensor saw something (not a smooth z-buffer)
    assert np.mean(np.abs(np.diff(z[seen].astype(float)))) > 1e-4


def test_render_with_an_errors_table_records_the_draw_in_ground_truth_only(tmp_path: Path) -> None:
    import json

    from app.station import render_scenario

    path = tmp_path / "s.toml"
    path.write_text(
        "seed = 2\n[views]\ncount = 1\n[errors]\nfocal_error_pct = 1.0\nprincipal_point_px = 8\n"
        "robot_geometric_rms_mm = 0.05\n"
    )
    out = render_scenario(path, tmp_path / "out", progress=None)
    scene = json.loads((out / "scene.json").read_text())
    assert scene["intrinsics"]["K"] == PAPER_CAMERA.K.tolist(), "the export's camera is the nominal one"
    err = scene["ground_truth"]["errors"]
    assert err["levels"]["focal_error_pct"] == 1.0 and err["camera_true"]["K"] != scene["intrinsics"]["K"]
    assert err["draw"] == draw_cell_errors(load_scenario(path).errors, 2).summary()
    view = scene["views"][0]
    off = np.linalg.norm(np.array(view["ground_truth"]["T_B_E_true"])[:3, 3] - np.array(view["T_B_E"])[:3, 3])
    assert 0 < off < 5e-4


class _Sealed:
    """Stands in for `GroundTruth`: any attribute access fails the test."""

    def __getattribute__(self, name: str):
        raise AssertionError(f"the measurement path read ground truth: .{name}")


def test_measurement_path_reads_no_truth_with_errors_on(monkeypatch: pytest.MonkeyPatch) -> None:
    from app.pipeline.compensate import fit_compensation
    from app.station.calibration import T_E_C_DESIGN, collect_and_solve, plan_views
    from app.station.scoring import score_case
    from app.study.paper_tables import measure_plate
    from robot.track import PAPER_CASES

    # Every source of the realistic profile: self-calibrate (K, dist, X, marker scale), measure
    # both datums with the calibrated camera, fit M with the truth sealed; then score with the truth.
    levels = load_profile("realistic")[1]
    with SimStation(2, deviations={2: PAPER_CASES["case-c"]}, seed=3, errors=draw_cell_errors(levels, 3)) as st:
        with monkeypatch.context() as m:
            m.setattr(SimStation, "truth", lambda self: _Sealed())
            cal = collect_and_solve(st, plan_views(16, 3), T_E_C_DESIGN)
            views = measure_plate(st, cal.X, intrinsics=cal.intrinsics())
            fit = fit_compensation([v.measurement for v in views])
        score = score_case(2, fit.M, st.truth())
    worst = max(max(h.after_mm) for h in score.holes)
    assert worst < 0.1, worst  # measured 0.040 mm (seed 3, every source); the ideal station gives ~0.006 mm


def test_the_drilling_path_is_scored_as_the_controller_runs_it() -> None:
    """The score executes the WHOLE path (approach and retract included, the wrist continuous
    through them), the thrust on the drill poses only; the drill poses alone once took the
    wrist's other branch near A = 0 (study trial 47, S1: 0.91 mm for a 0.024 mm path)."""
    from app.station.scoring import executed_drilling_path, score_path
    from robot.job import drilling_trajectory

    levels = ErrorLevels(robot_geometric_rms_mm=0.5, robot_stiffness_N_per_um=2.0, drill_thrust_N=150.0)
    with SimStation(1, seed=5, errors=draw_cell_errors(levels, 5)) as st:
        _view(st)
        gt = st.truth()
    labels, path = theoretical_trajectory(1)
    whole = executed_drilling_path(1, path, gt, key=1)
    drill = [i for i, label in enumerate(labels) if label.endswith("drill")]
    assert [w.kind for w in drilling_trajectory(1)] == [label.split()[-1] for label in labels]
    score = score_path(1, path, gt)
    from robot.job import T_W_P, T_P_datum

    intended_W = np.array([T_W_P @ T_P_datum(1) @ w.T_T_E for w in drilling_trajectory(1)])[drill]
    R_B_W = np.asarray(gt.T_W_B_nominal)[:3, :3].T
    after = np.abs((whole[drill, :3, 3] - intended_W[:, :3, 3]) @ R_B_W.T) * 1e3
    assert np.allclose([h.after_mm for h in score.holes], after)
    # Only the drill poses carry the thrust: the approach differs from a drilling-everywhere run.
    slots = [w.hole - 1 for w in drilling_trajectory(1)]
    everywhere = gt.T_W_B_true @ gt.executed_B(path, 1, drilling=True, slots=slots)
    assert np.allclose(everywhere[drill], whole[drill], atol=1e-12)
    assert not np.allclose(everywhere[0], whole[0], atol=1e-9)
