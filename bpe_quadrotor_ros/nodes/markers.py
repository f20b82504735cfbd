"""``/formation/markers``: the formation as visualization_msgs/MarkerArray, for RViz and Foxglove (REP 103 ENU).

The ``formation`` host publishes the markers of every vehicle it hosts, a ``follower`` / ``leader`` process those
of its own vehicle; the geofence and the leader's path ahead come with the leader's. What is drawn, the namespaces
and ids: ``ros.marker_scene`` (pure). This module reads the hosted nodes after a control tick into that module's
records and copies its specs into messages.

:class:`MarkerPublisher` rides on the control timer (``after_tick`` after every tick: no timer of its own, so no
executor wake-up) and publishes when ``1 / markers_hz`` of node time has passed since its last message: simulated
time in lockstep, so the recording has the same markers however fast the flight ran. A failure here is logged
(throttled) and never reaches the tick.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from builtin_interfaces.msg import Duration as DurationMsg
from geometry_msgs.msg import Point
from rclpy.node import Node
from visualization_msgs.msg import Marker, MarkerArray

from bpe_quadrotor_ros.ros.io import STATUS_QOS, sec_to_stamp
from bpe_quadrotor_ros.ros.marker_scene import (
    LIFETIME_PERIODS,
    MARKERS_TOPIC,
    WORLD_FRAME,
    EdgeView,
    FormationView,
    Health,
    Key,
    MarkerSpec,
    Vec3,
    VehicleView,
    as_vec3,
    leader_path,
    removed_keys,
    scene_markers,
    vehicle_health,
    worse,
)
from bpe_quadrotor_ros.supervision.health import state_staleness_s

if TYPE_CHECKING:
    from bpe_quadrotor_ros.nodes.agent_node import AgentNode

LOG_THROTTLE_S = 5.0


def _pose(agent: AgentNode, j: int) -> tuple[Vec3, tuple[Vec3, Vec3, Vec3]] | None:
    """Vehicle j's newest motion-capture pose as ``agent`` holds it: (p [m, NED], R FRD -> NED), or None."""
    sub = agent.measurements.pose.get(j)
    if sub is None or not sub.has_value:
        return None
    p, R = sub.value
    return as_vec3(p), (as_vec3(R[0]), as_vec3(R[1]), as_vec3(R[2]))


def _own_health(agent: AgentNode) -> Health:
    return vehicle_health(agent.mission.phase.value, bool(agent.mission.failures))


def _formation_time(agent: AgentNode, now: float) -> float:
    t0 = agent.t0
    return 0.0 if t0 is None else max(0.0, now - t0)


def scene_inputs(agents: Sequence[AgentNode], now: float) -> tuple[list[VehicleView], list[EdgeView],
                                                                   FormationView | None]:
    """The drawn vehicles, edges and (with the leader) formation of the hosted ``agents`` at ``now`` [s, node clock].

    A vehicle whose mission is over and whose process lets it go is not drawn. A neighbour's health comes from its
    own node when hosted here, else from its state message (stale past ``health.state_staleness_s``).
    """
    live = [a for a in agents if not (a.finished and a.params.exit_when_done)]
    hosted = {a.vid: a for a in live}
    vehicles: list[VehicleView] = []
    edges: list[EdgeView] = []
    formation: FormationView | None = None
    for a in live:
        own = _pose(a, a.vid)
        t_f = _formation_time(a, now)
        slot = as_vec3(a.config.trajectory.sample_agents(t_f, (a.vid,))[0][0])
        health = _own_health(a)
        vehicles.append(VehicleView(id=a.vid, role=a.role, phase=a.mission.phase.value, health=health,
                                    p=None if own is None else own[0], R=None if own is None else own[1],
                                    slot=slot))
        for j in a.neighbours:
            other = hosted.get(j)
            theirs = _pose(other, j) if other is not None else _pose(a, j)
            if own is None or theirs is None:
                continue
            if other is not None:
                h_j = _own_health(other)
            elif (state := a.peer_states.get(j)) is not None:
                stale = now - state.t > state_staleness_s(a.params.staleness_s)
                h_j = vehicle_health(state.phase, state.failed, stale)
            else:
                h_j = Health.IDLE  # never heard from: not started yet
            edges.append(EdgeView(a.vid, j, own[0], theirs[0], worse(health, h_j)))
        if a.role == "leader":
            safety = a.config.safety
            formation = FormationView(as_vec3(safety.geofence_min), as_vec3(safety.geofence_max),
                                      leader_path(a.config.trajectory, a.vid, t_f))
    return vehicles, edges, formation


def marker_message(spec: MarkerSpec, stamp: object, lifetime: DurationMsg, reuse: Marker | None = None) -> Marker:
    """One spec as a visualization_msgs/Marker (ADD) in ``WORLD_FRAME``, stamped ``stamp``.

    ``reuse``: a Marker to fill in place (its points too, when their number is unchanged): building a Marker costs
    about ten times more Python than updating one.
    """
    m = Marker() if reuse is None else reuse
    m.header.frame_id = WORLD_FRAME
    m.header.stamp = stamp
    m.ns, m.id, m.type, m.action = spec.ns, spec.id, int(spec.kind), Marker.ADD
    pos, o, sc, c = m.pose.position, m.pose.orientation, m.scale, m.color
    pos.x, pos.y, pos.z = spec.position
    o.x, o.y, o.z, o.w = spec.orientation
    sc.x, sc.y, sc.z = spec.scale
    c.r, c.g, c.b, c.a = spec.colour
    m.lifetime = lifetime
    if len(m.points) == len(spec.points):
        for pt, (x, y, z) in zip(m.points, spec.points, strict=True):
            pt.x, pt.y, pt.z = x, y, z
    else:
        m.points = [Point(x=x, y=y, z=z) for x, y, z in spec.points]
    m.text = spec.text
    return m


def delete_message(key: Key, stamp: object) -> Marker:
    """A DELETE for the marker ``key`` (namespace, id)."""
    m = Marker()
    m.header.frame_id = WORLD_FRAME
    m.header.stamp = stamp
    m.ns, m.id = key
    m.action = Marker.DELETE
    return m


class MarkerPublisher:
    """Publishes the markers of ``agents`` on ``/formation/markers`` from the control timer.

    Args:
        node: the node that publishes (the formation host, or the agent itself); its clock dates the messages.
        agents: the hosted agent nodes.
        hz: publication rate [Hz, node time]; 0: no publisher, ``after_tick`` does nothing.
    """

    def __init__(self, node: Node, agents: Sequence[AgentNode], hz: float) -> None:
        self._node = node
        self._agents = tuple(agents)
        self._period = 1.0 / hz if hz > 0.0 else math.inf
        self._next = -math.inf
        self._keys: set[Key] = set()
        self._cache: dict[Key, Marker] = {}  # the last message's markers, filled in place for the next one
        self._next_log = -math.inf
        self._pub = node.create_publisher(MarkerArray, MARKERS_TOPIC, STATUS_QOS) if hz > 0.0 else None
        seconds = LIFETIME_PERIODS * self._period if hz > 0.0 else 0.0
        self._lifetime = DurationMsg(sec=int(seconds), nanosec=int((seconds % 1.0) * 1e9))

    def following(self, tick: Callable[[], None]) -> Callable[[], None]:
        """A timer callback: ``tick``, then :meth:`after_tick`."""

        def run() -> None:
            tick()
            self.after_tick()

        return run

    def after_tick(self) -> None:
        """Publish if a period has passed; call after every control tick. Never raises."""
        if self._pub is None:
            return
        try:
            now = self._node.get_clock().now().nanoseconds * 1e-9
            if now < self._next:
                return
            self._next = now + self._period
            self._pub.publish(self.message(now))
        except Exception as exc:  # noqa: BLE001 - a view must never disturb the control tick
            if time.monotonic() >= self._next_log:
                self._next_log = time.monotonic() + LOG_THROTTLE_S
                self._node.get_logger().error(f"markers: {type(exc).__name__}: {exc}")

    def message(self, now: float) -> MarkerArray:
        """The MarkerArray at ``now`` [s, node clock]: every drawn marker, then a DELETE for each one gone."""
        vehicles, edges, formation = scene_inputs(self._agents, now)
        collision = self._agents[0].config.collision if self._agents else None
        radius = float(collision.r + collision.eps1) if collision is not None else 0.0
        specs = scene_markers(vehicles, edges, radius, formation)
        stamp = sec_to_stamp(now)
        keys = {s.key for s in specs}
        cache = self._cache
        drawn = []
        for s in specs:
            cache[s.key] = m = marker_message(s, stamp, self._lifetime, cache.get(s.key))
            drawn.append(m)
        gone = removed_keys(self._keys, keys)
        for k in gone:
            cache.pop(k, None)
        out = MarkerArray()
        out.markers = drawn + [delete_message(k, stamp) for k in gone]
        self._keys = keys
        return out
