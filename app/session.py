"""The operator session: one simulated station, its teleop loop, the hand-eye calibration and the
measurement workflow, as one stateful object that the browser UI and the headless run share.

Workflow (DESIGN.md data flow)::

    move to station -> guide (SpaceMouse / gizmo / jog) -> calibrate or load X -> auto-align
      -> capture -> estimate T_B_T -> compensate (M) -> preview (paths, per-hole errors)

Each step checks its preconditions first; a missing one raises `StepError` whose message names
it, and nothing changes. The measurement sees only what a real controller would (images, depth,
``T_B_E`` from FK, the calibrated X, the nominal workpiece); the ground truth the station keeps
(D, true camera) is used only to score the preview and to draw the 3D scene.

Threads: MuJoCo renders from ONE thread, so the station lives in an `app.station.StationThread`
and every call that touches it is queued there. The teleop loop runs in its own 100 Hz thread;
the station follows its joint state whenever it renders. Long steps (calibration, auto-align,
the Table V study) run on a one-worker step pool, so an e-stop is never stuck behind them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: no display here

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from robot import job, track  # noqa: E402
from robot.kinematics import TriMule  # noqa: E402
from robot.track import PAPER_CASES, Deviation, random_deviation  # noqa: E402

DEFAULT_CALIBRATION = Path("calibration.json")
"""Where `trimule calibrate` writes X by default; the session loads it at start if present."""

STEPS = ("station", "guide", "calibration", "align", "capture", "estimate", "compensate", "preview")
"""Workflow steps in order (keys of `SessionStatus.steps`)."""

STEP_TITLES = {
    "station": "Move to station",
    "guide": "Guide the camera to the marker",
    "table_v": "Table V study",
    "calibration": "Calibrate hand-eye / load calibration",
    "align": "Auto-align (optional)",
    "capture": "Capture marker",
    "estimate": "Estimate pose",
    "compensate": "Compensate",
    "preview": "Preview",
}


def _align_azimuths() -> tuple[float, ...]:
    """View-tilt directions tried for the primary datum, in order (`app.experiments.DATUM_AZIMUTHS`):
    each keeps the camera on the side away from the plate's holes and secondary datum."""
    from app.experiments import DATUM_AZIMUTHS

    return tuple(DATUM_AZIMUTHS[0])


ALIGN_TOLERANCE = (0.001, math.radians(0.3))
"""Auto-align is done when the re-planned camera pose is within 1 mm and 0.3° of the current one."""


class StepError(Exception):
    """A workflow step refused to run: a precondition is missing. Nothing was changed.

    Attributes:
        step: the step that was asked for (a `STEPS` key, or "jog", "reset", ...).
        missing: short name of the missing precondition ("calibration", "marker_in_view",
            "estop_clear", "capture", ...).
    """

    def __init__(self, step: str, missing: str, message: str) -> None:
        super().__init__(message)
        self.step = step
        self.missing = missing


@dataclass(frozen=True)
class LiveView:
    """One frame for the camera panel.

    Attributes:
        image: (H, W, 3) uint8 RGB with the detection overlay and, if needed, a guidance arrow.
        in_view: the whole marker was detected and identified in this frame.
        guidance_md: a sentence for the operator: what is seen, or where the marker is and how far.
    """

    image: np.ndarray
    in_view: bool
    guidance_md: str


@dataclass(frozen=True)
class SessionStatus:
    """A snapshot of the session for the UI.

    Attributes:
        station: current track station.
        scenario: label of the deviation in force ("case-a", "random seed 7", "typed", ...).
        steps: step key -> done.
        calibration: where X came from, or None.
        busy: name of the long step running, or None.
    """

    station: int
    scenario: str
    steps: dict[str, bool]
    calibration: str | None
    busy: str | None


class Session:
    """The operator session (see the module docstring).

    Args:
        scenario: a scenario TOML path, a parsed `app.station.scenario.Scenario`, or None for the
            embedded default (station 0, the paper's case a).
        calibration_path: a calibration file to load at start if it exists (default
            `DEFAULT_CALIBRATION`); None starts uncalibrated.
        log_path: optional JSON session log, rewritten atomically after every step.
        spacemouse: try to open a SpaceMouse over hidapi (hot-plug; absent is fine).
    """

    def __init__(
        self,
        scenario: Any = None,
        *,
        calibration_path: Path | str | None = DEFAULT_CALIBRATION,
        log_path: Path | str | None = None,
        spacemouse: bool = True,
    ) -> None:
        from app.station.scenario import Scenario, load_scenario
        from app.station.station import SimStation, StationThread
        from app.teleop.loop import TeleopLoop

        if scenario is None:
            scenario = Scenario(name="default", station=0, seed=7, deviation=PAPER_CASES["case-a"])
        elif not isinstance(scenario, Scenario):
            scenario = load_scenario(scenario)
        self.scenario = scenario
        self.robot = TriMule()
        self._station_index = scenario.station
        self._deviation = scenario.deviation_for()
        self._deviation_label = scenario.name if scenario.deviation is not None else f"random seed {scenario.seed}"
        sensor = scenario.camera.sensor(scenario.seed)
        deviations = {scenario.station: self._deviation}
        self._station = StationThread(
            lambda: SimStation(scenario.station, deviations=deviations, seed=scenario.seed, sensor=sensor)
        )
        self.camera = self._station.call(lambda s: s.camera)
        device = _open_spacemouse() if spacemouse else None
        self.teleop = TeleopLoop(self.robot, spacemouse=device)
        self.teleop.start()
        self._steps = ThreadPoolExecutor(max_workers=1, thread_name_prefix="session-step")
        self._lock = threading.RLock()
        self._busy: str | None = None
        self._abort = threading.Event()
        self._listeners: list[Callable[[], None]] = []
        self._log_path = Path(log_path) if log_path else None
        self._log: list[dict[str, Any]] = []
        self._calibration: Any = None
        self._calibration_source: str | None = None
        self._live_detected = False
        self._reset_measurement()
        self._table_v: dict[str, Any] | None = None
        self._calibration_file = Path(calibration_path) if calibration_path is not None else DEFAULT_CALIBRATION
        if calibration_path is not None and Path(calibration_path).is_file():
            try:
                self.load_calibration(calibration_path)
            except StepError as exc:
                self._last_message = f"Error: {exc}"
                self._record("calibration", "refused", str(exc))

    # ------------------------------------------------------------------ lifecycle, listeners

    def close(self) -> None:
        """Stop the teleop loop, the step worker and the station's render thread."""
        self._abort.set()
        self.teleop.stop()
        self._steps.shutdown(wait=True, cancel_futures=True)
        self._station.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def on_change(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` after every change of workflow state (from the changing thread)."""
        self._listeners.append(callback)

    def _changed(self) -> None:
        for cb in list(self._listeners):
            cb()

    def _reset_measurement(self) -> None:
        self._capture: Any = None
        self._truth: Any = None
        self._estimate: Any = None
        self._compensation: Any = None
        self._preview: dict[str, Any] | None = None

    # ------------------------------------------------------------------ read-only views

    def station_count(self) -> int:
        return len(track.STATION_X)

    def camera_fovy_rad(self) -> float:
        return math.radians(self.camera.fovy_deg)

    def urdf(self):
        """The robot URDF (yourdfpy) for the 3D scene."""
        from robot.urdf_pose import load_robot_urdf

        return load_robot_urdf()

    def status(self) -> SessionStatus:
        with self._lock:
            steps = {
                "station": True,
                "guide": self._live_detected or self._capture is not None,
                "calibration": self._calibration is not None,
                "align": False,
                "capture": self._capture is not None,
                "estimate": self._estimate is not None,
                "compensate": self._compensation is not None,
                "preview": self._preview is not None,
            }
            steps["align"] = bool(getattr(self, "_aligned", False))
            return SessionStatus(
                station=self._station_index,
                scenario=self._deviation_label,
                steps=steps,
                calibration=self._calibration_source,
                busy=self._busy,
            )

    def robot_drawing(self):
        """Robot pose for the 3D scene: true base (simulated world), FK tool pose, true mounting."""
        from app.ui.scene import RobotDrawing
        from robot.camera_mount import T_E_C_MOUNT
        from robot.urdf_pose import urdf_configuration

        state = self.teleop.state()
        T_W_B = track.T_W_B_nominal(self._station_index) @ self._deviation.matrix
        return RobotDrawing(
            T_W_B=T_W_B,
            T_B_E=state.T_B_E,
            T_E_C=np.asarray(T_E_C_MOUNT),
            urdf_cfg=urdf_configuration(state.joints),
        )

    def datum_pose_W(self) -> np.ndarray:
        """Pose of the current station's primary datum T in W (the workpiece is fixed: true = nominal)."""
        return job.T_W_P @ job.T_P_datum(self._station_index, 0)

    def T_B_T_nominal(self) -> np.ndarray:
        """Where the nominal model puts the primary datum in the (nominal) base frame B."""
        return np.linalg.inv(track.T_W_B_nominal(self._station_index)) @ self.datum_pose_W()

    # ------------------------------------------------------------------ live camera + guidance

    def live_view(self) -> LiveView:
        """Render the eye camera at the teleop pose, detect the marker, draw the overlay and guidance.

        The live frame is the ideal render (no sensor noise; the capture applies the sensor model).
        """
        state = self.teleop.state()
        key = (state.joints, self._station_index, self._deviation, self._calibration_source)
        cached = self._live_cache
        if cached is not None and cached[0] == key:
            return cached[1]  # the robot has not moved: the same picture, no render
        live = self._render_live(state)
        self._live_cache = (key, live)
        return live

    _live_cache: tuple[Any, LiveView] | None = None

    def _render_live(self, state) -> LiveView:
        from vision.detect import detect_marker, draw_overlay
        from vision.exceptions import RefusedView
        from vision.pose import solve_pnp

        def render(s):
            s.set_joints(state.joints)
            rgb, _ = s.render_ideal(depth=False)
            return rgb, s.ideal_camera

        rgb, cam = self._station.call(render)
        try:
            det = detect_marker(rgb, cam, expected_px=self._expected_px(state.T_B_E, cam))
        except RefusedView as refusal:
            self._live_detected = False
            image = draw_overlay(rgb, None, refusal=refusal)
            text = self._guidance(state.T_B_E, image, cam, reason=f"{refusal.reason}: {refusal.detail}")
            return LiveView(image=image, in_view=False, guidance_md=text)
        T_C_T = None
        try:
            T_C_T = solve_pnp(det.centres_ideal_px, cam).T_C_T
        except Exception:  # a pose is only decoration here; the capture step judges the view
            T_C_T = None
        self._live_detected = True
        image = draw_overlay(rgb, det, T_C_T=T_C_T, camera=cam)
        q = det.quality
        text = f"**Marker in view**: {q.circles_found}/{q.circles_expected} circles"
        if T_C_T is not None:
            dist = float(np.linalg.norm(T_C_T[:3, 3]))
            tilt = math.degrees(math.acos(min(1.0, abs(T_C_T[2, 2]))))
            text += f", {dist * 1e3:.0f} mm away, tilt {tilt:.0f}°"
            if not 20.0 <= tilt <= 40.0:
                text += " — *Auto-align* tilts to the 20–40° measuring pose"
        return LiveView(image=image, in_view=True, guidance_md=text + ". Ready to *Capture marker*.")

    def _expected_px(self, T_B_E: np.ndarray, cam) -> tuple[float, float] | None:
        """Where the nominal model images the datum origin (ideal pixels), if calibrated and ahead:
        the detector then picks that marker when several are complete in view."""
        X = self._calibration_X()
        if X is None:
            return None
        p_C = np.linalg.inv(T_B_E @ X) @ self.T_B_T_nominal()[:, 3]
        if p_C[2] <= 1e-3:
            return None
        return (float(cam.fx * p_C[0] / p_C[2] + cam.cx), float(cam.fy * p_C[1] / p_C[2] + cam.cy))

    def _guidance(self, T_B_E: np.ndarray, image: np.ndarray, cam, *, reason: str) -> str:
        """Where the datum is from the nominal model, drawn as an arrow on ``image`` (in place).

        With a calibration the camera pose is ``T_B_E @ X``; without one the camera is taken to
        look along the tool axis (the design intent; a few cm off), and the text says so.
        """
        X = self._calibration_X()
        T_B_C = T_B_E @ X if X is not None else T_B_E
        p_B = self.T_B_T_nominal()[:3, 3]
        p_C = np.linalg.inv(T_B_C)[:3, :] @ np.append(p_B, 1.0)
        lateral_B = T_B_C[:3, :3] @ np.array([p_C[0], p_C[1], 0.0])
        h, w = image.shape[:2]
        centre = np.array([w / 2.0, h / 2.0])
        if p_C[2] > 1e-3:
            uv = np.array([cam.fx * p_C[0] / p_C[2] + cam.cx, cam.fy * p_C[1] / p_C[2] + cam.cy])
        else:
            uv = centre + np.array([p_C[0], p_C[1]]) * 1e4
        direction = uv - centre
        inside = 0 <= uv[0] < w and 0 <= uv[1] < h
        if not inside and np.linalg.norm(direction) > 1e-6:
            tip = centre + direction / np.linalg.norm(direction) * (0.42 * min(w, h))
            cv2.arrowedLine(
                image, tuple(int(v) for v in centre), tuple(int(v) for v in tip), (255, 140, 0), 4, cv2.LINE_AA, 0, 0.25
            )
        elif inside:
            cv2.circle(image, (int(uv[0]), int(uv[1])), 18, (255, 140, 0), 2, cv2.LINE_AA)
        moves = [
            f"{'+' if v > 0 else '-'}{name} {abs(v) * 1e3:.0f} mm"
            for name, v in zip(("X", "Y"), lateral_B[:2], strict=True)
            if abs(v) >= 0.005
        ]
        where = "inside the image (partly seen)" if inside else "outside the image (arrow)"
        text = (
            f"**Marker not in view** ({reason}). Model: it is {where}, {np.hypot(*lateral_B[:2]) * 1e3:.0f} mm "
            f"off the {'optical axis' if X is not None else 'tool axis'}, {p_C[2] * 1e3:.0f} mm ahead."
        )
        if moves:
            text += " Suggested jog: " + ", ".join(moves) + "."
        if X is None:
            text += " (Approximate until hand-eye is calibrated.)"
        return text

    # ------------------------------------------------------------------ scenario and station

    def set_deviation(
        self,
        kind: str,
        *,
        seed: int | None = None,
        translation_mm: Any = None,
        rotation_deg: Any = None,
    ) -> str:
        """Set the hidden deviation D at the current station and re-apply it.

        Args:
            kind: "case-a", "case-b", "case-c" (the paper's), "random (seeded)" (with ``seed``),
                "typed values" (``translation_mm`` in B, ``rotation_deg`` = α, β, γ) or "none".

        Raises:
            StepError: unknown kind, a typed value beyond the deviation bounds (names it), or a
                step is running.
        """
        from robot.errors import ParameterError
        from robot.track import DeviationBounds

        self._require_idle("scenario")
        if kind in PAPER_CASES:
            D, label = PAPER_CASES[kind], kind
        elif kind.startswith("random"):
            s = int(seed if seed is not None else self.scenario.seed)
            D, label = random_deviation(s), f"random seed {s}"
        elif kind.startswith("typed"):
            try:
                D = Deviation.from_mm_deg(tuple(translation_mm), tuple(rotation_deg))
                DeviationBounds().check(D, key="deviation")
            except (ParameterError, TypeError, ValueError) as exc:
                raise StepError("scenario", "valid_deviation", f"Deviation refused: {exc}") from None
            label = "typed " + _deviation_text(D)
        elif kind == "none":
            D, label = Deviation(), "none"
        else:
            raise StepError("scenario", "valid_deviation", f"Unknown deviation kind {kind!r}")
        k = self._station_index
        self._station.call(lambda s: s.move_to(k, D))
        with self._lock:
            self._deviation, self._deviation_label = D, label
            self._aligned = False
            self._reset_measurement()
        self._record("scenario", "ok", label)
        self._changed()
        return f"Deviation at S{k}: {label} (hidden from the measurement). Measure again."

    def move_to_station(self, station: int) -> str:
        """Relocate the carriage to ``station``; its deviation (seeded draw) is applied, hidden."""
        self._require_idle("station")
        self._require_estop_clear("station")
        if not 0 <= int(station) < self.station_count():
            raise StepError("station", "valid_station", f"No station S{station}: 0..{self.station_count() - 1}")
        k = int(station)
        D = self._deviation if k == self._station_index else self._station.call(lambda s: s.deviation_for(k))
        self._station.call(lambda s: s.move_to(k, D))
        with self._lock:
            if k != self._station_index:
                self._deviation_label = f"seeded draw (seed {self.scenario.seed}, S{k})"
            self._station_index, self._deviation = k, D
            self._aligned = False
            self._reset_measurement()
        self._record("station", "ok", f"S{k}")
        self._changed()
        return f"At station S{k}. Guide the camera to the datum marker."

    # ------------------------------------------------------------------ motion

    def _require_idle(self, step: str) -> None:
        if self._busy is not None:
            raise StepError(step, "idle", f"{self._busy} is running; wait for it or press E-STOP.")

    _estop_pending = False
    """Set by `estop` until the teleop loop's next snapshot shows the latch (at most one tick)."""

    def estop_latched(self) -> bool:
        """True while the e-stop is latched (from the UI, or a SpaceMouse e-stop button)."""
        if self.teleop.state().estopped:
            self._estop_pending = False
            return True
        return self._estop_pending

    def _require_estop_clear(self, step: str) -> None:
        if self.estop_latched():
            raise StepError(step, "estop_clear", "The e-stop is latched: click Reset e-stop first.")

    def _require_motion(self, step: str) -> None:
        self._require_estop_clear(step)
        self._require_idle(step)
        if not self._deadman:
            raise StepError(step, "deadman", "Motion needs the deadman: tick Enable motion (deadman) first.")

    _deadman = False

    def set_deadman(self, held: bool) -> None:
        """The UI's enable (deadman): motion only while True. Cleared on every control change."""
        self._deadman = bool(held)
        self.teleop.set_ui_enable(self._deadman)

    def deadman_held(self) -> bool:
        """The UI's enable as the session holds it (False after a reset or a control change)."""
        return self._deadman

    def jog_translate(self, axis: int, step_m: float) -> str:
        """Move the tool tip by ``step_m`` along base axis ``axis`` (0 x_B, 1 y_B, 2 z_B), capped speed."""
        self._require_motion("jog")
        v = [0.0, 0.0, 0.0]
        v[axis] = float(step_m)
        self.teleop.jog_step(translation_B=v)
        return ""

    def jog_tilt(self, axis: int, angle_rad: float) -> str:
        """Turn the tool axis by ``angle_rad`` about base axis ``axis`` (0 x_B, 1 y_B)."""
        self._require_motion("jog")
        w = [0.0, 0.0, 0.0]
        w[axis] = float(angle_rad)
        self.teleop.jog_step(rotation_B=w)
        return ""

    def set_gizmo_target(self, T_B_E: np.ndarray) -> None:
        """An absolute tool target from the gizmo (pose of E in B; spin about the tool axis ignored)."""
        self._require_motion("gizmo")
        self.teleop.set_gizmo_pose(T_B_E)

    def estop(self) -> None:
        """Latch the e-stop (any client): motion stops, a running auto-align is aborted."""
        self._abort.set()
        self._estop_pending = True
        self.teleop.estop("operator (UI)")
        self._record("estop", "latched", "")
        self._changed()

    def reset_estop(self) -> str:
        """Clear a latched e-stop; motion then needs the deadman pressed afresh."""
        if not self.estop_latched():
            raise StepError("reset", "estop_latched", "The e-stop is not latched.")
        self.teleop.reset()
        self._estop_pending = False
        self.set_deadman(False)
        self._record("estop", "reset", "")
        self._changed()
        return "E-stop reset. Tick Enable motion (deadman) to move again."

    def wait_until_still(self, timeout: float = 20.0) -> bool:
        """Block until the teleop loop has no pending target and the tool is still (headless use)."""
        t_end = time.monotonic() + timeout
        quiet = 0
        while time.monotonic() < t_end:
            s = self.teleop.state()
            quiet = quiet + 1 if (s.target is None and not s.moving) else 0
            if quiet >= 3:
                return True
            time.sleep(0.02)
        return False

    def motion_md(self) -> str:
        """The motion status line: pose, speed, deadman, e-stop, device, limits."""
        s = self.teleop.state()
        tip = np.asarray(s.tool_tip_B) * 1e3
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, s.tool_axis_B[2]))))
        lines = [
            f"Tool tip in B: ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm · axis tilt {tilt:.1f}° · "
            f"speed {s.tcp_speed * 1e3:.0f}/{s.tcp_speed_cap * 1e3:.0f} mm/s",
            f"Deadman: {'held' if s.deadman_held else 'released'}{' (armed)' if s.armed else ''} · "
            f"E-stop: {'**LATCHED** (' + str(s.estop_reason) + ')' if s.estopped else 'clear'}",
            "SpaceMouse: " + (s.device.message if s.device is not None else "not used"),
        ]
        limits = [x for x in s.limits_hit if x not in ("deadman",)]
        if limits:
            lines.append("Limited by: " + ", ".join(limits))
        if s.messages:
            lines.append("Last: " + s.messages[-1])
        return "  \n".join(lines)

    # ------------------------------------------------------------------ workflow steps

    def _calibration_X(self) -> np.ndarray | None:
        """The calibrated hand-eye X = T_E_C (4x4), or None."""
        cal = self._calibration
        if cal is None:
            return None
        return np.asarray(getattr(cal, "X", cal), dtype=float)

    def _require_calibration(self, step: str) -> np.ndarray:
        X = self._calibration_X()
        if X is None:
            raise StepError(
                step,
                "calibration",
                f"{STEP_TITLES.get(step, step)} needs the hand-eye calibration X: "
                "click Calibrate hand-eye or Load calibration first.",
            )
        return X

    def _capture_now(self, *, with_truth: bool):
        """Render a capture (sensor model applied) at the current teleop pose, on the render thread."""
        joints = self.teleop.state().joints

        def grab(s):
            s.set_joints(joints)
            return s.capture_with_truth() if with_truth else (s.capture(), None)

        return self._station.call(grab)

    def _run_long(self, name: str, fn: Callable[[], str]) -> Future:
        """Run a long step on the step worker; marks the session busy and reports on completion."""
        self._require_idle(name)
        with self._lock:
            self._busy = name
        self._abort.clear()
        self._changed()

        def body() -> str:
            try:
                message = fn()
                self._last_message = message
                return message
            except StepError as exc:
                self._last_message = f"Error: {exc}"
                raise
            except Exception as exc:  # reported to the operator, never swallowed silently
                self._last_message = f"Error: {name} failed: {exc}"
                raise
            finally:
                with self._lock:
                    self._busy = None
                self._changed()

        return self._steps.submit(body)

    _last_message = ""
    _aligned = False

    def last_message(self) -> str:
        """Result or error of the last long step (calibration, auto-align, Table V)."""
        return self._last_message

    def auto_align(self, *, wait: bool = False) -> str:
        """Closed-loop visual servoing to the measuring pose (paper's fine adjustment).

        Each iteration measures the datum in a fresh image, plans the camera pose at
        `app.workflow.MEASURING_DISTANCE` and `MEASURING_TILT` from the MEASURED datum
        (`app.station.planning.plan_look_at` with the calibrated X), and sends it to the teleop loop
        as a target, which moves there within the speed caps while the deadman is held. It stops
        when the re-planned pose agrees with the current one (`ALIGN_TOLERANCE`), on e-stop, or
        after 5 iterations.

        Preconditions: calibration, e-stop clear, deadman held, marker in view.
        """
        X = self._require_calibration("align")
        self._require_motion("align")
        measured = self._measure_live(X, "align")
        future = self._run_long("Auto-align", lambda: self._servo(X, measured))
        if wait:
            return future.result()
        return "Auto-align started: the robot moves to the measuring pose (E-STOP aborts)."

    def guide_from_model(self, *, wait: bool = True) -> str:
        """Coarse guidance without an operator (headless): aim the camera at the datum where the
        NOMINAL model puts it (`app.workflow.T_B_T_nominal`), at the measuring distance and tilt,
        through the teleop loop (speed caps, deadman). Auto-align then refines from the image.

        Preconditions: calibration (to aim the camera, not the tool), e-stop clear, deadman held.
        """
        from app.station.planning import plan_look_at
        from app.workflow import MEASURING_DISTANCE, T_B_T_nominal
        from robot.errors import UnreachableError

        X = self._require_calibration("guide")
        self._require_motion("guide")
        from app.workflow import MEASURING_TILT

        plan, error = None, None
        for az in _align_azimuths():
            try:
                plan = plan_look_at(
                    T_B_T_nominal(self._station_index),
                    MEASURING_DISTANCE,
                    MEASURING_TILT,
                    az,
                    X,
                    C_previous=self.teleop.state().joints.C,
                )
                break
            except UnreachableError as exc:
                error = exc
        if plan is None:
            raise StepError("guide", "reachable_pose", f"Guide: the nominal datum view is out of reach ({error}).")
        self.teleop.set_gizmo_pose(plan.T_B_E)
        if wait:
            self.wait_until_still(timeout=30.0)
        self._record("guide", "ok", "aimed at the nominal datum")
        return "Camera aimed at the datum from the nominal model."

    def _measure_live(self, X: np.ndarray, step: str):
        from app.workflow import measure_datum
        from vision.exceptions import RefusedView

        capture, _ = self._capture_now(with_truth=False)
        try:
            return measure_datum(capture, X, station=self._station_index, T_B_T_expected=self.T_B_T_nominal())
        except RefusedView as exc:
            raise StepError(
                step,
                "marker_in_view",
                f"{STEP_TITLES[step]}: the marker is not usable in view ({exc}). "
                "Guide the camera until the whole marker is seen.",
            ) from None

    def _servo(self, X: np.ndarray, measured) -> str:
        from app.station.planning import plan_look_at
        from app.workflow import MEASURING_DISTANCE, MEASURING_TILT
        from robot.errors import UnreachableError

        azimuth = None
        plan = None
        for iteration in range(1, 6):
            C_prev = self.teleop.state().joints.C
            candidates = (azimuth,) if azimuth is not None else _align_azimuths()
            plan = None
            for az in candidates:
                try:
                    plan = plan_look_at(measured.T_B_T, MEASURING_DISTANCE, MEASURING_TILT, az, X, C_previous=C_prev)
                    azimuth = az
                    break
                except UnreachableError:
                    continue
            if plan is None:
                raise StepError("align", "reachable_pose", "Auto-align: no measuring pose is reachable from here.")
            current = self.teleop.state().T_B_E @ X
            d_pos = float(np.linalg.norm(plan.T_B_C[:3, 3] - current[:3, 3]))
            d_ang = math.acos(max(-1.0, min(1.0, float(plan.T_B_C[:3, 2] @ current[:3, 2]))))
            if d_pos < ALIGN_TOLERANCE[0] and d_ang < ALIGN_TOLERANCE[1]:
                with self._lock:
                    self._aligned = True
                self._record("align", "ok", f"{iteration - 1} moves")
                return (
                    f"Auto-align done after {iteration - 1} move(s): camera {MEASURING_DISTANCE * 1e3:.0f} mm from "
                    f"the datum, tilt {math.degrees(MEASURING_TILT):.0f}°. Capture marker next."
                )
            self.teleop.set_gizmo_pose(plan.T_B_E)
            self._wait_motion()
            measured = self._measure_live(X, "align")
        with self._lock:
            self._aligned = True
        return "Auto-align stopped after 5 moves (close to the measuring pose). Capture marker next."

    def _wait_motion(self, timeout: float = 30.0) -> None:
        t_end = time.monotonic() + timeout
        time.sleep(0.05)
        while time.monotonic() < t_end:
            s = self.teleop.state()
            if self._abort.is_set() or s.estopped:
                raise StepError("align", "estop_clear", "Auto-align aborted: the e-stop was pressed.")
            if not s.armed:
                raise StepError("align", "deadman", "Auto-align paused: the deadman was released.")
            if s.target is None and not s.moving:
                return
            time.sleep(0.02)
        raise StepError("align", "reachable_pose", "Auto-align: the robot did not reach the measuring pose in time.")

    def capture(self) -> str:
        """Capture the marker view (image, depth, controller T_B_E); refused unless the marker is in view."""
        from vision.detect import detect_marker
        from vision.exceptions import RefusedView

        self._require_idle("capture")
        s = self.teleop.state()
        if s.moving or s.target is not None:
            raise StepError("capture", "robot_still", "Capture marker: the robot is still moving; wait until it stops.")
        capture, truth = self._capture_now(with_truth=True)
        try:
            detection = detect_marker(
                capture.rgb, capture.camera, expected_px=self._expected_px(capture.T_B_E, capture.camera)
            )
        except RefusedView as exc:
            raise StepError(
                "capture",
                "marker_in_view",
                f"Capture marker: the marker is not in view ({exc}). "
                "Guide the camera to it (the camera panel shows where) and try again.",
            ) from None
        with self._lock:
            self._reset_measurement()
            self._capture, self._truth, self._detection = capture, truth, detection
        q = detection.quality
        self._record("capture", "ok", f"{q.circles_found}/{q.circles_expected} circles")
        self._changed()
        return f"Captured: {q.circles_found}/{q.circles_expected} circles identified. Estimate pose next."

    def estimate(self) -> str:
        """Estimate the datum pose T_B_T = T_B_E · X · T_C_T from the capture (PnP, eccentricity-corrected)."""
        from app.workflow import measure_datum
        from vision.exceptions import RefusedView

        self._require_idle("estimate")
        if self._capture is None:
            raise StepError(
                "estimate", "capture", "Estimate pose needs a captured marker view: click Capture marker first."
            )
        X = self._require_calibration("estimate")
        try:
            m = measure_datum(self._capture, X, station=self._station_index, T_B_T_expected=self.T_B_T_nominal())
        except RefusedView as exc:
            raise StepError(
                "estimate",
                "good_view",
                f"Estimate pose refused the view ({exc}). Auto-align or re-guide, then capture again.",
            ) from None
        with self._lock:
            self._estimate, self._compensation, self._preview = m, None, None
        self._record("estimate", "ok", _pose_text(m.T_B_T))
        self._changed()
        return "Datum pose estimated. Compensate next."

    def compensate(self) -> str:
        """Best-fit M from the nominal and measured marker points (paper eq. 8) and the compensated path."""
        from app.workflow import compensated_trajectory, fit_compensation

        self._require_idle("compensate")
        if self._estimate is None:
            raise StepError(
                "compensate", "estimate", "Compensate needs an estimated datum pose: click Estimate pose first."
            )
        fit = fit_compensation([self._estimate])
        path = compensated_trajectory(self._station_index, fit.M)
        with self._lock:
            self._compensation = (fit, path)
        self._record("compensate", "ok", f"rms {fit.rms * 1e3:.4f} mm")
        self.preview(_internal=True)
        return f"M computed: best-fit residual rms {fit.rms * 1e3:.4f} mm, max {fit.max * 1e3:.4f} mm. Preview shown."

    def preview(self, *, _internal: bool = False) -> str:
        """Paths (theoretical, uncompensated, compensated) and per-hole errors scored against ground truth."""
        from app.workflow import executed_in_world, score_case, theoretical_trajectory

        if self._compensation is None:
            raise StepError("preview", "compensation", "Preview needs the compensation: click Compensate first.")
        fit, path = self._compensation
        k = self._station_index
        labels, theory_B = theoretical_trajectory(k)
        score = score_case(k, fit.M, self._truth)
        intended_W = np.array([self.datum_pose_W() @ w.T_T_E for w in job.drilling_trajectory(k)])
        paths = {
            "theoretical": intended_W[:, :3, 3],
            "uncompensated": executed_in_world(theory_B, self._truth)[:, :3, 3],
            "compensated": executed_in_world(path, self._truth)[:, :3, 3],
        }
        drill = [i for i, label in enumerate(labels) if label.endswith("drill")]
        with self._lock:
            self._preview = {"score": score, "paths": paths, "holes": {n: p[drill] for n, p in paths.items()}}
        self._record("preview", "ok", json.dumps(score.as_dict()))
        self._changed()
        worst = max(max(h.after_mm) for h in score.holes)
        before = max(max(h.before_mm) for h in score.holes)
        return f"Preview: worst hole error after compensation {worst:.4f} mm (before {before:.2f} mm)."

    def preview_paths(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
        """(paths_W, holes_W) of the preview for the 3D scene, or None."""
        p = self._preview
        return None if p is None else (p["paths"], p["holes"])

    # ------------------------------------------------------------------ calibration

    def calibrate(self, *, wait: bool = False) -> str:
        """Automatic hand-eye calibration in the simulated station (`app.calibration`), AX = XB.

        The routine is a robot program in its own simulated station with the same scene (poses
        planned with rotations about two axes, five OpenCV methods, degeneracy refused); the
        operator's robot does not move. The result replaces X and invalidates later steps.
        """
        self._require_estop_clear("calibration")
        try:
            from app.calibration import calibrate_in_station
        except ImportError:
            raise StepError(
                "calibration",
                "calibration_routine",
                "Calibrate hand-eye is not available yet in this build: "
                "use Load calibration (a file from `trimule calibrate`).",
            ) from None

        def run() -> str:
            result = calibrate_in_station(seed=self.scenario.seed)
            with self._lock:
                self._calibration, self._calibration_source = result, "calibrated in this session"
                self._estimate = self._compensation = self._preview = None
            self._record("calibration", "ok", result.summary())
            return "Hand-eye calibrated: " + result.summary()

        future = self._run_long("Calibrate hand-eye", run)
        return future.result() if wait else "Hand-eye calibration started (10-15 views in the simulated station)."

    def load_calibration(self, path: Path | str | None = None) -> str:
        """Load X from a calibration file (default `DEFAULT_CALIBRATION`, written by `trimule calibrate`)."""
        from vision.exceptions import CalibrationFileError
        from vision.handeye import load_calibration

        self._require_idle("calibration")
        p = Path(path) if path is not None else self._calibration_file
        if not p.is_file():
            raise StepError(
                "calibration",
                "calibration_file",
                f"No calibration file at {p}: run `trimule calibrate --out {p}` or click Calibrate hand-eye.",
            )
        try:
            result = load_calibration(p)
        except CalibrationFileError as exc:
            raise StepError("calibration", "calibration_file", f"Calibration file {p} refused: {exc}") from None
        with self._lock:
            self._calibration, self._calibration_source = result, f"loaded from {p}"
            self._estimate = self._compensation = self._preview = None
        self._record("calibration", "loaded", str(p))
        self._changed()
        return f"Calibration loaded from {p} ({result.method}, {len(result.T_B_E)} samples)."

    # ------------------------------------------------------------------ Table V study

    def run_table_v(self, views: int = 10, *, wait: bool = False) -> str:
        """The paper's Table V study (`app.experiments.run_table_v`) for the current station and
        deviation, from ``views`` perspectives, in its own simulated station; results beside the paper's."""
        from app.experiments import run_table_v
        from app.station import Scenario, ViewOptions

        X = self._require_calibration("table_v")
        if not 1 <= int(views) <= 50:
            raise StepError("table_v", "valid_views", f"Table V views must be 1..50, got {views}")
        sc = self.scenario
        study = Scenario(
            name=f"table-v-S{self._station_index}",
            station=self._station_index,
            seed=sc.seed,
            deviation=self._deviation,
            camera=sc.camera,
            views=ViewOptions(count=int(views), distance_m=sc.views.distance_m, max_tilt_deg=sc.views.max_tilt_deg),
        )

        def run() -> str:
            result = run_table_v(study, X, sc.seed).as_dict()
            with self._lock:
                self._table_v = result
            self._record("table_v", "ok", json.dumps(result["mean_error_mm"]))
            return f"Table V study done over {result['views']} views (see the Scenario tab)."

        future = self._run_long("Table V study", run)
        return future.result() if wait else f"Table V study started ({views} views)."

    # ------------------------------------------------------------------ reports

    def results(self) -> dict[str, Any]:
        """Everything measured so far (JSON-ready; mm and degrees at this edge)."""
        with self._lock:
            out: dict[str, Any] = {
                "scenario": self.scenario.name,
                "station": self._station_index,
                "deviation": {"label": self._deviation_label, **self._deviation.as_dict()},
                "calibration": self._calibration_source,
            }
            if self._capture is not None:
                out["capture"] = {"circles": self._detection.quality.as_dict(), "T_B_E": _mat(self._capture.T_B_E)}
            if self._estimate is not None:
                m = self._estimate
                out["estimate"] = {
                    "T_B_T": _mat(m.T_B_T),
                    "std_translation_mm_C": (m.measurement.pose.std_translation_m * 1e3).tolist(),
                    "std_rotation_deg_C": np.degrees(m.measurement.pose.std_rotation_rad).tolist(),
                    "reprojection_rms_px": m.measurement.pose.rms_px,
                    "tilt_deg": math.degrees(m.measurement.pose.tilt_rad),
                    "quality": m.measurement.detection.quality.as_dict(),
                }
            if self._compensation is not None:
                fit, _ = self._compensation
                out["compensation"] = {"M": _mat(fit.M), **fit.report_mm()}
            if self._preview is not None:
                out.update(self._preview["score"].as_dict())
            if self._table_v is not None:
                out["table_v"] = self._table_v
        return out

    def results_json(self) -> str:
        return json.dumps(self.results(), indent=2, default=_json_default)

    def results_csv(self) -> str:
        """Per-hole errors before and after compensation, mm (absolute, per axis of B)."""
        if self._preview is None:
            raise StepError("results", "preview", "No results yet: run Capture, Estimate, Compensate first.")
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["hole", "before_x_mm", "before_y_mm", "before_z_mm", "after_x_mm", "after_y_mm", "after_z_mm"])
        score = self._preview["score"]
        for h in score.holes:
            w.writerow([h.hole, *(f"{v:.6f}" for v in h.before_mm), *(f"{v:.6f}" for v in h.after_mm)])
        w.writerow(
            ["orientation_deg", f"{score.orientation_before_deg:.6f}", "", "", f"{score.orientation_after_deg:.6f}"]
        )
        return buf.getvalue()

    def plot_image(self) -> np.ndarray | None:
        """Bar chart of per-hole errors before/after (RGB), or None before the preview."""
        if self._preview is None:
            return None
        return _error_plot(self._preview["score"])

    def plot_png(self) -> bytes:
        img = self.plot_image()
        if img is None:
            raise StepError("results", "preview", "No plot yet: run Capture, Estimate, Compensate first.")
        ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        return buf.tobytes()

    def _record(self, step: str, outcome: str, detail: str) -> None:
        """Append to the session log and rewrite it atomically (if a log path was given)."""
        entry = {"t": time.time(), "step": step, "outcome": outcome, "detail": detail}
        self._log.append(entry)
        if self._log_path is not None:
            from app.files import write_text_atomic

            write_text_atomic(
                self._log_path,
                json.dumps({"events": self._log, "results": self.results()}, default=_json_default, indent=1),
            )

    # ------------------------------------------------------------------ text for the UI

    def steps_md(self) -> str:
        st = self.status()
        lines = [
            f"**Station S{st.station}** · deviation: {st.scenario} (hidden) · calibration: {st.calibration or '—'}"
        ]
        for key in STEPS:
            lines.append(f"{'[x]' if st.steps[key] else '[ ]'} {STEP_TITLES[key]}")
        if st.busy:
            lines.append(f"*{st.busy} running…*")
        elif self._last_message:
            lines.append(self._last_message)
        return "  \n".join(lines)

    def scenario_md(self) -> str:
        return (
            f"Station S{self._station_index}; deviation in force: **{self._deviation_label}** "
            "(applied to the simulated carriage, hidden from the measurement)."
        )

    def estimate_md(self) -> str:
        m = self._estimate
        if m is None:
            return ""
        pose = m.measurement.pose
        t = m.T_B_T[:3, 3] * 1e3
        n = m.T_B_T[:3, 2]
        std_t = pose.std_translation_m * 1e3
        std_r = np.degrees(pose.std_rotation_rad)
        q = m.measurement.detection.quality
        text = (
            f"**Datum T in B**: ({t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}) mm, "
            f"normal ({n[0]:.5f}, {n[1]:.5f}, {n[2]:.5f})  \n"
            f"1σ (camera axes): {std_t[0]:.3f} / {std_t[1]:.3f} / {std_t[2]:.3f} mm, "
            f"{std_r[0]:.4f} / {std_r[1]:.4f} / {std_r[2]:.4f}°  \n"
            f"Quality: {q.circles_found}/{q.circles_expected} circles, reprojection rms {pose.rms_px:.3f} px, "
            f"tilt {math.degrees(pose.tilt_rad):.1f}°, blur σ {q.blur_sigma_px:.2f} px"
        )
        if self._compensation is not None:
            fit, _ = self._compensation
            text += (
                f"  \n**Best fit M**: residual rms {fit.rms * 1e3:.4f} mm, "
                f"max {fit.max * 1e3:.4f} mm over {len(fit.distances)} points"
            )
        return text

    def results_md(self) -> str:
        if self._preview is None:
            return "No results yet: Capture marker → Estimate pose → Compensate."
        score = self._preview["score"]
        rows = ["| hole | before x / y / z (mm) | after x / y / z (mm) |", "|---|---|---|"]
        for h in score.holes:
            b = " / ".join(f"{v:.3f}" for v in h.before_mm)
            a = " / ".join(f"{v:.4f}" for v in h.after_mm)
            rows.append(f"| {h.hole} | {b} | {a} |")
        rows.append(f"| orientation | {score.orientation_before_deg:.4f}° | {score.orientation_after_deg:.5f}° |")
        worst = max(max(h.after_mm) for h in score.holes)
        return (
            "**Errors per hole** (absolute, axes of B; green path = holes, red = uncompensated, blue = compensated)\n\n"
            + "\n".join(rows)
            + f"\n\nWorst after compensation: **{worst:.4f} mm**"
        )

    def table_v_md(self) -> str:
        from app import paper

        if self._table_v is None:
            return "Table V: not run yet."
        r = self._table_v
        mine = r.get("mean_error_mm", [float("nan")] * 3)
        rows = [
            "| | x (mm) | y (mm) | z (mm) | orientation (°) |",
            "|---|---|---|---|---|",
            "| this run | "
            + " | ".join(f"{v:.4f}" for v in mine)
            + f" | {r.get('mean_orientation_error_deg', float('nan')):.5f} |",
            "| paper | "
            + " | ".join(f"{v:.4f}" for v in paper.PAPER_TABLE_V_MEAN_MM)
            + f" | {paper.PAPER_TABLE_V_MEAN_ORIENTATION_DEG:.5f} |",
        ]
        return f"**Table V** ({r.get('views')} views)\n\n" + "\n".join(rows)


# ---------------------------------------------------------------------- helpers


def _open_spacemouse():
    """The hidapi SpaceMouse driver (hot-plug: fine without a device), or None if hidapi is unusable."""
    try:
        from app.input.spacemouse import SpaceMouse

        return SpaceMouse()
    except Exception:
        return None


def _deviation_text(D: Deviation) -> str:
    d = D.as_dict()
    t = ", ".join(f"{v:.2f}" for v in d["translation_mm"])
    r = ", ".join(f"{v:.3f}" for v in d["rotation_deg"])
    return f"({t}) mm, ({r})°"


def _pose_text(T: np.ndarray) -> str:
    return "position mm " + ", ".join(f"{v * 1e3:.3f}" for v in T[:3, 3])


def _mat(T: np.ndarray) -> list[list[float]]:
    return np.asarray(T, dtype=float).round(9).tolist()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _error_plot(score, width: int = 640, height: int = 300) -> np.ndarray:
    """Two bar panels (before | after), per hole and axis, each on its own mm scale (RGB uint8)."""
    img = np.full((height, width, 3), 255, np.uint8)
    colours = ((220, 60, 50), (60, 160, 60), (50, 90, 220))
    panels = (
        ("before compensation", [h.before_mm for h in score.holes]),
        ("after compensation", [h.after_mm for h in score.holes]),
    )
    pw = width // 2
    for p, (title, values) in enumerate(panels):
        x0, y0, y1 = p * pw + 45, 40, height - 40
        vmax = max(1e-6, *(max(v) for v in values)) * 1.15
        cv2.putText(img, title, (x0, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
        cv2.line(img, (x0, y1), (p * pw + pw - 10, y1), (0, 0, 0), 1)
        cv2.putText(
            img, f"{vmax / 1.15:.3g} mm", (x0 - 42, y0 + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1, cv2.LINE_AA
        )
        group = (pw - 70) / max(1, len(values))
        for i, v in enumerate(values):
            for a in range(3):
                bx = int(x0 + 8 + i * group + a * (group - 10) / 3)
                bh = int((y1 - y0) * v[a] / vmax)
                cv2.rectangle(img, (bx, y1 - bh), (bx + int((group - 14) / 3), y1), colours[a], -1)
            cv2.putText(
                img,
                f"h{i + 1}",
                (int(x0 + 8 + i * group + group / 3), y1 + 16),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.4,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
    for a, name in enumerate("xyz"):
        cv2.putText(
            img, name, (width - 70 + a * 20, height - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colours[a], 2, cv2.LINE_AA
        )
    return img
