"""robot_cal_tools' 10 x 10 dot grid (the held-out set of issue 17): a view whose large origin dot
touches the image border, which our circle candidates drop. Plain OpenCV measures the view; so
do we, through `cv2.findCirclesGrid`'s grid with our centroids where we have the ellipse
(tests/data/rct_circles10, see its README)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vision.targets import TargetSpec, detect_target

PHOTO = Path(__file__).parent / "data" / "rct_circles10" / "view02_board.png"


def test_a_grid_whose_origin_dot_touches_the_border_is_measured_as_opencv_measures_it() -> None:
    grey = cv2.imread(str(PHOTO), cv2.IMREAD_GRAYSCALE)
    spec = TargetSpec.from_json({"kind": "circles", "cols": 10, "rows": 10, "spacing": 25.4}, 1e-3)
    det = detect_target(grey, spec)
    ok, ref = cv2.findCirclesGrid(grey, (10, 10), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    assert ok and len(det) == 100
    d = np.linalg.norm(det.image_points - ref.reshape(-1, 2), axis=1)
    # Same order as OpenCV's; our grey centroids lie within 0.09 px of its blob centres (measured)
    assert d.max() < 0.3, d.max()
    assert det.ellipses is not None and np.all(det.ellipses[:, 3] > 0)
