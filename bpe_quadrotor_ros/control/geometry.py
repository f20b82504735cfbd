"""Small geometry helpers: skew matrices, projectors, bearings, rotations and frame conversions.

All arrays are float64. Internal helpers trust their inputs (validation happens at the core's edge,
``control.validate``). Rotation matrices map body (FRD) vectors to world (NED): ``v_ned = R @ v_frd``.
"""

from __future__ import annotations

import math

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray

E3: FloatArray = np.array([0.0, 0.0, 1.0])
GRAVITY = 9.81  # [m/s^2], along +e3 in NED (CONTROL_SPEC conventions)

# ENU/FLU <-> NED/FRD (CONTROL_SPEC conventions): p_ned = A p_enu, R_ned_frd = A R_enu_flu B.
ENU_TO_NED: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD: FloatArray = np.diag([1.0, -1.0, -1.0])


def skew(w: FloatArray) -> FloatArray:
    """Skew-symmetric matrix ``[w]x`` of a (3,) vector, so that ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def projector(y: FloatArray) -> FloatArray:
    """Orthogonal projector ``P(y) = I - y y^T`` onto the plane normal to a unit (3,) vector."""
    return np.eye(3) - np.outer(y, y)


def bearing(p_ij: FloatArray) -> tuple[FloatArray, float]:
    """Bearing and distance of a relative position.

    Args:
        p_ij: (3,) relative position ``p_j - p_i`` [m, NED], non-zero.

    Returns:
        ``(g_ij, |p_ij|)``: unit (3,) bearing from i to j, and distance [m].
    """
    d = float(np.linalg.norm(p_ij))
    return p_ij / d, d


def wrap_angle(a: float) -> float:
    """Wrap an angle [rad] to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def yaw_of(R: FloatArray) -> float:
    """Yaw [rad] of a NED/FRD rotation matrix (ZYX Euler), positive from north towards east."""
    return math.atan2(R[1, 0], R[0, 0])


def euler_zyx(R: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a NED/FRD rotation matrix, ZYX convention (PX4's)."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def rot_x(a: float) -> FloatArray:
    """Rotation about x by a [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> FloatArray:
    """Rotation about y by a [rad] (the paper's ``R_y``)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> FloatArray:
    """Rotation about z by a [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotmat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Rotation matrix from ZYX Euler angles [rad]: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def quat_wxyz_to_rotmat(q: FloatArray) -> FloatArray:
    """Rotation matrix of a quaternion given as (w, x, y, z); normalised first."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_quat_wxyz(R: FloatArray) -> FloatArray:
    """Quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    return out if out[0] >= 0.0 else -out


def orthonormalize(R: FloatArray) -> FloatArray:
    """Nearest rotation matrix (polar decomposition via SVD); keeps integrated attitudes on SO(3)."""
    u, _, vt = np.linalg.svd(R)
    out: FloatArray = u @ vt
    if np.linalg.det(out) < 0.0:
        u[:, -1] = -u[:, -1]
        out = u @ vt
    return out


def enu_to_ned(v_enu: FloatArray) -> FloatArray:
    """Position or velocity vector(s) (..., 3) from ENU to NED: ``[y, x, -z]``."""
    v = np.asarray(v_enu, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(v_ned: FloatArray) -> FloatArray:
    """Position or velocity vector(s) (..., 3) from NED to ENU (the map is its own inverse)."""
    return enu_to_ned(v_ned)


def rot_enu_flu_to_ned_frd(R_enu_flu: FloatArray) -> FloatArray:
    """Attitude (3, 3) from REP 103 (ENU world, FLU body) to PX4's (NED world, FRD body)."""
    return ENU_TO_NED @ R_enu_flu @ FLU_TO_FRD


def rot_ned_frd_to_enu_flu(R_ned_frd: FloatArray) -> FloatArray:
    """Attitude (3, 3) from NED/FRD to ENU/FLU (inverse of :func:`rot_enu_flu_to_ned_frd`)."""
    return ENU_TO_NED @ R_ned_frd @ FLU_TO_FRD
