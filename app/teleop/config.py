"""Teleop loop settings: rate, speed caps, deadman, watchdog, singularity guards.

Units: m, rad, s; speeds in m/s and rad/s. Every limit is checked here once, with a message that
names the field, so the loop itself never meets a nonsensical configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

# The manual-mode (reduced speed) ceiling of ISO 10218-1 for the tool centre point: no setting,
# API call or input can make the tool tip move faster than this.
TCP_SPEED_CEILING = 0.25  # m/s

DeadmanMode = Literal["either", "spacemouse", "ui", "off"]


@dataclass(frozen=True)
class TeleopConfig:
    """Settings of `TeleopLoop`.

    Attributes:
        rate_hz: fixed loop rate (100 Hz, twice the paper's 50 Hz).
        max_tcp_speed: tool-tip speed cap, m/s (default 50 mm/s; at most `TCP_SPEED_CEILING`).
        max_angular_speed: cap on how fast the tool axis turns, rad/s (rotation about the tool
            axis itself is free in the 5-DOF task and bounded by the joint speeds instead).
        watchdog_s: velocity input older than this counts as zero; a tick later than this after
            the previous one moves nothing.
        deadman: which enable allows motion: a SpaceMouse button, the UI's enable, either, or
            ``off`` (simulation only). After a device loss, an e-stop reset or a release, motion
            needs the enable pressed again (a fresh rising edge).
        deadman_buttons: SpaceMouse button codes that count as the enable (None: any button).
        estop_buttons: SpaceMouse button codes that trip the e-stop (none by default).
        ui_enable_timeout_s: if set, the UI's enable lapses unless re-sent this often (a
            heartbeat, so a frozen browser cannot hold it); None keeps it as a level.
        max_step_periods: a late tick integrates at most this many periods of motion.
        min_planar_singularity, min_ups_authority: the loop refuses steps that take either
            singularity measure of `TriMule.singularity_measures` below these values, m (steps
            that raise it are allowed, so the robot can always back out).
        wrist_slew_below: near the wrist singularity (|A| below this, rad) a tilt that needs a C
            jump faster than C's joint speed first turns C at its speed limit, keeping the tool
            still; rotation about the tool axis is free, so this is a legal 5-DOF motion.
        bisection_steps: resolution of "clamp at the last feasible pose" (2^-n of the step).
        realtime_priority: SCHED_FIFO priority asked for the loop's thread (Linux; needs root,
            CAP_SYS_NICE or an rtprio limit, else the loop runs at normal priority and says so in
            `TeleopLoop.realtime`). Measured on a 2-core VM under load 5: p99 lateness of a 10 ms
            sleep loop 12 ms at normal priority, 0.1 ms with SCHED_FIFO. None: never ask.
    """

    rate_hz: float = 100.0
    max_tcp_speed: float = 0.05
    max_angular_speed: float = math.radians(20.0)
    watchdog_s: float = 0.1
    deadman: DeadmanMode = "either"
    deadman_buttons: frozenset[int] | None = None
    estop_buttons: frozenset[int] = frozenset()
    ui_enable_timeout_s: float | None = None
    max_step_periods: float = 2.0
    min_planar_singularity: float = 0.05
    min_ups_authority: float = 0.05
    wrist_slew_below: float = math.radians(3.0)
    bisection_steps: int = 8
    realtime_priority: int | None = 10

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"teleop.{name} = {getattr(self, name)!r}: {why}")

        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 10_000.0):
            raise bad("rate_hz", "must be within 1..10000 Hz")
        check_tcp_speed(self.max_tcp_speed, "teleop.max_tcp_speed")
        if not (math.isfinite(self.max_angular_speed) and 0.0 < self.max_angular_speed <= math.pi):
            raise bad("max_angular_speed", "must be within (0, pi] rad/s")
        if not (math.isfinite(self.watchdog_s) and 0.0 < self.watchdog_s <= 1.0):
            raise bad("watchdog_s", "must be within (0, 1] s")
        if self.deadman not in ("either", "spacemouse", "ui", "off"):
            raise bad("deadman", "must be one of either, spacemouse, ui, off")
        if self.ui_enable_timeout_s is not None and not self.ui_enable_timeout_s > 0.0:
            raise bad("ui_enable_timeout_s", "must be positive or None")
        if not 1.0 <= self.max_step_periods <= 10.0:
            raise bad("max_step_periods", "must be within 1..10")
        if self.min_planar_singularity < 0.0 or self.min_ups_authority < 0.0:
            raise ValueError("teleop singularity thresholds must be >= 0")
        if not 0.0 <= self.wrist_slew_below < math.radians(30.0):
            raise bad("wrist_slew_below", "must be within [0, 30 deg)")
        if not 1 <= self.bisection_steps <= 30:
            raise bad("bisection_steps", "must be within 1..30")
        if self.realtime_priority is not None and not 1 <= self.realtime_priority <= 99:
            raise bad("realtime_priority", "must be within 1..99 (SCHED_FIFO) or None")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


def check_tcp_speed(value: float, name: str = "tcp speed cap") -> float:
    """``value`` if it is a valid TCP speed cap (m/s), else ValueError naming ``name``."""
    if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 < value <= TCP_SPEED_CEILING):
        raise ValueError(
            f"{name} = {value!r} m/s: must be > 0 and at most {TCP_SPEED_CEILING} m/s (ISO 10218-1 manual-mode ceiling)"
        )
    return float(value)
