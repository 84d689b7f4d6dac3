"""The first jog from home (issue 20, item 4): home is off the wrist singularity, so a 5 mm jog
moves the tool 5 mm without spinning the off-axis camera about its optical axis.

At A = 0 the C axis is free, and the first jog's IK picked the C of the jog direction's azimuth: a
5 mm +X jog turned the camera ~90 deg, and -X did not undo it. The real teleop loop (ManualClock),
the session's `Motion` part and its tool-tip readout are used here; the camera pose is
``T_B_C = T_B_E @ T_E_C`` with the simulator's true mounting.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from app.session.motion import Motion
from app.session.runner import StepRunner
from app.teleop import ManualClock, TeleopConfig, TeleopLoop
from robot.camera_mount import T_E_C_MOUNT
from robot.kinematics import TriMule


def _spin_about_optical_axis_deg(T_B_C0: np.ndarray, T_B_C1: np.ndarray) -> float:
    """Rotation of camera pose 1 relative to pose 0 about z_C0, degrees."""
    R = T_B_C0[:3, :3].T @ T_B_C1[:3, :3]
    return math.degrees(math.atan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1]))


def _readout_tip_mm(md: str) -> np.ndarray:
    """The tool-tip readout of the motion status line, mm."""
    match = re.search(r"Tool tip in B: \(([-\d.]+), ([-\d.]+), ([-\d.]+)\) mm", md)
    assert match, md
    return np.array([float(v) for v in match.groups()])


@pytest.fixture()
def motion():
    clock = ManualClock()
    loop = TeleopLoop(TriMule(), TeleopConfig(), clock=clock)
    runner = StepRunner(lambda: None)
    m = Motion(loop, runner, lambda *_: None, lambda: None)
    m.set_deadman(True)

    def settle() -> None:  # run the loop until the jog target is reached and the tool is still
        for _ in range(1000):
            clock.advance(0.01)
            s = loop.step(0.01)
            if s.target is None and not s.moving:
                return
        raise AssertionError("the jog did not finish in 10 s of loop time")

    yield m, loop, settle
    runner.close()


def test_home_is_off_the_wrist_singularity() -> None:
    robot = TriMule()
    assert abs(math.sin(robot.home().A)) > 0.2  # |A| ~ 14.5 deg


@pytest.mark.parametrize("axis", [0, 1])
def test_a_5_mm_jog_from_home_moves_5_mm_without_spinning_the_camera(motion, axis: int) -> None:
    m, loop, settle = motion
    s0 = loop.state()
    T_B_C0 = s0.T_B_E @ T_E_C_MOUNT
    readout0 = _readout_tip_mm(m.motion_md())

    m.jog_translate(axis, 0.005)
    settle()
    s1 = loop.state()
    moved = np.asarray(s1.tool_tip_B) - np.asarray(s0.tool_tip_B)
    expected = np.zeros(3)
    expected[axis] = 0.005
    np.testing.assert_allclose(moved, expected, atol=1e-9)
    assert np.allclose(s1.tool_axis_B, s0.tool_axis_B, atol=1e-12)
    spin = _spin_about_optical_axis_deg(T_B_C0, s1.T_B_E @ T_E_C_MOUNT)
    assert abs(spin) < 1.0, f"the camera turned {spin:.2f} deg about its axis"  # measured 0.56 deg
    readout1 = _readout_tip_mm(m.motion_md())
    np.testing.assert_allclose(readout1 - readout0, expected * 1e3, atol=0.11)  # printed to 0.1 mm

    m.jog_translate(axis, -0.005)
    settle()
    T_B_C2 = loop.state().T_B_E @ T_E_C_MOUNT
    np.testing.assert_allclose(T_B_C2, T_B_C0, atol=1e-9)  # -X undoes +X: same camera pose
    np.testing.assert_allclose(_readout_tip_mm(m.motion_md()), readout0, atol=1e-9)
