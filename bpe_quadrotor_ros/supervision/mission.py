"""The mission and safety state machine of one vehicle (pure: no rclpy, no pymavlink, no clock).

The node steps :class:`Mission` from its control timer with an :class:`Observation` (time, link status, data
freshness, the last command acknowledgement, the shared start time) and carries out the :class:`Step` it returns:
which setpoint stream to send, which vehicle command to issue (at most one per step, issued once), whether the
vehicle is ready for the shared start, and what to report. Nothing here sleeps: every wait is a phase with a
timeout, so the same machine runs under wall time, simulated time and in unit tests.

Sequence (happy path)::

    WAIT_LINK -> PRESTREAM -> ARMING -> TAKEOFF -> READY -> OFFBOARD -> FORMATION -> LANDING -> DONE

- WAIT_LINK: heartbeat alive and fresh own + neighbour data.
- PRESTREAM: hover-ish setpoints stream (PX4 ignores them outside OFFBOARD, but OFFBOARD needs a live stream).
- ARMING: ARM issued; done once the heartbeat shows armed.
- PRESTREAM arms only while the data is fresh (a short gap on the ground just delays arming).
- TAKEOFF: PX4 TAKEOFF to the formation start altitude; done once PX4 holds (HOLD) in the air within
  ``start_tolerance_m`` of the start altitude, after a heartbeat showed TAKEOFF (or ``TAKEOFF_CONFIRM_S`` later).
- READY: airborne and holding for ``ready_hold_s`` with fresh data, then ``ready`` (the leader announces t0 once every
  vehicle is ready). PX4 already holds here, so a fault only withholds readiness; one lasting
  ``hold_before_land_s`` lands the vehicle.
- OFFBOARD: at t >= t0, OFFBOARD requested; done once the heartbeat shows it. The law's stream is already on.
- FORMATION: the law, until ``t - t0 >= duration_s`` (or until a watched vehicle lands as planned: its formation
  time is over, so this vehicle's is too).
- LANDING: LAND issued; done once disarmed (PX4 auto-disarms after landing).

Safe path: a fault (stale own or neighbour data, dead link, non-finite command, outside the geofence, a watched
vehicle that failed: ``health``, "failure propagation") or a failed
step (rejected or unacknowledged command, timeout) once airborne goes to SAFE_HOLD (PX4 HOLD), then LANDING if the
fault persists ``hold_before_land_s``. A HOLD that clears is *not* resumed: the vehicle stays in HOLD until the
formation's end time (or ``max_hold_s``) and then lands, because a neighbour that came back may be anywhere and the
formation's other vehicles may already be on their own safe path. Failures before take-off end in FAILED (after a
LAND if the vehicle got armed, which lands/disarms it on the ground). A land-all request lands from any phase.
If the autopilot leaves OFFBOARD on its own (failsafe, pilot), the machine stops commanding (EXTERNAL) and waits
for the disarm: it never fights the autopilot or a pilot, not even on a land-all. A setpoint stream that stopped
for ``stream_gap_s`` while PX4 may still count on it (the controller was stalled: a stop signal, a frozen machine)
is taken the same way: PX4's offboard-loss failsafe may have taken over, and a resumed stream would pull it back
into OFFBOARD, so the machine goes to EXTERNAL without streaming again.

The geofence is judged on the position predicted ``stop_time_s`` ahead (:func:`predicted_in_box`), so that
the vehicle holds inside the fence; a vehicle outside the fence when it must land returns to its launch point
(RTL) and lands there instead of landing outside.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

from bpe_quadrotor_ros.errors import ConfigError


class Phase(StrEnum):
    """Mission phase of one vehicle (the value is what the state topic shows)."""

    WAIT_LINK = "WAIT_LINK"
    PRESTREAM = "PRESTREAM"
    ARMING = "ARMING"
    TAKEOFF = "TAKEOFF"
    READY = "READY"
    OFFBOARD = "OFFBOARD"
    FORMATION = "FORMATION"
    SAFE_HOLD = "SAFE_HOLD"
    LANDING = "LANDING"
    EXTERNAL = "EXTERNAL"
    DONE = "DONE"
    FAILED = "FAILED"


TAKEOFF_CONFIRM_S = 2.0  # [s] > 2 heartbeat periods (PX4: 1 Hz): a HOLD shown this long after TAKEOFF is new
PHASE_CODES: dict[Phase, int] = {p: k for k, p in enumerate(Phase)}  # numeric phase in the terms topic
FINAL_PHASES = frozenset({Phase.DONE, Phase.FAILED})
AIRBORNE_PHASES = frozenset({Phase.TAKEOFF, Phase.READY, Phase.OFFBOARD, Phase.FORMATION, Phase.SAFE_HOLD})


class Stream(StrEnum):
    """Which setpoints the node sends this tick."""

    NONE = "NONE"  # nothing (link not up yet, the mission is over, or the autopilot took over)
    HOVER = "HOVER"  # level, hover thrust: keeps PX4's offboard signal alive, ignored outside OFFBOARD
    LAW = "LAW"  # the formation law's output (the node sends HOVER when the law cannot be computed)


class Command(StrEnum):
    """Vehicle commands the machine issues (the node maps them onto the vehicle link)."""

    ARM = "ARM"
    TAKEOFF = "TAKEOFF"
    OFFBOARD = "OFFBOARD"
    HOLD = "HOLD"
    LAND = "LAND"
    RTL = "RTL"


@dataclass(frozen=True)
class MissionSettings:
    """Timing and tolerances of the mission (all times in seconds of the node clock).

    Attributes:
        duration_s: length of the formation phase (> 0).
        hold_before_land_s: a fault lasting this long in SAFE_HOLD lands the vehicle (>= 0).
        start_tolerance_m: largest |z - z*(0)| [m] at which the take-off counts as done (> 0).
        ready_hold_s: time holding after take-off before the vehicle reports ready (>= 0).
        prestream_s: setpoint stream before arming (PX4 wants > 1 s of signal) (>= 0).
        link_timeout_s: WAIT_LINK limit (heartbeat + fresh data) (> 0).
        arm_timeout_s, takeoff_timeout_s, mode_timeout_s, land_timeout_s: per-step acknowledgement limits (> 0).
        start_timeout_s: READY limit without a shared start (> 0).
        max_hold_s: longest SAFE_HOLD without a known formation end time before landing (> 0).
        land_retry_s: period of LAND re-sends while landing is not confirmed (> 0).
        stream_gap_s: a setpoint stream interrupted this long while PX4 may count on it ends the mission's
            commanding (EXTERNAL) (> 0; below PX4's COM_OF_LOSS_T default of 1 s, above the stalls of a loaded
            machine).
    """

    duration_s: float
    hold_before_land_s: float = 2.0
    start_tolerance_m: float = 0.3
    ready_hold_s: float = 1.0
    prestream_s: float = 1.5
    link_timeout_s: float = 60.0
    arm_timeout_s: float = 5.0
    takeoff_timeout_s: float = 30.0
    start_timeout_s: float = 120.0
    mode_timeout_s: float = 3.0
    land_timeout_s: float = 60.0
    max_hold_s: float = 30.0
    land_retry_s: float = 3.0
    stream_gap_s: float = 0.8

    def __post_init__(self) -> None:
        for name in ("hold_before_land_s", "ready_hold_s", "prestream_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ConfigError(f"mission: {name}: must be a finite number >= 0, got {value!r}")
        for name in (
            "duration_s", "start_tolerance_m", "link_timeout_s", "arm_timeout_s", "takeoff_timeout_s",
            "start_timeout_s", "mode_timeout_s", "land_timeout_s", "max_hold_s", "land_retry_s", "stream_gap_s",
        ):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ConfigError(f"mission: {name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class VehicleStatus:
    """What the machine needs of the vehicle link's status.

    Attributes:
        alive: a heartbeat arrived within the link's timeout.
        armed: the heartbeat's armed flag.
        mode: PX4 mode name ("HOLD", "OFFBOARD", "LAND", "TAKEOFF", "RTL", ...), "" if unknown.
        on_ground: landed state says on the ground (None: unknown).
    """

    alive: bool
    armed: bool
    mode: str
    on_ground: bool | None = None


@dataclass(frozen=True)
class CommandFeedback:
    """Result of the last issued command. ``done`` False: no answer yet; ``ok``: accepted (and, for a mode, shown)."""

    command: Command
    done: bool
    ok: bool
    reason: str = ""


@dataclass(frozen=True)
class Observation:
    """Everything the machine looks at in one step.

    Attributes:
        t: node clock [s] (wall or simulated time).
        link: vehicle status from the link.
        own_fresh: own motion-capture data is fresh.
        stale: ids of neighbours whose data is stale (or never arrived).
        altitude_error: |z - z*(0)| [m] from own motion capture, None if unknown.
        in_geofence: own position, and the position predicted a stop time ahead, inside the geofence box (True
            when unknown: staleness covers that).
        outside_geofence: the own position itself is outside the box: a landing then returns home first (RTL).
        t0: shared formation start time [s, node clock], None until announced.
        land_requested: a land-all request arrived.
        command_fault: why the law's command could not be computed this tick (e.g. non-finite input), or None.
        ack: feedback on the last issued command, or None.
        peer_faults: why watched vehicles count as failed (``health.peer_verdict``): faults like any other.
        peers_ended: watched vehicles that landed as planned: the formation is over for this vehicle too.
        peers_missing: a watched vehicle was never heard from: the vehicle must not report ready (not a fault).
    """

    t: float
    link: VehicleStatus
    own_fresh: bool = True
    stale: tuple[int, ...] = ()
    altitude_error: float | None = None
    in_geofence: bool = True
    outside_geofence: bool = False
    t0: float | None = None
    land_requested: bool = False
    command_fault: str | None = None
    ack: CommandFeedback | None = None
    peer_faults: tuple[str, ...] = ()
    peers_ended: tuple[int, ...] = ()
    peers_missing: bool = False


@dataclass(frozen=True)
class Step:
    """What the node does after one step.

    Attributes:
        phase: phase after the step.
        stream: setpoints to send this tick.
        command: command to issue now (issued exactly once; its feedback comes back in ``Observation.ack``).
        ready: airborne and held for ``ready_hold_s``: the vehicle may start the formation.
        faults: current fault reasons (empty when healthy).
        events: human-readable transitions and failures of this step (for the log).
        finished: the mission is over (DONE or FAILED); ``success``: it completed as planned (or on a land-all).
    """

    phase: Phase
    stream: Stream
    command: Command | None = None
    ready: bool = False
    faults: tuple[str, ...] = ()
    events: tuple[str, ...] = ()
    finished: bool = False
    success: bool = False


@dataclass
class _State:
    phase: Phase = Phase.WAIT_LINK
    entered: float | None = None
    pending: Command | None = None
    issued_at: float = 0.0
    fault_since: float | None = None
    failures: list[str] = field(default_factory=list)
    landing_requested_by_user: bool = False
    seen_takeoff: bool = False
    last_stream: float | None = None  # time of the last step that streamed setpoints
    land_mode: str = "LAND"  # the mode LANDING waits for (RTL when it had to return into the fence)


_STREAM: dict[Phase, Stream] = {
    Phase.WAIT_LINK: Stream.NONE,
    Phase.PRESTREAM: Stream.HOVER,
    Phase.ARMING: Stream.HOVER,
    Phase.TAKEOFF: Stream.HOVER,
    Phase.READY: Stream.HOVER,
    Phase.OFFBOARD: Stream.LAW,
    Phase.FORMATION: Stream.LAW,
    # Until PX4 shows HOLD the law keeps flying the vehicle, collision term included; once in HOLD PX4 ignores it.
    Phase.SAFE_HOLD: Stream.LAW,
    # Until PX4 shows LAND (a refused LAND leaves it in OFFBOARD) the law keeps flying; PX4 ignores it after.
    Phase.LANDING: Stream.LAW,
    # Stop streaming: after an offboard-loss failsafe PX4 returns to OFFBOARD once a stream resumes
    # (docs/px4.md section 4).
    Phase.EXTERNAL: Stream.NONE,
    Phase.DONE: Stream.NONE,
    Phase.FAILED: Stream.NONE,
}


class Mission:
    """The per-vehicle mission state machine. Call :meth:`step` once per control tick."""

    def __init__(self, settings: MissionSettings) -> None:
        self.settings = settings
        self._s = _State()

    @property
    def phase(self) -> Phase:
        """Current phase."""
        return self._s.phase

    @property
    def failures(self) -> tuple[str, ...]:
        """Every failure reported so far (empty on a clean mission)."""
        return tuple(self._s.failures)

    def step(self, obs: Observation) -> Step:
        """Advance the machine by one observation and return what to do now."""
        s = self._s
        if s.entered is None:
            s.entered = obs.t
        events: list[str] = []
        command: Command | None = None
        faults = self._faults(obs)

        def go(phase: Phase, why: str, cmd: Command | None = None, failure: bool = False) -> None:
            nonlocal command
            if cmd == Command.LAND and obs.outside_geofence:
                # Landing here would put the vehicle down outside the fence: PX4's RTL flies it back to its launch
                # point (inside, config.parse checks the spawn points) and lands there.
                cmd, why = Command.RTL, why + " (outside the geofence: returning to launch)"
            if phase == Phase.LANDING:
                s.land_mode = "RTL" if cmd == Command.RTL else "LAND"
            events.append(f"{s.phase.value} -> {phase.value}: {why}")
            if failure:
                s.failures.append(f"{s.phase.value}: {why}")
            s.phase, s.entered = phase, obs.t
            if phase in (Phase.SAFE_HOLD, Phase.READY):
                s.fault_since = obs.t if faults else None
            if cmd is not None:
                command = cmd
                s.pending, s.issued_at = cmd, obs.t

        ack = obs.ack if obs.ack is not None and obs.ack.command == s.pending else None
        rejected = ack is not None and ack.done and not ack.ok
        accepted = ack is not None and ack.done and ack.ok
        elapsed = obs.t - s.entered

        gap = None if s.last_stream is None else obs.t - s.last_stream
        # EXTERNAL is left alone: PX4 or a pilot flies the vehicle; a LAND (and the stream that comes with LANDING)
        # would fight them and pull PX4 back into OFFBOARD.
        if (gap is not None and gap >= self.settings.stream_gap_s and _STREAM[s.phase] == Stream.LAW
                and obs.link.mode not in ("HOLD", "LAND", s.land_mode)):
            go(Phase.EXTERNAL, f"setpoint stream interrupted for {gap:.2f} s: PX4's offboard-loss failsafe may have "
               "taken over; not streaming again", failure=True)
        elif obs.land_requested and s.phase not in FINAL_PHASES and s.phase not in (Phase.LANDING, Phase.EXTERNAL):
            s.landing_requested_by_user = True
            if obs.link.armed or s.phase in AIRBORNE_PHASES:
                go(Phase.LANDING, "land-all requested", Command.LAND)
            else:
                go(Phase.DONE, "land-all requested before take-off")
        elif s.phase == Phase.WAIT_LINK:
            if obs.link.alive and not faults:
                go(Phase.PRESTREAM, "link alive and data fresh")
            elif elapsed >= self.settings.link_timeout_s:
                why = f"link or data not ready after {self.settings.link_timeout_s:g} s: " + ", ".join(faults)
                go(Phase.FAILED, why, failure=True)
        elif s.phase == Phase.PRESTREAM:
            # On the ground a short data gap is harmless: keep streaming, arm only while everything is fresh.
            if elapsed >= self.settings.prestream_s and not faults:
                go(Phase.ARMING, "setpoint stream running", Command.ARM)
            elif elapsed >= self.settings.link_timeout_s:
                go(Phase.FAILED, "data never fresh for arming: " + ", ".join(faults), failure=True)
        elif s.phase == Phase.ARMING:
            if rejected:
                self._abort_on_ground(go, obs, f"arming refused: {ack.reason if ack else ''}")
            elif obs.link.armed:
                go(Phase.TAKEOFF, "armed", Command.TAKEOFF)
            elif elapsed >= self.settings.arm_timeout_s:
                self._abort_on_ground(go, obs, "arming timed out")
        elif s.phase == Phase.TAKEOFF:
            s.seen_takeoff = s.seen_takeoff or obs.link.mode == "TAKEOFF"
            if rejected:
                go(Phase.LANDING, f"take-off refused: {ack.reason if ack else ''}", Command.LAND, failure=True)
            elif not obs.link.armed:
                go(Phase.FAILED, "disarmed during take-off", failure=True)
            elif (
                accepted
                # The boot HOLD shown before the climb must not count as its end: PX4 must have shown TAKEOFF,
                # or a short climb fell between two 1 Hz heartbeats and a later one shows HOLD.
                and (s.seen_takeoff or elapsed >= TAKEOFF_CONFIRM_S)
                and obs.link.mode == "HOLD"
                and obs.link.on_ground is not True
                and obs.altitude_error is not None
                and obs.altitude_error <= self.settings.start_tolerance_m
            ):
                go(Phase.READY, "take-off done, holding")
            elif elapsed >= self.settings.takeoff_timeout_s:
                go(Phase.LANDING, "take-off timed out", Command.LAND, failure=True)
        elif s.phase == Phase.READY:
            # PX4 already holds: a fault only withholds readiness and the start; if it persists, land.
            s.fault_since = (s.fault_since if s.fault_since is not None else obs.t) if faults else None
            if s.fault_since is not None and obs.t - s.fault_since >= self.settings.hold_before_land_s:
                go(Phase.LANDING, "fault persists while holding: " + ", ".join(faults), Command.LAND, failure=True)
            elif faults:
                if obs.t0 is not None and obs.t >= obs.t0 + self.settings.mode_timeout_s:
                    go(Phase.LANDING, "missed the formation start: " + ", ".join(faults), Command.LAND,
                       failure=True)
            elif obs.link.mode != "HOLD":
                go(Phase.EXTERNAL, f"mode changed to {obs.link.mode or '?'} while holding", failure=True)
            elif obs.t0 is not None and obs.t >= obs.t0:
                if elapsed >= self.settings.ready_hold_s:
                    go(Phase.OFFBOARD, "formation start", Command.OFFBOARD)
                elif obs.t >= obs.t0 + self.settings.mode_timeout_s:
                    go(Phase.LANDING, "missed the formation start", Command.LAND, failure=True)
            elif obs.t0 is None and elapsed >= self.settings.start_timeout_s:
                go(Phase.LANDING, "no formation start announced", Command.LAND, failure=True)
        elif s.phase == Phase.OFFBOARD:
            if rejected:
                go(Phase.SAFE_HOLD, f"OFFBOARD refused: {ack.reason if ack else ''}", Command.HOLD, failure=True)
            elif faults:
                go(Phase.SAFE_HOLD, ", ".join(faults), Command.HOLD, failure=True)
            elif obs.peers_ended:
                go(Phase.LANDING, _ended(obs.peers_ended), Command.LAND)
            elif obs.link.mode == "OFFBOARD":
                go(Phase.FORMATION, "OFFBOARD active")
            elif elapsed >= self.settings.mode_timeout_s:
                go(Phase.SAFE_HOLD, "OFFBOARD not shown in time", Command.HOLD, failure=True)
        elif s.phase == Phase.FORMATION:
            if faults:
                go(Phase.SAFE_HOLD, ", ".join(faults), Command.HOLD, failure=True)
            elif obs.link.mode != "OFFBOARD":
                go(Phase.EXTERNAL, f"autopilot left OFFBOARD (now {obs.link.mode or '?'})", failure=True)
            elif obs.t0 is not None and obs.t - obs.t0 >= self.settings.duration_s:
                go(Phase.LANDING, "formation duration flown", Command.LAND)
            elif obs.peers_ended:
                go(Phase.LANDING, _ended(obs.peers_ended), Command.LAND)
        elif s.phase == Phase.SAFE_HOLD:
            s.fault_since = (s.fault_since if s.fault_since is not None else obs.t) if faults else None
            end = obs.t0 + self.settings.duration_s if obs.t0 is not None else s.entered + self.settings.max_hold_s
            if rejected:
                go(Phase.LANDING, f"HOLD refused: {ack.reason if ack else ''}", Command.LAND, failure=True)
            elif s.pending == Command.HOLD and not accepted and elapsed >= self.settings.mode_timeout_s:
                go(Phase.LANDING, "HOLD not shown in time", Command.LAND, failure=True)
            elif s.fault_since is not None and obs.t - s.fault_since >= self.settings.hold_before_land_s:
                go(Phase.LANDING, "fault persists in HOLD: " + ", ".join(faults), Command.LAND, failure=True)
            elif obs.t >= end:
                go(Phase.LANDING, "holding until the formation end, then landing", Command.LAND)
        elif s.phase == Phase.LANDING:
            if not obs.link.armed and obs.link.on_ground is not False:
                ok = not s.failures
                go(Phase.DONE if ok else Phase.FAILED, "landed and disarmed")
            elif elapsed >= self.settings.land_timeout_s:
                go(Phase.FAILED, "landing not confirmed in time", failure=True)
            elif obs.t - s.issued_at >= self.settings.land_retry_s and (rejected or obs.link.mode != s.land_mode):
                # re-send until PX4 shows LAND (or RTL) (the link acknowledges each attempt)
                command = Command.RTL if s.land_mode == "RTL" else Command.LAND
                s.pending, s.issued_at = command, obs.t
                events.append(f"LANDING: {command.value} re-sent" + (f" ({ack.reason})" if rejected and ack else ""))
        elif s.phase == Phase.EXTERNAL and not obs.link.armed:
            go(Phase.FAILED, "disarmed after an external mode change")

        if s.phase not in (Phase.SAFE_HOLD, Phase.READY):
            s.fault_since = None
        if _STREAM[s.phase] != Stream.NONE:
            s.last_stream = obs.t
        elif s.phase in (Phase.EXTERNAL, *FINAL_PHASES):
            s.last_stream = None
        ready = (
            s.phase == Phase.READY and not faults and not obs.peers_missing
            and obs.t - (s.entered or obs.t) >= self.settings.ready_hold_s
        )
        finished = s.phase in FINAL_PHASES
        success = s.phase == Phase.DONE
        return Step(
            phase=s.phase, stream=_STREAM[s.phase], command=command, ready=ready, faults=tuple(faults),
            events=tuple(events), finished=finished, success=success,
        )

    def _faults(self, obs: Observation) -> list[str]:
        faults: list[str] = []
        if not obs.link.alive:
            faults.append("no heartbeat")
        if not obs.own_fresh:
            faults.append("own motion capture stale")
        if obs.stale:
            faults.append("neighbour " + ", ".join(str(j) for j in obs.stale) + " stale")
        if obs.command_fault:
            faults.append(f"bad command: {obs.command_fault}")
        if not obs.in_geofence and self._s.phase in AIRBORNE_PHASES:
            faults.append("outside the geofence")
        faults.extend(obs.peer_faults)
        return faults

    def _abort_on_ground(self, go: Callable[..., None], obs: Observation, why: str) -> None:
        # Armed but not flying: LAND on the ground disarms it (PX4 also auto-disarms after COM_DISARM_PRFLT).
        if obs.link.armed:
            go(Phase.LANDING, why, Command.LAND, failure=True)
        else:
            go(Phase.FAILED, why, failure=True)


def _ended(ids: tuple[int, ...]) -> str:
    return "vehicle " + ", ".join(str(k) for k in ids) + " landed as planned: formation over"


def shutdown_command(status: VehicleStatus, offboard_requested: bool = False,
                     external: bool = False) -> Command | None:
    """Command to issue when the node leaves (Ctrl-C, SIGTERM, exception) before closing the link.

    Armed in OFFBOARD, the vehicle would lose its setpoint stream: HOLD it (PX4 holds without a stream; the
    node waits for the acknowledgement with a bounded wait and falls back to LAND). ``offboard_requested``: the
    mission asked for OFFBOARD or flies it, and the vehicle may be there before a heartbeat (1 Hz) shows it: armed,
    HOLD it too. In any other mode PX4 flies on its own (HOLD, TAKEOFF, LAND, RTL) and nothing is sent; nor is
    anything when the mission handed the vehicle to the autopilot (``external``: EXTERNAL, after a failsafe or a
    stalled stream), since the HOLD's setpoint stream would pull PX4 back into OFFBOARD.
    """
    if external:
        return None
    if status.armed and (status.mode == "OFFBOARD" or offboard_requested):
        return Command.HOLD
    return None


def stale_ids(now: float, last_rx: Mapping[int, float | None], staleness_s: float) -> tuple[int, ...]:
    """Ids whose newest sample is older than ``staleness_s`` [s] at ``now`` [s] (or never arrived), sorted."""
    return tuple(sorted(k for k, t in last_rx.items() if t is None or now - t > staleness_s))


START_PAST_S = 2.0  # [s] a start time further in the past is stale (a late latched sample, a replay): ignored
START_AHEAD_S = 60.0  # [s] a start time further ahead would keep the vehicles hovering: ignored


def accept_start(t0: float, current: float | None, now: float) -> str | None:
    """Why a start time ``t0`` [s] received at ``now`` [s] must be ignored, or None to take it.

    The first plausible t0 is the formation's; another one later cannot move it (anyone on the ROS graph can
    publish on the start topic), nor can one far in the past (it would end the formation at once) or far ahead
    (the vehicles would hover with no timeout).
    """
    if not math.isfinite(t0):
        return f"start time {t0!r} is not a finite time"
    if current is not None:
        return None if t0 == current else f"a second start time {t0:.3f} s after t0 = {current:.3f} s"
    if t0 < now - START_PAST_S:
        return f"start time {t0:.3f} s is {now - t0:.1f} s in the past"
    if t0 > now + START_AHEAD_S:
        return f"start time {t0:.3f} s is {t0 - now:.1f} s ahead (more than {START_AHEAD_S:g} s)"
    return None


def inside_box(p: Sequence[float], lo: Sequence[float], hi: Sequence[float]) -> bool:
    """Whether position ``p`` (3,) [m, NED] lies in the axis-aligned box ``lo``..``hi`` (3,) [m, NED]."""
    return all(a <= x <= b for x, a, b in zip(p, lo, hi, strict=True))


def predicted_in_box(p: Sequence[float], v: Sequence[float] | None, stop_time_s: float, lo: Sequence[float],
                     hi: Sequence[float]) -> bool:
    """Whether ``p`` (3,) [m, NED] and the position it reaches ``stop_time_s`` [s] ahead at velocity ``v`` (3,)
    [m/s, NED] (None: unknown) both lie in the box ``lo``..``hi``: the fence must act before the vehicle crosses it,
    since PX4 needs that long (command latency and braking) to hold."""
    if not inside_box(p, lo, hi):
        return False
    if v is None:
        return True
    return inside_box([x + u * stop_time_s for x, u in zip(p, v, strict=True)], lo, hi)


def formation_start(
    now: float, ready: Mapping[int, bool], ids: Sequence[int], delay_s: float
) -> float | None:
    """Shared start time t0 = now + delay_s [s] once every vehicle in ``ids`` reports ready, else None."""
    if ids and all(ready.get(k, False) for k in ids):
        return now + delay_s
    return None


@dataclass(frozen=True)
class TickTiming:
    """Timing of one control tick.

    Attributes:
        lateness_s: tick start minus its due time [s] (>= 0 once the schedule is running).
        late: started more than half a period late.
        period_s: time since the previous tick [s] (nan on the first).
    """

    lateness_s: float
    late: bool
    period_s: float


class TickClock:
    """Due times of a fixed-rate loop and the lateness of each tick (steady clock seconds in, nothing read here).

    The schedule is anchored at the first tick and follows rcl's timer: after a stall the timer skips the grid
    points it missed and resumes on the grid, so one stall counts as one late tick rather than every tick after it.
    """

    def __init__(self, period_s: float) -> None:
        if not math.isfinite(period_s) or period_s <= 0.0:
            raise ConfigError(f"control period: must be > 0, got {period_s!r}")
        self.period_s = period_s
        self._due: float | None = None
        self._last: float | None = None
        self.ticks = 0
        self.late_ticks = 0

    def tick(self, t_start: float) -> TickTiming:
        """Record a tick that started at ``t_start`` [s, steady clock]."""
        if self._due is None:
            self._due = t_start
        lateness = t_start - self._due
        late = lateness > 0.5 * self.period_s
        period = float("nan") if self._last is None else t_start - self._last
        self._last = t_start
        self.ticks += 1
        self.late_ticks += int(late)
        self._due += self.period_s
        while self._due <= t_start:
            # grid points the timer skipped: rcl moves its next call to the first grid point after now
            self._due += self.period_s
        if lateness < -0.5 * self.period_s:
            self._due = t_start + self.period_s  # re-anchor after an early wake-up
        return TickTiming(lateness_s=max(lateness, 0.0), late=late, period_s=period)

