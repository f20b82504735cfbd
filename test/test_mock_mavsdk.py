"""A stock MAVSDK program flies the mock vehicle as it would PX4 SITL: connect, see a PX4 quad, read position and
attitude, arm, take off, offboard attitude-rate setpoints (20 Hz, type_mask 128), stop, land, auto-disarm.
A leased ROS domain and MAVLink port offset (conftest). Bounded: about 30 s.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest
from harness import Reaper
from mavsdk_flight import fly_px4_quad, running_mock

from bpe_quadrotor_ros.mavlink import px4

pytestmark = pytest.mark.flight

pytest.importorskip("mavsdk", reason="mavsdk (PyPI, requirements-dev.txt) is not installed")

VEHICLE_ID = 1


@pytest.fixture
def mock_process(ros_domain: int, port_offset: int, reaper: Reaper) -> Iterator[subprocess.Popen[str]]:
    ros_args = ["-p", f"id:={VEHICLE_ID}", "-p", f"mavlink_port_offset:={port_offset}", "-p", "MIS_TAKEOFF_ALT:=1.5"]
    with running_mock("bpe_quadrotor_ros.mock.vehicle_node", ros_args, ros_domain, "mock", reaper) as proc:
        yield proc


def test_mavsdk_flies_the_mock(mock_process: subprocess.Popen[str], port_offset: int) -> None:
    _, client_port = px4.sitl_ports(VEHICLE_ID, port_offset)
    fly_px4_quad(client_port, VEHICLE_ID)
    assert mock_process.poll() is None
