"""The browser app: a viser server around one operator `Session`.

Layout: the shared 3D scene (`app.ui.scene`), and per client a side panel (`app.ui.panel`) with
the control lock, the live eye-in-hand image, the workflow, motion, scenario and results tabs.
Panels are per client so that the token gate and "you hold control" can differ per browser;
the scene is shared, so everyone sees the same robot.

Threads: viser's own server thread and callback pool; a live-view thread (`AppServer._live_loop`)
that renders the camera frame (through the session's render thread) and pushes it to every panel;
a scene thread (`AppServer._scene_loop`) that pushes the robot pose to the scene at a lower rate,
just after an image; long workflow steps run on the session's step worker.

Why two rates, out of phase: the browser applies GUI-only message batches (the camera image, text)
at once, but any batch with a scene update waits for the next 3D frame, and with software WebGL
(SwiftShader, no GPU) a frame costs tens of ms. Sent together, every image waited for a 3D frame
and the panel ran at the 3D frame rate. Sent apart, the image is shown on arrival.

Why the scene rate is low (issue 20 item 9): viser's client renders on demand, and each scene update
opens a 250 ms window of continuous 3D frames. While a scene batch waits in its queue for the next
frame, every message behind it waits too, images included (several images drained in one frame show
only the last). At 10 scene updates/s the windows overlapped, the browser drew 3D frames without
pause (167-400 ms each in software WebGL on a loaded machine), a scene batch was always queued,
and the panel showed one image per 3D frame. Spaced by more than the window plus a frame, a scene
batch finds the browser idle, is drawn within one display frame, and images flow in between.
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from app.system.gl import ensure_gl_backend

ensure_gl_backend(required=False)  # before mujoco is imported: EGL, native or OSMesa (app.system.gl)

import numpy as np  # noqa: E402
import viser  # noqa: E402

from app.ui.admission import ConnectionGate  # noqa: E402
from app.ui.client_values import checked_choice  # noqa: E402
from app.ui.control import AccessGate, ControlArbiter  # noqa: E402
from app.ui.gizmo import MAX_DRAG_M, ToolGizmo  # noqa: E402
from app.ui.panel import THEME, ClientPanel  # noqa: E402
from app.ui.preview import FACTOR_CHOICES, PATH_KINDS, legend_html  # noqa: E402
from app.ui.scene import SceneView  # noqa: E402

if TYPE_CHECKING:
    from app.session import LiveView

IMAGE_RATE_HZ = 30.0
"""Cadence of the camera panel (issue 20 asks for >= 20 images/s in the browser, >= 12 moving).
Above the floor because the page drops what arrives during a software-WebGL 3D frame (it applies
those images as one). `bench_ui`, one sitting (2026-12-21, quiet 2-core machine): 21.6 of 23.7
pushed at 25 Hz, 27.3 of 28.7 at 30 Hz, the server's CPU 0.69 -> 0.72 s/s; the whole `trimule
bench` run after the change printed 25.2 of 27.3 (README, "The camera panel")."""

SCENE_RATE_HZ = 2.0
"""Most updates per second of the moving 3D parts (robot, carriage, frustum, frames): each update's
period (500 ms) is longer than viser's 250 ms render window plus a software-WebGL frame, so a scene
batch never waits behind a frame in progress (module docstring). The last pose of a move is always
drawn (the loop sends whenever the drawn pose differs); from the default view the robot moves a few
pixels between updates during a jog."""

SCENE_AFTER_IMAGE_S = 0.02
"""Delay of a scene update after an image push: longer than viser's 1/60 s batching window, so the
image goes out alone, and short, so the scene batch is drawn before the next image arrives."""


class AppServer:
    """The running app: viser server + session + scene + per-client panels.

    Args:
        session: the operator session to drive (the server closes it on `stop`).
        host: bind address; anything but loopback requires the printed token.
        port: TCP port; 0 picks a free one (see `port`).
        token: override the access token (tests); default: none on loopback, random otherwise.
    """

    def __init__(self, session, *, host: str = "127.0.0.1", port: int = 8080, token: str | None = None) -> None:
        self.session = session
        self.gate = AccessGate(token) if token is not None else AccessGate.for_host(host)
        self.control = ControlArbiter()
        self.server = viser.ViserServer(host=host, port=port, label="trimule-vision", verbose=False)
        # Nothing of the shared scene reaches a connection before the token gate admitted it, and
        # viser's share tunnel is refused (`app.ui.admission`).
        self.admission = ConnectionGate(self.server, self.gate.is_admitted)
        # A docked panel: the 3D canvas gets the rest of the window, not all of it (fewer pixels for
        # software WebGL to fill every frame), and the panel never covers the robot. No share
        # button: one click would make a loopback-only server public without any token.
        self.server.gui.configure_theme(**THEME)
        self.server.gui.main_panel.dock_right()
        self.scene = SceneView(self.server, session.urdf(), fovy_rad=session.camera_fovy_rad())
        self.scene.set_datum_frame(session.datum_pose_W())
        self._panels: dict[int, ClientPanel] = {}
        self._panels_lock = threading.Lock()
        self._stop = threading.Event()
        self._frames_pushed = 0
        self._view_station = session.status().station
        # The preview's display options are the scene's (shared by every client), set by the holder.
        self._preview_lock = threading.RLock()
        self._preview_drawn: object | None = None  # the session's preview paths last drawn
        self._preview_factor = "auto"
        self._preview_shown = set(PATH_KINDS)
        self.preview_legend = ""
        self.preview_view: tuple[np.ndarray, np.ndarray] | None = None
        """(camera position, look-at) in W of the view onto the drawn preview, or None."""
        self.control.on_change(self._control_changed)
        self.server.on_client_connect(self._client_connected)
        self.server.on_client_disconnect(self._client_disconnected)
        session.on_change(self._session_changed)
        self.gizmo = ToolGizmo(self._gizmo_moved)
        """The holder's tool-target gizmo (in that client's scene only; `app.ui.gizmo`)."""
        self._image_sent = threading.Event()
        self._threads = [
            threading.Thread(target=self._live_loop, name="ui-live", daemon=True),
            threading.Thread(target=self._scene_loop, name="ui-scene", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    # ------------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{self.port}/"

    @property
    def frames_pushed(self) -> int:
        """Live frames pushed to the camera panel since start (for `bench_ui`)."""
        return self._frames_pushed

    def stop(self) -> None:
        """Stop the tick thread, the viser server and the session."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        self.server.stop()
        self.session.close()

    # ------------------------------------------------------------------ clients

    def look_at_robot(self, client: viser.ClientHandle) -> None:
        """Point a client's view at the robot's station (from behind the robot, above the track):
        the start view, the "Back to the robot" button's."""
        x = float(self.session.robot_drawing().T_W_B[0, 3])
        client.camera.position = (x - 2.2, -2.6, 2.9)
        client.camera.look_at = (x, 1.0, 1.2)

    def admitted_clients(self) -> list[viser.ClientHandle]:
        """The connected clients that passed the token gate (all of them on loopback)."""
        return [c for c in self.server.get_clients().values() if self.gate.is_admitted(c.client_id)]

    def admit(self, client: viser.ClientHandle) -> None:
        """A client passed the token gate: its shared-scene stream starts, its view faces the robot."""
        self.admission.open(client.client_id)
        self.look_at_robot(client)

    def _client_connected(self, client: viser.ClientHandle) -> None:
        if self.gate.is_admitted(client.client_id):  # else its camera stays put: it tells where the robot is
            self.look_at_robot(client)
        panel = ClientPanel(self, client)
        with self._panels_lock:
            self._panels[client.client_id] = panel
        # A session change while the panel was being built refreshed only the registered panels.
        panel.refresh()

    def _client_disconnected(self, client: viser.ClientHandle) -> None:
        with self._panels_lock:
            self._panels.pop(client.client_id, None)
        if self.gizmo.client_id == client.client_id:
            self.gizmo.hide()
        if self.control.is_holder(client.client_id):
            self.session.set_deadman(False)
        self.control.client_left(client.client_id)
        self.gate.forget(client.client_id)

    def panels(self) -> list[ClientPanel]:
        with self._panels_lock:
            return list(self._panels.values())

    def _control_changed(self, holder: int | None) -> None:
        # Handing over control stops motion: the new holder starts with the deadman released.
        self.session.set_deadman(False)
        if self.gizmo.client_id is not None and self.gizmo.client_id != holder:
            self.gizmo.hide()  # the gizmo is the holder's: a new holder ticks Show gizmo afresh
        for panel in self.panels():
            panel.show_control(holder)

    def _session_changed(self) -> None:
        self._draw_preview()
        self.scene.set_datum_frame(self.session.datum_pose_W())
        station = self.session.status().station
        if station != self._view_station:
            self._view_station = station
            for client in self.admitted_clients():
                self.look_at_robot(client)
        for panel in self.panels():
            panel.refresh()

    def _draw_preview(self, *, options_changed: bool = False) -> None:
        """Draw the session's preview if it is new (and fly every client's view to it), or redraw it
        after an option change; clear it when the session has none."""
        with self._preview_lock:
            preview = self.session.preview_paths()
            if preview is None:
                if self._preview_drawn is not None:
                    self.scene.clear_paths()
                    self._preview_drawn, self.preview_legend, self.preview_view = None, "", None
                return
            new = preview[0] is not self._preview_drawn
            if not (new or options_changed):
                return
            d = self.session.robot_drawing()
            drawing = self.scene.set_preview(
                *preview,
                factor=self._preview_factor,
                shown=set(self._preview_shown),
                viewer_W=(d.T_W_B @ d.T_B_E)[:3, 3],
            )
            self._preview_drawn = preview[0]
            self.preview_view = (drawing.camera_position, drawing.look_at)
            self.preview_legend = legend_html(drawing, self._preview_shown)
        if new:  # Compensate or Preview: every view flies to the workpiece
            for client in self.admitted_clients():
                client.camera.position = tuple(drawing.camera_position)
                client.camera.look_at = tuple(drawing.look_at)

    def set_preview_options(
        self, client_id: int, *, factor: str | None = None, kind: str | None = None, shown: bool = True
    ) -> bool:
        """The holder's preview controls: the magnification choice, or one path kind shown/hidden.

        Returns:
            False (nothing changed) if ``client_id`` does not hold control.

        Raises:
            StepError: a magnification or path kind that is not one of the choices.
        """
        if not self.control.is_holder(client_id):
            return False
        # Checked here too, not only in the panel: every later client's panel is built from these.
        if factor is not None:
            checked_choice(factor, FACTOR_CHOICES, "preview", "Error magnification")
        if kind is not None:
            checked_choice(kind, PATH_KINDS, "preview", "Path kind")
        with self._preview_lock:
            if factor is not None:
                self._preview_factor = factor
            if kind is not None:
                (self._preview_shown.add if shown else self._preview_shown.discard)(kind)
            self._draw_preview(options_changed=True)
        for panel in self.panels():
            panel.refresh_preview()
        return True

    def preview_options(self) -> tuple[str, frozenset[str]]:
        """(magnification choice, kinds shown) of the preview, for the panels' controls."""
        with self._preview_lock:
            return self._preview_factor, frozenset(self._preview_shown)

    def set_gizmo_visible(self, client_id: int, box: viser.GuiCheckboxHandle) -> None:
        """A panel's "Show gizmo" box: holder only; the gizmo appears at the current tool pose, in
        that client's scene only (a watcher's tick is undone)."""
        if not self.control.is_holder(client_id):
            if box.value:
                box.value = False
            return
        client = self.server.get_clients().get(client_id)
        if box.value and client is not None:
            d = self.session.robot_drawing()
            self.gizmo.show(client, d.T_W_B @ d.T_B_E)
        elif self.gizmo.client_id == client_id:
            self.gizmo.hide()

    def _gizmo_moved(self, client_id: int, T_W_target: np.ndarray, clipped: bool) -> None:
        if not self.control.is_holder(client_id):
            return  # control changed mid-drag: the drag moves nothing
        from app.session import StepError

        T_W_B = self.session.robot_drawing().T_W_B
        panel = self._panels.get(client_id)
        if not np.all(np.isfinite(T_W_target)):  # a crafted drag (NaN, inf): never a motion target
            if panel is not None:
                panel.show_message("Gizmo pose refused: not finite.", error=True)
            return
        try:
            self.session.set_gizmo_target(np.linalg.inv(T_W_B) @ T_W_target)
        except StepError as exc:
            if panel is not None:
                panel.show_message(str(exc), error=True)
            return
        if clipped and panel is not None:
            panel.show_message(
                f"Gizmo: one drag moves the tool at most {MAX_DRAG_M * 1e3:.0f} mm; drag again to go farther."
            )

    # ------------------------------------------------------------------ the UI loops

    def _live_loop(self) -> None:
        """Camera panel: render, detect, overlay and push a frame to every admitted panel at
        `IMAGE_RATE_HZ` (or as fast as rendering allows under load), with the motion status."""
        period = 1.0 / IMAGE_RATE_HZ
        pushed: LiveView | None = None
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                panels = [p for p in self.panels() if p.admitted]
                if panels:
                    live = self.session.live_view()
                    # The session returns the same object while the robot is still: a panel gets a
                    # frame when it has not shown this one, so a tab that joins (or reloads) while
                    # the robot is still gets the last frame and guidance line at once.
                    behind = [p for p in panels if p.live_shown is not live]
                    for panel in behind:
                        panel.show_live(live)
                    if live is not pushed:
                        self._frames_pushed += 1
                        pushed = live
                    if behind:
                        self._image_sent.set()
                    for panel in panels:
                        panel.refresh_motion()
            except Exception as exc:  # keep the UI alive; the status line shows what broke
                for panel in self.panels():
                    panel.show_message(f"UI update failed: {exc}", error=True)
                self._stop.wait(1.0)
            next_t = self._wait_until(next_t + period)

    def _scene_loop(self) -> None:
        """3D scene: move the robot at most `SCENE_RATE_HZ`, each time `SCENE_AFTER_IMAGE_S` after an
        image push, so that the image and the scene never share a websocket batch."""
        period, image_period = 1.0 / SCENE_RATE_HZ, 1.0 / IMAGE_RATE_HZ
        last = time.perf_counter()
        while not self._stop.is_set():
            self._wait_until(last + period - image_period)
            self._image_sent.clear()
            # No image within a frame (no client, robot still, or rendering late): no batch to avoid.
            if self._image_sent.wait(timeout=image_period):
                self._stop.wait(SCENE_AFTER_IMAGE_S)
            if self._stop.is_set():
                return
            last = time.perf_counter()
            try:
                drawing = self.session.robot_drawing()
                self.scene.update_robot(drawing, self.session.status().station)
                self.gizmo.follow(drawing.T_W_B @ drawing.T_B_E)  # after jogs, station moves, auto-align
            except Exception as exc:  # keep the UI alive; the status line shows what broke
                for panel in self.panels():
                    panel.show_message(f"Scene update failed: {exc}", error=True)
                self._stop.wait(1.0)

    def _wait_until(self, t: float) -> float:
        """Sleep until ``t`` (perf_counter seconds) or stop; returns ``t``, or now if ``t`` has passed
        (a late loop skips the missed beats rather than bursting to catch up)."""
        delay = t - time.perf_counter()
        if delay > 0:
            self._stop.wait(delay)
            return t
        return time.perf_counter()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _stop_on_signals() -> None:
    """Ctrl-C (SIGINT) and SIGTERM stop the server cleanly.

    Why explicit: a process started in the background by a shell without job control inherits
    SIGINT as *ignored*, and Python then installs no KeyboardInterrupt handler, so Ctrl-C from a
    supervising script would never reach the loop; SIGTERM is what service managers send.
    """
    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)


def serve(
    host: str = "127.0.0.1",
    port: int = 8080,
    scenario: str | None = None,
    log: str | None = None,
    calibration: str | None = None,
    camera_source: object = None,
    pose_source: object = None,
    table_v_study: object = None,
) -> None:
    """Run the browser app until Ctrl-C (the `trimule serve` command).

    Args:
        host: bind address. Loopback needs no token; any other address prints a token that each
            browser must type before it gets a panel.
        port: TCP port; 0 picks a free one. A taken port is refused (`NetworkOptionError`), never
            silently replaced by another.
        scenario: a scenario TOML; None starts the embedded default scene.
        log: optional session log (JSON, rewritten atomically after every step).
        calibration: hand–eye calibration file to load at start (default ``calibration.json``).
        camera_source, pose_source: a real camera and robot pose source (``serve --camera``,
            `app.sources.base`); None: the simulated station's.
        table_v_study: the Table V study the session offers (`app.session.steps.TableVStudy`).
    """
    from app.session import DEFAULT_CALIBRATION, Session
    from app.ui.network import NetworkOptionError, check_bind

    check_bind(host, port)  # before the session starts: a taken port or a foreign address ends here
    session = Session(
        scenario=Path(scenario) if scenario else None,
        log_path=log,
        calibration_path=Path(calibration) if calibration else DEFAULT_CALIBRATION,
        camera_source=camera_source,
        pose_source=pose_source,
        table_v_study=table_v_study,
    )
    try:
        app = AppServer(session, host=host, port=port)
    except BaseException:  # e.g. the port is taken: no thread of the session may outlive the refusal
        session.close()
        raise
    if port and app.port != port:  # taken in the instant since check_bind: viser moved, silently
        app.stop()
        raise NetworkOptionError(f"--port {port}: already in use (another server?); choose another, or --port 0")
    _stop_on_signals()
    # Everything after the server is up sits inside the try: a Ctrl-C that lands right after the
    # "up" line (a script that waits for it, then interrupts) must still stop every thread.
    try:
        from app.ui.addresses import up_line

        print(up_line(app.server.get_host(), app.port), flush=True)
        if app.gate.required:
            print(f"access token (type it in the browser panel): {app.gate.token}", flush=True)
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
