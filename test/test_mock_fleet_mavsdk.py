"""A stock MAVSDK program flies ONE vehicle of a running mock fleet as it would PX4 SITL instance 1, the same flight
as test_mock_mavsdk.py (mavsdk_flight.fly_px4_quad): connect, see a PX4 quad, read position and attitude, arm,
take off, offboard attitude-rate setpoints (20 Hz, type_mask 128), stop, land, auto-disarm; the fleet's other
vehicle stays on the floor, disarmed. A leased ROS domain and MAVLink port offset (conftest). Bounded: about 30 s.
"""

from __future__ import annotations

import socket
import subprocess
from collections.abc import Iterator

import pytest
from harness import Reaper, wait_for
from mavsdk_flight import fly_px4_quad, running_mock
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.mavlink import px4

pytestmark = pytest.mark.flight

pytest.importorskip("mavsdk", reason="mavsdk (PyPI, requirements-dev.txt) is not installed")

VEHICLE_ID = 2  # flown by MAVSDK
OTHER_ID = 1  # the fleet's other vehicle, watched with pymavlink


@pytest.fixture
def mock_process(ros_domain: int, port_offset: int, reaper: Reaper) -> Iterator[subprocess.Popen[str]]:
    ros_args = ["-p", f"ids:=[{OTHER_ID}, {VEHICLE_ID}]", "-p", f"mavlink_port_offset:={port_offset}",
                "-p", "MIS_TAKEOFF_ALT:=1.5"]  # fmt: skip
    with running_mock("bpe_quadrotor_ros.mock.fleet_node", ros_args, ros_domain, "mock fleet", reaper) as proc:
        yield proc


class Watcher:
    """The newest HEARTBEAT and LOCAL_POSITION_NED of a vehicle, read from its client port with pymavlink."""

    def __init__(self, vehicle_id: int, offset: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", px4.sitl_ports(vehicle_id, offset)[1]))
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


def test_mavsdk_flies_one_vehicle_of_the_fleet(mock_process: subprocess.Popen[str], port_offset: int) -> None:
    _, client_port = px4.sitl_ports(VEHICLE_ID, port_offset)
    other = Watcher(OTHER_ID, port_offset)
    try:
        fly_px4_quad(client_port, VEHICLE_ID)
        # Meanwhile the fleet's other vehicle streamed to its own port, untouched (fresh messages: the socket's
        # buffer held only the oldest).
        other.drain()
        other.last.clear()
        wait_for(lambda: other.drain() and {"HEARTBEAT", "LOCAL_POSITION_NED"} <= set(other.last), 3.0,
                 "a fresh HEARTBEAT and LOCAL_POSITION_NED of the other vehicle", poll_s=0.1)
        assert other.sources == {OTHER_ID}
        hb, lp = other.last["HEARTBEAT"], other.last["LOCAL_POSITION_NED"]
        assert not hb.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 0x3040000
        assert lp.z == pytest.approx(0.0)
    finally:
        other.sock.close()
    assert mock_process.poll() is None
