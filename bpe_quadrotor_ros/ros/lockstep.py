"""Lockstep simulated time: the rules shared by the clock owner (``mock_fleet``) and the controllers.

PX4's SITL lockstep, for this project: the fleet owns time. It advances every vehicle's physics in fixed loop
steps, publishes ``/clock`` after each step, and at every control period stops until every controller of the
formation has answered that period's motion capture. Pure: no rclpy, no clock, no socket; times are integer
nanoseconds of simulated time so that the fleet and rcl's timers agree exactly on which step a tick falls on.

The protocol (topic :data:`ACK_TOPIC`, ``bpe_quadrotor_interfaces/LockstepAnswer``, reliable, transient local;
tagged with the formation key when the flight is signed, and the fleet then takes only answers with a valid tag;
here as the list :func:`encode_ack` makes of one):

- ``[t_ns, k1, k2, ...]``: the controllers of vehicles ``k1, k2, ...`` (``ticked``) ran their control tick at
  simulated time ``t_ns`` and have sent what that tick sends (the setpoint, a command, or nothing while they do not
  stream yet: WAIT_LINK, PRESTREAM). A negative id ``-k`` (``finished``) releases vehicle k: its mission is over
  and its controller will not tick again, so the fleet stops waiting for it.
- ``/clock`` stays ``rosgraph_msgs/Clock`` (what every ROS tool reads) and carries no tag: the controllers follow
  it; a foreign clock is a second publisher on a topic that must have one (docs/security.md).
- Every controller process (the ``formation`` host for the vehicles it hosts, a ``follower`` / ``leader`` process
  for its one; nodes/lockstep_answer.py) publishes ``[0, ids...]`` once its control timer exists (it was created
  at simulated time 0: the fleet holds the clock at 0 until every vehicle has said so), then one message per tick
  of its timer, after every controller of the process has ticked, whatever its phase. So the rule needs no
  streaming: every controller answers every period from the first, and the fleet never guesses whether a silent
  vehicle is slow or idle.
- rcl's timers on ROS time fire at the first clock value >= ``n * period_ns`` (the timer was created at 0,
  ``period_ns = int(1e9 / control_hz)``, as rclpy computes it), which :class:`TickSchedule` predicts.
- A controller that does not answer within ``timeout_s`` of wall time is a lockstep fault: the fleet logs it
  (``LOCKSTEP_FAULT``), names it in its summary, and stops waiting for it (it never waits forever).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

ACK_TOPIC = "/lockstep/ack"
CLOCK_TOPIC = "/clock"
LOCKSTEP_FAULT = "lockstep fault"  # log tag of a controller that did not answer in time (fly's report reads it)
SUMMARY_TAG = "lockstep summary: "  # the fleet's last log line, JSON after the tag (fly reads it)
CLOCK_REAL, CLOCK_LOCKSTEP = "real", "lockstep"
CLOCKS = (CLOCK_REAL, CLOCK_LOCKSTEP)


def timer_period_ns(hz: float) -> int:
    """The period [ns] rclpy gives ``create_timer(1.0 / hz)`` (``int(period_s * 1e9)``)."""
    return int(float(1.0 / hz) * 1e9)


def encode_ack(t_ns: int, ticked: Iterable[int], released: Iterable[int] = ()) -> list[int]:
    """The ack message's data: ``[t_ns, ticked ids..., -released ids...]``."""
    return [int(t_ns), *(int(k) for k in ticked), *(-int(k) for k in released)]


def decode_ack(data: Sequence[int]) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    """``(t_ns, ticked ids, released ids)`` of an ack's data; ``(-1, (), ())`` for an empty one."""
    if not data:
        return -1, (), ()
    ids = [int(v) for v in data[1:]]
    return int(data[0]), tuple(k for k in ids if k > 0), tuple(-k for k in ids if k < 0)


class TickSchedule:
    """Which clock values a control timer created at simulated time 0 fires on.

    Args:
        period_ns: the timer's period [ns] (:func:`timer_period_ns`).
    """

    def __init__(self, period_ns: int) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns: must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self.next_ns = self.period_ns

    def fires(self, t_ns: int) -> bool:
        """True if the clock's move to ``t_ns`` fires the timer (once, however many periods it crossed)."""
        if t_ns < self.next_ns:
            return False
        self.next_ns += ((t_ns - self.next_ns) // self.period_ns + 1) * self.period_ns
        return True


@dataclass
class AckTracker:
    """Who the fleet still waits for: the controllers' newest answered tick, per vehicle id.

    Attributes:
        ids: every vehicle of the fleet.
        answered: vehicle id -> simulated time [ns] of its newest tick (-1: none yet).
        released: vehicles whose mission ended (never waited for again).
        faulted: vehicles that did not answer in time: ``(id, t_ns of the tick)`` (never waited for again).
    """

    ids: tuple[int, ...]
    answered: dict[int, int] = field(default_factory=dict)
    released: set[int] = field(default_factory=set)
    faulted: list[tuple[int, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.answered = {k: -1 for k in self.ids}

    def take(self, data: Sequence[int]) -> None:
        """Account for one ack message (unknown ids are ignored)."""
        t_ns, ticked, released = decode_ack(data)
        for k in ticked:
            if k in self.answered and t_ns > self.answered[k]:
                self.answered[k] = t_ns
        self.released.update(k for k in released if k in self.answered)

    def waited(self) -> tuple[int, ...]:
        """Vehicles the fleet waits for (neither released nor faulted)."""
        out = {k for k, _ in self.faulted} | self.released
        return tuple(k for k in self.ids if k not in out)

    def missing(self, t_ns: int) -> tuple[int, ...]:
        """Waited-for vehicles that have not answered the tick at ``t_ns`` (or a later one) yet."""
        return tuple(k for k in self.waited() if self.answered[k] < t_ns)

    def fault(self, ids: Iterable[int], t_ns: int) -> None:
        """Give up on ``ids`` at the tick ``t_ns`` (they did not answer within the wall-time bound)."""
        self.faulted.extend((int(k), int(t_ns)) for k in ids)
