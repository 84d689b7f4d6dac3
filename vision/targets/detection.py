"""`detect_target`: one grey image and a `TargetSpec` → measured image points with their ids.

* ``trimule-marker``: `vision.detect.detect_marker` (unchanged; this is only an adapter).
* ``acircles``, ``circles``: `vision.targets.circles` (local thresholds, grey centroids).
* ``chessboard``: the sector-based ``cv2.findChessboardCornersSB`` and, when it fails (or has not
  answered within `SB_BUDGET_S`), the classic ``cv2.findChessboardCorners``; both refined by
  ``cv2.cornerSubPix``, in the board's own order.
* ``charuco``: ``cv2.aruco.CharucoDetector``; a partly visible board is measured with the corners
  it shows (ids say which), as long as at least `MIN_CHARUCO_CORNERS` are found and they do not
  lie on one line (what ``cv2.solvePnP`` and OpenCV's ChArUco pose estimate accept).

Image points are as imaged (distorted pixels, integer coordinates at pixel centres). Views that
cannot be measured raise `RefusedView` (a `vision.exceptions.DetectionError`) with a reason.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass

import cv2
import numpy as np

from vision.camera import CameraModel
from vision.detect import detect_marker, to_grey
from vision.exceptions import RefusedView
from vision.targets.circles import detect_circle_grid
from vision.targets.spec import TargetSpec, object_points

# OpenCV's ChArUco pose (``estimatePoseCharucoBoard``) takes 4 corners not on one line; a public
# eye-to-hand set (robot_cal_tools test_set_charuco, view 2) has a board 4 corners of which show,
# fitted by solvePnP at 0.41 px like its other views: refusing it lost a view OpenCV measures.
MIN_CHARUCO_CORNERS = 4


@dataclass(frozen=True)
class TargetDetection:
    """Measured points of one image.

    Attributes:
        kind: the target kind.
        image_points: (n, 2) px, as imaged (distorted).
        point_ids: (n,) int, rows of `object_points(spec)`.
        image_size: (width, height) px.
        ellipses: (n, 5) edge ellipses (u, v, a, b px, angle rad) for circle kinds, else None.
    """

    kind: str
    image_points: np.ndarray
    point_ids: np.ndarray
    image_size: tuple[int, int]
    ellipses: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.point_ids)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def detect_target(image: np.ndarray, spec: TargetSpec) -> TargetDetection:
    """Find and measure ``spec``'s points in a uint8 grey or RGB image (raises `RefusedView`)."""
    grey = to_grey(image)
    h, w = grey.shape
    size = (w, h)
    if spec.kind == "trimule-marker":
        # The marker detector checks the image size against a camera and undistorts with it; the
        # points it returns as imaged do not depend on the intrinsics, so any ideal camera of the
        # image's size serves here (undistortion happens in `estimate_target_pose`).
        cam = CameraModel(w, h, float(w), float(w), (w - 1) / 2, (h - 1) / 2)
        det = detect_marker(grey, cam, spec.layout)
        n = len(det.centres_px)
        return TargetDetection(spec.kind, _frozen(det.centres_px), _frozen(np.arange(n)), size, _frozen(det.ellipses))
    if spec.kind in ("acircles", "circles"):
        centres, ell = detect_circle_grid(grey, spec)
        return TargetDetection(spec.kind, _frozen(centres), _frozen(np.arange(len(centres))), size, _frozen(ell))
    if spec.kind == "chessboard":
        pts = _detect_chessboard(grey, spec.cols, spec.rows)
        return TargetDetection(spec.kind, _frozen(pts), _frozen(np.arange(len(pts))), size)
    return _detect_charuco(grey, spec, size)


SB_MAX_SIDE = 800
"""The sector-based detector runs on the image scaled down to this longer side (px); the corners
are then refined on the full image (`_refine_corners`)."""

SB_BUDGET_S = 0.5
"""Wall time (s) the sector-based detector is given before the classic detector is run beside it."""


class _SectorWorker:
    """The one thread ``findChessboardCornersSB`` runs on; ``start`` returns None while an earlier
    call that ran over its budget is still running there (so at most one SB call ever runs behind
    the caller's back: a batch of slow-failing photos cannot pile them up on a 2-core machine)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future | None = None

    def start(self, small: np.ndarray, size: tuple[int, int]) -> Future | None:
        with self._lock:
            if self._pending is not None and not self._pending.done():
                return None
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="chessboard-sb")
            flags = cv2.CALIB_CB_NORMALIZE_IMAGE  # EXHAUSTIVE trebles the cost of a failure, found no more
            self._pending = self._pool.submit(cv2.findChessboardCornersSB, small, size, flags=flags)
            return self._pending

    def wait_idle(self) -> None:
        """Block until no SB call runs behind the caller (a benchmark times each image alone)."""
        with self._lock:
            pending = self._pending
        if pending is not None:
            pending.result()


_SECTOR = _SectorWorker()


def wait_for_background_detection() -> None:
    """Block until no sector-based chessboard search that ran over `SB_BUDGET_S` is still running
    (a benchmark times each image alone; a caller about to exit need not)."""
    _SECTOR.wait_idle()


def _detect_chessboard(grey: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """(cols · rows, 2) inner corners as imaged, refined by ``cornerSubPix`` on the full image, in
    the board's own order (raises `RefusedView` when no detector finds the board).

    The sector-based ``findChessboardCornersSB`` first (on a copy scaled to `SB_MAX_SIDE`), then,
    on its failure, the classic ``findChessboardCorners``; both refined by ``cornerSubPix``.

    SB's cost is unbounded where it fails: measured on public real sets, one CPU, scaled to
    800 px (320–800 px alike), failures took up to 1.1 s (RWHE-Calib kuka_1, a 28 x 17 board with
    demosaicing zipper edges: SB finds 24 of 30), 2.8 s (kuka_2 at 320–360 px) and 1.1 s (a
    1280 x 960 11 x 8 board), while the classic detector found every one of those photos in
    0.1–0.3 s. So SB (which OpenCV lets nobody interrupt; cv2 releases the GIL) runs on a worker
    thread: when it has not answered within `SB_BUDGET_S`, the classic detector runs meanwhile on
    the caller's thread and its board is taken if found; only when the classic detector fails too
    is SB waited for. Either start converges under ``cornerSubPix`` to the same corners (measured
    on kuka_2 and the 11 x 8 set: 0.0001–0.002 px apart, one photo 0.12 px), so which detector
    answered first does not change the measurement beyond that.
    """
    h, w = grey.shape
    scale = min(1.0, SB_MAX_SIDE / max(h, w))
    small = grey if scale == 1.0 else cv2.resize(grey, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)

    def sb_corners(found: bool, corners: np.ndarray | None) -> np.ndarray | None:
        if not found or corners is None:
            return None
        # pixel centres: x_full + 0.5 = (x_small + 0.5) / scale under INTER_AREA
        c = (corners.reshape(-1, 2).astype(float) + 0.5) / scale - 0.5
        return _canonical_order(grey, _refine_corners(grey, c, cols), cols, rows)

    job = _SECTOR.start(small, (cols, rows))
    if job is not None:
        try:
            found = sb_corners(*job.result(timeout=SB_BUDGET_S))
        except FutureTimeout:
            found = None
        else:
            if found is not None:
                return found
            job = None  # SB answered: no board
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, corners = cv2.findChessboardCorners(grey, (cols, rows), flags=flags)
    if ok:
        return _canonical_order(grey, _refine_corners(grey, corners.reshape(-1, 2).astype(float), cols), cols, rows)
    if job is not None:  # SB still running: the classic detector failed too, so SB has the last word
        found = sb_corners(*job.result())
        if found is not None:
            return found
    raise RefusedView(
        "not_identified",
        f"no {cols} x {rows} inner-corner chessboard by findChessboardCornersSB nor findChessboardCorners "
        "(cut by the frame, occluded or another target?)",
    )


def _canonical_order(grey: np.ndarray, pts: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """The corners in the board's own order: the square diagonally outside corner 0 dark (as
    `vision.targets.boards` prints it), else the 180° twin (the list reversed).

    The two detectors (and one detector across views) may start the grid at either end; mixed in
    one hand–eye set that flips T by 180° in some views (on a public 28 x 17 set: Park's X 1.5 m
    off). When ``cols + rows`` is odd the two end squares differ in colour and settle it; when even
    the board is symmetric and the order is left as found.
    """
    if (cols + rows) % 2 == 0:
        return pts
    g = np.asarray(grey, dtype=np.float32)
    grid = pts.reshape(rows, cols, 2)

    def level(p: np.ndarray) -> float:
        x, y = np.clip(p, 1, [g.shape[1] - 2, g.shape[0] - 2])
        return float(cv2.getRectSubPix(g, (3, 3), (float(x), float(y))).mean())

    def contrast(c: np.ndarray, right: np.ndarray, down: np.ndarray) -> float:
        """Outside-diagonal square minus the square beside it (negative when the outer one is dark)."""
        a, b = 0.5 * (right - c), 0.5 * (down - c)
        return level(c - a - b) - level(c + a - b)

    start = contrast(grid[0, 0], grid[0, 1], grid[1, 0])
    end = contrast(grid[-1, -1], grid[-1, -2], grid[-2, -1])  # its outer square is light in the board's order
    return pts[::-1].copy() if start - end > 0 else pts


def _refine_corners(grey: np.ndarray, corners: np.ndarray, cols: int) -> np.ndarray:
    """``cv2.cornerSubPix`` on the detected corners, half-window 0.4 of the local square, 2–11 px.

    Measured on public real photos (cv2.calibrateCamera RMS over the set, the same detections
    refined each way): 0.4 of the square, up to 11 px, matches or beats plain OpenCV's (5, 5) and
    (11, 11) windows on every set: RWHE-Calib kuka_1 0.107 px (OpenCV 0.131 / 0.107), kuka_2 0.145
    (0.189 / 0.145), a 1280 x 960 11 x 8 board 0.249 (0.314 / 0.246), OpenCV's 320 x 240 webcam
    chessboards 0.312 (0.312 / 2.57: 11 px spans the small squares). The former 0.2 of the square,
    2–6 px (best on noise-free supersampled renders), left 0.126 / 0.168 / 0.338 / 0.324 px on these:
    real corners are blurred wider than rendered ones. The window stays inside the square (0.4 < 0.5)
    so no neighbouring corner enters it.
    """
    grid = corners.reshape(-1, cols, 2)
    pitch = np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2))
    half = int(np.clip(0.4 * pitch, 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    c = corners.astype(np.float32).reshape(-1, 1, 2).copy()
    return cv2.cornerSubPix(grey, c, (half, half), (-1, -1), criteria).reshape(-1, 2).astype(float)


def _detect_charuco(grey: np.ndarray, spec: TargetSpec, size: tuple[int, int]) -> TargetDetection:
    board = spec.charuco_board()
    corners, ids, _, marker_ids = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if n_markers == 0:
        raise RefusedView("no_marker", f"no {spec.dictionary} markers found")
    n = 0 if ids is None else len(ids)
    if n < MIN_CHARUCO_CORNERS:
        raise RefusedView(
            "partial",
            f"{n} ChArUco corners from {n_markers} markers (need >= {MIN_CHARUCO_CORNERS}); wrong board or cut off?",
        )
    ids = ids.reshape(-1).astype(int)
    if _collinear(spec, ids):
        raise RefusedView("partial", f"{n} ChArUco corners from {n_markers} markers all on one board line; cut off?")
    order = np.argsort(ids)
    return TargetDetection(spec.kind, _frozen(corners.reshape(-1, 2)[order].astype(float)), _frozen(ids[order]), size)


def _collinear(spec: TargetSpec, ids: np.ndarray) -> bool:
    """True when the corners ``ids`` lie on one row, column or other line of the board (a pose
    from them is undetermined): the board points' second singular value about their centroid
    below a thousandth of a square."""
    ab = object_points(spec)[ids, :2]
    s = np.linalg.svd(ab - ab.mean(axis=0), compute_uv=False)
    return bool(len(s) < 2 or s[1] < 1e-3 * float(spec.square_m or spec.spacing_m))
