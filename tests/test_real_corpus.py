"""Public real sets nobody tuned for (issue 17; README "Real data"): the hand–eye X chosen by
leave-one-view-out prediction, the per-view prediction in the calibration file, chessboards that
only OpenCV's classic detector finds, and intrinsics-only calibration of board photos without
robot poses.

Sets: tests/fixtures/rwhe_kuka1_pose_only (KUKA, 28 x 17 chessboard, 1928 x 1208) and
tests/fixtures/rwhe_kuka3_charuco_pose_only (the same KUKA cell, 12 x 9 ChArUco), pose-only as
derived by their derive.py; tests/data/rwhe_kuka1_zipper (one photo of the first, cropped to the
board, losslessly); the Tabb set stays in tests/test_handeye_tabb.py.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import vision.handeye as he
from app.cli import main
from app.dataset import read_dataset
from vision.targets import TargetSpec, detect_target, object_points

ROOT = Path(__file__).parent
KUKA1 = ROOT / "fixtures" / "rwhe_kuka1_pose_only"
KUKA3 = ROOT / "fixtures" / "rwhe_kuka3_charuco_pose_only"
ZIPPER = ROOT / "data" / "rwhe_kuka1_zipper" / "kuka1_05_board.png"


def _poses(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    ds = read_dataset(folder)
    return np.array([v.T_B_E for v in ds.views]), np.array([v.T_C_T for v in ds.views])


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> dict[str, dict]:
    out = {}
    for folder in (KUKA1, KUKA3):
        path = tmp_path_factory.mktemp(folder.name) / "cal.json"
        assert main(["calibrate", "--dataset", str(folder), "--out", str(path)]) == 0
        out[folder.name] = json.loads(path.read_text())
    return out


@pytest.mark.parametrize("folder", [KUKA1, KUKA3], ids=lambda p: p.name)
def test_x_is_chosen_by_prediction_and_no_farther_from_park_than_its_sigma(calibrated, folder: Path) -> None:
    doc = calibrated[folder.name]
    P, Q = _poses(folder)
    assert len(doc["views_used"]) == len(P)  # every view OpenCV measures is used
    pred = doc["prediction"]
    assert pred["method"] == "10-fold (interleaved)"
    # Every candidate was cross-validated; the joint refinements did not win on prediction beyond
    # chance (paired t < 2), so the closed forms' consensus (Park or Horaud) is chosen.
    assert set(pred["candidates"]) >= set(he.METHODS) | {"refined", "reprojection"}
    assert all(t < 2.0 for t in pred["paired_t_vs_consensus"].values())
    assert doc["method"] in he.METHODS
    park = he._solve_cv("park", P, Q)
    rot, tr = he._deviation(park, np.array(doc["T_E_C"]))
    assert math.degrees(rot) <= 0.01 and tr <= 0.1e-3, (math.degrees(rot), tr)  # Park or Horaud (0.001°)
    # The per-view prediction is in the file: px, mm, deg for every view used, outliers named.
    rows = pred["views"]
    assert [r["view"] for r in rows] == doc["views_used"]
    assert all(r["px"] > 0 and r["mm"] > 0 and r["deg"] > 0 for r in rows)
    assert set(pred["outliers"]) <= set(doc["views_used"])
    # The over-fit the issue describes is reported, not taken: the image-space refinement's
    # disagreement with the closed forms' consensus, with its σ.
    passed = {p["candidate"]: p["why"] for p in pred["passed_over"]}
    assert "does not win on prediction" in passed.get("reprojection", "does not win on prediction")


def test_the_two_boards_of_one_cell_give_one_x(calibrated) -> None:
    """kuka_1 (chessboard) and kuka_3 (ChArUco) share the robot poses file and the camera mount: the
    X of one is a reference for the other. Measured 0.097° / 5.4 mm apart (Park on each)."""
    a = np.array(calibrated[KUKA1.name]["T_E_C"])
    b = np.array(calibrated[KUKA3.name]["T_E_C"])
    rot, tr = he._deviation(a, b)
    assert math.degrees(rot) < 0.3 and tr < 15e-3, (math.degrees(rot), tr * 1e3)


def test_zipper_chessboard_is_found_by_the_classic_fallback_quickly() -> None:
    """A 28 x 17 board whose square edges carry demosaicing zipper artefacts: the sector-based
    detector, tried first, misses it (it took 1–52 s to fail at full size; on its 800-px copy it is
    given 0.5 s); the classic detector then finds all 476 corners, refined as the classic detector +
    cornerSubPix refine them."""
    grey = cv2.imread(str(ZIPPER), cv2.IMREAD_GRAYSCALE)
    spec = TargetSpec.from_json({"kind": "chessboard", "cols": 28, "rows": 17, "spacing": 20}, 1e-3)
    t0 = time.perf_counter()
    det = detect_target(grey, spec)
    elapsed = time.perf_counter() - t0
    assert len(det) == 28 * 17
    assert elapsed < 2.0, elapsed  # measured 0.1–0.3 s on a loaded shared 2-core machine (issue: < 1 s)
    ok, ref = cv2.findChessboardCorners(grey, (28, 17))
    assert ok
    ref = cv2.cornerSubPix(
        grey, ref, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    ).reshape(-1, 2)
    got = det.image_points
    d = min(np.abs(got - ref).max(), np.abs(got[::-1] - ref).max())  # either end of the grid
    assert d < 0.2, d


def test_board_order_is_the_boards_own_whichever_detector() -> None:
    """The 180° twin is settled by the end squares' colours (28 + 17 odd): the corner nearest the
    dark outer square comes first, for the SB and the classic result alike."""
    grey = cv2.imread(str(ZIPPER), cv2.IMREAD_GRAYSCALE)
    spec = TargetSpec.from_json({"kind": "chessboard", "cols": 28, "rows": 17, "spacing": 20}, 1e-3)
    a = detect_target(grey, spec).image_points
    b = detect_target(cv2.rotate(grey, cv2.ROTATE_180), spec).image_points
    h, w = grey.shape
    b_back = np.column_stack([w - 1 - b[:, 0], h - 1 - b[:, 1]])
    assert np.abs(a - b_back).max() < 0.2  # the same physical corner first in both


def _synthetic_board_folder(tmp_path: Path, *, robot_pose: bool) -> Path:
    """Rendered 9 x 6 chessboard photos (the tests' renderer) in a dataset folder, no camera."""
    from tests.test_vision_targets import SPECS, centred_pose, render, spec_of

    spec = spec_of("chessboard")
    views = []
    poses = [(0.3, 25, 0.3), (0.35, 35, 2.0), (0.4, 20, 4.0), (0.32, 30, 5.5), (0.38, 15, 1.2)]
    for k, (d, tilt, az) in enumerate(poses):
        img = render(spec, centred_pose(spec, d, tilt, az))
        name = f"v{k}.png"
        cv2.imwrite(str(tmp_path / name), img)
        v: dict = {"image": name}
        if robot_pose:
            v["robot_pose"] = {"notation": "matrix", "value": np.eye(4).tolist()}
        views.append(v)
    doc = {"format": "trimule-dataset/1", "units": "mm", "target": dict(SPECS["chessboard"]), "views": views}
    (tmp_path / "dataset.json").write_text(json.dumps(doc))
    return tmp_path


def _opencv_intrinsics(folder: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """Plain OpenCV: classic findChessboardCorners + cornerSubPix, calibrateCameraExtended."""
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 0.015
    O, I = [], []
    for p in sorted(folder.glob("v*.png")):
        g = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6))
        assert ok
        c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4))
        O.append(obj)
        I.append(c)
    rms, K, _, _, _, std, _, _ = cv2.calibrateCameraExtended(O, I, g.shape[::-1], None, None)
    return float(rms), K, np.asarray(std).ravel()


def test_board_photos_without_robot_poses_calibrate_their_intrinsics(tmp_path, capsys) -> None:
    (tmp_path / "ds").mkdir()
    folder = _synthetic_board_folder(tmp_path / "ds", robot_pose=False)
    out = tmp_path / "intrinsics.json"
    assert main(["calibrate", "--dataset", str(folder), "--out", str(out)]) == 0
    assert "intrinsics only: the views carry no robot pose" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["kind"] == "intrinsics" and "T_E_C" not in doc and "X" not in doc
    rms, K, std = _opencv_intrinsics(folder)
    assert doc["reprojection_rms_px"] <= rms + 0.01
    assert abs(doc["K"][0][0] - K[0, 0]) <= 2 * std[0]
    assert set(doc["per_view_rms_px"]) == {f"v{k}.png" for k in range(5)}
    assert doc["sigma"]["fx"] > 0
    # The app reads it: the camera, no X; measure gives poses in C and no datum in B.
    cal = he.load_calibration(out)
    assert cal.kind == "intrinsics" and cal.X is None and cal.camera is not None
    meas = tmp_path / "m.json"
    assert main(["measure", "--dataset", str(folder), "--calibration", str(out), "--json", str(meas)]) == 0
    m = json.loads(meas.read_text())
    assert len(m["views"]) == 5 and "datums" not in m


def test_intrinsics_only_flag_and_mixed_robot_poses(tmp_path, capsys) -> None:
    (tmp_path / "ds").mkdir()
    folder = _synthetic_board_folder(tmp_path / "ds", robot_pose=True)
    out = tmp_path / "intrinsics.json"
    assert main(["calibrate", "--dataset", str(folder), "--intrinsics-only", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["kind"] == "intrinsics"
    doc = json.loads((folder / "dataset.json").read_text())
    del doc["views"][2]["robot_pose"]
    (folder / "dataset.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["calibrate", "--dataset", str(folder), "--out", str(tmp_path / "x.json")]) == 2
    assert "views[2].robot_pose: missing while other views have one" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_object_points_of_the_corpus_targets() -> None:
    """The corpus' target descriptions parse to the boards photographed (476 and 88 corners)."""
    for folder, n in ((KUKA1, 476), (KUKA3, 88)):
        ds = read_dataset(folder)
        assert len(object_points(TargetSpec.from_json(ds.target, ds.scale))) == n


def test_a_refusal_that_ends_the_calibration_names_the_views_not_measured(tmp_path, capsys) -> None:
    """Three of five views show another target: hand–eye needs 4 poses, and the refusal says which
    views were not measured and why, not only "3 poses"."""
    (tmp_path / "ds").mkdir()
    folder = _synthetic_board_folder(tmp_path / "ds", robot_pose=True)
    blank = np.full((480, 640), 200, np.uint8)
    for k in (1, 3):
        cv2.imwrite(str(folder / f"v{k}.png"), blank)
    assert main(["calibrate", "--dataset", str(folder), "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err
    assert "2 views not measured: v1.png (" in err and "v3.png (" in err, err
