"""MAVLink 2 signing (docs/px4.md section 12): the key file, the signer's rules, the signed mock autopilot over real
UDP (unsigned, wrong-key and replayed commands never take effect), the vehicle link against a signed mock, and
pymavlink clients with the key; then signed processes. Each test on a leased MAVLink port offset (and ROS domain
for the processes, conftest).
"""

from __future__ import annotations

import os
import socket
import stat
import struct
import threading
import time
from collections.abc import Iterator

import pytest
from harness import Reaper, wait_for
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.errors import ConfigError, LinkError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import MavlinkCodec, frame_v2, parse_datagram
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, VehicleLink, default_endpoint
from bpe_quadrotor_ros.mavlink.signing import (
    MAX_STREAMS,
    NEW_STREAM_WINDOW,
    UNSIGNED_ALLOWED,
    Signer,
    Verdict,
    read_key_file,
    sign_v2_frame,
    unix_to_timestamp,
    write_key_file,
)
from bpe_quadrotor_ros.mock.udp import UdpAutopilotEndpoint
from bpe_quadrotor_ros.mock.vehicle_core import MockVehicleCore, VehicleSpec

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
VEHICLE = 1
T0 = 1_765_000_000.0  # [s] a Unix time in 2025


class Clock:
    """A settable wall clock."""

    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def client(key: bytes | None, sysid: int = 245, compid: int = 190, link_id: int = 0) -> mavlink2.MAVLink:
    """A pymavlink sender, signing with ``key`` the way ``mavutil``'s ``setup_signing`` sets it up."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = unix_to_timestamp(time.time())
    return mav


# --- the key file ------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_key_file_reading_and_writing(tmp_path) -> None:
    path = str(tmp_path / "key")
    key = write_key_file(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600 and len(key) == 32
    assert read_key_file(path) == key
    with pytest.raises(OSError):
        write_key_file(path)  # never overwrites
    secret = "ab" * 31 + "zz"
    for text, why in ((secret, "non-hex"), ("ab" * 31, "62 characters"), ("", "0 characters")):
        bad = tmp_path / f"bad{len(text)}"
        bad.write_text(text)
        bad.chmod(0o600)  # a key file open to others is refused before its content is read
        with pytest.raises(ConfigError, match=why) as exc:
            read_key_file(str(bad))
        assert secret not in str(exc.value) and "abab" not in str(exc.value)  # the key is never printed
    (tmp_path / "zero").write_text("0" * 64)
    (tmp_path / "zero").chmod(0o600)
    with pytest.raises(ConfigError, match="all-zero"):
        read_key_file(str(tmp_path / "zero"))
    with pytest.raises(ConfigError, match="cannot read"):
        read_key_file(str(tmp_path / "missing"))
    assert "key" not in repr(Signer(key)).replace("Signer", "")  # no key in the repr either


@pytest.mark.unit
@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o620, 0o602, 0o660])
def test_a_key_file_open_to_group_or_others_is_refused(tmp_path, mode: int) -> None:
    path = tmp_path / "key"
    write_key_file(str(path))
    path.chmod(mode)
    with pytest.raises(ConfigError, match=f"mode {mode:04o} lets group or others read or change the key; chmod 600"):
        read_key_file(str(path))
    path.chmod(0o400)  # read-only for its owner is as safe as 0600
    assert len(read_key_file(str(path))) == 32


# --- the signer's rules ------------------------------------------------------------------------------------------
def _hb(mav: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    return mav.heartbeat_encode(6, 8, 0, 0, 4)


def _arm(mav: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    return mav.command_long_encode(VEHICLE, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def _one(data: bytes) -> mavlink2.MAVLink_message:
    (m,) = parse_datagram(data)
    return m


@pytest.mark.unit
def test_signer_accepts_own_and_pymavlink_signatures_and_rejects_the_rest() -> None:
    clock = Clock()
    rx = Signer(KEY, clock=clock)
    tx = Signer(KEY, link_id=7, clock=clock)
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    ours = sign_v2_frame(_arm(mav).pack(mav), tx)
    assert rx.check(_one(ours)) is Verdict.SIGNED
    pm = client(KEY)  # pymavlink signs (timestamp: now)
    rx_now = Signer(KEY)
    assert rx_now.check(_one(_arm(pm).pack(pm))) is Verdict.SIGNED
    assert rx.check(_one(_arm(mav).pack(mav))) is Verdict.UNSIGNED
    wrong = sign_v2_frame(_arm(mav).pack(mav), Signer(OTHER_KEY, clock=clock))
    assert rx.check(_one(wrong)) is Verdict.BAD_SIGNATURE
    assert rx.check(_one(ours)) is Verdict.REPLAY  # the same frame again
    # PX4's accept-unsigned list: HEARTBEAT and RADIO_STATUS, unsigned or badly signed; MAVLink 1 is unsigned.
    assert UNSIGNED_ALLOWED == {mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS}
    assert rx.check(_one(_hb(mav).pack(mav))) is Verdict.UNSIGNED_ALLOWED
    assert rx.check(_one(sign_v2_frame(_hb(mav).pack(mav), Signer(OTHER_KEY)))) is Verdict.UNSIGNED_ALLOWED
    v1 = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    assert rx.check(_one(_arm(v1).pack(v1, force_mavlink1=True))) is Verdict.UNSIGNED
    assert rx.counts[Verdict.SIGNED] == 1 and rx.dropped() == 4


@pytest.mark.unit
def test_signer_timestamps_replay_window_and_streams() -> None:
    clock = Clock()
    rx = Signer(KEY, clock=clock)
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)

    def frame(ts: int, link_id: int = 0, key: bytes = KEY) -> mavlink2.MAVLink_message:
        body = bytearray(_arm(mav).pack(mav))
        body[2] |= 1
        crc = mavlink2.x25crc(bytes(body[1:-2]))
        crc.accumulate(bytes((mavlink2.MAVLink_command_long_message.crc_extra,)))
        signed = bytes(body[:-2]) + struct.pack("<H", crc.crc)
        return _one(signed + Signer(key, link_id).signature(signed, ts))

    now = unix_to_timestamp(T0)
    # A forged frame (wrong key) with the largest timestamp does not lock the real stream out: the signature is
    # checked first (pymavlink 2.4.50 would record the timestamp first).
    assert rx.check(frame((1 << 48) - 1, key=OTHER_KEY)) is Verdict.BAD_SIGNATURE
    assert rx.check(frame(now)) is Verdict.SIGNED
    assert rx.check(frame(now)) is Verdict.REPLAY and rx.check(frame(now - 1)) is Verdict.REPLAY
    assert rx.check(frame(now + 1)) is Verdict.SIGNED
    # A new stream may lag our timestamp by one minute, not more.
    assert rx.check(frame(now - NEW_STREAM_WINDOW + 10, link_id=1)) is Verdict.SIGNED
    assert rx.check(frame(now - NEW_STREAM_WINDOW - 10, link_id=2)) is Verdict.REPLAY
    for link_id in range(3, 3 + MAX_STREAMS - 2):
        assert rx.check(frame(now + 5, link_id=link_id)) is Verdict.SIGNED
    assert rx.check(frame(now + 5, link_id=200)) is Verdict.TOO_MANY_STREAMS
    # Outgoing timestamps never go backwards, follow the newest accepted one, and track the wall clock.
    t1 = rx.next_timestamp()
    assert t1 > now + 5
    clock.t -= 3600.0  # the wall clock jumps back an hour
    assert rx.next_timestamp() == t1 + 1
    clock.t += 7200.0
    assert rx.next_timestamp() == unix_to_timestamp(clock.t)


@pytest.mark.unit
def test_replayed_or_17th_stream_heartbeat_passes_like_an_unsigned_one(port_offset: int) -> None:
    """The C library asks PX4's accept-unsigned rule on any failed check (docs/px4.md section 12): a replayed
    HEARTBEAT or RADIO_STATUS, or one on a 17th stream, passes as an unsigned one would; a replayed ARM does not.
    The stream's timestamp is left alone."""
    clock = Clock()
    rx, tx = Signer(KEY, clock=clock), Signer(KEY, clock=clock)
    mav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
    hb = sign_v2_frame(_hb(mav).pack(mav), tx)
    radio = sign_v2_frame(mav.radio_status_encode(200, 190, 90, 40, 30, 0, 0).pack(mav), tx)
    arm = sign_v2_frame(_arm(mav).pack(mav), tx)
    assert [rx.check(_one(f)) for f in (hb, radio, arm)] == [Verdict.SIGNED] * 3
    assert [rx.check(_one(f)) for f in (hb, radio, arm)] == [Verdict.UNSIGNED_ALLOWED] * 2 + [Verdict.REPLAY]
    assert rx.check(_one(sign_v2_frame(_arm(mav).pack(mav), tx))) is Verdict.SIGNED  # the stream was not moved
    for link_id in range(1, MAX_STREAMS):
        assert rx.check(_one(sign_v2_frame(_hb(mav).pack(mav), Signer(KEY, link_id, clock)))) is Verdict.SIGNED
    extra = Signer(KEY, 99, clock)
    assert rx.check(_one(sign_v2_frame(_hb(mav).pack(mav), extra))) is Verdict.UNSIGNED_ALLOWED
    assert rx.check(_one(sign_v2_frame(_arm(mav).pack(mav), extra))) is Verdict.TOO_MANY_STREAMS
    # The link keeps its stricter rule: a replayed HEARTBEAT of its own vehicle is dropped like an unsigned one.
    link = _link(port_offset, KEY)
    try:
        vmav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
        vehicle = Signer(KEY)
        beat = sign_v2_frame(vmav.heartbeat_encode(2, 12, 157, 0x60000, 4).pack(vmav), vehicle)
        link.feed(beat)
        link.feed(beat)
        assert link.heartbeats_received == 1 and link.counters()["signing_rejected"] == 1
    finally:
        link.close()


@pytest.mark.unit
def test_mock_frames_signed_like_pymavlink() -> None:
    """The mock's fast framing with a signer gives frames pymavlink (with the key) accepts as signed."""
    signer = Signer(KEY)
    mav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
    frame = frame_v2(mav.heartbeat_encode(2, 12, 29, 0x3040000, 3, 3), 5, VEHICLE, 1, signer)
    parser = mavlink2.MAVLink(None)
    parser.signing.secret_key = KEY  # pymavlink's own check: raises on a bad signature
    (m,) = parser.parse_buffer(frame)
    assert m.get_type() == "HEARTBEAT" and m._signed and m.get_seq() == 5
    codec = MavlinkCodec(245, 190, Signer(KEY))
    (m2,) = mavlink2.MAVLink(None).parse_buffer(codec.heartbeat())
    assert Signer(KEY).check(m2) is Verdict.SIGNED


# --- a signed mock vehicle over real UDP ---------------------------------------------------------------------------
class SignedMock:
    """One mock vehicle (autopilot + physics) with ``KEY``, stepped by a thread every 5 ms, on real UDP."""

    def __init__(self, offset: int, key: bytes | None = KEY) -> None:
        self.signer = Signer(key) if key is not None else None
        self.ap_port, self.client_port = px4.sitl_ports(VEHICLE, offset)
        self.endpoint = UdpAutopilotEndpoint(self.ap_port, self.client_port, signer=self.signer)
        self.core = MockVehicleCore(VehicleSpec(vehicle_id=VEHICLE), time.monotonic(), signer=self.signer)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.005):
            with self._lock:
                out = self.core.step(time.monotonic(), self.endpoint.receive())
                self.endpoint.send(out.frames)

    @property
    def ap(self):  # noqa: ANN201 - the autopilot, read under the loop's lock by the callers' predicates
        return self.core.autopilot

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.endpoint.close()


class Client:
    """A GCS-like pymavlink client (245/190) bound to the port the mock sends to; optional key."""

    def __init__(self, mock: SignedMock, key: bytes | None, compid: int = 190) -> None:
        self.mav = client(key, compid=compid)
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", mock.client_port))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", mock.ap_port)
        self.rx: list[mavlink2.MAVLink_message] = []
        self.sent: list[bytes] = []

    def send(self, msg: mavlink2.MAVLink_message) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(data)
        return data

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)
        self.sent.append(data)

    def pump(self) -> None:
        """Take what has arrived (a bounded number of datagrams: the mock streams telemetry all the time)."""
        for _ in range(1000):
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.rx.extend(parse_datagram(data))

    def acks(self, command: int) -> list[int]:
        return [m.result for m in self.rx if m.get_type() == "COMMAND_ACK" and m.command == command]

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def mock(port_offset: int) -> Iterator[SignedMock]:
    m = SignedMock(port_offset)
    yield m
    m.close()


def _synced(good: Client, mock: SignedMock) -> None:
    """Wait until the mock has handled everything sent before: a signed TIMESYNC request's answer comes back after
    the earlier datagrams were processed (one socket, in order)."""
    ts1 = time.monotonic_ns()
    good.send(good.mav.timesync_encode(0, ts1))
    wait_for(lambda: (good.pump(), any(m.get_type() == "TIMESYNC" and m.ts1 == ts1 for m in good.rx))[1], 5.0,
             "the TIMESYNC answer to the signed request")


@pytest.mark.unit
def test_signed_mock_ignores_unsigned_wrong_key_and_replayed_commands(mock: SignedMock) -> None:
    good = Client(mock, KEY)
    try:
        # Unsigned and wrong-key clients (from other ports): ARM and a PARAM_SET of COM_OF_LOSS_T = 3e38.
        for key in (None, OTHER_KEY):
            bad = Client.__new__(Client)
            bad.mav, bad.key, bad.sent, bad.rx = client(key, compid=191), key, [], []
            bad.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            bad.dest = ("127.0.0.1", mock.ap_port)
            bad.send(_arm(bad.mav))
            bad.send(bad.mav.param_set_encode(VEHICLE, 1, b"COM_OF_LOSS_T", 3e38, 9))
            bad.sock.close()
        _synced(good, mock)
        with mock._lock:
            assert not mock.ap.armed and mock.ap.params.COM_OF_LOSS_T == 1.0
        assert good.acks(px4.MAV_CMD_COMPONENT_ARM_DISARM) == []  # no ACK either: nothing was heard
        assert mock.endpoint.rx_rejected == 4
        assert mock.signer.counts[Verdict.UNSIGNED] == 2 and mock.signer.counts[Verdict.BAD_SIGNATURE] == 2
        # Replays of a signed ARM and a signed PARAM_SET, after the vehicle moved on, change nothing.
        arm = good.send(_arm(good.mav))
        wait_for(lambda: (good.pump(), good.acks(px4.MAV_CMD_COMPONENT_ARM_DISARM) == [0])[1], 5.0,
                 "the ACCEPTED arm ACK")
        good.send(good.mav.command_long_encode(VEHICLE, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
        param = good.send(good.mav.param_set_encode(VEHICLE, 1, b"COM_OF_LOSS_T", 3.0, 9))
        good.send(good.mav.param_set_encode(VEHICLE, 1, b"COM_OF_LOSS_T", 1.0, 9))
        _synced(good, mock)
        with mock._lock:
            assert not mock.ap.armed and mock.ap.params.COM_OF_LOSS_T == 1.0
        good.send_raw(arm)
        good.send_raw(param)
        _synced(good, mock)
        with mock._lock:
            assert not mock.ap.armed and mock.ap.params.COM_OF_LOSS_T == 1.0
        assert mock.signer.counts[Verdict.REPLAY] == 2
        # Everything the mock sent is signed with the key, with timestamps that only go up.
        checker = Signer(KEY)
        assert len(good.rx) > 10 and all(checker.check(m) is Verdict.SIGNED for m in good.rx)
    finally:
        good.close()


@pytest.mark.unit
def test_unsigned_sender_cannot_take_the_partner(mock: SignedMock) -> None:
    good = Client(mock, KEY)
    try:
        _synced(good, mock)
        partner = mock.endpoint.partner
        spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mav = client(None, compid=191)
        spoof.sendto(_hb(mav).pack(mav), good.dest)  # HEARTBEAT: on PX4's unsigned list, but it does not latch
        spoof.sendto(_arm(mav).pack(mav), good.dest)
        spoof.close()
        _synced(good, mock)
        assert mock.endpoint.partner == partner and mock.signer.counts[Verdict.UNSIGNED_ALLOWED] == 1
    finally:
        good.close()


# --- the vehicle link against the signed mock ----------------------------------------------------------------------
def _link(offset: int, key: bytes | None, logs: list[str] | None = None) -> VehicleLink:
    return VehicleLink(default_endpoint(VEHICLE, offset), VEHICLE, ArctanThrustCurve(), signing_key=key,
                       logger=(logs.append if logs is not None else None))


@pytest.mark.unit
def test_signed_link_and_signed_mock_talk(port_offset: int) -> None:
    offset = port_offset
    mock = SignedMock(offset)
    link = _link(offset, KEY)
    try:
        link.start()
        link.wait_heartbeat(5.0)
        assert link.arm().wait(5.0).outcome is CommandOutcome.ACCEPTED
        with mock._lock:
            assert mock.ap.armed
        assert link.counters()["signing_rejected"] == 0 and mock.endpoint.rx_rejected == 0
        assert mock.signer.counts[Verdict.SIGNED] > 0
    finally:
        link.close()
        mock.close()


@pytest.mark.unit
def test_wrong_key_link_never_sees_the_vehicle(port_offset: int) -> None:
    offset = port_offset
    mock = SignedMock(offset)
    logs: list[str] = []
    link = _link(offset, OTHER_KEY, logs)
    try:
        link.start()
        wait_for(lambda: link.counters()["signing_rejected"] >= 5, 5.0, "5 frames rejected by signing")
        with pytest.raises(LinkError):
            link.wait_heartbeat(0.5)
        assert not link.status.alive
        dropped = [line for line in logs if "MAVLink signing: dropped" in line]
        assert dropped and len(dropped) <= 2  # throttled: one line per cause per 10 s
        assert all(KEY.hex() not in line and OTHER_KEY.hex() not in line for line in logs)
    finally:
        link.close()
        mock.close()


@pytest.mark.unit
def test_signed_link_refuses_an_unsigned_mock(port_offset: int) -> None:
    """A mock without a key sends unsigned frames: a signed link takes none of them as its vehicle's, and says why."""
    offset = port_offset
    mock = SignedMock(offset, key=None)
    link = _link(offset, KEY)
    try:
        link.start()
        wait_for(lambda: link.counters()["signing_rejected"] >= 5, 5.0, "5 frames rejected by signing")
        with pytest.raises(LinkError, match="dropped by MAVLink signing"):
            link.wait_heartbeat(0.3)
        with mock._lock:
            assert not mock.endpoint.latched  # the link never answered: it has no peer
    finally:
        link.close()
        mock.close()


@pytest.mark.unit
def test_unsigned_link_gets_nothing_from_a_signed_mock(port_offset: int) -> None:
    """An unsigned link hears the mock's signed frames (a key-less parser does not check), but the mock drops every
    command it sends: arming times out."""
    offset = port_offset
    mock = SignedMock(offset)
    link = VehicleLink(default_endpoint(VEHICLE, offset), VEHICLE, ArctanThrustCurve(), command_timeout_s=0.2,
                       command_retries=1)
    try:
        link.start()
        link.wait_heartbeat(5.0)
        assert link.arm().wait(5.0).outcome is CommandOutcome.TIMED_OUT
        with mock._lock:
            assert not mock.ap.armed
        assert mock.endpoint.rx_rejected > 0
    finally:
        link.close()
        mock.close()


@pytest.mark.unit
def test_signed_link_ignores_an_unsigned_heartbeat_claiming_to_be_the_vehicle(port_offset: int) -> None:
    offset = port_offset
    link = _link(offset, KEY)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        link.start()
        mav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
        port = px4.sitl_ports(VEHICLE, offset)[1]

        def spoofed() -> bool:
            spoof.sendto(mav.heartbeat_encode(2, 12, 157, 0x60000, 4).pack(mav), ("127.0.0.1", port))
            return link.counters()["signing_rejected"] >= 3

        wait_for(spoofed, 5.0, "3 spoofed HEARTBEATs rejected by signing")
        assert not link.status.alive and link.heartbeats_received == 0
    finally:
        spoof.close()
        link.close()


# --- the signing gateway, in process (no traffic: its handlers are called directly) ----------------------------------
class _Gateway:
    """A SigningGateway for vehicle ``VEHICLE`` whose sends are recorded, not sent."""

    def __init__(self, listen_host: str = "127.0.0.1") -> None:
        from bpe_quadrotor_ros.mavlink.signing_gateway import SigningGateway

        self.logs: list[str] = []
        self.client_port = 46000
        self.gw = SigningGateway(Signer(KEY), (listen_host, 0), ("127.0.0.1", 46001), self.client_port, VEHICLE,
                                 log=self.logs.append)
        self.sent: list[tuple[bytes, tuple[str, int]]] = []
        self.gw._send = lambda sock, data, addr: self.sent.append((data, addr))  # type: ignore[method-assign]


@pytest.mark.unit
def test_gateway_signs_only_for_its_local_client() -> None:
    """The client side binds 127.0.0.1 even when the vehicle side binds 0.0.0.0, and only the client's own address
    (127.0.0.1:client_port) gets frames signed; anyone else is refused, counted and logged."""
    g = _Gateway(listen_host="0.0.0.0")
    try:
        assert g.gw._csock.getsockname()[0] == "127.0.0.1"
        mav = client(None)
        arm = _arm(mav).pack(mav)
        for sender in (("127.0.0.1", g.client_port + 1), ("192.168.1.66", g.client_port), ("10.0.0.2", 14550)):
            g.gw._from_client(arm, sender)
        assert g.sent == [] and g.gw.refused_senders == 3 and g.gw.to_vehicle == 0
        assert len(g.logs) == 1 and "refused" in g.logs[0] and "127.0.0.1:46001" in g.logs[0]  # throttled: one line
        g.gw._from_client(arm, ("127.0.0.1", g.client_port))
        ((data, addr),) = g.sent
        assert addr == ("127.0.0.1", 46001) and Signer(KEY).check(_one(data)) is Verdict.SIGNED
    finally:
        g.gw.close()


@pytest.mark.unit
def test_gateway_drops_unsigned_frames_claiming_the_vehicle() -> None:
    """The link's own-vehicle rule on the vehicle side: an unsigned, wrongly signed or replayed HEARTBEAT claiming
    the vehicle's system id never reaches the client; a signed one does, and so does another system's unsigned
    HEARTBEAT or RADIO_STATUS (PX4's accept-unsigned list, e.g. a radio's)."""
    g = _Gateway()
    try:
        vmav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=1)
        radio = mavlink2.MAVLink(None, srcSystem=51, srcComponent=68)
        vehicle = Signer(KEY)
        signed_hb = sign_v2_frame(_hb(vmav).pack(vmav), vehicle)
        at = ("127.0.0.1", 46002)
        for frame in (_hb(vmav).pack(vmav), sign_v2_frame(_hb(vmav).pack(vmav), Signer(OTHER_KEY))):
            g.gw._from_vehicle(frame, at)
        assert g.sent == [] and g.gw.dropped_from_vehicle == 2 and "claims to be the vehicle" in g.logs[0]
        radio_hb = _hb(radio).pack(radio)
        radio_status = radio.radio_status_encode(200, 190, 90, 40, 30, 0, 0).pack(radio)
        for frame in (signed_hb, signed_hb, radio_hb, radio_status):  # the second signed_hb is a replay
            g.gw._from_vehicle(frame, at)
        assert g.sent == [(f, g.gw.client) for f in (signed_hb, radio_hb, radio_status)]
        assert g.gw.dropped_from_vehicle == 3
        assert g.gw.vehicle == at  # the validly signed frame named the vehicle's address
    finally:
        g.gw.close()


@pytest.mark.unit
def test_gateway_options(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--host`` (one address for vehicle, gateway and client) is gone; a non-local vehicle with a loopback
    ``--listen-host`` or a bad system id is refused with exit code 2."""
    from bpe_quadrotor_ros.mavlink.signing_gateway import build_parser, main

    key_file = str(tmp_path / "key")
    write_key_file(key_file, KEY)
    base = ["--key-file", key_file, "--vehicle-port", "14580", "--listen-port", "14540", "--client-port", "14600"]
    with pytest.raises(SystemExit):
        build_parser().parse_args([*base, "--host", "0.0.0.0"])
    args = build_parser().parse_args(base)
    assert (args.vehicle_host, args.listen_host, args.vehicle_system_id) == ("127.0.0.1", None, 1)
    assert main([*base, "--vehicle-host", "10.0.0.5", "--listen-host", "127.0.0.1"]) == 2
    assert "cannot hear the vehicle at 10.0.0.5" in capsys.readouterr().err
    assert main([*base, "--vehicle-system-id", "0"]) == 2
    assert "--vehicle-system-id" in capsys.readouterr().err


# --- real processes: a signed mock_vehicle and pymavlink's mavutil; a signed flight ---------------------------------
REPO = __import__("pathlib").Path(__file__).resolve().parents[1]


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


def _stop(proc) -> None:  # noqa: ANN001 - a subprocess.Popen
    """End ``proc`` by its PID: SIGINT (its shutdown), then SIGKILL."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


@pytest.mark.slow
@pytest.mark.process
def test_mavutil_clients_against_a_signed_mock_vehicle_process(tmp_path, monkeypatch: pytest.MonkeyPatch,
                                                               ros_domain: int, port_offset: int,
                                                               reaper: Reaper) -> None:
    """A pymavlink ``mavutil`` client with the key (``setup_signing``) arms the signed mock_vehicle; one without the
    key gets no ACK and arms nothing.

    mavutil speaks MAVLink 1 (and checks no signature) unless ``MAVLINK20`` is set before it picks its dialect.
    """
    import subprocess
    import sys

    from pymavlink import mavutil

    monkeypatch.setenv("MAVLINK20", "1")
    mavutil.set_dialect("common")

    key_file = str(tmp_path / "key")
    write_key_file(key_file, KEY)
    offset = port_offset
    ap_port, client_port = px4.sitl_ports(VEHICLE, offset)
    log = open(tmp_path / "mock.log", "wb")  # noqa: SIM115 - closed in finally
    proc = reaper.add(subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.mock.vehicle_node", "--ros-args",
                                        "-p", f"id:={VEHICLE}", "-p", f"mavlink_port_offset:={offset}", "-p",
                                        f"signing_key_file:={key_file}"], cwd=REPO, env=_env(ros_domain), stdout=log,
                                       stderr=subprocess.STDOUT))
    conns = []
    try:
        # The unsigned client speaks first, from its own port (udpout): the mock must not latch onto it.
        plain = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap_port}", source_system=245, source_component=191)
        conns.append(plain)
        signed = mavutil.mavlink_connection(f"udpin:127.0.0.1:{client_port}", source_system=245,
                                            source_component=190)
        conns.append(signed)
        signed.setup_signing(KEY, sign_outgoing=True)
        assert signed.wait_heartbeat(timeout=20) is not None
        hb = signed.messages["HEARTBEAT"]
        assert hb._signed  # checked by pymavlink with the key
        for _ in range(3):
            plain.mav.command_long_send(VEHICLE, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert plain.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
        ack = None
        deadline = time.monotonic() + 15.0
        while ack is None and time.monotonic() < deadline:  # resent every 0.5 s, as MAVSDK retries a command
            signed.mav.command_long_send(VEHICLE, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = signed.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        assert ack is not None and ack.result == 0 and ack._signed
        wait_for(lambda: (signed.recv_match(type="HEARTBEAT", blocking=True, timeout=1.5) or hb).base_mode
                 & 128 != 0, 5.0, "a signed HEARTBEAT showing the vehicle armed")
    finally:
        for c in conns:
            c.close()
        _stop(proc)
        log.close()
        monkeypatch.delenv("MAVLINK20")
        mavutil.set_dialect("all")  # mavutil's default again, for whoever imports it next in this process
    out = (tmp_path / "mock.log").read_text(errors="replace")
    assert "MAVLink signing on" in out and "dropped COMMAND_LONG (unsigned)" in out, out[-2000:]
    assert KEY.hex() not in out


@pytest.mark.flight
def test_a_signed_flight_completes(tmp_path, ros_domain: int, port_offset: int, reaper: Reaper) -> None:
    """``fly --signing``: three vehicles, 10 s of formation, every mock and controller signed, nothing rejected."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    proc = reaper.add(subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight",
                                        "--duration", "10", "--out", str(out), "--domain-id", str(ros_domain),
                                        "--port-offset", str(port_offset), "--signing", "--no-plots"], cwd=REPO,
                                       env=_env(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
    try:
        text, _ = proc.communicate(timeout=180.0)
    finally:
        _stop(proc)
    console = text.decode(errors="replace")
    assert proc.returncode == 0, console[-3000:]
    key_file = out / "mavlink_signing.key"
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = read_key_file(str(key_file))
    assert json.loads((out / "summary.json").read_text())["ok"] is True
    plan = json.loads((out / "plan.json").read_text())
    assert [p["parameters"]["signing_key_file"] for p in plan["processes"]] == [str(key_file.resolve())] * 2
    logs = {p.name: p.read_text(errors="replace") for p in (out / "logs").iterdir()}
    assert logs["mock_fleet.log"].count("MAVLink signing on") == 3
    assert "0 rejected by signing" in logs["mock_fleet.log"]
    assert logs["formation.log"].count("MAVLink 2 signing on") == 3
    assert "MAVLink signing: dropped" not in logs["formation.log"]
    assert all(key.hex() not in t for t in [console, *logs.values()])


def _mavsdk_cannot_arm(client_port: int) -> None:
    """MAVSDK straight on the signed mock's port: it sees the vehicle (it does not check signatures), but its ARM
    is dropped, unsigned, and times out."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None and system.get_system_id() == VEHICLE
        with pytest.raises(Exception, match="(?i)timeout|time out|timed out"):
            Action(system).arm()
    finally:
        sdk.destroy()


@pytest.mark.flight
def test_mavsdk_flies_a_signed_mock_through_the_signing_gateway(tmp_path, ros_domain: int, port_offset: int,
                                                                reaper: Reaper) -> None:
    """MAVSDK cannot sign (docs/px4.md section 12): directly it cannot arm a signed mock_vehicle; through
    ``mavlink.signing_gateway`` with the key it flies it (connect, arm, take off, offboard, land). MAVSDK listens
    on the vehicle's client port + 100 (inside the leased port block)."""
    pytest.importorskip("mavsdk", reason="mavsdk (PyPI, requirements-dev.txt) is not installed")
    import subprocess
    import sys

    from mavsdk_flight import fly_px4_quad

    key_file = str(tmp_path / "key")
    write_key_file(key_file, KEY)
    offset = port_offset
    ap_port, client_port = px4.sitl_ports(VEHICLE, offset)
    mavsdk_port = client_port + 100
    logs = {n: open(tmp_path / f"{n}.log", "wb") for n in ("mock", "gateway")}  # noqa: SIM115 - closed below
    procs = [reaper.add(subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.mock.vehicle_node", "--ros-args",
                                          "-p", f"id:={VEHICLE}", "-p", f"mavlink_port_offset:={offset}", "-p",
                                          "MIS_TAKEOFF_ALT:=1.5", "-p", f"signing_key_file:={key_file}"], cwd=REPO,
                                         env=_env(ros_domain), stdout=logs["mock"], stderr=subprocess.STDOUT))]
    try:
        _mavsdk_cannot_arm(client_port)
        procs.append(reaper.add(subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.mavlink.signing_gateway",
                                                  "--key-file", key_file, "--vehicle-port", str(ap_port),
                                                  "--listen-port", str(client_port), "--client-port",
                                                  str(mavsdk_port)], cwd=REPO, env=_env(ros_domain),
                                                 stdout=logs["gateway"], stderr=subprocess.STDOUT)))
        fly_px4_quad(mavsdk_port, VEHICLE)
        assert all(p.poll() is None for p in procs)
    finally:
        for p in reversed(procs):
            _stop(p)
        for f in logs.values():
            f.close()
    gateway = (tmp_path / "gateway.log").read_text(errors="replace")
    assert "frames signed to the vehicle" in gateway, gateway
    assert KEY.hex() not in gateway + (tmp_path / "mock.log").read_text(errors="replace")
