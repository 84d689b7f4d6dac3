"""TriMule parameters (geometry, limits, workspace) loaded from `trimule.toml`.

Everything is converted to SI on load: metres and radians. Values are frozen dataclasses.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from robot.errors import ParameterError

PARAMS_PATH = Path(__file__).with_name("trimule.toml")


@dataclass(frozen=True)
class Geometry:
    """Mechanism geometry in metres. Points are 3-vectors in the frame the name says.

    b3, B1, B2 are in the base-link frame L; a1, a2, s_P in the platform frame P; u0 in B.
    """

    b3: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    u0: np.ndarray
    s_P: np.ndarray
    d_w: float
    L_t: float


@dataclass(frozen=True)
class Limits:
    """Joint ranges as (low, high): lengths in m, angles in rad."""

    rho12: tuple[float, float]
    rho3: tuple[float, float]
    l: tuple[float, float]
    theta1: tuple[float, float]
    theta2: tuple[float, float]
    A: tuple[float, float]
    C: tuple[float, float]


@dataclass(frozen=True)
class JointSpeed:
    """Joint speed ceilings: struts in m/s, wrist axes in rad/s."""

    rho: float
    A: float
    C: float


@dataclass(frozen=True)
class Workspace:
    """Tool-tip workspace in B: a cylinder about z_B plus a tool-axis cone (rad)."""

    radius: float
    z: tuple[float, float]
    max_tilt: float


@dataclass(frozen=True)
class TriMuleParams:
    geometry: Geometry
    limits: Limits
    joint_speed: JointSpeed
    workspace: Workspace
    home_tool_tip: np.ndarray
    home_tool_axis: np.ndarray
    source: Path


def _vec3(table: dict, key: str, where: str) -> np.ndarray:
    value = table.get(key)
    if not (isinstance(value, list) and len(value) == 3):
        raise ParameterError(f"{where}.{key}: expected a list of 3 numbers, got {value!r}")
    arr = np.asarray(value, dtype=float)
    arr.flags.writeable = False
    return arr


def _num(table: dict, key: str, where: str) -> float:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"{where}.{key}: expected a number, got {value!r}")
    return float(value)


def _range(table: dict, key: str, where: str, *, degrees: bool = False) -> tuple[float, float]:
    value = table.get(key)
    if not (isinstance(value, list) and len(value) == 2 and value[0] < value[1]):
        raise ParameterError(f"{where}.{key}: expected [low, high] with low < high, got {value!r}")
    lo, hi = float(value[0]), float(value[1])
    return (math.radians(lo), math.radians(hi)) if degrees else (lo, hi)


def load_params(path: Path | str = PARAMS_PATH) -> TriMuleParams:
    """Load and validate a TriMule parameter file (see `trimule.toml` for the keys)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc}") from exc
    for section in ("geometry", "limits", "joint_speed", "workspace", "home"):
        if section not in raw:
            raise ParameterError(f"{path}: missing section [{section}]")
    g, lim, js, ws, home = (raw[s] for s in ("geometry", "limits", "joint_speed", "workspace", "home"))
    geometry = Geometry(
        **{k: _vec3(g, k, "geometry") for k in ("b3", "B1", "B2", "a1", "a2", "u0", "s_P")},
        d_w=_num(g, "d_w", "geometry"),
        L_t=_num(g, "L_t", "geometry"),
    )
    limits = Limits(
        rho12=_range(lim, "rho12", "limits"),
        rho3=_range(lim, "rho3", "limits"),
        l=_range(lim, "l", "limits"),
        theta1=_range(lim, "theta1", "limits", degrees=True),
        theta2=_range(lim, "theta2", "limits", degrees=True),
        A=_range(lim, "A", "limits", degrees=True),
        C=_range(lim, "C", "limits", degrees=True),
    )
    joint_speed = JointSpeed(
        rho=_num(js, "rho", "joint_speed"),
        A=math.radians(_num(js, "A", "joint_speed")),
        C=math.radians(_num(js, "C", "joint_speed")),
    )
    workspace = Workspace(
        radius=_num(ws, "radius", "workspace"),
        z=_range(ws, "z", "workspace"),
        max_tilt=math.radians(_num(ws, "max_tilt", "workspace")),
    )
    axis = _vec3(home, "tool_axis", "home")
    return TriMuleParams(
        geometry=geometry,
        limits=limits,
        joint_speed=joint_speed,
        workspace=workspace,
        home_tool_tip=_vec3(home, "tool_tip", "home"),
        home_tool_axis=axis / np.linalg.norm(axis),
        source=path,
    )


@lru_cache(maxsize=1)
def default_params() -> TriMuleParams:
    """The parameters shipped in `robot/trimule.toml` (cached)."""
    return load_params(PARAMS_PATH)
