"""Camera mounting on the end-effector: ground truth of the simulated hardware.

``T_E_C_MOUNT`` is the pose of the camera frame C (OpenCV convention: z_C along the optical axis,
x_C right, y_C down in the image) in the end-effector frame E (tool tip, z_E along the tool axis),
as a 4x4 homogeneous transform in metres: ``p_E = T_E_C_MOUNT @ p_C``.

It is the simulator's *true* mounting: the scene (MuJoCo / viser) and the URDF place the camera
with it, and nothing else may use it. The measurement pipeline (hand-eye calibration, localisation)
must estimate this transform itself and never import it; tests may compare their estimate to it.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Translation of the camera origin in E, m.
T_E_C_TRANSLATION = (0.06, -0.05, -0.17)
#: Rotation of C relative to E, scipy ``from_euler("xyz", ..., degrees=True)`` (extrinsic x-y-z), deg.
T_E_C_EULER_XYZ_DEG = (1.5, -2.0, 0.8)


def _mount() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", T_E_C_EULER_XYZ_DEG, degrees=True).as_matrix()
    T[:3, 3] = T_E_C_TRANSLATION
    T.setflags(write=False)
    return T


#: 4x4 pose of the camera frame C in the end-effector frame E (read-only array), m.
T_E_C_MOUNT: np.ndarray = _mount()

__all__ = ["T_E_C_MOUNT", "T_E_C_TRANSLATION", "T_E_C_EULER_XYZ_DEG"]
