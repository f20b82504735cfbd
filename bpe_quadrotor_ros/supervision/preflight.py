"""Preflight checks of real PX4 vehicles before a formation flight (pure: observations in, table rows out).

The ``preflight`` executable (``nodes/preflight.py``) connects to every vehicle over the endpoints the controllers
use, changes nothing, observes for a few seconds and hands what it saw to :func:`evaluate`: per vehicle a
:class:`LinkObservation` (MAVLink: heartbeats, sequence numbers, TIMESYNC round trips, signing, PX4 parameters,
battery, PX4's own estimate) and a :class:`MocapObservation` (the two motion-capture topics), with the experiment's
numbers in :class:`PreflightSettings`. The result is one :class:`Row` per check and vehicle: PASS, WARN or FAIL,
the value seen, the value wanted and why it matters. docs/hardware.md lists every check with its reason.

Frames: positions [m, NED], attitudes as roll, pitch, yaw [rad, ZYX, FRD body in NED]; times [s]; rates [Hz].
The link's bands are :mod:`~bpe_quadrotor_ros.supervision.link_health`'s, the same the controllers use in flight.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.px4 import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
from bpe_quadrotor_ros.supervision.link_health import (
    FAIL,
    PACKET_LOSS_BAND,
    PASS,
    ROUND_TRIP_BAND,
    WARN,
    Band,
    mocap_age_band,
    mocap_rate_band,
    worst,
)

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2

# Thresholds of the checks that are not link bands.
ESTIMATE_POSITION_WARN_M = 0.05  # [m] PX4's local position against the motion capture, vehicle at rest
ESTIMATE_POSITION_FAIL_M = 0.15
ESTIMATE_ANGLE_WARN_DEG = 5.0  # [deg] PX4's attitude against the motion capture (tilt and heading)
ESTIMATE_ANGLE_FAIL_DEG = 15.0
FLOOR_TOLERANCE_M = 0.15  # [m] altitude of a vehicle standing on the floor (marker height, floor unevenness)
SPAWN_WARN_M = 0.3  # [m] horizontal distance from the agent's spawn point (or slot) before a warning
SPAWN_FAIL_M = 1.0  # [m] farther than this: another rigid body, a swapped id or a mirrored axis
HEADING_WARN_DEG = 15.0  # [deg] heading against the agent's yaw_deg (a rigid body defined with another forward axis)
QUATERNION_UNIT_TOL = 1e-3  # | |q| - 1 | beyond this is not a unit quaternion
HOVER_THRUST_WARN = 0.05  # MPC_THR_HOVER against the thrust curve's hover command (normalised thrust)
HOVER_THRUST_FAIL = 0.15
JITTER_WARN = 0.25  # spread of the sample intervals (median of |dt - median dt|) as a fraction of the period
MIN_PX4_VERSION = (1, 14)  # docs/px4.md describes PX4 v1.14 and later


@dataclass(frozen=True)
class Row:
    """One line of the preflight table.

    Attributes:
        check: the check's name (``heartbeat``, ``EKF2_EV_CTRL``, ``mocap rate``, ...).
        vehicle: the vehicle id, a pair ``"1-2"``, or ``"-"`` for the whole formation.
        status: PASS, WARN or FAIL.
        seen: the value observed.
        wanted: the value wanted.
        why: why it matters.
    """

    check: str
    vehicle: str
    status: str
    seen: str
    wanted: str
    why: str


@dataclass(frozen=True)
class PreflightSettings:
    """What the experiment file says the checks compare against.

    Attributes:
        ids: vehicle ids checked.
        mocap_hz: ``rates.mocap_hz`` [Hz].
        staleness_s: ``safety.staleness_s`` [s].
        geofence_min, geofence_max: the geofence corners [m, NED].
        collision_r: ``collision.r`` [m]: two vehicles closer than this collide.
        min_separation_m: the closest two vehicles may stand (the experiment loader's rule) [m].
        start_xy: per id, where the vehicle should stand, (x, y) [m, NED] (its spawn point or slot).
        yaw_deg: per id, the agent's heading [deg, NED].
        hover_thrust: per id, the thrust curve's command at hover, ``curve.command(m g)`` (normalised).
        min_battery_pct: the battery must hold at least this charge [%] (``preflight.min_battery_pct``).
        signing: the experiment signs MAVLink (a signing key was given).
    """

    ids: tuple[int, ...]
    mocap_hz: float
    staleness_s: float
    geofence_min: tuple[float, float, float]
    geofence_max: tuple[float, float, float]
    collision_r: float
    min_separation_m: float
    start_xy: Mapping[int, tuple[float, float]]
    yaw_deg: Mapping[int, float]
    hover_thrust: Mapping[int, float]
    min_battery_pct: float
    signing: bool = False


@dataclass(frozen=True)
class LinkObservation:
    """What one vehicle's MAVLink endpoint showed during the observation.

    Attributes:
        vehicle: vehicle id k (the expected MAV_SYS_ID).
        endpoint: the connection string used.
        heartbeats: (system id, component id) -> (autopilot, MAV_TYPE) of every HEARTBEAT sender heard.
        sw_version: AUTOPILOT_VERSION ``flight_sw_version`` of the vehicle, None without an answer.
        frames, missing: the vehicle's frames received and missing by sequence number over the observation.
        round_trips: TIMESYNC round trips [s]; ``timesync_requests`` were sent.
        signed, unsigned, bad_signature: the vehicle's frames that were validly signed, unsigned, and signed but
            not with our key (or replayed).
        params: parameter name -> value (int for INT32) as PX4 answered; a name PX4 did not answer is absent.
        param_types: parameter name -> MAV_PARAM_TYPE of the answer.
        battery_pct: remaining charge [%] (SYS_STATUS / BATTERY_STATUS), -1 when PX4 does not know, None unseen.
        battery_v: battery voltage [V], None unseen.
        estimate_p: PX4's local position [m, NED] (median over the observation), None unseen.
        estimate_rpy: PX4's attitude, roll, pitch, yaw [rad], None unseen.
        estimate_source: the message the estimate came from (LOCAL_POSITION_NED or ODOMETRY).
        error: why the endpoint could not be used ('' when it could).
    """

    vehicle: int
    endpoint: str
    heartbeats: Mapping[tuple[int, int], tuple[int, int]] = field(default_factory=dict)
    sw_version: int | None = None
    frames: int = 0
    missing: int = 0
    round_trips: tuple[float, ...] = ()
    timesync_requests: int = 0
    signed: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    params: Mapping[str, float | int] = field(default_factory=dict)
    param_types: Mapping[str, int] = field(default_factory=dict)
    battery_pct: int | None = None
    battery_v: float | None = None
    estimate_p: tuple[float, float, float] | None = None
    estimate_rpy: tuple[float, float, float] | None = None
    estimate_source: str = ""
    error: str = ""


@dataclass(frozen=True)
class MocapObservation:
    """What one vehicle's two motion-capture topics showed.

    Attributes:
        vehicle: vehicle id.
        pose_topic, twist_topic: the topic names.
        pose_count, twist_count: samples received.
        pose_hz, twist_hz: rates from the sample stamps [Hz], NaN with fewer than two samples.
        age_median_s, age_max_s: reception time minus stamp of the pose samples [s].
        jitter_s: spread of the pose stamp intervals [s]: the median of their distance to the median interval.
        nonfinite: samples (pose or twist) with a NaN or infinite value.
        bad_quaternions: pose samples whose quaternion is not of unit length.
        p: median position [m, NED], None without samples.
        rpy: median roll, pitch, yaw [rad] of the pose samples, None without samples.
        pose_publishers, twist_publishers: publishers of the two topics (two bridges, or a forgotten mock, both
            publishing one vehicle mix two streams).
    """

    vehicle: int
    pose_topic: str = ""
    twist_topic: str = ""
    pose_count: int = 0
    twist_count: int = 0
    pose_hz: float = math.nan
    twist_hz: float = math.nan
    age_median_s: float = math.nan
    age_max_s: float = math.nan
    jitter_s: float = math.nan
    nonfinite: int = 0
    bad_quaternions: int = 0
    p: tuple[float, float, float] | None = None
    rpy: tuple[float, float, float] | None = None
    pose_publishers: int = 1
    twist_publishers: int = 1


# ------------------------------------------------------------------------------------------------ PX4 parameters

Params = Mapping[str, float | int]


@dataclass(frozen=True)
class ParamRule:
    """What preflight wants of one PX4 parameter (docs/hardware.md, PX4 parameter table).

    Attributes:
        name: PX4's parameter name.
        param_type: PX4's type (MAV_PARAM_TYPE: INT32 6, REAL32 9).
        px4_default: PX4's default (main, 2026).
        wanted: the value wanted, as shown.
        why: why it matters.
        judge: (value, every parameter read, settings) -> (status, note); the note is added to the row's seen text.
        labels: enum value -> PX4's name for it.
        unit: the value's unit as shown ('' for enums, bitmasks and normalised values).
    """

    name: str
    param_type: int
    px4_default: float | int
    wanted: str
    why: str
    judge: Callable[[float | int, Params, PreflightSettings, int], tuple[str, str]]
    labels: Mapping[int, str] = field(default_factory=dict)
    unit: str = ""


OBL_ACT_LABELS = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
                  7: "Disarm"}
DLL_ACT_LABELS = {0: "Disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
RCL_ACT_LABELS = {1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm", 7: "Hold (no failsafe)"}
RC_IN_LABELS = {0: "RC only", 1: "MAVLink only", 2: "RC or MAVLink with fallback", 3: "RC or MAVLink keep first",
                4: "Disable manual control", 5: "Prio: RC > MAVL 1 > MAVL 2", 6: "Prio: MAVL 1 > MAVL 2 > RC",
                7: "Prio: RC > MAVL 2 > MAVL 1", 8: "Prio: MAVL 2 > MAVL 1 > RC"}
HGT_REF_LABELS = {0: "Barometric pressure", 1: "GNSS", 2: "Range sensor", 3: "Vision"}
ARM_WO_GPS_LABELS = {0: "Deny arming", 1: "Allow arming (with warning)", 2: "Allow arming (no warning)"}
EV_CTRL_BITS = {0: "horizontal position", 1: "vertical position", 2: "3D velocity", 3: "yaw"}
RC_DISABLED = 4  # COM_RC_IN_MODE: no manual control source at all


def ceiling_altitude(settings: PreflightSettings) -> float:
    """The arena's ceiling as an altitude above the floor [m]: the geofence's top (its lowest NED z)."""
    return -float(settings.geofence_min[2])


def _offboard_loss(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    v = int(v)
    if v == 4:
        return PASS, ""
    if v == 3:
        alt = p.get("RTL_RETURN_ALT")
        if alt is None:
            return WARN, "RTL_RETURN_ALT unknown"
        if float(alt) < ceiling_altitude(s):
            return PASS, f"RTL_RETURN_ALT {float(alt):g} m < ceiling {ceiling_altitude(s):g} m"
        return FAIL, f"RTL_RETURN_ALT {float(alt):g} m >= ceiling {ceiling_altitude(s):g} m"
    if v in (0, 1, 2):
        return FAIL, "needs manual control: headless PX4 falls back along its failsafe chain"
    return WARN, ""


def _offboard_timeout(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    v = float(v)
    if 0.2 <= v <= 1.0:
        return PASS, ""
    if v > 3.0:
        return FAIL, ""
    return WARN, "a WiFi hiccup trips it" if v < 0.2 else ""


def _gcs_loss_time(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    if int(p.get("NAV_DLL_ACT", 0)) == 0:
        return PASS, "NAV_DLL_ACT disabled"
    return (PASS, "") if 5 <= int(v) <= 300 else (WARN, "outside PX4's range 5 .. 300 s")


def _gcs_loss_action(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    return (PASS, "") if int(v) == 0 else (WARN, "")


def _rc_mode(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    return (PASS, "") if int(v) == RC_DISABLED else (WARN, "arming needs an RC")


def _rc_loss(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    if int(p.get("COM_RC_IN_MODE", RC_DISABLED)) == RC_DISABLED:
        return PASS, "manual control disabled"
    return (PASS, "") if int(v) in (1, 3, 7) else (WARN, "")


def _ev_ctrl(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    v = int(v)
    missing = [EV_CTRL_BITS[b] for b in (0, 1, 3) if not v >> b & 1]
    if not v & 1 or not v & 2:
        return FAIL, "no " + ", ".join(missing)
    return (PASS, "") if v & 8 else (WARN, "no yaw: heading from the magnetometer")


def _hgt_ref(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    return (PASS, "") if int(v) == 3 else (WARN, "")


def _arm_wo_gps(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    return (FAIL, "") if int(v) == 0 else (PASS, "")


def _hover(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    want = s.hover_thrust.get(k)
    if want is None or not math.isfinite(want):
        return WARN, "no thrust curve to compare with"
    d = abs(float(v) - want)
    note = f"curve gives {want:.3f}, off by {d:.3f}"
    if d <= HOVER_THRUST_WARN:
        return PASS, note
    return (WARN if d <= HOVER_THRUST_FAIL else FAIL), note


def _return_alt(v: float | int, p: Params, s: PreflightSettings, k: int) -> tuple[str, str]:
    ceiling = ceiling_altitude(s)
    return (PASS, "") if float(v) < ceiling else (WARN, f"ceiling {ceiling:g} m")


INT32, REAL32 = MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
PARAM_RULES: tuple[ParamRule, ...] = (
    ParamRule("COM_OF_LOSS_T", REAL32, 1.0, "0.2 .. 1.0 s",
              "after the ground link stops, PX4 flies the last body-rate setpoint this long before its failsafe",
              _offboard_timeout, unit="s"),
    ParamRule("COM_OBL_RC_ACT", INT32, 0, "4 (Land); 3 (Return) if RTL_RETURN_ALT is under the ceiling",
              "offboard-loss failsafe; Position/Altitude/Stabilized need an RC, Return climbs to RTL_RETURN_ALT",
              _offboard_loss, OBL_ACT_LABELS),
    ParamRule("RTL_RETURN_ALT", REAL32, 60.0, "below the geofence top",
              "every Return (failsafe or command) climbs to this height above home first", _return_alt, unit="m"),
    ParamRule("COM_DL_LOSS_T", INT32, 10, "5 .. 300 s (only used with NAV_DLL_ACT)",
              "time without a ground station heartbeat before NAV_DLL_ACT", _gcs_loss_time, unit="s"),
    ParamRule("NAV_DLL_ACT", INT32, 0, "0 (Disabled)",
              "a ground station (QGC on a radio) that drops out must not land one vehicle of the formation; the "
              "offboard stream is watched by COM_OF_LOSS_T", _gcs_loss_action, DLL_ACT_LABELS),
    ParamRule("COM_RC_IN_MODE", INT32, 3, "4 (Disable manual control)",
              "without an RC in the arena: no RC arming checks and no RC-loss failsafe (keep an RC mode for a "
              "safety pilot)", _rc_mode, RC_IN_LABELS),
    ParamRule("NAV_RCL_ACT", INT32, 2, "3 (Land) or Hold; any with manual control disabled",
              "the RC-loss failsafe; Return climbs to RTL_RETURN_ALT", _rc_loss, RCL_ACT_LABELS),
    ParamRule("EKF2_EV_CTRL", INT32, 0, "11 or 15 (bits: horizontal, vertical position, yaw)",
              "EKF2 fuses the motion capture only with these bits; without a position estimate PX4 refuses "
              "take-off, hold and landing", _ev_ctrl),
    ParamRule("EKF2_HGT_REF", INT32, 1, "3 (Vision)",
              "the height the EKF converges to; barometer and GNSS drift indoors", _hgt_ref, HGT_REF_LABELS),
    ParamRule("COM_ARM_WO_GPS", INT32, 1, "1 or 2 (allow arming without GNSS)",
              "an arena has no GNSS: 0 refuses to arm", _arm_wo_gps, ARM_WO_GPS_LABELS),
    ParamRule("MPC_THR_HOVER", REAL32, 0.5, f"the thrust curve's hover command +- {HOVER_THRUST_WARN:g}",
              "PX4 flies take-off, hold and landing on it; far from the experiment's curve, one of the two is "
              "wrong (the law turns its Newtons into PX4's thrust with the curve)", _hover),
)
PARAM_NAMES: tuple[str, ...] = tuple(r.name for r in PARAM_RULES)


def _shown(rule: ParamRule, value: float | int) -> str:
    unit = f" {rule.unit}" if rule.unit else ""
    if rule.param_type == INT32:
        label = rule.labels.get(int(value))
        if rule.name == "EKF2_EV_CTRL":
            bits = [EV_CTRL_BITS[b] for b in EV_CTRL_BITS if int(value) >> b & 1]
            label = " + ".join(bits) if bits else "none"
        return f"{int(value)}{unit}" + (f" ({label})" if label else "")
    return f"{float(value):.4g}{unit}"


def param_rows(obs: LinkObservation, s: PreflightSettings) -> list[Row]:
    """One row per :data:`PARAM_RULES` entry: a parameter PX4 did not answer FAILs (preflight cannot vouch for it)."""
    k = str(obs.vehicle)
    rows = []
    for rule in PARAM_RULES:
        if rule.name not in obs.params:
            rows.append(Row(rule.name, k, FAIL, "no answer", rule.wanted,
                            "PARAM_REQUEST_READ got no PARAM_VALUE: " + rule.why))
            continue
        value = obs.params[rule.name]
        status, note = rule.judge(value, obs.params, s, obs.vehicle)
        ptype = obs.param_types.get(rule.name, rule.param_type)
        if ptype != rule.param_type:
            status, note = FAIL, f"type {ptype}, PX4's is {rule.param_type}"
        seen = _shown(rule, value) + (f"; {note}" if note else "")
        rows.append(Row(rule.name, k, status, seen, rule.wanted, rule.why))
    return rows


# ------------------------------------------------------------------------------------------------ the link


def _version_tuple(sw: int) -> tuple[int, int]:
    return (sw >> 24) & 0xFF, (sw >> 16) & 0xFF


def link_rows(obs: LinkObservation, s: PreflightSettings) -> list[Row]:
    """Heartbeat and system id, autopilot and version, packet loss, round trip, signing."""
    k = obs.vehicle
    v = str(k)
    rows: list[Row] = []
    if obs.error:
        return [Row("endpoint", v, FAIL, obs.error, obs.endpoint, "the controllers use this endpoint")]
    own = obs.heartbeats.get((k, px4.MAV_COMP_ID_AUTOPILOT1))
    others = sorted(sysid for sysid, comp in obs.heartbeats if sysid != k and comp == px4.MAV_COMP_ID_AUTOPILOT1)
    if own is None:
        seen = f"heard system(s) {others} instead" if others else "no HEARTBEAT"
        rows.append(Row("heartbeat", v, FAIL, seen, f"system {k} component 1 on {obs.endpoint}",
                        "MAV_SYS_ID must be the vehicle id: the link ignores every other system"))
        return rows
    extra = f"; also system(s) {others}" if others else ""
    rows.append(Row("heartbeat", v, WARN if others else PASS, f"system {k}{extra}",
                    f"system {k} component 1", "MAV_SYS_ID must be the vehicle id: the link ignores every other "
                    "system; two vehicles on one endpoint answer each other's commands"))
    autopilot, mav_type = own
    ok = autopilot == px4.MAV_AUTOPILOT_PX4 and mav_type == px4.MAV_TYPE_QUADROTOR
    rows.append(Row("autopilot", v, PASS if ok else FAIL, f"autopilot {autopilot}, type {mav_type}",
                    f"autopilot {px4.MAV_AUTOPILOT_PX4} (PX4), type {px4.MAV_TYPE_QUADROTOR} (quadrotor)",
                    "modes, arming and failsafes follow PX4's rules (docs/px4.md)"))
    oldest = f">= v{MIN_PX4_VERSION[0]}.{MIN_PX4_VERSION[1]}"
    if obs.sw_version is None:
        rows.append(Row("PX4 version", v, WARN, "no AUTOPILOT_VERSION", oldest,
                        "docs/px4.md describes PX4 v1.14 and later"))
    else:
        new = _version_tuple(obs.sw_version) >= MIN_PX4_VERSION
        rows.append(Row("PX4 version", v, PASS if new else WARN, px4.decode_sw_version(obs.sw_version), oldest,
                        "docs/px4.md describes PX4 v1.14 and later"))
    total = obs.frames + obs.missing
    loss = obs.missing / total if total else math.nan
    level = PACKET_LOSS_BAND.level(loss) if total >= 20 else None
    rows.append(Row("packet loss", v, level or WARN,
                    f"{PACKET_LOSS_BAND.show(loss)} ({obs.missing} of {total} frames)" if total else "no frames",
                    PACKET_LOSS_BAND.wanted(), PACKET_LOSS_BAND.why))
    rtt = sorted(obs.round_trips)
    if not rtt:
        rows.append(Row("round trip", v, FAIL, f"no TIMESYNC answer to {obs.timesync_requests} requests",
                        ROUND_TRIP_BAND.wanted(), "PX4 answers TIMESYNC; silence means nothing reaches it"))
    else:
        med = rtt[len(rtt) // 2]
        rows.append(Row("round trip", v, ROUND_TRIP_BAND.level(med) or WARN,
                        f"median {ROUND_TRIP_BAND.show(med)}, max {ROUND_TRIP_BAND.show(rtt[-1])} "
                        f"({len(rtt)}/{obs.timesync_requests} answered)", ROUND_TRIP_BAND.wanted(),
                        ROUND_TRIP_BAND.why))
    rows.append(_signing_row(obs, s))
    return rows


def _signing_row(obs: LinkObservation, s: PreflightSettings) -> Row:
    v = str(obs.vehicle)
    seen = f"{obs.signed} signed, {obs.unsigned} unsigned, {obs.bad_signature} with another key"
    why = "a vehicle and its link must agree: with different keys every command is dropped (docs/px4.md section 12)"
    if s.signing:
        ok = obs.signed > 0 and obs.unsigned == 0 and obs.bad_signature == 0
        return Row("signing", v, PASS if ok else FAIL, seen, "every frame signed with the experiment's key", why)
    ok = obs.signed == 0 and obs.bad_signature == 0
    return Row("signing", v, PASS if ok else FAIL, seen, "unsigned (no signing_key_file)", why)


def battery_row(obs: LinkObservation, s: PreflightSettings) -> Row:
    """The battery's remaining charge against ``min_battery_pct``."""
    v = str(obs.vehicle)
    wanted = f">= {s.min_battery_pct:g} %"
    why = "a formation flight lands only when every vehicle has finished; a weak battery sags under load"
    volts = "" if obs.battery_v is None else f", {obs.battery_v:.2f} V"
    if obs.battery_pct is None:
        return Row("battery", v, FAIL, "no SYS_STATUS or BATTERY_STATUS", wanted, why)
    if obs.battery_pct < 0:
        return Row("battery", v, WARN, "PX4 does not know the charge" + volts, wanted, why)
    status = PASS if obs.battery_pct >= s.min_battery_pct else FAIL
    return Row("battery", v, status, f"{obs.battery_pct} %{volts}", wanted, why)


# ------------------------------------------------------------------------------------------------ motion capture


def _angle_deg(a: float) -> float:
    """|a| wrapped to [0, 180] degrees (a [rad])."""
    return abs(math.degrees(math.atan2(math.sin(a), math.cos(a))))


def median_angles(angles: Sequence[tuple[float, float, float]]) -> tuple[float, float, float]:
    """Per axis, the median of angles [rad] taken around their circular mean (no wrap-around at +-pi)."""
    out = []
    for axis in zip(*angles, strict=True):
        mean = math.atan2(sum(math.sin(a) for a in axis), sum(math.cos(a) for a in axis))
        offsets = [math.atan2(math.sin(a - mean), math.cos(a - mean)) for a in axis]
        out.append(mean + statistics.median(offsets))
    return out[0], out[1], out[2]


def estimate_row(link: LinkObservation, mocap: MocapObservation) -> Row:
    """PX4's local position and attitude against the motion capture (the vehicle at rest)."""
    v = str(link.vehicle)
    wanted = f"within {ESTIMATE_POSITION_WARN_M * 100:g} cm and {ESTIMATE_ANGLE_WARN_DEG:g} deg"
    why = ("PX4 flies take-off, hold, landing and failsafes on its own estimate: it must be the motion capture, in "
           "the same frame (a flipped axis or a wrong frame shows here)")
    if link.estimate_p is None or mocap.p is None:
        what = "no PX4 estimate (LOCAL_POSITION_NED / ODOMETRY)" if link.estimate_p is None else "no motion capture"
        return Row("estimator agreement", v, FAIL, what, wanted, why)
    d = math.dist(link.estimate_p, mocap.p)
    angles = []
    if link.estimate_rpy is not None and mocap.rpy is not None:
        angles = [_angle_deg(a - b) for a, b in zip(link.estimate_rpy, mocap.rpy, strict=True)]
    worst_angle = max(angles, default=0.0)
    seen = f"{d * 100:.1f} cm" + (f", roll/pitch/yaw {angles[0]:.1f}/{angles[1]:.1f}/{angles[2]:.1f} deg"
                                  if angles else ", no PX4 attitude") + f" ({link.estimate_source})"
    if d > ESTIMATE_POSITION_FAIL_M or worst_angle > ESTIMATE_ANGLE_FAIL_DEG:
        status = FAIL
    elif d > ESTIMATE_POSITION_WARN_M or worst_angle > ESTIMATE_ANGLE_WARN_DEG or not angles:
        status = WARN
    else:
        status = PASS
    return Row("estimator agreement", v, status, seen, wanted, why)


def mocap_rows(m: MocapObservation, s: PreflightSettings) -> list[Row]:
    """Topics present, rate, age, jitter, finite values and unit quaternions, on the floor at its start point,
    inside the geofence."""
    v = str(m.vehicle)
    rows: list[Row] = []
    topics_ok = m.pose_count > 0 and m.twist_count > 0
    one_each = m.pose_publishers == 1 and m.twist_publishers == 1
    seen = f"{m.pose_count} poses, {m.twist_count} twists"
    if not one_each:
        seen += f"; {m.pose_publishers} pose and {m.twist_publishers} twist publishers"
    rows.append(Row("mocap topics", v, PASS if topics_ok and one_each else FAIL, seen,
                    f"both of {m.pose_topic} and {m.twist_topic}, one publisher each",
                    "the law needs the pose (bearings, attitude) and the twist (relative velocities); two "
                    "publishers of one vehicle mix two streams"))
    if m.pose_count == 0:
        return rows
    band = mocap_rate_band(s.mocap_hz)
    levels = [lv for lv in (band.level(m.pose_hz), band.level(m.twist_hz) if m.twist_count else None) if lv]
    rows.append(Row("mocap rate", v, worst(levels) if levels else FAIL,
                    f"pose {band.show(m.pose_hz)}, twist {band.show(m.twist_hz)}",
                    f"{band.wanted()} (80-120 % of rates.mocap_hz {s.mocap_hz:g})", band.why))
    age = mocap_age_band(s.staleness_s)
    rows.append(Row("mocap age", v, age.level(m.age_median_s) or WARN,
                    f"median {age.show(m.age_median_s)}, max {age.show(m.age_max_s)}", age.wanted(),
                    age.why + " (a bridge on another computer needs synchronised clocks)"))
    period = 1.0 / s.mocap_hz
    jitter_ok = math.isfinite(m.jitter_s) and m.jitter_s <= JITTER_WARN * period
    rows.append(Row("mocap jitter", v, PASS if jitter_ok else WARN, f"{m.jitter_s * 1e3:.2f} ms (median |dt - dt50|)",
                    f"<= {JITTER_WARN * period * 1e3:.2g} ms ({JITTER_WARN * 100:g} % of the period)",
                    "uneven samples make uneven relative velocities and bearings"))
    bad = m.nonfinite + m.bad_quaternions
    rows.append(Row("mocap values", v, PASS if bad == 0 else FAIL,
                    f"{m.nonfinite} non-finite, {m.bad_quaternions} non-unit quaternions",
                    "finite values, unit quaternions", "a lost rigid body often shows as NaN or a zero quaternion"))
    if m.p is None:
        return rows
    rows.append(_start_row(m, s))
    lo, hi = s.geofence_min, s.geofence_max
    inside = all(a <= x <= b for x, a, b in zip(m.p, lo, hi, strict=True))
    rows.append(Row("inside geofence", v, PASS if inside else FAIL, _xyz(m.p),
                    f"{_xyz(lo)} .. {_xyz(hi)}", "the mission refuses to fly outside the geofence"))
    return rows


def _xyz(p: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.2f}" for x in p) + "] m"


def _start_row(m: MocapObservation, s: PreflightSettings) -> Row:
    assert m.p is not None
    v = str(m.vehicle)
    x, y = s.start_xy.get(m.vehicle, (math.nan, math.nan))
    d = math.hypot(m.p[0] - x, m.p[1] - y)
    alt = -m.p[2]
    notes = [f"{d:.2f} m from [{x:.2f}, {y:.2f}], altitude {alt:.2f} m"]
    status = PASS
    if not math.isfinite(d) or d > SPAWN_FAIL_M or abs(alt) > 3 * FLOOR_TOLERANCE_M:
        status = FAIL
    elif d > SPAWN_WARN_M or abs(alt) > FLOOR_TOLERANCE_M:
        status = WARN
    yaw = s.yaw_deg.get(m.vehicle)
    if m.rpy is not None and yaw is not None:
        dyaw = _angle_deg(m.rpy[2] - math.radians(yaw))
        notes.append(f"heading {math.degrees(m.rpy[2]):.0f} deg")
        if dyaw > HEADING_WARN_DEG and status == PASS:
            status = WARN
    wanted = (f"within {SPAWN_WARN_M:g} m of its start, on the floor (|altitude| <= {FLOOR_TOLERANCE_M:g} m), "
              f"heading yaw_deg {yaw if yaw is not None else 0:g} +- {HEADING_WARN_DEG:g} deg")
    return Row("on the floor at its start", v, status, "; ".join(notes), wanted,
               "the take-off starts from here; far off means another rigid body, swapped ids or a mirrored axis")


def pair_rows(mocap: Sequence[MocapObservation], s: PreflightSettings) -> list[Row]:
    """Every pair of vehicles farther apart than the collision radius (and the experiment's start separation)."""
    rows = []
    seen = [m for m in mocap if m.p is not None]
    for a_i, a in enumerate(seen):
        for b in seen[a_i + 1:]:
            assert a.p is not None and b.p is not None
            d = math.dist(a.p, b.p)
            status = FAIL if d <= s.collision_r else WARN if d < s.min_separation_m else PASS
            rows.append(Row("pair distance", f"{a.vehicle}-{b.vehicle}", status, f"{d:.2f} m",
                            f"> {s.min_separation_m:g} m (collision.r {s.collision_r:g} m)",
                            "two vehicles closer than collision.r touch; the collision term needs room to act"))
    return rows


# ------------------------------------------------------------------------------------------------ the whole table


def evaluate(settings: PreflightSettings, links: Mapping[int, LinkObservation],
             mocap: Mapping[int, MocapObservation]) -> list[Row]:
    """Every check of every vehicle, in id order, then the pairs."""
    rows: list[Row] = []
    for k in settings.ids:
        link = links.get(k, LinkObservation(k, "", error="not observed"))
        m = mocap.get(k, MocapObservation(k))
        rows += link_rows(link, settings)
        if not link.error and (k, px4.MAV_COMP_ID_AUTOPILOT1) in link.heartbeats:
            rows += param_rows(link, settings)
            rows.append(battery_row(link, settings))
            rows.append(estimate_row(link, m))
        rows += mocap_rows(m, settings)
    rows += pair_rows([mocap[k] for k in settings.ids if k in mocap], settings)
    return rows


def exit_code(rows: Sequence[Row]) -> int:
    """0 when nothing failed, 1 when something did."""
    return EXIT_FAILED if any(r.status == FAIL for r in rows) else EXIT_OK


def render(rows: Sequence[Row]) -> str:
    """The table as text: one line per row (check, vehicle, status, seen, wanted, why), then a count per status."""
    head = ("check", "vehicle", "status", "seen", "wanted", "why")
    cells = [head] + [(r.check, r.vehicle, r.status, r.seen, r.wanted, r.why) for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(5)]
    lines = []
    for c in cells:
        lines.append("  ".join(c[i].ljust(widths[i]) for i in range(5)) + "  " + c[5])
    lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 3)
    counts = {lv: sum(r.status == lv for r in rows) for lv in (PASS, WARN, FAIL)}
    lines.append(f"preflight: {counts[PASS]} PASS, {counts[WARN]} WARN, {counts[FAIL]} FAIL")
    return "\n".join(lines)


__all__ = [
    "EXIT_FAILED", "EXIT_INPUT", "EXIT_OK", "FAIL", "PARAM_NAMES", "PARAM_RULES", "PASS", "WARN", "Band",
    "LinkObservation", "MocapObservation", "ParamRule", "PreflightSettings", "Row", "evaluate", "exit_code",
    "render",
]
