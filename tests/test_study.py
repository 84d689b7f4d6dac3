"""The Monte-Carlo study in reduced form: a few trials of one case. The figures come from
`trimule experiments --profile ... --json`; these tests check that the chain runs without the
truth on the REALISTIC profile through every method, that the M's do not change bit for bit when
the hidden mount, D and error draw change after capture (a leak of any would show), that the JSON
keeps DESIGN.md's keys (with ``p95_ci`` and ``diagnostics``), that failures are counted (never
dropped), that the stock baseline never borrows our detector, that the ChArUco intrinsics of the
tuned baseline are what a calibration should give, and that a Dask cluster runs the same trial
function with the same result."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from app.station import SimStation
from app.study.cell import Controller, build_station, load_levels
from app.study.methods import METHODS, CalibrationCaptures, MethodFailure, charuco_intrinsics
from app.study.summary import bootstrap_p95_ci, summarise
from app.study.trial import (
    Failure,
    Row,
    TrialSpec,
    capture_calibration,
    estimate_all,
    measure_trial,
    run_trial,
    score_trial,
)

METHOD_KEYS = (
    "ours",
    "ours_without_identification",
    "ours_tool_set",
    "ours_test_spot",
    "paper",
    "paper_calibrated_K",
    "opencv_stock",
    "opencv_tuned",
)

IDENTIFYING = ("ours", "ours_tool_set", "ours_test_spot")
"""The methods that identify the robot (their estimate is a commanded path, not an M)."""

IDENTIFICATION_VIEWS = 16
"""Ours' robot identification images per station in the sealed trial (the study's default is 40):
the fewest that leave the test spots their looks (`app.station.spots.MAX_ROUNDS`)."""

SHORT_TOUR = 12
"""The fewest identification images, for the ideal trials' time: too few for the test spots, so
``ours_test_spot`` fails there, by name (`test_a_trial_is_reproducible_and_ours_compensates`)."""


class TruthAccessed(AssertionError):
    pass


class Sealed:
    """Stands in for a ground-truth object: any use of it raises."""

    def __getattribute__(self, name: str):
        raise TruthAccessed(f"ground truth read during the measurement: .{name}")

    def __getitem__(self, key):
        raise TruthAccessed(f"ground truth read during the measurement: [{key!r}]")

    def __array__(self, *args, **kwargs):
        raise TruthAccessed("ground truth used as an array during the measurement")


def _ideal_spec(trial: int = 0, cases: tuple[str, ...] = ("case-c",)) -> TrialSpec:
    _, levels = load_levels("ideal")
    return TrialSpec(trial, 11, levels, cases, identification_views=SHORT_TOUR)


@functools.cache
def _ideal_trial(trial: int):
    """One run of ``_ideal_spec(trial)``, shared by the tests that compare a fresh run against it."""
    return run_trial(_ideal_spec(trial))


@pytest.fixture(scope="module")
def sealed_realistic() -> object:
    """One realistic trial (every error source, every method, an uncalibrated station) measured with
    `SimStation.truth` raising and the case truths replaced by `Sealed`; captures kept."""
    mp = pytest.MonkeyPatch()

    def no_truth(self):
        raise TruthAccessed("SimStation.truth() called during the measurement")

    mp.setattr(SimStation, "truth", no_truth)
    try:
        spec = TrialSpec(
            0,
            4,
            load_levels("realistic")[1],
            ("random-s1",),
            calibration_poses=12,
            identification_views=IDENTIFICATION_VIEWS,
        )
        measured = measure_trial(spec, truth_of=lambda sim: Sealed(), keep_captures=True)
    finally:
        mp.undo()  # the seal holds during the measurement only (the other tests may open the truth)
    return measured


def test_the_realistic_chain_runs_through_every_method_with_the_truth_sealed(sealed_realistic) -> None:
    m = sealed_realistic
    # every method produced an M (ours: the commanded path through the robot it identified at the
    # station) from the captures alone, with every error source on
    for method in (*METHOD_KEYS, "ours_single_view"):
        est = m.estimates[("random-s1", method)]
        assert not isinstance(est, Failure), f"{method}: {est}"
        assert np.asarray(est).shape == ((12, 4, 4) if method in IDENTIFYING else (4, 4))
    ident = m.views["random-s1"].identification
    assert not isinstance(ident, str) and ident.images <= IDENTIFICATION_VIEWS
    assert not isinstance(ident.spots, str) and ident.spots is not None and len(ident.spots.drilled) == 2
    assert len(m.calibration.board) >= 20  # the tuned baseline's ChArUco views were taken
    # ... and the seal is real: scoring, the only reader of the truth, trips it
    with pytest.raises(TruthAccessed):
        score_trial(m)


def test_changing_the_hidden_truth_after_capture_changes_no_m_bit(sealed_realistic, monkeypatch) -> None:
    """Counterfactual: another hidden mount X, another D, another error draw, everywhere a module
    holds one, after the captures were taken. The M's come from the captures alone, so every one
    must be the same to the bit; a method that read any hidden value would change."""
    import sys

    from app.station.cell_errors import draw_cell_errors as real_draw
    from robot.track import Deviation
    from vision.pose import pose_matrix

    m = sealed_realistic
    other_mount = pose_matrix(np.eye(3), np.array([0.005, -0.004, 0.003])) @ np.asarray(
        sys.modules["robot.camera_mount"].T_E_C_MOUNT
    )
    other_D = Deviation.from_mm_deg((9.0, -7.0, 3.0), (0.4, -0.2, 0.1))
    replacements = {
        "T_E_C_MOUNT": other_mount,
        "random_deviation": lambda *a, **k: other_D,
        "draw_cell_errors": lambda levels, seed: real_draw(levels, seed + 1),
    }
    patched = 0
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith(("app.", "robot.", "vision.")):
            continue
        for attr, value in replacements.items():
            if hasattr(module, attr):
                monkeypatch.setattr(module, attr, value)
                patched += 1
    assert patched >= 4  # the mount and the draws really were replaced where modules hold them
    fresh = CalibrationCaptures(m.calibration.hand_eye, m.calibration.board)  # no cached intrinsics
    again, _ = estimate_all(m.spec.methods, fresh, m.views)
    assert again.keys() == m.estimates.keys()
    for key, est in m.estimates.items():
        if isinstance(est, Failure):
            assert str(again[key]) == str(est), key
        else:
            assert np.array_equal(np.asarray(again[key]), np.asarray(est)), key


def test_charuco_intrinsics_recover_the_true_camera() -> None:
    """The tuned baseline's intrinsics: 24 ChArUco views through a realistic true camera; focal
    length within 0.1 %, principal point within 2 px (measured 0.02 %, 0.1 / 0.5 px, seed 5)."""
    from app.station.imaging import true_camera

    errors_levels = load_levels("realistic")[1]
    with build_station(errors_levels, 5) as sim:
        views = Controller(sim).capture_board_views()
        true = sim.truth().camera_true
    assert true == true_camera(sim.camera, sim.truth().errors.camera)
    cam, rms, used = charuco_intrinsics(views)
    assert used >= 20 and rms < 0.3, (used, rms)
    assert abs(cam.fx / true.fx - 1) < 1e-3 and abs(cam.fy / true.fy - 1) < 1e-3
    assert abs(cam.cx - true.cx) < 2.0 and abs(cam.cy - true.cy) < 2.0
    with pytest.raises(MethodFailure, match="too_few_board_views"):
        charuco_intrinsics(views[:19])


def test_bootstrap_interval_resamples_trials_and_brackets_the_p95() -> None:
    rng = np.random.default_rng(0)
    values = rng.exponential(0.05, 300)
    trials = np.repeat(np.arange(100), 3)
    lo, hi = bootstrap_p95_ci(values, trials)
    p95 = np.percentile(values, 95)
    assert lo < p95 < hi and hi - lo < p95
    # three identical values per trial are one observation, not three: the interval is wider
    one_each = np.repeat(values[:100], 3)
    lo1, hi1 = bootstrap_p95_ci(one_each, trials)
    lo2, hi2 = bootstrap_p95_ci(one_each, np.arange(300))
    assert hi1 - lo1 > hi2 - lo2


def test_a_trial_is_reproducible_and_ours_compensates() -> None:
    a, b = _ideal_trial(3), run_trial(_ideal_spec(3))
    assert [r.as_dict() for r in a.rows] == [r.as_dict() for r in b.rows]
    ours = [r for r in a.rows if r.method == "ours"][0]
    assert ours.failure is None and ours.hole_error_mm < 0.03  # measured 0.004-0.01 mm, ideal station
    assert {r.method for r in a.rows} == {*METHOD_KEYS, "ours_single_view"}
    spots = [r for r in a.rows if r.method == "ours_test_spot"][0]
    assert "12 identification images leave none for the test spots: they need 16" in spots.failure


def test_failures_are_counted_not_dropped() -> None:
    rows = [
        Row(0, "case-a", "opencv_stock", 0.2, 0.03),
        Row(1, "case-a", "opencv_stock", None, None, "measurement: grid_not_found: findCirclesGrid found no grid"),
        Row(2, "case-a", "opencv_stock", 0.4, 0.05),
    ]
    c = summarise(rows, ["opencv_stock"], ["case-a"])["opencv_stock"]["cases"]["case-a"]  # type: ignore[index]
    assert c["trials"] == 3 and c["failures"] == 1 and len(c["hole_error_mm"]["p95_ci"]) == 2
    assert c["failure_reasons"] == {"measurement: grid_not_found": 1}
    assert c["hole_error_mm"]["max"] == 0.4 and math.isclose(c["hole_error_mm"]["mean"], 0.3)


def test_stock_opencv_fails_on_its_own_and_never_uses_our_detector(monkeypatch) -> None:
    import vision.detect
    import vision.pose

    def ours_forbidden(*a, **k):
        raise AssertionError("the stock baseline called our detector")

    with build_station(load_levels("ideal")[1], 5) as sim:
        captures = capture_calibration(Controller(sim), 4, 5)
    monkeypatch.setattr(vision.detect, "detect_marker", ours_forbidden)
    monkeypatch.setattr(vision.pose, "detect_marker", ours_forbidden)
    stock = METHODS["opencv_stock"]
    cap = captures[-1]
    assert stock._points(cap).shape == (20, 2)  # a clean view: found by findCirclesGrid alone
    rgb = cap.rgb.copy()
    rgb[:, : rgb.shape[1] // 2] = 128  # half the frame blanked: the grid is gone
    cut = type(cap)(**{**cap.__dict__, "rgb": rgb})
    with pytest.raises(MethodFailure):
        stock._points(cut)


def test_tuned_centroids_agree_with_the_grid_on_a_clean_view() -> None:
    with build_station(load_levels("ideal")[1], 5) as sim:
        cap = capture_calibration(Controller(sim), 4, 5)[-1]
    grey = cv2.cvtColor(cap.rgb, cv2.COLOR_RGB2GRAY)
    found, raw = cv2.findCirclesGrid(grey, (5, 4), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    tuned = METHODS["opencv_tuned"]._points(cap)
    assert found
    # same circles, sub-pixel apart (the grid's own order may be the 180° twin)
    d = np.linalg.norm(tuned[:, None, :] - raw.reshape(-1, 2)[None, :, :], axis=2).min(axis=1)
    assert d.max() < 0.5


def _run_cli(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "app.cli", "experiments", *args]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout)


def test_reduced_study_writes_the_contract_keys(tmp_path) -> None:
    """One ideal trial through the CLI (the suite's time; the many-trial statistics are tested on
    rows above, `test_failures_are_counted_not_dropped` and the bootstrap tests)."""
    out = tmp_path / "study.json"
    proc = _run_cli(
        "--profile", "ideal", "--trials", "1", "--cases", "case-c", "--jobs", "1", "--budget-trials", "0",
        "--identification-views", str(SHORT_TOUR), "--json", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["profile"]["name"] == "ideal" and isinstance(doc["profile"]["errors"], dict)
    assert all(v == 0 for v in doc["profile"]["errors"].values())
    assert doc["trials"] == 1 and isinstance(doc["budget"], list)
    for method in METHOD_KEYS:
        c = doc["methods"][method]["cases"]["case-c"]
        for key in ("hole_error_mm", "orientation_error_deg"):
            assert set(c[key]) >= {"mean", "p95", "p95_ci", "max"}
        rows = [r for r in doc["rows"] if r["method"] == method]
        assert c["trials"] == len(rows) == 1
        assert c["failures"] == sum(r["failure"] is not None for r in rows)
    row = doc["rows"][0]
    assert set(row) >= {"trial", "case", "method", "hole_error_mm", "orientation_error_deg"}
    assert doc["methods"]["ours"]["cases"]["case-c"]["hole_error_mm"]["p95"] < 0.03
    assert [d["trial"] for d in doc["diagnostics"]["per_trial"]] == [0]
    assert doc["diagnostics"]["per_trial"][0]["robot_nonrigid_rms_mm"] == 0.0  # ideal: no robot error
    assert "paper, published (a)" in proc.stdout and "failed" in proc.stdout
    assert "1/1 done" in proc.stderr  # progress


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--trials", "3"], "--trials needs --profile"),
        (["--profile", "no-such-profile"], "no-such-profile"),
        (["--profile", "ideal", "--cases", "case-z"], "case-z"),
        (["--identification-views", "12"], "--identification-views needs --profile"),
    ],
)
def test_bad_study_arguments_are_refused_by_name(args, needle, capsys) -> None:
    from app.cli import main

    assert main(["experiments", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_a_dask_cluster_runs_the_same_trial_function() -> None:
    distributed = pytest.importorskip("distributed")
    from app.study.executors import open_executor, run_all

    spec = _ideal_spec(3)
    with distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=None) as cl:
        with open_executor(scheduler=cl.scheduler_address) as (executor, where):
            assert "dask" in where
            [remote] = run_all(executor, [spec], quiet=True)
    local = _ideal_trial(3)
    # Every method but the robot identification is bit-identical. The identification's
    # least_squares and SVD run in threaded BLAS, whose summation order follows the worker's thread
    # count (threads_per_worker=1 here), and the optimiser stops at its tolerance on a slightly
    # different path: measured 1.6e-8 (trial 1) and 3.5e-6 relative (trial 3, 3e-8 mm) on ours'
    # hole error, 4e-6 on its orientation; 1.9e-5 relative on ours_test_spot's 0.004 mm (8e-8 mm),
    # hence the absolute floor of 1e-6 mm / 1e-6 deg.
    for a, b in zip(remote.rows, local.rows, strict=True):
        if a.method not in IDENTIFYING:
            assert a.as_dict() == b.as_dict()
            continue
        assert (a.trial, a.case, a.failure) == (b.trial, b.case, b.failure)
        if a.failure is not None:  # ours_test_spot on the short tour: the same refusal
            continue
        assert math.isclose(a.hole_error_mm, b.hole_error_mm, rel_tol=1e-5, abs_tol=1e-6)
        assert math.isclose(a.orientation_error_deg, b.orientation_error_deg, rel_tol=1e-5, abs_tol=1e-6)
