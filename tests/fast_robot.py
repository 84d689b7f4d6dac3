"""A faster robot for the session tests that only wait on its moves.

The robot programs (guide, auto-align, Add views) move through the teleop loop in real time, at
its caps (50 mm/s, 20°/s by default): most of a workflow test's wall time is that wait. These
caps stay inside the robot's joint speeds (`robot/trimule.toml`, struts 0.25 m/s, A 90°/s, C
180°/s) and under `TCP_SPEED_CEILING`; the speed-cap behaviour itself is tested at the defaults
(`tests/test_teleop*.py`, the gizmo browser test).
"""

import math

from app.teleop.config import TeleopConfig

FAST_TELEOP = TeleopConfig(max_tcp_speed=0.2, max_angular_speed=math.radians(60.0))
