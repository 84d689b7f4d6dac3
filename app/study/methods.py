"""The methods compared by the Monte-Carlo study, on the same images of the same trials.

Each method turns the trial's calibration captures into its own calibration (`calibrate`) and
then, per case, the captures of the datums into a compensation matrix M (`compensate`). They see
exactly what a real cell offers: images, depth, the controller's ``T_B_E``, the camera's
*nominal* (datasheet) intrinsics, the nominal marker and workpiece models. A method that cannot
produce M raises `MethodFailure` (or a `VisionError`); the study counts that as a failure of that
method in that trial, and never lets another method's detector stand in.

* ``ours``: our detector (sub-pixel grey centroids); self-calibration of K, distortion, X and the
  marker's scale from the calibration views (`vision.selfcal`); PnP with eccentricity
  correction with the calibrated camera; both datums in one best fit.
* ``paper``: the paper's method as it describes it: pinhole + depth (eq. 3–7) with the nominal
  intrinsics, Tsai–Lenz hand–eye, M from three points of the datum (§4.3). Its circle centres
  come from our detector (the paper's V-Rep blob filter is not available; this only helps it).
* ``paper_calibrated_K``: the paper's method with the intrinsics a careful engineer calibrates
  first (the ChArUco calibration of ``opencv_tuned``) instead of the datasheet's.
* ``opencv_stock``: `cv2.findCirclesGrid` with a SimpleBlobDetector set up for the marker (dark
  5–15 px circles, tilted: the default detector misses most of them), `cv2.solvePnP` ITERATIVE
  with the nominal intrinsics, `cv2.calibrateHandEye` with its default (Tsai), the measuring view
  of each datum, both datums in one best fit.
* ``opencv_tuned``: what a careful engineer runs with OpenCV: intrinsics from ``cv2.calibrateCamera``
  (standard flags) on >= 20 views of a ChArUco board at the station (`app.station.board_views`),
  findCirclesGrid with the marker's blob detector and grey-weighted sub-pixel centroids,
  `solvePnP` + `solvePnPRefineLM`, views whose reprojection RMS is an outlier dropped, the MOST
  CONSISTENT of OpenCV's five hand–eye methods (the one whose implied marker pose ``T_B_E·X·T_C_T``
  scatters least over the calibration views: no truth needed), and per datum every view ours uses
  (the poses averaged), both datums in one best fit.

Frames as in DESIGN.md: ``X = T_E_C``, ``T_B_T = T_B_E @ X @ T_C_T``; metres and radians.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any, Protocol

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from app.pipeline.calibrate import calibrate_views
from app.pipeline.compensate import fit_compensation, fit_to_job, identified_station_path
from app.pipeline.datum import DatumMeasurement, Intrinsics, T_B_T_nominal, fuse_datum, measure_datum
from app.pipeline.job import station_job
from app.pipeline.robot_identification import DEFAULT_ROBOT_ACCURACY_MM, fit_identification, with_test_spots
from app.station import Capture
from app.station.board_views import BoardCapture
from app.station.identify import StationIdentificationViews
from app.station.spots import SpotRun
from robot.errors import UnreachableError
from robot.identification.estimate import IdentificationResult
from robot.identification.tool_tip import ToolTipRefused
from vision.camera import CameraModel
from vision.compensation import fit_rigid
from vision.detect import to_grey
from vision.exceptions import RefusedView, VisionError
from vision.marker import DEFAULT_LAYOUT, MarkerLayout
from vision.pose import measure_marker, pose_matrix


class MethodFailure(Exception):
    """A method could not produce its result; ``reason`` is a short key for the failure counts."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class CaseViews:
    """The captures of one case: per datum, the coarse view (aimed by the nominal model), then the
    views re-aimed at the measured datum; the first of those is the app's measuring view.

    ``identification``: the station's robot-identification views (taken before the datum views,
    planned and measured with ours' calibration: `app.station.identify.capture_identification_views`),
    or why they could not be taken, or None when the trial does not identify. ``robot_accuracy_mm``:
    the robot's stated accuracy, the identification's prior (`app.station.identify`).
    ``tool_length_error_m``: a tool presetter's reading of the tool length against the
    controller's (m), when the trial took one (the ``ours_tool_set`` method)."""

    station: int
    views: Mapping[int, tuple[Capture, ...]]
    identification: StationIdentificationViews | str | None = None
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM
    tool_length_error_m: float | None = None


@dataclass(frozen=True)
class CalibrationCaptures:
    """What a trial's calibration offers every method: the hand–eye views of the primary datum and
    the ChArUco views for an intrinsics calibration (the methods that use them: ``opencv_tuned``,
    ``paper_calibrated_K``)."""

    hand_eye: Sequence[Capture]
    board: Sequence[BoardCapture] = field(default_factory=tuple)

    @cached_property
    def board_intrinsics(self) -> tuple[CameraModel, float, int] | MethodFailure:
        """`charuco_intrinsics` of ``board``, once for every method that uses it (or its failure)."""
        try:
            return charuco_intrinsics(self.board)
        except MethodFailure as exc:
            return exc

    def charuco(self) -> tuple[CameraModel, float, int]:
        """The ChArUco intrinsics calibration (camera, RMS px, views used); raises its `MethodFailure`."""
        result = self.board_intrinsics
        if isinstance(result, MethodFailure):
            raise result
        return result


@dataclass(frozen=True)
class HandEye:
    """A method's calibration: X = T_E_C (4x4, m), the camera it measures with, the marker's scale."""

    X: np.ndarray
    camera: CameraModel
    target_scale: float = 1.0
    views_used: int = 0
    note: str = ""
    max_view_rms_px: float = float("inf")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.camera, self.target_scale)

    @property
    def layout(self) -> MarkerLayout:
        """The marker as this method believes it printed."""
        return self.intrinsics.layout(DEFAULT_LAYOUT)


class Method(Protocol):
    name: str

    def calibrate(self, captures: CalibrationCaptures) -> HandEye: ...

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray: ...


def _solve_hand_eye(T_B_E: Sequence[np.ndarray], T_C_T: Sequence[np.ndarray], method: int) -> np.ndarray:
    """`cv2.calibrateHandEye` on (robot pose, target-in-camera pose) pairs; X = T_E_C."""
    if len(T_B_E) < 3:
        raise MethodFailure("too_few_views", f"{len(T_B_E)} usable calibration views (hand–eye needs >= 3)")
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_B_E],
        [T[:3, 3:4] for T in T_B_E],
        [T[:3, :3] for T in T_C_T],
        [T[:3, 3:4] for T in T_C_T],
        method=method,
    )
    X = pose_matrix(np.asarray(R), np.asarray(t).reshape(3))
    if not np.all(np.isfinite(X)) or abs(np.linalg.det(X[:3, :3]) - 1.0) > 1e-6:
        raise MethodFailure("hand_eye", "calibrateHandEye returned no rotation")
    return X


def _main(case: CaseViews, datum: int) -> Capture:
    """The standard measuring view of a datum (the first re-aimed one)."""
    return case.views[datum][1]


# ---------------------------------------------------------------------------------------------- ours


class Ours:
    """Our pipeline with the nominal robot (see the module docstring): ``ours_without_identification``."""

    name = "ours_without_identification"
    fuse = True
    calibration_key = "ours"

    def calibrate(self, calibration: CalibrationCaptures) -> HandEye:
        # The product's one solver (`app.pipeline.calibrate.calibrate_views`), as the session runs it.
        captures = [replace(cap, name=f"view{k}") for k, cap in enumerate(calibration.hand_eye)]
        run = calibrate_views(captures)
        joint = run.joint
        return HandEye(run.X, joint.camera, joint.target_scale, len(joint.views_used))

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray:
        measurements = []
        for datum, captures in case.views.items():
            ms = [self._measure(calibration, case.station, datum, captures[1])]  # the measuring view
            for cap in captures[2:] if self.fuse else ():
                try:
                    ms.append(self._measure(calibration, case.station, datum, cap))
                except RefusedView:  # as in the app: a refused extra view is skipped
                    continue
            measurements.append(fuse_datum(ms, calibration.X, calibration.camera, calibration.intrinsics))
        return fit_compensation(measurements, calibration.layout).M

    @staticmethod
    def _measure(calibration: HandEye, station: int, datum: int, cap: Capture) -> DatumMeasurement:
        return measure_datum(
            cap,
            calibration.X,
            station=station,
            datum=datum,
            T_B_T_expected=T_B_T_nominal(station, datum),
            intrinsics=calibration.intrinsics,
        )


class OursSingleView(Ours):
    """Ablation: ours measuring each datum from its measuring view only (no fusion)."""

    name = "ours_single_view"
    fuse = False


class OursIdentified(Ours):
    """Ours with the robot identified at the station by its own camera (`app.station.identify`):
    the identifiable geometric parameters, X, K and both datum poses estimated together from the
    station's identification views (`fit_identification`, started from ours' calibration); M
    from the identified datum poses (`fit_to_job`); the compensated path through the identified
    model (`through_identified_robot`). Returns the commanded (K, 4, 4) path, not an M.

    Without it (``ours_without_identification``) is `Ours` on the same trial: the same
    calibration and datum views, the nominal robot."""

    name = "ours"
    identifies = True
    sets_tool = False

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray:
        ident = case.identification
        if ident is None:
            raise MethodFailure("identification", "the trial took no identification views")
        if isinstance(ident, str):
            raise MethodFailure("identification", ident)
        result = fit_identification(
            ident.views,
            ident.identifiable,
            calibration.X,
            ident.datums_B,
            calibration.camera,
            robot_accuracy_mm=case.robot_accuracy_mm,
            tool_length_error_m=self._tool_length(case),
        )
        result = self._refined(result, ident, calibration)
        _, commanded = identified_station_path(case.station, result.T_B_T, result.delta, calibration.layout.points_3d)
        return commanded

    def _tool_length(self, case: CaseViews) -> float | None:
        return None

    def _refined(
        self, result: IdentificationResult, ident: StationIdentificationViews, calibration: HandEye
    ) -> IdentificationResult:
        """The identification as the method uses it (the camera's fit as it is, here)."""
        return result


class OursToolSet(OursIdentified):
    """`OursIdentified` with the tool length set by a tool presetter (`SimStation.tool_presetter`,
    5 µm 1-σ), as a cell sets it: the one geometric error after the last joint that the camera
    cannot see (X absorbs it) is held at the presetter's reading. The A axis' zero, the other one,
    stays unknown."""

    name = "ours_tool_set"
    sets_tool = True

    def _tool_length(self, case: CaseViews) -> float | None:
        if case.tool_length_error_m is None:
            raise MethodFailure("identification", "the trial took no tool presetter reading")
        return case.tool_length_error_m


class OursTestSpot(OursIdentified):
    """`OursIdentified` with the tool tip set by test spots (`app.station.spots`): after the tour the
    cell pecks two spots into the plate's margin, and the camera reads where the tool tip went;
    the tool's length and the A axis' zero, which X absorbs, are fitted to them
    (`with_test_spots`, X moved with them)."""

    name = "ours_test_spot"
    drills_spots = True

    def _refined(
        self, result: IdentificationResult, ident: StationIdentificationViews, calibration: HandEye
    ) -> IdentificationResult:
        if not isinstance(ident.spots, SpotRun):
            raise MethodFailure("test spots", ident.spots or "the trial drilled no test spots")
        try:
            refined, _ = with_test_spots(
                result, ident.spots.looks, ident.spots.drilled, calibration.camera, calibration.layout
            )
        except (ToolTipRefused, VisionError, UnreachableError) as exc:
            raise MethodFailure("test spots", str(exc)) from None
        return refined


# --------------------------------------------------------------------------------------------- paper

PAPER_POINTS = (0, 1, 3)
"""Which of the layout's grid corners (`MarkerLayout.corner_ids`: TL, TR, BR, BL) give the paper's
three points for M: the anchor and its two neighbouring corners, the widest non-collinear triple."""


class PaperMethod:
    """The paper's method (see the module docstring); it measures the primary datum only, as the paper does."""

    name = "paper"

    @staticmethod
    def _depth_pose(cap: Capture, layout: MarkerLayout):
        return measure_marker(cap.rgb, cap.camera, depth=cap.depth, method="depth", layout=layout).pose

    def _camera(self, calibration: CalibrationCaptures) -> CameraModel:
        return calibration.hand_eye[0].camera  # the datasheet's, as published

    def calibrate(self, calibration: CalibrationCaptures) -> HandEye:
        camera = self._camera(calibration)
        T_B_E, T_C_T = [], []
        for cap in calibration.hand_eye:
            try:
                pose = self._depth_pose(_with_camera(cap, camera), DEFAULT_LAYOUT)
            except RefusedView:
                continue
            T_B_E.append(cap.T_B_E)
            T_C_T.append(pose.T_C_T)
        X = _solve_hand_eye(T_B_E, T_C_T, cv2.CALIB_HAND_EYE_TSAI)
        return HandEye(X, camera, 1.0, len(T_B_E))

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray:
        layout = calibration.layout
        cap = _with_camera(_main(case, 0), calibration.camera)
        pose = self._depth_pose(cap, layout)
        ids = [layout.corner_ids[k] for k in PAPER_POINTS]
        assert pose.points_C is not None  # the depth method always returns its 3D points
        P_C = np.column_stack([pose.points_C[ids], np.ones(len(ids))])
        measured_B = (np.asarray(cap.T_B_E) @ calibration.X @ P_C.T).T[:, :3]  # eq. 6
        P_T = np.column_stack([layout.points_3d[ids], np.ones(len(ids))])
        theory_B = (T_B_T_nominal(case.station, 0) @ P_T.T).T[:, :3]
        return fit_rigid(theory_B, measured_B).M


class PaperCalibratedK(PaperMethod):
    """The paper's method with the ChArUco-calibrated intrinsics (`charuco_intrinsics`)."""

    name = "paper_calibrated_K"
    needs_board = True

    def _camera(self, calibration: CalibrationCaptures) -> CameraModel:
        return calibration.charuco()[0]


def _with_camera(cap: Capture, camera: CameraModel) -> Capture:
    """The capture as measured with ``camera`` (the image is the same; only the model differs)."""
    from dataclasses import replace

    return cap if cap.camera is camera else replace(cap, camera=camera)


# -------------------------------------------------------------------------------------------- OpenCV

MIN_BOARD_VIEWS = 20
"""The fewest ChArUco views an intrinsics calibration accepts (fewer: the method fails the trial)."""


def charuco_intrinsics(views: Sequence[BoardCapture]) -> tuple[CameraModel, float, int]:
    """``cv2.calibrateCamera`` with its standard flags (k1, k2, p1, p2, k3 free) on the ChArUco views.

    Corners come from ``cv2.aruco.CharucoDetector.detectBoard`` (sub-pixel, OpenCV's own); views
    with fewer than 6 corners are skipped. Returns (camera, RMS reprojection px, views used).
    Raises `MethodFailure` with fewer than `MIN_BOARD_VIEWS` usable views.
    """
    if not views:
        raise MethodFailure("no_board_views", "the intrinsics calibration got no ChArUco views")
    board = views[0].board.charuco_board()
    detector = cv2.aruco.CharucoDetector(board)
    obj, img = [], []
    for v in views:
        corners, ids, _, _ = detector.detectBoard(to_grey(v.rgb))
        if ids is None or len(ids) < 6:
            continue
        o, i = board.matchImagePoints(corners, ids)
        if o is None or len(o) < 6:
            continue
        obj.append(o.astype(np.float32))
        img.append(i.astype(np.float32))
    if len(obj) < MIN_BOARD_VIEWS:
        raise MethodFailure("too_few_board_views", f"{len(obj)} usable ChArUco views (need >= {MIN_BOARD_VIEWS})")
    nominal = views[0].camera
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, (nominal.width, nominal.height), None, None)
    if not np.isfinite(rms):
        raise MethodFailure("calibrate_camera", "calibrateCamera did not converge")
    d = tuple(float(v) for v in np.asarray(dist).ravel()[:5])
    return CameraModel(nominal.width, nominal.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], d), float(rms), len(obj)


def _tuned_blob_detector() -> cv2.SimpleBlobDetector:
    """Parameters an engineer sets for dark 5–15 px-radius circles seen at up to ~40° tilt."""
    p = cv2.SimpleBlobDetector_Params()
    p.minThreshold, p.maxThreshold, p.thresholdStep = 20.0, 230.0, 10.0
    p.minArea, p.maxArea = 15.0, 20000.0
    p.filterByCircularity = False
    p.filterByInertia, p.minInertiaRatio = True, 0.3  # ellipses of tilted circles
    p.filterByConvexity, p.minConvexity = True, 0.85
    p.minDistBetweenBlobs = 5.0
    return cv2.SimpleBlobDetector_create(p)


def grid_points(grey: np.ndarray, layout: MarkerLayout, detector: cv2.SimpleBlobDetector) -> np.ndarray:
    """Circle centres ordered by layout id from `cv2.findCirclesGrid` (symmetric grid), (N, 2) px.

    findCirclesGrid orders a symmetric grid only up to its 180° twin (and a mirror); the marker
    says which: id 0 is the large anchor circle, and the camera sees the printed face, so TL → TR
    × TL → BL keeps the printed handedness. Raises `MethodFailure` when the grid or the anchor is
    not found.
    """
    cols, rows = layout.cols, layout.rows
    found, centres = cv2.findCirclesGrid(grey, (cols, rows), flags=cv2.CALIB_CB_SYMMETRIC_GRID, blobDetector=detector)
    if not found or centres is None:
        raise MethodFailure("grid_not_found", "findCirclesGrid found no 5x4 grid")
    grid = centres.reshape(rows, cols, 2).astype(float)
    # Perspective makes near circles look larger than far ones, so each corner is compared with
    # its two grid neighbours (at about its own distance): the anchor has 2.25x their area. The
    # window, 70 % of the shorter (foreshortened) spacing, holds the anchor (radius 0.36 pitch).
    r = 0.7 * min(_spacing(grid, 1), _spacing(grid, 0))
    for g in (grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]):
        ratio = _dark_area(grey, g[0, 0], r) / max(_dark_area(grey, g[0, 1], r), _dark_area(grey, g[1, 0], r), 1)
        a, b = g[0, 1] - g[0, 0], g[1, 0] - g[0, 0]
        if ratio > 1.5 and a[0] * b[1] - a[1] * b[0] > 0:
            return g.reshape(-1, 2)
    raise MethodFailure("anchor_not_found", "no grid corner is the large anchor circle")


def _spacing(grid: np.ndarray, axis: int) -> float:
    """Median distance between neighbours of a (rows, cols, 2) grid along ``axis``, px."""
    return float(np.median(np.linalg.norm(np.diff(grid, axis=axis), axis=2)))


def _dark_area(grey: np.ndarray, p: np.ndarray, r: float) -> int:
    """Area (px) of the dark disc at ``p``: its connected component below the local mid-grey.

    The anchor's disc has 2.25x the area of the others; ``r`` is a window radius that holds the
    disc (its neighbours may enter the window; they are other components).
    """
    h, w = grey.shape
    u, v = int(round(p[0])), int(round(p[1]))
    rr = int(np.ceil(r))
    u0, u1, v0, v1 = max(0, u - rr), min(w, u + rr + 1), max(0, v - rr), min(h, v + rr + 1)
    patch = grey[v0:v1, u0:u1]
    mid = 0.5 * (float(patch.max()) + float(patch.min()))
    n, labels = cv2.connectedComponents((patch < mid).astype(np.uint8), connectivity=8)
    label = labels[v - v0, u - u0]
    return int(np.count_nonzero(labels == label)) if label > 0 else 0


def grey_centroids(grey: np.ndarray, points: np.ndarray, layout: MarkerLayout, spacing_px: float) -> np.ndarray:
    """Sub-pixel centres: grey-weighted centroid of the dark disc in a window around each point.

    The window's radius is 40 % of the local grid spacing (the circles' 6/25 of the pitch plus
    margin; the anchor 9/25); darkness weights ``clip((white - I) / (white - black), 0, 1)``
    from the window's own 95th and 5th percentiles.
    """
    g = grey.astype(np.float32)
    h, w = g.shape
    out = np.empty_like(points)
    for i, (u, v) in enumerate(points):
        r = 0.4 * spacing_px * (layout.radii[i] / layout.radii[1]) ** 0.5
        u0, u1 = int(max(0, np.floor(u - r))), int(min(w - 1, np.ceil(u + r)))
        v0, v1 = int(max(0, np.floor(v - r))), int(min(h - 1, np.ceil(v + r)))
        patch = g[v0 : v1 + 1, u0 : u1 + 1]
        yy, xx = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
        inside = (xx - u) ** 2 + (yy - v) ** 2 <= r * r
        white, black = np.percentile(patch[inside], 95), np.percentile(patch[inside], 5)
        if white - black < 10:
            raise MethodFailure("low_contrast", f"circle {i}: contrast {white - black:.0f} grey levels")
        wgt = np.clip((white - patch) / (white - black), 0.0, 1.0) * inside
        out[i] = (float((wgt * xx).sum() / wgt.sum()), float((wgt * yy).sum() / wgt.sum()))
    return out


def _pnp(points: np.ndarray, layout: MarkerLayout, camera: CameraModel, refine: bool) -> np.ndarray:
    ok, r, t = cv2.solvePnP(layout.points_3d, points, camera.K, camera.dist_array, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or not np.all(np.isfinite(r)):
        raise MethodFailure("pnp", "solvePnP failed")
    if refine:
        r, t = cv2.solvePnPRefineLM(layout.points_3d, points, camera.K, camera.dist_array, r, t)
    return pose_matrix(cv2.Rodrigues(r)[0], t.reshape(3))


def _datum_poses(case: CaseViews, X: np.ndarray, pose_of) -> np.ndarray:
    poses = []
    for datum in case.views:
        cap = _main(case, datum)
        poses.append((datum, np.asarray(cap.T_B_E) @ X @ pose_of(cap)))
    return fit_to_job(station_job(case.station), poses, DEFAULT_LAYOUT.points_3d).M


class OpenCVStock:
    """Stock OpenCV with its defaults (see the module docstring)."""

    name = "opencv_stock"

    def _points(self, cap: Capture) -> np.ndarray:
        return grid_points(to_grey(cap.rgb), DEFAULT_LAYOUT, _tuned_blob_detector())

    def calibrate(self, calibration: CalibrationCaptures) -> HandEye:
        captures = calibration.hand_eye
        camera = captures[0].camera
        T_B_E, T_C_T = [], []
        for cap in captures:
            try:
                T_C_T.append(_pnp(self._points(cap), DEFAULT_LAYOUT, camera, refine=False))
            except MethodFailure:
                continue
            T_B_E.append(cap.T_B_E)
        return HandEye(_solve_hand_eye(T_B_E, T_C_T, cv2.CALIB_HAND_EYE_TSAI), camera, 1.0, len(T_B_E))

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray:
        return _datum_poses(
            case, calibration.X, lambda cap: _pnp(self._points(cap), DEFAULT_LAYOUT, calibration.camera, refine=False)
        )


class OpenCVTuned:
    """Tuned OpenCV (see the module docstring)."""

    name = "opencv_tuned"
    needs_board = True

    def _points(self, cap: Capture) -> np.ndarray:
        grey = to_grey(cap.rgb)
        pts = grid_points(grey, DEFAULT_LAYOUT, _tuned_blob_detector())
        g = pts.reshape(DEFAULT_LAYOUT.rows, DEFAULT_LAYOUT.cols, 2)
        return grey_centroids(grey, pts, DEFAULT_LAYOUT, min(_spacing(g, 0), _spacing(g, 1)))

    def _pose(self, cap: Capture, camera: CameraModel) -> tuple[np.ndarray, float]:
        """``(T_C_T, reprojection RMS px)`` of one view: solvePnP + solvePnPRefineLM."""
        points = self._points(cap)
        T = _pnp(points, DEFAULT_LAYOUT, camera, refine=True)
        proj, _ = cv2.projectPoints(
            DEFAULT_LAYOUT.points_3d, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], camera.K, camera.dist_array
        )
        return T, float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - points) ** 2, axis=1))))

    def calibrate(self, calibration: CalibrationCaptures) -> HandEye:
        camera, rms, n_board = calibration.charuco()
        T_B_E, T_C_T, view_rms = [], [], []
        for cap in calibration.hand_eye:
            try:
                T, r = self._pose(cap, camera)
            except MethodFailure:
                continue
            T_B_E.append(cap.T_B_E)
            T_C_T.append(T)
            view_rms.append(r)
        # The usual outlier pass: a view that fits far worse than the rest (a partly hidden circle
        # the grid finder still took, a reflection) is dropped before the hand–eye solve.
        limit = max(OUTLIER_FACTOR * float(np.median(view_rms)), OUTLIER_FLOOR_PX) if view_rms else 0.0
        keep = [k for k, r in enumerate(view_rms) if r <= limit]
        T_B_E, T_C_T = [T_B_E[k] for k in keep], [T_C_T[k] for k in keep]
        best: tuple[float, np.ndarray, str] | None = None
        for name, flag in HAND_EYE_METHODS.items():
            try:
                X = _solve_hand_eye(T_B_E, T_C_T, flag)
            except (MethodFailure, cv2.error):
                continue
            spread = _target_scatter(T_B_E, X, T_C_T)
            if best is None or spread < best[0]:
                best = (spread, X, name)
        if best is None:
            raise MethodFailure("hand_eye", "no OpenCV hand–eye method returned a rotation")
        note = (
            f"ChArUco {n_board} views, rms {rms:.3f} px; {len(view_rms) - len(keep)} outlier views; "
            f"hand-eye {best[2]} (scatter {best[0] * 1e3:.3f} mm)"
        )
        return HandEye(best[1], camera, 1.0, len(T_B_E), note, max_view_rms_px=limit)

    def compensate(self, calibration: HandEye, case: CaseViews) -> np.ndarray:
        poses = []
        for datum, captures in case.views.items():
            T_B_T = []
            for cap in captures[1:]:  # the measuring view and the extra views, as ours
                try:
                    T_C_T, r = self._pose(cap, calibration.camera)
                except MethodFailure:
                    continue  # counted below: a datum with no usable view fails the case
                if r <= calibration.max_view_rms_px:  # the calibration's outlier limit
                    T_B_T.append(np.asarray(cap.T_B_E) @ calibration.X @ T_C_T)
            if not T_B_T:
                raise MethodFailure("no_usable_view", f"datum {datum}: every view failed or was an outlier")
            poses.append((datum, average_pose(T_B_T)))
        return fit_to_job(station_job(case.station), poses, DEFAULT_LAYOUT.points_3d).M


OUTLIER_FACTOR, OUTLIER_FLOOR_PX = 3.0, 0.1
"""A marker view is an outlier when its PnP reprojection RMS exceeds max(3 × the calibration views'
median, 0.1 px) (good views fit to about 0.02 px here)."""


HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
"""OpenCV's hand–eye solvers; the tuned baseline keeps the most consistent one per trial."""


def _target_scatter(T_B_E: Sequence[np.ndarray], X: np.ndarray, T_C_T: Sequence[np.ndarray]) -> float:
    """RMS distance (m) of the marker's corners, as each view places them in B through X, from their
    mean: zero for a perfect X (the marker does not move); what an engineer can check without truth."""
    corners = np.column_stack([DEFAULT_LAYOUT.points_3d[list(DEFAULT_LAYOUT.corner_ids)], np.ones(4)])
    placed = np.array(
        [(np.asarray(A) @ X @ np.asarray(B) @ corners.T).T[:, :3] for A, B in zip(T_B_E, T_C_T, strict=True)]
    )
    return float(np.sqrt(np.mean(np.sum((placed - placed.mean(axis=0)) ** 2, axis=2))))


def average_pose(poses: Sequence[np.ndarray]) -> np.ndarray:
    """The mean of rigid poses (4x4): mean translation, chordal mean rotation (`Rotation.mean`)."""
    P = np.asarray(poses, dtype=float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_matrix(P[:, :3, :3]).mean().as_matrix()
    T[:3, 3] = P[:, :3, 3].mean(axis=0)
    return T


METHODS: dict[str, Any] = {
    m.name: m
    for m in (
        OursIdentified(),
        Ours(),
        OursToolSet(),
        OursTestSpot(),
        PaperMethod(),
        PaperCalibratedK(),
        OpenCVStock(),
        OpenCVTuned(),
        OursSingleView(),
    )
}
"""The computed methods by JSON key, in the order of the tables."""

METHOD_LABELS = {
    "ours": "ours (robot identified)",
    "ours_without_identification": "ours without identification",
    "ours_tool_set": "ours, tool length preset",
    "ours_test_spot": "ours, tool tip by test spots",
    "paper": "paper's method (b)",
    "paper_calibrated_K": "paper's method + calib. K",
    "opencv_stock": "stock OpenCV (c)",
    "opencv_tuned": "tuned OpenCV (d)",
    "ours_single_view": "ours, one view a datum",
}
