"""`trimule render` export: files, manifest, atomic writes, and a plain OpenCV script that recovers
the camera-to-marker pose from nothing but the export."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import app.station.export as export
from app.station import StationError, render_scenario

SCENARIO = """\
name = "export-check"
station = 0
seed = 11
[deviation]
translation_mm = [5.0, -4.0, 3.0]
rotation_deg = [0.2, 0.5, -0.5]
[camera]
noise_sigma = 0.0
[views]
count = 6
"""

# Runs in a fresh interpreter with only cv2, numpy and json: no project code, no ground truth
# except for the final comparison it prints.
PLAIN_OPENCV_SCRIPT = r'''"""Recover the camera-to-marker pose from a `trimule render` export with plain OpenCV.

Reads only DIR/scene.json and the view PNGs. Prints one JSON line per view with the position and
rotation error against the exported ground truth.
"""
import json
import sys

import cv2
import numpy as np

folder = sys.argv[1]
scene = json.load(open(f"{folder}/scene.json"))
K = np.array(scene["intrinsics"]["K"])
dist = np.array(scene["intrinsics"]["dist"])
marker = scene["marker"]
cols, rows = marker["cols"], marker["rows"]
obj = np.array([[x, y, 0.0] for x, y in marker["centres_m"]])
radii = np.array(marker["radii_m"])

params = cv2.SimpleBlobDetector_Params()
params.blobColor = 255  # light blobs on the inverted image: the unbiased setting (notes)
params.minArea = 15
# Threshold between the grey steel plate and the black ink (inverted): the paper and the plate
# both stay background, so no circle merges with the plate around the marker.
params.minThreshold = 150
params.maxThreshold = 235
params.maxArea = 20000
params.filterByCircularity = True  # drop the plate edges and corners
params.minCircularity = 0.6
params.filterByInertia = True
params.minInertiaRatio = 0.2
params.filterByConvexity = True
params.minConvexity = 0.9
detector = cv2.SimpleBlobDetector_create(params)


def refine(grey, pt, r):
    """Grey-weighted centroid of the dark blob inside radius r around pt (background subtracted)."""
    x0, y0 = int(pt[0] - r - 3), int(pt[1] - r - 3)
    roi = grey[y0 : y0 + int(2 * r + 7), x0 : x0 + int(2 * r + 7)].astype(float)
    yy, xx = np.mgrid[y0 : y0 + roi.shape[0], x0 : x0 + roi.shape[1]]
    d = np.hypot(xx - pt[0], yy - pt[1])
    ref = np.median(roi[(d > r) & (d < r + 2)])
    w = np.clip(ref - roi, 0, None) * (d <= r)
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


for view in scene["views"]:
    grey = cv2.imread(f"{folder}/{view['rgb']}", cv2.IMREAD_GRAYSCALE)
    inverted = 255 - grey
    # Both datums of a plate may be in view; the views are aimed at the primary one, so take the
    # grid nearest the image centre: find a grid, blank it out, look again.
    grids = []
    search = inverted.copy()
    for _ in range(3):
        flags = cv2.CALIB_CB_SYMMETRIC_GRID
        found, centres = cv2.findCirclesGrid(search, (cols, rows), flags=flags, blobDetector=detector)
        if not found:
            break
        g = centres.reshape(-1, 2)
        grids.append(g)
        hull = cv2.convexHull(((g - g.mean(0)) * 1.6 + g.mean(0)).astype(np.int32))
        cv2.fillConvexPoly(search, hull, 0)
    if not grids:
        print(json.dumps({"view": view["index"], "found": False}))
        continue
    centre = K[:2, 2]
    pts = min(grids, key=lambda g: np.linalg.norm(g.mean(0) - centre))
    # The grid order is ambiguous (180 deg turn, mirror): the large anchor circle is id 0.
    sizes = {tuple(np.round(k.pt, 3)): k.size for k in detector.detect(inverted)}
    kp = np.array(list(sizes.keys()))
    size_at = np.array([sizes[tuple(kp[np.argmin(np.linalg.norm(kp - p, axis=1))])] for p in pts])
    best = None
    grid = np.arange(cols * rows).reshape(rows, cols)
    for order in (grid, grid[::-1], grid[:, ::-1], grid[::-1, ::-1]):
        cand = pts[order.ravel()]
        if np.argmax(size_at[order.ravel()]) != 0:
            continue
        ok, rvec, tvec = cv2.solvePnP(obj, cand, K, dist, flags=cv2.SOLVEPNP_IPPE)
        err = np.linalg.norm(cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2) - cand, axis=1).max()
        if ok and (best is None or err < best[0]):
            best = (err, cand)
    _, cand = best
    # Sub-pixel refinement: grey-weighted centroids, radius from the first pose estimate.
    ok, rvec, tvec = cv2.solvePnP(obj, cand, K, dist, flags=cv2.SOLVEPNP_IPPE)
    z = (cv2.Rodrigues(rvec)[0] @ obj.T + tvec).T[:, 2]
    refined = np.array([refine(grey, p, 1.35 * r * K[0, 0] / zi + 1.5) for p, r, zi in zip(cand, radii, z)])
    # Refine from the first pose (a fresh IPPE could pick its other, mirrored solution).
    rvec, tvec = cv2.solvePnPRefineLM(obj, refined, K, dist, rvec, tvec)
    truth = np.array(view["ground_truth"]["T_C_T_primary"])
    R = cv2.Rodrigues(rvec)[0]
    dR = R.T @ truth[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    pos_err = float(np.linalg.norm(tvec.ravel() - truth[:3, 3]))
    result = {"view": view["index"], "found": True, "position_error_mm": pos_err * 1e3, "rotation_error_deg": angle}
    print(json.dumps(result))
'''


@pytest.fixture(scope="module")
def export_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("render")
    (root / "scenario.toml").write_text(SCENARIO)
    return render_scenario(root / "scenario.toml", root / "out", progress=None)


def test_export_has_every_file_and_documented_depth(export_dir: Path) -> None:
    scene = json.loads((export_dir / "scene.json").read_text())
    assert len(scene["views"]) == 6
    assert np.allclose(
        np.array(scene["intrinsics"]["K"])[[0, 1, 0, 1], [0, 1, 2, 2]], [443.405, 443.405, 255.5, 255.5], atol=1e-3
    )
    assert scene["marker"]["cols"] * scene["marker"]["rows"] == len(scene["marker"]["centres_m"])
    assert scene["ground_truth"]["deviation"]["translation_mm"] == pytest.approx([5.0, -4.0, 3.0])
    for view in scene["views"]:
        rgb = cv2.imread(str(export_dir / view["rgb"]))
        depth = np.load(export_dir / view["depth_npy"])
        depth_png = cv2.imread(str(export_dir / view["depth_png"]), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (512, 512, 3) and depth.dtype == np.float32 and depth_png.dtype == np.uint16
        assert np.abs(depth_png * 1e-4 - depth).max() <= 0.5e-4 + 1e-7
        assert 0.2 < depth.min() and depth.max() <= 0.6 + 1e-6
        assert view["ground_truth"]["connect_residual_m"] < 1e-9
        assert 0.2 < np.linalg.norm(np.array(view["ground_truth"]["T_C_T_primary"])[:3, 3]) < 0.5
    assert not [p for p in export_dir.parent.iterdir() if p.name.startswith(".")], "temporary directory left"


def test_plain_opencv_recovers_camera_to_marker_pose(export_dir: Path, tmp_path: Path) -> None:
    script = tmp_path / "plain_opencv.py"
    script.write_text(PLAIN_OPENCV_SCRIPT)
    run = subprocess.run(
        [sys.executable, str(script), str(export_dir)], capture_output=True, text=True, timeout=60, check=False
    )
    assert run.returncode == 0, run.stderr
    results = [json.loads(line) for line in run.stdout.splitlines()]
    assert len(results) == 6 and all(r["found"] for r in results), results
    worst = max(r["position_error_mm"] for r in results)
    assert worst < 0.5, results


def test_seeded_deviation_export_keeps_the_datum_in_view(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text("seed = 21\n[views]\ncount = 2\n")
    out = render_scenario(tmp_path / "s.toml", tmp_path / "out", progress=None)
    scene = json.loads((out / "scene.json").read_text())
    assert scene["ground_truth"]["deviation"]["translation_mm"] != [0.0, 0.0, 0.0]
    for view in scene["views"]:
        T_C_T = np.array(view["ground_truth"]["T_C_T_primary"])
        assert np.linalg.norm(T_C_T[:3, 3]) == pytest.approx(view["plan"]["distance_m"], abs=1e-9)


def test_failure_mid_render_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "scenario.toml").write_text(SCENARIO.replace("count = 6", "count = 3"))
    real = export._write_view

    def failing(folder: Path, i: int, cap: object) -> None:
        if i == 1:
            raise OSError("disk full (injected)")
        real(folder, i, cap)

    monkeypatch.setattr(export, "_write_view", failing)
    with pytest.raises(OSError, match="injected"):
        render_scenario(tmp_path / "scenario.toml", tmp_path / "out", progress=None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.toml"]


def test_non_empty_output_directory_is_refused(tmp_path: Path) -> None:
    (tmp_path / "scenario.toml").write_text(SCENARIO)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(StationError, match="not empty"):
        render_scenario(tmp_path / "scenario.toml", out, progress=None)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
