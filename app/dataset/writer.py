"""Observations out as a dataset folder (`trimule-dataset/1`): what a session captured, kept so the
dataset commands can take it through the same pipeline (`serve --headless --save-dataset DIR`).

Images as lossless PNG, robot poses as 4x4 matrices in metres at full precision (JSON floats
round-trip exactly), the source's camera marked ``nominal`` (the datasheet values the session
started from, which ``calibrate --dataset`` refines), every view with its ``name``, ``datum`` and
``role``. Nothing of the simulator's truth is written.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from app.dataset.errors import DatasetError
from app.dataset.folder import FORMAT, write_dataset
from app.pipeline.observation import Observation


def save_observations(
    out_dir: str | os.PathLike[str],
    observations: Sequence[Observation],
    *,
    name: str,
    source: str,
    overwrite: bool = False,
) -> Path:
    """Write ``observations`` (each with an image and the same camera) as a dataset folder, atomically.

    Raises:
        DatasetError: no observations, a view without image or camera, or views of several
            cameras; or the folder cannot be written (`app.dataset.folder.replace_folder`).
    """
    if not observations:
        raise DatasetError(f"{out_dir}: no views to save")
    camera = observations[0].camera
    images: dict[str, bytes] = {}
    views = []
    for k, obs in enumerate(observations):
        if obs.rgb is None or obs.camera is None:
            raise DatasetError(f"{obs.name or k}: a view without image or camera cannot be saved")
        if obs.camera != camera:
            raise DatasetError(f"{obs.name or k}: the views were taken with different cameras")
        file = f"{obs.role or 'view'}{obs.datum if obs.datum is not None else ''}_{k:03d}.png"
        ok, png = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(obs.rgb), cv2.COLOR_RGB2BGR))
        if not ok:
            raise DatasetError(f"{file}: PNG encoding failed")
        images[file] = png.tobytes()
        view = {
            "image": file,
            "name": obs.name or file,
            "robot_pose": {"notation": "matrix", "value": np.asarray(obs.T_B_E, dtype=float).tolist()},
        }
        if obs.datum is not None:
            view["datum"] = int(obs.datum)
        if obs.role is not None:
            view["role"] = obs.role
        if obs.joints is not None:  # the controller's actuated joints, m and rad (units "m")
            view["joints"] = [float(x) for x in obs.joints.actuated]
        views.append(view)
    doc = {
        "format": FORMAT,
        "name": name,
        "source": source,
        "units": "m",
        "camera": {
            "K": camera.K.tolist(),
            "dist": list(camera.dist),
            "width": camera.width,
            "height": camera.height,
            "nominal": True,
        },
        "target": {"kind": "trimule-marker"},
        "views": views,
    }
    return write_dataset(out_dir, doc, images, overwrite=overwrite)
