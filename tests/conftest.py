"""Shared test set-up: offscreen MuJoCo must be chosen before mujoco is imported anywhere."""

from app.system.gl import ensure_gl_backend

ensure_gl_backend(required=False)  # the user's MUJOCO_GL, else the first backend that renders here (app.system.gl)

# The longest files first, so that the xdist workers (`make test`, one file each) finish together
# instead of one waiting alone on the browser walk at the end. Their order here is by measured time.
_LONGEST_FIRST = (
    "test_ui_browser.py",
    "test_study.py",
    "test_pipeline_dataset.py",
    "test_identification_cli.py",
    "test_experiments.py",
    "test_handeye_tabb.py",
    "test_real_corpus.py",
    "test_session_workflow.py",
    "test_ui_camera.py",
    "test_vision_selfcal.py",
    "test_selfcal_station.py",
    "test_station_export.py",
)


def pytest_collection_modifyitems(items) -> None:
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept otherwise
