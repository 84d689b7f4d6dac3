"""TriMule robot library: parameters, kinematics, track and deviation, the drilling job, assets.

Plain numpy/scipy; no viser, MuJoCo or `app` imports. Frames and units as in DESIGN.md:
``T_a_b`` is the pose of frame b in frame a, metres and radians inside, mm/deg only at the edges.

Typical use (task pose → every joint, and back)::

    from robot import TriMule
    robot = TriMule()                                  # robot/trimule.toml
    joints = robot.inverse(tool_tip_B, tool_axis_B)    # raises UnreachableError naming the limit
    T_B_E = robot.tool_pose(robot.forward(joints.actuated))
"""

from robot.errors import ParameterError as ParameterError
from robot.errors import RobotError as RobotError
from robot.errors import UnreachableError as UnreachableError
from robot.kinematics import JointState as JointState
from robot.kinematics import SingularityMeasures as SingularityMeasures
from robot.kinematics import TriMule as TriMule
from robot.track import PAPER_CASES as PAPER_CASES
from robot.track import Deviation as Deviation
from robot.track import DeviationBounds as DeviationBounds
