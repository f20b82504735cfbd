"""Fuzz test of a real mock_vehicle process over UDP: hostile datagrams from several other ports (random bytes,
corrupted frames, well-formed frames for other systems and components or claiming the vehicle's own ids, extreme
field values), then a client that speaks to the vehicle as the link does.

Passes only if the process is alive afterwards and answers (HEARTBEAT, a parameter read, an acknowledged command),
the vehicle's state is what it was (disarmed, Hold, its parameters unchanged: nothing it must ignore acted on it),
its log stays bounded (one line per kind of problem, not per message id), and it ends with exit code 0 on SIGTERM
without a traceback. Seeded (``BPE_FUZZ_SEED``), about 3000 datagrams.

A leased ROS domain and MAVLink port offset (conftest).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from fuzzgen import SEED, case_rng, cases, corrupt, frame, pick, random_bytes
from harness import Reaper, wait_for
from pymavlink.dialects.v20 import common as mavlink2
from test_fuzz_mavlink import SYSID, hostile_message, must_ignore

from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import parse_datagram

pytestmark = pytest.mark.process

REPO = Path(__file__).resolve().parents[1]


def _recv_until(sock: socket.socket, pred: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            data, _ = sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            continue
        for m in parse_datagram(data):
            if pred(m):
                return m
    return None


def _pid(msg: Any) -> bytes:
    pid = msg.param_id
    return (pid.encode() if isinstance(pid, str) else bytes(pid)).rstrip(b"\x00")


@pytest.mark.slow
def test_fuzz_the_mock_process_over_udp(tmp_path: Path, ros_domain: int, port_offset: int, reaper: Reaper) -> None:
    a_port, _ = px4.sitl_ports(SYSID, port_offset)
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    log = tmp_path / "mock.log"
    with open(log, "w") as out:
        proc = reaper.add(subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.mock.vehicle_node", "--ros-args",
                                            "-p", f"id:={SYSID}", "-p", f"mavlink_port_offset:={port_offset}"],
                                           cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT,
                                           start_new_session=True))
    attackers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wait_for(lambda: proc.poll() is not None or "mock PX4 vehicle" in log.read_text(), 20.0,
                 "the mock's start-up line", poll_s=0.05)
        assert proc.poll() is None, log.read_text()
        for s in (*attackers, client):
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.2)
        valid = [frame(hostile_message(case_rng("udp", 10**6 + k)), (245, 190)) for k in range(8)]
        sent = 0
        for case in cases(3000):
            rng = case_rng("udp", case)
            kind = int(rng.integers(3))
            if kind == 0:
                data = random_bytes(rng)
            elif kind == 1:
                data = corrupt(rng, pick(rng, valid), pick(rng, valid))
            else:
                msg = hostile_message(rng)
                src = pick(rng, ((SYSID, 1), (200, 1), (245, 190), (0, 0)))
                data = frame(msg, src, int(rng.integers(256)))
            if not all(must_ignore(m) for m in parse_datagram(data)):
                continue  # only what the vehicle must ignore: its state must come out unchanged
            pick(rng, attackers).sendto(data, ("127.0.0.1", a_port))
            sent += 1
            if case % 200 == 199:
                time.sleep(0.01)  # let the 100 Hz loop drain its socket buffer
        assert sent > 1500 and proc.poll() is None, log.read_text()
        # The client takes the vehicle over as a link does (a well-formed frame re-latches the partner) and asks.
        cli = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=px4.MAV_COMP_ID_ONBOARD_COMPUTER)
        client.sendto(cli.heartbeat_encode(18, 8, 0, 0, 4).pack(cli), ("127.0.0.1", a_port))
        hb = _recv_until(client, lambda m: m.get_type() == "HEARTBEAT", 5.0)
        assert hb is not None, "no HEARTBEAT after the fuzz: " + log.read_text()[-2000:]
        assert not hb.base_mode & 128 and hb.custom_mode == px4.MODES["HOLD"].custom_mode, hb
        for name, expected in ((b"COM_OF_LOSS_T", 1.0), (b"MIS_TAKEOFF_ALT", 2.5), (b"MPC_LAND_SPEED", 0.7)):
            client.sendto(cli.param_request_read_encode(SYSID, 1, name, -1).pack(cli), ("127.0.0.1", a_port))
            pv = _recv_until(client, lambda m, n=name: m.get_type() == "PARAM_VALUE" and _pid(m) == n, 5.0)
            assert pv is not None and abs(pv.param_value - expected) < 1e-6, (name, pv)
        client.sendto(cli.command_long_encode(SYSID, 1, px4.MAV_CMD_REQUEST_MESSAGE, 0, 148.0, *[0.0] * 6)
                      .pack(cli), ("127.0.0.1", a_port))
        ack = _recv_until(client, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 512, 5.0)
        assert ack is not None and ack.result == px4.MAV_RESULT_ACCEPTED, ack
    finally:
        for s in (*attackers, client):
            s.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = log.read_text(errors="replace")
    assert proc.returncode == 0 and "Traceback" not in text, f"BPE_FUZZ_SEED={SEED}: {text[-3000:]}"
    assert text.count("UNKNOWN_") <= 1, "a log line per unknown message id (log and memory grow without bound)"
