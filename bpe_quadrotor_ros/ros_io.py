"""The ROS boundary: message <-> numpy, REP 103 (ENU/FLU) <-> PX4 (NED/FRD), topic names, QoS profiles.

This is the only module that converts frames between ROS topics and the core. Motion-capture topics carry
REP 103 data (world ENU, body FLU); everything past this module is NED/FRD.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bpe_quadrotor_ros.control.geometry import (
    enu_to_ned,
    quat_wxyz_to_rotmat,
    rot_enu_flu_to_ned_frd,
    rot_ned_frd_to_enu_flu,
    rotmat_to_quat_wxyz,
)
from bpe_quadrotor_ros.control.validate import FloatArray

WORLD_FRAME = "world"  # REP 103 ENU world frame id of the motion-capture topics

# Motion-capture topics, one pair per vehicle id (the mock vehicle publishes them, as a real arena would).
POSE_TOPIC = "/vehicle{id}/mocap/pose"  # geometry_msgs/PoseStamped, ENU world / FLU body
TWIST_TOPIC = "/vehicle{id}/mocap/twist"  # geometry_msgs/TwistStamped, linear: ENU world, angular: FLU body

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


def pose_to_ned(msg: PoseStamped) -> tuple[FloatArray, FloatArray]:
    """PoseStamped (ENU/FLU) -> (position (3,) [m, NED], attitude (3, 3) FRD->NED)."""
    p = msg.pose.position
    q = msg.pose.orientation
    p_ned = enu_to_ned(np.array([p.x, p.y, p.z]))
    R = rot_enu_flu_to_ned_frd(quat_wxyz_to_rotmat(np.array([q.w, q.x, q.y, q.z])))
    return p_ned, R


def twist_to_ned(msg: TwistStamped) -> FloatArray:
    """TwistStamped linear velocity (ENU world) -> (3,) velocity [m/s, NED]."""
    v = msg.twist.linear
    return enu_to_ned(np.array([v.x, v.y, v.z]))


def bearing_to_ned(msg: Vector3Stamped) -> FloatArray:
    """Vector3Stamped unit bearing (ENU world) -> (3,) unit bearing [NED]."""
    b = msg.vector
    return enu_to_ned(np.array([b.x, b.y, b.z]))


def fill_pose(msg: PoseStamped, p_ned: FloatArray, R_ned_frd: FloatArray) -> PoseStamped:
    """Write a NED position and FRD->NED attitude into a PoseStamped in ENU/FLU; returns ``msg``."""
    p = enu_to_ned(p_ned)
    q = rotmat_to_quat_wxyz(rot_ned_frd_to_enu_flu(R_ned_frd))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(p[0]), float(p[1]), float(p[2])
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return msg


def fill_twist(msg: TwistStamped, v_ned: FloatArray, omega_frd: FloatArray) -> TwistStamped:
    """Write a NED velocity and FRD body rates into a TwistStamped (linear ENU, angular FLU); returns ``msg``."""
    v = enu_to_ned(v_ned)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = float(v[0]), float(v[1]), float(v[2])
    msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = (
        float(omega_frd[0]),
        float(-omega_frd[1]),
        float(-omega_frd[2]),
    )
    return msg
