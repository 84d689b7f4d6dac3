"""The teleop loop stepped synchronously: Table I, caps, deadman, e-stop, watchdog, hot-plug,
workspace clamping, targets, and the thread-safe API in a real background thread."""

from __future__ import annotations

import math
import threading
import time

import pytest

from app.input.reports import encode_axes, encode_buttons
from app.input.spacemouse import SpaceMouse
from app.input.transport import FakeHidBackend
from app.input.vec3 import angle_between, norm, sub
from app.teleop import TCP_SPEED_CEILING, ManualClock, TeleopConfig, TeleopLoop
from robot.kinematics import TriMule

FULL = 350


def rig(start_joints=None, **config):
    backend, device = FakeHidBackend.single(0x046D, 0xC626)  # SpaceNavigator, split reports
    clock = ManualClock()
    loop = TeleopLoop(
        config=TeleopConfig(**config), spacemouse=SpaceMouse(backend), clock=clock, start_joints=start_joints
    )
    return loop, device


def drive(loop, device, t=(0, 0, 0), r=(0, 0, 0), ticks=1):
    state = loop.state()
    for _ in range(ticks):
        device.send(*encode_axes(t, r))  # the device streams while deflected
        state = loop.run_ticks(1)
    return state


def test_table_i_axis0_pushes_along_plus_y_axis2_along_minus_z_axis5_nothing():
    loop, device = rig()
    loop.set_ui_enable(True)
    tip0, k0 = loop.state().tool_tip_B, loop.state().tool_axis_B
    s = drive(loop, device, t=(FULL, 0, 0), ticks=20)
    d = sub(s.tool_tip_B, tip0)
    assert d[1] == pytest.approx(0.05 * 0.2, rel=1e-9)  # full deflection = the 50 mm/s cap
    assert abs(d[0]) < 1e-12 and abs(d[2]) < 1e-12 and s.tool_axis_B == k0

    tip1 = s.tool_tip_B
    s = drive(loop, device, t=(0, 0, FULL), ticks=20)
    d = sub(s.tool_tip_B, tip1)
    assert d[2] == pytest.approx(-0.01, rel=1e-9) and abs(d[0]) < 1e-12 and abs(d[1]) < 1e-12

    tip2, k2 = s.tool_tip_B, s.tool_axis_B
    s = drive(loop, device, r=(0, 0, FULL), ticks=50)
    assert s.tool_tip_B == tip2 and s.tool_axis_B == k2 and s.tcp_speed == 0.0


def test_table_i_axes_3_and_4_tilt_the_tool_axis_about_y_and_x():
    # From a vertical tool axis (home is tilted since issue 20): there a turn about x_B or y_B has
    # no component about the tool axis (the free spin the loop removes), so it keeps the axis's
    # component along that base axis exactly.
    vertical = TriMule().inverse((0.0, 0.0, 1.75), (0.0, 0.0, 1.0))
    loop, device = rig(vertical)
    loop.set_ui_enable(True)
    k0 = loop.state().tool_axis_B
    s = drive(loop, device, r=(0, FULL, 0), ticks=100)  # (Rx, Ry, Rz): device axis 4 deflected
    # axis 4 -> rotation about +X_B: z turns toward -y
    assert s.tool_axis_B[1] - k0[1] < -0.05 and abs(s.tool_axis_B[0] - k0[0]) < 1e-6
    loop2, device2 = rig(vertical)
    loop2.set_ui_enable(True)
    s = drive(loop2, device2, r=(FULL, 0, 0), ticks=100)  # axis 3 -> rotation about +Y_B
    assert s.tool_axis_B[0] - k0[0] > 0.05 and abs(s.tool_axis_B[1] - k0[1]) < 1e-6
    assert s.angular_speed <= math.radians(20.0) * (1 + 1e-9)


def test_speed_caps_hold_for_combined_inputs():
    loop, device = rig(max_tcp_speed=0.02)
    loop.set_ui_enable(True)
    for _ in range(30):
        loop.set_jog((1.0, 1.0, -1.0), (1.0, 1.0, 0.0))
        s = drive(loop, device, t=(FULL, FULL, FULL), r=(FULL, FULL, 0))
        assert s.tcp_speed <= 0.02 * (1 + 1e-9)
        assert s.angular_speed <= math.radians(20.0) * (1 + 1e-9)
    assert "tcp_speed" in s.limits_hit
    with pytest.raises(ValueError, match="0.25"):
        TeleopConfig(max_tcp_speed=0.3)
    with pytest.raises(ValueError, match="ISO 10218-1"):
        loop.set_tcp_speed_cap(TCP_SPEED_CEILING * 1.01)
    loop.set_tcp_speed_cap(0.01)
    assert drive(loop, device, t=(FULL, 0, 0)).tcp_speed == pytest.approx(0.01)


def test_no_motion_without_the_deadman_and_button_deadman():
    loop, device = rig()
    s = drive(loop, device, t=(FULL, 0, 0), ticks=10)
    assert s.tcp_speed == 0.0 and "deadman" in s.limits_hit and not s.armed

    loop, device = rig(deadman="spacemouse", deadman_buttons=frozenset({0}))
    loop.set_ui_enable(True)  # does not count in this mode
    assert drive(loop, device, t=(FULL, 0, 0), ticks=3).tcp_speed == 0.0
    device.send(encode_buttons({1}))  # the wrong button
    assert drive(loop, device, t=(FULL, 0, 0), ticks=3).tcp_speed == 0.0
    device.send(encode_buttons({0}))
    assert drive(loop, device, t=(FULL, 0, 0), ticks=3).tcp_speed > 0.0
    device.send(encode_buttons(set()))
    assert drive(loop, device, t=(FULL, 0, 0), ticks=1).tcp_speed == 0.0


def test_ui_enable_heartbeat_lapses():
    loop, device = rig(ui_enable_timeout_s=0.05)
    loop.set_ui_enable(True)
    assert drive(loop, device, t=(FULL, 0, 0), ticks=3).tcp_speed > 0.0
    s = drive(loop, device, t=(FULL, 0, 0), ticks=5)  # no re-send for 50 ms
    assert s.tcp_speed == 0.0 and not s.deadman_held


def test_unplug_mid_motion_stops_within_one_tick_and_resumes_only_after_replug_and_repress():
    loop, device = rig()
    loop.set_ui_enable(True)
    assert drive(loop, device, t=(FULL, 0, 0), ticks=10).tcp_speed > 0.0
    device.send(*encode_axes((FULL, 0, 0), (0, 0, 0)))
    device.unplug()
    s = loop.run_ticks(1)  # the very next tick
    assert s.tcp_speed == 0.0 and "device_lost" in s.limits_hit and not s.armed
    assert s.device.state == "absent"
    for _ in range(50):
        assert drive(loop, device, t=(FULL, 0, 0)).tcp_speed == 0.0
    device.replug()
    for _ in range(200):  # back (noticed within 2 s), deflected, enable still held: no motion
        s = drive(loop, device, t=(FULL, 0, 0))
        assert s.tcp_speed == 0.0
    assert s.device.state == "connected" and "deadman" in s.limits_hit
    loop.set_ui_enable(False)
    drive(loop, device)
    loop.set_ui_enable(True)
    assert drive(loop, device, t=(FULL, 0, 0), ticks=2).tcp_speed > 0.0


def test_estop_latches_until_reset_and_reset_needs_a_fresh_press():
    loop, device = rig()
    loop.set_ui_enable(True)
    loop.set_gizmo_target((0.0, 0.05, 1.75), (0.0, 0.0, 1.0))
    assert loop.run_ticks(2).tcp_speed > 0.0
    loop.estop("test")
    s = drive(loop, device, t=(FULL, 0, 0), ticks=20)
    assert s.estopped and s.estop_reason == "test" and s.tcp_speed == 0.0 and "estop" in s.limits_hit
    assert s.target is None  # pending input dropped: nothing resumes on reset
    loop.set_jog((1.0, 0, 0))
    assert loop.run_ticks(1).tcp_speed == 0.0
    assert loop.reset() and not loop.reset()
    loop.set_jog((1.0, 0, 0))
    assert loop.run_ticks(1).tcp_speed == 0.0  # enable held through the e-stop: not enough
    loop.set_ui_enable(False)
    loop.run_ticks(1)
    loop.set_ui_enable(True)
    loop.set_jog((1.0, 0, 0))
    assert loop.run_ticks(1).tcp_speed > 0.0


def test_estop_button():
    loop, device = rig(estop_buttons=frozenset({1}))
    loop.set_ui_enable(True)
    device.send(encode_buttons({1}))
    assert drive(loop, device, t=(FULL, 0, 0)).estopped


def test_watchdog_zeroes_stale_jog_and_holds_after_a_stalled_tick():
    loop, _ = rig()
    loop.set_ui_enable(True)
    loop.set_jog((0.0, 1.0, 0.0))
    speeds = [loop.run_ticks(1).tcp_speed for _ in range(15)]
    assert all(v > 0 for v in speeds[:10]) and all(v == 0 for v in speeds[11:])
    assert "watchdog" in loop.state().limits_hit
    loop.set_jog((0.0, 1.0, 0.0))
    loop.clock.advance(0.15)
    s = loop.step(0.15)  # the loop itself was late by more than the watchdog
    assert s.tcp_speed == 0.0 and "watchdog" in s.limits_hit


def test_workspace_edge_clamps_at_the_last_feasible_pose_with_a_message():
    loop, device = rig(max_tcp_speed=0.25)
    loop.set_ui_enable(True)
    s = drive(loop, device, t=(FULL, 0, 0), ticks=400)  # +Y_B for 1 m worth of motion
    ws = loop.robot.params.workspace
    assert "workspace.radius" in s.limits_hit
    assert any("clamped at the last feasible pose: workspace.radius" in m for m in s.messages)
    assert ws.radius - 0.002 < math.hypot(*s.tool_tip_B[:2]) <= ws.radius
    loop.robot.check_joint_limits(s.joints)
    back = drive(loop, device, t=(-FULL, 0, 0), ticks=2)
    assert back.tcp_speed > 0.0 and "workspace.radius" not in back.limits_hit


def test_gizmo_target_reached_and_velocity_input_takes_over():
    loop, device = rig()
    loop.set_ui_enable(True)
    target_tip, target_axis = (0.01, -0.02, 1.72), (math.sin(0.1), 0.0, math.cos(0.1))
    assert loop.set_gizmo_target(target_tip, target_axis)
    for _ in range(300):
        s = loop.run_ticks(1)
        assert s.tcp_speed <= 0.05 * (1 + 1e-9)
        if s.target is None:
            break
    assert norm(sub(s.tool_tip_B, target_tip)) < 1e-6
    assert angle_between(s.tool_axis_B, target_axis) < 1e-6
    assert any("target reached" in m for m in s.messages)
    assert not loop.set_gizmo_target((math.nan, 0, 1.7), (0, 0, 1))
    assert not loop.set_gizmo_target((0, 0, 1.7), (0, 0, 0))
    loop.set_gizmo_target((0.0, 0.1, 1.75), (0, 0, 1))
    s = drive(loop, device, t=(0, 0, FULL), ticks=1)
    assert s.source == "spacemouse" and s.target is None


def test_jog_steps_accumulate_on_the_pending_target():
    loop, _ = rig(deadman="off")
    tip0 = loop.state().tool_tip_B
    for _ in range(3):
        assert loop.jog_step((0.0, 0.001, 0.0))
    assert loop.state().tool_tip_B == tip0  # nothing moves before a tick
    s = loop.run_ticks(20)
    assert s.tool_tip_B[1] == pytest.approx(tip0[1] + 0.003, abs=1e-9) and s.target is None
    assert not loop.jog_step((math.inf, 0, 0))
    assert not loop.set_jog((math.nan, 0, 0))


def test_singularity_guard_refuses_steps_closer_than_the_threshold():
    probe = TeleopLoop()
    planar0 = probe.robot.singularity_measures(probe.robot.home()).planar
    loop, _ = rig(deadman="off", min_planar_singularity=planar0 + 1e-3)
    blocked = 0
    for direction in ((1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1)):
        loop = TeleopLoop(config=loop.config, clock=ManualClock())
        prev = planar0
        for _ in range(5):
            loop.set_jog(direction)
            s = loop.run_ticks(1)
            planar = loop.robot.singularity_measures(s.joints).planar
            assert planar >= min(prev, loop.config.min_planar_singularity) - 1e-9
            prev = planar
        blocked += "singularity.planar" in s.limits_hit
    assert blocked >= 1


def test_background_thread_api():
    loop = TeleopLoop(config=TeleopConfig(rate_hz=200.0))
    seen: list[int] = []
    got = threading.Event()

    def on_state(state):
        seen.append(state.tick)
        if state.tcp_speed > 0:
            got.set()

    unsubscribe = loop.subscribe(on_state)
    with loop:
        assert loop.running
        loop.set_ui_enable(True)
        deadline = time.monotonic() + 2.0
        while not got.is_set() and time.monotonic() < deadline:
            loop.set_jog((0.0, 1.0, 0.0))
            got.wait(0.02)
        assert got.is_set()
        unsubscribe()
        n = len(seen)
        tick0 = loop.state().tick
        later = threading.Event()  # three ticks after the e-stop: an event, not a sleep
        stop_watching = loop.subscribe(lambda st: later.set() if st.estopped and st.tick >= tick0 + 3 else None)
        loop.estop("thread test")
        assert later.wait(5.0)
        stop_watching()
        assert loop.state().estopped and loop.state().tcp_speed == 0.0
        assert len(seen) == n  # the unsubscribed callback saw none of them
    assert not loop.running
    s = loop.state()
    assert s.tool_tip_B[1] > 0.0 and s.T_B_E.shape == (4, 4)
    assert s.T_B_E[:3, 3] == pytest.approx(s.tool_tip_B, abs=1e-9)


def test_unreachable_gizmo_target_stops_at_the_edge_and_is_dropped():
    loop, _ = rig(deadman="off", max_tcp_speed=0.25)
    loop.set_gizmo_target((0.0, 0.9, 1.75), (0.0, 0.0, 1.0))  # 0.4 m past the workspace radius
    for _ in range(400):
        s = loop.run_ticks(1)
        if s.target is None:
            break
    assert s.target is None and any("out of reach" in m for m in s.messages)
    assert loop.robot.params.workspace.radius - 0.002 < s.tool_tip_B[1] <= 0.5
    loop.robot.check_joint_limits(s.joints)
