"""One dataset view → the target's pose in the camera (T_C_T) with its reprojection RMS.

The target kinds of the dataset (`app.dataset`): ``trimule-marker`` is measured by our detector
and PnP (`vision.pose.measure_marker`, eccentricity-corrected centres); the OpenCV boards
(``acircles``, ``circles``, ``chessboard``, ``charuco``) by `vision.targets`. A view whose
target cannot be measured is refused with its reason, never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.dataset import Dataset, DatasetError, DatasetView
from vision import targets
from vision.camera import CameraModel
from vision.exceptions import VisionError
from vision.marker import DEFAULT_LAYOUT, MarkerLayout
from vision.pose import measure_marker


@dataclass(frozen=True)
class Observation:
    """A measured view.

    Attributes:
        view: the dataset view.
        T_C_T: target pose in the camera (4x4, metres).
        rms_px: reprojection RMS of the target points (None for a pose given by the file).
        image_points: (n, 2) detected points in ideal (undistorted) pixels, as the ideal-pinhole
            model of `vision.pose.fuse_views` sees them (`vision.targets.TargetPose.ideal_px`), or None.
        object_points: (n, 3) the same points in the target frame T (metres, nominal), or None.
        raw_points: (n, 2) the same points as imaged (distorted pixels), or None.
        radii: (n,) circle radius of each point in T (metres; the one the pose used), 0 for
            corners, or None.
    """

    view: DatasetView
    T_C_T: np.ndarray
    rms_px: float | None
    image_points: np.ndarray | None = None
    object_points: np.ndarray | None = None
    raw_points: np.ndarray | None = None
    radii: np.ndarray | None = None


def camera_model(K: np.ndarray, dist: np.ndarray, width: int, height: int) -> CameraModel:
    """A `CameraModel` from a dataset's or a calibration's K, dist and image size."""
    return CameraModel(
        int(width),
        int(height),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        tuple(map(float, dist[:5])),
    )  # type: ignore[arg-type]


def observe(
    ds: Dataset, view: DatasetView, camera: CameraModel | None, layout: MarkerLayout = DEFAULT_LAYOUT
) -> Observation:
    """Measure one view (a given T_C_T is used as is when the view has no image); ``layout``: our
    marker as printed (a calibration's ``target_scale``), for ``trimule-marker`` targets.

    Raises:
        DatasetError: the target kind needs a detector this build lacks, or no camera is known.
        vision.exceptions.VisionError: the view's target cannot be measured (reason in the message).
    """
    if view.image is None or (camera is None and view.T_C_T is not None):
        if view.T_C_T is None:
            raise DatasetError(f"views[{view.index}]: no image and no T_C_T")
        return Observation(view, view.T_C_T, None)
    if camera is None:
        raise DatasetError("camera: missing; give the intrinsics in dataset.json or a --calibration file with K")
    kind = ds.target["kind"]
    rgb = ds.image(view)
    if (rgb.shape[1], rgb.shape[0]) != (camera.width, camera.height):
        raise DatasetError(
            f"{view.image}: image is {rgb.shape[1]} x {rgb.shape[0]} px, the camera {camera.width} x {camera.height}"
        )
    if kind == "trimule-marker":
        m = measure_marker(rgb, camera, layout=layout)
        d = m.detection
        return Observation(
            view,
            m.pose.T_C_T,
            float(m.pose.rms_px),
            d.centres_ideal_px,
            np.asarray(layout.points_3d),
            d.centres_px,
            np.asarray(layout.radii),
        )
    return _observe_board(ds, view, rgb, camera)


def _observe_board(ds: Dataset, view: DatasetView, rgb: np.ndarray, camera: CameraModel) -> Observation:
    """OpenCV boards through `vision.targets` (raises `RefusedView` with the reason)."""
    spec = targets.TargetSpec.from_json(ds.target, ds.scale)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    det = targets.detect_target(gray, spec)
    est = targets.estimate_target_pose(det, spec, camera.K, np.asarray(camera.dist))
    obj = targets.object_points(spec)[np.asarray(det.point_ids)]
    raw = np.asarray(det.image_points, dtype=float).reshape(-1, 2)
    return Observation(
        view, np.asarray(est.T_C_T), float(est.reprojection_rms_px), est.ideal_px, obj, raw, est.points.radii
    )


def observe_all(
    ds: Dataset,
    camera: CameraModel | None,
    views: list[DatasetView] | None = None,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> tuple[list[Observation], list[tuple[str, str]]]:
    """Measure every view (`observe`); refused views come back as (name, reason) instead of
    sinking the set."""
    done, refused = [], []
    for v in ds.views if views is None else views:
        try:
            done.append(observe(ds, v, camera, layout))
        except VisionError as exc:
            refused.append((v.name, str(exc)))
    return done, refused
