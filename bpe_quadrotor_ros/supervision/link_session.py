"""The vehicle link's protocol state (pure: no threads, no locks, no sleeps, no clock reads).

:class:`LinkSession` decides everything the link does on the wire apart from setpoints and mocap: our HEARTBEAT,
the vehicle's liveness, COMMAND_LONG with retries and COMMAND_ACK, mode confirmation by HEARTBEAT, the offboard
precondition, STATUSTEXT collection and the telemetry stream rates. Every method takes the time ``now`` [s, the
caller's monotonic clock] and returns an :class:`Update` (frames to send, finished commands, log lines) that the
caller carries out, in the style of ``Mission.step(obs)`` and ``MockAutopilot.tick(now)``. ``VehicleLink`` drives
it from a reader thread (``on_*``) and a ticker thread (:meth:`LinkSession.service` at
:meth:`LinkSession.next_due`); unit tests drive it with explicit times.

Rules (docs/px4.md sections 2, 4, 6, 8):

- Our HEARTBEAT goes out every ``heartbeat_period_s``; one that could not go out (a ``udpin`` link that has not
  heard its vehicle yet) is retried as soon as the vehicle's HEARTBEAT arrives, else a period later.
- The vehicle is alive while something from it (a HEARTBEAT or the telemetry it streams, :meth:`on_traffic`)
  is at most ``heartbeat_timeout_s`` old and its last HEARTBEAT at most ``heartbeat_gap_max_s``: a dead link is
  found within 1.5 s, yet one or two lost 1 Hz HEARTBEATs on a lossy radio are not a loss; each loss is counted and
  logged once, and so is each return.
- Commands run one at a time in submission order (an ACK names only the command id), like MAVSDK: resent after
  ``command_timeout_s`` up to ``command_retries`` times (``confirmation`` counts the resends); IN_PROGRESS extends
  the wait to :data:`IN_PROGRESS_TIMEOUT_S` without resending; ACCEPTED ends the command, except a mode change,
  which also waits for a later HEARTBEAT showing the mode; a rejection waits :data:`STATUSTEXT_GRACE_S` for the
  STATUSTEXT that explains it.
- OFFBOARD is asked for only once the setpoint stream has run (section 4).
- Stream rates: after the vehicle's first HEARTBEAT, again whenever it returns after a loss, and when its
  ``time_boot_ms`` goes back (a reboot resets PX4's rates), one MAV_CMD_SET_MESSAGE_INTERVAL per entry of the plan,
  one at a time, in a lane of their own so that they never delay a vehicle command.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TypeAlias

from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import VehicleHeartbeat, message_id, mode_matches

IN_PROGRESS_TIMEOUT_S = 3.0  # an IN_PROGRESS ack extends the wait without resending (MAVSDK does the same)
STATUSTEXT_GRACE_S = 0.15  # a rejection's STATUSTEXT may travel just behind its COMMAND_ACK (separate streams)
LOSS_CHECK_MARGIN_S = 1e-3  # wake just after the heartbeat deadline: alive is "age <= timeout", a loss "> timeout"
STREAM_RETRIES = 1  # resends of one SET_MESSAGE_INTERVAL: rates are a saving, not worth hogging a poor link
STREAM_GIVE_UP = 3  # consecutive unanswered rate requests after which the plan stops (vehicle ignores the command)
REBOOT_BACKSTEP_MS = 1000  # time_boot_ms going back by more than this is a reboot, not reordering
STATUSTEXT_CHUNK_LEN = 50  # STATUSTEXT.text is char[50]
STATUSTEXT_MAX_CHUNKS = 32
STATUSTEXT_HISTORY = 100

# What the link asks PX4 to stream [Hz] (0 = off), in this order (largest saving first). PX4's onboard link streams
# hundreds of messages/s by default (docs/px4.md section 7; the mock's ``autopilot.DEFAULT_RATES``: 252/s), each
# parsed in Python, and each datagram costs a reader wake-up (measured 0.1-0.2 ms of CPU on the 2-core machine, far
# more than the decoding itself); with this plan the mock sends 27/s. The link reads only HEARTBEAT (constant 1 Hz,
# cannot be set), COMMAND_ACK and STATUSTEXT (event driven), EXTENDED_SYS_STATE (LinkStatus.landed_state),
# ATTITUDE_QUATERNION and LOCAL_POSITION_NED (Telemetry). The 0.5 Hz streams (HOME_POSITION, BATTERY_STATUS) are
# not worth a command each and are left alone.
DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "ATTITUDE": 0.0,  # 100 Hz by default; Telemetry reads ATTITUDE_QUATERNION
        "ATTITUDE_QUATERNION": 10.0,  # 50 Hz by default; Telemetry.R, Telemetry.omega
        "GLOBAL_POSITION_INT": 0.0,  # 50 Hz
        "HIGHRES_IMU": 0.0,  # 50 Hz (real PX4; the mock has no such stream and refuses)
        "LOCAL_POSITION_NED": 10.0,  # 30 Hz by default; Telemetry.p, Telemetry.v
        "ODOMETRY": 0.0,  # 30 Hz (PX4's estimate out; our mocap ODOMETRY in is unaffected)
        "RC_CHANNELS": 0.0,  # 20 Hz
        "ALTITUDE": 0.0,  # 10 Hz
        "ATTITUDE_TARGET": 0.0,  # 10 Hz
        "POSITION_TARGET_LOCAL_NED": 0.0,  # 10 Hz
        "POSITION_TARGET_GLOBAL_INT": 0.0,  # 10 Hz
        "NAV_CONTROLLER_OUTPUT": 0.0,  # 10 Hz
        "VFR_HUD": 0.0,  # 10 Hz
        "SERVO_OUTPUT_RAW": 0.0,  # 10 Hz
        "SYS_STATUS": 0.0,  # 5 Hz (sensor health for a GCS; the link reads the HEARTBEAT)
        "GPS_RAW_INT": 0.0,  # every GPS update
        "EXTENDED_SYS_STATE": 5.0,  # 5 Hz by default, pinned; LinkStatus.landed_state
    }
)


class CommandOutcome(enum.Enum):
    """How a command ended."""

    ACCEPTED = "ACCEPTED"  # ACK ACCEPTED (and, for set_mode, a HEARTBEAT shows the mode)
    REJECTED = "REJECTED"  # ACK TEMPORARILY_REJECTED, DENIED or UNSUPPORTED
    TIMED_OUT = "TIMED_OUT"  # no ACK after all retries, or the mode never showed in a HEARTBEAT
    FAILED = "FAILED"  # ACK FAILED/CANCELLED, a local precondition failed, or the link closed


@dataclass(frozen=True)
class CommandResult:
    """Result of one command.

    Attributes:
        outcome: how it ended.
        command: what was asked, e.g. ``"arm"``, ``"set_mode(OFFBOARD)"``.
        reason: readable detail: the MAV_RESULT name and any STATUSTEXT PX4 sent around it
            (``"TEMPORARILY_REJECTED: Arming denied: ..."``), or why it timed out / failed locally.
    """

    outcome: CommandOutcome
    command: str
    reason: str

    @property
    def ok(self) -> bool:
        """True when the command was accepted (and its mode confirmed)."""
        return self.outcome is CommandOutcome.ACCEPTED

    def __str__(self) -> str:
        return f"{self.command}: {self.outcome.value} ({self.reason})"


@dataclass(frozen=True)
class HeartbeatOut:
    """Send our HEARTBEAT (an onboard controller); report a failed send with :meth:`LinkSession.heartbeat_not_sent`."""


@dataclass(frozen=True)
class CommandOut:
    """Send one COMMAND_LONG attempt.

    Attributes:
        command: MAV_CMD id.
        confirmation: 0 for the first send, +1 per resend (MAVLink command protocol).
        params: param1.. as given (the codec fills the rest with NaN, as MAVSDK sends to PX4).
    """

    command: int
    confirmation: int
    params: tuple[float, ...]


Outgoing: TypeAlias = HeartbeatOut | CommandOut


@dataclass(frozen=True)
class Update:
    """What the caller must do after a call, in order: send ``send``, resolve ``done``, log ``log``.

    Attributes:
        send: frames to send now.
        done: ``(ticket, result)`` of every command that ended (tickets from :meth:`LinkSession.submit`).
        log: one line per notable event.
    """

    send: tuple[Outgoing, ...] = ()
    done: tuple[tuple[int, CommandResult], ...] = ()
    log: tuple[str, ...] = ()


NOTHING = Update()


@dataclass(frozen=True)
class StreamRate:
    """One entry of the stream-rate plan.

    Attributes:
        name: MAVLink message name, e.g. ``"ATTITUDE"``.
        msg_id: its message id.
        rate_hz: requested rate [Hz]; 0 switches the stream off.
    """

    name: str
    msg_id: int
    rate_hz: float

    @property
    def interval_us(self) -> float:
        """MAV_CMD_SET_MESSAGE_INTERVAL param2 [us]: -1 stops the stream (docs/px4.md section 6)."""
        return -1.0 if self.rate_hz == 0.0 else 1e6 / self.rate_hz

    def __str__(self) -> str:
        return f"{self.name} off" if self.rate_hz == 0.0 else f"{self.name} {self.rate_hz:g} Hz"


def stream_plan(rates_hz: Mapping[str, float] | None) -> tuple[StreamRate, ...]:
    """Check a ``{message name: rate [Hz]}`` map (0 = off) and turn it into a plan, in the map's order.

    ``None`` or an empty map gives an empty plan: the vehicle's own rates are left alone.

    Raises:
        InputError: not a map, an unknown message name, HEARTBEAT (PX4 refuses: constant 1 Hz), or a rate that
            is negative or not finite (the message names the entry).
    """
    if rates_hz is None:
        return ()
    if not isinstance(rates_hz, Mapping):
        raise InputError(f"stream_rates_hz: expected a mapping of message name -> Hz, got {rates_hz!r}")
    plan = []
    for name, hz in rates_hz.items():
        try:
            mid = message_id(name)
        except InputError:
            raise InputError(f"stream_rates_hz: {name!r} is not a MAVLink common message") from None
        if name == "HEARTBEAT":
            raise InputError("stream_rates_hz: HEARTBEAT is a constant 1 Hz stream, PX4 refuses to change it")
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz < 0:
            raise InputError(f"stream_rates_hz[{name!r}]: must be a finite rate >= 0 Hz (0 = off), got {hz!r}")
        plan.append(StreamRate(name, mid, float(hz)))
    return tuple(plan)


def _positive(name: str, value: object) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class SessionSettings:
    """Timing of the link's protocol (see the module docstring for the rules).

    Attributes:
        heartbeat_timeout_s: the vehicle counts as lost after this long without any frame from it [s] (> 0).
        heartbeat_gap_max_s: ... or after this long without its HEARTBEAT (its mode and arming state) [s] (> 0;
            taken as at least ``heartbeat_timeout_s``). 3.5 s: two lost 1 Hz HEARTBEATs in a row are tolerated.
        heartbeat_period_s: our HEARTBEAT period [s] (> 0; PX4 and MAVSDK: 1 Hz).
        command_timeout_s: wait per COMMAND_LONG attempt [s] (> 0; MAVSDK: 0.5).
        command_retries: resends after the first attempt (>= 0; MAVSDK: 3, i.e. 4 sends in all).
        mode_confirm_timeout_s: after an accepted mode change, wait this long for a HEARTBEAT showing it [s] (> 0).
        offboard_min_stream_s: the setpoint stream must have run this long before OFFBOARD is asked [s] (>= 0).
        offboard_min_setpoints: ... with at least this many setpoints (>= 0) ...
        offboard_max_gap_s: ... and no gap longer than this [s] (> 0).
        streams: stream-rate plan (:func:`stream_plan`); empty: leave the vehicle's rates alone.

    Raises:
        InputError: a value out of its range (the message names it).
    """

    heartbeat_timeout_s: float = 1.5
    heartbeat_gap_max_s: float = 3.5
    heartbeat_period_s: float = 1.0
    command_timeout_s: float = 0.5
    command_retries: int = 3
    mode_confirm_timeout_s: float = 2.5
    offboard_min_stream_s: float = 0.5
    offboard_min_setpoints: int = 10
    offboard_max_gap_s: float = 0.25
    streams: tuple[StreamRate, ...] = ()

    def __post_init__(self) -> None:
        for name in (
            "heartbeat_timeout_s",
            "heartbeat_gap_max_s",
            "command_timeout_s",
            "heartbeat_period_s",
            "mode_confirm_timeout_s",
            "offboard_max_gap_s",
        ):
            _positive(name, getattr(self, name))
        v = self.offboard_min_stream_s
        if not (isinstance(v, (int, float)) and v >= 0):
            raise InputError(f"offboard_min_stream_s: must be >= 0, got {v!r}")
        for name in ("command_retries", "offboard_min_setpoints"):
            iv = getattr(self, name)
            if not isinstance(iv, int) or iv < 0:
                raise InputError(f"{name}: must be an int >= 0, got {iv!r}")


@dataclass
class _Job:
    """One command in flight: a vehicle command (ticket >= 0) or a stream-rate request (``stream`` set)."""

    ticket: int
    name: str
    command: int
    params: tuple[float, ...]
    mode: px4.Px4Mode | None = None
    stream: StreamRate | None = None
    attempts: int = 0
    deadline: float = 0.0
    t_first_sent: float = 0.0
    texts: list[str] = field(default_factory=list)
    ack_result: int = -1
    final_at: float = 0.0  # end of the rejection grace window or of the mode-confirmation wait
    hb_count_at_ack: int = 0


class _Collect:
    """The pieces of one :class:`Update` while a call runs."""

    __slots__ = ("send", "done", "log")

    def __init__(self) -> None:
        self.send: list[Outgoing] = []
        self.done: list[tuple[int, CommandResult]] = []
        self.log: list[str] = []

    def update(self) -> Update:
        if not (self.send or self.done or self.log):
            return NOTHING
        return Update(tuple(self.send), tuple(self.done), tuple(self.log))


class LinkSession:
    """Protocol state of one vehicle link (pure; see the module docstring).

    Args:
        settings: timing and the stream-rate plan.
        target_system, target_component: the vehicle's autopilot (sysid, compid 1).
        source_system, source_component: our ids (an ACK addressed to another client is not ours).
        label: the endpoint as given, quoted in log lines and reasons.
    """

    def __init__(
        self,
        settings: SessionSettings,
        target_system: int,
        source_system: int,
        source_component: int,
        label: str,
    ) -> None:
        self.settings = settings
        self.target_system = target_system
        self.source_system = source_system
        self.source_component = source_component
        self.label = label
        # the vehicle
        self.heartbeat: VehicleHeartbeat | None = None
        self.heartbeat_time: float | None = None
        self.statustexts: deque[tuple[float, int, str]] = deque(maxlen=STATUSTEXT_HISTORY)
        self._hb_count = 0
        self._alive_reported = False
        self._boot_ms: int | None = None
        self._text_chunks: dict[int, list[str]] = {}
        # our heartbeat
        self._next_hb = -math.inf
        self.heartbeat_waiting = False  # the last HEARTBEAT could not go out (no peer yet)
        # setpoint stream, for the offboard precondition
        self._sp_first = -math.inf
        self._sp_last = -math.inf
        self._sp_run = 0
        # vehicle commands
        self._tickets = 0
        self._queue: deque[_Job] = deque()
        self._active: _Job | None = None
        self._finishing: list[_Job] = []  # rejection grace windows and mode confirmations
        # stream-rate requests (a lane of their own)
        self._stream_queue: deque[StreamRate] = deque()
        self._stream_active: _Job | None = None
        self._stream_results: list[tuple[StreamRate, str]] = []  # (entry, "" if applied else why not)
        self._stream_misses = 0
        # counters (diagnostics)
        self.heartbeats_received = 0
        self.traffic_time: float | None = None  # newest frame of any kind from the vehicle [s]
        self._gap_seen = False  # a frame arrived after the vehicle was lost, before its next HEARTBEAT
        self.link_losses = 0
        self.stream_requests = 0  # times the plan was (re)started

    # ------------------------------------------------------------------------------------------------- queries

    def alive(self, now: float) -> bool:
        """At ``now`` [s]: something from the vehicle within ``heartbeat_timeout_s`` and its HEARTBEAT within
        ``heartbeat_gap_max_s``."""
        t = self.heartbeat_time
        if t is None:
            return False
        s = self.settings
        last = t if self.traffic_time is None else max(t, self.traffic_time)
        return now - last <= s.heartbeat_timeout_s and now - t <= max(s.heartbeat_gap_max_s, s.heartbeat_timeout_s)

    def _loss_deadline(self) -> float:
        """When the vehicle stops being alive if nothing more arrives [s]."""
        t = self.heartbeat_time
        assert t is not None
        s = self.settings
        last = t if self.traffic_time is None else max(t, self.traffic_time)
        return min(last + s.heartbeat_timeout_s, t + max(s.heartbeat_gap_max_s, s.heartbeat_timeout_s))

    def on_traffic(self, now: float) -> None:
        """A frame of any kind from the vehicle arrived at ``now`` [s] (it is alive, whatever the frame).

        Call it before the frame's own ``on_*`` (the HEARTBEAT's too): a frame that ends a loss marks it, so the
        next HEARTBEAT still sees the loss (and asks for the stream rates again: the vehicle may have rebooted)."""
        if self.heartbeat_time is not None and now > self._loss_deadline():
            self._gap_seen = True
        self.traffic_time = now

    def offboard_ready(self, now: float) -> tuple[bool, str]:
        """Whether the setpoint stream has run long enough at ``now`` [s] for PX4 to accept OFFBOARD, and why not."""
        s = self.settings
        age = now - self._sp_last
        run = self._sp_last - self._sp_first
        if age <= s.offboard_max_gap_s and run >= s.offboard_min_stream_s and self._sp_run >= s.offboard_min_setpoints:
            return True, "setpoint stream running"
        if self._sp_run == 0 or age > s.offboard_max_gap_s:
            state = "no setpoint stream" if self._sp_run == 0 else f"setpoint stream stopped {age:.2f} s ago"
        else:
            state = f"setpoint stream too young: {self._sp_run} setpoints over {run:.2f} s"
        return False, (
            f"offboard needs a running setpoint stream first (docs/px4.md section 4): {state}; need >= "
            f"{s.offboard_min_setpoints} setpoints over >= {s.offboard_min_stream_s} s with gaps <= "
            f"{s.offboard_max_gap_s} s"
        )

    @property
    def busy(self) -> bool:
        """Some command or stream-rate request is queued, in flight or finishing."""
        return bool(self._queue or self._active or self._finishing or self._stream_active or self._stream_queue)

    def next_due(self) -> float:
        """Earliest time [s] at which :meth:`service` has something to do (a deadline, our next HEARTBEAT, the
        vehicle's heartbeat deadline); the ticker may sleep until then unless an ``on_*`` call or a submit wakes it."""
        t = self._next_hb
        for job in (self._active, self._stream_active):
            if job is not None:
                t = min(t, job.deadline)
        for job in self._finishing:
            t = min(t, job.final_at)
        if (self._queue and self._active is None) or (self._stream_queue and self._stream_active is None):
            return -math.inf
        if self._alive_reported and self.heartbeat_time is not None:
            t = min(t, self._loss_deadline() + LOSS_CHECK_MARGIN_S)
        return t

    # ------------------------------------------------------------------------------------------------ commands

    def submit(self, name: str, command: int, params: tuple[float, ...], now: float) -> tuple[int, Update]:
        """Queue a vehicle command; returns its ticket and the first attempt if the command lane is free.

        Args:
            name: label used in the result (``"arm"``, ``"takeoff"``, ...).
            command: MAV_CMD id.
            params: param1.. (the rest are sent as NaN).
            now: time [s].
        """
        return self._submit(_Job(self._new_ticket(), name, command, params), now)

    def set_mode(self, mode: px4.Px4Mode, now: float) -> tuple[int, Update]:
        """Queue MAV_CMD_DO_SET_MODE to ``mode``; it ends ACCEPTED only once a later HEARTBEAT shows the mode.

        param1 carries MAV_MODE_FLAG_SAFETY_ARMED when the last HEARTBEAT showed the vehicle armed (as MAVSDK
        sends). OFFBOARD without a running setpoint stream is not sent: the returned update holds its FAILED
        result (docs/px4.md section 4).
        """
        label = f"set_mode({mode.name})"
        ticket = self._new_ticket()
        if mode.main == px4.MAIN_OFFBOARD:
            ready, why = self.offboard_ready(now)
            if not ready:
                result = CommandResult(CommandOutcome.FAILED, label, why)
                return ticket, Update(done=((ticket, result),), log=(f"{label}: not sent: {why}",))
        armed = self.heartbeat.armed if self.heartbeat is not None else False
        base = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (px4.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        params = (float(base), float(mode.main), float(mode.sub))
        return self._submit(_Job(ticket, label, px4.MAV_CMD_DO_SET_MODE, params, mode), now)

    def close(self, reason: str = "link closed") -> Update:
        """Fail every vehicle command still queued, in flight or finishing, with ``reason``; stop stream requests."""
        jobs = list(self._queue) + ([self._active] if self._active else []) + self._finishing
        self._queue.clear()
        self._active = None
        self._finishing = []
        self._stream_queue.clear()
        self._stream_active = None
        return Update(done=tuple((j.ticket, CommandResult(CommandOutcome.FAILED, j.name, reason)) for j in jobs))

    # ------------------------------------------------------------------------------------------------- inputs

    def on_setpoint(self, now: float) -> None:
        """A setpoint went out at ``now`` [s] (the offboard precondition tracks the uninterrupted stream)."""
        if now - self._sp_last > self.settings.offboard_max_gap_s:
            self._sp_first, self._sp_run = now, 0  # a new uninterrupted stream starts
        self._sp_run += 1
        self._sp_last = now

    def heartbeat_not_sent(self, now: float) -> None:
        """The HEARTBEAT :meth:`service` asked for could not go out (``udpin`` without a peer yet).

        It is retried the moment the vehicle's HEARTBEAT arrives (the vehicle's first datagram gives the link its
        peer), else a period later: a dead link then wakes the ticker once a period, not at a fixed tick.
        """
        self._next_hb = now + self.settings.heartbeat_period_s
        self.heartbeat_waiting = True

    def on_heartbeat(self, hb: VehicleHeartbeat, now: float) -> Update:
        """The vehicle's autopilot HEARTBEAT (decoded) arrived at ``now`` [s]."""
        out = _Collect()
        gap = math.inf if self.heartbeat_time is None else now - self.heartbeat_time
        # lost just before this HEARTBEAT (or before the frames that came ahead of it)
        lost = self.heartbeat_time is None or self._gap_seen or now > self._loss_deadline()
        self._gap_seen = False
        if lost and self._alive_reported:
            # the ticker missed the gap (loaded machine): count it here so that no loss goes unrecorded
            self._alive_reported = False
            self.link_losses += 1
            out.log.append(f"link {self.label!r}: vehicle {self.target_system} was lost (no HEARTBEAT for {gap:.2f} s)")
        prev = self.heartbeat
        self.heartbeat, self.heartbeat_time = hb, now
        if self.heartbeat_waiting:
            self._next_hb = now  # the vehicle spoke, so a udpin link has its peer now: PX4 hears us at once
        self._hb_count += 1
        self.heartbeats_received += 1
        if not self._alive_reported:
            self._alive_reported = True
            out.log.append(f"link {self.label!r}: HEARTBEAT from system {self.target_system}")
        if prev is not None and (prev.mode != hb.mode or prev.armed != hb.armed):
            out.log.append(f"vehicle {self.target_system}: {'armed' if hb.armed else 'disarmed'}, mode {hb.mode}")
        if lost:
            # first contact, or back after a loss (a rebooted vehicle streams its defaults again)
            self._boot_ms = None
            self._start_streams(now, out)
        keep: list[_Job] = []
        for job in self._finishing:
            if (
                job.mode is not None
                and job.ack_result == px4.MAV_RESULT_ACCEPTED
                and self._hb_count > job.hb_count_at_ack
                and mode_matches(job.mode, hb.main_mode, hb.sub_mode)
            ):
                self._finish(job, CommandOutcome.ACCEPTED, f"ACCEPTED; HEARTBEAT shows {hb.mode}", out)
            else:
                keep.append(job)
        self._finishing = keep
        return out.update()

    def on_boot_time(self, time_boot_ms: int, now: float) -> Update:
        """A vehicle message carried ``time_boot_ms`` [ms]; a step back means a reboot: rates are requested again."""
        last, self._boot_ms = self._boot_ms, time_boot_ms
        if last is None or time_boot_ms + REBOOT_BACKSTEP_MS >= last:
            return NOTHING
        out = _Collect()
        out.log.append(
            f"link {self.label!r}: vehicle {self.target_system} rebooted (time_boot_ms {last} -> {time_boot_ms})"
        )
        self._start_streams(now, out)
        return out.update()

    def on_ack(self, command: int, result: int, target_system: int, target_component: int, now: float) -> Update:
        """A COMMAND_ACK from the vehicle's autopilot arrived at ``now`` [s]."""
        if target_system not in (0, self.source_system) or target_component not in (0, self.source_component):
            return NOTHING  # the ACK answers another client's command
        out = _Collect()
        job = self._active
        if job is not None and job.command == command:
            job.ack_result = result
            if result == px4.MAV_RESULT_IN_PROGRESS:
                job.deadline = now + IN_PROGRESS_TIMEOUT_S
                return NOTHING
            self._active = None
            if result == px4.MAV_RESULT_ACCEPTED and job.mode is None:
                self._finish(job, CommandOutcome.ACCEPTED, "ACCEPTED", out)
            elif result == px4.MAV_RESULT_ACCEPTED:
                job.hb_count_at_ack = self._hb_count
                job.final_at = now + self.settings.mode_confirm_timeout_s
                self._finishing.append(job)
            else:
                job.final_at = now + STATUSTEXT_GRACE_S
                self._finishing.append(job)
            self._next_command(now, out)
            return out.update()
        sjob = self._stream_active
        if sjob is not None and sjob.command == command and sjob.stream is not None:
            if result == px4.MAV_RESULT_IN_PROGRESS:
                sjob.deadline = now + IN_PROGRESS_TIMEOUT_S
                return NOTHING
            self._stream_active = None
            self._stream_misses = 0
            why = "" if result == px4.MAV_RESULT_ACCEPTED else px4.MAV_RESULT_NAMES.get(result, f"MAV_RESULT_{result}")
            self._stream_results.append((sjob.stream, why))
            self._next_stream(now, out)
            return out.update()
        return NOTHING  # a late ACK of a finished command, or someone else's

    def on_statustext(self, severity: int, text: str, chunk_id: int, now: float) -> Update:
        """A STATUSTEXT from the vehicle (any component) arrived at ``now`` [s].

        MAVLink 2 long texts come in 50-char chunks sharing a non-zero ``chunk_id``; the last one is shorter. The
        whole text is kept and attached to the command in flight or finishing (a rejection's reason).
        """
        if chunk_id != 0:
            parts = self._text_chunks.setdefault(chunk_id, [])
            parts.append(text)
            if len(text) >= STATUSTEXT_CHUNK_LEN and len(parts) < STATUSTEXT_MAX_CHUNKS:
                return NOTHING
            text = "".join(self._text_chunks.pop(chunk_id))
        text = text.strip()
        self.statustexts.append((now, severity, text))
        for job in ([self._active] if self._active else []) + self._finishing:
            job.texts.append(text)
        return Update(log=(f"vehicle {self.target_system} [sev {severity}]: {text}",))

    # ------------------------------------------------------------------------------------------------ ticker

    def service(self, now: float) -> Update:
        """Run what is due at ``now`` [s]: our HEARTBEAT, resends, timeouts, grace windows, loss detection."""
        out = _Collect()
        s = self.settings
        if now >= self._next_hb:
            out.send.append(HeartbeatOut())
            self._next_hb = now + s.heartbeat_period_s
            self.heartbeat_waiting = False
        job = self._active
        if job is not None and now >= job.deadline:
            if job.ack_result == px4.MAV_RESULT_IN_PROGRESS or job.attempts > s.command_retries:
                self._active = None
                self._finish(
                    job,
                    CommandOutcome.TIMED_OUT,
                    f"no final COMMAND_ACK after {job.attempts} sends over {now - job.t_first_sent:.2f} s "
                    f"(endpoint {self.label!r})",
                    out,
                )
            else:
                self._attempt(job, now, out)
        self._next_command(now, out)
        keep: list[_Job] = []
        for job in self._finishing:
            if now < job.final_at:
                keep.append(job)
            elif job.mode is not None and job.ack_result == px4.MAV_RESULT_ACCEPTED:
                shown = self.heartbeat.mode if self.heartbeat is not None else "nothing"
                self._finish(
                    job,
                    CommandOutcome.TIMED_OUT,
                    f"ACCEPTED but no HEARTBEAT showed {job.mode.name} within {s.mode_confirm_timeout_s} s "
                    f"(last shows {shown})",
                    out,
                )
            else:
                name = px4.MAV_RESULT_NAMES.get(job.ack_result, f"MAV_RESULT_{job.ack_result}")
                failed = job.ack_result in (px4.MAV_RESULT_FAILED, px4.MAV_RESULT_CANCELLED)
                self._finish(job, CommandOutcome.FAILED if failed else CommandOutcome.REJECTED, name, out)
        self._finishing = keep
        self._service_streams(now, out)
        if self._alive_reported and not self.alive(now):
            self._alive_reported = False
            self.link_losses += 1
            out.log.append(
                f"link {self.label!r}: vehicle {self.target_system} lost (nothing from it for "
                f"{s.heartbeat_timeout_s} s, or no HEARTBEAT for {max(s.heartbeat_gap_max_s, s.heartbeat_timeout_s)} s)"
            )
        return out.update()

    # ------------------------------------------------------------------------------------------------ internals

    def _new_ticket(self) -> int:
        self._tickets += 1
        return self._tickets

    def _submit(self, job: _Job, now: float) -> tuple[int, Update]:
        self._queue.append(job)
        out = _Collect()
        self._next_command(now, out)
        return job.ticket, out.update()

    def _attempt(self, job: _Job, now: float, out: _Collect) -> None:
        """One COMMAND_LONG attempt; ``confirmation`` counts the resends, as the MAVLink spec says."""
        if job.attempts == 0:
            job.t_first_sent = now
        out.send.append(CommandOut(job.command, job.attempts, job.params))
        job.attempts += 1
        job.deadline = now + self.settings.command_timeout_s

    def _next_command(self, now: float, out: _Collect) -> None:
        if self._active is None and self._queue:
            self._active = self._queue.popleft()
            self._attempt(self._active, now, out)

    def _finish(self, job: _Job, outcome: CommandOutcome, reason: str, out: _Collect) -> None:
        if job.texts and outcome is not CommandOutcome.ACCEPTED:
            reason = f"{reason}: {'; '.join(job.texts)}"
        result = CommandResult(outcome, job.name, reason)
        out.done.append((job.ticket, result))
        if outcome is not CommandOutcome.ACCEPTED:
            out.log.append(str(result))

    def _start_streams(self, now: float, out: _Collect) -> None:
        """(Re)start the stream-rate plan; a request already in flight finishes first (its ACK names only 511)."""
        if not self.settings.streams:
            return
        self.stream_requests += 1
        self._stream_queue = deque(self.settings.streams)
        self._stream_results = []
        self._stream_misses = 0
        self._next_stream(now, out)

    def _next_stream(self, now: float, out: _Collect) -> None:
        if self._stream_active is not None:
            return
        if self._stream_queue:
            rate = self._stream_queue.popleft()
            job = _Job(-1, str(rate), px4.MAV_CMD_SET_MESSAGE_INTERVAL, (float(rate.msg_id), rate.interval_us),
                       stream=rate)  # fmt: skip
            self._stream_active = job
            self._attempt(job, now, out)
        elif self._stream_results:
            out.log.append(self._stream_summary(""))
            self._stream_results = []

    def _service_streams(self, now: float, out: _Collect) -> None:
        job = self._stream_active
        if job is None or job.stream is None:
            self._next_stream(now, out)
            return
        if now < job.deadline:
            return
        if job.ack_result != px4.MAV_RESULT_IN_PROGRESS and job.attempts <= STREAM_RETRIES:
            self._attempt(job, now, out)
            return
        self._stream_active = None
        self._stream_misses += 1
        self._stream_results.append((job.stream, "no answer"))
        if self._stream_misses >= STREAM_GIVE_UP:
            left = [str(r.name) for r in self._stream_queue]
            self._stream_queue.clear()
            note = (
                f"; vehicle does not answer SET_MESSAGE_INTERVAL, left at its rates: {', '.join(left)}" if left else ""
            )
            out.log.append(self._stream_summary(note))
            self._stream_results = []
            return
        self._next_stream(now, out)

    def _stream_summary(self, note: str) -> str:
        applied = [str(r) for r, why in self._stream_results if not why]
        refused = [f"{r.name} ({why})" for r, why in self._stream_results if why]
        text = f"link {self.label!r}: stream rates set: {', '.join(applied) or 'none'}"
        if refused:
            text += f"; not set: {', '.join(refused)}"
        return text + note
