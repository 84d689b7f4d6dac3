"""Camera model and sensor model."""

from __future__ import annotations

import numpy as np
import pytest

from vision.camera import PAPER_CAMERA, CameraModel, SensorModel
from vision.exceptions import InputError


def test_paper_intrinsics():
    c = PAPER_CAMERA
    assert c.fx == pytest.approx(443.405, abs=1e-3)
    assert (c.cx, c.cy) == (255.5, 255.5)
    # The optical axis hits the geometric image centre; a point at the top edge of the
    # 60° frustum lands on the outer edge of the first pixel row (v = -0.5).
    assert c.project(np.array([0.0, 0.0, 1.0]))[0] == pytest.approx([255.5, 255.5])
    assert c.project(np.array([0.0, -np.tan(np.radians(30)), 1.0]))[0, 1] == pytest.approx(-0.5)


def test_project_backproject_round_trip_with_distortion():
    cam = CameraModel.from_fovy(60, 512, 512, dist=(-0.2, 0.05, 1e-3, -5e-4, 0.0))
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.12, 0.12, (50, 2)), rng.uniform(0.25, 0.5, 50)])
    px = cam.project(p)
    assert not np.allclose(px, cam.ideal().project(p), atol=0.5)  # distortion does something
    assert cam.backproject(px, p[:, 2]) == pytest.approx(p, abs=1e-9)


def test_project_rejects_bad_shapes():
    with pytest.raises(InputError, match=r"points_C must be \(N, 3\)"):
        PAPER_CAMERA.project(np.zeros((4, 2)))
    with pytest.raises(InputError, match="z_C > 0"):
        PAPER_CAMERA.project(np.array([0.0, 0.0, -1.0]))


def _dot_image(centre: tuple[float, float], r: float = 4.0) -> np.ndarray:
    v, u = np.mgrid[:512, :512].astype(float)
    d = np.hypot(u - centre[0], v - centre[1])
    return np.round(255 * np.clip(d - r + 0.5, 0, 1)).astype(np.uint8)


def _centroid(img: np.ndarray) -> np.ndarray:
    w = 255.0 - img
    v, u = np.mgrid[: img.shape[0], : img.shape[1]]
    return np.array([(w * u).sum(), (w * v).sum()]) / w.sum()


def test_sensor_distortion_moves_points_where_the_model_says():
    ideal = PAPER_CAMERA
    sm = SensorModel(dist=(-0.25, 0.06, 0.0, 0.0, 0.0))
    cam = sm.camera_for(ideal)
    p_C = np.array([0.08, -0.06, 0.3])
    u0 = ideal.project(p_C)[0]
    out = sm.apply(_dot_image(tuple(u0)), ideal)
    want = cam.project(p_C)[0]
    assert np.linalg.norm(want - u0) > 2.0
    assert _centroid(out) == pytest.approx(want, abs=0.05)


def test_sensor_noise_is_seeded_and_has_the_right_sigma():
    img = np.full((512, 512), 128, np.uint8)
    a = SensorModel(noise_sigma=2.0, seed=3).apply(img, PAPER_CAMERA)
    b = SensorModel(noise_sigma=2.0, seed=3).apply(img, PAPER_CAMERA)
    c = SensorModel(noise_sigma=2.0, seed=4).apply(img, PAPER_CAMERA)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.astype(float).std() == pytest.approx(2.0, rel=0.05)
    sharp = _dot_image((200.0, 300.0), r=2.0)
    blurred = SensorModel(blur_sigma_px=1.5).apply(sharp, PAPER_CAMERA)
    assert blurred.min() > 40 and sharp.min() == 0  # the 2 px dot is smeared
    assert _centroid(blurred) == pytest.approx(_centroid(sharp), abs=0.01)


def test_sensor_rejects_wrong_image():
    with pytest.raises(InputError, match="uint8"):
        SensorModel().apply(np.zeros((512, 512)), PAPER_CAMERA)
    with pytest.raises(InputError, match="camera is"):
        SensorModel().apply(np.zeros((10, 10), np.uint8), PAPER_CAMERA)


def test_vision_imports_no_viser_mujoco_or_app():
    # DESIGN.md: vision is a plain numpy/OpenCV library. A fresh interpreter shows what the
    # package pulls in (the test process itself may have imported anything).
    import subprocess
    import sys

    code = (
        "import sys, vision, vision.synth;"
        "bad = sorted({m.split('.')[0] for m in sys.modules} & {'viser', 'mujoco', 'app'});"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
