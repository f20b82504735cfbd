"""Vehicle link against a tiny fake PX4 over real UDP loopback (PX4 SITL port rule with an offset).

The fake binds the autopilot port, sends its HEARTBEAT to the client port (PX4 partner latching: after the
first datagram it answers the sender), and answers COMMAND_LONG by a per-command script. Covers command
accept / reject-with-STATUSTEXT / retry / timeout, set_mode waiting for the heartbeat, the offboard
precondition, dead endpoint, port in use, garbage datagrams, link loss, a vehicle restart, the stream-rate
requests (and their re-request after a loss or restart) and an idle ticker that does not wake at a fixed tick.
A leased MAVLink port offset per test (conftest). What must not happen is checked once the events that would have
caused it have passed (ACKs and HEARTBEATs through the link, setpoints at the fake), never after a sleep.
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import pytest
from harness import wait_for
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.thrust_curve import LinearThrustCurve
from bpe_quadrotor_ros.errors import LinkError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.link import DEFAULT_STREAM_RATES_HZ, CommandOutcome, VehicleLink, default_endpoint

pytestmark = pytest.mark.unit

VEHICLE_ID = 2
SYSID = px4.system_id_for(VEHICLE_ID)
CURVE = LinearThrustCurve(hover_throttle=0.5, mass=1.0)


@dataclass
class Reply:
    """How the fake answers one command: drop the first ``drop`` copies, then ACK ``result``
    (None = never answer), after sending ``text`` as STATUSTEXT if given."""

    result: int | None = px4.MAV_RESULT_ACCEPTED
    drop: int = 0
    text: str = ""
    show_mode_after_s: float | None = 0.0  # DO_SET_MODE: when the heartbeat starts to show the mode (None = never)
    show_mode_when: threading.Event | None = None  # DO_SET_MODE: ... and not before this is set


@dataclass
class FakePx4:
    """Minimal PX4 SITL offboard link: HEARTBEAT at ``hb_rate_hz``, scripted COMMAND_ACKs, records what it hears."""

    offset: int
    hb_rate_hz: float = 20.0
    replies: dict[int, Reply] = field(default_factory=dict)
    received: list = field(default_factory=list)
    mode: px4.Px4Mode = px4.MODES["HOLD"]
    armed: bool = False
    heartbeats_on: bool = True

    def __post_init__(self) -> None:
        ap_port, client_port = px4.sitl_ports(VEHICLE_ID, self.offset)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", ap_port))
        self.sock.settimeout(0.02)
        self.peer: tuple[str, int] = ("127.0.0.1", client_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        self._seen: dict[int, int] = {}
        self._stop = threading.Event()
        self._pending_mode: tuple[float, px4.Px4Mode, threading.Event | None] | None = None
        self.acks_sent: list[int] = []  # commands ACKed, in order
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def send(self, msg) -> None:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.peer)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def of_type(self, mtype: str) -> list:
        with self._lock:
            return [m for m in self.received if m.get_type() == mtype]

    def commands(self, command: int) -> list:
        return [m for m in self.of_type("COMMAND_LONG") if m.command == command]

    def _heartbeat(self) -> None:
        status = px4.MAV_STATE_ACTIVE if self.armed else px4.MAV_STATE_STANDBY
        self.send(
            self.mav.heartbeat_encode(
                px4.MAV_TYPE_QUADROTOR,
                px4.MAV_AUTOPILOT_PX4,
                px4.base_mode_for(self.mode, self.armed),
                self.mode.custom_mode,
                status,
            )
        )

    def _on_command(self, cmd) -> None:
        if (cmd.target_system, cmd.target_component) != (SYSID, 1):
            return  # PX4 v1.14+: wrong target, no ACK
        reply = self.replies.get(cmd.command, Reply())
        n = self._seen.get(cmd.command, 0)
        self._seen[cmd.command] = n + 1
        if n < reply.drop or reply.result is None:
            return
        if reply.text:  # long texts go out in 50-char chunks sharing an id, as PX4 sends them
            chunks = [reply.text[i : i + 50] for i in range(0, len(reply.text), 50)]
            if len(chunks[-1]) == 50:
                chunks.append("")
            for k, chunk in enumerate(chunks):
                self.send(self.mav.statustext_encode(2, chunk.encode(), 7 if len(chunks) > 1 else 0, k))
        if reply.result == px4.MAV_RESULT_ACCEPTED:
            if cmd.command == px4.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = cmd.param1 > 0.5
            elif cmd.command == px4.MAV_CMD_DO_SET_MODE and reply.show_mode_after_s is not None:
                main, sub = int(cmd.param2), int(cmd.param3)
                mode = next(m for m in px4.MODES.values() if m.main == main and (main != 4 or m.sub == sub))
                self._pending_mode = (time.monotonic() + reply.show_mode_after_s, mode, reply.show_mode_when)
        self.send(
            self.mav.command_ack_encode(cmd.command, reply.result, 0, 0, cmd.get_srcSystem(), cmd.get_srcComponent())
        )
        with self._lock:
            self.acks_sent.append(cmd.command)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            pm = self._pending_mode
            if pm is not None and now >= pm[0] and (pm[2] is None or pm[2].is_set()):
                self.mode, self._pending_mode = pm[1], None
            if self.heartbeats_on and now >= next_hb:
                self._heartbeat()
                next_hb = now + 1.0 / self.hb_rate_hz
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError):
                continue
            self.peer = addr  # PX4 partner latching: answer whoever spoke
            for m in self.rx.parse_buffer(data) or []:
                with self._lock:
                    self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    self._on_command(m)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.sock.close()


@pytest.fixture
def fake(port_offset: int) -> Iterator[FakePx4]:
    f = FakePx4(port_offset)
    f.thread.start()
    yield f
    f.stop()


@pytest.fixture
def link(port_offset: int, fake: FakePx4) -> Iterator[VehicleLink]:
    lnk = VehicleLink(
        default_endpoint(VEHICLE_ID, port_offset),
        SYSID,
        CURVE,
        heartbeat_timeout_s=0.3,
        command_timeout_s=0.1,
        command_retries=3,
        mode_confirm_timeout_s=0.5,
    )
    lnk.start()
    lnk.wait_heartbeat(2.0)
    yield lnk
    lnk.close()


def stream(link: VehicleLink, duration_s: float, rate_hz: float = 50.0) -> None:
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        link.send_rates_thrust(np.zeros(3), GRAVITY)
        time.sleep(1.0 / rate_hz)


def test_heartbeats_both_ways(link: VehicleLink, fake: FakePx4) -> None:
    st = link.status
    assert st.alive and st.mode == "HOLD" and not st.armed and st.system_status == px4.MAV_STATE_STANDBY
    wait_for(lambda: fake.of_type("HEARTBEAT"), 2.0, "our HEARTBEAT at the fake")
    hb = fake.of_type("HEARTBEAT")[0]
    assert (hb.type, hb.autopilot) == (px4.MAV_TYPE_ONBOARD_CONTROLLER, px4.MAV_AUTOPILOT_INVALID)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 191)


def test_arm_accepted_and_reported(link: VehicleLink, fake: FakePx4) -> None:
    res = link.arm().wait(2.0)
    assert res.ok, res
    wait_for(lambda: link.status.armed, 2.0, "the HEARTBEAT showing armed")
    assert len(fake.commands(px4.MAV_CMD_COMPONENT_ARM_DISARM)) == 1


def test_reject_carries_statustext(link: VehicleLink, fake: FakePx4) -> None:
    fake.replies[px4.MAV_CMD_COMPONENT_ARM_DISARM] = Reply(
        px4.MAV_RESULT_TEMPORARILY_REJECTED, text="Arming denied: Resolve system health failures first"
    )
    res = link.arm().wait(2.0)
    assert res.outcome is CommandOutcome.REJECTED and not res.ok
    assert res.reason == "TEMPORARILY_REJECTED: Arming denied: Resolve system health failures first"
    assert not link.status.armed


def test_retry_until_acked(link: VehicleLink, fake: FakePx4) -> None:
    fake.replies[px4.MAV_CMD_NAV_TAKEOFF] = Reply(drop=2)
    res = link.takeoff().wait(2.0)
    assert res.ok
    sent = fake.commands(px4.MAV_CMD_NAV_TAKEOFF)
    assert len(sent) == 3
    assert [c.confirmation for c in sent] == [0, 1, 2]
    assert all(math.isnan(c.param7) for c in sent)


def test_timeout_after_all_retries(link: VehicleLink, fake: FakePx4) -> None:
    fake.replies[px4.MAV_CMD_NAV_LAND] = Reply(result=None)
    t0 = time.monotonic()
    pending = link.land()
    res = pending.wait(3.0)
    elapsed = time.monotonic() - t0
    assert res.outcome is CommandOutcome.TIMED_OUT
    assert "4 sends" in res.reason and link.endpoint in res.reason
    assert 0.35 < elapsed < 1.5  # 4 attempts x 0.1 s (slack for a loaded machine)
    assert len(fake.commands(px4.MAV_CMD_NAV_LAND)) == 4
    # the next command still goes through
    assert link.arm().wait(2.0).ok


def test_set_mode_waits_for_heartbeat(link: VehicleLink, fake: FakePx4) -> None:
    show = threading.Event()  # the fake's heartbeat shows the new mode only once this is set
    fake.replies[px4.MAV_CMD_DO_SET_MODE] = Reply(show_mode_after_s=0.25, show_mode_when=show)
    t0 = time.monotonic()
    pending = link.set_mode("LAND")
    wait_for(lambda: px4.MAV_CMD_DO_SET_MODE in fake.acks_sent, 2.0, "the fake's ACK of DO_SET_MODE")
    # The link has taken the ACK: its session holds the command until a HEARTBEAT shows the mode.
    wait_for(lambda: link._session._finishing, 2.0, "the link to take the ACK")
    n = link.heartbeats_received
    wait_for(lambda: link.heartbeats_received >= n + 2, 2.0, "two more HEARTBEATs, still showing HOLD")
    assert not pending.done  # ACK is in, heartbeat still shows HOLD
    show.set()
    res = pending.wait(2.0)
    assert res.ok and time.monotonic() - t0 >= 0.25
    assert link.status.mode == "LAND"
    cmd = fake.commands(px4.MAV_CMD_DO_SET_MODE)[0]
    assert (cmd.param1, cmd.param2, cmd.param3) == (1.0, 4.0, 6.0)


def test_set_mode_accepted_but_never_shown_times_out(link: VehicleLink, fake: FakePx4) -> None:
    fake.replies[px4.MAV_CMD_DO_SET_MODE] = Reply(show_mode_after_s=None)
    res = link.set_mode("HOLD" if link.status.mode != "HOLD" else "POSCTL").wait(2.0)
    assert res.outcome is CommandOutcome.TIMED_OUT and "HEARTBEAT" in res.reason


def test_offboard_refused_before_stream_then_accepted(link: VehicleLink, fake: FakePx4) -> None:
    pending = link.set_mode("OFFBOARD")
    assert pending.done and pending.result.outcome is CommandOutcome.FAILED
    assert "setpoint stream" in pending.result.reason
    stream(link, 0.2)  # too short
    res = link.set_mode("OFFBOARD").result
    assert res is not None and res.outcome is CommandOutcome.FAILED and "too young" in res.reason
    stream(link, 0.4)
    # Every setpoint sent after both refusals has reached the fake, and a command would have gone out before them.
    wait_for(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) == link.setpoints_sent, 2.0,
             "every setpoint sent so far at the fake")
    assert fake.commands(px4.MAV_CMD_DO_SET_MODE) == []  # nothing was asked of PX4
    pending = link.set_mode("OFFBOARD")
    stream(link, 0.2)  # keep streaming while the switch completes, as PX4 requires
    res = pending.wait(2.0)
    assert res.ok, res
    assert link.status.mode == "OFFBOARD"
    sp = fake.of_type("SET_ATTITUDE_TARGET")
    assert len(sp) >= 20 and all(m.type_mask == 128 and m.thrust == pytest.approx(0.5) for m in sp)
    assert link.setpoints_sent == len(sp)


def test_link_loss_detected(link: VehicleLink, fake: FakePx4) -> None:
    assert link.status.alive
    fake.heartbeats_on = False
    wait_for(lambda: not link.status.alive, 2.0, "the link to count the vehicle lost")
    assert link.status.heartbeat_age_s > 0.3
    fake.heartbeats_on = True
    wait_for(lambda: link.status.alive, 2.0, "the link to count the vehicle alive")
    assert link.link_losses == 1


PLAN = {"ATTITUDE": 0.0, "LOCAL_POSITION_NED": 10.0}
PLAN_PARAMS = [(30.0, -1.0), (32.0, 100000.0)]  # (message id, interval [us]; -1 = off)


def rate_requests(fake: FakePx4) -> list[tuple[float, float]]:
    return [(c.param1, c.param2) for c in fake.commands(px4.MAV_CMD_SET_MESSAGE_INTERVAL)]


def test_stream_rates_requested_then_again_after_a_loss(port_offset: int, fake: FakePx4) -> None:
    lines: list[str] = []
    lnk = VehicleLink(default_endpoint(VEHICLE_ID, port_offset), SYSID, CURVE, heartbeat_timeout_s=0.3,
                      heartbeat_gap_max_s=0.3, stream_rates_hz=PLAN, logger=lines.append)  # fmt: skip
    lnk.start()
    try:
        lnk.wait_heartbeat(2.0)
        wait_for(lambda: rate_requests(fake) == PLAN_PARAMS, 2.0, "the stream-rate requests at the fake")
        req = fake.commands(px4.MAV_CMD_SET_MESSAGE_INTERVAL)[0]
        assert (req.target_system, req.target_component, req.confirmation) == (SYSID, 1, 0)
        wait_for(lambda: any("stream rates set: ATTITUDE off, LOCAL_POSITION_NED 10 Hz" in ln for ln in lines), 2.0,
                 "the log line of the stream rates set")
        # A re-request would follow a HEARTBEAT the link took for a return or a reboot: let two heartbeat
        # timeouts' worth of them (0.6 s at 20 Hz) through the link.
        n = lnk.heartbeats_received
        wait_for(lambda: lnk.heartbeats_received >= n + 12, 3.0, "12 more HEARTBEATs through the link")
        assert lnk.stream_requests == 1
        assert rate_requests(fake) == PLAN_PARAMS  # asked once while the vehicle stays up
        fake.heartbeats_on = False
        wait_for(lambda: not lnk.status.alive, 2.0, "the link to count the vehicle lost")
        fake.heartbeats_on = True
        wait_for(lambda: rate_requests(fake) == PLAN_PARAMS * 2, 2.0,
                 "the stream-rate requests again")  # it may have rebooted: ask again
        assert lnk.link_losses == 1 and lnk.stream_requests == 2
    finally:
        lnk.close()


def test_stream_rates_left_alone_when_disabled(port_offset: int, fake: FakePx4) -> None:
    lnk = VehicleLink(default_endpoint(VEHICLE_ID, port_offset), SYSID, CURVE, stream_rates_hz=None)
    lnk.start()
    try:
        lnk.wait_heartbeat(2.0)
        assert lnk.arm().wait(2.0).ok  # a command sent after any request would have been: its ACK is back
        n = lnk.heartbeats_received
        wait_for(lambda: lnk.heartbeats_received >= n + 4, 2.0, "4 more HEARTBEATs through the link")
        assert rate_requests(fake) == [] and lnk.stream_requests == 0
    finally:
        lnk.close()


def test_vehicle_restart_regained(port_offset: int, fake: FakePx4, link: VehicleLink) -> None:
    wait_for(lambda: len(rate_requests(fake)) == len(DEFAULT_STREAM_RATES_HZ), 2.0,
             "the default stream-rate requests")
    fake.stop()  # the vehicle goes away (reboot): link lost, commands fail with a reason
    wait_for(lambda: not link.status.alive, 2.0, "the link to count the vehicle lost")
    res = link.arm().wait(3.0)
    assert res.outcome is CommandOutcome.TIMED_OUT and link.endpoint in res.reason
    again = FakePx4(port_offset)  # ... and comes back with a fresh state on the same ports
    again.thread.start()
    try:
        wait_for(lambda: link.status.alive, 2.0, "the link to count the vehicle alive")
        assert link.status.mode == "HOLD" and link.link_losses == 1
        wait_for(lambda: len(rate_requests(again)) == len(DEFAULT_STREAM_RATES_HZ), 2.0,
                 "the default stream-rate requests again")  # asked again
        assert link.arm().wait(2.0).ok
    finally:
        again.stop()


def test_idle_ticker_wakes_only_when_something_is_due(link: VehicleLink, fake: FakePx4) -> None:
    wait_for(lambda: len(rate_requests(fake)) == len(DEFAULT_STREAM_RATES_HZ), 2.0,
             "the default stream-rate requests")
    calls = []
    service = link._session.service

    def counting(now: float):
        calls.append(now)
        return service(now)

    link._session.service = counting  # type: ignore[method-assign]
    # Count the wakes over one period of our own heartbeat, from one HEARTBEAT sent to the next.
    h = link.heartbeats_sent
    wait_for(lambda: link.heartbeats_sent >= h + 1, 3.0, "our next HEARTBEAT")
    n0 = len(calls)
    wait_for(lambda: link.heartbeats_sent >= h + 2, 3.0, "the HEARTBEAT after it")
    window = calls[n0:]
    # our 1 Hz heartbeat and the vehicle's heartbeat deadline (0.3 s here), not a fixed 50 Hz tick
    assert 1 <= len(window) <= 10, window
    t0 = time.monotonic()
    assert link.arm().wait(2.0).ok  # a submitted command still goes out at once
    assert time.monotonic() - t0 < 0.1


def test_garbage_datagrams_survive(link: VehicleLink, fake: FakePx4, rng: np.random.Generator) -> None:
    for _ in range(20):
        fake.send_raw(bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)))
    fake.send_raw(b"\xfd" + bytes(rng.integers(0, 256, 40, dtype=np.uint8)))
    n0 = link.heartbeats_received
    wait_for(lambda: link.heartbeats_received > n0 + 2, 2.0, "3 more HEARTBEATs through the link")
    assert link.malformed_count > 0
    assert link.status.alive
    assert link.arm().wait(2.0).ok


def test_dead_endpoint_names_it(port_offset: int) -> None:
    lnk = VehicleLink(default_endpoint(VEHICLE_ID, port_offset), SYSID, CURVE)
    lnk.start()
    try:
        with pytest.raises(LinkError) as info:
            lnk.wait_heartbeat(0.3)
        assert default_endpoint(VEHICLE_ID, port_offset) in str(info.value)
        assert not lnk.status.alive
    finally:
        lnk.close()


def test_port_in_use_names_endpoint(port_offset: int) -> None:
    ep = default_endpoint(VEHICLE_ID, port_offset)
    first = VehicleLink(ep, SYSID, CURVE)
    first.start()
    try:
        second = VehicleLink(ep, SYSID, CURVE)
        with pytest.raises(LinkError) as info:
            second.start()
        assert ep in str(info.value) and "in use" in str(info.value)
    finally:
        first.close()


def test_udpout_endpoint_talks_first(port_offset: int, fake: FakePx4) -> None:
    ap_port, _ = px4.sitl_ports(VEHICLE_ID, port_offset)
    fake.peer = ("127.0.0.1", 9)  # nobody listens there: the fake learns our address from our first datagram
    lnk = VehicleLink(f"udpout:127.0.0.1:{ap_port}", SYSID, CURVE, command_timeout_s=0.1)
    lnk.start()
    try:
        assert lnk.wait_heartbeat(2.0).mode == "HOLD"
        assert lnk.arm().wait(2.0).ok
    finally:
        lnk.close()


def test_only_the_vehicles_frames_choose_whom_the_link_answers(port_offset: int, link: VehicleLink,
                                                               fake: FakePx4) -> None:
    """PX4 instances past 9 share one client port, and anyone on the host can send to it: a foreign system's
    heartbeat or a junk datagram from another port must not divert the setpoint stream (udpin link)."""
    _, client_port = px4.sitl_ports(VEHICLE_ID, port_offset)
    intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    intruder.bind(("127.0.0.1", 0))
    intruder.settimeout(0.05)
    other = mavlink2.MAVLink(None, srcSystem=SYSID + 7, srcComponent=1)
    try:
        for _ in range(20):
            intruder.sendto(other.heartbeat_encode(2, 12, 0, 0, 3).pack(other), ("127.0.0.1", client_port))
            intruder.sendto(b"\x00junk-not-mavlink\xff", ("127.0.0.1", client_port))
            link.send_rates_thrust(np.zeros(3), 5.0)
            time.sleep(0.01)
        wait_for(lambda: len(fake.of_type("SET_ATTITUDE_TARGET")) >= 20, 2.0,
                 "the 20 setpoints at the fake")  # all of it reached the vehicle
        got: list[bytes] = []  # what reached the intruder meanwhile, already in its socket
        with contextlib.suppress(TimeoutError):
            while True:
                got.append(intruder.recv(2048))
        assert got == []  # nothing the link sent went to the intruder
    finally:
        intruder.close()
