"""Workflow guards that protect the measurement from look-alike markers."""

from __future__ import annotations

import numpy as np
import pytest

from app.pipeline.datum import T_B_T_nominal, measure_datum
from app.station import SimStation
from app.station.calibration import T_E_C_DESIGN
from vision.exceptions import RefusedView


def test_a_look_alike_marker_is_refused_as_the_wrong_datum() -> None:
    """At station 1, looking straight down the track's z_B from the home tool tip, only the plate's
    second datum is in view: it must not pass for the first."""
    with SimStation(1, seed=0) as station:
        station.set_tool_pose(np.array([0.0, 0.0, 1.75]), np.array([0.0, 0.0, 1.0]), C_previous=0.0)  # not home: tilted
        capture = station.capture()
        truth = station.truth()
    with pytest.raises(RefusedView) as info:
        measure_datum(capture, T_E_C_DESIGN, station=1, datum=0, T_B_T_expected=T_B_T_nominal(1, 0))
    assert info.value.reason == "wrong_datum" and "datum 0" in str(info.value)
    m = measure_datum(capture, T_E_C_DESIGN, station=1, datum=1, T_B_T_expected=T_B_T_nominal(1, 1))
    T_B_T_true = np.linalg.inv(truth.T_W_B_true) @ truth.T_W_T[(1, 1)]
    assert np.linalg.norm(m.T_B_T[:3, 3] - T_B_T_true[:3, 3]) < 30e-3  # the uncalibrated design X: mm off
