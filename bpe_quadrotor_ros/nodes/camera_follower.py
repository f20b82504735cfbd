"""What a vehicle node adds for camera bearings: its own velocity broadcast and the view-keeping yaw reference.

* Every vehicle (leader and followers) publishes, each tick, the velocity it flies on (its own estimate) on
  ``velocity_topic`` (geometry_msgs/TwistStamped, linear ENU, stamped with the tick); a follower with measured
  bearings forms ``v_ij = v_j - v_i`` from the neighbour's broadcast and its own estimate (nodes/measurements.py),
  never from the neighbour's motion capture.
* With the experiment's ``cameras.yaw_gain`` > 0, a follower's yaw reference comes from
  :func:`~bpe_quadrotor_ros.control.view_yaw.view_yaw` (keep the neighbours in the first camera's view) and its yaw
  gain is ``cameras.yaw_gain``; the thrust direction does not depend on yaw (docs/cameras.md).
* Measured bearings count for staleness from READY on (:data:`BEARING_PHASES`): on the floor, and while climbing,
  a neighbour may hide another (the paper's spawn row stands the leader between the followers).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node

from bpe_quadrotor_ros.config.schema import CameraConfig
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.control.view_yaw import view_yaw
from bpe_quadrotor_ros.ros.io import SENSOR_QOS, fill_twist, sec_to_stamp
from bpe_quadrotor_ros.supervision.mission import Phase

BEARING_PHASES = frozenset({Phase.READY, Phase.OFFBOARD, Phase.FORMATION})
_ZERO3 = (0.0, 0.0, 0.0)


class VelocityBroadcast:
    """Publishes this vehicle's own velocity estimate every tick."""

    def __init__(self, node: Node, topic: str) -> None:
        self._pub = node.create_publisher(TwistStamped, topic, SENSOR_QOS)
        self._msg = TwistStamped()
        self._msg.header.frame_id = "world"

    def publish(self, now: float, v_ned: FloatArray | None) -> None:
        """Publish ``v_ned`` (3,) [m/s, NED] stamped ``now`` [s, node clock]; nothing before the first estimate."""
        if v_ned is None:
            return
        self._msg.header.stamp = sec_to_stamp(now)
        self._pub.publish(fill_twist(self._msg, v_ned, _ZERO3))  # type: ignore[arg-type]


class ViewYawPolicy:
    """The follower's yaw reference and gain under the experiment's ``cameras`` section (off: unchanged)."""

    def __init__(self, cameras: CameraConfig) -> None:
        self.on = cameras.enabled and cameras.yaw_gain > 0.0
        self.compensate = cameras.enabled and cameras.latency_compensation
        self.predict_max_s = float(cameras.predict_max_s)
        self.gain = float(cameras.yaw_gain)
        self._camera_yaw = math.radians(cameras.mounts[0][0])
        self._hfov = math.radians(cameras.hfov_deg)
        self._margin = math.radians(cameras.yaw_margin_deg)

    def law_bearings(self, g: FloatArray, ages: FloatArray | None, v_ij: FloatArray,
                     p_ij_star: FloatArray) -> FloatArray:
        """The bearings the law flies on: the measured ones carried forward from their image time to now
        (:func:`predicted_bearings` with ``after_s`` 0) while :attr:`compensate`, else as measured. Only bearings
        up to ``cameras.predict_max_s`` old are moved; an older one is used as measured."""
        if not self.compensate or ages is None:
            return g
        young = np.where(ages <= self.predict_max_s, ages, 0.0)
        return predicted_bearings(g, young, v_ij, p_ij_star, after_s=0.0)

    def apply(self, R: FloatArray, g: FloatArray, yaw_ref: float, gains: Gains, ages: FloatArray | None = None,
              v_ij: FloatArray | None = None, p_ij_star: FloatArray | None = None) -> tuple[float, Gains]:
        """(yaw reference [rad, NED], gains) for attitude ``R`` (3, 3) FRD -> NED and bearings ``g`` (N, 3).

        A bearing older than :data:`PREDICT_AFTER_S` (its neighbour out of view) is carried forward for the policy
        only, by :func:`predicted_bearings` from ``ages`` (N,) [s], ``v_ij`` (N, 3) [m/s, NED] and ``p_ij_star``
        (N, 3) [m, NED]; the law keeps the measured one (and staleness its age).
        """
        if not self.on:
            return yaw_ref, gains
        if ages is not None and v_ij is not None and p_ij_star is not None:
            g = predicted_bearings(g, ages, v_ij, p_ij_star)
        yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
        ref = view_yaw(yaw, g, self._camera_yaw, self._hfov, self._margin)
        return ref, gains if gains.k_yaw == self.gain else dataclasses.replace(gains, k_yaw=self.gain)


PREDICT_AFTER_S = 0.1  # [s] a bearing older than this (three frames at 30 Hz) is carried forward for the yaw policy


def predicted_bearings(g: FloatArray, ages: FloatArray, v_ij: FloatArray, p_ij_star: FloatArray,
                       after_s: float = PREDICT_AFTER_S) -> FloatArray:
    """Bearings carried forward while their neighbours are out of view: ``g + v_ij age / |p_ij*|``, normalised.

    A camera gives no distance; the desired distance ``|p_ij*|`` stands in for it, and the relative velocity (the
    neighbour's broadcast minus the own estimate) moves the last seen position. Fresh bearings are returned as
    they are (younger than ``after_s`` [s]). Shapes: (N, 3) unit bearings [NED], (N,) ages [s], (N, 3) [m/s, NED],
    (N, 3) [m, NED]. With ``after_s`` 0 and ages since the image time it compensates the camera's latency.
    """
    out = np.array(g, dtype=np.float64)
    for k in range(len(out)):
        age = float(ages[k])
        d = float(np.linalg.norm(p_ij_star[k]))
        if not (age > after_s and math.isfinite(age) and d > 0.0):
            continue
        q = out[k] * d + np.asarray(v_ij[k]) * age
        n = float(np.linalg.norm(q))
        if n > 0.0 and math.isfinite(n):
            out[k] = q / n
    return out
