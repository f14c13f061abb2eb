"""Rigid transforms as 4x4 numpy matrices.

Convention: `T_a_b` maps coordinates in frame b to frame a, `p_a = T_a_b @ p_b`. Quaternions are (x, y, z, w),
as in ROS and TUM files.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 transform from a 3x3 rotation matrix and a translation in metres."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of one (4, 4) or a stack (..., 4, 4) of rigid transforms."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T, dtype=float)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply one 4x4 transform to (N, 3) points, or (N, 4, 4) transforms to (N, 3) points one to one."""
    if T.ndim == 2:
        return points @ T[:3, :3].T + T[:3, 3]
    return np.einsum("nij,nj->ni", T[:, :3, :3], points) + T[:, :3, 3]


def from_quaternion(translation: np.ndarray, quaternion_xyzw: np.ndarray) -> np.ndarray:
    """4x4 (or (N, 4, 4)) transform from translation(s) and quaternion(s) in (x, y, z, w) order."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    t = np.asarray(translation, dtype=float)
    R = Rotation.from_quat(q).as_matrix()
    T = np.zeros(q.shape[:-1] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def to_quaternion(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation, quaternion_xyzw) of one or a stack of 4x4 transforms; w >= 0."""
    q = Rotation.from_matrix(T[..., :3, :3]).as_quat()
    q = np.where(q[..., 3:4] < 0, -q, q)
    return T[..., :3, 3].copy(), q


def rotation_angle_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle of the relative rotation between two transforms, degrees."""
    R = T_a[:3, :3].T @ T_b[:3, :3]
    return float(np.degrees(Rotation.from_matrix(R).magnitude()))


def euler_deg(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """3x3 rotation from roll/pitch/yaw in degrees (extrinsic x, then y, then z)."""
    return Rotation.from_euler("xyz", [roll, pitch, yaw], degrees=True).as_matrix()


# Fixed axis change from the Ouster sensor frame (x forward, y left, z up) to an OpenCV camera looking along
# the LiDAR's +x (x right, y down, z forward).
R_CAMERA_LIDAR_NOMINAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
