"""Joint targets through the identified model: the compensated drilling path.

The controller's IK is the nominal closed form (`robot.kinematics.TriMule.inverse`). To make the
identified robot put its tool tip and tool axis where asked, the target handed to the nominal IK
is pre-distorted by the model's error at the current joints, and the step is repeated::

    q_{k+1} = IK_nominal( t* - (t_model(q_k) - t_nominal(q_k)),  k* - (k_model(q_k) - k_nominal(q_k)) )

The model's error changes by ~1e-3 of a joint step (sub-millimetre errors over metre levers), so
the fixed point converges by about three orders of magnitude per iteration.

Frames: B (base), E (tool tip, z_E the tool axis). Metres and radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.identification.model import IdentificationModel
from robot.kinematics import JointState


@dataclass(frozen=True)
class CompensatedTarget:
    """Joint targets for one task pose through the identified model.

    Attributes:
        joints: the joint state to command (from the nominal IK of the pre-distorted target).
        T_B_E_model: the tool pose the identified model predicts for those joints (4x4).
        tip_error: |predicted tip - requested tip|, m, after the iterations.
        axis_error: angle between predicted and requested tool axes, rad.
        iterations: fixed-point iterations used.
    """

    joints: JointState
    T_B_E_model: np.ndarray
    tip_error: float
    axis_error: float
    iterations: int


def compensated_joints(
    model: IdentificationModel,
    delta: np.ndarray,
    tool_tip_B: np.ndarray,
    tool_axis_B: np.ndarray,
    *,
    C_previous: float | None = None,
    tolerance: float = 1e-9,
    max_iterations: int = 10,
) -> CompensatedTarget:
    """Joints that put the identified robot's tool tip at ``tool_tip_B`` with axis ``tool_axis_B``.

    Raises:
        robot.errors.UnreachableError: the pre-distorted target is out of the nominal IK's reach.
    """
    tip_target = np.asarray(tool_tip_B, dtype=float)
    axis_target = np.asarray(tool_axis_B, dtype=float) / np.linalg.norm(tool_axis_B)
    nominal = model.nominal
    tip, axis = tip_target.copy(), axis_target.copy()
    joints = nominal.inverse(tip, axis, C_previous=C_previous)
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        T_model = model.tool_pose(joints.actuated, delta, seed=joints)
        T_nominal = nominal.tool_pose(joints)
        tip_error = float(np.linalg.norm(T_model[:3, 3] - tip_target))
        cos = float(np.clip(T_model[:3, 2] @ axis_target, -1.0, 1.0))
        axis_error = float(np.arccos(cos))
        if tip_error < tolerance and axis_error < tolerance:
            break
        tip = tip_target - (T_model[:3, 3] - T_nominal[:3, 3])
        axis = axis_target - (T_model[:3, 2] - T_nominal[:3, 2])
        # The controller will solve the commanded pose with the PATH's previous C, not this
        # iteration's: near A = 0 the two wrist branches (A, C) and (-A, C + pi) reach the same
        # axis, and a correction made on one branch is wrong on the other (0.9 mm in the study).
        joints = nominal.inverse(tip, axis / np.linalg.norm(axis), C_previous=C_previous)
    T_model = model.tool_pose(joints.actuated, delta, seed=joints)
    return CompensatedTarget(
        joints=joints,
        T_B_E_model=T_model,
        tip_error=float(np.linalg.norm(T_model[:3, 3] - tip_target)),
        axis_error=float(np.arccos(np.clip(T_model[:3, 2] @ axis_target, -1.0, 1.0))),
        iterations=iterations,
    )
