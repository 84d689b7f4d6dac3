"""Test spots set the tool tip the camera cannot see: the fit on known spots, the spot detector on
rendered marks against the simulator's truth, and `calibrate --robot --test-spots` end to end."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from robot.identification.model import IdentificationModel, parameter_index
from robot.identification.tool_tip import SpotObservation, ToolTipRefused, fit_tool_tip, predicted_tips_T
from robot.job import TEST_SPOTS_T, spot_depth, spot_rim_radius


@pytest.fixture(scope="module")
def model() -> IdentificationModel:
    return IdentificationModel()


def _spot_joints(model: IdentificationModel, T_B_T: np.ndarray, xy: tuple[float, float], depth: float):
    tip = T_B_T @ np.array([xy[0], xy[1], depth, 1.0])
    return model.nominal.inverse(tip[:3], T_B_T[:3, 2])


def _datum() -> np.ndarray:
    from app.station.planning import T_B_datum_nominal

    return T_B_datum_nominal(0, 0)


def _spots(model, delta_true, T_B_T, offsets=TEST_SPOTS_T, depth=0.0016):
    spots = []
    for k, xy in enumerate(offsets):
        js = _spot_joints(model, T_B_T, xy, depth)
        tip = predicted_tips_T(model, delta_true, T_B_T, [SpotObservation(js.actuated, np.zeros(3), "", js)])[0]
        spots.append(SpotObservation(js.actuated, tip, f"spot{k}", js))
    return spots


def test_the_fit_recovers_the_tool_length_and_the_a_zero_and_keeps_every_camera_pose(model) -> None:
    rng = np.random.default_rng(3)
    delta = rng.normal(0.0, 1e-4, len(model.nominal_values))
    truth = delta.copy()
    truth[parameter_index("L_t")] += -1.2e-3
    truth[parameter_index("zero.A")] += 4e-4
    T_B_T = _datum()
    X = np.eye(4)
    X[:3, 3] = (0.05, -0.02, -0.3)
    fit = fit_tool_tip(model, delta, X, T_B_T, _spots(model, truth, T_B_T))
    assert fit.correction["L_t"] == pytest.approx(-1.2e-3, abs=1e-9)
    assert fit.correction["zero.A"] == pytest.approx(4e-4, abs=1e-9)
    assert np.abs(fit.residuals_m).max() < 1e-9 and np.abs(fit.residuals_before_m).max() > 1e-4
    assert np.abs(fit.held_out_m).max() < 1e-9  # each spot alone fixes both: the other is predicted
    # X absorbs the two exactly: the camera stays where the views put it, at any pose.
    for q_seed in (model.nominal.home(), _spot_joints(model, T_B_T, (0.2, 0.0), -0.3)):
        before = model.tool_pose(q_seed.actuated, delta, seed=q_seed) @ X
        after = model.tool_pose(q_seed.actuated, fit.delta, seed=q_seed) @ fit.X
        assert np.abs(after - before).max() < 1e-12
    # With a presetter's length held, the spots set the A zero alone.
    only_a = delta.copy()
    only_a[parameter_index("zero.A")] += 4e-4
    held = fit_tool_tip(model, delta, X, T_B_T, _spots(model, only_a, T_B_T), held=("L_t",))
    assert set(held.correction) == {"zero.A"} and held.correction["zero.A"] == pytest.approx(4e-4, abs=1e-9)


def test_spots_the_tool_cannot_explain_are_refused_by_name(model) -> None:
    T_B_T = _datum()
    delta = np.zeros(len(model.nominal_values))
    spots = _spots(model, delta, T_B_T)
    bad = SpotObservation(spots[1].q, spots[1].tip_T + (2e-4, 0.0, 0.0), "spot1", spots[1].seed)  # 0.2 mm along x_T
    with pytest.raises(ToolTipRefused, match=r"^spot1: 0\.\d+ mm off the fitted tool tip"):
        fit_tool_tip(model, delta, np.eye(4), T_B_T, [spots[0], bad])
    far = [SpotObservation(s.q, s.tip_T + (0.0, 0.0, 0.02), s.name, s.seed) for s in spots]  # 20 mm deeper
    with pytest.raises(ToolTipRefused, match="ask L_t to change by"):
        fit_tool_tip(model, delta, np.eye(4), T_B_T, far)
    with pytest.raises(ToolTipRefused, match="no test spot"):
        fit_tool_tip(model, delta, np.eye(4), T_B_T, [])
    with pytest.raises(ToolTipRefused, match="every tool-tip parameter is held"):
        fit_tool_tip(model, delta, np.eye(4), T_B_T, spots, held=("L_t", "zero.A"))


def test_the_rim_gives_the_depth() -> None:
    assert spot_rim_radius(-1e-4) == 0.0
    assert spot_rim_radius(1e-3) == pytest.approx(1.664e-3, rel=1e-3)  # tan(59°)
    assert spot_rim_radius(1e-2) == 4e-3  # the point is wholly in: the drill's radius
    assert spot_depth(spot_rim_radius(1.6e-3)) == pytest.approx(1.6e-3)


def test_rendered_spots_are_read_where_the_tip_went(tmp_path: Path) -> None:
    """Ideal station: two spots drilled at known depths, imaged square-on with the datum marker,
    measured with the station's camera; against the simulator's marks. Measured: centres within
    7 µm, rims within 3 µm with the 4x supersampled look; no mark is refused, not guessed."""
    from app.station.planning import plan_look_at
    from app.station.station import SimStation
    from vision.pose import measure_marker
    from vision.spot import SpotNotFound, measure_spot

    with SimStation(0) as sim:
        truth = sim.truth()
        T_B_T = np.linalg.inv(truth.T_W_B_true) @ truth.T_W_T[(0, 0)]
        aim = T_B_T.copy()
        aim[:3, 3] = (T_B_T @ np.array([0.0, 0.015, 0.0, 1.0]))[:3]
        look = plan_look_at(aim, 0.22, 0.0, 0.0, truth.T_E_C, robot=sim.robot)
        sim.set_joints(look.joints)
        empty = sim.capture(supersample=4)
        for k, xy in enumerate(TEST_SPOTS_T):
            tip = T_B_T @ np.array([xy[0], xy[1], 0.0012 + 0.0008 * k, 1.0])
            sim.drill_spot(sim.robot.inverse(tip[:3], T_B_T[:3, 2]))
        sim.set_joints(look.joints)
        capture = sim.capture(supersample=4)
        marks = sim.spot_marks()
    from app.station.identify import LOCATE_LIMITS

    T_C_T = measure_marker(capture.rgb, sim.camera, limits=LOCATE_LIMITS).pose.T_C_T
    for k, xy in enumerate(TEST_SPOTS_T):
        found = measure_spot(capture.rgb, sim.camera, T_C_T, xy)
        mark = marks[(0, k)]
        assert np.abs(found.centre_T - mark.entry_T).max() < 2e-5
        assert abs(found.radius - mark.radius) < 1e-5
        assert abs(spot_depth(found.radius) - mark.depth) < 1e-5
    with pytest.raises(SpotNotFound, match="no dark mark within"):
        measure_spot(empty.rgb, sim.camera, T_C_T, TEST_SPOTS_T[0])


def test_calibrate_robot_with_test_spots_sets_the_tool_tip(tmp_path: Path) -> None:
    """`calibrate --robot --test-spots` (station 0, seed 0, uncalibrated): the spots set L_t and the
    A zero (source "test spots"), and the holes' error along the drill falls from the tool-length
    error (1.19 mm) to a few hundredths. Measured at 16 views: L_t 8 µm off the truth (44 µm at 40
    views: the thrust's deflection and the robot's own depth error at the spots go into it), holes
    0.114 mm worst axis, 0.021 mm along the drill (0.061 / 0.017 mm at 40 views)."""
    from app.station.cell_errors import draw_cell_errors
    from app.station.identify import uncalibrated_levels
    from robot.params import default_params

    out = tmp_path / "robot_calibration.json"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert main(["calibrate", "--robot", "--test-spots", "--views", "16", "--out", str(out)]) == 0
    doc, printed = json.loads(out.read_text()), buffer.getvalue()
    true_robot = draw_cell_errors(uncalibrated_levels(), 0).robot
    true_m = true_robot.params.geometry.L_t - default_params().geometry.L_t
    from app.station.true_robot import PARAMETERS as TRUE_PARAMETERS

    true_a0 = true_robot.delta[[n for n, _ in TRUE_PARAMETERS].index("zero.A")]
    # The spots' A zero is an effective one: the camera's fit put part of the true zero's effect in
    # other parameters. Measured -0.180 mrad against the true -0.228 (16 views).
    assert abs(doc["parameters"]["zero.A"]["value"] - true_a0) < 1.5e-4
    for name in ("L_t", "zero.A"):
        assert doc["parameters"][name]["source"] == "test spots"
        assert name not in {u["name"] for u in doc["unidentifiable"]}
    assert abs(doc["parameters"]["L_t"]["value"] - true_m) < 3e-5
    assert [s["name"] for s in doc["test_spots"]["spots"]] == ["spot0", "spot1"]
    # Each spot predicted from the other (leave-one-out): measured 0.065 mm worst coordinate.
    assert all(max(abs(v) for v in s["held_out_residual_m"]) < 1.5e-4 for s in doc["test_spots"]["spots"])
    assert "each spot predicted from the other" in printed
    assert doc["images"] <= 16 and doc["robot_seconds"] <= 180.0
    line = [ln for ln in printed.splitlines() if "holes (simulator truth), identified:" in ln][0]
    along_drill = float(line.split("x/y/z of B ")[1].split(";")[0].split("/")[2])
    assert along_drill < 0.06


def test_test_spots_are_refused_where_they_cannot_run(tmp_path: Path, capsys) -> None:
    assert main(["calibrate", "--robot", "--test-spots", "--views", "12", "--out", str(tmp_path / "r.json")]) == 2
    assert "--views 12 with --test-spots: expected at least 16" in capsys.readouterr().err
    assert main(["calibrate", "--test-spots", "--out", str(tmp_path / "r.json")]) == 2
    assert "--test-spots drills in the simulated station" in capsys.readouterr().err
    assert not (tmp_path / "r.json").exists()
