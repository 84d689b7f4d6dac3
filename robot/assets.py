"""Generate `assets/` (meshes, URDFs, MJCF) from the one parameter file `robot/trimule.toml`.

Run ``python -m robot.assets`` to (re)write the committed files, ``python -m robot.assets --check``
to regenerate into a temporary directory and list the files that differ (exit status 1 if any).
The output is deterministic: binary STL with a zero header, URDF floats written with ``repr``
(shortest round-trip form, so the parsed values equal the parameters bit for bit), no timestamps;
the URDF header carries a digest of the parameter values, so any change to them makes the
committed files stale.

What is generated (all lengths in m):

* ``assets/meshes/*.stl``, each in the frame of the link or part that carries it:

  ==========================  ======================================================
  mesh                        frame
  ==========================  ======================================================
  machine_frame               B (``base_link``): pedestal, R0 bearings, UPS column
  three_in_one_link           L (``swing_link``): rotating base link, axle, hinge lugs
  rp_cylinder / rp_rod        ``limb3`` (at b3) / ``platform`` (rod ends at P)
  rpr_cylinder / rpr_rod      ``rpr{i}_cylinder`` (at B_i) / ``rpr{i}_rod`` (rod tip at a_i)
  ups_cylinder / ups_rod      ``ups_cylinder`` (at u0) / ``ups_rod`` (rod tip at s_P)
  platform                    P (``platform``)
  wrist_c / wrist_a           ``wrist_c`` / ``wrist_a``, both with origin at the wrist centre W
  spindle                     ``wrist_a`` (spindle housing, chuck and drill; tip at L_t on z)
  camera                      C (``camera``): body behind the optical centre, lens up to z_C = 0
  track_rail                  W: rails and bed along x_W, floor at z_W = 0
  carriage                    S (carriage frame of `robot.track`)
  workpiece_panel             P of `robot.job` (the panel behind the plates)
  plate                       plate frame ``T_P_plate`` (centre of the front face), with the
                              four through holes and a shallow pocket per datum marker
  datum_marker                T: blank white plate, front face at z_T = 0, 1 mm deep into +z_T
                              (the pattern is drawn by the scene from `vision.marker`)
  ==========================  ======================================================

* ``assets/trimule.urdf``: the robot as an open tree (see `robot.urdf_pose` for the tree, the
  joint order and `urdf_configuration`); its root ``base_link`` is frame B, which the app places at
  ``T_W_B`` (times D for the true pose).
* ``assets/track.urdf``: the rail (root link ``track``, frame W) with the carriage on a prismatic
  joint ``carriage_x`` along x_W and a fixed frame ``robot_mount`` at `robot.track.T_S_B` (frame B).
* The workpiece is not a URDF: `workpiece_parts` lists its meshes with their poses in W for the
  app to place (panel, one plate per station, two datum markers per plate).
* ``assets/trimule.xml``: the MJCF, written by ``robot.mjcf.write_robot_mjcf`` when that module
  exists (owned by the simulated-station code; skipped with a note otherwise).

Mesh sizes that the parameter file does not fix (radii, housings) are cosmetic constants below.
"""

from __future__ import annotations

import argparse
import dataclasses
import filecmp
import hashlib
import importlib
import inspect
import itertools
import json
import math
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely.geometry
import shapely.ops
import trimesh
from scipy.spatial.transform import Rotation

from robot import job, track
from robot.camera_mount import T_E_C_MOUNT
from robot.errors import UnreachableError
from robot.kinematics import TriMule
from robot.params import PARAMS_PATH, TriMuleParams, default_params
from robot.urdf_pose import ASSETS_DIR, LINK_B, LINK_C, LINK_E, URDF_JOINT_NAMES

MESH_SUBDIR = "meshes"
ROBOT_URDF = "trimule.urdf"
TRACK_URDF = "track.urdf"
MJCF = "trimule.xml"

_SECTIONS = 32
"""Facets around every cylinder."""

# ---------------------------------------------------------------- cosmetic dimensions (m)
STRUT_RADII = {"rpr": (0.045, 0.028), "rp": (0.06, 0.04), "ups": (0.05, 0.03)}
"""(cylinder, rod) radii of the RPR struts, the passive RP limb and the UPS strut."""
STRUT_OVERLAP = 0.05
"""Rod length left inside the cylinder at full extension."""
HINGE_RADIUS = 0.035
CARRIAGE_HALF = (0.55, 0.45)
"""Carriage half-extent along x_S and y_S."""
RAIL_HEIGHT = 0.06
CARRIAGE_TOP = 0.25
"""Height of the carriage deck above the floor (z_S)."""
RAIL_GAUGE = 0.7
MARKER_THICKNESS = 0.001
"""Datum-marker plate thickness; the plate mesh has a pocket of this depth for it."""

# ---------------------------------------------------------------- colours (RGBA, 0..1)
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "frame": (0.45, 0.47, 0.5, 1.0),
    "link": (0.9, 0.55, 0.1, 1.0),
    "cylinder": (0.25, 0.35, 0.6, 1.0),
    "rod": (0.8, 0.82, 0.85, 1.0),
    "platform": (0.9, 0.55, 0.1, 1.0),
    "wrist": (0.3, 0.3, 0.32, 1.0),
    "spindle": (0.7, 0.72, 0.75, 1.0),
    "camera": (0.1, 0.1, 0.1, 1.0),
    "rail": (0.35, 0.35, 0.38, 1.0),
    "carriage": (0.2, 0.45, 0.3, 1.0),
    "panel": (0.75, 0.72, 0.65, 1.0),
    "plate": (0.55, 0.57, 0.6, 1.0),
    "marker": (1.0, 1.0, 1.0, 1.0),
}


# ================================================================ mesh primitives


def _T(translation: Sequence[float] = (0.0, 0.0, 0.0), rotation: Rotation | None = None) -> np.ndarray:
    return track.pose(rotation, np.asarray(translation, dtype=float))


_ALONG = {
    "x": Rotation.from_euler("y", 90.0, degrees=True),
    "y": Rotation.from_euler("x", -90.0, degrees=True),
    "z": Rotation.identity(),
}
"""Rotation taking z onto each axis: cylinders are built along z and turned."""


def _cyl(
    radius: float, z0: float, z1: float, axis: str = "z", at: Sequence[float] = (0.0, 0.0, 0.0)
) -> trimesh.Trimesh:
    """A cylinder of ``radius`` along ``axis`` from ``z0`` to ``z1`` (on that axis), offset by ``at``."""
    rot = _ALONG[axis]
    centre = np.asarray(at, dtype=float) + rot.apply([0.0, 0.0, (z0 + z1) / 2])
    return trimesh.creation.cylinder(radius, z1 - z0, sections=_SECTIONS, transform=_T(centre, rot))


def _box(lo: Sequence[float], hi: Sequence[float]) -> trimesh.Trimesh:
    """An axis-aligned box between corners ``lo`` and ``hi``."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return trimesh.creation.box(hi - lo, transform=_T((lo + hi) / 2))


def _ball(radius: float, at: Sequence[float]) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=2, radius=radius).apply_translation(np.asarray(at, dtype=float))


def _union(*parts: trimesh.Trimesh) -> trimesh.Trimesh:
    """Concatenation (not a boolean union: overlapping solids are fine for display)."""
    return trimesh.util.concatenate(list(parts))


def _slab(polygon: shapely.geometry.Polygon, z0: float, z1: float) -> trimesh.Trimesh:
    """Extrude a planar (x, y) polygon, holes included, from z0 to z1."""
    mesh = trimesh.creation.extrude_polygon(polygon, z1 - z0, engine="earcut")
    return mesh.apply_translation([0.0, 0.0, z0])


def _rect(centre: Sequence[float], size: Sequence[float]) -> shapely.geometry.Polygon:
    (cx, cy), (w, h) = centre, size
    return shapely.geometry.box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


# ================================================================ robot meshes


def strut_lengths(lo: float, hi: float) -> tuple[float, float]:
    """(cylinder, rod) lengths of a telescopic strut with stroke ``[lo, hi]`` (hinge to rod tip).

    The cylinder stops short of the rod-end hinge at the shortest length; the rod keeps
    `STRUT_OVERLAP` inside the cylinder at the longest and never reaches past the base hinge.
    """
    cylinder = lo - 2.0 * HINGE_RADIUS
    rod = min(hi - cylinder + STRUT_OVERLAP, lo)
    return cylinder, rod


def _strut_meshes(kind: str, lo: float, hi: float, base_eye: str, tip_eye: str) -> tuple[trimesh.Trimesh, ...]:
    """Cylinder (from its hinge at the origin along +z) and rod (ending at its tip at the origin).

    ``base_eye`` / ``tip_eye``: hinge-axis letter of the eye at each end, or "ball"/"cross".
    """
    r_cyl, r_rod = STRUT_RADII[kind]
    cyl_len, rod_len = strut_lengths(lo, hi)

    def eye(style: str) -> trimesh.Trimesh:
        if style == "ball":
            return _ball(1.2 * HINGE_RADIUS, (0, 0, 0))
        if style == "cross":
            return _union(_cyl(HINGE_RADIUS, -0.07, 0.07, "x"), _cyl(HINGE_RADIUS, -0.07, 0.07, "y"))
        return _cyl(HINGE_RADIUS, -0.06, 0.06, style)

    cylinder = _union(eye(base_eye), _cyl(r_cyl, HINGE_RADIUS, cyl_len))
    rod = _union(eye(tip_eye), _cyl(r_rod, -rod_len, -HINGE_RADIUS))
    return cylinder, rod


def robot_meshes(params: TriMuleParams) -> dict[str, trimesh.Trimesh]:
    """The robot's meshes, each in its URDF link frame (see the module docstring)."""
    g, lim = params.geometry, params.limits
    x_out = max(abs(float(g.B1[0])), abs(float(g.B2[0])), abs(float(g.b3[0]))) + 0.13  # R0 bearings
    floor_y = track.BASE_HEIGHT  # y_B points down; the floor is at y_B = BASE_HEIGHT
    deck_y = floor_y - CARRIAGE_TOP
    u0 = np.asarray(g.u0, dtype=float)
    back = -0.45  # z_B of the column's rear face

    machine_frame = _union(
        _box((-x_out - 0.05, 0.25, back), (x_out + 0.05, deck_y, 0.15)),  # pedestal
        *(_box((s * x_out - 0.04, -0.12, -0.12), (s * x_out + 0.04, 0.25, 0.12)) for s in (-1, 1)),  # bearings
        _box((-0.12, u0[1] - 0.12, back), (0.12, 0.25, back + 0.2)),  # column
        _box((-0.1, u0[1] - 0.12, back), (0.1, u0[1] - 0.06, u0[2] + 0.08)),  # beam over the U joint
        *(
            _box((s * 0.08 - 0.015, u0[1] - 0.06, u0[2] - 0.05), (s * 0.08 + 0.015, u0[1], u0[2] + 0.05))
            for s in (-1, 1)
        ),
    )
    hinges = [np.asarray(p, dtype=float) for p in (g.B1, g.B2, g.b3)]
    span = max(abs(float(p[0])) for p in hinges) + 0.06
    three_in_one = _union(
        _cyl(0.05, -x_out - 0.04, x_out + 0.04, "x"),  # axle on R0
        _box((-span, -0.07, -0.05), (span, 0.07, 0.09)),
        *(_cyl(HINGE_RADIUS + 0.012, -0.08, 0.08, "y", at=p) for p in hinges),
    )
    rpr_cylinder, rpr_rod = _strut_meshes("rpr", *lim.rho12, "y", "y")
    rp_cylinder, rp_rod = _strut_meshes("rp", *lim.l, "y", "y")
    ups_cylinder, ups_rod = _strut_meshes("ups", *lim.rho3, "cross", "ball")

    a_pts = [np.asarray(p, dtype=float) for p in (g.a1, g.a2)]
    s_P = np.asarray(g.s_P, dtype=float)
    half_x = max(abs(float(p[0])) for p in a_pts) + 0.06
    c_top = g.d_w - 0.09  # the C body's top face, in P
    platform = _union(
        _box((-half_x, -0.08, -0.06), (half_x, 0.08, 0.06)),
        _box((-0.04, min(s_P[1], 0.0) - 0.03, min(s_P[2], 0.0) - 0.03), (0.04, 0.03, 0.03)),  # arm to s_P
        _ball(0.045, s_P),
        *(_cyl(HINGE_RADIUS + 0.012, -0.08, 0.08, "y", at=p) for p in a_pts),
        _cyl(0.1, 0.05, c_top),  # C-axis housing
    )
    wrist_c = _union(
        _cyl(0.1, -0.09, -0.05),
        *(_box((s * 0.085 - 0.015, -0.05, -0.06), (s * 0.085 + 0.015, 0.05, 0.03)) for s in (-1, 1)),  # fork
    )
    wrist_a = _cyl(0.045, -0.07, 0.07, "x")  # trunnion on the A axis
    L_t = g.L_t
    spindle = _union(
        _cyl(0.04, -0.04, L_t - 0.12),
        _cyl(0.018, L_t - 0.125, L_t - 0.05),  # chuck (ends overlap: no coplanar faces)
        _cyl(0.004, L_t - 0.055, L_t),  # drill
    )
    body_centre_C = np.array([0.0, 0.0, -0.037])
    body_centre_E = np.asarray(T_E_C_MOUNT)[:3, :3] @ body_centre_C + np.asarray(T_E_C_MOUNT)[:3, 3]
    spindle_axis_C = np.linalg.solve(np.asarray(T_E_C_MOUNT), [0.0, 0.0, body_centre_E[2], 1.0])[:3]
    camera = _union(
        _box((-0.018, -0.015, -0.062), (0.018, 0.015, -0.012)),
        _cyl(0.012, -0.015, 0.0),  # lens, front at the optical centre
        trimesh.creation.cylinder(0.006, segment=[body_centre_C, spindle_axis_C], sections=_SECTIONS // 2),  # bracket
    )
    return {
        "machine_frame": machine_frame,
        "three_in_one_link": three_in_one,
        "rp_cylinder": rp_cylinder,
        "rp_rod": rp_rod,
        "rpr_cylinder": rpr_cylinder,
        "rpr_rod": rpr_rod,
        "ups_cylinder": ups_cylinder,
        "ups_rod": ups_rod,
        "platform": platform,
        "wrist_c": wrist_c,
        "wrist_a": wrist_a,
        "spindle": spindle,
        "camera": camera,
    }


# ================================================================ track and workpiece meshes


def marker_plate_size() -> tuple[float, float]:
    """(width along x_T, height along y_T) of the datum-marker plate, m, from `vision.marker`."""
    from vision.marker import DEFAULT_LAYOUT

    return tuple(float(v) for v in DEFAULT_LAYOUT.plate_size)  # type: ignore[return-value]


def scene_meshes() -> dict[str, trimesh.Trimesh]:
    """Track, carriage and workpiece meshes, each in its own frame (see the module docstring)."""
    x0, x1 = track.TRACK_START_X, track.TRACK_END_X
    rails = [_box((x0, s * RAIL_GAUGE / 2 - 0.04, 0.0), (x1, s * RAIL_GAUGE / 2 + 0.04, RAIL_HEIGHT)) for s in (-1, 1)]
    track_rail = _union(_box((x0, -RAIL_GAUGE / 2 - 0.12, -0.02), (x1, RAIL_GAUGE / 2 + 0.12, 0.0)), *rails)
    hx, hy = CARRIAGE_HALF
    carriage = _box((-hx, -hy, RAIL_HEIGHT), (hx, hy, CARRIAGE_TOP))

    w, h, d = job.PANEL_SIZE
    t_plate = job.PLATE_SIZE[2]
    panel = _box((0.0, 0.0, t_plate), (w, h, t_plate + d))

    pw, ph, _ = job.PLATE_SIZE
    cx, cy = job.PLATE_CENTRE_T
    holes = [
        shapely.geometry.Point(x - cx, y - cy).buffer(job.HOLE_DIAMETER / 2, quad_segs=_SECTIONS // 4)
        for x, y in job.HOLE_OFFSETS_T
    ]
    datums = [(0.0 - cx, 0.0 - cy), (job.SECONDARY_DATUM_T[0] - cx, job.SECONDARY_DATUM_T[1] - cy)]
    pockets = [_rect(c, marker_plate_size()) for c in datums]
    outline = _rect((0.0, 0.0), (pw, ph))
    drilled = outline.difference(shapely.ops.unary_union(holes))
    plate = _union(
        _slab(drilled.difference(shapely.ops.unary_union(pockets)), 0.0, MARKER_THICKNESS),
        _slab(drilled, MARKER_THICKNESS, t_plate),
    )
    marker = _slab(_rect((0.0, 0.0), marker_plate_size()), 0.0, MARKER_THICKNESS)
    return {
        "track_rail": track_rail,
        "carriage": carriage,
        "workpiece_panel": panel,
        "plate": plate,
        "datum_marker": marker,
    }


@dataclass(frozen=True)
class ScenePart:
    """One static mesh of the scene: ``mesh`` (path relative to `ASSETS_DIR`) at ``T_W_part``."""

    name: str
    mesh: str
    T_W_part: np.ndarray
    rgba: tuple[float, float, float, float]


def workpiece_parts() -> list[ScenePart]:
    """The workpiece meshes with their poses in W: panel, a plate per station, two datum markers each.

    Datum markers are at ``T_W_P @ T_P_datum(k, j)`` (frame T); their white front face is the
    datum plane z_T = 0, so a texture goes on the face whose outward normal is −z_T.
    """
    parts = [ScenePart("workpiece_panel", f"{MESH_SUBDIR}/workpiece_panel.stl", job.T_W_P.copy(), COLOURS["panel"])]
    for k in range(len(track.STATION_X)):
        parts.append(
            ScenePart(f"plate_{k}", f"{MESH_SUBDIR}/plate.stl", job.T_W_P @ job.T_P_plate(k), COLOURS["plate"])
        )
        for j in (0, 1):
            parts.append(
                ScenePart(
                    f"datum_{k}_{j}",
                    f"{MESH_SUBDIR}/datum_marker.stl",
                    job.T_W_P @ job.T_P_datum(k, j),
                    COLOURS["marker"],
                )
            )
    return parts


# ================================================================ URDF


def _num(v: float) -> str:
    """Shortest round-trip text of a float (``repr``), with −0.0 written as 0.0."""
    return repr(float(v) + 0.0)


def _vec(values: Sequence[float]) -> str:
    return " ".join(_num(v) for v in values)


def params_digest(params: TriMuleParams) -> str:
    """SHA-256 of the parameter values (not the file's comments or layout)."""

    def plain(value):
        if isinstance(value, np.ndarray):
            return [float(v) for v in value]
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    fields = {f.name: getattr(params, f.name) for f in dataclasses.fields(params) if f.name != "source"}
    as_dicts = {k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v for k, v in fields.items()}
    text = json.dumps(plain(as_dicts), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def passive_joint_limits(params: TriMuleParams, *, steps: int = 9, margin_deg: float = 5.0) -> dict[str, tuple]:
    """Ranges of the passive hinge angles (phi1, phi2, ups_alpha, ups_beta), rad.

    The parameter file bounds theta1, theta2 and l; over a ``steps``³ grid of that box (with the
    wrist at A = C = 0), every reachable pose's hinge angles are collected, and the range is
    widened by ``margin_deg`` and rounded outwards to whole degrees.
    """
    robot = TriMule(params)
    lim = params.limits
    grids = [np.linspace(lo, hi, steps) for lo, hi in (lim.theta1, lim.theta2, lim.l)]
    seen: dict[str, list[float]] = {"phi1": [], "phi2": [], "ups_alpha": [], "ups_beta": []}
    for theta1, theta2, l in itertools.product(*grids):
        T = robot.tool_pose_from(float(theta1), float(theta2), float(l), 0.0, 0.0)
        try:
            js = robot.inverse(T[:3, 3], T[:3, 2], check_workspace=False)
        except UnreachableError:
            continue
        for name, values in seen.items():
            values.append(getattr(js, name))
    if not seen["phi1"]:
        raise UnreachableError("no reachable pose in the joint-limit box of the parameter file", limit="assets")
    return {
        name: (
            math.radians(math.floor(math.degrees(min(v)) - margin_deg)),
            math.radians(math.ceil(math.degrees(max(v)) + margin_deg)),
        )
        for name, v in seen.items()
    }


class _UrdfWriter:
    """Builds a URDF document with deterministic text (attribute order as written, repr floats)."""

    def __init__(self, name: str, comment: str) -> None:
        self.root = ET.Element("robot", {"name": name})
        self.root.append(ET.Comment(comment))
        self._materials: set[str] = set()

    def link(self, name: str, visuals: Sequence[tuple[str, str]] = ()) -> None:
        """A link with visual meshes ``(mesh stem, colour name)`` in the link frame."""
        link = ET.SubElement(self.root, "link", {"name": name})
        for stem, colour in visuals:
            visual = ET.SubElement(link, "visual", {"name": f"{name}_visual_{stem}"})  # unique scene-node name
            ET.SubElement(visual, "origin", {"xyz": "0.0 0.0 0.0", "rpy": "0.0 0.0 0.0"})
            geometry = ET.SubElement(visual, "geometry")
            ET.SubElement(geometry, "mesh", {"filename": f"{MESH_SUBDIR}/{stem}.stl"})
            material = ET.SubElement(visual, "material", {"name": colour})
            ET.SubElement(material, "color", {"rgba": _vec(COLOURS[colour])})

    def joint(
        self,
        name: str,
        kind: str,
        parent: str,
        child: str,
        T_parent_joint: np.ndarray | None = None,
        axis: Sequence[float] | None = None,
        limits: tuple[float, float] | None = None,
        velocity: float = 0.0,
    ) -> None:
        """A joint whose frame sits at ``T_parent_joint`` (4x4) in the parent link."""
        joint = ET.SubElement(self.root, "joint", {"name": name, "type": kind})
        T = np.eye(4) if T_parent_joint is None else T_parent_joint
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")  # URDF rpy: R = Rz(y) Ry(p) Rx(r)
        rpy = np.where(np.abs(rpy) < 1e-15, 0.0, rpy)
        ET.SubElement(joint, "origin", {"xyz": _vec(T[:3, 3]), "rpy": _vec(rpy)})
        ET.SubElement(joint, "parent", {"link": parent})
        ET.SubElement(joint, "child", {"link": child})
        if axis is not None:
            ET.SubElement(joint, "axis", {"xyz": _vec(axis)})
        if limits is not None:
            attrs = {"lower": _num(limits[0]), "upper": _num(limits[1]), "effort": "0.0", "velocity": _num(velocity)}
            ET.SubElement(joint, "limit", attrs)

    def text(self) -> str:
        ET.indent(self.root, space="  ")
        return '<?xml version="1.0"?>\n' + ET.tostring(self.root, encoding="unicode") + "\n"


def robot_urdf(params: TriMuleParams) -> str:
    """The robot URDF text (open tree; `robot.urdf_pose` documents the tree and joint order)."""
    g, lim, speed = params.geometry, params.limits, params.joint_speed
    passive = passive_joint_limits(params)
    X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
    u = _UrdfWriter(
        "trimule",
        f" Generated by robot/assets.py from robot/trimule.toml (parameters sha256 {params_digest(params)});"
        " do not edit. Open tree: the loops close when the joints come from TriMule.inverse. ",
    )
    joints: list[str] = []

    def joint(name: str, kind: str, *args, **kwargs) -> None:
        if kind != "fixed":
            joints.append(name)
        u.joint(name, kind, *args, **kwargs)

    u.link(LINK_B, [("machine_frame", "frame")])
    u.link("swing_link", [("three_in_one_link", "link")])
    u.link("limb3", [("rp_cylinder", "cylinder")])
    u.link("platform", [("platform", "platform"), ("rp_rod", "rod")])
    u.link("wrist_c", [("wrist_c", "wrist")])
    u.link("wrist_a", [("wrist_a", "wrist"), ("spindle", "spindle")])
    u.link(LINK_E)
    u.link(LINK_C, [("camera", "camera")])
    for name in ("platform_a1", "platform_a2", "platform_s"):
        u.link(name)
    for i in (1, 2):
        u.link(f"rpr{i}_cylinder", [("rpr_cylinder", "cylinder")])
        u.link(f"rpr{i}_rod", [("rpr_rod", "rod")])
    u.link("ups_cross")
    u.link("ups_cylinder", [("ups_cylinder", "cylinder")])
    u.link("ups_rod", [("ups_rod", "rod")])

    joint("theta1", "revolute", LINK_B, "swing_link", None, X, lim.theta1)
    joint("theta2", "revolute", "swing_link", "limb3", _T(g.b3), Y, lim.theta2)
    joint("l", "prismatic", "limb3", "platform", None, Z, lim.l)
    joint("C", "revolute", "platform", "wrist_c", _T((0.0, 0.0, g.d_w)), Z, lim.C, velocity=speed.C)
    joint("A", "revolute", "wrist_c", "wrist_a", None, X, lim.A, velocity=speed.A)
    joint("tool_tip", "fixed", "wrist_a", LINK_E, _T((0.0, 0.0, g.L_t)))
    joint("camera_mount", "fixed", LINK_E, LINK_C, np.asarray(T_E_C_MOUNT))
    for name, point in (("platform_a1", g.a1), ("platform_a2", g.a2), ("platform_s", g.s_P)):
        joint(f"{name}_point", "fixed", "platform", name, _T(point))
    for i, B in ((1, g.B1), (2, g.B2)):
        joint(f"phi{i}", "revolute", "swing_link", f"rpr{i}_cylinder", _T(B), Y, passive[f"phi{i}"])
        joint(f"rho{i}", "prismatic", f"rpr{i}_cylinder", f"rpr{i}_rod", None, Z, lim.rho12, velocity=speed.rho)
    joint("ups_alpha", "revolute", LINK_B, "ups_cross", _T(g.u0), X, passive["ups_alpha"])
    joint("ups_beta", "revolute", "ups_cross", "ups_cylinder", None, Y, passive["ups_beta"])
    joint("rho3", "prismatic", "ups_cylinder", "ups_rod", None, Z, lim.rho3, velocity=speed.rho)
    if tuple(joints) != URDF_JOINT_NAMES:  # the order is a contract of robot.urdf_pose
        raise AssertionError(f"URDF joint order {joints} != robot.urdf_pose.URDF_JOINT_NAMES")
    return u.text()


def track_urdf() -> str:
    """The track URDF: rail (``track`` = W) -> prismatic ``carriage_x`` -> ``carriage`` (S) -> ``robot_mount`` (B)."""
    u = _UrdfWriter("trimule_track", " Generated by robot/assets.py from robot/track.py; do not edit. ")
    u.link("track", [("track_rail", "rail")])
    u.link("carriage", [("carriage", "carriage")])
    u.link("robot_mount")
    travel = (track.TRACK_START_X + CARRIAGE_HALF[0], track.TRACK_END_X - CARRIAGE_HALF[0])
    u.joint("carriage_x", "prismatic", "track", "carriage", None, (1.0, 0.0, 0.0), travel)
    u.joint("robot_mount_fixed", "fixed", "carriage", "robot_mount", track.T_S_B())
    return u.text()


# ================================================================ writing and checking


def _mjcf_writer():
    """``robot.mjcf.write_robot_mjcf`` if that module exists, else None."""
    try:
        module = importlib.import_module("robot.mjcf")
    except ModuleNotFoundError as exc:
        if exc.name != "robot.mjcf":
            raise
        return None
    return getattr(module, "write_robot_mjcf", None)


def generate(out_dir: Path | str = ASSETS_DIR, params: TriMuleParams | None = None, *, mjcf: bool = True) -> list[Path]:
    """Write every generated asset under ``out_dir``; returns the written paths (relative to it).

    Args:
        out_dir: the assets directory (meshes go to ``out_dir/meshes``).
        params: the parameter set; defaults to ``robot/trimule.toml``.
        mjcf: also write ``trimule.xml`` through ``robot.mjcf.write_robot_mjcf`` if it exists
            (given ``params`` if its signature takes them).
    """
    params = params or default_params()
    out = Path(out_dir)
    (out / MESH_SUBDIR).mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, mesh in {**robot_meshes(params), **scene_meshes()}.items():
        rel = Path(MESH_SUBDIR) / f"{name}.stl"
        (out / rel).write_bytes(trimesh.exchange.stl.export_stl(mesh))
        written.append(rel)
    for rel, text in ((ROBOT_URDF, robot_urdf(params)), (TRACK_URDF, track_urdf())):
        (out / rel).write_text(text, encoding="utf-8", newline="\n")
        written.append(Path(rel))
    writer = _mjcf_writer() if mjcf else None
    if writer is not None:
        takes_params = "params" in inspect.signature(writer).parameters
        writer(out / MJCF, params=params) if takes_params else writer(out / MJCF)
        written.append(Path(MJCF))
    elif mjcf:
        print("note: robot.mjcf.write_robot_mjcf not found; assets/trimule.xml not written", file=sys.stderr)
    return written


def stale_files(assets_dir: Path | str = ASSETS_DIR, params: TriMuleParams | None = None) -> list[str]:
    """Regenerate into a temporary directory; the files (relative paths) that differ or are missing.

    Also lists committed ``meshes/*.stl`` that the generator no longer writes.
    """
    assets_dir = Path(assets_dir)
    with tempfile.TemporaryDirectory(prefix="trimule-assets-") as tmp:
        fresh = generate(tmp, params)
        differ = [
            str(rel)
            for rel in fresh
            if not (assets_dir / rel).is_file() or not filecmp.cmp(Path(tmp) / rel, assets_dir / rel, shallow=False)
        ]
    expected = {str(rel) for rel in fresh}
    extra = [
        str(p.relative_to(assets_dir))
        for p in sorted((assets_dir / MESH_SUBDIR).glob("*.stl"))
        if str(p.relative_to(assets_dir)) not in expected
    ]
    return differ + extra


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m robot.assets [--check] [--out DIR]``."""
    parser = argparse.ArgumentParser(prog="python -m robot.assets", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="regenerate into a temp dir and list differing files")
    parser.add_argument("--out", type=Path, default=ASSETS_DIR, help=f"assets directory (default {ASSETS_DIR})")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for rel in stale:
            print(f"stale: {rel}")
        print(f"{len(stale)} stale file(s) in {args.out}" if stale else f"assets in {args.out} are up to date")
        return 1 if stale else 0
    written = generate(args.out)
    total = sum((args.out / rel).stat().st_size for rel in written)
    print(f"wrote {len(written)} files ({total / 1e6:.2f} MB) to {args.out} from {PARAMS_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
