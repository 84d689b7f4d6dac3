"""The robot identification's estimate on measured views, and its file: the pipeline's part of
`trimule calibrate --robot`, the session's Calibrate robot here and the study's identified method.

`fit_identification` estimates the identifiable geometric parameters of the robot with X, K, the
datum poses and the marker's print scale from views (joints + the marker's pixels), under a prior
set by the robot's stated accuracy (`identification_prior`); `identification_document` is the
``robot_calibration.json`` content of a result. No simulator here: the views come from any source
(the simulated station, `app.station.identify`; a dataset with ``joints``, `identify_dataset`).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.pipeline.robot_calibration import ROBOT_CALIBRATION_FORMAT, ROBOT_CALIBRATION_VERSION
from robot.identification.estimate import INTRINSIC_NAMES, Camera, IdentificationResult, View, identify
from robot.identification.model import PARAMETER_NAMES, PARAMETERS, IdentificationModel
from vision.camera import CameraModel


def ideal_camera_of(camera: CameraModel) -> Camera:
    """The estimator's camera for ideal-pixel observations: K of ``camera``, no distortion."""
    return Camera(camera.K, np.zeros(5))


DEFAULT_ROBOT_ACCURACY_MM = 0.5
"""The robot's stated RMS accuracy before identification (mm) when the user gives none: an
uncalibrated robot's (DESIGN.md profile ``uncalibrated``), its parameters' errors of that order. It
sets the fit's prior (`identification_prior`) and must match the robot's class: a calibrated robot
(≈ 0.05 mm) held to a 0.5 mm prior let the fit trade its depth for pixels (realistic profile, 8
trials: 0.138 mm p95 with identification against 0.092 mm without; 0.091 mm with 0.05 mm). The
user's setting (``calibrate --robot --robot-accuracy-mm``), the datasheet's or the last
calibration certificate's figure; never the simulator's draw. Measured with 0.5, rendered station,
uncalibrated profile, worst in-plane hole error at station/seed 0/0, 1/2, 2/4, 0/7: 0.047, 0.039,
0.149, 0.101 mm without the prior and the intrinsics; 0.058, 0.032, 0.085, 0.066 mm with both;
0.159, 0.244, 0.135, 0.128 mm without identification."""


def identification_prior(robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM) -> np.ndarray:
    """(n,) prior σ of every parameter error, m and rad: ``robot_accuracy_mm`` (the robot's stated
    RMS accuracy before identification) for each length, the same over a 1 m lever for each angle.

    Raises:
        ValueError: ``robot_accuracy_mm`` is not a positive finite number (named as the setting).
    """
    if not (math.isfinite(robot_accuracy_mm) and robot_accuracy_mm > 0):
        raise ValueError(f"robot accuracy: expected a positive number of mm, got {robot_accuracy_mm!r}")
    sigma = robot_accuracy_mm * 1e-3  # m for a length; as rad, the angle that moves a 1 m lever as far
    return np.full(len(PARAMETERS), sigma)


def fit_identification(
    views: Sequence[View],
    identifiable: Sequence[str],
    X0: np.ndarray,
    datums_B: Sequence[np.ndarray],
    camera: CameraModel,
    *,
    model: IdentificationModel | None = None,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
) -> IdentificationResult:
    """The joint estimate as ``trimule calibrate --robot`` runs it: the identifiable robot
    parameters (MAP, prior `identification_prior` of ``robot_accuracy_mm``), X, both datum poses,
    the marker's print scale and the intrinsics refined on the views' ideal pixels of ``camera``, soft-L1 at 0.1 px, the
    outlier loop. The scale matters most: taken from the self-calibration (the nominal robot's
    motion) it was 0.12 % off at station 0 seed 0, and the holes 0.33 mm deep off with it; estimated
    here 0.016 mm (tool length and A zero set right, `app.study.identify_sources`)."""
    return identify(
        model or IdentificationModel(),
        list(views),
        tuple(identifiable),
        X0,
        list(datums_B),
        ideal_camera_of(camera),
        f_scale_px=0.1,
        prior_sigma=identification_prior(robot_accuracy_mm),
        estimate_intrinsics=True,
        estimate_scale=True,
    )


# --------------------------------------------------------------------------- trimule calibrate --robot


def identification_document(
    station: int,
    result: IdentificationResult,
    identifiable: Sequence[str],
    unidentifiable: Sequence[dict[str, Any]],
    views: Sequence[View],
    refused: Sequence[tuple[int, str]],
    camera: CameraModel,
    *,
    layout_scale: float = 1.0,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
) -> dict[str, Any]:
    """The ``robot_calibration.json`` content of one identification (what `trimule calibrate
    --robot` and the session's Calibrate robot here both write; the CLI adds its held-out checks
    and timings): the identified parameters with σ and units, the unidentifiable ones with why,
    X, both datum poses in B (m), K and the distortion, the print scale, the prior, the views
    used (with their joints) and rejected (refused by the detector: ``refused`` as (candidate
    index, reason); outliers of the fit).

    ``camera``: the camera the views were measured with (its ``dist`` is the file's); ``layout_scale``:
    the print scale the views were measured at (the fit's factor multiplies it)."""
    prior_sigma = identification_prior(robot_accuracy_mm)
    return {
        "format": ROBOT_CALIBRATION_FORMAT,
        "version": ROBOT_CALIBRATION_VERSION,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "station": station,
        "model": "robot.identification.model: TriMule geometric errors (linkage points, strut offsets, joint zeros, "
        "wrist offsets and axis misalignments, tool offset); values are errors from robot/trimule.toml",
        "units": "m and rad (each parameter's unit is given)",
        "parameters": {
            n: {
                "value": float(result.delta[PARAMETER_NAMES.index(n)]),
                "sigma": float(result.sigma[PARAMETER_NAMES.index(n)]),
                "unit": "m" if PARAMETERS[PARAMETER_NAMES.index(n)].kind == "length" else "rad",
            }
            for n in identifiable
        },
        "unidentifiable": list(unidentifiable),
        "robot_accuracy_mm": robot_accuracy_mm,
        "prior_sigma": {"length_m": float(prior_sigma[0]), "angle_rad": float(prior_sigma[0])},
        "T_E_C": result.X.tolist(),
        "sigma_T_E_C": {"translation_m": result.sigma_X[:3].tolist(), "rotation_rad": result.sigma_X[3:].tolist()},
        "T_B_T": [T.tolist() for T in result.T_B_T],
        "sigma_T_B_T": [{"translation_m": s[:3].tolist(), "rotation_rad": s[3:].tolist()} for s in result.sigma_datums],
        "K": result.camera.K.tolist(),
        "dist": camera.dist_array.tolist(),
        "residual_dist": result.camera.dist.tolist(),
        "intrinsics_note": "K refined with the robot; dist is the self-calibration's, residual_dist (k1 k2 p1 p2 "
        "k3) the small correction estimated on its undistorted pixels",
        "sigma_intrinsics": dict(
            zip(INTRINSIC_NAMES, (result.sigma_intrinsics if result.sigma_intrinsics is not None else []), strict=False)
        ),
        "target_scale": layout_scale * result.target_scale,
        "sigma_target_scale": result.sigma_target_scale,
        "target_scale_note": "the marker's print scale estimated with the robot (the self-calibration's, "
        "taken from the nominal robot's motion, is the start)",
        "reprojection_rms_px": result.rms_px,
        "views_used": [
            {"name": v.name, "datum": v.datum, "joints": [float(x) for x in v.q], "rms_px": result.view_rms_px[v.name]}
            for v in views
            if v.name not in {o.name for o in result.outliers}
        ],
        "views_rejected": [{"name": f"view{k}", "reason": reason} for k, reason in refused]
        + [
            {"name": o.name, "reason": f"outlier: {o.rms_px:.3f} px > {o.threshold_px:.3f} px"} for o in result.outliers
        ],
    }
