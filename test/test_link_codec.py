"""Vehicle link encode/decode with real MAVLink bytes, no sockets (in-memory transport).

What is checked: the SET_ATTITUDE_TARGET the link sends decodes to the right fields, mask, source and target,
with thrust through each thrust curve; custom_mode decoding; our HEARTBEAT; COMMAND_LONG fields; telemetry
decoding; mocap ODOMETRY; NaN setpoints refused; garbage bytes survived; endpoint strings.
"""

from __future__ import annotations

import math
import queue
import time

import numpy as np
import pytest
from harness import wait_for
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.geometry import GRAVITY, quat_wxyz_to_rotmat, rotmat_from_euler_zyx, rotmat_to_quat_wxyz
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, LinearThrustCurve, QuadraticThrustCurve
from bpe_quadrotor_ros.errors import InputError, LinkError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.link import (
    CommandOutcome,
    MavlinkCodec,
    VehicleLink,
    decode_heartbeat,
    default_endpoint,
    lookup_mode,
    parse_endpoint,
    rates_thrust_command,
)

pytestmark = pytest.mark.unit

SYSID = 3
CURVE = LinearThrustCurve(hover_throttle=0.5, mass=1.0)


class MemoryTransport:
    """In-memory transport: what the link sends is decoded into ``sent``; ``inject`` queues bytes to receive."""

    def __init__(self) -> None:
        self.inbox: queue.Queue[bytes] = queue.Queue()
        self.sent: list = []
        self._parser = mavlink2.MAVLink(None)
        self.closed = False

    def recv(self, timeout_s: float) -> bytes:
        try:
            return self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            return b""

    def send(self, data: bytes) -> bool:
        msgs = self._parser.parse_buffer(data) or []
        assert len(msgs) == 1, "one frame per send"
        self.sent.append(msgs[0])
        return True

    def close(self) -> None:
        self.closed = True

    def of_type(self, mtype: str) -> list:
        return [m for m in list(self.sent) if m.get_type() == mtype]


class Px4Side:
    """Encodes what a PX4 autopilot (sysid SYSID, compid 1) would send."""

    def __init__(self, sysid: int = SYSID, compid: int = 1) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self, mode: px4.Px4Mode, armed: bool, status: int = px4.MAV_STATE_STANDBY) -> bytes:
        return self.pack(
            self.mav.heartbeat_encode(
                px4.MAV_TYPE_QUADROTOR, px4.MAV_AUTOPILOT_PX4, px4.base_mode_for(mode, armed), mode.custom_mode, status
            )
        )

    def ack(self, command: int, result: int, target=(SYSID, 191)) -> bytes:
        return self.pack(self.mav.command_ack_encode(command, result, 0, 0, target[0], target[1]))


def vehicle_commands(transport: MemoryTransport) -> list:
    """COMMAND_LONGs sent, without the stream-rate requests."""
    return [m for m in transport.of_type("COMMAND_LONG") if m.command != px4.MAV_CMD_SET_MESSAGE_INTERVAL]


@pytest.fixture
def mem_link():
    transport = MemoryTransport()
    lines: list[str] = []
    link = VehicleLink("memory:test", SYSID, CURVE, transport=transport, logger=lines.append)
    link.start()
    yield link, transport, lines
    link.close()


# ---------------------------------------------------------------------------------------------- pure helpers


@pytest.mark.parametrize(
    "mode_name, custom_mode",
    [("OFFBOARD", 393216), ("HOLD", 50593792), ("LAND", 100925440), ("TAKEOFF", 33816576), ("POSCTL", 196608)],
)
def test_decode_heartbeat_custom_mode(mode_name: str, custom_mode: int) -> None:
    mode = px4.MODES[mode_name]
    for armed in (False, True):
        hb = decode_heartbeat(px4.base_mode_for(mode, armed), custom_mode, 4)
        assert hb.mode == mode_name and hb.armed is armed
        assert (hb.main_mode, hb.sub_mode) == (mode.main, mode.sub)
    # without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the custom_mode is meaningless
    assert decode_heartbeat(128, custom_mode, 4).main_mode == 0


def test_lookup_mode_names_and_aliases() -> None:
    assert lookup_mode("hold") is px4.MODES["HOLD"]
    assert lookup_mode("AUTO.LOITER") is px4.MODES["HOLD"]
    assert lookup_mode("offboard").main == px4.MAIN_OFFBOARD
    with pytest.raises(InputError, match="FLYAWAY"):
        lookup_mode("FLYAWAY")


@pytest.mark.parametrize(
    "curve",
    [LinearThrustCurve(0.4, 1.2), QuadraticThrustCurve(30.0), ArctanThrustCurve()],
    ids=lambda c: type(c).__name__,
)
def test_set_attitude_target_bytes_through_each_curve(curve, rng: np.random.Generator) -> None:
    codec = MavlinkCodec(SYSID, 191)
    rx = mavlink2.MAVLink(None)
    for _ in range(5):
        omega = rng.uniform(-2.0, 2.0, 3)
        thrust_n = float(rng.uniform(1.0, 10.0))
        w, u, clipped = rates_thrust_command(omega, thrust_n, curve)
        assert not clipped
        (msg,) = rx.parse_buffer(codec.rates_thrust(1234, SYSID, 1, w, u))
        assert msg.get_type() == "SET_ATTITUDE_TARGET"
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (SYSID, 191)
        assert (msg.target_system, msg.target_component) == (SYSID, 1)
        assert msg.type_mask == 128  # attitude ignored, rates and thrust used (docs/px4.md section 3)
        assert msg.time_boot_ms == 1234
        np.testing.assert_allclose([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate], omega, rtol=1e-6)
        assert 0.0 <= msg.thrust <= 1.0
        # the float32 on the wire maps back to the requested Newtons through the same curve
        assert curve.thrust(msg.thrust) == pytest.approx(thrust_n, rel=1e-4)


def test_thrust_clipping_reported_and_nan_refused() -> None:
    _, u, clipped = rates_thrust_command(np.zeros(3), 100.0, CURVE)
    assert (u, clipped) == (1.0, True)
    _, u, clipped = rates_thrust_command(np.zeros(3), -1.0, CURVE)
    assert (u, clipped) == (0.0, True)
    with pytest.raises(InputError, match="thrust_n"):
        rates_thrust_command(np.zeros(3), math.nan, CURVE)
    with pytest.raises(InputError, match="omega_frd"):
        rates_thrust_command([0.0, math.inf, 0.0], 5.0, CURVE)
    with pytest.raises(InputError, match="omega_frd"):
        rates_thrust_command([0.0, 0.0], 5.0, CURVE)


def test_default_endpoint_follows_sitl_and_speaks_first_past_instance_9() -> None:
    # PX4 instances 0-9 send to 14540+i; every later one sends to 14549, which one listener only can bind.
    assert default_endpoint(10) == "udpin:127.0.0.1:14549"
    assert default_endpoint(11) == "udpout:127.0.0.1:14590"  # PX4 instance 10 binds 14580+10 and latches on us
    assert default_endpoint(12, offset=7000) == "udpout:127.0.0.1:21591"
    assert len({default_endpoint(k) for k in range(1, 31)}) == 30


def test_parse_endpoint_accepts_pymavlink_and_mavsdk_spellings() -> None:
    assert default_endpoint(1) == "udpin:127.0.0.1:14540"
    assert default_endpoint(3, offset=1000) == "udpin:127.0.0.1:15542"
    ep = parse_endpoint("udpin://0.0.0.0:14541")
    assert (ep.scheme, ep.host, ep.port) == ("udpin", "0.0.0.0", 14541)
    assert parse_endpoint("udp::14540").scheme == "udpin"
    assert parse_endpoint("udpout:10.0.0.2:14580").scheme == "udpout"
    assert parse_endpoint("tcp:127.0.0.1:5760").scheme == "tcp"
    assert parse_endpoint("tcpin:0.0.0.0:5760").scheme == "tcpin"
    ser = parse_endpoint("serial:///dev/ttyACM0:921600")
    assert (ser.scheme, ser.host, ser.port) == ("serial", "/dev/ttyACM0", 921600)
    assert parse_endpoint("/dev/ttyUSB0").port == 57600
    for bad in ("", "udpin:127.0.0.1", "udpin:127.0.0.1:99999", "carrier-pigeon:1:2", "udpout::14540", "14540"):
        with pytest.raises(LinkError) as info:
            parse_endpoint(bad)
        assert repr(bad) in str(info.value)
    with pytest.raises(LinkError, match="bogus"):
        VehicleLink("bogus", 1, CURVE)


# ---------------------------------------------------------------------------------------------- link, in memory


def test_link_sends_onboard_heartbeat(mem_link) -> None:
    link, transport, _ = mem_link
    wait_for(lambda: transport.of_type("HEARTBEAT"), 2.0, 'transport.of_type("HEARTBEAT")')
    hb = transport.of_type("HEARTBEAT")[0]
    assert hb.type == px4.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == px4.MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 191)
    assert link.heartbeats_sent >= 1


def test_send_rates_thrust_through_link(mem_link) -> None:
    link, transport, _ = mem_link
    rep = link.send_rates_thrust(np.array([0.1, -0.2, 0.3]), 1.0 * GRAVITY)
    assert rep.u == pytest.approx(0.5) and not rep.clipped and rep.sent
    (msg,) = transport.of_type("SET_ATTITUDE_TARGET")
    assert msg.type_mask == 128 and (msg.target_system, msg.target_component) == (SYSID, 1)
    assert msg.thrust == pytest.approx(0.5)
    rep = link.send_rates_thrust(np.zeros(3), 1e3)
    assert rep.clipped and rep.u == 1.0 and link.clipped_count == 1 and link.setpoints_sent == 2
    with pytest.raises(InputError):
        link.send_rates_thrust(np.array([math.nan, 0.0, 0.0]), 5.0)
    with pytest.raises(InputError):
        link.send_rates_thrust(np.zeros(3), math.nan)
    assert len(transport.of_type("SET_ATTITUDE_TARGET")) == 2  # nothing sent for the NaN setpoints
    assert link.setpoints_sent == 2


def test_heartbeat_and_telemetry_decoding(mem_link) -> None:
    link, transport, _ = mem_link
    assert link.status.mode == "" and link.status.heartbeat_age_s == math.inf and not link.status.alive
    assert link.telemetry.R is None and link.telemetry.t_attitude == -math.inf
    ap = Px4Side()
    R = rotmat_from_euler_zyx(0.1, -0.2, 1.0)
    q = rotmat_to_quat_wxyz(R)
    transport.inbox.put(ap.heartbeat(px4.MODES["OFFBOARD"], armed=True, status=px4.MAV_STATE_CRITICAL))
    transport.inbox.put(ap.pack(ap.mav.attitude_quaternion_encode(10, *q, 0.01, 0.02, 0.03)))
    transport.inbox.put(ap.pack(ap.mav.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)))
    transport.inbox.put(ap.pack(ap.mav.extended_sys_state_encode(0, px4.MAV_LANDED_STATE_IN_AIR)))
    transport.inbox.put(ap.pack(ap.mav.statustext_encode(4, b"Failsafe activated")))
    wait_for(lambda: link.status.landed_state == px4.MAV_LANDED_STATE_IN_AIR and link.statustexts, 2.0,
             "link.status.landed_state == px4.MAV_LANDED_STATE_IN_AIR and link.statustexts")
    st = link.status
    assert st.alive and st.armed and st.mode == "OFFBOARD" and st.main_mode == px4.MAIN_OFFBOARD
    assert st.system_status == px4.MAV_STATE_CRITICAL and st.failsafe
    tel = link.telemetry
    np.testing.assert_allclose(tel.R, quat_wxyz_to_rotmat(q), atol=1e-6)
    np.testing.assert_allclose(tel.R, R, atol=1e-6)
    np.testing.assert_allclose(tel.p, [1.0, 2.0, -3.0], atol=1e-6)
    np.testing.assert_allclose(tel.v, [0.1, 0.2, -0.3], atol=1e-6)
    np.testing.assert_allclose(tel.omega, [0.01, 0.02, 0.03], atol=1e-6)
    assert link.statustexts[-1][1:] == (4, "Failsafe activated")


def test_messages_from_other_systems_are_ignored(mem_link) -> None:
    link, transport, _ = mem_link
    transport.inbox.put(Px4Side(sysid=SYSID + 1).heartbeat(px4.MODES["HOLD"], armed=True))
    transport.inbox.put(Px4Side(compid=100).heartbeat(px4.MODES["HOLD"], armed=True))  # a camera, not the autopilot
    wait_for(lambda: link.messages_received == 2, 2.0, "link.messages_received == 2")
    assert not link.status.alive and link.status.mode == ""
    with pytest.raises(LinkError, match="memory:test") as info:
        link.wait_heartbeat(0.1)
    assert f"({SYSID + 1}, 1)" in str(info.value)


def test_garbage_bytes_survive(mem_link, rng: np.random.Generator) -> None:
    link, transport, lines = mem_link
    ap = Px4Side()
    good = ap.heartbeat(px4.MODES["HOLD"], armed=False)
    corrupt = bytearray(ap.heartbeat(px4.MODES["HOLD"], armed=False))
    corrupt[-1] ^= 0xFF  # bad CRC
    transport.inbox.put(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
    transport.inbox.put(bytes(corrupt))
    transport.inbox.put(bytes(corrupt))
    transport.inbox.put(b"\xfd\x09")  # truncated frame start
    transport.inbox.put(b"\x00" * 40)
    transport.inbox.put(good)
    transport.inbox.put(good)
    wait_for(lambda: link.heartbeats_received >= 1, 2.0, "link.heartbeats_received >= 1")
    assert link.malformed_count >= 2
    assert link.status.mode == "HOLD"
    crc_lines = [ln for ln in lines if "CRC" in ln]
    assert len(crc_lines) == 1  # logged once per cause, not per frame
    assert all(t.is_alive() for t in link._threads)


def test_command_long_fields_and_ack(mem_link) -> None:
    link, transport, _ = mem_link
    ap = Px4Side()
    pending = link.arm()
    assert not pending.done
    wait_for(lambda: transport.of_type("COMMAND_LONG"), 2.0, 'transport.of_type("COMMAND_LONG")')
    cmd = transport.of_type("COMMAND_LONG")[0]
    assert cmd.command == px4.MAV_CMD_COMPONENT_ARM_DISARM and cmd.param1 == 1.0
    assert (cmd.target_system, cmd.target_component) == (SYSID, 1)
    assert math.isnan(cmd.param7)
    transport.inbox.put(ap.ack(px4.MAV_CMD_COMPONENT_ARM_DISARM, px4.MAV_RESULT_ACCEPTED))
    res = pending.wait(1.0)
    assert res.ok and res.outcome is CommandOutcome.ACCEPTED and res.command == "arm"

    pending = link.disarm(force=True)
    wait_for(lambda: len(transport.of_type("COMMAND_LONG")) == 2, 2.0, 'len(transport.of_type("COMMAND_LONG")) == 2')
    cmd = transport.of_type("COMMAND_LONG")[1]
    assert (cmd.param1, cmd.param2) == (0.0, float(px4.FORCE_MAGIC))
    # an ACK addressed to another client is not ours
    transport.inbox.put(ap.ack(px4.MAV_CMD_COMPONENT_ARM_DISARM, px4.MAV_RESULT_ACCEPTED, target=(245, 190)))
    time.sleep(0.05)
    assert not pending.done
    transport.inbox.put(ap.ack(px4.MAV_CMD_COMPONENT_ARM_DISARM, px4.MAV_RESULT_DENIED))
    res = pending.wait(1.0)
    assert res.outcome is CommandOutcome.REJECTED and res.reason.startswith("DENIED")

    pending = link.takeoff(512.5)
    wait_for(lambda: len(transport.of_type("COMMAND_LONG")) == 3, 2.0, 'len(transport.of_type("COMMAND_LONG")) == 3')
    cmd = transport.of_type("COMMAND_LONG")[2]
    assert cmd.command == px4.MAV_CMD_NAV_TAKEOFF and cmd.param7 == 512.5 and math.isnan(cmd.param1)
    transport.inbox.put(ap.ack(px4.MAV_CMD_NAV_TAKEOFF, px4.MAV_RESULT_FAILED))
    assert pending.wait(1.0).outcome is CommandOutcome.FAILED
    with pytest.raises(InputError):
        link.takeoff(math.inf)


def test_set_mode_encodes_do_set_mode(mem_link) -> None:
    link, transport, _ = mem_link
    ap = Px4Side()
    transport.inbox.put(ap.heartbeat(px4.MODES["HOLD"], armed=True))
    wait_for(lambda: link.status.armed, 2.0, "link.status.armed")
    pending = link.set_mode("LAND")
    # the first HEARTBEAT also started the stream-rate requests (SET_MESSAGE_INTERVAL), in a lane of their own
    wait_for(lambda: vehicle_commands(transport), 2.0, "vehicle_commands(transport)")
    cmd = vehicle_commands(transport)[0]
    assert cmd.command == px4.MAV_CMD_DO_SET_MODE
    assert (cmd.param1, cmd.param2, cmd.param3) == (1.0 + 128.0, 4.0, 6.0)  # custom | armed, AUTO, LAND
    transport.inbox.put(ap.ack(px4.MAV_CMD_DO_SET_MODE, px4.MAV_RESULT_ACCEPTED))
    time.sleep(0.1)
    assert not pending.done  # accepted, but no heartbeat shows LAND yet
    transport.inbox.put(ap.heartbeat(px4.MODES["LAND"], armed=True))
    res = pending.wait(1.0)
    assert res.ok and "LAND" in res.reason


def test_mocap_odometry_and_vision(mem_link) -> None:
    link, transport, _ = mem_link
    R = rotmat_from_euler_zyx(0.05, 0.1, -2.0)
    p, v = np.array([1.0, -2.0, -0.5]), np.array([0.3, 0.0, -0.1])
    link.send_mocap(123456, p, R, v)
    (odo,) = transport.of_type("ODOMETRY")
    assert (odo.frame_id, odo.child_frame_id, odo.estimator_type) == (1, 12, 6)
    assert odo.time_usec == 123456
    np.testing.assert_allclose([odo.x, odo.y, odo.z], p, atol=1e-6)
    np.testing.assert_allclose(quat_wxyz_to_rotmat(np.array(odo.q)), R, atol=1e-6)
    np.testing.assert_allclose(R @ np.array([odo.vx, odo.vy, odo.vz]), v, atol=1e-6)  # velocity in BODY_FRD
    link.send_mocap(5, p, R)
    assert math.isnan(transport.of_type("ODOMETRY")[1].vx)
    with pytest.raises(InputError, match="p_ned"):
        link.send_mocap(1, [0.0, math.nan, 0.0], R)
    vlink = VehicleLink(
        "memory:vpe", SYSID, CURVE, transport=MemoryTransport(), mocap_message="VISION_POSITION_ESTIMATE"
    )
    vlink.start()
    try:
        vlink.send_mocap(7, p, R)
        (vpe,) = vlink._transport.of_type("VISION_POSITION_ESTIMATE")  # type: ignore[union-attr]
        assert (vpe.roll, vpe.pitch, vpe.yaw) == pytest.approx((0.05, 0.1, -2.0), abs=1e-6)
    finally:
        vlink.close()


def test_closed_link_refuses_and_fails_pending() -> None:
    transport = MemoryTransport()
    link = VehicleLink("memory:x", SYSID, CURVE, transport=transport)
    assert link.arm().result.outcome is CommandOutcome.FAILED  # not started
    with pytest.raises(LinkError, match="not started"):
        link.send_rates_thrust(np.zeros(3), 1.0)
    link.start()
    pending = link.land()
    link.close()
    link.close()  # idempotent
    assert pending.done and pending.result.outcome is CommandOutcome.FAILED
    assert transport.closed
    with pytest.raises(LinkError, match="closed"):
        link.send_rates_thrust(np.zeros(3), 1.0)


def test_a_junk_datagram_cannot_swallow_the_next_frame() -> None:
    """On UDP each read is a whole datagram: a junk one that looks like the start of a long frame must not eat the
    vehicle's next HEARTBEAT (on a byte stream the parser keeps its state, as a frame may span reads)."""
    vehicle = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    heartbeat = vehicle.heartbeat_encode(2, 12, 0, 0, 3).pack(vehicle)
    junk = bytes([0xFD, 0xFF, 0, 0, 0, 1, 1, 0, 0, 0])  # a MAVLink 2 header announcing a 255-byte payload
    link = VehicleLink("udpin:127.0.0.1:1", SYSID, CURVE)  # never started: fed by hand
    assert link.feed(junk) is False
    assert link.feed(heartbeat) is True and link.heartbeats_received == 1
    stream = MavlinkCodec(255, 190)  # what a byte-stream parser does with the same bytes: waits for 255 bytes
    stream.parse(junk)
    assert "HEARTBEAT" not in [m.get_type() for m in stream.parse(heartbeat)]
