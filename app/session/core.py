"""The `Session` façade: it constructs the session's parts, wires each one's dependencies into its
constructor, and delegates every public call to the part that owns it.

The parts (each its own state and a narrow interface; none reaches into another's fields):

* `state.Site`: scenario, station, hidden deviation D, chosen datum; `state.ChangeSignal`;
* `handeye.HandEye`: the calibration X in force (and the self-calibrated camera);
* `store.MeasurementStore`: capture, estimates, view sets, compensation, preview; their reset rules;
* `runner.StepRunner`: the busy flag, the abort event, the one-worker step pool, the last message;
* `reports.Reports` (results, exports, the UI's text) and `reports.SessionLog` (the atomic log);
* `motion.Motion`: deadman, jog, gizmo, e-stop, the robot programs' moves over the teleop loop;
* `feed.CameraFeed`: the camera and pose sources and the simulated station's render thread;
* `guidance.Guidance`: the live view, guidance line, guide from the model, auto-align;
* `views.ExtraViews`: Add views;
* `steps.WorkflowSteps`: the workflow steps, which apply the reset rules across the parts.

The measurement sees only what a real controller would (images, depth, ``T_B_E`` from FK, the
calibrated X, the nominal workpiece); the ground truth the station keeps (D, true camera) is used
only to score the preview and to draw the 3D scene.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from app.session.errors import StepError
from app.session.feed import CameraFeed
from app.session.guidance import Guidance, LiveView
from app.session.handeye import HandEye
from app.session.motion import Motion
from app.session.reports import Reports, SessionLog
from app.session.robot_id import DEFAULT_ROBOT_CALIBRATION, RobotIdentificationStep
from app.session.runner import StepRunner
from app.session.state import ChangeSignal, SessionStatus, Site
from app.session.steps import WorkflowSteps
from app.session.store import MeasurementStore
from app.session.views import ExtraViews
from robot import track
from robot.kinematics import TriMule
from robot.track import PAPER_CASES

DEFAULT_CALIBRATION = Path("calibration.json")
"""Where `trimule calibrate` writes X by default; the session loads it at start if present."""


class Session:
    """The operator session (see `app.session`), made of the parts listed in `app.session.core`.

    Args:
        scenario: a scenario TOML path, a parsed `app.station.scenario.Scenario`, or None for the
            embedded default (station 0, the paper's case a).
        calibration_path: a calibration file to load at start if it exists (default
            `DEFAULT_CALIBRATION`); None starts uncalibrated.
        log_path: optional JSON session log, rewritten atomically after every step.
        spacemouse: try to open a SpaceMouse over hidapi (hot-plug; absent is fine).
        camera_source: where the camera frames come from (`app.sources.base.CameraSource`, e.g.
            `app.sources.real_camera.open_camera`); None: the simulated station's eye camera. The
            session closes it.
        pose_source: the controller's tool pose for a real camera's frames (`PoseSource`, e.g. an
            `app.sources.pose_log.PoseLog`); None: the simulated robot (teleop loop).
        table_v_study: the paper's Table V study for the Scenario tab (`app.session.steps.TableVStudy`,
            e.g. `app.study.paper_tables.table_v_study`); None: that button says it is not available.
        robot_calibration_path: where Calibrate robot here saves ``robot_calibration.json``; None:
            beside ``calibration_path`` (or in the working folder without one).
        teleop_config: the teleop loop's settings (`app.teleop.config.TeleopConfig`: speed caps,
            deadman, rate); None: the defaults (50 mm/s, 20°/s).
    """

    def __init__(
        self,
        scenario: Any = None,
        *,
        calibration_path: Path | str | None = DEFAULT_CALIBRATION,
        log_path: Path | str | None = None,
        spacemouse: bool = True,
        camera_source: Any = None,
        pose_source: Any = None,
        table_v_study: Any = None,
        robot_calibration_path: Path | str | None = None,
        teleop_config: Any = None,
    ) -> None:
        from app.station.scenario import Scenario, load_scenario
        from app.station.station import SimStation, StationThread
        from app.teleop.loop import TeleopLoop

        if scenario is None:
            scenario = Scenario(name="default", station=0, seed=7, deviation=PAPER_CASES["case-a"])
        elif not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        if log_path:  # refused now, not after the first step has already changed the state
            from app.system.files import check_writable_file

            try:
                check_writable_file(log_path, "session log")
            except OSError as exc:
                raise StepError("log", "log_path", str(exc)) from None
        self.scenario = scenario
        self.robot = TriMule()
        deviation = scenario.deviation_for()
        label = scenario.name if scenario.deviation is not None else f"random seed {scenario.seed}"
        sensor = scenario.camera.sensor(scenario.seed)
        deviations = {scenario.station: deviation}
        errors = scenario.cell_errors()  # truth side: the station's error sources ([errors] table)

        # The parts without threads, in dependency order.
        self.site = Site(scenario, scenario.station, deviation, label)
        self.signal = ChangeSignal()
        self.hand_eye = HandEye(Path(calibration_path) if calibration_path is not None else DEFAULT_CALIBRATION)
        self.store = MeasurementStore()
        self.runner = StepRunner(self.signal.emit)  # its worker thread starts on the first long step
        self.reports = Reports(self.site, self.hand_eye, self.store, self.runner)
        self.log = SessionLog(Path(log_path) if log_path else None, self.reports.results, self.runner.say)
        self.feed: CameraFeed | None = None
        self._camera_source = camera_source  # closed by `close` even if the feed is never built

        self.teleop = TeleopLoop(self.robot, teleop_config, spacemouse=_open_spacemouse() if spacemouse else None)
        self.motion = Motion(self.teleop, self.runner, self.log.record, self.signal.emit)
        try:
            self._station = StationThread(  # its thread is stopped by itself if the factory fails
                lambda: SimStation(
                    scenario.station, deviations=deviations, seed=scenario.seed, sensor=sensor, errors=errors
                )
            )
        except BaseException:
            self.teleop.stop()  # releases the SpaceMouse
            raise
        try:  # from here on threads run: any failure stops them before it propagates
            site = self.site
            self.feed = CameraFeed(
                self._station,
                self.teleop,
                station_index=lambda: site.station_index,
                scene_key=lambda: (site.station_index, site.deviation),
                camera_source=camera_source,
                pose_source=pose_source,
            )
            self.camera = self.feed.camera
            """The camera model of the captures (intrinsics, ``fovy_deg``)."""
            self.guidance = Guidance(self.site, self.hand_eye, self.feed, self.motion, self.runner, self.log.record)
            self.views = ExtraViews(
                self.site,
                self.hand_eye,
                self.store,
                self.feed,
                self.motion,
                self.runner,
                self.log.record,
                self.signal.emit,
            )
            self.robot_id = RobotIdentificationStep(
                self.site,
                self.hand_eye,
                self.store,
                self.feed,
                self.motion,
                self.runner,
                self.log.record,
                self.signal.emit,
                out_path=Path(robot_calibration_path)
                if robot_calibration_path is not None
                else (
                    Path(calibration_path).with_name(DEFAULT_ROBOT_CALIBRATION.name)
                    if calibration_path is not None
                    else DEFAULT_ROBOT_CALIBRATION
                ),
            )
            self.workflow = WorkflowSteps(
                self.site,
                self.hand_eye,
                self.store,
                self.feed,
                self.motion,
                self.guidance,
                self.reports,
                self.runner,
                self.log.record,
                self.signal.emit,
                table_v_study,
                robot=self.robot_id,
            )
            self.teleop.start()
            if calibration_path is not None and Path(calibration_path).is_file():
                try:
                    self.load_calibration(calibration_path)
                except StepError as exc:  # the app starts uncalibrated and shows why
                    self.runner.say(f"Error: {exc}")
                    self.log.record("calibration", "refused", str(exc))
        except BaseException:
            self.close()
            raise

    # --- lifecycle -------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the teleop loop, the step worker, the camera source and the station's render thread."""
        self.runner.abort()
        self.teleop.stop()
        self.runner.close()
        if self.feed is not None:
            self.feed.close()
        elif self._camera_source is not None:
            self._camera_source.close()
        self._station.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def on_change(self, callback) -> None:
        """Call ``callback()`` after every change of workflow state (from the changing thread)."""
        self.signal.subscribe(callback)

    def status(self) -> SessionStatus:
        """A snapshot of the workflow for the UI (each part read once)."""
        site, store = self.site, self.store
        capture = store.capture
        steps = {
            "station": True,
            "guide": self.guidance.live_detected or capture is not None,
            "calibration": self.hand_eye.result is not None,
            "align": self.guidance.aligned,
            "capture": capture is not None,
            # The datums identified with the robot at this station stand in for the estimates.
            "estimate": bool(store.estimated_datums()) or self.robot_id.here() is not None,
            "compensate": store.compensation is not None,
            "preview": store.preview is not None,
        }
        return SessionStatus(
            station=site.station_index,
            scenario=site.deviation_label,
            steps=steps,
            calibration=self.hand_eye.source,
            busy=self.runner.busy,
            datum=site.datum,
            estimated_datums=tuple(store.estimated_datums()),
            robot_identified_at=None if self.robot_id.identified is None else self.robot_id.identified.station,
        )

    def last_message(self) -> str:
        """Result or error of the last long step (calibration, auto-align, Table V)."""
        return self.runner.last_message

    # --- station, scenario and the 3D drawing ----------------------------------------------------

    def captured_observations(self) -> list[Any]:
        """Every view the current measurement rests on, as its source made it
        (`app.pipeline.observation.Observation`): the hand-eye calibration's views when this session
        ran it (role ``calibration``), then each estimated datum's views in the order its estimate
        fused them (role ``datum``). What `serve --headless --save-dataset` writes."""
        from dataclasses import replace

        calibration = list(getattr(self.hand_eye.result, "observations", ()))
        view_sets = self.store.view_sets
        datum_views = [
            replace(m.view.observation, datum=d, role="datum", name=m.view.observation.name or f"datum{d}_{k}")
            for d in sorted(view_sets)
            for k, m in enumerate(view_sets[d])
            if m.view is not None
        ]
        return calibration + datum_views

    def station_count(self) -> int:
        return len(track.STATION_X)

    def camera_fovy_rad(self) -> float:
        return math.radians(self.camera.fovy_deg)

    def urdf(self):
        """The robot URDF (yourdfpy) for the 3D scene."""
        from robot.urdf_pose import load_robot_urdf

        return load_robot_urdf()

    def robot_drawing(self):
        """Robot pose for the 3D scene: true base (simulated world), FK tool pose, true mounting.

        With a recorded pose source (``serve --camera --poses``) the tool pose is the one logged for
        the camera's newest frame, drawn through the IK; where it has none or the IK cannot reach
        it, the simulated robot is drawn."""
        from app.ui.scene import RobotDrawing
        from robot.camera_mount import T_E_C_MOUNT
        from robot.urdf_pose import urdf_configuration

        state = self.teleop.state()
        T_B_E, joints = self.feed.logged_pose(self.robot, state.joints.C) or (state.T_B_E, state.joints)
        T_W_B = track.T_W_B_nominal(self.site.station_index) @ self.site.deviation.matrix
        return RobotDrawing(
            T_W_B=T_W_B,
            T_B_E=T_B_E,
            T_E_C=np.asarray(T_E_C_MOUNT),
            urdf_cfg=urdf_configuration(joints),
        )

    def datum_pose_W(self, datum: int = 0) -> np.ndarray:
        """Pose of a datum T of the current station in W, 4x4 m (`Site.datum_pose_W`)."""
        return self.site.datum_pose_W(datum)

    def T_B_T_nominal(self, datum: int | None = None) -> np.ndarray:
        """Where the nominal model puts a datum (default: the chosen one) in B, 4x4 m."""
        return self.site.T_B_T_nominal(datum)

    def set_deviation(
        self,
        kind: str,
        *,
        seed: int | None = None,
        translation_mm: Any = None,
        rotation_deg: Any = None,
    ) -> str:
        """Set the hidden deviation D at the current station (`WorkflowSteps.set_deviation`)."""
        return self.workflow.set_deviation(kind, seed=seed, translation_mm=translation_mm, rotation_deg=rotation_deg)

    def move_to_station(self, station: int) -> str:
        """Relocate the carriage to ``station``; its deviation (seeded draw) is applied, hidden."""
        return self.workflow.move_to_station(station, self.station_count())

    # --- the workflow steps (`WorkflowSteps`) ------------------------------------------------------

    def select_datum(self, datum: int) -> str:
        """Choose the datum (0 primary, 1 secondary) the next steps work on."""
        return self.workflow.select_datum(datum)

    def capture(self) -> str:
        """Capture the marker view; refused unless the marker is in view."""
        return self.workflow.capture()

    def estimate(self) -> str:
        """Estimate the chosen datum's pose T_B_T (4x4 in B, m) from the capture."""
        return self.workflow.estimate()

    def compensate(self) -> str:
        """One best-fit M over every estimated datum, and the compensated path."""
        return self.workflow.compensate()

    def preview(self, *, _internal: bool = False) -> str:
        """Paths and per-hole errors scored against the simulator's ground truth."""
        return self.workflow.preview(_internal=_internal)

    def preview_paths(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
        """(paths_W, holes_W) of the preview for the 3D scene, or None."""
        return self.store.preview_paths()

    def calibrate(self, *, wait: bool = False) -> str:
        """Automatic hand-eye calibration in the simulated station (on the step worker)."""
        return self.workflow.calibrate(wait=wait)

    def load_calibration(self, path: Path | str | None = None) -> str:
        """Load X from a calibration file (default `DEFAULT_CALIBRATION`)."""
        return self.workflow.load_calibration(path)

    def run_table_v(self, views: int = 10, *, wait: bool = False) -> str:
        """The paper's Table V study for the current station and deviation (on the step worker)."""
        return self.workflow.run_table_v(views, wait=wait)

    def calibrate_robot(
        self,
        *,
        views: object = 40,
        robot_accuracy_mm: object = 0.5,
        tool_presetter: object = False,
        test_spots: object = False,
        wait: bool = False,
    ) -> str:
        return self.robot_id.calibrate_robot(
            views=views,
            robot_accuracy_mm=robot_accuracy_mm,
            tool_presetter=tool_presetter,
            test_spots=test_spots,
            wait=wait,
        )

    def add_views(self, *, wait: bool = False) -> str:
        """More views of the chosen datum, fused with its estimate (`ExtraViews.add_views`)."""
        return self.views.add_views(wait=wait)

    # --- guidance (`Guidance`) -------------------------------------------------------------------

    def live_view(self) -> LiveView:
        """The newest camera frame with the marker detected, the overlay and guidance."""
        return self.guidance.live_view()

    def guide(self) -> str:
        """The UI's Guide button: `guide_from_model` on the step worker (`Guidance.guide`)."""
        return self.guidance.guide()

    def guide_from_model(self, *, wait: bool = True) -> str:
        """Aim the camera at the chosen datum from the nominal model, then at the marker as seen."""
        return self.guidance.guide_from_model(wait=wait)

    def auto_align(self, *, wait: bool = False) -> str:
        """Closed-loop visual servoing to the measuring pose of the chosen datum."""
        return self.guidance.auto_align(wait=wait)

    # --- motion (`Motion`) -----------------------------------------------------------------------

    def set_deadman(self, held: bool) -> None:
        """The UI's enable (deadman): motion only while True."""
        self.motion.set_deadman(held)

    def deadman_held(self) -> bool:
        return self.motion.deadman_held()

    def jog_translate(self, axis: int, step_m: float) -> str:
        """Move the tool tip by ``step_m`` (m) along base axis ``axis``."""
        return self.motion.jog_translate(axis, step_m)

    def jog_tilt(self, axis: int, angle_rad: float) -> str:
        """Turn the tool axis by ``angle_rad`` about base axis ``axis``."""
        return self.motion.jog_tilt(axis, angle_rad)

    def set_gizmo_target(self, T_B_E: np.ndarray) -> None:
        """An absolute tool target from the gizmo (pose of E in B)."""
        self.motion.set_gizmo_target(T_B_E)

    def estop(self) -> None:
        """Latch the e-stop: motion stops, a running robot program is aborted."""
        self.motion.estop()

    def reset_estop(self) -> str:
        return self.motion.reset_estop()

    def estop_latched(self) -> bool:
        return self.motion.estop_latched()

    def wait_until_still(self, timeout: float = 20.0) -> bool:
        """Block until the tool is still (headless use)."""
        return self.motion.wait_until_still(timeout)

    def motion_md(self) -> str:
        return self.motion.motion_md()

    # --- reports (`Reports`) ---------------------------------------------------------------------

    def results(self) -> dict[str, Any]:
        """Everything measured so far (JSON-ready; mm and degrees)."""
        return self.reports.results()

    def results_json(self) -> str:
        return self.reports.results_json()

    def results_csv(self) -> str:
        return self.reports.results_csv()

    def plot_image(self) -> np.ndarray | None:
        return self.reports.plot_image()

    def plot_png(self) -> bytes:
        return self.reports.plot_png()

    def steps_md(self) -> str:
        return self.reports.steps_md(self.status())

    def scenario_md(self) -> str:
        return self.reports.scenario_md()

    def estimate_md(self) -> str:
        return self.reports.estimate_md()

    def results_md(self) -> str:
        return self.reports.results_md()

    def table_v_md(self) -> str:
        return self.reports.table_v_md()

    # --- the names the tests read from before the parts existed (so they need no change) ----------

    @property
    def _log_path(self) -> Path | None:
        return self.log.path

    @_log_path.setter
    def _log_path(self, path: Path | None) -> None:
        self.log.path = path

    @property
    def _capture(self) -> Any:
        return self.store.capture

    @property
    def _truth(self) -> Any:
        return self.store.truth

    @property
    def _estimates(self) -> dict[int, Any]:
        return self.store.estimates

    @property
    def _estimate(self) -> Any:
        """The chosen datum's estimate, or None."""
        return self.store.estimate(self.site.datum)

    @property
    def _view_sets(self) -> dict[int, list[Any]]:
        return self.store.view_sets

    @property
    def _compensation(self) -> Any:
        return self.store.compensation

    @_compensation.setter
    def _compensation(self, value: Any) -> None:
        self.store.set_compensation(value)

    def _calibration_X(self) -> np.ndarray | None:
        return self.hand_eye.X()

    def _calibration_intrinsics(self) -> Any:
        return self.hand_eye.intrinsics()

    def _search_marker(self, X: np.ndarray, nominal: np.ndarray, azimuth: float) -> int:
        return self.guidance.search_marker(X, nominal, azimuth)


def _open_spacemouse():
    """The hidapi SpaceMouse driver (hot-plug: fine without a device), or None if hidapi is unusable."""
    try:
        from app.input.spacemouse import SpaceMouse

        return SpaceMouse()
    except Exception:
        return None
