"""The reference track, its stations, and the platform-deviation model D.

Frames (DESIGN.md): W is the workshop, z up, the track along x_W. Station k has the nominal
carriage pose ``T_W_S_k``; the robot base sits on the carriage at ``T_S_B``, so the nominal base is
``T_W_B = T_W_S_k @ T_S_B`` and the true one ``T_W_B' = T_W_B @ D``.

The base is mounted with z_B horizontal toward the workpiece wall (+y_W), x_B along the track
(+x_W) and y_B down (−z_W): the robot drills a vertical panel beside the track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from robot.errors import ParameterError

BASE_HEIGHT = 1.0
"""Height of the base origin (the R0 axis) above the floor, m. [assumed]"""

TRACK_START_X, TRACK_END_X = -1.5, 9.0
"""Ends of the rail along x_W, m."""

STATION_X = (0.0, 2.5, 5.0, 7.5)
"""Nominal carriage positions of the stations along x_W, m."""


def pose(rotation: Rotation | None = None, translation: np.ndarray | tuple[float, ...] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 homogeneous transform from a scipy rotation and a translation (m)."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation.as_matrix()
    T[:3, 3] = translation
    return T


def T_S_B() -> np.ndarray:
    """Pose of the base frame B in the carriage frame S (4x4): raised, z_B toward +y_S."""
    return pose(Rotation.from_euler("X", -90.0, degrees=True), (0.0, 0.0, BASE_HEIGHT))


def T_W_S(station: int) -> np.ndarray:
    """Nominal pose of station ``station``'s carriage frame in W (4x4)."""
    if not isinstance(station, int | np.integer) or not 0 <= station < len(STATION_X):
        raise ParameterError(f"station: expected an integer in 0..{len(STATION_X) - 1}, got {station!r}")
    return pose(None, (STATION_X[station], 0.0, 0.0))


def T_W_B_nominal(station: int) -> np.ndarray:
    """Nominal base pose at a station: ``T_W_S_k @ T_S_B`` (4x4)."""
    return T_W_S(station) @ T_S_B()


@dataclass(frozen=True)
class Deviation:
    """Platform deviation D (DESIGN.md): translation in B (m) and Euler angles (rad).

    ``R = Rz(gamma) @ Ry(beta) @ Rx(alpha)``; α is roll about x_B, β pitch about y_B, γ yaw about z_B.
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alpha: float = 0.0
    beta: float = 0.0
    gamma: float = 0.0

    @classmethod
    def from_mm_deg(
        cls,
        translation_mm: tuple[float, float, float] | list[float],
        rotation_deg: tuple[float, float, float] | list[float],
    ) -> Deviation:
        """From the scenario file's units: translation in mm, (α, β, γ) in degrees."""
        t = tuple(float(v) / 1000.0 for v in translation_mm)
        a, b, g = (math.radians(float(v)) for v in rotation_deg)
        return cls(translation=t, alpha=a, beta=b, gamma=g)  # type: ignore[arg-type]

    @property
    def rotation(self) -> Rotation:
        """The rotation part, ``Rz(γ) Ry(β) Rx(α)`` (intrinsic z-y-x)."""
        return Rotation.from_euler("ZYX", [self.gamma, self.beta, self.alpha])

    @property
    def matrix(self) -> np.ndarray:
        """D as a 4x4 transform: ``T_B_B'``, the true base in the nominal one."""
        return pose(self.rotation, self.translation)

    @property
    def translation_mm(self) -> list[float]:
        return [v * 1000.0 for v in self.translation]

    @property
    def rotation_deg(self) -> list[float]:
        """(α, β, γ) in degrees."""
        return [math.degrees(v) for v in (self.alpha, self.beta, self.gamma)]

    def as_dict(self) -> dict[str, list[float]]:
        return {"translation_mm": self.translation_mm, "rotation_deg": self.rotation_deg}


PAPER_CASES: dict[str, Deviation] = {
    "case-a": Deviation.from_mm_deg((2.0, 2.0, 2.0), (0.0, 0.3, 0.3)),
    "case-b": Deviation.from_mm_deg((5.0, 5.0, 5.0), (0.0, 0.3, 0.3)),
    "case-c": Deviation.from_mm_deg((5.0, 5.0, 5.0), (0.0, 0.5, 0.5)),
}
"""The paper's three preset deviations (§5.2.1, Tables II–IV)."""


@dataclass(frozen=True)
class DeviationBounds:
    """Admissible |deviation| per axis: translation in m, rotation in rad."""

    translation: tuple[float, float, float] = (0.020, 0.020, 0.020)
    rotation: tuple[float, float, float] = field(default=(math.radians(2.0),) * 3)

    def check(self, deviation: Deviation, *, key: str = "deviation") -> None:
        """Raise `ParameterError` naming the component that exceeds the bounds."""
        for i, (v, b) in enumerate(zip(deviation.translation, self.translation, strict=True)):
            if not math.isfinite(v) or abs(v) > b + 1e-12:
                raise ParameterError(
                    f"{key}.translation_mm[{i}] = {v * 1000:.3f} mm is beyond the bound ±{b * 1000:.3f} mm"
                )
        angles = (deviation.alpha, deviation.beta, deviation.gamma)
        for i, (v, b) in enumerate(zip(angles, self.rotation, strict=True)):
            if not math.isfinite(v) or abs(v) > b + 1e-12:
                raise ParameterError(
                    f"{key}.rotation_deg[{i}] = {math.degrees(v):.4f} deg is beyond the bound "
                    f"±{math.degrees(b):.4f} deg"
                )

    def draw(self, rng: np.random.Generator) -> Deviation:
        """A uniform random deviation within the bounds."""
        t = rng.uniform(-1.0, 1.0, 3) * np.asarray(self.translation)
        r = rng.uniform(-1.0, 1.0, 3) * np.asarray(self.rotation)
        return Deviation(
            translation=tuple(float(v) for v in t),
            alpha=float(r[0]),
            beta=float(r[1]),
            gamma=float(r[2]),
        )  # type: ignore[arg-type]


def random_deviation(seed: int, bounds: DeviationBounds | None = None) -> Deviation:
    """A seeded random deviation within ``bounds`` (default ±20 mm and ±2° on every axis)."""
    return (bounds or DeviationBounds()).draw(np.random.default_rng(seed))
