"""The real app in Debian's Chromium through Playwright (never `playwright install`).

The server runs in-process on a free port; the browser drives it only through the page: buttons,
tabs, checkboxes and the text the panels show. Server-side state is read only to confirm what the
page claims (the robot did or did not move, the compensated path node exists).

Skipped only when Chromium is missing and ``CI`` is unset; in CI (`.ci/run` sets ``CI=1``) a
missing Chromium fails them.
"""

from __future__ import annotations

import os
import re
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.ui.browser import chromium_context, chromium_path
from vision.marker import marker_svg

pytestmark = pytest.mark.browser

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
TIMEOUT_MS = int(os.environ.get("TRIMULE_BROWSER_TIMEOUT_MS", "30000"))
"""Per wait for a page or server state (30 s: at load 10 on 2 cores a click's effect took 10+ s);
raise it (env) on a machine slower still. Waits only fail on a state that never came."""
PAGE_LOAD_TIMEOUT_MS = 4 * TIMEOUT_MS
"""A page's first load (the 4 MB viser bundle parsed, the scene's meshes and textures uploaded): at
load 10 it took more than 20 s, once per page."""
MIN_SAMPLES = 3
"""A wait gives up only after this many looks at the state: at load 10 one canvas screenshot took
longer than the whole timeout, and a wait failed on its first look."""
VIEWPORT = (1100, 760)
"""Small enough that software WebGL keeps the page responsive, big enough for the panel."""


@pytest.fixture(scope="module")
def playwright_instance():
    if chromium_path() is None:
        if os.environ.get("CI"):
            pytest.fail("CI is set but chromium is missing: apt-get install chromium (never `playwright install`)")
        pytest.skip("chromium not installed (apt-get install chromium)")
    from playwright.sync_api import expect, sync_playwright

    expect.set_options(timeout=TIMEOUT_MS)  # as every other wait: 5 s is short on a loaded machine
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def cal_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_session_workflow import calibration_file

    return calibration_file(tmp_path_factory)


def start_app(calibration: Path | None, station: int = 1, token: str | None = None):
    """The app on a free loopback port: `Session` at ``station`` (datum out of view), case c."""
    from fast_robot import FAST_TELEOP

    from app.session import Session
    from app.station import Scenario
    from app.ui.server import AppServer
    from robot.track import PAPER_CASES

    sc = Scenario(name="case-c", station=station, seed=7, deviation=PAPER_CASES["case-c"])
    session = Session(sc, calibration_path=calibration, spacemouse=False, teleop_config=FAST_TELEOP)
    return AppServer(session, host="127.0.0.1", port=0, token=token)


@pytest.fixture(scope="module")
def app_with_calibration(cal_path: Path) -> Iterator[object]:
    """One app for the operator walk and the hand-over test (the walk leaves control free: its page
    closes, and a client that leaves releases control and the deadman)."""
    app = start_app(cal_path)
    yield app
    app.stop()


@pytest.fixture(scope="module")
def browser(playwright_instance) -> Iterator[object]:
    """One Chromium for the module (a launch costs seconds); each test opens its own pages."""
    with chromium_context(playwright_instance, width=VIEWPORT[0], height=VIEWPORT[1]) as context:
        yield context


@pytest.fixture
def context(browser) -> Iterator[object]:
    """The module's Chromium, with every page a test opened closed after it."""
    before = set(browser.pages)
    yield browser
    for page in browser.pages:
        if page not in before:
            page.close()


def wait_visible(loc, timeout: float = TIMEOUT_MS / 1000) -> None:
    """Wait until ``loc`` (its first match) is visible, asking the page one query at a time.

    Not ``loc.wait_for()``: on a loaded machine (load 10+ on 2 cores) its in-page polling timed out
    after 60 s on a button that a single ``is_visible`` query then found at once."""
    deadline = time.monotonic() + timeout
    looks = 0
    while not loc.first.is_visible():
        looks += 1
        if time.monotonic() > deadline and looks >= MIN_SAMPLES:
            raise AssertionError(f"timed out waiting for {loc} to be visible")
        time.sleep(0.1)  # a poll interval, not a wait for something to have happened


def open_page(context, app):
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(app.url, timeout=PAGE_LOAD_TIMEOUT_MS)
    wait_visible(page.get_by_role("button", name="Take control"), PAGE_LOAD_TIMEOUT_MS / 1000)
    return page


def tab(page, name: str) -> None:
    page.get_by_role("tab", name=name).click()


def wait_text(page, pattern: str) -> str:
    """Wait until some element's text matches ``pattern`` (regex); returns that text."""
    loc = page.get_by_text(re.compile(pattern)).first
    wait_visible(loc)
    return loc.inner_text()


def paragraph(page, pattern: str) -> str:
    """Text of the first markdown paragraph matching ``pattern`` (bold parts included)."""
    loc = page.locator("p").filter(has_text=re.compile(pattern)).first
    wait_visible(loc)
    return loc.inner_text()


def guidance(page) -> str:
    return paragraph(page, r"^Marker (not )?in view")


def wait_until(predicate, what: str, timeout: float = TIMEOUT_MS / 1000, detail=lambda: ""):
    """Wait for a server-side state: poll ``predicate()`` until truthy (returned); fail naming ``what``."""
    deadline = time.monotonic() + timeout
    looks = 0
    while not (value := predicate()):
        looks += 1
        if time.monotonic() > deadline and looks >= MIN_SAMPLES:
            raise AssertionError(f"timed out waiting for {what} {detail()}")
        time.sleep(0.02)  # a poll interval, not a wait for something to have happened
    return value


def wait_state(app, predicate, what: str, timeout: float = TIMEOUT_MS / 1000, detail=lambda: ""):
    """Wait for a teleop tick whose state satisfies ``predicate(state)`` (event-driven); returns it."""
    hit: list = []
    event = threading.Event()

    def check(state) -> None:
        if not event.is_set() and predicate(state):
            hit.append(state)
            event.set()

    unsubscribe = app.session.teleop.subscribe(check)
    try:
        check(app.session.teleop.state())
        if not event.wait(timeout):
            state = app.session.teleop.state()
            raise AssertionError(f"timed out waiting for {what}: tip {state.tool_tip_B}, {detail()}")
    finally:
        unsubscribe()
    return hit[0]


def message_line(app) -> str:
    return " | ".join(p._message_md.content for p in app.panels())


def jog(page, app, button: str, step_m: float) -> None:
    """Click a translation jog button and wait until the robot has made that step and stopped."""
    tip0 = np.array(app.session.teleop.state().tool_tip_B)
    goal = tip0.copy()
    goal["XYZ".index(button[1])] += step_m if button[0] == "+" else -step_m
    page.get_by_role("button", name=button, exact=True).click()
    wait_state(
        app,
        lambda s: s.target is None and np.linalg.norm(np.array(s.tool_tip_B) - goal) < 1e-6,
        f"the {button} {step_m * 1e3:.0f} mm jog to be made",
        timeout=TIMEOUT_MS / 1000 + step_m / app.session.teleop.state().tcp_speed_cap,
        detail=lambda: f"message line: {message_line(app)}",
    )


def shown_guidance(page, app) -> str:
    """The guidance for the robot's current (still) pose, once the page shows it."""
    from playwright.sync_api import expect

    want = app.session.live_view().guidance_md.replace("**", "").replace("*", "")
    loc = page.locator("p").filter(has_text=re.compile(r"^Marker (not )?in view")).first
    expect(loc).to_have_text(want)
    return want


JOG_STEP_LABELS = ((0.050, "50 mm / 10°"), (0.020, "20 mm / 5°"), (0.005, "5 mm / 2°"))


def jog_until_in_view(page, app) -> None:
    """Jog as the guidance line suggests, one click at a time, each waited for (the robot made the
    step, the page shows the guidance of the new pose), until the page says the marker is in view."""
    tab(page, "Move")
    chosen = None
    text = shown_guidance(page, app)
    suggested = sum(int(mm) for mm in re.findall(r"[+-][XY] (\d+) mm", text))
    for _ in range(suggested // 5 + 10):  # a guard against a loop that makes no progress, not a count to reach
        if text.startswith("Marker in view"):
            return
        moves = re.findall(r"([+-])([XY]) (\d+) mm", text)
        assert moves, f"not in view and no jog suggested: {text}"
        sign, axis, mm = moves[0]
        step_m, label = next((s, lab) for s, lab in JOG_STEP_LABELS if int(mm) >= s * 1e3 or s == 0.005)
        if label != chosen:
            page.get_by_role("combobox", name="Jog step").click()
            page.get_by_role("option", name=label).click()
            wait_until(lambda lab=label: any(p._jog_step.value == lab for p in app.panels()), "the jog step")
            chosen = label
        jog(page, app, f"{sign}{axis}", step_m)
        text = shown_guidance(page, app)
    raise AssertionError(f"marker never came into view: {text}")


def take_control_and_enable(page) -> None:
    page.get_by_role("button", name="Take control").click()
    wait_text(page, r"Control: you hold it")
    tab(page, "Move")
    page.get_by_role("checkbox", name="Enable motion (deadman)").check()


WALK_SHOTS = ARTIFACTS / "operator_walk"


def shot(page, name: str) -> None:
    """One screenshot of the operator walk (test-artifacts/operator_walk/NN_name.png)."""
    WALK_SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(WALK_SHOTS / f"{len(list(WALK_SHOTS.glob('*.png'))):02d}_{name}.png"))


def panel_of(app, page_index: int = 0):
    """The side panel of the ``page_index``-th connected browser (in connection order). Waits for it:
    the app registers a panel once it has built it, and the page shows the first widgets before
    that (a loaded machine once got here first)."""
    wait_until(lambda: len(app.panels()) > page_index, f"the panel of page {page_index} to be registered")
    return sorted(app.panels(), key=lambda p: p._id)[page_index]


def check_message(app, panel, pattern: str) -> str:
    """The message line shows the outcome of the step just done (``pattern``), never a stale one:
    no "… started" once the session is idle, no deadman or e-stop complaint that is no longer true."""
    text = wait_until(
        lambda: (lambda t: t if re.search(pattern, t) else "")(panel._message_md.content),
        f"the message line to match {pattern!r}",
        detail=lambda: f"(it says {panel._message_md.content!r})",
    )
    if app.session.status().busy is None:
        assert " started" not in text, text
    if app.session.deadman_held():
        assert "deadman" not in text.lower(), text
    if not app.session.estop_latched():
        assert "E-STOP latched" not in text, text
    return text


def check_marker_on_its_plate(page, app, camera) -> None:
    """Issue 20 item 2, as the browser draws it: viewed square-on from the robot's side, the datum's
    plate area shows the printed dots (dark) on white, where they used to be missing."""
    import cv2

    from vision.marker import DEFAULT_LAYOUT

    client, reported = camera
    T_W_T = app.session.datum_pose_W()
    w, h = DEFAULT_LAYOUT.plate_size
    centre = T_W_T[:3, 3]  # the marker is centred on its frame's origin
    client.camera.position = tuple(centre - 0.5 * T_W_T[:3, 2] + np.array([0.0, 0.0, 0.05]))
    client.camera.look_at = tuple(centre)
    wait_view_at(reported, centre, "the browser's view onto the datum marker")
    box = scene_canvas(page).bounding_box()
    corners = [T_W_T[:3, :3] @ np.array([x, y, 0.0]) + centre for x in (-w / 2, w / 2) for y in (-h / 2, h / 2)]
    px = np.array([project_to_page(client, box, c) for c in corners]) - np.array([box["x"], box["y"]])
    x0, y0 = np.clip(px.min(axis=0).astype(int) + 4, 0, None)
    x1, y1 = px.max(axis=0).astype(int) - 4

    def fractions() -> tuple[float, float]:
        png = scene_canvas(page).screenshot()
        grey = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)[y0:y1, x0:x1].astype(int)
        return float(np.mean(grey < 70)), float(np.mean(grey > 200))

    seen: list = []
    # Dots cover ~14 % of the plate, white most of the rest (measured 0.12 / 0.75 at this view).
    wait_until(
        lambda: seen.append(fractions()) or (seen[-1][0] > 0.04 and seen[-1][1] > 0.3),
        "the marker's dots on its plate in the 3D view",
        detail=lambda: f"(dark / white fractions {seen[-3:]}, box {x0},{y0}-{x1},{y1})",
    )


def check_late_tab(context, app) -> None:
    """A tab that joins late gets the last camera frame (not the 64x64 placeholder) and the guidance
    line at once, with the robot still (issue 20 item 7); at 1400x900 the workflow needs no scroll."""
    late = open_page(context, app)
    late.set_viewport_size({"width": 1400, "height": 900})
    size = app.session.camera.width, app.session.camera.height
    late.wait_for_function(
        "([w, h]) => [...document.querySelectorAll('img')].some(i => i.complete && i.naturalWidth === w"
        " && i.naturalHeight === h)",
        arg=list(size),
        timeout=TIMEOUT_MS,
        polling=200,
    )
    assert guidance(late).startswith("Marker")
    compensate = late.get_by_role("button", name="Compensate").bounding_box()
    assert compensate is not None and compensate["y"] + compensate["height"] <= 900, compensate
    shot(late, "late_tab")
    late.close()


def test_jog_capture_estimate_compensate(context, app_with_calibration) -> None:
    """The operator walk (issue 20): take control, guide the camera by the guidance line, auto-align,
    capture, estimate, compensate, read the preview, a late tab; a screenshot per step, and at each step what
    the user must see: the marker on its plate, the message of the step just done (never a stale
    one), the three paths with their own pixels, arrows at the holes, a live image in a late tab."""
    app = app_with_calibration
    shutil.rmtree(WALK_SHOTS, ignore_errors=True)
    page = open_page(context, app)
    camera = browser_camera(app)
    panel = panel_of(app)
    shot(page, "start")
    check_marker_on_its_plate(page, app, camera)
    shot(page, "marker_on_plate")
    tab(page, "Workflow")
    page.get_by_role("button", name="Back to the robot").click()
    take_control_and_enable(page)
    wait_until(app.session.deadman_held, "the deadman to reach the server")
    assert "deadman" not in panel._message_md.content.lower()
    assert guidance(page).startswith("Marker not in view")  # station 1: the datum starts outside
    jog_until_in_view(page, app)
    shot(page, "marker_in_view")
    assert "[x] Guide the camera" in panel._steps_md.content  # ticked as the camera sees it
    tab(page, "Workflow")
    # As the guidance line says: Auto-align to the measuring pose (0.3 m, 30 deg), then capture. Its
    # status line goes from "started" to the outcome (a capture where the jogs stopped, the marker
    # at the image's edge at home's 12 deg tilt, left the worst hole at 0.069 mm).
    page.get_by_role("button", name="Auto-align").click()
    check_message(app, panel, r"^Auto-align done after \d+ move")
    shot(page, "aligned")
    page.get_by_role("button", name="Capture marker").click()
    wait_text(page, r"^Captured: 20/20 circles")
    check_message(app, panel, r"^Captured: 20/20 circles")
    shot(page, "captured")
    page.get_by_role("button", name="Estimate pose").click()
    wait_text(page, r"Datum T in B")
    check_message(app, panel, r"^Pose of datum 0 \(primary\) estimated")
    shot(page, "estimated")
    page.get_by_role("button", name="Compensate").click()
    wait_text(page, r"^M computed: M from 1 datum \(0 primary\), 20 points")
    check_message(app, panel, r"^M computed")
    shot(page, "compensated")
    check_preview_is_visible(page, app, camera)
    shot(page, "preview")
    check_late_tab(context, app)
    # The secondary datum: guidance turns to it; the primary's estimate and M stay.
    page.get_by_role("combobox", name="Datum").click()
    page.get_by_role("option", name="secondary (1)").click()
    wait_text(page, r"^Working on datum 1 \(secondary\), not estimated yet")
    paragraph(page, r"^Marker (not )?in view.*datum 1 \(secondary\)")
    assert app.session.status().datum == 1 and app.session.status().estimated_datums == (0,)
    tab(page, "Results")
    worst = paragraph(page, r"Worst after compensation")
    value = float(re.search(r"([0-9.]+) mm", worst).group(1))
    assert value < 0.025, worst  # measured 0.0080 mm at the measuring pose (0.0073 mm in the session test)
    table = page.locator("table").filter(has_text="before x / y / z").first
    rows = table.locator("tbody tr").all_inner_texts()
    assert len(rows) == 5  # four holes and the orientation
    for row in rows[:4]:
        after = [float(v) for v in row.split("\t")[2].split("/")]
        assert max(after) < 0.025, row
    assert {"theoretical", "uncompensated", "compensated"} <= set(app.scene.path_names())
    with page.expect_download() as download:
        page.get_by_role("button", name="Download CSV").click()
    csv_text = Path(download.value.path()).read_text()
    assert csv_text.startswith("hole,before_x_mm") and len(csv_text.splitlines()) == 6
    with page.expect_download() as download:
        page.get_by_role("button", name="Printable marker (SVG)").click()
    assert Path(download.value.path()).read_text() == marker_svg()
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "ui_workflow.png"))


def scene_canvas(page):
    """The 3D view's canvas (the largest canvas on the page)."""
    canvases = page.locator("canvas").all()
    return max(canvases, key=lambda c: (lambda b: b["width"] * b["height"] if b else 0)(c.bounding_box()))


def colour_pixels(page, rgb: tuple[int, int, int], tol: int = 40) -> int:
    """Pixels of the 3D view within ``tol`` (per channel) of ``rgb``, in a fresh browser screenshot."""
    import cv2

    png = scene_canvas(page).screenshot()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(int)
    return int(np.sum(np.all(np.abs(img - np.array(rgb)) <= tol, axis=2)))


def wait_pixels(page, kind: str, condition, what: str) -> int:
    """Wait until the count of ``kind``'s colour in the 3D view satisfies ``condition``; returns it."""
    from app.ui.preview import PATH_COLOURS

    seen: list[int] = []
    wait_until(
        lambda: condition(seen.append(colour_pixels(page, PATH_COLOURS[kind])) or seen[-1]),
        what,
        detail=lambda: f"(pixel counts {seen[-5:]})",
    )
    return seen[-1]


def browser_camera(app):
    """Look-at points the browser reports for its 3D camera (viser camera messages), as they come."""
    client = next(iter(app.server.get_clients().values()))
    reported: list[np.ndarray] = []
    client.camera.on_update(lambda cam: reported.append(np.array(cam.look_at, dtype=float)))
    return client, reported


def wait_view_at(reported: list, look_at: np.ndarray, what: str) -> None:
    wait_until(
        lambda: reported and np.linalg.norm(reported[-1] - look_at) < 0.01,
        what,
        detail=lambda: f"(browser look-at {reported[-1] if reported else None}, wanted {look_at})",
    )


def legend_factors(page) -> dict[str, float]:
    """The factors the legend names: {"uncompensated": 5.0, "compensated": 1000.0}, or {"all": f}."""
    text = wait_text(page, r"drawn magnified ")
    named = dict(re.findall(r"(uncompensated|compensated) ×([0-9.]+)", text))
    if named:
        return {k: float(v) for k, v in named.items()}
    return {"all": float(re.search(r"magnified ×([0-9.]+)", text).group(1))}


def check_preview_is_visible(page, app, camera) -> None:
    """After Compensate: the browser's view flew to the workpiece; at the default magnification the
    three paths each have their own pixels and the error arrows carry their size in mm; the legend
    names the table's colours; each toggle hides its path; the magnification can be set; "Back to
    the robot" and Preview fly the view."""

    from app.ui.preview import PATH_COLOURS

    client, reported = camera
    _, look_at = app.preview_view
    robot_x = float(app.session.robot_drawing().T_W_B[0, 3])
    assert np.linalg.norm(look_at - np.array([robot_x, 1.0, 1.2])) > 0.2  # elsewhere than the robot view
    wait_view_at(reported, look_at, "the browser's view to fly to the workpiece")
    tab(page, "Results")
    # Default "auto": a factor per executed path, so the compensated residuals (µm) are drawn apart
    # from the theoretical path while the uncompensated errors (mm) are shown too (issue 20 item 1).
    factors = legend_factors(page)
    assert factors["compensated"] > factors["uncompensated"], factors
    for row in ("theoretical: green", "uncompensated: magenta", "compensated: blue"):
        wait_text(page, f"^{row}")  # the legend names the colours, each row its own element
    assert "magenta = uncompensated" in paragraph(page, r"Errors per hole")  # the table names the same colour
    drawn = {
        kind: wait_pixels(page, kind, lambda n: n > 40, f"the {kind} path in the 3D view")
        for kind in ("theoretical", "uncompensated", "compensated")
    }
    # An arrow per hole and executed path, labelled with its true size in mm (viser draws labels in
    # the WebGL canvas, not the DOM: the label nodes are read here, the screenshot shows them).
    errors = app.session.preview_paths()[1]
    for kind in ("uncompensated", "compensated"):
        for i, (hole, true) in enumerate(zip(errors[kind], errors["theoretical"], strict=True)):
            mm = np.linalg.norm(np.asarray(hole) - np.asarray(true)) * 1e3
            text = f"{mm:.2f} mm" if mm >= 0.1 else f"{mm:.3f} mm"
            label = app.scene._paths[f"{kind}_error_label_{i}"]
            assert label.text == text and label.visible, (kind, i, label.text)
    # The uncompensated arrows' heads are at the drawn holes: their colour is there in the 3D view
    # (at 3 holes of 4 at least: from the robot's side the head or a label can hide one). Not the
    # compensated ones: their residuals lie mostly along the view here, so their heads fall within a
    # few pixels of the green path (measured 35, 0, 0, 0 px of blue near the tips); their mm labels
    # are checked above.
    import cv2

    box = scene_canvas(page).bounding_box()
    png = scene_canvas(page).screenshot()
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "ui_preview_arrows.png").write_bytes(png)
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    for kind in ("uncompensated",):
        found = []
        for tip in np.asarray(app.scene._paths[f"{kind}_holes"].points, dtype=float):
            x, y = (project_to_page(client, box, tip) - np.array([box["x"], box["y"]])).astype(int)
            window = img[max(0, y - 20) : y + 20, max(0, x - 20) : x + 20].astype(int)
            found.append(int(np.all(np.abs(window - np.array(PATH_COLOURS[kind])) <= 40, axis=2).sum()))
        assert sum(n >= 4 for n in found) >= 3, f"{kind} arrow heads: colour pixels near each tip {found}"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "ui_preview_default.png"))
    page.get_by_role("checkbox", name="Show uncompensated path").uncheck()
    wait_pixels(page, "uncompensated", lambda n: n < drawn["uncompensated"] / 5, "the uncompensated path to hide")
    page.get_by_role("checkbox", name="Show compensated path").uncheck()
    wait_pixels(page, "compensated", lambda n: n < drawn["compensated"] / 5, "the compensated path to hide")
    page.get_by_role("checkbox", name="Show theoretical path").uncheck()
    wait_pixels(page, "theoretical", lambda n: n < drawn["theoretical"] / 5, "the theoretical path to hide")
    assert app.scene.visible_paths() == ()
    for kind in ("theoretical", "uncompensated", "compensated"):
        page.get_by_role("checkbox", name=f"Show {kind} path").check()
    page.get_by_role("combobox", name="Error magnification").click()
    page.get_by_role("option", name="×1000").click()
    wait_until(lambda: legend_factors(page) == {"all": 1000.0}, "the ×1000 magnification in the legend")
    assert {"theoretical", "uncompensated", "compensated"} == set(app.scene.visible_paths())
    # "Back to the robot" flies this browser's view to the robot; Preview flies it back.
    tab(page, "Workflow")
    page.get_by_role("button", name="Back to the robot").click()
    wait_view_at(reported, np.array([robot_x, 1.0, 1.2]), "the browser's view back at the robot")
    page.get_by_role("button", name="Preview").click()
    wait_view_at(reported, app.preview_view[1], "Preview to fly the view to the workpiece")
    page.screenshot(path=str(ARTIFACTS / "ui_preview.png"))


def test_only_the_control_holder_moves_the_robot(context, app_with_calibration) -> None:
    app = app_with_calibration
    # The module's app: an earlier test's page has closed; the server has seen it leave, and then
    # (viser drops the client before it runs the app's disconnect callback, so a moment later on a
    # loaded machine) released its control and the enable.
    wait_until(
        lambda: not app.server.get_clients() and app.control.holder is None and not app.session.deadman_held(),
        "the earlier tests' clients to leave and their control to be released",
    )
    a = open_page(context, app)
    b = open_page(context, app)
    take_control_and_enable(a)
    wait_text(b, r"Control: client \d+ holds it")
    tip0 = app.session.teleop.state().tool_tip_B
    # The watcher's inputs are ignored: jog, deadman, take control.
    tab(b, "Move")
    b.get_by_role("button", name="+X", exact=True).click()
    wait_text(b, r"Input ignored: you do not hold control")
    b.get_by_role("button", name="Take control").click()
    wait_text(b, r"holds control; it must release it first")
    # Each refusal is shown after its callback returned: no jog reached the teleop loop.
    state = app.session.teleop.state()
    assert state.tool_tip_B == tip0 and state.target is None
    # The holder's jog moves the robot by the step (5 mm by default).
    jog(a, app, "+X", 0.005)
    tip1 = app.session.teleop.state().tool_tip_B
    # Hand-over is shown to both; the new holder starts with the deadman released.
    a.get_by_role("button", name="Release control").click()
    wait_text(a, r"Control: free")
    b.get_by_role("button", name="Take control").click()
    wait_text(b, r"Control: you hold it")
    wait_text(a, r"Control: client \d+ holds it")
    a.get_by_role("button", name="-X", exact=True).click()
    wait_text(a, r"Input ignored")
    state = app.session.teleop.state()
    assert state.tool_tip_B == tip1 and state.target is None


def test_failing_steps_show_the_message_and_the_next_step_works(context, cal_path, tmp_path) -> None:
    later_cal = tmp_path / "calibration.json"  # not there yet: the app starts uncalibrated
    app = start_app(later_cal)
    try:
        page = open_page(context, app)
        take_control_and_enable(page)
        # Marker not in view: Capture is refused, nothing captured.
        tab(page, "Workflow")
        page.get_by_role("button", name="Capture marker").click()
        wait_text(page, r"Capture marker: the marker is not in view")
        assert not app.session.status().steps["capture"]
        # Calibration missing: Calibrate robot here says so, with the Tool presetter and Test spots boxes' values
        # reaching the session (the holder ticked it); Auto-align too; loading the file then works.
        asked: list[dict] = []
        calibrate_robot = app.session.calibrate_robot
        app.session.calibrate_robot = lambda **kw: asked.append(kw) or calibrate_robot(**kw)
        page.get_by_role("checkbox", name="Tool presetter").check()
        page.get_by_role("checkbox", name="Test spots").check()
        page.get_by_role("button", name="Calibrate robot here").click()
        wait_text(page, r"^Calibrate robot here needs the hand-eye calibration X")
        assert asked == [{"tool_presetter": True, "test_spots": True}]
        page.get_by_role("button", name="Auto-align").click()
        wait_text(page, r"needs the hand-eye calibration")
        shutil.copy(cal_path, later_cal)
        page.get_by_role("button", name="Load calibration").click()
        wait_text(page, r"^Calibration loaded from")
        # No estimate yet: Add views says what it needs (its robot program: tests/test_session_workflow.py).
        page.get_by_role("button", name="Add views").click()
        wait_text(page, r"Add views needs the chosen datum's estimate: click Estimate pose first")
        # E-stop latched: jogging is refused until reset; then it moves.
        tab(page, "Move")
        page.get_by_role("button", name="E-STOP", exact=True).click()
        wait_text(page, r"E-STOP latched")
        tip0 = app.session.teleop.state().tool_tip_B
        page.get_by_role("button", name="-X", exact=True).click()
        wait_text(page, r"The e-stop is latched: click Reset e-stop first")
        assert app.session.teleop.state().tool_tip_B == tip0
        page.get_by_role("button", name="Reset e-stop").click()
        wait_text(page, r"^E-stop reset")
        from playwright.sync_api import expect

        deadman = page.get_by_role("checkbox", name="Enable motion (deadman)")
        expect(deadman).not_to_be_checked()  # the reset released the enable (the panel mirrors it)
        deadman.check()
        jog_until_in_view(page, app)
        assert app.session.teleop.state().tool_tip_B != tip0
        tab(page, "Workflow")
        page.get_by_role("button", name="Capture marker").click()
        wait_text(page, r"^Captured: 20/20 circles")
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "ui_failing_steps.png"))
    finally:
        app.stop()


def test_token_gate_admits_only_with_the_token(context) -> None:
    app = start_app(None, station=0, token="s3cret-token")  # as when bound beyond loopback
    try:
        page = context.new_page()
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(app.url)
        wait_text(page, r"Access token required")
        page.locator("input.mantine-TextInput-input").last.fill("guess")
        page.get_by_role("button", name="Enter").click()
        wait_text(page, r"Wrong token")
        assert page.get_by_role("button", name="Take control").count() == 0
        page.locator("input.mantine-TextInput-input").last.fill("s3cret-token")
        page.get_by_role("button", name="Enter").click()
        wait_visible(page.get_by_role("button", name="Take control"))
    finally:
        app.stop()


def project_to_page(client, box: dict, p_W: np.ndarray) -> np.ndarray:
    """Page pixel (x, y) of a world point in the browser's 3D view (the camera it reported).

    viser's camera frame is OpenCV's (x right, y down, z along the view); ``fov`` is vertical."""
    from scipy.spatial.transform import Rotation

    cam = client.camera
    w, x, y, z = cam.wxyz
    R_W_cam = Rotation.from_quat([x, y, z, w]).as_matrix()
    p = R_W_cam.T @ (np.asarray(p_W) - cam.position)
    f = 0.5 * box["height"] / np.tan(0.5 * cam.fov)
    return np.array([box["x"] + 0.5 * box["width"] + f * p[0] / p[2], box["y"] + 0.5 * box["height"] + f * p[1] / p[2]])


def test_gizmo_drag_moves_the_robot_within_the_speed_caps(context) -> None:
    """A real mouse drag on the gizmo's arrow in Chromium: the gizmo moves, the robot follows to it,
    and no tick exceeds the teleop loop's tool-tip speed or turn-rate cap. Issue 20 item 8: the
    gizmo is the holder's only, one drag moves at most `MAX_DRAG_M`, and it follows the tool."""
    from app.ui.gizmo import MAX_DRAG_M, SCALE_M

    app = start_app(None, station=0)
    states: list = []
    try:
        page = open_page(context, app)
        take_control_and_enable(page)
        wait_until(app.session.deadman_held, "the deadman to reach the server")
        page.get_by_role("checkbox", name="Show gizmo").check()
        wait_until(lambda: app.gizmo.visible, "the gizmo to show")
        holder = next(iter(app.server.get_clients()))
        assert app.gizmo.client_id == holder  # in the holder's own scene, not the shared one
        assert app.server.scene.get_handle_by_name("/tool_gizmo") is None
        client, reported = browser_camera(app)
        d = app.session.robot_drawing()
        T_W_E = d.T_W_B @ d.T_B_E
        p0, x_W = T_W_E[:3, 3].copy(), T_W_E[:3, 0]
        # Look at the gizmo from close by, across its x arrow (so the arrow is seen side-on).
        across = np.cross(x_W, [0.0, 0.0, 1.0])
        across = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-6 else np.array([0.0, -1.0, 0.0])
        eye = p0 + 0.8 * across + np.array([0.0, 0.0, 0.25])

        def look() -> None:
            client.camera.position = tuple(eye + np.array([0.0, 0.0, 1e-4 * len(reported)]))
            client.camera.look_at = tuple(p0)
            wait_view_at(reported, p0, "the browser's view onto the gizmo")

        unsubscribe = app.session.teleop.subscribe(states.append)
        box = scene_canvas(page).bounding_box()
        scale = SCALE_M
        moved = False
        for t in (0.6, 0.8, 0.45, 0.95, 0.3):  # where along the arrow the pointer grabs it
            look()
            start = project_to_page(client, box, p0 + t * scale * x_W)
            along = project_to_page(client, box, p0 + (t + 0.1) * scale * x_W) - start
            end = start + 60.0 * along / np.linalg.norm(along)
            page.mouse.move(*start)
            page.mouse.down()
            for k in range(1, 13):
                page.mouse.move(*(start + (end - start) * k / 12))
            page.mouse.up()
            try:
                wait_until(lambda: np.linalg.norm(app.gizmo.position - p0) > 0.005, "the gizmo to move", 3.0)
            except AssertionError:
                continue  # the pointer missed the arrow (it orbited the view): aim again
            moved = True
            break
        assert moved, "no drag moved the gizmo"
        goal = np.array(app.gizmo.position)
        # 60 px of drag from 0.8 m: the target stays within one drag's reach.
        assert np.linalg.norm(goal - p0) <= MAX_DRAG_M + 1e-6
        # The drag moves the gizmo along its x arrow; the robot follows to the released pose.
        assert np.linalg.norm(np.cross(goal - p0, x_W)) < 1e-3 * np.linalg.norm(goal - p0) + 1e-6
        T_B_W = np.linalg.inv(d.T_W_B)
        goal_B = (T_B_W @ np.append(goal, 1.0))[:3]
        cap = app.session.teleop.state().tcp_speed_cap
        wait_state(
            app,
            lambda s: s.target is None and np.linalg.norm(np.array(s.tool_tip_B) - goal_B) < 1e-5,
            "the robot to reach the gizmo",
            timeout=TIMEOUT_MS / 1000 + np.linalg.norm(goal - p0) / cap,
            detail=lambda: f"message line: {message_line(app)}",
        )
        unsubscribe()
        # The gizmo follows the tool after a jog (it used to stay where it was).
        tab(page, "Move")
        jog(page, app, "+X", 0.005)
        d = app.session.robot_drawing()
        tool = (d.T_W_B @ d.T_B_E)[:3, 3]
        wait_until(lambda: np.linalg.norm(app.gizmo.position - tool) < 1e-6, "the gizmo to follow the jog")
    finally:
        app.stop()
    cfg = app.session.teleop.config
    moving = [s for s in states if s.moving]
    assert moving, "the robot never moved"
    assert max(s.tcp_speed for s in moving) <= cfg.max_tcp_speed * (1 + 1e-9)
    assert max(s.angular_speed for s in moving) <= cfg.max_angular_speed * (1 + 1e-9)
    # Capped, the move took at least distance / cap on the loop's clock.
    travelled = float(np.linalg.norm(np.array(moving[-1].tool_tip_B) - np.array(states[0].tool_tip_B)))
    assert moving[-1].t - states[0].t >= travelled / cfg.max_tcp_speed * (1 - 1e-6)
