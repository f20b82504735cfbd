"""The mock vehicle node as a process: mocap over DDS (rate, ENU), HEARTBEAT over UDP, two mocks side by side,
clean exit on SIGTERM/SIGINT, bad parameters refused. Each test on a leased ROS domain and MAVLink port offset
(conftest)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from harness import Reaper
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.mavlink import px4

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]
MODULE = "bpe_quadrotor_ros.mock.vehicle_node"


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


@pytest.fixture
def start(ros_domain: int, port_offset: int, reaper: Reaper) -> Callable[..., subprocess.Popen[str]]:
    """Start a mock vehicle process of id ``vehicle_id`` with extra ``params`` in the test's domain and ports."""

    def start_one(vehicle_id: int, *params: str) -> subprocess.Popen[str]:
        cmd = [sys.executable, "-m", MODULE, "--ros-args", "-p", f"id:={vehicle_id}",
               "-p", f"mavlink_port_offset:={port_offset}", *params]  # fmt: skip
        return reaper.add(subprocess.Popen(cmd, cwd=REPO, env=_env(ros_domain), stdout=subprocess.PIPE,
                                           stderr=subprocess.STDOUT, text=True, start_new_session=True))

    return start_one


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGTERM) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=5.0)
    return int(proc.returncode), out


@pytest.fixture
def mocks() -> Iterator[list[subprocess.Popen[str]]]:
    procs: list[subprocess.Popen[str]] = []
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                stop(p)


def heartbeats(port: int, seconds: float) -> list[mavlink2.MAVLink_message]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.2)
    out: list[mavlink2.MAVLink_message] = []
    deadline = time.monotonic() + seconds
    try:
        while time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(4096)
            except TimeoutError:
                continue
            out.extend(m for m in mavlink2.MAVLink(None).parse_buffer(data) or [] if m.get_type() == "HEARTBEAT")
            if len(out) >= 2:
                break
    finally:
        sock.close()
    return out


@pytest.mark.slow
def test_mocap_rate_enu_and_heartbeats_of_two_mocks(mocks: list[subprocess.Popen[str]],
                                                    start: Callable[..., subprocess.Popen[str]], ros_domain: int,
                                                    port_offset: int) -> None:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.executors import SingleThreadedExecutor

    from bpe_quadrotor_ros.ros import io as ros_io

    mocks.append(start(1, "-p", "initial_position:=[1.5, -2.0]", "-p", "mocap_hz:=50.0"))
    mocks.append(start(2, "-p", "initial_position:=[0.0, 3.0]"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)  # localhost discovery: the session's environment (conftest)
    node = rclpy.create_node("mock_node_test", context=ctx)
    got: dict[str, list[tuple[float, object]]] = {"p1": [], "p2": [], "t1": []}
    node.create_subscription(PoseStamped, ros_io.topic_for(ros_io.POSE_TOPIC, 1),
                             lambda m: got["p1"].append((time.monotonic(), m)), ros_io.SENSOR_QOS)
    node.create_subscription(PoseStamped, ros_io.topic_for(ros_io.POSE_TOPIC, 2),
                             lambda m: got["p2"].append((time.monotonic(), m)), ros_io.SENSOR_QOS)
    node.create_subscription(TwistStamped, ros_io.topic_for(ros_io.TWIST_TOPIC, 1),
                             lambda m: got["t1"].append((time.monotonic(), m)), ros_io.SENSOR_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not (len(got["p1"]) > 5 and len(got["p2"]) > 5):
            ex.spin_once(timeout_sec=0.05)
        assert got["p1"] and got["p2"], [stop(p)[1][-2000:] for p in mocks]
        t0, n0 = time.monotonic(), len(got["p1"])
        while time.monotonic() < t0 + 2.0:
            ex.spin_once(timeout_sec=0.02)
        window = got["p1"][n0:]
        rate = len(window) / 2.0
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in window]  # type: ignore[attr-defined]
        stamp_rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        # Capture stamps are 1/50 s apart; arrivals may thin out on a loaded 2-core machine, never exceed 50 Hz.
        assert 42.0 <= stamp_rate <= 55.0, stamp_rate
        assert 25.0 <= rate <= 55.0, rate
        m1 = got["p1"][-1][1]
        assert m1.header.frame_id == "world"  # type: ignore[attr-defined]
        p = m1.pose.position  # type: ignore[attr-defined]
        assert (p.x, p.y, p.z) == pytest.approx((-2.0, 1.5, 0.0), abs=1e-6)  # NED (1.5, -2, 0) in ENU
        q = m1.pose.orientation  # type: ignore[attr-defined]
        assert abs(q.w) == pytest.approx(abs(q.z), abs=1e-6)  # facing north = ENU yaw +90 deg
        p2 = got["p2"][-1][1].pose.position  # type: ignore[attr-defined]
        assert (p2.x, p2.y) == pytest.approx((3.0, 0.0), abs=1e-6)
        assert got["t1"]
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    for k in (1, 2):
        _, client = px4.sitl_ports(k, port_offset)
        hb = heartbeats(client, 5.0)
        assert hb, f"no HEARTBEAT on {client}"
        assert (hb[0].get_srcSystem(), hb[0].type, hb[0].autopilot, hb[0].custom_mode) == (k, 2, 12, 0x3040000)
    code1, out1 = stop(mocks[0], signal.SIGTERM)
    code2, out2 = stop(mocks[1], signal.SIGINT)
    assert (code1, code2) == (0, 0), (out1[-2000:], out2[-2000:])
    assert "stopped by signal SIGTERM" in out1 and "stopped by signal SIGINT" in out2
    assert "Traceback" not in out1 + out2


@pytest.mark.slow
def test_bad_parameters_fail_fast(mocks: list[subprocess.Popen[str]],
                                  start: Callable[..., subprocess.Popen[str]]) -> None:
    cases = {"offboard_loss_action": ("-p", "offboard_loss_action:=DANCE"),
             "no_such_parameter": ("-p", "no_such_parameter:=1.0"),
             "initial_position": ("-p", "initial_position:=[1.0, 2.0, 3.0]"),
             "mocap_hz": ("-p", "mocap_hz:=100")}  # an int for a double: rclpy's type error, one line too
    for _, args in cases.items():
        mocks.append(start(3, *args))
    for (name, _), p in zip(cases.items(), mocks, strict=True):
        p.wait(timeout=30.0)
        code, out = stop(p)
        assert code == 2 and name in out and "Traceback" not in out, out[-2000:]
