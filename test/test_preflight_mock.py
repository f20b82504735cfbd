"""``scripts/preflight`` against a running ``mock_fleet`` of config/paper_flight.yaml: real processes, DDS and UDP.

Every check passes on a healthy fleet; EKF2_EV_CTRL set to 0 over MAVLink beforehand fails it, naming the vehicle
and the parameter; motion capture at 50 Hz warns; motion capture mirrored in y fails the estimator agreement; a
signed fleet passes with its key and fails without; bad input exits 2 with one line. ROS domains and
MAVLink port offsets leased from the harness (test/harness.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import Allocator

from bpe_quadrotor_ros.flight.runner import udp_port_free
from bpe_quadrotor_ros.mavlink import px4

pytestmark = [pytest.mark.process, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_flight.yaml"
PREFLIGHT = ROOT / "scripts" / "preflight"
IDS = (1, 2, 3)


def env(domain: int) -> dict[str, str]:
    e = dict(os.environ)
    e.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="",
             FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONUNBUFFERED="1", VENV=str(Path(sys.executable).parents[1]),
             PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return e


class Fleet:
    """A mock_fleet process of paper_flight; ended by its PID."""

    def __init__(self, domain: int, offset: int, *params: str) -> None:
        self.domain, self.offset = domain, offset
        cmd = [sys.executable, "-m", "bpe_quadrotor_ros.mock.fleet_node", "--ros-args", "-p",
               f"config_file:={CONFIG}", "-p", f"mavlink_port_offset:={offset}", *params]
        self.proc = subprocess.Popen(cmd, env=env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, start_new_session=True)
        deadline = time.monotonic() + 30.0
        while any(udp_port_free(px4.sitl_ports(k, offset)[0]) for k in IDS):
            assert self.proc.poll() is None, self.proc.communicate()[0]
            assert time.monotonic() < deadline, "mock_fleet did not bind its ports"
            time.sleep(0.05)

    def stop(self) -> str:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
        return self.proc.communicate()[0]


@pytest.fixture
def fleet(request: pytest.FixtureRequest, alloc: Allocator) -> Iterator[Fleet]:
    f = Fleet(alloc.domain(), alloc.port_offset(), *request.param)
    try:
        yield f
    finally:
        f.stop()


def preflight(fleet: Fleet, *extra: str) -> tuple[int, list[dict[str, str]], str]:
    """Run scripts/preflight as the docs say; (exit code, table rows, stdout + stderr)."""
    proc = subprocess.run([str(PREFLIGHT), "config/paper_flight.yaml", "--port-offset", str(fleet.offset),
                           "--domain-id", str(fleet.domain), *extra], cwd=ROOT, env=env(fleet.domain),
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, parse_table(proc.stdout), proc.stdout + proc.stderr


def parse_table(text: str) -> list[dict[str, str]]:
    """The preflight table's rows, split at the columns the dashed line under the header marks."""
    lines = text.splitlines()
    k = next((i for i, ln in enumerate(lines) if ln.startswith("check ")), None)
    if k is None:
        return []
    dashes = lines[k + 1]
    spans, start = [], 0
    for part in dashes.split("  "):
        spans.append((start, start + len(part)))
        start += len(part) + 2
    names = ["check", "vehicle", "status", "seen", "wanted", "why"]
    rows = []
    for ln in lines[k + 2:]:
        if ln.startswith("preflight:"):
            break
        cells = [ln[a:b].strip() for a, b in spans[:5]] + [ln[spans[5][0]:].strip()]
        rows.append(dict(zip(names, cells, strict=True)))
    return rows


def statuses(rows: list[dict[str, str]], status: str) -> set[tuple[str, str]]:
    return {(r["check"], r["vehicle"]) for r in rows if r["status"] == status}


@pytest.mark.parametrize("fleet", [()], indirect=True)
def test_every_check_passes_on_a_running_mock_fleet(fleet: Fleet) -> None:
    code, rows, text = preflight(fleet)
    assert code == 0, text
    assert rows and statuses(rows, "WARN") == set() and statuses(rows, "FAIL") == set(), text
    assert {r["vehicle"] for r in rows} == {"1", "2", "3", "1-2", "1-3", "2-3"}
    assert len(rows) == len({(r["check"], r["vehicle"]) for r in rows})
    assert f"{len(rows)} PASS, 0 WARN, 0 FAIL" in text


@pytest.mark.parametrize("fleet", [()], indirect=True)
def test_ekf2_ev_ctrl_set_to_0_over_mavlink_fails_naming_the_vehicle_and_the_parameter(fleet: Fleet) -> None:
    from pymavlink import mavutil

    # As a user would with pymavlink, on the port the controller of vehicle 2 uses (PX4 then answers there).
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{px4.sitl_ports(2, fleet.offset)[1]}", source_system=245,
                                      source_component=190)
    try:
        assert conn.wait_heartbeat(timeout=10) is not None and conn.target_system == 2
        conn.mav.param_set_send(2, 1, b"EKF2_EV_CTRL", px4.int32_as_param_float(0), px4.MAV_PARAM_TYPE_INT32)
        ack = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert ack is not None and px4.param_float_as_int32(ack.param_value) == 0
    finally:
        conn.close()
    code, rows, text = preflight(fleet)
    assert code == 1, text
    assert statuses(rows, "FAIL") == {("EKF2_EV_CTRL", "2")}, text
    row = next(r for r in rows if r["check"] == "EKF2_EV_CTRL" and r["vehicle"] == "2")
    assert row["seen"].startswith("0 (none)")


@pytest.mark.parametrize("fleet", [("-p", "fault_mocap:=2:hz=50")], indirect=True)
def test_motion_capture_at_50_hz_warns(fleet: Fleet) -> None:
    code, rows, text = preflight(fleet)
    assert code == 0, text
    assert ("mocap rate", "2") in statuses(rows, "WARN") and statuses(rows, "FAIL") == set(), text
    row = next(r for r in rows if r["check"] == "mocap rate" and r["vehicle"] == "2")
    assert row["seen"].startswith("pose 5") or row["seen"].startswith("pose 4"), row


@pytest.mark.parametrize("fleet", [("-p", "fault_mocap:=3:mirror_y")], indirect=True)
def test_motion_capture_mirrored_in_y_fails_the_estimator_agreement(fleet: Fleet) -> None:
    code, rows, text = preflight(fleet)
    assert code == 1, text
    assert ("estimator agreement", "3") in statuses(rows, "FAIL"), text
    assert {v for _, v in statuses(rows, "FAIL")} == {"3"}, text


@pytest.mark.parametrize("args", [
    ["config/no_such_experiment.yaml"],
    ["config/paper_flight.yaml", "--endpoint", "1=bogus"],
    ["config/paper_flight.yaml", "--ids", "7"],
])
def test_bad_input_exits_2_with_one_line(args: list[str], ros_domain: int, port_offset: int) -> None:
    proc = subprocess.run([str(PREFLIGHT), *args, "--domain-id", str(ros_domain), "--port-offset", str(port_offset)],
                          cwd=ROOT, env=env(ros_domain), capture_output=True, text=True, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("preflight: error:"), proc.stderr


def test_signing_matches_only_with_the_fleets_key(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_ros.mavlink.signing import write_key_file

    key = tmp_path / "arena.key"
    write_key_file(str(key))
    fleet = Fleet(alloc.domain(), alloc.port_offset(), "-p", f"signing_key_file:={key}")
    try:
        code, rows, text = preflight(fleet, "--signing-key-file", str(key), "--ids", "1")
        assert code == 0 and statuses(rows, "FAIL") == set() and ("signing", "1") in statuses(rows, "PASS"), text
        code, rows, text = preflight(fleet, "--ids", "1")  # no key: the vehicle signs, and drops our requests
        failed = statuses(rows, "FAIL")
        assert code == 1 and ("signing", "1") in failed and ("EKF2_EV_CTRL", "1") in failed, text
        row = next(r for r in rows if r["check"] == "EKF2_EV_CTRL")
        assert row["seen"] == "no answer"
    finally:
        fleet.stop()
