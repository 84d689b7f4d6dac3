"""Configurable map from the six SpaceMouse axes to tool motion in the robot base frame B.

The default is the paper's Table I (Ding et al. 2019, §3.2): axis 0 -> translation along Y_B,
1 -> along X_B, 2 -> along -Z_B, 3 -> rotation about Y_B, 4 -> rotation about X_B, 5 -> none.
The two rotations turn the tool axis; rotation about the tool axis is left free (5-DOF task), so
the teleop loop drops any commanded spin about it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

Target = Literal["x", "y", "z", "rx", "ry", "rz"]
_TARGETS: tuple[Target, ...] = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class AxisBinding:
    """Device axis -> one component of the command in B.

    Attributes:
        target: ``x|y|z`` translation along that B axis, ``rx|ry|rz`` rotation about it, or None.
        sign: +1 or -1.
    """

    target: Target | None
    sign: float = 1.0

    @classmethod
    def parse(cls, text: str, *, key: str = "axis") -> AxisBinding:
        """``"+y"``, ``"-z"``, ``"ry"`` or ``"none"``."""
        t = text.strip().lower()
        if t in ("none", "", "-"):
            return cls(None)
        sign = -1.0 if t.startswith("-") else 1.0
        name = t.lstrip("+-")
        if name not in _TARGETS:
            raise ValueError(f"{key}: {text!r} is not one of +x, -x, +y, -y, +z, -z, +rx, ..., -rz, none")
        return cls(name, sign)  # type: ignore[arg-type]

    def __str__(self) -> str:
        return "none" if self.target is None else f"{'-' if self.sign < 0 else '+'}{self.target}"


@dataclass(frozen=True)
class AxisMap:
    """Six bindings, one per device axis (raw HID order X, Y, Z, Rx, Ry, Rz)."""

    bindings: tuple[AxisBinding, ...]

    def __post_init__(self) -> None:
        if len(self.bindings) != 6:
            raise ValueError(f"an axis map needs 6 bindings, got {len(self.bindings)}")

    @classmethod
    def from_config(cls, table: Mapping[str, str], *, where: str = "axis_map") -> AxisMap:
        """From a config table ``{"0": "+y", "1": "+x", ...}``; missing axes keep Table I.

        Raises:
            ValueError: naming the key that is unknown or wrong.
        """
        bindings = list(TABLE_I.bindings)
        for key, value in table.items():
            if str(key) not in {str(i) for i in range(6)}:
                raise ValueError(f"{where}.{key}: unknown key, axes are 0..5")
            if not isinstance(value, str):
                raise ValueError(f"{where}.{key}: expected a string like '+y', got {value!r}")
            bindings[int(key)] = AxisBinding.parse(value, key=f"{where}.{key}")
        return cls(tuple(bindings))

    def to_config(self) -> dict[str, str]:
        return {str(i): str(b) for i, b in enumerate(self.bindings)}

    def apply(self, axes: Sequence[float]) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Normalised device axes -> (linear, angular) command fractions in B.

        Returns:
            ``(v, w)``: translation along x_B, y_B, z_B and rotation about them, each a fraction
            of the teleop loop's speed caps (two axes bound to one target add up).
        """
        out = [0.0] * 6
        for value, b in zip(axes, self.bindings, strict=True):
            if b.target is not None:
                out[_TARGETS.index(b.target)] += b.sign * value
        return (out[0], out[1], out[2]), (out[3], out[4], out[5])


TABLE_I = AxisMap(
    (
        AxisBinding("y"),
        AxisBinding("x"),
        AxisBinding("z", -1.0),
        AxisBinding("ry"),
        AxisBinding("rx"),
        AxisBinding(None),
    )
)
