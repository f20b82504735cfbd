"""Vehicle link against the real mock vehicle node (subprocess, real UDP): heartbeat, stream rates, arm, takeoff,
offboard with rate setpoints, land, auto-disarm. A leased ROS domain and MAVLink port offset (conftest).
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Self

import numpy as np
import pytest
from harness import Reaper, wait_for

from bpe_quadrotor_ros.control.geometry import GRAVITY, yaw_of
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, VehicleLink, default_endpoint

MOCK_MODULE = "bpe_quadrotor_ros.mock.vehicle_node"
REPO = Path(__file__).resolve().parents[1]
VEHICLE_ID = 1
# The mock's default quad (no config file): the paper's Kopis CineWhoop 3", arctan thrust curve, 0.410 kg.
MOCK_MASS = 0.410
YAW_RATE = 0.5  # [rad/s] commanded in offboard

pytestmark = [
    pytest.mark.flight,
    pytest.mark.skipif(importlib.util.find_spec(MOCK_MODULE) is None, reason=f"{MOCK_MODULE} is not in the tree yet"),
]


@pytest.fixture
def mock_vehicle(ros_domain: int, port_offset: int, reaper: Reaper) -> Iterator[subprocess.Popen[bytes]]:
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(ros_domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        PYTHONUNBUFFERED="1",
    )
    cmd = [sys.executable, "-m", MOCK_MODULE, "--ros-args", "-p", f"id:={VEHICLE_ID}",
           "-p", f"mavlink_port_offset:={port_offset}"]  # fmt: skip
    with tempfile.TemporaryFile() as log:
        proc = reaper.add(subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True))
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=5.0)
            log.seek(0)
            out = log.read().decode(errors="replace")
            print(f"--- mock_vehicle exit code {proc.returncode}, output tail:\n{out[-3000:]}")


class Streamer:
    """Rate + thrust setpoints at 50 Hz from a thread (as the follower node's timer would): yaw rate, and hover
    thrust with vertical-velocity damping so that a thrust-curve mismatch cannot run away."""

    def __init__(self, link: VehicleLink) -> None:
        self.link = link
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.errors: list[BaseException] = []

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                v = self.link.telemetry.v
                vz = 0.0 if v is None else float(v[2])
                self.link.send_rates_thrust(np.array([0.0, 0.0, YAW_RATE]), MOCK_MASS * GRAVITY * (1.0 + 0.3 * vz))
            except BaseException as exc:  # noqa: BLE001 - reported by the test
                self.errors.append(exc)
                return
            self._stop.wait(0.02)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def test_fly_the_mock(mock_vehicle: subprocess.Popen[bytes], port_offset: int) -> None:
    lines: list[str] = []
    link = VehicleLink(default_endpoint(VEHICLE_ID, port_offset), px4.system_id_for(VEHICLE_ID), ArctanThrustCurve(),
                       logger=lines.append)  # fmt: skip
    link.start()
    try:
        st = link.wait_heartbeat(20.0)  # includes the node's start-up
        assert mock_vehicle.poll() is None
        assert st.mode == "HOLD" and not st.armed and st.system_status == px4.MAV_STATE_STANDBY, st
        wait_for(lambda: link.status.landed_state == px4.MAV_LANDED_STATE_ON_GROUND, 3.0,
                 "landed state ON_GROUND")
        wait_for(lambda: link.telemetry.p is not None and link.telemetry.R is not None, 3.0,
                 "position and attitude telemetry")
        # the link asked for only what it reads (SET_MESSAGE_INTERVAL): ~27 instead of ~250 messages/s
        wait_for(lambda: any("stream rates set: ATTITUDE off" in ln for ln in lines), 3.0,
                 lambda: f"the stream rates set, ATTITUDE off ({lines})")
        n0, t0 = link.messages_received, time.monotonic()
        time.sleep(1.0)
        rate = (link.messages_received - n0) / (time.monotonic() - t0)
        assert 15.0 < rate < 60.0, rate

        res = link.set_mode("OFFBOARD").result  # no stream yet: refused locally, nothing sent
        assert res is not None and res.outcome is CommandOutcome.FAILED

        assert link.arm().wait(3.0).ok
        wait_for(lambda: link.status.armed, 2.0, "armed")
        assert link.takeoff().wait(3.0).ok
        wait_for(lambda: link.status.mode == "HOLD" and link.telemetry.p[2] < -2.0, 12.0,
                 lambda: f"HOLD above 2 m after the take-off ({link.status}, {link.telemetry})")

        with Streamer(link) as streamer:
            time.sleep(0.7)  # the stream must run before OFFBOARD is asked (docs/px4.md section 4)
            res = link.set_mode("OFFBOARD").wait(4.0)
            assert res.ok, res
            yaw0 = yaw_of(link.telemetry.R)
            time.sleep(1.0)
            tel, st = link.telemetry, link.status
            assert st.mode == "OFFBOARD" and st.armed and not st.failsafe, st
            assert tel.omega is not None and abs(tel.omega[2] - YAW_RATE) < 0.1, tel.omega
            dyaw = (yaw_of(tel.R) - yaw0 + np.pi) % (2 * np.pi) - np.pi
            assert 0.3 < dyaw < 0.8, dyaw  # about YAW_RATE x 1 s
            assert -3.5 < tel.p[2] < -1.5, tel.p  # held roughly at the takeoff altitude
            res = link.land().wait(3.0)
            assert res.ok, res
            assert not streamer.errors, streamer.errors
        wait_for(lambda: link.status.mode == "LAND", 2.0, lambda: f"LAND ({link.status})")
        wait_for(lambda: not link.status.armed, 15.0,
                 lambda: f"disarmed after landing ({link.status}, {link.telemetry})")  # COM_DISARM_LAND
        assert link.status.landed_state == px4.MAV_LANDED_STATE_ON_GROUND
        assert link.malformed_count == 0 and link.handler_errors == 0, link.counters()
        assert link.setpoints_sent > 50
    finally:
        link.close()
