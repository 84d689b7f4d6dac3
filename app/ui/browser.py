"""Headless Debian Chromium driven by Playwright, for the browser tests and `bench_ui`.

Never `playwright install`: the browser is the system's (`apt-get install chromium`). Flags from
../shared/notes/stack-recipes.md §4: software WebGL through SwiftShader, no sandbox (containers),
no background traffic, a fresh profile per launch.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator

CHROMIUM_FLAGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
)


def chromium_path() -> str | None:
    """Path of the system Chromium (``$CHROMIUM`` overrides), or None if it is not installed."""
    override = os.environ.get("CHROMIUM")
    if override and os.path.exists(override):
        return override
    return shutil.which("chromium") or shutil.which("chromium-browser")


@contextlib.contextmanager
def chromium_context(playwright, *, width: int = 1400, height: int = 900) -> Iterator[object]:
    """A persistent Playwright context on a fresh temporary profile, closed and removed after.

    Args:
        playwright: the object from ``sync_playwright().start()`` (or its context manager).
        width, height: the viewport.

    Raises:
        RuntimeError: Chromium is not installed.
    """
    exe = chromium_path()
    if exe is None:
        raise RuntimeError("chromium is not installed: apt-get install chromium (never `playwright install`)")
    profile = tempfile.mkdtemp(prefix="trimule-chromium-")
    context = playwright.chromium.launch_persistent_context(
        profile,
        executable_path=exe,
        headless=True,
        args=list(CHROMIUM_FLAGS),
        viewport={"width": width, "height": height},
    )
    try:
        yield context
    finally:
        context.close()
        shutil.rmtree(profile, ignore_errors=True)
