"""Track, stations, deviation model D and the drilling job."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot import job, track
from robot.errors import ParameterError
from robot.kinematics import TriMule


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


angle = st.floats(min_value=-math.radians(20), max_value=math.radians(20))
shift = st.floats(min_value=-0.05, max_value=0.05)


@given(st.tuples(shift, shift, shift), angle, angle, angle)
@settings(max_examples=300, deadline=None)
def test_deviation_composes_as_design_md_says(t, alpha, beta, gamma) -> None:
    """R = Rz(γ)·Ry(β)·Rx(α), translation in B, and T_W_B' = T_W_B @ D."""
    D = track.Deviation(translation=t, alpha=alpha, beta=beta, gamma=gamma)
    np.testing.assert_allclose(D.matrix[:3, :3], _rz(gamma) @ _ry(beta) @ _rx(alpha), atol=1e-12)
    np.testing.assert_allclose(D.matrix[:3, 3], t, atol=1e-15)
    T_W_B = track.T_W_B_nominal(1)
    point_B_true = np.array([0.1, -0.2, 1.8, 1.0])
    # a point fixed on the true base lands at T_W_B @ D @ p in the world
    expected = T_W_B[:3, :3] @ (D.matrix[:3, :3] @ point_B_true[:3] + np.asarray(t)) + T_W_B[:3, 3]
    np.testing.assert_allclose((T_W_B @ D.matrix @ point_B_true)[:3], expected, atol=1e-12)
    back = track.Deviation.from_mm_deg(D.translation_mm, D.rotation_deg)
    np.testing.assert_allclose(back.matrix, D.matrix, atol=1e-12)


def test_paper_cases() -> None:
    c = track.PAPER_CASES["case-c"]
    assert c.translation_mm == pytest.approx([5.0, 5.0, 5.0])
    assert c.rotation_deg == pytest.approx([0.0, 0.5, 0.5])
    assert track.PAPER_CASES["case-a"].translation_mm == pytest.approx([2.0, 2.0, 2.0])


def test_random_deviations_are_seeded_and_bounded() -> None:
    bounds = track.DeviationBounds()
    a, b = track.random_deviation(7), track.random_deviation(7)
    assert a == b and a != track.random_deviation(8)
    draws = [track.random_deviation(s) for s in range(200)]
    for d in draws:
        bounds.check(d)
    assert max(abs(d.translation[0]) for d in draws) > 0.015  # the default admits ±20 mm
    assert max(abs(d.beta) for d in draws) > math.radians(1.5)  # and ±2°


def test_bounds_name_the_component() -> None:
    with pytest.raises(ParameterError, match=r"deviation\.rotation_deg\[2\]"):
        track.DeviationBounds().check(track.Deviation.from_mm_deg((0, 0, 0), (0, 0, 2.5)))
    with pytest.raises(ParameterError, match=r"translation_mm\[1\]"):
        track.DeviationBounds().check(track.Deviation.from_mm_deg((0, 25, 0), (0, 0, 0)))
    with pytest.raises(ParameterError, match="station"):
        track.T_W_S(9)


def test_stations_are_metres_apart_along_x() -> None:
    xs = [track.T_W_B_nominal(k)[0, 3] for k in range(len(track.STATION_X))]
    assert len(xs) >= 3 and min(np.diff(xs)) >= 2.0
    for k in range(len(xs)):
        np.testing.assert_allclose(track.T_W_B_nominal(k)[:3, 2], [0, 1, 0], atol=1e-12)  # z_B toward the wall


def test_every_waypoint_is_reachable_with_holes_at_growing_distance() -> None:
    robot = TriMule()
    distances = np.linalg.norm(job.holes_T()[:, :2], axis=1)
    assert np.all(np.diff(distances) > 0)
    for k in range(len(track.STATION_X)):
        T_B_T = np.linalg.inv(track.T_W_B_nominal(k)) @ job.T_W_P @ job.T_P_datum(k)
        for wp in job.drilling_trajectory(k):
            T_B_E = T_B_T @ wp.T_T_E
            robot.inverse(T_B_E[:3, 3], T_B_E[:3, 2])
        kinds = [wp.kind for wp in job.drilling_trajectory(k)]
        assert kinds[:3] == ["approach", "drill", "retract"] and len(kinds) == 12
