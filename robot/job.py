"""The workpiece, its steel plates and datum markers, and the drilling job (paper §4.3, §5.2).

Frames:

* P, the workpiece: origin at the top-left corner of the datum plane (the plates' front faces),
  seen from the track; x_P along +x_W (to the right), y_P down (−z_W), z_P into the workpiece
  (+y_W). With the base mounted as in `robot.track`, P and B are nominally parallel.
* T, a datum marker: origin at the marker centre on the plate face, axes parallel to P's, so
  z_T points into the plate (the OpenCV target convention: x right, y down, z away from the
  camera). The circle layout itself is in `vision.marker`.
* Each station k has one plate with a primary datum ``T_k0`` near its left edge, a secondary datum
  ``T_k1`` near its right edge, and four holes at increasing distance from the primary datum, so
  that the lever-arm growth of errors (paper Tables II–IV) shows.
* The drilling trajectory is a list of end-effector poses ``ξ_k = T_T_E`` relative to the primary
  datum frame (the paper's ℜ): approach, drill, retract for each hole, tool axis z_E along z_T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.errors import ParameterError
from robot.track import BASE_HEIGHT, STATION_X, TRACK_START_X, pose

WORKPIECE_FACE_Y = 1.90
"""y_W of the datum plane (the plates' front faces), m. z_B of that plane, nominally."""

WORKPIECE_TOP_Z = 1.6
"""Height of P's origin (top edge of the datum plane) above the floor, m."""

PANEL_SIZE = (10.5, 1.4, 0.05)
"""Workpiece panel behind the plates: width along x_P, height along y_P, depth along z_P, m."""

PLATE_SIZE = (0.52, 0.30, 0.010)
"""Steel plate: width, height, thickness, m."""

HOLE_DIAMETER = 0.008
"""Drilling-hole diameter, m."""

HOLE_OFFSETS_T = ((0.09, 0.06), (0.15, 0.10), (0.23, 0.05), (0.33, 0.11))
"""Hole centres in the primary datum frame (x_T, y_T), m: 0.11, 0.18, 0.24, 0.35 m away."""

SECONDARY_DATUM_T = (0.36, -0.06)
"""Secondary datum centre in the primary datum frame, m."""

PLATE_CENTRE_T = (0.18, 0.03)
"""Plate centre in the primary datum frame, m."""

PRIMARY_DATUM_OFFSET_W = ((-0.05, 0.02), (-0.30, 0.15), (-0.36, -0.10), (0.0, -0.03))
"""Per station, the primary datum's (Δx_W, Δz_W) from the home tool tip: at stations 1 and 2 it
starts outside the camera's view and the operator must guide the camera to it. Every hole and
datum stays inside the tool-tip workspace (radius 0.5 m about z_B) with room for the deviation."""

DRILL_POINT_ANGLE = math.radians(118.0)
"""Included angle of the drill's point (a standard twist drill), rad. A spot drilled with the point
alone leaves a conical mark whose rim radius is ``depth · tan(angle / 2)``: the camera reads the
tool tip's depth from the rim (`spot_depth`)."""

TEST_SPOTS_T = ((-0.025, 0.085), (0.025, 0.085))
"""Test-spot centres in the primary datum frame (x_T, y_T), m: in the plate's margin below the
datum marker (the marker's plate ends at y_T = 0.0525, the first hole is 70 mm away), in one
square-on view with the marker. A real cell drills them in a sacrificial coupon beside the datum."""

TEST_SPOT_SETS_T = (TEST_SPOTS_T, ((-0.025, -0.085), (0.025, -0.085)))
"""Where test spots may go, in order of preference: below the marker, else above it (a datum near
the workspace's lower edge, station 2's, cannot reach below)."""


def spot_rim_radius(depth: float) -> float:
    """Rim radius (m) of the mark the drill point leaves at tip ``depth`` (m) past the face: 0 in
    front of it, the drill's radius once the point is wholly in."""
    return float(min(max(depth, 0.0) * math.tan(DRILL_POINT_ANGLE / 2), HOLE_DIAMETER / 2))


def spot_depth(rim_radius: float) -> float:
    """Tool-tip depth past the face (m) that leaves a rim of ``rim_radius`` (m), the inverse of
    `spot_rim_radius` below the drill's radius."""
    return float(rim_radius / math.tan(DRILL_POINT_ANGLE / 2))


APPROACH_DISTANCE = 0.030
"""Approach / retract stand-off in front of the plate face along −z_T, m."""

DRILL_DEPTH = 0.010
"""Drilling depth along z_T (through the plate), m."""

T_W_P = pose(None, (TRACK_START_X + 0.5, WORKPIECE_FACE_Y, WORKPIECE_TOP_Z))
T_W_P[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Nominal (and true: the workpiece is fixed) pose of P in W (4x4)."""
T_W_P.flags.writeable = False


def _check_station(station: int) -> None:
    if not isinstance(station, int | np.integer) or not 0 <= station < len(STATION_X):
        raise ParameterError(f"station: expected an integer in 0..{len(STATION_X) - 1}, got {station!r}")


def T_P_datum(station: int, datum: int = 0) -> np.ndarray:
    """Pose of datum marker ``datum`` (0 primary, 1 secondary) of a station's plate in P (4x4)."""
    _check_station(station)
    if datum not in (0, 1):
        raise ParameterError(f"datum: expected 0 (primary) or 1 (secondary), got {datum!r}")
    dx, dz = PRIMARY_DATUM_OFFSET_W[station]
    home_tip_x = STATION_X[station]
    origin_P = np.array([home_tip_x + dx - T_W_P[0, 3], WORKPIECE_TOP_Z - (BASE_HEIGHT + dz), 0.0])
    if datum == 1:
        origin_P[:2] += SECONDARY_DATUM_T
    return pose(None, origin_P)


def T_P_plate(station: int) -> np.ndarray:
    """Pose of a station's plate centre (on its front face) in P (4x4)."""
    T = T_P_datum(station).copy()
    T[:2, 3] += PLATE_CENTRE_T
    return T


def holes_T(station: int = 0) -> np.ndarray:
    """(4, 3) hole centres on the plate face in the primary datum frame T, m (same at every station)."""
    _check_station(station)
    return np.array([[x, y, 0.0] for x, y in HOLE_OFFSETS_T])


@dataclass(frozen=True)
class Waypoint:
    """One pose of the drilling trajectory: ``T_T_E`` (4x4) relative to the primary datum frame."""

    hole: int
    """Hole number, 1-based."""
    kind: str
    """"approach", "drill" or "retract"."""
    T_T_E: np.ndarray


def drilling_trajectory(station: int = 0) -> list[Waypoint]:
    """The theoretical trajectory ξ relative to the datum frame: per hole approach, drill, retract.

    The tool axis z_E is the plate normal into the plate (z_T); x_E is x_T (rotation about the
    tool axis is free for the 5-DOF robot, this is just a definite choice).
    """
    waypoints = []
    for i, centre in enumerate(holes_T(station), start=1):
        for kind, depth in (
            ("approach", -APPROACH_DISTANCE),
            ("drill", DRILL_DEPTH),
            ("retract", -APPROACH_DISTANCE),
        ):
            waypoints.append(Waypoint(hole=i, kind=kind, T_T_E=pose(None, centre + (0.0, 0.0, depth))))
    return waypoints


def plate_normal_P() -> np.ndarray:
    """Unit normal of the plate faces in P, pointing into the workpiece (the drilling direction)."""
    return np.array([0.0, 0.0, 1.0])
