"""The configurable axis map (Table I by default) and the command stream."""

from __future__ import annotations

import math

import pytest

from app.input.axismap import TABLE_I, AxisBinding, AxisMap
from app.input.commands import CommandStream, JogCommand, JogStep
from app.input.spacemouse import DeviceStatus, SpaceMouseSample


def test_table_i_default():
    assert TABLE_I.to_config() == {"0": "+y", "1": "+x", "2": "-z", "3": "+ry", "4": "+rx", "5": "none"}
    for axis, (v, w) in {
        0: ((0, 1, 0), (0, 0, 0)),
        1: ((1, 0, 0), (0, 0, 0)),
        2: ((0, 0, -1), (0, 0, 0)),
        3: ((0, 0, 0), (0, 1, 0)),
        4: ((0, 0, 0), (1, 0, 0)),
        5: ((0, 0, 0), (0, 0, 0)),
    }.items():
        axes = [0.0] * 6
        axes[axis] = 1.0
        assert TABLE_I.apply(axes) == (v, w), axis


def test_config_overrides_and_errors_name_the_key():
    m = AxisMap.from_config({"5": "-rz", "0": "-x"})
    assert m.bindings[5] == AxisBinding("rz", -1.0) and m.bindings[1] == TABLE_I.bindings[1]
    assert m.apply([0.5, 0, 0, 0, 0, 1.0]) == ((-0.5, 0.0, 0.0), (0.0, 0.0, -1.0))
    assert AxisMap.from_config(m.to_config()) == m
    with pytest.raises(ValueError, match=r"axis_map\.7"):
        AxisMap.from_config({"7": "+x"})
    with pytest.raises(ValueError, match=r"axis_map\.2: 'up'"):
        AxisMap.from_config({"2": "up"})
    with pytest.raises(ValueError, match="6 bindings"):
        AxisMap((AxisBinding("x"),))


def _sample(axes, t):
    return SpaceMouseSample(axes=tuple(axes), status=DeviceStatus("connected"), t_last_motion=t)


def test_stream_priority_watchdog_and_sanitising():
    s = CommandStream(watchdog_s=0.1)
    assert s.resolve(0.0).kind == "idle"
    assert s.push_target((0, 0, 1.7), (0, 0, 2.0))
    assert s.target.tool_axis_B == (0.0, 0.0, 1.0)
    assert s.resolve(0.0).kind == "target"
    s.push_spacemouse(_sample([1.0, 0, 0, 0, 0, 0], 0.0))
    c = s.resolve(0.05)
    assert (c.kind, c.source, c.linear) == ("velocity", "spacemouse", (0.0, 1.0, 0.0))
    assert s.target is None  # the operator took over
    c = s.resolve(0.2)  # the last SpaceMouse motion report is 200 ms old
    assert c.kind == "idle" and c.stale
    assert s.push_jog(JogCommand((3.0, -3.0, 0.5)), 1.0)
    assert s.resolve(1.0).linear == (1.0, -1.0, 0.5)  # clamped to the caps
    assert not s.push_jog(JogCommand((math.nan, 0.0, 0.0)), 1.0)
    assert s.resolve(1.0).kind == "idle"  # a rejected jog is zero, not the previous one
    assert not s.push_target((math.inf, 0, 0), (0, 0, 1))
    assert not s.push_jog_step(JogStep(rotation_B=(1e308, 1e308, 0.0)), (0, 0, 1.7), (0, 0, 1))


def test_jog_steps_add_up():
    s = CommandStream()
    s.push_jog_step(JogStep((0.001, 0, 0)), (0.0, 0.0, 1.7), (0.0, 0.0, 1.0))
    s.push_jog_step(JogStep((0.001, 0, 0), (0.0, 0.1, 0.0)), (9.0, 9.0, 9.0), (1.0, 0.0, 0.0))
    t = s.target
    assert t.source == "jog_step" and t.tool_tip_B == pytest.approx((0.002, 0.0, 1.7))
    assert t.tool_axis_B == pytest.approx((math.sin(0.1), 0.0, math.cos(0.1)))
