"""Subscriptions read at the consumer's own rate, with no executor wake-up per message.

rclpy's executors cost about 1 ms of Python per wake-up on the machines this package targets, and a callback
subscription wakes the executor for every message: 100 Hz motion capture of a few neighbours costs a third of a
core that way. A :class:`PolledSubscription` is a normal rclpy subscription (it shows in ``ros2 node info``, its
QoS is matched by DDS as usual) whose callback group never lets an executor wait on it; its owner takes what has
arrived when it needs it (``take_message`` on the subscription handle, a C call), typically once per control tick.

Time of arrival: DDS stamps each sample on reception (``received_timestamp``, system clock); for a node on the
system clock that is the exact age of the data. Where the rmw gives no stamp, or the node runs on another clock
(simulated time), the sample is dated by the previous poll (it arrived after that one, so the age is never
under-estimated; it may be over-estimated by one poll period, so a staleness check errs on the safe side).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar, cast

from rclpy.callback_groups import CallbackGroup
from rclpy.context import Context
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile

from bpe_quadrotor_ros.supervision.publishers import SequenceLatch

T = TypeVar("T")


class PolledGroup(CallbackGroup):
    """Callback group that no executor ever runs: its entities are read by their owner (``take_message``).

    Executors build their wait set only from entities whose group ``can_execute``, so a subscription in this
    group never wakes an executor; DDS keeps its samples (up to the QoS history depth) until the owner drains
    them with :func:`take_all`. One instance may hold any number of entities.
    """

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        # Never called: beginning_execution never grants an execution.
        return None


def take_all(sub: Any) -> list[tuple[Any, int | None, int | None]]:
    """Every sample queued on a (polled) subscription, oldest first.

    Args:
        sub: rclpy subscription; with ``raw=True`` the messages come back as CDR ``bytes``.

    Returns:
        ``(message, received_ns, source_ns)`` per sample: when DDS received it and when it was published
        [ns, UNIX, system clock]; None (or 0) where the middleware does not say.
    """
    out: list[tuple[Any, int | None, int | None]] = []
    # Holding the handle keeps a concurrent destroy from freeing it mid-drain (as the executor does).
    with sub.handle:
        take = sub.handle.take_message
        while (got := take(sub.msg_type, sub.raw)) is not None:
            info = got[1]
            out.append((got[0], info.get("received_timestamp"), info.get("source_timestamp")))
    return out


def take_sequenced(sub: Any) -> list[tuple[Any, int | None, int | None]]:
    """Every sample queued on a subscription, oldest first: ``(message, received_ns, publication_sequence)``.

    The sequence is the writer's own DDS counter (None where the rmw does not say); see
    ``supervision/publishers.py`` for what it can and cannot tell.
    """
    out: list[tuple[Any, int | None, int | None]] = []
    with sub.handle:
        take = sub.handle.take_message
        while (got := take(sub.msg_type, sub.raw)) is not None:
            info = got[1]
            out.append((got[0], info.get("received_timestamp"), info.get("publication_sequence_number")))
    return out


def _ignore(msg: Any) -> None:  # never called: the group keeps the subscription out of every wait set
    return None


class PolledSubscription(Generic[T]):
    """The newest message of one topic, taken on demand.

    Args:
        node: the owning node (the subscription is created on it).
        msg_type: message class.
        topic: topic name.
        qos: QoS profile (depth 1 for sensor data: the newest sample is all a poll wants).
        group: the :class:`PolledGroup` (one per node is enough).
        on_system_clock: the node's clock is the system clock, so DDS reception stamps are on it.
        convert: optional function applied once to the newest message, on first use of :attr:`value`.
        raw: take the messages serialised (CDR ``bytes``; ``convert`` then decodes them), which skips building
            the message's Python objects.

    Attributes:
        count: messages taken so far.
        t_rx: arrival time [s, node clock] of the newest message, None before the first.
    """

    __slots__ = ("_sub", "_convert", "_validate", "_raw", "_value", "_converted", "_system", "_last_poll", "count",
                 "t_rx", "rejected", "reject_reason", "latch", "judge", "_latch_valid")

    def __init__(
        self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, group: PolledGroup, *,
        on_system_clock: bool = True, convert: Callable[[Any], T] | None = None,
        validate: Callable[[T], str | None] | None = None, raw: bool = False, latch_rate_hz: float | None = None,
        judge: Callable[[], Callable[[Any, T, float], str | None]] | None = None,
        latch_valid: Callable[[Any], bool] | None = None,
    ) -> None:
        # No QoS event handlers: in this group they could never run, and every executor that has the node walks
        # each of its event handlers on every wake-up (rclpy checks each against the whole wait set: quadratic).
        self._sub = node.create_subscription(
            msg_type, topic, _ignore, qos, callback_group=group, raw=raw,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._convert = convert
        self._validate = validate
        self._raw: Any = None
        self._value: Any = None
        self._converted = False
        self._system = on_system_clock
        self._last_poll: float | None = None
        self.count = 0
        self.t_rx: float | None = None
        self.rejected = 0  # samples refused by ``validate`` (or whose conversion raised)
        self.reject_reason: str | None = None  # why the last one was refused
        # Samples that break the first writer's publication sequence are dropped before anything else looks at them
        # (another publisher on the topic); None: every sample is taken.
        self.latch: SequenceLatch | None = None if latch_rate_hz is None else SequenceLatch(latch_rate_hz)
        # Content a sample must have to count for the latch (``latch_valid(message)``): junk from another publisher
        # neither moves the latch nor is refused by it, so a fast junk publisher whose numbers catch up with the
        # first writer's cannot take the latch over; the reader refuses the junk for its content.
        self._latch_valid = latch_valid
        # A stateful check of each valid sample against the last accepted one (motion-capture plausibility); made
        # here from its factory, one per subscription.
        self.judge: Callable[[Any, T, float], str | None] | None = None if judge is None else judge()

    def take_all(self) -> list[tuple[Any, float | None]]:
        """Every message waiting (oldest first) with its DDS reception time [s, system clock] or None.

        Does not change the newest sample kept by :meth:`poll`; for readers that want each message (state
        topics, recorders). A closed subscription (node destroyed) gives an empty list.
        """
        latch = self.latch
        try:
            taken = take_all(self._sub) if latch is None else take_sequenced(self._sub)
        except Exception:  # noqa: BLE001 - InvalidHandle after destroy_node: nothing to take
            return []
        if latch is None or not taken:
            return [(msg, rx * 1e-9 if rx else None) for msg, rx, _ in taken]
        now = self._last_poll if self._last_poll is not None else 0.0
        limit = latch.limit(now) if latch.last is not None else None
        valid = self._latch_valid
        return [(msg, rx * 1e-9 if rx else None) for msg, rx, seq in taken
                if (valid is not None and not valid(msg)) or latch.accept(seq, now, limit)]

    def wait(self, timeout_s: float, context: Context) -> bool:
        """Block until a message is waiting to be taken or ``timeout_s`` [s, wall] has passed, without polling (one
        rcl wait set); True if one is waiting. A closed subscription sleeps out the timeout and gives False."""
        try:
            ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
            ws.clear_entities()
            ws.add_subscription(self._sub.handle)
            ws.wait(max(0, int(timeout_s * 1e9)))
            return bool(ws.get_ready_entities("subscription"))
        except Exception:  # noqa: BLE001 - InvalidHandle after destroy_node, or a context shutting down
            time.sleep(max(0.0, timeout_s))
            return False

    def take_dated(self, now: float) -> list[tuple[Any, float]]:
        """Every message waiting (oldest first), each dated on the node clock as :meth:`poll` dates the newest.

        Does not change what :meth:`poll` keeps; for readers that judge each message (state topics).
        """
        previous, self._last_poll = self._last_poll, now
        fallback = now if previous is None else previous
        return [(msg, min(now, rx) if self._system and rx is not None else fallback) for msg, rx in self.take_all()]

    def poll(self, now: float) -> bool:
        """Take what has arrived; keep the newest. Returns True if a new message arrived since the last poll.

        ``now`` [s, node clock]: without a DDS stamp the sample is dated by the previous poll (``now`` at the
        first), the latest time it cannot have arrived after.
        """
        previous, self._last_poll = self._last_poll, now
        taken = self.take_all()
        if not taken:
            return False
        self.count += len(taken)
        if self._validate is not None:
            # Newest valid sample first; a glitch (NaN, a zero quaternion, ...) is refused and counted, and the last
            # good sample stays: one bad sample is not a fault, a stream of them makes the data stale.
            for msg, rx in reversed(taken):  # noqa: B007 - rx of the one kept is used below
                why = self._check(msg, now)
                if why is None:
                    break
                self.rejected += 1
                self.reject_reason = why
            else:
                return False
        else:
            msg, rx = taken[-1]
        self._raw, self._converted = msg, self._validate is not None
        if self._system and rx is not None:
            self.t_rx = min(now, rx)
        else:
            self.t_rx = now if previous is None else previous
        return True

    def _check(self, msg: Any, now: float) -> str | None:
        """Convert ``msg`` and validate it (keeping the value); the reason it is refused, or None."""
        try:
            value = msg if self._convert is None else self._convert(msg)
        except (ArithmeticError, ValueError, TypeError) as exc:
            return f"{type(exc).__name__}: {exc}"
        assert self._validate is not None
        why = self._validate(value)
        if why is None and self.judge is not None:
            try:
                why = self.judge(msg, value, now)
            except (ArithmeticError, ValueError, TypeError) as exc:
                why = f"{type(exc).__name__}: {exc}"
        if why is None:
            self._value = value
        return why

    @property
    def topic(self) -> str:
        """The subscribed topic name."""
        return str(self._sub.topic_name)

    @property
    def message(self) -> Any:
        """The newest message as received (None before the first)."""
        return self._raw

    @property
    def value(self) -> T:
        """The newest message, converted once (``convert``); raises whatever ``convert`` raises."""
        if not self._converted:
            self._value = self._raw if self._convert is None or self._raw is None else self._convert(self._raw)
            self._converted = True
        return self._value

    @property
    def has_value(self) -> bool:
        return self._raw is not None


class SharedPolled(Generic[T]):
    """One reader's view of a :class:`PolledSubscription` that every node of a process reading the topic shares.

    Each sample is taken and converted once, by whichever reader polls first after it arrived; each view keeps
    only whether it has seen the newest one. Same reading interface as :class:`PolledSubscription` (:meth:`poll`,
    :attr:`value`, :attr:`t_rx`, ...). Made by :class:`SharedSubscriptions`.
    """

    __slots__ = ("_shared", "_seen")

    def __init__(self, shared: _Shared) -> None:
        self._shared = shared
        self._seen = 0

    def poll(self, now: float) -> bool:
        """Take what has arrived (``now`` [s, node clock]); True if this view has not seen the newest sample yet.

        On the system clock every view's poll takes from the subscription, as a subscription of its own would: a
        sample that arrives between two readers' polls of one tick reaches the later reader. On simulated time
        (lockstep) the nodes of a tick poll at the same ``now`` while the clock owner waits for them: the first
        poll at a ``now`` takes, the others read what it took (their takes would be empty, a few microseconds
        each). A sample is converted once either way."""
        sh = self._shared
        if (now != sh.polled_at or sh.system) and sh.sub.poll(now):
            sh.seq += 1
        sh.polled_at = now
        fresh = sh.seq != self._seen
        self._seen = sh.seq
        return fresh

    @property
    def topic(self) -> str:
        return self._shared.sub.topic

    @property
    def message(self) -> Any:
        return self._shared.sub.message

    @property
    def value(self) -> T:
        return cast(T, self._shared.sub.value)

    @property
    def has_value(self) -> bool:
        return self._shared.sub.has_value

    @property
    def t_rx(self) -> float | None:
        return self._shared.sub.t_rx


    @property
    def count(self) -> int:
        return self._shared.sub.count

    @property
    def rejected(self) -> int:
        return self._shared.sub.rejected

    @property
    def reject_reason(self) -> str | None:
        return self._shared.sub.reject_reason

    @property
    def latch(self) -> SequenceLatch | None:
        return self._shared.sub.latch

    @property
    def judge(self) -> Any:
        return self._shared.sub.judge


class _Shared:
    __slots__ = ("sub", "seq", "spec", "polled_at", "system")

    def __init__(self, sub: PolledSubscription[Any], spec: tuple[Any, ...], system: bool) -> None:
        self.sub = sub
        self.seq = 0
        self.spec = spec
        self.polled_at: float | None = None  # ``now`` of the last poll
        self.system = system  # on the system clock: every poll takes


class SharedSubscriptions:
    """Polled subscriptions of one process, one per topic whatever the number of its nodes that read it.

    In the ``formation`` process a neighbour's motion capture is read by its own node and by every follower that
    senses it: one subscription (on the first node that asks) takes and converts each sample once for all of them.
    """

    def __init__(self) -> None:
        self._by_topic: dict[str, _Shared] = {}

    def subscribe(
        self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, group: PolledGroup, *,
        on_system_clock: bool = True, convert: Callable[[Any], T] | None = None,
        validate: Callable[[T], str | None] | None = None, raw: bool = False, latch_rate_hz: float | None = None,
        judge: Callable[[], Callable[[Any, T, float], str | None]] | None = None,
    ) -> SharedPolled[T]:
        """A view of ``topic`` (arguments as for :class:`PolledSubscription`; the first caller's node owns it).

        Raises:
            ValueError: the topic is already shared with another type, QoS, clock or conversion.
        """
        spec = (msg_type, qos, on_system_clock, convert, validate, raw, latch_rate_hz, judge)
        shared = self._by_topic.get(topic)
        if shared is None:
            sub: PolledSubscription[T] = PolledSubscription(
                node, msg_type, topic, qos, group, on_system_clock=on_system_clock, convert=convert,
                validate=validate, raw=raw, latch_rate_hz=latch_rate_hz, judge=judge)
            shared = self._by_topic[topic] = _Shared(sub, spec, on_system_clock)
        elif shared.spec != spec:
            raise ValueError(f"{topic}: shared with another type, QoS, clock or conversion")
        return SharedPolled(shared)
