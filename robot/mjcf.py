"""MJCF skeleton of the TriMule, generated from the parameter file (``robot/trimule.toml``).

The tree follows notes/kinematics.md §3.3; the three loops of the parallel part are closed by
``connect`` equalities between sites, so every joint of the mechanism, passive ones included, is a
MuJoCo joint whose ``qpos`` the analytic IK sets directly (`JOINT_ORDER`)::

    base (frame B; a mocap body, so a scene can put it at T_W_B' = T_W_B @ D)
    ├─ baselink      hinge theta1 about x_B
    │   ├─ limb3     hinge theta2 about y_L, at b3
    │   │   └─ platform   slide l along z (frame P at the platform point)
    │   │       ├─ sites pA1, pA2 (at a1, a2), pS (at s_P)
    │   │       └─ cbody  hinge C about z_P, at d_w (the wrist centre W)
    │   │           └─ abody  hinge A about the turned x
    │   │               └─ ee  (frame E, the tool tip, L_t along z), site "tool"
    │   ├─ cyl1      hinge phi1 about y_L, at B1 ─ rod1  slide rho1 along z, site rA1   (same for 2)
    └─ ups_u         hinge ups_alpha about x_B, at u0 ─ ups_cyl hinge ups_beta about y ─ ups_rod
                     slide rho3 along z, site rS
    equality: connect rA1-pA1, rA2-pA2, rS-pS

Sites are in group 4 (hidden by default). Geoms are primitives sized from the parameters (fast to
render) and purely visual (``contype=conaffinity=0``); every moving body carries an explicit small inertia so the model
compiles without relying on geom masses. Lengths in metres.

`robot_mjcf_parts` returns the pieces so that a scene (``app.station``) can embed the robot and
attach a camera to ``ee``; `robot_mjcf` is the standalone model; `write_robot_mjcf` writes
``assets/trimule.xml`` (called by ``python -m robot.assets``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot.kinematics import MECHANISM_JOINT_ORDER
from robot.params import TriMuleParams, default_params

JOINT_ORDER = MECHANISM_JOINT_ORDER
"""Names of the MJCF joints; each is the `robot.kinematics.JointState` field of the same name."""

CONNECT_PAIRS = (("rA1", "pA1"), ("rA2", "pA2"), ("rS", "pS"))
"""Site pairs closed by ``connect`` equalities (strut end, platform point)."""

EE_BODY = "ee"
"""Name of the body whose frame is E (tool tip, z_E along the tool axis)."""

BASE_BODY = "base"
"""Name of the (mocap) body whose frame is B."""

_VISUAL = 'contype="0" conaffinity="0"'
_INERTIAL = '<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'

_MATERIALS = """\
    <material name="tm_frame" rgba="0.32 0.34 0.38 1" specular="0.2"/>
    <material name="tm_strut" rgba="0.85 0.45 0.12 1" specular="0.3"/>
    <material name="tm_rod" rgba="0.80 0.80 0.82 1" specular="0.5"/>
    <material name="tm_head" rgba="0.20 0.42 0.70 1" specular="0.3"/>
    <material name="tm_tool" rgba="0.60 0.60 0.62 1" specular="0.6"/>"""


def _v(x: np.ndarray | tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(c):.9g}" for c in x)


@dataclass(frozen=True)
class RobotMjcf:
    """Pieces of the robot MJCF, to be placed in the matching sections of a model.

    Attributes:
        asset: ``<material>`` elements (names start ``tm_``).
        body: the ``<body name="base">`` subtree for ``<worldbody>``.
        equality: the three ``<connect>`` elements.
        actuator: position actuators on the five actuated joints (for dynamic use; a kinematic
            scene sets ``qpos`` directly and never steps).
    """

    asset: str
    body: str
    equality: str
    actuator: str


def robot_mjcf_parts(
    params: TriMuleParams | None = None,
    *,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    base_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    ee_children: str = "",
    base_children: str = "",
) -> RobotMjcf:
    """The robot MJCF pieces for a parameter set.

    Args:
        params: geometry and limits; defaults to ``robot/trimule.toml``.
        base_pos, base_quat: initial pose of B in the parent (world) frame, m and wxyz; the base is
            a mocap body, so a scene moves it at run time through ``data.mocap_pos/quat``.
        ee_children: extra MJCF inserted inside the ``ee`` body (frame E), e.g. a camera.
        base_children: extra MJCF inserted inside the ``base`` body (frame B), e.g. a carriage.
    """
    p = params or default_params()
    g, lim = p.geometry, p.limits
    half_track = float(max(abs(g.B1[0]), abs(g.B2[0]))) + 0.08
    rho_lo = min(lim.rho12[0], lim.rho3[0])
    cyl_len = 0.9 * rho_lo  # the cylinder never reaches past the platform hinge at the shortest stroke
    rod_len = 0.9 * rho_lo
    l_len = 0.9 * lim.l[0]
    u0 = np.asarray(g.u0, dtype=float)
    # Machine frame: a post behind the base link carrying the UPS universal joint at u0.
    post_z = min(-0.25, float(u0[2]) - 0.9)
    post_top = float(u0[1]) - 0.12
    frame_geoms = f"""\
      <geom name="tm_r0_axis" type="cylinder" fromto="{-half_track - 0.1} 0 0 {half_track + 0.1} 0 0" size="0.05"
            material="tm_frame" {_VISUAL}/>
      <geom name="tm_post" type="box" pos="0 {(post_top + 0.9) / 2:.6g} {post_z:.6g}"
            size="0.12 {(0.9 - post_top) / 2:.6g} 0.12" material="tm_frame" {_VISUAL}/>
      <geom name="tm_arm" type="capsule" fromto="0 {post_top:.6g} {post_z:.6g} {_v(u0 + (0.0, -0.1, 0.0))}"
            size="0.06" material="tm_frame" {_VISUAL}/>
      <geom name="tm_r0_support" type="capsule" fromto="0 0 {post_z:.6g} 0 0 -0.06" size="0.06"
            material="tm_frame" {_VISUAL}/>"""

    def rpr(i: int, B: np.ndarray) -> str:
        return f"""\
        <body name="cyl{i}" pos="{_v(B)}">
          {_INERTIAL}
          <joint name="phi{i}" type="hinge" axis="0 1 0" limited="false"/>
          <geom name="tm_cyl{i}" type="cylinder" fromto="0 0 0 0 0 {cyl_len:.6g}" size="0.04" material="tm_strut"
                {_VISUAL}/>
          <body name="rod{i}">
            {_INERTIAL}
            <joint name="rho{i}" type="slide" axis="0 0 1" range="{_v(lim.rho12)}"/>
            <geom name="tm_rod{i}" type="cylinder" fromto="0 0 0 0 0 {-rod_len:.6g}" size="0.022" material="tm_rod"
                  {_VISUAL}/>
            <site name="rA{i}" pos="0 0 0" size="0.01" group="4"/>
          </body>
        </body>"""

    body = f"""\
    <body name="{BASE_BODY}" mocap="true" pos="{_v(base_pos)}" quat="{_v(base_quat)}">
{frame_geoms}
{base_children}
      <site name="base_frame" pos="0 0 0" size="0.01" group="4"/>
      <body name="baselink">
        {_INERTIAL}
        <joint name="theta1" type="hinge" axis="1 0 0" range="{_v(np.degrees(lim.theta1))}"/>
        <geom name="tm_baselink" type="box" pos="0 0 0" size="{half_track:.6g} 0.07 0.07" material="tm_frame"
              {_VISUAL}/>
        <body name="limb3" pos="{_v(g.b3)}">
          {_INERTIAL}
          <joint name="theta2" type="hinge" axis="0 1 0" range="{_v(np.degrees(lim.theta2))}"/>
          <geom name="tm_limb3" type="cylinder" fromto="0 0 0 0 0 {l_len:.6g}" size="0.06" material="tm_strut"
                {_VISUAL}/>
          <body name="platform">
            {_INERTIAL}
            <joint name="l" type="slide" axis="0 0 1" range="{_v(lim.l)}"/>
            <geom name="tm_platform" type="box" size="{float(abs(g.a2[0] - g.a1[0])) / 2 + 0.05:.6g} 0.09 0.05"
                  material="tm_head" {_VISUAL}/>
            <geom name="tm_ups_lug" type="capsule" fromto="0 0 0 {_v(g.s_P)}" size="0.03" material="tm_head"
                  {_VISUAL}/>
            <geom name="tm_slider" type="cylinder" fromto="0 0 {-0.6 * lim.l[0]:.6g} 0 0 0" size="0.045"
                  material="tm_rod" {_VISUAL}/>
            <site name="pA1" pos="{_v(g.a1)}" size="0.01" group="4"/>
            <site name="pA2" pos="{_v(g.a2)}" size="0.01" group="4"/>
            <site name="pS" pos="{_v(g.s_P)}" size="0.01" group="4"/>
            <body name="cbody" pos="0 0 {g.d_w:.9g}">
              {_INERTIAL}
              <joint name="C" type="hinge" axis="0 0 1" range="{_v(np.degrees(lim.C))}"/>
              <geom name="tm_chead" type="cylinder" fromto="0 0 {-g.d_w + 0.05:.6g} 0 0 -0.06" size="0.08"
                    material="tm_head" {_VISUAL}/>
              <body name="abody">
                {_INERTIAL}
                <joint name="A" type="hinge" axis="1 0 0" range="{_v(np.degrees(lim.A))}"/>
                <geom name="tm_ahead" type="cylinder" fromto="-0.07 0 0 0.07 0 0" size="0.065" material="tm_head"
                      {_VISUAL}/>
                <geom name="tm_spindle" type="cylinder" fromto="0 0 0 0 0 {0.6 * g.L_t:.6g}" size="0.045"
                      material="tm_tool" {_VISUAL}/>
                <geom name="tm_tool" type="cylinder" fromto="0 0 {0.6 * g.L_t:.6g} 0 0 {g.L_t:.9g}" size="0.004"
                      material="tm_tool" {_VISUAL}/>
                <body name="{EE_BODY}" pos="0 0 {g.L_t:.9g}">
                  <site name="tool" pos="0 0 0" size="0.005" group="4"/>
{ee_children}
                </body>
              </body>
            </body>
          </body>
        </body>
{rpr(1, np.asarray(g.B1))}
{rpr(2, np.asarray(g.B2))}
      </body>
      <body name="ups_u" pos="{_v(u0)}">
        {_INERTIAL}
        <joint name="ups_alpha" type="hinge" axis="1 0 0" limited="false"/>
        <geom name="tm_ups_u" type="sphere" size="0.07" material="tm_frame" {_VISUAL}/>
        <body name="ups_cyl">
          {_INERTIAL}
          <joint name="ups_beta" type="hinge" axis="0 1 0" limited="false"/>
          <geom name="tm_ups_cyl" type="cylinder" fromto="0 0 0 0 0 {0.9 * lim.rho3[0]:.6g}" size="0.045"
                material="tm_strut" {_VISUAL}/>
          <body name="ups_rod">
            {_INERTIAL}
            <joint name="rho3" type="slide" axis="0 0 1" range="{_v(lim.rho3)}"/>
            <geom name="tm_ups_rod" type="cylinder" fromto="0 0 0 0 0 {-0.9 * lim.rho3[0]:.6g}" size="0.025"
                  material="tm_rod" {_VISUAL}/>
            <site name="rS" pos="0 0 0" size="0.01" group="4"/>
          </body>
        </body>
      </body>
    </body>"""
    equality = "\n".join(f'    <connect name="loop_{a}" site1="{a}" site2="{b}"/>' for a, b in CONNECT_PAIRS)
    actuator = "\n".join(
        f'    <position name="act_{j}" joint="{j}" kp="{kp}"/>'
        for j, kp in (("rho1", 2e5), ("rho2", 2e5), ("rho3", 2e5), ("A", 2e3), ("C", 2e3))
    )
    return RobotMjcf(asset=_MATERIALS, body=body, equality=equality, actuator=actuator)


def robot_mjcf(params: TriMuleParams | None = None) -> str:
    """The standalone robot model (base at the world origin) as an MJCF string."""
    parts = robot_mjcf_parts(params)
    source = (params or default_params()).source
    return f"""\
<!-- Generated by robot/mjcf.py from {Path(source).name}; do not edit (python -m robot.assets). -->
<mujoco model="trimule">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 0"/>
  <statistic extent="2" center="0 0 1"/>
  <asset>
{parts.asset}
  </asset>
  <worldbody>
    <light name="top" pos="0 -3 0" dir="0 1 0" directional="true"/>
{parts.body}
  </worldbody>
  <equality>
{parts.equality}
  </equality>
  <actuator>
{parts.actuator}
  </actuator>
</mujoco>
"""


def write_robot_mjcf(path: Path | str, params: TriMuleParams | None = None) -> Path:
    """Write the standalone robot MJCF (``assets/trimule.xml``) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(robot_mjcf(params))
    tmp.replace(path)
    return path


def set_joint_qpos(model: object, data: object, joints: object, prefix: str = "") -> None:
    """Write every `JointState` field named in `JOINT_ORDER` into ``data.qpos`` (m, rad)."""
    for name in JOINT_ORDER:
        data.qpos[model.jnt_qposadr[model.joint(prefix + name).id]] = getattr(joints, name)  # type: ignore[attr-defined]


def connect_residual(model: object, data: object, prefix: str = "") -> float:
    """Largest distance between the two sites of any ``connect`` loop closure, m (after mj_forward)."""
    worst = 0.0
    for a, b in CONNECT_PAIRS:
        pa = data.site(prefix + a).xpos  # type: ignore[attr-defined]
        pb = data.site(prefix + b).xpos  # type: ignore[attr-defined]
        worst = max(worst, float(np.linalg.norm(pa - pb)))
    return worst
