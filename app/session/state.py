"""The session's snapshot for the UI (`SessionStatus`), where it works (`Site`: station, hidden
deviation, chosen datum) and its change signal (`ChangeSignal`).

Frames: W world, B nominal base, E end effector, C camera, T datum marker; poses 4x4, metres.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from robot import job

DATUM_NAMES = {0: "primary", 1: "secondary"}
"""The datums of a station's plate (`robot.job.T_P_datum` indices) and what the operator calls them."""

if TYPE_CHECKING:
    from app.station.scenario import Scenario
    from robot.track import Deviation


@dataclass(frozen=True)
class SessionStatus:
    """A snapshot of the session for the UI.

    Attributes:
        station: current track station.
        scenario: label of the deviation in force ("case-a", "random seed 7", "typed", ...).
        steps: step key -> done.
        calibration: where X came from, or None.
        busy: name of the long step running, or None.
        datum, estimated_datums: see below.
    """

    station: int
    scenario: str
    steps: dict[str, bool]
    calibration: str | None
    busy: str | None
    datum: int = 0
    """The datum the guidance, capture and estimate work on (0 primary, 1 secondary)."""
    estimated_datums: tuple[int, ...] = ()
    """Datums of the current station estimated so far (they all enter Compensate), ascending."""
    robot_identified_at: int | None = None
    """The station the robot identification in force was made at (Calibrate robot here), or None."""


class ChangeSignal:
    """The session's "workflow state changed" signal: the UI subscribes, the parts emit."""

    def __init__(self) -> None:
        self._listeners: list[Callable[[], None]] = []

    def subscribe(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` after every change of workflow state (from the changing thread)."""
        self._listeners.append(callback)

    def emit(self) -> None:
        for callback in list(self._listeners):
            callback()


class Site:
    """Where the session works: the scenario, the track station, the hidden base deviation D in
    force there (true base = nominal base @ D; simulator side, never shown to the measurement) and
    the chosen datum (0 primary, 1 secondary) that guidance, auto-align, capture and estimate use.

    Changed only through `move` and `choose_datum` (the workflow steps decide when).
    """

    def __init__(self, scenario: Scenario, station_index: int, deviation: Deviation, deviation_label: str) -> None:
        self.scenario = scenario
        self._lock = threading.Lock()
        self._station_index = station_index
        self._deviation = deviation
        self._deviation_label = deviation_label
        self._datum = 0

    @property
    def station_index(self) -> int:
        return self._station_index

    @property
    def deviation(self) -> Deviation:
        """The hidden base deviation D in force."""
        return self._deviation

    @property
    def deviation_label(self) -> str:
        return self._deviation_label

    @property
    def datum(self) -> int:
        return self._datum

    def move(self, station_index: int, deviation: Deviation, deviation_label: str) -> None:
        """The carriage is at ``station_index`` with ``deviation`` in force (its label for the operator)."""
        with self._lock:
            self._station_index, self._deviation, self._deviation_label = station_index, deviation, deviation_label

    def choose_datum(self, datum: int) -> None:
        self._datum = int(datum)

    def datum_pose_W(self, datum: int = 0) -> np.ndarray:
        """Pose of a datum T of the current station in W, 4x4 m (default the primary, the drilling
        path's frame; the workpiece is fixed: true = nominal)."""
        return job.T_W_P @ job.T_P_datum(self._station_index, datum)

    def T_B_T_nominal(self, datum: int | None = None) -> np.ndarray:
        """Where the nominal model puts a datum (default: the chosen one) in the nominal base B, 4x4 m
        (`app.pipeline.datum.T_B_T_nominal`)."""
        from app.pipeline.datum import T_B_T_nominal

        return T_B_T_nominal(self._station_index, self._datum if datum is None else datum)

    def datum_label(self, datum: int | None = None) -> str:
        """ "datum 1 (secondary)" for the operator (default: the chosen datum)."""
        d = self._datum if datum is None else datum
        return f"datum {d} ({DATUM_NAMES[d]})"


def datums_text(datums: list[int]) -> str:
    """ "0 primary, 1 secondary" (or "none")."""
    return ", ".join(f"{d} {DATUM_NAMES[d]}" for d in datums) or "none"
