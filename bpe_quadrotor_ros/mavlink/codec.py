"""MAVLink 2 on the vehicle link: the frame codec (pymavlink ``common`` dialect) and pure decoding helpers.

:class:`MavlinkCodec` encodes what the link sends (HEARTBEAT, SET_ATTITUDE_TARGET, COMMAND_LONG, ODOMETRY,
VISION_POSITION_ESTIMATE) and parses what it receives, robustly (malformed bytes become ``BAD_DATA`` records,
never exceptions). The helpers decode a PX4 HEARTBEAT, look PX4 modes up by name, check a rate/thrust setpoint
and map message names to ids; they are pure and tested without sockets.
The framing functions (:func:`frame_v2`, :func:`parse_datagram`, :func:`well_formed`) are shared by the link, the
signing gateway and the mock autopilot. The messages of the setpoint, motion-capture and telemetry streams
(:data:`HOT`) are framed and parsed with pre-compiled ``struct`` layouts, byte for byte pymavlink's; every other
message, and any datagram the fast parser does not take whole, goes through pymavlink. pymavlink's PyPI definitions
lag upstream MAVLink (docs/px4.md section 10): ``thrust_body`` and CURRENT_MODE are absent, which is harmless here.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.geometry import euler_zyx, rotmat_to_quat_wxyz
from bpe_quadrotor_ros.control.thrust_curve import ThrustCurve
from bpe_quadrotor_ros.control.validate import FloatArray, check_array
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.signing import IFLAG_SIGNED, Signer

MavMessage = Any  # pymavlink message objects are dynamically typed
MAVLinkMessage: TypeAlias = mavlink2.MAVLink_message

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_MOCAP = 6
MOCAP_MESSAGES = ("ODOMETRY", "VISION_POSITION_ESTIMATE")
STATUSTEXT_CHUNK_LEN = 50  # STATUSTEXT.text is char[50]
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
_FLOAT64 = np.dtype(np.float64)
_UNKNOWN_COV = (math.nan,) + (0.0,) * 20

_MODE_ALIASES = {
    "AUTO.LOITER": "HOLD",
    "LOITER": "HOLD",
    "AUTO.LAND": "LAND",
    "AUTO.TAKEOFF": "TAKEOFF",
    "AUTO.RTL": "RTL",
    "AUTO.MISSION": "MISSION",
    "AUTO.PRECLAND": "PRECLAND",
    "POSITION": "POSCTL",
    "ALTITUDE": "ALTCTL",
}


@dataclass(frozen=True)
class VehicleHeartbeat:
    """A vehicle HEARTBEAT decoded by PX4's rules (docs/px4.md section 2).

    Attributes:
        armed: base_mode has MAV_MODE_FLAG_SAFETY_ARMED.
        main_mode, sub_mode: PX4 custom_mode fields (0, 0 without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED).
        mode: PX4 mode name (``px4.mode_name``).
        system_status: MAV_STATE (3 standby, 4 active, 5 critical, ...).
    """

    armed: bool
    main_mode: int
    sub_mode: int
    mode: str
    system_status: int


def decode_heartbeat(base_mode: int, custom_mode: int, system_status: int) -> VehicleHeartbeat:
    """Decode a PX4 HEARTBEAT: armed from base_mode bit 128, (main, sub) from custom_mode if base_mode bit 1."""
    armed = bool(base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED)
    if base_mode & px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        main, sub = px4.decode_custom_mode(custom_mode)
    else:
        main, sub = 0, 0
    return VehicleHeartbeat(armed, main, sub, px4.mode_name(main, sub), system_status)


def lookup_mode(name: str) -> px4.Px4Mode:
    """PX4 mode by name (``px4.MODES`` key, case-insensitive, or an alias such as ``AUTO.LOITER``).

    Raises:
        InputError: unknown name (the message lists the known ones).
    """
    if not isinstance(name, str):
        raise InputError(f"mode name: expected a string, got {name!r}")
    key = name.strip().upper()
    key = _MODE_ALIASES.get(key, key)
    if key not in px4.MODES:
        raise InputError(f"mode name: unknown PX4 mode {name!r}; known: {', '.join(sorted(px4.MODES))}")
    return px4.MODES[key]


def mode_matches(mode: px4.Px4Mode, main: int, sub: int) -> bool:
    """True if a heartbeat's (main, sub) shows ``mode`` (the sub mode only counts for AUTO modes)."""
    return main == mode.main and (mode.main != px4.MAIN_AUTO or sub == mode.sub)


def rates_thrust_command(omega_frd: Any, thrust_n: Any, curve: ThrustCurve) -> tuple[FloatArray, float, bool]:
    """Check a rate/thrust setpoint and map Newtons to PX4's normalised thrust.

    Args:
        omega_frd: (3,) body rates [rad/s, FRD].
        thrust_n: collective thrust [N] (>= 0 expected; outside the curve's range it is clipped and reported).
        curve: the vehicle's thrust curve.

    Returns:
        ``(omega, u, clipped)``: the checked rates, the command in [0, 1], whether it was clipped.

    Raises:
        InputError: wrong shape or a non-finite rate or thrust (never sent; the node picks the fallback).
    """
    if type(omega_frd) is np.ndarray and omega_frd.dtype is _FLOAT64 and omega_frd.shape == (3,):
        w0, w1, w2 = omega_frd.tolist()  # a float64 (3,) array: finite if its sum is (or its check names it)
        omega = omega_frd if math.isfinite(w0 + w1 + w2) else check_array("omega_frd", omega_frd, (3,))
    else:
        omega = check_array("omega_frd", omega_frd, (3,))
    try:
        t = float(thrust_n)
    except (TypeError, ValueError):
        raise InputError(f"thrust_n: not a number ({thrust_n!r})") from None
    if not math.isfinite(t):
        raise InputError(f"thrust_n: non-finite thrust {t!r} N")
    u, clipped = curve.command(t)
    return omega, float(u), bool(clipped)


def reason_key(reason: str) -> str:
    """Group malformed-frame reasons by cause (numbers stripped) so that each cause is logged once."""
    return re.sub(r"0x[0-9a-fA-F]+|\d+", "#", reason)


def message_id(name: str) -> int:
    """MAVLink message id of a ``common`` message name (``"ATTITUDE"`` -> 30).

    Raises:
        InputError: not a message of pymavlink's ``common`` dialect (the message names it).
    """
    mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None) if isinstance(name, str) else None
    if not isinstance(mid, int):
        raise InputError(f"message name: {name!r} is not a MAVLink common message")
    return mid


def statustext_text(msg: MavMessage) -> str:
    """The text of a STATUSTEXT (pymavlink gives bytes or str), NUL padding removed."""
    text = msg.text
    if isinstance(text, (bytes, bytearray)):
        text = text.decode("utf-8", errors="replace")
    return str(text).rstrip("\x00")


class MavlinkCodec:
    """MAVLink 2 frames (pymavlink ``common`` dialect) from one source (sysid, compid), and a robust parser.

    Not thread-safe: the link serialises sends with a lock and parses only in its reader thread.

    Args:
        source_system, source_component: our ids.
        signer: sign every frame with this MAVLink 2 signer (pymavlink's signing, with the signer's timestamps, so
            that they never go backwards); None: unsigned. Incoming frames are checked by the caller
            (:meth:`Signer.check`): the parser keeps no signing state, so a fresh parser per datagram loses nothing.
    """

    def __init__(self, source_system: int, source_component: int, signer: Signer | None = None) -> None:
        self._tx = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self._signer = signer
        if signer is not None:
            signer.setup_pymavlink(self._tx)
        self._rx = self._new_parser()

    @staticmethod
    def _new_parser() -> Any:
        rx = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
        rx.robust_parsing = True  # malformed bytes become MAVLink_bad_data instead of raising
        return rx

    def _pack(self, msg: MavMessage) -> bytes:
        """A message without a pre-compiled layout, through pymavlink."""
        if self._signer is not None:
            self._tx.signing.timestamp = self._signer.next_timestamp()
        buf = bytes(msg.pack(self._tx))
        self._tx.seq = (self._tx.seq + 1) % 256
        return buf

    def _frame(self, hot: HotMessage, fields: Sequence[Any]) -> bytes:
        """A hot message (pre-compiled layout): pymavlink's bytes at a fraction of the cost."""
        tx = self._tx
        buf = hot.frame(fields, tx.seq, tx.srcSystem, tx.srcComponent, self._signer)
        tx.seq = (tx.seq + 1) % 256
        return buf

    def heartbeat(self) -> bytes:
        """Our HEARTBEAT: an onboard controller (type 18), no autopilot (8), active."""
        return self._frame(HOT["HEARTBEAT"], (px4.MAV_TYPE_ONBOARD_CONTROLLER, px4.MAV_AUTOPILOT_INVALID, 0, 0,
                                              px4.MAV_STATE_ACTIVE, 3))

    def rates_thrust(
        self, time_boot_ms: int, target_system: int, target_component: int, omega_frd: FloatArray, u: float
    ) -> bytes:
        """SET_ATTITUDE_TARGET with body rates [rad/s, FRD] and normalised thrust ``u``; attitude ignored (128).

        q is sent as identity (ignored by PX4 under mask 128, docs/px4.md section 3).
        """
        w0, w1, w2 = omega_frd.tolist()
        return self._frame(HOT["SET_ATTITUDE_TARGET"], (
            time_boot_ms & 0xFFFFFFFF, target_system, target_component, px4.RATES_THRUST_TYPE_MASK, _IDENTITY_Q,
            w0, w1, w2, float(u)))

    def command_long(
        self, target_system: int, target_component: int, command: int, confirmation: int, params: Sequence[float]
    ) -> bytes:
        """COMMAND_LONG with 7 params (unset ones NaN, as MAVSDK sends to PX4)."""
        p = list(params) + [math.nan] * (7 - len(params))
        return self._frame(HOT["COMMAND_LONG"], (target_system, target_component, command, confirmation & 0xFF, *p[:7]))

    def timesync_request(self, ts1: int) -> bytes:
        """TIMESYNC request: ``tc1`` 0, ``ts1`` our time [ns]; PX4 answers with its time in ``tc1`` and ``ts1``
        echoed (docs/px4.md section 13)."""
        return self._frame(HOT["TIMESYNC"], (0, int(ts1)))

    def param_request_read(self, target_system: int, target_component: int, name: str) -> bytes:
        """PARAM_REQUEST_READ of ``name`` (param_index -1: by name); PX4 answers with PARAM_VALUE."""
        return self._pack(self._tx.param_request_read_encode(target_system, target_component, name.encode(), -1))

    def odometry(self, t_usec: int, p_ned: FloatArray, R_ned_frd: FloatArray, v_ned: FloatArray | None) -> bytes:
        """ODOMETRY: pose in LOCAL_NED, velocity in BODY_FRD, estimator MOCAP (docs/px4.md section 9).

        Unknown velocity/rates are NaN; covariances unknown (first element NaN, as the MAVLink spec says).
        """
        q = rotmat_to_quat_wxyz(R_ned_frd).tolist()
        v0, v1, v2 = (R_ned_frd.T @ v_ned).tolist() if v_ned is not None else (math.nan,) * 3
        p0, p1, p2 = p_ned.tolist()
        return self._frame(HOT["ODOMETRY"], (
            t_usec, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, p0, p1, p2, q, v0, v1, v2, math.nan, math.nan,
            math.nan, _UNKNOWN_COV, _UNKNOWN_COV, 0, MAV_ESTIMATOR_TYPE_MOCAP, 0))

    def vision_position_estimate(self, t_usec: int, p_ned: FloatArray, R_ned_frd: FloatArray) -> bytes:
        """VISION_POSITION_ESTIMATE: position [m, NED] and ZYX Euler angles of FRD in NED."""
        roll, pitch, yaw = euler_zyx(R_ned_frd)
        p0, p1, p2 = p_ned.tolist()
        return self._frame(HOT["VISION_POSITION_ESTIMATE"], (
            t_usec, p0, p1, p2, roll, pitch, yaw, _UNKNOWN_COV, 0))

    def parse(self, data: bytes, *, datagram: bool = False) -> list[MavMessage]:
        """Messages in ``data`` (may include ``MAVLink_bad_data`` / ``MAVLink_unknown`` objects); never raises
        on malformed input: an unexpected parser error resets the parser and yields one bad-data record.

        ``datagram``: ``data`` is one UDP datagram, whose boundaries are frame boundaries. The parser starts clean
        and keeps nothing for the next one, so a junk datagram that looks like the start of a long frame cannot
        swallow the next good frame (on a byte stream, TCP or serial, a frame may span reads: the parser keeps
        its state).
        """
        if datagram:
            hot = parse_hot(data)
            if hot is not None:
                return hot
            self._rx = self._new_parser()
        try:
            out = self._rx.parse_buffer(data)
        except Exception as exc:  # noqa: BLE001 - garbage must never kill the reader
            self._rx = self._new_parser()
            return [mavlink2.MAVLink_bad_data(bytearray(data[:16]), f"parser error {type(exc).__name__}: {exc}")]
        return list(out) if out else []


# ----------------------------------------------------------------------------------------------------------------
# Transports


# MAVLink 2 header: magic 0xFD, payload length, incompat and compat flags, sequence, system, component, 24-bit msgid.
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MCRF4XX: Callable[[bytes, int], int] | None = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's, if pymavlink has it


def _payload_only(mav: Any, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> bytes:
    """Stands in for ``MAVLink_message._pack``: hands back the payload the generated ``pack()`` built."""
    return payload


def frame_v2(msg: Sendable, seq: int, system_id: int, component_id: int, signer: Signer | None = None) -> bytes:
    """MAVLink 2 frame of ``msg``, byte for byte what pymavlink's ``msg.pack(mav)`` gives, at ~1/4 the cost (an
    :class:`Outgoing` hot message: its pre-compiled layout, ~1/8).

    pymavlink's generated ``pack()`` of each message builds the payload and hands it to ``_pack``, which then
    spends most of the time on header objects and copies; here the payload comes from the generated code (the field
    order and arrays stay pymavlink's) and the framing is done at once: trailing zero bytes cut (MAVLink 2, at least
    one byte kept), header, CRC-16/MCRF4XX over header and payload plus the message's CRC_EXTRA.

    Args:
        msg: a pymavlink message object.
        seq: sequence number 0..255.
        system_id: source system id.
        component_id: source component id.
        signer: sign the frame (incompat flag 0x01 under the CRC, 13 signature bytes after it); None: unsigned.

    Raises:
        struct.error: a field does not fit its wire type (the caller guards).
    """
    if isinstance(msg, Outgoing):
        return msg.hot.frame(msg.fields, seq, system_id, component_id, signer)
    msg._pack = _payload_only  # an instance attribute shadows the method
    try:
        payload: bytes = msg.pack(None)
    finally:
        del msg._pack
    payload = payload.rstrip(b"\x00") or payload[:1]
    mid = msg.get_msgId()  # not msg.id: BATTERY_STATUS has a field called id
    flags = IFLAG_SIGNED if signer is not None else 0
    frame = (_V2_HEADER.pack(0xFD, len(payload), flags, 0, seq, system_id, component_id, mid & 0xFFFF, mid >> 16)
             + payload)
    checked = frame[1:] + bytes((type(msg).crc_extra,))
    crc = _MCRF4XX(checked, 0xFFFF) if _MCRF4XX is not None else mavlink2.x25crc(checked).crc
    frame += _CRC.pack(crc)
    return frame if signer is None else frame + signer.signature(frame)


def new_parser() -> mavlink2.MAVLink:
    """A robust MAVLink 1/2 parser (bad bytes give BAD_DATA messages instead of exceptions)."""
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return p


def parse_datagram(data: bytes) -> list[MAVLinkMessage]:
    """Messages of one UDP datagram. A fresh parser per datagram: UDP MAVLink carries whole frames, and a
    garbage prefix (e.g. a stray 0xFD with a long length) must not swallow the next datagram's frames."""
    hot = parse_hot(data)
    if hot is not None:
        return hot
    out = new_parser().parse_buffer(data)
    return list(out) if out else []


def well_formed(msgs: list[MAVLinkMessage]) -> bool:
    """True if ``msgs`` (one datagram's) hold a real message: a known type whose CRC checked. BAD_DATA (bad CRC,
    bad bytes) and UNKNOWN_<id> (no CRC_EXTRA known, so the CRC was never checked) do not count; a truncated frame
    gives no message at all."""
    for m in msgs:
        kind = m.get_type()
        if kind != "BAD_DATA" and not kind.startswith("UNKNOWN"):
            return True
    return False


# ----------------------------------------------------------------------------------------------------------------
# Pre-compiled hot messages

# The messages of the 33 Hz setpoint stream, the motion-capture forward and the mock's telemetry streams: framed and
# parsed here with one pre-built ``struct`` each (about a tenth of pymavlink's per-call cost); every other message
# goes through pymavlink. The layouts are read from pymavlink's generated classes at import, so the wire format is
# pymavlink's by construction; test_link_codec.py compares the bytes and the parsed fields on random values.
HOT_MESSAGES = (
    "HEARTBEAT", "SYS_STATUS", "SET_ATTITUDE_TARGET", "ATTITUDE_TARGET", "ATTITUDE", "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY", "VISION_POSITION_ESTIMATE", "EXTENDED_SYS_STATE",
    "TIMESYNC", "COMMAND_LONG", "COMMAND_ACK", "ALTITUDE", "HOME_POSITION", "BATTERY_STATUS",
)
_V2_HEADER_LEN = 10
_SIGNATURE_LEN = 13
_V2_MAGIC = 0xFD


class HotMessage:
    """One message's wire layout, pre-compiled: fields (declaration order, as pymavlink's ``*_encode`` takes them)
    to a framed MAVLink 2 datagram, and a frame back to pymavlink's message object.

    Args:
        cls: the pymavlink message class (no ``char`` fields: text goes through pymavlink).
    """

    __slots__ = ("name", "msgid", "cls", "size", "n_fields", "_struct", "_extra", "_to_wire", "_from_wire")

    def __init__(self, cls: type[MAVLinkMessage]) -> None:
        if any(t == "char" for t in cls.fieldtypes):
            raise ValueError(f"{cls.msgname}: char fields are left to pymavlink")
        self.name: str = cls.msgname
        self.msgid: int = cls.id
        self.cls = cls
        self._struct: struct.Struct = cls.unpacker  # wire order (largest types first), extensions last
        self.size: int = self._struct.size
        self._extra = bytes((cls.crc_extra,))
        decl: list[str] = list(cls.fieldnames)
        self.n_fields = len(decl)
        wire: list[str] = list(cls.ordered_fieldnames)
        lengths = [max(int(n), 1) for n in cls.array_lengths]  # per wire field; 0 means a scalar
        # fields (declaration order) -> flat wire tuple
        parts = [f"*a[{decl.index(f)}]" if n > 1 else f"a[{decl.index(f)}]" for f, n in zip(wire, lengths, strict=True)]
        self._to_wire: Callable[[Sequence[Any]], tuple[Any, ...]] = eval(  # noqa: S307 - built from pymavlink's names
            f"lambda a: ({', '.join(parts)},)")
        # flat wire tuple -> fields (declaration order); arrays as lists, as pymavlink gives them
        offset = {}
        at = 0
        for f, n in zip(wire, lengths, strict=True):
            offset[f] = (at, n)
            at += n
        items = []
        for f in decl:
            o, n = offset[f]
            items.append(f"t[{o}]" if n == 1 else f"list(t[{o}:{o + n}])")
        self._from_wire: Callable[[tuple[Any, ...]], tuple[Any, ...]] = eval(  # noqa: S307 - as above
            f"lambda t: ({', '.join(items)},)")

    def payload(self, fields: Sequence[Any]) -> bytes:
        """The payload of ``fields`` (declaration order, extensions included), MAVLink 2's trailing zeros cut.

        Raises:
            struct.error: a value does not fit its wire type, or not one value per field.
        """
        if len(fields) != self.n_fields:
            raise struct.error(f"{self.name}: {len(fields)} values for {self.n_fields} fields")
        payload = self._struct.pack(*self._to_wire(fields))
        return payload.rstrip(b"\x00") or b"\x00"

    def frame(self, fields: Sequence[Any], seq: int, system_id: int, component_id: int,
              signer: Signer | None = None) -> bytes:
        """The MAVLink 2 frame of ``fields``: what pymavlink's ``<name>_encode(*fields).pack(mav)`` gives, byte for byte
        (header, payload with trailing zeros cut, CRC-16/MCRF4XX with CRC_EXTRA, and the signature with a signer).

        Raises:
            struct.error: a value does not fit its wire type.
        """
        if len(fields) != self.n_fields:  # payload(), written out
            raise struct.error(f"{self.name}: {len(fields)} values for {self.n_fields} fields")
        payload = self._struct.pack(*self._to_wire(fields)).rstrip(b"\x00") or b"\x00"
        mid = self.msgid
        frame = _V2_HEADER.pack(_V2_MAGIC, len(payload), IFLAG_SIGNED if signer is not None else 0, 0, seq,
                                system_id, component_id, mid & 0xFFFF, mid >> 16) + payload
        frame += _CRC.pack(_crc(frame[1:] + self._extra))
        return frame if signer is None else frame + signer.signature(frame)

    def decode(self, frame: bytearray, plen: int, flags: int, seq: int, system_id: int, component_id: int,
               crc: int) -> MAVLinkMessage:
        """pymavlink's message object of one checked frame (its fields, header, raw bytes and CRC as
        ``MAVLink.decode`` sets them; the parser holds no key, so ``_signed`` is False)."""
        mbuf = bytes(frame[_V2_HEADER_LEN:_V2_HEADER_LEN + plen])
        if plen < self.size:
            mbuf += bytes(self.size - plen)  # MAVLink 2: the cut trailing zeros
        m = self.cls(*self._from_wire(self._struct.unpack(mbuf)))
        m._signed = False
        m._msgbuf = frame
        m._payload = frame[6:len(frame) - 2 - (_SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)]
        m._crc = crc
        m._header = mavlink2.MAVLink_header(self.msgid, flags, 0, plen, seq, system_id, component_id)
        return m


class Outgoing(NamedTuple):
    """A hot message to send, not yet framed: its layout and its fields (declaration order), without building
    pymavlink's message object. ``get_type`` as a pymavlink message has it."""

    hot: HotMessage
    fields: tuple[Any, ...]

    def get_type(self) -> str:
        return self.hot.name


Sendable: TypeAlias = "MAVLinkMessage | Outgoing"  # what an autopilot hands to its framing


def _crc(data: bytes) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25) of ``data``."""
    return _MCRF4XX(data, 0xFFFF) if _MCRF4XX is not None else int(mavlink2.x25crc(data).crc)


HOT: dict[str, HotMessage] = {
    name: HotMessage(mavlink2.mavlink_map[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")]) for name in HOT_MESSAGES
}
_HOT_BY_ID: dict[int, HotMessage] = {h.msgid: h for h in HOT.values()}


def parse_hot(data: bytes) -> list[MAVLinkMessage] | None:
    """The messages of one datagram made only of well-formed MAVLink 2 frames of :data:`HOT` messages (CRC checked,
    signed or not), as pymavlink's parser gives them; None for anything else (another message, MAVLink 1, a bad
    CRC, junk, unknown flags, a cut frame), which the caller hands to pymavlink's parser, so that every odd case keeps
    pymavlink's handling."""
    out = []
    n = len(data)
    i = 0
    while i < n:
        if n - i < _V2_HEADER_LEN + 2 or data[i] != _V2_MAGIC:
            return None
        plen, flags, compat, seq, sysid, compid, mid_lo, mid_hi = _V2_HEADER.unpack_from(data, i)[1:]
        if flags & ~IFLAG_SIGNED or compat:
            return None
        hot = _HOT_BY_ID.get(mid_lo | mid_hi << 16)
        if hot is None or plen > hot.size:
            return None
        crc_at = i + _V2_HEADER_LEN + plen
        end = crc_at + 2 + (_SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
        if end > n:
            return None
        crc = data[crc_at] | data[crc_at + 1] << 8
        if _crc(bytes(data[i + 1:crc_at]) + hot._extra) != crc:
            return None
        out.append(hot.decode(bytearray(data[i:end]), plen, flags, seq, sysid, compid, crc))
        i = end
    return out
