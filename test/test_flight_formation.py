"""Multi-process flights on mock vehicles: real processes, real DDS (own ROS_DOMAIN_ID, localhost), real MAVLink UDP.

Flights of ``config/paper_flight.yaml`` (3 vehicles, N2 = {1}, N3 = {1, 2}), shortened, each shared by the
assertions on it (module-scoped fixtures):

(a) ``converged``: a normal flight through ``runner.run_flight`` with 2 mm / 1 cm/s mocap noise, flown three
    times: in lockstep (ros/lockstep.py: the mock fleet owns simulated time, so the result does not depend on
    the machine's load) in the fleet layout (one mock_fleet and one formation process, the default) and in the
    per-vehicle layout (a process per controller), and on the wall clock in the fleet layout while another
    process keeps one core busy: the load test that keeps the real-time path honest (a flight must not need an
    idle machine, and this is what real hardware sees). Bound asserted
    per follower: median position error over the last second of the formation < ``FINAL_BOUND_M`` (0.15 m) and
    every controller finished its mission. Why it holds: the vehicles take off at the experiment's spawn points,
    2-3.5 m from their slots, and the law brings them to the slots in about 7 s (the report's errors.png of the
    full flight), well inside the 12 s formation; the law is exponentially stable (paper Theorem 1; the paper's flight
    gains k_p 5.5, k_d 5.2 give closed-loop rates of a few rad/s), far below the 33 Hz hold's Nyquist rate
    (~100 rad/s), so sampling costs little; 2 mm mocap noise enters the bearings at |p_ij| ~ 0.75-1.5 m as ~2 mrad,
    i.e. millimetres of steady error; what remains is the lag of the mock's inner loops on the 0.25 Hz circle,
    a few centimetres. 0.15 m leaves room for a loaded CI machine (late ticks) without passing a diverging run.
(b)+(c) ``faults``: one flight on the wall clock (the staleness timing of real time: lockstep versions of these
    reactions are test_flight_failures.py), driven step by step. During the formation the test SIGSTOPs the
    leader's mock vehicle (its mocap stops) and SIGKILLs follower 3's controller at the same instant:
    (b) follower 2, whose only neighbour is the leader, leaves the formation within 0.5 s of the leader's last pose
        (staleness 0.3 s + one tick + the command): SAFE_HOLD/HOLD on its stale neighbour, or LANDING/LAND on the
        land-all the leader announces when its own data goes stale, whichever comes first; nothing crashes;
    (c) vehicle 3, no longer commanded, ends in RTL (the mock's PX4 default), HOLD or LAND through the offboard-loss
        failsafe (COM_OF_LOSS_T 1 s).
Each flight on its own leased ROS domain and MAVLink port offset (conftest's module_alloc).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fakes import log_events, wait_while_alive
from harness import Allocator

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.launch_plan import LaunchPlan, plan_formation
from bpe_quadrotor_ros.flight.recorder import FlightMonitor
from bpe_quadrotor_ros.flight.report import read_recording, write_report
from bpe_quadrotor_ros.flight.runner import FlightResult, ProcessGroup, run_flight, wait_for_ports
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

pytestmark = pytest.mark.flight

pytest.importorskip("bpe_quadrotor_ros.mock.vehicle_node")

FINAL_BOUND_M = 0.15
HOLD_WITHIN_S = 0.5
DURATION_A = 12.0
NOISE = {"mocap_pos_std": 0.002, "mocap_vel_std": 0.01}


@dataclass
class Flight:
    out: Path
    plan: LaunchPlan
    config: Any
    result: FlightResult | None = None
    summary: dict[str, Any] | None = None
    extra: dict[str, Any] | None = None


def _plan(alloc: Allocator, duration: float, layout: str, clock: str = "real") -> tuple[LaunchPlan, Any]:
    """The flight's plan on a domain and a port offset leased from ``alloc``."""
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    domain, offset = alloc.domain(), alloc.port_offset(cfg.n)
    plan = plan_formation(cfg, str(path), domain_id=domain, port_offset=offset, duration_s=duration,
                          mock_parameters={k: NOISE for k in (1, 2, 3)}, layout=layout, clock=clock)
    return plan, cfg


# (layout, clock, processes keeping a core busy meanwhile)
A_FLIGHTS = {
    "fleet-lockstep": ("fleet", "lockstep", 0),
    "per-vehicle-lockstep": ("per-vehicle", "lockstep", 0),
    "fleet-real-time-one-core-busy": ("fleet", "real", 1),
}


@pytest.fixture(scope="module", params=list(A_FLIGHTS))
def converged(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
              module_alloc: Allocator) -> Iterator[Flight]:
    layout, clock, busy = A_FLIGHTS[request.param]
    out = tmp_path_factory.mktemp(f"flight_a_{request.param}")
    plan, cfg = _plan(module_alloc, DURATION_A, layout, clock)
    flight = Flight(out, plan, cfg)
    monitor = FlightMonitor(out / "flight.mcap", plan.vehicle_ids, plan.domain_id)
    lines: list[str] = []
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    try:
        with ProcessGroup(out / "logs") as group:
            flight.result = run_flight(plan, group, observer=monitor, console=lines.append, env=child_environment(),
                                       timeout_s=DURATION_A + 75.0)
    finally:
        for b in burners:  # ended by PID, whatever happened
            b.kill()
            b.wait()
        monitor.close()
    flight.summary = write_report(out, out / "flight.mcap", cfg, duration_s=DURATION_A, plots=False,
                                  node_time=clock == "lockstep")
    flight.extra = {"console": lines}
    yield flight


def test_a_flight_completes(converged: Flight) -> None:
    r = converged.result
    assert r is not None and r.ok, f"{r.message if r else ''}; logs in {converged.out / 'logs'}"
    assert set(r.returncodes.values()) == {0}
    assert any("FORMATION" in line for line in converged.extra["console"])  # type: ignore[index]


def test_a_formation_converges(converged: Flight) -> None:
    s = converged.summary
    assert s is not None and s.get("error") is None, s
    for k in ("2", "3"):
        f = s["followers"][k]
        assert f["final_position_error_m"] < FINAL_BOUND_M, (k, f)
        assert f["rms_position_error_m"] < 2 * FINAL_BOUND_M, (k, f)
        assert f["min_neighbour_distance_m"] > converged.config.collision.r, (k, f)
        assert f["ticks"] > 0.9 * DURATION_A * converged.config.rates.control_hz
        assert "FORMATION" in [e["phase"] for e in f["health_events"]]


def test_a_recording_is_complete(converged: Flight) -> None:
    counts = read_recording(converged.out / "flight.mcap").counts
    for k in (1, 2, 3):
        # the experiment's mocap rate (rates.mocap_hz, passed to the mocks), allowing losses
        assert counts[f"/vehicle{k}/mocap/pose"] > 0.5 * converged.config.rates.mocap_hz * DURATION_A
        assert counts[f"/vehicle{k}/control/terms"] > 20 * DURATION_A
    assert counts["/formation/start"] == 1


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory, module_alloc: Allocator) -> Iterator[Flight]:
    out = tmp_path_factory.mktemp("flight_bc")
    plan, cfg = _plan(module_alloc, 30.0, "per-vehicle")  # faults hit one process per node
    flight = Flight(out, plan, cfg, extra={})
    env = plan.environment(child_environment())
    monitor = FlightMonitor(out / "flight.mcap", plan.vehicle_ids, plan.domain_id)
    try:
        with ProcessGroup(out / "logs") as group:
            mocks = [(group.start(s.name, s.command(sys.executable), env),
                      sitl_ports(s.vehicle_id, plan.port_offset)[0]) for s in plan.mocks]
            wait_for_ports(group, mocks, 20.0)
            for s in plan.controllers:
                group.start(s.name, s.command(sys.executable), env)
            wait_while_alive(lambda: all(monitor.phases.get(k) == "FORMATION" for k in (1, 2, 3)), 60.0,
                             "FORMATION", group)
            time.sleep(2.0)
            mock1, follower3 = group.child("mock_vehicle_1"), group.child("follower_3")
            flight.extra["t_fault"] = time.time()
            os.kill(mock1.pid, signal.SIGSTOP)
            os.kill(follower3.pid, signal.SIGKILL)
            time.sleep(3.5)  # HOLD takes 0.3-0.5 s, the offboard-loss failsafe 1 s (+ a 1 Hz heartbeat)
            os.kill(mock1.pid, signal.SIGCONT)
            monitor.land_all("test: land after the faults")
            deadline = time.monotonic() + 40.0
            while time.monotonic() < deadline and any(
                group.child(n).returncode is None for n in ("leader_1", "follower_2")
            ):
                time.sleep(0.1)
            flight.extra["codes"] = group.stop()
    finally:
        monitor.close()
    yield flight


def test_b_neighbour_silent_follower_holds_fast(faults: Flight) -> None:
    rec = read_recording(faults.out / "flight.mcap")
    t_fault = faults.extra["t_fault"]  # type: ignore[index]
    # Last leader pose before the stop (recorded log time), then follower 2's first SAFE_HOLD state.
    last_pose = max(t for t in rec.tracks[1].t if t <= t_fault + 0.05)
    # Two answers race, both correct: follower 2's own stale neighbour (SAFE_HOLD, HOLD) and the leader's land-all
    # (the leader's own data went stale too: LANDING, LAND). Whichever comes first, within the bound.
    left = [(t, s) for t, s in rec.states[2] if s.get("phase") in ("SAFE_HOLD", "LANDING") and t > last_pose]
    assert left, "follower 2 never left the formation"
    t_left, first = left[0]
    assert t_left - last_pose < HOLD_WITHIN_S, t_left - last_pose
    if first.get("phase") == "SAFE_HOLD":
        assert any("1" in f for f in first.get("faults", [])), first  # the fault names the silent neighbour
    else:
        assert rec.land and rec.land[0][1].startswith("leader failed"), rec.land
    # The vehicle itself switched to HOLD or LAND (mock's log, ROS time) within the same bound.
    modes = log_events(faults.out / "logs" / "mock_vehicle_2.log", r"^mode (HOLD|LAND)")
    assert any(0 < t - last_pose < HOLD_WITHIN_S for t, _ in modes), (last_pose, modes)


def test_b_nothing_crashed(faults: Flight) -> None:
    codes = faults.extra["codes"]  # type: ignore[index]
    assert codes["follower_3"] == -signal.SIGKILL
    for name in ("mock_vehicle_1", "mock_vehicle_2", "mock_vehicle_3"):
        assert codes[name] == 0, (name, codes)
    for name in ("leader_1", "follower_2"):
        assert codes[name] in (0, 1), (name, codes)  # 1: mission ended on the safe path, as it should
    for log in (faults.out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log


def test_c_killed_follower_vehicle_fails_safe(faults: Flight) -> None:
    t_fault = faults.extra["t_fault"]  # type: ignore[index]
    modes = log_events(faults.out / "logs" / "mock_vehicle_3.log", r"^mode (RTL|HOLD|LAND)")
    after = [(t - t_fault, m) for t, m in modes if t > t_fault]
    assert after, "vehicle 3 never left OFFBOARD after its controller was killed"
    dt, mode = after[0]
    assert 0.9 < dt < 2.5, after  # COM_OF_LOSS_T = 1 s after the last setpoint
    failsafe = log_events(faults.out / "logs" / "mock_vehicle_3.log", r"^failsafe: offboard signal lost")
    assert failsafe and failsafe[0][0] > t_fault, failsafe
