"""The simulated station (MuJoCo): scene, eye-in-hand rendering, ground truth, scenarios, export.

Public API (see each module's docstring for frames and units):

* `SimStation` - the scene; ``move_to(k, D)``, ``set_joints(js)``, ``set_tool_pose(tip, axis)``,
  ``capture()`` -> `Capture` (measurement side), ``truth()`` -> `GroundTruth` (scoring side).
* `StationThread` - a station owned by a dedicated render thread, for multi-threaded callers.
* `load_scenario` / `parse_scenario` -> `Scenario`; errors are `ScenarioError` (a `StationError`).
"""

from app.station.errors import ScenarioError, StationError
from app.station.scenario import CameraOptions, Scenario, ViewOptions, load_scenario, parse_scenario
from app.station.station import Capture, GroundTruth, SimStation, StationThread, marker_poses_W

__all__ = [
    "CameraOptions",
    "Capture",
    "GroundTruth",
    "Scenario",
    "ScenarioError",
    "SimStation",
    "StationError",
    "StationThread",
    "ViewOptions",
    "load_scenario",
    "marker_poses_W",
    "parse_scenario",
]
