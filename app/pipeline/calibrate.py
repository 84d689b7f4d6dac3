"""`trimule calibrate --dataset DIR --out FILE`: intrinsics, distortion and hand–eye from a dataset.

1. The camera: the dataset's ``camera`` when given; otherwise `cv2.calibrateCamera` on the
   detected target points of every view (a first guess f = image width for detection).
2. Every view measured (`app.pipeline.datum.measure_views`); a view whose target cannot be measured is listed
   with its reason. Pose-only views (``T_C_T`` given, no image) are used as they are.
3. The joint refinement of K, dist and X over all views (`vision.selfcal.calibrate_eye_in_hand`)
   when that module is present and the views have images; otherwise hand–eye AX = XB
   (`vision.handeye.calibrate_hand_eye`: printed rotations projected onto SO(3), outliers found
   from the set's own noise and listed, refined on the image residuals of our marker's centres,
   or, for other targets and pose-only views, of the target's points seen through each T_C_T).
4. The calibration file (DESIGN.md): ``T_E_C`` (m), ``K``, ``dist``, ``width``, ``height``,
   ``reprojection_rms_px``, ``sigma``, ``views_used``, ``views_rejected`` (with reasons), plus the
   keys `vision.handeye.load_calibration` reads, so the app loads it. Written atomically, and only
   after everything succeeded.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.dataset import Dataset, DatasetError, read_dataset
from app.dataset.observations import observations as dataset_observations
from app.pipeline.datum import Intrinsics, measure_datum
from app.pipeline.measure import measure_dataset_views
from app.pipeline.observation import Observation, ViewMeasurement, camera_model
from app.system.files import write_json_atomic
from vision.camera import CameraModel
from vision.detect import detect_marker
from vision.exceptions import InputError, RefusedView, VisionError
from vision.handeye import (
    FILE_FORMAT,
    FILE_VERSION,
    HandEyeResult,
    ImageObservations,
    PointObservations,
    TargetPoints,
    _deviation,
    calibrate_hand_eye,
    calibration_document,
)
from vision.marker import DEFAULT_LAYOUT, MarkerLayout, scaled_layout
from vision.pose import solve_pnp
from vision.selfcal import DegenerateCalibration, JointCalibration, TargetView, calibrate_eye_in_hand
from vision.targets import TargetSpec, detect_target, object_points


def save_calibration(path: str | Path, result: HandEyeResult, joint: JointCalibration | None = None) -> Path:
    """Write a calibration file (`vision.handeye.calibration_document`) atomically."""
    return write_json_atomic(path, calibration_document(result, joint))


# ---------------------------------------------------------------------- the one solver


def detect_view(
    observation: Observation,
    camera: CameraModel,
    *,
    target: TargetSpec | None = None,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> TargetView:
    """A calibration view's target points as imaged, by detection alone: no pose checks, which
    assume a known camera (an unmodelled k1 of 0.05 alone fails the 0.25 px fit limit).

    Our marker (``target`` None): its circle centres with the layout's radii (the model predicts
    the centres of the imaged ellipses); a board: its detected points (`vision.targets`).

    Raises:
        vision.exceptions.RefusedView: the target is not found (the reason is in the message).
    """
    rgb = observation.rgb
    if rgb is None:
        raise RefusedView("no_image", f"{observation.name}: no image")
    if target is None:
        detection = detect_marker(rgb, camera)
        return TargetView(
            observation.name, detection.centres_px, layout.points_3d, observation.T_B_E, np.asarray(layout.radii)
        )
    det = detect_target(rgb, target)
    obj = object_points(target)[np.asarray(det.point_ids)]
    radii = None if target.kind in ("chessboard", "charuco") else np.full(len(obj), float(target.radius))
    return TargetView(
        observation.name, np.asarray(det.image_points, dtype=float).reshape(-1, 2), obj, observation.T_B_E, radii
    )


def calibrate_views(
    observations: Sequence[Observation],
    *,
    X_plan: np.ndarray | None = None,
    self_calibrate: bool = True,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    station: int = 0,
    rejected: Sequence[tuple[str, str]] = (),
) -> CalibrationRun:
    """Hand–eye calibration (and self-calibration of the camera) from views of our datum marker
    held fixed: the one definition the simulated station, the session and the dataset command use.

    Args:
        observations: the views, each with its image, ``T_B_E`` and the source's (nominal) camera.
        X_plan: without self-calibration, the X the views are measured with for the datum check of
            `app.pipeline.datum.measure_datum` (required then).
        self_calibrate: estimate K, distortion, X and the marker's scale jointly from the nominal
            camera (`vision.selfcal.calibrate_eye_in_hand`, every circle of every view); otherwise
            X alone (AX = XB, `vision.handeye.calibrate_hand_eye`) with the camera taken as exact.
        layout: the marker as designed.
        station: the station the views were taken at (reports).
        rejected: views refused before they were taken (name, reason), listed with the rest.

    The hand–eye report (AX–XB residual, leave-one-out) is computed on the poses re-measured with
    the calibrated camera and scale.

    Raises:
        vision.selfcal.DegenerateCalibration: the views do not determine the camera (says why,
            with the views refused before the fit).
    """
    if not self_calibrate and X_plan is None:
        raise InputError("calibrate_views: X_plan is needed to measure the views without self-calibration")
    refused = [f"{n}: {r}" for n, r in rejected]
    lost: list[tuple[str, str]] = list(rejected)
    T_B_E, T_C_T, centres, views = [], [], [], []
    camera = None
    for obs in observations:
        camera = obs.camera
        try:
            if self_calibrate:
                view = detect_view(obs, camera, layout=layout)
            else:
                m = measure_datum(obs, X_plan, station=station)
                T_C_T.append(m.measurement.pose.T_C_T)
                centres.append(m.measurement.detection.centres_ideal_px)
                view = TargetView(
                    obs.name, m.measurement.detection.centres_px, layout.points_3d, obs.T_B_E, np.asarray(layout.radii)
                )
        except RefusedView as exc:
            refused.append(f"{obs.name}: {exc}")
            lost.append((obs.name, str(exc)))
            continue
        T_B_E.append(obs.T_B_E)
        views.append(view)
    joint = None
    observations_he = None
    if self_calibrate and views:
        try:
            joint = calibrate_eye_in_hand(views, camera.K, camera.dist_array, (camera.width, camera.height))
        except DegenerateCalibration as exc:
            before = "; ".join(f"{n}: {r}" for n, r in lost)
            raise DegenerateCalibration(f"{exc}" + (f"; refused before the fit: {before}" if before else "")) from None
        joint = replace(joint, views_rejected=lost + joint.views_rejected)
        # The hand–eye report on the poses as the calibrated camera and marker scale give them.
        cam, lay = joint.camera, Intrinsics.of(joint).layout(layout)
        used = [k for k, v in enumerate(views) if v.name in set(joint.views_used)]
        T_B_E = [T_B_E[k] for k in used]
        centres = [cam.undistort_pixels(views[k].image_points) for k in used]
        T_C_T = [solve_pnp(c, cam, lay).T_C_T for c in centres]
        observations_he = ImageObservations(np.array(centres), cam, lay)
    elif centres:
        # The circle centres let the solver refine X on the image residuals of every view, which
        # weights each direction by what the images determine (X error 0.021 mm -> 0.002 mm here).
        observations_he = ImageObservations(np.array(centres), camera)
    result = calibrate_hand_eye(T_B_E, T_C_T, observations=observations_he)
    return CalibrationRun(result, station, tuple(refused), joint, tuple(observations))


@dataclass(frozen=True)
class CalibrationRun:
    """A finished calibration: the solver's result, the views refused, and the views themselves."""

    result: HandEyeResult
    station: int
    refused: tuple[str, ...]
    joint: JointCalibration | None = None
    observations: tuple[Observation, ...] = ()
    """The calibration views it was computed from (refused ones included), as their source made them."""

    @property
    def X(self) -> np.ndarray:
        """The calibrated T_E_C (4x4, m): the joint estimate when self-calibrated."""
        return self.joint.T_E_C if self.joint is not None else self.result.X

    @property
    def camera(self) -> CameraModel | None:
        """The self-calibrated camera, or None (X only: the captures' camera is used)."""
        return self.joint.camera if self.joint is not None else None

    @property
    def target_scale(self) -> float:
        """The marker's estimated true / nominal scale (1.0 when not estimated)."""
        return self.joint.target_scale if self.joint is not None else 1.0

    def intrinsics(self) -> Intrinsics:
        """What the measurement pipeline takes besides X (`app.pipeline.datum.Intrinsics`)."""
        return Intrinsics.of(self)

    def intrinsics_text(self) -> str:
        """K, dist, X and the scale with their 1-σ, one line each (empty without self-calibration)."""
        return intrinsics_lines(self.joint) if self.joint is not None else ""

    def summary(self) -> str:
        r = self.result.report()
        c = r["consistency"]
        loo = r["leave_one_out"]
        j = self.joint
        selfcal = (
            f"self-calibrated fx {j.K[0, 0]:.2f}±{j.sigma['fx']:.2f} fy {j.K[1, 1]:.2f}±{j.sigma['fy']:.2f} "
            f"cx {j.K[0, 2]:.2f}±{j.sigma['cx']:.2f} cy {j.K[1, 2]:.2f}±{j.sigma['cy']:.2f} px, "
            f"k1 {j.dist[0]:+.4f}, scale {j.target_scale:.5f}, rms {j.reprojection_rms_px:.3f} px; "
            if j is not None
            else ""
        )
        return (
            f"{selfcal}{self.result.T_B_E.shape[0]} poses ({len(self.refused)} refused), method {r['method']}, "
            f"AX-XB rms {c.get('axxb_trans_rms_mm', float('nan')):.4f} mm / {c.get('axxb_rot_rms_deg', float('nan')):.5f}°, "
            f"leave-one-out max {loo.get('max_trans_mm', float('nan')):.4f} mm / {loo.get('max_rot_deg', float('nan')):.5f}°, "
            f"disagreeing methods: {', '.join(r['disagreeing_methods']) or 'none'}"
        )

    def as_dict(self) -> dict[str, object]:
        d = {"station": self.station, "refused": list(self.refused), "X": self.X.tolist(), **self.result.report()}
        if self.joint is not None:
            j = self.joint
            d["selfcal"] = {
                "K": j.K.tolist(),
                "dist": j.dist.tolist(),
                "target_scale": j.target_scale,
                "sigma": j.sigma,
                "reprojection_rms_px": j.reprojection_rms_px,
                "views_used": j.views_used,
                "views_rejected": [list(v) for v in j.views_rejected],
                "notes": j.notes,
            }
        return d


def intrinsics_lines(j: JointCalibration) -> str:
    """`trimule calibrate`'s printout of a joint calibration: K, dist, X, scale with 1-σ."""
    s = j.sigma
    X = j.T_E_C
    from scipy.spatial.transform import Rotation

    rv = np.degrees(Rotation.from_matrix(X[:3, :3]).as_rotvec())
    dist = " ".join(
        f"{n} {v:+.5f}±{e:.5f}" for n, v, e in zip(("k1", "k2", "p1", "p2", "k3"), j.dist, s["dist"], strict=True)
    )  # type: ignore[arg-type]
    lines = [
        f"K: fx {j.K[0, 0]:.3f}±{s['fx']:.3f}  fy {j.K[1, 1]:.3f}±{s['fy']:.3f}  "
        f"cx {j.K[0, 2]:.3f}±{s['cx']:.3f}  cy {j.K[1, 2]:.3f}±{s['cy']:.3f} px  ({j.width}x{j.height})",
        f"dist ({j.dist_model}): {dist}",
        "X = T_E_C: t [mm] "
        + " ".join(f"{v * 1e3:.3f}±{e:.3f}" for v, e in zip(X[:3, 3], s["X_mm"], strict=True))  # type: ignore[arg-type]
        + "  rotvec [deg] "
        + " ".join(f"{v:.4f}±{e:.4f}" for v, e in zip(rv, s["X_deg"], strict=True)),  # type: ignore[arg-type]
        f"target scale: {j.target_scale:.6f}±{s['target_scale']:.6f}"
        + ("" if j.scale_estimated else " (held, not estimated)"),
        f"reprojection rms {j.reprojection_rms_px:.4f} px over {len(j.views_used)} views",
    ]
    lines += [f"rejected view {n}: {r}" for n, r in j.views_rejected]
    lines += [f"note: {n}" for n in j.notes]
    return "\n".join(lines)


# ---------------------------------------------------------------------- dataset folders


def _intrinsics_from_views(ds: Dataset) -> CameraModel:
    """K and dist by `cv2.calibrateCamera` on the target points detected in every image.

    Detection alone (`vision.targets.detect_target`: no pose checks, which would need K); the
    points as imaged go to OpenCV with their nominal positions on the target.
    """
    spec = TargetSpec.from_json(ds.target, ds.scale)
    size, obj, img = None, [], []
    for v in ds.views:
        if v.image is None:
            continue
        rgb = ds.image(v)
        size = size or (rgb.shape[1], rgb.shape[0])
        try:
            det = detect_target(rgb, spec)
        except VisionError:
            continue
        if len(det) >= 6:
            obj.append(object_points(spec)[np.asarray(det.point_ids)].astype(np.float32))
            img.append(np.asarray(det.image_points, dtype=np.float32).reshape(-1, 1, 2))
    if len(img) < 3 or size is None:
        raise DatasetError(
            f"camera: not in dataset.json and only {len(img)} images show the target (calibrating it needs 3 or more)"
        )
    _, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    return camera_model(K, dist.ravel(), size[0], size[1])


def calibrate_intrinsics(ds: Dataset) -> dict[str, Any]:
    """The intrinsics-only calibration document (nothing written): `cv2.calibrateCamera` (OpenCV's
    default model k1 k2 p1 p2 k3) on the target points detected in every image, with OpenCV's
    own 1-σ (``calibrateCameraExtended``) and each view's reprojection RMS. No X: for board photos
    without robot poses, or ``--intrinsics-only``; ``kind`` is ``intrinsics``.

    Raises:
        DatasetError: fewer than 3 images show the target (the refused views are named with why).
    """
    spec = TargetSpec.from_json(ds.target, ds.scale)
    size, obj, img, used, refused = None, [], [], [], []
    for v in ds.views:
        if v.image is None:
            refused.append((v.name, "no image (pose-only view)"))
            continue
        rgb = ds.image(v)
        if size is not None and (rgb.shape[1], rgb.shape[0]) != size:
            raise DatasetError(
                f"{v.image}: image is {rgb.shape[1]} x {rgb.shape[0]} px, the others {size[0]} x {size[1]}"
            )
        size = (rgb.shape[1], rgb.shape[0])
        try:
            det = detect_target(rgb, spec)
        except VisionError as exc:
            refused.append((v.name, str(exc)))
            continue
        if len(det) < 6:
            refused.append((v.name, f"{len(det)} target points (need 6)"))
            continue
        obj.append(object_points(spec)[np.asarray(det.point_ids)].astype(np.float32))
        img.append(np.asarray(det.image_points, dtype=np.float32).reshape(-1, 1, 2))
        used.append(v.name)
    if len(img) < 3 or size is None:
        why = "; ".join(f"{n}: {r}" for n, r in refused) or "no images"
        raise DatasetError(
            f"only {len(img)} of {len(ds.views)} views show the target (an intrinsics calibration needs 3); "
            f"not measured: {why}"
        )
    rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(obj, img, size, None, None)
    std = np.asarray(std, dtype=float).reshape(-1)
    per_view = {}
    for name, o, i, r, t in zip(used, obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view[name] = math.sqrt(float(np.mean(np.sum((proj - i) ** 2, axis=2))))
    dist5 = np.zeros(5)
    d = np.asarray(dist, dtype=float).reshape(-1)[:5]
    dist5[: len(d)] = d
    return {
        "format": FILE_FORMAT,
        "version": FILE_VERSION,
        "kind": "intrinsics",
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "source": f"trimule calibrate --dataset {ds.root} --intrinsics-only",
        "method": "cv2.calibrateCamera",
        "K": np.asarray(K).tolist(),
        "dist": dist5.tolist(),
        "width": int(size[0]),
        "height": int(size[1]),
        "reprojection_rms_px": float(rms),
        "per_view_rms_px": per_view,
        "sigma": {
            "fx": float(std[0]),
            "fy": float(std[1]),
            "cx": float(std[2]),
            "cy": float(std[3]),
            "dist": std[4:9].tolist(),
            "method": "cv2.calibrateCameraExtended (residual variance × (JᵀJ)⁻¹)",
        },
        "views_used": used,
        "views_rejected": [{"view": n, "reason": r} for n, r in refused],
        "report": {"camera_source": "calibrateCamera", "robot_poses": ds.has_robot_poses},
    }


def _joint(views: list[ViewMeasurement], camera: CameraModel, kind: str):
    """w9cal's joint K + dist + X refinement (`vision.selfcal`); our marker's points are circle
    centres, so the model predicts the centres of their imaged ellipses (the radii)."""
    from vision import selfcal

    radii = DEFAULT_LAYOUT.radii if kind == "trimule-marker" else None
    tv = [
        selfcal.TargetView(o.observation.name, o.raw_points, o.object_points, o.observation.T_B_E, radii)
        for o in views
        if o.raw_points is not None
    ]
    if len(tv) != len(views):
        return None
    # Real robots: when the chain adds error the images do not have, K comes from the images.
    # OpenCV's own lens model (k1, k2, p1, p2, k3, calibrateCamera's default): K from the images is
    # then calibrateCamera's, and its 1-σ, which decides whether the images fix K, is the one a user
    # checks. With k3 held at 0 (the station's model) fx on RWHE-Calib kuka_2 landed 3.1 σ from
    # calibrateCamera's (1056.17 vs 1056.45 ± 0.09 px).
    return selfcal.calibrate_eye_in_hand(
        tv,
        camera.K,
        np.asarray(camera.dist),
        (camera.width, camera.height),
        dist_model="k1k2p1p2k3",
        max_chain_variance_ratio=1.5,
    )


def _not_measured(refused: list[tuple[str, str]]) -> str:
    """ "; N views not measured: name (why); …" for a refusal that ends a calibration, or ""."""
    if not refused:
        return ""
    return f"; {len(refused)} views not measured: " + "; ".join(f"{n} ({r})" for n, r in refused)


def _with_views(exc: VisionError, refused: list[tuple[str, str]]) -> VisionError:
    """The same refusal (same type when it takes one message), naming the views not measured."""
    try:
        return type(exc)(f"{exc}{_not_measured(refused)}")
    except TypeError:
        return VisionError(f"{exc}{_not_measured(refused)}")


def _pixel_sigma(obs: list[ViewMeasurement]) -> float | None:
    """1-σ of one image coordinate (px) from the views' PnP residuals, dof-corrected: Σ n_i rms_i²
    over (2 Σ n_i − 6 N) (each view's pose takes 6 of its 2 n_i coordinates)."""
    rows = [(len(o.image_points), o.rms_px) for o in obs if o.rms_px is not None and o.image_points is not None]
    dof = sum(2 * n - 6 for n, _ in rows)
    if not rows or dof <= 0:
        return None
    return math.sqrt(sum(n * r * r for n, r in rows) / dof)


def _hand_eye_observations(
    ds: Dataset, obs: list[ViewMeasurement], camera: CameraModel | None, layout: MarkerLayout = DEFAULT_LAYOUT
) -> ImageObservations | PointObservations | TargetPoints:
    """What the hand–eye fits and the held-out prediction use as the images of the views."""
    if camera is not None and ds.target["kind"] == "trimule-marker" and all(o.image_points is not None for o in obs):
        return ImageObservations(np.array([o.image_points for o in obs]), camera, layout)
    elif camera is not None and all(o.image_points is not None and o.object_points is not None for o in obs):
        # Boards with images: the measured points themselves (ideal px), and the image noise from
        # the views' own PnP residuals, which lets the hand–eye fit estimate the robot's pose noise.
        return PointObservations(
            tuple(np.asarray(o.object_points, dtype=float) for o in obs),
            tuple(np.asarray(o.image_points, dtype=float) for o in obs),
            camera.K,
            _pixel_sigma(obs),
        )
    else:
        # The target's own points through each T_C_T stand in for the images (pose-only views,
        # or targets other than our marker): weighs each pose direction as the PnP did.
        spec = TargetSpec.from_json(ds.target, ds.scale)
        return TargetPoints(object_points(spec), None if camera is None else camera.K)


def _joint_prediction(ds: Dataset, views: list, joint: Any, camera: CameraModel) -> dict[str, Any] | None:
    """The leave-one-view-out prediction of the hand–eye candidates on the views re-measured with
    the self-calibrated camera (and marker scale): the per-view check of a joint calibration."""
    cam = camera_model(joint.K, np.asarray(joint.dist), camera.width, camera.height)
    layout = scaled_layout(DEFAULT_LAYOUT, float(joint.target_scale))
    obs, _ = measure_dataset_views(ds, cam, [v for v in views if v.name in set(joint.views_used)], layout)
    try:
        he_obs = _hand_eye_observations(ds, obs, cam, layout)
        res = calibrate_hand_eye([o.observation.T_B_E for o in obs], [o.T_C_T for o in obs], observations=he_obs)
    except VisionError as exc:
        return {"not_computed": str(exc)}
    pred = res.report([obs[i].observation.name for i in res.used]).get("prediction")
    if pred is not None:
        rot, tr = _deviation(np.asarray(joint.T_E_C), res.X)
        pred["joint_X_vs_chosen"] = {"deg": math.degrees(rot), "mm": tr * 1e3}
    return pred


def calibrate_dataset(ds: Dataset) -> dict[str, Any]:
    """The calibration document for a dataset (nothing written); see the module docstring.

    Raises:
        DatasetError: unusable dataset (no camera and too few target views, unknown target kind).
        vision.exceptions.VisionError: the hand–eye set is degenerate or inconsistent (says why).
    """
    has_images = any(v.image is not None for v in ds.views)
    if ds.camera is not None:
        camera = camera_model(ds.camera.K, ds.camera.dist, ds.camera.width, ds.camera.height)
        camera_source = "dataset"
    elif has_images:
        camera, camera_source = _intrinsics_from_views(ds), "calibrateCamera"
    else:
        camera, camera_source = None, "none"
    # The target must stay fixed for AX = XB: use the views of one datum (the most numerous).
    datum_of = [v.datum or 0 for v in ds.views]
    datum = max(set(datum_of), key=datum_of.count)
    views = [v for v, d in zip(ds.views, datum_of, strict=True) if d == datum]
    views = [v for v in views if v.role == "calibration"] or views  # a session's own captures mark them
    # A camera the dataset states is taken as known (DESIGN: "absent: calibrate it") unless it is
    # marked nominal (a datasheet's values, as `trimule render` writes); a nominal camera, or one
    # that cv2.calibrateCamera had to find, is refined jointly with X.
    if camera_source == "dataset" and ds.camera.nominal:
        camera_source = "dataset (nominal)"
    self_calibrate = camera is not None and has_images and camera_source != "dataset"
    if self_calibrate and ds.target["kind"] == "trimule-marker" and all(v.image is not None for v in views):
        # Our marker: the views the simulated station and the session calibrate on, calibrated the
        # same way (`calibrate_views`), so a session's saved captures give the session's X and K.
        run = calibrate_views(dataset_observations(ds, views, camera), station=0)
        joint = run.joint
        fitted = [o.name for o in run.observations if o.name in set(joint.views_used)]
        prediction = run.result.report([fitted[i] for i in run.result.used]).get("prediction")
        if prediction is not None:
            rot, tr = _deviation(np.asarray(joint.T_E_C), run.result.X)
            prediction["joint_X_vs_chosen"] = {"deg": math.degrees(rot), "mm": tr * 1e3}
        return _document(
            ds,
            X=run.X,
            camera=joint.camera,
            method="selfcal.calibrate_eye_in_hand",
            samples=list(zip(run.result.T_B_E, run.result.T_C_T, strict=True)),
            rms=float(joint.reprojection_rms_px),
            sigma={k: np.asarray(v).tolist() for k, v in joint.sigma.items()},
            used=[str(n) for n in joint.views_used],
            rejected=[(str(n), str(r)) for n, r in joint.views_rejected],
            report={"camera_source": camera_source, "datum": datum, "views": len(views), **run.result.report()},
            extra={
                "k_source": "joint fit with the robot chain",
                "prediction": prediction,
                "target_scale": float(joint.target_scale),
                "target_scale_estimated": bool(joint.scale_estimated),
                "notes": list(joint.notes),
            },
        )
    obs, refused = measure_dataset_views(ds, camera, views)
    try:
        joint = _joint(obs, camera, ds.target["kind"]) if self_calibrate else None
    except VisionError as exc:
        raise _with_views(exc, refused) from None
    intrinsics_note: dict[str, Any] = {}
    if joint is not None and joint.k_source != "joint":
        # The robot chain adds error the images do not have: K and dist from the images alone
        # (cv2.calibrateCamera on the same points), then X by hand–eye chosen by prediction.
        camera = joint.camera
        camera_source = f"calibrateCamera on the images ({camera_source} start): the robot chain adds error"
        intrinsics_note = {
            "K_sigma": {k: joint.sigma[k] for k in ("fx", "fy", "cx", "cy", "dist")},
            "image_sigma": joint.image_sigma,
            "notes": list(joint.notes),
            "per_view_rms_px_images": joint.per_view_rms_px,
        }
        obs, refused = measure_dataset_views(ds, camera, views)
        joint = None
    if joint is not None:
        return _document(
            ds,
            X=np.asarray(joint.T_E_C),
            camera=camera_model(joint.K, np.asarray(joint.dist), camera.width, camera.height),
            method="selfcal.calibrate_eye_in_hand",
            samples=[(o.observation.T_B_E, o.T_C_T) for o in obs],
            rms=float(joint.reprojection_rms_px),
            sigma={k: np.asarray(v).tolist() for k, v in joint.sigma.items()},
            used=[str(n) for n in joint.views_used],
            rejected=refused + [(str(n), str(r)) for n, r in joint.views_rejected],
            report={"camera_source": camera_source, "datum": datum, "image_sigma": joint.image_sigma},
            extra={
                "k_source": "joint fit with the robot chain",
                "prediction": _joint_prediction(ds, views, joint, camera),
                "target_scale": float(joint.target_scale),
                "target_scale_estimated": bool(joint.scale_estimated),
                "notes": list(joint.notes),
            },
        )
    if len(obs) < 4:
        raise VisionError(
            f"only {len(obs)} of {len(ds.views)} views could be measured (need 4){_not_measured(refused)}"
        )
    observations = _hand_eye_observations(ds, obs, camera)
    try:
        result = calibrate_hand_eye(
            [o.observation.T_B_E for o in obs], [o.T_C_T for o in obs], observations=observations
        )
    except VisionError as exc:  # a refusal that ends the calibration names the views it lacked
        raise _with_views(exc, refused) from None
    used = [obs[i] for i in result.used]
    rejected = refused + [(obs[i].observation.name, f"hand–eye outlier: {r}") for i, r in result.rejected]
    rms_views = [o.rms_px for o in used if o.rms_px is not None]
    sigma_rot, sigma_tr = result.leave_one_out.sigma()
    return _document(
        ds,
        X=result.X,
        camera=camera,
        method=result.method,
        samples=[(o.observation.T_B_E, o.T_C_T) for o in used],
        rms=float(np.sqrt(np.mean(np.square(rms_views)))) if rms_views else None,
        sigma={
            **intrinsics_note.get("K_sigma", {}),
            "T_E_C_rotation_deg": math.degrees(sigma_rot),
            "T_E_C_translation_mm": sigma_tr * 1e3,
            "method": "jackknife over the views (leave-one-out, or out groups for large sets)"
            + ("; K, dist: cv2.calibrateCamera's 1-σ" if intrinsics_note else ""),
        },
        used=[o.observation.name for o in used],
        rejected=rejected,
        report={
            "camera_source": camera_source,
            "datum": datum,
            "views_of_other_datums": [v.name for v in ds.views if v not in views],
            "dataset_projection": ds.projection,
            **result.report([o.observation.name for o in used]),
        },
        extra={
            "prediction": result.report([o.observation.name for o in used]).get("prediction"),
            **({"k_source": "cv2.calibrateCamera on the images", **intrinsics_note} if intrinsics_note else {}),
        },
    )


def _document(
    ds: Dataset,
    *,
    X: np.ndarray,
    camera: CameraModel | None,
    method: str,
    samples: list[tuple[np.ndarray, np.ndarray]],
    rms: float | None,
    sigma: dict[str, Any],
    used: list[str],
    rejected: list[tuple[str, str]],
    report: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    return {
        "format": FILE_FORMAT,
        "version": FILE_VERSION,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "frames": "X = T_E_C (camera in end-effector), poses in metres, T_a_b maps b to a",
        "source": f"trimule calibrate --dataset {ds.root}",
        "T_E_C": np.asarray(X).tolist(),
        "X": np.asarray(X).tolist(),
        "K": camera.K.tolist() if camera is not None else None,
        "dist": list(camera.dist) if camera is not None else None,
        "width": camera.width if camera is not None else None,
        "height": camera.height if camera is not None else None,
        "reprojection_rms_px": rms,
        "sigma": sigma,
        "views_used": used,
        "views_rejected": [{"view": n, "reason": r} for n, r in rejected],
        "method": method,
        "samples": [{"T_B_E": a.tolist(), "T_C_T": b.tolist()} for a, b in samples],
        "report": report,
        **(extra or {}),
    }


def _sigma_text(sigma: dict[str, Any]) -> str:
    """X's 1-σ as "0.007 mm / 0.0050°": the joint fit's per-axis σ (``X_mm``, ``X_deg``, as their
    norm) or the hand–eye jackknife's (``T_E_C_translation_mm``, ``T_E_C_rotation_deg``)."""
    if "X_mm" in sigma:
        return f"{float(np.linalg.norm(sigma['X_mm'])):.4f} mm / {float(np.linalg.norm(sigma['X_deg'])):.4f}°"
    return f"{sigma['T_E_C_translation_mm']:.3f} mm / {sigma['T_E_C_rotation_deg']:.4f}° (jackknife)"


def prediction_lines(pred: dict[str, Any] | None) -> list[str]:
    """The report's leave-one-out prediction as printed lines (px, mm, deg per view; outliers named)."""
    if not pred:
        return []
    d = pred["disagreement_with_consensus"]
    lines = [
        f"hand–eye chosen by {pred['method']} prediction: {pred['chosen']} (closed-form consensus {pred['consensus']}; "
        f"differs from it by {d['deg']:.3f}° / {d['mm']:.2f} mm, "
        f"its sigma {d['sigma_deg']:.3f}° / {d['sigma_mm']:.2f} mm)"
    ]
    for k, c in pred["candidates"].items():
        px = f"{c['predict_px_rms']:.3f} px, " if "predict_px_rms" in c else ""
        lines.append(
            f"  candidate {k}: held-out {px}{c['predict_mm_rms']:.2f} mm, "
            f"{c['predict_deg_rms']:.3f}° (score {c['score']:.3f})"
        )
    for p in pred["passed_over"]:
        lines.append(f"  passed over {p['candidate']}: {p['why']}")
    rn = pred.get("robot_noise", {})
    if rn.get("sigma_mm"):
        lines.append(f"  robot-pose noise estimated: {rn['sigma_mm']:.3f} mm / {rn['sigma_deg']:.4f}° (1-σ)")
    lines.append(
        "prediction per view (px, mm, deg): "
        + ", ".join(
            f"{v['view']} {'-' if v['px'] is None else format(v['px'], '.2f')}/{v['mm']:.2f}/{v['deg']:.3f}"
            for v in pred["views"]
        )
    )
    if pred["outliers"]:
        lines.append(f"outlier views by prediction: {', '.join(pred['outliers'])}")
    return lines


def run_calibrate_dataset(
    dataset: str, out: str, *, intrinsics_only: bool = False, allow_outside_images: bool = False
) -> dict[str, Any]:
    """`trimule calibrate --dataset DIR --out FILE [--intrinsics-only]`: calibrate, print a
    summary, write atomically. A dataset whose views carry no robot pose is calibrated for its
    intrinsics only, as ``--intrinsics-only`` asks."""
    target = Path(out)
    if target.is_dir():
        raise OSError(f"--out {out} is a directory; give the calibration file's path")
    if not target.parent.resolve().is_dir():
        raise OSError(f"--out {out}: folder {target.parent} does not exist")
    from app.dataset.values import opencv_errors_named

    ds = read_dataset(dataset, allow_outside_images=allow_outside_images)
    if intrinsics_only or not ds.has_robot_poses:
        with opencv_errors_named(f"--dataset {dataset}"):
            doc = calibrate_intrinsics(ds)
        K, sd = np.asarray(doc["K"]), doc["sigma"]
        print(
            f"calibrate {ds.root} (intrinsics only{'' if intrinsics_only else ': the views carry no robot pose'}): "
            f"{len(doc['views_used'])} of {len(ds.views)} views used, fx {K[0, 0]:.2f} ± {sd['fx']:.2f} px "
            f"({100 * sd['fx'] / K[0, 0]:.3f} %), fy {K[1, 1]:.2f} ± {sd['fy']:.2f}, "
            f"cx {K[0, 2]:.2f} ± {sd['cx']:.2f}, "
            f"cy {K[1, 2]:.2f} ± {sd['cy']:.2f} px, reprojection RMS {doc['reprojection_rms_px']:.3f} px"
        )
        for r in doc["views_rejected"]:
            print(f"  rejected {r['view']}: {r['reason']}")
        write_json_atomic(out, doc)
        print(f"wrote {out}")
        return doc
    with opencv_errors_named(f"--dataset {dataset}"):
        doc = calibrate_dataset(ds)
    X = np.asarray(doc["X"])
    print(
        f"calibrate {ds.root}: {len(doc['views_used'])} of {len(ds.views)} views used "
        f"(datum {doc['report'].get('datum', 0)}), method {doc['method']}, "
        f"X translation [{', '.join(f'{v * 1e3:.3f}' for v in X[:3, 3])}] mm, "
        f"sigma {_sigma_text(doc['sigma'])}"
        + (f", reprojection RMS {doc['reprojection_rms_px']:.3f} px" if doc["reprojection_rms_px"] is not None else "")
    )
    if ds.projection_note():
        print(f"  {ds.projection_note()}")
    for r in doc["views_rejected"]:
        print(f"  rejected {r['view']}: {r['reason']}")
    for line in prediction_lines(doc.get("prediction")):
        print(f"  {line}")
    write_json_atomic(out, doc)
    print(f"wrote {out}")
    return doc
