"""The simulated station renders what its ground truth says: projection, depth, loop closure, threads.

Reference values are computed independently of MuJoCo: circle centres through the exact conic
projection (the image of a circle is an ellipse whose centre is NOT the projected circle centre),
depth by intersecting each pixel's ray with the analytic plate and marker planes.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.station import SimStation, StationError, StationThread
from app.station.planning import T_B_datum_nominal, marker_in_view, plan_camera_pose, plan_look_at, plan_views
from app.station.scene import PAPER_THICKNESS
from robot.job import HOLE_DIAMETER, PLATE_SIZE, T_W_P, T_P_datum, T_P_plate, holes_T
from robot.kinematics import TriMule, tool_axis_from_angles
from robot.mjcf import connect_residual, robot_mjcf, set_joint_qpos
from robot.track import PAPER_CASES, STATION_X, T_W_B_nominal
from vision.camera import SensorModel
from vision.marker import DEFAULT_LAYOUT

D_CASE = PAPER_CASES["case-c"]
# (distance m, tilt deg, azimuth deg): square-on, oblique near, oblique far.
VIEWS = ((0.35, 0.0, 0.0), (0.27, 30.0, 100.0), (0.45, 35.0, 200.0))


@pytest.fixture(scope="module")
def station():
    st = SimStation(0, deviations={0: D_CASE}, seed=1)
    yield st
    st.close()


def _T_B_T(st: SimStation, datum: int = 0) -> np.ndarray:
    truth = st.truth()
    return np.linalg.inv(truth.T_W_B_nominal) @ truth.T_W_T[(st.station, datum)]


def _look(st: SimStation, d: float, tilt_deg: float, az_deg: float) -> None:
    plan = plan_look_at(_T_B_T(st), d, math.radians(tilt_deg), math.radians(az_deg), st.truth().T_E_C)
    st.set_joints(plan.joints)


def ellipse_centre(K: np.ndarray, T_C_T: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Centre of the image ellipse of a circle on the marker plane: the dual conic H Q* H^T."""
    H = K @ np.column_stack([T_C_T[:3, 0], T_C_T[:3, 1], T_C_T[:3, 3]])
    S = np.eye(3)
    S[:2, 2] = centre
    dual = H @ S @ np.diag([1.0, 1.0, -1.0 / radius**2]) @ S.T @ H.T
    return dual[:2, 2] / dual[2, 2]


def grey_centroid(grey: np.ndarray, K: np.ndarray, T_C_T: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Grey-weighted centroid of a dark circle: weights (paper level - grey) over the pixels whose
    ray meets the marker plane within radius + 2.5 mm of the centre; the paper level is the median
    of the 2.5-4.5 mm ring around it. Only the ROI uses the pose; the centre comes from the image."""
    H = K @ np.column_stack([T_C_T[:3, 0], T_C_T[:3, 1], T_C_T[:3, 3]])
    guess = ellipse_centre(K, T_C_T, centre, radius)
    half = 45
    x0, y0 = int(guess[0]) - half, int(guess[1]) - half
    yy, xx = np.mgrid[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1]
    P = np.linalg.solve(H, np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)]))
    dist = np.linalg.norm((P[:2] / P[2]).T - centre, axis=1).reshape(xx.shape)
    roi = grey[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1].astype(float)
    paper = np.median(roi[(dist > radius + 2.5e-3) & (dist < radius + 4.5e-3)])
    w = np.clip(paper - roi, 0.0, None) * (dist <= radius + 2.5e-3)
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


@pytest.mark.parametrize("view", VIEWS)
def test_circle_centres_project_through_K_and_true_pose(station: SimStation, view: tuple[float, float, float]) -> None:
    _look(station, *view)
    capture, truth = station.capture_with_truth()
    T_C_T = truth.T_C_T(0)
    K = capture.camera.K
    assert marker_in_view(T_C_T, capture.camera, DEFAULT_LAYOUT, margin_px=5.0, margin_z=0.005)
    grey = capture.rgb[:, :, 0]
    errors = np.array(
        [
            grey_centroid(grey, K, T_C_T, c, r) - ellipse_centre(K, T_C_T, c, r)
            for c, r in zip(DEFAULT_LAYOUT.centres, DEFAULT_LAYOUT.radii, strict=True)
        ]
    )
    assert np.abs(errors).max() < 0.05, f"max centre error {np.abs(errors).max():.4f} px at view {view}"


def test_depth_is_metric_z_of_the_plate_and_marker_planes(station: SimStation) -> None:
    _look(station, 0.30, 25.0, 60.0)
    capture, truth = station.capture_with_truth()
    cam = capture.camera
    T_C_P = np.linalg.inv(truth.T_W_C) @ T_W_P
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)  # z = 1
    n, p0 = T_C_P[:3, 2], T_C_P[:3, 3]

    def hit(offset_z: float) -> tuple[np.ndarray, np.ndarray]:
        """z-depth of the plane z_P = offset_z along each ray, and where the ray meets it in P."""
        z = (n @ (p0 + offset_z * n)) / (rays @ n)
        X_C = rays * z[..., None]
        X_P = (np.linalg.inv(T_C_P) @ np.concatenate([X_C, np.ones_like(z)[..., None]], -1)[..., None])[..., :3, 0]
        return z, X_P

    z_marker, at = hit(0.0)  # the printed face is the datum plane
    z_plate, _ = hit(PAPER_THICKNESS)  # the steel face is the paper's thickness behind it
    k = capture.station
    margin = 1.5e-3
    on_marker = np.zeros(z_marker.shape, bool)
    for j in (0, 1):
        o = T_P_datum(k, j)[:2, 3]
        half = np.asarray(DEFAULT_LAYOUT.plate_size) / 2 - margin
        on_marker |= np.all(np.abs(at[..., :2] - o) < half, axis=-1)
    plate_half = np.asarray(PLATE_SIZE[:2]) / 2 - margin
    on_plate = np.all(np.abs(at[..., :2] - T_P_plate(k)[:2, 3]) < plate_half, axis=-1)
    near_marker = np.zeros_like(on_plate)
    for j in (0, 1):
        o = T_P_datum(k, j)[:2, 3]
        near_marker |= np.all(np.abs(at[..., :2] - o) < np.asarray(DEFAULT_LAYOUT.plate_size) / 2 + margin, axis=-1)
    holes = (T_P_datum(k, 0) @ np.column_stack([holes_T(k), np.ones(4)]).T)[:2].T
    near_hole = np.zeros_like(on_plate)
    for h in holes:
        near_hole |= np.linalg.norm(at[..., :2] - h, axis=-1) < HOLE_DIAMETER / 2 + margin
    on_steel = on_plate & ~near_marker & ~near_hole
    assert on_marker.sum() > 5000 and on_steel.sum() > 5000
    err_marker = np.abs(capture.depth[on_marker] - z_marker[on_marker]).max()
    err_steel = np.abs(capture.depth[on_steel] - z_plate[on_steel]).max()
    assert err_marker < 1e-5 and err_steel < 1e-5, (err_marker, err_steel)


def test_ground_truth_is_the_frame_chain(station: SimStation) -> None:
    _look(station, 0.40, 15.0, -30.0)
    capture, truth = station.capture_with_truth()
    np.testing.assert_allclose(capture.T_B_E, station.robot.tool_pose(capture.joints), atol=1e-12)
    np.testing.assert_allclose(truth.T_W_B_true, T_W_B_nominal(0) @ D_CASE.matrix, atol=1e-12)
    chain = truth.T_W_B_true @ capture.T_B_E @ truth.T_E_C
    np.testing.assert_allclose(truth.T_W_C, chain, atol=1e-9)
    np.testing.assert_allclose(truth.T_W_T[(0, 0)], T_W_P @ T_P_datum(0, 0), atol=1e-12)
    assert not hasattr(capture, "deviation") and not hasattr(capture, "T_W_C")


def test_loop_residual_below_1e_9_in_every_ik_pose(station: SimStation) -> None:
    robot = TriMule()
    rng = np.random.default_rng(5)
    ws = robot.params.workspace
    poses = []
    for _ in range(60):
        r, phi = 0.9 * ws.radius * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        tip = np.array([r * math.cos(phi), r * math.sin(phi), rng.uniform(*ws.z)])
        axis = tool_axis_from_angles(rng.uniform(0, 0.9 * ws.max_tilt), rng.uniform(-math.pi, math.pi))
        poses.append(robot.inverse(tip, axis))
    for k in range(len(STATION_X)):
        station.move_to(k)
        T_B_T = _T_B_T(station)
        poses += [plan.joints for _, plan in plan_views(T_B_T, 4, station.truth().T_E_C, seed=k)]
    worst = 0.0
    for joints in poses:
        worst = max(worst, station.set_joints(joints))
    station.move_to(0)
    assert worst < 1e-9
    bad = dataclasses.replace(poses[0], theta1=poses[0].theta1 + 0.05)
    before = station.joints
    with pytest.raises(StationError, match="residual"):
        station.set_joints(bad)
    assert station.joints == before


def test_relocation_applies_the_station_deviation(station: SimStation) -> None:
    station.move_to(2)
    D2 = station.deviation_for(2)
    truth = station.truth()
    np.testing.assert_allclose(truth.T_W_B_true, T_W_B_nominal(2) @ D2.matrix, atol=1e-9)
    assert truth.deviation == D2 and D2 != station.deviation_for(3)
    base = station.data.body("base")
    np.testing.assert_allclose(base.xpos, truth.T_W_B_true[:3, 3], atol=1e-12)
    np.testing.assert_allclose(base.xmat.reshape(3, 3), truth.T_W_B_true[:3, :3], atol=1e-9)
    station.move_to(0)
    assert station.truth().deviation == D_CASE


def test_renderer_belongs_to_one_thread(station: SimStation) -> None:
    station.capture()
    errors: list[Exception] = []
    t = threading.Thread(target=lambda: errors.append(_catch(station.capture)))
    t.start()
    t.join()
    assert isinstance(errors[0], StationError)
    with StationThread(lambda: SimStation(1, seed=2)) as worker:
        cap = worker.call(SimStation.capture)
        assert cap.rgb.shape == (512, 512, 3) and cap.station == 1
        assert worker.call(lambda s: threading.current_thread().name).startswith("station-render")


def _catch(fn):
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 - the test inspects it
        return exc
    return None


def test_sensor_model_noise_is_seeded_and_distortion_is_reported() -> None:
    sensor = SensorModel(noise_sigma=2.0, dist=(-0.05, 0.01, 0.0, 0.0, 0.0), seed=4)
    with SimStation(0, seed=9, sensor=sensor) as a, SimStation(0, seed=9, sensor=sensor) as b:
        ca, cb = a.capture(), b.capture()
        assert np.array_equal(ca.rgb, cb.rgb)
        assert ca.camera.dist == sensor.dist
        ideal, depth = a.render_ideal()
        assert not np.array_equal(ideal, ca.rgb) and not np.array_equal(depth, ca.depth)


def test_planners_reach_the_camera_pose_up_to_the_mechanism_roll(station: SimStation) -> None:
    X = station.truth().T_E_C
    T_B_T = T_B_datum_nominal(1, 1)
    look = plan_look_at(T_B_T, 0.33, math.radians(20.0), math.radians(45.0), X)
    assert look.position_error < 1e-9 and look.axis_error < 1e-9
    T_C_T = np.linalg.inv(look.T_B_C) @ T_B_T
    np.testing.assert_allclose(T_C_T[:3, 3], [0.0, 0.0, 0.33], atol=1e-9)
    direct = plan_camera_pose(look.T_B_C, X)  # a pose the mechanism can reach: reproduced exactly
    np.testing.assert_allclose(direct.T_B_C, look.T_B_C, atol=1e-9)
    rolled = look.T_B_C.copy()
    rolled[:3, :3] = rolled[:3, :3] @ Rotation.from_euler("z", 40.0, degrees=True).as_matrix()
    other = plan_camera_pose(rolled, X)  # roll about the optical axis is not free
    np.testing.assert_allclose(other.T_B_E[:3, 3], (rolled @ np.linalg.inv(X))[:3, 3], atol=1e-9)
    np.testing.assert_allclose(other.T_B_E[:3, 2], (rolled @ np.linalg.inv(X))[:3, 2], atol=1e-9)
    assert other.position_error > 1e-3


def test_standalone_robot_mjcf_matches_the_kinematics() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string(robot_mjcf())
    data = mujoco.MjData(model)
    robot = TriMule()
    joints = robot.inverse((0.2, -0.1, 1.8), tool_axis_from_angles(math.radians(20.0), math.radians(30.0)))
    set_joint_qpos(model, data, joints)
    mujoco.mj_forward(model, data)
    assert connect_residual(model, data) < 1e-12
    T = robot.tool_pose(joints)
    np.testing.assert_allclose(data.body("ee").xpos, T[:3, 3], atol=1e-12)
    np.testing.assert_allclose(data.body("ee").xmat.reshape(3, 3), T[:3, :3], atol=1e-12)


def test_committed_robot_mjcf_is_current() -> None:
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "assets" / "trimule.xml"
    assert path.read_text() == robot_mjcf(), "assets/trimule.xml is stale: run python -m robot.assets"
