"""Trust without a key on real DDS, in one process: a polled subscription latched onto its first publisher refuses a
second publisher's samples, the graph watch names the second publisher, and fly's domain check finds another
formation's topic. (The flights: test_trust_findings.py; the pure rules: test_trust.py.)
"""

from __future__ import annotations

import time

import pytest
import rclpy
from std_msgs.msg import String

from bpe_quadrotor_ros.flight.domain_check import formation_topics
from bpe_quadrotor_ros.ros.io import STATUS_QOS
from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription
from bpe_quadrotor_ros.ros.publisher_watch import PublisherWatch, graph_counts
from bpe_quadrotor_ros.supervision.publishers import SECOND_PUBLISHER, WatchedTopic

pytestmark = pytest.mark.ros

TOPIC = "/vehicle2/state"


def test_a_second_publisher_is_refused_and_named(ros_domain: int) -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        reader = rclpy.create_node("reader", context=ctx)
        nodes = [rclpy.create_node(name, context=ctx) for name in ("follower_2", "intruder")]  # kept alive
        first, second = (n.create_publisher(String, TOPIC, STATUS_QOS) for n in nodes)
        sub: PolledSubscription[String] = PolledSubscription(reader, String, TOPIC, STATUS_QOS, PolledGroup(),
                                                             latch_rate_hz=33.0)
        now, deadline = 1.0, time.monotonic() + 10.0
        while not sub.poll(now):  # discovery: publish until the first sample is taken
            assert time.monotonic() < deadline, "no sample within 10 s"
            first.publish(String(data="real"))
            time.sleep(0.01)
            now += 0.01
        got: list[str] = []
        for k in range(5):
            second.publish(String(data="forged"))  # its sequence starts at 1: behind the first publisher's
            first.publish(String(data=f"real {k}"))
            time.sleep(0.02)
            now += 0.03
            got += [str(m.data) for m, _ in sub.take_dated(now)]
        assert sub.latch is not None and sub.latch.refused >= 1 and "another publisher" in str(sub.latch.reason)
        assert "forged" not in got and got, got
        watch = PublisherWatch(reader, [WatchedTopic(TOPIC)], period_s=1.0)
        line = watch.check(0.0)
        print(f"{sub.latch.refused} forged samples refused; the watch: {line}")
        assert line is not None and line.startswith(f"{SECOND_PUBLISHER} on {TOPIC}: 2 publishers")
        assert "intruder" in line and "follower_2" in line
        assert watch.check(0.5) is None  # one topic, looked up once a period
        # Another node of the context (the same participant, the same graph) takes the count within the period.
        other = PublisherWatch(rclpy.create_node("reader_2", context=ctx), [WatchedTopic(TOPIC)], period_s=1.0)
        counts = graph_counts(ctx)
        before = counts.lookups
        line = other.check(0.6)
        assert line is not None and "intruder" in line and counts.lookups == before  # the count reused
        nodes[1].destroy_node()  # the intruder leaves the graph
        deadline = time.monotonic() + 10.0
        while reader.count_publishers(TOPIC) > 1:
            assert time.monotonic() < deadline, "the intruder still in the graph after 10 s"
            time.sleep(0.01)
        assert watch.check(1.2) is None and counts.lookups == before + 1  # its next round: looked up again
        assert other.check(1.7) is None and counts.lookups == before + 1  # the other's: that count reused
        assert not watch.warnings and not other.warnings  # both saw the intruder leave
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_domain_check_finds_another_formation(ros_domain: int) -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        assert formation_topics(ros_domain, wait_s=0.3) == []
        other = rclpy.create_node("other", context=ctx)  # kept: a node nobody holds is destroyed
        other.create_publisher(String, "/vehicle1/state", STATUS_QOS)
        assert formation_topics(ros_domain) == ["/vehicle1/state"]
    finally:
        rclpy.try_shutdown(context=ctx)
