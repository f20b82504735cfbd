"""A stock MAVSDK program flies ONE vehicle of a running mock fleet as it would PX4 SITL instance 1, unchanged from
test_mock_mavsdk.py: connect, see a PX4 quad, read position and attitude, arm, take off, offboard attitude-rate
setpoints (20 Hz, type_mask 128), stop, land, auto-disarm; the fleet's other vehicle stays on the floor, disarmed.
ROS_DOMAIN_ID 63, MAVLink port offset 31200 (ranges 62-64, 31000-31900). Bounded: about 30 s.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.mavlink import px4

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk (PyPI, requirements-dev.txt) is not installed")

REPO = Path(__file__).resolve().parents[1]
DOMAIN_ID = 63
OFFSET = 31200
VEHICLE_ID = 2  # flown by MAVSDK
OTHER_ID = 1  # the fleet's other vehicle, watched with pymavlink
YAW_RATE_DEG = 30.0


def wait_for(pred: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if pred():
                return True
        except Exception:  # noqa: BLE001 - telemetry not there yet
            pass
        time.sleep(0.1)
    return False


@pytest.fixture
def mock_process() -> Iterator[subprocess.Popen[str]]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.nodes.mock_fleet", "--ros-args",
           "-p", f"ids:=[{OTHER_ID}, {VEHICLE_ID}]", "-p", f"mavlink_port_offset:={OFFSET}",
           "-p", "MIS_TAKEOFF_ALT:=1.5"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate(timeout=5.0)
        print(f"--- mock fleet exit {proc.returncode}:\n{out[-3000:]}")


class Watcher:
    """The newest HEARTBEAT and LOCAL_POSITION_NED of a vehicle, read from its client port with pymavlink."""

    def __init__(self, vehicle_id: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", px4.sitl_ports(vehicle_id, OFFSET)[1]))
        self.sock.setblocking(False)
        self.last: dict[str, mavlink2.MAVLink_message] = {}
        self.sources: set[int] = set()

    def drain(self) -> bool:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return True
            for m in mavlink2.MAVLink(None).parse_buffer(data) or []:
                self.sources.add(m.get_srcSystem())
                self.last[m.get_type()] = m


def test_mavsdk_flies_one_vehicle_of_the_fleet(mock_process: subprocess.Popen[str]) -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import AttitudeRate, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    _, client_port = px4.sitl_ports(VEHICLE_ID, OFFSET)
    other = Watcher(OTHER_ID)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        # MAVSDK listens on the client port, as it does for PX4 SITL (udpin://0.0.0.0:14540), loopback only here.
        sdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        assert system.is_connected() and system.has_autopilot()
        assert system.get_system_id() == VEHICLE_ID
        assert int(system.autopilot_type()) == int(mavsdk.Autopilot.PX4)
        assert system.vehicle_type() == mavsdk.Vehicle.MULTICOPTER  # MAV_TYPE_QUADROTOR
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        assert wait_for(lambda: telemetry.health().is_global_position_ok and telemetry.health().is_home_position_ok
                        and telemetry.health().is_armable, 8.0), telemetry.health()
        pos = telemetry.position()
        assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6) and pos.relative_altitude_m == pytest.approx(0.0)
        assert math.isfinite(telemetry.attitude_euler().yaw_deg)
        assert telemetry.flight_mode() == FlightMode.HOLD and not telemetry.armed()

        action.arm()
        assert wait_for(telemetry.armed, 3.0)
        action.takeoff()
        assert wait_for(lambda: telemetry.position().relative_altitude_m > 1.3 and telemetry.in_air(), 10.0)
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0)  # takeoff done -> Hold

        hover = 0.2551  # the default quad's hover throttle (arctan curve, 0.410 kg)
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, YAW_RATE_DEG, hover))
        offboard.start()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0)
        yaw0 = telemetry.attitude_euler().yaw_deg
        time.sleep(1.5)
        w = telemetry.attitude_angular_velocity_body()
        assert w.yaw_rad_s == pytest.approx(math.radians(YAW_RATE_DEG), abs=0.1)  # deg -> rad, as PX4 reads it
        dyaw = (telemetry.attitude_euler().yaw_deg - yaw0 + 180.0) % 360.0 - 180.0
        assert 20.0 < dyaw < 70.0, dyaw  # about 30 deg/s for 1.5 s
        assert telemetry.flight_mode() == FlightMode.OFFBOARD and telemetry.armed()

        offboard.stop()  # stops the stream, then Hold
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0)
        action.land()
        assert wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 3.0)
        assert wait_for(lambda: not telemetry.armed(), 10.0)  # lands, then COM_DISARM_LAND
        assert not telemetry.in_air()
        # Meanwhile the fleet's other vehicle streamed to its own port, untouched (fresh messages: the socket's
        # buffer held only the oldest).
        other.drain()
        other.last.clear()
        assert wait_for(lambda: other.drain() and {"HEARTBEAT", "LOCAL_POSITION_NED"} <= set(other.last), 3.0)
        assert other.sources == {OTHER_ID}
        hb, lp = other.last["HEARTBEAT"], other.last["LOCAL_POSITION_NED"]
        assert not hb.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 0x3040000
        assert lp.z == pytest.approx(0.0)
    finally:
        sdk.destroy()
        other.sock.close()
    assert mock_process.poll() is None
