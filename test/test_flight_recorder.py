"""recorder: MCAP recording over real DDS (in-process, a leased ROS domain per test), read back with the ROS 2
decoder."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from bpe_quadrotor_interfaces.msg import FormationLand, FormationStart, VehicleState
from fakes import state_msg
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.recorder import (
    CLOSE_TIMEOUT_S,
    LAND_ALL_TOPIC,
    FlightMonitor,
    FlightRecorder,
    McapSink,
    message_definition,
)
from bpe_quadrotor_ros.ros.formation_msgs import land_message, start_message
from bpe_quadrotor_ros.ros.io import LATCHED_QOS, SENSOR_QOS, STATUS_QOS
from bpe_quadrotor_ros.ros.polled import PolledGroup, take_all

pytestmark = pytest.mark.ros



def _read(path: Path) -> dict[str, list[tuple[object, int, int]]]:
    """topic -> [(decoded message, log_time [ns], publish_time [ns])] in file order."""
    out: dict[str, list[tuple[object, int, int]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg, message.log_time, message.publish_time))
    return out


@pytest.fixture()
def fake_vehicle(ros_domain: int) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """A node in its own context on the test's domain (localhost discovery: conftest), spun by the test
    (spin_once), playing the vehicles' side."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node("fake_vehicle", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        yield node, ex
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_message_definition_nests_types_once() -> None:
    text = message_definition("geometry_msgs/msg/TwistStamped")
    assert text.startswith("# A twist with reference coordinate frame and timestamp")
    for dep in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time", "geometry_msgs/msg/Twist",
                "geometry_msgs/msg/Vector3"):
        assert text.count(f"MSG: {dep}\n") == 1
    with pytest.raises(ConfigError, match="NoSuchType"):
        message_definition("geometry_msgs/msg/NoSuchType")


def test_polled_subscription_never_wakes_the_executor(fake_vehicle: tuple[Node, SingleThreadedExecutor]) -> None:
    """A PolledGroup subscription queues samples in DDS: the spinning executor never runs its callback."""
    node, ex = fake_vehicle
    woken: list[object] = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    sub = node.create_subscription(String, "/polled", woken.append, qos, raw=True, callback_group=PolledGroup())
    pub = node.create_publisher(String, "/polled", qos)
    deadline = time.monotonic() + 5.0
    while not pub.get_subscription_count() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    before = time.time_ns()
    for k in range(20):
        pub.publish(String(data=f"m{k}"))
    got: list[tuple[Any, int | None, int | None]] = []
    deadline = time.monotonic() + 5.0
    while len(got) < 20 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)  # the executor serves the node: it must skip the polled subscription
        got += take_all(sub)
    assert not woken
    assert [deserialize_message(data, String).data for data, _, _ in got] == [f"m{k}" for k in range(20)]
    for _data, received, source in got:
        assert received is not None and source is not None
        assert before <= source <= received <= time.time_ns()


def test_recorder_logs_receive_times_not_poll_times(tmp_path: Path,
                                                    fake_vehicle: tuple[Node, SingleThreadedExecutor]) -> None:
    """A sample polled late keeps the time DDS received it as log time and its source time as publish time."""
    node, ex = fake_vehicle
    sink = McapSink(tmp_path / "r.mcap")
    recorder = FlightRecorder(node, sink, [("/vehicle1/mocap/pose", "geometry_msgs/msg/PoseStamped")],
                              discover=False, poll_period_s=None)
    seen: list[object] = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=DurabilityPolicy.VOLATILE)
    node.create_subscription(PoseStamped, "/vehicle1/mocap/pose", seen.append, qos)  # tells when all arrived
    pub = node.create_publisher(PoseStamped, "/vehicle1/mocap/pose", SENSOR_QOS)
    deadline = time.monotonic() + 5.0
    while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    sent: list[int] = []
    for k in range(30):
        msg = PoseStamped()
        msg.pose.position.x = float(k)
        sent.append(time.time_ns())
        pub.publish(msg)
    deadline = time.monotonic() + 5.0
    while len(seen) < 30 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    assert len(seen) == 30
    polled_at = time.time_ns()
    deadline = time.monotonic() + 5.0
    while sink.counts["/vehicle1/mocap/pose"] < 30 and time.monotonic() < deadline:
        recorder.poll()
    sink.close()
    assert recorder.topics == ["/vehicle1/mocap/pose"]
    poses = _read(tmp_path / "r.mcap")["/vehicle1/mocap/pose"]
    assert [m.pose.position.x for m, _, _ in poses] == [float(k) for k in range(30)]  # type: ignore[attr-defined]
    for (_m, log_ns, pub_ns), sent_ns in zip(poses, sent, strict=True):
        assert sent_ns <= pub_ns <= log_ns <= polled_at
    assert len({log_ns for _m, log_ns, _ in poses}) == 30  # one receive time each, not one poll time for all


def test_monitor_records_known_and_discovered_topics_and_lands(
        tmp_path: Path, fake_vehicle: tuple[Node, SingleThreadedExecutor], ros_domain: int) -> None:
    node, ex = fake_vehicle
    out = tmp_path / "flight.mcap"
    # Published before the monitor exists: recorded only if the discovered subscription mirrors the latching.
    start_pub = node.create_publisher(FormationStart, "/formation/start", LATCHED_QOS)
    start_pub.publish(start_message(1234.000000005))
    monitor = FlightMonitor(out, [1], ros_domain, metadata={"config": "x.yaml"})
    try:
        assert monitor.node.executor is None  # polled by its own thread: no executor wakes per message
        got_land: list[object] = []
        node.create_subscription(FormationLand, LAND_ALL_TOPIC, got_land.append, LATCHED_QOS)
        pose_pub = node.create_publisher(PoseStamped, "/vehicle1/mocap/pose", SENSOR_QOS)
        state_pub = node.create_publisher(VehicleState, "/vehicle1/state", STATUS_QOS)
        extra_pub = node.create_publisher(String, "/vehicle1/extra", STATUS_QOS)
        deadline = time.monotonic() + 10.0
        sent = 0
        while time.monotonic() < deadline:
            msg = PoseStamped()
            msg.header.frame_id = "world"
            msg.pose.position.x = float(sent)
            pose_pub.publish(msg)
            state_pub.publish(state_msg({"phase": "FORMATION", "id": 1}))
            extra_pub.publish(String(data=f"n{sent}"))
            sent += 1
            ex.spin_once(timeout_sec=0.01)
            if (monitor.phases.get(1) == "FORMATION" and "/vehicle1/extra" in monitor.recorder.topics
                    and "/formation/start" in monitor.recorder.topics and sent > 60):
                break
        assert monitor.phases.get(1) == "FORMATION"
        assert "v1 FORMATION" in monitor.status_line() and monitor.error is None
        monitor.land_all()
        deadline = time.monotonic() + 5.0
        while not got_land and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert got_land, "land-all did not arrive"
        # A land-all from another node (the leader on a failure) is recorded too.
        leader_land = node.create_publisher(FormationLand, LAND_ALL_TOPIC, LATCHED_QOS)
        leader_land.publish(land_message("leader failed: x"))
        deadline = time.monotonic() + 5.0
        while len(got_land) < 2 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.3)  # the monitor polls at 10 Hz; close() drains what is queued
    finally:
        t = time.monotonic()
        monitor.close()
        assert time.monotonic() - t < CLOSE_TIMEOUT_S + 1.0
        monitor.close()  # idempotent
    data = _read(out)
    poses = data["/vehicle1/mocap/pose"]
    assert len(poses) >= 20
    xs = [p.pose.position.x for p, _, _ in poses]  # type: ignore[attr-defined]
    assert xs == sorted(xs) and poses[0][0].header.frame_id == "world"  # type: ignore[attr-defined]
    assert all(pub_ns <= log_ns for _m, log_ns, pub_ns in poses)
    assert data["/vehicle1/state"][-1][0].phase == "FORMATION"  # type: ignore[attr-defined]
    assert len(data["/vehicle1/extra"]) >= 1  # discovered after the start
    assert [m.t0_ns for m, _, _ in data["/formation/start"]] == [1234_000_000_005]  # type: ignore[attr-defined]
    assert [m.reason for m, _, _ in data[LAND_ALL_TOPIC]] == ["fly: land-all", "leader failed: x"]  # type: ignore[attr-defined]
    assert [m.auth.sender_id for m, _, _ in data[LAND_ALL_TOPIC]] == [0, 0]  # type: ignore[attr-defined]
    with open(out, "rb") as f:
        meta = list(make_reader(f).iter_metadata())
    assert meta[0].metadata == {"config": "x.yaml"}


def test_decimating_recorder_keeps_one_stream_message_in_n_and_every_event(
        tmp_path: Path, fake_vehicle: tuple[Node, SingleThreadedExecutor]) -> None:
    """``record_every=4``: the motion capture keeps messages 0, 4, 8, ... of its run, the vehicle state every one;
    a watcher still sees every message of both."""
    node, ex = fake_vehicle
    sink = McapSink(tmp_path / "r.mcap")
    recorder = FlightRecorder(node, sink, [("/vehicle1/mocap/pose", "geometry_msgs/msg/PoseStamped"),
                                           ("/vehicle1/state", "std_msgs/msg/String")],
                              discover=False, poll_period_s=None, record_every=4, depth=100)
    watched = {"/vehicle1/mocap/pose": 0, "/vehicle1/state": 0}

    def watcher(topic: str) -> Any:
        def count(_data: bytes, _t: int) -> None:
            watched[topic] += 1
        return count

    for topic in watched:
        recorder.watch(topic, watcher(topic))
    pose_pub = node.create_publisher(PoseStamped, "/vehicle1/mocap/pose", STATUS_QOS)
    state_pub = node.create_publisher(String, "/vehicle1/state", STATUS_QOS)
    deadline = time.monotonic() + 5.0
    while (pose_pub.get_subscription_count() < 1 or state_pub.get_subscription_count() < 1) \
            and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    for k in range(30):
        msg = PoseStamped()
        msg.pose.position.x = float(k)
        pose_pub.publish(msg)
        if k % 6 == 0:
            state_pub.publish(String(data=f'{{"phase": "P{k}"}}'))
    deadline = time.monotonic() + 5.0
    while watched != {"/vehicle1/mocap/pose": 30, "/vehicle1/state": 5} and time.monotonic() < deadline:
        recorder.poll()
    sink.close()
    assert watched == {"/vehicle1/mocap/pose": 30, "/vehicle1/state": 5}
    got = _read(tmp_path / "r.mcap")
    assert [m.pose.position.x for m, _, _ in got["/vehicle1/mocap/pose"]] == [  # type: ignore[attr-defined]
        float(k) for k in range(0, 30, 4)]
    assert [m.data for m, _, _ in got["/vehicle1/state"]] == [  # type: ignore[attr-defined]
        f'{{"phase": "P{k}"}}' for k in range(0, 30, 6)]


def test_recorder_refuses_a_decimation_below_one(fake_vehicle: tuple[Node, SingleThreadedExecutor],
                                                 tmp_path: Path) -> None:
    node, _ex = fake_vehicle
    with pytest.raises(ConfigError, match="record_every must be >= 1, got 0"):
        FlightRecorder(node, McapSink(tmp_path / "r.mcap"), discover=False, poll_period_s=None, record_every=0)
