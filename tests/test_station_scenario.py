"""Scenario files: valid ones load; unknown keys, wrong types, out-of-bound deviations are refused
with a message naming the key, and `trimule render` then writes nothing."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from app.station import ScenarioError, load_scenario, render_scenario
from robot.errors import ParameterError

GOOD = """\
name = "case-c"
station = 1
seed = 7
[deviation]
translation_mm = [5.0, 5.0, 5.0]
rotation_deg = [0.0, 0.5, 0.5]
[camera]
noise_sigma = 1.5
[views]
count = 10
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_design_md_example_loads(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, GOOD))
    assert (sc.name, sc.station, sc.seed, sc.views.count) == ("case-c", 1, 7, 10)
    assert sc.camera.noise_sigma == 1.5 and sc.camera.sensor(sc.seed).noise_sigma == 1.5
    assert sc.deviation is not None
    assert sc.deviation.translation == pytest.approx((0.005, 0.005, 0.005))
    assert (sc.deviation.beta, sc.deviation.gamma) == pytest.approx((math.radians(0.5), math.radians(0.5)))
    assert sc.deviation_for() is sc.deviation


def test_missing_deviation_uses_the_seeded_model(tmp_path: Path) -> None:
    a = load_scenario(_write(tmp_path, "seed = 3\n[views]\ncount = 2\n"))
    assert a.deviation is None and a.name == "scenario"
    assert a.deviation_for() == a.deviation_for() and a.deviation_for().translation != (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (GOOD + "colour = 'red'\n", "colour"),
        (GOOD.replace("noise_sigma = 1.5", "noise_sigma = 1.5\nnoise = 2"), "camera.noise"),
        (GOOD.replace("noise_sigma = 1.5", 'noise_sigma = "high"'), "camera.noise_sigma"),
        (GOOD.replace("count = 10", "count = 2.5"), "views.count"),
        (GOOD.replace("station = 1", "station = true"), "station"),
        (GOOD.replace("station = 1", "station = 9"), "station"),
        (GOOD.replace("[0.0, 0.5, 0.5]", "[0.0, 3.0, 0.5]"), "deviation.rotation_deg[1]"),
        (GOOD.replace("[5.0, 5.0, 5.0]", "[5.0, 5.0, 25.0]"), "deviation.translation_mm[2]"),
        (GOOD.replace("[5.0, 5.0, 5.0]", '[5.0, "a", 5.0]'), "deviation.translation_mm[1]"),
        (GOOD.replace("[5.0, 5.0, 5.0]", "[5.0, 5.0]"), "deviation.translation_mm"),
        (GOOD.replace("noise_sigma = 1.5", "noise_sigma = -1"), "camera.noise_sigma"),
        (GOOD + "[views.extra]\nx = 1\n", "views.extra"),
    ],
)
def test_bad_files_name_the_key_and_write_nothing(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text)
    out = tmp_path / "out"
    with pytest.raises(ScenarioError) as info:
        render_scenario(path, out, progress=None)
    message = str(info.value)
    assert f"{key}:" in message or f"{key} =" in message, message
    assert str(path) in message
    assert isinstance(info.value, ParameterError)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.toml"]


def test_unreadable_and_invalid_toml_are_scenario_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(_write(tmp_path, "name = \n"))
