"""The robot as it really is: true kinematic parameters, compliance, backlash, drift, encoder steps,
repeatability (truth side).

The controller keeps the NOMINAL parameters (`robot/trimule.toml`): a commanded pose goes through
the nominal IK to joint values, and the controller reports ``T_B_E`` from the nominal FK of those
joints. What the machine really does (`RobotExecution.execute`)::

    commanded joints q → encoder quantisation → strut backlash → joint deflection under the tip load
      → TRUE forward kinematics → thermal drift (v·t) → repeatability noise

Public interface (kept stable for robot identification, issue 19; the identification itself must
not import this module: it is the truth it tries to recover):

* `PARAMETERS`: the identifiable parameter vector, ``(name, "L"|"A")`` in order (m / rad).
* `RobotErrors.from_delta(delta, nominal=None)` → a true robot from a parameter-error vector;
  `RobotErrors.tool_pose(q, seed=None)` → true ``T_B_E`` (4x4, m) for actuated joints
  ``q = (rho1, rho2, rho3, A, C)``; fields ``delta``, ``params``, ``joint_offsets``, ``T_P_Cax``,
  ``T_C_Aax``, ``rms_mm`` (raw), ``nonrigid_rms_mm`` (the level).
* `draw_robot_errors(rms_m, rng, nominal=None)` → a random true robot at a non-rigid level.
* `workspace_sample(n, seed)` → ``((JointState, tip_B), ...)`` poses of the task workspace;
  `tcp_rms_error`, `tcp_nonrigid_rms_error`, `rigid_fit_residual_rms` score a robot on them (m).
* `RobotExecution(nominal, errors, encoder_m=, encoder_rad=, repeat_m=, repeat_rad=, stiffness=,
  gravity_N=, thrust_N=, backlash_m=, drift_m_per_s=)` with ``execute(joints, rng, state=,
  time_s=, drilling=)``, ``execute_path(path_B, rng, state=, times_s=, drilling=)``,
  ``advance(state, joints)`` and `ExecutionState`; `joint_stiffness(N_per_m)`, `gravity_B()`.
* `app.station.cell_errors.CellErrors.execution(nominal)` builds the `RobotExecution` of a draw;
  its ``base_offset(station)`` is the rigid part per station (applied to the base, not here).

* True kinematics (`RobotErrors`): every geometry point of the linkage (in-plane x/z of b3, B1,
  B2, a1, a2; all of u0 and s_P), ``d_w`` and ``L_t``, zero offsets of the five actuated joints,
  and the wrist's mounting errors: the C axis tilted/offset on the platform (``T_P_Cax``) and the A
  axis tilted/offset on the C body (``T_C_Aax``), which the nominal model takes as intersecting
  axes through W. The true FK is the nominal chain with those two small transforms inserted::

      T_B_E = [R_B_P | W] · T_P_Cax · Rz(C + c0) · T_C_Aax · Rx(A + a0) · Trans(0, 0, L_t)

* The parameter errors are one Gaussian direction, then SCALED so that the NON-RIGID RMS tool-tip
  position error over a fixed sample of the task workspace (`workspace_sample`): the RMS left after
  the best-fit rigid transform between commanded and true tips, equals the requested level. A
  datasheet's "calibrated to 0.05 mm" is quoted after base registration, so the level is the part
  that varies over the workspace; the same draw also has a rigid part (`RobotErrors.rms_mm` is the
  raw RMS, `RobotErrors.nonrigid_rms_mm` the scaled one). The error is nearly linear in the
  parameters at these sizes, so two rescaling passes hit the level to < 1e-6 relative.
* Compliance (`joint_stiffness`): every actuated joint is a spring (struts N/m, wrist N·m/rad). A
  force F at the tool tip loads the joints with ``τ = J_pᵀ F`` (J_p the 3x5 tip rows of
  `TriMule.task_jacobian`) and deflects them by ``δq = τ / k``; the machine holds ``q + δq``. The
  loads are the head's weight (`HEAD_MASS_KG`, at every pose) and, at drilling poses only, the
  drill's thrust pushing the tool back along −z_E. J_p depends on the pose, so the weight's
  deflection at a measuring pose differs from the one at the drilling pose.
* Backlash (`backlash_m`): each strut's nut lags the motor by half the backlash, on the side it
  last moved from; a move that reverses a strut's direction shifts it by the full backlash. The
  state (last commanded joints, last directions) is an `ExecutionState` the caller carries.
* Thermal drift (`drift_m_per_s`): the tool tip drifts by a constant velocity in B while the
  machine warms up; a pose executed at simulated time t is off by ``v·t``.
* Repeatability (ISO 9283 pose repeatability, per axis of B): the executed pose gets a random
  translation σ_p and a small rotation σ_r about the tool tip, drawn anew for every executed pose.

Units: metres and radians inside; poses are 4x4 ``T_a_b``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from robot.errors import UnreachableError
from robot.kinematics import JointState, TriMule
from robot.params import Geometry, TriMuleParams, default_params
from robot.track import T_W_B_nominal

LENGTH_UNIT = 1e-4
"""Standard deviation of a length parameter in the unscaled draw, m (only ratios matter)."""

ANGLE_UNIT = 1e-4
"""Standard deviation of an angle parameter in the unscaled draw, rad (≈ LENGTH_UNIT over 1 m)."""

HEAD_MASS_KG = 30.0
"""Mass carried at the tool tip (A/C wrist, spindle, drilling end effector), kg: its weight loads the
joints at every pose. [assumed] (notes/error-sources.md, Robot: compliance)."""

GRAVITY_M_PER_S2 = 9.81

WRIST_STIFFNESS_LEVER_M = 1.0
"""The wrist's torsional stiffness is the struts' axial one times this lever squared (N·m/rad per
N/m): with struts of ~2e6 N/m that is ~2e6 N·m/rad, a clamped rotary axis. [assumed]"""

_PLANAR = ("b3", "B1", "B2", "a1", "a2")  # linkage-plane points: x and z only (y is along the hinge axes)
_SPATIAL = ("u0", "s_P")
# Parameter vector: (name, kind) with kind "L" (length) or "A" (angle).
PARAMETERS: tuple[tuple[str, str], ...] = (
    *[(f"{p}.{c}", "L") for p in _PLANAR for c in "xz"],
    *[(f"{p}.{c}", "L") for p in _SPATIAL for c in "xyz"],
    ("d_w", "L"),
    ("L_t", "L"),
    ("zero.rho1", "L"),
    ("zero.rho2", "L"),
    ("zero.rho3", "L"),
    ("zero.A", "A"),
    ("zero.C", "A"),
    ("wrist_C.x", "L"),  # C axis offset on the platform
    ("wrist_C.y", "L"),
    ("wrist_C.rx", "A"),  # C axis tilt
    ("wrist_C.ry", "A"),
    ("wrist_A.y", "L"),  # A axis offset from the C axis
    ("wrist_A.z", "L"),
    ("wrist_A.ry", "A"),  # A axis misalignment
    ("wrist_A.rz", "A"),
)


def _transform(rotvec: Sequence[float], translation: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


@dataclass(frozen=True, eq=False)
class RobotErrors:
    """The true kinematics of one robot.

    Attributes:
        delta: (len(PARAMETERS),) true-minus-nominal parameters, m and rad, in `PARAMETERS` order.
        params: the true geometry (nominal limits and workspace).
        joint_offsets: (5,) true zero offsets added to the commanded ``(rho1, rho2, rho3, A, C)``.
        T_P_Cax, T_C_Aax: the wrist's mounting errors (4x4, near identity).
        rms_mm: measured raw RMS tool-tip position error over `workspace_sample`, mm.
        nonrigid_rms_mm: the RMS left after the best-fit rigid transform over it, mm (the level).
    """

    delta: np.ndarray
    params: TriMuleParams
    joint_offsets: np.ndarray
    T_P_Cax: np.ndarray
    T_C_Aax: np.ndarray
    rms_mm: float = 0.0
    nonrigid_rms_mm: float = 0.0
    kinematics: TriMule = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinematics", TriMule(self.params))

    @staticmethod
    def from_delta(delta: np.ndarray, nominal: TriMuleParams | None = None) -> RobotErrors:
        """Build the true robot from a parameter-error vector (m, rad; `PARAMETERS` order)."""
        nominal = nominal or default_params()
        d = dict(zip((n for n, _ in PARAMETERS), (float(v) for v in delta), strict=True))
        g = nominal.geometry
        points = {}
        for p in _PLANAR + _SPATIAL:
            v = np.array(getattr(g, p), dtype=float)
            for i, c in enumerate("xyz"):
                v[i] += d.get(f"{p}.{c}", 0.0)
            v.setflags(write=False)
            points[p] = v
        geometry = Geometry(**points, d_w=g.d_w + d["d_w"], L_t=g.L_t + d["L_t"])
        return RobotErrors(
            delta=np.asarray(delta, dtype=float).copy(),
            params=replace(nominal, geometry=geometry),
            joint_offsets=np.array([d["zero.rho1"], d["zero.rho2"], d["zero.rho3"], d["zero.A"], d["zero.C"]]),
            T_P_Cax=_transform((d["wrist_C.rx"], d["wrist_C.ry"], 0.0), (d["wrist_C.x"], d["wrist_C.y"], 0.0)),
            T_C_Aax=_transform((0.0, d["wrist_A.ry"], d["wrist_A.rz"]), (0.0, d["wrist_A.y"], d["wrist_A.z"])),
        )

    def tool_pose(self, q: np.ndarray, seed: JointState | None = None) -> np.ndarray:
        """True ``T_B_E`` (4x4, in the base the robot stands on) for actuated joints ``q`` (5,)."""
        qt = np.asarray(q, dtype=float) + self.joint_offsets
        js = self.kinematics.forward(qt, seed=seed)
        g = self.params.geometry
        R_B_P = Rotation.from_euler("XY", [js.theta1, js.theta2]).as_matrix()
        W_L = np.asarray(g.b3) + (js.l + g.d_w) * np.array([math.sin(js.theta2), 0.0, math.cos(js.theta2)])
        T = np.eye(4)
        T[:3, :3] = R_B_P
        T[:3, 3] = Rotation.from_euler("X", js.theta1).apply(W_L)
        Rz = _transform((0.0, 0.0, js.C), (0.0, 0.0, 0.0))
        Rx = _transform((js.A, 0.0, 0.0), (0.0, 0.0, 0.0))
        return T @ self.T_P_Cax @ Rz @ self.T_C_Aax @ Rx @ _transform((0.0, 0.0, 0.0), (0.0, 0.0, g.L_t))


@lru_cache(maxsize=4)
def workspace_sample(n: int = 60, seed: int = 20261215) -> tuple[tuple[JointState, np.ndarray], ...]:
    """A fixed sample of the nominal task workspace (trimule.toml [workspace]): ``n`` reachable
    poses, each as (nominal-IK joints, commanded tool tip (3,) in B).

    Tool tips uniform in the cylinder (area-uniform radius, uniform z), tool axes tilted uniformly
    up to 30° toward a uniform azimuth. The default seed is the sample the error is scaled on: the
    same in every run (another seed gives an independent check sample).
    """
    robot = TriMule()
    ws = robot.params.workspace
    g = np.random.default_rng(seed)
    out: list[tuple[JointState, np.ndarray]] = []
    while len(out) < n:
        r, a = ws.radius * math.sqrt(g.uniform()), g.uniform(0, 2 * math.pi)
        tip = np.array([r * math.cos(a), r * math.sin(a), g.uniform(*ws.z)])
        tilt, az = math.radians(g.uniform(0, 30.0)), g.uniform(0, 2 * math.pi)
        axis = np.array([math.sin(tilt) * math.cos(az), math.sin(tilt) * math.sin(az), math.cos(tilt)])
        try:
            js = robot.inverse(tip, axis)
        except UnreachableError:
            continue
        out.append((js, tip))
    return tuple(out)


def tcp_rms_error(errors: RobotErrors, sample: Sequence[tuple[JointState, np.ndarray]] | None = None) -> float:
    """RMS |true − commanded| tool-tip position over ``sample`` (default `workspace_sample`), m."""
    sample = workspace_sample() if sample is None else sample
    sq = [float(np.sum((errors.tool_pose(js.actuated, seed=js)[:3, 3] - tip) ** 2)) for js, tip in sample]
    return math.sqrt(sum(sq) / len(sq))


def rigid_fit_residual_rms(commanded: np.ndarray, true: np.ndarray) -> float:
    """RMS (same unit as the input) of ``true − (R·commanded + t)`` for the least-squares rigid (R, t):
    the part of a position error field that no base registration (or datum compensation) removes.
    Both (N, 3), N >= 3."""
    P, Q = np.asarray(commanded, dtype=float), np.asarray(true, dtype=float)
    p0, q0 = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - p0).T @ (Q - q0))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    r = Q - q0 - (P - p0) @ R.T
    return float(math.sqrt(np.mean(np.sum(r * r, axis=1))))


def tcp_nonrigid_rms_error(errors: RobotErrors, sample: Sequence[tuple[JointState, np.ndarray]] | None = None) -> float:
    """RMS tool-tip error over ``sample`` (default `workspace_sample`) after the best-fit rigid
    transform between commanded and true tips, m: what `draw_robot_errors` scales to the level."""
    sample = workspace_sample() if sample is None else sample
    commanded = np.array([tip for _, tip in sample])
    true = np.array([errors.tool_pose(js.actuated, seed=js)[:3, 3] for js, _ in sample])
    return rigid_fit_residual_rms(commanded, true)


def draw_robot_errors(rms_m: float, rng: np.random.Generator, nominal: TriMuleParams | None = None) -> RobotErrors:
    """A random true robot whose NON-RIGID RMS tool-tip error over the workspace sample is ``rms_m``
    (m; `tcp_nonrigid_rms_error`). Its raw RMS (`RobotErrors.rms_mm`) is larger: the draw's rigid part
    stays in (a robot's parameter errors have one), the station's base offset comes on top."""
    units = np.array([LENGTH_UNIT if kind == "L" else ANGLE_UNIT for _, kind in PARAMETERS])
    delta = rng.standard_normal(len(PARAMETERS)) * units
    errors = RobotErrors.from_delta(delta, nominal)
    for _ in range(2):  # nearly linear: the second pass corrects the residual curvature
        delta = delta * (rms_m / tcp_nonrigid_rms_error(errors))
        errors = RobotErrors.from_delta(delta, nominal)
    return replace(errors, rms_mm=tcp_rms_error(errors) * 1e3, nonrigid_rms_mm=tcp_nonrigid_rms_error(errors) * 1e3)


def gravity_B(mass_kg: float = HEAD_MASS_KG) -> np.ndarray:
    """(3,) weight of ``mass_kg`` in the robot base B, N (the base's attitude is the same at every station)."""
    return np.asarray(T_W_B_nominal(0))[:3, :3].T @ np.array([0.0, 0.0, -GRAVITY_M_PER_S2 * mass_kg])


@lru_cache(maxsize=2)
def _unit_weakest_stiffness() -> float:
    """Mean over `workspace_sample` of the tip's weakest translational stiffness (N/m: the smallest
    eigenvalue of the 3x3 tip stiffness, 1 / largest eigenvalue of ``J_p K⁻¹ J_pᵀ``) for unit joint
    stiffness."""
    robot = TriMule()
    k_unit = np.array([1.0, 1.0, 1.0, WRIST_STIFFNESS_LEVER_M**2, WRIST_STIFFNESS_LEVER_M**2])
    values = []
    for js, _ in workspace_sample():
        J_p = robot.task_jacobian(js)[:3]
        values.append(1.0 / float(np.linalg.eigvalsh((J_p / k_unit) @ J_p.T)[-1]))
    return float(np.mean(values))


def joint_stiffness(tip_stiffness_N_per_m: float) -> np.ndarray:
    """(5,) joint stiffness (struts N/m, wrist N·m/rad) whose tool-tip stiffness in its WEAKEST
    direction, averaged over `workspace_sample`, is ``tip_stiffness_N_per_m`` (the figure stiffness
    maps of PKMs report: the smallest eigen-stiffness)."""
    k = tip_stiffness_N_per_m / _unit_weakest_stiffness()
    return k * np.array([1.0, 1.0, 1.0, WRIST_STIFFNESS_LEVER_M**2, WRIST_STIFFNESS_LEVER_M**2])


@dataclass(frozen=True, eq=False)
class ExecutionState:
    """What the machine carries from one move to the next (truth side).

    Attributes:
        q: (5,) the last commanded actuated joints ``(rho1, rho2, rho3, A, C)``; None before the first move.
        direction: (5,) sign of each joint's last motion (0: not moved yet), for backlash.
    """

    q: np.ndarray | None = None
    direction: np.ndarray = field(default_factory=lambda: np.zeros(5))


class RobotExecution:
    """What the machine does with commanded joints: quantise, backlash, deflect, true FK, drift, noise.

    Args:
        nominal: the controller's kinematics (its FK is the truth when no geometric error is set).
        errors: the true kinematics, or None (nominal geometry).
        encoder_m, encoder_rad: strut and wrist encoder steps (0 = continuous).
        repeat_m, repeat_rad: σ per axis of the executed position / orientation (0 = off).
        stiffness: (5,) joint stiffness (`joint_stiffness`), None = rigid.
        gravity_N: (3,) weight at the tool tip in B, N (used only with ``stiffness``).
        thrust_N: drilling thrust, N, along −z_E at drilling poses (used only with ``stiffness``).
        backlash_m: strut backlash, m (0 = none).
        drift_m_per_s: (3,) thermal drift velocity of the tool tip in B, m/s (None = none).
    """

    def __init__(
        self,
        nominal: TriMule,
        errors: RobotErrors | None,
        *,
        encoder_m: float = 0.0,
        encoder_rad: float = 0.0,
        repeat_m: float = 0.0,
        repeat_rad: float = 0.0,
        stiffness: np.ndarray | None = None,
        gravity_N: np.ndarray | None = None,
        thrust_N: float = 0.0,
        backlash_m: float = 0.0,
        drift_m_per_s: np.ndarray | None = None,
    ) -> None:
        self.nominal, self.errors = nominal, errors
        self.encoder_m, self.encoder_rad = encoder_m, encoder_rad
        self.repeat_m, self.repeat_rad = repeat_m, repeat_rad
        self.stiffness = None if stiffness is None else np.asarray(stiffness, dtype=float)
        self.gravity_N = np.zeros(3) if gravity_N is None else np.asarray(gravity_N, dtype=float)
        self.thrust_N = float(thrust_N)
        self.backlash_m = float(backlash_m)
        self.drift_m_per_s = None if drift_m_per_s is None else np.asarray(drift_m_per_s, dtype=float)

    def quantised(self, joints: JointState) -> np.ndarray:
        """(5,) actuated joints the servo settles at: the nearest encoder count of each."""
        q = joints.actuated
        steps = np.array([self.encoder_m] * 3 + [self.encoder_rad] * 2)
        return np.where(steps > 0, np.round(q / np.where(steps > 0, steps, 1.0)) * steps, q)

    @staticmethod
    def advance(state: ExecutionState | None, joints: JointState) -> ExecutionState:
        """The state after moving to ``joints``: each joint's direction is that of this move, or the
        previous one when the joint did not move (a still joint keeps its side of the backlash)."""
        q = joints.actuated
        previous = state or ExecutionState()
        if previous.q is None:
            return ExecutionState(q, previous.direction)
        dq = q - previous.q
        return ExecutionState(q, np.where(np.abs(dq) > 1e-12, np.sign(dq), previous.direction))

    def deflection(self, joints: JointState, drilling: bool) -> np.ndarray:
        """(5,) joint deflection δq under the tip load (weight, plus the thrust when ``drilling``)."""
        if self.stiffness is None:
            return np.zeros(5)
        J = self.nominal.task_jacobian(joints)
        force = self.gravity_N.copy()
        if drilling and self.thrust_N > 0:
            force -= self.thrust_N * self.nominal.tool_pose(joints)[:3, 2]  # the work pushes the tool back
        return (J[:3].T @ force) / self.stiffness

    def execute(
        self,
        joints: JointState,
        rng: np.random.Generator | None = None,
        *,
        state: ExecutionState | None = None,
        time_s: float = 0.0,
        drilling: bool = False,
    ) -> np.ndarray:
        """True ``T_B'_E`` (4x4, in the base the robot stands on) for commanded ``joints``.

        Args:
            joints: the commanded joint state (nominal IK).
            rng: draws this pose's repeatability noise (None: no noise, e.g. the mean pose).
            state: the machine's state before this move (backlash); None = the first move.
            time_s: simulated time of the pose since the trial started (thermal drift), s.
            drilling: the drill's thrust loads the tool (compliance).
        """
        q = self.quantised(joints)
        if self.backlash_m > 0:
            direction = self.advance(state, joints).direction
            q = q.copy()
            q[:3] -= 0.5 * self.backlash_m * direction[:3]  # the nut trails the motor
        q = q + self.deflection(joints, drilling)
        moved = not np.array_equal(q, joints.actuated)
        if self.errors is not None:
            T = self.errors.tool_pose(q, seed=joints)
        elif moved:
            T = self.nominal.tool_pose(self.nominal.forward(q, seed=joints))
        else:
            T = self.nominal.tool_pose(joints)
        if self.drift_m_per_s is not None and time_s:
            T = T.copy()
            T[:3, 3] += self.drift_m_per_s * time_s
        if rng is not None and (self.repeat_m > 0 or self.repeat_rad > 0):
            dt = rng.normal(0.0, self.repeat_m, 3) if self.repeat_m > 0 else np.zeros(3)
            dr = rng.normal(0.0, self.repeat_rad, 3) if self.repeat_rad > 0 else np.zeros(3)
            T = T.copy()
            T[:3, :3] = Rotation.from_rotvec(dr).as_matrix() @ T[:3, :3]
            T[:3, 3] += dt
        return T

    def execute_path(
        self,
        path_B: np.ndarray,
        rng: np.random.Generator | None = None,
        *,
        state: ExecutionState | None = None,
        times_s: Sequence[float] | None = None,
        drilling: bool | Sequence[bool] = False,
    ) -> np.ndarray:
        """A commanded (K, 4, 4) ``T_B_E`` path through the nominal IK (wrist kept continuous) and
        `execute`: (K, 4, 4) true poses in B'. Raises `UnreachableError` like the controller would.

        ``state`` is the machine's state before the path, ``times_s`` the (K,) time of each pose,
        ``drilling`` whether the thrust loads the tool, for the whole path or per pose (K,).
        """
        out, C = [], None
        path = np.asarray(path_B)
        times = [0.0] * len(path) if times_s is None else list(times_s)
        loads = [bool(drilling)] * len(path) if isinstance(drilling, bool) else [bool(d) for d in drilling]
        for T, t, load in zip(path, times, loads, strict=True):
            js = self.nominal.inverse(T[:3, 3], T[:3, 2], C_previous=C)
            C = js.C
            out.append(self.execute(js, rng, state=state, time_s=t, drilling=load))
            state = self.advance(state, js)
        return np.array(out)
