"""PX4 facts shared by the vehicle link and the mock autopilot (docs/px4.md sections 1, 2, 4, 6).

Pure Python: numeric constants, the custom_mode codec, mode names, the SITL port rule and the parameter protocol's
value encoding.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# MAVLink numeric constants (pymavlink 2.4.50 lacks some; docs/px4.md section 10).
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_CANCELLED = 6
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
FORCE_MAGIC = 21196  # param2 of ARM_DISARM: forced (disarm in air)

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK).
ATT_ROLL_RATE_IGNORE = 1
ATT_PITCH_RATE_IGNORE = 2
ATT_YAW_RATE_IGNORE = 4
ATT_THRUST_BODY_SET = 32
ATT_THROTTLE_IGNORE = 64
ATT_ATTITUDE_IGNORE = 128
RATES_THRUST_TYPE_MASK = ATT_ATTITUDE_IGNORE  # body rates + collective thrust, attitude ignored (as MAVSDK sends)

# PX4 main modes and AUTO sub-modes (px4_custom_mode.h).
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
MAIN_TERMINATION = 10
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION = 1, 2, 3, 4
SUB_AUTO_RTL, SUB_AUTO_LAND, SUB_AUTO_PRECLAND = 5, 6, 9


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode as (main, sub) with a readable name."""

    name: str
    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode value: ``main << 16 | sub << 24``."""
        return encode_custom_mode(self.main, self.sub)


MODES: dict[str, Px4Mode] = {
    m.name: m
    for m in (
        Px4Mode("MANUAL", MAIN_MANUAL),
        Px4Mode("ALTCTL", MAIN_ALTCTL),
        Px4Mode("POSCTL", MAIN_POSCTL),
        Px4Mode("ACRO", MAIN_ACRO),
        Px4Mode("OFFBOARD", MAIN_OFFBOARD),
        Px4Mode("STABILIZED", MAIN_STABILIZED),
        Px4Mode("TERMINATION", MAIN_TERMINATION),
        Px4Mode("TAKEOFF", MAIN_AUTO, SUB_AUTO_TAKEOFF),
        Px4Mode("HOLD", MAIN_AUTO, SUB_AUTO_LOITER),  # AUTO.LOITER, PX4's "Hold"
        Px4Mode("MISSION", MAIN_AUTO, SUB_AUTO_MISSION),
        Px4Mode("RTL", MAIN_AUTO, SUB_AUTO_RTL),
        Px4Mode("LAND", MAIN_AUTO, SUB_AUTO_LAND),
        Px4Mode("PRECLAND", MAIN_AUTO, SUB_AUTO_PRECLAND),
    )
}


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode of a PX4 (main, sub) mode (union px4_custom_mode, little-endian)."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(main: int, sub: int) -> str:
    """Readable name of a (main, sub) mode, e.g. ``HOLD``; unknown modes give ``MAIN<m>.SUB<s>``."""
    for m in MODES.values():
        if m.main == main and (m.main != MAIN_AUTO or m.sub == sub):
            return m.name
    return f"MAIN{main}.SUB{sub}"


def base_mode_for(mode: Px4Mode, armed: bool, rates_only_offboard: bool = True) -> int:
    """HEARTBEAT base_mode PX4 sends for a nav state (docs/px4.md section 2 table)."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode.main == MAIN_AUTO:
        flags |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode.main in (MAIN_POSCTL, MAIN_ALTCTL, MAIN_STABILIZED, MAIN_MANUAL):
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode.main == MAIN_ACRO:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode.main == MAIN_OFFBOARD and not rates_only_offboard:
        flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def sitl_ports(vehicle_id: int, offset: int = 0) -> tuple[int, int]:
    """UDP ports of PX4 SITL's offboard/API link for vehicle id k (instance k-1), plus an offset.

    Returns:
        ``(autopilot_port, client_port)``: PX4 binds ``14580 + k - 1`` and sends to ``14540 + k - 1``
        (instances past 9 all send to 14549, as PX4 does). ``offset`` is added to both so that flights
        run side by side (tests) do not hear each other; 0 on a real SITL.
    """
    if vehicle_id < 1:
        raise ValueError(f"vehicle id must be >= 1, got {vehicle_id}")
    i = vehicle_id - 1
    return 14580 + i + offset, (14540 + i if i <= 9 else 14549) + offset


def system_id_for(vehicle_id: int) -> int:
    """MAVLink system id of vehicle id k (PX4 SITL instance k-1 uses MAV_SYS_ID = 1 + instance = k)."""
    return vehicle_id


# --- parameter protocol (PARAM_REQUEST_READ / PARAM_SET / PARAM_VALUE) ------------------------------------------
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")


def int32_as_param_float(value: int) -> float:
    """The PARAM_VALUE ``param_value`` float that carries an INT32 parameter: PX4 copies the integer's four bytes into
    the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), it does not convert the number."""
    return float(_F32.unpack(_I32.pack(int(value)))[0])


def param_float_as_int32(value: float) -> int:
    """The INT32 parameter a bytewise-encoded ``param_value`` float carries (:func:`int32_as_param_float` inverse)."""
    return int(_I32.unpack(_F32.pack(float(value)))[0])


def decode_param_value(value: float, param_type: int) -> float | int:
    """A PARAM_VALUE's value as PX4 means it: an int for INT32 (bytewise encoding), the float for REAL32."""
    return param_float_as_int32(value) if param_type == MAV_PARAM_TYPE_INT32 else float(value)


def decode_sw_version(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION ``flight_sw_version`` as ``v1.15.0`` plus the release type (PX4 packs major, minor, patch
    and FIRMWARE_VERSION_TYPE into one byte each, most significant first)."""
    v = int(flight_sw_version) & 0xFFFFFFFF
    kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "release"}
    kind = kinds.get(v & 0xFF, f"type {v & 0xFF}")
    return f"v{v >> 24}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF} {kind}"
