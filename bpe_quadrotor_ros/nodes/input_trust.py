"""What a controller can tell, without a key, about who feeds its inputs (second publishers, refused samples).

Each input topic of a controller (motion capture, neighbour states, the start) latches onto its first publisher by
the publication sequence numbers (``supervision/publishers.py``; the land-all topic is not latched: landing is the
safe direction, and ``fly`` publishes it too). The ROS graph is asked, at a low rate, how many publishers each
input topic and the lockstep ``/clock`` have; more than one is a named warning on the console (tag
:data:`~bpe_quadrotor_ros.supervision.publishers.SECOND_PUBLISHER`, which ``fly`` collects into summary.json) and
on ``/diagnostics``. And the vehicle's own motion capture is cross-checked with PX4's estimate
(``supervision/plausibility.py``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from rclpy.node import Node

from bpe_quadrotor_ros.config.schema import SafetyConfig
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.ros.lockstep import CLOCK_TOPIC
from bpe_quadrotor_ros.ros.publisher_watch import PublisherWatch
from bpe_quadrotor_ros.supervision.plausibility import MocapLimits
from bpe_quadrotor_ros.supervision.publishers import SequenceLatch, WatchedTopic, refusal_summary

FLY_MONITOR_NODE = "fly_monitor"  # the flight tool's node: it may publish land-all besides the leader
PX4_ESTIMATE_MAX_AGE_S = 0.15  # [s, link clock] an older PX4 estimate is not compared with motion capture


def mocap_limits(safety: SafetyConfig) -> MocapLimits:
    """The motion-capture plausibility bounds of an experiment file's ``safety`` section."""
    return MocapLimits(max_speed=float(safety.mocap_max_speed), max_accel=float(safety.mocap_max_accel),
                       max_velocity_error=float(safety.mocap_max_velocity_error),
                       max_attitude_error_deg=float(safety.mocap_max_attitude_error_deg))


def px4_estimate(link: Callable[[], Any], clock: Callable[[], float]) -> Callable[[], tuple[Any, Any]]:
    """A reference for the own-vehicle cross-check: PX4's (R, v) from the link's telemetry, each None when missing
    or older than :data:`PX4_ESTIMATE_MAX_AGE_S` on ``clock`` (the link's clock)."""

    def reference() -> tuple[FloatArray | None, FloatArray | None]:
        tel: Any = getattr(link(), "telemetry", None)
        t_att, t_pos = getattr(tel, "t_attitude", None), getattr(tel, "t_position", None)
        if t_att is None or t_pos is None:  # no link, or one without telemetry (a test's fake)
            return None, None
        now = clock()
        R = tel.R if now - t_att <= PX4_ESTIMATE_MAX_AGE_S else None
        v = tel.v if now - t_pos <= PX4_ESTIMATE_MAX_AGE_S else None
        return R, v

    return reference


class InputTrust:
    """The second-publisher watch and the latch refusals of one controller.

    Args:
        node: the controller.
        topics: its latched input topics -> a getter of the topic's latch (None for a topic without one).
        land_topic: the land-all topic (counted, the flight tool's monitor allowed besides the leader).
        lockstep: the node runs on the lockstep ``/clock`` (counted too).
        warn: where a new warning line goes (the node's logger).
    """

    def __init__(self, node: Node, topics: Mapping[str, Callable[[], SequenceLatch | None]], land_topic: str,
                 lockstep: bool, warn: Callable[[str], None]) -> None:
        watched = [WatchedTopic(t) for t in topics]
        watched.append(WatchedTopic(land_topic, 1, (FLY_MONITOR_NODE,), latched=False))
        if lockstep:
            watched.append(WatchedTopic(CLOCK_TOPIC, latched=False))
        self._watch = PublisherWatch(node, watched, dict(topics))
        self._latches = dict(topics)
        self._warn = warn
        self._refusals = ""

    def check(self) -> None:
        """One graph look-up at most (each topic every ``WATCH_PERIOD_S`` of wall time); warn on news."""
        line = self._watch.check(time.monotonic())
        if line is not None:
            self._warn(line)
        refused = {t: (lt.refused, lt.reason) for t, get in self._latches.items()
                   if (lt := get()) is not None and lt.refused}
        if refused:
            text = refusal_summary(refused)
            if text != self._refusals:
                self._refusals = text
                self._warn(f"samples refused as another publisher's: {text}")

    @property
    def warnings(self) -> dict[str, str]:
        """Topic -> the second-publisher warning in force."""
        return self._watch.warnings

    def diagnostics(self) -> dict[str, str]:
        """Key-values for ``/diagnostics`` (empty when nothing is wrong)."""
        kv: dict[str, str] = {}
        if self.warnings:
            kv["second_publishers"] = "; ".join(sorted(self.warnings))
        if self._refusals:
            kv["foreign_samples"] = self._refusals
        return kv


def latched(subs: Iterable[Any]) -> dict[str, Callable[[], SequenceLatch | None]]:
    """Topic -> latch getter of polled subscriptions (``PolledSubscription`` has ``latch`` and ``topic``)."""
    def getter(sub: Any) -> Callable[[], SequenceLatch | None]:
        return lambda: sub.latch

    return {s.topic: getter(s) for s in subs}
