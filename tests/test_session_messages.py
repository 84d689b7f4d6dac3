"""Session refusals that keep the operator's messages true (issue 20 items 5 and 6)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fast_robot import FAST_TELEOP
from test_session_workflow import JOG_STEP_M, calibration_file, jog_into_view

from app.session import Session, StepError
from app.station import Scenario
from robot.track import PAPER_CASES


@pytest.fixture(scope="module")
def cal_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return calibration_file(tmp_path_factory)


def test_estimate_refuses_a_capture_older_than_the_last_motion(cal_path: Path) -> None:
    """After a move (Auto-align used to), Estimate measured the capture from before it."""
    sc = Scenario(name="case-c", station=1, seed=7, deviation=PAPER_CASES["case-c"])
    with Session(sc, calibration_path=None, spacemouse=False, teleop_config=FAST_TELEOP) as s:
        s.load_calibration(cal_path)
        s.set_deadman(True)
        jog_into_view(s)
        assert "Captured" in s.capture()
        s.jog_translate(0, JOG_STEP_M)
        assert s.wait_until_still()
        with pytest.raises(StepError, match=r"moved 20\.0 mm / [0-9.]+° since the capture; click Capture marker again"):
            s.estimate()
        assert s.status().estimated_datums == ()
        s.capture()
        assert "estimated" in s.estimate()


def test_calibrate_hand_eye_is_refused_with_a_real_camera(tmp_path: Path, cal_path: Path) -> None:
    """`serve --camera`: Calibrate hand-eye silently calibrated the SIMULATED camera, and Estimate
    with a 512x512 calibration on a 640x480 video raised InputError to the terminal only."""
    from camera_clip import write_clip

    from app.sources.real_camera import open_camera

    clip = write_clip(tmp_path / "marker.mp4")
    with Session(
        calibration_path=None, spacemouse=False, teleop_config=FAST_TELEOP, camera_source=open_camera(str(clip.path))
    ) as s:
        with pytest.raises(StepError, match=r"would calibrate its camera, not this one \(640x480 px\)"):
            s.calibrate()
        assert s.status().busy is None and s.status().calibration is None
        s.load_calibration(cal_path)
        assert "Captured" in s.capture()
        with pytest.raises(StepError, match=r"calibration's camera is 512x512 px, the capture 640x480 px"):
            s.estimate()


def test_auto_align_keeps_a_marker_that_was_wholly_in_view(cal_path: Path) -> None:
    """Issue 20 item 3: from +Y 50 mm of the start (20/20 circles, 341 mm away) Auto-align ended with
    the wrist on its other branch, the camera spun about the tool axis and 1 of 20 circles cut."""
    with Session(calibration_path=cal_path, spacemouse=False, teleop_config=FAST_TELEOP) as s:
        s.set_deadman(True)
        s.jog_translate(1, 0.05)
        assert s.wait_until_still()
        assert s.live_view().in_view
        message = s.auto_align(wait=True)
        assert message.startswith("Auto-align done"), message  # measured: 1 move, 0.08 mm / 0.015°
        assert s.live_view().in_view
