"""`trimule bench` figures for the teleop loop.

* ``teleop_loop_hz``: the highest sustained tick rate of the whole chain, SpaceMouse report bytes
  -> parse -> axis map -> limits -> closed-form IK -> state snapshot (with the FK pose ``T_B_E``
  read), ticks run back to back on a manual clock.
* ``teleop_jitter_p99_ms``: the loop running in its own thread at 100 Hz on the real clock
  (``time.sleep`` pacing, SCHED_FIFO when permitted, else a sub-millisecond yield-spin at the
  end), p99 of how late each tick
  starts against its fixed 10 ms schedule; ``teleop_interval_jitter_p99_ms`` is p99 of
  |tick interval - 10 ms|.
"""

from __future__ import annotations

import math
import time

import numpy as np

from app.input.reports import encode_axes
from app.input.spacemouse import SpaceMouse
from app.input.transport import FakeHidBackend
from app.teleop.config import TeleopConfig
from app.teleop.loop import ManualClock, TeleopLoop


def _throughput(seconds: float) -> tuple[float, float]:
    """Ticks per second back to back, and the median tick time in microseconds."""
    backend, device = FakeHidBackend.single()
    clock = ManualClock()
    loop = TeleopLoop(spacemouse=SpaceMouse(backend), clock=clock)
    loop.set_ui_enable(True)
    dt = 0.001
    durations = []
    n = 0
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        # A slow circle of full-scale-ish deflections: the robot keeps moving inside the workspace.
        phase = 2.0 * math.pi * n / 4000.0
        device.send(*encode_axes((int(300 * math.cos(phase)), int(300 * math.sin(phase)), 0), (0, 0, 0)))
        clock.advance(dt)
        t0 = time.perf_counter()
        state = loop.step(dt)
        _ = state.T_B_E
        durations.append(time.perf_counter() - t0)
        n += 1
    total = float(np.sum(durations))
    return n / total, float(np.median(durations)) * 1e6


def _jitter(seconds: float, rate_hz: float = 100.0) -> tuple[float, float, bool]:
    """For the threaded loop, in ms: p99 of how late each tick starts against its fixed schedule,
    and p99 of |tick interval - period| (which counts one late tick twice)."""
    loop = TeleopLoop(config=TeleopConfig(rate_hz=rate_hz))
    loop.set_ui_enable(True)
    loop.start()
    t_end = time.monotonic() + seconds
    sign = 1.0
    while time.monotonic() < t_end:
        loop.set_jog((0.5 * sign, 0.0, 0.0))  # keep it moving, like an operator's UI
        time.sleep(0.03)
        if loop.state().tool_tip_B[0] > 0.05 or loop.state().tool_tip_B[0] < -0.05:
            sign = -sign
    loop.stop()
    times = np.asarray(loop.tick_times)[1:]  # the first tick includes thread start-up
    late_ms = (times[:, 1] - times[:, 0]) * 1e3
    interval_ms = np.abs(np.diff(times[:, 1]) - 1.0 / rate_hz) * 1e3
    return float(np.percentile(late_ms, 99)), float(np.percentile(interval_ms, 99)), loop.realtime


def bench_teleop(quick: bool) -> dict[str, float]:
    """The teleop figures; about 6 s, or about 2.3 s with ``quick``."""
    hz, tick_us = _throughput(0.3 if quick else 1.0)
    p99, interval_p99, realtime = _jitter(2.0 if quick else 5.0)
    return {
        "teleop_loop_hz": hz,
        "teleop_tick_median_us": tick_us,
        "teleop_jitter_p99_ms": p99,
        "teleop_interval_jitter_p99_ms": interval_p99,
        "teleop_realtime_priority": float(realtime),  # 1.0: the loop thread ran SCHED_FIFO
    }


if __name__ == "__main__":
    import json

    print(json.dumps(bench_teleop(quick=False), indent=2))
