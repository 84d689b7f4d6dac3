"""Calibrate robot here: the robot's geometry identified at the current station by its own camera.

The robot program locates both datums (one view each), plans the D-optimal tour around them
(`app.station.identify.plan_identification`), visits, captures and measures each view, and fits the
identifiable geometric parameters with X, K, both datum poses and the marker's print scale
(`app.pipeline.robot_identification.fit_identification`). The result is saved as ``robot_calibration.json`` (the
`trimule calibrate --robot` format) and put in force for this station: Compensate then takes M
from the identified datum poses and sends the joints through the identified model.

Like Calibrate hand-eye, the program runs in the simulated station's twin (the same scenario,
station, deviation, camera and error draw), posed by joints; the operator's robot does not move,
and the robot time is reported at the speed caps. Driving the operator's robot through the teleop
loop was tried: its Cartesian moves refuse the tour's wrist turns (C past its joint speed near
A = 0), so that needs joint-space moves, not built. A real robot's joints per image are not read.

With ``tool_presetter`` (the UI's Tool presetter box) the step also reads the twin's tool presetter
(`SimStation.tool_presetter`, the cell's instrument) and holds the tool length at that reading:
the one parameter that moves the holes along the drill and that no camera on the spindle sees.

With ``test_spots`` (the UI's Test spots box) the twin then pecks two test spots into the plate's
margin (`app.station.spots`) and the tool's length and the A axis' zero, the two that X absorbs,
are set from where the camera sees them (`app.pipeline.robot_identification.with_test_spots`). The
spots are drilled in the twin: the operator's camera panel does not show them.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.session.errors import StepError, whole_number

if TYPE_CHECKING:
    from app.session.feed import CameraFeed
    from app.session.handeye import HandEye
    from app.session.motion import Motion
    from app.session.runner import StepRunner
    from app.session.state import Site
    from app.session.store import MeasurementStore

DEFAULT_ROBOT_CALIBRATION = Path("robot_calibration.json")
"""Where the step saves the identified robot (beside ``calibration.json``)."""


@dataclass(frozen=True)
class IdentifiedRobot:
    """The robot identification in force.

    Attributes:
        station: the station it was identified at (its datum poses are that station's).
        delta: (n,) parameter errors, `robot.identification.model.PARAMETERS` order (m, rad).
        T_B_T: both datums' poses identified with the robot (4x4, m, in B), by datum id.
        path: the saved ``robot_calibration.json``.
    """

    station: int
    delta: np.ndarray
    T_B_T: dict[int, np.ndarray]
    path: Path


class RobotIdentificationStep:
    """The Calibrate robot here step (module docstring) and the identification it puts in force.

    Args:
        site: the current station (read only).
        hand_eye: the calibration to start from (X, the self-calibrated camera and print scale).
        store: cleared of estimates and compensation when a new identification comes into force.
        feed: the camera (the simulated one only).
        motion: the e-stop state (the step refuses while it is latched).
        runner: the step worker the robot program runs on (its status line shows the progress).
        record: appends an event to the session log (``record(step, outcome, detail)``).
        changed: the session's change signal.
        out_path: where the identification is saved (written atomically; never an input file).
    """

    def __init__(
        self,
        site: Site,
        hand_eye: HandEye,
        store: MeasurementStore,
        feed: CameraFeed,
        motion: Motion,
        runner: StepRunner,
        record: Callable[[str, str, str], None],
        changed: Callable[[], None],
        out_path: Path = DEFAULT_ROBOT_CALIBRATION,
    ) -> None:
        self._site = site
        self._hand_eye = hand_eye
        self._store = store
        self._feed = feed
        self._motion = motion
        self._runner = runner
        self._record = record
        self._changed = changed
        self.out_path = Path(out_path)
        self._identified: IdentifiedRobot | None = None

    @property
    def identified(self) -> IdentifiedRobot | None:
        """The identification in force, or None."""
        return self._identified

    def here(self) -> IdentifiedRobot | None:
        """The identification in force if it was made at the current station, else None (another
        station's datum poses do not describe this one)."""
        ident = self._identified
        return ident if ident is not None and ident.station == self._site.station_index else None

    def forget(self) -> None:
        """Drop the identification (a new X: the fit started from the old one)."""
        self._identified = None

    def calibrate_robot(
        self,
        *,
        views: object = 40,
        robot_accuracy_mm: object = 0.5,
        tool_presetter: object = False,
        test_spots: object = False,
        wait: bool = False,
    ) -> str:
        """Identify the robot at the current station (module docstring).

        Preconditions, in the order checked: the simulated camera, an output path that is not the
        calibration file, valid ``views``, ``robot_accuracy_mm`` and ``tool_presetter``, e-stop
        clear, the hand-eye calibration.
        ``views``: images in all, 12..40 (2 locating + the D-optimal tour); ``robot_accuracy_mm``:
        the robot's stated RMS accuracy before identification, the fit's prior (0 < a <= 10);
        ``tool_presetter``: also read the station's tool presetter and hold the tool length at its
        reading (the one parameter no camera on the spindle sees; written as the file's ``L_t``);
        ``test_spots``: also peck and image two test spots and set the tool tip from them (at least
        16 views: the spots' looks take up to 4).
        """
        from app.pipeline.robot_identification import checked_robot_accuracy_mm
        from app.station.identify import MAX_VIEWS, MIN_VIEWS
        from app.station.spots import MAX_ROUNDS

        if not self._feed.simulated:
            raise StepError(
                "robot_calibration",
                "simulated_robot",
                "Calibrate robot here runs in the simulated station; for a real robot, record a dataset with "
                "each view's joints and run `trimule calibrate --robot --dataset DIR --calibration FILE`.",
            )
        if self.out_path.resolve() == self._hand_eye.default_file.resolve():
            raise StepError(
                "robot_calibration",
                "output_path",
                f"Calibrate robot here would write {self.out_path}, the hand-eye calibration file it reads; "
                "give the robot calibration another path.",
            )
        count = whole_number(views, "robot_calibration", "Views", MIN_VIEWS, MAX_VIEWS)
        try:
            accuracy = checked_robot_accuracy_mm(robot_accuracy_mm, "Robot accuracy")
        except ValueError as exc:
            raise StepError("robot_calibration", "valid_robot_accuracy", f"Refused: {exc}") from None
        if not isinstance(tool_presetter, bool):  # a Python caller's mistake (viser casts a browser's value to bool)
            raise StepError(
                "robot_calibration", "valid_tool_presetter", f"Refused: Tool presetter {tool_presetter!r}: not on/off"
            )
        if not isinstance(test_spots, bool):
            raise StepError("robot_calibration", "valid_test_spots", f"Refused: Test spots {test_spots!r}: not on/off")
        if test_spots and count < MIN_VIEWS + MAX_ROUNDS:
            raise StepError(
                "robot_calibration",
                "valid_test_spots",
                f"Refused: {count} views with Test spots: at least {MIN_VIEWS + MAX_ROUNDS} (the spots' looks take "
                f"up to {MAX_ROUNDS})",
            )
        self._motion.require_estop_clear("robot_calibration")
        X = self._hand_eye.require_X("robot_calibration")
        future = self._runner.run_long(
            "Calibrate robot here", lambda: self._identify(X, count, accuracy, tool_presetter, test_spots)
        )
        return (
            future.result()
            if wait
            else f"Calibrate robot here started: {count} views at S{self._site.station_index} in the simulated "
            "station, then the fit."
        )

    def _identify(self, X: np.ndarray, count: int, accuracy_mm: float, tool_presetter: bool, test_spots: bool) -> str:
        from app.pipeline.robot_identification import (
            checked_tool_length_error_m,
            fit_identification,
            identification_document,
            spots_document,
            tool_presetter_line,
            with_test_spots,
        )
        from app.station.errors import StationError
        from app.station.identify import capture_identification_views
        from app.station.station import SimStation
        from app.system.files import write_text_atomic
        from robot.errors import RobotError
        from robot.identification.tool_tip import ToolTipRefused
        from vision.exceptions import VisionError

        station = self._site.station_index
        result_he = self._hand_eye.result
        camera = getattr(result_he, "camera", None) or self._feed.camera
        intrinsics = self._hand_eye.intrinsics()
        layout = intrinsics.layout()  # the marker at the calibration's print scale

        def say(line: str) -> None:  # the status line in every browser and the headless run's output
            self._runner.say(line)
            self._changed()

        scenario = self._site.scenario
        t0 = time.perf_counter()
        try:
            with SimStation(
                station,
                deviations={station: self._site.deviation},
                seed=scenario.seed,
                sensor=scenario.camera.sensor(scenario.seed),
                errors=scenario.cell_errors(),
            ) as twin:
                ident = capture_identification_views(
                    twin,  # posed by joints and captured; its truth is never read here
                    station,
                    X,
                    camera,
                    layout=layout,
                    count=count,
                    progress=lambda line: say(f"Calibrate robot here: {line}"),
                    test_spots=test_spots,
                )
                # The cell's instrument, read as an operator reads it; not the simulator's truth.
                tool_m = twin.tool_presetter() if tool_presetter else None
        except (StationError, VisionError, RobotError, ValueError) as exc:
            raise StepError("robot_calibration", "views", f"Calibrate robot here: {exc}") from None
        if isinstance(ident.spots, str):
            raise StepError("robot_calibration", "test_spots", f"Calibrate robot here: {ident.spots}")
        if tool_m is not None:
            try:
                checked_tool_length_error_m(tool_m, "the tool presetter read")
            except ValueError as exc:
                raise StepError("robot_calibration", "valid_tool_presetter", f"Calibrate robot here: {exc}") from None
            say(f"Calibrate robot here: {tool_presetter_line(tool_m)}")
        say(f"Calibrate robot here: {len(ident.views)} views measured; fitting the robot, X, K and the datums ...")
        result = fit_identification(
            ident.views,
            ident.identifiable,
            X,
            ident.datums_B,
            camera,
            robot_accuracy_mm=accuracy_mm,
            tool_length_error_m=tool_m,
        )
        tip_fit = None
        if ident.spots is not None:
            try:
                result, tip_fit = with_test_spots(
                    result, ident.spots.looks, ident.spots.drilled, camera, layout, tool_length_held=tool_m is not None
                )
            except (ToolTipRefused, VisionError, RobotError) as exc:
                raise StepError("robot_calibration", "test_spots", f"Calibrate robot here: test spots: {exc}") from None
        doc = identification_document(
            station,
            result,
            ident.identifiable,
            ident.unidentifiable,
            ident.views,
            ident.refused,
            camera,
            layout_scale=intrinsics.target_scale,
            robot_accuracy_mm=accuracy_mm,
            tool_length_error_m=tool_m,
            spot_set=() if tip_fit is None else tuple(tip_fit.correction),
        )
        if tip_fit is not None and ident.spots is not None:
            doc["test_spots"] = spots_document(tip_fit, ident.spots.drilled)
        doc.update(
            {
                "source": f"trimule serve, Calibrate robot here at S{station}",
                "images": ident.images,
                "robot_seconds": ident.robot_seconds,
                "compute_seconds": ident.planning_seconds + ident.detection_seconds + result.seconds,
                "session_seconds": time.perf_counter() - t0,
            }
        )
        write_text_atomic(self.out_path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
        self._identified = IdentifiedRobot(
            station, np.asarray(result.delta, dtype=float), dict(enumerate(result.T_B_T)), self.out_path
        )
        self._store.clear_estimates()
        self._record(
            "robot_calibration",
            "ok",
            f"S{station}: {len(ident.identifiable)} parameters, {result.rms_px:.4f} px, saved {self.out_path}",
        )
        self._changed()
        tool = "" if tool_m is None else f", the tool length from the presetter ({tool_m * 1e3:+.4f} mm)"
        if tip_fit is not None:
            tool += (
                ", the tool tip from test spots ("
                + ", ".join(
                    f"{n} {v * 1e3:+.4f} {'mm' if n == 'L_t' else 'mrad'}" for n, v in tip_fit.correction.items()
                )
                + ")"
            )
        return (
            f"Robot identified at S{station}: {len(ident.identifiable)} parameters from {len(ident.views)} views"
            f"{tool}, {result.rms_px:.4f} px RMS, robot {ident.robot_seconds:.0f} s at the speed caps; saved "
            f"{self.out_path}. Compensate uses it at this station (the datums identified with the robot)."
        )
