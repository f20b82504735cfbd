"""The controllers' side of lockstep (ros/lockstep.py): tick a process's vehicles, then answer the clock owner.

Both shapes of controller process answer the same way: the ``formation`` host for every vehicle it hosts, and a
``follower`` / ``leader`` process (the per-vehicle layout, or a controller on its own computer) for its one vehicle.
A process with ``use_sim_time:=true`` builds a :class:`LockstepAnswer` with its control timer and calls
:meth:`~LockstepAnswer.ready` once the timer exists (at simulated time 0: the clock owner holds the clock there
until every vehicle has said so). Every timer callback is :func:`tick_and_answer`: each vehicle ticks (a finished
one whose process lets it go is released), then one ``/lockstep/ack`` message says which vehicles ticked at the
tick's time (a ``bpe_quadrotor_interfaces/LockstepAnswer``, tagged with the formation key when the flight has one:
the clock owner refuses an answer without a valid tag, so a stranger on the domain cannot step the simulation on a
vehicle's behalf). A process that stops (a signal, the end of every mission) releases its vehicles first
(:meth:`~LockstepAnswer.release`), so the clock moves on while it makes them safe (HOLD, then LAND, which need the
vehicle to be simulated), and waits a moment for its last messages to be delivered (:meth:`~LockstepAnswer.flush`).
A vehicle kept up after its mission (``exit_when_done`` false) keeps answering: the clock owner keeps waiting for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from bpe_quadrotor_interfaces.msg import LockstepAnswer as AnswerMsg
from rclpy.duration import Duration
from rclpy.node import Node

from bpe_quadrotor_ros.control.law import ControlOutput, FollowerInputs, follower_commands
from bpe_quadrotor_ros.ros.auth import FormationAuth
from bpe_quadrotor_ros.ros.io import LOCKSTEP_QOS
from bpe_quadrotor_ros.ros.lockstep import ACK_TOPIC


class _Params(Protocol):
    @property
    def exit_when_done(self) -> bool: ...


class Tickable(Protocol):
    """What :func:`tick_and_answer` needs of a vehicle's controller (``AgentNode``)."""

    vid: int
    finished: bool

    @property
    def params(self) -> _Params: ...

    def tick(self) -> None: ...

    def begin_tick(self) -> Any: ...

    def law_inputs(self, now: float) -> FollowerInputs | None: ...

    def take_output(self, out: ControlOutput) -> tuple[ControlOutput | None, str | None]: ...

    def finish_tick(self, start: Any, computed: tuple[ControlOutput | None, str | None] | None = None) -> None: ...


class LockstepAnswer:
    """Publishes one process's answers on ``/lockstep/ack``.

    Args:
        node: the node that owns the control timer (its ROS clock is the tick's time).
        ids: the vehicles this process answers for; :meth:`ready` names them all at simulated time 0.
        key: the formation key (``supervision.auth.formation_key``), or None: untagged answers.
    """

    def __init__(self, node: Node, ids: Sequence[int], key: bytes | None = None) -> None:
        self._node = node
        self._ids = tuple(int(k) for k in ids)
        self._pub = node.create_publisher(AnswerMsg, ACK_TOPIC, LOCKSTEP_QOS)
        self._auth = FormationAuth(key, min(self._ids))  # the process speaks as its lowest vehicle id

    def now_ns(self) -> int:
        """The node's ROS time [ns, simulated]."""
        return int(self._node.get_clock().now().nanoseconds)

    def ready(self) -> None:
        """Say that the control timer exists (call right after creating it, at simulated time 0)."""
        self.answer(self.now_ns(), self._ids)

    def answer(self, t_ns: int, ticked: Sequence[int], released: Sequence[int] = ()) -> None:
        """Say that ``ticked`` ran the tick at ``t_ns`` and sent what it sends; ``released`` will not tick again."""
        self._pub.publish(self._auth.seal(answer_message(t_ns, ticked, released), ACK_TOPIC))

    def release(self) -> None:
        """Say that none of this process's vehicles will tick again (the process stops)."""
        self.answer(self.now_ns(), (), self._ids)

    def flush(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` [s, wall] until every reader has the answers (before the node is destroyed)."""
        self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


def answer_message(t_ns: int, ticked: Sequence[int], released: Sequence[int] = ()) -> AnswerMsg:
    """The answer for simulated time ``t_ns`` [ns]: vehicles ``ticked``, and ``released`` ones (untagged)."""
    msg = AnswerMsg()
    msg.t_ns = int(t_ns)
    msg.ticked = [int(k) for k in ticked]
    msg.finished = [int(k) for k in released]
    return msg


def tick_batched(group: Sequence[Tickable]) -> None:
    """One control tick of ``group`` with one batched law: every vehicle reads its inputs (``begin_tick``), the
    followers' laws are evaluated in one call (``control.law.follower_commands``, equal to each one-agent call),
    then every vehicle steps its mission and sends (``finish_tick``), in order. Never raises."""
    starts = [a.begin_tick() for a in group]
    rows, owners = [], []
    for k, (a, start) in enumerate(zip(group, starts, strict=True)):
        if start is not None:
            x = a.law_inputs(start.now)
            if x is not None:
                rows.append(x)
                owners.append(k)
    try:
        results = dict(zip(owners, follower_commands(rows), strict=True))
    except Exception:  # noqa: BLE001 - never expected; each vehicle then computes its own command
        results = {}
    for k, (a, start) in enumerate(zip(group, starts, strict=True)):
        if start is None:
            continue
        r = results.get(k)
        a.finish_tick(start, None if r is None else a.take_output(r) if isinstance(r, ControlOutput)
                      else (None, str(r)))


def tick_and_answer(group: Sequence[Tickable], answer: LockstepAnswer | None, batch_from: int | None = None) -> None:
    """One control tick of ``group`` (in order), then the answer (lockstep only, ``answer`` not None).

    A vehicle whose mission is over and whose process lets it go (``exit_when_done``) no longer ticks and is
    released; the others tick whatever their phase (``AgentNode.tick`` never raises). ``batch_from``: with at least
    that many vehicles ticking, one batched law for all (:func:`tick_batched`); None: each vehicle on its own.
    """
    t_ns = answer.now_ns() if answer is not None else 0  # before the ticks: the tick's time, whatever comes meanwhile
    ticking = [a for a in group if not (a.finished and a.params.exit_when_done)]
    if batch_from is not None and len(ticking) >= batch_from:
        tick_batched(ticking)
    else:
        for a in ticking:
            a.tick()
    ticked, released = [], []
    for a in group:
        if a.finished and a.params.exit_when_done:
            released.append(a.vid)
        else:
            ticked.append(a.vid)
    if answer is not None:  # after every send of the tick: the clock owner may step on
        answer.answer(t_ns, ticked, released)
