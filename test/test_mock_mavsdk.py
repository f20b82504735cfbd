"""A stock MAVSDK program flies the mock vehicle as it would PX4 SITL: connect, see a PX4 quad, read position and
attitude, arm, take off, offboard attitude-rate setpoints (20 Hz, type_mask 128), stop, land, auto-disarm.
ROS_DOMAIN_ID 53, MAVLink port offset 2030 (ranges 50-59, 2000-2099). Bounded: about 30 s.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest
from mavsdk_flight import fly_px4_quad, running_mock

from bpe_quadrotor_ros.mavlink import px4

pytest.importorskip("mavsdk", reason="mavsdk (PyPI, requirements-dev.txt) is not installed")

DOMAIN_ID = 53
OFFSET = 2030
VEHICLE_ID = 1


@pytest.fixture
def mock_process() -> Iterator[subprocess.Popen[str]]:
    ros_args = ["-p", f"id:={VEHICLE_ID}", "-p", f"mavlink_port_offset:={OFFSET}", "-p", "MIS_TAKEOFF_ALT:=1.5"]
    with running_mock("bpe_quadrotor_ros.mock.vehicle_node", ros_args, DOMAIN_ID, "mock") as proc:
        yield proc


def test_mavsdk_flies_the_mock(mock_process: subprocess.Popen[str]) -> None:
    _, client_port = px4.sitl_ports(VEHICLE_ID, OFFSET)
    fly_px4_quad(client_port, VEHICLE_ID)
    assert mock_process.poll() is None
