"""The workflow steps (`WorkflowSteps`) with their precondition checks and reset rules.

Each step checks its preconditions first; a missing one raises `StepError` whose message names
it, and nothing changes. Steps: choose the datum -> capture -> estimate T_B_T (per datum; they
accumulate at a station) -> compensate (one M over every estimated datum) -> preview, the hand-eye
calibration (run or load), the Table V study, and the station and deviation; guidance and
auto-align are in `guidance`. `StepError` and the step names live in `errors` (re-exported here).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from app.session.errors import STEP_TITLES, STEPS, StepError, whole_number
from app.session.state import DATUM_NAMES, datums_text
from robot.track import PAPER_CASES, Deviation, random_deviation

if TYPE_CHECKING:
    from app.session.feed import CameraFeed
    from app.session.guidance import Guidance
    from app.session.handeye import HandEye
    from app.session.motion import Motion
    from app.session.reports import Reports
    from app.session.robot_id import RobotIdentificationStep
    from app.session.runner import StepRunner
    from app.session.state import Site
    from app.session.store import MeasurementStore

__all__ = ["STEPS", "STEP_TITLES", "StepError", "WorkflowSteps", "whole_number"]


class TableVStudy(Protocol):
    """The paper's Table V study as the session runs it: ``(scenario, X, seed, intrinsics)`` -> its
    result (``views``, ``mean_error_mm``, ``mean_orientation_error_deg`` and the ``paper``'s
    values). A dependency, so that the product never imports the studies (`app.study`)."""

    def __call__(self, scenario: Any, X: np.ndarray, seed: int, intrinsics: Any) -> dict[str, Any]: ...


class WorkflowSteps:
    """Station and deviation, datum choice, capture, estimate, compensate, preview; hand-eye
    calibration; the Table V study. It holds no state of its own: it applies each step's reset
    rules to the parts that do.

    Args:
        site: station, deviation and the chosen datum (it moves them).
        hand_eye: the calibration (it puts a new one in force).
        store: the measurements (it fills and resets them).
        feed: the camera sources and the simulated station's render thread.
        motion: the e-stop state (calibration and moves refuse while it is latched).
        guidance: where the chosen datum should be in the image, and the alignment it forgets.
        reports: the fit's text for the messages.
        runner: the step worker the long steps run on.
        record: appends an event to the session log (``record(step, outcome, detail)``).
        changed: the session's change signal.
        table_v_study: the Table V study the session offers.
        robot: the robot identification (Compensate goes through it at the station it was made at;
            a new hand-eye calibration drops it).
    """

    def __init__(
        self,
        site: Site,
        hand_eye: HandEye,
        store: MeasurementStore,
        feed: CameraFeed,
        motion: Motion,
        guidance: Guidance,
        reports: Reports,
        runner: StepRunner,
        record: Callable[[str, str, str], None],
        changed: Callable[[], None],
        table_v_study: TableVStudy | None = None,
        robot: RobotIdentificationStep | None = None,
    ) -> None:
        self._table_v_study = table_v_study
        self._robot = robot
        self._site = site
        self._hand_eye = hand_eye
        self._store = store
        self._feed = feed
        self._motion = motion
        self.teleop = motion.teleop
        self._guidance = guidance
        self._reports = reports
        self._runner = runner
        self._record = record
        self._changed = changed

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

        self._runner.require_idle("scenario")
        if kind in PAPER_CASES:
            D, label = PAPER_CASES[kind], kind
        elif kind.startswith("random"):
            seed = seed if seed is not None else self._site.scenario.seed
            s = whole_number(seed, "scenario", "Seed", 0, 2**63 - 1)
            D, label = random_deviation(s), f"random seed {s}"
        elif kind.startswith("typed"):
            try:
                D = Deviation.from_mm_deg(tuple(translation_mm), tuple(rotation_deg))
                DeviationBounds().check(D, key="deviation")
            except (ParameterError, TypeError, ValueError, OverflowError) as exc:
                raise StepError("scenario", "valid_deviation", f"Deviation refused: {exc}") from None
            label = "typed " + _deviation_text(D)
        elif kind == "none":
            D, label = Deviation(), "none"
        else:
            raise StepError("scenario", "valid_deviation", f"Unknown deviation kind {kind!r}")
        k = self._site.station_index
        self._feed.station.call(lambda s: s.move_to(k, D))
        self._site.move(k, D, label)
        self._guidance.forget_alignment()
        self._store.reset()
        self._record("scenario", "ok", label)
        self._changed()
        return f"Deviation at S{k}: {label} (hidden from the measurement). Measure again."

    def move_to_station(self, station: int, station_count: int) -> str:
        """Relocate the carriage to ``station`` (of ``station_count``); its deviation (seeded draw) is
        applied, hidden."""
        self._runner.require_idle("station")
        self._motion.require_estop_clear("station")
        k = whole_number(station, "station", "Station", 0, station_count - 1)
        site = self._site
        here = k == site.station_index
        D = site.deviation if here else self._feed.station.call(lambda s: s.deviation_for(k))
        self._feed.station.call(lambda s: s.move_to(k, D))
        label = site.deviation_label if here else f"seeded draw (seed {site.scenario.seed}, S{k})"
        site.move(k, D, label)
        self._guidance.forget_alignment()
        self._store.reset()
        self._record("station", "ok", f"S{k}")
        self._changed()
        return f"At station S{k}. Guide the camera to the datum marker."

    def select_datum(self, datum: int) -> str:
        """Choose the datum (0 primary, 1 secondary) that guidance, auto-align, capture and estimate
        work on. Estimates of other datums are kept (Compensate fits them all); the capture and the
        alignment, made for the previous datum, are dropped.

        Raises:
            StepError: not a datum of the plate, or a step is running.
        """
        self._runner.require_idle("datum")
        if datum not in DATUM_NAMES:
            raise StepError("datum", "valid_datum", f"No datum {datum!r}: 0 (primary) or 1 (secondary).")
        d = int(datum)
        if d != self._site.datum:
            self._store.drop_capture()
            self._guidance.forget_alignment()
        self._site.choose_datum(d)
        self._record("datum", "ok", str(d))
        self._changed()
        done = (
            "already estimated (Estimate replaces it)" if self._store.estimate(d) is not None else "not estimated yet"
        )
        return f"Working on {self._site.datum_label()}, {done}. Guide the camera to it."

    def capture(self) -> str:
        """Capture the marker view (image, depth, controller T_B_E); refused unless the marker is in view."""
        from vision.detect import detect_marker
        from vision.exceptions import RefusedView

        self._runner.require_idle("capture")
        s = self.teleop.state()
        if s.moving or s.target is not None:
            raise StepError("capture", "robot_still", "Capture marker: the robot is still moving; wait until it stops.")
        capture, truth = self._feed.capture_now(with_truth=True)
        try:
            detection = detect_marker(
                capture.rgb, capture.camera, expected_px=self._guidance.expected_px(capture.T_B_E, capture.camera)
            )
        except RefusedView as exc:
            raise StepError(
                "capture",
                "marker_in_view",
                f"Capture marker: the marker is not in view ({exc}). "
                "Guide the camera to it (the camera panel shows where) and try again.",
            ) from None
        self._store.set_capture(capture, truth, detection)
        q = detection.quality
        self._record("capture", "ok", f"datum {self._site.datum}: {q.circles_found}/{q.circles_expected} circles")
        self._changed()
        return (
            f"Captured: {q.circles_found}/{q.circles_expected} circles identified ({self._site.datum_label()}). "
            "Estimate pose next."
        )

    def estimate(self) -> str:
        """Estimate the chosen datum's pose T_B_T = T_B_E · X · T_C_T (4x4 in B, m) from the capture (PnP,
        eccentricity-corrected). It joins the station's estimates, replacing an earlier one of that datum."""
        from app.pipeline.datum import measure_datum
        from vision.exceptions import RefusedView

        self._runner.require_idle("estimate")
        capture = self._store.capture
        if capture is None:
            raise StepError(
                "estimate", "capture", "Estimate pose needs a captured marker view: click Capture marker first."
            )
        X = self._hand_eye.require_X("estimate")
        self._refuse_stale_capture()  # a capture older than the last motion is never measured
        self._refuse_camera_mismatch()  # the calibration's camera must be the capture's
        try:
            m = measure_datum(
                capture,
                X,
                station=self._site.station_index,
                datum=self._site.datum,
                T_B_T_expected=self._site.T_B_T_nominal(),
                intrinsics=self._hand_eye.intrinsics(),
            )
        except RefusedView as exc:
            raise StepError(
                "estimate",
                "good_view",
                f"Estimate pose refused the view ({exc}). Auto-align or re-guide, then capture again.",
            ) from None
        estimated = self._store.add_estimate(m)
        self._record("estimate", "ok", f"datum {m.datum}: {_pose_text(m.T_B_T)}")
        self._changed()
        others = [d for d in DATUM_NAMES if d not in estimated]
        more = f", or choose {self._site.datum_label(others[0])} and measure it too" if others else ""
        return (
            f"Pose of {self._site.datum_label()} estimated (estimated at S{self._site.station_index}: "
            f"{datums_text(estimated)}). Compensate next{more}."
        )

    def _refuse_sim_calibration_for_real_camera(self) -> None:
        """Calibrate hand-eye runs in the simulated station: with a real camera (``serve --camera``)
        it would calibrate the simulated camera, not the one in use, so it is refused."""
        if not self._feed.simulated:
            raise StepError(
                "calibration",
                "simulated_camera",
                "Calibrate hand-eye runs in the simulated station and would calibrate its camera, not "
                f"this one ({self._feed.camera.width}x{self._feed.camera.height} px): load a calibration made for "
                "this camera (Load calibration, a file from `trimule calibrate --dataset`).",
            )

    def _refuse_camera_mismatch(self) -> None:
        """The calibration's camera must be the capture's: a 512x512 calibration cannot measure a
        640x480 video (this used to raise InputError to the terminal, nothing in the browser)."""
        intrinsics = self._hand_eye.intrinsics()
        capture = self._store.capture
        camera = None if intrinsics is None else intrinsics.camera
        if camera is None or capture is None:
            return
        h, w = capture.rgb.shape[:2]
        if (camera.width, camera.height) != (w, h):
            raise StepError(
                "estimate",
                "camera_model",
                f"Estimate pose: the calibration's camera is {camera.width}x{camera.height} px, the "
                f"capture {w}x{h} px: load a calibration made for this camera.",
            )

    def _refuse_stale_capture(self) -> None:
        """A capture taken before the robot last moved would be measured with the wrong T_B_E
        (after Auto-align, Estimate used the capture from before the move): refused, saying so."""
        from app.sources.base import TeleopPose

        capture = self._store.capture
        if capture is None or not isinstance(self._feed.pose_source, TeleopPose):
            return
        now = self.teleop.state().T_B_E
        moved_mm = float(np.linalg.norm(now[:3, 3] - capture.T_B_E[:3, 3])) * 1e3
        cos_turn = (float(np.trace(now[:3, :3].T @ capture.T_B_E[:3, :3])) - 1.0) / 2.0
        turned_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos_turn))))
        if moved_mm > 1e-3 or turned_deg > 1e-3:
            raise StepError(
                "estimate",
                "capture_current",
                f"Estimate pose: the robot moved {moved_mm:.1f} mm / {turned_deg:.1f}° since the capture; "
                "click Capture marker again.",
            )

    def compensate(self) -> str:
        """One best-fit M (paper eq. 8, 4x4 in B) and the compensated path.

        With the robot identified at this station (Calibrate robot here): M from the datum poses
        identified with the robot and the joints through the identified model
        (`app.pipeline.compensate.through_identified_robot`); the estimates measured with the
        nominal robot are not mixed in (they hold the robot's error at their views, which the
        identified model would correct a second time). Otherwise M from the nominal and measured
        circle centres of every estimated datum (`app.pipeline.datum.fit_compensation`)."""
        from app.pipeline.compensate import compensated_trajectory, fit_compensation

        self._runner.require_idle("compensate")
        identified = self._robot.here() if self._robot is not None else None
        datums = None
        if identified is not None:
            fit, path = self._compensate_through(identified)
            datums = sorted(identified.T_B_T)
            source = f"the datums identified with the robot ({identified.path}), joints through the identified robot"
            if self._store.truth is None and self._feed.simulated:  # nothing captured yet: the preview's truth
                self._store.set_truth(self._feed.capture_now(with_truth=True)[1])
        else:
            estimates = self._store.estimates
            measurements = [estimates[d] for d in sorted(estimates)]
            if not measurements:
                raise StepError(
                    "compensate", "estimate", "Compensate needs an estimated datum pose: click Estimate pose first."
                )
            fit = fit_compensation(measurements)
            path = compensated_trajectory(self._site.station_index, fit.M)
            source = ""
        self._store.set_compensation((fit, path), datums=datums)
        summary = self._reports.fit_text() + (f"; {source}" if source else "")
        self._record("compensate", "ok", summary)
        if self._store.truth is None:  # a real camera: nothing to score the path against
            self._changed()
            return f"M computed: {summary}. No preview scoring: a real camera has no simulator ground truth."
        self.preview(_internal=True)
        return f"M computed: {summary}. Preview shown."

    def _compensate_through(self, identified: Any) -> tuple[Any, np.ndarray]:
        """(fit, commanded (K, 4, 4) T_B_E path) through the identified robot at this station."""
        from app.pipeline.compensate import identified_station_path
        from robot.errors import UnreachableError

        T_B_T = [identified.T_B_T[d] for d in sorted(identified.T_B_T)]
        try:
            fit, path = identified_station_path(self._site.station_index, T_B_T, identified.delta)
        except UnreachableError as exc:
            raise StepError(
                "compensate", "reachable_path", f"Compensate: the identified robot cannot reach the path ({exc})."
            ) from None
        return fit, path

    def preview(self, *, _internal: bool = False) -> str:
        """Paths (theoretical, uncompensated, compensated) and per-hole errors scored against ground truth."""
        from app.pipeline.compensate import theoretical_trajectory
        from app.station.scoring import executed_drilling_path, score_path

        compensation, truth = self._store.compensation, self._store.truth
        if compensation is None:
            raise StepError("preview", "compensation", "Preview needs the compensation: click Compensate first.")
        if truth is None:
            raise StepError(
                "preview",
                "ground_truth",
                "Preview scores the path against the simulator's ground truth; a real camera has none "
                "(the compensated path is in Download JSON).",
            )
        fit, path = compensation
        k = self._site.station_index
        labels, theory_B = theoretical_trajectory(k)
        score = score_path(k, path, truth)  # the path as commanded: M's, or through the identified robot
        paths = {  # in W: the nominal path where the planner means it, and where the robot really goes
            "theoretical": (np.asarray(truth.T_W_B_nominal) @ theory_B)[:, :3, 3],
            "uncompensated": executed_drilling_path(k, theory_B, truth, 0)[:, :3, 3],
            "compensated": executed_drilling_path(k, path, truth, 1)[:, :3, 3],  # the score's execution
        }
        drill = [i for i, label in enumerate(labels) if label.endswith("drill")]
        self._store.set_preview({"score": score, "paths": paths, "holes": {n: p[drill] for n, p in paths.items()}})
        self._record("preview", "ok", json.dumps(score.as_dict()))
        self._changed()
        worst = max(max(h.after_mm) for h in score.holes)
        before = max(max(h.before_mm) for h in score.holes)
        return f"Preview: worst hole error after compensation {worst:.4f} mm (before {before:.2f} mm)."

    def calibrate(self, *, wait: bool = False) -> str:
        """Automatic hand-eye calibration in the simulated station (`app.station.calibration`), AX = XB.

        The routine is a robot program in its own simulated station with the same scene, camera
        and error sources as the scenario's (poses planned with rotations about two axes, five
        OpenCV methods, degeneracy refused); the operator's robot does not move. The result
        replaces X and invalidates later steps.
        """
        self._motion.require_estop_clear("calibration")
        self._refuse_sim_calibration_for_real_camera()
        try:
            from app.station.calibration import calibrate_in_station
        except ImportError:
            raise StepError(
                "calibration",
                "calibration_routine",
                "Calibrate hand-eye is not available yet in this build: "
                "use Load calibration (a file from `trimule calibrate`).",
            ) from None

        def run() -> str:
            scenario = self._site.scenario
            result = calibrate_in_station(seed=scenario.seed, scenario=scenario)
            self._hand_eye.use(result, "calibrated in this session")
            self._forget_robot()
            self._store.clear_estimates()
            self._record("calibration", "ok", result.summary())
            return "Hand-eye calibrated: " + result.summary()

        future = self._runner.run_long("Calibrate hand-eye", run)
        return future.result() if wait else "Hand-eye calibration started (10-15 views in the simulated station)."

    def _forget_robot(self) -> None:
        """A new X: the robot identification started from the old one, so it goes too."""
        if self._robot is not None:
            self._robot.forget()

    def load_calibration(self, path: Path | str | None = None) -> str:
        """Load X from a calibration file (default `DEFAULT_CALIBRATION`, written by `trimule calibrate`)."""
        self._runner.require_idle("calibration")
        result, p = self._hand_eye.read(path)
        self._hand_eye.use(result, f"loaded from {p}")
        self._forget_robot()
        self._store.clear_estimates()
        self._record("calibration", "loaded", str(p))
        self._changed()
        camera = "with the self-calibrated camera" if result.camera is not None else "X only, nominal camera"
        return f"Calibration loaded from {p} ({result.method}, {len(result.T_B_E)} samples, {camera})."

    def run_table_v(self, views: int = 10, *, wait: bool = False) -> str:
        """The paper's Table V study (the `TableVStudy` the session was given; `trimule serve` gives
        `app.study.paper_tables.table_v_study`) for the current station and deviation, from ``views``
        perspectives, in its own simulated station; results beside the paper's."""
        from app.station import Scenario, ViewOptions

        if self._table_v_study is None:
            raise StepError("table_v", "table_v_study", "The Table V study is not part of this session.")
        X = self._hand_eye.require_X("table_v")
        views = whole_number(views, "table_v", "Views", 1, 50)
        intrinsics = self._hand_eye.intrinsics()
        sc = self._site.scenario
        study = Scenario(
            name=f"table-v-S{self._site.station_index}",
            station=self._site.station_index,
            seed=sc.seed,
            deviation=self._site.deviation,
            camera=sc.camera,
            views=ViewOptions(count=int(views), distance_m=sc.views.distance_m, max_tilt_deg=sc.views.max_tilt_deg),
        )

        def run() -> str:
            result = self._table_v_study(study, X, sc.seed, intrinsics)
            self._store.table_v = result
            self._record("table_v", "ok", json.dumps(result["mean_error_mm"]))
            return f"Table V study done over {result['views']} views (see the Scenario tab)."

        future = self._runner.run_long("Table V study", run)
        return future.result() if wait else f"Table V study started ({views} views)."


def _pose_text(T: np.ndarray) -> str:
    return "position mm " + ", ".join(f"{v * 1e3:.3f}" for v in T[:3, 3])


def _deviation_text(D: Deviation) -> str:
    d = D.as_dict()
    t = ", ".join(f"{v:.2f}" for v in d["translation_mm"])
    r = ", ".join(f"{v:.3f}" for v in d["rotation_deg"])
    return f"({t}) mm, ({r})°"
