"""The PX4 parameters the mock autopilot carries, with PX4's names, types and defaults (docs/px4.md sections 4-6).

:class:`Px4Params` is the parameter store of one mock vehicle: the parameters whose behaviour the mock models
(offboard loss, take-off, landing, RTL, auto-disarm) and the ones ``preflight`` reads (docs/hardware.md), each set
as an arena's PX4 should be. :data:`PARAM_TABLE` is its view through PX4's parameter protocol (PARAM_REQUEST_READ,
PARAM_REQUEST_LIST, PARAM_SET, PARAM_VALUE), with PX4's bytewise INT32 encoding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.px4 import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    int32_as_param_float,
    param_float_as_int32,
)

# The mock's node parameter ``offboard_loss_action`` names three COM_OBL_RC_ACT values.
OFFBOARD_LOSS_ACTIONS = ("RTL", "HOLD", "LAND")
OBL_ACT_TO_INT = {"RTL": 3, "LAND": 4, "HOLD": 5}  # COM_OBL_RC_ACT values (commander_params.yaml)
# What a headless mock does for each COM_OBL_RC_ACT value: 0 Position, 1 Altitude and 2 Stabilized need manual
# control, which a headless vehicle does not have, so PX4's failsafe chain ends in Return (docs/px4.md section 4);
# 6 Terminate and 7 Disarm stop the motors.
OFFBOARD_LOSS_MODES = {0: "RTL", 1: "RTL", 2: "RTL", 3: "RTL", 4: "LAND", 5: "HOLD", 6: "TERMINATION", 7: "DISARM"}
_MODELED_POSITIVE = ("COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "COM_DISARM_LAND", "RTL_RETURN_ALT", "MPC_LAND_SPEED")
_NOT_PX4 = ("origin_lat_deg", "origin_lon_deg", "origin_alt_m", "offboard_loss_action")


@dataclass(frozen=True)
class Px4Params:
    """The PX4 parameters of one mock vehicle, with PX4's names; defaults are an arena's PX4 (docs/hardware.md).

    Modelled (the mock behaves by them):
        COM_OF_LOSS_T: offboard-signal timeout [s] (PX4 default 1.0).
        COM_OBL_RC_ACT: offboard-loss failsafe, PX4's enum (:data:`OFFBOARD_LOSS_MODES`; PX4 default 0, Position).
            3 (Return): with RTL_RETURN_ALT under the ceiling, the mock's headless default.
        MIS_TAKEOFF_ALT: takeoff altitude above home [m] when the command gives none.
        COM_DISARM_LAND: auto-disarm delay after landing [s].
        COM_DISARM_PRFLT: auto-disarm delay when armed but never taken off [s]; <= 0 disables.
        RTL_RETURN_ALT: RTL return height above home [m] (PX4's 60 m default is for outdoors).
        MPC_LAND_SPEED: descent speed of LAND [m/s].
    Carried for preflight (stored and reported; the mock's physics does not use them):
        COM_DL_LOSS_T: ground-station loss time [s] (int; PX4 default 10).
        NAV_DLL_ACT: ground-station loss action (PX4 default 0, Disabled).
        COM_RC_IN_MODE: manual control source (PX4 default 3); 4, "Disable manual control": no RC in an arena.
        NAV_RCL_ACT: manual-control loss action (PX4 default 2, Return); 3, Land.
        EKF2_EV_CTRL: vision fusion bitmask (PX4 default 0); 11: horizontal and vertical position, and yaw.
        EKF2_HGT_REF: height reference (PX4 default 1, GNSS); 3, Vision.
        COM_ARM_WO_GPS: arming without GNSS (PX4 default 1, allow with warning).
        MPC_THR_HOVER: hover thrust, normalised (PX4 default 0.5); NaN: the vehicle's own hover thrust, which
            ``MockVehicleCore`` fills in from its true mass and thrust (a tuned PX4 knows its vehicle).
    Not PX4 parameters:
        origin_lat_deg, origin_lon_deg, origin_alt_m: geodetic origin [deg, deg, m AMSL] of the local NED frame
            (PX4 SITL's default location; the floor's altitude).
        offboard_loss_action: the mock's node parameter for COM_OBL_RC_ACT, "RTL" (3), "LAND" (4) or "HOLD" (5);
            turned into COM_OBL_RC_ACT at construction ('' keeps COM_OBL_RC_ACT).
    """

    COM_OF_LOSS_T: float = 1.0
    COM_OBL_RC_ACT: int = 3
    MIS_TAKEOFF_ALT: float = 2.5
    COM_DISARM_LAND: float = 2.0
    COM_DISARM_PRFLT: float = 10.0
    RTL_RETURN_ALT: float = 2.5
    MPC_LAND_SPEED: float = 0.7
    COM_DL_LOSS_T: int = 10
    NAV_DLL_ACT: int = 0
    COM_RC_IN_MODE: int = 4
    NAV_RCL_ACT: int = 3
    EKF2_EV_CTRL: int = 11
    EKF2_HGT_REF: int = 3
    COM_ARM_WO_GPS: int = 1
    MPC_THR_HOVER: float = math.nan
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0
    offboard_loss_action: str = ""

    def __post_init__(self) -> None:
        alias = self.offboard_loss_action
        if alias:
            if alias not in OFFBOARD_LOSS_ACTIONS:
                raise ConfigError(f"offboard_loss_action: must be one of {OFFBOARD_LOSS_ACTIONS}, got {alias!r}")
            object.__setattr__(self, "COM_OBL_RC_ACT", OBL_ACT_TO_INT[alias])
            object.__setattr__(self, "offboard_loss_action", "")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "offboard_loss_action":
                continue
            if f.type == "int" or PARAM_TABLE.get(f.name) == MAV_PARAM_TYPE_INT32:
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ConfigError(f"{f.name}: must be an integer (PX4 INT32), got {v!r}")
                continue
            if f.name == "MPC_THR_HOVER" and isinstance(v, float) and math.isnan(v):
                continue
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
                raise ConfigError(f"{f.name}: must be a finite number, got {v!r}")
        if self.COM_OBL_RC_ACT not in OFFBOARD_LOSS_MODES:
            raise ConfigError(f"COM_OBL_RC_ACT: must be one of {sorted(OFFBOARD_LOSS_MODES)}, got "
                              f"{self.COM_OBL_RC_ACT!r}")
        for name in _MODELED_POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if math.isfinite(self.MPC_THR_HOVER) and not 0.0 < self.MPC_THR_HOVER < 1.0:
            raise ConfigError(f"MPC_THR_HOVER: must be in (0, 1), got {self.MPC_THR_HOVER!r}")

    @property
    def offboard_loss_mode(self) -> str:
        """The mode (or DISARM) the mock falls back to on offboard loss (:data:`OFFBOARD_LOSS_MODES`)."""
        return OFFBOARD_LOSS_MODES[self.COM_OBL_RC_ACT]


# PX4 parameter protocol view of Px4Params: name -> MAV_PARAM_TYPE (INT32 6, REAL32 9), PX4's types.
PARAM_TABLE: dict[str, int] = {
    "COM_OF_LOSS_T": MAV_PARAM_TYPE_REAL32,
    "COM_OBL_RC_ACT": MAV_PARAM_TYPE_INT32,
    "MIS_TAKEOFF_ALT": MAV_PARAM_TYPE_REAL32,
    "COM_DISARM_LAND": MAV_PARAM_TYPE_REAL32,
    "COM_DISARM_PRFLT": MAV_PARAM_TYPE_REAL32,
    "RTL_RETURN_ALT": MAV_PARAM_TYPE_REAL32,
    "MPC_LAND_SPEED": MAV_PARAM_TYPE_REAL32,
    "COM_DL_LOSS_T": MAV_PARAM_TYPE_INT32,
    "NAV_DLL_ACT": MAV_PARAM_TYPE_INT32,
    "COM_RC_IN_MODE": MAV_PARAM_TYPE_INT32,
    "NAV_RCL_ACT": MAV_PARAM_TYPE_INT32,
    "EKF2_EV_CTRL": MAV_PARAM_TYPE_INT32,
    "EKF2_HGT_REF": MAV_PARAM_TYPE_INT32,
    "COM_ARM_WO_GPS": MAV_PARAM_TYPE_INT32,
    "MPC_THR_HOVER": MAV_PARAM_TYPE_REAL32,
}
assert set(PARAM_TABLE) == {f.name for f in fields(Px4Params)} - set(_NOT_PX4)


def int32_as_float(v: int) -> float:
    """PX4 sends INT32 parameters bytewise in the float field (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    return int32_as_param_float(v)


def float_as_int32(v: float) -> int:
    """The INT32 a bytewise-encoded PARAM_VALUE / PARAM_SET float carries."""
    return param_float_as_int32(v)
