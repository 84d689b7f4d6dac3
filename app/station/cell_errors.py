"""The cell's error sources on the TRUTH side of the station: levels, profiles, one seeded draw.

The measurement pipeline never sees anything in this module. A scenario's ``[errors]`` table, or
a profile file (``ideal``, ``realistic`` or a TOML path), gives the *levels* (`ErrorLevels`); a
trial seed turns them into one *realisation* (`CellErrors`): the true robot, the true camera, the
printed marker, and the seeds of the per-pose and per-view noise. `SimStation(errors=...)` builds
the truth from it; the `Capture` keeps carrying only the nominal (datasheet) camera and the
controller's nominal-FK ``T_B_E``.

Keys, units and meanings (DESIGN.md "Error model", plus the extras a metrologist expects; every
realistic default is cited in notes/error-sources.md):

=============================  ======  ================================================================
key                            unit    meaning (0 = source off)
=============================  ======  ================================================================
robot_geometric_rms_mm         mm      RMS TCP position error over the robot's task workspace from
                                       kinematic-parameter errors (the controller keeps the nominal
                                       ones), AFTER the best-fit rigid transform: the part that varies
robot_repeatability_mm         mm      σ per axis of B of the position of every executed pose (ISO 9283)
robot_repeatability_deg        deg     σ per axis of its orientation
encoder_resolution_um          µm      strut (ρ1, ρ2, ρ3) encoder step; executed struts are quantised
encoder_resolution_deg         deg     wrist (A, C) encoder step
focal_error_pct                %       true fx = fy = nominal·(1 + e), e uniform in ±level
principal_point_px             px      true (cx, cy) = nominal + uniform ±level per axis
distortion_k1                  –       true k1 uniform in ±level (nominal k1 is the datasheet's, 0)
distortion_k2                  –       true k2 uniform in ±level
distortion_p12                 –       true tangential (decentring) p1, p2, each uniform in ±level
image_noise_grey               grey    σ of Gaussian noise on the grey image the detector sees (0–255)
lighting_variation_pct         %       per-view exposure gain uniform in ±level, plus a linear light
                                       gradient across the frame of up to ±level/2 in a random direction
vignetting_pct                 %       brightness loss at the image corner (cos⁴-like, ∝ r²)
defocus_blur_px                px      Gaussian blur σ at 0.1 m from the focus distance (`FOCUS_DISTANCE`),
                                       thin-lens law σ ∝ |1/z − 1/z_focus|
marker_scale_pct               %       printed marker scale uniform in ±level (about the marker centre)
marker_flatness_mm             mm      peak bow of each printed marker (cylindrical, random direction)
depth_noise_mm_at_300          mm      σ of depth at z = 0.3 m, growing with z²
depth_quantisation_mm_at_300   mm      depth step at 0.3 m from disparity quantisation (∝ z²)
robot_base_offset_mm           mm      σ per axis of the robot base's rigid offset, drawn per station
robot_base_offset_deg          deg     σ per axis of its rotation, drawn per station
robot_stiffness_N_per_um       N/µm    tool-tip stiffness along the tool axis (workspace mean); the
                                       head's weight loads every pose (`true_robot.HEAD_MASS_KG`)
drill_thrust_N                 N       drilling thrust along −z_E at the drilling poses only (needs
                                       ``robot_stiffness_N_per_um`` > 0 to deflect anything)
thermal_drift_um_per_min       µm/min  tool-tip drift speed in B (direction drawn per trial) over the
                                       simulated time (`MOVE_TIME_S`, `CAPTURE_TIME_S`, `MEASURE_TO_DRILL_S`)
marker_placement_mm            mm      σ per in-plane axis (x_T, y_T) of each datum marker's true pose vs
                                       the one the job uses (a CMM's knowledge of marker vs holes)
marker_placement_deg           deg     σ of its in-plane turn about z_T (the print lies on its plate)
backlash_um                    µm      strut backlash: a strut that reverses lags by this much
=============================  ======  ================================================================

Every level is non-negative and bounded (`LIMITS`); a bad table or profile raises `ScenarioError`
naming the key. Same (levels, seed) → the same realisation, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.station.errors import ScenarioError, read_toml
from robot.track import STATION_X

PROFILES_DIR = Path(__file__).resolve().parent.parent / "profiles"
"""Built-in profiles shipped as package data: ``app/profiles/<name>.toml``."""

FOCUS_DISTANCE = 0.30
"""Distance the lens is focused at, m: the app's measuring distance (`app.pipeline.datum.MEASURING_DISTANCE`)."""

DEFOCUS_REFERENCE_OFFSET = 0.10
"""``defocus_blur_px`` is the blur σ at this distance beyond the focus distance, m."""

DEPTH_REFERENCE_Z = 0.30
"""Depth at which the depth-noise and quantisation levels are stated, m."""

# Streams of the trial seed: one generator per purpose, so adding draws to one never shifts another.
STREAM_DRAW, STREAM_POSE, STREAM_VIEW, STREAM_EXECUTE, STREAM_NOISE, STREAM_DEPTH = 0, 1, 2, 3, 4, 5
STREAM_BOARD = 6  # the ChArUco views of the intrinsics calibration (app.station.board_views)
STREAM_PRESETTER = 7  # the tool presetter's readings (SimStation.tool_presetter)
# Child streams of STREAM_DRAW (each source its own: a budget's source alone draws the same values).
_DRAW_ROBOT, _DRAW_BASE, _DRAW_DRIFT, _DRAW_PLACEMENT = 1, 2, 3, 4

MOVE_TIME_S = 3.0
"""Simulated time of one robot move (travel and settle), s: the clock the thermal drift runs on."""

CAPTURE_TIME_S = 0.5
"""Simulated time of one capture (exposure, transfer), s."""

MEASURE_TO_DRILL_S = 60.0
"""Simulated time from the last measuring view of a station to its first drilled hole (computing M,
planning, tool change, clamping), s. [assumed]"""

HOLE_TIME_S = 20.0
"""Simulated time between two drilled holes (approach, clamp, drill, retract), s. [assumed]"""


@dataclass(frozen=True)
class ErrorLevels:
    """Levels of every truth-side error source (see the module docstring for units); all 0 = ideal."""

    robot_geometric_rms_mm: float = 0.0
    robot_repeatability_mm: float = 0.0
    robot_repeatability_deg: float = 0.0
    encoder_resolution_um: float = 0.0
    encoder_resolution_deg: float = 0.0
    focal_error_pct: float = 0.0
    principal_point_px: float = 0.0
    distortion_k1: float = 0.0
    distortion_k2: float = 0.0
    distortion_p12: float = 0.0
    image_noise_grey: float = 0.0
    lighting_variation_pct: float = 0.0
    vignetting_pct: float = 0.0
    defocus_blur_px: float = 0.0
    marker_scale_pct: float = 0.0
    marker_flatness_mm: float = 0.0
    depth_noise_mm_at_300: float = 0.0
    depth_quantisation_mm_at_300: float = 0.0
    robot_base_offset_mm: float = 0.0
    robot_base_offset_deg: float = 0.0
    robot_stiffness_N_per_um: float = 0.0
    drill_thrust_N: float = 0.0
    thermal_drift_um_per_min: float = 0.0
    marker_placement_mm: float = 0.0
    marker_placement_deg: float = 0.0
    backlash_um: float = 0.0

    @property
    def is_ideal(self) -> bool:
        """True when every source is off."""
        return all(v == 0.0 for v in asdict(self).values())

    def as_dict(self) -> dict[str, float]:
        """Every level by key (for JSON echoes)."""
        return asdict(self)

    def only(self, key: str) -> ErrorLevels:
        """These levels with every source but ``key`` switched off (for error budgets).

        A source that acts only through another keeps that one on (`NEEDS`): the thrust deflects
        the robot only through its compliance, so ``only("drill_thrust_N")`` is weight + thrust.
        """
        return self.only_group((key,))

    def only_group(self, keys: tuple[str, ...]) -> ErrorLevels:
        """These levels with every source but ``keys`` (and what they need, `NEEDS`) switched off."""
        for key in keys:
            if key not in KEYS:
                raise ScenarioError(f"errors.{key}: unknown error source (known: {', '.join(KEYS)})")
        on = set(keys) | {n for k in keys for n in NEEDS.get(k, ())}
        return replace(ErrorLevels(), **{k: getattr(self, k) for k in on})

    def scaled(self, factor: float) -> ErrorLevels:
        """Every level multiplied by ``factor`` (>= 0), clipped to `LIMITS`."""
        if not (math.isfinite(factor) and factor >= 0.0):
            raise ScenarioError(f"errors scale factor: expected a finite number >= 0, got {factor!r}")
        return ErrorLevels(**{k: min(v * factor, LIMITS[k]) for k, v in asdict(self).items()})


KEYS: tuple[str, ...] = tuple(f.name for f in fields(ErrorLevels))

NEEDS: dict[str, tuple[str, ...]] = {"drill_thrust_N": ("robot_stiffness_N_per_um",)}
"""Sources that act only through another one (kept on beside them in `ErrorLevels.only`)."""

LIMITS: dict[str, float] = {
    "robot_geometric_rms_mm": 5.0,
    "robot_repeatability_mm": 1.0,
    "robot_repeatability_deg": 0.1,
    "encoder_resolution_um": 100.0,
    "encoder_resolution_deg": 0.1,
    "focal_error_pct": 10.0,
    "principal_point_px": 50.0,
    "distortion_k1": 0.5,
    "distortion_k2": 0.5,
    "distortion_p12": 0.01,
    "image_noise_grey": 32.0,
    "lighting_variation_pct": 60.0,
    "vignetting_pct": 80.0,
    "defocus_blur_px": 5.0,
    "marker_scale_pct": 2.0,
    "marker_flatness_mm": 2.0,
    "depth_noise_mm_at_300": 20.0,
    "depth_quantisation_mm_at_300": 20.0,
    "robot_base_offset_mm": 5.0,
    "robot_base_offset_deg": 1.0,
    "robot_stiffness_N_per_um": 1000.0,
    "drill_thrust_N": 2000.0,
    "thermal_drift_um_per_min": 100.0,
    "marker_placement_mm": 5.0,
    "marker_placement_deg": 1.0,
    "backlash_um": 100.0,
}
"""Largest accepted level per key: beyond these the station's models (small-error kinematics, a
render margin of at most 64 px, a detectable image) stop being meaningful."""


def parse_errors(table: Any, where: str, *, allow_profile: bool = True, base_dir: Path | None = None) -> ErrorLevels:
    """Validate an ``[errors]`` table (parsed TOML) into `ErrorLevels`.

    Args:
        table: the table; missing keys are 0 (source off). ``profile = "realistic"`` (or a file)
            starts from that profile's levels, and the table's other keys override them.
        where: the file (or "scenario") for the message.
        allow_profile: accept the ``profile`` key (profile files themselves may not chain).
        base_dir: the folder of the file holding the table: a relative profile file resolves there.

    Raises:
        ScenarioError: not a table, an unknown key, a non-number, a negative, non-finite or
            too-large value; the message names ``errors.<key>``.
    """
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: errors: expected a table [errors], got {repr(table)[:60]}")
    values: dict[str, float] = {}
    for key, value in table.items():
        if key == "profile" and allow_profile:
            if not isinstance(value, str) or not value.strip():
                raise ScenarioError(f"{where}: errors.profile: expected a profile name or file, got {repr(value)[:60]}")
            continue
        if key not in LIMITS:
            allowed = ", ".join(("profile", *KEYS) if allow_profile else KEYS)
            shown = key if isinstance(key, str) and key.isprintable() and key else repr(key)[:40]
            raise ScenarioError(f"{where}: errors.{shown}: unknown key (allowed here: {allowed})")
        if isinstance(value, bool) or not isinstance(value, int | float):
            got = f"{repr(value)[:60]} ({type(value).__name__})"
            raise ScenarioError(f"{where}: errors.{key}: expected a number, got {got}")
        # An int compares exactly (math.isfinite would overflow on a 400-digit one).
        if (isinstance(value, float) and not math.isfinite(value)) or not 0.0 <= value <= LIMITS[key]:
            raise ScenarioError(f"{where}: errors.{key}: = {repr(value)[:60]} is outside [0, {LIMITS[key]:g}]")
        values[key] = float(value)
    if "profile" in table and allow_profile:
        try:
            base = load_profile(_relative_to(table["profile"], base_dir))[1]
        except ScenarioError as exc:
            raise ScenarioError(f"{where}: errors.profile: {exc}") from None
        return replace(base, **values)
    return ErrorLevels(**values)


def _relative_to(profile: str, base_dir: Path | None) -> str | Path:
    """A profile value as `load_profile` takes it: a built-in name as is, a relative file path
    against ``base_dir`` (the scenario's folder, not the working directory)."""
    if base_dir is None or (PROFILES_DIR / f"{profile}.toml").is_file() and "/" not in profile:
        return profile
    path = Path(profile).expanduser()
    return path if path.is_absolute() else base_dir / path


def builtin_profiles() -> tuple[str, ...]:
    """Names of the profiles shipped in `PROFILES_DIR` (``ideal``, ``realistic``...)."""
    return tuple(sorted(p.stem for p in PROFILES_DIR.glob("*.toml")))


def load_profile(name_or_path: str | Path) -> tuple[str, ErrorLevels]:
    """A built-in profile by name, or a TOML file: ``(name, levels)``.

    A profile file holds the same keys as a scenario's ``[errors]`` table, either at the top level
    or inside an ``[errors]`` table, plus an optional ``name`` and ``description``.

    Raises:
        ScenarioError: unknown name and no such file, unreadable file, bad TOML, bad key/value.
    """
    text = str(name_or_path)
    builtin = PROFILES_DIR / f"{text}.toml"
    path = builtin if ("/" not in text and not text.endswith(".toml") and builtin.is_file()) else Path(text)
    if not path.is_file():
        raise ScenarioError(
            f"profile {text!r}: not a built-in profile ({', '.join(builtin_profiles())}) and no such file"
        )
    raw = read_toml(path, "profile")
    name = raw.pop("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{path}: name: expected a non-empty string, got {name!r}")
    description = raw.pop("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{path}: description: expected a string, got {description!r}")
    if "errors" in raw:
        extra = [k for k in raw if k != "errors"]
        if extra:
            raise ScenarioError(f"{path}: {extra[0]}: unknown key beside [errors] (allowed: name, description, errors)")
        raw = raw["errors"]
    return name, parse_errors(raw, str(path), allow_profile=False)


# ---------------------------------------------------------------------- one realisation


@dataclass(frozen=True)
class CameraErrors:
    """True-minus-nominal intrinsics of one draw: relative focal error, principal-point shift (px),
    distortion added to the nominal (radial k1, k2; tangential p1, p2)."""

    focal_scale: float = 1.0
    principal_point_px: tuple[float, float] = (0.0, 0.0)
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def is_ideal(self) -> bool:
        return self == CameraErrors()


@dataclass(frozen=True)
class MarkerPrint:
    """The printed markers of one draw.

    Attributes:
        scale: true/nominal size of every print (one printer, one paper batch), about the marker centre.
        bow_m: peak bow of each marker toward the camera (−z_T), m, keyed ``(station, datum)``.
        bow_direction_rad: in-plane direction (from x_T) along which each marker is bent.
        placement: ``T_Tnominal_Ttrue`` (4x4) of each marker, keyed ``(station, datum)``: where the
            marker really sits relative to the pose the job (and its holes) assume; None = exact.
    """

    scale: float = 1.0
    bow_m: dict[tuple[int, int], float] | None = None
    bow_direction_rad: dict[tuple[int, int], float] | None = None
    placement: dict[tuple[int, int], np.ndarray] | None = None

    def placement_of(self, key: tuple[int, int]) -> np.ndarray:
        """``T_Tnominal_Ttrue`` of marker ``key`` (identity when placement is exact)."""
        return np.eye(4) if not self.placement else self.placement[key]

    @property
    def is_flat(self) -> bool:
        return not self.bow_m or all(v == 0.0 for v in self.bow_m.values())

    def bow_z(self, key: tuple[int, int], xy_T: np.ndarray, plate_size: tuple[float, float]) -> np.ndarray:
        """z_T (m) of the printed surface at (N, 2) in-plane points of marker ``key``: a cylindrical bow,
        0 along the two edges across the bow direction, ``-bow`` (toward the camera) in the middle."""
        xy = np.asarray(xy_T, dtype=float).reshape(-1, 2)
        if self.is_flat:
            return np.zeros(len(xy))
        a = self.bow_m[key]  # type: ignore[index]
        phi = self.bow_direction_rad[key]  # type: ignore[index]
        c, s = math.cos(phi), math.sin(phi)
        half = 0.5 * (abs(plate_size[0] * c) + abs(plate_size[1] * s))
        d = (xy[:, 0] * c + xy[:, 1] * s) / half
        return -a * (1.0 - d * d)

    def points_T(
        self, key: tuple[int, int], points_nominal_T: np.ndarray, plate_size: tuple[float, float]
    ) -> np.ndarray:
        """True (N, 3) positions in T of nominal (N, 3) marker points (z = 0): scaled, then bowed."""
        p = np.asarray(points_nominal_T, dtype=float).reshape(-1, 3)
        xy = p[:, :2] * self.scale
        return np.column_stack([xy, self.bow_z(key, xy, plate_size)])


@dataclass(frozen=True)
class Photometry:
    """Per-view light of one capture: exposure gain, light gradient (fraction per half-frame along
    ``gradient_direction_rad``), vignetting at the corner, image noise σ (grey)."""

    gain: float = 1.0
    gradient: float = 0.0
    gradient_direction_rad: float = 0.0
    vignetting: float = 0.0
    noise_grey: float = 0.0

    @property
    def is_ideal(self) -> bool:
        return self.gain == 1.0 and self.gradient == 0.0 and self.vignetting == 0.0 and self.noise_grey == 0.0


@dataclass(frozen=True)
class CellErrors:
    """One seeded realisation of the error levels (truth side only).

    Attributes:
        levels: what was drawn from.
        seed: the trial seed; per-pose and per-view noise come from its streams (`rng`).
        robot: the robot's true kinematics (`app.station.true_robot.RobotErrors`), None when off.
        camera: true-vs-nominal intrinsics.
        marker: the printed markers (and where they really sit).
        base_offsets: ``T_Bnominal_Btrue`` (4x4) of the robot base at each station: the rigid part
            of the robot's error, drawn independently per station.
        drift_m_per_s: (3,) thermal drift velocity of the tool tip in B, m/s.
    """

    levels: ErrorLevels
    seed: int
    robot: Any  # app.station.true_robot.RobotErrors | None (kept Any: no import cycle)
    camera: CameraErrors
    marker: MarkerPrint
    base_offsets: dict[int, np.ndarray] | None = None
    drift_m_per_s: np.ndarray | None = None

    def base_offset(self, station: int) -> np.ndarray:
        """``T_Bnominal_Btrue`` at ``station`` (identity when the source is off)."""
        return np.eye(4) if not self.base_offsets else self.base_offsets[station]

    def rng(self, stream: int, index: int) -> np.random.Generator:
        """The generator of ``(seed, stream, index)``: e.g. the image noise of view ``index``."""
        return np.random.default_rng([self.seed, stream, index])

    @property
    def robot_active(self) -> bool:
        """Whether executed poses differ from commanded ones at all."""
        lv = self.levels
        return self.robot is not None or any(
            v > 0
            for v in (
                lv.robot_repeatability_mm,
                lv.robot_repeatability_deg,
                lv.encoder_resolution_um,
                lv.encoder_resolution_deg,
                lv.robot_stiffness_N_per_um,
                lv.thermal_drift_um_per_min,
                lv.backlash_um,
            )
        )

    def execution(self, nominal: Any) -> Any:
        """The true robot's `app.station.true_robot.RobotExecution` for the nominal kinematics, or None
        when executed poses equal commanded ones (`robot_active` false). The base offset is not in
        it: it moves the base (`base_offset`), not the tool in B'."""
        if not self.robot_active:
            return None
        from app.station.true_robot import RobotExecution, gravity_B, joint_stiffness

        lv = self.levels
        stiff = lv.robot_stiffness_N_per_um
        return RobotExecution(
            nominal,
            self.robot,
            encoder_m=lv.encoder_resolution_um * 1e-6,
            encoder_rad=math.radians(lv.encoder_resolution_deg),
            repeat_m=lv.robot_repeatability_mm * 1e-3,
            repeat_rad=math.radians(lv.robot_repeatability_deg),
            stiffness=joint_stiffness(stiff * 1e6) if stiff > 0 else None,
            gravity_N=gravity_B(),
            thrust_N=lv.drill_thrust_N,
            backlash_m=lv.backlash_um * 1e-6,
            drift_m_per_s=self.drift_m_per_s,
        )

    @property
    def imaging_active(self) -> bool:
        """Whether the image or depth formation differs from the ideal render + sensor model."""
        lv = self.levels
        return not self.camera.is_ideal or any(
            v > 0
            for v in (
                lv.image_noise_grey,
                lv.lighting_variation_pct,
                lv.vignetting_pct,
                lv.defocus_blur_px,
                lv.depth_noise_mm_at_300,
                lv.depth_quantisation_mm_at_300,
            )
        )

    def photometry(self, view: int) -> Photometry:
        """The light of view number ``view`` (seeded by ``(seed, STREAM_VIEW, view)``)."""
        lv = self.levels
        g = self.rng(STREAM_VIEW, view)
        L = lv.lighting_variation_pct / 100.0
        gain, gradient, direction = 1.0, 0.0, 0.0
        if L > 0:
            gain = 1.0 + g.uniform(-L, L)
            gradient = g.uniform(-L / 2, L / 2)
            direction = g.uniform(0.0, 2.0 * math.pi)
        return Photometry(gain, gradient, direction, lv.vignetting_pct / 100.0, lv.image_noise_grey)

    def summary(self) -> dict[str, Any]:
        """The drawn values in report units (for JSON rows and ground-truth files)."""
        d: dict[str, Any] = {
            "seed": self.seed,
            "focal_scale": self.camera.focal_scale,
            "principal_point_px": list(self.camera.principal_point_px),
            "k1": self.camera.k1,
            "k2": self.camera.k2,
            "p1": self.camera.p1,
            "p2": self.camera.p2,
            "marker_scale": self.marker.scale,
        }
        if self.marker.bow_m:
            d["marker_bow_mm_max"] = max(self.marker.bow_m.values()) * 1e3
        if self.robot is not None:
            d["robot_geometric_rms_mm"] = self.robot.rms_mm
            d["robot_nonrigid_rms_mm"] = self.robot.nonrigid_rms_mm
        return d


def draw_cell_errors(levels: ErrorLevels, seed: int) -> CellErrors:
    """One realisation of ``levels`` for trial ``seed`` (deterministic: same inputs, same draw).

    Every variate is drawn whatever the levels (a unit draw, then scaled), in a fixed order, and
    the robot's parameter errors come from their own child stream: so a source's value at a seed
    is the same alone (`ErrorLevels.only`) as with all the others on, which an error budget needs.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ScenarioError(f"errors seed: expected an integer >= 0, got {seed!r}")
    seed = int(seed)
    g = np.random.default_rng([seed, STREAM_DRAW])
    unit = g.uniform(-1.0, 1.0, 8)  # focal, cx, cy, k1, k2, p1, p2, marker scale
    keys = [(k, j) for k in range(len(STATION_X)) for j in (0, 1)]
    bow_unit, bow_dir = g.uniform(0.5, 1.0, len(keys)), g.uniform(0.0, math.pi, len(keys))
    camera = CameraErrors(
        focal_scale=1.0 + float(unit[0]) * levels.focal_error_pct / 100.0,
        principal_point_px=(float(unit[1]) * levels.principal_point_px, float(unit[2]) * levels.principal_point_px),
        k1=float(unit[3]) * levels.distortion_k1,
        k2=float(unit[4]) * levels.distortion_k2,
        p1=float(unit[5]) * levels.distortion_p12,
        p2=float(unit[6]) * levels.distortion_p12,
    )
    scale = 1.0 + float(unit[7]) * levels.marker_scale_pct / 100.0
    bow = direction = None
    if levels.marker_flatness_mm > 0:
        # Paper glued on steel: each print bows by up to the level (uniform 0.5..1 of it).
        bow = {key: float(b) * levels.marker_flatness_mm * 1e-3 for key, b in zip(keys, bow_unit, strict=True)}
        direction = {key: float(d) for key, d in zip(keys, bow_dir, strict=True)}
    robot = None
    if levels.robot_geometric_rms_mm > 0:
        from app.station.true_robot import draw_robot_errors

        robot = draw_robot_errors(
            levels.robot_geometric_rms_mm * 1e-3, np.random.default_rng([seed, STREAM_DRAW, _DRAW_ROBOT])
        )
    stations = range(len(STATION_X))
    base_offsets = None
    if levels.robot_base_offset_mm > 0 or levels.robot_base_offset_deg > 0:
        g = np.random.default_rng([seed, STREAM_DRAW, _DRAW_BASE])
        unit = g.standard_normal((len(STATION_X), 6))  # every station its own, independent draw
        base_offsets = {
            k: _small_transform(
                unit[k, :3] * levels.robot_base_offset_mm * 1e-3,
                unit[k, 3:] * math.radians(levels.robot_base_offset_deg),
            )
            for k in stations
        }
    drift = None
    if levels.thermal_drift_um_per_min > 0:
        u = np.random.default_rng([seed, STREAM_DRAW, _DRAW_DRIFT]).standard_normal(3)
        drift = u / np.linalg.norm(u) * levels.thermal_drift_um_per_min * 1e-6 / 60.0
    placement = None
    if levels.marker_placement_mm > 0 or levels.marker_placement_deg > 0:
        # The print lies on its plate: it can only be off IN the plate's plane (x_T, y_T and a turn
        # about z_T); the plate, and so the marker's normal and depth, is where the holes are.
        g = np.random.default_rng([seed, STREAM_DRAW, _DRAW_PLACEMENT])
        unit = g.standard_normal((len(keys), 3))
        mm, rad = levels.marker_placement_mm * 1e-3, math.radians(levels.marker_placement_deg)
        placement = {
            key: _small_transform(
                np.array([unit[i, 0] * mm, unit[i, 1] * mm, 0.0]), np.array([0.0, 0.0, unit[i, 2] * rad])
            )
            for i, key in enumerate(keys)
        }
    return CellErrors(levels, seed, robot, camera, MarkerPrint(scale, bow, direction, placement), base_offsets, drift)


def _small_transform(translation_m: np.ndarray, rotvec_rad: np.ndarray) -> np.ndarray:
    """4x4 ``[Rot(rotvec) | t]`` (read-only)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec_rad, dtype=float)).as_matrix()
    T[:3, 3] = translation_m
    T.setflags(write=False)
    return T
