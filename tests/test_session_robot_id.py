"""Calibrate robot here (`app.session.robot_id`): the session identifies the robot at its station,
saves ``robot_calibration.json`` and compensates through it; the headless run prints its progress;
the refusals name what is missing and write nothing."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from fast_robot import FAST_TELEOP

from app.pipeline.robot_calibration import load_robot_calibration
from app.session import Session, StepError
from app.session.headless import run_workflow
from robot.identification.model import PARAMETER_NAMES

VIEWS = 16
"""Identification images (the product's default is 40): the fewest the step takes with test spots
(12, and up to 4 looks at the spots), for time."""


def _worst(session: Session) -> tuple[float, float]:
    """(worst-axis, worst in-plane x/y) hole error after compensation, mm, from the preview."""
    holes = session.results()["holes"]
    return max(max(h["after_mm"]) for h in holes), max(max(h["after_mm"][:2]) for h in holes)


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """A headless run with Calibrate robot here on an uncalibrated robot (0.5 mm RMS, station 1),
    the tool length from the station's presetter and the A axis' zero from test spots (`serve
    --headless --calibrate-robot --tool-presetter --test-spots`): (session, what it printed, the
    robot calibration file, the preview's figures)."""
    folder = tmp_path_factory.mktemp("robot_id")
    scenario = folder / "uncalibrated.toml"
    scenario.write_text('name = "u"\nstation = 1\nseed = 3\n[errors]\nprofile = "uncalibrated"\n')
    out = folder / "robot_calibration.json"
    session = Session(
        scenario=scenario,
        calibration_path=None,
        spacemouse=False,
        teleop_config=FAST_TELEOP,
        robot_calibration_path=out,
    )
    printed = io.StringIO()
    original = session.calibrate_robot
    session.calibrate_robot = lambda **kw: original(**{**kw, "views": VIEWS})  # the headless run's call, fewer views
    run_workflow(session, out=printed, calibrate_robot=True, tool_presetter=True, test_spots=True)
    session.calibrate_robot = original
    yield session, printed.getvalue(), out, _worst(session)
    session.close()


def test_headless_run_prints_the_progress_and_compensates_through_the_identified_robot(identified) -> None:
    session, printed, out, _ = identified
    lines = printed.splitlines()
    progress = [ln for ln in lines if ln.startswith("Calibrate robot here: view ")]
    from app.station.spots import MAX_ROUNDS

    assert len(progress) == VIEWS - 2 - MAX_ROUNDS  # one line per tour view (the spots' looks reserved)
    assert any(ln.startswith("Robot identified at S1:") and str(out) in ln for ln in lines)
    assert any("joints through the identified robot" in ln for ln in lines)
    loaded = load_robot_calibration(out)  # the file the CLI's compensate reads too
    assert loaded.station == 1 and set(loaded.T_B_T) == {0, 1}
    # The tool length is the presetter's reading (held in the fit); the A axis' zero the spots'.
    assert "zero.A" not in loaded.unidentifiable and "L_t" not in loaded.unidentifiable
    doc = json.loads(out.read_text())
    assert doc["parameters"]["L_t"]["source"] == "tool presetter"
    assert doc["parameters"]["zero.A"]["source"] == "test spots"
    assert set(doc["test_spots"]["correction"]) == {"zero.A"}
    assert loaded.delta[PARAMETER_NAMES.index("zero.A")] == doc["parameters"]["zero.A"]["value"] != 0.0
    assert any(ln.startswith("Calibrate robot here: test spot 0: centre") for ln in lines)
    assert any("the tool tip from test spots (zero.A" in ln for ln in lines if ln.startswith("Robot identified"))
    assert loaded.delta[PARAMETER_NAMES.index("L_t")] == doc["tool_length_error_m"] != 0.0
    assert any(ln.startswith("Calibrate robot here: tool presetter: the tool is") for ln in lines)
    assert any("the tool length from the presetter" in ln for ln in lines if ln.startswith("Robot identified"))
    status = session.status()
    assert status.robot_identified_at == 1 and status.steps["estimate"] and status.steps["preview"]
    assert "Robot identified at S1: Compensate goes through it." in session.steps_md()


def test_a_new_hand_eye_calibration_or_another_station_drops_it(identified) -> None:
    session, _, _, _ = identified
    if session.robot_id.identified is None:  # run after the comparison below (which drops it): again
        session.calibrate_robot(views=VIEWS, wait=True)
    session.move_to_station(2)
    assert session.robot_id.here() is None and session.status().robot_identified_at == 1
    assert "not used here" in session.steps_md()
    session.move_to_station(1)
    assert session.robot_id.here() is not None
    session.calibrate(wait=True)
    assert session.robot_id.identified is None and session.status().robot_identified_at is None


def test_identification_beats_the_nominal_robot_in_the_plate_plane(identified) -> None:
    session, _, _, (worst, in_plane) = identified
    # The same session without it: the datums estimated with the nominal robot.
    session.robot_id.forget()  # (the test above dropped it already, in file order)
    with pytest.raises(StepError) as refused:
        session.compensate()
    assert refused.value.missing == "estimate"
    session.set_deadman(True)
    for datum in (0, 1):
        session.select_datum(datum)
        session.guide_from_model()
        session.capture()
        session.estimate()
    session.compensate()
    worst_nominal, in_plane_nominal = _worst(session)
    # Measured (12 views, seed 3, S1, the tool length from the presetter): in the plane 0.207 mm
    # identified against 0.454 mm nominal; worst axis 0.207 against 0.454 mm, the depth 0.042 mm
    # (0.273 mm without the presetter: the tool length, which no camera sees). With the A axis'
    # zero from test spots too (16 views): 0.049 mm worst axis, in the plane.
    assert in_plane < 0.75 * in_plane_nominal
    assert worst < 0.7 * worst_nominal
    assert worst == in_plane  # the presetter took the depth out of the worst axis


def test_refusals_name_what_is_missing_and_write_nothing(tmp_path: Path) -> None:
    out = tmp_path / "robot_calibration.json"
    with Session(
        calibration_path=None, spacemouse=False, teleop_config=FAST_TELEOP, robot_calibration_path=out
    ) as session:
        with pytest.raises(StepError) as no_x:
            session.calibrate_robot(views=VIEWS, wait=True)
        assert no_x.value.missing == "calibration" and "Calibrate robot here" in str(no_x.value)
        for views in (5, 41, 12.5, "12"):
            with pytest.raises(StepError) as bad:
                session.calibrate_robot(views=views, wait=True)
            assert "Views" in str(bad.value)
        for accuracy in (0, -1, float("nan"), 11, "0.05", True):
            with pytest.raises(StepError) as bad:
                session.calibrate_robot(views=VIEWS, robot_accuracy_mm=accuracy, wait=True)
            assert bad.value.missing == "valid_robot_accuracy"
        for crafted in ("yes", 1, None):  # a checkbox sends True or False, nothing else
            with pytest.raises(StepError) as bad:
                session.calibrate_robot(views=VIEWS, tool_presetter=crafted, wait=True)
            assert bad.value.missing == "valid_tool_presetter" and "Tool presetter" in str(bad.value)
            with pytest.raises(StepError) as bad:
                session.calibrate_robot(views=VIEWS, test_spots=crafted, wait=True)
            assert bad.value.missing == "valid_test_spots" and "Test spots" in str(bad.value)
        with pytest.raises(StepError) as few:
            session.calibrate_robot(views=12, test_spots=True, wait=True)
        assert few.value.missing == "valid_test_spots" and "at least 16" in str(few.value)
        session.estop()
        with pytest.raises(StepError) as stopped:
            session.calibrate_robot(views=VIEWS, wait=True)
        assert stopped.value.missing == "estop_clear"
    assert not out.exists()
    calibration = tmp_path / "calibration.json"
    calibration.write_text("{}")
    with Session(
        calibration_path=calibration, spacemouse=False, teleop_config=FAST_TELEOP, robot_calibration_path=calibration
    ) as session:
        with pytest.raises(StepError) as clash:
            session.calibrate_robot(views=VIEWS, wait=True)
        assert clash.value.missing == "output_path"
    assert calibration.read_text() == "{}"


def test_calibrate_robot_flag_is_for_headless(capsys) -> None:
    from app.cli import main

    assert main(["serve", "--calibrate-robot", "--port", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--calibrate-robot is for --headless" in err[0]
    assert main(["serve", "--headless", "--tool-presetter"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tool-presetter is for --headless --calibrate-robot" in err[0]
    assert main(["serve", "--headless", "--test-spots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--test-spots is for --headless --calibrate-robot" in err[0]
