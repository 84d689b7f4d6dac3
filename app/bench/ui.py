"""`trimule bench`'s UI figure: the camera panel's frame rate with a headless Chromium connected.

The app runs in-process on a free port with its default scene; Debian's Chromium (Playwright,
`app.ui.browser`) opens the page. Two rates over the same window, side by side:

* ``ui_image_hz``: distinct camera frames the BROWSER received, counted in the page by a
  MutationObserver on the panel's ``<img src>`` (what the operator sees);
* ``ui_image_push_hz``: frames the server pushed (render + detect + overlay + JPEG), its ceiling.

A still robot renders identical frames, which viser does not resend; so during the window the
robot sweeps slowly back and forth (a hold-to-jog velocity, as from a SpaceMouse) and every frame
is new.

``ui_image_hz_moving`` is the operator's case (issue 20 item 9): the robot jogs at the full speed
cap, in the window the operator used (1400x900, the 3D scene redrawn as it moves). Beside each rate,
a profile of where the time goes, per camera frame on the server and per second in the browser:

* ``ui_server_render_ms``: the station's render of the frame of a new `LiveView` (MuJoCo, through
  its render thread); calls that return the cached view of a still robot are not counted (the old
  ``ui_server_live_ms`` counted them, and its median was one of those near-zero hits);
* ``ui_server_detect_ms``: the rest of that new `LiveView`: detection, overlay and guidance;
* ``ui_server_push_ms``: viser's JPEG encoding and hand-over to the websocket, per panel;
* ``ui_image_kb``: the bytes sent per frame (the transport's load; loopback, so its time is the
  websocket's share of the browser process, in ``ui_cpu_browser``);
* ``ui_browser_decode_ms``: the page decoding the last frame's JPEG (``createImageBitmap``, median
  of 5);
* ``ui_3d_frames_hz``: 3D frames the page drew per second (WebGL clears of the scene canvas);
* ``ui_main_thread_gap_p95_ms``: the p95 gap of a 10 ms timer in the page, i.e. how long its main
  thread is blocked at a time. With ``--disable-gpu`` Chromium composites in software and reads
  the WebGL canvas back every 3D frame (a Chrome trace: ``LayerTreeHost::DoUpdateLayers`` →
  ``GLES2::ReadPixels`` → ``WaitForGetOffset``, 270–360 ms at 1400x900), so the main thread waits
  out the whole SwiftShader frame, and the images that arrive meanwhile reach the DOM as one;
* ``ui_cpu_renderer``, ``ui_cpu_gpu``, ``ui_cpu_browser``, ``ui_cpu_server``: CPU seconds per second
  of Chromium's renderer (JavaScript, React, decoding, WebGL command encoding), its GPU process
  (SwiftShader: the 3D redraw's rasterisation and the page's compositing), its browser process and
  this Python process (render, detection, encoding, the websocket), from ``/proc`` (Linux only);
* ``ui_load_1min``: the 1-minute load average when the window ended (the machine is shared).
"""

from __future__ import annotations

import base64
import os
import time

_COUNT_JS = """() => {
  window.__frames = 0;
  window.__clears = 0;
  // The page's main thread: a 10 ms timer's gaps are the time it was blocked (long tasks).
  window.__gaps = [];
  let last = performance.now();
  setInterval(() => { const t = performance.now(); window.__gaps.push(t - last); last = t; }, 10);
  const canvases = [...document.querySelectorAll('canvas')];
  const scene = canvases.sort((a, b) => b.width * b.height - a.width * a.height)[0];
  const gl = scene && (scene.getContext('webgl2') || scene.getContext('webgl'));
  if (gl && !gl.__counted) {  // three.js clears once per frame it renders
    const clear = gl.clear.bind(gl);
    gl.clear = (mask) => { window.__clears += 1; return clear(mask); };
    gl.__counted = true;
  }
  const seen = new Set();
  new MutationObserver((records) => {
    for (const r of records) {
      const img = r.target;
      if (img.tagName === "IMG" && r.attributeName === "src" && !seen.has(img.src)) {
        seen.add(img.src);
        window.__frames += 1;
      }
    }
  }).observe(document.body, { attributes: true, attributeFilter: ["src"], subtree: true });
}"""

_DECODE_JS = """async (b64) => {
  // The last frame's JPEG as the server sent it, decoded by the page as the panel's <img> does.
  const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  const blob = new Blob([bytes], { type: "image/jpeg" });
  const times = [];
  for (let i = 0; i < 5; i++) {
    const t = performance.now();
    const bitmap = await createImageBitmap(blob);
    times.push(performance.now() - t);
    bitmap.close();
  }
  times.sort((a, b) => a - b);
  return times[Math.floor(times.length / 2)];
}"""


def _process_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) of this process and of each kind of Chromium child process
    ("renderer", "gpu-process", "browser", ...), from /proc; empty where /proc is missing."""
    if not os.path.isdir("/proc"):
        return {}
    tick = os.sysconf("SC_CLK_TCK")
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(entry)] = int(fields[1])
        cpu[int(entry)] = (int(fields[11]) + int(fields[12])) / tick
    me = os.getpid()
    out = {"server": cpu.get(me, 0.0)}

    def descends(pid: int) -> bool:
        for _ in range(32):
            pid = parent.get(pid, 0)
            if pid == me:
                return True
            if pid <= 1:
                return False
        return False

    for pid, seconds in cpu.items():
        if pid == me or not descends(pid):
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                args = f.read().split(b"\0")
        except OSError:
            continue
        # Chromium rewrites its children's argv into one space-joined string.
        words = b" ".join(args).decode(errors="replace").split()
        if not words or "chrom" not in words[0] or "crashpad" in words[0]:
            continue
        kind = next((w[7:] for w in words if w.startswith("--type=")), "browser")
        out[kind] = out.get(kind, 0.0) + seconds
    return out


def _measure(quick: bool, viewport: tuple[int, int], url_query: str, speed: float = 0.2) -> dict[str, float]:
    """Frames the page received and the server pushed per second while the robot sweeps along X_B
    at ``speed`` (fraction of the speed cap), with the profile figures (module docstring)."""
    from playwright.sync_api import sync_playwright

    from app.session import Session
    from app.ui.browser import chromium_context
    from app.ui.server import AppServer

    window = 4.0 if quick else 10.0
    app = AppServer(Session(calibration_path=None, spacemouse=False), host="127.0.0.1", port=0)
    live_s: list[float] = []
    render_s: list[float] = []
    push_s: list[float] = []
    live_view = app.session.live_view
    feed = app.session.feed
    read = feed.read
    last: dict[str, object] = {}  # the last LiveView returned

    render_in_view = [0.0]

    def timed_read():
        t = time.perf_counter()
        frame = read()
        render_in_view[0] += time.perf_counter() - t
        return frame

    def timed_live_view():
        render_in_view[0] = 0.0
        t = time.perf_counter()
        view = live_view()
        if view is not last.get("view"):  # a new view: render + detection; the cache hits cost nothing
            live_s.append(time.perf_counter() - t)
            render_s.append(render_in_view[0])
            last["view"] = view
        return view

    # The live loop's calls, timed (this instance only).
    feed.read = timed_read
    app.session.live_view = timed_live_view
    try:
        with sync_playwright() as p, chromium_context(p, width=viewport[0], height=viewport[1]) as context:
            page = context.new_page()
            page.goto(app.url + url_query)
            deadline = time.monotonic() + 120.0
            # One query at a time: on a loaded machine the page's own polling (wait_for) starves.
            while not page.get_by_role("button", name="Take control").first.is_visible():
                if time.monotonic() > deadline:
                    raise RuntimeError("bench ui: the page did not load within 120 s")
                time.sleep(0.1)
            time.sleep(2.0)  # first meshes and textures uploaded, the image panel at full size
            session = app.session
            session.set_deadman(True)
            for panel in app.panels():
                panel.push_seconds = push_s
            page.evaluate(_COUNT_JS)
            cpu0 = _process_cpu_s()
            pushed0, t0 = app.frames_pushed, time.perf_counter()
            live_s.clear()
            render_s.clear()
            while time.perf_counter() - t0 < window:
                phase = int((time.perf_counter() - t0) / 1.0) % 2  # 1 s each way
                session.teleop.set_jog(linear_B=(speed if phase == 0 else -speed, 0.0, 0.0))
                time.sleep(0.05)
            frames, clears, gaps = page.evaluate("() => [window.__frames, window.__clears, window.__gaps]")
            pushed1, t1 = app.frames_pushed, time.perf_counter()
            cpu1 = _process_cpu_s()
            load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
            session.teleop.set_jog()
            jpegs = [panel.last_jpeg_bytes for panel in app.panels() if panel.last_jpeg_bytes]
            image_bytes = [len(jpeg) for jpeg in jpegs]
            decode_ms = page.evaluate(_DECODE_JS, base64.b64encode(jpegs[-1]).decode()) if jpegs else None
    finally:
        app.stop()
    dt = t1 - t0
    detect_ms = [1e3 * (a - b) for a, b in zip(live_s, render_s, strict=True)]
    out = {
        "ui_image_hz": round(frames / dt, 2),
        "ui_image_push_hz": round((pushed1 - pushed0) / dt, 2),
        "ui_server_render_ms": round(1e3 * _median(render_s), 2),
        "ui_server_detect_ms": round(_median(detect_ms), 2),
        "ui_server_push_ms": round(1e3 * _median(push_s), 2),
        "ui_image_kb": round(_median(image_bytes) / 1e3, 1),
        "ui_browser_decode_ms": round(float(decode_ms), 2) if decode_ms is not None else float("nan"),
        "ui_3d_frames_hz": round(clears / dt, 2),
        "ui_main_thread_gap_p95_ms": round(sorted(gaps)[int(0.95 * (len(gaps) - 1))], 1) if gaps else float("nan"),
        "ui_load_1min": round(load, 2),
    }
    for kind, key in (("renderer", "ui_cpu_renderer"), ("gpu-process", "ui_cpu_gpu"), ("browser", "ui_cpu_browser")):
        if kind in cpu1:
            out[key] = round((cpu1[kind] - cpu0.get(kind, 0.0)) / dt, 3)
    if "server" in cpu1:
        out["ui_cpu_server"] = round((cpu1["server"] - cpu0["server"]) / dt, 3)
    return out


def _median(values: list[float]) -> float:
    return float(sorted(values)[len(values) // 2]) if values else float("nan")


def bench_ui(quick: bool) -> dict[str, float]:
    """Camera panel rate with one headless Chromium client (see the module docstring).

    Software WebGL (SwiftShader, no GPU) fills every pixel of the 3D view on the CPU, and viser
    renders a 3D frame per message batch while the robot moves, so the rate depends on the window
    size; it is measured at three sizes, side by side:

    Returns:
        ``ui_image_hz``: browser-side distinct frames per second in headless Chromium's default
        800x600 window; ``ui_image_push_hz``: server-side frames in the same window;
        ``ui_image_hz_1280x720``: the same at Playwright's default 1280x720 viewport;
        ``ui_image_hz_1280x720_dpr05``: 1280x720 with viser's ``?fixedDpr=0.5`` (half-resolution
        3D view, the setting for machines without a GPU);
        ``ui_image_hz_moving``: the operator's case, the robot jogging at the speed cap in a
        1400x900 window, with its profile (every figure of the module docstring, suffixed
        ``_moving``); the profile of the first window under its own names;
        ``ui_image_target_hz`` / ``ui_image_moving_target_hz``: the floors issue 20 sets (20, 12).
        Empty if Chromium is missing (the bench prints why).
    """
    from app.ui.browser import chromium_path

    if chromium_path() is None:
        print("bench ui: chromium not installed (apt-get install chromium); skipped")
        return {}
    out = _measure(quick, (800, 600), "")
    moving = _measure(quick, (1400, 900), "", speed=1.0)
    out["ui_image_hz_moving"] = moving["ui_image_hz"]
    for key, value in moving.items():
        if key != "ui_image_hz":
            out[f"{key}_moving"] = value
    out["ui_image_hz_1280x720"] = _measure(quick, (1280, 720), "")["ui_image_hz"]
    out["ui_image_hz_1280x720_dpr05"] = _measure(quick, (1280, 720), "?fixedDpr=0.5")["ui_image_hz"]
    out["ui_image_target_hz"] = 20.0
    out["ui_image_moving_target_hz"] = 12.0
    return out
