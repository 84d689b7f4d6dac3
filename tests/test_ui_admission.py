"""The token gate and crafted websocket traffic, held to a raw websocket client (no browser).

The client speaks viser's wire protocol directly (msgpack frames out; zstd-compressed msgpack
windows in), as an attacker would: it sends what the page never sends and records everything the
server sends it. The app is the real one (a `Session` on the MuJoCo station) on a free loopback
port, with a token as when bound beyond loopback.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import msgspec
import pytest
import viser
import websockets.exceptions
import websockets.sync.client
import zstandard

from app.ui.preview import FACTOR_CHOICES

TOKEN = "tok-a1b2c3d4e5"
DEADLINE_S = 60.0
"""Most time any awaited state may take (the app renders while the test runs). 30 s was once
not enough in a whole-suite run beside the browser tests (a refusal line never seen in time;
the file alone passes in 8 s)."""

PROMPT_TYPES = {"ThemeConfigurationMessage", "GuiMarkdownMessage", "GuiTextMessage", "GuiButtonMessage"}
"""What a connection that has not passed the gate may receive: the theme and the prompt's three
widgets, plus updates of those widgets and the "wrong token" notification."""

LAYOUT_TYPES = {"GuiSetPanelPositionMessage", "ReplayDoneMessage"}
"""The panel's placement (docked right) and viser's end-of-replay marker, so the page shows the prompt."""

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, 0.0, 1.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}
"""A browser's first message: viser counts a connection as a client from its first camera report."""


class RawClient:
    """A websocket client that speaks viser's protocol and keeps every message it was sent."""

    def __init__(self, port: int) -> None:
        self.ws = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )
        self.messages: list[dict[str, Any]] = []
        self.closed_code: int | None = None
        self._zstd = zstandard.ZstdDecompressor()
        self.send(CAMERA)

    def send(self, message: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def _receive(self, timeout: float) -> None:
        try:
            frame = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return
        except websockets.exceptions.ConnectionClosed as exc:
            self.closed_code = exc.rcvd.code if exc.rcvd is not None else -1
            return
        size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
        inner = self._zstd.decompress(frame[16 : 16 + compressed], max_output_size=size)
        self.messages.extend(msgspec.msgpack.decode(inner)["messages"])

    def wait_for(self, predicate: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        """The first message (received so far or from now on) that satisfies ``predicate``."""
        deadline = time.monotonic() + DEADLINE_S
        seen = 0
        while True:
            for message in self.messages[seen:]:
                if predicate(message):
                    return message
            seen = len(self.messages)
            if self.closed_code is not None or time.monotonic() > deadline:
                texts = [
                    m.get("props", {}).get("_markdown") or m.get("updates", {}).get("_markdown") for m in self.messages
                ]
                last = [t[:120] for t in texts if t][-4:]
                raise AssertionError(f"never received {what} (closed: {self.closed_code}); last texts: {last}")
            self._receive(0.2)

    def wait_closed(self) -> int:
        deadline = time.monotonic() + DEADLINE_S
        while self.closed_code is None:
            assert time.monotonic() < deadline, "the server kept the connection open"
            self._receive(0.2)
        return self.closed_code

    def widget(self, label: str) -> dict[str, Any]:
        """The creation message of the GUI widget labelled ``label``, or of the button group with a
        button ``label`` (waits for it)."""

        def named(m: dict[str, Any]) -> bool:
            props = m.get("props", {})
            options = props.get("options") or ()
            return m["type"].startswith("Gui") and (props.get("label") == label or label in options)

        return self.wait_for(named, f"widget {label!r}")

    def set_value(self, label: str, value: object) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": self.widget(label)["uuid"], "updates": {"value": value}})

    def click(self, label: str) -> None:
        """A button's click, or a button group's (whose value is the button's label)."""
        group = self.widget(label)["type"] == "GuiButtonGroupMessage"
        self.set_value(label, label if group else True)

    def close(self) -> None:
        self.ws.close()


def leave(app: Any, client: RawClient) -> None:
    """Close ``client`` and wait until the server let go of it (control free for the next test)."""
    client.close()
    wait_until(lambda: app.control.holder is None, "control released")


def markdown_contains(text: str) -> Callable[[dict[str, Any]], bool]:
    def matches(m: dict[str, Any]) -> bool:
        body = m.get("props", {}).get("_markdown") or m.get("updates", {}).get("_markdown") or ""
        return text in body

    return matches


def wait_until(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def app() -> Iterator[Any]:
    from app.session import Session
    from app.station import Scenario
    from app.ui.server import AppServer
    from robot.track import PAPER_CASES

    scenario = Scenario(name="case-c", station=0, seed=7, deviation=PAPER_CASES["case-c"])
    session = Session(scenario, calibration_path=None, spacemouse=False)
    server = AppServer(session, host="127.0.0.1", port=0, token=TOKEN)
    yield server
    server.stop()


def admitted(app: Any) -> RawClient:
    client = RawClient(app.port)
    client.set_value("Token", TOKEN)
    client.click("Enter")
    # The control line is written last in the panel's build: every callback is registered by then.
    client.wait_for(markdown_contains("**Control:"), "the whole panel")
    return client


def broadcast_cursors(app: Any) -> set[int]:
    """Client ids whose shared-scene stream has started (viser registers a cursor when it does)."""
    return set(app.server._websock_server._broadcast_buffer.generator_cursors)


def test_no_scene_or_panel_before_the_token(app: Any, capfd: pytest.CaptureFixture[str]) -> None:
    client = RawClient(app.port)
    try:
        client.widget("Enter")
        client.set_value("Token", "a-guess")
        client.click("Enter")
        client.wait_for(lambda m: m["type"] == "NotificationShowMessage", "the wrong-token notification")
        pending = [p for p in app.panels() if not p.admitted]
        assert len(pending) == 1
        # A new broadcast message while it waits must not reach it either.
        app.server.scene.add_frame("/admission-probe", show_axes=False)
        before = list(client.messages)
        types = {m["type"] for m in before}
        assert types <= PROMPT_TYPES | LAYOUT_TYPES | {"GuiUpdateMessage", "NotificationShowMessage"}, types
        placement = [m for m in before if m["type"] == "GuiSetPanelPositionMessage"]
        assert all(set(m) <= {"type", "uuid", "position", "counter", "run_id"} for m in placement), placement
        prompt = {m["uuid"] for m in before if m["type"] in PROMPT_TYPES - {"ThemeConfigurationMessage"}}
        assert len(prompt) == 3
        assert all(m["uuid"] in prompt for m in before if m["type"] == "GuiUpdateMessage")
        assert pending[0]._id not in broadcast_cursors(app)

        client.set_value("Token", TOKEN)
        client.click("Enter")
        client.widget("Take control")  # the panel, then the shared scene's replay, probe included
        client.wait_for(lambda m: m.get("name") == "/admission-probe", "the scene after admission")
        scene = {m["type"] for m in client.messages[len(before) :]}
        assert "FrameMessage" in scene, scene
    finally:
        client.close()
    assert "Traceback" not in capfd.readouterr().err


def test_share_button_off_and_share_request_refused(app: Any) -> None:
    client = admitted(app)
    try:
        themes = [m for m in client.messages if m["type"] == "ThemeConfigurationMessage"]
        assert themes and all(m["show_share_button"] is False for m in themes)
        refused = app.admission.refused_share_requests
        client.send({"type": "ShareUrlRequest"})
        wait_until(lambda: app.admission.refused_share_requests > refused, "the share request refused")
        assert app.server._share_tunnel is None
        assert app.server.request_share_url() is None
        assert not any(m["type"] == "ShareUrlUpdated" and m.get("share_url") for m in client.messages)
    finally:
        client.close()


def test_crafted_values_never_break_a_later_client(app: Any, capfd: pytest.CaptureFixture[str]) -> None:
    client = admitted(app)
    try:
        client.click("Take control")
        client.wait_for(markdown_contains("you hold it"), "control")
        for label, value, refusal in (
            ("Error magnification", "×bogus", "Error magnification refused"),
            ("Error magnification", "×nan", "Error magnification refused"),
            ("Jog step", "bogus", None),
            ("Deviation", "earthquake", None),
            ("Datum", "tertiary (2)", "Datum refused"),
            ("Tool presetter", "no", None),  # viser casts it (bool("no")): ticked, and nothing breaks
            ("Test spots", "no", None),
        ):
            client.set_value(label, value)
            if refusal:
                client.wait_for(markdown_contains(refusal), refusal)
        client.set_value("Move to station", "Sx")  # the station row is a button group: its value is the button
        client.wait_for(markdown_contains("Station refused"), "the station refusal")
        client.set_value("Jog in B", "+X")
        client.wait_for(markdown_contains("Jog step refused"), "the jog step refusal")
        client.set_value("Jog step", "5 mm / 2°")
        client.set_value("Jog in B", "+bogus")
        client.wait_for(markdown_contains("Jog button refused"), "the jog button refusal")
        client.click("Apply deviation")
        client.wait_for(markdown_contains("Deviation refused"), "the deviation refusal")
        # A property the page never sends, and a value viser cannot cast: dropped with one line.
        client.send({"type": "GuiUpdateMessage", "uuid": client.widget("Seed")["uuid"], "updates": {"nope": 1}})
        client.set_value("Seed", float("nan"))
        assert app.preview_options()[0] in FACTOR_CHOICES

        later = admitted(app)  # built from the server's state: must get a whole panel
        later.widget("Error magnification")
        later.close()
    finally:
        leave(app, client)
    assert "Traceback" not in capfd.readouterr().err


def test_apply_deviation_works(app: Any) -> None:
    client = admitted(app)
    try:
        client.click("Take control")
        client.wait_for(markdown_contains("you hold it"), "control")
        client.set_value("Deviation", "none")
        client.click("Apply deviation")
        client.wait_for(markdown_contains("Deviation at S0: none"), "the deviation applied")
        client.set_value("Deviation", "typed values")
        client.set_value("Translation mm", [1.0, 2.0, 3.0])
        client.click("Apply deviation")
        client.wait_for(markdown_contains("Deviation at S0: typed"), "the typed deviation applied")
        assert app.session.status().station == 0
    finally:
        leave(app, client)


def test_undecodable_message_closes_only_that_connection(app: Any, capfd: pytest.CaptureFixture[str]) -> None:
    bad = RawClient(app.port)
    bad.widget("Enter")
    bad.ws.send(b"\xc1\xff not msgpack")
    assert bad.wait_closed() == 1003
    other = RawClient(app.port)
    other.widget("Enter")
    other.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "undecodable" in err
