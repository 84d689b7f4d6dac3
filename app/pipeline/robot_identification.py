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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.pipeline.robot_calibration import ROBOT_CALIBRATION_FORMAT, ROBOT_CALIBRATION_VERSION
from robot.identification.estimate import INTRINSIC_NAMES, Camera, IdentificationResult, View, fit_view_pose, identify
from robot.identification.model import PARAMETER_NAMES, PARAMETERS, IdentificationModel
from robot.identification.tool_tip import SpotObservation, ToolTipFit, fit_tool_tip
from robot.job import HOLE_DIAMETER, spot_depth
from robot.kinematics import JointState
from vision.camera import CameraModel
from vision.marker import MarkerLayout
from vision.pose import PoseLimits, measure_marker
from vision.spot import measure_spot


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


MAX_ROBOT_ACCURACY_MM = 10.0
"""Largest stated robot accuracy taken (mm): beyond it the model's small-error linearisation and
the prior mean nothing (a unit mistake, most likely)."""


def checked_robot_accuracy_mm(value: object, where: str) -> float:
    """``value`` as a stated robot accuracy in mm, (0, `MAX_ROBOT_ACCURACY_MM`]; else ValueError
    naming ``where`` (the option or field the value came from)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (math.isfinite(value) and 0 < value <= MAX_ROBOT_ACCURACY_MM)
    ):
        raise ValueError(f"{where} {value!r}: expected the robot's RMS accuracy in mm, 0..{MAX_ROBOT_ACCURACY_MM:g}")
    return float(value)


def identification_prior(robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM) -> np.ndarray:
    """(n,) prior σ of every parameter error, m and rad: ``robot_accuracy_mm`` (the robot's stated
    RMS accuracy before identification) for each length, the same over a 1 m lever for each angle.

    Raises:
        ValueError: ``robot_accuracy_mm`` is not a positive finite number (named as the setting).
    """
    checked_robot_accuracy_mm(robot_accuracy_mm, "robot accuracy")
    sigma = robot_accuracy_mm * 1e-3  # m for a length; as rad, the angle that moves a 1 m lever as far
    return np.full(len(PARAMETERS), sigma)


MAX_TOOL_LENGTH_ERROR_M = 0.01
"""Largest tool presetter reading taken, |true − nominal L_t|, m: beyond it the tool is not the one
the controller's table describes (a wrong tool or a wrong table entry), not a length error."""


def checked_tool_length_error_m(value_m: float, what: str) -> float:
    """``value_m`` (m) if it is a finite presetter reading within `MAX_TOOL_LENGTH_ERROR_M`.

    Raises:
        ValueError: naming ``what`` (the flag or the instrument the value came from) and the value in mm.
    """
    if not (isinstance(value_m, (int, float)) and math.isfinite(value_m) and abs(value_m) <= MAX_TOOL_LENGTH_ERROR_M):
        raise ValueError(
            f"{what} {value_m * 1e3 if isinstance(value_m, (int, float)) else value_m!r} mm: expected a tool "
            f"presetter reading within ±{MAX_TOOL_LENGTH_ERROR_M * 1e3:.0f} mm (true minus the controller's length)"
        )
    return float(value_m)


def tool_presetter_line(tool_length_error_m: float) -> str:
    """What the simulated routines print when they read the station's presetter."""
    return f"tool presetter: the tool is {tool_length_error_m * 1e3:+.4f} mm against the controller's length"


def fit_identification(
    views: Sequence[View],
    identifiable: Sequence[str],
    X0: np.ndarray,
    datums_B: Sequence[np.ndarray],
    camera: CameraModel,
    *,
    model: IdentificationModel | None = None,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
    tool_length_error_m: float | None = None,
) -> IdentificationResult:
    """The joint estimate as ``trimule calibrate --robot`` runs it: the identifiable robot
    parameters (MAP, prior `identification_prior` of ``robot_accuracy_mm``), X, both datum poses,
    the marker's print scale and the intrinsics refined on the views' ideal pixels of ``camera``,
    soft-L1 at 0.1 px, the outlier loop. The scale matters most: taken from the self-calibration
    (the nominal robot's motion) it was 0.12 % off at station 0 seed 0, and the holes 0.33 mm deep
    off with it; estimated here 0.016 mm (tool length and A zero set right,
    `app.study.identify_sources`).

    ``tool_length_error_m``: the tool's length against the controller's (true minus nominal `L_t`,
    m) from a tool presetter, or None. A camera on the spindle cannot see it (X absorbs it), so it
    is never estimated; given, it is held in the model, X is fitted around it and the compensated
    path goes through it.
    """
    delta0 = np.zeros(len(PARAMETERS))
    if tool_length_error_m is not None:
        delta0[PARAMETER_NAMES.index("L_t")] = checked_tool_length_error_m(tool_length_error_m, "tool length error")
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
        delta0=delta0,
    )


# --------------------------------------------------------------------------- test spots

SPOT_LOOK_LIMITS = PoseLimits(
    max_rms_px=5.0,
    max_residual_px=15.0,
    max_std_rotation_rad=math.radians(2.0),
    max_std_translation_m=5e-3,
)
"""Pose acceptance of the test spots' square-on look: the marker's tilt is ambiguous square-on,
the points of its plane (where the spots are read) are not."""


@dataclass(frozen=True)
class DrilledSpot:
    """A test spot as the routine left it: ``name``, the ``joints`` of its deepest peck (the
    controller's report), its commanded centre ``xy_T`` (m, in the primary datum's frame) and the
    index of the ``look`` (image) that shows it finished."""

    name: str
    joints: JointState
    xy_T: tuple[float, float]
    look: int


def spot_observations(
    looks: Sequence[np.ndarray],
    drilled: Sequence[DrilledSpot],
    camera: CameraModel,
    layout: MarkerLayout,
    result: IdentificationResult,
) -> list[SpotObservation]:
    """Each drilled spot measured in its look (`vision.spot.measure_spot`) through the intrinsics
    and print scale identified with the robot: the current calibration's camera was 45 µm off at
    the spots (0.09 px, rendered, station 0 seed 0; 10 µm with the true camera).

    ``camera``, ``layout``: the calibration the views were measured with (``result.camera`` is in
    its ideal pixels, ``result.target_scale`` a factor on ``layout``'s scale).

    Raises:
        vision.exceptions.VisionError: a look's marker or a spot is refused (named).
    """
    refined = CameraModel(
        camera.width,
        camera.height,
        float(result.camera.K[0, 0]),
        float(result.camera.K[1, 1]),
        float(result.camera.K[0, 2]),
        float(result.camera.K[1, 2]),
        tuple(float(v) for v in result.camera.dist),
    )

    def normalise(pixels: np.ndarray) -> np.ndarray:
        return refined.normalise(camera.undistort_pixels(pixels))

    poses: dict[int, np.ndarray] = {}
    out = []
    for spot in drilled:
        rgb = looks[spot.look]
        if spot.look not in poses:
            measured = measure_marker(rgb, camera, layout=layout, limits=SPOT_LOOK_LIMITS)
            pixels = measured.detection.centres_ideal_px - measured.pose.eccentricity_px
            view = View(np.zeros(5), 0, layout.points_3d, pixels, f"look{spot.look}")
            T0 = measured.pose.T_C_T.copy()
            T0[:3, 3] *= result.target_scale
            poses[spot.look] = fit_view_pose(view, result.camera, T0, result.target_scale)
        found = measure_spot(
            rgb, camera, poses[spot.look], spot.xy_T, max_radius=HOLE_DIAMETER / 2, normalise=normalise
        )
        tip = np.array([found.centre_T[0], found.centre_T[1], spot_depth(found.radius)])
        out.append(SpotObservation(spot.joints.actuated, tip, spot.name, spot.joints))
    return out


def with_test_spots(
    result: IdentificationResult,
    looks: Sequence[np.ndarray],
    drilled: Sequence[DrilledSpot],
    camera: CameraModel,
    layout: MarkerLayout,
    *,
    model: IdentificationModel | None = None,
    tool_length_held: bool = False,
) -> tuple[IdentificationResult, ToolTipFit]:
    """The identification with its tool tip set from test spots: each spot measured in its look
    (`spot_observations`), ``L_t`` (unless ``tool_length_held``: a presetter's) and ``zero.A``
    fitted to them (`robot.identification.tool_tip.fit_tool_tip`), X moved with them so that every
    camera pose stays as the views put it. The two parameters' σ are the spots'.

    Raises:
        robot.identification.tool_tip.ToolTipRefused: the spots cannot be trusted (named).
        vision.exceptions.VisionError: a look or a spot is refused.
    """
    model = model or IdentificationModel()
    spots = spot_observations(looks, drilled, camera, layout, result)
    fit = fit_tool_tip(model, result.delta, result.X, result.T_B_T[0], spots, held=("L_t",) if tool_length_held else ())
    sigma = result.sigma.copy()
    for name, value in fit.sigma.items():
        sigma[PARAMETER_NAMES.index(name)] = value
    return replace(result, delta=fit.delta, X=fit.X, sigma=sigma), fit


def spots_document(fit: ToolTipFit, spots: Sequence[DrilledSpot]) -> dict[str, Any]:
    """The ``test_spots`` entry of ``robot_calibration.json``: what the spots set, with σ, and each
    spot's joints, residual before and after (m), and its prediction by the fit on the other spots
    (``held_out_residual_m``, leave-one-out)."""
    return {
        "correction": fit.correction,
        "sigma": fit.sigma,
        "spots": [
            {
                "name": spot.name,
                "xy_T": list(spot.xy_T),
                "joints": [float(x) for x in spot.joints.actuated],
                "residual_before_m": fit.residuals_before_m[k].tolist(),
                "residual_m": fit.residuals_m[k].tolist(),
                "held_out_residual_m": None if np.isnan(fit.held_out_m[k]).any() else fit.held_out_m[k].tolist(),
            }
            for k, spot in enumerate(spots)
        ],
    }


# --------------------------------------------------------------------------- trimule calibrate --robot

PRESETTER_READING_SIGMA_M = 5e-6
"""σ written for a tool presetter's reading of the tool length, m (a presetter's usual few µm; the
simulated instrument's own noise is `app.station.station.TOOL_PRESETTER_SIGMA_M`)."""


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
    tool_length_error_m: float | None = None,
    spot_set: Sequence[str] = (),
) -> dict[str, Any]:
    """The ``robot_calibration.json`` content of one identification (what `trimule calibrate
    --robot` and the session's Calibrate robot here both write; the CLI adds its held-out checks
    and timings): the identified parameters with σ and units, the unidentifiable ones with why,
    X, both datum poses in B (m), K and the distortion, the print scale, the prior, the views
    used (with their joints) and rejected (refused by the detector: ``refused`` as (candidate
    index, reason); outliers of the fit).

    ``camera``: the camera the views were measured with (its ``dist`` is the file's); ``layout_scale``:
    the print scale the views were measured at (the fit's factor multiplies it);
    ``tool_length_error_m``: the tool presetter's reading the fit held (`fit_identification`), m,
    written as the file's ``L_t`` (source "tool presetter", so that compensate goes through it) and
    as ``tool_length_error_m`` (None: no reading, ``L_t`` stays unidentifiable); ``spot_set``: the
    parameters test spots set (`with_test_spots`), written with source "test spots"."""
    prior_sigma = identification_prior(robot_accuracy_mm)
    doc = {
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
        "tool_length_error_m": tool_length_error_m,
    }
    if tool_length_error_m is not None:
        held = float(result.delta[PARAMETER_NAMES.index("L_t")])
        if held != tool_length_error_m:  # the file must say what the fit held, never another value
            raise ValueError(f"the fit held L_t = {held!r} m, not the presetter's {tool_length_error_m!r} m")
        doc["parameters"]["L_t"] = {
            "value": tool_length_error_m,
            "sigma": PRESETTER_READING_SIGMA_M,
            "unit": "m",
            "source": "tool presetter",
        }
        doc["unidentifiable"] = [u for u in doc["unidentifiable"] if u["name"] != "L_t"]
    for name in spot_set:
        i = PARAMETER_NAMES.index(name)
        doc["parameters"][name] = {
            "value": float(result.delta[i]),
            "sigma": float(result.sigma[i]),
            "unit": "m" if PARAMETERS[i].kind == "length" else "rad",
            "source": "test spots",
        }
    doc["unidentifiable"] = [u for u in doc["unidentifiable"] if u["name"] not in spot_set]
    return doc


# --------------------------------------------------------------------------- from a dataset

MIN_DATASET_VIEWS = 12
"""Fewest measured views with ``joints`` a dataset identification takes (the simulated routine's
minimum, `app.station.identify.MIN_VIEWS`)."""

JOINTS_POSE_TOLERANCE = (1e-3, math.radians(0.1))
"""A view whose ``robot_pose`` and nominal FK of its ``joints`` differ by more (m, rad) is refused:
the two cannot both be the controller's report of one pose."""


def dataset_views(
    observations: Sequence[Any],
    X0: np.ndarray,
    camera: CameraModel,
    layout: Any,
    *,
    model: IdentificationModel | None = None,
) -> tuple[list[View], dict[int, np.ndarray], list[tuple[str, str]]]:
    """The identification views of a dataset's observations that carry ``joints``.

    Each image is measured (`vision.pose.measure_marker`, the layout at the calibration's print
    scale); a view the detector refuses is listed, not used. The start of each datum's pose in B
    is its first view's ``T_B_E · X0 · T_C_T`` (nominal FK of the joints).

    Returns:
        (views, {datum id: T_B_T start (4x4, m)}, [(view name, why refused)]).

    Raises:
        DatasetError: a view with ``joints`` has no image or no ``datum``, or its ``robot_pose``
            disagrees with its joints (`JOINTS_POSE_TOLERANCE`), named by the view.
    """
    from app.dataset.errors import DatasetError
    from vision.exceptions import VisionError
    from vision.pose import measure_marker

    model = model or IdentificationModel()
    views: list[View] = []
    starts: dict[int, np.ndarray] = {}
    refused: list[tuple[str, str]] = []
    for obs in observations:
        if obs.joints is None:
            continue
        where = f"view {obs.name}"
        if obs.rgb is None:
            raise DatasetError(f"{where}: joints without an image (identification measures the marker in it)")
        if obs.datum is None:
            raise DatasetError(f"{where}.datum: needed with joints (which datum's marker the view shows: 0 or 1)")
        T_B_E = model.nominal.tool_pose(obs.joints)
        if obs.T_B_E is not None:
            off = float(np.linalg.norm(obs.T_B_E[:3, 3] - T_B_E[:3, 3]))
            turn = math.acos(max(-1.0, min(1.0, (float(np.trace(obs.T_B_E[:3, :3].T @ T_B_E[:3, :3])) - 1) / 2)))
            if off > JOINTS_POSE_TOLERANCE[0] or turn > JOINTS_POSE_TOLERANCE[1]:
                raise DatasetError(
                    f"{where}: robot_pose and the nominal FK of joints differ by {off * 1e3:.2f} mm / "
                    f"{math.degrees(turn):.3f}° (more than 1 mm / 0.1°): not one pose"
                )
        try:
            measured = measure_marker(obs.rgb, camera, layout=layout)
        except VisionError as exc:
            refused.append((obs.name, str(exc)))
            continue
        pixels = measured.detection.centres_ideal_px - measured.pose.eccentricity_px
        views.append(View(obs.joints.actuated, int(obs.datum), layout.points_3d, pixels, obs.name, obs.joints))
        starts.setdefault(int(obs.datum), T_B_E @ X0 @ measured.pose.T_C_T)
    return views, starts, refused


def dataset_identifiable(views: Sequence[View], n_datums: int, model: IdentificationModel | None = None) -> Any:
    """The QR reduction (`robot.identification.reduction.reduce_parameters`) over ``views``: which
    parameters these poses identify, and why the others are not."""
    from robot.identification.reduction import ViewJacobian, observation_jacobian, reduce_parameters

    model = model or IdentificationModel()
    q = np.array([v.q for v in views])
    poses, jacobians = model.pose_jacobians(q, seeds=[v.seed for v in views])
    rows = [ViewJacobian(T, J, v.datum) for T, J, v in zip(poses, jacobians, views, strict=True)]
    return reduce_parameters(observation_jacobian(rows, n_datums))


def run_calibrate_robot_dataset(
    dataset: str,
    calibration: str,
    out: str,
    *,
    station: int = 0,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
    tool_length_error_mm: float | None = None,
    allow_outside_images: bool = False,
) -> dict[str, Any]:
    """`trimule calibrate --robot --dataset DIR --calibration FILE`: the robot identified from a
    dataset's views with ``joints`` (the controller's joint values), started from the hand–eye
    calibration FILE (X, and its camera and print scale when it has them, else the dataset's
    camera); writes ``robot_calibration.json`` atomically. ``station``: the track station the views
    were taken at (the file's datum poses are that station's). ``tool_length_error_mm``: a tool
    presetter's reading of the tool's length against the controller's (true minus nominal, mm),
    held in the model (`fit_identification`); None leaves it unknown (X absorbs it). Returns the
    document.

    Raises:
        DatasetError: too few measured views with joints, no view of datum 0, a bad view (named),
            or ``--out`` naming an input.
    """
    from app.dataset.errors import DatasetError
    from app.dataset.folder import read_dataset
    from app.dataset.observations import dataset_camera, observations
    from app.pipeline.measure import load_calibration_file
    from app.system.files import write_json_atomic
    from vision.marker import DEFAULT_LAYOUT, scaled_layout

    target = Path(out)
    if target.is_dir():
        raise OSError(f"--out {out} is a directory; give the robot calibration file's path")
    if target.resolve() == Path(calibration).resolve():
        raise DatasetError(f"--out {out} is the --calibration file: an output never overwrites an input")
    try:
        checked_robot_accuracy_mm(robot_accuracy_mm, "--robot-accuracy-mm")
    except ValueError as exc:
        raise DatasetError(str(exc)) from None
    if tool_length_error_mm is not None:
        try:
            checked_tool_length_error_m(tool_length_error_mm * 1e-3, "--tool-length-error-mm")
        except ValueError as exc:
            raise DatasetError(str(exc)) from None
    ds = read_dataset(dataset, allow_outside_images=allow_outside_images)
    if target.resolve().is_relative_to(ds.root.resolve()):
        raise DatasetError(f"--out {out} is inside the dataset {dataset}: write the robot calibration elsewhere")
    cal = load_calibration_file(calibration)
    if cal["X"] is None:
        raise DatasetError(f"--calibration {calibration}: holds no hand–eye X (an intrinsics-only file)")
    camera = cal.get("camera") or dataset_camera(ds)
    if camera is None:
        raise DatasetError(f"--calibration {calibration} and --dataset {dataset}: neither gives the camera's K")
    with_joints = [v for v in ds.views if v.joints is not None]
    if len(with_joints) < MIN_DATASET_VIEWS:
        raise DatasetError(
            f"--dataset {dataset}: {len(with_joints)} views carry joints; the identification needs at least "
            f"{MIN_DATASET_VIEWS}"
        )
    layout = scaled_layout(DEFAULT_LAYOUT, cal["target_scale"])
    X0 = np.asarray(cal["X"], dtype=float)
    views, starts, refused = dataset_views(observations(ds, with_joints, camera), X0, camera, layout)
    if len(views) < MIN_DATASET_VIEWS:
        raise DatasetError(
            f"--dataset {dataset}: {len(views)} views with joints measured ({len(refused)} refused); "
            f"the identification needs at least {MIN_DATASET_VIEWS}"
        )
    if 0 not in starts:
        raise DatasetError(
            f"--dataset {dataset}: no measured view of datum 0 (the primary) among the views with joints"
        )
    datums = [starts[d] for d in sorted(starts)]
    if sorted(starts) not in ([0], [0, 1]):
        raise DatasetError(f"--dataset {dataset}: datums {sorted(starts)}: expected 0, or 0 and 1")
    reduction = dataset_identifiable(views, len(datums))
    tool_m = None if tool_length_error_mm is None else tool_length_error_mm * 1e-3
    result = fit_identification(
        views,
        reduction.identifiable,
        X0,
        datums,
        camera,
        robot_accuracy_mm=robot_accuracy_mm,
        tool_length_error_m=tool_m,
    )
    doc = identification_document(
        station,
        result,
        reduction.identifiable,
        reduction.report()["unidentifiable"],
        views,
        [],
        camera,
        layout_scale=cal["target_scale"],
        robot_accuracy_mm=robot_accuracy_mm,
        tool_length_error_m=tool_m,
    )
    doc["source"] = f"trimule calibrate --robot --dataset {dataset} --calibration {calibration}"
    doc["views_rejected"] = [{"name": n, "reason": r} for n, r in refused] + doc["views_rejected"]
    write_json_atomic(out, doc)
    print(
        f"robot identification from {ds.root}: {len(reduction.identifiable)} parameters, "
        f"{len(doc['unidentifiable'])} unidentifiable, {result.rms_px:.4f} px RMS over {len(views)} views "
        f"({len(refused)} refused, {len(result.outliers)} outliers)"
    )
    print(f"wrote {out}")
    return doc
