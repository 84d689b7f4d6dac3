"""TriMule kinematics: IK/FK round trip, limits, refusals, Jacobian, rotations against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from robot.errors import UnreachableError
from robot.kinematics import TriMule, tool_axis_from_angles
from robot.params import default_params

ROBOT = TriMule()


def random_task_poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` tool tips and axes spanning the whole task workspace of trimule.toml."""
    ws = default_params().workspace
    rng = np.random.default_rng(seed)
    r = ws.radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    phi = rng.uniform(-math.pi, math.pi, n)
    tips = np.column_stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(*ws.z, n)])
    tilt = np.arccos(rng.uniform(math.cos(ws.max_tilt), 1.0, n))
    azimuth = rng.uniform(-math.pi, math.pi, n)
    axes = np.array([tool_axis_from_angles(t, a) for t, a in zip(tilt, azimuth, strict=True)])
    return tips, axes


def test_worked_example_of_the_notes() -> None:
    """notes/kinematics.md §2.4: t = (0.20, −0.10, 1.80), tilt 20°, azimuth 30°."""
    k = tool_axis_from_angles(math.radians(20.0), math.radians(30.0))
    j = ROBOT.inverse((0.20, -0.10, 1.80), k)
    assert j.rho1 == pytest.approx(1.2639, abs=1e-4)
    assert j.rho2 == pytest.approx(1.2134, abs=1e-4)
    assert j.rho3 == pytest.approx(1.6032, abs=1e-4)
    assert math.degrees(j.theta1) == pytest.approx(5.692, abs=1e-3)
    assert math.degrees(j.theta2) == pytest.approx(4.167, abs=1e-3)
    assert abs(math.degrees(j.A)) == pytest.approx(20.414, abs=1e-3)


def test_fk_of_ik_round_trip_over_10000_poses_within_limits() -> None:
    tips, axes = random_task_poses(10_000, seed=1)
    worst_position = worst_axis = 0.0
    for tip, axis in zip(tips, axes, strict=True):
        joints = ROBOT.inverse(tip, axis)
        ROBOT.check_joint_limits(joints)  # every returned joint vector is within limits
        back = ROBOT.forward(joints.actuated, seed=joints)
        T = ROBOT.tool_pose(back)
        worst_position = max(worst_position, float(np.linalg.norm(T[:3, 3] - tip)))
        worst_axis = max(worst_axis, float(np.linalg.norm(np.cross(T[:3, 2], axis))))  # sin of the angle
        assert abs(back.theta1 - joints.theta1) < 1e-9 and abs(back.l - joints.l) < 1e-9
    assert worst_position < 1e-9
    assert worst_axis < 1e-9


def test_forward_from_home_seed_finds_the_working_mode() -> None:
    tips, axes = random_task_poses(200, seed=2)
    for tip, axis in zip(tips, axes, strict=True):
        joints = ROBOT.inverse(tip, axis)
        T = ROBOT.tool_pose(ROBOT.forward(joints.actuated))  # default seed: home
        assert np.linalg.norm(T[:3, 3] - tip) < 1e-9


def test_rotations_match_scipy() -> None:
    """The scalar rotation maths inside the IK agree with scipy's Rotation."""
    tips, axes = random_task_poses(100, seed=3)
    for tip, axis in zip(tips, axes, strict=True):
        j = ROBOT.inverse(tip, axis)
        R = Rotation.from_euler("X", j.theta1) * Rotation.from_euler("Y", j.theta2)
        R = R * Rotation.from_euler("Z", j.C) * Rotation.from_euler("X", j.A)
        np.testing.assert_allclose(R.apply([0.0, 0.0, 1.0]), axis, atol=1e-12)


@pytest.mark.parametrize(
    ("tip", "axis", "limit"),
    [
        ((0.6, 0.0, 1.75), (0, 0, 1), "workspace.radius"),
        ((0.0, 0.0, 2.10), (0, 0, 1), "workspace.z"),
        ((0.0, 0.0, 1.75), tuple(tool_axis_from_angles(math.radians(50), 0.3)), "workspace.tilt"),
    ],
)
def test_outside_the_workspace_is_refused_with_the_limit_and_excess(tip, axis, limit) -> None:
    with pytest.raises(UnreachableError) as info:
        ROBOT.inverse(tip, axis)
    assert info.value.limit == limit
    assert info.value.excess > 0.0
    assert limit in str(info.value)


def test_past_a_joint_limit_is_refused_naming_the_joint() -> None:
    with pytest.raises(UnreachableError) as info:
        ROBOT.inverse((0.0, 0.0, 2.6), (0, 0, 1), check_workspace=False)
    assert info.value.limit in {"l", "rho1", "rho2", "rho3"}
    assert info.value.excess == pytest.approx(2.6 - 0.3 - 0.3 - 1.60, abs=1e-9)  # l = |W| − d_w, limit 1.60


@given(
    st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=64)] * 3),
    st.tuples(*[st.floats(allow_nan=True, allow_infinity=True, width=64)] * 3),
)
@settings(max_examples=500, deadline=None)
def test_ik_never_returns_nan(tip, axis) -> None:
    try:
        j = ROBOT.inverse(tip, axis, check_workspace=False)
    except UnreachableError:
        return
    assert np.all(np.isfinite(j.actuated))
    ROBOT.check_joint_limits(j)


def test_task_jacobian_matches_finite_differences() -> None:
    tips, axes = random_task_poses(30, seed=4)
    eps = 1e-6
    for tip, axis in zip(tips, axes, strict=True):
        joints = ROBOT.inverse(tip, axis)
        J = ROBOT.task_jacobian(joints)
        J_fd = np.zeros((6, 5))
        for i in range(5):
            dq = np.zeros(5)
            dq[i] = eps
            Tp = ROBOT.tool_pose(ROBOT.forward(joints.actuated + dq, seed=joints))
            Tm = ROBOT.tool_pose(ROBOT.forward(joints.actuated - dq, seed=joints))
            J_fd[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
            J_fd[3:, i] = (Tp[:3, 2] - Tm[:3, 2]) / (2 * eps)
        np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_singularity_measures() -> None:
    vertical = ROBOT.inverse((0.0, 0.0, 1.75), (0.0, 0.0, 1.0))  # z_P parallel to the tool axis: A = 0
    assert ROBOT.singularity_measures(vertical).wrist == pytest.approx(0.0, abs=1e-12)
    # home is kept off the wrist singularity (trimule.toml [home], issue 20): |sin A| = 0.25
    assert ROBOT.singularity_measures(ROBOT.home()).wrist > 0.2
    tilted = ROBOT.inverse((0.1, 0.1, 1.7), tool_axis_from_angles(math.radians(25), 1.0))
    m = ROBOT.singularity_measures(tilted)
    assert m.wrist > 0.3 and m.planar > 0.1 and m.ups_authority > 0.5


def test_c_follows_the_previous_value_across_turns() -> None:
    """Near-vertical axes sweeping the azimuth: C stays continuous (no 2π jumps) while inside its limits."""
    C_prev = ROBOT.inverse((0.0, 0.0, 1.75), tool_axis_from_angles(math.radians(10), 0.0)).C
    for azimuth in np.linspace(0.0, 0.9 * math.pi, 200):
        j = ROBOT.inverse((0.0, 0.0, 1.75), tool_axis_from_angles(math.radians(10), azimuth), C_previous=C_prev)
        assert abs(j.C - C_prev) < 0.2
        C_prev = j.C
