"""Locating a marker that is seen but cannot be measured (`app.station.sighting.sight_marker`), and
the words of a ``partial`` refusal: synthetic renders (`vision.synth`), camera frame = base frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.station.sighting import sight_marker
from vision.camera import PAPER_CAMERA
from vision.detect import circle_groups, detect_marker
from vision.exceptions import RefusedView
from vision.synth import look_at_pose, render_marker_view, render_markers_view

CAM = PAPER_CAMERA
T_B_C = np.eye(4)  # the camera sits at the base origin, looking along z_B


def _miss(T_B_C: np.ndarray, p_B: np.ndarray) -> float:
    """Angle (rad) between the optical axis and the ray to ``p_B``."""
    ray = np.linalg.inv(T_B_C)[:3, :3] @ (p_B - T_B_C[:3, 3])
    return math.atan2(float(np.linalg.norm(ray[:2])), float(ray[2]))


def _nominal(T_true: np.ndarray, lateral_m: float, normal_m: float) -> np.ndarray:
    """A nominal model that is off: moved along the plate's x and along its normal."""
    T = T_true.copy()
    T[:3, 3] += lateral_m * T[:3, 0] + normal_m * T[:3, 2]
    return T


@pytest.mark.parametrize("offset_px", [186, 216, 234])  # all 20 near the border, 16 and 12 of 20 seen
def test_aiming_at_the_sighting_brings_a_cut_marker_toward_the_centre(offset_px: int) -> None:
    T_true = look_at_pose(0.3, math.radians(20), 0.0, 0.0, offset_px=(offset_px, 0), camera=CAM)
    image = render_marker_view(T_true, CAM)
    with pytest.raises(RefusedView) as info:
        detect_marker(image, CAM)
    assert info.value.reason == "partial"
    nominal = _nominal(T_true, 0.04, 0.03)  # the plane is 30 mm off along its normal
    seen = sight_marker(image, CAM, T_B_C, nominal, p_B_expected=nominal[:3, 3], radius=0.15)
    assert seen is not None and seen.circles == len(circle_groups(image)[0])
    assert abs(float(nominal[:3, 2] @ (seen.p_B - nominal[:3, 3]))) < 1e-9  # on the nominal plane
    # The camera re-aimed at the sighting misses the marker's centre by far less than now.
    before = _miss(T_B_C, T_true[:3, 3])
    z = seen.p_B / np.linalg.norm(seen.p_B)
    x = np.cross([0.0, 1.0, 0.0], z)
    aimed = np.eye(4)
    aimed[:3, :3] = np.column_stack([x / np.linalg.norm(x), np.cross(z, x / np.linalg.norm(x)), z])
    after = _miss(aimed, T_true[:3, 3])
    assert after < 0.4 * before, (math.degrees(before), math.degrees(after))  # measured 0.01–0.13 x


def test_the_marker_nearest_the_expected_datum_is_taken_and_far_ones_are_not() -> None:
    """Two markers in view (a plate carries two): the one on the expected side; none within a
    radius that excludes both; nothing in a blank image."""
    left = look_at_pose(0.45, 0.0, offset_px=(-150, 0), camera=CAM)
    right = look_at_pose(0.45, 0.0, offset_px=(150, 0), camera=CAM)
    image = render_markers_view([left, right], CAM)
    for wanted in (left, right):
        seen = sight_marker(image, CAM, T_B_C, left, p_B_expected=wanted[:3, 3], radius=0.15)
        assert seen is not None and seen.circles == 20
        assert np.linalg.norm(seen.p_B - wanted[:3, 3]) < 0.005  # whole marker, true plane: its centre
    assert sight_marker(image, CAM, T_B_C, left, p_B_expected=np.array([0.0, 0.3, 0.45]), radius=0.1) is None
    blank = np.full((CAM.height, CAM.width), 200, np.uint8)
    assert sight_marker(blank, CAM, T_B_C, left, p_B_expected=left[:3, 3]) is None


def test_partial_refusal_says_how_many_circles_are_too_near_the_border() -> None:
    """All circles found but some within the border margin: said as such, not "cut by the frame"."""
    T = look_at_pose(0.3, math.radians(20), 0.0, 0.0, offset_px=(186, 0), camera=CAM)
    with pytest.raises(RefusedView) as info:
        detect_marker(render_marker_view(T, CAM), CAM)
    assert info.value.reason == "partial"
    assert "all 20 circles found, but 4 lie within 6.5 px of the image border" in info.value.detail
    T = look_at_pose(0.3, math.radians(20), 0.0, 0.0, offset_px=(230, 0), camera=CAM)
    with pytest.raises(RefusedView) as info:
        detect_marker(render_marker_view(T, CAM), CAM)
    assert info.value.reason == "partial" and "of 20 circles" in info.value.detail
    assert "cut by the frame" in info.value.detail
