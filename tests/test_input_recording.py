"""Recording an input session and replaying it deterministically."""

from __future__ import annotations

import json
import random

import pytest

from app.input.recording import (
    RecordingHidBackend,
    SessionFormatError,
    SessionRecorder,
    load_session,
)
from app.input.reports import encode_axes, encode_buttons
from app.input.spacemouse import SpaceMouse
from app.input.transport import FakeHidBackend
from app.teleop import ManualClock, TeleopLoop, replay_session


def _record(path, ticks=600, seed=3):
    rng = random.Random(seed)
    backend, device = FakeHidBackend.single(0x046D, 0xC626)
    recorder = SessionRecorder(path)
    clock = ManualClock()
    loop = TeleopLoop(spacemouse=SpaceMouse(RecordingHidBackend(backend, recorder)), clock=clock, recorder=recorder)
    states = []
    loop.set_ui_enable(True)
    for i in range(ticks):
        if rng.random() < 0.7:
            t = tuple(rng.randint(-350, 350) for _ in range(3))
            r = tuple(rng.randint(-350, 350) for _ in range(3))
            device.send(*encode_axes(t, r))
        if rng.random() < 0.02:
            device.send(encode_buttons({0}), b"\x01\x02")  # a button and a malformed report
        if i == 200:
            device.unplug()
        if i == 260:
            device.replug()
        if i in (300, 301):
            loop.set_ui_enable(i == 301)
        if i == 400:
            loop.set_gizmo_target((0.02, 0.01, 1.74), (0.0, 0.1, 1.0))
            loop.jog_step((0.0, 0.0, -0.002))
        if i == 500:
            loop.estop("demo")
            loop.reset()
            loop.set_jog((0.0, 0.5, 0.0))
        clock.advance(0.01)
        states.append(loop.step())
    recorder.close()
    return states


def test_replay_reproduces_every_state_exactly(tmp_path):
    path = tmp_path / "session.jsonl"
    live = _record(path)
    assert max(s.tcp_speed for s in live) > 0.0 and any("device_lost" in s.limits_hit for s in live)
    replayed = replay_session(path)
    assert len(replayed) == len(live)
    for a, b in zip(live, replayed, strict=True):
        assert (a.tick, a.tool_tip_B, a.tool_axis_B, a.joints) == (b.tick, b.tool_tip_B, b.tool_axis_B, b.joints)
        assert (a.limits_hit, a.armed, a.estopped, a.source) == (b.limits_hit, b.armed, b.estopped, b.source)
        assert a.device == b.device


def test_session_file_format(tmp_path):
    path = tmp_path / "s.jsonl"
    _record(path, ticks=30)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert lines[0]["ev"] == "header" and lines[0]["format"] == "trimule.input"
    kinds = {line["ev"] for line in lines}
    assert {"tick", "hid.enumerate", "hid.open", "hid.read", "enable"} <= kinds
    reads = [bytes.fromhex(line["data"]) for line in lines if line["ev"] == "hid.read" and line.get("data")]
    assert reads[0][0] in (1, 2, 3)  # raw report bytes, byte-exact
    events = load_session(path)
    assert events[1].t == 0.0 and events[-1].ev in ("tick", "hid.read")


def test_bad_files_and_divergence_are_reported(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"t": 0, "ev": "tick", "dt": 0.01}\n')
    with pytest.raises(SessionFormatError, match="header"):
        load_session(bad)
    path = tmp_path / "s.jsonl"
    _record(path, ticks=50)
    events = [e for e in load_session(path) if not (e.ev == "hid.read" and e.t > 0.2)]
    with pytest.raises(SessionFormatError, match="replay"):
        replay_session(events)
