"""MAVLink link to one PX4 vehicle (real PX4, PX4 SITL or the mock): heartbeat, setpoints, commands, telemetry.

The follower/leader nodes drive their vehicle through :class:`VehicleLink`. It follows PX4's rules as written
in docs/px4.md: its own 1 Hz onboard-controller HEARTBEAT, SET_ATTITUDE_TARGET with body rates [rad/s, FRD]
and normalised collective thrust (type_mask 128, section 3), COMMAND_LONG with COMMAND_ACK, retry and timeout
like MAVSDK (section 8), a mode counted as entered only once a HEARTBEAT shows it, and the offboard switch asked
for only after the setpoint stream has run (section 4). Like a companion computer, it asks PX4 to stream only
what it reads (MAV_CMD_SET_MESSAGE_INTERVAL, ``stream_rates_hz``). It watches its own health
(:meth:`VehicleLink.health`): packet loss from the vehicle's sequence numbers, the round trip of a TIMESYNC sent
with each heartbeat (PX4 answers it), and the setpoint rate.

Layers: :mod:`~bpe_quadrotor_ros.mavlink.endpoint` (connection strings, UDP/TCP/serial transports),
:mod:`~bpe_quadrotor_ros.mavlink.codec` (pymavlink frames, decoding helpers without I/O),
:mod:`~bpe_quadrotor_ros.supervision.link_session` (the thread-free protocol state machine: heartbeats, commands,
retries, stream rates, with the time passed in). This module is the thread-safe shell around them; it re-exports
their public names, so ``from bpe_quadrotor_ros.mavlink.link import ...`` keeps working.

Threads: one reader thread parses incoming bytes and feeds the session under a lock; one ticker thread runs
:meth:`LinkSession.service` when something is due (our next HEARTBEAT, a command deadline, the vehicle's heartbeat
deadline), woken early when a command is submitted or an ACK moves a deadline, so an idle link wakes about once a
second instead of at a fixed tick. Every public method returns at once (commands return a :class:`PendingCommand`
the node's timer polls), except the ``wait*`` helpers meant for scripts and tests.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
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
    statustext_text,
)
from bpe_quadrotor_ros.mavlink.endpoint import (
    DEFAULT_SERIAL_BAUD,
    Endpoint,
    Transport,
    default_endpoint,
    latch,
    open_transport,
    parse_endpoint,
)
from bpe_quadrotor_ros.mavlink.signing import Signer, Throttle, Verdict
from bpe_quadrotor_ros.supervision.link_health import LinkHealth, LinkStats
from bpe_quadrotor_ros.supervision.link_session import (
    DEFAULT_STREAM_RATES_HZ,
    IN_PROGRESS_TIMEOUT_S,
    NOTHING,
    STATUSTEXT_GRACE_S,
    CommandOutcome,
    CommandResult,
    HeartbeatOut,
    LinkSession,
    SessionSettings,
    Update,
    stream_plan,
)

__all__ = [
    "DEFAULT_SERIAL_BAUD",
    "DEFAULT_STREAM_RATES_HZ",
    "IN_PROGRESS_TIMEOUT_S",
    "MAV_ESTIMATOR_TYPE_MOCAP",
    "MAV_FRAME_BODY_FRD",
    "MAV_FRAME_LOCAL_NED",
    "MAX_IDLE_S",
    "MOCAP_MESSAGES",
    "READ_POLL_S",
    "STATUSTEXT_CHUNK_LEN",
    "STATUSTEXT_GRACE_S",
    "CommandOutcome",
    "CommandResult",
    "Endpoint",
    "LinkStatus",
    "Logger",
    "MavMessage",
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

READ_POLL_S = 0.1  # reader select() timeout, bounds the time close() waits
MAX_DRAIN = 1000  # most datagrams one service() of a driven link reads
MAX_IDLE_S = 1.0  # longest ticker sleep: a safety net only, every deadline wakes it on time
TICK_ERROR_BACKOFF_S = 0.02  # after a ticker error, try again this soon
SIGNING_LOG_PERIOD_S = 10.0  # at most one log line per signing-rejection cause in this period [s]


# ----------------------------------------------------------------------------------------------------------------
# Records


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
        alive: the session counts the vehicle alive (``LinkSession.alive``: a frame within ``heartbeat_timeout_s``
            and a HEARTBEAT within ``heartbeat_gap_max_s``).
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
    """Latest vehicle state estimate as PX4 streams it (at ``stream_rates_hz``: 10 Hz by default).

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


class VehicleLink:
    """MAVLink link to one PX4 vehicle (see the module docstring for the rules it follows)."""

    def __init__(
        self,
        endpoint: str,
        target_system: int,
        thrust_curve: ThrustCurve,
        *,
        heartbeat_timeout_s: float = 1.5,
        heartbeat_gap_max_s: float = 3.5,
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
        stream_rates_hz: Mapping[str, float] | None = DEFAULT_STREAM_RATES_HZ,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
        driven: bool = False,
    ) -> None:
        """Configure the link (nothing is opened until :meth:`start`).

        Args:
            endpoint: connection string (:func:`parse_endpoint`), e.g. ``default_endpoint(k)``.
            target_system: vehicle system id (PX4 MAV_SYS_ID; vehicle id k -> k in SITL).
            thrust_curve: Newtons -> [0, 1] map of this vehicle.
            heartbeat_timeout_s: link counts as lost after this long without any frame from the vehicle [s].
            heartbeat_gap_max_s: ... or after this long without its HEARTBEAT [s] (``SessionSettings``).
            source_system: our system id; default the vehicle's (an onboard computer shares its system id).
            source_component: our component id (MAV_COMP_ID_ONBOARD_COMPUTER 191 by default).
            command_timeout_s: wait per COMMAND_LONG attempt [s] (MAVSDK: 0.5).
            command_retries: resends after the first attempt (MAVSDK: 3, i.e. 4 sends in all).
            logger: called with one line per notable event (link lost/regained, STATUSTEXT, rejections, ...);
                never called with the link's lock held, so it may call back into the link.
            clock: monotonic time source [s] for ages and timeouts.
            target_component: vehicle autopilot component (1).
            heartbeat_period_s: our HEARTBEAT period [s] (1 Hz).
            mode_confirm_timeout_s: after an accepted mode change, how long to wait for a HEARTBEAT showing it [s].
            offboard_min_stream_s, offboard_min_setpoints, offboard_max_gap_s: the setpoint stream must have run
                this long [s], with this many setpoints and no gap longer than this [s], before OFFBOARD is asked.
            mocap_message: ``"ODOMETRY"`` or ``"VISION_POSITION_ESTIMATE"`` for :meth:`send_mocap`.
            transport: an already-open transport (tests, in-process use); ``endpoint`` then only names it.
            stream_rates_hz: telemetry rates to ask the vehicle for, ``{MAVLink message name: rate [Hz]}``, 0 = off,
                sent as MAV_CMD_SET_MESSAGE_INTERVAL after the first HEARTBEAT and again whenever the vehicle comes
                back after a loss or reboots. The default (:data:`DEFAULT_STREAM_RATES_HZ`) keeps what the link reads
                (ATTITUDE_QUATERNION and LOCAL_POSITION_NED at 10 Hz for :attr:`telemetry`, EXTENDED_SYS_STATE at
                5 Hz for :attr:`status`) and switches off PX4's high-rate streams nobody reads (ATTITUDE 100 Hz,
                GLOBAL_POSITION_INT 50 Hz, ...): from the mock, 27 instead of 252 messages/s to parse per vehicle.
                ``None`` (or ``{}``) leaves the vehicle's rates alone (e.g. when another program shares the link).
            signing_key: MAVLink 2 signing (docs/px4.md section 12): the 32-byte secret shared with the vehicle.
                Everything sent is signed; unsigned, badly signed and replayed frames are dropped (counted in
                ``signing_rejected``, logged at most every ``SIGNING_LOG_PERIOD_S`` per cause). PX4's
                accept-unsigned list (HEARTBEAT, RADIO_STATUS) passes the check, but a vehicle with the key signs
                everything, so an unsigned frame claiming to be the vehicle is ignored too (it would otherwise let
                anyone fake the vehicle's heartbeat and mode). None: no signing.
            signing_link_id: our link id in the signatures (0..255).
            driven: no reader and ticker threads: the caller runs the link with :meth:`service` (reads what has
                arrived, then the session's deadlines at ``clock()``). Lockstep simulated time drives the link
                from the control tick, so what a tick sees of the vehicle does not depend on thread timing.

        Raises:
            LinkError: unparsable endpoint.
            InputError: an id, timeout, count or stream rate out of range.
        """
        self.endpoint = endpoint
        self._ep = parse_endpoint(endpoint) if transport is None else Endpoint("custom", "", 0, endpoint)
        self._datagrams = self._ep.scheme in ("udpin", "udpout")  # each read is one whole datagram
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
        settings = SessionSettings(
            heartbeat_timeout_s=heartbeat_timeout_s,
            heartbeat_gap_max_s=heartbeat_gap_max_s,
            heartbeat_period_s=heartbeat_period_s,
            command_timeout_s=command_timeout_s,
            command_retries=command_retries,
            mode_confirm_timeout_s=mode_confirm_timeout_s,
            offboard_min_stream_s=offboard_min_stream_s,
            offboard_min_setpoints=offboard_min_setpoints,
            offboard_max_gap_s=offboard_max_gap_s,
        )
        if mocap_message not in MOCAP_MESSAGES:
            raise InputError(f"mocap_message: must be one of {MOCAP_MESSAGES}, got {mocap_message!r}")
        plan = stream_plan(stream_rates_hz)

        self.target_system = target_system
        self.target_component = target_component
        self.source_system = src_sys
        self.source_component = source_component
        self._curve = thrust_curve
        self._hb_timeout = float(heartbeat_timeout_s)
        self._mocap_message = mocap_message
        self._log_fn = logger
        self._clock = clock
        self.driven = bool(driven)
        self._session = LinkSession(replace(settings, streams=plan), target_system, src_sys, source_component, endpoint)

        self._signer = Signer(signing_key, signing_link_id) if signing_key is not None else None
        self._codec = MavlinkCodec(src_sys, source_component, self._signer)
        self._sign_throttle = Throttle(SIGNING_LOG_PERIOD_S, clock)
        self._transport: Transport | None = transport
        self._lock = threading.Lock()  # session, vehicle state, pending commands, counters
        self._tx_lock = threading.Lock()  # codec sequence + transport writes (taken after _lock, never before)
        self._stop = threading.Event()
        self._wake = threading.Event()  # wakes the ticker before its planned time
        self._ticker_due = -math.inf  # when the ticker plans to run next (guarded by _lock)
        self._threads: list[threading.Thread] = []
        self._started = False
        self._closed = False
        self._t0 = clock()

        # vehicle state beyond the session's
        self._health = LinkHealth()  # packet loss, round trip, setpoint rate (guarded by _lock)
        self._landed_state = 0
        self._tel = Telemetry(-math.inf, None, -math.inf, None, None, None)
        self._heard: set[tuple[int, int]] = set()
        self._pending: dict[int, PendingCommand] = {}
        self._logged_causes: set[str] = set()

        # counters (diagnostics)
        self.setpoints_sent = 0
        self.clipped_count = 0
        self.heartbeats_sent = 0
        self.messages_received = 0
        self.bytes_received = 0
        self.malformed_count = 0
        self.unknown_count = 0
        self.handler_errors = 0
        self.tx_dropped = 0
        self.tx_errors = 0
        self.commands_sent = 0
        self.mocap_sent = 0
        self.signing_rejected = 0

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
        if self._signer is not None:
            self._log(f"link {self.endpoint!r}: MAVLink 2 signing on (link id {self._signer.link_id}): everything sent "
                      "is signed, unsigned/badly signed/replayed frames are dropped")
        for target, name in () if self.driven else ((self._read_loop, "reader"), (self._tick_loop, "ticker")):
            th = threading.Thread(target=target, name=f"mavlink-{name}-{self.target_system}", daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        """Stop the threads, close the endpoint and fail commands still in flight; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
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
            update = self._session.close("link closed")
        self._apply(update)
        with self._lock:
            left = list(self._pending.values())
            self._pending.clear()
        for pending in left:  # submitted while closing
            pending._resolve(CommandResult(CommandOutcome.FAILED, pending.command, "link closed"))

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
            rejected = self.signing_rejected
        others = f"; heard (sysid, compid) {heard}" if heard else ""
        if rejected:
            others += (f"; {rejected} frames dropped by MAVLink signing: does the vehicle sign, with the same key? "
                       "(docs/px4.md section 12)")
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
            hb, t_hb, landed = self._session.heartbeat, self._session.heartbeat_time, self._landed_state
            alive = self._session.alive(now)
        age = math.inf if t_hb is None else max(0.0, now - t_hb)
        if hb is None:
            return LinkStatus(False, age, False, "", 0, 0, 0, landed, False)
        return LinkStatus(
            alive=alive,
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
            return tuple(self._session.statustexts)

    def offboard_ready(self) -> tuple[bool, str]:
        """Whether the setpoint stream has run long enough for PX4 to accept OFFBOARD, and why not."""
        now = self._clock()
        with self._lock:
            return self._session.offboard_ready(now)

    @property
    def heartbeats_received(self) -> int:
        """Vehicle autopilot HEARTBEATs received."""
        return self._session.heartbeats_received

    @property
    def link_losses(self) -> int:
        """Times the vehicle was lost (``LinkSession.alive`` turned false)."""
        return self._session.link_losses

    @property
    def stream_requests(self) -> int:
        """Times the stream-rate plan was sent (first contact, each return after a loss, each reboot)."""
        return self._session.stream_requests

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
            "stream_requests",
            "signing_rejected",
        )
        with self._lock:
            return {n: int(getattr(self, n)) for n in names}

    def health(self) -> LinkStats:
        """Packet loss (sequence gaps of the vehicle's frames), TIMESYNC round trip (one request per heartbeat) and
        setpoint rate over the last few seconds (``supervision/link_health.py``), on the link's clock."""
        now = self._clock()
        with self._lock:
            return self._health.stats(now)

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
                self._session.on_setpoint(now)
                self._health.on_setpoint(now)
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

        OFFBOARD is only asked for once the setpoint stream has run (docs/px4.md section 4); otherwise the
        returned command has already FAILED with the reason.

        Raises:
            InputError: unknown mode name.
        """
        mode = lookup_mode(name)
        label = f"set_mode({mode.name})"
        pending = PendingCommand(label)
        now = self._clock()
        if not self._started or self._closed:
            ready, why = self.offboard_ready() if mode.main == px4.MAIN_OFFBOARD else (True, "")
            if not ready:
                pending._resolve(CommandResult(CommandOutcome.FAILED, label, why))
                self._log(f"{label}: not sent: {why}")
                return pending
            return self._refuse_closed(pending)
        with self._lock:
            ticket, update = self._session.set_mode(mode, now)
            self._pending[ticket] = pending
            self._wake_if_sooner()
        self._apply(update)
        return pending

    # ---------------------------------------------------------------------------------------------------- internals

    def _log(self, line: str) -> None:
        if self._log_fn is not None:
            try:
                self._log_fn(line)
            except Exception:  # noqa: BLE001 - a broken logger must not kill the link threads
                self.handler_errors += 1

    def _once(self, cause: str, line: str) -> Update:
        """A log line for the first occurrence of ``cause`` only (a bad input may repeat hundreds of times)."""
        if cause in self._logged_causes:
            return NOTHING
        self._logged_causes.add(cause)
        return Update(log=(line + " (logged once per cause)",))

    def _require_open(self) -> None:
        if not self._started or self._closed:
            state = "closed" if self._closed else "not started"
            raise LinkError(f"link {self.endpoint!r}: {state}")

    def _refuse_closed(self, pending: PendingCommand) -> PendingCommand:
        state = "closed" if self._closed else "not started"
        pending._resolve(CommandResult(CommandOutcome.FAILED, pending.command, f"link {self.endpoint!r} {state}"))
        return pending

    def _send(self, data: bytes) -> bool:
        """Write one frame (never with ``_lock`` held by this thread; lock order is _lock, then _tx_lock)."""
        transport = self._transport
        if transport is None or self._closed:
            return False
        with self._tx_lock:
            try:
                ok = transport.send(data)
                error = None
            except (OSError, LinkError) as exc:
                ok, error = False, exc
                self.tx_errors += 1
        if error is not None:  # logged outside the lock: the logger may call back into the link
            self._apply(self._once(f"tx:{type(error).__name__}", f"link {self.endpoint!r}: send failed: {error}"))
        elif not ok:
            self.tx_dropped += 1
        return ok

    def _submit(self, name: str, command: int, params: tuple[float, ...]) -> PendingCommand:
        pending = PendingCommand(name)
        if not self._started or self._closed:
            return self._refuse_closed(pending)
        now = self._clock()
        with self._lock:
            ticket, update = self._session.submit(name, command, params, now)
            self._pending[ticket] = pending  # before any ACK can resolve it
            self._wake_if_sooner()
        self._apply(update)
        return pending

    def _wake_if_sooner(self) -> None:
        """Wake the ticker if the session now has something due before the ticker planned to run (_lock held)."""
        if self._session.next_due() < self._ticker_due:
            self._wake.set()

    def _apply(self, update: Update) -> None:
        """Carry out a session update: send its frames, resolve its commands, log its lines (without _lock)."""
        if update is NOTHING:
            return
        for out in update.send:
            if isinstance(out, HeartbeatOut):
                with self._tx_lock:
                    data = self._codec.heartbeat()
                sent = self._send(data)
                with self._lock:
                    if sent:
                        self.heartbeats_sent += 1
                        ts1 = self._health.round_trip.request(self._clock())  # one round-trip sample a heartbeat
                    else:  # udpin without a peer yet: retried when PX4 first speaks (session)
                        self._session.heartbeat_not_sent(self._clock())
                if sent:
                    with self._tx_lock:
                        data = self._codec.timesync_request(ts1)
                    self._send(data)
            else:
                with self._tx_lock:
                    data = self._codec.command_long(
                        self.target_system, self.target_component, out.command, out.confirmation, out.params
                    )
                with self._lock:
                    self.commands_sent += 1
                self._send(data)
        if update.done:
            with self._lock:
                resolved = [(self._pending.pop(ticket, None), result) for ticket, result in update.done]
            for pending, result in resolved:
                if pending is not None:
                    pending._resolve(result)
        for line in update.log:
            self._log(line)

    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()  # before servicing: a wake from now on means "look again"
            try:
                with self._lock:
                    update = self._session.service(self._clock())
                self._apply(update)
                with self._lock:
                    self._ticker_due = due = self._session.next_due()
            except Exception as exc:  # noqa: BLE001 - keep heartbeating whatever happens
                self.handler_errors += 1
                self._apply(self._once(f"tick:{type(exc).__name__}", f"link {self.endpoint!r}: ticker error: {exc!r}"))
                due = self._clock() + TICK_ERROR_BACKOFF_S
            self._wake.wait(min(max(due - self._clock(), 0.0), MAX_IDLE_S))

    def service(self) -> None:
        """A driven link's step: feed every datagram already received (non-blocking), then run the session's
        deadlines (heartbeat, command retries and timeouts, mode confirmation) at ``clock()``. Never raises on
        peer input or a broken socket (logged once, counted in ``handler_errors``)."""
        transport = self._transport
        if transport is None or self._closed:
            return
        for _ in range(MAX_DRAIN):  # bounded: a flood cannot keep the caller here
            try:
                data = transport.recv(0.0)
            except Exception as exc:  # noqa: BLE001 - as the reader thread: log once, carry on
                self.handler_errors += 1
                self._apply(self._once(f"rx:{type(exc).__name__}", f"link {self.endpoint!r}: receive failed: {exc!r}"))
                break
            if not data:
                break
            self.feed(data)
        with self._lock:
            update = self._session.service(self._clock())
        self._apply(update)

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
                self._apply(self._once(f"rx:{type(exc).__name__}", f"link {self.endpoint!r}: receive failed: {exc!r}"))
                self._stop.wait(READ_POLL_S)
                continue
            if data:
                self.feed(data)

    def feed(self, data: bytes) -> bool:
        """Parse received bytes and update the state (called by the reader thread; public for in-process use).

        Returns True if the bytes held a well-formed frame of the target system: the transport then answers
        their sender (a udpin link's peer), before anything is sent in reply.
        """
        msgs = self._codec.parse(data, datagram=self._datagrams)
        now = self._clock()
        updates: list[Update] = []
        if self._signer is not None:
            msgs, rejected = self._check_signatures(msgs, now)
            updates.extend(rejected)
        from_vehicle = any(
            not m.get_type().startswith(("BAD_DATA", "UNKNOWN_")) and m.get_srcSystem() == self.target_system
            for m in msgs)
        if from_vehicle and self._transport is not None:
            latch(self._transport)  # only the vehicle's own frames choose whom we answer
        with self._lock:
            self.bytes_received += len(data)
            for msg in msgs:
                try:
                    update = self._handle(msg, now)
                except Exception as exc:  # noqa: BLE001 - a bad message must never kill the reader
                    self.handler_errors += 1
                    update = self._once(
                        f"handler:{msg.get_type()}:{type(exc).__name__}",
                        f"link {self.endpoint!r}: error handling {msg.get_type()}: {exc!r}",
                    )
                if update is not NOTHING:
                    updates.append(update)
            self._wake_if_sooner()  # an ACK or a HEARTBEAT may have moved a deadline closer
        for update in updates:
            self._apply(update)
        return from_vehicle

    def _check_signatures(self, msgs: list[MavMessage], now: float) -> tuple[list[MavMessage], list[Update]]:
        """The messages that pass the signing check (docs/px4.md section 12), and the throttled log lines of the rest.

        Malformed and unknown frames are kept (counted as such by :meth:`_handle`, never used).
        """
        signer = self._signer
        assert signer is not None
        kept: list[MavMessage] = []
        logs: list[Update] = []
        for m in msgs:
            kind = m.get_type()
            if kind.startswith(("BAD_DATA", "UNKNOWN_")):
                kept.append(m)
                continue
            verdict = signer.check(m)
            if verdict is Verdict.SIGNED or (verdict is Verdict.UNSIGNED_ALLOWED
                                             and m.get_srcSystem() != self.target_system):
                kept.append(m)
                continue
            cause = verdict.value if verdict is not Verdict.UNSIGNED_ALLOWED else "unsigned, claims to be the vehicle"
            with self._lock:
                self.signing_rejected += 1
                total = self.signing_rejected
            if self._sign_throttle(cause):
                logs.append(Update(log=(
                    f"link {self.endpoint!r}: MAVLink signing: dropped {kind} from {m.get_srcSystem()}/"
                    f"{m.get_srcComponent()} ({cause}); {total} dropped so far (logged at most every "
                    f"{SIGNING_LOG_PERIOD_S:g} s per cause)",)))
        return kept, logs

    def _handle(self, msg: MavMessage, now: float) -> Update:
        """Dispatch one parsed message (lock held); returns what the session wants done."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.malformed_count += 1
            reason = str(getattr(msg, "reason", "bad data"))
            return self._once(f"bad:{reason_key(reason)}", f"link {self.endpoint!r}: malformed bytes: {reason}")
        if mtype.startswith("UNKNOWN_"):
            self.unknown_count += 1  # e.g. CURRENT_MODE, absent from pymavlink's common dialect (section 10)
            return NOTHING
        self.messages_received += 1
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        self._heard.add((src, comp))
        if src != self.target_system:
            return NOTHING
        session = self._session
        session.on_traffic(now)  # any frame of the vehicle shows the link alive (a lost HEARTBEAT is no loss)
        if mtype == "STATUSTEXT":
            return session.on_statustext(int(msg.severity), statustext_text(msg), int(getattr(msg, "id", 0) or 0), now)
        if comp != self.target_component:
            return NOTHING
        self._health.on_frame(msg.get_seq(), now)
        if mtype == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=np.float64)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                R = quat_wxyz_to_rotmat(q)
                omega = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=np.float64)
                t = self._tel
                self._tel = Telemetry(now, R, t.t_position, t.p, t.v, omega)
            return session.on_boot_time(int(msg.time_boot_ms), now)
        if mtype == "LOCAL_POSITION_NED":
            p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
            v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
            t = self._tel
            self._tel = Telemetry(t.t_attitude, t.R, now, p, v, t.omega)
        elif mtype == "HEARTBEAT":
            return session.on_heartbeat(decode_heartbeat(int(msg.base_mode), int(msg.custom_mode),
                                                         int(msg.system_status)), now)  # fmt: skip
        elif mtype == "COMMAND_ACK":
            return session.on_ack(int(msg.command), int(msg.result), int(msg.target_system),
                                  int(msg.target_component), now)  # fmt: skip
        elif mtype == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)
        elif mtype == "TIMESYNC":
            self._health.round_trip.answer(int(msg.tc1), int(msg.ts1), now)
        return NOTHING
