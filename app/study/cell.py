"""One simulated cell per trial: the error profile, its seeded draw, and the truth-free controller view.

The seam to the truth-side error model (`app.station.cell_errors`): a profile gives the
`ErrorLevels`; each trial draws one `CellErrors` realisation from them with its own seed and
builds the `SimStation` that renders and executes through it. The measurement pipeline never
gets that station: it gets a `Controller`, which offers only what a real cell's controller and
camera deliver (the nominal kinematics, the commanded joints, posing, captures).
"""

from __future__ import annotations

import numpy as np

from app.station import Capture, SimStation
from app.station.board_views import BoardCapture
from app.station.cell_errors import ErrorLevels, draw_cell_errors, load_profile
from robot.kinematics import JointState, TriMule


def load_levels(profile: str) -> tuple[str, ErrorLevels]:
    """``(name, ErrorLevels)`` of a built-in profile (``ideal``, ``realistic``) or a TOML file.

    Raises `ScenarioError` naming the profile or key when it is unknown or malformed.
    """
    return load_profile(profile)


def level_dict(levels: ErrorLevels) -> dict[str, float]:
    """Every level of a profile by key (the JSON's ``profile.errors``)."""
    return levels.as_dict()


BUDGET_GROUPS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("robot geometric", "varying", ("robot_geometric_rms_mm",)),
    ("robot base offset", "rigid per station", ("robot_base_offset_mm", "robot_base_offset_deg")),
    (
        "robot repeatability+encoders",
        "varying per move",
        (
            "robot_repeatability_mm",
            "robot_repeatability_deg",
            "encoder_resolution_um",
            "encoder_resolution_deg",
        ),
    ),
    ("compliance: weight+thrust", "varying with pose", ("robot_stiffness_N_per_um", "drill_thrust_N")),
    ("thermal drift", "varying with time", ("thermal_drift_um_per_min",)),
    ("backlash", "varying with direction", ("backlash_um",)),
    (
        "camera intrinsics",
        "fixed per cell",
        (
            "focal_error_pct",
            "principal_point_px",
            "distortion_k1",
            "distortion_k2",
            "distortion_p12",
        ),
    ),
    (
        "image: noise, light, blur",
        "varying per view",
        (
            "image_noise_grey",
            "lighting_variation_pct",
            "vignetting_pct",
            "defocus_blur_px",
        ),
    ),
    ("marker print", "fixed per marker", ("marker_scale_pct", "marker_flatness_mm")),
    ("marker placement", "fixed per marker", ("marker_placement_mm", "marker_placement_deg")),
    ("depth sensor", "varying per view", ("depth_noise_mm_at_300", "depth_quantisation_mm_at_300")),
)
"""The error budget's groups: (name, how the error behaves, keys). Every key of `ErrorLevels` is in
exactly one group. "rigid" errors are one transform per station (datum compensation removes them);
"varying" ones differ between the measuring and the drilling poses, or between views."""


def single_source_levels(levels: ErrorLevels) -> list[tuple[str, float, ErrorLevels]]:
    """For the error budget: ``(key, level, levels with only that source on)`` per non-zero source."""
    return [(key, value, levels.only(key)) for key, value in levels.as_dict().items() if value != 0]


def budget_group_levels(levels: ErrorLevels) -> list[tuple[str, str, dict[str, float], ErrorLevels]]:
    """For the error budget: ``(group, behaviour, {key: level}, levels with only that group on)``
    per group with a non-zero source (`BUDGET_GROUPS`)."""
    out = []
    for name, behaviour, keys in BUDGET_GROUPS:
        on = {k: getattr(levels, k) for k in keys if getattr(levels, k) != 0}
        if on:
            out.append((name, behaviour, on, levels.only_group(tuple(on))))
    return out


def trial_seed(study_seed: int, trial: int) -> int:
    """A 32-bit seed per (study seed, trial): independent streams, reproducible one by one."""
    return int(np.random.SeedSequence([int(study_seed), int(trial)]).generate_state(1)[0])


def build_station(levels: ErrorLevels, seed: int, station: int = 0) -> SimStation:
    """The trial's simulated cell: the profile's error sources drawn with ``seed`` (truth side)."""
    return SimStation(station, seed=seed, errors=draw_cell_errors(levels, seed))


class Controller:
    """What the measurement pipeline may use of a station: a real controller's and camera's offer.

    The nominal kinematics (``robot``), the commanded joints, posing by joints (the controller's
    move, executed in simulated time) and captures. No ground truth, deviation or error draw is
    reachable through it.
    """

    def __init__(self, station: SimStation) -> None:
        self.__station = station

    @property
    def robot(self) -> TriMule:
        """The controller's (nominal) kinematics."""
        return self.__station.robot

    @property
    def station(self) -> int:
        """The track station the carriage is parked at."""
        return self.__station.station

    @property
    def joints(self) -> JointState:
        """The commanded joint state."""
        return self.__station.joints

    def set_joints(self, joints: JointState) -> None:
        """Move to a joint state (teleported: the motion's duration plays no part in a measurement)."""
        self.__station.set_joints(joints)

    def capture(self, *, supersample: int = 1) -> Capture:
        """One view: image, depth, the controller's T_B_E, the nominal camera (``supersample``:
        `SimStation.capture`'s render fidelity, for the test spots' looks)."""
        return self.__station.capture(supersample=supersample)

    def drill_spot(self, joints: JointState) -> None:
        """A spot-drilling cycle at ``joints`` (the cell drills; the result is seen only in images)."""
        self.__station.drill_spot(joints)

    def tool_presetter(self, reading: int = 0) -> float:
        """A tool presetter's reading of the tool length against the controller's, m (an
        instrument a real cell has; its noise is the instrument's, `SimStation.tool_presetter`)."""
        return self.__station.tool_presetter(reading)

    def capture_board_views(self, n: int | None = None) -> list[BoardCapture]:
        """Views of the ChArUco intrinsics board through the cell's camera (images only)."""
        return self.__station.capture_board_views(n)
