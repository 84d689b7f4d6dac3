"""``robot_calibration.json`` (``trimule calibrate --robot``) as the pipeline reads it.

The file holds the robot's identified geometric parameter errors (`robot.identification.model`
order, m and rad, each with its σ), the parameters found unidentifiable, the station it was
identified at and both datum poses estimated with the robot there (``T_B_T``, 4x4, m, in the
identified model's base B). Compensation through the identified model
(`app.pipeline.compensate.through_identified_robot`) reads ``delta``; datums measured with the
NOMINAL robot must not be compensated through it (the error common to the datum views and the
holes would be corrected twice), so the file's own datum poses come with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot.identification.model import PARAMETER_NAMES, PARAMETERS
from vision.exceptions import CalibrationFileError

ROBOT_CALIBRATION_FORMAT = "trimule-robot-calibration"
ROBOT_CALIBRATION_VERSION = 1


@dataclass(frozen=True)
class LoadedRobotCalibration:
    """A ``robot_calibration.json`` as the pipeline uses it.

    Attributes:
        delta: (n,) parameter errors in `robot.identification.model.PARAMETERS` order (m, rad),
            zero for those not identified.
        sigma: (n,) their σ (NaN where not identified).
        station: the station it was identified at.
        unidentifiable: names the file lists as unidentifiable.
    """

    delta: np.ndarray
    sigma: np.ndarray
    station: int
    unidentifiable: tuple[str, ...]
    T_B_T: dict[int, np.ndarray] | None = None
    """Both datums' poses identified with the robot (4x4, m, B), by datum id; None if absent."""


def load_robot_calibration(path: str | Path) -> LoadedRobotCalibration:
    """Read and check a robot calibration file; raises `CalibrationFileError` naming the file and key."""
    from app.dataset.errors import DatasetError
    from app.dataset.values import load_json_file

    p = Path(path)
    try:  # the one reader of JSON files: UTF-8, no key twice, bounded depth and integers
        doc = load_json_file(p, missing_hint=" (a robot calibration file; trimule calibrate --robot writes one)")
    except DatasetError as exc:
        raise CalibrationFileError(str(exc)) from None
    if not isinstance(doc, dict) or doc.get("format") != ROBOT_CALIBRATION_FORMAT:
        raise CalibrationFileError(f"{p}: format: expected {ROBOT_CALIBRATION_FORMAT!r}")
    if doc.get("version") != ROBOT_CALIBRATION_VERSION:
        raise CalibrationFileError(f"{p}: version: expected {ROBOT_CALIBRATION_VERSION}, got {doc.get('version')!r}")
    params = doc.get("parameters")
    if not isinstance(params, dict):
        raise CalibrationFileError(f"{p}: parameters: must be an object")
    delta = np.zeros(len(PARAMETERS))
    sigma = np.full(len(PARAMETERS), math.nan)
    for name, entry in params.items():
        if name not in PARAMETER_NAMES:
            raise CalibrationFileError(f"{p}: parameters.{name}: not a parameter of the identification model")
        if not isinstance(entry, dict):
            raise CalibrationFileError(f"{p}: parameters.{name}: must be an object with value and sigma")
        for key in ("value", "sigma"):
            v = entry.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise CalibrationFileError(f"{p}: parameters.{name}.{key}: expected a finite number, got {v!r}")
        # Geometric errors of an assembled robot are sub-centimetre; more is a unit mistake.
        if abs(entry["value"]) > 0.01:
            raise CalibrationFileError(f"{p}: parameters.{name}.value: {entry['value']!r} is beyond 0.01 (m or rad)")
        i = PARAMETER_NAMES.index(name)
        delta[i], sigma[i] = float(entry["value"]), float(entry["sigma"])
    station = doc.get("station")
    if isinstance(station, bool) or not isinstance(station, int):
        raise CalibrationFileError(f"{p}: station: expected an integer, got {station!r}")
    unident = doc.get("unidentifiable", [])
    if not isinstance(unident, list) or not all(isinstance(u, dict) and "name" in u for u in unident):
        raise CalibrationFileError(f"{p}: unidentifiable: must be a list of objects with a name")
    datums = None
    if "T_B_T" in doc:
        raw = doc["T_B_T"]
        if not isinstance(raw, list) or not 1 <= len(raw) <= 2:
            raise CalibrationFileError(f"{p}: T_B_T: expected a list of one or two 4x4 poses")
        datums = {}
        for k, T in enumerate(raw):
            try:
                M = np.array(T, dtype=float)
            except (TypeError, ValueError):
                raise CalibrationFileError(f"{p}: T_B_T[{k}]: expected a 4x4 matrix of numbers") from None
            if M.shape != (4, 4) or not np.all(np.isfinite(M)):
                raise CalibrationFileError(f"{p}: T_B_T[{k}]: expected a finite 4x4 matrix")
            R = M[:3, :3]
            if (
                np.abs(R.T @ R - np.eye(3)).max() > 1e-6
                or np.abs(M[3] - [0, 0, 0, 1]).max() > 0
                or np.abs(M[:3, 3]).max() > 100
            ):
                raise CalibrationFileError(f"{p}: T_B_T[{k}]: not a rigid transform in metres")
            datums[k] = M
    return LoadedRobotCalibration(delta, sigma, station, tuple(str(u["name"]) for u in unident), datums)
