"""What a refused step raises (`StepError`), the workflow's step keys and titles, and the check of a
number typed in the GUI (`whole_number`). Every part of the session imports these; they import
nothing of the session, so no part depends on another through them."""

from __future__ import annotations

import math

import numpy as np

STEPS = ("station", "guide", "calibration", "align", "capture", "estimate", "compensate", "preview")
"""Workflow steps in order (keys of `SessionStatus.steps`)."""

STEP_TITLES = {
    "station": "Move to station",
    "guide": "Guide the camera to the marker",
    "datum": "Choose the datum",
    "table_v": "Table V study",
    "calibration": "Calibrate hand-eye / load calibration",
    "robot_calibration": "Calibrate robot here (optional)",
    "align": "Auto-align (optional)",
    "capture": "Capture marker",
    "estimate": "Estimate pose",
    "views": "Add views (optional)",
    "compensate": "Compensate",
    "preview": "Preview",
}


class StepError(Exception):
    """A workflow step refused to run: a precondition is missing. Nothing was changed.

    Attributes:
        step: the step that was asked for (a `STEPS` key, or "jog", "reset", ...).
        missing: short name of the missing precondition ("calibration", "marker_in_view",
            "estop_clear", "capture", ...).
    """

    def __init__(self, step: str, missing: str, message: str) -> None:
        super().__init__(message)
        self.step = step
        self.missing = missing


def whole_number(value: object, step: str, what: str, lo: int, hi: int) -> int:
    """A GUI or API number as an int in [lo, hi]: an int, or a float with no fraction (the browser's
    number fields send floats). Anything else (negative, inf, NaN, 2.5, text) raises `StepError`
    naming ``what``, so the operator sees the message instead of a traceback in the log."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise StepError(step, f"valid_{what.lower()}", f"{what} refused: expected a whole number, got {value!r}")
    if isinstance(value, float | np.floating) and not (math.isfinite(value) and float(value).is_integer()):
        raise StepError(step, f"valid_{what.lower()}", f"{what} refused: expected a whole number, got {value!r}")
    n = int(value)
    if not lo <= n <= hi:
        raise StepError(step, f"valid_{what.lower()}", f"{what} refused: {n} is outside {lo}..{hi}")
    return n


def step_title(step: str) -> str:
    """The step's title for a message, without " (optional)" ("Auto-align", "Add views")."""
    return STEP_TITLES[step].removesuffix(" (optional)")
