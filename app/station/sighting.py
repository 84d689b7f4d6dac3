"""Where a marker is that the camera sees but cannot measure (cut by the frame, too small, ...).

A competent operator who sees part of the marker at the image border moves toward it. This is that
step, without a pose: the circles that are seen (`vision.detect.circle_groups`) give a pixel, the
ray through it from the camera centre is met with the plate's plane as the nominal model has it,
and that point is where to aim next. The plane is off by the station's deviation (up to a few cm
along its normal), so the point is off along the line of sight; aiming at it still brings the
marker toward the image centre, and an aim repeated from the new view converges on the marker.

Frames: B the controller's base, C the camera (OpenCV: z forward), T the marker (z into the
plate). Metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vision.camera import CameraModel
from vision.detect import circle_groups
from vision.marker import DEFAULT_LAYOUT, MarkerLayout


@dataclass(frozen=True)
class Sighting:
    """A marker seen in one image, located on the nominal plate plane.

    Attributes:
        p_B: (3,) the point of the plate plane on the ray through the seen circles' mean, in B, m.
        circles: how many circle-like blobs of that marker were seen.
        offset: distance of ``p_B`` from the expected datum position, m.
    """

    p_B: np.ndarray
    circles: int
    offset: float

    def aim(self, T_B_T: np.ndarray) -> np.ndarray:
        """``T_B_T`` (4x4, the guess the rays were met with) moved to the sighting: where to look next."""
        T = np.array(T_B_T, dtype=float)
        T[:3, 3] = self.p_B
        return T


def sight_marker(
    image: np.ndarray,
    camera: CameraModel,
    T_B_C: np.ndarray,
    T_B_T_plane: np.ndarray,
    *,
    p_B_expected: np.ndarray,
    radius: float = math.inf,
    layout: MarkerLayout = DEFAULT_LAYOUT,
) -> Sighting | None:
    """The seen marker nearest the expected datum position, located on a plate plane.

    Args:
        image: the camera's image (uint8 grey or RGB), described by ``camera``.
        camera: its intrinsics and distortion.
        T_B_C: the camera pose in B the image was taken from (controller pose @ calibrated X).
        T_B_T_plane: a marker pose in B whose x-y plane is the plate (the nominal datum, or the
            latest guess): the rays are met with it.
        p_B_expected: (3,) where the wanted datum is believed to be, in B: of several markers seen
            (a plate carries two), the one located nearest it is taken.
        radius: markers located farther than this from ``p_B_expected`` are not the wanted one, m.
        layout: the marker layout (its circle count sets the blob filter).

    Returns:
        The sighting, or None when no marker is seen, or none within ``radius`` on the plane.
    """
    T_B_C = np.asarray(T_B_C, dtype=float)
    plane = np.asarray(T_B_T_plane, dtype=float)
    p0, normal = plane[:3, 3], plane[:3, 2]
    centre_B = T_B_C[:3, 3]
    best: Sighting | None = None
    for group in circle_groups(image, layout):
        x, y = camera.normalise(group.mean(axis=0, keepdims=True))[0]
        ray_B = T_B_C[:3, :3] @ np.array([x, y, 1.0])
        along = float(normal @ ray_B)
        if abs(along) < 1e-9:
            continue  # a ray in the plate's plane never meets it
        t = float(normal @ (p0 - centre_B)) / along
        if t <= 0.0:
            continue  # the plane is behind the camera along this ray
        p_B = centre_B + t * ray_B
        offset = float(np.linalg.norm(p_B - np.asarray(p_B_expected, dtype=float)))
        if offset <= radius and (best is None or offset < best.offset):
            best = Sighting(p_B, len(group), offset)
    return best
