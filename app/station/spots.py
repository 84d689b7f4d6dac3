"""Test spots at a station: drill the point of the tool into the plate's margin, read where it went.

The camera on the spindle cannot see the tool's length or the A axis' zero (X absorbs them,
`robot.identification.tool_tip`). A test spot can: the drill's point enters the plate where the
true tool tip is. The routine pecks each spot of `robot.job.TEST_SPOT_SETS_T` (commanded through the
controller's nominal IK at the located datum), looks at the plate square-on with the datum marker
in the same image, and measures every spot (`vision.spot`):

* no mark yet (the point stopped in front of the face): peck `PECK_STEP` deeper;
* a mark shallower than `MIN_SPOT_DEPTH` (its rim too small to read well): peck to `TARGET_DEPTH`;
* otherwise the spot is done: its centre and depth are the tool tip's, in the datum's frame T.

At most `MAX_ROUNDS` looks (one image each) per station. Frames: B the robot base, T the primary
datum (z_T into the plate). Metres, seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from app.pipeline.robot_identification import SPOT_LOOK_LIMITS, DrilledSpot
from app.station.errors import StationError
from app.station.planning import (
    VIEW_MARGIN_PX as MARKER_MARGIN_PX,
)
from app.station.planning import (
    WORKPIECE_CLEARANCE,
    CameraPlan,
    marker_in_view,
    plan_look_at,
    robot_seconds,
)
from robot.errors import UnreachableError
from robot.identification.tool_tip import SpotObservation
from robot.job import APPROACH_DISTANCE, HOLE_DIAMETER, TEST_SPOT_SETS_T, spot_depth
from robot.kinematics import JointState, TriMule
from robot.track import pose
from vision.camera import CameraModel
from vision.exceptions import VisionError
from vision.marker import MarkerLayout
from vision.pose import measure_marker
from vision.spot import SpotNotFound, SpotUnreadable, measure_spot

FIRST_DEPTH = 0.0003
"""Commanded tip depth past the face of a spot's first peck, m: a tool up to ~2 mm longer than the
controller's still leaves a rim narrower than the drill (the point is 2.4 mm long)."""

PECK_STEP = 0.001
"""How much deeper the next peck goes when a spot shows no mark yet, m."""

MIN_SPOT_DEPTH = 0.001
"""A spot shallower than this is pecked again (its rim, under 1.7 mm, is a few pixels), m."""

TARGET_DEPTH = 0.0016
"""The depth a shallow spot is pecked to, m (rim 2.7 mm: ~11 px across at `VIEW_DISTANCE`)."""

MAX_ROUNDS = 4
"""Most looks (images) the routine takes per station; it is also the images it reserves."""

VIEW_DISTANCE = 0.22
"""Camera-to-plate distance of the look, m (the clipping range starts at 0.2 m)."""

LOOK_DISTANCES = (VIEW_DISTANCE, 0.26, 0.30)
"""Distances the look may take when the square-on one is out of reach, m."""

LOOK_TILTS_DEG = (0.0, 10.0, 20.0)
"""Tilts from the plate normal the look may take, deg (every 45° of azimuth)."""

SPOT_MARGIN_PX = 20.0
"""A spot, drill-wide, must be this far inside the image, px."""

VIEW_CENTRE_SHIFT = 0.015
"""How far the look's aim is from the marker's centre towards the spots, m (both in view)."""

SUPERSAMPLE = 4
"""The look's render supersampling (`SimStation.capture`): a rim's pixels need their coverage."""

FEED_SECONDS = 2.0
"""Robot time of one peck's plunge and retract at the drilling feed, s."""


class SpottingCell(Protocol):
    """What the routine needs of a cell: nominal kinematics, moves, a spot-drilling cycle, captures."""

    @property
    def robot(self) -> TriMule: ...

    @property
    def joints(self) -> JointState: ...

    def set_joints(self, joints: JointState) -> None: ...

    def drill_spot(self, joints: JointState) -> None: ...

    def capture(self, *, supersample: int = 1) -> Any: ...


@dataclass(frozen=True)
class SpotRun:
    """The test spots of one station, drilled and imaged.

    Attributes:
        drilled: per spot, the joints of its deepest peck and the look that shows it finished
            (`app.pipeline.robot_identification.spot_observations` measures them there with the
            intrinsics identified with the robot).
        looks: the looks' images (RGB uint8 of the cell's camera).
        spots: the routine's own reading of each spot (the current calibration's intrinsics and
            print scale): what it pecked by, and a first estimate.
        pecks: spot-drilling cycles run.
        robot_seconds: robot time of the moves and pecks at the speed caps, s.
        seconds: compute time of the detection, s.
    """

    drilled: tuple[DrilledSpot, ...]
    looks: tuple[np.ndarray, ...]
    spots: tuple[SpotObservation, ...]
    pecks: int
    robot_seconds: float
    seconds: float

    @property
    def images(self) -> int:
        """Looks taken (images)."""
        return len(self.looks)


Spots = tuple[tuple[float, float], ...]


def choose_spots(robot: TriMule, T_B_T: np.ndarray) -> Spots:
    """The first set of `robot.job.TEST_SPOT_SETS_T` whose every spot the robot reaches, from the
    approach to the deepest peck the routine may command.

    Raises:
        StationError: no set is reachable (named with the last limit hit).
    """
    deepest = FIRST_DEPTH + MAX_ROUNDS * PECK_STEP
    last = ""
    for spots in TEST_SPOT_SETS_T:
        try:
            for xy in spots:
                for depth in (-APPROACH_DISTANCE, deepest):
                    _spot_joints(robot, T_B_T, xy, depth, robot.home().C)
        except UnreachableError as exc:
            last = str(exc)
            continue
        return spots
    raise StationError(f"no set of test spots is reachable from here ({last})")


def _spots_in_view(T_C_T: np.ndarray, camera: CameraModel, spots: Spots) -> bool:
    """Whether every test spot, drill-wide, is inside the image with `SPOT_MARGIN_PX` to spare."""
    for x, y in spots:
        ring = [
            (x + HOLE_DIAMETER * np.cos(a), y + HOLE_DIAMETER * np.sin(a), 0.0) for a in np.linspace(0, 2 * np.pi, 8)
        ]
        p_C = np.array(ring) @ T_C_T[:3, :3].T + T_C_T[:3, 3]
        if np.any(p_C[:, 2] <= 0):
            return False
        px = camera.project(p_C)
        m = SPOT_MARGIN_PX
        if np.any(px < m) or np.any(px[:, 0] > camera.width - m) or np.any(px[:, 1] > camera.height - m):
            return False
    return True


def plan_spot_look(
    robot: TriMule, T_B_T: np.ndarray, X: np.ndarray, camera: CameraModel, layout: MarkerLayout, spots: Spots
) -> CameraPlan:
    """The look at the test spots: the first reachable view (square-on at `VIEW_DISTANCE` first,
    then farther and tilted, `LOOK_DISTANCES` x `LOOK_TILTS_DEG`) that has the whole marker and
    every spot in the image and keeps the tool tip `WORKPIECE_CLEARANCE` in front of the plate.

    Raises:
        StationError: no such view is reachable (near the workspace's edge).
    """
    aim = T_B_T @ pose(None, (0.0, math.copysign(VIEW_CENTRE_SHIFT, spots[0][1]), 0.0))
    T_T_B = np.linalg.inv(T_B_T)
    last = "no view tried"
    for distance in LOOK_DISTANCES:
        for tilt_deg in LOOK_TILTS_DEG:
            for az_deg in [0.0] if tilt_deg == 0.0 else range(0, 360, 45):
                try:
                    plan = plan_look_at(aim, distance, math.radians(tilt_deg), math.radians(az_deg), X, robot=robot)
                except UnreachableError as exc:
                    last = str(exc)
                    continue
                T_C_T = np.linalg.inv(plan.T_B_C) @ T_B_T
                if (T_T_B @ plan.T_B_E[:, 3])[2] > -WORKPIECE_CLEARANCE:
                    continue
                if marker_in_view(T_C_T, camera, layout, margin_px=MARKER_MARGIN_PX) and _spots_in_view(
                    T_C_T, camera, spots
                ):
                    return plan
    raise StationError(f"no reachable look shows the marker and the test spots (last: {last})")


def _spot_joints(robot: TriMule, T_B_T: np.ndarray, xy: tuple[float, float], depth: float, C: float) -> JointState:
    T = T_B_T @ pose(None, (xy[0], xy[1], depth))
    return robot.inverse(T[:3, 3], T[:3, 2], C_previous=C)


def drill_test_spots(
    cell: SpottingCell,
    T_B_T: np.ndarray,
    X: np.ndarray,
    camera: CameraModel,
    layout: MarkerLayout,
    *,
    progress: Callable[[str], None] | None = None,
) -> SpotRun:
    """Peck and measure every spot of the first reachable set (`choose_spots`; module docstring).

    Args:
        cell: the parked cell.
        T_B_T: the primary datum's pose in B as located (4x4, m): where the spots are commanded.
        X, camera, layout: the current calibration (to aim the look and measure the marker in it).

    Raises:
        StationError: the look is unreachable, its marker is refused, a spot shows no readable mark
            after `MAX_ROUNDS` looks, or a rim is as wide as the drill (the point went in wholly).
    """
    robot = cell.robot
    spots = choose_spots(robot, T_B_T)
    look = plan_spot_look(robot, T_B_T, X, camera, layout, spots)
    depths = [FIRST_DEPTH] * len(spots)
    done: dict[int, SpotObservation] = {}
    last: dict[int, JointState] = {}
    poses = [look.T_B_E]
    pecks, seconds = 0, 0.0
    looks: list[np.ndarray] = []
    drilled: dict[int, DrilledSpot] = {}
    for round_ in range(1, MAX_ROUNDS + 1):
        C = look.joints.C
        for k, xy in enumerate(spots):
            if k in done:
                continue
            try:
                approach = _spot_joints(robot, T_B_T, xy, -APPROACH_DISTANCE, C)
                spot = _spot_joints(robot, T_B_T, xy, depths[k], approach.C)
            except UnreachableError as exc:
                raise StationError(f"test spot {k} at {xy} m is unreachable: {exc}") from None
            cell.set_joints(approach)
            cell.drill_spot(spot)
            last[k] = cell.joints
            cell.set_joints(approach)
            poses += [robot.tool_pose(approach), robot.tool_pose(spot), robot.tool_pose(approach)]
            pecks += 1
            C = approach.C
        cell.set_joints(look.joints)
        poses.append(look.T_B_E)
        capture = cell.capture(supersample=SUPERSAMPLE)
        looks.append(capture.rgb)
        tic = time.perf_counter()
        try:
            marker = measure_marker(capture.rgb, camera, layout=layout, limits=SPOT_LOOK_LIMITS)
        except VisionError as exc:
            raise StationError(f"test spots' look {round_}: the datum marker is refused ({exc})") from None
        for k, xy in enumerate(spots):
            if k in done:
                continue
            try:
                found = measure_spot(capture.rgb, camera, marker.pose.T_C_T, xy, max_radius=HOLE_DIAMETER / 2)
            except SpotUnreadable as exc:
                raise StationError(f"test spot {k}, look {round_}: {exc}") from None
            except SpotNotFound as exc:
                depths[k] += PECK_STEP
                if progress:
                    progress(
                        f"test spot {k}, look {round_}: no mark yet ({exc}); next peck {PECK_STEP * 1e3:.1f} mm deeper"
                    )
                continue
            depth = spot_depth(found.radius)
            if found.radius >= 0.97 * HOLE_DIAMETER / 2:
                raise StationError(
                    f"test spot {k}: the rim is as wide as the drill ({found.radius * 2e3:.2f} mm): the point went "
                    "in wholly and the depth cannot be read (the tool is over 2 mm longer than the controller's?)"
                )
            if depth < MIN_SPOT_DEPTH:
                depths[k] += TARGET_DEPTH - depth
                if progress:
                    progress(
                        f"test spot {k}, look {round_}: {depth * 1e3:.3f} mm deep, "
                        f"pecking to {TARGET_DEPTH * 1e3:.1f} mm"
                    )
                continue
            joints = last[k]
            drilled[k] = DrilledSpot(f"spot{k}", joints, xy, len(looks) - 1)
            done[k] = SpotObservation(
                joints.actuated, np.array([found.centre_T[0], found.centre_T[1], depth]), f"spot{k}", joints
            )
            if progress:
                progress(
                    f"test spot {k}: centre ({found.centre_T[0] * 1e3:.3f}, {found.centre_T[1] * 1e3:.3f}) mm, "
                    f"depth {depth * 1e3:.3f} mm (commanded {depths[k] * 1e3:.3f} mm)"
                )
        seconds += time.perf_counter() - tic
        if len(done) == len(spots):
            return SpotRun(
                tuple(drilled[k] for k in sorted(drilled)),
                tuple(looks),
                tuple(done[k] for k in sorted(done)),
                pecks,
                robot_seconds(poses) + pecks * FEED_SECONDS,
                seconds,
            )
    missing = [k for k in range(len(spots)) if k not in done]
    raise StationError(f"test spot {missing[0]}: no readable mark after {MAX_ROUNDS} looks")
