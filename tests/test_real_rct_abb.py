"""A third robot (issue 17 corpus): robot_cal_tools' `test_set_charuco`, an ABB arm carrying a
5 x 7 ChArUco board (DICT_6X6_250) before a fixed 1600 x 1200 camera, written as the eye-in-hand
problem it is equivalent to (robot pose T_W_B = T_B_W^-1, "X" = T_B_C; see the fixture's README).

Fixtures: tests/fixtures/rct_abb_charuco_pose_only (board poses from the 16 photos, derive.py) and
tests/data/rct_abb_charuco/view02_board.png (the photo whose board shows 4 corners, outside the
board set to grey, losslessly).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import vision.handeye as he
from app.cli import main
from app.dataset import read_dataset
from vision.targets import TargetSpec, detect_target

ROOT = Path(__file__).parent
ABB = ROOT / "fixtures" / "rct_abb_charuco_pose_only"
VIEW2 = ROOT / "data" / "rct_abb_charuco" / "view02_board.png"
# The source's pose_guesses.yaml base_to_camera_guess (metres, quaternion xyzw), as T_B_C in mm: an
# initial guess, printed to six digits (an earlier calibration's result, not published as one).
GUESS_T_MM = np.array([-19.6464, 1278.43, 283.965])
GUESS_Q = np.array([-0.0480798, -0.558686, 0.827604, -0.0251035])


def _guess() -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(GUESS_Q).as_matrix()
    T[:3, 3] = GUESS_T_MM * 1e-3
    return T


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("abb") / "cal.json"
    assert main(["calibrate", "--dataset", str(ABB), "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_abb_eye_to_hand_x_no_farther_from_the_source_than_park(calibration) -> None:
    """Measured: ours `reprojection(horaud)` 0.212° / 9.6 mm from the source's guess, Park 0.864° /
    15.3 mm; the closed forms' consensus is passed over because the image refinement predicts the
    held-out views better (2.9 vs 10.0 px); view 15 (the one far pose) is named as an outlier."""
    doc = calibration
    ds = read_dataset(ABB)
    P = np.array([v.T_B_E for v in ds.views])
    Q = np.array([v.T_C_T for v in ds.views])
    park = he._solve_cv("park", P, Q)
    ref = _guess()
    rot, tr = he._deviation(np.array(doc["T_E_C"]), ref)
    prot, ptr = he._deviation(park, ref)
    assert math.degrees(rot) <= 1.1 * math.degrees(prot) + 0.05, (math.degrees(rot), math.degrees(prot))
    assert tr <= 1.1 * ptr + 1e-3, (tr * 1e3, ptr * 1e3)
    assert len(doc["views_used"]) == 15 and [r["view"] for r in doc["views_rejected"]] == ["15"]
    assert "hand–eye outlier" in doc["views_rejected"][0]["reason"]
    pred = doc["prediction"]
    assert [r["view"] for r in pred["views"]] == doc["views_used"]
    # The disagreement with the closed forms is reported with its σ (0.59° / 11 mm, σ 0.13° / 1.6 mm).
    dis = pred["disagreement_with_consensus"]
    assert dis["deg"] > 0 and dis["mm"] > 0


def test_a_charuco_view_with_four_corners_is_measured_as_opencv_measures_it() -> None:
    """The oblique view 2: CharucoDetector interpolates 4 corners (ids 1, 5, 6, 16) from 6 markers;
    OpenCV's ChArUco pose takes them (solvePnP 0.41 px, as the set's other views), so do we."""
    grey = cv2.imread(str(VIEW2), cv2.IMREAD_GRAYSCALE)
    spec = TargetSpec.from_json(
        {"kind": "charuco", "cols": 5, "rows": 7, "square": 36.195, "marker": 18.256, "dictionary": "DICT_6X6_250"},
        1e-3,
    )
    det = detect_target(grey, spec)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(spec.charuco_board()).detectBoard(grey)
    assert list(det.point_ids) == sorted(ids.ravel().tolist()) == [1, 5, 6, 16]
    order = np.argsort(ids.ravel())
    assert np.abs(det.image_points - corners.reshape(-1, 2)[order]).max() < 1e-6
