"""The teleop loop's published state: one immutable snapshot per tick."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from app.input.commands import PoseTarget, Source
from app.input.spacemouse import DeviceStatus
from app.input.vec3 import Vec3
from robot.kinematics import JointState, TriMule


@dataclass(frozen=True)
class TeleopState:
    """Everything a renderer or the workflow needs, in B (m, rad, s).

    Attributes:
        t: loop-clock time of the tick, s.
        tick: tick count since start.
        tool_tip_B, tool_axis_B: the commanded (and, by closed-form IK, exact) 5-DOF pose.
        joints: every joint for that pose, always within the joint limits.
        tcp_speed, angular_speed: achieved tool-tip speed (m/s) and tool-axis turn rate (rad/s)
            over the last tick.
        tcp_speed_cap: the cap in force, m/s.
        limits_hit: names of what limited or stopped motion this tick: ``estop``, ``deadman``,
            ``watchdog``, ``device_lost``, ``tcp_speed``, ``angular_speed``, a joint or workspace
            limit (``rho3``, ``workspace.radius``, ...), ``joint_speed.<joint>``,
            ``singularity.planar``, ``singularity.ups``.
        messages: the most recent operator messages, oldest first.
        source, command: the input that drove this tick and its kind.
        deadman_held: the enable is held now; armed: motion is allowed (held, pressed afresh after
            any fault, no e-stop).
        device: SpaceMouse status (None when the loop runs without one).
    """

    t: float
    tick: int
    tool_tip_B: Vec3
    tool_axis_B: Vec3
    joints: JointState
    tcp_speed: float
    angular_speed: float
    tcp_speed_cap: float
    limits_hit: tuple[str, ...]
    messages: tuple[str, ...]
    source: Source
    command: Literal["idle", "velocity", "target"]
    deadman_held: bool
    armed: bool
    estopped: bool
    estop_reason: str | None
    device: DeviceStatus | None
    target: PoseTarget | None
    robot: TriMule = field(repr=False, compare=False)

    @cached_property
    def T_B_E(self) -> np.ndarray:
        """Tool-tip frame E in B (4x4), by forward kinematics from ``joints``; computed on first
        access only, because the loop itself does not need it."""
        return self.robot.tool_pose(self.joints)

    @property
    def moving(self) -> bool:
        return self.tcp_speed > 0.0 or self.angular_speed > 0.0
