"""Fuzz tests of every MAVLink handler, without sockets: the mock autopilot (MockVehicleCore / MockAutopilot) and
the vehicle link (VehicleLink.feed, LinkSession, MavlinkCodec).

Bounded (a few thousand frames, about 5 s in all) and seeded (``BPE_FUZZ_SEED``, default 0; ``BPE_FUZZ_SCALE``
multiplies the number of cases for a long run). A test passes only with

* zero exceptions: none raised, and none caught by a handler's guard (the guards log "error handling ...",
  "cannot pack ...", "cannot build ..." on the mock and count ``handler_errors`` on the link: a swallowed exception
  is still a bug, only a survivable one);
* the object alive and answering: after the fuzz a valid command is acknowledged and telemetry still flows (mock),
  a vehicle HEARTBEAT is still taken (link);
* the vehicle's state unchanged by what it must ignore: frames without a well-formed message, messages for other
  systems or components, messages from other systems (link), messages that claim the receiver's own id;
* the physics safe whatever was accepted: the state finite, the thrust the physics flies finite and in [0, 1].
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from fuzzgen import (
    ALL_TYPES,
    FLOAT_EXTREMES,
    case_rng,
    cases,
    corrupt,
    extreme_message,
    frame,
    pick,
    random_bytes,
    reproducer,
)
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import MavlinkCodec, parse_datagram, well_formed
from bpe_quadrotor_ros.mavlink.link import VehicleLink
from bpe_quadrotor_ros.mock.autopilot import MockAutopilot
from bpe_quadrotor_ros.mock.vehicle_core import MockVehicleCore, VehicleSpec

pytestmark = pytest.mark.unit

SYSID = 3
LINK = (SYSID, px4.MAV_COMP_ID_ONBOARD_COMPUTER)  # the vehicle link's ids (an onboard computer of system k)
OTHERS = (1, 2, 4, 200, 254, 255, 0)  # other systems (0 and 255: broadcast / a GCS)
NAN = math.nan
DT = 0.02  # [s] between the client's setpoints while the fuzz runs (50 Hz)

# Messages the mock acts on; all of them carry a target.
STATEFUL = ("COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED", "SET_MODE",
            "PARAM_SET")
HANDLED = (*STATEFUL, "TIMESYNC", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST")
# Every command the mock answers (docs/px4.md section 6), plus a few it must refuse.
COMMANDS = (px4.MAV_CMD_DO_SET_MODE, px4.MAV_CMD_COMPONENT_ARM_DISARM, px4.MAV_CMD_NAV_TAKEOFF, px4.MAV_CMD_NAV_LAND,
            px4.MAV_CMD_NAV_RETURN_TO_LAUNCH, 185, px4.MAV_CMD_SET_MESSAGE_INTERVAL, px4.MAV_CMD_GET_MESSAGE_INTERVAL,
            px4.MAV_CMD_REQUEST_MESSAGE, px4.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 410, 519, 0, 246, 65535)
GUARD_CAUSES = ("error handling", "cannot pack", "cannot build")
TYPES = {c.msgname: c for c in ALL_TYPES}


# ------------------------------------------------------------------------------------------------ the mock side

class Rig:
    """A mock vehicle core stepped by hand, and the vehicle link's client ids talking to it."""

    def __init__(self) -> None:
        self.core = MockVehicleCore(VehicleSpec(SYSID, initial_position=(1.0, -2.0, 0.0)), 0.0)
        self.ap: MockAutopilot = self.core.autopilot
        self.cli = mavlink2.MAVLink(None, srcSystem=LINK[0], srcComponent=LINK[1])
        self.t = 0.0
        self.rx: list[Any] = []

    def step(self, msgs: list[Any] = ()) -> None:  # type: ignore[assignment]
        self.t += DT
        out = self.core.step(self.t, msgs)
        for f in out.frames:
            self.rx.extend(parse_datagram(f))

    def send(self, msg: Any) -> None:
        self.step(parse_datagram(msg.pack(self.cli)))

    def command(self, cmd: int, *p: float) -> int | None:
        params = list(p) + [NAN] * (7 - len(p))
        n = len(self.rx)
        self.send(self.cli.command_long_encode(SYSID, 1, cmd, 0, *params))
        acks = [m.result for m in self.rx[n:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        return acks[-1] if acks else None

    def hover(self) -> None:
        thrust = self.core.model.hover_throttle
        self.send(self.cli.set_attitude_target_encode(0, SYSID, 1, px4.RATES_THRUST_TYPE_MASK, [1.0, 0, 0, 0],
                                                      0.0, 0.0, 0.0, thrust))

    def fly_offboard(self) -> None:
        """Arm, take off to 2.5 m, stream hover setpoints, switch to OFFBOARD (as the vehicle link does)."""
        assert self.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == px4.MAV_RESULT_ACCEPTED
        assert self.command(px4.MAV_CMD_NAV_TAKEOFF) == px4.MAV_RESULT_ACCEPTED
        for _ in range(600):
            self.step()
            if self.ap.nav.name == "HOLD" and not self.ap.landed():
                break
        for _ in range(30):
            self.hover()
        assert self.command(px4.MAV_CMD_DO_SET_MODE, 1.0, 6.0) == px4.MAV_RESULT_ACCEPTED
        self.hover()
        assert self.ap.nav.name == "OFFBOARD" and self.ap.armed


def snapshot(ap: MockAutopilot) -> str:
    """Everything a message may change in the autopilot (repr: NaN-safe equality)."""
    return repr((ap.armed, ap.intention.name, ap.nav.name, ap.failsafe, ap.params, sorted(ap._interval.items()),
                 ap._last_ocm, ap._ocm_rates_only, repr(ap._offboard_sp), ap._att_target, ap._takeoff_z,
                 ap._hold_p.tolist(), ap._hold_yaw, ap._hold_ground, ap.home.tolist(), ap._takeoff_xy.tolist(),
                 ap._rtl_phase, ap._rtl_z, ap._entry_p.tolist(), ap._arm_time, ap._taken_off))


def guarded(ap: MockAutopilot) -> list[str]:
    """Causes the autopilot's guards logged: each is an exception a peer's message raised."""
    return [m for m in ap.log.messages if m.startswith(GUARD_CAUSES)]


def must_ignore(msg: Any) -> str:
    """Why the mock must ignore ``msg`` entirely ('' if it may act on it)."""
    kind = msg.get_type()
    if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
        return "not a well-formed message"
    if (msg.get_srcSystem(), msg.get_srcComponent()) == (SYSID, 1):
        return "claims the autopilot's own ids"
    if kind not in STATEFUL:
        return f"{kind} does not change the vehicle"
    tsys = msg.target_system
    tcomp = getattr(msg, "target_component", 0)
    if kind in ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET") and tsys != SYSID:
        return f"{kind} for system {tsys}"
    if tsys not in (0, SYSID):
        return f"for system {tsys}"
    if tcomp not in (0, 1):
        return f"for component {tcomp}"
    return ""


def answerable(msg: Any, reason: str) -> bool | None:
    """False: an ignored ``msg`` must get no reply; None: a reply is allowed (requests that change nothing)."""
    if reason.endswith("does not change the vehicle"):
        return None  # TIMESYNC, PARAM_REQUEST_*: answered by design (their own target rules apply)
    if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system == 0 and msg.command in (519, 520):
        return None  # capability requests may be broadcast (PX4 answers them)
    return False


def check_safe(rig: Rig, where: str) -> None:
    """The physics and what it flies stay finite and bounded."""
    m = rig.core.model
    assert np.all(np.isfinite(m.p)) and np.all(np.isfinite(m.v)) and np.all(np.isfinite(m.R)), where
    sp = rig.ap.setpoint(rig.t)
    thrust = getattr(sp, "thrust", 0.0)
    assert math.isfinite(thrust) and 0.0 <= thrust <= 1.0, f"{where}: setpoint {sp!r}"
    assert guarded(rig.ap) == [], f"{where}: exceptions caught by the guards: {guarded(rig.ap)}"


def hostile_message(rng: np.random.Generator) -> Any:
    """A message of a handled type (or, one time in four, of any type), every field extreme, aimed at this vehicle,
    at another system or at another component."""
    cls = TYPES[pick(rng, HANDLED)] if rng.random() < 0.75 else pick(rng, ALL_TYPES)
    fixed: dict[str, Any] = {}
    names = cls.fieldnames
    if "target_system" in names:
        fixed["target_system"] = pick(rng, (SYSID, SYSID, SYSID, 0, *OTHERS))
    if "target_component" in names:
        fixed["target_component"] = pick(rng, (1, 1, 0, 190, 191, 250))
    if cls.msgname in ("COMMAND_LONG", "COMMAND_INT"):
        fixed["command"] = pick(rng, COMMANDS)
    if cls.msgname in ("PARAM_SET", "PARAM_REQUEST_READ") and rng.random() < 0.7:
        fixed["param_id"] = pick(rng, (b"COM_OF_LOSS_T", b"COM_OBL_RC_ACT", b"MIS_TAKEOFF_ALT", b"COM_DISARM_LAND",
                                       b"COM_DISARM_PRFLT", b"RTL_RETURN_ALT", b"MPC_LAND_SPEED", b"NAV_DLL_ACT"))
    return extreme_message(rng, cls, **fixed)


def source(rng: np.random.Generator) -> tuple[int, int]:
    return pick(rng, (LINK, LINK, (245, 190), (SYSID, 1), (pick(rng, OTHERS), 1), (0, 0)))


def fuzz_autopilot(rig: Rig, test: str, n: int, streaming: bool) -> dict[str, int]:
    """Feed ``n`` hostile datagrams; every 5th step the client's valid stream goes on (when ``streaming``)."""
    seen = {"ignored": 0, "acted": 0, "junk": 0}
    valid = [frame(hostile_message(case_rng(test, 10**6 + k)), LINK) for k in range(1, 9)]
    for case in cases(n):
        rng = case_rng(test, case)
        where = reproducer(test, case)
        kind = int(rng.integers(4))
        if kind == 0:
            data = random_bytes(rng)
        elif kind == 1:
            data = corrupt(rng, pick(rng, valid), pick(rng, valid))
        else:
            data = frame(hostile_message(rng), source(rng), int(rng.integers(256)), mavlink1=bool(rng.random() < 0.2))
        msgs = parse_datagram(data)
        if not well_formed(msgs):
            seen["junk"] += 1
        for msg in msgs:
            reason = must_ignore(msg)
            before = snapshot(rig.ap)
            replies = rig.ap.pack(rig.ap.handle(msg, rig.t))
            if reason:
                seen["ignored"] += 1
                assert snapshot(rig.ap) == before, f"{where}: {msg} changed the vehicle ({reason})"
                if answerable(msg, reason) is False:
                    assert replies == [], f"{where}: {msg} was answered ({reason})"
            else:
                seen["acted"] += 1
            check_safe(rig, f"{where}: after {msg}")
        if case % 5 == 4:
            if streaming and rig.ap.nav.name == "OFFBOARD":
                rig.hover()
            else:
                rig.step()
            check_safe(rig, f"{where}: after a step")
    return seen


def bounded_log(rig: Rig) -> None:
    """Log causes stay few whatever arrives (one per kind of problem, never one per message id or value)."""
    causes = list(rig.ap.log.counts)
    assert not [c for c in causes if "UNKNOWN_" in c], [c for c in causes if "UNKNOWN_" in c][:5]
    assert len(causes) < len(ALL_TYPES) + 60, len(causes)


def answering(rig: Rig) -> None:
    """The mock still answers: telemetry flows and a command is acknowledged."""
    n = len(rig.rx)
    for _ in range(60):
        rig.step()
    kinds = {m.get_type() for m in rig.rx[n:]}
    assert "HEARTBEAT" in kinds, kinds
    assert rig.command(px4.MAV_CMD_REQUEST_MESSAGE, float(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == \
        px4.MAV_RESULT_ACCEPTED


def test_fuzz_autopilot_on_the_ground() -> None:
    rig = Rig()
    seen = fuzz_autopilot(rig, "ground", 1500, streaming=False)
    assert min(seen.values()) > 50, seen  # every class of input was exercised
    bounded_log(rig)
    answering(rig)


@pytest.mark.slow
def test_fuzz_autopilot_in_offboard() -> None:
    rig = Rig()
    rig.fly_offboard()
    seen = fuzz_autopilot(rig, "offboard", 1500, streaming=True)
    assert min(seen.values()) > 50, seen
    bounded_log(rig)
    answering(rig)


def test_foreign_and_corrupted_frames_leave_a_flying_vehicle_alone() -> None:
    """In OFFBOARD, the commands that would matter most (disarm, land, mode, param, setpoints), sent to other
    systems or components, from the autopilot's own ids, or with one corrupted byte: nothing changes, nothing is
    answered."""
    rig = Rig()
    rig.fly_offboard()
    rng = case_rng("foreign", 0)
    danger = [
        lambda t, c: rig.cli.command_long_encode(t, c, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, *[0.0] * 5),
        lambda t, c: rig.cli.command_long_encode(t, c, px4.MAV_CMD_NAV_LAND, 0, *[0.0] * 7),
        lambda t, c: rig.cli.command_long_encode(t, c, px4.MAV_CMD_DO_SET_MODE, 0, 1, 1, *[0.0] * 5),
        lambda t, c: rig.cli.command_long_encode(t, c, 185, 0, 1, *[0.0] * 6),
        lambda t, c: rig.cli.param_set_encode(t, c, b"COM_OF_LOSS_T", 3e38, 9),
        lambda t, c: rig.cli.set_attitude_target_encode(0, t, c, px4.RATES_THRUST_TYPE_MASK, [1, 0, 0, 0], 9, 9, 9, 1),
        lambda t, c: rig.cli.set_mode_encode(t, 1, px4.encode_custom_mode(px4.MAIN_MANUAL)),
    ]
    targets = [(t, 1) for t in (1, 2, 4, 255)] + [(SYSID, c) for c in (190, 191, 250)]
    for make in danger:
        for tsys, tcomp in targets:
            msg = make(tsys, tcomp)
            if msg.get_type() == "SET_MODE" and tcomp != 1:
                continue  # SET_MODE has no target component
            for data in (frame(msg, LINK), frame(make(SYSID, 1), (SYSID, 1)),
                         corrupt(np.random.default_rng(int(rng.integers(1 << 30))), frame(make(SYSID, 1), LINK))):
                msgs = parse_datagram(data)
                if any(not must_ignore(m) for m in msgs):
                    continue  # the corruption happened to leave a valid frame (a cut after it): not sent
                before = snapshot(rig.ap)
                replies = [r for m in msgs for r in rig.ap.handle(m, rig.t)]
                assert snapshot(rig.ap) == before and replies == [], f"{msgs} changed or answered"
        rig.hover()
    assert rig.ap.nav.name == "OFFBOARD" and rig.ap.armed and rig.ap.params.COM_OF_LOSS_T == 1.0
    check_safe(rig, "foreign")


def test_every_stream_interval_then_get_and_request() -> None:
    """SET_MESSAGE_INTERVAL of every extreme interval for every stream, then GET_MESSAGE_INTERVAL and
    REQUEST_MESSAGE of it, then a tick: every reply is packed (no guard catches anything), every request acked."""
    rig = Rig()
    streams = sorted(set(rig.ap._builders) | {0, 1, 65535, 65536})
    for mid in streams:
        for us in FLOAT_EXTREMES:
            for cmd, params in ((px4.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), us, 0.0, 0.0, 0.0, 0.0, 0.0)),
                                (px4.MAV_CMD_GET_MESSAGE_INTERVAL, (float(mid),)),
                                (px4.MAV_CMD_REQUEST_MESSAGE, (float(mid),))):
                assert rig.command(cmd, *params) is not None, f"command {cmd} {params} not acknowledged"
                check_safe(rig, f"command {cmd} {params}")
    answering(rig)


@pytest.mark.parametrize("value", [v for v in FLOAT_EXTREMES if not math.isfinite(v)] + [2.0, -1.0, 1e30])
def test_invalid_arm_and_parameter_values_change_nothing(value: float) -> None:
    """ARM_DISARM with param1 other than 0/1 and PARAM_SET of a non-finite or out-of-range value are refused."""
    rig = Rig()
    rig.fly_offboard()
    before = snapshot(rig.ap)
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, value, 21196.0) not in (px4.MAV_RESULT_ACCEPTED, None)
    for name in (b"COM_OF_LOSS_T", b"MIS_TAKEOFF_ALT", b"MPC_LAND_SPEED", b"RTL_RETURN_ALT", b"COM_DISARM_LAND"):
        if math.isfinite(value) and value > 0:
            continue  # a finite positive value is a valid setting
        rig.ap.handle(parse_datagram(rig.cli.param_set_encode(SYSID, 1, name, value, 9).pack(rig.cli))[0], rig.t)
    assert rig.ap.armed and rig.ap.nav.name == "OFFBOARD"
    assert rig.ap.params == rig.core.spec.px4 or math.isfinite(value)
    assert snapshot(rig.ap).split("Px4Params")[0] == before.split("Px4Params")[0]


# ------------------------------------------------------------------------------------------------ the link side

def link_state(link: VehicleLink) -> str:
    """Everything a vehicle message may change in the link."""
    s = link._session
    return repr((s.heartbeat, s.heartbeat_time, s.heartbeats_received, link._tel, link._landed_state,
                 list(s.statustexts), s._boot_ms, link.status, s._active, list(s._finishing)))


def link_hostile(rng: np.random.Generator) -> Any:
    """A message the link reads (or any type), every field extreme."""
    kinds = ("HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
             "EXTENDED_SYS_STATE", "SYS_STATUS", "ATTITUDE", "TIMESYNC", "SYSTEM_TIME")
    cls = TYPES[pick(rng, kinds)] if rng.random() < 0.8 else pick(rng, ALL_TYPES)
    fixed: dict[str, Any] = {}
    if "target_system" in cls.fieldnames:
        fixed["target_system"] = pick(rng, (SYSID, 0, 1, 255))
    if cls.msgname == "COMMAND_ACK" and rng.random() < 0.5:
        fixed["command"] = pick(rng, COMMANDS)
    return extreme_message(rng, cls, **fixed)


@pytest.mark.slow
def test_fuzz_vehicle_link() -> None:
    """VehicleLink.feed (codec, dispatch, LinkSession) with random, corrupted and extreme frames from the vehicle
    and from others; messages from other systems and junk change nothing; the link keeps taking the vehicle."""
    clock = [100.0]  # the link's clock stands still while a datagram is fed (ages in its state stay put)
    link = VehicleLink("udpin:127.0.0.1:1", SYSID, ArctanThrustCurve(), clock=lambda: clock[0])  # fed by hand
    vehicle = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    good_hb = vehicle.heartbeat_encode(2, 12, 1, px4.encode_custom_mode(4, 3), 3, 3).pack(vehicle)
    assert link.feed(good_hb)
    valid = [frame(link_hostile(case_rng("link", 10**6 + k)), (SYSID, 1)) for k in range(1, 9)]
    seen = {"foreign": 0, "vehicle": 0, "junk": 0}
    for case in cases(2500):
        rng = case_rng("link", case)
        where = reproducer("link", case)
        kind = int(rng.integers(4))
        src = (SYSID, 1)
        if kind == 0:
            data = random_bytes(rng)
        elif kind == 1:
            data = corrupt(rng, pick(rng, valid), pick(rng, valid))
        else:
            src = pick(rng, ((SYSID, 1), (SYSID, 1), (SYSID, 190), *((o, 1) for o in OTHERS)))
            data = frame(link_hostile(rng), src, int(rng.integers(256)), mavlink1=bool(rng.random() < 0.2))
        msgs = MavlinkCodec(255, 190).parse(data, datagram=True)
        foreign = not well_formed(msgs) or all(m.get_srcSystem() != SYSID for m in msgs)
        clock[0] += 0.001
        before = link_state(link)
        from_vehicle = link.feed(data)
        assert link.handler_errors == 0, f"{where}: handler error on {msgs}"
        if foreign:
            seen["junk" if not well_formed(msgs) else "foreign"] += 1
            assert not from_vehicle, f"{where}: {msgs} would choose whom the link answers"
            assert link_state(link) == before, f"{where}: {msgs} changed the link"
        else:
            seen["vehicle"] += 1
        tel = link.telemetry
        assert tel.R is None or np.all(np.isfinite(tel.R)), f"{where}: non-finite attitude {tel.R}"
        status = link.status
        assert isinstance(status.armed, bool) and isinstance(status.mode, str), where
    assert min(seen.values()) > 100, seen
    n = link._session.heartbeats_received
    assert link.feed(good_hb) and link._session.heartbeats_received == n + 1
    assert link.status.alive


def test_fuzz_codec_byte_streams() -> None:
    """On a byte stream (TCP, serial) the parser keeps its state: random chunks, valid frames cut anywhere and
    junk between them never raise, and every frame that arrives whole after a resynchronisation is decoded."""
    codec = MavlinkCodec(255, 190)
    vehicle = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    hb = vehicle.heartbeat_encode(2, 12, 1, 0, 3, 3).pack(vehicle)
    for case in cases(400):
        rng = case_rng("stream", case)
        # a stray header may swallow up to 280 bytes (as MAVLink's C parser does); 300 bytes of zeros end it
        data = random_bytes(rng, 200) + bytes(hb) * 3 + corrupt(rng, bytes(hb)) + bytes(300) + bytes(hb) * 2
        cuts = sorted(int(c) for c in rng.integers(0, len(data), int(rng.integers(0, 6))))
        kinds: list[str] = []
        for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True):
            kinds += [m.get_type() for m in codec.parse(data[a:b])]
        assert "HEARTBEAT" in kinds, reproducer("stream", case)
