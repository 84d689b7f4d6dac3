"""One Monte-Carlo trial: a freshly drawn cell, the whole chain for every method, then scoring.

The chain, per trial (seeded by the study seed and the trial index, so any trial can be re-run
alone): draw the cell's error sources → calibrate (one set of calibration captures, each method
calibrates from the same images) → per case: park at the station with its hidden deviation D,
aim at both datums (coarse from the nominal model, then re-aimed at the measured datum: the
app's guidance) → every method estimates M from the same captures → the compensated drilling
path is executed through the true (erroneous) robot and scored.

Robot motion is teleported through the station's joint posing: simulated time, no wall clock.

`measure_trial` is the measurement side: it hands the pipeline a `Controller` only, and keeps
each case's ground truth aside, untouched, via ``truth_of`` (tests pass a sealed object that
raises on any access). `score_trial` is the only code that opens the truth.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from app.pipeline.datum import DATUM_AZIMUTHS, FUSION_TILTS, Intrinsics, T_B_T_nominal
from app.pipeline.robot_identification import DEFAULT_ROBOT_ACCURACY_MM
from app.station import Capture, SimStation
from app.station.calibration import T_E_C_DESIGN, plan_views
from app.station.cell_errors import ErrorLevels
from app.station.errors import StationError
from app.station.identify import MAX_VIEWS, StationIdentificationViews, capture_identification_views
from app.station.planning import plan_look_at
from app.station.scoring import score_case, score_path
from app.station.true_robot import tcp_nonrigid_rms_error, tcp_rms_error, workspace_sample
from app.study.cases import CASES
from app.study.cell import Controller, build_station, trial_seed
from app.study.methods import METHODS, CalibrationCaptures, CaseViews, HandEye, MethodFailure
from app.study.paper_tables import aim_capture
from robot.errors import UnreachableError
from vision.exceptions import VisionError
from vision.pose import PoseLimits

FAILURES: tuple[type[BaseException], ...] = (MethodFailure, VisionError, UnreachableError, cv2.error)
"""What counts as a method failing a trial (anything else is a bug and stops the study)."""


@dataclass(frozen=True)
class TrialSpec:
    """What one trial runs. Picklable: it travels to worker processes and Dask workers.

    Attributes:
        trial: index of the trial in the study (with ``seed``, fixes every random draw).
        seed: the study seed.
        levels: the error profile (`app.station.cell_errors.ErrorLevels`).
        cases: case names (`app.study.cases.CASES`).
        methods: method names (`app.study.methods.METHODS`).
        calibration_poses: calibration views planned per trial.
        identification_views: images of the robot identification at each case's station (≤ 40),
            taken when a method identifies (``ours``).
        robot_accuracy_mm: the robot's stated RMS accuracy, the identification's prior (the operator's
            setting, `app.pipeline.robot_identification.DEFAULT_ROBOT_ACCURACY_MM`; the study gives the class
            of robot the profile simulates, `study_robot_accuracy_mm`).
        tag: which part of the study this trial belongs to ("" main study, else a budget source).
    """

    trial: int
    seed: int
    levels: ErrorLevels
    cases: tuple[str, ...]
    methods: tuple[str, ...] = tuple(METHODS)
    calibration_poses: int = 16
    tag: str = ""
    identification_views: int = MAX_VIEWS
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM


def study_robot_accuracy_mm(levels: ErrorLevels) -> float:
    """The robot accuracy an operator of the profile's cell would state (mm): the profile's
    ``robot_geometric_rms_mm`` is the class of robot it simulates (0.05 a calibrated PKM, 0.5 an
    uncalibrated one), as a datasheet or calibration certificate gives it; the draw of each trial
    stays hidden. A profile without robot error (``ideal``) keeps the default."""
    level = levels.robot_geometric_rms_mm
    return float(level) if level > 0 else DEFAULT_ROBOT_ACCURACY_MM


@dataclass(frozen=True)
class Failure:
    """A method's failure in one trial (calibration or measurement)."""

    stage: str
    reason: str

    def __str__(self) -> str:
        return f"{self.stage}: {self.reason}"


def _failure(stage: str, exc: BaseException) -> Failure:
    reason = getattr(exc, "reason", None) or type(exc).__name__
    return Failure(stage, f"{reason}: {exc}" if str(exc) and str(exc) != reason else str(reason))


@dataclass
class TrialMeasurement:
    """The measurement side of a trial: per (case, method) an M or a `Failure`; truths unopened."""

    spec: TrialSpec
    estimates: dict[tuple[str, str], np.ndarray | Failure] = field(default_factory=dict)
    truths: dict[str, object] = field(default_factory=dict)
    stations: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    calibration: CalibrationCaptures | None = None
    views: dict[str, CaseViews | Failure] = field(default_factory=dict)


GUIDANCE_LIMITS = PoseLimits(
    max_rms_px=5.0,
    max_residual_px=15.0,
    max_std_rotation_rad=math.radians(2.0),
    max_std_translation_m=5e-3,
)
"""Pose acceptance for *aiming* only: a rough pose (a few mm) is all a view plan needs, and before
the camera is calibrated the nominal intrinsics cannot meet the measuring limits. The planar
twin is still refused (a flipped pose would aim the camera away)."""


def capture_calibration(ctl: Controller, poses: int, seed: int) -> list[Capture]:
    """The calibration captures of the primary datum, planned with the bracket drawing's X.

    The station's deviation moves the datum by up to ~0.1 m from the nominal model, so the
    datum is located first (one guided view, as the operator would) and the views are planned
    around where it was seen; the nominal model is the fallback when that view is refused.
    """
    try:
        guess = T_B_T_nominal(ctl.station)
        T_B_T = aim_capture(ctl, T_E_C_DESIGN, 0, T_B_T_guess=guess, limits=GUIDANCE_LIMITS)[1].T_B_T
    except FAILURES:
        T_B_T = T_B_T_nominal(ctl.station)
    captures = []
    for distance, tilt, azimuth, offset in plan_views(poses, seed):
        aim = T_B_T.copy()  # off-centre aims, as the product's plan has them (app.station.calibration)
        aim[:3, 3] += aim[:3, :2] @ np.asarray(offset, dtype=float)
        try:
            plan = plan_look_at(aim, distance, tilt, azimuth, T_E_C_DESIGN, robot=ctl.robot, C_previous=ctl.joints.C)
        except UnreachableError:
            continue
        ctl.set_joints(plan.joints)
        captures.append(ctl.capture())
    return captures


def capture_case(ctl: Controller, X_aim: np.ndarray, intrinsics: Intrinsics | None = None) -> CaseViews:
    """Both datums of the parked station, as the app measures them (`app.study.paper_tables.measure_plate`):
    a view aimed by the nominal model, the measuring view re-aimed at the measured datum, then
    the fusion's views around it (`FUSION_TILTS` × the datum's `DATUM_AZIMUTHS`; refused or
    unreachable ones are skipped). The guidance aims with our calibration (``X_aim``,
    ``intrinsics``)."""
    views = {}
    kw = {"intrinsics": intrinsics, "limits": GUIDANCE_LIMITS}
    for datum in (0, 1):
        coarse, m = aim_capture(ctl, X_aim, datum, T_B_T_guess=T_B_T_nominal(ctl.station, datum), **kw)
        fine, m = aim_capture(ctl, X_aim, datum, T_B_T_guess=m.T_B_T, **kw)
        extra = []
        for azimuth in DATUM_AZIMUTHS[datum]:
            for tilt in FUSION_TILTS:
                try:
                    extra.append(
                        aim_capture(ctl, X_aim, datum, T_B_T_guess=m.T_B_T, tilt=tilt, azimuths=[azimuth], **kw)[0]
                    )
                except FAILURES:
                    continue
        views[datum] = (coarse, fine, *extra)
    return CaseViews(ctl.station, views)


def estimate_all(
    methods: Sequence[str],
    calib: CalibrationCaptures,
    views: dict[str, CaseViews | Failure],
    precomputed: dict[str, HandEye | Failure] | None = None,
) -> tuple[dict[tuple[str, str], np.ndarray | Failure], dict[str, float]]:
    """Every method's M per case from the captures alone (calibration, then compensation): the
    measurement side, which no truth reaches. ``precomputed`` holds calibrations already made from
    the same captures, by calibration key (ours, made once for the guidance). Returns (estimates
    by (case, method), timings s)."""
    estimates: dict[tuple[str, str], np.ndarray | Failure] = {}
    timings: dict[str, float] = {}
    calibrations: dict[str, HandEye | Failure] = {}
    shared: dict[str, HandEye | Failure] = dict(precomputed or {})  # variants of one method share it
    for name in methods:
        t = time.perf_counter()
        key = getattr(METHODS[name], "calibration_key", name)
        if key not in shared:
            try:
                shared[key] = METHODS[name].calibrate(calib)
            except FAILURES as exc:
                shared[key] = _failure("calibration", exc)
        calibrations[name] = shared[key]
        timings[f"calibrate_{name}_s"] = time.perf_counter() - t
    for case_name, case_views in views.items():
        for name in methods:
            t = time.perf_counter()
            cal = calibrations[name]
            if isinstance(cal, Failure):
                estimates[(case_name, name)] = cal
            elif isinstance(case_views, Failure):
                estimates[(case_name, name)] = case_views
            else:
                try:
                    estimates[(case_name, name)] = METHODS[name].compensate(cal, case_views)
                except FAILURES as exc:
                    estimates[(case_name, name)] = _failure("measurement", exc)
            key = f"compensate_{name}_s"
            timings[key] = timings.get(key, 0.0) + time.perf_counter() - t
    return estimates, timings


def _identification_views(
    ctl: Controller,
    station: int,
    ours: HandEye | Failure | None,
    count: int,
    timings: dict[str, float],
    test_spots: bool = False,
) -> StationIdentificationViews | str:
    """The station's identification views with ours' calibration, or why there are none; adds the
    robot time at the speed caps and the planning and detection compute to ``timings`` (s)."""
    if not isinstance(ours, HandEye):
        return f"no calibration to plan with ({ours})"
    t = time.perf_counter()
    try:
        ident = capture_identification_views(
            ctl, station, ours.X, ours.camera, layout=ours.layout, count=count, test_spots=test_spots
        )
    except (*FAILURES, StationError, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"
    finally:
        timings["capture_identification_s"] = timings.get("capture_identification_s", 0.0) + time.perf_counter() - t
    for key, value in (
        ("identification_robot_s", ident.robot_seconds),
        ("identification_planning_s", ident.planning_seconds),
        ("identification_detection_s", ident.detection_seconds),
        ("identification_images", float(ident.images)),
    ):
        timings[key] = timings.get(key, 0.0) + value
    return ident


def measure_trial(
    spec: TrialSpec, truth_of: Callable[[SimStation], object] = SimStation.truth, *, keep_captures: bool = False
) -> TrialMeasurement:
    """Run the trial's measurement chain for every case and method (no scoring, no truth opened).

    All captures come first (calibration, board, every case: the guidance aims with OUR
    calibration, as the app does), then every method estimates from them (`estimate_all`).
    ``keep_captures`` keeps them in the result (the counterfactual seal test re-estimates from them).
    """
    out = TrialMeasurement(spec)
    seed = trial_seed(spec.seed, spec.trial)
    t0 = time.perf_counter()
    with build_station(spec.levels, seed) as sim:
        ctl = Controller(sim)
        hand_eye = capture_calibration(ctl, spec.calibration_poses, seed)
        out.timings["capture_calibration_s"] = time.perf_counter() - t0
        t = time.perf_counter()
        needs_board = any(getattr(METHODS[n], "needs_board", False) for n in spec.methods)
        calib = CalibrationCaptures(tuple(hand_eye), tuple(ctl.capture_board_views()) if needs_board else ())
        out.timings["capture_board_s"] = time.perf_counter() - t
        t = time.perf_counter()
        ours: HandEye | Failure | None = None
        if any(getattr(METHODS[n], "calibration_key", None) == "ours" for n in spec.methods):
            try:
                ours = METHODS["ours"].calibrate(calib)
            except FAILURES as exc:
                ours = _failure("calibration", exc)
        identifies = any(getattr(METHODS[n], "identifies", False) for n in spec.methods)
        # Test spots take images from the tour: every identified method then fits the same tour.
        drills = any(getattr(METHODS[n], "drills_spots", False) for n in spec.methods)
        # One presetter reading per trial: the tool is set once, before the stations.
        tool = ctl.tool_presetter() if any(getattr(METHODS[n], "sets_tool", False) for n in spec.methods) else None
        out.timings["calibrate_ours_s"] = time.perf_counter() - t
        X_aim, aim = (ours.X, ours.intrinsics) if isinstance(ours, HandEye) else (T_E_C_DESIGN, None)
        views: dict[str, CaseViews | Failure] = {}
        for case_name in spec.cases:
            case = CASES[case_name]
            t = time.perf_counter()
            sim.move_to(case.station, case.deviation_for(seed))  # the simulator's side: hidden D
            out.stations[case_name] = case.station
            ident: StationIdentificationViews | str | None = None
            if identifies:
                # The robot is identified at the station first, then the datums are measured (the
                # drilling follows the datum views, as in the session).
                ident = _identification_views(
                    ctl, case.station, ours, spec.identification_views, out.timings, test_spots=drills
                )
            try:
                views[case_name] = replace(
                    capture_case(ctl, X_aim, aim),
                    identification=ident,
                    robot_accuracy_mm=spec.robot_accuracy_mm,
                    tool_length_error_m=tool,
                )
            except FAILURES as exc:
                views[case_name] = _failure("aim", exc)
            out.truths[case_name] = truth_of(sim)  # kept aside for scoring, not opened here
            out.timings["capture_cases_s"] = out.timings.get("capture_cases_s", 0.0) + time.perf_counter() - t
    out.estimates, timings = estimate_all(spec.methods, calib, views, None if ours is None else {"ours": ours})
    out.timings.update({k: v + out.timings.get(k, 0.0) for k, v in timings.items()})
    if keep_captures:
        out.calibration, out.views = calib, views
    out.timings["measure_s"] = time.perf_counter() - t0
    return out


@dataclass(frozen=True)
class Row:
    """One (trial, case, method): worst-axis hole error (mm) and orientation error (deg), or a failure."""

    trial: int
    case: str
    method: str
    hole_error_mm: float | None
    orientation_error_deg: float | None
    failure: str | None = None
    tag: str = ""
    hole_axes_mm: tuple[float, float, float] | None = None
    """Worst error over the holes along each axis of B (x, y in the plate's plane, z along the
    drill), mm; ``hole_error_mm`` is their largest."""

    def as_dict(self) -> dict[str, object]:
        d: dict[str, object] = {
            "trial": self.trial,
            "case": self.case,
            "method": self.method,
            "hole_error_mm": self.hole_error_mm,
            "orientation_error_deg": self.orientation_error_deg,
            "failure": self.failure,
        }
        if self.hole_axes_mm is not None:
            d["hole_axes_mm"] = list(self.hole_axes_mm)
        if self.tag:
            d["source"] = self.tag
        return d


def score_trial(m: TrialMeasurement) -> list[Row]:
    """Score every estimate against its case's truth: drill through the true robot, compare."""
    rows = []
    for (case_name, method), est in m.estimates.items():
        if isinstance(est, Failure):
            rows.append(Row(m.spec.trial, case_name, method, None, None, str(est), m.spec.tag))
            continue
        station, truth = m.stations[case_name], m.truths[case_name]
        if np.asarray(est).shape == (4, 4):  # an M
            s = score_case(station, est, truth)  # type: ignore[arg-type]
        else:  # a commanded path (through an identified robot model)
            s = score_path(station, est, truth)  # type: ignore[arg-type]
        axes = np.max(np.array([h.after_mm for h in s.holes]), axis=0)
        worst = float(np.max(axes))
        per_axis = (float(axes[0]), float(axes[1]), float(axes[2]))
        rows.append(Row(m.spec.trial, case_name, method, worst, s.orientation_after_deg, None, m.spec.tag, per_axis))
    return rows


CHECK_SAMPLE = (100, 777)
"""(poses, seed) of the workspace sample the diagnostics score the robot on: independent of the
sample its error was scaled on (`workspace_sample`'s default), so the level is checked, not echoed."""


def diagnose_trial(m: TrialMeasurement) -> dict[str, float | None]:
    """What the truth says about this trial's cell (scored after measuring; never fed back):
    ``robot_nonrigid_rms_mm`` (the true robot's tool-tip error over the check sample after the
    best-fit rigid transform, the level `robot_geometric_rms_mm` sets) and ``robot_rms_mm`` (raw)."""
    truth = next(iter(m.truths.values()), None)
    errors = getattr(truth, "errors", None)
    robot = getattr(errors, "robot", None)
    if robot is None:
        return {"robot_nonrigid_rms_mm": 0.0, "robot_rms_mm": 0.0}
    sample = workspace_sample(*CHECK_SAMPLE)
    return {
        "robot_nonrigid_rms_mm": tcp_nonrigid_rms_error(robot, sample) * 1e3,
        "robot_rms_mm": tcp_rms_error(robot, sample) * 1e3,
    }


@dataclass(frozen=True)
class TrialResult:
    """A scored trial: its rows, what the truth says about its cell (`diagnose_trial`) and where
    the time went (s)."""

    spec: TrialSpec
    rows: tuple[Row, ...]
    timings: dict[str, float]
    diagnostics: dict[str, float | None] = field(default_factory=dict)


def run_trial(spec: TrialSpec) -> TrialResult:
    """The trial function every executor runs (a local process or a Dask worker)."""
    t0 = time.perf_counter()
    m = measure_trial(spec)
    rows = score_trial(m)
    diagnostics = diagnose_trial(m) if not spec.tag else {}
    timings = {**m.timings, "total_s": time.perf_counter() - t0}
    return TrialResult(spec, tuple(rows), timings, diagnostics)


def run_trials(specs: Sequence[TrialSpec]) -> list[TrialResult]:
    """Several trials in this process, in order (for tests and ``--jobs 1``)."""
    return [run_trial(s) for s in specs]
