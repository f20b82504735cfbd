"""MAVLink link to one PX4 vehicle (real PX4, PX4 SITL or the mock): heartbeat, setpoints, commands, telemetry.

The follower/leader nodes drive their vehicle through :class:`VehicleLink`. It follows PX4's rules as written
in PX4_MAVLINK.md: its own 1 Hz onboard-controller HEARTBEAT, SET_ATTITUDE_TARGET with body rates [rad/s, FRD]
and normalised collective thrust (type_mask 128, section 3), COMMAND_LONG with COMMAND_ACK, retry and timeout
like MAVSDK (section 8), a mode counted as entered only once a HEARTBEAT shows it, and the offboard switch asked
for only after the setpoint stream has run (section 4).

Threads: one reader thread parses incoming bytes and updates the state under a lock; one ticker thread sends
the heartbeat and runs the command state machine (retries, timeouts). Every public method returns at once
(commands return a :class:`PendingCommand` the node's timer polls), except the ``wait*`` helpers meant for
scripts and tests. pymavlink is used only for its MAVLink 2 ``common`` dialect codec; the UDP/TCP transports
are plain sockets so that a port in use is reported (pymavlink's ``udpin`` sets SO_REUSEADDR and would
silently share the port).
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from bpe_quadrotor_ros.control.geometry import quat_wxyz_to_rotmat
from bpe_quadrotor_ros.control.thrust_curve import ThrustCurve
from bpe_quadrotor_ros.control.validate import FloatArray, check_array
from bpe_quadrotor_ros.errors import CommandTimeout, InputError, LinkError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import (
    MAV_ESTIMATOR_TYPE_MOCAP,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    MOCAP_MESSAGES,
    STATUSTEXT_CHUNK_LEN,
    MavlinkCodec,
    MavMessage,
    VehicleHeartbeat,
    decode_heartbeat,
    lookup_mode,
    mode_matches,
    rates_thrust_command,
    reason_key,
)
from bpe_quadrotor_ros.mavlink.endpoint import (
    DEFAULT_SERIAL_BAUD,
    Endpoint,
    Transport,
    default_endpoint,
    open_transport,
    parse_endpoint,
)

__all__ = [
    "DEFAULT_SERIAL_BAUD",
    "MAV_ESTIMATOR_TYPE_MOCAP",
    "MAV_FRAME_BODY_FRD",
    "MAV_FRAME_LOCAL_NED",
    "MOCAP_MESSAGES",
    "STATUSTEXT_CHUNK_LEN",
    "CommandOutcome",
    "CommandResult",
    "Endpoint",
    "LinkStatus",
    "MavlinkCodec",
    "PendingCommand",
    "SetpointReport",
    "Telemetry",
    "Transport",
    "VehicleHeartbeat",
    "VehicleLink",
    "decode_heartbeat",
    "default_endpoint",
    "lookup_mode",
    "mode_matches",
    "open_transport",
    "parse_endpoint",
    "rates_thrust_command",
]

Logger = Callable[[str], None]

IN_PROGRESS_TIMEOUT_S = 3.0  # an IN_PROGRESS ack extends the wait without resending (MAVSDK does the same)
STATUSTEXT_GRACE_S = 0.15  # a rejection's STATUSTEXT may travel just behind its COMMAND_ACK (separate streams)
TICK_S = 0.02  # ticker period: heartbeat scheduling and command retries
READ_POLL_S = 0.1  # reader select() timeout, bounds the time close() waits


# ----------------------------------------------------------------------------------------------------------------
# Records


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


class PendingCommand:
    """Handle of a command in flight, returned at once by every command method; poll ``done`` from a timer."""

    def __init__(self, command: str) -> None:
        self.command = command
        self._event = threading.Event()
        self._result: CommandResult | None = None

    @property
    def done(self) -> bool:
        """True once the command has a result."""
        return self._event.is_set()

    @property
    def result(self) -> CommandResult | None:
        """The result, or None while the command is still in flight."""
        return self._result

    def wait(self, timeout_s: float) -> CommandResult:
        """Block until the command has a result (helper for scripts and tests, never for executor callbacks).

        Raises:
            CommandTimeout: no result within ``timeout_s`` [s] (the command itself keeps running).
        """
        if not self._event.wait(timeout_s) or self._result is None:
            raise CommandTimeout(f"{self.command}: no result within {timeout_s} s")
        return self._result

    def _resolve(self, result: CommandResult) -> bool:
        if self._event.is_set():
            return False
        self._result = result
        self._event.set()
        return True


@dataclass(frozen=True)
class LinkStatus:
    """The vehicle as its HEARTBEAT and EXTENDED_SYS_STATE show it.

    Attributes:
        alive: a HEARTBEAT arrived within ``heartbeat_timeout_s``.
        heartbeat_age_s: time since the last vehicle HEARTBEAT [s]; inf before the first.
        armed: base_mode has MAV_MODE_FLAG_SAFETY_ARMED.
        mode: PX4 mode name (``px4.mode_name``), "" before the first heartbeat.
        main_mode, sub_mode: PX4 custom_mode fields (0 before the first heartbeat).
        system_status: MAV_STATE (3 standby, 4 active, 5 critical, ...).
        landed_state: MAV_LANDED_STATE from EXTENDED_SYS_STATE (0 undefined before the first).
        failsafe: system_status == MAV_STATE_CRITICAL (PX4 sets it while a failsafe is active).
    """

    alive: bool
    heartbeat_age_s: float
    armed: bool
    mode: str
    main_mode: int
    sub_mode: int
    system_status: int
    landed_state: int
    failsafe: bool


@dataclass(frozen=True)
class Telemetry:
    """Latest vehicle state estimate as PX4 streams it.

    Attributes:
        t_attitude: local clock time [s] the last ATTITUDE_QUATERNION arrived; -inf before the first.
        R: (3, 3) attitude, FRD body -> NED world, or None before the first.
        t_position: local clock time [s] the last LOCAL_POSITION_NED arrived; -inf before the first.
        p: (3,) position [m, NED], or None.
        v: (3,) velocity [m/s, NED], or None.
        omega: (3,) body rates [rad/s, FRD] from ATTITUDE_QUATERNION, or None.
    """

    t_attitude: float
    R: FloatArray | None
    t_position: float
    p: FloatArray | None
    v: FloatArray | None
    omega: FloatArray | None = None


@dataclass(frozen=True)
class SetpointReport:
    """What one SET_ATTITUDE_TARGET carried.

    Attributes:
        u: normalised collective thrust sent, in [0, 1].
        clipped: the requested Newtons were outside the thrust curve's range and were clipped.
        sent: the frame went out (False while a ``udpin`` link has not heard its vehicle yet).
    """

    u: float
    clipped: bool
    sent: bool = True


# ----------------------------------------------------------------------------------------------------------------
# The link


@dataclass
class _Job:
    """One command's state machine (guarded by the link lock)."""

    name: str
    command: int
    params: tuple[float, ...]
    pending: PendingCommand
    mode: px4.Px4Mode | None = None
    attempts: int = 0
    deadline: float = 0.0
    t_first_sent: float = 0.0
    texts: list[str] = field(default_factory=list)
    ack_result: int = -1
    final_at: float = 0.0  # end of the rejection grace window or of the mode-confirmation wait
    hb_count_at_ack: int = 0


class VehicleLink:
    """MAVLink link to one PX4 vehicle (see the module docstring for the rules it follows)."""

    def __init__(
        self,
        endpoint: str,
        target_system: int,
        thrust_curve: ThrustCurve,
        *,
        heartbeat_timeout_s: float = 1.5,
        source_system: int | None = None,
        source_component: int = px4.MAV_COMP_ID_ONBOARD_COMPUTER,
        command_timeout_s: float = 0.5,
        command_retries: int = 3,
        logger: Logger | None = None,
        clock: Callable[[], float] = time.monotonic,
        target_component: int = px4.MAV_COMP_ID_AUTOPILOT1,
        heartbeat_period_s: float = 1.0,
        mode_confirm_timeout_s: float = 2.5,
        offboard_min_stream_s: float = 0.5,
        offboard_min_setpoints: int = 10,
        offboard_max_gap_s: float = 0.25,
        mocap_message: str = "ODOMETRY",
        transport: Transport | None = None,
    ) -> None:
        """Configure the link (nothing is opened until :meth:`start`).

        Args:
            endpoint: connection string (:func:`parse_endpoint`), e.g. ``default_endpoint(k)``.
            target_system: vehicle system id (PX4 MAV_SYS_ID; vehicle id k -> k in SITL).
            thrust_curve: Newtons -> [0, 1] map of this vehicle.
            heartbeat_timeout_s: link counts as lost after this long without a vehicle HEARTBEAT [s].
            source_system: our system id; default the vehicle's (an onboard computer shares its system id).
            source_component: our component id (MAV_COMP_ID_ONBOARD_COMPUTER 191 by default).
            command_timeout_s: wait per COMMAND_LONG attempt [s] (MAVSDK: 0.5).
            command_retries: resends after the first attempt (MAVSDK: 3, i.e. 4 sends in all).
            logger: called with one line per notable event (link lost/regained, STATUSTEXT, rejections, ...).
            clock: monotonic time source [s] for ages and timeouts.
            target_component: vehicle autopilot component (1).
            heartbeat_period_s: our HEARTBEAT period [s] (1 Hz).
            mode_confirm_timeout_s: after an accepted mode change, how long to wait for a HEARTBEAT showing it [s].
            offboard_min_stream_s, offboard_min_setpoints, offboard_max_gap_s: the setpoint stream must have run
                this long [s], with this many setpoints and no gap longer than this [s], before OFFBOARD is asked.
            mocap_message: ``"ODOMETRY"`` or ``"VISION_POSITION_ESTIMATE"`` for :meth:`send_mocap`.
            transport: an already-open transport (tests, in-process use); ``endpoint`` then only names it.

        Raises:
            LinkError: unparsable endpoint.
            InputError: an id, timeout or count out of range.
        """
        self.endpoint = endpoint
        self._ep = parse_endpoint(endpoint) if transport is None else Endpoint("custom", "", 0, endpoint)
        for name, val in (
            ("target_system", target_system),
            ("target_component", target_component),
            ("source_component", source_component),
        ):
            if not isinstance(val, int) or not 0 < val < 256:
                raise InputError(f"{name}: must be an int in 1..255, got {val!r}")
        src_sys = target_system if source_system is None else source_system
        if not isinstance(src_sys, int) or not 0 < src_sys < 256:
            raise InputError(f"source_system: must be an int in 1..255, got {source_system!r}")
        for name, fval in (
            ("heartbeat_timeout_s", heartbeat_timeout_s),
            ("command_timeout_s", command_timeout_s),
            ("heartbeat_period_s", heartbeat_period_s),
            ("mode_confirm_timeout_s", mode_confirm_timeout_s),
            ("offboard_max_gap_s", offboard_max_gap_s),
        ):
            if not (isinstance(fval, (int, float)) and math.isfinite(fval) and fval > 0):
                raise InputError(f"{name}: must be a finite number > 0, got {fval!r}")
        if not (isinstance(offboard_min_stream_s, (int, float)) and offboard_min_stream_s >= 0):
            raise InputError(f"offboard_min_stream_s: must be >= 0, got {offboard_min_stream_s!r}")
        for name, ival in (("command_retries", command_retries), ("offboard_min_setpoints", offboard_min_setpoints)):
            if not isinstance(ival, int) or ival < 0:
                raise InputError(f"{name}: must be an int >= 0, got {ival!r}")
        if mocap_message not in MOCAP_MESSAGES:
            raise InputError(f"mocap_message: must be one of {MOCAP_MESSAGES}, got {mocap_message!r}")

        self.target_system = target_system
        self.target_component = target_component
        self.source_system = src_sys
        self.source_component = source_component
        self._curve = thrust_curve
        self._hb_timeout = float(heartbeat_timeout_s)
        self._hb_period = float(heartbeat_period_s)
        self._cmd_timeout = float(command_timeout_s)
        self._cmd_retries = command_retries
        self._mode_timeout = float(mode_confirm_timeout_s)
        self._of_min_s = float(offboard_min_stream_s)
        self._of_min_n = offboard_min_setpoints
        self._of_gap = float(offboard_max_gap_s)
        self._mocap_message = mocap_message
        self._log_fn = logger
        self._clock = clock

        self._codec = MavlinkCodec(src_sys, source_component)
        self._transport: Transport | None = transport
        self._lock = threading.Lock()  # vehicle state, jobs, counters
        self._tx_lock = threading.Lock()  # codec sequence + transport writes (taken after _lock, never before)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = False
        self._closed = False
        self._t0 = clock()

        # vehicle state
        self._hb_time: float | None = None
        self._hb_count = 0
        self._hb: VehicleHeartbeat | None = None
        self._alive_reported = False
        self._landed_state = 0
        self._tel = Telemetry(-math.inf, None, -math.inf, None, None, None)
        self._statustexts: deque[tuple[float, int, str]] = deque(maxlen=100)
        self._heard: set[tuple[int, int]] = set()
        # setpoint stream (for the offboard precondition)
        self._sp_first = -math.inf
        self._sp_last = -math.inf
        self._sp_run = 0
        # commands
        self._queue: deque[_Job] = deque()
        self._active: _Job | None = None
        self._finishing: list[_Job] = []  # rejection grace windows and mode confirmations
        self._next_hb = -math.inf
        self._logged_causes: set[str] = set()
        self._text_chunks: dict[int, list[str]] = {}

        # counters (diagnostics)
        self.setpoints_sent = 0
        self.clipped_count = 0
        self.heartbeats_sent = 0
        self.heartbeats_received = 0
        self.messages_received = 0
        self.bytes_received = 0
        self.malformed_count = 0
        self.unknown_count = 0
        self.handler_errors = 0
        self.tx_dropped = 0
        self.tx_errors = 0
        self.commands_sent = 0
        self.mocap_sent = 0
        self.link_losses = 0

    # ---------------------------------------------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Open the endpoint and start the reader and ticker threads.

        Raises:
            LinkError: the endpoint cannot be opened (port in use, no device, ...), naming it; or already closed.
        """
        if self._closed:
            raise LinkError(f"link {self.endpoint!r}: closed, create a new VehicleLink")
        if self._started:
            return
        if self._transport is None:
            self._transport = open_transport(self._ep)
        self._started = True
        self._t0 = self._clock()
        for target, name in ((self._read_loop, "reader"), (self._tick_loop, "ticker")):
            th = threading.Thread(target=target, name=f"mavlink-{name}-{self.target_system}", daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        """Stop the threads, close the endpoint and fail commands still in flight; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=2.0)
        if self._transport is not None:
            with self._tx_lock:
                try:
                    self._transport.close()
                except OSError:
                    pass
        with self._lock:
            jobs = list(self._queue) + ([self._active] if self._active else []) + self._finishing
            self._queue.clear()
            self._active = None
            self._finishing = []
        for job in jobs:
            job.pending._resolve(CommandResult(CommandOutcome.FAILED, job.name, "link closed"))

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait_heartbeat(self, timeout_s: float) -> LinkStatus:
        """Block until the vehicle's HEARTBEAT is seen (helper for scripts/tests, not for executor callbacks).

        Raises:
            LinkError: none within ``timeout_s`` [s]; the message names the endpoint and what was heard instead.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status
            if st.alive:
                return st
            if time.monotonic() >= deadline or self._closed:
                break
            time.sleep(0.01)
        with self._lock:
            heard = sorted(self._heard)
            nbytes = self.bytes_received
        others = f"; heard (sysid, compid) {heard}" if heard else ""
        raise LinkError(
            f"endpoint {self.endpoint!r}: no HEARTBEAT from system {self.target_system} component "
            f"{self.target_component} within {timeout_s} s ({nbytes} bytes received{others})"
        )

    # ---------------------------------------------------------------------------------------------------- state

    @property
    def status(self) -> LinkStatus:
        """The vehicle's state from its last HEARTBEAT and EXTENDED_SYS_STATE."""
        now = self._clock()
        with self._lock:
            hb, t_hb, landed = self._hb, self._hb_time, self._landed_state
        age = math.inf if t_hb is None else max(0.0, now - t_hb)
        if hb is None:
            return LinkStatus(False, age, False, "", 0, 0, 0, landed, False)
        return LinkStatus(
            alive=age <= self._hb_timeout,
            heartbeat_age_s=age,
            armed=hb.armed,
            mode=hb.mode,
            main_mode=hb.main_mode,
            sub_mode=hb.sub_mode,
            system_status=hb.system_status,
            landed_state=landed,
            failsafe=hb.system_status == px4.MAV_STATE_CRITICAL,
        )

    @property
    def telemetry(self) -> Telemetry:
        """Latest attitude, position and velocity (arrays are copies the caller may keep)."""
        with self._lock:
            return self._tel

    @property
    def statustexts(self) -> tuple[tuple[float, int, str], ...]:
        """Recent STATUSTEXT lines as (local time [s], MAV_SEVERITY, text), oldest first (last 100)."""
        with self._lock:
            return tuple(self._statustexts)

    def offboard_ready(self) -> tuple[bool, str]:
        """Whether the setpoint stream has run long enough for PX4 to accept OFFBOARD, and why not."""
        now = self._clock()
        with self._lock:
            return self._offboard_ready_locked(now)

    def counters(self) -> dict[str, int]:
        """Diagnostic counters by name."""
        names = (
            "setpoints_sent",
            "clipped_count",
            "heartbeats_sent",
            "heartbeats_received",
            "messages_received",
            "bytes_received",
            "malformed_count",
            "unknown_count",
            "handler_errors",
            "tx_dropped",
            "tx_errors",
            "commands_sent",
            "mocap_sent",
            "link_losses",
        )
        with self._lock:
            return {n: int(getattr(self, n)) for n in names}

    # ---------------------------------------------------------------------------------------------------- setpoints

    def send_rates_thrust(self, omega_frd: FloatArray, thrust_n: float) -> SetpointReport:
        """Send one SET_ATTITUDE_TARGET: body rates and collective thrust through the thrust curve.

        Args:
            omega_frd: (3,) body rates [rad/s, FRD].
            thrust_n: collective thrust [N]; outside the curve's range it is clipped, reported and counted.

        Raises:
            InputError: non-finite or mis-shaped input (nothing is sent).
            LinkError: the link is not started or is closed.
        """
        omega, u, clipped = rates_thrust_command(omega_frd, thrust_n, self._curve)
        self._require_open()
        now = self._clock()
        t_ms = int((now - self._t0) * 1000.0)
        with self._tx_lock:
            data = self._codec.rates_thrust(t_ms, self.target_system, self.target_component, omega, u)
        sent = self._send(data)
        with self._lock:
            if clipped:
                self.clipped_count += 1
            if sent:
                self.setpoints_sent += 1
                if now - self._sp_last > self._of_gap:
                    self._sp_first, self._sp_run = now, 0  # a new uninterrupted stream starts
                self._sp_run += 1
                self._sp_last = now
        return SetpointReport(u, clipped, sent)

    def send_mocap(
        self, t_usec: int, p_ned: FloatArray, R_ned_frd: FloatArray, v_ned: FloatArray | None = None
    ) -> None:
        """Forward a motion-capture pose to PX4 (ODOMETRY LOCAL_NED/BODY_FRD/MOCAP, or VISION_POSITION_ESTIMATE).

        Args:
            t_usec: sample time [us] (any monotonic base; PX4 maps it through TIMESYNC).
            p_ned: (3,) position [m, NED].
            R_ned_frd: (3, 3) attitude, FRD body -> NED.
            v_ned: (3,) velocity [m/s, NED], or None if unknown (sent as NaN).

        Raises:
            InputError: bad shape, non-finite value or negative time. LinkError: link not open.
        """
        if not isinstance(t_usec, (int, np.integer)) or t_usec < 0:
            raise InputError(f"t_usec: must be an int >= 0, got {t_usec!r}")
        p = check_array("p_ned", p_ned, (3,))
        R = check_array("R_ned_frd", R_ned_frd, (3, 3))
        v = None if v_ned is None else check_array("v_ned", v_ned, (3,))
        self._require_open()
        with self._tx_lock:
            if self._mocap_message == "ODOMETRY":
                data = self._codec.odometry(int(t_usec), p, R, v)
            else:
                data = self._codec.vision_position_estimate(int(t_usec), p, R)
        if self._send(data):
            with self._lock:
                self.mocap_sent += 1

    # ---------------------------------------------------------------------------------------------------- commands

    def arm(self) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM param1=1 (PX4 runs its arming checks; a rejection carries its reason)."""
        return self._submit("arm", px4.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))

    def disarm(self, force: bool = False) -> PendingCommand:
        """MAV_CMD_COMPONENT_ARM_DISARM param1=0; ``force`` adds 21196 (disarms even in the air: motors stop)."""
        params = (0.0, float(px4.FORCE_MAGIC)) if force else (0.0,)
        return self._submit("disarm(force)" if force else "disarm", px4.MAV_CMD_COMPONENT_ARM_DISARM, params)

    def takeoff(self, altitude_amsl_m: float = float("nan")) -> PendingCommand:
        """MAV_CMD_NAV_TAKEOFF; param7 = target altitude [m, AMSL], NaN = PX4's MIS_TAKEOFF_ALT above home.

        Raises:
            InputError: an infinite altitude.
        """
        alt = float(altitude_amsl_m)
        if math.isinf(alt):
            raise InputError(f"altitude_amsl_m: must be finite or NaN, got {altitude_amsl_m!r}")
        return self._submit("takeoff", px4.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 6 + (alt,))

    def land(self) -> PendingCommand:
        """MAV_CMD_NAV_LAND at the current position (all params NaN, as MAVSDK sends)."""
        return self._submit("land", px4.MAV_CMD_NAV_LAND, ())

    def set_mode(self, name: str) -> PendingCommand:
        """MAV_CMD_DO_SET_MODE to a PX4 mode; done when ACCEPTED **and** a later HEARTBEAT shows the mode.

        OFFBOARD is only asked for once the setpoint stream has run (PX4_MAVLINK.md section 4); otherwise the
        returned command has already FAILED with the reason.

        Raises:
            InputError: unknown mode name.
        """
        mode = lookup_mode(name)
        label = f"set_mode({mode.name})"
        if mode.main == px4.MAIN_OFFBOARD:
            ready, why = self.offboard_ready()
            if not ready:
                pending = PendingCommand(label)
                pending._resolve(CommandResult(CommandOutcome.FAILED, label, why))
                self._log(f"{label}: not sent: {why}")
                return pending
        with self._lock:
            armed = self._hb.armed if self._hb is not None else False
        base = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (px4.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return self._submit(label, px4.MAV_CMD_DO_SET_MODE, (float(base), float(mode.main), float(mode.sub)), mode)

    # ---------------------------------------------------------------------------------------------------- internals

    def _log(self, line: str) -> None:
        if self._log_fn is not None:
            try:
                self._log_fn(line)
            except Exception:  # noqa: BLE001 - a broken logger must not kill the link threads
                self.handler_errors += 1

    def _log_once(self, cause: str, line: str) -> None:
        if cause not in self._logged_causes:
            self._logged_causes.add(cause)
            self._log(line + " (logged once per cause)")

    def _require_open(self) -> None:
        if not self._started or self._closed:
            state = "closed" if self._closed else "not started"
            raise LinkError(f"link {self.endpoint!r}: {state}")

    def _send(self, data: bytes) -> bool:
        """Write one frame (may be called with ``_lock`` held: lock order is _lock, then _tx_lock)."""
        transport = self._transport
        if transport is None or self._closed:
            return False
        with self._tx_lock:
            try:
                ok = transport.send(data)
            except (OSError, LinkError) as exc:
                self.tx_errors += 1
                self._log_once(f"tx:{type(exc).__name__}", f"link {self.endpoint!r}: send failed: {exc}")
                return False
        if not ok:
            self.tx_dropped += 1
        return ok

    def _offboard_ready_locked(self, now: float) -> tuple[bool, str]:
        age = now - self._sp_last
        run = self._sp_last - self._sp_first
        if age <= self._of_gap and run >= self._of_min_s and self._sp_run >= self._of_min_n:
            return True, "setpoint stream running"
        if self._sp_run == 0 or age > self._of_gap:
            state = "no setpoint stream" if self._sp_run == 0 else f"setpoint stream stopped {age:.2f} s ago"
        else:
            state = f"setpoint stream too young: {self._sp_run} setpoints over {run:.2f} s"
        return False, (
            f"offboard needs a running setpoint stream first (PX4_MAVLINK.md section 4): {state}; need >= "
            f"{self._of_min_n} setpoints over >= {self._of_min_s} s with gaps <= {self._of_gap} s"
        )

    def _submit(
        self, name: str, command: int, params: tuple[float, ...], mode: px4.Px4Mode | None = None
    ) -> PendingCommand:
        pending = PendingCommand(name)
        if not self._started or self._closed:
            state = "closed" if self._closed else "not started"
            pending._resolve(CommandResult(CommandOutcome.FAILED, name, f"link {self.endpoint!r} {state}"))
            return pending
        with self._lock:
            self._queue.append(_Job(name, command, params, pending, mode))
        return pending

    def _send_attempt(self, job: _Job, now: float) -> None:
        """Send one COMMAND_LONG attempt (lock held). confirmation counts retries, as the MAVLink spec says."""
        with self._tx_lock:
            data = self._codec.command_long(
                self.target_system, self.target_component, job.command, job.attempts, job.params
            )
        if job.attempts == 0:
            job.t_first_sent = now
        job.attempts += 1
        job.deadline = now + self._cmd_timeout
        self.commands_sent += 1
        self._send(data)

    def _finish(self, job: _Job, outcome: CommandOutcome, reason: str) -> None:
        if job.texts and outcome is not CommandOutcome.ACCEPTED:
            reason = f"{reason}: {'; '.join(job.texts)}"
        result = CommandResult(outcome, job.name, reason)
        if job.pending._resolve(result) and outcome is not CommandOutcome.ACCEPTED:
            self._log(str(result))

    def _service(self, now: float) -> None:
        """Ticker step (lock held): our heartbeat, command attempts, retries, timeouts, grace windows."""
        if now >= self._next_hb:
            with self._tx_lock:
                data = self._codec.heartbeat()
            if self._send(data):
                self.heartbeats_sent += 1
                self._next_hb = now + self._hb_period
            # not sent (udpin without a peer yet): try again next tick, so PX4 hears us as soon as it speaks
        job = self._active
        if job is not None and now >= job.deadline:
            if job.ack_result == px4.MAV_RESULT_IN_PROGRESS or job.attempts > self._cmd_retries:
                self._active = None
                self._finish(
                    job,
                    CommandOutcome.TIMED_OUT,
                    f"no final COMMAND_ACK after {job.attempts} sends over {now - job.t_first_sent:.2f} s "
                    f"(endpoint {self.endpoint!r})",
                )
            else:
                self._send_attempt(job, now)
        if self._active is None and self._queue:
            self._active = self._queue.popleft()
            self._send_attempt(self._active, now)
        keep: list[_Job] = []
        for job in self._finishing:
            if now < job.final_at:
                keep.append(job)
            elif job.mode is not None and job.ack_result == px4.MAV_RESULT_ACCEPTED:
                shown = self._hb.mode if self._hb is not None else "nothing"
                self._finish(
                    job,
                    CommandOutcome.TIMED_OUT,
                    f"ACCEPTED but no HEARTBEAT showed {job.mode.name} within {self._mode_timeout} s "
                    f"(last shows {shown})",
                )
            else:
                self._finish_rejected(job)
        self._finishing = keep
        alive = self._hb_time is not None and now - self._hb_time <= self._hb_timeout
        if alive != self._alive_reported:
            self._alive_reported = alive
            if alive:
                self._log(f"link {self.endpoint!r}: HEARTBEAT from system {self.target_system}")
            else:
                self.link_losses += 1
                self._log(
                    f"link {self.endpoint!r}: vehicle {self.target_system} lost (no HEARTBEAT for {self._hb_timeout} s)"
                )

    def _finish_rejected(self, job: _Job) -> None:
        name = px4.MAV_RESULT_NAMES.get(job.ack_result, f"MAV_RESULT_{job.ack_result}")
        failed = job.ack_result in (px4.MAV_RESULT_FAILED, px4.MAV_RESULT_CANCELLED)
        self._finish(job, CommandOutcome.FAILED if failed else CommandOutcome.REJECTED, name)

    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            try:
                with self._lock:
                    self._service(self._clock())
            except Exception as exc:  # noqa: BLE001 - keep heartbeating whatever happens
                self.handler_errors += 1
                self._log_once(f"tick:{type(exc).__name__}", f"link {self.endpoint!r}: ticker error: {exc!r}")
            self._stop.wait(TICK_S)

    def _read_loop(self) -> None:
        transport = self._transport
        assert transport is not None
        while not self._stop.is_set():
            try:
                data = transport.recv(READ_POLL_S)
            except Exception as exc:  # noqa: BLE001 - a closed/broken socket: log once, keep trying until close()
                if self._stop.is_set():
                    break
                self.handler_errors += 1
                self._log_once(f"rx:{type(exc).__name__}", f"link {self.endpoint!r}: receive failed: {exc!r}")
                self._stop.wait(READ_POLL_S)
                continue
            if data:
                self.feed(data)

    def feed(self, data: bytes) -> None:
        """Parse received bytes and update the state (called by the reader thread; public for in-process use)."""
        msgs = self._codec.parse(data)
        now = self._clock()
        with self._lock:
            self.bytes_received += len(data)
            for msg in msgs:
                try:
                    self._handle(msg, now)
                except Exception as exc:  # noqa: BLE001 - a bad message must never kill the reader
                    self.handler_errors += 1
                    self._log_once(
                        f"handler:{msg.get_type()}:{type(exc).__name__}",
                        f"link {self.endpoint!r}: error handling {msg.get_type()}: {exc!r}",
                    )

    def _handle(self, msg: MavMessage, now: float) -> None:
        """Dispatch one parsed message (lock held)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.malformed_count += 1
            reason = str(getattr(msg, "reason", "bad data"))
            self._log_once(f"bad:{reason_key(reason)}", f"link {self.endpoint!r}: malformed bytes: {reason}")
            return
        if mtype.startswith("UNKNOWN_"):
            self.unknown_count += 1  # e.g. CURRENT_MODE, absent from pymavlink's common dialect (section 10)
            return
        self.messages_received += 1
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        self._heard.add((src, comp))
        if src != self.target_system:
            return
        if mtype == "STATUSTEXT":
            self._on_statustext(msg, now)
            return
        if comp != self.target_component:
            return
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg, now)
        elif mtype == "COMMAND_ACK":
            self._on_ack(msg, now)
        elif mtype == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=np.float64)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                R = quat_wxyz_to_rotmat(q)
                omega = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=np.float64)
                t = self._tel
                self._tel = Telemetry(now, R, t.t_position, t.p, t.v, omega)
        elif mtype == "LOCAL_POSITION_NED":
            p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
            t = self._tel
            self._tel = Telemetry(t.t_attitude, t.R, now, p, v, t.omega)
        elif mtype == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)

    def _on_heartbeat(self, msg: MavMessage, now: float) -> None:
        hb = decode_heartbeat(int(msg.base_mode), int(msg.custom_mode), int(msg.system_status))
        if self._hb_time is not None and now - self._hb_time > self._hb_timeout and self._alive_reported:
            # the ticker missed the gap (loaded machine): count it here so that no loss goes unrecorded
            self._alive_reported = False
            self.link_losses += 1
            self._log(
                f"link {self.endpoint!r}: vehicle {self.target_system} was lost "
                f"(no HEARTBEAT for {now - self._hb_time:.2f} s)"
            )
        prev = self._hb
        self._hb, self._hb_time = hb, now
        self._hb_count += 1
        self.heartbeats_received += 1
        if prev is not None and (prev.mode != hb.mode or prev.armed != hb.armed):
            self._log(f"vehicle {self.target_system}: {'armed' if hb.armed else 'disarmed'}, mode {hb.mode}")
        for job in self._finishing:
            if (
                job.mode is not None
                and job.ack_result == px4.MAV_RESULT_ACCEPTED
                and self._hb_count > job.hb_count_at_ack
                and mode_matches(job.mode, hb.main_mode, hb.sub_mode)
            ):
                self._finish(job, CommandOutcome.ACCEPTED, f"ACCEPTED; HEARTBEAT shows {hb.mode}")
                job.final_at = -math.inf
        self._finishing = [j for j in self._finishing if not j.pending.done]

    def _on_statustext(self, msg: MavMessage, now: float) -> None:
        text = msg.text
        if isinstance(text, (bytes, bytearray)):
            text = text.decode("utf-8", errors="replace")
        text = str(text).rstrip("\x00")
        sev = int(msg.severity)
        chunk_id = int(getattr(msg, "id", 0) or 0)
        if chunk_id != 0:
            # MAVLink 2 long texts come in 50-char chunks sharing an id; the last one is shorter than 50
            parts = self._text_chunks.setdefault(chunk_id, [])
            parts.append(text)
            if len(text) >= STATUSTEXT_CHUNK_LEN and len(parts) < 32:
                return
            text = "".join(self._text_chunks.pop(chunk_id))
        text = text.strip()
        self._statustexts.append((now, sev, text))
        self._log(f"vehicle {self.target_system} [sev {sev}]: {text}")
        for job in ([self._active] if self._active else []) + self._finishing:
            job.texts.append(text)

    def _on_ack(self, msg: MavMessage, now: float) -> None:
        job = self._active
        if job is None or int(msg.command) != job.command:
            return  # a late ACK of a finished command, or someone else's
        tgt_sys, tgt_comp = int(msg.target_system), int(msg.target_component)
        if tgt_sys not in (0, self.source_system) or tgt_comp not in (0, self.source_component):
            return  # the ACK answers another client's command
        result = int(msg.result)
        job.ack_result = result
        if result == px4.MAV_RESULT_IN_PROGRESS:
            job.deadline = now + IN_PROGRESS_TIMEOUT_S
            return
        self._active = None
        if result == px4.MAV_RESULT_ACCEPTED:
            if job.mode is None:
                self._finish(job, CommandOutcome.ACCEPTED, "ACCEPTED")
                return
            job.hb_count_at_ack = self._hb_count
            job.final_at = now + self._mode_timeout
        else:
            job.final_at = now + STATUSTEXT_GRACE_S
        self._finishing.append(job)
