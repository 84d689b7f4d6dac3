"""The fixed-rate teleop loop: input -> command -> limits -> closed-form IK -> state.

Every tick (100 Hz by default):

1. poll the SpaceMouse (draining its reports) and evaluate the deadman and the e-stop;
2. resolve the command stream (SpaceMouse / jog velocity, or a gizmo / jog-step target);
3. turn it into a desired 5-DOF pose in B, with the tool-tip speed and tool-axis turn rate capped;
4. solve the closed-form IK and check the joint limits, the workspace, the joint speeds and the
   singularity guards; a step that fails is shortened by bisection to the last feasible pose,
   with a message naming the limit;
5. publish an immutable `TeleopState`.

Nothing moves unless the deadman is armed and the e-stop is clear; velocity input older than the
watchdog counts as zero, and a tick that comes later than the watchdog moves nothing.

The loop is one object used two ways: tests call `step` (or `run_ticks`) synchronously with an
injected `ManualClock`; the app calls `start` to run it in a background thread on the monotonic
clock, and uses the thread-safe setters and `state`/`subscribe` from its UI thread.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from app.input import vec3
from app.input.axismap import TABLE_I, AxisMap
from app.input.commands import CommandStream, JogCommand, JogStep, ResolvedCommand
from app.input.recording import SessionRecorder
from app.input.spacemouse import DeviceStatus, SpaceMouse, SpaceMouseSample
from app.input.vec3 import Vec3
from app.teleop.config import TeleopConfig, check_tcp_speed
from app.teleop.state import TeleopState
from robot.errors import UnreachableError
from robot.kinematics import JointState, TriMule

log = logging.getLogger(__name__)

_MAX_MESSAGES = 12
_TARGET_REACHED_M = 1e-7
_TARGET_REACHED_RAD = 1e-7
# The singularity measures cost ~0.2 ms (scipy rotations); they change slowly with the passive
# joints, so they are recomputed only after this much passive-joint motion (rad or m) and only
# when the last value is within twice its threshold. See `_singularity_ok`.
_SINGULARITY_RECHECK = 0.005


_SPIN_S = 0.0008


def _sleep_until(deadline: float, spin: bool) -> None:
    """Sleep to ``deadline`` (perf_counter s). Without real-time scheduling, plain sleep wakes up to
    a few ms late on a loaded VM, so the last 0.8 ms is spent yielding in a loop (other threads
    still run); with SCHED_FIFO the wake-up is already within ~0.1 ms and no spin is needed."""
    remaining = deadline - time.perf_counter()
    if not spin:
        if remaining > 0.0:
            time.sleep(remaining)
        return
    if remaining > _SPIN_S:
        time.sleep(remaining - _SPIN_S)
    while time.perf_counter() < deadline:
        time.sleep(0)


def _try_realtime(priority: int | None) -> bool:
    """Ask SCHED_FIFO for the calling thread; False when not allowed or not on Linux."""
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return False
    return True


class ManualClock:
    """A clock for tests and replay: time moves only when told (s)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def set(self, t: float) -> None:
        self.t = float(t)


class TeleopLoop:
    """Safe real-time teleoperation of one TriMule in its base frame B.

    Args:
        robot: kinematics (default parameters when None).
        config: rates, caps, deadman and watchdog settings.
        spacemouse: the SpaceMouse driver, e.g. ``SpaceMouse()`` for real hidapi; None runs with
            UI input only.
        axis_map: SpaceMouse axes -> motion in B (Table I by default).
        clock: monotonic seconds; inject a `ManualClock` to step deterministically.
        start_joints: initial joint state (default: home); must be within the joint limits.
        recorder: records every input event and tick for deterministic replay.

    Thread safety: every public method may be called from any thread; a single lock serialises
    them against the tick, so an input set between two ticks takes effect at the next one.
    """

    def __init__(
        self,
        robot: TriMule | None = None,
        config: TeleopConfig | None = None,
        *,
        spacemouse: SpaceMouse | None = None,
        axis_map: AxisMap = TABLE_I,
        clock: Callable[[], float] = time.monotonic,
        start_joints: JointState | None = None,
        recorder: SessionRecorder | None = None,
    ) -> None:
        self.robot = robot or TriMule()
        self.config = config or TeleopConfig()
        self.spacemouse = spacemouse
        self.clock = clock
        self.recorder = recorder
        self._lock = threading.RLock()
        self._commands = CommandStream(axis_map, watchdog_s=self.config.watchdog_s)
        self._tcp_cap = self.config.max_tcp_speed

        joints = start_joints or self.robot.home()
        self.robot.check_joint_limits(joints)  # UnreachableError names the joint: refuse to start
        T = self.robot.tool_pose(joints)
        self._tip: Vec3 = vec3.vec(T[:3, 3])
        self._axis: Vec3 = vec3.unit(vec3.vec(T[:3, 2]))
        self._joints = joints
        self._sing_ref = self._measure_singularity(joints)
        self._pending_sing: tuple[float, float, float, float, float] | None = None
        self._detail: dict[str, str] = {}  # limit name -> the IK's explanation, for messages

        self._tick = 0
        self._ui_enable = False
        self._ui_enable_t = -math.inf
        self._held_prev = False
        self._armed = self.config.deadman == "off"
        self._estop_reason: str | None = None
        self._messages: deque[str] = deque(maxlen=_MAX_MESSAGES)
        self._last_limits: tuple[str, ...] = ()
        self._device_message = ""
        self._subscribers: list[Callable[[TeleopState], None]] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # (scheduled, actual) perf_counter start of each threaded tick, for jitter figures
        self.tick_times: deque[tuple[float, float]] = deque(maxlen=100_000)
        self.realtime = False  # True once the loop thread got SCHED_FIFO
        if recorder is not None:
            recorder.header(
                rate_hz=self.config.rate_hz,
                spacemouse=spacemouse is not None,
                start_joints=dataclasses.asdict(joints),
            )
        self._state = self._snapshot(self.clock(), 0.0, 0.0, (), ResolvedCommand("idle"), None, False)

    # ------------------------------------------------------------------ public API (any thread)

    def state(self) -> TeleopState:
        """The latest snapshot (immutable; safe to keep)."""
        return self._state

    def subscribe(self, callback: Callable[[TeleopState], None]) -> Callable[[], None]:
        """Call ``callback(state)`` after every tick, from the loop's thread; keep it short.

        Returns:
            A function that unsubscribes.
        """
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def set_jog(
        self,
        linear_B: Sequence[float] = (0.0, 0.0, 0.0),
        angular_B: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> bool:
        """Hold-to-jog: velocity fractions of the caps in B, each clamped to [-1, 1]. Resend at
        least every `TeleopConfig.watchdog_s` while the key is held; send zeros on release.

        Returns:
            False if a value was not finite (the jog is then zero).
        """
        with self._lock:
            now = self.clock()
            self._record(now, "jog", linear_B=list(linear_B), angular_B=list(angular_B))
            ok = self._commands.push_jog(JogCommand(tuple(linear_B), tuple(angular_B)), now)  # type: ignore[arg-type]
            if not ok:
                self._message("jog command rejected: not finite")
            return ok

    def jog_step(
        self,
        translation_B: Sequence[float] = (0.0, 0.0, 0.0),
        rotation_B: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> bool:
        """Incremental jog: move the tool tip by ``translation_B`` (m) and turn the tool axis by
        the rotation vector ``rotation_B`` (rad), both in B, at capped speed while the deadman is
        held. Steps add up on a pending target."""
        with self._lock:
            now = self.clock()
            self._record(now, "jog_step", translation_B=list(translation_B), rotation_B=list(rotation_B))
            ok = self._commands.push_jog_step(
                JogStep(tuple(translation_B), tuple(rotation_B)),  # type: ignore[arg-type]
                self._tip,
                self._axis,
            )
            if not ok:
                self._message("jog step rejected: not finite")
            return ok

    def set_gizmo_target(self, tool_tip_B: Sequence[float], tool_axis_B: Sequence[float]) -> bool:
        """Absolute target (tool tip in m, tool axis) in B, e.g. from a viser transform gizmo."""
        with self._lock:
            now = self.clock()
            tip = [float(x) for x in tool_tip_B]
            axis = [float(x) for x in tool_axis_B]
            self._record(now, "gizmo", tool_tip_B=tip, tool_axis_B=axis)
            ok = self._commands.push_target(tip, axis, "gizmo")
            if not ok:
                self._message("gizmo target rejected: not finite, or zero tool axis")
            return ok

    def set_gizmo_pose(self, T_B_E: np.ndarray) -> bool:
        """`set_gizmo_target` from a 4x4 pose of E in B (its z axis is the tool axis; the spin
        about it is ignored, the task being 5-DOF)."""
        T = np.asarray(T_B_E, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_B_E must be 4x4, got shape {T.shape}")
        return self.set_gizmo_target(T[:3, 3], T[:3, 2])

    def clear_target(self) -> None:
        with self._lock:
            self._record(self.clock(), "clear_target")
            self._commands.clear_target()

    def set_ui_enable(self, held: bool) -> None:
        """The UI's deadman (enable) button: True while held. With `ui_enable_timeout_s` set,
        re-send True at least that often."""
        with self._lock:
            now = self.clock()
            self._record(now, "enable", held=bool(held))
            self._ui_enable = bool(held)
            self._ui_enable_t = now

    def estop(self, reason: str = "operator") -> None:
        """Trip the e-stop: motion stops at once, every pending input is dropped, and it stays
        latched until `reset`."""
        with self._lock:
            self._record(self.clock(), "estop", reason=reason)
            self._latch(reason)

    def reset(self) -> bool:
        """Clear a latched e-stop. Motion then needs the deadman pressed afresh.

        Returns:
            True if an e-stop was cleared.
        """
        with self._lock:
            self._record(self.clock(), "reset")
            if self._estop_reason is None:
                return False
            self._estop_reason = None
            self._armed = self.config.deadman == "off"
            self._message("e-stop reset; press the enable to move")
            return True

    def set_tcp_speed_cap(self, m_per_s: float) -> None:
        """Change the tool-tip speed cap at run time (m/s, at most 0.25 m/s).

        Raises:
            ValueError: above the ISO 10218-1 ceiling, not positive or not finite.
        """
        cap = check_tcp_speed(m_per_s)
        with self._lock:
            self._record(self.clock(), "speed_cap", m_per_s=cap)
            self._tcp_cap = cap

    # ------------------------------------------------------------------ running

    def step(self, dt: float | None = None) -> TeleopState:
        """Run one tick now (on ``clock()``), integrating ``dt`` seconds (default: one period).

        Never raises: an internal failure latches the e-stop with the reason.
        """
        with self._lock:
            try:
                state = self._tick_locked(dt)
            except Exception as exc:  # a bug must stop the robot, not the loop
                log.exception("teleop tick failed")
                self._latch(f"internal error: {type(exc).__name__}: {exc}")
                state = self._snapshot(self.clock(), 0.0, 0.0, ("estop",), ResolvedCommand("idle"), None, False)
            self._state = state
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(state)
            except Exception:
                log.exception("teleop subscriber failed")
        return state

    def run_ticks(self, n: int, dt: float | None = None) -> TeleopState:
        """Step ``n`` ticks synchronously; with a `ManualClock`, advance it by ``dt`` first."""
        dt = self.config.period if dt is None else dt
        state = self._state
        for _ in range(n):
            if isinstance(self.clock, ManualClock):
                self.clock.advance(dt)
            state = self.step(dt)
        return state

    def start(self) -> None:
        """Run the loop in a daemon thread at `TeleopConfig.rate_hz` (real clock expected)."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="teleop-loop", daemon=True)
            self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the thread (the robot holds its pose) and release the SpaceMouse."""
        self._stop.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        self._thread = None
        if self.spacemouse is not None:
            with self._lock:
                self.spacemouse.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> TeleopLoop:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        self.realtime = _try_realtime(self.config.realtime_priority)
        if not self.realtime and self.config.realtime_priority is not None:
            with self._lock:
                self._message("teleop loop runs at normal priority (SCHED_FIFO not permitted)")
        period = self.config.period
        next_t = time.perf_counter()
        last = self.clock()
        while not self._stop.is_set():
            self.tick_times.append((next_t, time.perf_counter()))
            now = self.clock()
            self.step(now - last)
            last = now
            next_t += period
            _sleep_until(next_t, spin=not self.realtime)
            if time.perf_counter() - next_t > period:
                next_t = time.perf_counter()  # fell behind: skip, never burst to catch up

    # ------------------------------------------------------------------ the tick

    def _tick_locked(self, dt: float | None) -> TeleopState:
        cfg = self.config
        now = self.clock()
        dt = cfg.period if dt is None else float(dt)
        if not (math.isfinite(dt) and dt >= 0.0):
            dt = 0.0
        self._record(now, "tick", dt=dt)
        self._tick += 1
        hits: list[str] = []

        sample: SpaceMouseSample | None = None
        if self.spacemouse is not None:
            sample = self.spacemouse.poll(now)
            self._commands.push_spacemouse(sample)
            if sample.status.message != self._device_message:
                self._device_message = sample.status.message
                self._message(sample.status.message)
            if sample.lost:
                hits.append("device_lost")
                self._armed = cfg.deadman == "off"
            if sample.buttons & cfg.estop_buttons:
                self._latch("SpaceMouse e-stop button")

        held = self._deadman_held(now, sample)
        if cfg.deadman == "off":
            self._armed = self._estop_reason is None
        elif not held:
            self._armed = False
        elif not self._held_prev and self._estop_reason is None:
            self._armed = True  # a fresh press; a press held through a fault does not count
        self._held_prev = held

        command = self._commands.resolve(now)
        if command.stale:
            hits.append("watchdog")
        dt_move = min(dt, cfg.period * cfg.max_step_periods)
        tip0, axis0 = self._tip, self._axis
        if self._estop_reason is not None:
            hits.append("estop")
        elif command.kind == "idle":
            pass
        elif not self._armed:
            hits.append("deadman")
        elif dt > cfg.watchdog_s:
            hits.append("watchdog")
            self._message(f"watchdog: {dt * 1e3:.0f} ms since the last tick; motion held")
        elif dt_move > 0.0:
            joints_before = self._joints
            desired = self._desired(command, dt_move, hits)
            if desired is not None:
                self._move(desired[0], desired[1], dt_move, hits)
            if command.kind == "target" and command.target is not None:
                t = command.target
                if desired is not None and self._joints is joints_before:
                    # No joint moved: the limits are deterministic, so the next tick would be the
                    # same. Drop the target instead of leaving it pending forever.
                    self._commands.clear_target()
                    self._message(
                        f"{t.source} target out of reach ({', '.join(hits)}): stopped at the last feasible pose"
                    )
                elif (
                    vec3.norm(vec3.sub(t.tool_tip_B, self._tip)) < _TARGET_REACHED_M
                    and vec3.angle_between(t.tool_axis_B, self._axis) < _TARGET_REACHED_RAD
                ):
                    self._commands.clear_target()
                    self._message(f"{t.source} target reached")

        moved = vec3.norm(vec3.sub(self._tip, tip0))
        turned = vec3.angle_between(axis0, self._axis)
        tcp_speed = moved / dt if dt > 0.0 else 0.0
        ang_speed = turned / dt if dt > 0.0 else 0.0
        limits = tuple(dict.fromkeys(hits))
        for name in limits:
            if name not in self._last_limits:
                text = self._limit_message(name)
                if text:
                    self._message(text)
        self._last_limits = limits
        return self._snapshot(now, tcp_speed, ang_speed, limits, command, sample, held)

    def _deadman_held(self, now: float, sample: SpaceMouseSample | None) -> bool:
        cfg = self.config
        if cfg.deadman == "off":
            return True
        button = False
        if sample is not None and sample.buttons:
            button = bool(sample.buttons & cfg.deadman_buttons) if cfg.deadman_buttons is not None else True
        ui = self._ui_enable and (cfg.ui_enable_timeout_s is None or now - self._ui_enable_t <= cfg.ui_enable_timeout_s)
        if cfg.deadman == "spacemouse":
            return button
        if cfg.deadman == "ui":
            return ui
        return button or ui

    def _desired(self, command: ResolvedCommand, dt: float, hits: list[str]) -> tuple[Vec3, Vec3] | None:
        """The capped desired pose for this tick, or None for no motion."""
        v_cap, w_cap = self._tcp_cap, self.config.max_angular_speed
        k = self._axis
        if command.kind == "velocity":
            v = vec3.scale(command.linear, v_cap)
            w = vec3.scale(command.angular, w_cap)
            w = vec3.sub(w, vec3.scale(k, vec3.dot(w, k)))  # spin about the tool axis is free
            if vec3.norm(v) > v_cap * (1.0 + 1e-12):
                hits.append("tcp_speed")
                v = vec3.clip_norm(v, v_cap)
            if vec3.norm(w) > w_cap * (1.0 + 1e-12):
                hits.append("angular_speed")
                w = vec3.clip_norm(w, w_cap)
            d_tip, rv = vec3.scale(v, dt), vec3.scale(w, dt)
        else:
            assert command.target is not None
            d_tip = vec3.clip_norm(vec3.sub(command.target.tool_tip_B, self._tip), v_cap * dt)
            rv = vec3.clip_norm(vec3.rotvec_between(k, command.target.tool_axis_B), w_cap * dt)
        if d_tip == (0.0, 0.0, 0.0) and vec3.norm(rv) == 0.0:
            return None
        tip, axis = vec3.add(self._tip, d_tip), vec3.rotate(k, rv)
        if not (vec3.finite(tip) and vec3.finite(axis)):
            return None
        return tip, axis

    # ------------------------------------------------------------------ limits

    def _move(self, tip_d: Vec3, axis_d: Vec3, dt: float, hits: list[str]) -> None:
        """Go to the desired pose, or as far toward it as every limit allows."""
        joints, why = self._feasible(tip_d, axis_d, dt)
        if joints is not None:
            self._accept(tip_d, axis_d, joints)
            return
        hits.append(why)
        tip0, axis0 = self._tip, self._axis
        d_tip, rv = vec3.sub(tip_d, tip0), vec3.rotvec_between(axis0, axis_d)
        lo, hi = 0.0, 1.0
        best: tuple[Vec3, Vec3, JointState] | None = None
        for _ in range(self.config.bisection_steps):
            s = 0.5 * (lo + hi)
            tip, axis = vec3.add(tip0, vec3.scale(d_tip, s)), vec3.rotate(axis0, vec3.scale(rv, s))
            j, _ = self._feasible(tip, axis, dt)
            if j is not None:
                lo, best = s, (tip, axis, j)
            else:
                hi = s
        if best is not None:
            self._accept(*best)
            return
        if why == "joint_speed.C" and abs(self._joints.A) < self.config.wrist_slew_below:
            self._wrist_slew(tip_d, axis_d, dt)

    def _wrist_slew(self, tip_d: Vec3, axis_d: Vec3, dt: float) -> None:
        """Near A = 0 a small tilt can need a large C jump; turn C toward it at C's speed limit,
        keeping the tool tip still and the tool axis (nearly, by |sin A| * dC) still."""
        try:
            goal = self.robot.inverse(tip_d, axis_d, C_previous=self._joints.C)
        except UnreachableError:
            return
        j0 = self._joints
        dc_max = self.robot.params.joint_speed.C * dt * (1.0 - 1e-9)  # just inside the check
        c_new = j0.C + max(-dc_max, min(dc_max, goal.C - j0.C))
        sA, cA = math.sin(j0.A), math.cos(j0.A)
        if abs(sA) < 1e-9:
            axis = self._axis
        else:  # same A, new C, in the current platform frame P: k_B = Rx(theta1) Ry(theta2) k_P
            kx, ky, kz = sA * math.sin(c_new), -sA * math.cos(c_new), cA
            c2, s2 = math.cos(j0.theta2), math.sin(j0.theta2)
            ux, uy, uz = c2 * kx + s2 * kz, ky, -s2 * kx + c2 * kz
            c1, s1 = math.cos(j0.theta1), math.sin(j0.theta1)
            axis = vec3.unit((ux, c1 * uy - s1 * uz, s1 * uy + c1 * uz))
        j, _ = self._feasible(self._tip, axis, dt, C_previous=c_new)
        if j is not None:
            self._accept(self._tip, axis, j)

    def _feasible(
        self, tip: Vec3, axis: Vec3, dt: float, *, C_previous: float | None = None
    ) -> tuple[JointState | None, str]:
        """The joint state for a candidate pose if it passes every check, else (None, limit)."""
        j0 = self._joints
        # The caps again: cheap, and they hold for every candidate, including the wrist slew.
        if vec3.norm(vec3.sub(tip, self._tip)) > self._tcp_cap * dt * (1.0 + 1e-9):
            return None, "tcp_speed"
        if vec3.angle_between(axis, self._axis) > self.config.max_angular_speed * dt * (1.0 + 1e-9):
            return None, "angular_speed"
        try:
            j = self.robot.inverse(tip, axis, C_previous=j0.C if C_previous is None else C_previous)
        except UnreachableError as exc:
            self._detail[exc.limit] = str(exc)
            return None, exc.limit
        speed = self.robot.params.joint_speed
        for name, now_v, prev_v, limit in (
            ("rho1", j.rho1, j0.rho1, speed.rho),
            ("rho2", j.rho2, j0.rho2, speed.rho),
            ("rho3", j.rho3, j0.rho3, speed.rho),
            ("A", j.A, j0.A, speed.A),
            ("C", j.C, j0.C, speed.C),
        ):
            if abs(now_v - prev_v) > limit * dt * (1.0 + 1e-9):
                return None, f"joint_speed.{name}"
        why = self._singularity_ok(j)
        if why:
            return None, why
        return j, ""

    def _measure_singularity(self, j: JointState) -> tuple[float, float, float, float, float]:
        m = self.robot.singularity_measures(j)
        return (j.theta1, j.theta2, j.l, m.planar, m.ups_authority)

    def _singularity_ok(self, j: JointState) -> str:
        """'' if the pose keeps clear of the planar and UPS singularities, else the limit name.

        A pose below a threshold passes if it is no closer than the current one (backing out)."""
        cfg = self.config
        t1, t2, l, planar, ups = self._sing_ref
        near = max(abs(j.theta1 - t1), abs(j.theta2 - t2), abs(j.l - l)) < _SINGULARITY_RECHECK
        if near and planar >= 2.0 * cfg.min_planar_singularity and ups >= 2.0 * cfg.min_ups_authority:
            return ""  # the measures cannot have halved over so small a move
        cand = self._measure_singularity(j)
        if cand[3] < cfg.min_planar_singularity and cand[3] < planar:
            return "singularity.planar"
        if cand[4] < cfg.min_ups_authority and cand[4] < ups:
            return "singularity.ups"
        self._pending_sing = cand
        return ""

    def _accept(self, tip: Vec3, axis: Vec3, joints: JointState) -> None:
        self._tip, self._axis, self._joints = tip, vec3.unit(axis), joints
        pending = self._pending_sing
        if pending is not None and pending[:3] == (joints.theta1, joints.theta2, joints.l):
            self._sing_ref = pending
        self._pending_sing = None

    # ------------------------------------------------------------------ helpers

    def _limit_message(self, name: str) -> str:
        """The operator message when a limit starts acting ('' for those that speak for
        themselves: the deadman, the e-stop and a lost device have their own messages)."""
        if name in ("deadman", "estop", "device_lost"):
            return ""
        if name == "tcp_speed":
            return f"tool-tip speed capped at {self._tcp_cap * 1e3:.0f} mm/s"
        if name == "angular_speed":
            return f"tool-axis turn rate capped at {math.degrees(self.config.max_angular_speed):.0f} deg/s"
        if name == "watchdog":
            return f"watchdog: input older than {self.config.watchdog_s * 1e3:.0f} ms counts as zero"
        if name.startswith("joint_speed."):
            return f"{name[12:]} at its joint speed limit: step shortened"
        if name.startswith("singularity."):
            return f"clamped at the last feasible pose: too close to the {name[12:]} singularity"
        return f"clamped at the last feasible pose: {self._detail.get(name, name)}"

    def _latch(self, reason: str) -> None:
        if self._estop_reason is None:
            self._message(f"E-STOP: {reason}")
        self._estop_reason = self._estop_reason or reason
        self._armed = False
        self._commands.clear()

    def _message(self, text: str) -> None:
        self._messages.append(text)

    def _record(self, t: float, ev: str, **fields: Any) -> None:
        if self.recorder is not None:
            self.recorder.record(t, ev, **fields)

    def _snapshot(
        self,
        now: float,
        tcp_speed: float,
        ang_speed: float,
        limits: tuple[str, ...],
        command: ResolvedCommand,
        sample: SpaceMouseSample | None,
        held: bool,
    ) -> TeleopState:
        device: DeviceStatus | None = None
        if self.spacemouse is not None:
            device = sample.status if sample is not None else self.spacemouse.status
        return TeleopState(
            t=now,
            tick=self._tick,
            tool_tip_B=self._tip,
            tool_axis_B=self._axis,
            joints=self._joints,
            tcp_speed=tcp_speed,
            angular_speed=ang_speed,
            tcp_speed_cap=self._tcp_cap,
            limits_hit=limits,
            messages=tuple(self._messages),
            source=command.source if command.kind != "idle" else "none",
            command=command.kind,
            deadman_held=held,
            armed=self._armed,
            estopped=self._estop_reason is not None,
            estop_reason=self._estop_reason,
            device=device,
            target=self._commands.target,
            robot=self.robot,
        )
