"""Camera-pose planning through the robot's IK.

The TriMule is 5-DOF: it sets the tool tip and the tool axis z_E, and the mechanism decides the
rotation about that axis. A camera rigidly mounted at X = T_E_C therefore cannot be given an
arbitrary orientation; its roll follows the mechanism. Two planners:

* `plan_camera_pose`: a desired camera pose ``T_B_C`` -> tool pose ``T_B_C @ inv(X)`` -> IK on its
  tip and axis; the achieved camera pose differs from the desired one by the roll the mechanism
  chooses (and, since X is offset from the tool axis, by the matching swing of the camera centre).
* `plan_look_at`: "look at this point from distance d with tilt t": solves (Gauss-Newton on the
  5 task coordinates) for the tool tip and axis whose camera centre is EXACTLY ``target - d * v``
  with the optical axis EXACTLY along v; only the roll about v is left to the mechanism.

All poses are in the base frame B (use the nominal B, as the controller does), metres and
radians; X is whatever the caller believes (the true mount in the simulator, the calibrated one
in the measurement pipeline).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from app.station.errors import StationError
from app.teleop.config import TeleopConfig
from robot.errors import UnreachableError
from robot.job import T_W_P, T_P_datum
from robot.kinematics import JointState, TriMule
from robot.track import T_W_B_nominal
from vision.camera import DEPTH_RANGE, PAPER_CAMERA, CameraModel
from vision.marker import DEFAULT_LAYOUT, MarkerLayout

WORKPIECE_CLEARANCE = 0.02
"""The tool tip must stay at least this far in front of the plate face, m."""

VIEW_MARGIN_PX = 40.0
"""The whole marker must be this far inside the image: the plan uses the calibrated X, the true
one differs by up to ~2° before calibration (rendered: 20 px left markers cut by the frame)."""


@dataclass(frozen=True)
class CameraPlan:
    """A planned robot pose for a camera view.

    Attributes:
        joints: every joint from the closed-form IK.
        T_B_E: tool pose (FK of ``joints``) in B.
        T_B_C: the camera pose that results, ``T_B_E @ X``, in B.
        position_error: |achieved - requested| camera centre, m (0 for `plan_look_at`).
        axis_error: angle between achieved and requested optical axes, rad.
    """

    joints: JointState
    T_B_E: np.ndarray
    T_B_C: np.ndarray
    position_error: float
    axis_error: float


def _plan(robot: TriMule, tip: np.ndarray, axis: np.ndarray, X: np.ndarray, C_previous: float | None) -> CameraPlan:
    joints = robot.inverse(tip, axis, C_previous=C_previous)
    T_B_E = robot.tool_pose(joints)
    return CameraPlan(joints, T_B_E, T_B_E @ X, 0.0, 0.0)


def _with_errors(plan: CameraPlan, centre: np.ndarray, view: np.ndarray) -> CameraPlan:
    z = plan.T_B_C[:3, 2]
    angle = math.atan2(np.linalg.norm(np.cross(z, view)), float(z @ view))
    return CameraPlan(plan.joints, plan.T_B_E, plan.T_B_C, float(np.linalg.norm(plan.T_B_C[:3, 3] - centre)), angle)


def plan_camera_pose(
    T_B_C: np.ndarray, X: np.ndarray, *, robot: TriMule | None = None, C_previous: float | None = None
) -> CameraPlan:
    """Tool pose ``T_B_C @ inv(X)``, reached by tip + axis; the camera roll follows the mechanism.

    Raises `robot.errors.UnreachableError` (naming the limit) when the tool pose is out of reach.
    """
    robot = robot or TriMule()
    T_B_E = np.asarray(T_B_C, dtype=float) @ np.linalg.inv(X)
    plan = _plan(robot, T_B_E[:3, 3], T_B_E[:3, 2], np.asarray(X, dtype=float), C_previous)
    return _with_errors(plan, np.asarray(T_B_C)[:3, 3], np.asarray(T_B_C)[:3, 2])


def T_B_datum_nominal(station: int, datum: int = 0) -> np.ndarray:
    """Nominal pose of a datum marker in the nominal base frame B at a station (what a controller
    knows from the workpiece model): ``inv(T_W_B_nominal(k)) @ T_W_P @ T_P_datum(k, j)``."""
    return np.linalg.inv(T_W_B_nominal(station)) @ T_W_P @ T_P_datum(station, datum)


def view_direction(T_B_T: np.ndarray, tilt: float, azimuth: float) -> np.ndarray:
    """Unit viewing direction (camera -> target) in B: the target's z (into the plate) tilted by
    ``tilt`` toward ``cos(azimuth) x_T + sin(azimuth) y_T`` (rad)."""
    R = np.asarray(T_B_T)[:3, :3]
    d = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
    return R @ d


def plan_look_at(
    T_B_T: np.ndarray,
    distance: float,
    tilt: float,
    azimuth: float,
    X: np.ndarray,
    *,
    robot: TriMule | None = None,
    C_previous: float | None = None,
) -> CameraPlan:
    """Put the camera centre ``distance`` m from the target origin, optical axis through it.

    Args:
        T_B_T: target (marker) pose in B; its z axis points into the plate.
        distance: camera centre to target origin, m.
        tilt, azimuth: viewing direction relative to the target (`view_direction`), rad.
        X: camera mounting T_E_C the plan assumes.
        robot: kinematics; C_previous: wrist C of the previous pose (continuity).

    Raises:
        robot.errors.UnreachableError: the view cannot be reached (workspace or a joint limit).
    """
    robot = robot or TriMule()
    X = np.asarray(X, dtype=float)
    target = np.asarray(T_B_T, dtype=float)[:3, 3]
    v = view_direction(T_B_T, tilt, azimuth)
    centre = target - distance * v
    # Start: the tool pose of a camera at `centre` looking along v (any roll), then correct the
    # tip and axis so that the camera, with the roll the mechanism picks, lands exactly there.
    T_B_C0 = np.eye(4)
    x0 = np.cross([0.0, 1.0, 0.0], v)
    x0 /= np.linalg.norm(x0)
    T_B_C0[:3, :3] = np.column_stack([x0, np.cross(v, x0), v])
    T_B_C0[:3, 3] = centre
    first = plan_camera_pose(T_B_C0, X, robot=robot, C_previous=C_previous)
    tip0, axis0 = first.T_B_E[:3, 3], first.T_B_E[:3, 2]
    e1 = np.cross(axis0, [1.0, 0.0, 0.0] if abs(axis0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis0, e1)
    c_prev = first.joints.C

    def task(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        axis = Rotation.from_rotvec(p[3] * e1 + p[4] * e2).apply(axis0)
        return tip0 + p[:3], axis

    def residual(p: np.ndarray) -> np.ndarray:
        tip, axis = task(p)
        T = _plan(robot, tip, axis, X, c_prev).T_B_C
        return np.concatenate([T[:3, 3] - centre, T[:3, 2] - v])

    sol = least_squares(residual, np.zeros(5), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    tip, axis = task(sol.x)
    return _with_errors(_plan(robot, tip, axis, X, c_prev), centre, v)


@dataclass(frozen=True)
class ViewSpec:
    """One requested perspective around a datum: distance (m), tilt and azimuth (rad)."""

    distance: float
    tilt: float
    azimuth: float


def marker_in_view(
    T_C_T: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout,
    *,
    margin_px: float = 20.0,
    margin_z: float = 0.012,
) -> bool:
    """Whether the whole marker plate is inside the image (``margin_px`` from its border) and
    between the clipping planes (``margin_z`` m inside near and far).

    The margins leave room for what the plan does not know (the deviation D of a true pose).
    """
    w, h = layout.plate_size
    corners = np.array([[-w / 2, -h / 2, 0, 1], [w / 2, -h / 2, 0, 1], [w / 2, h / 2, 0, 1], [-w / 2, h / 2, 0, 1]])
    p = (np.asarray(T_C_T) @ corners.T)[:3].T
    near, far = DEPTH_RANGE
    if np.any(p[:, 2] < near + margin_z) or np.any(p[:, 2] > far - margin_z):
        return False
    px = camera.project(p)
    return bool(
        np.all(px >= margin_px)
        and np.all(px[:, 0] <= camera.width - 1 - margin_px)
        and np.all(px[:, 1] <= camera.height - 1 - margin_px)
    )


def plan_views(
    T_B_T: np.ndarray,
    count: int,
    X: np.ndarray,
    *,
    seed: int = 0,
    distance: tuple[float, float] = (0.25, 0.45),
    max_tilt: float = math.radians(35.0),
    camera: CameraModel = PAPER_CAMERA,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    robot: TriMule | None = None,
    attempts: int = 200,
) -> list[tuple[ViewSpec, CameraPlan]]:
    """``count`` reachable perspectives of a datum that keep the whole marker in view.

    Distances and tilts are spread evenly over their ranges (shuffled by ``seed``), azimuths are
    drawn at random; a candidate that the IK cannot reach exactly, or that would put part of the
    marker outside the image or the clipping range, is redrawn with a new azimuth (and, after a
    few tries, a tilt nudged away from the wrist singularity or slightly reduced). The wrist C of
    each view seeds the next.

    Raises:
        StationError: fewer than ``count`` views found within ``attempts`` draws.
    """
    robot = robot or TriMule()
    rng = np.random.default_rng(seed)
    n = max(count, 1)
    ds = np.linspace(distance[0], distance[1], n) if n > 1 else np.array([sum(distance) / 2])
    ts = np.linspace(0.0, max_tilt, n) if n > 1 else np.array([max_tilt / 2])
    ds, ts = rng.permutation(ds), rng.permutation(ts)
    views: list[tuple[ViewSpec, CameraPlan]] = []
    c_prev: float | None = None
    tries = 0
    for d, t in zip(ds, ts, strict=True):
        for k in range(attempts):
            tries += 1
            # Near the wrist singularity (tool axis along the C axis, A = 0) the mechanism's roll,
            # and with it the offset camera's centre, jumps; nudge small tilts away from it and
            # shrink large ones that fall outside the workspace.
            tilt = float(t) + math.radians(0.5) * (k // 4) if t < math.radians(10.0) else float(t) * 0.98 ** (k // 4)
            spec = ViewSpec(float(d), min(tilt, max_tilt), float(rng.uniform(-math.pi, math.pi)))
            try:
                plan = plan_look_at(T_B_T, spec.distance, spec.tilt, spec.azimuth, X, robot=robot, C_previous=c_prev)
            except UnreachableError:
                continue
            if plan.position_error < 1e-6 and marker_in_view(np.linalg.inv(plan.T_B_C) @ T_B_T, camera, layout):
                views.append((spec, plan))
                c_prev = plan.joints.C
                break
        else:
            raise StationError(
                f"plan_views: no reachable view with the whole marker at distance {d:.3f} m, tilt "
                f"{math.degrees(t):.1f} deg after {attempts} draws"
            )
    return views


def robot_seconds(poses: list[np.ndarray], config: TeleopConfig | None = None) -> float:
    """Time to move through the tool poses ``T_B_E`` in order at the speed caps: each move takes
    the longer of tool-tip distance / tip cap and tool-axis turn / angular cap (s)."""
    config = config or TeleopConfig()
    total = 0.0
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        distance = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
        turn = math.acos(max(-1.0, min(1.0, float(a[:3, 2] @ b[:3, 2]))))
        total += max(distance / config.max_tcp_speed, turn / config.max_angular_speed)
    return total
