"""The one exception family of `app.station`. Messages name the key, station or thread at fault."""

from __future__ import annotations

from robot.errors import ParameterError


class StationError(Exception):
    """Base class of every error raised by `app.station` (scene, rendering, export)."""


class ScenarioError(StationError, ParameterError):
    """A scenario file is unreadable, has an unknown key, a wrong type or an out-of-range value.

    Also a `robot.errors.ParameterError`, so code that already catches parameter errors sees it.
    The message starts with the file name and names the key, e.g. ``deviation.rotation_deg[1]``.
    """
