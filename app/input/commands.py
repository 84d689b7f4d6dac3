"""Operator commands from every input device, merged into one command stream.

Three kinds of input feed the teleop loop:

* **velocity** (rate) input: the SpaceMouse, and hold-to-jog keys or buttons (`JogCommand`).
  Values are fractions in [-1, 1] of the loop's speed caps, in B. They must stay fresh: a
  velocity older than the watchdog (100 ms) counts as zero, so a lost connection or a stalled
  sender can never keep the robot moving.
* **absolute targets**: a pose from the viser transform gizmo (`PoseTarget`), reached at capped
  speed while the deadman is held.
* **incremental jogs** (`JogStep`): "move 1 mm along +X_B"; turned into a target relative to the
  pending target (so repeated clicks add up) or, with none pending, to the current pose.

Priority: a non-zero fresh velocity input wins and cancels any pending target (the operator took
over); otherwise a pending target is approached; otherwise the stream is idle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from app.input import vec3
from app.input.axismap import TABLE_I, AxisMap
from app.input.spacemouse import SpaceMouseSample
from app.input.vec3 import Vec3

Source = Literal["none", "spacemouse", "jog", "gizmo", "jog_step"]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class JogCommand:
    """Hold-to-jog velocity in B; resend at least every watchdog period (e.g. at 20 Hz) while held.

    Attributes:
        linear_B: translation rate along x_B, y_B, z_B, as fractions of the TCP speed cap.
        angular_B: rotation rate about x_B, y_B, z_B, as fractions of the angular speed cap (the
            part about the tool axis is dropped by the loop).
    """

    linear_B: Vec3 = ZERO3
    angular_B: Vec3 = ZERO3


@dataclass(frozen=True)
class JogStep:
    """Incremental jog.

    Attributes:
        translation_B: tool-tip displacement in B, m.
        rotation_B: rotation vector (axis * angle, rad) in B applied to the tool axis.
    """

    translation_B: Vec3 = ZERO3
    rotation_B: Vec3 = ZERO3


@dataclass(frozen=True)
class PoseTarget:
    """An absolute 5-DOF target: tool tip (m) and unit tool axis in B."""

    tool_tip_B: Vec3
    tool_axis_B: Vec3
    source: Source = "gizmo"


@dataclass(frozen=True)
class ResolvedCommand:
    """What the stream asks of the loop for one tick.

    Attributes:
        kind: ``idle``, ``velocity`` (``linear``/``angular`` fractions) or ``target``.
        source: the input that produced it.
        stale: a non-zero velocity input was dropped by the watchdog this tick.
    """

    kind: Literal["idle", "velocity", "target"]
    source: Source = "none"
    linear: Vec3 = ZERO3
    angular: Vec3 = ZERO3
    target: PoseTarget | None = None
    stale: bool = False


IDLE = ResolvedCommand("idle")


def _fractions(v: Sequence[float]) -> Vec3 | None:
    """Three finite numbers clamped to [-1, 1], or None when any is not finite."""
    if len(v) != 3:
        return None
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        return None
    if not vec3.finite(out):
        return None
    return tuple(max(-1.0, min(1.0, x)) for x in out)  # type: ignore[return-value]


class CommandStream:
    """Latest input from each device, resolved into one command per tick.

    Not thread-safe by itself: the teleop loop calls it under its lock.

    Args:
        axis_map: SpaceMouse axes -> B (Table I by default).
        watchdog_s: velocity input older than this counts as zero.
    """

    def __init__(self, axis_map: AxisMap = TABLE_I, *, watchdog_s: float = 0.1) -> None:
        self.axis_map = axis_map
        self.watchdog_s = watchdog_s
        self._sm_lin, self._sm_ang = ZERO3, ZERO3
        self._sm_t: float | None = None
        self._jog = JogCommand()
        self._jog_t: float | None = None
        self._target: PoseTarget | None = None

    @property
    def target(self) -> PoseTarget | None:
        return self._target

    def push_spacemouse(self, sample: SpaceMouseSample) -> None:
        self._sm_lin, self._sm_ang = self.axis_map.apply(sample.axes)
        self._sm_t = sample.t_last_motion

    def push_jog(self, jog: JogCommand, now: float) -> bool:
        """Set the hold-to-jog velocity; returns False (and keeps zero) for non-finite input."""
        lin, ang = _fractions(jog.linear_B), _fractions(jog.angular_B)
        if lin is None or ang is None:
            self._jog, self._jog_t = JogCommand(), None
            return False
        self._jog, self._jog_t = JogCommand(lin, ang), now
        return True

    def push_target(self, tool_tip_B: Sequence[float], tool_axis_B: Sequence[float], source: Source = "gizmo") -> bool:
        """Set an absolute target; returns False for a non-finite tip or a zero/non-finite axis."""
        try:
            tip, axis = vec3.vec(tool_tip_B), vec3.vec(tool_axis_B)
        except (TypeError, ValueError):
            return False
        n = vec3.norm(axis)
        if not (vec3.finite(tip) and math.isfinite(n)) or n < 1e-9:
            return False
        self._target = PoseTarget(tip, vec3.scale(axis, 1.0 / n), source)
        return True

    def push_jog_step(self, step: JogStep, tool_tip_B: Vec3, tool_axis_B: Vec3) -> bool:
        """Add an incremental jog to the pending target, or to the given current pose."""
        try:
            d, r = vec3.vec(step.translation_B), vec3.vec(step.rotation_B)
        except (TypeError, ValueError):
            return False
        if not (vec3.finite(d) and math.isfinite(vec3.norm(r))):
            return False  # |r| can overflow to inf even when every component is finite
        base = self._target
        tip, axis = (base.tool_tip_B, base.tool_axis_B) if base else (tool_tip_B, tool_axis_B)
        return self.push_target(vec3.add(tip, d), vec3.rotate(axis, r), "jog_step")

    def clear_target(self) -> None:
        self._target = None

    def clear(self) -> None:
        """Forget every input (after an e-stop, so nothing resumes on reset)."""
        self._sm_lin, self._sm_ang, self._sm_t = ZERO3, ZERO3, None
        self._jog, self._jog_t = JogCommand(), None
        self._target = None

    def _fresh(self, t: float | None, now: float) -> bool:
        return t is not None and now - t <= self.watchdog_s

    def resolve(self, now: float) -> ResolvedCommand:
        """The command for the tick at ``now`` (s, the loop clock)."""
        stale = False
        lin, ang = ZERO3, ZERO3
        sources: list[Source] = []
        for t, v, w, name in (
            (self._sm_t, self._sm_lin, self._sm_ang, "spacemouse"),
            (self._jog_t, self._jog.linear_B, self._jog.angular_B, "jog"),
        ):
            if v == ZERO3 and w == ZERO3:
                continue
            if not self._fresh(t, now):
                stale = True
                continue
            lin, ang = vec3.add(lin, v), vec3.add(ang, w)
            sources.append(name)  # type: ignore[arg-type]
        if sources:
            self._target = None  # the operator took over
            return ResolvedCommand("velocity", sources[0], lin, ang, stale=stale)
        if self._target is not None:
            return ResolvedCommand("target", self._target.source, target=self._target, stale=stale)
        return ResolvedCommand("idle", stale=stale)
