"""Hand–eye calibration in the simulated station (paper §4.1): plan poses, collect views, solve.

The routine parks the carriage at a station, plans 10–15 views of the primary datum with tilts
toward several directions (so the relative rotations turn about non-parallel axes; track moves
alone would leave X unobservable), measures T_C_T in each, pairs it with the controller's T_B_E
and solves AX = XB with `vision.handeye` (all five OpenCV methods, degeneracy refusal, AX–XB
residual, leave-one-out).

Before X is known the views are planned with the *design* mounting `T_E_C_DESIGN` (what the
drawing of the camera bracket says); the true mounting of the simulator is never used here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.station import SimStation
from app.station.planning import plan_look_at
from app.workflow import T_B_T_nominal, measure_datum
from robot.errors import UnreachableError
from vision.exceptions import RefusedView
from vision.handeye import HandEyeResult, ImageObservations, calibrate_hand_eye, save_calibration

T_E_C_DESIGN = np.array([[1.0, 0.0, 0.0, 0.06], [0.0, 1.0, 0.0, -0.05], [0.0, 0.0, 1.0, -0.17], [0.0, 0.0, 0.0, 1.0]])
"""Camera mounting from the bracket drawing (4x4, m): the starting guess for planning views."""
T_E_C_DESIGN.setflags(write=False)


def plan_views(poses: int, seed: int) -> list[tuple[float, float, float]]:
    """(distance m, tilt rad, azimuth rad) of ``poses`` calibration views of the primary datum.

    Pairs of views share an azimuth and differ in tilt (12–18° and 30–36°), so their relative
    rotation turns about an axis in the plate; the azimuths spread over the half circle away from
    the plate's second datum, so those axes point in different directions (views at one tilt all
    around would rotate mostly about the plate normal: one axis, a degenerate set). Distances of
    0.25–0.32 m: close, tilted views pin the marker's out-of-plane rotation best (measured:
    0.0007° at 0.25 m/20° against 0.013° at 0.42 m/6°), and X inherits that error.
    """
    if not 4 <= poses <= 30:
        raise ValueError(f"poses: expected 4..30, got {poses}")
    rng = np.random.default_rng(seed)
    pairs = (poses + 1) // 2
    azimuths = np.repeat(np.linspace(0.55 * math.pi, 1.45 * math.pi, pairs), 2)[:poses]
    low, high = rng.uniform(12.0, 18.0, pairs), rng.uniform(30.0, 36.0, pairs)
    tilts = np.radians(np.column_stack([low, high]).ravel()[:poses])
    distances = rng.uniform(0.25, 0.32, poses)
    return [(float(d), float(t), float(a)) for d, t, a in zip(distances, tilts, azimuths, strict=True)]


@dataclass(frozen=True)
class CalibrationRun:
    """A finished calibration: the solver's result plus how many planned views were refused."""

    result: HandEyeResult
    station: int
    refused: tuple[str, ...]

    @property
    def X(self) -> np.ndarray:
        """The calibrated T_E_C (4x4, m)."""
        return self.result.X

    def summary(self) -> str:
        r = self.result.report()
        c = r["consistency"]
        loo = r["leave_one_out"]
        return (
            f"{self.result.T_B_E.shape[0]} poses ({len(self.refused)} refused), method {r['method']}, "
            f"AX-XB rms {c.get('axxb_trans_rms_mm', float('nan')):.4f} mm / {c.get('axxb_rot_rms_deg', float('nan')):.5f}°, "
            f"leave-one-out max {loo.get('max_trans_mm', float('nan')):.4f} mm / {loo.get('max_rot_deg', float('nan')):.5f}°, "
            f"disagreeing methods: {', '.join(r['disagreeing_methods']) or 'none'}"
        )

    def as_dict(self) -> dict[str, object]:
        return {"station": self.station, "refused": list(self.refused), "X": self.X.tolist(), **self.result.report()}


def collect_and_solve(
    station: SimStation, views: list[tuple[float, float, float]], X_plan: np.ndarray
) -> CalibrationRun:
    """Drive the station through ``views`` (planned with ``X_plan``), measure, solve AX = XB."""
    T_B_T_guess = T_B_T_nominal(station.station)
    T_B_E, T_C_T, centres, refused = [], [], [], []
    for distance, tilt, azimuth in views:
        try:
            plan = plan_look_at(
                T_B_T_guess, distance, tilt, azimuth, X_plan, robot=station.robot, C_previous=station.joints.C
            )
            station.set_joints(plan.joints)
            capture = station.capture()
            m = measure_datum(capture, X_plan, station=station.station)
        except (RefusedView, UnreachableError) as exc:
            refused.append(f"view d={distance:.3f} m tilt={math.degrees(tilt):.1f}°: {exc}")
            continue
        T_B_E.append(capture.T_B_E)
        T_C_T.append(m.measurement.pose.T_C_T)
        centres.append(m.measurement.detection.centres_ideal_px)
    # The circle centres let the solver refine X on the image residuals of every view, which
    # weights each direction by what the images determine (X error 0.021 mm -> 0.002 mm here).
    observations = ImageObservations(np.array(centres), station.camera) if centres else None
    result = calibrate_hand_eye(T_B_E, T_C_T, observations=observations)
    return CalibrationRun(result, station.station, tuple(refused))


def calibrate_in_station(*, seed: int = 0, poses: int = 12, station_index: int = 0) -> CalibrationRun:
    """The automatic routine: a fresh station (seeded deviation), ``poses`` planned views, solve."""
    with SimStation(station_index, seed=seed) as station:
        return collect_and_solve(station, plan_views(poses, seed), T_E_C_DESIGN)


def run_calibration(out: str, seed: int = 0, poses: int = 12) -> CalibrationRun:
    """`trimule calibrate --out FILE`: calibrate, print the report, write the file atomically."""
    target = Path(out)
    if target.is_dir():
        raise OSError(f"--out {out} is a directory; give the calibration file's path")
    if not target.parent.resolve().is_dir():
        raise OSError(f"--out {out}: folder {target.parent} does not exist")
    run = calibrate_in_station(seed=seed, poses=poses)
    print(f"hand–eye: {run.summary()}")
    for line in run.refused:
        print(f"  refused {line}")
    save_calibration(out, run.result)
    print(f"wrote {out}")
    return run
