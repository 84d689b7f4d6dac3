"""The station scene as MJCF: floor, track, carriage, the TriMule with its eye-in-hand camera, the
workpiece panel, one steel plate per station with four holes and two datum markers.

Frames and placement (DESIGN.md, `robot.track`, `robot.job`):

* The robot's base body is a mocap body whose pose is the TRUE base ``T_W_B' = T_W_B @ D``; the
  carriage is drawn under it, so the whole machine carries the deviation.
* The workpiece (body ``workpiece``, frame P at ``robot.job.T_W_P``) is fixed in W. Each datum
  marker is a paper-thin slab whose front face, the printed pattern, lies exactly in the marker
  frame's plane z_T = 0: the true marker pose is ``T_W_P @ T_P_datum(k, j)``. The steel plate's
  front face sits ``PAPER_THICKNESS`` behind it (z_P = +0.02 mm), the paper's thickness. The four
  holes are black paper-thin discs flush with the marker plane.
* The marker image is `vision.marker.marker_texture` (<= 0.1 mm per texel, `texture_scale`); it is applied through a
  mesh with explicit texture coordinates so texel (c, r) lands exactly at
  ``pixel_to_marker @ (c, r, 1)``: a thin box with a 2D texture would be mapped per face
  by MuJoCo's own rules. The marker convention equals `robot.job`'s T frame (x right, y down,
  z into the plate), so no conversion is needed.
* The camera (name ``eye``) is a child of the end-effector body with ``T_E_Cmj = T_E_C @
  diag(1, -1, -1, 1)`` (MuJoCo cameras look down -z with +y up). fovy 60 deg; near/far are exact
  metres through ``<statistic extent="1"/>`` and ``<map znear zfar>`` (notes/stack-recipes.md §2).

No multisampling (``offsamples="0"``): the marker circles are texture-filtered (mipmaps), so MSAA
changes no circle centre (checked: identical centroid errors) and costs ~3x the render time on
llvmpipe; only polygon edges (plate, holes) are aliased.

Lighting: one directional "shop light" from above the track plus a weak headlight, no shadows
(their cost is not worth it here), and matte paper (no specular) so the printed target is lit
uniformly: a grey-weighted centroid then measures the true ellipse centre.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from app.station.boards import BOARD_TEXTURE_FILE, BoardPlacement, board_assets_xml, board_png, board_world_xml
from app.station.cell_errors import MarkerPrint
from robot.job import (
    HOLE_DIAMETER,
    PANEL_SIZE,
    PLATE_SIZE,
    T_W_P,
    T_P_datum,
    T_P_plate,
    holes_T,
)
from robot.mjcf import robot_mjcf_parts
from robot.params import TriMuleParams
from robot.track import STATION_X, TRACK_END_X, TRACK_START_X, T_W_B_nominal
from vision.camera import DEPTH_RANGE, CameraModel
from vision.marker import DEFAULT_LAYOUT, MarkerLayout, marker_texture
from vision.targets.boards import board_extent

PAPER_THICKNESS = 2e-5
"""Thickness of the printed marker and hole discs, m: thin enough that no side wall shows."""

CYLINDER_SLICES = 28
"""Sides of the polygon MuJoCo draws a cylinder with (its default): more cost the camera panel's
frame rate (120 slices: 29 → 48-64 ms a capture), so a spot's radius is drawn larger instead
(`drawn_disc_radius`)."""


def drawn_disc_radius(radius: float, slices: int = CYLINDER_SLICES) -> float:
    """The cylinder radius whose inscribed ``slices``-gon has the area of a disc of ``radius`` (m):
    the rendered mark then has the true mark's area, which is what `vision.spot` measures."""
    return radius * math.sqrt(2 * math.pi / (slices * math.sin(2 * math.pi / slices)))


SPOT_SLOTS = 2
"""Test-spot marks a plate can show (`SimStation.drill_spot`): geoms kept hidden behind the panel
until a spot is drilled, then moved and sized to the mark (MuJoCo's model cannot grow at run time)."""

SPOT_HIDDEN_Z = 0.3
"""z_P of a hidden spot geom, m: behind the panel, out of every view."""


def spot_geom_name(station: int, slot: int) -> str:
    """Name of a plate's test-spot geom (`SPOT_SLOTS` per station)."""
    return f"spot{station}_{slot}"


CAMERA_NAME = "eye"
TEXTURE_FILE = "marker.png"
MARKER_BLACK, MARKER_WHITE = 18, 242
"""Grey levels the printed ink and paper are mapped to in the texture (a print is never 0/255)."""

FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenCV camera frame <-> MuJoCo camera frame (its own inverse)."""


def _v(x: np.ndarray | tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{float(c):.12g}" for c in x)


def _quat(R: np.ndarray) -> str:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return _v((w, x, y, z))


@dataclass(frozen=True)
class SceneSpec:
    """What a station scene is built from.

    Attributes:
        T_E_C: the TRUE camera mounting X (4x4, C in OpenCV convention), m.
        camera: intrinsics of the ideal render (no distortion): size and fovy.
        layout: the datum marker layout (`vision.marker`).
        params: robot parameters (default `robot/trimule.toml`).
        marker_print: the TRUE printed markers (scale about the centre, bow), truth side; None or
            an exact flat print keeps the single nominal mesh.
    """

    T_E_C: np.ndarray
    camera: CameraModel
    layout: MarkerLayout = DEFAULT_LAYOUT
    params: TriMuleParams | None = None
    marker_print: MarkerPrint | None = None
    board: BoardPlacement | None = None
    """Optional calibration board with its free camera (`app.station.boards`); None: not in the scene."""


def texture_scale(layout: MarkerLayout, finest: float = 1e-4, halvings: int = 5) -> float:
    """Metres per texel for the marker texture: at most ``finest``, with both plate dimensions a whole
    number of texels divisible by ``2**halvings``.

    Why: the GPU's mipmaps halve the texture; with an odd (NPOT) level, the texels of the next
    level no longer sit at the centres of the texels they average, which shifts the printed circles
    by up to half a coarse texel (~0.1 px here). Exact halvings down to the level that a 0.2-0.6 m
    view samples keep every level centred.
    """
    um = [round(d * 1e6) for d in layout.plate_size]
    unit = math.gcd(*um) * 1e-6  # largest length both sides are whole multiples of
    n = 2**halvings
    while unit / n > finest:
        n *= 2
    return unit / n


@lru_cache(maxsize=4)
def _marker_png(layout: MarkerLayout) -> bytes:
    tex = marker_texture(layout, texture_scale(layout))
    grey = MARKER_BLACK + tex.image.astype(np.float32) * ((MARKER_WHITE - MARKER_BLACK) / 255.0)
    ok, png = cv2.imencode(".png", np.round(grey).astype(np.uint8))
    if not ok:  # pragma: no cover - cv2 always encodes a uint8 image
        raise RuntimeError("cannot encode the marker texture")
    return png.tobytes()


BOW_GRID = 16
"""Quads per side of a bowed marker's front face (a cylindrical bow of 0.1 mm over 130 mm deviates
from its 16-segment chord approximation by < 0.3 µm)."""


def _marker_mesh(
    layout: MarkerLayout,
    *,
    name: str = "marker_mesh",
    marker_print: MarkerPrint | None = None,
    key: tuple[int, int] = (0, 0),
) -> str:
    """The marker slab; with a ``marker_print`` the TRUE print: x, y scaled about the centre and,
    if bowed, the front face lifted to ``marker_print.bow_z`` (the pattern bends with the paper)."""
    scale = 1.0 if marker_print is None else marker_print.scale
    w, h = (d * scale for d in layout.plate_size)
    bow = None
    if marker_print is not None and not marker_print.is_flat:
        bow = lambda xy: marker_print.bow_z(key, xy, (w, h))  # noqa: E731
    return plate_mesh(name, (-w / 2, -h / 2, w / 2, h / 2), bow=bow)


def _marker_meshes(layout: MarkerLayout, marker_print: MarkerPrint | None) -> tuple[str, dict[tuple[int, int], str]]:
    """The mesh assets and the mesh name of every datum marker ``(station, datum)``: one shared
    nominal mesh, unless the print is scaled or bowed (then the true one(s))."""
    keys = [(k, j) for k in range(len(STATION_X)) for j in (0, 1)]
    if marker_print is None or (marker_print.scale == 1.0 and marker_print.is_flat):
        return _marker_mesh(layout), dict.fromkeys(keys, "marker_mesh")
    if marker_print.is_flat:
        return _marker_mesh(layout, marker_print=marker_print), dict.fromkeys(keys, "marker_mesh")
    names = {key: f"marker_mesh_{key[0]}_{key[1]}" for key in keys}
    xml = "\n    ".join(_marker_mesh(layout, name=names[key], marker_print=marker_print, key=key) for key in keys)
    return xml, names


def plate_mesh(
    name: str,
    extent: tuple[float, float, float, float],
    *,
    bow: Callable[[np.ndarray], np.ndarray] | None = None,
) -> str:
    """A slab over ``extent`` (x0, y0, x1, y1 in its frame), front face z = 0 (the print), back face
    z = +PAPER_THICKNESS, with one vertex set per face so normals stay flat. Only the front face
    carries the image; the rest map to a white margin texel.

    ``bow`` (the front face's z for (N, 2) in-plane points) turns the front face into a
    `BOW_GRID` x `BOW_GRID` grid with the texture coordinates following it (a bent print).
    """
    x0, y0, x1, y1 = extent
    z0, z1 = 0.0, PAPER_THICKNESS
    # Texture coordinates: u along x_T, v along y_T, (0, 0) at the texture's first row and column,
    # which MuJoCo uploads as image row 0 = y_T = -h/2 (verified by tests/test_station_render.py).
    white = (1e-4, 1e-4)  # inside the first texel of the white margin
    faces = [
        # (4 corners counter-clockwise seen from outside, outward normal, uv per corner)
        ([(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], (0, 0, 1), None),
        ([(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)], (0, -1, 0), None),
        ([(x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)], (0, 1, 0), None),
        ([(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)], (-1, 0, 0), None),
        ([(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)], (1, 0, 0), None),
    ]
    front = ([(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)], (0, 0, -1), [(0, 0), (0, 1), (1, 1), (1, 0)])
    verts, normals, uvs, tris = [], [], [], []
    if bow is None:
        faces.insert(0, front)
    else:
        n = BOW_GRID
        w, h = x1 - x0, y1 - y0
        s = np.linspace(0.0, 1.0, n + 1)
        uu, vv = np.meshgrid(s, s)  # (row = v, col = u)
        xy = np.column_stack([x0 + uu.ravel() * w, y0 + vv.ravel() * h])
        zz = np.asarray(bow(xy), dtype=float).reshape(n + 1, n + 1)
        # Normals of the bent surface (outward, toward -z) from its numerical slope.
        dzdy, dzdx = np.gradient(zz, h / n, w / n)
        nrm = np.column_stack([dzdx.ravel(), dzdy.ravel(), -np.ones(zz.size)])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        verts += [tuple(p) for p in np.column_stack([xy, zz.ravel()])]
        normals += [tuple(p) for p in nrm]
        uvs += list(zip(uu.ravel(), vv.ravel(), strict=True))
        for r in range(n):
            for c in range(n):
                a, b, d, e = r * (n + 1) + c, (r + 1) * (n + 1) + c, (r + 1) * (n + 1) + c + 1, r * (n + 1) + c + 1
                tris += [(a, b, d), (a, d, e)]
    for corners, n, uv in faces:
        base = len(verts)
        verts += corners
        normals += [n] * 4
        uvs += uv if uv is not None else [white] * 4
        tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    flat = lambda rows: " ".join(" ".join(f"{c:.12g}" for c in r) for r in rows)  # noqa: E731
    return (
        f'<mesh name="{name}" vertex="{flat(verts)}" normal="{flat(normals)}" '
        f'texcoord="{flat(uvs)}" face="{flat(tris)}"/>'
    )


def _workpiece_geoms(
    layout: MarkerLayout,
    mesh_names: dict[tuple[int, int], str] | None = None,
    marker_print: MarkerPrint | None = None,
) -> str:
    """Panel, plates, holes and markers, in P coordinates (children of the workpiece body). With a
    ``marker_print`` each marker sits at its TRUE placement (the holes stay where the job has them)."""
    px, py, pz = PANEL_SIZE
    lines = [
        f'<geom name="panel" type="box" pos="{px / 2} {py / 2} {PAPER_THICKNESS + PLATE_SIZE[2] + pz / 2}" '
        f'size="{px / 2} {py / 2} {pz / 2}" material="panel" contype="0" conaffinity="0"/>'
    ]
    hole_r = HOLE_DIAMETER / 2
    for k in range(len(STATION_X)):
        T = T_P_plate(k)
        c = T[:3, 3] + (0.0, 0.0, PAPER_THICKNESS + PLATE_SIZE[2] / 2)
        lines.append(
            f'<geom name="plate{k}" type="box" pos="{_v(c)}" size="{_v(np.asarray(PLATE_SIZE) / 2)}" '
            'material="steel" contype="0" conaffinity="0"/>'
        )
        T0 = T_P_datum(k, 0)
        for i, h in enumerate(holes_T(k), start=1):
            p = (T0 @ np.append(h, 1.0))[:3] + (0.0, 0.0, PAPER_THICKNESS / 2)
            lines.append(
                f'<geom name="hole{k}_{i}" type="cylinder" pos="{_v(p)}" size="{hole_r} {PAPER_THICKNESS / 2}" '
                'material="hole" contype="0" conaffinity="0"/>'
            )
        for slot in range(SPOT_SLOTS):
            lines.append(
                f'<geom name="{spot_geom_name(k, slot)}" type="cylinder" pos="0 0 {SPOT_HIDDEN_Z}" '
                f'size="1e-4 {PAPER_THICKNESS / 2}" material="hole" contype="0" conaffinity="0"/>'
            )
        for j in (0, 1):
            Td = T_P_datum(k, j) if marker_print is None else T_P_datum(k, j) @ marker_print.placement_of((k, j))
            mesh = (mesh_names or {}).get((k, j), "marker_mesh")
            lines.append(
                f'<geom name="marker{k}_{j}" type="mesh" mesh="{mesh}" pos="{_v(Td[:3, 3])}" '
                f'quat="{_quat(Td[:3, :3])}" material="marker" contype="0" conaffinity="0"/>'
            )
    return "\n      ".join(lines)


def camera_xml(T_E_C: np.ndarray, camera: CameraModel) -> str:
    """The ``<camera>`` element for the ee body: X in OpenCV convention -> MuJoCo's -z view."""
    T_E_Cmj = np.asarray(T_E_C, dtype=float) @ FLIP_YZ
    return (
        f'<camera name="{CAMERA_NAME}" pos="{_v(T_E_Cmj[:3, 3])}" quat="{_quat(T_E_Cmj[:3, :3])}" '
        f'fovy="{camera.fovy_deg:.12g}"/>\n'
        # The camera housing sits behind the optical centre, so it never enters its own view.
        f'<geom name="camera_body" type="box" pos="{_v(T_E_Cmj[:3, 3] + T_E_Cmj[:3, :3] @ (0, 0, 0.03))}" '
        f'quat="{_quat(T_E_Cmj[:3, :3])}" size="0.025 0.02 0.028" material="tm_frame" contype="0" conaffinity="0"/>'
    )


def station_mjcf(spec: SceneSpec) -> tuple[str, dict[str, bytes]]:
    """The scene MJCF string and its asset files (for ``MjModel.from_xml_string(xml, assets)``)."""
    cam = spec.camera
    near, far = DEPTH_RANGE
    T0 = T_W_B_nominal(0)
    carriage = (
        # Carriage on the rails, drawn in B: y_B is down (-z_W), z_B is +y_W.
        '<geom name="carriage" type="box" pos="0 0.86 -0.1" size="0.45 0.06 0.42" material="carriage" '
        'contype="0" conaffinity="0"/>'
    )
    robot = robot_mjcf_parts(
        spec.params,
        base_pos=tuple(T0[:3, 3]),  # type: ignore[arg-type]
        base_quat=tuple(float(v) for v in _quat(T0[:3, :3]).split()),  # type: ignore[arg-type]
        ee_children=camera_xml(spec.T_E_C, cam),
        base_children=carriage,
    )
    length = TRACK_END_X - TRACK_START_X
    mid = (TRACK_END_X + TRACK_START_X) / 2
    wp_pos, wp_quat = _v(T_W_P[:3, 3]), _quat(T_W_P[:3, :3])
    meshes, mesh_names = _marker_meshes(spec.layout, spec.marker_print)
    xml = f"""\
<mujoco model="trimule-station">
  <compiler angle="degree" autolimits="true"/>
  <option gravity="0 0 0"/>
  <statistic extent="1" center="0 0 0"/>
  <visual>
    <global offwidth="{max(cam.width, 640)}" offheight="{max(cam.height, 480)}"/>
    <map znear="{near}" zfar="{far}"/>
    <quality shadowsize="0" offsamples="0" numslices="{CYLINDER_SLICES}"/>
    <headlight ambient="0.40 0.40 0.40" diffuse="0.15 0.15 0.15" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.42 0.42 0.40" rgb2="0.36 0.36 0.35"
             width="128" height="128"/>
    <material name="floor" texture="floor_tex" texrepeat="8 8" texuniform="true" specular="0"/>
    <material name="rail" rgba="0.55 0.56 0.58 1" specular="0.4"/>
    <material name="carriage" rgba="0.25 0.45 0.30 1" specular="0.2"/>
    <material name="panel" rgba="0.55 0.60 0.66 1" specular="0.1"/>
    <material name="steel" rgba="0.62 0.63 0.65 1" specular="0.25" shininess="0.3"/>
    <material name="hole" rgba="0.03 0.03 0.03 1" specular="0" shininess="0"/>
    <texture name="marker_tex" type="2d" file="{TEXTURE_FILE}"/>
    <material name="marker" texture="marker_tex" rgba="1 1 1 1" specular="0" shininess="0" reflectance="0"/>
    {meshes}
    {board_assets_xml(spec.board, plate_mesh("board_mesh", board_extent(spec.board.spec))) if spec.board else ""}
{robot.asset}
  </asset>
  <worldbody>
    <light name="shop" directional="true" pos="0 -2 4" dir="0 0.55 -0.83" diffuse="0.60 0.60 0.60"
           specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="{length / 2 + 2} 4 0.1" pos="{mid} 1 0" material="floor"
          contype="0" conaffinity="0"/>
    <geom name="rail_l" type="box" pos="{mid} -0.3 0.04" size="{length / 2} 0.04 0.04" material="rail"
          contype="0" conaffinity="0"/>
    <geom name="rail_r" type="box" pos="{mid} 0.3 0.04" size="{length / 2} 0.04 0.04" material="rail"
          contype="0" conaffinity="0"/>
    <body name="workpiece" pos="{wp_pos}" quat="{wp_quat}">
      {_workpiece_geoms(spec.layout, mesh_names, spec.marker_print)}
    </body>
    {board_world_xml(spec.board, _v, _quat) if spec.board else ""}
{robot.body}
  </worldbody>
  <equality>
{robot.equality}
  </equality>
</mujoco>
"""
    assets = {TEXTURE_FILE: _marker_png(spec.layout)}
    if spec.board is not None:
        assets[BOARD_TEXTURE_FILE] = board_png(spec.board)
    return xml, assets
