"""recorder: MCAP recording over real DDS (in-process, ROS_DOMAIN_ID 80), read back with the ROS 2 decoder."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.recorder import (
    LAND_ALL_TOPIC,
    FlightMonitor,
    message_definition,
)
from bpe_quadrotor_ros.ros_io import LATCHED_QOS, SENSOR_QOS, STATUS_QOS

DOMAIN = 80
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rclpy.init, keeps DDS on this host


def _read(path: Path) -> dict[str, list[object]]:
    out: dict[str, list[object]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def test_message_definition_nests_types_once() -> None:
    text = message_definition("geometry_msgs/msg/TwistStamped")
    assert text.startswith("# A twist with reference coordinate frame and timestamp")
    for dep in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time", "geometry_msgs/msg/Twist",
                "geometry_msgs/msg/Vector3"):
        assert text.count(f"MSG: {dep}\n") == 1
    with pytest.raises(ConfigError, match="NoSuchType"):
        message_definition("geometry_msgs/msg/NoSuchType")


def test_monitor_records_known_and_discovered_topics_and_lands(tmp_path: Path) -> None:
    out = tmp_path / "flight.mcap"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("fake_vehicle", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    monitor = FlightMonitor(out, [1], DOMAIN, metadata={"config": "x.yaml"})
    try:
        got_land: list[object] = []
        node.create_subscription(String, LAND_ALL_TOPIC, got_land.append, LATCHED_QOS)
        pose_pub = node.create_publisher(PoseStamped, "/vehicle1/mocap/pose", SENSOR_QOS)
        state_pub = node.create_publisher(String, "/vehicle1/state", STATUS_QOS)
        extra_pub = node.create_publisher(String, "/vehicle1/extra", STATUS_QOS)
        deadline = time.monotonic() + 10.0
        sent = 0
        while time.monotonic() < deadline:
            msg = PoseStamped()
            msg.header.frame_id = "world"
            msg.pose.position.x = float(sent)
            pose_pub.publish(msg)
            state_pub.publish(String(data='{"phase": "FORMATION", "id": 1}'))
            extra_pub.publish(String(data=f"n{sent}"))
            sent += 1
            ex.spin_once(timeout_sec=0.01)
            if monitor.phases.get(1) == "FORMATION" and "/vehicle1/extra" in monitor.recorder.topics and sent > 60:
                break
        assert monitor.phases.get(1) == "FORMATION"
        assert "v1 FORMATION" in monitor.status_line()
        monitor.land_all()
        deadline = time.monotonic() + 5.0
        while not got_land and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert got_land, "land-all did not arrive"
    finally:
        monitor.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    data = _read(out)
    poses = data["/vehicle1/mocap/pose"]
    assert len(poses) >= 20
    xs = [p.pose.position.x for p in poses]  # type: ignore[attr-defined]
    assert xs == sorted(xs) and poses[0].header.frame_id == "world"  # type: ignore[attr-defined]
    assert "FORMATION" in data["/vehicle1/state"][-1].data  # type: ignore[attr-defined]
    assert len(data["/vehicle1/extra"]) >= 1  # discovered after the start
    assert [m.data for m in data[LAND_ALL_TOPIC]] == ["fly: land-all"]  # type: ignore[attr-defined]
    with open(out, "rb") as f:
        meta = list(make_reader(f).iter_metadata())
    assert meta[0].metadata == {"config": "x.yaml"}
