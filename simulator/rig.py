"""The sensor rig: where each sensor sits on the robot (the static transforms of ``/tf_static``).

Each extrinsic is the pose of the sensor frame in ``base_link``: a translation (m) and a rotation
matrix (sensor -> base_link). ``velodyne`` and ``imu_link`` are aligned with ``base_link``
(x forward, y left, z up). ``camera_link`` also uses x forward, y left, z up, pitched down by
``CAMERA_PITCH_DEG``; the image's ``u`` axis runs along -y, ``v`` along -z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forestdata.geometry import matrix_to_quat

CAMERA_PITCH_DEG = 10.0


@dataclass(frozen=True)
class Extrinsic:
    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: np.ndarray  # (3, 3), child -> parent

    def quaternion(self) -> np.ndarray:
        """(w, x, y, z) of ``rotation``."""
        return matrix_to_quat(self.rotation)


def _pitch(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


VELODYNE = Extrinsic("base_link", "velodyne", (0.05, 0.0, 0.55), np.eye(3))
CAMERA = Extrinsic("base_link", "camera_link", (0.42, 0.0, 0.30), _pitch(CAMERA_PITCH_DEG))
IMU = Extrinsic("base_link", "imu_link", (0.0, 0.0, 0.10), np.eye(3))
EXTRINSICS = (VELODYNE, CAMERA, IMU)


def sensor_pose(
    base_p: np.ndarray, base_r: np.ndarray, ext: Extrinsic
) -> tuple[np.ndarray, np.ndarray]:
    """World pose of a sensor from world poses of base_link: positions (..., 3), rotations
    (..., 3, 3) sensor -> world."""
    t = np.asarray(ext.translation)
    p = base_p + np.einsum("...ij,j->...i", base_r, t)
    r = np.einsum("...ij,jk->...ik", base_r, ext.rotation)
    return p, r
