"""Count the publishers of a node's input topics on the ROS graph, one topic per call, at a low rate.

The graph look-up (``count_publishers``, about 16 us; ``get_publishers_info_by_topic`` only when the count is too
high) runs for one topic per call and each topic once per ``period_s`` of wall time, so a controller's tick pays a
look-up on a few ticks per period and nothing on the others. The nodes of one context share one DDS participant,
so one graph: their watches share the counts (:class:`GraphCounts`), and a topic that several nodes of a formation
process read (a vehicle's motion capture, its state) is counted once per period for all of them. A look-up costs in
proportion to the graph (about 1 ms at 100 vehicles, where the nodes' own look-ups were 11 % of the formation
process's main thread). The rules are ``supervision/publishers.py``.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rclpy.context import Context
from rclpy.node import Node

from bpe_quadrotor_ros.supervision.publishers import GraphSchedule, SequenceLatch, WatchedTopic

WATCH_PERIOD_S = 2.0  # [s, wall] each watched topic is looked up once per period


class GraphCounts:
    """The publisher counts of one context's graph: topic -> (when [s, the callers' clock], count)."""

    def __init__(self) -> None:
        self.counts: dict[str, tuple[float, int]] = {}
        self.lookups = 0  # graph look-ups made (tests, profiles)

    def count(self, node: Node, topic: str, now: float, period_s: float) -> int:
        """``topic``'s publisher count: the one a node of this context looked up less than ``period_s`` before
        ``now`` (on the same clock: a time ahead of ``now`` counts as stale), else a new look-up."""
        seen = self.counts.get(topic)
        if seen is not None and 0.0 <= now - seen[0] < period_s:
            return seen[1]
        n = node.count_publishers(topic)
        self.lookups += 1
        self.counts[topic] = (now, n)
        return n


_SHARED: weakref.WeakKeyDictionary[Context, GraphCounts] = weakref.WeakKeyDictionary()


def graph_counts(context: Context) -> GraphCounts:
    """The counts shared by the nodes of ``context``."""
    counts = _SHARED.get(context)
    if counts is None:
        counts = _SHARED[context] = GraphCounts()
    return counts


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
        self._counts = graph_counts(node.context)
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
            n = self._counts.count(self._node, topic.topic, now, self._schedule.period_s)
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
