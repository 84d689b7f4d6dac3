"""`trimule calibrate --robot --dataset DIR --calibration FILE`: the robot identified from a
dataset's views with ``joints`` (the controller's joint values). The dataset is written from the
simulated station's own identification tour (profile `uncalibrated`, station 0), so the dataset
route must reproduce the in-station fit; bad views and files are refused by name."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.pipeline.robot_calibration import load_robot_calibration

VIEWS = 16
"""Identification images in the dataset (2 locating + 14 D-optimal)."""


class _Recorder:
    """A `PosingCell` over the simulated station that keeps every capture with its joints."""

    def __init__(self, sim) -> None:
        self._sim = sim
        self.taken: list[tuple[object, object]] = []

    @property
    def robot(self):
        return self._sim.robot

    @property
    def joints(self):
        return self._sim.joints

    def set_joints(self, joints) -> None:
        self._sim.set_joints(joints)

    def capture(self):
        capture = self._sim.capture()
        self.taken.append((capture, self._sim.joints))
        return capture


@pytest.fixture(scope="module")
def tour(tmp_path_factory):
    """(folder, dataset dir, calibration file, the in-station fit of the same views)."""
    from app.dataset.writer import save_observations
    from app.pipeline.observation import Observation
    from app.station.cell_errors import draw_cell_errors
    from app.station.identify import capture_identification_views, uncalibrated_levels
    from app.station.station import SimStation
    from vision.handeye import load_calibration
    from vision.marker import DEFAULT_LAYOUT, scaled_layout

    folder = tmp_path_factory.mktemp("ident_ds")
    scenario = folder / "uncalibrated.toml"
    scenario.write_text('name = "u"\nstation = 0\nseed = 0\n[errors]\nprofile = "uncalibrated"\n')
    calibration = folder / "calibration.json"
    assert main(["calibrate", "--scenario", str(scenario), "--out", str(calibration)]) == 0
    cal = load_calibration(calibration)
    camera = cal.camera
    layout = scaled_layout(DEFAULT_LAYOUT, cal.target_scale)
    with SimStation(0, seed=0, errors=draw_cell_errors(uncalibrated_levels(), 0)) as sim:
        cell = _Recorder(sim)
        ident = capture_identification_views(cell, 0, cal.X, camera, layout=layout, count=VIEWS)
    used = {tuple(np.round(v.q, 12)): v for v in ident.views}
    observations = []
    for capture, joints in cell.taken:
        view = used.get(tuple(np.round(joints.actuated, 12)))
        if view is None:
            continue  # refused by the detector in the station too
        observations.append(
            Observation(
                rgb=capture.rgb,
                depth=None,
                T_B_E=capture.T_B_E,
                joints=joints,
                camera=capture.camera,
                name=view.name,
                datum=view.datum,
                role="identification",
            )
        )
    dataset = folder / "dataset"
    save_observations(dataset, observations, name="identification tour", source="simulated station 0, seed 0")
    return folder, dataset, calibration, ident, cal


def test_dataset_route_reproduces_the_in_station_fit(tour, capsys) -> None:
    from app.pipeline.robot_identification import dataset_identifiable, fit_identification
    from robot.identification.model import PARAMETER_NAMES

    folder, dataset, calibration, ident, cal = tour
    out = folder / "robot_calibration.json"
    assert main(["calibrate", "--robot", "--dataset", str(dataset), "--calibration", str(calibration),
                 "--out", str(out)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert f"over {len(ident.views)} views" in printed and f"wrote {out}" in printed
    doc = json.loads(out.read_text())
    loaded = load_robot_calibration(out)
    assert loaded.station == 0 and set(loaded.T_B_T) == {0, 1}
    # The reduction of the views taken, not of the station's whole candidate set; near its
    # tolerance a pivot can go either way with the last bits of the FK, so the in-station fit
    # below takes the file's set.
    identifiable = tuple(doc["parameters"])
    assert abs(len(identifiable) - len(dataset_identifiable(ident.views, 2).identifiable)) <= 2
    assert {"L_t", "zero.A"} <= set(loaded.unidentifiable)
    assert all(len(v["joints"]) == 5 for v in doc["views_used"])
    # The same pixels (PNG is lossless) and joints: the same estimate, to the optimiser's tolerance.
    in_station = fit_identification(ident.views, identifiable, cal.X, ident.datums_B, cal.camera)
    i = [PARAMETER_NAMES.index(n) for n in identifiable]
    np.testing.assert_allclose(loaded.delta[i], in_station.delta[i], atol=2e-6)
    for k in (0, 1):
        np.testing.assert_allclose(loaded.T_B_T[k], in_station.T_B_T[k], atol=2e-6)


def test_bad_views_and_files_are_refused_by_name(tour, tmp_path: Path, capsys) -> None:
    _, dataset, calibration, _, _ = tour

    def run(ds: Path, out: Path, *extra: str) -> str:
        code = main(["calibrate", "--robot", "--dataset", str(ds), "--calibration", str(calibration),
                     "--out", str(out), *extra])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1
        return err[0]

    def variant(name: str, edit) -> Path:
        ds = tmp_path / name
        shutil.copytree(dataset, ds)
        doc = json.loads((ds / "dataset.json").read_text())
        edit(doc["views"])
        (ds / "dataset.json").write_text(json.dumps(doc))
        return ds

    out = tmp_path / "robot_calibration.json"
    before = calibration.read_bytes()
    assert "--calibration" in run(dataset, calibration)  # the output would overwrite an input
    assert calibration.read_bytes() == before
    assert "--dataset" in run(dataset, dataset / "robot_calibration.json")
    assert "needs at least 12" in run(variant("few", lambda vs: [v.pop("joints") for v in vs[11:]]), out)
    degrees = variant("deg", lambda vs: vs[3]["joints"].__setitem__(4, 200.0))
    assert "views[3].joints" in run(degrees, out) and "degrees" in run(degrees, out)

    def shift(vs):
        vs[5]["joints"][0] += 0.01  # a strut 10 mm off its pose

    assert "differ by" in run(variant("mismatch", shift), out)
    assert "datum" in run(variant("nodatum", lambda vs: vs[2].pop("datum")), out)
    assert not out.exists()
    # Without --calibration the dataset route says what it needs.
    assert main(["calibrate", "--robot", "--dataset", str(dataset), "--out", str(out)]) == 2
    assert "--calibration" in capsys.readouterr().err and not out.exists()


def test_a_presetter_reading_is_held_in_the_model(tour, tmp_path: Path, capsys) -> None:
    from robot.identification.model import PARAMETER_NAMES

    _, dataset, calibration, _, _ = tour
    out = tmp_path / "robot_calibration.json"
    args = ["calibrate", "--robot", "--dataset", str(dataset), "--calibration", str(calibration), "--out", str(out)]
    assert main([*args, "--tool-length-error-mm", "0.8"]) == 0
    capsys.readouterr()
    doc = json.loads(out.read_text())
    loaded = load_robot_calibration(out)
    assert doc["tool_length_error_m"] == pytest.approx(8e-4)
    assert loaded.delta[PARAMETER_NAMES.index("L_t")] == pytest.approx(8e-4)  # compensate goes through it
    assert "L_t" not in loaded.unidentifiable and "zero.A" in loaded.unidentifiable
    for bad in (["--tool-length-error-mm", "20"], ["--tool-length-error-mm", "nan"]):
        again = tmp_path / "again.json"
        assert main([*args[:-1], str(again), *bad]) == 2
        assert "--tool-length-error-mm" in capsys.readouterr().err and not again.exists()
    assert main(["calibrate", "--tool-length-error-mm", "0.8", "--out", str(tmp_path / "c.json")]) == 2
    assert "--robot --dataset" in capsys.readouterr().err
