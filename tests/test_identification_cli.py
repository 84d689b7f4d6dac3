"""`trimule calibrate --robot` in the simulated station (profile `uncalibrated`: the realistic
levels with 0.5 mm RMS robot geometry): rendered captures, the file it writes, the figures it
prints, and its refusal of a dataset."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from app.cli import main
from app.pipeline.robot_calibration import load_robot_calibration
from robot.identification.model import PARAMETER_NAMES

VIEWS = 16
"""Identification images of the CLI run (``--views``; the product's default is 40): the fit's
figures below were measured at 16, which keeps the test at ~20 s CPU."""


@pytest.fixture(scope="module")
def robot_calibration(tmp_path_factory) -> tuple[Path, dict, str]:
    """One `trimule calibrate --robot --views 16` run (station 0, seed 0, profile uncalibrated):
    (file, its JSON, what it printed)."""
    out = tmp_path_factory.mktemp("robot") / "robot_calibration.json"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert main(["calibrate", "--robot", "--views", str(VIEWS), "--out", str(out)]) == 0
    return out, json.loads(out.read_text()), buffer.getvalue()


def _holes(printed: str, name: str) -> list[float]:
    """(worst, x, y, z) mm of a printed holes line."""
    line = [ln for ln in printed.splitlines() if f"holes (simulator truth), {name}:" in ln][0]
    worst = float(line.split("worst axis ")[1].split(" mm")[0])
    axes = [float(v) for v in line.split("x/y/z of B ")[1].split(";")[0].split("/")]
    return [worst, *axes]


def test_calibrate_robot_writes_the_file_and_beats_the_nominal_robot(robot_calibration) -> None:
    out, doc, printed = robot_calibration
    assert doc["format"] == "trimule-robot-calibration"
    loaded = load_robot_calibration(out)  # what the app reads back
    assert loaded.station == 0 and set(loaded.unidentifiable) == {u["name"] for u in doc["unidentifiable"]}
    assert loaded.T_B_T is not None and set(loaded.T_B_T) == {0, 1}
    identified, unidentifiable = set(doc["parameters"]), {u["name"] for u in doc["unidentifiable"]}
    assert identified.isdisjoint(unidentifiable)
    assert identified | unidentifiable == set(PARAMETER_NAMES)
    assert {"L_t", "zero.A"} <= unidentifiable  # after the last joint: X absorbs them
    assert all(p["sigma"] > 0 for p in doc["parameters"].values())
    assert all(u["reason"] for u in doc["unidentifiable"])
    # The prior the fit used: the default stated accuracy of an uncalibrated robot.
    assert doc["robot_accuracy_mm"] == 0.5 and doc["prior_sigma"] == {"length_m": 5e-4, "angle_rad": 5e-4}
    # Budget of the issue: at most 40 images, 3 min of robot time at the speed caps.
    assert doc["images"] == VIEWS
    assert doc["robot_seconds"] <= 180.0
    assert len(doc["views_used"]) >= VIEWS - 3
    assert all(len(v["joints"]) == 5 for v in doc["views_used"])
    # Measured (seed 0, 16 views): 0.012 px identified against 0.335 px with the nominal robot.
    assert doc["reprojection_rms_px"] < 0.03
    assert doc["reprojection_rms_px"] < 0.2 * doc["without_identification_rms_px"]
    held = {h["model"] for h in doc["held_out"]}
    assert held == {"identified", "without_identification"}
    worst = {m: max(h["rms_px"] for h in doc["held_out"] if h["model"] == m) for m in held}
    assert worst["identified"] < 0.5 * worst["without_identification"]  # measured 0.025 vs 0.116 px
    # Holes scored from the simulator's truth through the true robot under the drilling load.
    # In the plate's plane (x, y of B) identification cuts the error (measured 0.13 / 0.20 mm
    # against 0.23 / 0.73 mm at 16 views). Along the drill (z) neither can reach: the true tool is
    # 1.19 mm shorter than the controller's (L_t), which no camera on the spindle sees; with the
    # print scale estimated with the robot, the identified z error IS that tool-length error
    # (1.187 mm; the nominal robot's 1.067 mm is it, partly cancelled by the robot's other errors).
    from app.station.cell_errors import draw_cell_errors
    from app.station.identify import uncalibrated_levels
    from robot.params import default_params

    identified_mm, without_mm = _holes(printed, "identified"), _holes(printed, "without_identification")
    assert max(identified_mm[1:3]) < 0.5 * max(without_mm[1:3])
    assert identified_mm[0] == max(identified_mm[1:])
    true_robot = draw_cell_errors(uncalibrated_levels(), 0).robot
    tool_length_error_mm = abs(true_robot.params.geometry.L_t - default_params().geometry.L_t) * 1e3
    assert abs(identified_mm[3] - tool_length_error_mm) < 0.05


def test_compensate_through_the_robot_calibration(robot_calibration, tmp_path: Path, capsys) -> None:
    """`trimule compensate --robot-calibration`: M from the identified datums, the joints through
    the identified model; the commanded path is what reaches the job through that model."""
    import numpy as np

    from robot.identification.model import IdentificationModel
    from robot.kinematics import TriMule

    out, doc, _ = robot_calibration
    job = tmp_path / "job.json"
    assert main(["job", "--station", "0", "--out", str(job)]) == 0
    path_dir = tmp_path / "path"
    assert main(["compensate", "--robot-calibration", str(out), "--job", str(job), "--out", str(path_dir)]) == 0
    written = json.loads((path_dir / "path.json").read_text())
    assert written["robot_calibration"] == str(out)
    model, nominal = IdentificationModel(), TriMule()
    delta = load_robot_calibration(out).delta
    for pose in written["poses"]:
        joints = nominal.inverse(
            np.array([pose["x_mm"], pose["y_mm"], pose["z_mm"]]) * 1e-3, np.array([pose["i"], pose["j"], pose["k"]])
        )
        assert np.allclose([joints.rho1 * 1e3, joints.A], [pose["rho1_mm"], np.radians(pose["A_deg"])], atol=1e-6)
        reached = model.tool_pose(joints.actuated, delta, seed=joints)
        target = np.asarray(pose["T_B_E_target"])
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-7  # m
        assert np.linalg.norm(reached[:3, 2] - target[:3, 2]) < 1e-7
    # The identified robot's correction is real: the commanded tips are off the targets by mm.
    shift = max(
        np.linalg.norm(np.asarray(p["T_B_E"])[:3, 3] - np.asarray(p["T_B_E_target"])[:3, 3]) for p in written["poses"]
    )
    assert shift > 1e-3
    capsys.readouterr()
    # A nominal-robot measurement beside the robot calibration is refused, nothing written.
    again = tmp_path / "path2"
    assert (
        main(
            [
                "compensate",
                "--robot-calibration",
                str(out),
                "--measurement",
                str(job),
                "--job",
                str(job),
                "--out",
                str(again),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--measurement" in err[0] and "nominal robot" in err[0]
    assert not again.exists()
    assert main(["compensate", "--job", str(job), "--out", str(again)]) == 2
    assert "--measurement" in capsys.readouterr().err and not again.exists()


def test_a_simulated_presetter_sets_the_tool_length_the_camera_cannot_see(tmp_path: Path) -> None:
    """`calibrate --robot --tool-presetter`: the station's presetter reading is held in the fit and
    written as the file's L_t, and the holes' error along the drill falls from the tool-length error
    (1.19 mm at seed 0, `test_calibrate_robot_writes_the_file_and_beats_the_nominal_robot`) to the
    rest of the robot's."""
    from app.station.cell_errors import draw_cell_errors
    from app.station.identify import MIN_VIEWS, uncalibrated_levels
    from robot.params import default_params

    out = tmp_path / "robot_calibration.json"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        assert main(["calibrate", "--robot", "--tool-presetter", "--views", str(MIN_VIEWS), "--out", str(out)]) == 0
    doc, printed = json.loads(out.read_text()), buffer.getvalue()
    true_robot = draw_cell_errors(uncalibrated_levels(), 0).robot
    true_m = true_robot.params.geometry.L_t - default_params().geometry.L_t
    assert doc["parameters"]["L_t"]["source"] == "tool presetter"
    assert doc["tool_length_error_m"] == doc["parameters"]["L_t"]["value"]
    assert abs(doc["tool_length_error_m"] - true_m) < 1.5e-5  # 3 σ of the presetter's noise; measured 3.05 µm
    assert "L_t" not in {u["name"] for u in doc["unidentifiable"]}
    assert load_robot_calibration(out).delta[PARAMETER_NAMES.index("L_t")] == doc["tool_length_error_m"]
    assert "tool presetter: the tool is" in printed
    identified_mm = _holes(printed, "identified")
    assert identified_mm[3] < 0.08  # along the drill; measured 0.025 mm (12 views), against 1.19 without it
    assert "held-out views (1), identified" in printed  # a short tour still predicts a view it did not fit


def test_a_short_tour_still_holds_a_view_out_and_a_bad_presetter_reading_is_named() -> None:
    import math

    from app.pipeline.robot_identification import checked_tool_length_error_m
    from app.station.identify import HOLD_OUT_EVERY, held_out_views
    from robot.identification.estimate import predict_views

    tour = [f"view{k}" for k in range(23)]
    assert held_out_views(tour) == ["view9", "view19"]  # every HOLD_OUT_EVERY-th
    short = tour[: HOLD_OUT_EVERY - 1]  # --views 12 with a refused view
    assert held_out_views(short) == [short[-1]]
    assert held_out_views([]) == []
    assert predict_views(None, None, []) == []  # nothing to predict: no model call
    assert checked_tool_length_error_m(-1.19e-3, "presetter") == -1.19e-3
    for bad in (0.02, -0.011, math.nan, math.inf, "1"):
        with pytest.raises(ValueError, match=r"^presetter .* mm: expected a tool presetter reading within ±10 mm"):
            checked_tool_length_error_m(bad, "presetter")


def test_calibrate_robot_refuses_a_dataset(tmp_path: Path, capsys) -> None:
    out = tmp_path.parent / f"{tmp_path.name}-robot_calibration.json"  # beside the dataset, not in it
    assert main(["calibrate", "--robot", "--dataset", str(tmp_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robot --dataset" in err[0]
    assert not out.exists()
    # The simulated presetter has nothing to read in a dataset: the reading is the user's to give.
    assert main(["calibrate", "--robot", "--tool-presetter", "--dataset", str(tmp_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tool-length-error-mm" in err[0]
    assert not out.exists()


@pytest.mark.parametrize("value", ["0", "-0.1", "nan", "50"])
def test_calibrate_robot_refuses_a_bad_robot_accuracy_before_rendering(value: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "robot_calibration.json"
    assert main(["calibrate", "--robot", f"--robot-accuracy-mm={value}", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--robot-accuracy-mm" in err[0]
    assert not out.exists()


def test_the_prior_follows_the_stated_robot_accuracy_and_the_study_states_the_profiles_class() -> None:
    from dataclasses import replace

    from app.pipeline.robot_identification import DEFAULT_ROBOT_ACCURACY_MM, identification_prior
    from app.station.cell_errors import load_profile
    from app.study.trial import study_robot_accuracy_mm

    assert identification_prior(0.05) == pytest.approx(identification_prior() / 10.0)
    assert identification_prior().max() == pytest.approx(DEFAULT_ROBOT_ACCURACY_MM * 1e-3)
    with pytest.raises(ValueError, match="robot accuracy"):
        identification_prior(0.0)
    _, realistic = load_profile("realistic")
    assert study_robot_accuracy_mm(realistic) == realistic.robot_geometric_rms_mm == 0.05
    assert study_robot_accuracy_mm(replace(realistic, robot_geometric_rms_mm=0.5)) == 0.5
    assert study_robot_accuracy_mm(realistic.scaled(0.0)) == DEFAULT_ROBOT_ACCURACY_MM  # ideal: no class stated


def test_robot_calibration_file_is_loaded_and_bad_keys_are_named(tmp_path: Path) -> None:
    from vision.exceptions import CalibrationFileError

    good = {
        "format": "trimule-robot-calibration",
        "version": 1,
        "station": 0,
        "parameters": {"B1.z": {"value": 1e-4, "sigma": 2e-6, "unit": "m"}},
        "unidentifiable": [{"name": "L_t", "kind": "hand_eye", "reason": "..."}],
    }
    path = tmp_path / "rc.json"
    path.write_text(json.dumps(good))
    loaded = load_robot_calibration(path)
    assert loaded.delta[PARAMETER_NAMES.index("B1.z")] == 1e-4
    assert loaded.unidentifiable == ("L_t",)
    for broken, key in (
        ({**good, "format": "x"}, "format"),
        ({**good, "parameters": {"B9.z": {"value": 0.0, "sigma": 0.0}}}, "parameters.B9.z"),
        ({**good, "parameters": {"B1.z": {"value": "1", "sigma": 0.0}}}, "parameters.B1.z.value"),
        ({**good, "parameters": {"B1.z": {"value": 0.5, "sigma": 0.0}}}, "parameters.B1.z.value"),
        ({**good, "station": None}, "station"),
    ):
        path.write_text(json.dumps(broken))
        before = path.read_text()
        with pytest.raises(CalibrationFileError, match=key.replace(".", r"\.")):
            load_robot_calibration(path)
        assert path.read_text() == before
    with pytest.raises(CalibrationFileError, match="no such"):
        load_robot_calibration(tmp_path / "missing.json")
