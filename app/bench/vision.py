"""The vision figures of `trimule bench`: detection + pose, ours beside stock OpenCV, and capture
to compensated trajectory, on the same rendered frames (512², noise as captured)."""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from app.pipeline.compensate import compensated_trajectory, fit_compensation
from app.pipeline.datum import T_B_T_nominal, measure_datum
from app.station import Capture
from vision.exceptions import RefusedView
from vision.pose import measure_marker

BENCH_VIEWS = tuple(
    (d, math.radians(t), a)
    for d, t in ((0.25, 20.0), (0.30, 30.0), (0.35, 25.0), (0.45, 35.0))
    for a in (math.pi / 2, math.pi)
)
"""(distance m, tilt rad, azimuth rad) of the bench frames of the primary datum at station 0: the
measuring range the workflow uses, on the side away from the other datum."""


def _bench_frames() -> list[Capture]:
    """One rendered capture per reachable `BENCH_VIEWS` entry (planned with the bracket drawing's X)."""
    from app.station import SimStation
    from app.station.calibration import T_E_C_DESIGN  # timing does not depend on X: the drawing value will do
    from app.station.planning import plan_look_at
    from robot.errors import UnreachableError

    frames = []
    with SimStation(0, seed=1) as station:
        for distance, tilt, azimuth in BENCH_VIEWS:
            try:
                plan = plan_look_at(T_B_T_nominal(0), distance, tilt, azimuth, np.asarray(T_E_C_DESIGN))
            except UnreachableError:
                continue
            station.set_joints(plan.joints)
            frames.append(station.capture())
    return frames


def _timed_over_frames(fn, frames: Sequence[Capture], reps: int) -> tuple[float, float]:
    """(median ms per call over every frame and repetition, fraction of frames ``fn`` refused).

    A refused call is timed like any other (it is what the caller waits for) and counted once per
    frame; its result is never replaced by another pipeline's."""
    times, failed = [], 0
    for capture in frames:
        refused = False
        for _ in range(reps):
            t0 = time.perf_counter()
            try:
                fn(capture)
            except RefusedView:
                refused = True
            times.append((time.perf_counter() - t0) * 1e3)
        failed += refused
    return statistics.median(times), failed / len(frames)


def bench_vision(quick: bool) -> dict[str, float]:
    """The vision figures on the same `BENCH_VIEWS` frames (512², rendered with noise as captured):

    * ``detect_pose_ms``, ``detect_pose_failure_rate``: our detector + PnP (`measure_marker`);
    * ``detect_pose_stock_opencv_ms``, ``detect_pose_stock_opencv_failure_rate``: the stock OpenCV
      baseline ALONE (`vision.pose.stock_baseline` without ``assist``: default SimpleBlobDetector
      + solvePnP); a frame where the blob count is not the marker's is its failure;
    * ``capture_to_compensation_ms``: capture → measured datum → best fit M → compensated path, on
      the first frame ours measures;
    * ``real_*_detect_ms`` (median) and ``_max_ms``: `detect_target` on real 2-MP photos from
      tests/data (`bench_real_detection`).
    """
    from app.station.calibration import T_E_C_DESIGN
    from vision.pose import stock_baseline

    frames = _bench_frames()
    reps = 3 if quick else 10
    ours_ms, ours_failed = _timed_over_frames(lambda c: measure_marker(c.rgb, c.camera), frames, reps)
    stock_ms, stock_failed = _timed_over_frames(lambda c: stock_baseline(c.rgb, c.camera), frames, reps)
    X = np.asarray(T_E_C_DESIGN)
    out = {
        "vision_bench_frames": float(len(frames)),
        "detect_pose_ms": round(ours_ms, 3),
        "detect_pose_failure_rate": round(ours_failed, 3),
        "detect_pose_stock_opencv_ms": round(stock_ms, 3),
        "detect_pose_stock_opencv_failure_rate": round(stock_failed, 3),
    }
    for capture in frames:
        try:
            measure_datum(capture, X, station=0)
        except RefusedView:
            continue

        def to_path(capture: Capture = capture) -> np.ndarray:
            fit = fit_compensation([measure_datum(capture, X, station=0)])
            return compensated_trajectory(0, fit.M)

        out["capture_to_compensation_ms"] = round(_timed_over_frames(to_path, [capture], 20 if quick else 100)[0], 3)
        break
    out.update(bench_real_detection(quick))
    return out


TEST_DATA = Path(__file__).resolve().parents[2] / "tests" / "data"


def _real_photos() -> list[tuple[str, np.ndarray, dict]]:
    """(figure name, grey photo, target JSON) of the real 2-MP photos kept in tests/data:

    * ``real_chessboard_2mp``: RWHE-Calib kuka_1 photo 05 (28 x 17 board with demosaicing zipper
      edges, where the sector-based detector fails slowly), its board crop put back at its place
      in the 1928 x 1208 frame (columns 936–1908, rows 316–952, per its README), the rest grey;
    * ``real_acircles_2mp``: Open3DV's pos0.png, 1920 x 1200, 7 x 11 asymmetric circle grid.
    """
    import json

    import cv2

    photos = []
    crop = cv2.imread(str(TEST_DATA / "rwhe_kuka1_zipper" / "kuka1_05_board.png"), cv2.IMREAD_GRAYSCALE)
    if crop is not None:
        frame = np.full((1208, 1928), 128, np.uint8)
        frame[316 : 316 + crop.shape[0], 936 : 936 + crop.shape[1]] = crop
        photos.append(("real_chessboard_2mp", frame, {"kind": "chessboard", "cols": 28, "rows": 17, "spacing": 20}))
    folder = TEST_DATA / "xema_acircles_real"
    if (folder / "dataset.json").exists():
        doc = json.loads((folder / "dataset.json").read_text())
        photos.append(("real_acircles_2mp", cv2.imread(str(folder / "pos0.png"), cv2.IMREAD_GRAYSCALE), doc["target"]))
    return photos


def bench_real_detection(quick: bool) -> dict[str, float]:
    """Per-image `detect_target` wall time (ms, median and max over repetitions) on each real
    photo of `_real_photos`, each repetition started with no detector running behind it, and its
    pixel count (MP). A photo whose target is not found reports ``_failed`` 1."""
    from vision.targets import TargetSpec, detect_target
    from vision.targets.detection import wait_for_background_detection

    out: dict[str, float] = {}
    for name, grey, target in _real_photos():
        spec = TargetSpec.from_json(target, 1e-3)
        times, failed = [], 0.0
        for _ in range(3 if quick else 10):
            wait_for_background_detection()
            t0 = time.perf_counter()
            try:
                detect_target(grey, spec)
            except RefusedView:
                failed = 1.0
            times.append((time.perf_counter() - t0) * 1e3)
        out[f"{name}_megapixels"] = round(grey.size / 1e6, 2)
        out[f"{name}_detect_ms"] = round(statistics.median(times), 1)
        out[f"{name}_detect_max_ms"] = round(max(times), 1)
        out[f"{name}_failed"] = failed
    wait_for_background_detection()
    return out
