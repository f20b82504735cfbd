"""Count the publishers of a node's input topics on the ROS graph, one topic per call, at a low rate.

The graph look-up (``count_publishers``, about 16 us; ``get_publishers_info_by_topic`` only when the count is too
high) runs for one topic per call and each topic once per ``period_s`` of wall time, so a controller's tick pays a
look-up on a few ticks per period and nothing on the others. The rules are ``supervision/publishers.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rclpy.node import Node

from bpe_quadrotor_ros.supervision.publishers import GraphSchedule, SequenceLatch, WatchedTopic

WATCH_PERIOD_S = 2.0  # [s, wall] each watched topic is looked up once per period


class PublisherWatch:
    """Second publishers on a node's input topics: named warnings, and a relatch when the first one was replaced.

    Args:
        node: whose graph view is asked.
        topics: the watched topics.
        latches: topic -> the :class:`SequenceLatch` of its polled subscription (relatched when the graph shows
            only the expected publishers and every sample since the last accepted one was refused).
        period_s: each topic is looked up once per period [s, the caller's clock].
    """

    def __init__(self, node: Node, topics: Sequence[WatchedTopic],
                 latches: Mapping[str, Callable[[], SequenceLatch | None]] | None = None,
                 period_s: float = WATCH_PERIOD_S) -> None:
        self._node = node
        self._schedule = GraphSchedule(topics, period_s)
        self._latches = dict(latches or {})

    @property
    def warnings(self) -> dict[str, str]:
        """Topic -> the second-publisher warning in force."""
        return self._schedule.warnings

    def check(self, now: float) -> str | None:
        """Look up the next due topic at ``now`` [s]; the new warning line if it has one (else None). Never raises."""
        topic = self._schedule.next_topic(now)
        if topic is None:
            return None
        try:
            n = self._node.count_publishers(topic.topic)
            nodes: list[str] = []
            if n > topic.expected:
                nodes = [_name(i) for i in self._node.get_publishers_info_by_topic(topic.topic)]
        except Exception:  # noqa: BLE001 - a node being destroyed: nothing to look at
            return None
        if n <= topic.expected:
            get = self._latches.get(topic.topic)
            latch = get() if get is not None else None
            if latch is not None and latch.refused_since_accept > 0 and latch.last is not None:
                latch.relatch()
            self._schedule.warnings.pop(topic.topic, None)
            return None
        return self._schedule.report(topic, nodes)


def _name(info: Any) -> str:
    ns = str(getattr(info, "node_namespace", "") or "")
    name = str(getattr(info, "node_name", "") or "")
    return name if ns in ("", "/") else f"{ns.rstrip('/')}/{name}"
