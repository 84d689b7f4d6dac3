"""The shared 3D scene: track, stations, carriage, workpiece, plates, holes, datum markers, the
TriMule (every limb, from the URDF), the camera frustum, toggleable frames and the preview paths.

Everything is drawn in the world frame W (z up). Poses arrive as 4x4 ``T_W_x`` (pose of x in W)
and are handed to viser as ``position`` + ``wxyz``. The scene shows the *simulated world*: the
robot stands on its true base ``T_W_B' = T_W_B @ D``, the camera at its true mounting. Only the
drawing uses those; the measurement pipeline never sees them (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser
from scipy.spatial.transform import Rotation

from app.ui import preview as preview_drawing
from app.ui.preview import PATH_COLOURS, PATH_KINDS, PreviewDrawing
from robot import job, track

FRAME_NAMES = ("B", "E", "C", "T")
"""Frames the operator can toggle: base, end effector, camera, datum target."""

_R_T_IMAGE = np.diag([1.0, -1.0, -1.0])
"""viser draws an image in its local x-y plane, facing +z, image-up along +y. The marker frame T has
y down and z into the plate, so the image frame is T turned half a turn about x_T."""


def marker_picture_name(station: int, datum: int) -> str:
    """Scene node of the printed marker picture on datum ``datum`` of station ``station``."""
    return f"/world/markers/datum_{station}_{datum}"


def world_pose(scene: viser.SceneApi, name: str) -> np.ndarray:
    """Pose in viser's world of the scene node ``name`` (4x4): its own pose composed with every
    ancestor node's (viser nests a node in the nodes its path names), as the browser draws it."""
    T = np.eye(4)
    parts = name.strip("/").split("/")
    for i in range(1, len(parts) + 1):
        handle = scene.get_handle_by_name("/" + "/".join(parts[:i]))
        if handle is None:
            continue
        w, x, y, z = handle.wxyz
        local = np.eye(4)
        local[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
        local[:3, 3] = handle.position
        T = T @ local
    return T


def pose_args(T: np.ndarray) -> dict[str, np.ndarray]:
    """``position`` and ``wxyz`` keyword arguments for viser from a 4x4 pose."""
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"position": np.asarray(T[:3, 3], dtype=float), "wxyz": np.array([w, x, y, z])}


def floor_grid_segments(
    width_m: float = 14.0, depth_m: float = 6.0, cell_m: float = 0.5, centre_W: tuple[float, float] = (3.75, 1.0)
) -> np.ndarray:
    """The floor's grid lines in W (z = 0), (N, 2, 3) m: ``width_m`` along x, ``depth_m`` along y."""
    cx, cy = centre_W
    xs = cx + np.arange(-width_m / 2, width_m / 2 + 1e-9, cell_m)
    ys = cy + np.arange(-depth_m / 2, depth_m / 2 + 1e-9, cell_m)
    along_y = [((x, ys[0], 0.0), (x, ys[-1], 0.0)) for x in xs]
    along_x = [((xs[0], y, 0.0), (xs[-1], y, 0.0)) for y in ys]
    return np.asarray(along_y + along_x, dtype=np.float32)


@dataclass(frozen=True)
class RobotDrawing:
    """What the scene needs each tick to draw the robot.

    Attributes:
        T_W_B: true base pose in W (4x4), deviation included.
        T_B_E: end-effector pose in B from FK (4x4).
        T_E_C: camera mounting in E (4x4), the simulator's true one.
        urdf_cfg: joint values in the order of the URDF's actuated joints, or None if no URDF.
    """

    T_W_B: np.ndarray
    T_B_E: np.ndarray
    T_E_C: np.ndarray
    urdf_cfg: np.ndarray | None


class SceneView:
    """Builds the static scene once and updates the moving parts.

    Args:
        server: the viser server (the scene is shared by every client).
        urdf: a loaded ``yourdfpy.URDF`` of the robot as an open tree, rooted at B; None draws
            the base and tool frames only.
        fovy_rad: camera vertical field of view for the frustum.
    """

    def __init__(self, server: viser.ViserServer, urdf: object | None, *, fovy_rad: float) -> None:
        self._server = server
        scene = server.scene
        scene.set_up_direction("+z")
        # Software WebGL (SwiftShader in headless Chromium, or a laptop without a GPU) spends most of
        # a frame on shadow maps and the HDRI environment; without them a frame is ~10x cheaper, and
        # the browser renders a frame per incoming message (viser drains messages in its frame loop),
        # so this is what keeps the camera panel at its rate.
        scene.configure_default_lights(False, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_ambient("/lights/ambient", intensity=0.9)
        scene.add_light_directional("/lights/key", intensity=2.2, position=(-3.0, -5.0, 7.0))
        scene.add_light_directional("/lights/fill", intensity=1.0, position=(5.0, 4.0, 4.0))
        scene.add_line_segments(
            "/world/floor", floor_grid_segments(), colors=(160, 160, 170), thickness=1.0, thickness_units="screen"
        )  # lines, not viser's shaded grid plane: software GL pays per covered pixel, and the plane covers most
        self._build_track(scene)
        self._build_workpiece(scene)
        self._robot_root = scene.add_frame("/world/robot", show_axes=False)
        self._urdf = None
        if urdf is not None:
            from viser.extras import ViserUrdf

            self._urdf = ViserUrdf(server, urdf, root_node_name="/world/robot")  # type: ignore[arg-type]
        self._frames = {
            "B": scene.add_frame("/world/frames/B", axes_length=0.25, axes_radius=0.008),
            "E": scene.add_frame("/world/frames/E", axes_length=0.12, axes_radius=0.005),
            "C": scene.add_frame("/world/frames/C", axes_length=0.08, axes_radius=0.004),
            "T": scene.add_frame("/world/frames/T", axes_length=0.08, axes_radius=0.004),
        }
        self._frustum = scene.add_camera_frustum(
            "/world/camera_frustum", fov=fovy_rad, aspect=1.0, scale=0.12, color=(250, 160, 20), thickness=0.003
        )
        self._paths: dict[str, viser.SceneNodeHandle] = {}
        self._station_drawn = -1
        self._drawn_key: tuple | None = None

    # ------------------------------------------------------------------ static parts

    def _build_track(self, scene: viser.SceneApi) -> None:
        """Track and carriage from ``assets/track.urdf`` (joint ``carriage_x``), station marks."""
        from viser.extras import ViserUrdf

        from robot.urdf_pose import TRACK_URDF_PATH

        self._track = ViserUrdf(self._server, TRACK_URDF_PATH, root_node_name="/world/track")
        for k, x in enumerate(track.STATION_X):
            scene.add_box(
                f"/world/stations/S{k}", color=(230, 200, 40), dimensions=(0.04, 1.0, 0.004), position=(x, 0.0, 0.062)
            )
            scene.add_label(f"/world/stations/S{k}/label", f"S{k}", position=(0.0, -0.6, 0.05))

    def _build_workpiece(self, scene: viser.SceneApi) -> None:
        """Panel, plates (with their drilled holes) and datum markers from `robot.assets.workpiece_parts`,
        and the printed marker picture on each datum's front face."""
        import trimesh

        from robot.assets import workpiece_parts
        from robot.urdf_pose import ASSETS_DIR
        from vision.marker import DEFAULT_LAYOUT, marker_texture

        for part in workpiece_parts():
            mesh = trimesh.load_mesh(ASSETS_DIR / part.mesh)
            mesh.visual.face_colors = np.array(part.rgba) * 255
            scene.add_mesh_trimesh(f"/world/workpiece/{part.name}", mesh, **pose_args(part.T_W_part))
        texture = marker_texture(DEFAULT_LAYOUT, 2.5e-4).rgb()
        mw, mh = DEFAULT_LAYOUT.plate_size
        for k in range(len(track.STATION_X)):
            for j in (0, 1):
                T_W_Tj = job.T_W_P @ job.T_P_datum(k, j)
                image_pose = T_W_Tj.copy()
                image_pose[:3, :3] = T_W_Tj[:3, :3] @ _R_T_IMAGE
                image_pose[:3, 3] += T_W_Tj[:3, :3] @ np.array([0.0, 0.0, -0.0003])
                # Not under "/world/workpiece/datum_k_j": viser composes a node's pose with every
                # ancestor's, and that mesh node already stands at T_W_Tj (the pose applied twice put
                # the pictures below the floor). `/world/markers` is a plain frame at the W origin.
                scene.add_image(
                    marker_picture_name(k, j),
                    texture,
                    render_width=mw,
                    render_height=mh,
                    format="png",
                    **pose_args(image_pose),
                )

    # ------------------------------------------------------------------ moving parts

    def update_robot(self, drawing: RobotDrawing, station: int) -> None:
        """Move the robot, carriage, frustum and the B/E/C frames (call at the UI tick rate).

        Sends nothing when the pose is unchanged: the browser renders on demand, so an idle robot
        costs it no frames.
        """
        key = (station, drawing.T_W_B.tobytes(), drawing.T_B_E.tobytes())
        if key == self._drawn_key:
            return
        self._drawn_key = key
        T_W_E = drawing.T_W_B @ drawing.T_B_E
        T_W_C = T_W_E @ drawing.T_E_C
        with self._server.atomic():
            args = pose_args(drawing.T_W_B)
            self._robot_root.position, self._robot_root.wxyz = args["position"], args["wxyz"]
            if self._urdf is not None and drawing.urdf_cfg is not None:
                self._urdf.update_cfg(drawing.urdf_cfg)
            if station != self._station_drawn:
                self._track.update_cfg(np.array([track.STATION_X[station]]))
                self._station_drawn = station
            for name, T in (("B", drawing.T_W_B), ("E", T_W_E), ("C", T_W_C)):
                args = pose_args(T)
                self._frames[name].position, self._frames[name].wxyz = args["position"], args["wxyz"]
            args = pose_args(T_W_C)
            self._frustum.position, self._frustum.wxyz = args["position"], args["wxyz"]

    def set_datum_frame(self, T_W_T: np.ndarray) -> None:
        """Place the T frame (the datum of the current station)."""
        args = pose_args(T_W_T)
        self._frames["T"].position, self._frames["T"].wxyz = args["position"], args["wxyz"]

    def set_frame_visible(self, name: str, visible: bool) -> None:
        """Show or hide one of `FRAME_NAMES`."""
        self._frames[name].visible = visible

    def set_preview(
        self,
        paths_W: dict[str, np.ndarray],
        holes_W: dict[str, np.ndarray],
        *,
        factor: str,
        shown: set[str],
        viewer_W: np.ndarray,
    ) -> PreviewDrawing:
        """Draw the preview (`app.ui.preview`): paths, hole points, magnified error arrows labelled
        in mm, hole and factor labels.

        Args:
            paths_W: kind ("theoretical", "uncompensated", "compensated") → (N, 3) tool-tip
                polyline in W.
            holes_W: kind → (H, 3) hole positions in W.
            factor: a `app.ui.preview.FACTOR_CHOICES` entry ("auto", "×200", ...).
            shown: the kinds to draw; the others are hidden.
            viewer_W: a point on the robot's side of the plate (the tool), for the view onto it.

        Returns:
            What was drawn (its factor, and the view onto the holes for `fly_to`).
        """
        drawing = preview_drawing.build(paths_W, holes_W, factor, shown, viewer_W)
        self.clear_paths()
        scene = self._server.scene
        # Thick enough to tell apart at the default view (software WebGL draws 1-2 px lines faintly).
        width = {"theoretical": 6.0, "uncompensated": 4.0, "compensated": 4.0}
        with self._server.atomic():
            for kind, segments in drawing.segments.items():
                self._paths[kind] = scene.add_line_segments(
                    f"/world/preview/{kind}",
                    segments,
                    PATH_COLOURS[kind],
                    thickness=width[kind],
                    thickness_units="screen",
                    visible=kind in shown,
                )
            for kind, pts in drawing.holes.items():
                self._paths[f"{kind}_holes"] = scene.add_point_cloud(
                    f"/world/preview/{kind}_holes",
                    np.asarray(pts, dtype=np.float32),
                    PATH_COLOURS[kind],
                    point_size=0.010 if kind == "compensated" else 0.008,
                    point_shape="circle",
                    precision="float32",
                    visible=kind in shown,
                )
            for kind, vectors in drawing.vectors.items():
                arrows = np.concatenate([vectors, drawing.arrowheads[kind]], axis=0)
                self._paths[f"{kind}_errors"] = scene.add_line_segments(
                    f"/world/preview/{kind}_errors",
                    arrows,
                    PATH_COLOURS[kind],
                    thickness=3.5,
                    thickness_units="screen",
                    visible=kind in shown,
                )
                for i, (position, text) in enumerate(drawing.error_labels[kind]):
                    # Just past the arrow's tip, so the label does not cover the head.
                    along = position - vectors[i, 0]
                    norm = float(np.linalg.norm(along))
                    at = position + (0.012 * along / norm if norm > 1e-9 else 0.0)
                    self._paths[f"{kind}_error_label_{i}"] = scene.add_label(
                        f"/world/preview/{kind}_error_label_{i}",
                        text,
                        position=tuple(at),
                        font_size_mode="screen",
                        font_screen_scale=0.8,
                        visible=kind in shown,
                    )
            for i, (position, text) in enumerate(drawing.hole_labels):
                self._paths[f"label_{i}"] = scene.add_label(
                    f"/world/preview/label_{i}", text, position=tuple(position + np.array([0.0, 0.0, 0.02]))
                )
            centre = drawing.look_at + np.array([0.0, 0.0, 0.12])
            self._paths["factor_label"] = scene.add_label(
                "/world/preview/factor_label", f"errors {drawing.factors_text()}", position=tuple(centre)
            )
        return drawing

    def path_names(self) -> tuple[str, ...]:
        """Names of the preview nodes drawn now ("theoretical", "compensated_holes", "label_0", ...)."""
        return tuple(self._paths)

    def visible_paths(self) -> tuple[str, ...]:
        """The path kinds drawn and visible now."""
        return tuple(k for k in PATH_KINDS if k in self._paths and self._paths[k].visible)

    def clear_paths(self) -> None:
        for handle in self._paths.values():
            handle.remove()
        self._paths.clear()
