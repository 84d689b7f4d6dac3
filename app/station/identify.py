"""Robot identification at a station: candidate camera poses, D-optimal pose set, robot time.

The station's datum markers are the targets. Candidates are camera views planned through the
nominal IK (`app.station.planning.plan_camera_pose`) around each datum over a grid of distances, tilts
and azimuths; a candidate is kept only if the IK reaches it within every joint limit, the whole
marker is in the image and the clipping range, and the tool tip stays in front of the plate by
`WORKPIECE_CLEARANCE` (the spindle must not touch the workpiece). The identification model
(`robot.identification`) gives each candidate's observation rows; the QR reduction picks the
identifiable parameters for the candidate set, and D-optimality chooses at most 40 views.

Frames: B (nominal base, what the controller knows), T (datum marker, z into the plate), E (tool
tip), C (camera). Metres and radians; seconds for time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from app.pipeline.robot_identification import (
    DEFAULT_ROBOT_ACCURACY_MM,
    SPOT_LOOK_LIMITS,
    checked_robot_accuracy_mm,
    checked_tool_length_error_m,
    fit_identification,
    ideal_camera_of,
    identification_document,
    identification_prior,
    spots_document,
    tool_presetter_line,
    with_test_spots,
)  # the pipeline's estimate and file; this module is the simulated station's side
from app.station.cell_errors import CellErrors, ErrorLevels, draw_cell_errors, load_profile
from app.station.errors import StationError
from app.station.planning import (
    VIEW_MARGIN_PX,
    WORKPIECE_CLEARANCE,
    CameraPlan,
    T_B_datum_nominal,
    marker_in_view,
    plan_camera_pose,
    plan_look_at,
    robot_seconds,
    view_direction,
)
from app.station.spots import MAX_ROUNDS, SpotRun, drill_test_spots
from app.system.files import write_json_atomic
from robot.errors import UnreachableError
from robot.identification.estimate import (
    IdentificationResult,
    View,
    fit_view_pose,
    identify,
    predict_views,
)
from robot.identification.model import IdentificationModel, parameter_scales
from robot.identification.reduction import (
    Reduction,
    ViewJacobian,
    observation_jacobian,
    reduce_parameters,
)
from robot.identification.selection import Selection, select_d_optimal
from robot.identification.tool_tip import ToolTipRefused
from robot.job import drilling_trajectory
from robot.kinematics import JointState, TriMule
from vision.camera import PAPER_CAMERA, CameraModel
from vision.exceptions import VisionError
from vision.marker import DEFAULT_LAYOUT, MarkerLayout, scaled_layout
from vision.pose import measure_marker

if TYPE_CHECKING:
    from app.station.scenario import Scenario
    from app.station.station import GroundTruth, SimStation

MAX_VIEWS = 40
"""At most this many identification images per station (the issue's budget)."""

MIN_VIEWS = 12
"""At least this many (2 locating views and 10 D-optimal ones, as `TRANSFER_VIEWS`)."""

MIN_TOUR_VIEWS = MIN_VIEWS - 2
"""Fewest D-optimal views a plan takes when fewer candidates than asked are reachable (the two
locating views make up `MIN_VIEWS`)."""


DISTANCES = (0.24, 0.30, 0.36, 0.42)
"""Camera-to-datum distances of the candidate grid, m (the clipping range is 0.2..0.6 m)."""

TILTS_DEG = (0.0, 10.0, 20.0, 30.0)
"""Viewing tilts of the candidate grid, deg from the plate normal (35° at 0.37–0.44 m was refused
by the detector as too oblique in the rendered station)."""


AZIMUTH_STEP_DEG = 45.0
"""Azimuth step of the candidate grid for tilted views, deg."""

JOINT_NAMES = ("rho1", "rho2", "rho3", "A", "C", "theta1", "theta2", "l")


@dataclass(frozen=True)
class Candidate:
    """A reachable view of a datum: which datum (0 primary, 1 secondary), the planned pose."""

    datum: int
    distance: float
    tilt: float
    azimuth: float
    plan: CameraPlan

    @property
    def joints(self) -> JointState:
        return self.plan.joints


@dataclass(frozen=True)
class IdentificationPlan:
    """The pose set for one station.

    Attributes:
        station: the station index.
        candidates: every reachable candidate considered.
        chosen: indices into ``candidates`` of the selected views, in visiting order.
        reduction: the identifiable parameters for the candidate set (QR with pivoting).
        selection: the D-optimal selection's criterion.
        coverage: per joint, the fraction of the drilling poses' range that the chosen views span.
        drilling_ranges, view_ranges: per joint, (low, high) of the drilling poses / chosen views
            (m or rad).
        robot_seconds: time to visit the chosen views at the speed caps (tool tip and tool axis).
        planning_seconds: compute time of the candidates, Jacobians, reduction and selection.
    """

    station: int
    candidates: tuple[Candidate, ...]
    chosen: tuple[int, ...]
    reduction: Reduction
    selection: Selection
    coverage: dict[str, float]
    drilling_ranges: dict[str, tuple[float, float]]
    view_ranges: dict[str, tuple[float, float]]
    robot_seconds: float
    planning_seconds: float


def _joint_values(js: JointState) -> dict[str, float]:
    return {name: float(getattr(js, name)) for name in JOINT_NAMES}


def drilling_joint_ranges(
    station: int, robot: TriMule | None = None, T_B_T: np.ndarray | None = None
) -> dict[str, tuple[float, float]]:
    """Per joint, (low, high) over the station's drilling waypoints through the nominal IK
    (relative to the primary datum at ``T_B_T``, default its nominal pose)."""
    robot = robot or TriMule()
    T_B_T = T_B_datum_nominal(station, 0) if T_B_T is None else T_B_T
    values: dict[str, list[float]] = {n: [] for n in JOINT_NAMES}
    C = None
    for waypoint in drilling_trajectory(station):
        T = T_B_T @ waypoint.T_T_E
        js = robot.inverse(T[:3, 3], T[:3, 2], C_previous=C)
        C = js.C
        for name, value in _joint_values(js).items():
            values[name].append(value)
    return {n: (min(v), max(v)) for n, v in values.items()}


def _partly_in_view(T_C_T: np.ndarray, camera: CameraModel, layout: MarkerLayout) -> bool:
    """Whether some but not all of a marker plate is inside the image (with a 40 px band)."""
    w, h = layout.plate_size
    xs, ys = np.meshgrid(np.linspace(-w / 2, w / 2, 5), np.linspace(-h / 2, h / 2, 5))
    p = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]) @ T_C_T[:3, :3].T + T_C_T[:3, 3]
    if np.all(p[:, 2] <= 0.0):
        return False
    px = camera.project(p[p[:, 2] > 0])
    band = VIEW_MARGIN_PX
    inside = (
        (px[:, 0] > -band) & (px[:, 0] < camera.width + band) & (px[:, 1] > -band) & (px[:, 1] < camera.height + band)
    )
    whole = marker_in_view(T_C_T, camera, layout, margin_px=VIEW_MARGIN_PX)
    return bool(np.any(inside)) and not whole


def candidate_views(
    station: int,
    X: np.ndarray,
    *,
    camera: CameraModel = PAPER_CAMERA,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    robot: TriMule | None = None,
    distances: tuple[float, ...] = DISTANCES,
    tilts_deg: tuple[float, ...] = TILTS_DEG,
    azimuth_step_deg: float = AZIMUTH_STEP_DEG,
    datums_B: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Candidate]:
    """Every grid view of the station's two datums that the robot can reach (see module docstring).

    Args:
        X: the hand-eye ``T_E_C`` the plan assumes (the current calibration).
        datums_B: the datums' poses in B as measured (`locate_datums`); default the nominal ones,
            which are off by the platform deviation D (up to ~20 mm at the datum for 0.5°).
    """
    robot = robot or TriMule()
    datums = datums_B if datums_B is not None else tuple(T_B_datum_nominal(station, j) for j in (0, 1))
    out: list[Candidate] = []
    for datum in (0, 1):
        T_B_T = datums[datum]
        T_T_B = np.linalg.inv(T_B_T)
        for distance in distances:
            for tilt_deg in tilts_deg:
                azimuths = [0.0] if tilt_deg == 0.0 else list(np.arange(0.0, 360.0, azimuth_step_deg))
                for az_deg in azimuths:
                    tilt, az = math.radians(tilt_deg), math.radians(az_deg)
                    # One IK per candidate (`plan_camera_pose`): the mechanism sets the roll and,
                    # with the offset camera, moves its centre a little; identification needs a
                    # reachable view of the marker, not an exact one, and this is ~100x cheaper
                    # than `plan_look_at`'s exact solve.
                    v = view_direction(T_B_T, tilt, az)
                    x0 = np.cross([0.0, 1.0, 0.0], v)
                    x0 /= np.linalg.norm(x0)
                    T_B_C = np.eye(4)
                    T_B_C[:3, :3] = np.column_stack([x0, np.cross(v, x0), v])
                    T_B_C[:3, 3] = T_B_T[:3, 3] - distance * v
                    try:
                        plan = plan_camera_pose(T_B_C, X, robot=robot)
                    except UnreachableError:
                        continue
                    if not marker_in_view(np.linalg.inv(plan.T_B_C) @ T_B_T, camera, layout, margin_px=VIEW_MARGIN_PX):
                        continue
                    # The other datum's marker must be wholly out of the image (or wholly in):
                    # a part of it adds circle-like blobs the detector cannot assign.
                    T_C_other = np.linalg.inv(plan.T_B_C) @ datums[1 - datum]
                    if _partly_in_view(T_C_other, camera, layout):
                        continue
                    tip_T = T_T_B @ plan.T_B_E[:, 3]
                    if tip_T[2] > -WORKPIECE_CLEARANCE:
                        continue
                    out.append(Candidate(datum, distance, tilt, az, plan))
    return out


def candidate_rows(
    model: IdentificationModel, candidates: list[Candidate], n_datums: int = 2
) -> tuple[list[ViewJacobian], Reduction]:
    """Each candidate's linearisation at the nominal robot and the reduction over all of them."""
    q = np.array([c.joints.actuated for c in candidates])
    poses, jacobians = model.pose_jacobians(q, seeds=[c.joints for c in candidates])
    views = [ViewJacobian(T, J, c.datum) for T, J, c in zip(poses, jacobians, candidates, strict=True)]
    return views, reduce_parameters(observation_jacobian(views, n_datums))


def _reduced_rows(views: list[ViewJacobian], reduction: Reduction, n_datums: int) -> list[np.ndarray]:
    """Per view, the (6, r + 6 + 6D) rows of the reduced problem, every column in 0.1 mm / 0.1 mrad units."""
    scales = parameter_scales()[list(reduction.indices)]
    rows = []
    for view in views:
        jac = observation_jacobian([view], n_datums)
        rows.append(np.hstack([jac.robot[:, list(reduction.indices)] * scales, jac.gauge * 1e-4]))
    return rows


def visiting_order(candidates: list[Candidate], chosen: list[int]) -> list[int]:
    """Nearest-neighbour tour of the chosen views by tool-tip distance, from the first chosen."""
    left = list(chosen[1:])
    order = [chosen[0]]
    while left:
        here = candidates[order[-1]].plan.T_B_E[:3, 3]
        nxt = min(left, key=lambda k: float(np.linalg.norm(candidates[k].plan.T_B_E[:3, 3] - here)))
        order.append(nxt)
        left.remove(nxt)
    return order


def plan_identification(
    station: int,
    X: np.ndarray,
    *,
    count: int = MAX_VIEWS,
    camera: CameraModel = PAPER_CAMERA,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    model: IdentificationModel | None = None,
    candidates: list[Candidate] | None = None,
    datums_B: tuple[np.ndarray, np.ndarray] | None = None,
) -> IdentificationPlan:
    """The D-optimal identification pose set of at most ``count`` (≤ 40) views at a station: all
    the reachable candidates when there are fewer (at least `MIN_TOUR_VIEWS`, else ValueError).

    ``datums_B``: measured datum poses to plan around (`candidate_views`)."""
    if not 1 <= count <= MAX_VIEWS:
        raise ValueError(f"count must be in 1..{MAX_VIEWS}, got {count}")
    start = time.perf_counter()
    model = model or IdentificationModel()
    robot = model.nominal
    if candidates is None:
        candidates = candidate_views(station, X, camera=camera, layout=layout, robot=robot, datums_B=datums_B)
    if len(candidates) < MIN_TOUR_VIEWS:
        raise ValueError(
            f"station {station}: only {len(candidates)} reachable candidate views; the identification needs "
            f"{MIN_TOUR_VIEWS}"
        )
    # Fewer reachable views than asked (the datums far from nominal, near the workspace's edge):
    # all of them, rather than no identification (the 100-trial study lost 6 of 300 so).
    count = min(count, len(candidates))
    views, reduction = candidate_rows(model, candidates)
    rows = _reduced_rows(views, reduction, 2)
    selection = select_d_optimal(rows, count)
    order = visiting_order(candidates, list(selection.chosen))
    drilling = drilling_joint_ranges(station, robot, None if datums_B is None else datums_B[0])
    chosen_values = [_joint_values(candidates[k].joints) for k in order]
    view_ranges = {n: (min(v[n] for v in chosen_values), max(v[n] for v in chosen_values)) for n in JOINT_NAMES}
    coverage = {}
    for n in JOINT_NAMES:
        lo, hi = drilling[n]
        vlo, vhi = view_ranges[n]
        if hi - lo < 1e-9:
            coverage[n] = 1.0 if vlo <= lo <= vhi else 0.0
        else:
            coverage[n] = max(0.0, min(hi, vhi) - max(lo, vlo)) / (hi - lo)
    seconds = robot_seconds([candidates[k].plan.T_B_E for k in order])
    return IdentificationPlan(
        station=station,
        candidates=tuple(candidates),
        chosen=tuple(order),
        reduction=reduction,
        selection=selection,
        coverage=coverage,
        drilling_ranges=drilling,
        view_ranges=view_ranges,
        robot_seconds=seconds,
        planning_seconds=time.perf_counter() - start,
    )


# --------------------------------------------------------------------------- views in the station


@dataclass(frozen=True)
class StationViews:
    """The identification images of one station, measured.

    Attributes:
        views: one `robot.identification.estimate.View` per accepted image (marker circle centres,
            distortion and ellipse eccentricity removed, in ideal pixels of ``camera``).
        T_B_T_first: per datum, ``T_B_E · X0 · T_C_T`` of its first accepted view (the start of
            the datum poses in the estimation).
        refused: (candidate index, reason) of the images the detector or pose check refused.
        seconds: compute time of the detection and PnP (rendering excluded: a camera delivers images).
    """

    views: tuple[View, ...]
    T_B_T_first: tuple[np.ndarray, ...]
    refused: tuple[tuple[int, str], ...]
    seconds: float
    T_C_T: dict[str, np.ndarray] = field(default_factory=dict)
    """Per view name, the marker pose PnP measured in that image alone (4x4, m)."""


def observe_station(
    station_sim: SimStation,
    plan: IdentificationPlan,
    X0: np.ndarray,
    camera: CameraModel,
    *,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    indices: tuple[int, ...] | None = None,
    progress: Callable[[str], None] | None = None,
    datums_B: tuple[np.ndarray, np.ndarray] | None = None,
) -> StationViews:
    """Move to each chosen candidate, capture, measure the datum marker.

    Args:
        station_sim: the simulated station, at ``plan.station``.
        plan: the pose set; ``indices`` (default ``plan.chosen``) picks which candidates to visit.
        X0, camera: the current self-calibration (hand-eye and intrinsics).
        progress: called with one line per view.
        datums_B: the located datum poses (to find the planned marker in the image).
    """
    seconds = 0.0
    points = layout.points_3d
    views: list[View] = []
    first: dict[int, np.ndarray] = {}
    refused: list[tuple[int, str]] = []
    measured_poses: dict[str, np.ndarray] = {}
    chosen = plan.chosen if indices is None else indices
    for n, k in enumerate(chosen, start=1):
        candidate = plan.candidates[k]
        station_sim.set_joints(candidate.joints)
        capture = station_sim.capture()
        # Several whole markers can be in view: ask for the one this view was planned for.
        T_B_T = T_B_datum_nominal(plan.station, candidate.datum) if datums_B is None else datums_B[candidate.datum]
        T_C_T_plan = np.linalg.inv(capture.T_B_E @ X0) @ T_B_T
        expected = camera.ideal().project(T_C_T_plan[:3, 3][None])[0]
        tic = time.perf_counter()
        try:
            measured = measure_marker(capture.rgb, camera, layout=layout, expected_px=(expected[0], expected[1]))
        except VisionError as exc:
            seconds += time.perf_counter() - tic
            refused.append((k, str(exc)))
            if progress:
                progress(f"view {n}/{len(chosen)}: refused ({exc})")
            continue
        seconds += time.perf_counter() - tic
        pixels = measured.detection.centres_ideal_px - measured.pose.eccentricity_px
        q = station_sim.joints  # where the controller says it is: a driven robot may differ from the plan
        views.append(View(q.actuated, candidate.datum, points, pixels, f"view{k}", q))
        first.setdefault(candidate.datum, capture.T_B_E @ X0 @ measured.pose.T_C_T)
        measured_poses[f"view{k}"] = measured.pose.T_C_T
        if progress:
            progress(f"view {n}/{len(chosen)}: datum {candidate.datum}, {measured.pose.rms_px:.3f} px")
    missing = [d for d in (0, 1) if d not in first]
    if missing:
        raise StationError(f"station {plan.station}: no accepted view of datum {missing[0]}")
    return StationViews(tuple(views), (first[0], first[1]), tuple(refused), seconds, measured_poses)


HOLD_OUT_EVERY = 10
"""One view in this many of the tour is held out of the fit and predicted (4 of 38)."""


def held_out_views(tour: Sequence[View]) -> list[View]:
    """The tour's views kept out of the fit and predicted from it: every `HOLD_OUT_EVERY`-th, and
    the last one of a tour too short for that (--views 12 with a refused view leaves 9), so that a
    tour of at least one view always has a prediction on a view the fit did not see."""
    held = [v for i, v in enumerate(tour) if i % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1]
    return held or list(tour[-1:])


LOCATE_DISTANCE = 0.32
"""Camera-to-datum distance of the locating view, m (square-on: the field of view there is
±0.18 m, room for the ~20 mm the nominal datum is off by)."""


LOCATE_LIMITS = SPOT_LOOK_LIMITS
"""Pose acceptance of the square-on locating view: it only has to place the datum to plan around
(a few mm); its PIXELS join the fit, where the pose's own uncertainty plays no part. The
measuring limits refused it as ambiguous in 8 of 18 uncalibrated study case-trials (0.05–0.09°
1-σ at 0.32 m square-on against 0.05°); the planar twin is still refused. The same limits as the
test spots' square-on look (`SPOT_LOOK_LIMITS`)."""


def locate_datums(
    station_sim: SimStation,
    station: int,
    X0: np.ndarray,
    camera: CameraModel,
    *,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[View, ...]]:
    """One square-on view of each datum from its nominal pose: ``T_B_T = T_B_E · X0 · T_C_T``.

    Returns the two measured poses in B and the two views (they join the fit).

    Raises:
        StationError: a datum is not found in its locating view.
    """
    robot = station_sim.robot
    points = layout.points_3d
    poses, views = [], []
    for datum in (0, 1):
        T_B_T = T_B_datum_nominal(station, datum)
        plan = plan_look_at(T_B_T, LOCATE_DISTANCE, 0.0, 0.0, X0, robot=robot)
        station_sim.set_joints(plan.joints)
        capture = station_sim.capture()
        try:
            measured = measure_marker(capture.rgb, camera, layout=layout, limits=LOCATE_LIMITS)
        except VisionError as exc:
            raise StationError(f"station {station}: datum {datum} not found in its locating view ({exc})") from None
        poses.append(capture.T_B_E @ X0 @ measured.pose.T_C_T)
        pixels = measured.detection.centres_ideal_px - measured.pose.eccentricity_px
        q = station_sim.joints
        views.append(View(q.actuated, datum, points, pixels, f"locate{datum}", q))
    return (poses[0], poses[1]), tuple(views)


class PosingCell(Protocol):
    """What the identification needs of a cell: the controller's nominal kinematics, joint moves,
    captures (a `SimStation`, or the study's truth-free `app.study.cell.Controller`)."""

    @property
    def robot(self) -> TriMule: ...

    @property
    def joints(self) -> JointState:
        """The joints the controller reports after the last move (the views record these)."""
        ...

    def set_joints(self, joints: JointState) -> None: ...

    def capture(self) -> Any: ...


@dataclass(frozen=True)
class StationIdentificationViews:
    """The measured identification images of one station, ready for `fit_identification`.

    Attributes:
        station: the station index.
        views: the locating views, then the D-optimal tour's accepted views (joints and pixels).
        datums_B: both datums' poses in B located from the locating views (4x4, m), the fit's start.
        identifiable: the robot parameters the QR reduction keeps for the candidate set.
        unidentifiable: the others, each with why (`robot.identification.reduce` report rows).
        images: images taken (locating + tour, refused ones included).
        refused: (candidate index, reason) of the tour images the detector refused.
        robot_seconds: robot time of the locating moves and the tour at the speed caps, s.
        planning_seconds, detection_seconds: compute time of the plan and of detection + PnP, s.
    """

    station: int
    views: tuple[View, ...]
    datums_B: tuple[np.ndarray, np.ndarray]
    identifiable: tuple[str, ...]
    images: int
    refused: tuple[tuple[int, str], ...]
    robot_seconds: float
    planning_seconds: float
    detection_seconds: float
    unidentifiable: tuple[dict[str, Any], ...] = ()
    spots: SpotRun | str | None = None
    """The test spots drilled after the tour (`app.station.spots`), why they could not be, or None
    when not asked for; ``images`` and ``robot_seconds`` include them."""


def capture_identification_views(
    cell: PosingCell,
    station: int,
    X0: np.ndarray,
    camera: CameraModel,
    *,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    count: int = MAX_VIEWS,
    model: IdentificationModel | None = None,
    progress: Callable[[str], None] | None = None,
    test_spots: bool = False,
) -> StationIdentificationViews:
    """Locate both datums (one view each), plan ``count - 2`` D-optimal views around them, visit,
    capture and measure each (`locate_datums`, `plan_identification`, `observe_station`).
    ``test_spots``: then drill and image the test spots (`drill_test_spots`; the tour gives up
    `MAX_ROUNDS` of its images to them; the cell must drill: `app.station.spots.SpottingCell`).

    Args:
        cell: the parked cell (its carriage at ``station``).
        X0, camera, layout: the current calibration (hand-eye, self-calibrated intrinsics, the
            marker at its calibrated print scale).

    Raises:
        StationError: a datum is not found, or no tour view of one is accepted.
    """
    model = model or IdentificationModel()
    datums, locate = locate_datums(cell, station, X0, camera, layout=layout)  # type: ignore[arg-type]
    spots: SpotRun | str | None = None
    reserve = 0
    if test_spots and count - len(locate) - MAX_ROUNDS < MIN_TOUR_VIEWS:
        spots = f"{count} identification images leave none for the test spots: they need {MIN_VIEWS + MAX_ROUNDS}"
    elif test_spots:
        reserve = MAX_ROUNDS
    plan = plan_identification(
        station, X0, count=count - len(locate) - reserve, camera=camera, layout=layout, datums_B=datums, model=model
    )
    if progress:
        progress(
            f"pose set: {len(plan.chosen)} of {len(plan.candidates)} candidates, "
            f"{len(plan.reduction.identifiable)} identifiable parameters, robot {plan.robot_seconds:.0f} s"
        )
    observed = observe_station(cell, plan, X0, camera, layout=layout, datums_B=datums, progress=progress)  # type: ignore[arg-type]
    if reserve:
        try:
            spots = drill_test_spots(cell, datums[0], X0, camera, layout, progress=progress)  # type: ignore[arg-type]
        except (StationError, VisionError) as exc:  # the tour stands without them
            spots = f"test spots: {exc}"
    spot_images, spot_seconds = (spots.images, spots.robot_seconds) if isinstance(spots, SpotRun) else (0, 0.0)
    locate_poses = [model.nominal.tool_pose(v.seed) for v in locate if v.seed is not None]
    tour = [plan.candidates[k].plan.T_B_E for k in plan.chosen]
    return StationIdentificationViews(
        station=station,
        views=tuple(locate) + tuple(observed.views),
        datums_B=datums,
        identifiable=tuple(plan.reduction.identifiable),
        images=len(locate) + len(plan.chosen) + spot_images,
        refused=observed.refused,
        robot_seconds=robot_seconds(locate_poses + tour) + spot_seconds,
        planning_seconds=plan.planning_seconds,
        detection_seconds=observed.seconds,
        unidentifiable=tuple(plan.reduction.report()["unidentifiable"]),
        spots=spots,
    )


def uncalibrated_levels() -> ErrorLevels:
    """DESIGN.md's profile ``uncalibrated``: the realistic levels with ``robot_geometric_rms_mm = 0.5``."""
    _, levels = load_profile("realistic")
    return replace(levels, robot_geometric_rms_mm=0.5)


@dataclass(frozen=True)
class RobotCalibrationRun:
    """One identification in the simulated station, with what only the simulator can score.

    Attributes:
        document: the ``robot_calibration.json`` content.
        hole_error_mm: truth-scored worst-axis hole error (axes of B, the study's metric; drill
            poses executed by the true robot under the drilling load), mm, per
            method ``"identified"`` and ``"without_identification"`` (same views, X and datums
            re-fitted, nominal robot).
        normality_deg: the same for the tool axis against the plate normal, deg.
    """

    document: dict[str, Any]
    hole_error_mm: dict[str, float]
    normality_deg: dict[str, float]
    hole_axes_mm: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    """Per method, the worst error over the holes along each axis of B (x, y, z; z is the
    drilling direction), mm."""
    held_out_station: dict[str, Any] | None = None
    """With ``held_out_station``: the parameters identified here used at another station (truth-scored)."""


def _hole_errors(
    result: IdentificationResult, truth: GroundTruth, station: int, model: IdentificationModel
) -> tuple[float, float, tuple[float, float, float]]:
    """Worst-axis hole error (mm, axes of B) and normality (deg) when the station's drilling path is
    compensated through ``result`` and executed by the TRUE robot under the drilling load
    (`app.station.scoring.score_path`: compliance under the head's weight and the thrust, backlash
    from the last measuring view, thermal drift to the drilling time, repeatability, encoders).

    The path: M, the best fit of both identified datum poses onto the job's (`fit_to_job`), moves
    the nominal path; the joint targets come through the identified model
    (`through_identified_robot`; the nominal robot when ``result.delta`` is zero)."""
    from app.pipeline.compensate import identified_station_path
    from app.station.scoring import score_path

    _, commanded = identified_station_path(station, result.T_B_T, result.delta, model=model)
    score = score_path(station, commanded, truth)
    axes = np.max(np.array([h.after_mm for h in score.holes]), axis=0)
    return float(np.max(axes)), score.orientation_after_deg, (float(axes[0]), float(axes[1]), float(axes[2]))


def calibrate_robot_in_station(
    *,
    station: int = 0,
    seed: int = 0,
    levels: ErrorLevels | None = None,
    count: int = MAX_VIEWS,
    progress: Callable[[str], None] = print,
    held_out_station: int | None = None,
    errors: CellErrors | None = None,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
    tool_presetter: bool = False,
    test_spots: bool = False,
) -> RobotCalibrationRun:
    """Self-calibrate the camera (the current routine), then identify the robot at ``station``.

    ``test_spots``: also drill and image the test spots after the tour (`app.station.spots`) and
    set the tool tip from them (`with_test_spots`; the tour gives up `spots.MAX_ROUNDS` images).

    ``robot_accuracy_mm``: the robot's stated accuracy, the fit's prior (`DEFAULT_ROBOT_ACCURACY_MM`).
    ``tool_presetter``: also read the station's tool presetter (`SimStation.tool_presetter`) and hold
    the tool length at its reading in the fit (no camera on the spindle sees it).

    ``errors``: a drawn cell to use instead of ``draw_cell_errors(levels, seed)`` (diagnostics).

    Images: 2 locating views plus at most ``count - 2`` D-optimal views (``count`` ≤ 40).
    ``held_out_station``: also carry the identified parameters to that station (`transfer_to_station`).
    """
    from app.station.calibration import T_E_C_DESIGN, collect_and_solve
    from app.station.calibration import plan_views as calibration_views
    from app.station.station import SimStation

    identification_prior(robot_accuracy_mm)  # refuses a bad setting before any rendering
    levels = uncalibrated_levels() if levels is None else levels
    if errors is None:
        errors = None if levels.is_ideal else draw_cell_errors(levels, seed)
    model = IdentificationModel()
    with SimStation(station, seed=seed, errors=errors) as sim:
        progress("hand-eye self-calibration (the current routine) ...")
        selfcal = collect_and_solve(sim, calibration_views(16, seed), T_E_C_DESIGN)
        X0 = selfcal.X
        camera = selfcal.camera or sim.camera
        layout = DEFAULT_LAYOUT
        layout_scale = selfcal.joint.target_scale if selfcal.joint is not None else 1.0
        if selfcal.joint is not None and selfcal.joint.target_scale != 1.0:
            layout = scaled_layout(DEFAULT_LAYOUT, selfcal.joint.target_scale)
        datums, locate = locate_datums(sim, station, X0, camera, layout=layout)
        reserve = MAX_ROUNDS if test_spots else 0
        plan = plan_identification(
            station, X0, count=count - len(locate) - reserve, camera=camera, layout=layout, datums_B=datums
        )
        progress(
            f"pose set: {len(plan.chosen)} of {len(plan.candidates)} candidates, {len(plan.reduction.identifiable)} "
            f"identifiable parameters, robot {plan.robot_seconds:.0f} s at the speed caps"
        )
        observed = observe_station(sim, plan, X0, camera, layout=layout, datums_B=datums, progress=progress)
        spot_run = drill_test_spots(sim, datums[0], X0, camera, layout, progress=progress) if test_spots else None
        truth = sim.truth()
        tool_m = sim.tool_presetter() if tool_presetter else None
    if tool_m is not None:
        try:
            checked_tool_length_error_m(tool_m, "the station's tool presetter read")
        except ValueError as exc:
            raise StationError(str(exc)) from None
        progress(tool_presetter_line(tool_m))
    # Every HOLD_OUT_EVERY-th view of the tour is kept out of the fit and predicted from it.
    held = held_out_views(observed.views)
    held_names = {v.name for v in held}
    views = list(locate) + [v for v in observed.views if v.name not in held_names]
    result = fit_identification(
        views,
        plan.reduction.identifiable,
        X0,
        datums,
        camera,
        model=model,
        robot_accuracy_mm=robot_accuracy_mm,
        tool_length_error_m=tool_m,
    )
    tip_fit = None
    if spot_run is not None:
        try:
            result, tip_fit = with_test_spots(
                result,
                spot_run.looks,
                spot_run.drilled,
                camera,
                layout,
                model=model,
                tool_length_held=tool_m is not None,
            )
        except (ToolTipRefused, VisionError, UnreachableError) as exc:
            raise StationError(f"station {station}: the test spots are refused ({exc})") from None
        progress(
            "test spots: "
            + ", ".join(f"{n} {v * 1e3:+.4f} {'mm' if n == 'L_t' else 'mrad'}" for n, v in tip_fit.correction.items())
            + f" (worst residual {np.abs(tip_fit.residuals_m).max() * 1e3:.4f} mm; each spot predicted from the "
            f"other: worst {np.nanmax(np.abs(tip_fit.held_out_m)) * 1e3:.4f} mm)"
        )
    # Compute: planning, detection and the fit (the simulator's rendering is not counted).
    compute = plan.planning_seconds + observed.seconds + result.seconds
    if spot_run is not None:
        compute += spot_run.seconds
    without = identify(model, views, (), X0, datums, ideal_camera_of(camera), f_scale_px=0.1)
    # Robot time: the locating moves (from the first to the second datum) and the tour, at the caps.
    locate_poses = [model.nominal.tool_pose(v.seed) for v in locate if v.seed is not None]
    tour = [plan.candidates[k].plan.T_B_E for k in plan.chosen]
    robot_time = robot_seconds(locate_poses + tour) + (spot_run.robot_seconds if spot_run is not None else 0.0)

    hole: dict[str, float] = {}
    normal: dict[str, float] = {}
    axes: dict[str, tuple[float, float, float]] = {}
    for name, fit in (("identified", result), ("without_identification", without)):
        hole[name], normal[name], axes[name] = _hole_errors(fit, truth, station, model)

    held_out = []
    for label, fit in (("identified", result), ("without_identification", without)):
        for view, (T_C_T, rms) in zip(held, predict_views(model, fit, held), strict=True):
            # Measured: the view's own pose in the same intrinsics as the prediction.
            T_meas = fit_view_pose(view, fit.camera, T_C_T, fit.target_scale)
            d = np.linalg.inv(T_meas) @ T_C_T
            held_out.append(
                {
                    "name": view.name,
                    "model": label,
                    "rms_px": rms,
                    "translation_mm": float(np.linalg.norm(T_C_T[:3, 3] - T_meas[:3, 3])) * 1e3,
                    "rotation_deg": math.degrees(math.acos(min(1.0, (float(np.trace(d[:3, :3])) - 1.0) / 2.0))),
                }
            )
    transfer = None
    if held_out_station is not None and errors is not None and errors.robot is not None:
        transfer = transfer_to_station(held_out_station, seed, errors, model, result, camera, layout, progress=progress)
    document = identification_document(
        station,
        result,
        list(plan.reduction.identifiable),
        plan.reduction.report()["unidentifiable"],
        views,
        observed.refused,
        camera,
        layout_scale=layout_scale,
        robot_accuracy_mm=robot_accuracy_mm,
        tool_length_error_m=tool_m,
        spot_set=() if tip_fit is None else tuple(tip_fit.correction),
    )
    if tip_fit is not None and spot_run is not None:
        document["test_spots"] = spots_document(tip_fit, spot_run.drilled)
    document.update(
        {
            "held_out": held_out,
            "images": len(locate) + len(plan.chosen) + (spot_run.images if spot_run is not None else 0),
            "robot_seconds": robot_time,
            "compute_seconds": compute,
            "compute_seconds_parts": {
                "planning": plan.planning_seconds,
                "detection": observed.seconds,
                "estimation": result.seconds,
                "estimation_cpu": result.cpu_seconds,
            },
            "without_identification_rms_px": without.rms_px,
        }
    )
    return RobotCalibrationRun(document, hole, normal, hole_axes_mm=axes, held_out_station=transfer)


TRANSFER_VIEWS = 12
"""Images at the held-out station: 2 locating views and 10 D-optimal ones, to re-measure the datums
and X there (the robot parameters are not re-estimated)."""


def transfer_to_station(
    station: int,
    seed: int,
    errors: CellErrors,
    model: IdentificationModel,
    identified: IdentificationResult,
    camera: CameraModel,
    layout: MarkerLayout,
    *,
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Parameters identified at one station, used at another: the datums and X are re-fitted from
    `TRANSFER_VIEWS` images with the robot held at the identified parameters, and with the
    nominal robot; the holes are scored from the simulator's truth (same robot, that station's D).
    Also the full identification at that station from the same images, for reference."""
    from app.station.station import SimStation

    with SimStation(station, seed=seed, errors=errors) as sim:
        datums, locate = locate_datums(sim, station, identified.X, camera, layout=layout)
        plan = plan_identification(
            station, identified.X, count=TRANSFER_VIEWS - len(locate), camera=camera, layout=layout, datums_B=datums
        )
        observed = observe_station(sim, plan, identified.X, camera, layout=layout, datums_B=datums)
        truth = sim.truth()
    views = list(locate) + list(observed.views)
    cam = identified.camera  # the intrinsics refined with the robot (ideal-pixel space)
    fits = {
        "transferred": identify(model, views, (), identified.X, datums, cam, delta0=identified.delta, f_scale_px=0.1),
        "nominal": identify(model, views, (), identified.X, datums, cam, f_scale_px=0.1),
    }
    out: dict[str, Any] = {"station": station, "images": len(locate) + len(plan.chosen), "methods": {}}
    for name, fit in fits.items():
        hole, normal, _ = _hole_errors(fit, truth, station, model)
        out["methods"][name] = {"hole_error_mm": hole, "normality_deg": normal, "rms_px": fit.rms_px}
        progress(
            f"  held-out station {station} ({out['images']} images), {name}: worst axis {hole:.4f} mm, "
            f"normality {normal:.4f} deg, {fit.rms_px:.4f} px"
        )
    return out


def run_calibrate_robot(
    out: str,
    *,
    seed: int = 0,
    station: int = 0,
    scenario: Scenario | None = None,
    held_out_station: int | None = None,
    views: int = MAX_VIEWS,
    robot_accuracy_mm: float = DEFAULT_ROBOT_ACCURACY_MM,
    tool_presetter: bool = False,
    test_spots: bool = False,
) -> RobotCalibrationRun:
    """`trimule calibrate --robot`: identify in the simulated station, print, write the file atomically.

    ``views``: identification images (2 locating + D-optimal ones), ``MIN_VIEWS``..``MAX_VIEWS``.
    ``robot_accuracy_mm``: the robot's stated RMS accuracy before identification, the fit's prior.
    ``tool_presetter``: set the tool length from the station's presetter; ``test_spots``: set the tool
    tip from test spots (both `calibrate_robot_in_station`)."""
    target = Path(out)
    if target.is_dir():
        raise OSError(f"--out {out} is a directory; give the robot calibration file's path")
    if not target.parent.resolve().is_dir():
        raise OSError(f"--out {out}: folder {target.parent} does not exist")
    levels = scenario.errors if scenario is not None else None
    if scenario is not None:
        station = scenario.station
    if held_out_station is not None and held_out_station == station:
        raise StationError(f"--held-out-station {held_out_station}: must differ from the station identified at")
    if not MIN_VIEWS <= views <= MAX_VIEWS:
        raise StationError(f"--views {views}: expected {MIN_VIEWS}..{MAX_VIEWS} identification images")
    if test_spots and views < MIN_VIEWS + MAX_ROUNDS:
        raise StationError(
            f"--views {views} with --test-spots: expected at least {MIN_VIEWS + MAX_ROUNDS} (the spots' looks take "
            f"up to {MAX_ROUNDS} of them)"
        )
    try:
        checked_robot_accuracy_mm(robot_accuracy_mm, "--robot-accuracy-mm")
    except ValueError as exc:
        raise StationError(str(exc)) from None
    run = calibrate_robot_in_station(
        station=station,
        seed=seed,
        levels=levels,
        held_out_station=held_out_station,
        count=views,
        robot_accuracy_mm=robot_accuracy_mm,
        tool_presetter=tool_presetter,
        test_spots=test_spots,
    )
    doc = run.document
    parts = doc["compute_seconds_parts"]
    print(
        f"robot identification at station {station}: {len(doc['parameters'])} parameters, "
        f"{len(doc['unidentifiable'])} unidentifiable, {doc['reprojection_rms_px']:.4f} px RMS "
        f"(nominal robot: {doc['without_identification_rms_px']:.4f} px)"
    )
    print(
        f"  {doc['images']} images, robot {doc['robot_seconds']:.0f} s at 50 mm/s and 20 deg/s, compute "
        f"{doc['compute_seconds']:.1f} s (planning {parts['planning']:.1f}, detection {parts['detection']:.1f}, "
        f"estimation {parts['estimation']:.1f} s wall / {parts['estimation_cpu']:.1f} s CPU)"
    )
    for label in ("identified", "without_identification"):
        rows = [h for h in doc["held_out"] if h["model"] == label]
        if rows:
            print(
                f"  held-out views ({len(rows)}), {label}: worst {max(h['rms_px'] for h in rows):.4f} px, "
                f"{max(h['translation_mm'] for h in rows):.4f} mm, {max(h['rotation_deg'] for h in rows):.4f} deg "
                "against the view's own pose"
            )
    for item in doc["views_rejected"]:
        print(f"  rejected {item['name']}: {item['reason']}")
    for name in run.hole_error_mm:
        print(
            f"  holes (simulator truth), {name}: worst axis {run.hole_error_mm[name]:.4f} mm "
            f"(x/y/z of B {'/'.join(f'{v:.4f}' for v in run.hole_axes_mm[name])}; z is along the drill), "
            f"normality {run.normality_deg[name]:.4f} deg"
        )
    write_json_atomic(out, doc)
    print(f"wrote {out}")
    return run
