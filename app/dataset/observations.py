"""The dataset folder as a source: its views as `app.pipeline.observation.Observation`s."""

from __future__ import annotations

from collections.abc import Sequence

from app.dataset.errors import DatasetError
from app.dataset.folder import Dataset, DatasetView
from app.pipeline.observation import Observation, camera_model
from robot.kinematics import JointState
from vision.camera import CameraModel


def dataset_camera(ds: Dataset) -> CameraModel | None:
    """The camera the dataset states (``camera``), or None."""
    if ds.camera is None:
        return None
    return camera_model(ds.camera.K, ds.camera.dist, ds.camera.width, ds.camera.height)


def _joint_state(view: DatasetView) -> JointState | None:
    """The view's ``joints`` as a whole joint state (the nominal FK's assembly mode), or None.
    Raises `DatasetError` naming the view when the struts do not assemble."""
    if view.joints is None:
        return None
    from robot.errors import RobotError
    from robot.kinematics import TriMule

    try:
        return TriMule().forward(view.joints)
    except RobotError as exc:
        raise DatasetError(f"views[{view.index}].joints: {exc}") from None


def observation(ds: Dataset, view: DatasetView, camera: CameraModel | None = None) -> Observation:
    """One view with its image read (RGB uint8; none for a pose-only view), the robot pose in B,
    and ``camera`` (default: the dataset's own). Raises `DatasetError` naming an unreadable image."""
    rgb = ds.image(view) if view.image is not None else None
    return Observation(
        rgb=rgb,
        depth=None,
        T_B_E=view.T_B_E,
        joints=_joint_state(view),
        camera=camera if camera is not None else dataset_camera(ds),
        frame=view.index,
        name=view.name,
        datum=view.datum,
        role=view.role,
        T_C_T=view.T_C_T,
        image_file=view.image.name if view.image is not None else None,
    )


def observations(
    ds: Dataset, views: Sequence[DatasetView] | None = None, camera: CameraModel | None = None
) -> list[Observation]:
    """`observation` of every view (default: all of the dataset's, in file order)."""
    return [observation(ds, v, camera) for v in (ds.views if views is None else views)]
