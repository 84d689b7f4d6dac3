"""Operator motion through the teleop loop: deadman, jog, gizmo target, e-stop, and its status line.

Every motion goes through `app.teleop.loop.TeleopLoop` (speed caps, joint limits, deadman); the
session only checks the workflow preconditions (e-stop clear, no long step running, deadman held).
Vectors are in the base frame B, metres and radians.
"""

from __future__ import annotations

import math
import time

import numpy as np

from app.session.steps import Preconditions, StepError


class Motion(Preconditions):
    """Deadman, jog, gizmo, e-stop (see the module docstring)."""

    def set_deadman(self, held: bool) -> None:
        """The UI's enable (deadman): motion only while True. Cleared on every control change."""
        self._deadman = bool(held)
        self.teleop.set_ui_enable(self._deadman)

    def deadman_held(self) -> bool:
        """The UI's enable as the session holds it (False after a reset or a control change)."""
        return self._deadman

    def jog_translate(self, axis: int, step_m: float) -> str:
        """Move the tool tip by ``step_m`` along base axis ``axis`` (0 x_B, 1 y_B, 2 z_B), capped speed."""
        return self._jog("translation_B", axis, step_m)

    def jog_tilt(self, axis: int, angle_rad: float) -> str:
        """Turn the tool axis by ``angle_rad`` about base axis ``axis`` (0 x_B, 1 y_B)."""
        return self._jog("rotation_B", axis, angle_rad)

    def _jog(self, kind: str, axis: int, amount: float) -> str:
        """One jog step of ``amount`` (m or rad) about/along one base axis; ``kind`` is the teleop keyword."""
        self._require_motion("jog")
        v = [0.0, 0.0, 0.0]
        v[axis] = float(amount)
        self.teleop.jog_step(**{kind: v})
        return ""

    def set_gizmo_target(self, T_B_E: np.ndarray) -> None:
        """An absolute tool target from the gizmo (pose of E in B; spin about the tool axis ignored)."""
        self._require_motion("gizmo")
        self.teleop.set_gizmo_pose(T_B_E)

    def estop(self) -> None:
        """Latch the e-stop (any client): motion stops, a running auto-align is aborted."""
        self._abort.set()
        self._estop_pending = True
        self.teleop.estop("operator (UI)")
        self._record("estop", "latched", "")
        self._changed()

    def reset_estop(self) -> str:
        """Clear a latched e-stop; motion then needs the deadman pressed afresh."""
        if not self.estop_latched():
            raise StepError("reset", "estop_latched", "The e-stop is not latched.")
        self.teleop.reset()
        self._estop_pending = False
        self.set_deadman(False)
        self._record("estop", "reset", "")
        self._changed()
        return "E-stop reset. Tick Enable motion (deadman) to move again."

    def wait_until_still(self, timeout: float = 20.0) -> bool:
        """Block until the teleop loop has no pending target and the tool is still (headless use)."""
        t_end = time.monotonic() + timeout
        quiet = 0
        while time.monotonic() < t_end:
            s = self.teleop.state()
            quiet = quiet + 1 if (s.target is None and not s.moving) else 0
            if quiet >= 3:
                return True
            time.sleep(0.02)
        return False

    def motion_md(self) -> str:
        """The motion status line: pose, speed, deadman, e-stop, device, limits."""
        s = self.teleop.state()
        tip = np.asarray(s.tool_tip_B) * 1e3
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, s.tool_axis_B[2]))))
        lines = [
            f"Tool tip in B: ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm · axis tilt {tilt:.1f}° · "
            f"speed {s.tcp_speed * 1e3:.0f}/{s.tcp_speed_cap * 1e3:.0f} mm/s",
            f"Deadman: {'held' if s.deadman_held else 'released'}{' (armed)' if s.armed else ''} · "
            f"E-stop: {'**LATCHED** (' + str(s.estop_reason) + ')' if s.estopped else 'clear'}",
            "SpaceMouse: " + (s.device.message if s.device is not None else "not used"),
        ]
        limits = [x for x in s.limits_hit if x not in ("deadman",)]
        if limits:
            lines.append("Limited by: " + ", ".join(limits))
        if s.messages:
            lines.append("Last: " + s.messages[-1])
        return "  \n".join(lines)
