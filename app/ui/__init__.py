"""The browser app (viser): `serve` runs it, `AppServer` embeds it, `bench_ui` measures its camera panel.

Modules: `server` (AppServer, serve), `panel` (one client's side panel), `scene` (the shared 3D
scene), `control` (control lock, access token), `browser` (headless Chromium for tests and the
bench), `bench`.
"""

from app.ui.control import AccessGate, ControlArbiter

__all__ = ["AccessGate", "ControlArbiter", "AppServer", "serve", "bench_ui"]


def __getattr__(name: str):
    # viser and MuJoCo load only when the server is actually wanted.
    if name in ("AppServer", "serve"):
        from app.ui import server

        return getattr(server, name)
    if name == "bench_ui":
        from app.ui.bench import bench_ui

        return bench_ui
    raise AttributeError(name)
