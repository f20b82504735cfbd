"""The mock fleet as a process: every vehicle's mocap over DDS at the rate (ENU, start from the config), each vehicle
its own MAVLink endpoint (ports, system id, latching; junk never latches), two vehicles of one fleet flown
independently, a peer's bad command cannot end it, a stalled loop skips (no burst) and logs once, SIGTERM/SIGINT exit 0
(also while stopped), bad parameters exit 2 with one line. Each test on a leased ROS domain and MAVLink port offset
(conftest)."""

from __future__ import annotations

import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from harness import Reaper, wait_for
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.mavlink import px4

pytestmark = [pytest.mark.process, pytest.mark.slow]  # every test here takes seconds

REPO = Path(__file__).resolve().parents[1]
MODULE = "bpe_quadrotor_ros.mock.fleet_node"
Start = Callable[..., subprocess.Popen[str]]  # the ``start`` fixture
NAN = math.nan


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


@pytest.fixture
def start(ros_domain: int, port_offset: int, reaper: Reaper) -> Start:
    """Start a mock fleet process with ``params`` in the test's domain, at its port offset unless ``offset``."""

    def start_one(*params: str, offset: int = port_offset, stderr: Any = subprocess.STDOUT) -> subprocess.Popen[str]:
        cmd = [sys.executable, "-m", MODULE, "--ros-args", "-p", f"mavlink_port_offset:={offset}", *params]
        return reaper.add(subprocess.Popen(cmd, cwd=REPO, env=_env(ros_domain), stdout=subprocess.PIPE,
                                           stderr=stderr, text=True, start_new_session=True))

    return start_one


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM, timeout: float = 10.0) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=5.0)
        return -999, out
    return int(proc.returncode), out


@pytest.fixture
def fleets() -> Iterator[list[subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                stop(p, signal.SIGKILL)


class Gcs:
    """A pymavlink ground station for one vehicle: a socket on the vehicle's SITL client port (as MAVSDK binds it),
    the newest message of each type, and the COMMAND_ACKs."""

    def __init__(self, vehicle_id: int, offset: int, bind_client_port: bool = True) -> None:
        self.vehicle_id = vehicle_id
        ap_port, cl_port = px4.sitl_ports(vehicle_id, offset)
        self.autopilot = ("127.0.0.1", ap_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", cl_port if bind_client_port else 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        self.last: dict[str, Any] = {}
        self.sources: set[int] = set()
        self.acks: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.autopilot)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(self.mav.command_long_encode(self.vehicle_id, 1, cmd, 0, *p))

    def ack(self, cmd: int) -> int | None:
        results = [a.result for a in self.acks if a.command == cmd]
        return results[-1] if results else None

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            for m in mavlink2.MAVLink(None).parse_buffer(data) or []:
                self.sources.add(m.get_srcSystem())
                self.last[m.get_type()] = m
                if m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)

    def close(self) -> None:
        self.sock.close()


def pump_all(gcss: list[Gcs]) -> Callable[[float], None]:
    def pump(timeout: float) -> None:
        select.select([g.sock for g in gcss], [], [], timeout)
        for g in gcss:
            g.drain()

    return pump


def test_mocap_of_every_vehicle_at_the_rate_from_the_config(fleets: list[subprocess.Popen[str]], start: Start,
                                                            ros_domain: int) -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.executors import SingleThreadedExecutor

    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config
    from bpe_quadrotor_ros.ros import io as ros_io

    fleets.append(start("-p", "config_file:=paper_flight", "-p", "mocap_hz:=50.0"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)  # localhost discovery: the session's environment (conftest)
    node = rclpy.create_node("mock_fleet_test", context=ctx)
    got: dict[tuple[str, int], list[Any]] = {}
    for k in (1, 2, 3):
        for kind, typ, pattern in (("pose", PoseStamped, ros_io.POSE_TOPIC), ("twist", TwistStamped,
                                                                            ros_io.TWIST_TOPIC)):
            box = got.setdefault((kind, k), [])
            node.create_subscription(typ, ros_io.topic_for(pattern, k), box.append, ros_io.SENSOR_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        def spin(timeout: float) -> None:
            ex.spin_once(timeout_sec=timeout)

        wait_for(lambda: all(len(v) > 5 for v in got.values()), 30.0,
                 lambda: f"mocap of every vehicle ({ {k: len(v) for k, v in got.items()} }, "
                         f"{stop(fleets[0])[1][-3000:]})",
                 poll_s=0.05, between=spin)
        n0 = {k: len(v) for k, v in got.items()}
        t0 = time.monotonic()
        while time.monotonic() < t0 + 2.0:
            spin(0.05)
        window = time.monotonic() - t0
        for key, msgs in got.items():
            new = msgs[n0[key]:]
            stamps = [ros_io.stamp_to_sec(m.header.stamp) for m in new]
            stamp_rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
            # Capture stamps are 1/50 s apart; arrivals may thin out on a loaded 2-core machine, never exceed 50 Hz.
            assert 42.0 <= stamp_rate <= 52.0, (key, stamp_rate)
            assert 25.0 <= len(new) / window <= 55.0, (key, len(new) / window)
            assert new[-1].header.frame_id == "world"
        cfg = load_config(resolve_config("paper_flight"))
        for k in (1, 2, 3):
            p = got[("pose", k)][-1].pose.position
            x_ned, y_ned = cfg.start_xy(k)  # the agent's spawn point (test_spawn.py), else its slot at t = 0
            assert (p.x, p.y, p.z) == pytest.approx((y_ned, x_ned, 0.0), abs=1e-6)  # ENU of the NED start, floor
            v = got[("twist", k)][-1].twist.linear
            assert (v.x, v.y, v.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    code, out = stop(fleets[0], signal.SIGTERM)
    assert code == 0, out[-3000:]
    assert "stopped by signal SIGTERM" in out and "Traceback" not in out
    assert "(slowest of 3 vehicle(s))" in out


def test_each_vehicle_is_its_own_endpoint_and_a_peer_cannot_end_it(fleets: list[subprocess.Popen[str]], start: Start,
                                                                   port_offset: int) -> None:
    fleets.append(start("-p", "ids:=[2, 5, 12]"))
    # A GCS on an ephemeral port: each vehicle streams to its client port until we speak, then latches to us.
    gcss = [Gcs(k, port_offset, bind_client_port=False) for k in (2, 5, 12)]
    pump = pump_all(gcss)
    try:
        def greet(timeout: float) -> None:  # a GCS heartbeat per pump until each vehicle answers us
            for g in gcss:
                g.send(g.mav.heartbeat_encode(px4.MAV_TYPE_GCS, px4.MAV_AUTOPILOT_INVALID, 0, 0, 4))
            pump(timeout)

        wait_for(lambda: all("HEARTBEAT" in g.last for g in gcss), 30.0,
                 lambda: f"a HEARTBEAT of every vehicle ({stop(fleets[0])[1][-3000:]})", poll_s=0.05, between=greet)
        for g in gcss:
            hb = g.last["HEARTBEAT"]
            assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot, hb.custom_mode) == \
                (g.vehicle_id, 1, 2, 12, 0x3040000)
            assert g.sources == {g.vehicle_id}  # nothing of the other vehicles on this link
        # COMMAND_LONG 510 GET_MESSAGE_INTERVAL for an id past uint16 once ended the process (struct.error).
        bad = gcss[0]
        bad.command(px4.MAV_CMD_GET_MESSAGE_INTERVAL, 70000.0)
        bad.sock.sendto(b"\xfd\xff" + bytes(300), bad.autopilot)  # garbage
        wait_for(lambda: bad.ack(px4.MAV_CMD_GET_MESSAGE_INTERVAL) is not None, 5.0,
                 "the ACK of the bad GET_MESSAGE_INTERVAL", poll_s=0.05, between=pump)
        assert bad.ack(px4.MAV_CMD_GET_MESSAGE_INTERVAL) == px4.MAV_RESULT_DENIED
        for g in gcss:
            g.last.clear()
        wait_for(lambda: all("HEARTBEAT" in g.last for g in gcss), 3.0,
                 "a HEARTBEAT of every vehicle", poll_s=0.05, between=pump)  # everyone still alive
        assert fleets[0].poll() is None
    finally:
        for g in gcss:
            g.close()
    code, out = stop(fleets[0], signal.SIGINT)
    assert code == 0 and "stopped by signal SIGINT" in out and "Traceback" not in out, out[-3000:]
    assert "GET_MESSAGE_INTERVAL of a message id above 65535 denied" in out


def test_junk_datagrams_never_divert_telemetry(fleets: list[subprocess.Popen[str]], start: Start,
                                               port_offset: int) -> None:
    """Issue 9: a 17-byte junk datagram (or a truncated frame, a bad CRC) sent before or after the controller's first
    frame never chooses the partner: the listener on the client port, then the controller, get all the telemetry,
    the junk's port gets none, and the exit summary counts the junk."""
    fleets.append(start("-p", "ids:=[3]"))
    listener = Gcs(3, port_offset)  # on the SITL client port: gets the telemetry until a well-formed frame latches
    ctl = Gcs(3, port_offset, bind_client_port=False)  # the controller, speaking first from an ephemeral port
    junk = Gcs(3, port_offset, bind_client_port=False)
    hb = ctl.mav.heartbeat_encode(px4.MAV_TYPE_GCS, px4.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(ctl.mav)
    bad_crc = bytes(hb[:-1]) + bytes((hb[-1] ^ 0xFF,))
    junks = [b"\x00junk-datagram!!\xfd", hb[:-4], bad_crc]
    pump = pump_all([listener, ctl, junk])
    try:
        wait_for(lambda: "HEARTBEAT" in listener.last, 30.0,
                 lambda: f"a HEARTBEAT at the listener ({stop(fleets[0])[1][-3000:]})", poll_s=0.05, between=pump)
        for j in junks:  # before the controller's first frame
            junk.sock.sendto(j, junk.autopilot)
        listener.last.clear()
        wait_for(lambda: {"HEARTBEAT", "ATTITUDE"} <= set(listener.last), 3.0,
                 "HEARTBEAT and ATTITUDE at the listener", poll_s=0.05, between=pump)
        assert not junk.last and not ctl.last
        ctl.send(ctl.mav.heartbeat_encode(px4.MAV_TYPE_GCS, px4.MAV_AUTOPILOT_INVALID, 0, 0, 4))
        wait_for(lambda: "HEARTBEAT" in ctl.last, 3.0, "a HEARTBEAT at the controller", poll_s=0.05, between=pump)
        for j in junks:  # after it
            junk.sock.sendto(j, junk.autopilot)
        pump(0.3)
        listener.last.clear()
        ctl.last.clear()
        wait_for(lambda: {"HEARTBEAT", "ATTITUDE"} <= set(ctl.last), 3.0,
                 "HEARTBEAT and ATTITUDE at the controller", poll_s=0.05, between=pump)
        pump(0.2)
        assert not junk.last and not junk.sources and not listener.last
    finally:
        for g in (listener, ctl, junk):
            g.close()
    code, out = stop(fleets[0], signal.SIGTERM)
    assert code == 0 and "Traceback" not in out, out[-3000:]
    assert re.search(r"tx datagrams, 6 junk rx", out), out[-3000:]
    assert out.count("datagram without a well-formed MAVLink frame ignored") == 1


def test_two_vehicles_of_one_fleet_fly_independently(fleets: list[subprocess.Popen[str]], start: Start,
                                                     port_offset: int) -> None:
    fleets.append(start("-p", "ids:=[1, 2, 3]", "-p", "MIS_TAKEOFF_ALT:=1.5"))
    g1, g2, g3 = gcss = [Gcs(k, port_offset) for k in (1, 2, 3)]
    pump = pump_all(gcss)

    def z(g: Gcs) -> float:
        lp = g.last.get("LOCAL_POSITION_NED")
        return math.nan if lp is None else float(lp.z)

    def armed(g: Gcs) -> bool:
        hb = g.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED)

    try:
        wait_for(lambda: all("HEARTBEAT" in g.last for g in gcss), 30.0,
                 lambda: f"a HEARTBEAT of every vehicle ({stop(fleets[0])[1][-3000:]})", poll_s=0.05, between=pump)
        g1.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        g1.command(px4.MAV_CMD_NAV_TAKEOFF)  # NaN altitude: MIS_TAKEOFF_ALT above home
        wait_for(lambda: g1.ack(px4.MAV_CMD_NAV_TAKEOFF) is not None, 3.0,
                 "the ACK of vehicle 1's take-off", poll_s=0.05, between=pump)
        assert (g1.ack(400), g1.ack(22)) == (0, 0)
        wait_for(lambda: z(g1) < -1.3, 10.0,
                 lambda: f"vehicle 1 above 1.3 m ({g1.last.get('LOCAL_POSITION_NED')})", poll_s=0.05, between=pump)
        assert z(g2) == pytest.approx(0.0) and not armed(g2) and not armed(g3)  # the others stay on the floor
        g2.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        g2.command(px4.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + 0.8)  # param7: AMSL, 0.8 m above the floor
        wait_for(lambda: abs(z(g2) + 0.8) < 0.15 and g2.last["HEARTBEAT"].custom_mode == 0x3040000, 10.0,
                 "vehicle 2 holding at 0.8 m", poll_s=0.05, between=pump)
        g1.command(px4.MAV_CMD_NAV_LAND)
        wait_for(lambda: not armed(g1), 15.0, "vehicle 1 disarmed", poll_s=0.05,
                 between=pump)  # lands, then COM_DISARM_LAND
        assert z(g1) == pytest.approx(0.0, abs=0.02)
        assert armed(g2) and abs(z(g2) + 0.8) < 0.15 and not armed(g3)  # vehicle 2 still holds
    finally:
        for g in gcss:
            g.close()
    code, out = stop(fleets[0], signal.SIGTERM)
    assert code == 0, out[-3000:]
    assert "vehicle 1: armed" in out and "vehicle 2: mode TAKEOFF" in out and "vehicle 3: armed" not in out


SUMMARY = re.compile(r"in ([\d.]+) s .*loop: (\d+) iterations \(([\d.]+) Hz, target ([\d.]+)\), (\d+) periods skipped")


def test_a_stalled_loop_skips_without_burst_and_a_signal_ends_it_while_starved(
        fleets: list[subprocess.Popen[str]], start: Start, port_offset: int) -> None:
    fleets.append(start("-p", "ids:=[1, 2]", "-p", "mocap_hz:=100.0"))
    proc = fleets[0]
    g = Gcs(1, port_offset)
    try:
        wait_for(lambda: "HEARTBEAT" in g.last, 30.0, "a HEARTBEAT of vehicle 1", poll_s=0.05, between=pump_all([g]))
    finally:
        g.close()
    for _ in range(2):
        proc.send_signal(signal.SIGSTOP)  # starved: not scheduled at all, longer than the physics flies (0.5 s)
        time.sleep(0.8)
        proc.send_signal(signal.SIGCONT)
        time.sleep(0.5)
    proc.send_signal(signal.SIGSTOP)
    proc.send_signal(signal.SIGTERM)  # arrives while stopped
    time.sleep(0.3)
    proc.send_signal(signal.SIGCONT)
    t_stop = time.monotonic()
    code, out = stop(proc, signal.SIGTERM, timeout=5.0)
    assert code == 0 and time.monotonic() - t_stop < 3.0, out[-3000:]
    assert "stopped by signal SIGTERM" in out and "Traceback" not in out
    assert out.count("loop fell behind its deadlines") == 1  # logged once ...
    m = SUMMARY.search(out)
    assert m is not None, out[-2000:]
    elapsed, iterations, skipped = float(m.group(1)), int(m.group(2)), int(m.group(5))
    assert skipped >= 140, m.group(0)  # ... and counted: two 0.8 s stalls of 10 ms periods (the loop ends in the third)
    # No burst: the stalled periods were skipped, not caught up (a burst would run about elapsed x 100 iterations).
    assert iterations <= (elapsed - 1.6) * 100.0, m.group(0)
    assert out.count("physics fell behind real time") == 2  # one line per vehicle, once


def test_bad_parameters_exit_2_with_one_line(fleets: list[subprocess.Popen[str]], start: Start,
                                             port_offset: int) -> None:
    cases = {
        "parameter ids: each must be >= 1 (range [1, 254]), got [0, 1]": ("-p", "ids:=[0, 1]"),
        "ids: duplicates": ("-p", "ids:=[1, 1]"),
        "ids: required without config_file": (),
        "no agent with id 7": ("-p", "config_file:=paper_flight", "-p", "ids:=[1, 7]"),
        "unknown parameter(s) id (known: ": ("-p", "id:=1", "-p", "ids:=[1]"),
        "mocap_hz": ("-p", "mocap_hz:=100", "-p", "ids:=[1]"),  # an int for a double
        "ids": ("-p", "ids:=3"),  # an int for an int array
        "offboard_loss_action": ("-p", "offboard_loss_action:=DANCE", "-p", "ids:=[1]"),
        "mocap_dropout: must be < 1 (range [0, 1)), got 1.0": ("-p", "mocap_dropout:=1.0", "-p", "ids:=[1]"),
        "no_such.yaml": ("-p", "config_file:=/no_such.yaml"),
        "mavlink_address: expected an IPv4 address": ("-p", "mavlink_address:=arena", "-p", "ids:=[1]"),
        "cannot bind UDP 192.0.2.1:": ("-p", "mavlink_address:=192.0.2.1", "-p", "ids:=[1]"),  # not this host's
    }
    for i, args in enumerate(cases.values()):
        fleets.append(start(*args, offset=port_offset + 20 + 3 * i, stderr=subprocess.PIPE))
    for text, p in zip(cases, fleets, strict=True):
        out, err = p.communicate(timeout=60.0)
        lines = err.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, (text, p.returncode, err[-2000:])
        assert lines[0].startswith("mock_fleet: error: ") and text in lines[0], (text, lines)
