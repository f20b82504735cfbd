"""The ROS boundary: message <-> numpy, REP 103 (ENU/FLU) <-> PX4 (NED/FRD), topic names, QoS profiles.

This is the only module that converts frames between ROS topics and the core. Motion-capture topics carry
REP 103 data (world ENU, body FLU); everything past this module is NED/FRD.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bpe_quadrotor_ros.control.geometry import (
    rot_rows_enu_flu_to_ned_frd,
    rotmat_rows_to_quat_wxyz,
)
from bpe_quadrotor_ros.control.validate import FloatArray

WORLD_FRAME = "world"  # REP 103 ENU world frame id of the motion-capture topics

# Motion-capture topics, one pair per vehicle id (the mock vehicle publishes them, as a real arena would).
POSE_TOPIC = "/vehicle{id}/mocap/pose"  # geometry_msgs/PoseStamped, ENU world / FLU body
TWIST_TOPIC = "/vehicle{id}/mocap/twist"  # geometry_msgs/TwistStamped, linear: ENU world, angular: FLU body
BEARING_TOPIC = "/vehicle{id}/bearing/vehicle{j}"  # geometry_msgs/Vector3Stamped, unit vector ENU world
VELOCITY_TOPIC = "/vehicle{id}/velocity"  # geometry_msgs/TwistStamped: a vehicle's own velocity broadcast, ENU

# Sensor data: newest sample wins, losing one is fine; depth 1 keeps latency low.
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
# Events every late joiner must see (formation start time, land-all): reliable and latched.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Lockstep answers (ros/lockstep.py): every one counts, a late-joining clock owner still gets the last ones.
LOCKSTEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Diagnostics and status streams.
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)


def topic_for(pattern: str, vehicle_id: int) -> str:
    """Expand a topic pattern such as ``/vehicle{id}/mocap/pose`` for one vehicle id."""
    return pattern.replace("{id}", str(vehicle_id))


def stamp_to_sec(stamp: TimeMsg) -> float:
    """builtin_interfaces/Time -> seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def sec_to_stamp(t: float) -> TimeMsg:
    """Seconds -> builtin_interfaces/Time."""
    sec = int(np.floor(t))
    return TimeMsg(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


# The conversions below run several times per control tick (and per mock publication). They work on the message's
# plain floats and build one array at the end: numpy's per-call cost is most of the work on 3-vectors and
# quaternions. The maps are those of control.geometry (docs/control.md#frames): p_ned = [p_enu.y, p_enu.x,
# -p_enu.z], R_ned_frd = A R_enu_flu B; results equal the numpy forms (enu_to_ned, quat_wxyz_to_rotmat,
# rot_enu_flu_to_ned_frd) to rounding.


def pose_to_ned(msg: PoseStamped) -> tuple[FloatArray, FloatArray]:
    """PoseStamped (ENU/FLU) -> (position (3,) [m, NED], attitude (3, 3) FRD->NED).

    The quaternion is normalised first; a zero or non-finite one gives a NaN attitude (the core rejects it).
    """
    p = msg.pose.position
    q = msg.pose.orientation
    return _pose_ned(p.x, p.y, p.z, q.w, q.x, q.y, q.z)


def _pose_ned(px: float, py: float, pz: float, qw: float, qx: float, qy: float,
              qz: float) -> tuple[FloatArray, FloatArray]:
    """An ENU position and FLU->ENU quaternion -> (position (3,) [m, NED], attitude (3, 3) FRD->NED).

    ``rot_rows_enu_flu_to_ned_frd(quat_wxyz_to_rotmat_rows(qw, qx, qy, qz))`` written out (the same operations in
    the same order, without the calls and intermediate tuples), and both arrays cut from one.
    """
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if n == 0.0:  # as numpy's 0/0: a NaN attitude
        n = math.nan
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    # the rows of R_enu_flu (control.geometry._unit_quat_rows), each product formed once; then A R B: rows 0 and 1
    # swapped, row 2 and columns 1 and 2 negated (control.geometry.rot_rows_enu_flu_to_ned_frd)
    xx, yy, zz, xy, xz, yz, xw, yw, zw = x * x, y * y, z * z, x * y, x * z, y * z, x * w, y * w, z * w
    a = np.array((
        py, px, -pz,
        2.0 * (xy + zw), -(1.0 - 2.0 * (xx + zz)), -(2.0 * (yz - xw)),
        1.0 - 2.0 * (yy + zz), -(2.0 * (xy - zw)), -(2.0 * (xz + yw)),
        -(2.0 * (xz - yw)), 2.0 * (yz + xw), 1.0 - 2.0 * (xx + yy),
    ), dtype=np.float64)
    return a[0:3], a[3:12].reshape(3, 3)


def twist_to_ned(msg: TwistStamped) -> FloatArray:
    """TwistStamped linear velocity (ENU world) -> (3,) velocity [m/s, NED]."""
    v = msg.twist.linear
    return np.array([v.y, v.x, -v.z], dtype=np.float64)


def bearing_to_ned(msg: Vector3Stamped) -> FloatArray:
    """Vector3Stamped unit bearing (ENU world) -> (3,) unit bearing [NED]."""
    b = msg.vector
    return np.array([b.y, b.x, -b.z], dtype=np.float64)


# Serialised (CDR) motion capture, as a subscription with ``raw=True`` takes it: the same maps on the same floats, read
# in one struct call instead of building the message's nested Python objects (most of a sample's cost when
# taken). Layout (XCDR1, what rmw_fastrtps writes): a 4-byte encapsulation header (byte 1: 1 little endian, 0 big),
# then the header (stamp sec int32, nanosec uint32, frame_id uint32 length with the NUL, the bytes), padding to 8
# bytes from the start of the payload, then the float64 fields in message order.
_STAMPED_HEAD = 12  # payload bytes before frame_id's characters: sec, nanosec, length
_POSE_LE, _POSE_BE = struct.Struct("<7d"), struct.Struct(">7d")
_TWIST_LE, _TWIST_BE = struct.Struct("<6d"), struct.Struct(">6d")
_U32_LE, _U32_BE = struct.Struct("<I"), struct.Struct(">I")
_STAMP_LE, _STAMP_BE = struct.Struct("<iI"), struct.Struct(">iI")


def stamp_of_cdr(data: bytes) -> float:
    """The header stamp [s] of a serialised ``*Stamped`` message (std_msgs/Header first: sec int32, nanosec uint32
    after the 4-byte CDR encapsulation). Raises ValueError on a truncated buffer."""
    try:
        sec, nsec = (_STAMP_LE if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    except (struct.error, IndexError) as exc:
        raise ValueError(f"malformed serialised message ({len(data)} bytes): {exc}") from None
    return sec + 1e-9 * nsec


def pose_cdr_to_ned(data: bytes) -> tuple[FloatArray, FloatArray]:
    """Serialised PoseStamped (ENU/FLU) -> (position (3,) [m, NED], attitude (3, 3) FRD->NED): :func:`pose_to_ned`
    of the message, bit for bit. Raises ValueError on a truncated buffer."""
    try:  # the float64 fields start after frame_id's characters, padded to 8 bytes from the payload's start
        little = data[1] == 1
        (length,) = (_U32_LE if little else _U32_BE).unpack_from(data, 4 + 8)
        start = 4 + _STAMPED_HEAD + length
        start += -(start - 4) % 8
        px, py, pz, qx, qy, qz, qw = (_POSE_LE if little else _POSE_BE).unpack_from(data, start)
    except (struct.error, IndexError) as exc:
        raise ValueError(f"malformed serialised message ({len(data)} bytes): {exc}") from None
    return _pose_ned(px, py, pz, qw, qx, qy, qz)


def twist_cdr_to_ned(data: bytes) -> FloatArray:
    """Serialised TwistStamped -> (3,) velocity [m/s, NED]: :func:`twist_to_ned` of the message, bit for bit."""
    try:  # as pose_cdr_to_ned
        little = data[1] == 1
        (length,) = (_U32_LE if little else _U32_BE).unpack_from(data, 4 + 8)
        start = 4 + _STAMPED_HEAD + length
        start += -(start - 4) % 8
        vx, vy, vz, _, _, _ = (_TWIST_LE if little else _TWIST_BE).unpack_from(data, start)
    except (struct.error, IndexError) as exc:
        raise ValueError(f"malformed serialised message ({len(data)} bytes): {exc}") from None
    return np.array((vy, vx, -vz), dtype=np.float64)


def fill_pose(msg: PoseStamped, p_ned: FloatArray, R_ned_frd: FloatArray) -> PoseStamped:
    """Write a NED position (3,) [m] and FRD->NED attitude (3, 3) into a PoseStamped in ENU/FLU; returns ``msg``."""
    x, y, z = np.asarray(p_ned, dtype=np.float64).tolist()
    rows = np.asarray(R_ned_frd, dtype=np.float64).tolist()
    qw, qx, qy, qz = rotmat_rows_to_quat_wxyz(rot_rows_enu_flu_to_ned_frd(rows))  # the map is its own inverse
    pos = msg.pose.position
    pos.x, pos.y, pos.z = y, x, -z
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = qw, qx, qy, qz
    return msg


def fill_bearing(msg: Vector3Stamped, g_ned: FloatArray) -> Vector3Stamped:
    """Write a unit bearing (3,) [NED] into a Vector3Stamped in ENU world (its header is the caller's); returns
    ``msg``."""
    x, y, z = np.asarray(g_ned, dtype=np.float64).tolist()
    v = msg.vector
    v.x, v.y, v.z = y, x, -z
    return msg


def fill_twist(msg: TwistStamped, v_ned: FloatArray, omega_frd: FloatArray) -> TwistStamped:
    """Write a NED velocity (3,) [m/s] and FRD body rates (3,) [rad/s] into a TwistStamped (linear ENU, angular FLU);
    returns ``msg``."""
    vx, vy, vz = np.asarray(v_ned, dtype=np.float64).tolist()
    wx, wy, wz = np.asarray(omega_frd, dtype=np.float64).tolist()
    lin, ang = msg.twist.linear, msg.twist.angular
    lin.x, lin.y, lin.z = vy, vx, -vz
    ang.x, ang.y, ang.z = wx, -wy, -wz
    return msg
