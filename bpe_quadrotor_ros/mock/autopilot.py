"""The mock vehicle's autopilot: a PX4-like MAVLink state machine (pure: no I/O, no clock).

:class:`MockAutopilot` imitates PX4 SITL instance ``k-1`` on its offboard/API link (docs/px4.md section 11,
details in sections 1-8): HEARTBEAT contents and boot mode, arming rules and the pre-flight disarm timeout,
offboard entry only with a live setpoint stream, COMMAND_ACKs with the results PX4 gives, takeoff / hold / land /
RTL, the offboard-loss failsafe, telemetry at PX4's onboard-link default rates, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, AUTOPILOT_VERSION and the parameter protocol over :mod:`bpe_quadrotor_ros.mock.px4_params`.
:meth:`MockAutopilot.handle` and :meth:`MockAutopilot.tick` take the time as an argument and return the messages
to send, :meth:`MockAutopilot.pack` frames them; :meth:`MockAutopilot.setpoint` says what the physics
(:class:`~bpe_quadrotor_ros.mock.model.MockModel`) flies now. The UDP transport is
:mod:`bpe_quadrotor_ros.mock.udp`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.geometry import euler_zyx, quat_wxyz_to_rotmat, rotmat_to_quat_wxyz
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import HOT, MAVLinkMessage, Outgoing, Sendable, frame_v2
from bpe_quadrotor_ros.mavlink.px4 import MODES, Px4Mode
from bpe_quadrotor_ros.mavlink.signing import Signer
from bpe_quadrotor_ros.mock.model import (
    MAX_RATE,
    AttitudeSetpoint,
    IdleSetpoint,
    MockModel,
    PositionSetpoint,
    RateSetpoint,
    Setpoint,
)
from bpe_quadrotor_ros.mock.px4_params import (
    PARAM_TABLE,
    Px4Params,
    float_as_int32,
    int32_as_float,
)

EARTH_RADIUS = 6378137.0  # [m] WGS-84 equatorial radius (flat-earth map around the geodetic origin)
INT32_MAX = 2147483647
TAKEOFF_ACCEPT = 0.15  # [m] altitude error at which TAKEOFF counts as done (PX4: NAV_ACC_RAD-like acceptance)
RTL_ACCEPT = 0.2  # [m] acceptance of the RTL climb / return legs
REJECT_LOG_PERIOD_S = 10.0  # [s] at most one log line per rejection cause in this period (signing)
QUAT_MIN_NORM = 1e-6  # a quaternion shorter than this normalises to NaN in PX4's float32 arithmetic

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR): gyro, accel, mag, baro, GPS, motor outputs, AHRS, pre-arm.
_SENSORS = 1 | 2 | 4 | 8 | 32 | 0x8000 | 0x200000
_PREARM = mavlink2.MAV_SYS_STATUS_PREARM_CHECK

# AUTOPILOT_VERSION capabilities: MAVLINK2, COMMAND_INT, PARAM_FLOAT, SET_ATTITUDE_TARGET,
# SET_POSITION_TARGET_LOCAL_NED, FLIGHT_TERMINATION.
_CAPABILITIES = 8192 | 8 | 2 | 128 | 256 | 2048
_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "v1.15.0 release", the PX4 generation the spec describes

# Default stream rates of PX4's onboard (API) link [Hz] (docs/px4.md section 7).
DEFAULT_RATES: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
}
# Messages sent only on request (REQUEST_MESSAGE) or as a stream created by SET_MESSAGE_INTERVAL.
# Pre-compiled layouts of the streamed messages (builders return codec.Outgoing, framed without pymavlink objects).
_HEARTBEAT, _SYS_STATUS, _ATTITUDE, _ATTITUDE_QUATERNION = (
    HOT["HEARTBEAT"], HOT["SYS_STATUS"], HOT["ATTITUDE"], HOT["ATTITUDE_QUATERNION"])
_LOCAL_POSITION_NED, _GLOBAL_POSITION_INT, _EXTENDED_SYS_STATE, _ALTITUDE = (
    HOT["LOCAL_POSITION_NED"], HOT["GLOBAL_POSITION_INT"], HOT["EXTENDED_SYS_STATE"], HOT["ALTITUDE"])
_NO_OFFSET_Q = (0.0, 0.0, 0.0, 0.0)  # ATTITUDE_QUATERNION.repr_offset_q (extension): none
_REQUEST_ONLY = (mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)

# Mocap / vision inputs real PX4 fuses (section 9); the mock knows its true state and ignores them.
_VISION_INPUTS = frozenset({"ODOMETRY", "VISION_POSITION_ESTIMATE", "ATT_POS_MOCAP", "VISION_SPEED_ESTIMATE"})
# Messages PX4 receives without answering on this link; ignored silently.
_SILENT = frozenset({"HEARTBEAT", "SYSTEM_TIME", "PING", "RADIO_STATUS", "MANUAL_CONTROL", "STATUSTEXT",
                     "COMMAND_ACK"})


class LogOnce:
    """Report each cause once (a bad input repeats at 20 Hz; one line per cause is enough), count the rest.

    Args:
        sink: where first occurrences go (e.g. a ROS logger's ``warning``); None keeps them in ``messages``.
    """

    def __init__(self, sink: Callable[[str], Any] | None = None) -> None:
        self.sink = sink
        self.counts: dict[str, int] = {}
        self.messages: list[str] = []

    def sink_throttled(self, cause: str, detail: str = "") -> None:
        """Log one line now, whatever came before (the caller throttles); counted under ``cause``."""
        self.counts[cause] = self.counts.get(cause, 0) + 1
        text = f"{cause}: {detail}" if detail else cause
        if len(self.messages) < 1000:
            self.messages.append(text)
        if self.sink is not None:
            self.sink(text)

    def __call__(self, cause: str, detail: str = "") -> bool:
        """Log ``cause`` (plus ``detail`` the first time); return True if this was the first occurrence."""
        n = self.counts.get(cause, 0)
        self.counts[cause] = n + 1
        if n:
            return False
        text = f"{cause}: {detail}" if detail else cause
        self.messages.append(text)
        if self.sink is not None:
            self.sink(text)
        return True


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _auto_mode(sub: int) -> Px4Mode:
    for m in MODES.values():
        if m.main == px4.MAIN_AUTO and m.sub == sub:
            return m
    return Px4Mode(px4.mode_name(px4.MAIN_AUTO, sub), px4.MAIN_AUTO, sub)


def as_uint8(x: float) -> int:
    """Commander's ``(uint8_t)param`` cast of a float command parameter, as it comes out on PX4's targets.

    C leaves NaN and out-of-range float-to-int conversions undefined; on x86-64 SITL (cvttss2si, then truncation) and
    on ARM (saturating, NaN -> 0) NaN gives 0, and so does any value beyond int32; in range the value is truncated
    toward zero and keeps its low byte (256 -> 0, -1 -> 255).
    """
    if not _finite(x) or abs(x) >= 2.0**31:
        return 0
    return int(x) & 0xFF


def decode_set_mode(base_mode: float, main: float, sub: float) -> tuple[Px4Mode | None, bool]:
    """Commander's reading of DO_SET_MODE / SET_MODE (docs/px4.md section 4).

    The three parameters are cast to uint8 (:func:`as_uint8`: NaN -> 0). Without CUSTOM_MODE_ENABLED the base mode
    alone chooses: AUTO -> MISSION; MANUAL_INPUT with GUIDED -> POSCTL, with STABILIZE -> STABILIZED, else MANUAL;
    no flag PX4 knows -> no change (so a NaN base mode changes nothing; Commander.cpp, VEHICLE_CMD_DO_SET_MODE).

    Returns:
        ``(mode, supported)``: ``mode`` None means "no change" (unknown main mode or base mode: PX4 ACKs ACCEPTED);
        ``supported`` False means an unsupported AUTO sub-mode (PX4 ACKs TEMPORARILY_REJECTED).
    """
    b = as_uint8(base_mode)
    if not b & px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if b & px4.MAV_MODE_FLAG_AUTO_ENABLED:
            return MODES["MISSION"], True
        if not b & px4.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            return None, True
        if b & px4.MAV_MODE_FLAG_GUIDED_ENABLED:
            return MODES["POSCTL"], True
        if b & px4.MAV_MODE_FLAG_STABILIZE_ENABLED:
            return MODES["STABILIZED"], True
        return MODES["MANUAL"], True
    m = as_uint8(main)
    s = as_uint8(sub)
    simple = {px4.MAIN_MANUAL: "MANUAL", px4.MAIN_ALTCTL: "ALTCTL", px4.MAIN_POSCTL: "POSCTL",
              px4.MAIN_ACRO: "ACRO", px4.MAIN_OFFBOARD: "OFFBOARD", px4.MAIN_STABILIZED: "STABILIZED"}
    if m in simple:
        return MODES[simple[m]], True
    if m == px4.MAIN_AUTO:
        if s == 0:
            return MODES["MISSION"], True
        if s in (2, 3, 4, 5, 6, 8, 9) or 11 <= s <= 18:
            return _auto_mode(s), True
        return None, False
    return None, True


class MockAutopilot:
    """PX4-like autopilot of one mock vehicle (pure: the caller passes the time).

    Args:
        system_id: MAVLink system id (vehicle id k -> k; docs/px4.md section 1).
        params: PX4 parameters.
        model: the physics this autopilot flies (read for telemetry and the land detector).
        boot_time: time [s] of boot, on the caller's clock (time_boot_ms counts from here).
        log: log-once sink for bad input and events (a :class:`LogOnce`); one is made if None.
        signer: MAVLink 2 signing of everything :meth:`pack` frames (docs/px4.md section 12); None: unsigned.
            Incoming frames are checked by the transport (:class:`UdpAutopilotEndpoint`) with the same signer.
    """

    def __init__(
        self,
        system_id: int,
        params: Px4Params,
        model: MockModel,
        boot_time: float = 0.0,
        log: LogOnce | None = None,
        signer: Signer | None = None,
    ) -> None:
        if not 1 <= int(system_id) <= 254:
            raise ConfigError(f"system_id: must be in 1..254, got {system_id!r}")
        self.system_id = int(system_id)
        self.params = params
        self.model = model
        # Fault injection (tests): modes this vehicle refuses as if it could not run them (never PX4's own rule).
        self.refused_modes: frozenset[str] = frozenset()
        self.boot_time = float(boot_time)
        self.log = log if log is not None else LogOnce()
        self.signer = signer
        self.mav = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=px4.MAV_COMP_ID_AUTOPILOT1)
        self.events: list[str] = []  # state-machine events since the caller last cleared it (for info logs)
        # Arming and modes (boot: disarmed, Hold; docs/px4.md section 2 "Boot mode").
        self.armed = False
        self.intention: Px4Mode = MODES["HOLD"]
        self.nav: Px4Mode = MODES["HOLD"]
        self.failsafe = False
        self._arm_time = -math.inf
        self._taken_off = False
        self._landed_since: float | None = boot_time
        # Home: set at boot (PX4 sets it once the estimate is valid) and reset at arming.
        self.home: FloatArray = model.p.copy()
        # Offboard signal ("proof of life") and the last setpoint.
        self._last_ocm = -math.inf
        self._ocm_rates_only = True
        self._offboard_sp: Setpoint | None = None
        self._att_target: tuple[int, list[float], list[float], float] | None = None
        # Targets of the auto modes.
        self._hold_p: FloatArray = model.p.copy()
        self._hold_yaw = self._yaw()
        self._hold_ground = True
        self._takeoff_z: float | None = None  # None: home - MIS_TAKEOFF_ALT
        self._takeoff_xy: FloatArray = model.p[:2].copy()
        self._rtl_phase = "climb"
        self._rtl_z = 0.0
        self._entry_p: FloatArray = model.p.copy()
        # Streams: interval [s] per message id (None: off) and next due time.
        self._interval: dict[int, float | None] = {mid: 1.0 / hz for mid, hz in DEFAULT_RATES.items()}
        self._due: dict[int, float] = {mid: self.boot_time for mid in DEFAULT_RATES}
        self._builders: dict[int, Callable[[float], Sendable | None]] = {
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink2.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink2.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink2.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery,
            mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    # --- public API -------------------------------------------------------------------------------------
    def offboard_ok(self, now: float) -> bool:
        """True while the offboard signal is fresh: ``now - last setpoint < COM_OF_LOSS_T`` (section 4)."""
        return now - self._last_ocm < self.params.COM_OF_LOSS_T

    def landed(self) -> bool:
        """The mock's land detector: resting on the floor."""
        return self.model.on_ground()

    def handle(self, msg: MAVLinkMessage, now: float) -> list[Sendable]:
        """React to one received message at time ``now`` [s]; returns the replies (ACKs, requested messages).

        Never raises: a message it cannot use is ignored (as PX4 would) and logged once per cause.
        """
        try:
            return self._handle(msg, now)
        except Exception as exc:  # noqa: BLE001 - a malformed field must never kill the vehicle
            self.log(f"error handling {msg.get_type()}", repr(exc))
            return []

    def tick(self, now: float) -> list[Sendable]:
        """Run the state machine (failsafe, takeoff/land/RTL progress, auto-disarm) and return due telemetry."""
        self._update(now)
        out: list[Sendable] = []
        for mid, interval in self._interval.items():
            if interval is None or now < self._due[mid]:
                continue
            due = self._due[mid] + interval
            self._due[mid] = due if due > now else now + interval  # no burst after a stall
            try:
                msg = self._builders[mid](now)
            except Exception as exc:  # noqa: BLE001 - one bad field must not stop the vehicle (nor the fleet)
                self.log(f"cannot build message {mid}; not sent", repr(exc))
                continue
            if msg is not None:
                out.append(msg)
        return out

    def setpoint(self, now: float) -> Setpoint:
        """What the physics flies now, from the arming state and the active nav state."""
        if not self.armed:
            return IdleSetpoint()
        name = self.nav.name
        p = self.model.p
        if name == "OFFBOARD":
            if self._offboard_sp is not None:
                return self._offboard_sp
            return PositionSetpoint(self._entry_p.copy(), self._hold_yaw)  # until the first setpoint arrives
        if name == "TAKEOFF":
            z = self._takeoff_target_z()
            return PositionSetpoint(np.array([self._takeoff_xy[0], self._takeoff_xy[1], z]), self._hold_yaw)
        if name == "LAND":
            if self.landed():
                return IdleSetpoint()
            return PositionSetpoint(np.array([self._hold_p[0], self._hold_p[1], p[2]]), self._hold_yaw,
                                    vz=self.params.MPC_LAND_SPEED)
        if name == "RTL":
            if self._rtl_phase == "climb":
                return PositionSetpoint(np.array([self._entry_p[0], self._entry_p[1], self._rtl_z]), self._hold_yaw)
            if self._rtl_phase == "return":
                return PositionSetpoint(np.array([self.home[0], self.home[1], self._rtl_z]), self._hold_yaw)
            if self.landed():
                return IdleSetpoint()
            return PositionSetpoint(np.array([self.home[0], self.home[1], p[2]]), self._hold_yaw,
                                    vz=self.params.MPC_LAND_SPEED)
        # HOLD and anything else: hold the entry position; on the ground, ground idle.
        if self._hold_ground:
            return IdleSetpoint()
        return PositionSetpoint(self._hold_p.copy(), self._hold_yaw)

    def pack(self, msgs: list[Sendable]) -> list[bytes]:
        """MAVLink 2 frames of ``msgs`` from this system (sysid, compid 1), with the sequence counter; signed when the
        autopilot has a signer.

        Never raises: a message whose fields do not fit the wire (a value a peer asked for, say) is dropped, its
        cause logged once, and takes no sequence number (the receiver sees nothing missing).
        """
        out = []
        mav = self.mav
        signer = self.signer
        for m in msgs:
            try:
                out.append(frame_v2(m, mav.seq, self.system_id, px4.MAV_COMP_ID_AUTOPILOT1, signer))
            except Exception as exc:  # noqa: BLE001 - e.g. struct.error; nothing a peer sends may end the process
                self.log(f"cannot pack {m.get_type()}; not sent", repr(exc))
                continue
            mav.seq = (mav.seq + 1) % 256
        return out

    # --- state machine ----------------------------------------------------------------------------------
    def _yaw(self) -> float:
        R = self.model.R
        return math.atan2(R[1, 0], R[0, 0])

    def _time_boot_ms(self, now: float) -> int:
        return max(0, int((now - self.boot_time) * 1000.0)) & 0xFFFFFFFF

    def _event(self, text: str) -> None:
        self.events.append(text)

    def _takeoff_target_z(self) -> float:
        if self._takeoff_z is not None:
            return self._takeoff_z
        return float(self.home[2] - self.params.MIS_TAKEOFF_ALT)

    def _enter(self, mode: Px4Mode, now: float) -> None:
        """Make ``mode`` the active nav state, setting up its targets."""
        if mode == self.nav:
            return
        p = self.model.p
        self.nav = mode
        self._entry_p = p.copy()
        self._hold_yaw = self._yaw()
        if mode.name == "HOLD" or mode.name not in ("OFFBOARD", "TAKEOFF", "LAND", "RTL"):
            self._hold_p = p.copy()
            self._hold_ground = self.landed()
        elif mode.name == "LAND":
            self._hold_p = p.copy()
        elif mode.name == "RTL":
            self._rtl_phase = "climb"
            self._rtl_z = min(float(p[2]), float(self.home[2] - self.params.RTL_RETURN_ALT))
        elif mode.name == "TAKEOFF":
            self._takeoff_xy = p[:2].copy()
        if mode.name != "OFFBOARD":
            self._offboard_sp = None
            self._att_target = None
        self._event(f"mode {mode.name}")

    def _set_intention(self, mode: Px4Mode, now: float) -> None:
        self.intention = mode
        self.failsafe = False
        self._enter(mode, now)

    def _can_run(self, mode: Px4Mode, now: float) -> bool:
        """PX4's canRun for an armed vehicle: auto modes need a position estimate (always there); OFFBOARD a fresh
        signal; manual modes RC (headless: none); MISSION a mission (none). A mode in ``refused_modes`` cannot run."""
        if mode.name in self.refused_modes:
            return False
        if mode.name in ("HOLD", "TAKEOFF", "LAND", "RTL", "PRECLAND"):
            return True
        if mode.name == "OFFBOARD":
            return self.offboard_ok(now)
        return False

    def _can_arm(self, mode: Px4Mode, now: float) -> bool:
        if mode.name in ("HOLD", "TAKEOFF", "LAND"):
            return True
        if mode.name == "OFFBOARD":
            return self.offboard_ok(now)
        return False

    def _arm(self, now: float) -> None:
        self.armed = True
        self._arm_time = now
        self._taken_off = False
        self.home = self.model.p.copy()  # home = position at arming (COM_HOME_EN)
        self._hold_p = self.model.p.copy()
        self._hold_ground = self.landed()
        self._event("armed")

    def _disarm(self, now: float, reason: str) -> None:
        self.armed = False
        self.failsafe = False
        if self.intention.name in ("LAND", "RTL", "TAKEOFF"):
            self.intention = MODES["HOLD"]  # intention after disarm (docs/px4.md section 5)
        self._enter(self.intention, now)
        self._hold_ground = True
        self._event(f"disarmed ({reason})")

    def _offboard_lost(self, now: float) -> None:
        """The offboard-loss failsafe by COM_OBL_RC_ACT (docs/px4.md section 4): a fallback mode, or the motors off
        (6 Terminate, 7 Disarm)."""
        mode = self.params.offboard_loss_mode
        self.failsafe = True
        if mode == "DISARM":
            self._disarm(now, "failsafe: offboard signal lost, COM_OBL_RC_ACT disarm")
            return
        if mode == "TERMINATION":
            self._disarm(now, "failsafe: offboard signal lost, COM_OBL_RC_ACT terminate")
            self.intention = self.nav = MODES["TERMINATION"]
            return
        self._enter(MODES[mode], now)
        self._event(f"failsafe: offboard signal lost, {mode}")

    def _update(self, now: float) -> None:
        landed = self.landed()
        if landed:
            if self._landed_since is None:
                self._landed_since = now
        else:
            self._landed_since = None
        if not self.armed:
            return
        if not landed:
            self._taken_off = True
        # Offboard-loss failsafe (section 4): fallback mode, system_status CRITICAL, cleared when the stream returns.
        if self.intention.name == "OFFBOARD":
            ok = self.offboard_ok(now)
            if not ok and not self.failsafe:
                self._offboard_lost(now)
                if not self.armed:
                    return
            elif ok and self.failsafe:
                self.failsafe = False
                self._enter(MODES["OFFBOARD"], now)
                self._event("failsafe cleared: offboard signal back")
        # Mode progress.
        p = self.model.p
        if self.nav.name == "TAKEOFF" and abs(p[2] - self._takeoff_target_z()) < TAKEOFF_ACCEPT:
            self._set_intention(MODES["HOLD"], now)
            self._hold_p = np.array([self._takeoff_xy[0], self._takeoff_xy[1], self._takeoff_target_z()])
            self._hold_ground = False
        elif self.nav.name == "RTL":
            if self._rtl_phase == "climb" and abs(p[2] - self._rtl_z) < RTL_ACCEPT:
                self._rtl_phase = "return"
            elif (self._rtl_phase == "return" and math.hypot(p[0] - self.home[0], p[1] - self.home[1]) < RTL_ACCEPT
                  and math.hypot(self.model.v[0], self.model.v[1]) < 0.5):
                self._rtl_phase = "descend"
        # Auto-disarm (section 5).
        if self._taken_off and landed and self._landed_since is not None:
            if now - self._landed_since >= self.params.COM_DISARM_LAND:
                self._disarm(now, "landed")
        elif (not self._taken_off and self.params.COM_DISARM_PRFLT > 0.0
              and now - self._arm_time >= self.params.COM_DISARM_PRFLT):
            self._disarm(now, "auto preflight disarming")

    # --- receiving --------------------------------------------------------------------------------------
    def _handle(self, msg: MAVLinkMessage, now: float) -> list[Sendable]:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.log("bad MAVLink data ignored", str(getattr(msg, "reason", "")))
            return []
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys == self.system_id and src_comp == px4.MAV_COMP_ID_AUTOPILOT1:
            self.log("message with this autopilot's own sysid/compid ignored")
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            return self._on_command(msg, now)
        if kind == "SET_ATTITUDE_TARGET":
            self._on_set_attitude_target(msg, now)
            return []
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_set_position_target(msg, now)
            return []
        if kind == "SET_MODE":
            if msg.target_system != self.system_id:
                self.log("SET_MODE for another system ignored", f"target {msg.target_system}")
                return []
            result = self._do_set_mode(float(msg.base_mode), float((msg.custom_mode >> 16) & 0xFF),
                                       float((msg.custom_mode >> 24) & 0xFF), now)
            return [self.mav.command_ack_encode(px4.MAV_CMD_DO_SET_MODE, result, 0, 0, src_sys, src_comp)]
        if kind == "TIMESYNC":
            if msg.tc1 == 0:  # a request: answer with our time (PX4 Timesync)
                return [self.mav.timesync_encode(int((now - self.boot_time) * 1e9), msg.ts1)]
            return []
        if kind in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            return self._on_param(msg)
        if kind in _VISION_INPUTS or kind in _SILENT:
            return []
        if kind.startswith("UNKNOWN"):  # one cause for all of them: 2^24 ids must not make 2^24 log lines
            self.log("messages of unknown ids ignored (no CRC_EXTRA known)", kind)
            return []
        self.log(f"{kind} ignored (not handled by the mock)")
        return []

    def _on_command(self, msg: MAVLinkMessage, now: float) -> list[Sendable]:
        cmd = int(msg.command)
        broadcast_ok = cmd in (px4.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 519)
        if not (msg.target_system == self.system_id or (msg.target_system == 0 and broadcast_ok)) or \
                msg.target_component not in (0, px4.MAV_COMP_ID_AUTOPILOT1):
            # v1.14+: wrong target -> ignored, no ACK (docs/px4.md section 6).
            self.log("command for another system/component ignored",
                     f"command {cmd} target {msg.target_system}/{msg.target_component}")
            return []
        if msg.get_type() == "COMMAND_INT":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        p = [float(v) for v in p]
        replies: list[Sendable] = []
        if msg.get_type() == "COMMAND_LONG" and abs(p[4] - INT32_MAX) < 1.0 and abs(p[5] - INT32_MAX) < 1.0:
            result = px4.MAV_RESULT_DENIED
        else:
            result = self._command(cmd, p, now, replies)
        ack = self.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        return replies + [ack]  # a requested message goes out before the ACK (section 6)

    def _command(self, cmd: int, p: list[float], now: float, replies: list[Sendable]) -> int:
        if cmd == px4.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p[0], p[1], p[2], now)
        if cmd == px4.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1], now)
        if cmd == px4.MAV_CMD_NAV_TAKEOFF:
            if self.armed and not self._can_run(MODES["TAKEOFF"], now):
                return px4.MAV_RESULT_TEMPORARILY_REJECTED
            # param7 is AMSL altitude; NaN -> home + MIS_TAKEOFF_ALT (section 6).
            self._takeoff_z = (self.params.origin_alt_m - p[6]) if _finite(p[6]) else None
            self._set_intention(MODES["TAKEOFF"], now)
            self._takeoff_xy = self.model.p[:2].copy()
            return px4.MAV_RESULT_ACCEPTED
        if cmd == px4.MAV_CMD_NAV_LAND:
            self._set_intention(MODES["LAND"], now)
            return px4.MAV_RESULT_ACCEPTED
        if cmd == px4.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_intention(MODES["RTL"], now)
            return px4.MAV_RESULT_ACCEPTED
        if cmd == 185:  # MAV_CMD_DO_FLIGHTTERMINATION
            if p[0] <= 0.5:
                return px4.MAV_RESULT_ACCEPTED
            if not self.armed:
                return px4.MAV_RESULT_DENIED
            self._disarm(now, "flight termination")
            self.intention = self.nav = MODES["TERMINATION"]
            return px4.MAV_RESULT_ACCEPTED
        if cmd == px4.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(p, now)
        if cmd == px4.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if _finite(p[0]) else -1
            if mid > 0xFFFF:  # no such message: MESSAGE_INTERVAL.message_id is a uint16
                self.log("GET_MESSAGE_INTERVAL of a message id above 65535 denied", f"param1 {p[0]}")
                return px4.MAV_RESULT_DENIED
            iv = self._interval.get(mid)
            # interval_us is an int32: a (valid) interval beyond it is reported as the longest one, a sub-microsecond
            # one as 1 us; 0 would mean "not available" (MESSAGE_INTERVAL).
            us = 0 if mid not in self._builders else (-1 if iv is None else min(max(round(iv * 1e6), 1), INT32_MAX))
            replies.append(self.mav.message_interval_encode(max(mid, 0), us))
            return px4.MAV_RESULT_ACCEPTED
        if cmd in (px4.MAV_CMD_REQUEST_MESSAGE, px4.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 410):
            if cmd == px4.MAV_CMD_REQUEST_MESSAGE:
                mid = int(p[0]) if _finite(p[0]) else -1
            elif cmd == 410:  # MAV_CMD_GET_HOME_POSITION
                mid = mavlink2.MAVLINK_MSG_ID_HOME_POSITION
            else:
                mid = mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            builder = self._builders.get(mid)
            reply = builder(now) if builder is not None else None
            if reply is None:
                return px4.MAV_RESULT_DENIED
            replies.append(reply)
            return px4.MAV_RESULT_ACCEPTED
        self.log(f"command {cmd} unsupported")
        return px4.MAV_RESULT_UNSUPPORTED

    def _do_set_mode(self, base: float, main: float, sub: float, now: float) -> int:
        mode, supported = decode_set_mode(base, main, sub)
        if not supported:
            self.log("unsupported auto mode rejected", f"main {main} sub {sub}")
            return px4.MAV_RESULT_TEMPORARILY_REJECTED
        if mode is None:
            return px4.MAV_RESULT_ACCEPTED  # unknown main mode: nothing changes, ACCEPTED (section 4)
        if self.intention.name == "TERMINATION" and self.armed:
            return px4.MAV_RESULT_TEMPORARILY_REJECTED
        # Disarmed: always allowed (UserModeIntention); armed: only if the mode can run; LAND is forced.
        if self.armed and mode.name != "LAND" and not self._can_run(mode, now):
            return px4.MAV_RESULT_TEMPORARILY_REJECTED
        if mode.name == "TAKEOFF":
            self._takeoff_z = None
        self._set_intention(mode, now)
        return px4.MAV_RESULT_ACCEPTED

    def _arm_disarm(self, p1: float, p2: float, now: float) -> int:
        if not _finite(p1) or round(p1) not in (0, 1):
            self.log("ARM_DISARM with param1 not 0/1", f"param1 {p1}")
            return px4.MAV_RESULT_UNSUPPORTED
        forced = _finite(p2) and round(p2) == px4.FORCE_MAGIC
        if round(p1) == 1:
            if self.armed:
                return px4.MAV_RESULT_ACCEPTED
            # For MAVLink commands PX4 runs the checks even when forced (section 5).
            if not self._can_arm(self.intention, now):
                self._event(f"arming denied in {self.intention.name}")
                return px4.MAV_RESULT_TEMPORARILY_REJECTED
            self._arm(now)
            return px4.MAV_RESULT_ACCEPTED
        if not self.armed:
            return px4.MAV_RESULT_ACCEPTED
        if not self.landed() and not forced:
            self._event("disarming denied: not landed")
            return px4.MAV_RESULT_TEMPORARILY_REJECTED
        self._disarm(now, "external command" + (" (forced)" if forced else ""))
        return px4.MAV_RESULT_ACCEPTED

    def _set_message_interval(self, p: list[float], now: float) -> int:
        for v in (p[2], p[3], p[6]):
            if _finite(v) and v != 0.0:
                return px4.MAV_RESULT_FAILED
        if not _finite(p[0]) or not _finite(p[1]):
            return px4.MAV_RESULT_FAILED
        mid = int(p[0])
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT or mid not in self._builders:
            return px4.MAV_RESULT_FAILED  # HEARTBEAT is a constant-rate stream; unknown stream (section 6)
        us = p[1]
        if us < 0.0:
            self._interval[mid] = None
        elif us == 0.0:
            hz = DEFAULT_RATES.get(mid)
            self._interval[mid] = None if hz is None else 1.0 / hz
        else:
            self._interval[mid] = us * 1e-6
        self._due[mid] = now
        return px4.MAV_RESULT_ACCEPTED

    def _target_ok(self, msg: MAVLinkMessage) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, px4.MAV_COMP_ID_AUTOPILOT1)

    def _thrust(self, thrust: float, mask: int) -> float:
        if mask & px4.ATT_THROTTLE_IGNORE:
            return 0.0  # rate mode with THROTTLE_IGNORE: zero-initialised setpoint (section 3)
        if not _finite(thrust):
            self.log("non-finite thrust setpoint replaced by 0", repr(thrust))
            return 0.0
        if not 0.0 <= thrust <= 1.0:
            self.log("thrust setpoint outside [0, 1] clipped", repr(thrust))
            return min(max(thrust, 0.0), 1.0)
        return float(thrust)

    def _on_set_attitude_target(self, msg: MAVLinkMessage, now: float) -> None:
        if not self._target_ok(msg):
            self.log("SET_ATTITUDE_TARGET for another system ignored", f"target {msg.target_system}")
            return
        m = int(msg.type_mask)
        attitude = not m & px4.ATT_ATTITUDE_IGNORE
        body_rates = not m & px4.ATT_ROLL_RATE_IGNORE and not m & px4.ATT_PITCH_RATE_IGNORE
        if not (attitude or body_rates):
            self.log("SET_ATTITUDE_TARGET with no usable field ignored (no offboard signal)", f"type_mask {m}")
            return
        # Proof of life in any mode and arming state, whatever the values: PX4's receiver publishes the offboard
        # control mode from the type mask alone, and Commander's offboard check reads only its flags and age
        # (docs/px4.md section 3).
        self._last_ocm = now
        self._ocm_rates_only = not attitude
        if self.nav.name != "OFFBOARD":
            return  # setpoints are dropped outside OFFBOARD
        thrust = self._thrust(float(msg.thrust), m)
        if attitude:
            q = np.array([float(v) for v in msg.q])
            n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else 0.0
            if not n > QUAT_MIN_NORM:
                # PX4 normalises the quaternion in its attitude controller: zero or NaN gives NaN rate setpoints,
                # which the rate controller replaces by the measured rates. The previous setpoint is gone and no
                # failsafe trips (the signal is alive): the vehicle keeps its current body rates, uncorrected.
                self.log("SET_ATTITUDE_TARGET with an invalid quaternion: no attitude control, current rates held "
                         "(as PX4)", repr(list(q)))
                self._offboard_sp = RateSetpoint(np.full(3, math.nan), thrust)
                self._att_target = (m, [math.nan] * 4, [0.0, 0.0, 0.0], thrust)
                return
            R_d = quat_wxyz_to_rotmat(q / n)
            self._offboard_sp = AttitudeSetpoint(R_d, thrust)
            self._att_target = (m, list(q / n), [0.0, 0.0, 0.0], thrust)
            return
        raw = [float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)]
        rates = np.array([math.nan if m & bit else r for r, bit in zip(raw, (1, 2, 4), strict=False)])
        given = [not m & bit for bit in (1, 2, 4)]
        if any(g and not math.isfinite(r) for g, r in zip(given, raw, strict=False)):
            self.log("non-finite body rate: no correction on that axis (PX4 holds the current rate)", repr(raw))
        finite = rates[np.isfinite(rates)]
        if finite.size and float(np.max(np.abs(finite))) > MAX_RATE:
            self.log("body rate beyond the rate limit clipped", repr(raw))
        self._offboard_sp = RateSetpoint(rates, thrust)
        self._att_target = (m, list(rotmat_to_quat_wxyz(self.model.R)), [0.0 if not math.isfinite(r) else r
                                                                          for r in rates], thrust)

    def _on_set_position_target(self, msg: MAVLinkMessage, now: float) -> None:
        if not self._target_ok(msg):
            self.log("SET_POSITION_TARGET_LOCAL_NED for another system ignored", f"target {msg.target_system}")
            return
        m = int(msg.type_mask)
        # PX4's receiver (docs/px4.md section 3): each axis is NaN where its ignore bit is set, else the value sent;
        # position / velocity / acceleration count when not all three axes are NaN. Only LOCAL_NED and BODY_NED are
        # read (BODY_NED: velocity and acceleration, rotated; a partial vector has zeros for the ignored axes).
        frame = int(msg.coordinate_frame)
        raw = [float(v) for v in (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz)]
        axes = [math.nan if m & (1 << i) else v for i, v in enumerate(raw)]
        if frame == mavlink2.MAV_FRAME_LOCAL_NED:
            pos_v, vel_v, acc_v = axes[0:3], axes[3:6], axes[6:9]
        elif frame == mavlink2.MAV_FRAME_BODY_NED:
            c, s_ = math.cos(self._yaw()), math.sin(self._yaw())
            body = [0.0 if m & (1 << i) else v for i, v in enumerate(raw)]
            vel_v = ([c * body[3] - s_ * body[4], s_ * body[3] + c * body[4], body[5]] if not m & 56
                     else [math.nan] * 3)
            acc_v = list(self.model.R @ np.array(body[6:9])) if not m & 448 else [math.nan] * 3
            pos_v = [math.nan] * 3
        else:
            self.log("SET_POSITION_TARGET_LOCAL_NED coordinate frame unsupported (no offboard signal)", f"{frame}")
            return
        pos, vel, acc = (not all(math.isnan(v) for v in vec) for vec in (pos_v, vel_v, acc_v))
        if acc and m & 512:  # FORCE_SET
            self.log("SET_POSITION_TARGET_LOCAL_NED force not supported (no offboard signal)", f"type_mask {m}")
            return
        if not (pos or vel or acc):
            self.log("SET_POSITION_TARGET_LOCAL_NED invalid: no position, velocity or acceleration (no offboard "
                     "signal)", f"type_mask {m}")
            return
        self._last_ocm = now
        self._ocm_rates_only = False
        if self.nav.name != "OFFBOARD":
            return
        if frame != mavlink2.MAV_FRAME_LOCAL_NED:
            self.log("SET_POSITION_TARGET_LOCAL_NED in BODY_NED (velocity/acceleration): mock holds position")
            self._offboard_sp = PositionSetpoint(self._entry_p.copy(), self._hold_yaw)
            return
        pos = not (m & 7)
        target = np.array([float(msg.x), float(msg.y), float(msg.z)])
        yaw = float(msg.yaw) if not m & 1024 and _finite(float(msg.yaw)) else self._hold_yaw
        if not pos or not np.all(np.isfinite(target)):
            self.log("velocity/acceleration-only or non-finite position setpoints: mock holds position")
            target = self._entry_p.copy()
        self._offboard_sp = PositionSetpoint(target, yaw)

    def _on_param(self, msg: MAVLinkMessage) -> list[Sendable]:
        # PX4's parameter manager answers only its own system and component, or MAV_COMP_ID_ALL (0)
        # (mavlink_parameters.cpp): a PARAM_SET for a camera or another vehicle must not change this one.
        if msg.target_system != self.system_id or msg.target_component not in (0, px4.MAV_COMP_ID_AUTOPILOT1):
            self.log(f"{msg.get_type()} for another system/component ignored",
                     f"target {msg.target_system}/{msg.target_component}")
            return []
        names = list(PARAM_TABLE)
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self._param_value(n) for n in names]
        pid = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        pid = pid.rstrip("\x00")
        if kind == "PARAM_REQUEST_READ" and msg.param_index >= 0:
            if msg.param_index < len(names):
                return [self._param_value(names[msg.param_index])]
            return []
        if pid not in PARAM_TABLE:
            self.log("unknown parameter", pid)
            return []
        if kind == "PARAM_SET":
            # PX4 stores what it is sent and answers with the stored value (a value the mock cannot model is refused
            # and logged: the answer then carries the old value, as a GCS sees a rejected write).
            ptype = PARAM_TABLE[pid]
            raw = float(msg.param_value)
            value: float | int = float_as_int32(raw) if ptype == px4.MAV_PARAM_TYPE_INT32 else raw
            try:
                changes: dict[str, Any] = {pid: value}
                self.params = replace(self.params, **changes)
            except ConfigError as exc:
                self.log(f"PARAM_SET {pid} refused", str(exc))
            else:
                self._event(f"parameter {pid} set to {value!r}")
        return [self._param_value(pid)]

    def _param_value(self, name: str) -> MAVLinkMessage:
        ptype = PARAM_TABLE[name]
        raw = getattr(self.params, name)
        value = int32_as_float(raw) if ptype == px4.MAV_PARAM_TYPE_INT32 else float(raw)
        names = list(PARAM_TABLE)
        return self.mav.param_value_encode(name.encode(), value, ptype, len(names), names.index(name))

    # --- telemetry builders -----------------------------------------------------------------------------
    def _system_status(self) -> int:
        if not self.armed:
            return px4.MAV_STATE_STANDBY
        return px4.MAV_STATE_CRITICAL if self.failsafe else px4.MAV_STATE_ACTIVE

    def _heartbeat(self, now: float) -> Sendable:
        rates_only = self._ocm_rates_only
        base = px4.base_mode_for(self.nav, self.armed, rates_only_offboard=rates_only)
        return Outgoing(_HEARTBEAT, (px4.MAV_TYPE_QUADROTOR, px4.MAV_AUTOPILOT_PX4, base, self.nav.custom_mode,
                                     self._system_status(), 3))

    def _sys_status(self, now: float) -> Sendable:
        health = _SENSORS
        if self.armed or self._can_arm(self.intention, now):
            health |= _PREARM
        return Outgoing(_SYS_STATUS, (_SENSORS | _PREARM, _SENSORS | _PREARM, health, 200, 16200, -1, 100,
                                      0, 0, 0, 0, 0, 0, 0, 0, 0))

    # The builders read the state as plain floats (tolist): ~260 messages/s/vehicle, and numpy scalars cost more.
    def _attitude(self, now: float) -> Sendable:
        roll, pitch, yaw = euler_zyx(self.model.R)
        w0, w1, w2 = self.model.omega.tolist()
        return Outgoing(_ATTITUDE, (self._time_boot_ms(now), roll, pitch, yaw, w0, w1, w2))

    def _attitude_quaternion(self, now: float) -> Sendable:
        q0, q1, q2, q3 = rotmat_to_quat_wxyz(self.model.R).tolist()
        w0, w1, w2 = self.model.omega.tolist()
        return Outgoing(_ATTITUDE_QUATERNION, (self._time_boot_ms(now), q0, q1, q2, q3, w0, w1, w2, _NO_OFFSET_Q))

    def _local_position(self, now: float) -> Sendable:
        p0, p1, p2 = self.model.p.tolist()
        v0, v1, v2 = self.model.v.tolist()
        return Outgoing(_LOCAL_POSITION_NED, (self._time_boot_ms(now), p0, p1, p2, v0, v1, v2))

    def _geodetic(self, p: FloatArray | list[float]) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm AMSL) of a local NED point (flat earth around the fixed origin)."""
        lat0 = self.params.origin_lat_deg
        lat = lat0 + math.degrees(p[0] / EARTH_RADIUS)
        lon = self.params.origin_lon_deg + math.degrees(p[1] / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        return round(lat * 1e7), round(lon * 1e7), round((self.params.origin_alt_m - p[2]) * 1000.0)

    def _global_position(self, now: float) -> Sendable:
        p, v = self.model.p.tolist(), self.model.v.tolist()
        lat, lon, alt = self._geodetic(p)
        hdg = round(math.degrees(self._yaw()) * 100.0) % 36000
        return Outgoing(_GLOBAL_POSITION_INT, (
            self._time_boot_ms(now), lat, lon, alt, round((float(self.home[2]) - p[2]) * 1000.0),
            round(v[0] * 100.0), round(v[1] * 100.0), round(v[2] * 100.0), hdg))

    def _landed_state(self) -> int:
        if not self.armed or self.landed():
            return px4.MAV_LANDED_STATE_ON_GROUND
        if self.nav.name == "TAKEOFF":
            return px4.MAV_LANDED_STATE_TAKEOFF
        if self.nav.name == "LAND" or (self.nav.name == "RTL" and self._rtl_phase == "descend"):
            return px4.MAV_LANDED_STATE_LANDING
        return px4.MAV_LANDED_STATE_IN_AIR

    def _extended_sys_state(self, now: float) -> Sendable:
        return Outgoing(_EXTENDED_SYS_STATE, (0, self._landed_state()))

    def _home_position(self, now: float) -> Sendable:
        h = self.home
        lat, lon, alt = self._geodetic(h)
        return self.mav.home_position_encode(lat, lon, alt, h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                             int((now - self.boot_time) * 1e6))

    def _altitude(self, now: float) -> Sendable:
        z = float(self.model.p[2])
        amsl = self.params.origin_alt_m - z
        return Outgoing(_ALTITUDE, (int((now - self.boot_time) * 1e6), amsl, amsl, -z, float(self.home[2] - z),
                                    math.nan, self.model.height))

    def _battery(self, now: float) -> Sendable:
        cells = [4050] * 4 + [65535] * 6
        return self.mav.battery_status_encode(0, 1, 3, 32767, cells, -1, -1, -1, 100)

    def _attitude_target(self, now: float) -> Sendable | None:
        if self.nav.name != "OFFBOARD" or self._att_target is None:
            return None
        m, q, rates, thrust = self._att_target
        return self.mav.attitude_target_encode(self._time_boot_ms(now), m, q, rates[0], rates[1], rates[2], thrust)

    def _autopilot_version(self, now: float) -> Sendable:
        return self.mav.autopilot_version_encode(_CAPABILITIES, _SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, self.system_id)
