"""The session's hand-eye calibration: X = T_E_C (pose of the camera C in the tool frame E, 4x4, m),
with the self-calibrated camera and marker scale when the calibration has them, and where it came
from. The steps that run or load it are `app.session.steps.WorkflowSteps.calibrate` and
``load_calibration``; this part only holds it and reads files."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from app.session.errors import STEP_TITLES, StepError


class HandEye:
    """The calibration in force (or none), its source text and the default calibration file.

    Args:
        default_file: the file ``load()`` reads when given no path (``calibration.json``).
    """

    def __init__(self, default_file: Path) -> None:
        self.default_file = default_file
        self._lock = threading.Lock()
        self._result: Any = None
        self._source: str | None = None

    @property
    def result(self) -> Any:
        """The hand-eye result (``.X`` = T_E_C, 4x4, m; maybe ``.camera``, ``.target_scale``) or None."""
        return self._result

    @property
    def source(self) -> str | None:
        """Where X came from ("loaded from …", "calibrated in this session"), or None."""
        return self._source

    def use(self, result: Any, source: str) -> None:
        """Put ``result`` in force (the caller drops what was measured with the previous X)."""
        with self._lock:
            self._result, self._source = result, source

    def X(self) -> np.ndarray | None:
        """The calibrated hand-eye X = T_E_C (4x4), or None."""
        cal = self._result
        if cal is None:
            return None
        X = getattr(cal, "X", cal)  # None for an intrinsics-only file: the camera, no X yet
        return None if X is None else np.asarray(X, dtype=float)

    def intrinsics(self) -> Any:
        """The calibrated camera and marker scale (`app.pipeline.datum.Intrinsics`), or None."""
        from app.pipeline.datum import Intrinsics

        return None if self._result is None else Intrinsics.of(self._result)

    def require_X(self, step: str) -> np.ndarray:
        """X, or `StepError` (``calibration``) naming the step that needs it."""
        X = self.X()
        if X is None:
            raise StepError(
                step,
                "calibration",
                f"{STEP_TITLES.get(step, step).removesuffix(' (optional)')} needs the hand-eye calibration X: "
                "click Calibrate hand-eye or Load calibration first.",
            )
        return X

    def read(self, path: Path | str | None = None) -> tuple[Any, Path]:
        """(result, path) of a calibration file (default `default_file`, written by `trimule calibrate`);
        nothing is put in force. Raises `StepError` (``calibration_file``) naming the file."""
        from vision.exceptions import CalibrationFileError
        from vision.handeye import load_calibration

        p = Path(path) if path is not None else self.default_file
        if not p.is_file():
            raise StepError(
                "calibration",
                "calibration_file",
                f"No calibration file at {p}: run `trimule calibrate --out {p}` or click Calibrate hand-eye.",
            )
        try:
            return load_calibration(p), p
        except CalibrationFileError as exc:
            raise StepError("calibration", "calibration_file", f"Calibration file {p} refused: {exc}") from None
