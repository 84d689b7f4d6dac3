"""The operator session without a browser: preconditions refuse and change nothing; the whole
workflow compensates to within ~3x of the measured hole errors; both datums of a plate fit one M;
auto-align is aligned only within its tolerance; results export as JSON, CSV and PNG; the log is
written atomically."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from fast_robot import FAST_TELEOP

from app.session import Session, StepError
from app.station import Scenario
from robot.track import PAPER_CASES

JOG_STEP_M = 0.02


def calibration_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One hand-eye calibration file per test run (`trimule calibrate`'s routine), shared by the
    session and browser tests."""
    from app.station.calibration import run_calibration

    path = tmp_path_factory.getbasetemp() / "trimule-calibration.json"
    if not path.exists():
        run_calibration(str(path), seed=0, poses=10)
    return path


def jog_into_view(session: Session, max_rounds: int = 20) -> None:
    """A scripted operator: follow the guidance line's suggested jogs until the marker is in view."""
    for _ in range(max_rounds):
        live = session.live_view()
        if live.in_view:
            return
        for sign, axis, mm in re.findall(r"([+-])([XY]) (\d+) mm", live.guidance_md):
            for _ in range(min(5, max(1, round(int(mm) / 20)))):
                session.jog_translate("XY".index(axis), (1.0 if sign == "+" else -1.0) * JOG_STEP_M)
        assert session.wait_until_still(), session.motion_md()
    raise AssertionError(f"marker never came into view: {live.guidance_md}")


@pytest.fixture(scope="module")
def cal_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return calibration_file(tmp_path_factory)


@pytest.fixture
def s1_session():
    """Station 1 (the datum starts outside the camera's view), case c, no calibration loaded."""
    sc = Scenario(name="case-c", station=1, seed=7, deviation=PAPER_CASES["case-c"])
    with Session(sc, calibration_path=None, spacemouse=False, teleop_config=FAST_TELEOP) as session:
        yield session


def _snapshot(session: Session) -> tuple:
    st = session.status()
    return (st.steps, st.calibration, st.station, session.results_json())


def test_missing_preconditions_refuse_and_change_nothing(s1_session: Session) -> None:
    s = s1_session
    before = _snapshot(s)
    cases = [
        (s.estimate, "capture"),
        (s.compensate, "estimate"),
        (s.preview, "compensation"),
        (s.auto_align, "calibration"),
        (s.add_views, "calibration"),
        (s.capture, "marker_in_view"),  # at home the S1 datum is outside the image
        (lambda: s.jog_translate(0, 0.01), "deadman"),
        (lambda: s.load_calibration("/nonexistent/calibration.json"), "calibration_file"),
        (lambda: s.set_deviation("typed values", translation_mm=(50, 0, 0), rotation_deg=(0, 0, 0)), "valid_deviation"),
        (s.results_csv, "preview"),
    ]
    for step, missing in cases:
        with pytest.raises(StepError) as info:
            step()
        assert info.value.missing == missing, (missing, str(info.value))
        assert str(info.value)  # a sentence for the operator
        assert _snapshot(s) == before
    s.set_deadman(True)
    s.estop()
    with pytest.raises(StepError, match="e-stop is latched") as info:
        s.jog_translate(0, 0.01)
    assert info.value.missing == "estop_clear"
    with pytest.raises(StepError):
        s.move_to_station(2)
    assert s.status().station == 1
    assert "e-stop reset" in s.reset_estop().lower()
    with pytest.raises(StepError, match="deadman"):  # a reset needs the enable pressed afresh
        s.jog_translate(0, 0.01)
    s.set_deadman(True)
    x0 = s.teleop.state().tool_tip_B[0]
    s.jog_translate(0, -0.01)
    assert s.wait_until_still()
    assert s.teleop.state().tool_tip_B[0] == pytest.approx(x0 - 0.01, abs=1e-6)


def test_workflow_compensates_and_exports(s1_session: Session, cal_path: Path, tmp_path: Path) -> None:
    s = s1_session
    s._log_path = tmp_path / "session-log.json"  # the optional atomic log
    assert "loaded" in s.load_calibration(cal_path)
    s.set_deadman(True)
    jog_into_view(s)
    assert "Captured" in s.capture()
    s.estimate()
    s.compensate()
    results = s.results()
    after = np.array([h["after_mm"] for h in results["holes"]])
    before = np.array([h["before_mm"] for h in results["holes"]])
    # Measured 0.048 mm (the capture where the jogs stop, at home's 12° tilt; 0.011 mm square-on from
    # the old vertical home), calibration seed 0. The measuring pose below does better (0.0073 mm).
    assert after.max() < 0.07, after
    assert before.max() > 1.0  # the deviation was real
    assert results["orientation_after_deg"] < 0.015
    assert set(s.preview_paths()[0]) == {"theoretical", "uncompensated", "compensated"}
    rows = list(csv.reader(io.StringIO(s.results_csv())))
    assert rows[0][0] == "hole" and len(rows) == 1 + 4 + 1
    assert float(rows[4][4]) == pytest.approx(after[3, 0], abs=1e-5)
    png = s.plot_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(s.results_json())
    assert doc["compensation"]["rms_mm"] < 0.01 and len(doc["holes"]) == 4
    log = json.loads(s._log_path.read_text())
    assert [e["step"] for e in log["events"]][-3:] == ["estimate", "compensate", "preview"]
    assert not list(tmp_path.glob(".session-log.json.*"))  # no temp file left behind
    # Auto-align brings the camera to the measuring pose (0.3 m, 30°), and measuring there holds.
    assert "Auto-align done" in s.auto_align(wait=True)
    T_C_T = s._estimate.measurement.pose.T_C_T  # the capture before alignment: at home's tool tilt
    assert math.degrees(math.acos(abs(T_C_T[2, 2]))) < 15.0  # measured 11.5 deg (home is tilted 12 deg)
    s.capture()
    s.estimate()
    tilt = math.degrees(s._estimate.measurement.pose.tilt_rad)
    assert 20.0 <= tilt <= 40.0
    s.compensate()
    assert max(max(h["after_mm"]) for h in s.results()["holes"]) < 0.02  # measured 0.0073 mm at the measuring pose


def _measure_datum(session: Session, datum: int) -> str:
    """Choose a datum, aim at it from the nominal model, auto-align, capture and estimate it."""
    session.select_datum(datum)
    session.guide_from_model()
    assert "Auto-align done" in session.auto_align(wait=True)
    assert f"datum {datum}" in session.capture()
    return session.estimate()


def _worst_after_mm(session: Session) -> float:
    return max(max(h["after_mm"]) for h in session.results()["holes"])


def test_two_datums_fit_one_m_and_a_station_move_clears_them(cal_path: Path) -> None:
    """Primary then secondary datum: one M over 40 circle centres, no worse than the primary alone;
    re-estimating a datum replaces it; another station starts with no datums."""
    sc = Scenario(name="case-a", station=0, seed=7, deviation=PAPER_CASES["case-a"])
    with Session(sc, calibration_path=cal_path, spacemouse=False, teleop_config=FAST_TELEOP) as s:
        s.set_deadman(True)
        with pytest.raises(StepError) as info:
            s.select_datum(2)
        assert info.value.missing == "valid_datum" and s.status().datum == 0
        with pytest.raises(StepError) as info:
            s.add_views()
        assert info.value.missing == "estimate"
        assert "datum 1 (secondary)" in _measure_datum(s, 0)  # the message offers the other datum
        assert "M from 1 datum (0 primary), 20 points" in s.compensate()
        single = _worst_after_mm(s)
        _measure_datum(s, 1)
        assert s.status().estimated_datums == (0, 1) and s.status().steps["compensate"] is False
        assert "M from 2 datums (0 primary, 1 secondary), 40 points" in s.compensate()
        fit, _ = s._compensation
        assert len(fit.distances) == 40
        two = _worst_after_mm(s)
        assert two <= single and two < 0.01, (single, two)  # measured 0.0138 mm alone, 0.0033 mm with both
        assert s.results()["orientation_after_deg"] < 0.0035  # measured 0.0011°
        doc = json.loads(s.results_json())
        assert doc["compensation"]["datums"] == [0, 1] and [e["datum"] for e in doc["estimates"]] == [0, 1]
        assert "40 points" in s.estimate_md() and s.estimate_md().count("Datum T in B") == 2
        # Add views: the robot takes more views of datum 1 and fuses them with its estimate, then
        # comes back; Compensate is to be run again.
        start = s.teleop.state().T_B_E
        message = s.add_views(wait=True)
        fused = s._estimates[1]
        assert "datum 1 (secondary) fused over" in message and fused.views >= 5, message
        assert np.allclose(s.teleop.state().T_B_E, start, atol=1e-6)
        assert s.status().steps["compensate"] is False and "fused over" in s.estimate_md()
        single_sigma = np.sqrt(np.diag(s._view_sets[1][0].covariance_B)[3:]).max()
        assert np.sqrt(np.diag(fused.covariance_B)[3:]).max() < single_sigma
        s.compensate()
        assert [e["views"] for e in s.results()["estimates"]] == [1, fused.views]
        assert _worst_after_mm(s) < 0.004  # measured 0.0011 mm (0.0065 mm with datum 1 from one view)
        s.capture()  # datum 1 again: its estimate is replaced, not added
        s.estimate()
        assert s.status().estimated_datums == (0, 1) and s._estimates[1].views == 1
        assert "M from 2 datums (0 primary, 1 secondary), 40 points" in s.compensate()
        s.move_to_station(3)
        assert s.status().estimated_datums == () and s.status().datum == 1  # the choice stays
        with pytest.raises(StepError) as info:
            s.compensate()
        assert info.value.missing == "estimate"


def _residual(message: str) -> tuple[float, float]:
    mm, deg = re.search(r"residual ([\d.]+) mm / ([\d.]+)°", message).groups()  # type: ignore[union-attr]
    return float(mm), float(deg)


def test_auto_align_is_aligned_only_within_tolerance(cal_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped early, auto-align reports its residual and is not aligned; run to the end, it is
    aligned and its residual is within `ALIGN_TOLERANCE`."""
    from app.session import ALIGN_TOLERANCE, guidance

    sc = Scenario(name="case-c", station=0, seed=7, deviation=PAPER_CASES["case-c"])
    with Session(sc, calibration_path=cal_path, spacemouse=False, teleop_config=FAST_TELEOP) as s:
        s.set_deadman(True)
        s.guide_from_model()  # aimed at the NOMINAL datum: D (5 mm, 0.5°) away from the measured one
        monkeypatch.setattr(guidance, "ALIGN_MAX_MOVES", 0)
        message = s.auto_align(wait=True)
        assert "NOT aligned" in message and not s.status().steps["align"], message
        mm, deg = _residual(message)
        assert mm > ALIGN_TOLERANCE[0] * 1e3 or deg > math.degrees(ALIGN_TOLERANCE[1]), message
        monkeypatch.setattr(guidance, "ALIGN_MAX_MOVES", 5)
        message = s.auto_align(wait=True)
        assert "Auto-align done" in message and s.status().steps["align"], message
        mm, deg = _residual(message)
        assert mm < ALIGN_TOLERANCE[0] * 1e3 and deg < math.degrees(ALIGN_TOLERANCE[1]), message


def test_deviation_choices_and_station_moves(s1_session: Session) -> None:
    s = s1_session
    assert "case-a" in s.set_deviation("case-a")
    assert s.status().scenario == "case-a"
    s.set_deviation("random (seeded)", seed=11)
    assert s.status().scenario == "random seed 11"
    s.set_deviation("typed values", translation_mm=(1.0, -2.0, 3.0), rotation_deg=(0.1, 0.2, -0.3))
    assert s.status().scenario.startswith("typed (1.00, -2.00, 3.00)")
    s.move_to_station(3)
    assert s.status().station == 3
    assert abs(s.datum_pose_W()[0, 3] - s.robot_drawing().T_W_B[0, 3]) < 0.5  # the S3 datum, beside the robot


# `trimule serve --headless` end to end: tests/test_pipeline_dataset.py (beside the dataset path).


def test_guide_backs_off_when_nothing_is_seen_and_gives_up_after_its_views(
    cal_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A view that shows nothing of the marker: Guide backs off to a farther square-on view, aims
    at what it sees there and hands auto-align a view it measures. With its views used up it
    refuses, naming what the last view showed."""
    from app.pipeline.datum import MEASURING_DISTANCE, MEASURING_TILT
    from app.session import guidance
    from app.station.planning import plan_look_at

    with Session(
        Scenario(name="g", station=2, seed=11), calibration_path=cal_path, spacemouse=False, teleop_config=FAST_TELEOP
    ) as s:
        s.set_deadman(True)
        monkeypatch.setattr(guidance, "GUIDE_MAX_VIEWS", 1)
        with pytest.raises(StepError) as info:
            s.guide_from_model()
        assert info.value.missing == "marker_in_view" and "after 1 view(s) (partial: " in str(info.value)
        monkeypatch.setattr(guidance, "GUIDE_MAX_VIEWS", 6)
        X, nominal = s._calibration_X(), s.T_B_T_nominal()
        away = nominal.copy()
        away[:2, 3] += (0.1, 0.2)  # plain plate there: no circle in view
        azimuth = guidance._align_azimuths(0)[0]
        plan = plan_look_at(away, MEASURING_DISTANCE, MEASURING_TILT, azimuth, X, C_previous=s.teleop.state().joints.C)
        s.set_gizmo_target(plan.T_B_E)
        assert s.wait_until_still(timeout=30.0), s.motion_md()
        assert "no_marker" in s.live_view().guidance_md
        assert s._search_marker(X, nominal, azimuth) == 3  # nothing, the farther view, the measuring view
        assert s.live_view().in_view
        # The e-stop stops Guide's motion: pressed while it moves to the other datum.
        s.select_datum(1)
        with ThreadPoolExecutor(max_workers=1) as pool:
            guided = pool.submit(s.guide_from_model)
            deadline = time.monotonic() + 30.0
            while not s.teleop.state().moving and not guided.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            s.estop()
            with pytest.raises(StepError) as info:
                guided.result(timeout=30.0)
        assert info.value.missing == "estop_clear" and "e-stop" in str(info.value)


def test_public_names_stay_importable_from_the_package() -> None:
    """`app.session` is a package of parts; everything callers import lives at its top level."""
    import app.session as pkg

    for name in pkg.__all__:
        assert getattr(pkg, name) is not None, name
    assert issubclass(pkg.StepError, Exception) and pkg.Session.__module__ == "app.session.core"
