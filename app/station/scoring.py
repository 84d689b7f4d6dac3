"""Scoring against the simulator's ground truth: the only code that reads `GroundTruth`.

Paper eq. 9 / Fig. 11 (hole position and drilling-axis errors after compensation) and Table V
(marker pose errors). The measurement pipeline (`app.pipeline`) never imports this module.
Frames: W workshop, B the nominal base the controller believes in, B' the true base
(``truth.T_W_B_true``); errors are absolute per axis of B, mm; angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.pipeline.compensate import compensated_trajectory, theoretical_trajectory
from app.pipeline.datum import DatumMeasurement
from app.station.station import GroundTruth
from robot.job import T_W_P, T_P_datum, drilling_trajectory
from vision.marker import DEFAULT_LAYOUT, MarkerLayout


@dataclass(frozen=True)
class HoleScore:
    """Error of one drilled hole: absolute per-axis position error in B (mm), before/after M."""

    hole: int
    before_mm: tuple[float, float, float]
    after_mm: tuple[float, float, float]


@dataclass(frozen=True)
class CaseScore:
    """Per-hole errors and the orientation error (drilling axis vs plate normal), degrees."""

    holes: tuple[HoleScore, ...]
    orientation_before_deg: float
    orientation_after_deg: float

    def as_dict(self) -> dict[str, object]:
        return {
            "holes": [{"id": h.hole, "before_mm": list(h.before_mm), "after_mm": list(h.after_mm)} for h in self.holes],
            "orientation_before_deg": self.orientation_before_deg,
            "orientation_after_deg": self.orientation_after_deg,
        }


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


def executed_in_world(path_B: np.ndarray, truth: GroundTruth, key: int = 0) -> np.ndarray:
    """Where the robot really puts the tool for a commanded path: ``T_W_B' @ executed`` (K, 4, 4).

    The path runs through the TRUE robot (`GroundTruth.executed_B`: nominal IK, encoder steps, true
    FK, repeatability noise of execution ``key``); without an error model that is the path itself.
    """
    return np.asarray(truth.T_W_B_true) @ truth.executed_B(path_B, key)


def executed_drilling_path(station: int, path_B: np.ndarray, truth: GroundTruth, key: int = 0) -> np.ndarray:
    """Where the robot really puts the tool along a station's commanded drilling path (K, 4, 4
    ``T_B_E``, `theoretical_trajectory` order), in W: the whole path in order, as a controller
    runs it (its IK keeps the wrist continuous through each approach and retract: near A = 0 the
    wrist's two branches are close, and the drill poses alone once took the other one at a hole),
    the thrust on the drill poses only, each hole's poses at its hole's time."""
    waypoints = drilling_trajectory(station)
    return np.asarray(truth.T_W_B_true) @ truth.executed_B(
        path_B,
        key,
        drilling=[w.kind == "drill" for w in waypoints],
        slots=[w.hole - 1 for w in waypoints],
    )


def score_case(station: int, M: np.ndarray, truth: GroundTruth) -> CaseScore:
    """Paper eq. 9 / Fig. 11 against the simulator's truth, for the drill poses of each hole.

    Position error: executed minus intended hole point, in B's axes, absolute, per axis. Orientation:
    the angle between the plate normal and the executed drilling axis (worst hole).
    """
    return score_path(station, compensated_trajectory(station, M), truth)


def score_path(station: int, path_B: np.ndarray, truth: GroundTruth) -> CaseScore:
    """`score_case` for any compensated path: ``path_B`` (K, 4, 4) the commanded ``T_B_E`` of every
    pose of the station's drilling path (`theoretical_trajectory` order), e.g. the joint targets
    through an identified robot model sent as their nominal-FK poses
    (`app.pipeline.compensate.through_identified_robot`). Its drill poses run through the true
    robot (execution key 1; key 0 is the uncompensated path's) as the controller runs them: the
    whole path in order, approach and retract included (`executed_drilling_path`)."""
    labels, theory_B = theoretical_trajectory(station)
    path_B = np.asarray(path_B, dtype=float)
    if path_B.shape != theory_B.shape:
        raise ValueError(f"score_path: path of shape {path_B.shape}, the station's has {theory_B.shape}")
    drill = [i for i, label in enumerate(labels) if label.endswith("drill")]
    intended_W = np.array([T_W_P @ T_P_datum(station) @ w.T_T_E for w in drilling_trajectory(station)])[drill]
    R_B_W = np.asarray(truth.T_W_B_nominal)[:3, :3].T
    normal_W = T_W_P[:3, 2]
    errors, orientation = [], []
    for key, path in enumerate((theory_B, path_B)):
        executed = executed_drilling_path(station, path, truth, key)[drill]
        errors.append(np.abs((executed[:, :3, 3] - intended_W[:, :3, 3]) @ R_B_W.T) * 1e3)
        orientation.append(max(math.degrees(_angle(T[:3, 2], normal_W)) for T in executed))
    holes = tuple(
        HoleScore(i + 1, tuple(map(float, b)), tuple(map(float, a)))  # type: ignore[arg-type]
        for i, (b, a) in enumerate(zip(errors[0], errors[1], strict=True))
    )
    return CaseScore(holes, orientation[0], orientation[1])


TABLE_V_POINTS = (0, 4, 15, 19)
"""Circle ids of the four marker points of Table V: the grid corners (anchor first)."""


@dataclass(frozen=True)
class MarkerScore:
    """Table V row: mean absolute error at four marker points per axis of B (mm), normal error (deg)."""

    mean_error_mm: tuple[float, float, float]
    orientation_error_deg: float


def score_marker(m: DatumMeasurement, truth: GroundTruth, layout: MarkerLayout = DEFAULT_LAYOUT) -> MarkerScore:
    """Estimated vs true marker pose in the base the robot stands on (``inv(T_W_B') @ T_W_T``)."""
    T_B_T_true = np.linalg.inv(truth.T_W_B_true) @ truth.T_W_T[(m.station, m.datum)]
    pts = np.column_stack([layout.points_3d[list(TABLE_V_POINTS)], np.ones(len(TABLE_V_POINTS))])
    err = np.abs((m.T_B_T @ pts.T - T_B_T_true @ pts.T)[:3]).mean(axis=1) * 1e3
    return MarkerScore(tuple(map(float, err)), math.degrees(_angle(m.T_B_T[:3, 2], T_B_T_true[:3, 2])))  # type: ignore[arg-type]
