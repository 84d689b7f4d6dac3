"""Soak: 30,000 ticks (10 min of the 50 Hz loop; ``TRIMULE_SOAK_TICKS`` for more) of random adversarial
input never break a cap or a limit, never raise and never produce a non-finite pose."""

from __future__ import annotations

import math
import os
import random
import struct

from app.input.reports import encode_buttons
from app.input.spacemouse import SpaceMouse
from app.input.transport import FakeHidBackend
from app.input.vec3 import angle_between, finite, norm, sub
from app.teleop import ManualClock, TeleopConfig, TeleopLoop

TICKS = int(os.environ.get("TRIMULE_SOAK_TICKS", "30000"))
EXTREMES = (0, 1, -1, 350, -350, 351, 5000, -5000, 32767, -32768)
WEIRD = (math.nan, math.inf, -math.inf, 1e308, -1e308, 2.0, -7.0, 0.0, 1.0, -1.0)


def _axis_count(rng: random.Random) -> int:
    return rng.choice(EXTREMES) if rng.random() < 0.5 else rng.randint(-400, 400)


def _adversarial_report(rng: random.Random, combined: bool) -> bytes:
    r = rng.random()
    if r < 0.55:  # full deflection and out-of-range counts
        n = 6 if combined else 3
        rid = 1 if combined else rng.choice((1, 2))
        return bytes([rid]) + struct.pack(f"<{n}h", *(_axis_count(rng) for _ in range(n)))
    if r < 0.65:
        return encode_buttons({c for c in range(8) if rng.random() < 0.3}, rng.choice((1, 2, 4)))
    if r < 0.8:  # short / malformed reports of known IDs
        return bytes([rng.choice((1, 2, 3, 0x17))]) + rng.randbytes(rng.randint(0, 5))
    return rng.randbytes(rng.randint(0, 70))  # garbage of any length, any ID


def _weird3(rng: random.Random, scale: float) -> tuple[float, float, float]:
    return tuple(  # type: ignore[return-value]
        rng.choice(WEIRD) if rng.random() < 0.2 else rng.uniform(-scale, scale) for _ in range(3)
    )


def test_soak_adversarial_input_never_breaks_a_limit():
    rng = random.Random(20260505)
    backend, device = FakeHidBackend.single(0x256F, 0xC62E)  # combined reports ...
    backend2, device2 = FakeHidBackend.single(0x046D, 0xC626)  # ... and split ones
    backend.devices += backend2.devices
    config = TeleopConfig()
    clock = ManualClock()
    loop = TeleopLoop(config=config, spacemouse=SpaceMouse(backend), clock=clock)
    robot = loop.robot
    speed = robot.params.joint_speed
    period = config.period
    prev = loop.state()
    moved_ticks = 0
    limits_seen: set[str] = set()
    loop.set_ui_enable(True)
    # A pool of adversarial reports per layout, drawn from at random (generating fresh ones
    # each tick would cost more than the loop under test).
    pools = {c: [_adversarial_report(rng, c) for _ in range(5000)] for c in (True, False)}

    for tick in range(TICKS):
        dev = device if device.plugged else device2
        combined = dev is device
        # ---- the device: bursts, stalls, malformed reports, unplug/replug, read errors
        r = rng.random()
        if r < 0.6:
            i, n = rng.randrange(4900), rng.choice((1, 1, 2, 3, 80))
            dev.send(*pools[combined][i : i + n])
        elif r < 0.6005:
            device.unplug() if device.plugged else device.replug()
        elif r < 0.601:
            dev.fail_next_reads(rng.randint(1, 3))
        elif r < 0.61 and tick % 500 < 50:
            pass  # part of a stall: no reports for a while
        # ---- the UI: jog, gizmo, jog steps, enable, e-stop, speed cap, with NaN/inf and huge values
        r = rng.random()
        if r < 0.05:
            loop.set_jog(_weird3(rng, 1.5), _weird3(rng, 1.5))
        elif r < 0.06:
            loop.set_gizmo_target(_weird3(rng, 2.5), _weird3(rng, 1.0))
        elif r < 0.07:
            loop.jog_step(_weird3(rng, 0.05), _weird3(rng, 0.5))
        elif r < 0.09:
            loop.set_ui_enable(rng.random() < 0.8)
        elif r < 0.0905:
            loop.estop("soak")
        elif r < 0.095:
            loop.reset()
        elif r < 0.096:
            loop.set_tcp_speed_cap(rng.choice((0.01, 0.05, 0.25)))
        # ---- the clock: normal ticks, jitter, zero dt, late ticks and long stalls
        r = rng.random()
        dt = period if r < 0.9 else rng.choice((0.0, 0.5 * period, 2.5 * period, 0.3, 1e-6))
        clock.advance(dt)
        state = loop.step(dt)

        assert finite(state.tool_tip_B) and finite(state.tool_axis_B), tick
        assert abs(norm(state.tool_axis_B) - 1.0) < 1e-9
        assert state.estop_reason is None or not state.estop_reason.startswith("internal"), state.estop_reason
        robot.check_joint_limits(state.joints)  # raises if any joint is past its limit
        step = norm(sub(state.tool_tip_B, prev.tool_tip_B))
        turn = angle_between(prev.tool_axis_B, state.tool_axis_B)
        j, j0 = state.joints, prev.joints
        if dt == 0.0:
            assert step == 0.0 and turn == 0.0
        else:
            assert step <= state.tcp_speed_cap * dt * (1 + 1e-9) + 1e-15, (tick, step / dt)
            assert state.tcp_speed_cap <= 0.25
            assert turn <= config.max_angular_speed * dt * (1 + 1e-6) + 1e-12, (tick, turn / dt)
            for a, b, limit in (
                (j.rho1, j0.rho1, speed.rho),
                (j.rho2, j0.rho2, speed.rho),
                (j.rho3, j0.rho3, speed.rho),
                (j.A, j0.A, speed.A),
                (j.C, j0.C, speed.C),
            ):
                assert abs(a - b) <= limit * dt * (1 + 1e-6) + 1e-12, tick
        if step > 0.0 or turn > 0.0:
            moved_ticks += 1
            assert state.armed and not state.estopped
        limits_seen.update(state.limits_hit)
        prev = state

    assert all(math.isfinite(x) for x in prev.T_B_E.ravel())
    # the soak must really have exercised motion and the guards, not idled behind the deadman
    assert moved_ticks > TICKS // 10, moved_ticks
    assert {"estop", "deadman", "watchdog", "device_lost"} <= limits_seen, limits_seen
