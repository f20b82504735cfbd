"""nodes.markers: the hosted agents read into the scene and copied into MarkerArray messages (fake nodes), and the
hooks of the formation host and of a per-vehicle node publishing them over DDS (a leased ROS domain, fake links)."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import rclpy
from fakes import FakeLink
from harness import Allocator
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.nodes.agent_node import make_agent
from bpe_quadrotor_ros.nodes.formation import FormationHost
from bpe_quadrotor_ros.nodes.markers import MarkerPublisher, scene_inputs
from bpe_quadrotor_ros.ros.io import STATUS_QOS
from bpe_quadrotor_ros.ros.marker_scene import (
    HEALTH_COLOURS,
    LIFETIME_PERIODS,
    MARKERS_TOPIC,
    WORLD_FRAME,
    Health,
    Kind,
    edge_id,
    enu,
)
from bpe_quadrotor_ros.supervision.health import PeerState
from bpe_quadrotor_ros.supervision.mission import Phase

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CONFIG = load_config(resolve_config("paper_flight"))  # 1 leader; N2 = {1}, N3 = {1, 2}


@dataclass
class FakeSub:
    value: Any = None

    @property
    def has_value(self) -> bool:
        return self.value is not None


@dataclass
class FakePublisher:
    topic: str
    published: list[Any] = field(default_factory=list)

    def publish(self, msg: Any) -> None:
        self.published.append(msg)


class FakeNode:
    """What MarkerPublisher uses of a node: a publisher, a settable clock, a logger."""

    def __init__(self) -> None:
        self.t = 0.0
        self.publishers: list[FakePublisher] = []
        self.errors: list[str] = []

    def create_publisher(self, _type: Any, topic: str, _qos: Any) -> FakePublisher:
        self.publishers.append(FakePublisher(topic))
        return self.publishers[-1]

    def get_clock(self) -> Any:
        return SimpleNamespace(now=lambda: SimpleNamespace(nanoseconds=int(round(self.t * 1e9))))

    def get_logger(self) -> Any:
        return SimpleNamespace(error=self.errors.append)


def _agent(k: int, poses: dict[int, tuple[float, float, float]], phase: Phase = Phase.FORMATION,
           t0: float | None = 5.0, peers: dict[int, PeerState] | None = None) -> Any:
    agent = CONFIG.agent(k)
    neighbours = tuple(agent.neighbours) if agent.role == "follower" else ()
    subs = {j: FakeSub((np.array(poses[j]), np.eye(3)) if j in poses else None) for j in (k, *neighbours)}
    return SimpleNamespace(
        vid=k, role=str(agent.role), neighbours=neighbours, finished=False, config=CONFIG, t0=t0,
        params=SimpleNamespace(exit_when_done=True, staleness_s=0.3),
        mission=SimpleNamespace(phase=phase, failures=()), peer_states=peers or {},
        measurements=SimpleNamespace(pose=subs),
    )


POSES = {1: (0.0, 0.0, -1.0), 2: (0.0, -1.0, -1.0), 3: (1.0, 0.0, -1.2)}


def _markers(msg: Any) -> dict[tuple[str, int], Any]:
    return {(m.ns, m.id): m for m in msg.markers}


def test_kinds_are_the_message_constants() -> None:
    for kind in Kind:
        assert getattr(Marker, kind.name) == kind.value


def test_formation_host_draws_every_vehicle_edge_and_the_formation() -> None:
    node = FakeNode()
    agents = [_agent(k, POSES) for k in (1, 2, 3)]
    pub = MarkerPublisher(node, agents, hz=4.0)  # type: ignore[arg-type]
    assert [p.topic for p in node.publishers] == [MARKERS_TOPIC]
    msg = pub.message(7.0)
    m = _markers(msg)
    for k in (1, 2, 3):
        for ns in ("body", "heading", "label", "slot", "slot_error", "collision"):
            assert (ns, k) in m
    assert {key for key in m if key[0] == "edge"} == {("edge", edge_id(2, 1)), ("edge", edge_id(3, 1)),
                                                       ("edge", edge_id(3, 2))}
    assert ("geofence", 0) in m and ("leader_path", 0) in m
    for mk in msg.markers:
        assert mk.header.frame_id == WORLD_FRAME and mk.action == Marker.ADD
        assert mk.header.stamp.sec == 7 and mk.header.stamp.nanosec == 0
        assert mk.lifetime.sec + mk.lifetime.nanosec * 1e-9 == pytest.approx(LIFETIME_PERIODS / 4.0)
    body = m["body", 3]
    assert (body.pose.position.x, body.pose.position.y, body.pose.position.z) == enu(POSES[3])
    # The slot is the trajectory at the formation time now - t0 = 2 s.
    slot = m["slot", 2].pose.position
    want = enu(CONFIG.trajectory.sample_agents(2.0, (2,))[0][0])
    assert (slot.x, slot.y, slot.z) == pytest.approx(want)
    edge = m["edge", edge_id(3, 2)]
    assert [(p.x, p.y, p.z) for p in edge.points] == [enu(POSES[3]), enu(POSES[2])]
    assert (edge.color.r, edge.color.g, edge.color.b, edge.color.a) == pytest.approx(HEALTH_COLOURS[Health.LAW])


def test_a_follower_alone_draws_its_edges_from_its_neighbours_states() -> None:
    now = 20.0
    holding = PeerState(id=2, phase="SAFE_HOLD", healthy=False, failed=True, faults=("x",), ready=False, t=now)
    silent = PeerState(id=1, phase="FORMATION", healthy=True, failed=False, faults=(), ready=False, t=now - 5.0)
    vehicles, edges, formation = scene_inputs([_agent(3, POSES, peers={1: silent, 2: holding})], now)  # type: ignore[list-item]
    assert [v.id for v in vehicles] == [3] and formation is None  # the formation's markers come with the leader
    health = {e.neighbour: e.health for e in edges}
    assert health == {1: Health.FAILED, 2: Health.HOLDING}  # 1 is stale, 2 holds


def test_a_neighbour_never_heard_from_is_idle_and_an_unknown_pose_draws_no_edge() -> None:
    vehicles, edges, _ = scene_inputs([_agent(3, {1: POSES[1], 3: POSES[3]})], 1.0)  # type: ignore[list-item]
    # Neighbour 1 has no state yet (idle: the worse end); neighbour 2 has no pose: no edge to it.
    assert [(e.neighbour, e.health) for e in edges] == [(1, Health.IDLE)]
    assert vehicles[0].p == POSES[3]


def test_publishes_at_its_rate_on_node_time() -> None:
    node = FakeNode()
    pub = MarkerPublisher(node, [_agent(1, POSES)], hz=4.0)  # type: ignore[list-item]
    period = 1.0 / 33.0
    times = []
    for tick in range(200):  # 6 s of 33 Hz ticks
        node.t = tick * period
        pub.after_tick()
        if len(node.publishers[0].published) > len(times):
            times.append(node.t)
    gaps = np.diff(times)
    # A message on the first tick at least a period after the last: 9 ticks (0.273 s) at 33 Hz.
    assert len(times) == math.floor(200 / math.ceil(0.25 / period) + 1)
    assert gaps.min() >= 0.25 and gaps.max() < 0.25 + period + 1e-9


def test_rate_zero_makes_no_publisher() -> None:
    node = FakeNode()
    pub = MarkerPublisher(node, [_agent(1, POSES)], hz=0.0)  # type: ignore[list-item]
    node.t = 10.0
    pub.after_tick()
    assert node.publishers == []


def test_a_finished_vehicle_is_deleted_once() -> None:
    node = FakeNode()
    agents = [_agent(k, POSES) for k in (1, 2)]
    pub = MarkerPublisher(node, agents, hz=4.0)  # type: ignore[arg-type]
    first = _markers(pub.message(1.0))
    agents[1].finished = True
    second = pub.message(1.25)
    gone = [(m.ns, m.id) for m in second.markers if m.action == Marker.DELETE]
    assert set(gone) == {key for key in first if key[1] in (2, edge_id(2, 1))}
    assert all(m.action == Marker.ADD for m in pub.message(1.5).markers)  # deleted once, not again


def test_a_failure_is_logged_and_never_reaches_the_tick() -> None:
    node = FakeNode()
    broken = _agent(1, POSES)
    broken.measurements = None  # reading it raises
    pub = MarkerPublisher(node, [broken], hz=4.0)  # type: ignore[list-item]
    pub.after_tick()
    node.t = 0.5
    pub.after_tick()  # throttled: one line
    assert len(node.errors) == 1 and "markers: AttributeError" in node.errors[0]


# --- the hooks, over DDS ---------------------------------------------------------------------------------------


def _first_markers(context: Context, nodes: list[Any], timeout_s: float = 10.0) -> MarkerArray:
    """Spin ``nodes`` until a listener in the same context receives a MarkerArray; return it."""
    listener = rclpy.create_node("marker_listener", context=context)
    got: list[MarkerArray] = []
    listener.create_subscription(MarkerArray, MARKERS_TOPIC, got.append, STATUS_QOS)
    executor = SingleThreadedExecutor(context=context)
    for node in (*nodes, listener):
        executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while not got and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        listener.destroy_node()
    assert got, "no /formation/markers message"
    return got[0]


def _context(args: list[str]) -> Context:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = Context()
    rclpy.init(context=context, domain_id=_domain(), args=["markers_test", "--ros-args", *args])
    return context


def test_the_formation_host_timer_publishes_every_hosted_vehicle() -> None:
    ctx = _context(["-p", "config_file:=paper_flight"])
    host = FormationHost(ctx, lambda params, agent, log: FakeLink())
    try:
        msg = _first_markers(ctx, [host, *host.agents])
        keys = {(m.ns, m.id) for m in msg.markers}
        # No motion capture here: the slots, and the formation's markers with the leader's
        assert {("slot", 1), ("slot", 2), ("slot", 3), ("geofence", 0), ("leader_path", 0)} <= keys
    finally:
        host.close_agents()
        host.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_a_per_vehicle_node_publishes_its_own_vehicle_and_can_be_turned_off() -> None:
    ctx = _context(["-p", "config_file:=paper_flight"])
    follower = make_agent("follower", link_factory=lambda params, agent, log: FakeLink(), node_name="follower_3",
                          context=ctx, parameter_overrides=[Parameter("id", value=3)])
    quiet = make_agent("follower", link_factory=lambda params, agent, log: FakeLink(), node_name="follower_2",
                       context=ctx, parameter_overrides=[Parameter("id", value=2), Parameter("markers_hz", value=0.0)])
    try:
        assert follower.params.markers_hz == 4.0 and quiet.params.markers_hz == 0.0
        msg = _first_markers(ctx, [follower, quiet])
        assert {(m.ns, m.id) for m in msg.markers} == {("slot", 3)}  # its own vehicle only; no geofence
        assert quiet.count_publishers(MARKERS_TOPIC) == 1  # follower_3's: follower_2 has none
    finally:
        for a in (follower, quiet):
            a.shutdown_vehicle()
            a.destroy_node()
        rclpy.try_shutdown(context=ctx)



_DOMAIN: list[int] = []  # this module's ROS domain (in-process nodes only), leased for the module


@pytest.fixture(scope="module", autouse=True)
def _module_domain(module_alloc: Allocator) -> Iterator[None]:
    _DOMAIN[:] = [module_alloc.domain()]
    yield


def _domain() -> int:
    return _DOMAIN[0]
