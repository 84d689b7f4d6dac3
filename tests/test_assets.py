"""Generated assets: not stale, the URDF loads and validates, its open tree closes the loops of
the IK's joint state, and viser shows it without warnings."""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import pytest

from robot import assets
from robot.camera_mount import T_E_C_MOUNT
from robot.kinematics import TriMule, tool_axis_from_angles
from robot.params import PARAMS_PATH, load_params
from robot.urdf_pose import (
    ASSETS_DIR,
    LINK_B,
    LINK_C,
    LINK_E,
    TRACK_URDF_PATH,
    URDF_JOINT_NAMES,
    load_robot_urdf,
    urdf_configuration,
)

N_POSES = 60
CLOSURE_TOL = 1e-9  # m


@pytest.fixture(scope="module")
def urdf():
    return load_robot_urdf()


@pytest.fixture(scope="module")
def robot() -> TriMule:
    return TriMule()


def _random_joint_states(robot: TriMule, n: int, seed: int = 2026):
    """``n`` IK joint states for seeded random tool tips in r <= 0.45, z in [1.6, 1.9], tilt <= 35°."""
    rng = np.random.default_rng(seed)
    states = []
    while len(states) < n:
        r, az = 0.45 * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        tip = (r * math.cos(az), r * math.sin(az), rng.uniform(1.6, 1.9))
        axis = tool_axis_from_angles(math.acos(rng.uniform(math.cos(math.radians(35.0)), 1.0)), rng.uniform(-3.2, 3.2))
        states.append(robot.inverse(tip, axis))
    return states


def test_committed_assets_are_not_stale() -> None:
    stale = assets.stale_files(ASSETS_DIR)
    assert not stale, f"regenerate with `python -m robot.assets`; stale: {stale}"


def test_a_parameter_change_makes_the_assets_stale(tmp_path) -> None:
    changed = tmp_path / "trimule.toml"
    changed.write_text(PARAMS_PATH.read_text().replace("L_t = 0.30", "L_t = 0.31"))
    params = load_params(changed)
    assert params.geometry.L_t == 0.31
    stale = assets.stale_files(ASSETS_DIR, params)
    assert {"trimule.urdf", "meshes/spindle.stl"} <= set(stale), stale


def test_generation_is_deterministic(tmp_path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assets.generate(out, mjcf=False)
    for rel in sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file()):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_meshes_are_small() -> None:
    total = sum(p.stat().st_size for p in (ASSETS_DIR / "meshes").glob("*.stl"))
    assert total < 3e6


def test_urdf_loads_and_validates(urdf) -> None:
    assert urdf.validate()
    assert urdf.base_link == LINK_B
    assert tuple(urdf.actuated_joint_names) == URDF_JOINT_NAMES
    for link in (LINK_E, LINK_C, "platform", "platform_a1", "platform_a2", "platform_s", "ups_rod"):
        assert link in urdf.link_map
    assert len(urdf.scene.geometry) >= 13
    import yourdfpy

    track = yourdfpy.URDF.load(str(TRACK_URDF_PATH))
    assert track.validate() and track.actuated_joint_names == ["carriage_x"]


def test_urdf_limits_come_from_the_parameter_file(urdf, robot: TriMule) -> None:
    lim = robot.params.limits
    for name, (lo, hi) in {"theta1": lim.theta1, "l": lim.l, "rho1": lim.rho12, "rho3": lim.rho3, "C": lim.C}.items():
        limit = urdf.joint_map[name].limit
        assert (limit.lower, limit.upper) == (lo, hi), name


def test_open_tree_closes_the_loops(urdf, robot: TriMule) -> None:
    """Posed from the IK, the rod tips meet the platform hinges and the tool frame is T_B_E."""
    worst = 0.0
    for js in _random_joint_states(robot, N_POSES):
        cfg = urdf_configuration(js, urdf.actuated_joint_names)
        for name, value in zip(urdf.actuated_joint_names, cfg, strict=True):
            limit = urdf.joint_map[name].limit
            assert limit.lower <= value <= limit.upper, f"{name} = {value} outside the URDF limits"
        urdf.update_cfg(cfg)
        pos = {name: urdf.get_transform(name)[:3, 3] for name in urdf.link_map}
        gaps = [
            np.linalg.norm(pos["rpr1_rod"] - pos["platform_a1"]),
            np.linalg.norm(pos["rpr2_rod"] - pos["platform_a2"]),
            np.linalg.norm(pos["ups_rod"] - pos["platform_s"]),
            np.max(np.abs(urdf.get_transform(LINK_E) - robot.tool_pose(js))),
            np.max(np.abs(urdf.get_transform(LINK_C) - robot.tool_pose(js) @ T_E_C_MOUNT)),
        ]
        worst = max(worst, *gaps)
    assert worst < CLOSURE_TOL, f"loop-closure / tool-frame error {worst:.3e}"


def test_urdf_configuration_default_order(robot: TriMule) -> None:
    js = robot.home()
    cfg = urdf_configuration(js)
    assert cfg.shape == (len(URDF_JOINT_NAMES),)
    assert cfg[URDF_JOINT_NAMES.index("rho3")] == js.rho3


def test_viser_loads_the_urdf_without_warnings(urdf, caplog) -> None:
    viser = pytest.importorskip("viser")
    from viser.extras import ViserUrdf

    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.WARNING):
        warnings.simplefilter("always")
        server = viser.ViserServer(port=0, verbose=False)
        try:
            handle = ViserUrdf(server, urdf, root_node_name="/trimule")
            handle.update_cfg(urdf_configuration(TriMule().home(), handle.get_actuated_joint_names()))
            assert set(handle.get_actuated_joint_limits()) == set(URDF_JOINT_NAMES)
            ViserUrdf(server, TRACK_URDF_PATH, root_node_name="/track")  # by path: yourdfpy resolves the meshes
        finally:
            server.stop()
    assert not caught, [f"{w.filename}:{w.lineno}: {w.message}" for w in caught]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text


def test_workpiece_parts_reference_generated_meshes() -> None:
    parts = assets.workpiece_parts()
    assert len(parts) == 1 + 3 * 4
    assert all((ASSETS_DIR / p.mesh).is_file() for p in parts)
