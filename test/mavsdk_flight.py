"""Shared by the MAVSDK flight tests: start a mock vehicle process and reap it, and fly one vehicle with a stock
MAVSDK program as one would fly PX4 SITL (connect, see a PX4 quad, read position and attitude, arm, take off,
offboard attitude-rate setpoints, stop, land, auto-disarm), asserting each step.

The caller skips its module first (``pytest.importorskip("mavsdk")``); mavsdk is imported here only when flying.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import pytest
from harness import Reaper, wait_for

REPO = Path(__file__).resolve().parents[1]
HOVER_THROTTLE = 0.2551  # the mock's default quad's hover throttle (arctan curve, 0.410 kg)
YAW_RATE_DEG = 30.0  # [deg/s, FRD body] commanded in offboard
TELEMETRY_NOT_YET = (Exception,)  # what a MAVSDK telemetry read raises before its first message


@contextmanager
def running_mock(module: str, ros_args: Sequence[str], domain_id: int, label: str,
                 reaper: Reaper) -> Iterator[subprocess.Popen[str]]:
    """Run ``python -m module --ros-args *ros_args`` from the repository in ROS domain ``domain_id`` (localhost
    discovery), registered with ``reaper``; on exit SIGTERM it (SIGKILL its process group after 10 s) and print
    ``label``, the exit code and the output's tail."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain_id),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
        PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
    )
    cmd = [sys.executable, "-m", module, "--ros-args", *ros_args]
    proc = reaper.add(subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    ))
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
        print(f"--- {label} exit {proc.returncode}:\n{out[-3000:]}")


def fly_px4_quad(client_port: int, vehicle_id: int) -> None:
    """Fly the vehicle behind ``client_port`` with MAVSDK, asserting every step, and land it disarmed.

    client_port: the UDP port MAVSDK listens on (``px4.sitl_ports(id, offset)[1]``); vehicle_id: the MAVLink
    system id it must discover. Offboard holds ``YAW_RATE_DEG`` for 1.5 s; the mock must take off to 1.5 m
    (``MIS_TAKEOFF_ALT``). About 20 s.
    """
    import mavsdk
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import AttitudeRate, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        # MAVSDK listens on the client port, as it does for PX4 SITL (udpin://0.0.0.0:14540), loopback only here.
        sdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
        system = sdk.first_autopilot(20.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        assert system.is_connected() and system.has_autopilot()
        assert system.get_system_id() == vehicle_id
        assert int(system.autopilot_type()) == int(mavsdk.Autopilot.PX4)
        assert system.vehicle_type() == mavsdk.Vehicle.MULTICOPTER  # MAV_TYPE_QUADROTOR
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        wait_for(
            lambda: (
                telemetry.health().is_global_position_ok
                and telemetry.health().is_home_position_ok
                and telemetry.health().is_armable
            ),
            8.0, lambda: f"an armable vehicle with global and home positions: {telemetry.health()}", poll_s=0.1,
            ignore=TELEMETRY_NOT_YET,
        )
        pos = telemetry.position()
        assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6) and pos.relative_altitude_m == pytest.approx(0.0)
        assert math.isfinite(telemetry.attitude_euler().yaw_deg)
        assert telemetry.flight_mode() == FlightMode.HOLD and not telemetry.armed()

        action.arm()
        wait_for(telemetry.armed, 3.0, "armed", poll_s=0.1, ignore=TELEMETRY_NOT_YET)
        action.takeoff()
        wait_for(lambda: telemetry.position().relative_altitude_m > 1.3 and telemetry.in_air(), 10.0,
                 "in the air above 1.3 m", poll_s=0.1, ignore=TELEMETRY_NOT_YET)
        wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 5.0, "HOLD after the take-off", poll_s=0.1,
                 ignore=TELEMETRY_NOT_YET)  # takeoff done -> Hold

        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, YAW_RATE_DEG, HOVER_THROTTLE))
        offboard.start()
        wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0, "OFFBOARD", poll_s=0.1,
                 ignore=TELEMETRY_NOT_YET)
        yaw0 = telemetry.attitude_euler().yaw_deg
        time.sleep(1.5)
        w = telemetry.attitude_angular_velocity_body()
        assert w.yaw_rad_s == pytest.approx(math.radians(YAW_RATE_DEG), abs=0.1)  # deg -> rad, as PX4 reads it
        dyaw = (telemetry.attitude_euler().yaw_deg - yaw0 + 180.0) % 360.0 - 180.0
        assert 20.0 < dyaw < 70.0, dyaw  # about 30 deg/s for 1.5 s
        assert telemetry.flight_mode() == FlightMode.OFFBOARD and telemetry.armed()

        offboard.stop()  # stops the stream, then Hold
        wait_for(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0, "HOLD after offboard", poll_s=0.1,
                 ignore=TELEMETRY_NOT_YET)
        action.land()
        wait_for(lambda: telemetry.flight_mode() == FlightMode.LAND, 3.0, "LAND", poll_s=0.1, ignore=TELEMETRY_NOT_YET)
        wait_for(lambda: not telemetry.armed(), 10.0, "disarmed after landing", poll_s=0.1,
                 ignore=TELEMETRY_NOT_YET)  # lands, then COM_DISARM_LAND
        assert not telemetry.in_air()
    finally:
        sdk.destroy()
