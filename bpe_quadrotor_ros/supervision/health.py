"""How a failed vehicle propagates through the formation (pure: no rclpy, no clock; times are passed in).

Every vehicle publishes its state (``/vehicle{k}/state``, ``bpe_quadrotor_interfaces/VehicleState``) at once on a
change and at least every ``STATE_PERIOD_S``. Each vehicle *watches* some others' states (:func:`watched_ids`) and
turns them into faults for its own mission (:func:`peer_verdict`); the mission then leaves the formation as for any
fault (HOLD, then LAND). The policy, ``safety.on_failure`` (docs/safety.md, "Failure propagation"):

- ``dependents`` (default): a follower watches its neighbours and the leader. A watched vehicle counts as failed
  when its state is stale (older than the staleness bound), when it is in SAFE_HOLD, EXTERNAL or FAILED, when it is
  LANDING or DONE after a failure, when it reports itself unhealthy while flying the law (OFFBOARD, FORMATION), when
  it is back on the ground phases after the start (a restarted controller) or reports a phase this package does
  not know. A watched vehicle never heard from is a failure once the formation has started; before, it only
  withholds the watcher's readiness (``Verdict.missing``), so a formation never starts blind. So does, before the
  start, a stale state of a vehicle that is not armed yet (WAIT_LINK, PRESTREAM, and it said disarmed): its
  computer stalled or restarts on the ground, nothing flies on its behalf; from ARMING on, or armed, a stale state
  is a failure whenever it happens. A
  follower that leaves the formation shows SAFE_HOLD, so whoever senses *it* leaves in turn: the failure follows
  the sensing graph, one state message per hop, and a vehicle whose chain to the leader is intact flies on. The
  leader watches nobody (it senses no one); every follower watches it, so a failed leader takes every follower out
  of the formation.
- ``all``: the same, and the leader watches every follower; any failed vehicle makes it announce land-all.

Two further rules: a leader that itself leaves the formation on a failure, or that sees any vehicle fail before the
start (the formation needs every vehicle ready), announces land-all (``leader_land_all``);
and a watched vehicle that lands *as planned* (LANDING or DONE, no failure: its formation time is over, or a
land-all reached it) is not a failure - the watcher's formation is over too, and it lands (``Verdict.ended``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.supervision.mission import Phase

__all__ = [
    "ON_FAILURE_ALL", "ON_FAILURE_DEPENDENTS", "STATE_PERIOD_S", "PeerState", "Verdict", "dependents",
    "leader_land_all", "parse_state", "peer_verdict", "state_staleness_s", "watched_ids",
]

ON_FAILURE_DEPENDENTS = "dependents"
ON_FAILURE_ALL = "all"
STATE_PERIOD_S = 0.1  # [s] a vehicle's state is published at least this often (and at once on a change)
# A state counts as stale only after this many publication periods, whatever staleness_s: the topic runs at 10 Hz, so
# 5 periods tolerate 0.4 s of silence (a GC pause, a starved slice, one repaired reliable sample over a radio) and a
# dead controller is still found within 0.5-0.6 s, well inside the link's 1.5 s dead-heartbeat bound.
MIN_STATE_PERIODS = 5.0
MAX_PHASE_CHARS = 32  # a phase name is at most this long (the longest is 11)
MAX_STATE_ITEMS = 64  # faults or failures a state may list (a real one has a few)
MAX_STATE_TEXT = 1000  # characters of one fault or failure

KNOWN_PHASES = frozenset(p.value for p in Phase)
FAILED_PHASES = frozenset({"SAFE_HOLD", "EXTERNAL", "FAILED"})
LANDING_PHASES = frozenset({"LANDING", "DONE"})  # a failure when the vehicle's mission recorded one
FINAL_PHASES = frozenset({"DONE", "FAILED"})  # the vehicle's process stops publishing: judged by phase, never stale
FLYING_PHASES = frozenset({"OFFBOARD", "FORMATION"})  # where "unhealthy" counts (earlier phases: its own business)
GROUND_PHASES = frozenset({"WAIT_LINK", "PRESTREAM", "ARMING", "TAKEOFF"})  # a failure once the formation started
# Not armed yet: a vehicle whose state goes stale here before the start, and whose last state said it was disarmed, is
# not ready (nothing flies on its behalf), not failed; from ARMING on, or armed, a silence is a failure even before
# the start.
UNARMED_PHASES = frozenset({"WAIT_LINK", "PRESTREAM"})


@dataclass(frozen=True)
class PeerState:
    """What one vehicle's state message says, as far as its watchers care.

    Attributes:
        id: the vehicle's id; phase: its mission phase (``mission.Phase`` value); healthy: no current fault;
        failed: its mission recorded a failure (it is on the safe path); faults: its current fault reasons;
        ready: its ready flag (the leader's start); t: reception time [s, the watcher's clock];
        armed: its vehicle may be armed: False only when the state says ``"armed": false``.
    """

    id: int
    phase: str
    healthy: bool
    failed: bool
    faults: tuple[str, ...]
    ready: bool
    t: float
    armed: bool = True


def parse_state(msg: Any, t: float) -> PeerState:
    """Read a state message (``VehicleState``: any object with its fields) received at ``t`` [s].

    A typed message cannot be malformed, but it can be hostile: strings and lists of any length. What a watcher
    keeps is bounded, and a message past the bounds is refused whole.

    Raises:
        InputError: a field out of its bounds (the message says which).
    """
    try:
        vid, phase = int(msg.id), str(msg.phase)
        faults, failures = list(msg.faults), list(msg.failures)
        ready, healthy, armed = bool(msg.ready), bool(msg.healthy), bool(msg.armed)
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(f"state message: {type(exc).__name__}: {exc}") from None
    if len(phase) > MAX_PHASE_CHARS:
        raise InputError(f"state message: phase of {len(phase)} characters (at most {MAX_PHASE_CHARS})")
    for name, items in (("faults", faults), ("failures", failures)):
        if len(items) > MAX_STATE_ITEMS:
            raise InputError(f"state message: {len(items)} {name} (at most {MAX_STATE_ITEMS})")
        if any(len(str(x)) > MAX_STATE_TEXT for x in items):
            raise InputError(f"state message: a {name[:-1]} longer than {MAX_STATE_TEXT} characters")
    return PeerState(
        id=vid, phase=phase, healthy=healthy, failed=bool(failures),
        faults=tuple(str(f)[:200] for f in faults[:8]), ready=ready, t=float(t), armed=armed,
    )


def state_staleness_s(staleness_s: float) -> float:
    """The age [s] past which a state counts as stale: ``staleness_s``, but never under ``MIN_STATE_PERIODS``
    publication periods."""
    return max(float(staleness_s), MIN_STATE_PERIODS * STATE_PERIOD_S)


@dataclass(frozen=True)
class Verdict:
    """What a vehicle's watched states mean for it.

    Attributes:
        faults: one reason per failed watched vehicle (e.g. "vehicle 1 state stale (0.62 s)"), sorted by id.
        ended: watched vehicles that landed as planned (their formation is over).
        missing: watched vehicles never heard from, or silent while not armed yet, before the start (the watcher
            must not report ready).
    """

    faults: tuple[str, ...] = ()
    ended: tuple[int, ...] = ()
    missing: tuple[int, ...] = ()


def peer_verdict(
    now: float, watched: Sequence[int], states: Mapping[int, PeerState], staleness_s: float, started: bool
) -> Verdict:
    """Judge the watched vehicles at ``now`` [s] from their newest ``states``.

    Args:
        watched: ids to judge (from :func:`watched_ids`).
        states: newest state per id (missing: none received yet).
        staleness_s: the experiment's ``safety.staleness_s`` (floored by :func:`state_staleness_s`).
        started: the formation has started (t0 reached): from then on a vehicle never heard from is failed too;
            before, its process may still be starting (it is ``missing``).
    """
    limit = state_staleness_s(staleness_s)
    faults: list[str] = []
    ended: list[int] = []
    missing: list[int] = []
    for k in sorted(watched):
        s = states.get(k)
        if s is None:
            if started:
                faults.append(f"vehicle {k} state never received")
            else:
                missing.append(k)
            continue
        age = now - s.t
        if s.phase not in KNOWN_PHASES:
            faults.append(f"vehicle {k} reports an unknown phase {s.phase!r}")
        elif s.phase in FINAL_PHASES or s.phase in LANDING_PHASES:
            # A finished vehicle's process stops publishing: its last word stands, stale or not.
            if s.failed or s.phase == "FAILED":
                faults.append(f"vehicle {k} {s.phase}")
            elif s.phase in FINAL_PHASES or age <= limit:
                ended.append(k)
            else:
                faults.append(f"vehicle {k} state stale ({age:.2f} s)")
        elif math.isfinite(age) and age > limit and not started and s.phase in UNARMED_PHASES and not s.armed:
            # A ground computer that stalls before take-off delays the start, it does not abort it. Armed (a
            # controller restarted under a vehicle in the air starts again in WAIT_LINK): a failure, as below.
            missing.append(k)
        elif not math.isfinite(age) or age > limit:
            faults.append(f"vehicle {k} state stale ({age:.2f} s)")
        elif s.phase in FAILED_PHASES:
            faults.append(f"vehicle {k} {s.phase}")
        elif started and s.phase in GROUND_PHASES:
            faults.append(f"vehicle {k} in {s.phase} after the start")
        elif not s.healthy and s.phase in FLYING_PHASES:
            faults.append(f"vehicle {k} unhealthy" + (f" ({s.faults[0]})" if s.faults else ""))
    return Verdict(tuple(faults), tuple(ended), tuple(missing))


def watched_ids(
    vid: int, role: str, neighbours: Sequence[int], leader: int, ids: Sequence[int], on_failure: str
) -> tuple[int, ...]:
    """Whose state vehicle ``vid`` watches: a follower its ``neighbours`` and the ``leader``; the leader nobody
    (``dependents``) or every other vehicle of ``ids`` (``all``)."""
    if role == "leader":
        return tuple(sorted(k for k in ids if k != vid)) if on_failure == ON_FAILURE_ALL else ()
    return tuple(sorted({*neighbours, leader} - {vid}))


def dependents(graph: Mapping[int, Sequence[int]], failed: Sequence[int]) -> frozenset[int]:
    """Every vehicle that senses one of ``failed``, directly or through a chain (``graph``: id -> neighbour ids).

    What the ``dependents`` policy makes leave the formation; the failed vehicles themselves are not included
    unless they sense another failed one.
    """
    out: set[int] = set()
    frontier = set(failed)
    while frontier:
        nxt = {k for k, ns in graph.items() if k not in out and frontier.intersection(ns)}
        out |= nxt
        frontier = nxt
    return frozenset(out)


def leader_land_all(role: str, failures: Sequence[str], verdict: Verdict, on_failure: str,
                    prestart: Verdict | None = None) -> str | None:
    """Why the leader announces land-all now, or None: its own mission failed (any policy); before the start, any
    vehicle failed (``prestart``: every other vehicle judged with ``started=False``; the formation needs them all
    ready, so it cannot start, and the others must not hover until the start timeout); or, with ``all``, a watched
    vehicle failed."""
    if role != "leader":
        return None
    if failures:
        return f"leader failed: {failures[0]}"
    if prestart is not None and prestart.faults:
        return f"the formation cannot start: {prestart.faults[0]}"
    if on_failure == ON_FAILURE_ALL and verdict.faults:
        return f"safety.on_failure all: {verdict.faults[0]}"
    return None
