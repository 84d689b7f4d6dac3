"""Posing the generated URDF (`assets/trimule.urdf`) from a `robot.kinematics.JointState`.

The URDF is an open tree (URDF cannot close loops); its movable joints carry the names of the
`JointState` fields, passive ones included, so the closed-form IK fills in every one of them:

``base_link`` (frame B, machine frame, fixed to the carriage)
  ├─ ``theta1`` revolute x_B ─ ``swing_link`` (frame L, the three-in-one base link)
  │    ├─ ``theta2`` revolute y_L at b3 ─ ``limb3`` ─ ``l`` prismatic z ─ ``platform`` (frame P)
  │    │    ├─ fixed ─ ``platform_a1``, ``platform_a2`` (RPR hinge points a_i), ``platform_s`` (s_P)
  │    │    └─ ``C`` revolute z_P at W = P + d_w z_P ─ ``wrist_c`` ─ ``A`` revolute x ─ ``wrist_a``
  │    │         └─ fixed (L_t along z) ─ ``tool`` (frame E) ─ fixed T_E_C ─ ``camera`` (frame C)
  │    ├─ ``phi1`` revolute y_L at B1 ─ ``rpr1_cylinder`` ─ ``rho1`` prismatic z ─ ``rpr1_rod`` (origin at the rod tip)
  │    └─ ``phi2`` revolute y_L at B2 ─ ``rpr2_cylinder`` ─ ``rho2`` prismatic z ─ ``rpr2_rod``
  └─ ``ups_alpha`` revolute x_B at u0 ─ ``ups_cross`` ─ ``ups_beta`` revolute y ─ ``ups_cylinder``
       ─ ``rho3`` prismatic z ─ ``ups_rod`` (origin at the rod tip)

When the joint values come from `TriMule.inverse`, the loops close: ``rpr{i}_rod`` coincides with
``platform_a{i}`` and ``ups_rod`` with ``platform_s`` (``tests/test_assets.py``).

In viser (the root is frame B; put it under a frame node posed at ``T_W_B``)::

    from viser.extras import ViserUrdf
    robot = ViserUrdf(server, load_robot_urdf(), root_node_name="/base")
    robot.update_cfg(urdf_configuration(trimule.inverse(tip_B, axis_B)))

With yourdfpy: ``urdf.update_cfg(urdf_configuration(js)); T_B_E = urdf.get_transform(LINK_E)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robot.kinematics import MECHANISM_JOINT_ORDER, JointState

if TYPE_CHECKING:
    import yourdfpy

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
"""The committed, generated assets (``python -m robot.assets`` writes them)."""

ROBOT_URDF_PATH = ASSETS_DIR / "trimule.urdf"
TRACK_URDF_PATH = ASSETS_DIR / "track.urdf"

URDF_JOINT_NAMES: tuple[str, ...] = MECHANISM_JOINT_ORDER
"""The URDF's movable joints in file order, which is ``yourdfpy.URDF.actuated_joint_names``.
Each is the name of a `JointState` field (m for prismatic, rad for revolute)."""

LINK_B = "base_link"
"""URDF link of the base frame B (root of the tree)."""
LINK_E = "tool"
"""URDF link of the end-effector frame E (tool tip, z_E along the tool axis)."""
LINK_C = "camera"
"""URDF link of the camera frame C (OpenCV: +z optical axis), at `robot.camera_mount.T_E_C_MOUNT` in E."""


def urdf_configuration(joints: JointState, joint_names: Sequence[str] = URDF_JOINT_NAMES) -> np.ndarray:
    """The URDF configuration vector for a joint state.

    Args:
        joints: every joint of the mechanism, e.g. from `TriMule.inverse` (m, rad).
        joint_names: the order wanted; defaults to the generated URDF's
            ``actuated_joint_names``. Pass ``urdf.actuated_joint_names`` to be explicit.

    Returns:
        (len(joint_names),) float array for ``yourdfpy.URDF.update_cfg`` or
        ``viser.extras.ViserUrdf.update_cfg``.
    """
    return np.array([float(getattr(joints, name)) for name in joint_names])


def load_robot_urdf(path: Path | str = ROBOT_URDF_PATH, *, load_meshes: bool = True) -> yourdfpy.URDF:
    """Load the generated robot URDF with yourdfpy (meshes resolve relative to the file)."""
    import yourdfpy

    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=load_meshes)
