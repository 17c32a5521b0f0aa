"""Small rotation helpers (quaternions w, x, y, z) on top of MuJoCo's own conversions."""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class Pose:
    """A position (3,) and a unit quaternion (4,) in (w, x, y, z) order."""

    pos: np.ndarray
    quat: np.ndarray

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rot_from_quat(self.quat)
        T[:3, 3] = self.pos
        return T

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> "Pose":
        return cls(np.asarray(T[:3, 3], dtype=float).copy(), quat_from_rot(T[:3, :3]))


def rotz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_from_rot(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def rot_from_quat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def rotvec_from_rot(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, shape (3,)) of a rotation matrix."""
    q = quat_from_rot(R)
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def rot_from_rotvec(v: np.ndarray) -> np.ndarray:
    # The quaternion is formed here as mju_axisAngle2Quat forms it (the scalar norm equals
    # numpy's for a 3-vector, bit for bit): the scripted teacher calls this every 2 ms, and the
    # numpy temporaries around MuJoCo's call cost more than the rotation itself.
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.eye(3)
    s = math.sin(angle * 0.5)
    return rot_from_quat(np.array([math.cos(angle * 0.5), x / angle * s, y / angle * s, z / angle * s]))
