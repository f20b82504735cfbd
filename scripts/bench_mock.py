#!/usr/bin/env python3
"""Cost of the mock vehicle: physics step, CPU share of one node process, how many mocks keep real time.

Prints three figures:
1. mock step cost [us per vehicle per physics step] (MockModel.step in-process, position and rate setpoints);
2. CPU share [%] of one mock node process at 250 Hz physics + 100 Hz mocap, from /proc/<pid>/stat over ``--seconds``;
3. for k = 1..``--max-mocks`` mock processes side by side: each one's achieved physics rate and skipped time
   (parsed from its exit summary); "real time" = every mock >= 95 % of 250 Hz and < 1 % of the time skipped.

Usage: ``python scripts/bench_mock.py [--seconds 10] [--max-mocks 4]``. ROS_DOMAIN_ID 59, port offset 2090+.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bpe_quadrotor_ros.sim.mock_model import MockModel, MockModelParams, PositionSetpoint, RateSetpoint  # noqa: E402

DOMAIN_ID = 59
OFFSET = 2090
SUMMARY = re.compile(r"physics: (\d+) steps in ([\d.]+) s \(([\d.]+) Hz, target ([\d.]+)\), skipped ([\d.]+) s")


def step_cost_us(n: int = 3000) -> dict[str, float]:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -2.0]))
    out = {}
    for name, sp in (("position", PositionSetpoint(np.array([0.5, 0.0, -2.0]), 0.0)),
                     ("rates", RateSetpoint(np.array([0.0, 0.0, 0.1]), m.hover_throttle))):
        m.step(sp)
        t = time.perf_counter()
        for _ in range(n):
            m.step(sp)
        out[name] = (time.perf_counter() - t) / n * 1e6
    return out


def start_mock(k: int) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.nodes.mock_vehicle", "--ros-args", "-p", f"id:={k}",
           "-p", f"mavlink_port_offset:={OFFSET}", "-p", "physics_hz:=250.0", "-p", "mocap_hz:=100.0"]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def stop(p: subprocess.Popen[str]) -> str:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        out, _ = p.communicate(timeout=15.0)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, _ = p.communicate(timeout=5.0)
    return out


def cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime (fields 14, 15 of proc(5))


def wait_started(procs: list[subprocess.Popen[str]], timeout: float = 30.0) -> None:
    """Wait until each process has been busy for a while (rclpy import + node start take seconds)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(cpu_ticks(p.pid) < 50 for p in procs if p.poll() is None):
        time.sleep(0.2)
    time.sleep(1.0)


def run_mocks(k: int, seconds: float) -> tuple[list[tuple[float, float, float]], float]:
    procs = [start_mock(i + 1) for i in range(k)]
    try:
        wait_started(procs)
        hz = os.sysconf("SC_CLK_TCK")
        c0, t0 = [cpu_ticks(p.pid) for p in procs], time.monotonic()
        time.sleep(seconds)
        c1, t1 = [cpu_ticks(p.pid) for p in procs], time.monotonic()
        cpu = float(np.mean([(b - a) / hz / (t1 - t0) * 100.0 for a, b in zip(c0, c1, strict=True)]))
    finally:
        outs = [stop(p) for p in procs]
    res = []
    for out in outs:
        m = SUMMARY.search(out)
        if m is None:
            res.append((0.0, 0.0, float("inf")))
            continue
        res.append((float(m.group(3)), float(m.group(4)), float(m.group(5)) / max(float(m.group(2)), 1e-9)))
    return res, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--max-mocks", type=int, default=4)
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    cost = step_cost_us()
    print(f"mock step cost: {cost['position']:.0f} us/vehicle/step (position controller), "
          f"{cost['rates']:.0f} us (offboard rates)")
    realtime = 0
    for k in range(1, args.max_mocks + 1):
        res, cpu = run_mocks(k, args.seconds)
        ok = all(rate >= 0.95 * target and skipped < 0.01 for rate, target, skipped in res)
        rates = ", ".join(f"{r:.0f} Hz/{100 * s:.1f}% skipped" for r, _, s in res)
        print(f"{k} mock(s): CPU {cpu:.1f} % per process; physics {rates}; real time: {'yes' if ok else 'NO'}")
        if not ok:
            break
        realtime = k
    print(f"mocks in real time on this machine: {realtime}")


if __name__ == "__main__":
    main()
