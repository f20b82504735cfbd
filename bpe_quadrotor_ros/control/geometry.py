"""Small geometry helpers: skew matrices, projectors, bearings, rotations and frame conversions.

All arrays are float64. Internal helpers trust their inputs (validation happens at the core's edge,
``control.validate``). Rotation matrices map body (FRD) vectors to world (NED): ``v_ned = R @ v_frd``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray

Vec3 = tuple[float, float, float]
Rows3 = tuple[Vec3, Vec3, Vec3]
"""A 3x3 matrix as three row tuples of plain floats: the form of the per-tick fast paths (numpy's per-call cost
dominates on 3-vectors and 3x3 matrices, so the ROS boundary converts in floats and builds one array at the end)."""

_FLOAT64 = np.dtype(np.float64)
E3: FloatArray = np.array([0.0, 0.0, 1.0])
GRAVITY = 9.81  # [m/s^2], along +e3 in NED (docs/control.md#frames)

# ENU/FLU <-> NED/FRD (docs/control.md#frames): p_ned = A p_enu, R_ned_frd = A R_enu_flu B.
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
    # plain floats: a norm and three divisions cost less than numpy's per-call overhead on a 3-vector
    a = p_ij if type(p_ij) is np.ndarray and p_ij.dtype is _FLOAT64 else np.asarray(p_ij, dtype=np.float64)
    x, y, z = a.tolist()
    d = math.sqrt(x * x + y * y + z * z)
    if d == 0.0:  # as numpy's 0/0: NaN bearing (callers reject it), never ZeroDivisionError
        return np.full(3, math.nan), d
    return np.array([x / d, y / d, z / d]), d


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


def _unit_quat_rows(w: float, x: float, y: float, z: float) -> Rows3:
    """Rotation matrix rows of a unit quaternion (w, x, y, z), in floats (the one copy of the formula)."""
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def quat_wxyz_to_rotmat(q: FloatArray) -> FloatArray:
    """Rotation matrix of a quaternion given as (w, x, y, z); normalised first."""
    w, x, y, z = (q / np.linalg.norm(q)).tolist()
    return np.array(_unit_quat_rows(w, x, y, z))


def quat_wxyz_to_rotmat_rows(w: float, x: float, y: float, z: float) -> Rows3:
    """Plain-float :func:`quat_wxyz_to_rotmat` of a quaternion (w, x, y, z), normalised first; rows of R.

    Equal to it to rounding (the norm is summed in another order). A zero quaternion gives NaN rows, as numpy's 0/0.
    """
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        n = math.nan
    return _unit_quat_rows(w / n, x / n, y / n, z / n)


def rotmat_rows_to_quat_wxyz(R: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """Plain-float :func:`rotmat_to_quat_wxyz`: quaternion (w, x, y, z), w >= 0, of a 3x3 matrix given as rows."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def rotmat_to_quat_wxyz(R: FloatArray) -> FloatArray:
    """Quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    return np.array(rotmat_rows_to_quat_wxyz(np.asarray(R, dtype=np.float64).tolist()))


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


def rot_rows_enu_flu_to_ned_frd(R: Sequence[Sequence[float]]) -> Rows3:
    """Plain-float :func:`rot_enu_flu_to_ned_frd` on rows: ``A R B`` swaps rows 0 and 1, negates row 2 (A) and
    negates columns 1 and 2 (B). The map is its own inverse, so it also takes NED/FRD rows to ENU/FLU."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    return (r10, -r11, -r12), (r00, -r01, -r02), (-r20, r21, r22)
