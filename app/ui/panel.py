"""One browser client's side panel: token gate, control lock, camera, workflow, motion, scenario,
results.

Every input callback first asks the arbiter whether this client holds control; a watcher's click
only tells them who does. Workflow errors (`app.session.StepError`) are shown in the message line
and as a toast, and change nothing.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import viser

from app.ui.client_values import checked_choice, checked_vector, station_choice
from app.ui.preview import FACTOR_CHOICES, PATH_KINDS
from app.ui.scene import FRAME_NAMES

if TYPE_CHECKING:
    from app.ui.control import AccessGate, ControlArbiter
    from app.ui.scene import SceneView


THEME = {"control_width": "large", "dark_mode": False, "show_logo": False, "show_share_button": False}
"""viser theme of every page (sent to a connection's own stream before admission, too)."""


class PanelHost(Protocol):
    """What a client's panel needs of the server that hosts it (`app.ui.server.AppServer`): the
    shared session, access gate, control lock and 3D scene, and the preview and gizmo settings
    that every client shares."""

    session: Any
    gate: AccessGate
    control: ControlArbiter
    scene: SceneView

    def preview_options(self) -> tuple[str, frozenset[str]]: ...

    def set_preview_options(
        self, client_id: int, *, factor: str | None = None, kind: str | None = None, shown: bool = True
    ) -> bool: ...

    def set_gizmo_visible(self, client_id: int, box: viser.GuiCheckboxHandle) -> None: ...

    preview_legend: str
    """The preview's legend (HTML), empty before the first preview."""


HELP_PATH = Path(__file__).resolve().parent.parent / "static" / "help.html"

JOG_STEPS = {
    "1 mm / 0.5°": (0.001, 0.5),
    "5 mm / 2°": (0.005, 2.0),
    "20 mm / 5°": (0.020, 5.0),
    "50 mm / 10°": (0.050, 10.0),
}
"""Jog increment choices: (translation in m, rotation in degrees) per click."""

TRANSLATE_BUTTONS = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
"""Jog along the base axes X_B, Y_B, Z_B (Z_B points at the workpiece)."""

TILT_BUTTONS = ("+Rx", "-Rx", "+Ry", "-Ry")
"""Jog the tool axis about X_B and Y_B (rotation about the tool axis is free on a 5-DOF head)."""

TEXT_RATE_HZ = 4.0
"""Most updates per second of the guidance and motion status lines while they only change numbers."""

DATUM_CHOICES = {"primary (0)": 0, "secondary (1)": 1}
"""The Datum dropdown: label -> datum index (`robot.job.T_P_datum`)."""

ESTOP_MESSAGE = "E-STOP latched: motion stopped. Reset e-stop to continue."
"""The message line of every tab while the e-stop is latched (`ClientPanel.refresh` clears it after)."""

SCENARIO_KINDS = ("case-a", "case-b", "case-c", "random (seeded)", "typed values", "none")


class ClientPanel:
    """The side panel of one connected client."""

    def __init__(self, app: PanelHost, client: viser.ClientHandle) -> None:
        self._app = app
        self._client = client
        self._id = client.client_id
        self._built = False
        self._live_shown: object | None = None
        self.push_seconds: list[float] | None = None
        """`app.bench.ui` sets a list here to collect the seconds each image hand-over takes."""
        self._awaiting_outcome = False
        self._steps_in_view: bool | None = None
        self._text_sent: dict[str, float] = {}
        self._text_pending: dict[str, tuple[viser.GuiMarkdownHandle, str]] = {}
        if app.gate.is_admitted(self._id):
            self._build()
        else:
            self._build_gate()

    @property
    def admitted(self) -> bool:
        return self._built

    # ------------------------------------------------------------------ token gate

    def _build_gate(self) -> None:
        # Until the token is typed, this browser receives nothing of the shared scene or the GUI
        # (`app.ui.admission` holds that stream); the theme comes on its own stream, share button off.
        gui = self._client.gui
        gui.configure_theme(**THEME)
        gui.main_panel.dock_right()
        note = gui.add_markdown(
            "**Access token required.** This server is reachable beyond this computer: type the token "
            "printed in the terminal where `trimule serve` started."
        )
        field = gui.add_text("Token", "")
        button = gui.add_button("Enter")

        def submit(_: viser.GuiEvent) -> None:
            if self._app.gate.admit(self._id, field.value):
                for handle in (note, field, button):
                    handle.remove()
                self._app.admit(self._client)
                self._build()
            else:
                self._client.add_notification("Wrong token", "Try again.", color="red", auto_close_seconds=4.0)

        button.on_click(submit)
        from app.ui.admission import end_replay

        end_replay(self._client)  # after the prompt: the page shows it now, not after admission

    # ------------------------------------------------------------------ layout

    def _build(self) -> None:
        gui = self._client.gui
        session = self._app.session
        self._control_md = gui.add_markdown("")
        # One row, not a folder of three full-width buttons: the workflow fits a 900 px window.
        control = gui.add_button_group("Control", ("Take control", "Release control", "Help"))
        control.on_click(
            lambda e: {"Take control": self._take, "Release control": self._release, "Help": self._show_help}[
                e.target.value
            ]()
        )

        self._message_md = gui.add_markdown("")
        with gui.add_folder("Camera (eye-in-hand)", expand_by_default=True):
            self._image = gui.add_image(np.zeros((64, 64, 3), np.uint8), format="jpeg", jpeg_quality=80)
            self._guidance_md = gui.add_markdown("")

        tabs = gui.add_tab_group()
        with tabs.add_tab("Workflow", viser.Icon.LIST_CHECK):
            # The buttons first, a row per stage (its label says which), the checklist after them:
            # at 900 px the whole workflow is on screen (it needed scrolling as 12 blue buttons).
            stations = tuple(f"S{k}" for k in range(session.station_count()))
            gui.add_button_group("Move to station", stations).on_click(
                lambda e: self._guarded(lambda: session.move_to_station(station_choice(e.target.value, stations)))(e)
            )
            self._datum = gui.add_dropdown(
                "Datum",
                tuple(DATUM_CHOICES),
                initial_value=_datum_choice(session.status().datum),
                hint="The marker guidance, Auto-align, Capture and Estimate work on; Compensate fits all estimated.",
            )
            self._datum.on_update(self._on_datum)
            self._datum_mirror = Mirror(self._datum)
            stages = {
                "1 Calibrate": {
                    "Calibrate hand-eye": session.calibrate,
                    "Load calibration": session.load_calibration,
                    "Calibrate robot here": lambda: session.calibrate_robot(
                        tool_presetter=self._presetter.value, test_spots=self._test_spots.value
                    ),
                },
                "2 Aim": {"Guide": session.guide, "Auto-align": session.auto_align},
                "3 Measure": {
                    "Capture marker": session.capture,
                    "Estimate pose": session.estimate,
                    "Add views": session.add_views,
                },
                "4 Result": {"Compensate": session.compensate, "Preview": session.preview, "Back to the robot": None},
            }
            for stage, actions in stages.items():
                gui.add_button_group(stage, tuple(actions)).on_click(lambda e, a=actions: self._on_stage(e, a))
                if stage == "1 Calibrate":  # Calibrate robot here's option, under its button
                    self._presetter = gui.add_checkbox(
                        "Tool presetter",
                        False,
                        hint="Calibrate robot here holds the tool length at the station's tool presetter reading "
                        "(no camera on the spindle sees it).",
                    )
                    self._test_spots = gui.add_checkbox(
                        "Test spots",
                        False,
                        hint="Calibrate robot here then pecks two spots into the plate's margin and sets the tool "
                        "length and the A axis' zero from where the camera sees them.",
                    )
            self._steps_md = gui.add_markdown("")
            self._estimate_md = gui.add_markdown("")

        with tabs.add_tab("Move", viser.Icon.ARROWS_MOVE):
            self._deadman = gui.add_checkbox(
                "Enable motion (deadman)", False, hint="Motion only while ticked; released on control change."
            )
            self._deadman.on_update(self._on_deadman)
            self._deadman_mirror = Mirror(self._deadman)
            gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP).on_click(self._on_estop)
            gui.add_button("Reset e-stop").on_click(self._guarded(session.reset_estop))
            self._jog_step = gui.add_dropdown("Jog step", tuple(JOG_STEPS), initial_value="5 mm / 2°")
            translate = gui.add_button_group("Jog in B", TRANSLATE_BUTTONS)
            tilt = gui.add_button_group("Tilt", TILT_BUTTONS)
            translate.on_click(lambda e: self._on_jog(e.target.value))
            tilt.on_click(lambda e: self._on_jog(e.target.value))
            self._gizmo_box = gui.add_checkbox("Show gizmo", False, hint="Drag the gizmo to set a tool target.")
            self._gizmo_box.on_update(lambda _: self._app.set_gizmo_visible(self._id, self._gizmo_box))
            self._motion_md = gui.add_markdown("")

        with tabs.add_tab("Scenario", viser.Icon.ADJUSTMENTS):
            self._scenario_md = gui.add_markdown("")
            # Named apart from the loop variable of the path boxes below: the lambda reads this
            # handle when Apply is clicked, long after that loop rebound any shared name. It starts
            # on the deviation in force, as the text says.
            current = _deviation_choice(session.status().scenario)
            choices = SCENARIO_KINDS if current in SCENARIO_KINDS else (current, *SCENARIO_KINDS)
            deviation_kind = gui.add_dropdown("Deviation", choices, initial_value=current)
            seed = gui.add_number("Seed", 7, step=1)
            t_mm = gui.add_vector3("Translation mm", (5.0, 5.0, 5.0), step=0.1)
            r_deg = gui.add_vector3("Rotation deg (α,β,γ)", (0.0, 0.5, 0.5), step=0.01)
            gui.add_button("Apply deviation").on_click(
                self._guarded(
                    lambda: session.set_deviation(
                        checked_choice(deviation_kind.value, SCENARIO_KINDS, "scenario", "Deviation"),
                        seed=seed.value,
                        translation_mm=checked_vector(t_mm.value, 3, "scenario", "Translation mm"),
                        rotation_deg=checked_vector(r_deg.value, 3, "scenario", "Rotation deg"),
                    )
                )
            )
            views = gui.add_number("Table V views", 10, min=3, max=30, step=1)
            gui.add_button("Run Table V study").on_click(self._guarded(lambda: session.run_table_v(views.value)))
            self._table_v_md = gui.add_markdown("")

        with tabs.add_tab("Results", viser.Icon.TABLE):
            self._results_md = gui.add_markdown("")
            self._plot = gui.add_image(np.full((8, 8, 3), 255, np.uint8), format="png", visible=False)
            for label, kind_ in (
                ("Download JSON", "json"),
                ("Download CSV", "csv"),
                ("Download plot", "png"),
                ("Printable marker (SVG)", "marker"),
            ):
                gui.add_button(label).on_click(lambda _, k=kind_: self._download(k))
            for name in FRAME_NAMES:
                box = gui.add_checkbox(f"Frame {name}", True)
                box.on_update(lambda e, n=name, b=box: self._on_frame_toggle(e, n, b))
            with gui.add_folder("Preview in 3D", expand_by_default=True):
                self._legend = gui.add_html("")
                self._factor = gui.add_dropdown(
                    "Error magnification",
                    FACTOR_CHOICES,
                    initial_value=self._app.preview_options()[0],
                    hint="Executed paths and hole error vectors are drawn this many times their true size.",
                )
                self._factor_mirror = Mirror(self._factor)
                self._factor.on_update(self._on_factor)
                self._path_boxes: dict[str, tuple[viser.GuiCheckboxHandle, Mirror]] = {}
                for path_kind in PATH_KINDS:
                    box = gui.add_checkbox(f"Show {path_kind} path", path_kind in self._app.preview_options()[1])
                    self._path_boxes[path_kind] = (box, Mirror(box))
                    box.on_update(lambda e, k=path_kind: self._on_path_toggle(e, k))
        self._built = True
        self.show_control(self._app.control.holder)
        if session.estop_latched():  # a tab that joins while latched is told, as the others were
            self.show_message(ESTOP_MESSAGE, error=True)
        self.refresh()

    # ------------------------------------------------------------------ input handling

    def _guarded(self, action: Callable[[], object]) -> Callable[[viser.GuiEvent], None]:
        """Wrap a session call: ignored unless this client holds control; errors go to the message line."""

        def run(_: viser.GuiEvent) -> None:
            if not self._require_control():
                return
            self._run(action)

        return run

    def _run(self, action: Callable[[], object]) -> None:
        from app.session import StepError

        try:
            result = action()
        except StepError as exc:
            self.show_message(str(exc), error=True)
            self._client.add_notification("Step refused", str(exc), color="red", auto_close_seconds=6.0)
            return
        except Exception as exc:  # never a traceback in the terminal for a click: the browser is told
            text = f"{type(exc).__name__}: {exc}"
            self.show_message(text, error=True)
            self._client.add_notification("Step failed", text, color="red", auto_close_seconds=8.0)
            return
        if not result and self._message_md.content.startswith("**Error:**"):
            self.show_message("")  # the step went through: the refusal shown before is no longer true
        if isinstance(result, str) and result:
            self.show_message(result)
            if " started" in result:  # a long step on the session's worker: its outcome replaces this line
                self._awaiting_outcome = True
                self._show_outcome_if_done()

    def _show_outcome_if_done(self) -> None:
        """After a long step this panel started: once the session is no longer busy, the message line
        shows the step's outcome (not "… started" for ever), and a failure also raises a toast."""
        if not self._awaiting_outcome or self._app.session.status().busy is not None:
            return
        self._awaiting_outcome = False
        outcome = self._app.session.last_message()
        failed = outcome.startswith("Error")
        self.show_message(outcome.removeprefix("Error: "), error=failed)
        if failed:
            self._client.add_notification(
                "Step failed", outcome.removeprefix("Error: "), color="red", auto_close_seconds=8.0
            )

    def _on_stage(self, event: viser.GuiEvent, actions: dict[str, Callable[[], object] | None]) -> None:
        """A workflow row's button: its session step (holder only). "Back to the robot" changes this
        browser's view only, so it needs no control and moves nothing in the session."""
        action = actions[event.target.value]
        if action is None:
            self._app.look_at_robot(self._client)
            return
        self._guarded(action)(event)

    def _require_control(self) -> bool:
        if self._app.control.is_holder(self._id):
            return True
        holder = self._app.control.holder
        who = "nobody holds it: click Take control" if holder is None else f"client {holder} holds it"
        self.show_message(f"Input ignored: you do not hold control ({who}).", error=True)
        return False

    def _take(self) -> None:
        granted, message = self._app.control.take(self._id)
        self.show_message(message, error=not granted)

    def _release(self) -> None:
        _, message = self._app.control.release(self._id)
        self.show_message(message)

    def _on_deadman(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # the server set the box (mirroring the session): nothing to do
        session = self._app.session
        with self._deadman_mirror.lock:
            if self._app.control.is_holder(self._id):
                session.set_deadman(bool(self._deadman.value))
                if self._deadman.value and "deadman" in self._message_md.content.lower():
                    self.show_message("")  # "Motion needs the deadman" is no longer true
            else:
                self._require_control()
            # A watcher's click is undone; the holder's is now the session's value.
            self._deadman_mirror.settle(session.deadman_held() and self._app.control.is_holder(self._id))

    def _on_datum(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # the server set the dropdown (mirroring the session): nothing to do
        with self._datum_mirror.lock:
            if self._require_control():
                self._run(
                    lambda: self._app.session.select_datum(
                        DATUM_CHOICES[checked_choice(self._datum.value, DATUM_CHOICES, "datum", "Datum")]
                    )
                )
            # A watcher's or a refused choice is undone: the dropdown shows the session's datum.
            self._datum_mirror.settle(_datum_choice(self._app.session.status().datum))

    def _on_estop(self, _: viser.GuiEvent) -> None:
        # Anyone who can see the robot may stop it: an e-stop is never gated on control.
        self._app.session.estop()
        for panel in self._app.panels():  # every tab, not just the one that pressed it
            panel.show_message(ESTOP_MESSAGE, error=True)

    def _on_jog(self, button: str) -> None:
        if not self._require_control():
            return
        self._run(lambda: self._jog(button))

    def _jog(self, button: str) -> str:
        """One jog click, its button and the step choice checked first (a crafted value is refused)."""
        button = checked_choice(button, TRANSLATE_BUTTONS + TILT_BUTTONS, "jog", "Jog button")
        step_m, step_deg = JOG_STEPS[checked_choice(self._jog_step.value, JOG_STEPS, "jog", "Jog step")]
        sign = 1.0 if button[0] == "+" else -1.0
        axis = button[1:]
        if axis in ("X", "Y", "Z"):
            return self._app.session.jog_translate("XYZ".index(axis), sign * step_m)
        return self._app.session.jog_tilt("xy".index(axis[1]), sign * math.radians(step_deg))

    def _on_frame_toggle(self, event: viser.GuiEvent, name: str, box: viser.GuiCheckboxHandle) -> None:
        if event.client is None:
            return
        if not self._app.control.is_holder(self._id):
            box.value = not box.value  # a watcher's click is undone
            self._require_control()
            return
            return
        self._app.scene.set_frame_visible(name, bool(box.value))

    def _on_factor(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        with self._factor_mirror.lock:
            if self._require_control():
                self._run(
                    lambda: self._app.set_preview_options(
                        self._id,
                        factor=checked_choice(self._factor.value, FACTOR_CHOICES, "preview", "Error magnification"),
                    )
                )
            self._factor_mirror.settle(self._app.preview_options()[0])  # a watcher's choice is undone

    def _on_path_toggle(self, event: viser.GuiEvent, kind: str) -> None:
        if event.client is None:
            return
        box, mirror = self._path_boxes[kind]
        with mirror.lock:
            if self._require_control():
                self._app.set_preview_options(self._id, kind=kind, shown=bool(box.value))
            mirror.settle(kind in self._app.preview_options()[1])

    def refresh_preview(self) -> None:
        """The legend and the preview controls follow the scene's preview options."""
        if not self._built:
            return
        factor, shown = self._app.preview_options()
        self._factor_mirror.follow(factor)
        for kind, (_, mirror) in self._path_boxes.items():
            mirror.follow(kind in shown)
        legend = self._app.preview_legend or "<i>No preview yet: Compensate draws it.</i>"
        if self._legend.content != legend:
            self._legend.content = legend

    def _download(self, kind: str) -> None:
        from app.session import StepError
        from vision.marker import marker_svg

        session = self._app.session
        try:
            if kind == "json":
                payload, name = session.results_json().encode(), "trimule-results.json"
            elif kind == "csv":
                payload, name = session.results_csv().encode(), "trimule-results.csv"
            elif kind == "marker":  # the true-scale target, as `trimule marker` writes it
                payload, name = marker_svg().encode(), "trimule-marker.svg"
            else:
                payload, name = session.plot_png(), "trimule-errors.png"
        except StepError as exc:
            self.show_message(str(exc), error=True)
            return
        self._client.send_file_download(name, payload, save_immediately=True)
        self.show_message(f"Sent {name} ({len(payload)} bytes).")

    def _show_help(self) -> None:
        with self._client.gui.add_modal("Help") as modal:
            self._client.gui.add_html(_help_body())
            self._client.gui.add_button("Close").on_click(lambda _: modal.close())

    # ------------------------------------------------------------------ display

    def show_control(self, holder: int | None) -> None:
        if not self._built:
            return
        if holder is None:
            text = "**Control: free.** Click *Take control* to operate; until then you watch."
        elif holder == self._id:
            text = f"**Control: you hold it** (client {self._id})."
        else:
            text = f"**Control: client {holder}** holds it. You are watching (client {self._id})."
        self._control_md.content = text
        self._mirror_deadman()
        if holder != self._id and self._gizmo_box.value:
            self._gizmo_box.value = False  # the gizmo went with control (`AppServer._control_changed`)

    def show_message(self, text: str, *, error: bool = False) -> None:
        if self._built:
            self._message_md.content = f"**Error:** {text}" if error else text

    @property
    def last_jpeg_bytes(self) -> bytes | None:
        """The camera image as last sent (viser's encoding), for `app.bench.ui`."""
        return getattr(self._image, "_data", None) if self._built else None

    @property
    def live_shown(self) -> object | None:
        """The session's `LiveView` this panel shows now (None before its first frame)."""
        return self._live_shown

    def show_live(self, live) -> None:
        self._live_shown = live
        t = time.perf_counter()
        self._image.image = live.image  # viser encodes the JPEG here and queues it for this client
        if self.push_seconds is not None:
            self.push_seconds.append(time.perf_counter() - t)
        if live.in_view != self._steps_in_view:  # "Guide the camera" follows what the camera sees
            self._steps_in_view = live.in_view
            self._steps_md.content = self._app.session.steps_md()
        self._set_text("guidance", self._guidance_md, live.guidance_md)

    def refresh_motion(self) -> None:
        """Mirror the session's enable into the deadman box and update the motion line (every live tick)."""
        if not self._built:
            return
        self._mirror_deadman()
        self._set_text("motion", self._motion_md, self._app.session.motion_md())
        self._flush_text()

    def _mirror_deadman(self) -> None:
        # A reset, a hand-over or a lost client clears the session's enable: the box follows.
        self._deadman_mirror.follow(self._app.session.deadman_held() and self._app.control.is_holder(self._id))

    def _set_text(self, key: str, handle: viser.GuiMarkdownHandle, new: str) -> None:
        """Text lines change every frame while the robot moves; re-rendering markdown in the browser
        at 20 Hz costs more than the image itself, so changed text goes out at most `TEXT_RATE_HZ`
        (a change of kind, e.g. "not in view" -> "in view", goes out at once). A held-back line is
        kept pending and sent by `_flush_text`, so the page always ends on the latest text."""
        old = handle.content
        if new == old:
            self._text_pending.pop(key, None)
            return
        same_kind = new.split(" ", 2)[:2] == old.split(" ", 2)[:2]
        if same_kind and time.monotonic() - self._text_sent.get(key, 0.0) < 1.0 / TEXT_RATE_HZ:
            self._text_pending[key] = (handle, new)
            return
        self._text_pending.pop(key, None)
        self._text_sent[key] = time.monotonic()
        handle.content = new

    def _flush_text(self) -> None:
        """Send the held-back text lines whose interval has passed."""
        for key, (handle, new) in list(self._text_pending.items()):
            self._set_text(key, handle, new)

    def refresh(self) -> None:
        """Redraw the workflow, scenario and results text (after any session change)."""
        if not self._built:
            return
        session = self._app.session
        self._show_outcome_if_done()
        if ESTOP_MESSAGE in self._message_md.content and not session.estop_latched():
            self.show_message("The e-stop was reset.")  # not left saying it is latched (issue 20 item 6)
        self._datum_mirror.follow(_datum_choice(session.status().datum))
        self._steps_md.content = session.steps_md()
        self._scenario_md.content = session.scenario_md()
        self._estimate_md.content = session.estimate_md()
        self._results_md.content = session.results_md()
        self._table_v_md.content = session.table_v_md()
        self.refresh_preview()
        plot = session.plot_image()
        if plot is not None:
            self._plot.image = plot
            self._plot.visible = True
        else:
            self._plot.visible = False


class Mirror:
    """Mirrors a server-side value into a GUI control without ever undoing a user's change.

    The control belongs to the user: the server value is pushed into it only when the SERVER's value
    changed since the last push (`follow`), never because the control differs from it. A stale read
    of the server value taken just before a click is handled therefore cannot revert the click. The
    control's callback settles the value under `lock` (`settle`) after handing the click on.
    """

    def __init__(self, handle: viser.GuiInputHandle) -> None:
        self.lock = threading.RLock()
        self._handle = handle
        self._pushed = handle.value

    def follow(self, server_value: object) -> None:
        """Push ``server_value`` if it differs from the value pushed (or settled) last."""
        with self.lock:
            if server_value != self._pushed:
                self.settle(server_value)

    def settle(self, server_value: object) -> None:
        """The control shows ``server_value`` now (after a click was handed to the server)."""
        with self.lock:
            self._pushed = server_value
            if self._handle.value != server_value:
                self._handle.value = server_value


def _deviation_choice(label: str) -> str:
    """The Deviation dropdown entry of the session's deviation label ("case-a", "random seed 7",
    "typed", a scenario's own name -> "as started: NAME", an entry of its own)."""
    if label in SCENARIO_KINDS:
        return label
    if label.startswith(("random", "seeded")):
        return "random (seeded)"
    if label.startswith("typed"):
        return "typed values"
    return f"as started: {label}"


def _datum_choice(datum: int) -> str:
    """The Datum dropdown label of a datum index."""
    return next(label for label, d in DATUM_CHOICES.items() if d == datum)


def _help_body() -> str:
    """The body of `app/static/help.html`, for the in-app help modal."""
    text = HELP_PATH.read_text(encoding="utf-8")
    start, end = text.find("<body>"), text.rfind("</body>")
    return text[start + 6 : end] if start >= 0 and end > start else text
