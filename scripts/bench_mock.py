#!/usr/bin/env python3
"""Cost of the mock vehicles: physics step, CPU of one mock_vehicle process, CPU of one mock_fleet process.

Prints:
1. mock step cost [us per vehicle per physics step] (MockModel.step in-process: parked, position and rate setpoints);
2. CPU [% of one core] of one ``mock_vehicle`` process (250 Hz physics, 100 Hz mocap), from /proc/<pid>/stat;
3. CPU [% of one core] of one ``mock_fleet`` process at ``--fleet-sizes`` vehicles (250 Hz physics, 100 Hz mocap,
   100 Hz loop), the median of ``--runs`` runs, in two scenes: "idle" (nobody commands; a ground station listens
   on every client port) and "stream" (per vehicle a 33 Hz SET_ATTITUDE_TARGET rate stream, armed in OFFBOARD and
   climbing slowly, as a formation flight drives them); with whether it kept real time: every vehicle's physics
   >= 95 % of 250 Hz and < 1 % of the time skipped (from the fleet's exit summary), and how many loop periods it
   skipped;
4. for k = 1..``--max-mocks`` mock_vehicle processes side by side: each one's physics rate and skipped time;
   "real time" as above (the per-vehicle layout's cost).

``--write-docs [PATH]`` writes the step cost and the processes' CPU into the ``mock_cost`` section of
docs/measurements.md.

Usage: ``python scripts/bench_mock.py [--seconds 10] [--runs 3] [--fleet-sizes 3 12] [--max-mocks 4]
[--write-docs [PATH]]``.
ROS_DOMAIN_ID 64, MAVLink port offsets 31800-31899.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bpe_quadrotor_ros.control.geometry import GRAVITY  # noqa: E402
from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES  # noqa: E402
from bpe_quadrotor_ros.mavlink import px4  # noqa: E402
from bpe_quadrotor_ros.mock.model import (  # noqa: E402
    IdleSetpoint,
    MockModel,
    MockModelParams,
    PositionSetpoint,
    RateSetpoint,
    Setpoint,
)

DOMAIN_ID = 64
OFFSET = 31800
SETPOINT_HZ = 33.0  # the formation's control rate (paper_flight rates.control_hz)
CLIMB = 1.02  # x hover throttle: airborne and climbing ~0.2 m/s^2, far from the 100 m ceiling in a run
SUMMARY = re.compile(r"physics: (\d+) steps in ([\d.]+) s \(([\d.]+) Hz, target ([\d.]+)\), skipped ([\d.]+) s")
LOOP = re.compile(r"loop: (\d+) iterations \(([\d.]+) Hz, target ([\d.]+)\), (\d+) periods skipped")


def step_cost_us(n: int = 3000) -> dict[str, float]:
    out = {}
    hover = MockModel(MockModelParams(), np.zeros(3)).hover_throttle
    setpoints: tuple[tuple[str, list[float], Setpoint], ...] = (
        ("parked", [0.0, 0.0, 0.0], IdleSetpoint()),
        ("position", [0.0, 0.0, -2.0], PositionSetpoint(np.array([0.5, 0.0, -2.0]), 0.0)),
        ("rates", [0.0, 0.0, -2.0], RateSetpoint(np.array([0.0, 0.0, 0.1]), hover)))
    for name, p0, sp in setpoints:
        m = MockModel(MockModelParams(), np.array(p0))
        m.step(sp)
        t = time.perf_counter()
        for _ in range(n):
            m.step(sp)
        out[name] = (time.perf_counter() - t) / n * 1e6
    return out


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


def start(module: str, *params: str, offset: int) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", EXECUTABLE_MODULES[module], "--ros-args",
           "-p", f"mavlink_port_offset:={offset}", "-p", "physics_hz:=250.0", "-p", "mocap_hz:=100.0", *params]
    return subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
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


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime (fields 14, 15)


class GroundStation:
    """One socket per SITL client port (vehicles past 10 share 14549, as on PX4): drains the telemetry, keeps the
    newest HEARTBEAT per system id, and (stream scene) sends each vehicle its setpoints and arm/OFFBOARD commands."""

    def __init__(self, ids: list[int], offset: int) -> None:
        self.ids = ids
        self.socks: dict[int, socket.socket] = {}
        self.route: dict[int, tuple[socket.socket, tuple[str, int]]] = {}
        for k in ids:
            ap, cl = px4.sitl_ports(k, offset)
            if cl not in self.socks:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", cl))
                s.setblocking(False)
                self.socks[cl] = s
            self.route[k] = (self.socks[cl], ("127.0.0.1", ap))
        self.heartbeat: dict[int, mavlink2.MAVLink_message] = {}
        self.datagrams = 0
        cli = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        model = MockModel(MockModelParams(), np.zeros(3))
        u = float(model.params.thrust_curve.command(CLIMB * model.params.mass * GRAVITY)[0])
        nan = float("nan")
        self.setpoint = {k: cli.set_attitude_target_encode(0, k, 1, px4.RATES_THRUST_TYPE_MASK, [1.0, 0, 0, 0],
                                                           0.0, 0.0, 0.0, u).pack(cli) for k in ids}
        self.offboard = {k: cli.command_long_encode(k, 1, px4.MAV_CMD_DO_SET_MODE, 0, 1, px4.MAIN_OFFBOARD, 0,
                                                    nan, nan, nan, nan).pack(cli) for k in ids}
        self.arm = {k: cli.command_long_encode(k, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, nan, nan, nan, nan,
                                               nan, nan).pack(cli) for k in ids}

    def drain(self, timeout: float) -> None:
        select.select(list(self.socks.values()), [], [], timeout)
        for s in self.socks.values():
            while True:
                try:
                    data = s.recv(65535)
                except BlockingIOError:
                    break
                self.datagrams += 1
                if len(data) > 9 and data[0] == 0xFD and data[7] == data[8] == data[9] == 0:  # HEARTBEAT (id 0)
                    for m in mavlink2.MAVLink(None).parse_buffer(data) or []:
                        self.heartbeat[m.get_srcSystem()] = m

    def flying(self, k: int) -> bool:
        hb = self.heartbeat.get(k)
        return hb is not None and bool(hb.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED) and \
            hb.custom_mode == px4.MODES["OFFBOARD"].custom_mode

    def send(self, frames: dict[int, bytes], ids: list[int] | None = None) -> None:
        for k in self.ids if ids is None else ids:
            s, addr = self.route[k]
            s.sendto(frames[k], addr)

    def close(self) -> None:
        for s in self.socks.values():
            s.close()


def run_fleet(n: int, scene: str, seconds: float, offset: int) -> dict[str, float | bool]:
    """One fleet process of ``n`` vehicles in ``scene`` ("idle" | "stream"); CPU over ``seconds`` once settled."""
    ids = list(range(1, n + 1))
    gs = GroundStation(ids, offset)
    proc = start("mock_fleet", "-p", f"ids:={ids}", offset=offset)
    try:
        deadline = time.monotonic() + 60.0
        streaming = scene == "stream"
        next_sp = next_cmd = time.monotonic()
        cmd_after = time.monotonic() + 0.6  # a live stream first (docs/px4.md section 4)

        def pump(until: float) -> None:
            nonlocal next_sp, next_cmd
            while time.monotonic() < until:
                now = time.monotonic()
                if streaming and now >= next_sp:
                    gs.send(gs.setpoint)
                    next_sp += 1.0 / SETPOINT_HZ
                    if now >= cmd_after and now >= next_cmd:  # (re)send until each one flies: UDP may drop
                        todo = [k for k in ids if not gs.flying(k)]
                        gs.send(gs.offboard, todo)
                        gs.send(gs.arm, todo)
                        next_cmd = now + 1.0
                gs.drain(max(0.0, min(next_sp, until) - time.monotonic()) if streaming else until - now)

        while time.monotonic() < deadline and not (len(gs.heartbeat) == n and (
                not streaming or all(gs.flying(k) for k in ids))):
            if proc.poll() is not None:
                raise RuntimeError(f"fleet ended: {stop(proc)[-2000:]}")
            pump(time.monotonic() + 0.2)
        if time.monotonic() >= deadline:
            raise RuntimeError(f"fleet of {n} not ready in {scene}: {sorted(gs.heartbeat)}")
        pump(time.monotonic() + 2.0)  # settle (DDS discovery, caches)
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        pump(t0 + seconds)
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
        still = sum(gs.flying(k) for k in ids)
    finally:
        out = stop(proc)
        gs.close()
    m, loop = SUMMARY.search(out), LOOP.search(out)
    if m is None or loop is None:
        raise RuntimeError(f"no summary from the fleet: {out[-2000:]}")
    rate, target = float(m.group(3)), float(m.group(4))
    skipped = float(m.group(5)) / max(float(m.group(2)), 1e-9)
    return {"cpu": 100.0 * (c1 - c0) / (t1 - t0), "rate": rate, "skipped": skipped,
            "periods": float(loop.group(4)), "realtime": rate >= 0.95 * target and skipped < 0.01,
            "flying": float(still)}


def run_vehicle(seconds: float, offset: int) -> float:
    gs = GroundStation([1], offset)
    proc = start("mock_vehicle", "-p", "id:=1", offset=offset)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and 1 not in gs.heartbeat:
            gs.drain(0.2)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            gs.drain(end - time.monotonic())
        c0, t0 = cpu_seconds(proc.pid), time.monotonic()
        while time.monotonic() < t0 + seconds:
            gs.drain(t0 + seconds - time.monotonic())
        c1, t1 = cpu_seconds(proc.pid), time.monotonic()
    finally:
        stop(proc)
        gs.close()
    return 100.0 * (c1 - c0) / (t1 - t0)


def run_mocks(k: int, seconds: float) -> tuple[list[tuple[float, float, float]], float]:
    procs = [start("mock_vehicle", "-p", f"id:={i + 1}", offset=OFFSET + 90) for i in range(k)]
    try:
        deadline = time.monotonic() + 30.0  # rclpy import + node start take seconds: wait until each was busy
        while time.monotonic() < deadline and any(cpu_seconds(p.pid) < 0.5 for p in procs if p.poll() is None):
            time.sleep(0.2)
        time.sleep(1.0)
        c0, t0 = [cpu_seconds(p.pid) for p in procs], time.monotonic()
        time.sleep(seconds)
        c1, t1 = [cpu_seconds(p.pid) for p in procs], time.monotonic()
        cpu = float(np.mean([(b - a) / (t1 - t0) * 100.0 for a, b in zip(c0, c1, strict=True)]))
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


Row = tuple[str, int, str, list[float], bool | None]  # process, vehicles, scene, CPU per run, real time (None: n/a)


def docs_table(cost: dict[str, float], rows: list[Row]) -> str:
    """The step cost and the processes' CPU as the Markdown of docs/measurements.md."""
    lines = [f"Physics step per vehicle: {cost['parked']:.0f} us parked, {cost['position']:.0f} us under the position "
             f"controller, {cost['rates']:.0f} us flying offboard rates.", "",
             "| process | vehicles | scene | CPU per process, median [% of one core] | runs | real time |",
             "|---|---|---|---|---|---|"]
    for proc, n, scene, cpu, real_time in rows:
        rt = "n/a" if real_time is None else "yes" if real_time else "no"
        lines.append(f"| `{proc}` | {n} | {scene} | {statistics.median(cpu):.1f} | "
                     f"{', '.join(f'{c:.1f}' for c in cpu)} | {rt} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="CPU measurement window per run [s]")
    ap.add_argument("--runs", type=int, default=3, help="runs per figure (the median is printed)")
    ap.add_argument("--fleet-sizes", type=int, nargs="+", default=[3, 12])
    ap.add_argument("--scenes", nargs="+", default=["idle", "stream"], choices=["idle", "stream"])
    ap.add_argument("--max-mocks", type=int, default=4, help="mock_vehicle processes side by side (0: skip)")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=REPO / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the figures into the mock_cost section of docs/measurements.md")
    args = ap.parse_args()
    table: list[Row] = []
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    cost = step_cost_us()
    print(f"mock step cost: {cost['parked']:.0f} us/vehicle/step parked, {cost['position']:.0f} us (position "
          f"controller), {cost['rates']:.0f} us (offboard rates)")
    vcpu = [run_vehicle(args.seconds, OFFSET + i) for i in range(args.runs)]
    print(f"mock_vehicle, 1 vehicle idle: CPU {statistics.median(vcpu):.1f} % of a core (median of {args.runs}: "
          f"{', '.join(f'{c:.1f}' for c in vcpu)})")
    table.append(("mock_vehicle", 1, "idle", vcpu, None))
    for n in args.fleet_sizes:
        for scene in args.scenes:
            runs = [run_fleet(n, scene, args.seconds, OFFSET + 20 * (i + 1)) for i in range(args.runs)]
            fcpu = [float(r["cpu"]) for r in runs]
            flying = "" if scene == "idle" else f", {min(int(r['flying']) for r in runs)}/{n} armed in OFFBOARD"
            print(f"mock_fleet, {n:2d} vehicles {scene:6s}: CPU {statistics.median(fcpu):5.1f} % of a core "
                  f"(median of {args.runs}: {', '.join(f'{c:.1f}' for c in fcpu)}); physics "
                  f"{min(float(r['rate']) for r in runs):.1f} Hz min, skipped "
                  f"{100 * max(float(r['skipped']) for r in runs):.2f} % max, loop periods skipped "
                  f"{max(int(r['periods']) for r in runs)} max; real time: "
                  f"{'yes' if all(r['realtime'] for r in runs) else 'NO'}{flying}")
            table.append(("mock_fleet", n, scene, fcpu, all(bool(r["realtime"]) for r in runs)))
    realtime = 0
    for k in range(1, args.max_mocks + 1):
        res, cpu = run_mocks(k, args.seconds)
        ok = all(rate >= 0.95 * target and skipped < 0.01 for rate, target, skipped in res)
        rates = ", ".join(f"{r:.0f} Hz/{100 * s:.1f}% skipped" for r, _, s in res)
        print(f"{k} mock_vehicle process(es): CPU {cpu:.1f} % per process; physics {rates}; "
              f"real time: {'yes' if ok else 'NO'}")
        table.append(("mock_vehicle", k, f"{k} processes side by side, idle", [cpu], ok))
        if not ok:
            break
        realtime = k
    if args.max_mocks:
        print(f"mock_vehicle processes in real time on this machine: {realtime}")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "mock_cost", docs_table(cost, table), command_line())


if __name__ == "__main__":
    main()
