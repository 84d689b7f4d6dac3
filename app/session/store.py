"""What the session has measured at the current station: the last capture (with the simulator's
ground truth of it, for scoring only), every datum's estimate and the views it explains, the
compensation, the preview, and the Table V study's result.

Reset rules (the steps call them):

* `reset` — the station or the deviation changed: everything measured goes (not Table V);
* `clear_estimates` — X changed: the estimates and what was computed from them go (the capture stays);
* `drop_capture` — another datum was chosen: its capture goes (other datums' estimates stay);
* `add_estimate` / `fuse` — a datum's estimate is new: the compensation and preview go.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np


class MeasurementStore:
    """The measurement state of the station (see the module docstring); each method is atomic."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._capture: Any = None
        self._truth: Any = None
        self._detection: Any = None
        self._estimates: dict[int, Any] = {}
        self._view_sets: dict[int, list[Any]] = {}
        self._compensation: Any = None
        self._compensation_datums: list[int] | None = None
        self._preview: dict[str, Any] | None = None
        self.table_v: dict[str, Any] | None = None
        """The last Table V study (`app.study.paper_tables.TableVResult.as_dict`), or None; kept across moves."""

    # --- reading ---------------------------------------------------------------------------------

    @property
    def capture(self) -> Any:
        """The last capture (of the chosen datum, `app.station.station.Capture`), or None."""
        return self._capture

    @property
    def truth(self) -> Any:
        """Ground truth of the station at the last capture (scores the preview only), or None
        (none yet, or a real camera)."""
        return self._truth

    @property
    def detection(self) -> Any:
        """The marker detection of the last capture (`vision.detect.Detection`), or None."""
        return self._detection

    @property
    def estimates(self) -> dict[int, Any]:
        """datum -> its `app.pipeline.datum.DatumMeasurement` at the current station: the latest Estimate's,
        or its fusion with the views Add views took (a copy)."""
        with self._lock:
            return dict(self._estimates)

    def estimate(self, datum: int) -> Any:
        """One datum's estimate, or None."""
        return self._estimates.get(datum)

    def estimated_datums(self) -> list[int]:
        with self._lock:
            return sorted(self._estimates)

    def views(self, datum: int) -> list[Any]:
        """The single-view measurements a datum's estimate explains (Estimate starts the list, Add
        views extends it), a copy; [] before its estimate."""
        with self._lock:
            return list(self._view_sets.get(datum, ()))

    @property
    def view_sets(self) -> dict[int, list[Any]]:
        """datum -> `views(datum)` (a copy)."""
        with self._lock:
            return {d: list(v) for d, v in self._view_sets.items()}

    @property
    def compensation(self) -> Any:
        """(best fit over every estimated datum, compensated path in B) or None."""
        return self._compensation

    @property
    def preview(self) -> dict[str, Any] | None:
        """{"score", "paths", "holes"} of the preview (paths in W, m), or None."""
        return self._preview

    def preview_paths(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]] | None:
        """(paths_W, holes_W) of the preview for the 3D scene, or None."""
        p = self._preview
        return None if p is None else (p["paths"], p["holes"])

    # --- writing ---------------------------------------------------------------------------------

    def set_capture(self, capture: Any, truth: Any, detection: Any) -> None:
        with self._lock:
            self._capture, self._truth, self._detection = capture, truth, detection

    def set_truth(self, truth: Any) -> None:
        """The simulator's ground truth for the preview when nothing was captured (Compensate
        through an identified robot needs no capture); scoring only, never the measurement."""
        with self._lock:
            self._truth = truth

    def add_estimate(self, measurement: Any) -> list[int]:
        """A datum's new estimate from one view: it replaces that datum's estimate and views.
        Returns the estimated datums, ascending."""
        with self._lock:
            self._estimates[measurement.datum] = measurement
            self._view_sets[measurement.datum] = [measurement]
            self._compensation = self._preview = None
            return sorted(self._estimates)

    def fuse(self, datum: int, views: list[Any], fused: Any) -> None:
        """A datum's estimate fused over ``views`` (Add views)."""
        with self._lock:
            self._view_sets[datum] = list(views)
            self._estimates[datum] = fused
            self._compensation = self._preview = None

    def set_compensation(self, compensation: Any, datums: list[int] | None = None) -> None:
        """(fit, path), or anything the preview step is to find there (see `compensation`);
        ``datums``: the datums M came from when they are not the estimates (the ones identified
        with the robot)."""
        with self._lock:
            self._compensation = compensation
            self._compensation_datums = None if datums is None else list(datums)

    @property
    def compensation_datums(self) -> list[int]:
        """The datums the compensation in force came from (default: the estimated ones)."""
        with self._lock:
            if self._compensation_datums is not None:
                return list(self._compensation_datums)
            return sorted(self._estimates)

    def set_preview(self, preview: dict[str, Any]) -> None:
        with self._lock:
            self._preview = preview

    def drop_capture(self) -> None:
        with self._lock:
            self._capture = self._detection = None

    def clear_estimates(self) -> None:
        """Drop every datum's estimate and views, and what was computed from them."""
        with self._lock:
            self._estimates, self._view_sets = {}, {}
            self._compensation = None
            self._preview = None

    def reset(self) -> None:
        """Drop everything measured at the station (the capture, its truth and the estimates)."""
        with self._lock:
            self._capture = None
            self._truth = None
            self.clear_estimates()
