"""Intrinsics-only calibration on REAL chessboard photos without robot poses (issue 17): the
folder of tests/data/opencv_chess_webcam (six 320 x 240 webcam photos, OpenCV's test data) has no
camera and no robot pose, so `trimule calibrate --dataset` calibrates K and dist alone.

Done-when: RMS <= plain OpenCV's calibrateCamera + 0.01 px and fx within OpenCV's 2 sigma. Plain
OpenCV is findChessboardCorners + cornerSubPix + calibrateCameraExtended, with the (5, 5) window
(the (11, 11) of OpenCV's tutorial spans these small squares: 2.40 px RMS, so the better of the two
is the baseline). Measured: ours 0.2588 px, fx 386.12 ± 3.99; OpenCV 0.2607 px, fx 386.03 ± 4.00.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main

FOLDER = Path(__file__).parent / "data" / "opencv_chess_webcam"


def _opencv(window: int) -> tuple[float, float, float, list[float]]:
    """(rms, fx, fx 1-sigma, per-view rms) of plain OpenCV with a cornerSubPix half-window."""
    doc = json.loads((FOLDER / "dataset.json").read_text())
    t = doc["target"]
    obj = np.zeros((t["cols"] * t["rows"], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : t["cols"], 0 : t["rows"]].T.reshape(-1, 2) * t["spacing"]
    O, I = [], []
    for v in doc["views"]:
        g = cv2.imread(str(FOLDER / v["image"]), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (t["cols"], t["rows"]))
        assert ok, v["image"]  # every view OpenCV measures ...
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        O.append(obj)
        I.append(cv2.cornerSubPix(g, c, (window, window), (-1, -1), criteria))
    rms, K, _, _, _, std, _, per_view = cv2.calibrateCameraExtended(O, I, g.shape[::-1], None, None)
    return float(rms), float(K[0, 0]), float(np.ravel(std)[0]), [float(x) for x in np.ravel(per_view)]


@pytest.fixture(scope="module")
def ours(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("intr") / "intrinsics.json"
    assert main(["calibrate", "--dataset", str(FOLDER), "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_real_board_photos_without_robot_poses_calibrate_as_well_as_opencv(ours) -> None:
    rms5, fx5, sd5, per_view5 = _opencv(5)
    rms11, *_ = _opencv(11)
    assert ours["kind"] == "intrinsics" and "T_E_C" not in ours
    assert len(ours["views_used"]) == 6 and not ours["views_rejected"]  # ... is measured
    best = min(rms5, rms11)
    assert ours["reprojection_rms_px"] <= best + 0.01, (ours["reprojection_rms_px"], rms5, rms11)
    assert abs(ours["K"][0][0] - fx5) <= 2 * sd5, (ours["K"][0][0], fx5, sd5)
    mean_ours = float(np.mean(list(ours["per_view_rms_px"].values())))
    assert mean_ours <= 1.1 * float(np.mean(per_view5)) + 0.01, (mean_ours, np.mean(per_view5))
    assert ours["sigma"]["fx"] > 0  # the images' own 1-σ is reported (1.0 %: a webcam, six views)
