"""The PX4 parameters the mock autopilot honours, with PX4's names, types and defaults (docs/px4.md sections 4-6).

:class:`Px4Params` is the parameter store of one mock vehicle; :data:`PARAM_TABLE` is its view through PX4's
parameter protocol (PARAM_REQUEST_READ / PARAM_SET / PARAM_VALUE), with PX4's bytewise INT32 encoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from bpe_quadrotor_ros.errors import ConfigError

OFFBOARD_LOSS_ACTIONS = ("RTL", "HOLD", "LAND")


@dataclass(frozen=True)
class Px4Params:
    """The PX4 parameters the mock honours, with PX4's defaults (docs/px4.md sections 4-6).

    Attributes:
        COM_OF_LOSS_T: offboard-signal timeout [s].
        offboard_loss_action: visible fallback on offboard loss, "RTL" | "HOLD" | "LAND". Headless PX4
            (no RC) with COM_OBL_RC_ACT = 0 ends in RTL (section 4), hence the default.
        MIS_TAKEOFF_ALT: takeoff altitude above home [m] when the command gives none.
        COM_DISARM_LAND: auto-disarm delay after landing [s].
        COM_DISARM_PRFLT: auto-disarm delay when armed but never taken off [s]; <= 0 disables.
        RTL_RETURN_ALT: RTL return height above home [m] (PX4's 60 m default is for outdoors; the mock is for an
            indoor arena).
        MPC_LAND_SPEED: descent speed of LAND [m/s].
        origin_lat_deg: latitude [deg] of the local NED origin (PX4 SITL's default location).
        origin_lon_deg: longitude [deg] of the local NED origin.
        origin_alt_m: AMSL altitude [m] of the local NED origin (the floor).
    """

    COM_OF_LOSS_T: float = 1.0
    offboard_loss_action: str = "RTL"
    MIS_TAKEOFF_ALT: float = 2.5
    COM_DISARM_LAND: float = 2.0
    COM_DISARM_PRFLT: float = 10.0
    RTL_RETURN_ALT: float = 2.5
    MPC_LAND_SPEED: float = 0.7
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name != "offboard_loss_action" and not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ConfigError(f"{f.name}: must be a finite number, got {v!r}")
        if self.offboard_loss_action not in OFFBOARD_LOSS_ACTIONS:
            raise ConfigError(
                f"offboard_loss_action: must be one of {OFFBOARD_LOSS_ACTIONS}, got {self.offboard_loss_action!r}"
            )
        for name in ("COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "COM_DISARM_LAND", "RTL_RETURN_ALT", "MPC_LAND_SPEED"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"{name}: must be > 0, got {getattr(self, name)!r}")


# PX4 parameter protocol view of Px4Params (name -> (field, MAV_PARAM_TYPE)); REAL32 = 9, INT32 = 6.
PARAM_TABLE: dict[str, tuple[str, int]] = {
    "COM_OF_LOSS_T": ("COM_OF_LOSS_T", 9),
    "COM_OBL_RC_ACT": ("offboard_loss_action", 6),
    "MIS_TAKEOFF_ALT": ("MIS_TAKEOFF_ALT", 9),
    "COM_DISARM_LAND": ("COM_DISARM_LAND", 9),
    "COM_DISARM_PRFLT": ("COM_DISARM_PRFLT", 9),
    "RTL_RETURN_ALT": ("RTL_RETURN_ALT", 9),
    "MPC_LAND_SPEED": ("MPC_LAND_SPEED", 9),
}
OBL_ACT_TO_INT = {"RTL": 3, "LAND": 4, "HOLD": 5}  # COM_OBL_RC_ACT enum values (failsafe.h)
INT_TO_OBL_ACT = {v: k for k, v in OBL_ACT_TO_INT.items()}


def int32_as_float(v: int) -> float:
    """PX4 sends INT32 parameters bytewise in the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    return float(np.frombuffer(np.int32(v).tobytes(), dtype=np.float32)[0])


def float_as_int32(v: float) -> int:
    return int(np.frombuffer(np.float32(v).tobytes(), dtype=np.int32)[0])
