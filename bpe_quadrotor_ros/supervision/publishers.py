"""Who publishes on a controller's input topics, without a key (pure: no rclpy, no clock).

rclpy on Jazzy hands each taken sample its DDS ``publication_sequence_number`` (the writer's own counter: 1, 2, 3,
... per publisher) but not the publisher's GID, so a sample cannot be tied to the publisher that sent it. Two
things can still be seen:

- :class:`SequenceLatch`: one writer's sequence only goes up, by about the rate times the time elapsed. The latch
  takes the first sample's writer and refuses a sample whose sequence goes back, repeats, or leaps further ahead
  than that writer can have published: a second publisher that started later (its counter starts at 1) or
  publishes at another rate is refused. It is a heuristic, not authentication: a writer that publishes in step
  with the first one (same rate, counters within the bound) passes, and a publisher that replaces the first one
  before it published anything is latched onto.
- :class:`GraphSchedule`: the ROS graph says how many publishers a topic has, and their node names. Asked at a
  low rate (one topic per call, each topic every ``period_s``), never per message; more publishers than a topic
  must have is a named warning (:func:`second_publisher_line`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

SECOND_PUBLISHER = "second publisher"  # log tag of the warning (fly reads it from the controllers' logs)
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"  # rmw's name of a publisher whose node is not discovered yet
SEQ_SLACK = 8  # sequence numbers a writer may run ahead of rate x elapsed (bursts, start-up)
SEQ_RATE_FACTOR = 2.0  # a writer may publish up to twice its nominal rate
SEQ_UNKNOWN_MIN = 2**63  # rmw's "sequence numbers unsupported" is UINT64_MAX


class SequenceLatch:
    """Latch onto the first writer of a topic by its publication sequence numbers.

    Args:
        rate_hz: the writer's nominal rate [Hz] (the motion-capture rate, the control rate, ...); the sequence may
            advance by ``SEQ_RATE_FACTOR * rate_hz * elapsed + SEQ_SLACK`` between two accepted samples.

    Attributes:
        last: sequence number of the newest accepted sample (None before the first).
        refused: samples refused so far.
        reason: why the newest refused sample was refused (None before the first).
    """

    __slots__ = ("rate_hz", "last", "t_last", "refused", "refused_since_accept", "reason")

    def __init__(self, rate_hz: float) -> None:
        if not math.isfinite(rate_hz) or rate_hz < 0.0:
            raise ValueError(f"rate_hz: must be a finite number >= 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.last: int | None = None
        self.t_last = 0.0
        self.refused = 0
        self.refused_since_accept = 0
        self.reason: str | None = None

    def limit(self, now: float) -> int:
        """The highest sequence number the latched writer can have reached at ``now`` [s] (after :attr:`last`)."""
        assert self.last is not None
        elapsed = max(0.0, now - self.t_last)
        return self.last + SEQ_SLACK + math.ceil(SEQ_RATE_FACTOR * self.rate_hz * elapsed)

    def accept(self, seq: int | None, now: float, limit: int | None = None) -> bool:
        """Whether the sample with sequence ``seq`` taken at ``now`` [s] comes from the latched writer.

        ``limit``: :meth:`limit` computed once for a batch taken together (else computed here). A missing or
        unsupported sequence number (None, 0, UINT64_MAX) is accepted: the rmw does not say.
        """
        if seq is None or seq <= 0 or seq >= SEQ_UNKNOWN_MIN:
            return True
        if self.last is None:
            self.last, self.t_last = seq, now
            return True
        top = self.limit(now) if limit is None else limit
        if self.last < seq <= top:
            self.last, self.t_last = seq, now
            self.refused_since_accept = 0
            return True
        self.refused += 1
        self.refused_since_accept += 1
        if seq <= self.last:
            self.reason = f"publication sequence {seq} after {self.last}: another publisher"
        else:
            self.reason = f"publication sequence {seq} leaps ahead of {self.last} (at most {top}): another publisher"
        return False

    def relatch(self) -> None:
        """Forget the latched writer: the next sample latches again (the graph shows one publisher only, and every
        sample since the last accepted one was refused: the first writer was replaced, e.g. a restarted bridge)."""
        self.last = None
        self.refused_since_accept = 0


@dataclass(frozen=True)
class WatchedTopic:
    """A topic whose publishers are counted: at most ``expected`` may publish on it.

    ``extra_ok``: node names that may publish beyond ``expected`` without a warning (the flight tool's monitor
    on the land-all topic). ``latched``: the subscription refuses samples that break the first publisher's sequence
    (False: every sample is taken, the warning says so).
    """

    topic: str
    expected: int = 1
    extra_ok: tuple[str, ...] = ()
    latched: bool = True


class GraphSchedule:
    """Which topic to count next: one per call to :meth:`next_topic`, each every ``period_s`` [s].

    Args:
        topics: the watched topics.
        period_s: each topic is looked up once per period [s] (> 0).
    """

    def __init__(self, topics: Sequence[WatchedTopic], period_s: float) -> None:
        if not math.isfinite(period_s) or period_s <= 0.0:
            raise ValueError(f"period_s: must be > 0, got {period_s!r}")
        self.topics = tuple(topics)
        self.period_s = float(period_s)
        self._i = 0
        self._round_start: float | None = None
        self.warnings: dict[str, str] = {}  # topic -> the warning in force

    def next_topic(self, now: float) -> WatchedTopic | None:
        """The topic to look up at ``now`` [s], or None (this round is done and the next not due yet)."""
        if not self.topics:
            return None
        if self._i == 0:
            if self._round_start is not None and now - self._round_start < self.period_s:
                return None
            self._round_start = now
        topic = self.topics[self._i]
        self._i = (self._i + 1) % len(self.topics)
        return topic

    def report(self, topic: WatchedTopic, nodes: Sequence[str]) -> str | None:
        """Record the publishers' node names of ``topic``; the warning line when it is new (None otherwise).

        A publisher whose node name the graph has not resolved (``UNKNOWN_NODE``, e.g. the flight tool's) stands for
        an allowed extra publisher that is not among the named ones, as far as there are such; any other counts."""
        unknown = [n for n in nodes if UNKNOWN_NODE in n]
        missing_extra = [e for e in topic.extra_ok if e not in nodes]
        foreign = [n for n in nodes if n not in topic.extra_ok and UNKNOWN_NODE not in n]
        foreign += unknown[len(missing_extra):]
        if len(foreign) <= topic.expected:
            self.warnings.pop(topic.topic, None)
            return None
        line = second_publisher_line(topic.topic, nodes, topic.expected, topic.latched)
        if self.warnings.get(topic.topic) == line:
            return None
        self.warnings[topic.topic] = line
        return line


def second_publisher_line(topic: str, nodes: Sequence[str], expected: int, latched: bool = True) -> str:
    """The named warning: ``second publisher on /t: 2 publishers (nodes a, b), 1 expected; ...``."""
    names = ", ".join(n or "?" for n in nodes)
    what = ("samples that break the first publisher's sequence are refused" if latched
            else "every sample is taken")
    return f"{SECOND_PUBLISHER} on {topic}: {len(nodes)} publishers (nodes {names}), {expected} expected; {what}"


def refusal_summary(refused: Mapping[str, tuple[int, str | None]]) -> str:
    """One line of the latch refusals per topic: ``/t: 3 refused (why)``."""
    return "; ".join(f"{t}: {n} refused ({why})" for t, (n, why) in sorted(refused.items()) if n)
