"""The simulated station: MuJoCo scene, robot posing, eye-in-hand rendering and ground truth.

Two value types keep what a real controller and camera deliver apart from what only the
simulator knows:

* `Capture` is what the measurement pipeline receives: the image, the metric z-depth, the
  controller's ``T_B_E`` (FK of the commanded joints, in the NOMINAL base frame B) and the camera
  intrinsics. Nominal models (track, workpiece, marker layout) come from `robot` and `vision`.
* `GroundTruth` is for scoring only: D, the true base ``T_W_B' = T_W_B @ D``, the true camera and
  marker poses, the hand-eye truth X and the loop-closure residual; with an error model
  (`app.station.cell_errors`), also the true intrinsics, the printed marker and the true robot
  that executes a commanded path (`GroundTruth.executed_B`).

Error model (``SimStation(errors=...)``, truth side only): the controller keeps the nominal
kinematics and camera. Every move executes the commanded joints through the TRUE robot
(`app.station.true_robot.RobotExecution`: encoder steps, true FK, repeatability noise per move);
MuJoCo still draws the nominal chain for the commanded joints, and the drawn base is moved by
``T_exec @ inv(T_B_E_controller)`` so that the eye camera sits exactly where the true robot holds
it (the rest of the drawing moves by the same sub-millimetre amount). Images come from the true
camera (`app.station.imaging.TrueImaging`); the scene's markers are the true prints. Without
``errors`` (or with the all-zero ``ideal`` levels) every path is the one of the ideal station,
bit for bit.

Threading: MuJoCo's GL context is current only in the thread that created it, so `SimStation`
renders from ONE thread, the first one that renders (it raises `StationError` if another thread
tries). Posing calls (`move_to`, `set_joints`, ...) mutate the same ``MjData`` and must not run
concurrently with a render; the simple rule is to make every call from that thread.
`StationThread` does exactly that for multi-threaded callers (UI callbacks, teleop loop): it owns a
station on a dedicated worker thread and runs submitted calls there, one at a time.

Units: metres, radians inside; poses are 4x4 ``T_a_b`` (pose of b in a).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any, TypeVar

import cv2
import mujoco
import numpy as np

from app.pipeline.observation import Observation
from app.station.cell_errors import (
    CAPTURE_TIME_S,
    HOLE_TIME_S,
    MEASURE_TO_DRILL_S,
    MOVE_TIME_S,
    STREAM_DEPTH,
    STREAM_EXECUTE,
    STREAM_NOISE,
    STREAM_POSE,
    STREAM_PRESETTER,
    CellErrors,
)
from app.station.errors import StationError
from app.station.imaging import TrueImaging
from app.station.scene import (
    CAMERA_NAME,
    FLIP_YZ,
    PAPER_THICKNESS,
    SPOT_SLOTS,
    SceneSpec,
    drawn_disc_radius,
    spot_geom_name,
    station_mjcf,
)
from app.station.true_robot import ExecutionState, RobotExecution

if TYPE_CHECKING:
    from app.station.board_views import BoardCapture
from robot.camera_mount import T_E_C_MOUNT
from robot.job import HOLE_DIAMETER, T_W_P, T_P_datum, spot_rim_radius
from robot.kinematics import JointState, TriMule
from robot.mjcf import BASE_BODY, EE_BODY, connect_residual, set_joint_qpos
from robot.track import STATION_X, Deviation, DeviationBounds, T_W_B_nominal, random_deviation
from vision.camera import PAPER_CAMERA, CameraModel, SensorModel
from vision.marker import DEFAULT_LAYOUT, MarkerLayout

TOOL_PRESETTER_SIGMA_M = 5e-6
"""1-σ of a tool presetter's length reading, m: [assumed] optical presetters quote 2-5 µm
repeatability; the worse end."""

RESIDUAL_LIMIT = 1e-6
"""Loop-closure residual (m) above which a joint state is refused as inconsistent. States from the
analytic IK/FK close to ~1e-15 m."""

T = TypeVar("T")


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


Capture = Observation
"""A view as the station delivers it to the measurement pipeline (no ground truth here): the
pipeline's one input type (`app.pipeline.observation.Observation`), with ``rgb`` after the sensor
model, metric ``depth`` (m; ``far`` where nothing is hit; distorted like the image), the
controller-reported ``T_B_E`` (FK of the commanded ``joints``, nominal base), the ``camera`` the
datasheet gives, the ``station`` and the running ``frame`` number."""


@dataclass(frozen=True)
class GroundTruth:
    """What only the simulator knows about the current pose, for scoring.

    Attributes:
        station: track station index.
        deviation: the hidden platform deviation D (``T_B_B'``).
        T_W_B_nominal: nominal base pose ``T_W_S_k @ T_S_B``.
        T_W_B_true: true base pose ``T_W_B_nominal @ D @ base_offset`` (the robot's rigid error at this station).
        T_B_E: the controller's tool pose in B (nominal FK of the commanded joints, as reported).
        T_E_C: the true hand-eye mounting X.
        T_W_C: true camera pose in W (OpenCV convention), read back from MuJoCo.
        T_W_T: true marker poses in W for every station, keyed ``(station, datum)``.
        connect_residual: largest loop-closure gap of the posed model, m.
        T_B_E_true: where the true robot holds the tool for this view, in the base it stands on
            (B'); equal to ``T_B_E`` without robot errors.
        camera_true: the true intrinsics of the image (the capture's camera without an error model).
        errors: the error realisation (`app.station.cell_errors.CellErrors`), None when ideal.
        robot: the true robot (`app.station.true_robot.RobotExecution`), None when it is exact.
        execution_state: the machine's state after the last move (backlash), None before any.
        time_s: the station's simulated clock at this pose, s (thermal drift).
    """

    station: int
    deviation: Deviation
    T_W_B_nominal: np.ndarray
    T_W_B_true: np.ndarray
    T_B_E: np.ndarray
    T_E_C: np.ndarray
    T_W_C: np.ndarray
    T_W_T: Mapping[tuple[int, int], np.ndarray] = field(repr=False)
    connect_residual: float = 0.0
    T_B_E_true: np.ndarray | None = None
    camera_true: CameraModel | None = None
    errors: CellErrors | None = field(default=None, repr=False)
    robot: RobotExecution | None = field(default=None, repr=False)
    execution_state: ExecutionState | None = field(default=None, repr=False)
    time_s: float = 0.0

    @property
    def marker_scale(self) -> float:
        """True/nominal size of the printed markers (1.0 without an error model)."""
        return 1.0 if self.errors is None else self.errors.marker.scale

    def executed_B(
        self,
        path_B: np.ndarray,
        key: int = 0,
        *,
        drilling: bool | Sequence[bool] = True,
        slots: Sequence[int] | None = None,
    ) -> np.ndarray:
        """Where the robot really puts the tool for a commanded (K, 4, 4) ``T_B_E`` path, in the base
        it stands on (B'): the nominal IK (wrist continuous along the path), then the true robot
        (encoder steps, backlash from the state of this pose, compliance under the head's weight
        and, when ``drilling`` (for the path or per pose), the drill's thrust, true FK, thermal
        drift, repeatability noise drawn from the trial's ``(seed, STREAM_EXECUTE, key)``). Pose k
        runs at ``time_s + MEASURE_TO_DRILL_S + slots[k]·HOLE_TIME_S`` (``slots`` default: k; a
        drilling path gives each hole's poses its hole's slot). Without an error model the
        commanded path itself (the ideal robot executes it exactly).

        Use a different ``key`` for each independent execution (e.g. 0 before, 1 after compensation).
        """
        path = np.asarray(path_B, dtype=float)
        if self.robot is None or self.errors is None:
            return path
        slots = range(len(path)) if slots is None else slots
        times = [self.time_s + MEASURE_TO_DRILL_S + k * HOLE_TIME_S for k in slots]
        return self.robot.execute_path(
            path, self.errors.rng(STREAM_EXECUTE, key), state=self.execution_state, times_s=times, drilling=drilling
        )

    def T_C_T(self, datum: int = 0, station: int | None = None) -> np.ndarray:
        """True pose of a marker in the camera frame (default: the current station's primary)."""
        k = self.station if station is None else station
        return np.linalg.inv(self.T_W_C) @ self.T_W_T[(k, datum)]

    @property
    def T_B_C_true(self) -> np.ndarray:
        """True camera pose expressed in the NOMINAL base frame: ``D @ T_B_E @ X``."""
        return np.linalg.inv(self.T_W_B_nominal) @ self.T_W_C


@dataclass(frozen=True)
class SpotMark:
    """A test spot as drilled (truth side): where the true tool axis entered the plate, in the
    primary datum's TRUE marker frame T (``entry_T``, (2,) m on the face z_T = 0), the true tip's
    depth past the face (m) and the rim radius it left (m)."""

    entry_T: np.ndarray
    depth: float
    radius: float


def marker_poses_W(errors: CellErrors | None = None) -> dict[tuple[int, int], np.ndarray]:
    """True pose of every datum marker in W, ``(station, datum)``: the nominal one (the workpiece is
    fixed), moved by the marker's placement error when the error model has one."""
    out = {}
    for k in range(len(STATION_X)):
        for j in (0, 1):
            E = np.eye(4) if errors is None else errors.marker.placement_of((k, j))
            out[(k, j)] = _frozen(T_W_P @ T_P_datum(k, j) @ E)
    return out


def _pose_from_mj(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat).reshape(3, 3)
    T[:3, 3] = xpos
    return T


@lru_cache(maxsize=8)
def _distortion_maps(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    # For every pixel of the distorted depth image, the ideal-render pixel it shows (the same
    # map `vision.camera.SensorModel` uses for the RGB image).
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    src = camera.undistort_pixels(np.column_stack([u.ravel(), v.ravel()]))
    shape = (camera.height, camera.width)
    return src[:, 0].reshape(shape).astype(np.float32), src[:, 1].reshape(shape).astype(np.float32)


class SimStation:
    """The simulated station: one robot on the track, the workpiece, the camera on E.

    Args:
        station: the track station the carriage starts at.
        deviations: D per station index (e.g. from a scenario); stations not listed get the
            seeded model's draw ``random_deviation(seed + station, bounds)``.
        seed: seeds the deviation model and the sensor noise.
        sensor: optional image degradations (noise, blur, distortion), `vision.camera.SensorModel`.
        camera: ideal intrinsics of the render (default: the paper's 512², fovy 60°).
        T_E_C: the TRUE camera mounting X (default `robot.camera_mount.T_E_C_MOUNT`).
        layout: the datum marker layout (default `vision.marker.DEFAULT_LAYOUT`).
        bounds: deviation bounds for the seeded draws.
        robot: the controller's (NOMINAL) kinematics (default `TriMule()` on `robot/trimule.toml`).
        errors: one realisation of the cell's error sources (`app.station.cell_errors`), truth side:
            the true robot, true camera, printed marker, light and depth noise. None: ideal.

    The robot starts at its home pose. Construct, pose, render, ``close()`` (or use ``with``).
    """

    def __init__(
        self,
        station: int = 0,
        *,
        deviations: Mapping[int, Deviation] | None = None,
        seed: int = 0,
        sensor: SensorModel | None = None,
        camera: CameraModel = PAPER_CAMERA,
        T_E_C: np.ndarray = T_E_C_MOUNT,
        layout: MarkerLayout = DEFAULT_LAYOUT,
        bounds: DeviationBounds | None = None,
        robot: TriMule | None = None,
        errors: CellErrors | None = None,
    ) -> None:
        if camera.has_distortion:
            raise StationError("camera: pass the ideal (undistorted) render camera; distortion goes in `sensor`")
        self.robot = robot or TriMule()
        self.ideal_camera = camera
        self.sensor = sensor or SensorModel()
        self.camera = self.sensor.camera_for(camera)
        """Intrinsics the capture carries (ideal camera plus the sensor's distortion): the NOMINAL
        (datasheet) camera. With an error model the images really come from `GroundTruth.camera_true`."""
        self.layout = layout
        self._errors = errors
        self._imaging = (
            TrueImaging(camera, self.camera, errors.camera, errors.levels)
            if errors is not None and errors.imaging_active
            else None
        )
        self._execution: RobotExecution | None = None if errors is None else errors.execution(self.robot)
        self._exec_state: ExecutionState | None = None
        self._clock = 0.0  # simulated seconds (moves and captures), for the thermal drift
        self._moves = 0
        self._T_exec: np.ndarray | None = None
        self._X = _frozen(T_E_C)
        self._seed = int(seed)
        self._bounds = bounds
        self._deviations = dict(deviations or {})
        self._rng = np.random.default_rng(self._seed)
        spec = SceneSpec(
            T_E_C=self._X,
            camera=camera,
            layout=layout,
            params=self.robot.params,
            marker_print=None if errors is None else errors.marker,
        )
        xml, assets = station_mjcf(spec)
        self.model = mujoco.MjModel.from_xml_string(xml, assets)
        self.data = mujoco.MjData(self.model)
        self._mocap = self.model.body(BASE_BODY).mocapid[0]
        self._cam_id = self.model.camera(CAMERA_NAME).id
        if self._imaging is not None and self._imaging.margin > 0:
            # The true camera sees a little beyond the nominal frame: render a larger canvas with
            # the nominal focal length (same pixels in the middle), remapped in `capture`.
            w, h = self._imaging.render_size
            self.model.cam_fovy[self._cam_id] = self._imaging.render_fovy_deg
            self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), w)
            self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), h)
        self._ee_id = self.model.body(EE_BODY).id
        self._markers_W = marker_poses_W(errors)
        self._renderer: mujoco.Renderer | None = None
        self._fine_renderers: dict[int, mujoco.Renderer] = {}
        self._owner: int | None = None
        self._frame = 0
        self._station = -1
        self._deviation = Deviation()
        self._joints = self.robot.home()
        self._residual = 0.0
        self._spots: dict[tuple[int, int], SpotMark] = {}
        self.move_to(station)
        self.set_joints(self._joints)

    # ------------------------------------------------------------------ posing

    @property
    def station(self) -> int:
        """Index of the station the carriage is at."""
        return self._station

    @property
    def joints(self) -> JointState:
        """The commanded joint state."""
        return self._joints

    @property
    def connect_residual(self) -> float:
        """Largest loop-closure (``connect`` equality) gap of the current pose, m."""
        return self._residual

    @property
    def T_B_E(self) -> np.ndarray:
        """Controller-reported tool pose, FK of the commanded joints, in the nominal base B."""
        return self.robot.tool_pose(self._joints)

    def deviation_for(self, station: int) -> Deviation:
        """D that `move_to(station)` applies when given none: the configured one or the seeded draw."""
        if station in self._deviations:
            return self._deviations[station]
        return random_deviation(self._seed + station, self._bounds)

    def move_to(self, station: int, deviation: Deviation | None = None) -> None:
        """Relocate the carriage to ``station`` and apply its deviation D (the joints are kept).

        Args:
            station: index into `robot.track.STATION_X`.
            deviation: D to apply; default `deviation_for(station)`.
        """
        if not isinstance(station, int | np.integer) or not 0 <= station < len(STATION_X):
            raise StationError(f"station: expected an integer in 0..{len(STATION_X) - 1}, got {station!r}")
        D = deviation if deviation is not None else self.deviation_for(int(station))
        self._station, self._deviation = int(station), D
        self._place_base()
        self._forward()

    def _T_W_B_true(self) -> np.ndarray:
        # The platform deviation D, then the robot's own rigid base offset at this station.
        offset = np.eye(4) if self._errors is None else self._errors.base_offset(self._station)
        return T_W_B_nominal(self._station) @ self._deviation.matrix @ offset

    def _place_base(self) -> None:
        T_true = self._T_W_B_true()
        if self._T_exec is not None:
            # MuJoCo draws the nominal chain for the commanded joints; moving the drawn base by the
            # true-minus-reported tool pose puts the camera where the true robot holds it.
            T_true = T_true @ self._T_exec @ np.linalg.inv(self.T_B_E)
        self.data.mocap_pos[self._mocap] = T_true[:3, 3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, T_true[:3, :3].ravel())
        self.data.mocap_quat[self._mocap] = quat

    def set_joints(self, joints: JointState) -> float:
        """Pose the mechanism: write EVERY joint (passive ones included) and run ``mj_forward``.

        Returns:
            The loop-closure residual, m.

        Raises:
            StationError: the joints do not close the loops (residual > `RESIDUAL_LIMIT`), i.e.
                the state was not produced by the kinematics; the previous pose is restored.
        """
        previous, previous_exec, previous_state = self._joints, self._T_exec, self._exec_state
        self._joints = joints
        if self._execution is not None and self._errors is not None:
            self._moves += 1  # every move is executed anew: its own repeatability draw
            self._clock += MOVE_TIME_S
            self._T_exec = self._execution.execute(
                joints, self._errors.rng(STREAM_POSE, self._moves), state=self._exec_state, time_s=self._clock
            )
            self._exec_state = self._execution.advance(self._exec_state, joints)
            self._place_base()
        self._forward()
        if not self._residual <= RESIDUAL_LIMIT:
            bad = self._residual
            self._joints, self._T_exec, self._exec_state = previous, previous_exec, previous_state
            if self._execution is not None:
                self._place_base()
            self._forward()
            raise StationError(f"joint state does not close the mechanism's loops: residual {bad:.3e} m")
        return self._residual

    def set_tool_pose(
        self,
        tool_tip_B: np.ndarray,
        tool_axis_B: np.ndarray,
        *,
        C_previous: float | None = None,
    ) -> JointState:
        """Move the tool tip/axis (nominal B) through the closed-form IK; returns the joints.

        ``C_previous`` defaults to the current C, keeping the wrist continuous. Raises
        `robot.errors.UnreachableError` (naming the limit) when the pose cannot be reached.
        """
        c_prev = self._joints.C if C_previous is None else C_previous
        joints = self.robot.inverse(tool_tip_B, tool_axis_B, C_previous=c_prev)
        self.set_joints(joints)
        return joints

    def _forward(self) -> None:
        set_joint_qpos(self.model, self.data, self._joints)
        mujoco.mj_forward(self.model, self.data)
        self._residual = connect_residual(self.model, self.data)

    # ------------------------------------------------------------------ rendering

    def _renderer_here(self, supersample: int = 1) -> mujoco.Renderer:
        me = threading.get_ident()
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._canvas_size()[::-1])
            self._owner = me
        elif self._owner != me:
            raise StationError(
                "SimStation renders from one thread only (its GL context is current there): "
                f"created in thread {self._owner}, called from {me}; use StationThread"
            )
        if supersample == 1:
            return self._renderer
        if supersample not in self._fine_renderers:
            w, h = self._canvas_size()
            vis = self.model.vis.global_
            vis.offwidth, vis.offheight = (
                max(int(vis.offwidth), w * supersample),
                max(int(vis.offheight), h * supersample),
            )
            self._fine_renderers[supersample] = mujoco.Renderer(self.model, h * supersample, w * supersample)
        return self._fine_renderers[supersample]

    def _canvas_size(self) -> tuple[int, int]:
        # (width, height) of the pinhole render: the larger canvas when the true camera needs one.
        return (
            (self.ideal_camera.width, self.ideal_camera.height) if self._imaging is None else self._imaging.render_size
        )

    def render_ideal(self, *, rgb: bool = True, depth: bool = True) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The raw pinhole render from the eye camera: (H, W, 3) uint8 and (H, W) float32 z-depth (m)."""
        image, z = self._render_canvas(rgb=rgb, depth=depth)
        if self._imaging is not None:
            image = None if image is None else self._imaging.crop_ideal(image)
            z = None if z is None else self._imaging.crop_ideal(z)
        return image, z

    def _render_canvas(
        self, *, rgb: bool = True, depth: bool = True, supersample: int = 1
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        # The ideal pinhole render, on the larger canvas when the true camera needs one.
        r = self._renderer_here(supersample)
        r.update_scene(self.data, camera=self._cam_id)
        image = r.render() if rgb else None
        z = None
        if depth:
            r.enable_depth_rendering()
            try:
                z = r.render()
            finally:
                r.disable_depth_rendering()
        if supersample > 1:
            # Each pixel integrates the light over its area, as a sensor's does (box filter).
            w, h = self._canvas_size()
            image = None if image is None else cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
            z = None if z is None else cv2.resize(z, (w, h), interpolation=cv2.INTER_AREA)
        return image, z

    def capture(self, *, supersample: int = 1) -> Capture:
        """Render the eye camera and apply the sensor model: what the measurement pipeline gets.

        With an error model the image and depth are the TRUE camera's (`TrueImaging.form`, light,
        noise and depth noise seeded by the view number), but ``camera`` stays the nominal one.

        ``supersample``: render at that many times the resolution and average each pixel's block
        (1, 2 or 4). The renderer does not antialias geometry edges (`app.station.scene`): a drilled
        spot's rim, a few pixels across, needs the pixel's true coverage (`vision.spot`).
        """
        if supersample not in (1, 2, 4):
            raise StationError(f"supersample: expected 1, 2 or 4, got {supersample!r}")
        if self._imaging is not None and self._errors is not None:
            canvas, z = self._render_canvas(supersample=supersample)
            assert canvas is not None and z is not None
            view = self._frame + 1
            rgb, z = self._imaging.form(
                canvas,
                z,
                self._errors.photometry(view),
                self._errors.rng(STREAM_NOISE, view),
                self.sensor,
                depth_rng=self._errors.rng(STREAM_DEPTH, view),
            )
            return self._deliver(rgb, z)
        image, z = self._render_canvas(supersample=supersample)
        assert image is not None and z is not None
        rgb = self.sensor.apply(image, self.ideal_camera, rng=self._rng)
        if self.camera.has_distortion:
            mx, my = _distortion_maps(self.camera)
            z = cv2.remap(z, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        return self._deliver(rgb, z)

    def _deliver(self, rgb: np.ndarray, z: np.ndarray) -> Capture:
        self._frame += 1
        self._clock += CAPTURE_TIME_S
        return Capture(
            rgb=rgb,
            depth=z,
            T_B_E=_frozen(self.T_B_E),
            joints=self._joints,
            camera=self.camera,
            station=self._station,
            frame=self._frame,
        )

    def truth(self) -> GroundTruth:
        """Ground truth of the current pose (never hand this to the measurement pipeline)."""
        T_W_Cmj = _pose_from_mj(self.data.cam_xpos[self._cam_id], self.data.cam_xmat[self._cam_id])
        T_nom = T_W_B_nominal(self._station)
        return GroundTruth(
            station=self._station,
            deviation=self._deviation,
            T_W_B_nominal=_frozen(T_nom),
            T_W_B_true=_frozen(self._T_W_B_true()),
            T_B_E=_frozen(self.T_B_E),
            T_E_C=self._X,
            T_W_C=_frozen(T_W_Cmj @ FLIP_YZ),
            T_W_T=self._markers_W,
            connect_residual=self._residual,
            T_B_E_true=_frozen(self.T_B_E if self._T_exec is None else self._T_exec),
            camera_true=self.camera if self._imaging is None else self._imaging.camera,
            errors=self._errors,
            robot=self._execution,
            execution_state=self._exec_state,
            time_s=self._clock,
        )

    def tool_presetter(self, reading: int = 0) -> float:
        """A tool presetter's reading of the tool length against the controller's, m (true minus
        nominal `L_t`, with `TOOL_PRESETTER_SIGMA_M` of noise): the instrument a cell sets the
        tool length with, which no camera on the spindle can see. 0 plus noise when the robot
        carries no geometric error. ``reading``: its index (each its own noise draw)."""
        from app.station.true_robot import PARAMETERS as TRUE_PARAMETERS

        robot = None if self._errors is None else self._errors.robot
        names = [name for name, _ in TRUE_PARAMETERS]
        true_m = 0.0 if robot is None else float(robot.delta[names.index("L_t")])
        seed_rng = (
            self._errors.rng(STREAM_PRESETTER, reading)
            if self._errors is not None
            else np.random.default_rng([STREAM_PRESETTER, reading])
        )
        return true_m + float(seed_rng.normal(0.0, TOOL_PRESETTER_SIGMA_M))

    def drill_spot(self, joints: JointState) -> None:
        """A spot-drilling cycle at ``joints``: the robot moves there and the drill's point enters
        the current station's plate under the thrust (`RobotExecution.execute` with ``drilling``).
        Where the TRUE tool tip passes the plate's face, the plate shows the mark: a dark disc of
        the cone's rim (`robot.job.spot_rim_radius`) centred where the true tool axis enters.
        A spot within the drill's radius of an earlier one deepens it (a second peck).

        Raises:
            StationError: the plate already shows `SPOT_SLOTS` separate spots.
        """
        before = self._exec_state
        self.set_joints(joints)
        T_exec = self.T_B_E
        if self._execution is not None and self._errors is not None:
            # The same move's repeatability draw as `set_joints`, now under the drill's thrust.
            T_exec = self._execution.execute(
                joints,
                self._errors.rng(STREAM_POSE, self._moves),
                state=before,
                time_s=self._clock,
                drilling=True,
            )
        self._clock += CAPTURE_TIME_S
        T_W_T = self._markers_W[(self._station, 0)]
        T_T_E = np.linalg.inv(T_W_T) @ self._T_W_B_true() @ T_exec
        tip, axis = T_T_E[:3, 3], T_T_E[:3, 2]
        depth = float(tip[2])
        if spot_rim_radius(depth) <= 0.0:
            return  # the point stopped in front of the face: no mark
        entry = tip[:2] - axis[:2] * depth / axis[2]
        mine = {slot: m for (k, slot), m in self._spots.items() if k == self._station}
        slot = next((j for j, m in mine.items() if np.linalg.norm(m.entry_T - entry) < HOLE_DIAMETER / 2), None)
        if slot is None:
            if len(mine) >= SPOT_SLOTS:
                raise StationError(f"station {self._station}: the plate already shows {SPOT_SLOTS} test spots")
            slot = len(mine)
        elif mine[slot].depth >= depth:
            return  # a shallower peck into a deeper spot leaves it as it was
        mark = SpotMark(_frozen(entry), depth, spot_rim_radius(depth))
        self._spots[(self._station, slot)] = mark
        gid = self.model.geom(spot_geom_name(self._station, slot)).id
        T_P_T = np.linalg.inv(T_W_P) @ T_W_T
        self.model.geom_pos[gid] = (T_P_T @ np.array([entry[0], entry[1], PAPER_THICKNESS / 2, 1.0]))[:3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_P_T[:3, :3]).ravel())
        self.model.geom_quat[gid] = quat
        self.model.geom_size[gid][0] = drawn_disc_radius(mark.radius)
        self.model.geom_rbound[gid] = drawn_disc_radius(mark.radius)
        self._forward()

    def spot_marks(self) -> dict[tuple[int, int], SpotMark]:
        """The test spots drilled so far, ``(station, slot)`` → the TRUE mark (truth side: scoring
        and tests only)."""
        return dict(self._spots)

    def capture_board_views(self, n: int | None = None) -> list[BoardCapture]:
        """``n`` (default `app.station.board_views.BOARD_VIEWS`) views of the ChArUco intrinsics board
        through this station's TRUE camera (light and noise of the error model): what an engineer
        collects before a hand–eye calibration. Images and the nominal camera only."""
        from app.station.board_views import BOARD_VIEWS, render_board_views

        return render_board_views(
            self.ideal_camera, self.camera, self.sensor, self._errors, BOARD_VIEWS if n is None else n, self._seed
        )

    def capture_with_truth(self) -> tuple[Capture, GroundTruth]:
        """`capture` and `truth` of the same pose."""
        return self.capture(), self.truth()

    def render_overview(
        self,
        *,
        lookat: tuple[float, float, float] | None = None,
        distance: float = 4.5,
        azimuth: float = 60.0,
        elevation: float = -20.0,
    ) -> np.ndarray:
        """An RGB picture of the station from a free camera (for UIs and docs), same image size.

        The scene's clipping planes are the eye camera's (0.2-0.6 m), so they are widened for
        this one render and restored. Angles in degrees, distance in m, lookat in W.
        """
        r = self._renderer_here()
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = lookat if lookat is not None else self.data.xpos[self._ee_id]
        cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
        vis = self.model.vis.map
        znear, zfar = vis.znear, vis.zfar
        try:
            vis.znear, vis.zfar = 0.05, 40.0
            r.update_scene(self.data, camera=cam)
            return r.render()
        finally:
            vis.znear, vis.zfar = znear, zfar

    def close(self) -> None:
        """Free the renderer (call from the rendering thread)."""
        for fine in self._fine_renderers.values():
            fine.close()
        self._fine_renderers.clear()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
            self._owner = None

    def __enter__(self) -> SimStation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class StationThread:
    """A `SimStation` owned by a dedicated worker thread; calls from any thread run there, in order.

    Example::

        with StationThread(lambda: SimStation(station=1, seed=3)) as st:
            st.call(SimStation.set_tool_pose, tip, axis)
            capture = st.call(SimStation.capture)

    Args:
        factory: builds the station; it runs on the worker thread, so the GL context lives there.
    """

    def __init__(self, factory: Callable[[], SimStation]) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="station-render")
        try:
            self._station = self._pool.submit(factory).result()
        except BaseException:
            self._pool.shutdown(wait=True)
            raise

    def submit(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> Future[T]:
        """Queue ``fn(station, *args, **kwargs)`` on the worker thread; returns its future."""
        return self._pool.submit(fn, self._station, *args, **kwargs)

    def call(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run ``fn(station, *args, **kwargs)`` on the worker thread and wait for the result."""
        return self.submit(fn, *args, **kwargs).result()

    def close(self) -> None:
        """Close the station on its thread and stop the worker."""
        try:
            self._pool.submit(self._station.close).result()
        finally:
            self._pool.shutdown(wait=True)

    def __enter__(self) -> StationThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
