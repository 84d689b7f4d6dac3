"""Exceptions of the `robot` package. Messages name the limit, key or shape that was wrong."""

from __future__ import annotations


class RobotError(Exception):
    """Base class of every error raised by `robot`."""


class ParameterError(RobotError):
    """A parameter or scenario value is missing, of the wrong type or out of range."""


class UnreachableError(RobotError):
    """A task pose cannot be reached: outside the workspace, past a joint limit, or singular.

    Attributes:
        limit: name of the limit that was violated (e.g. ``"rho3"``, ``"workspace.radius"``).
        excess: how far past the limit, in the limit's unit (m or rad); 0 when not applicable.
    """

    def __init__(self, message: str, *, limit: str, excess: float = 0.0) -> None:
        super().__init__(message)
        self.limit = limit
        self.excess = float(excess)
