"""What one vehicle measures: its own motion capture and its neighbours', newest sample each, in NED.

The store hands the law what the paper lets a follower have: unit bearings g_ij, relative velocities v_ij and,
with motion-capture bearings, the distances d_ij (for the collision term only); plus the vehicle's own attitude,
and its own position and velocity (leader law, geofence, analysis). Samples are taken at the control tick from
polled subscriptions (``nodes.polled``): no Python runs per motion-capture message, and the tick always uses the
newest sample. Conversion to NED happens once per sample, on first use (``ros_io``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.node import Node
from rclpy.qos import QoSProfile

from bpe_quadrotor_ros.control.geometry import bearing
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.nodes.input_trust import latched
from bpe_quadrotor_ros.ros.io import SENSOR_QOS, bearing_to_ned, pose_cdr_to_ned, stamp_of_cdr, twist_cdr_to_ned
from bpe_quadrotor_ros.ros.params import NodeParams, expand
from bpe_quadrotor_ros.ros.polled import PolledGroup, SharedPolled, SharedSubscriptions
from bpe_quadrotor_ros.supervision.mission import stale_ids
from bpe_quadrotor_ros.supervision.plausibility import MocapLimits, PoseJudge, Reference, TwistJudge

Pose = tuple[FloatArray, FloatArray]  # (position (3,) [m, NED], attitude (3, 3) FRD -> NED)
# A pose topic keeps a few samples between ticks, so that every one of the own pose is counted (the motion-capture
# rate of the link health, supervision/link_health.py); the law still takes the newest. 8 covers 100 Hz at a 33 Hz
# tick twice. One QoS for every pose topic: in the formation process one subscription serves the vehicle's own node
# and every follower that senses it.
POSE_QOS = QoSProfile(history=SENSOR_QOS.history, depth=8, reliability=SENSOR_QOS.reliability,
                      durability=SENSOR_QOS.durability)


def _finite_pose(pose: Pose) -> str | None:
    p, R = pose
    if not np.isfinite(p).all():
        return "non-finite position"
    if not np.isfinite(R).all():
        return "non-finite or zero orientation quaternion"
    return None


def _finite_vector(v: FloatArray) -> str | None:
    return None if np.isfinite(v).all() else "non-finite vector"


class _CdrPoseJudge:
    """A :class:`PoseJudge` on a serialised PoseStamped (the stamp read from its header)."""

    __slots__ = ("judge",)

    def __init__(self, limits: MocapLimits) -> None:
        self.judge = PoseJudge(limits)

    def __call__(self, msg: bytes, pose: Pose, now: float) -> str | None:
        return self.judge(pose[0], pose[1], stamp_of_cdr(msg), now)


class _CdrTwistJudge:
    """A :class:`TwistJudge` on a serialised TwistStamped."""

    __slots__ = ("judge",)

    def __init__(self, limits: MocapLimits) -> None:
        self.judge = TwistJudge(limits)

    def __call__(self, msg: bytes, v: FloatArray, now: float) -> str | None:
        return self.judge(v, stamp_of_cdr(msg), now)


@dataclass(frozen=True)
class _Judges:
    """Factory of one topic's plausibility judge; equal by value, so that every node of a process sharing the
    topic asks for the same (``SharedSubscriptions`` compares the specs)."""

    kind: str
    limits: MocapLimits

    def __call__(self) -> _CdrPoseJudge | _CdrTwistJudge:
        return _CdrPoseJudge(self.limits) if self.kind == "pose" else _CdrTwistJudge(self.limits)


def relative_rows(p_i: FloatArray, v_i: FloatArray, p_j: Sequence[FloatArray],
                  v_j: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Bearings g (N, 3), relative velocities v_ij (N, 3) and distances d (N,) from the neighbours' positions
    ``p_j`` and velocities ``v_j`` (each (3,) [NED]) and the own ``p_i``, ``v_i``.

    ``geometry.bearing(p_j - p_i)`` per neighbour and ``v_j - v_i``, in plain floats (the same operations, so the
    same bits: test_fast_paths.py); numpy's cost per call on 3-vectors was most of it. A zero distance gives a NaN
    bearing, as ``bearing`` does (the law refuses it).
    """
    if not p_j:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    px, py, pz = np.asarray(p_i, dtype=np.float64).tolist()
    vx, vy, vz = np.asarray(v_i, dtype=np.float64).tolist()
    g: list[float] = []
    d: list[float] = []
    v: list[float] = []
    for q, w in zip(p_j, v_j, strict=True):
        qx, qy, qz = np.asarray(q, dtype=np.float64).tolist()
        x, y, z = qx - px, qy - py, qz - pz
        dist = math.sqrt(x * x + y * y + z * z)
        g += (x / dist, y / dist, z / dist) if dist != 0.0 else (math.nan, math.nan, math.nan)
        d.append(dist)
        wx, wy, wz = np.asarray(w, dtype=np.float64).tolist()
        v += (wx - vx, wy - vy, wz - vz)
    n = len(d)
    return np.array(g).reshape(n, 3), np.array(v).reshape(n, 3), np.array(d)


class MeasurementStore:
    """Newest motion-capture pose and twist of this vehicle and its neighbours (and measured bearings).

    Args:
        node: owner of the subscriptions.
        vid: this vehicle's id.
        neighbours: ids the law senses (empty for the leader).
        params: topic patterns and the bearing source.
        group: the node's :class:`PolledGroup`.
        on_system_clock: the node runs on the system clock (DDS reception stamps then date the samples).
        mocap_hz: the motion-capture rate [Hz]: each pose and twist topic latches onto its first publisher by its
            publication sequence (``supervision/publishers.py``); None: no latch.
        limits: plausibility bounds of motion capture (``supervision/plausibility.py``); None: finiteness only.
        shared: the process's subscriptions, shared by its nodes (the ``formation`` host gives every agent the
            same); None: this store's own.
    """

    def __init__(
        self, node: Node, vid: int, neighbours: Sequence[int], params: NodeParams, group: PolledGroup, *,
        on_system_clock: bool = True, shared: SharedSubscriptions | None = None, mocap_hz: float | None = None,
        limits: MocapLimits | None = None,
    ) -> None:
        self.vid = vid
        self.neighbours = tuple(neighbours)
        self._system_clock = on_system_clock
        self.use_bearing_topic = bool(self.neighbours) and params.bearing_source == "topic"
        ids = (vid, *self.neighbours)

        subs = shared if shared is not None else SharedSubscriptions()

        def sub(msg_type: object, topic: str, convert: Any, validate: Any, raw: bool,
                qos: QoSProfile = SENSOR_QOS, judge: Any = None) -> SharedPolled[Any]:
            return subs.subscribe(node, msg_type, topic, qos, group, on_system_clock=on_system_clock,
                                  convert=convert, validate=validate, raw=raw, latch_rate_hz=mocap_hz, judge=judge)

        # A sample that is not finite (a motion-capture glitch: lost tracking, a zero quaternion) is refused at the
        # edge and the last good one kept; only a stream of them faults the vehicle, as stale data (``rejected``).
        # Motion capture is taken serialised and decoded in one struct call (ros_io.pose_cdr_to_ned).
        # A sample that implies an impossible motion (a jump, a replayed stamp, an own attitude or velocity far from
        # PX4's) is refused the same way.
        pose_judge = None if limits is None else _Judges("pose", limits)
        twist_judge = None if limits is None else _Judges("twist", limits)
        self.pose: dict[int, SharedPolled[Pose]] = {
            j: sub(PoseStamped, expand(params.pose_topic, j), pose_cdr_to_ned, _finite_pose, True, POSE_QOS,
                   pose_judge)
            for j in ids}
        # With measured bearings a neighbour's velocity is its own broadcast (velocity_topic), never its motion
        # capture: what a vehicle without an arena would have (docs/cameras.md, which quantity comes from where).
        def twist_topic(j: int) -> str:
            pattern = params.velocity_topic if self.use_bearing_topic and j != vid else params.twist_topic
            return expand(pattern, j)

        self.twist: dict[int, SharedPolled[FloatArray]] = {
            j: sub(TwistStamped, twist_topic(j), twist_cdr_to_ned, _finite_vector, True, judge=twist_judge)
            for j in ids}
        self.bearing: dict[int, SharedPolled[FloatArray]] = {
            j: sub(Vector3Stamped, expand(params.bearing_topic, vid, j), bearing_to_ned, _finite_vector, False)
            for j in (self.neighbours if self.use_bearing_topic else ())}
        self._all: list[SharedPolled[Any]] = [*self.pose.values(), *self.twist.values(),
                                                     *self.bearing.values()]
        # what dates a neighbour's bearing: its pose (mocap bearings) or the measured bearing
        self._bearing_src = self.bearing if self.use_bearing_topic else self.pose

    def poll(self, now: float) -> None:
        """Take every sample that arrived since the last poll (``now`` [s, node clock])."""
        for s in self._all:
            s.poll(now)

    def rejected(self) -> dict[str, str]:
        """Topic -> why its last refused sample was refused, for the subscriptions that refused any."""
        return {s.topic: str(s.reject_reason) for s in self._all if s.rejected}

    def latches(self) -> dict[str, Any]:
        """Topic -> a getter of its sequence latch (for ``ros.publisher_watch.PublisherWatch``)."""
        return latched(self._all)

    def compare_own_with(self, reference: Reference) -> None:
        """Cross-check the own pose and twist with ``reference`` (PX4's attitude and velocity) from now on."""
        for s in (self.pose[self.vid], self.twist[self.vid]):
            if s.judge is not None:
                s.judge.judge.reference = reference

    def complete(self) -> bool:
        """Every sample the law needs has arrived at least once."""
        need_pose = (self.vid,) if self.use_bearing_topic else (self.vid, *self.neighbours)
        return (all(self.pose[j].has_value for j in need_pose)
                and all(s.has_value for s in self.twist.values())
                and all(s.has_value for s in self.bearing.values()))

    def own(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(p_i (3,) [m, NED], R_i (3, 3) FRD -> NED, v_i (3,) [m/s, NED]); only when :meth:`complete`."""
        p, R = self.pose[self.vid].value
        return p, R, self.twist[self.vid].value

    def own_position(self) -> FloatArray | None:
        """p_i [m, NED], or None before the first pose."""
        s = self.pose[self.vid]
        return s.value[0] if s.has_value else None

    def own_velocity(self) -> FloatArray | None:
        """v_i [m/s, NED], or None before the first twist."""
        s = self.twist[self.vid]
        return s.value if s.has_value else None

    def relative(self, p_i: FloatArray, v_i: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """The follower's measurements: g (N, 3) unit bearings, v_ij (N, 3) [m/s, NED], d (N,) [m] or None.

        ``p_i`` only forms the bearings from motion capture (p_j - p_i); the law never sees a position.
        """
        if self.use_bearing_topic:
            g = np.array([self.bearing[j].value for j in self.neighbours])
            v_ij = np.array([self.twist[j].value for j in self.neighbours]) - v_i
            return g, v_ij, None
        return relative_rows(p_i, v_i, [self.pose[j].value[0] for j in self.neighbours],
                             [self.twist[j].value for j in self.neighbours])

    def own_stale(self, now: float, staleness_s: float) -> bool:
        """Own pose or twist older than ``staleness_s`` [s] (or never seen)."""
        last = {0: self.pose[self.vid].t_rx, 1: self.twist[self.vid].t_rx}
        return bool(stale_ids(now, last, staleness_s))

    def stale_neighbours(self, now: float, staleness_s: float, bearings: bool = True) -> tuple[int, ...]:
        """Neighbours whose bearing source or twist is older than ``staleness_s`` [s] (or never seen); with
        ``bearings`` False, measured bearings do not count (only the twist): cameras on the floor."""
        last: dict[int, float | None] = {}
        for j in self.neighbours:
            use_bearing = bearings or not self.use_bearing_topic
            times = (self.twist[j].t_rx, self._bearing_src[j].t_rx if use_bearing else self.twist[j].t_rx)
            last[j] = None if None in times else min(t for t in times if t is not None)
        return stale_ids(now, last, staleness_s)

    def bearing_ages(self, now: float) -> FloatArray | None:
        """(N,) age [s] of each neighbour's measured bearing since its image time (its stamp; inf if never seen);
        None with motion-capture bearings."""
        if not self.use_bearing_topic:
            return None
        out = np.full(len(self.neighbours), math.inf)
        for k, j in enumerate(self.neighbours):
            msg = self.bearing[j].message
            if msg is not None:
                st = msg.header.stamp
                out[k] = now - (st.sec + 1e-9 * st.nanosec)
        return out

    def pose_ages(self, now: float) -> tuple[float, float]:
        """(newest, oldest) age [s] of the neighbour bearings used (own pose for the leader); NaN if none."""
        ids = self.neighbours or (self.vid,)
        ages = [now - t for j in ids if (t := self._bearing_src[j].t_rx) is not None]
        return (min(ages), max(ages)) if ages else (math.nan, math.nan)

    def own_pose_receipt(self) -> tuple[int, float]:
        """(own pose samples taken so far, reception time minus stamp of the newest one [s], NaN if unknown or on a
        simulated clock): what the link health's motion-capture rate and age are made of."""
        s = self.pose[self.vid]
        data = s.message  # serialised (taken raw)
        if data is None or s.t_rx is None or not self._system_clock:
            return s.count, math.nan
        return s.count, s.t_rx - stamp_of_cdr(data)

    def bearing_of(self, j: int) -> tuple[float, float, float]:
        """Unit bearing to neighbour j [NED] for the terms topic; NaN if unknown."""
        if self.use_bearing_topic:
            s = self.bearing[j]
            if s.has_value:
                x, y, z = s.value
                return float(x), float(y), float(z)
            return math.nan, math.nan, math.nan
        if self.pose[j].has_value and self.pose[self.vid].has_value:
            g, _ = bearing(self.pose[j].value[0] - self.pose[self.vid].value[0])
            return float(g[0]), float(g[1]), float(g[2])
        return math.nan, math.nan, math.nan
