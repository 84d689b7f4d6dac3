"""Scalar 3-vector helpers on plain tuples.

The teleop loop does a handful of 3-vector operations per tick; on tuples of floats these take
well under a microsecond each, against several microseconds for small numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec3 = tuple[float, float, float]


def vec(v: Sequence[float]) -> Vec3:
    """A tuple of three floats; raises ValueError on a wrong length."""
    if len(v) != 3:
        raise ValueError(f"expected 3 components, got {len(v)}")
    return (float(v[0]), float(v[1]), float(v[2]))


def finite(v: Sequence[float]) -> bool:
    return all(math.isfinite(x) for x in v)


def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(a: Vec3, s: float) -> Vec3:
    return (a[0] * s, a[1] * s, a[2] * s)


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def unit(a: Vec3) -> Vec3:
    """``a / |a|``; raises ZeroDivisionError for a zero vector (callers check first)."""
    n = norm(a)
    return (a[0] / n, a[1] / n, a[2] / n)


def clip_norm(a: Vec3, limit: float) -> Vec3:
    """``a`` shortened to length ``limit`` when longer."""
    n = norm(a)
    return scale(a, limit / n) if n > limit else a


def rotate(v: Vec3, rotvec: Vec3) -> Vec3:
    """``v`` turned by the rotation vector ``rotvec`` (axis * angle, rad), Rodrigues' formula."""
    angle = norm(rotvec)
    if angle < 1e-15:
        return v
    k = scale(rotvec, 1.0 / angle)
    c, s = math.cos(angle), math.sin(angle)
    kxv = cross(k, v)
    kdv = dot(k, v)
    return (
        v[0] * c + kxv[0] * s + k[0] * kdv * (1.0 - c),
        v[1] * c + kxv[1] * s + k[1] * kdv * (1.0 - c),
        v[2] * c + kxv[2] * s + k[2] * kdv * (1.0 - c),
    )


def angle_between(a: Vec3, b: Vec3) -> float:
    """Angle between two non-zero vectors, rad, accurate near 0 (atan2 of |a x b| and a . b)."""
    return math.atan2(norm(cross(a, b)), dot(a, b))


def rotvec_between(a: Vec3, b: Vec3) -> Vec3:
    """The shortest rotation vector turning unit ``a`` onto unit ``b`` (any perpendicular axis for
    opposite vectors)."""
    axis = cross(a, b)
    s = norm(axis)
    angle = math.atan2(s, dot(a, b))
    if s < 1e-12:
        if angle < 1e-6:
            return (0.0, 0.0, 0.0)
        # opposite: any axis perpendicular to a
        helper = (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0)
        axis, s = cross(a, helper), norm(cross(a, helper))
    return scale(axis, angle / s)
