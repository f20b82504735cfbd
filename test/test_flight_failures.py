"""The formation's answer to a failed vehicle: real processes (mocks, DDS, MAVLink UDP), both layouts, lockstep.

``config/paper_flight.yaml``: leader 1, N2 = {1}, N3 = {1, 2}. Policy ``safety.on_failure: dependents`` (the
default; docs/safety.md, "Failure propagation"). Every flight runs in lockstep (``clock="lockstep"``: the mock
fleet owns simulated time, ros/lockstep.py), so what is asserted does not depend on the machine's load: the
reaction times below are simulated seconds, and a loaded machine flies the same flight slower. Each scenario is
one flight, flown in the fleet layout (one mock_fleet; the formation process hosts every controller but the one
the scenario needs on its own, as a leader on another computer would be) and in the per-vehicle layout (a process
per controller; the vehicles in one mock_fleet, which owns the time):

- ``leader_killed``: in the formation the leader's controller is SIGKILLed. The fleet stops waiting for it after
  ``lockstep_timeout_s`` (a named lockstep fault, at the tick it did not answer; simulated time stands still
  meanwhile) and flies on. Its motion capture keeps coming (the mock is alive), only its state stops: every follower
  leaves FORMATION within 1.5 s of simulated time of the fault (state staleness bound 0.5 s + a state period + a
  tick), every vehicle ends on the ground disarmed (the leader's through PX4's offboard-loss failsafe), and nobody
  leaves the geofence.
- ``follower2_killed``: follower 2's controller is SIGKILLed. Follower 3, which senses 2, leaves FORMATION within
  1.5 s; the leader, which senses nobody, flies its formation to the end and lands as planned.
- ``follower2_stopped``: follower 2's controller is stopped by SIGINT, as an operator stops one computer. It releases
  its vehicle to the clock owner first (no lockstep fault: the fleet never waits for it) and makes it safe the way
  a stopped controller does: HOLD, confirmed by the vehicle, which the fleet simulates meanwhile (before the
  release it stood still, so the HOLD was never confirmed). The vehicle then hovers in HOLD for a pilot; the others
  land. Follower 3 leaves FORMATION within 1.5 s of follower 2's last state.
- ``leader_offboard_refused``: the leader's vehicle refuses OFFBOARD (the mock's ``fault_refuse_modes``, as PX4
  refuses a mode it cannot run): the leader falls back to SAFE_HOLD and announces land-all; no follower flies the
  formation for more than a moment (its own OFFBOARD was accepted in the same instant), everyone lands.

And ``follower2_killed`` once more in the cost benchmarks' formation of 24 vehicles (fleet layout), where every
follower depends on follower 2 through chains up to six deep: each leaves FORMATION within the bound of the first of
its neighbours to fail, hop by hop.

The wall-clock timing of the same reactions stays covered by test_flight_formation.py's real-time fault flight
(staleness of a stopped mock and a killed controller, on the wall clock).

Each flight on its own ROS domain and MAVLink port offset, leased for the flight (conftest, harness.Allocator).
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fakes import LOG_LINE, load_script, wait_while_alive
from harness import Allocator

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment, lockstep_result
from bpe_quadrotor_ros.flight.launch_plan import LAYOUT_FLEET, LaunchPlan, ProcessSpec, plan_formation
from bpe_quadrotor_ros.flight.recorder import FlightMonitor
from bpe_quadrotor_ros.flight.report import Recording, read_recording
from bpe_quadrotor_ros.flight.runner import ProcessGroup, wait_for_ports
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports
from bpe_quadrotor_ros.supervision.health import dependents

pytestmark = pytest.mark.flight

pytest.importorskip("bpe_quadrotor_ros.mock.vehicle_node")

DURATION_S = 10.0  # formation length: the scenario's fault comes about 2 s in, the survivors' end later
LEAVE_WITHIN_S = 1.5  # [s, simulated] the bound: the state bound 0.5 s + one state period + ticks
# [s, wall] the fleet gives up on a silent controller after this (a killed one: the scenario's fault); simulated time
# stands still meanwhile. Well above a loaded machine's slowest answer (milliseconds), well below the default 10 s.
LOCKSTEP_TIMEOUT_S = 3.0

# scenario -> (the process that must run alone in the fleet layout, mock parameters)
SCENARIOS: dict[str, tuple[int, dict[str, Any]]] = {
    "leader_killed": (1, {}),
    "follower2_killed": (2, {}),
    "follower2_stopped": (2, {}),
    "leader_offboard_refused": (1, {"fault_refuse_modes": "1:OFFBOARD"}),
}
KILLED = ("leader_killed", "follower2_killed")  # the scenarios whose victim is SIGKILLed (a lockstep fault)


def split_out(plan: LaunchPlan, vid: int, role: str) -> LaunchPlan:
    """The fleet plan with vehicle ``vid``'s controller in a process of its own (the formation flies the rest)."""
    formation = plan.process("formation")
    rest = [k for k in formation.vehicle_ids if k != vid]
    alone_params = [("id", vid), *formation.parameters]
    alone = ProcessSpec(f"{role}_{vid}", role, "controller", (vid,), tuple(alone_params))
    formation = replace(formation, vehicle_ids=tuple(rest), parameters=(*formation.parameters, ("ids", rest)))
    return replace(plan, processes=(*plan.mocks, formation, alone))


@dataclass
class Flight:
    scenario: str
    layout: str
    out: Path
    plan: LaunchPlan
    config: Any
    t_fault: float = float("nan")
    codes: dict[str, int | None] = field(default_factory=dict)
    rec: Recording | None = None
    lockstep: dict[str, Any] = field(default_factory=dict)

    def mock_log(self, k: int) -> list[tuple[float, str]]:
        """(log time [s], event) of vehicle k's mock (one mock_fleet in lockstep: lines carry a ``vehicle k:`` tag)."""
        tag = f"vehicle {k}: "
        out = []
        for line in (self.out / "logs" / "mock_fleet.log").read_text(errors="replace").splitlines():
            m = LOG_LINE.match(line)
            if m and m.group(3).startswith(tag):
                out.append((float(m.group(2)), m.group(3)[len(tag):]))
        return out

    def landing(self) -> tuple[int, ...]:
        """The vehicles that must end on the ground (a stopped controller leaves its vehicle hovering in HOLD)."""
        ids = tuple(a.id for a in self.config.agents)
        return tuple(k for k in ids if k != 2) if self.scenario == "follower2_stopped" else ids

    def disarmed(self, k: int) -> bool:
        """The mock's last arming event of vehicle k is a disarm."""
        events = [e for _, e in self.mock_log(k) if e == "armed" or e.startswith("disarmed")]
        return bool(events) and events[-1].startswith("disarmed")

    def phases(self, k: int) -> list[tuple[float, str]]:
        assert self.rec is not None
        return [(t, str(s.get("phase"))) for t, s in self.rec.states.get(k, [])]


def _fly(scenario: str, layout: str, out: Path, alloc: Allocator, path: Path | None = None) -> Flight:
    """Fly ``scenario`` (``SCENARIOS``) with the experiment at ``path`` (default paper_flight)."""
    alone, mock_params = SCENARIOS[scenario]
    path = resolve_config("paper_flight").resolve() if path is None else path
    cfg = load_config(path)
    ids = tuple(a.id for a in cfg.agents)
    domain, offset = alloc.domain(), alloc.port_offset(cfg.n)
    mock = {**mock_params, "lockstep_timeout_s": LOCKSTEP_TIMEOUT_S}
    plan = plan_formation(cfg, str(path), domain_id=domain, port_offset=offset, duration_s=DURATION_S,
                          mock_parameters={k: mock for k in ids}, layout=layout, clock="lockstep")
    role = str(cfg.agent(alone).role)
    if layout == LAYOUT_FLEET:
        plan = split_out(plan, alone, role)
    flight = Flight(scenario, layout, out, plan, cfg)
    victim = f"{role}_{alone}"
    env = plan.environment(child_environment())
    monitor = FlightMonitor(out / "flight.mcap", plan.vehicle_ids, plan.domain_id)
    try:
        with ProcessGroup(out / "logs") as group:
            mocks = []
            for spec in plan.mocks:
                child = group.start(spec.name, spec.command(sys.executable), env)
                mocks += [(child, sitl_ports(k, offset)[0]) for k in spec.vehicle_ids]
            wait_for_ports(group, mocks, 20.0)
            controllers = [group.start(s.name, s.command(sys.executable), env) for s in plan.controllers]
            if scenario == "leader_offboard_refused":
                wait_while_alive(lambda: all(c.returncode is not None for c in controllers), 90.0,
                                 "every controller's end", group, allowed_exits=tuple(c.name for c in controllers))
            else:
                wait_while_alive(lambda: all(monitor.phases.get(k) == "FORMATION" for k in ids),
                                 60.0 + 5.0 * len(ids), "FORMATION", group)
                time.sleep(0.5)  # into the formation; the fault's time is the tick the fleet gave up on (below)
                os.kill(group.child(victim).pid, signal.SIGKILL if scenario in KILLED else signal.SIGINT)
                survivors = [c for c in controllers if c.name != victim]
                wait_while_alive(lambda: all(c.returncode is not None for c in survivors), 60.0,
                                 "the survivors' end", group, allowed_exits=tuple(c.name for c in controllers))
            # every vehicle on the ground (the killed controller's through its failsafe: RTL, land, disarm)
            deadline = time.monotonic() + 40.0 + 2.0 * len(ids)
            while time.monotonic() < deadline and not all(flight.disarmed(k) for k in flight.landing()):
                time.sleep(0.2)
            flight.codes = group.stop()
    finally:
        monitor.close()
    flight.lockstep = lockstep_result(out / "logs" / "mock_fleet.log")
    faults = flight.lockstep.get("faults", [])
    flight.rec = read_recording(out / "flight.mcap", node_time=True)  # states dated on the nodes' simulated clock
    if scenario in KILLED:
        assert [f["vehicle"] for f in faults] == [alone], flight.lockstep  # the killed controller, and only it
        flight.t_fault = float(faults[0]["t_s"])  # simulated time of the first tick it did not answer
    elif scenario == "follower2_stopped":
        flight.t_fault = flight.rec.states[alone][-1][0]  # its last state: from here on it is silent
    return flight


@pytest.fixture(scope="module", params=[(s, lay) for lay in ("fleet", "per-vehicle") for s in SCENARIOS],
                ids=lambda p: f"{p[0]}-{p[1]}")
def flight(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    scenario, layout = request.param
    with Allocator() as lease:  # the flight's domain and ports, given back when its tests are done
        yield _fly(scenario, layout, tmp_path_factory.mktemp(f"{scenario}_{layout}"), lease)


def _left_formation_at(f: Flight, k: int) -> float:
    """Simulated time of vehicle k's first state out of FORMATION after the fault."""
    after = [t for t, ph in f.phases(k) if t > f.t_fault and ph != "FORMATION"]
    assert after, f"vehicle {k} never left FORMATION after the fault: {f.phases(k)[-3:]}"
    print(f"[{f.scenario}-{f.layout}] vehicle {k} left FORMATION {after[0] - f.t_fault:.2f} s (simulated) after the "
          f"fault at t = {f.t_fault:.3f} s")
    return after[0]


def test_every_vehicle_ends_on_the_ground_disarmed(flight: Flight) -> None:
    assert all(flight.disarmed(k) for k in flight.landing()), {k: flight.mock_log(k)[-3:] for k in (1, 2, 3)}


def test_nobody_leaves_the_geofence(flight: Flight) -> None:
    assert flight.rec is not None
    lo, hi = np.array(flight.config.safety.geofence_min), np.array(flight.config.safety.geofence_max)
    for k in (1, 2, 3):
        p = np.asarray(flight.rec.tracks[k].p)
        assert len(p) > 100, k
        assert ((p >= lo) & (p <= hi)).all(), (k, p.min(axis=0), p.max(axis=0))


def test_nothing_crashed(flight: Flight) -> None:
    for log in (flight.out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log
    for name, code in flight.codes.items():
        if not name.startswith(("leader", "follower", "formation")):
            assert code == 0, (name, flight.codes)  # the mocks stop cleanly
    # in lockstep only the killed controller is a lockstep fault; nobody else ever made the fleet wait its bound
    expected = [SCENARIOS[flight.scenario][0]] if flight.scenario in KILLED else []
    assert [f["vehicle"] for f in flight.lockstep.get("faults", [])] == expected, flight.lockstep


def test_the_formation_answers_the_failure(flight: Flight) -> None:
    f = flight
    if f.scenario == "leader_killed":
        for k in (2, 3):
            dt = _left_formation_at(f, k) - f.t_fault
            assert 0.0 < dt < LEAVE_WITHIN_S, (k, dt)
            assert any("vehicle 1 state stale" in str(s.get("faults")) for _, s in f.rec.states[k]), k  # type: ignore[union-attr]
        assert any(e.startswith("failsafe: offboard signal lost") for _, e in f.mock_log(1))
    elif f.scenario == "follower2_stopped":
        # released, not a fault (test_nothing_crashed), and made safe by its own process on simulated time
        dt = _left_formation_at(f, 3) - f.t_fault
        assert 0.0 < dt < LEAVE_WITHIN_S, dt
        log = f.mock_log(2)
        assert log and log[-1][1] == "mode HOLD" and not f.disarmed(2), log[-5:]  # hovering, as it was left
        assert f.codes["follower_2"] == 0, f.codes  # stopped by a signal with its vehicle left safe
    elif f.scenario == "follower2_killed":
        dt = _left_formation_at(f, 3) - f.t_fault
        assert 0.0 < dt < LEAVE_WITHIN_S, dt
        assert any("vehicle 2 state stale" in str(s.get("faults")) for _, s in f.rec.states[3])  # type: ignore[union-attr]
        # the leader, which senses nobody, flew its formation to the end and landed as planned
        leader = f.phases(1)
        end = next(t for t, ph in leader if ph == "LANDING")
        assert f.rec.t0 is not None and end >= f.rec.t0 + DURATION_S - 0.1, (end, f.rec.t0)  # type: ignore[union-attr]
        assert all(s.get("failures") == [] for _, s in f.rec.states[1])  # type: ignore[union-attr]
        assert f.rec.land == []  # type: ignore[union-attr]  # no land-all
        assert any(e.startswith("failsafe: offboard signal lost") for _, e in f.mock_log(2))
    else:
        assert f.rec is not None
        assert all(ph != "FORMATION" for _, ph in f.phases(1)), "the leader flew the formation"
        assert f.rec.land and f.rec.land[0][1].startswith("leader failed"), f.rec.land
        t_land = f.rec.land[0][0]
        for k in (2, 3):
            flying = [t for t, ph in f.phases(k) if ph in ("OFFBOARD", "FORMATION")]
            assert not flying or flying[-1] - t_land < 0.5, (k, flying[-1] - t_land)  # only until the land-all
            assert any(ph == "LANDING" for _, ph in f.phases(k)), k


# ---------------------------------------------------------------------------------------------- a large formation

LARGE_N = 24  # the size the cost benchmarks fly in real time


@pytest.fixture(scope="module")
def large(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flight]:
    """``follower2_killed`` in the benchmark's formation of LARGE_N vehicles (fleet layout, lockstep): follower i
    senses the leader and the follower about 60 degrees back on the circle (scripts/bench_formation.py), so every
    follower depends on follower 2, through chains up to six deep."""
    bench = load_script(Path(__file__).resolve().parents[1] / "scripts" / "bench_formation.py")
    out = tmp_path_factory.mktemp(f"follower2_killed_{LARGE_N}")
    path = out / f"bench_{LARGE_N}.yaml"
    path.write_text(yaml.safe_dump(bench.formation_config(LARGE_N, DURATION_S), sort_keys=False))
    with Allocator() as lease:
        yield _fly("follower2_killed", LAYOUT_FLEET, out, lease, path)


def test_a_large_formation_answers_the_failure_hop_by_hop(large: Flight) -> None:
    """Each dependent of the killed follower 2 leaves FORMATION within LEAVE_WITHIN_S of the first of its neighbours
    to fail (follower 2 itself at the fault): the bound per hop of the sensing graph holds at 24 vehicles. The
    leader, which senses nobody, flies its formation to the end without a failure."""
    f = large
    assert f.rec is not None
    graph = {a.id: tuple(a.neighbours) for a in f.config.agents}
    deps = dependents(graph, [2])
    assert deps == frozenset(range(3, LARGE_N + 1)), deps  # the benchmark's graph: everyone but the leader
    left = {2: f.t_fault}
    pending = set(deps)
    while pending:  # hop by hop: a vehicle is judged once every neighbour that fails before it has been
        ready = {k for k in pending if not pending.intersection(graph[k])}
        assert ready, pending
        for k in sorted(ready):
            t_cause = min(left[j] for j in graph[k] if j in left)
            after = [t for t, ph in f.phases(k) if t > t_cause and ph != "FORMATION"]
            assert after, (k, f.phases(k)[-3:])
            assert after[0] - t_cause < LEAVE_WITHIN_S, (k, after[0] - t_cause)
            left[k] = after[0]
        pending -= ready
    hops = max(left.values()) - f.t_fault
    print(f"[follower2_killed-{LARGE_N}] every dependent out of FORMATION {hops:.2f} s (simulated) after the fault; "
          f"per hop at most {max(left[k] - min(left[j] for j in graph[k] if j in left) for k in deps):.2f} s")
    leader = f.phases(1)
    end = next(t for t, ph in leader if ph == "LANDING")
    assert f.rec.t0 is not None and end >= f.rec.t0 + DURATION_S - 0.1, (end, f.rec.t0)
    assert all(s.get("failures") == [] for _, s in f.rec.states[1])


def test_a_large_formation_ends_safe(large: Flight) -> None:
    """Every vehicle ends on the ground disarmed inside the geofence; only the killed controller is a lockstep fault,
    and no process left a traceback."""
    f = large
    assert f.rec is not None
    assert all(f.disarmed(k) for k in f.landing()), [k for k in f.landing() if not f.disarmed(k)]
    lo, hi = np.array(f.config.safety.geofence_min), np.array(f.config.safety.geofence_max)
    for k in f.landing():
        p = np.asarray(f.rec.tracks[k].p)
        assert ((p >= lo) & (p <= hi)).all(), (k, p.min(axis=0), p.max(axis=0))
    assert [x["vehicle"] for x in f.lockstep.get("faults", [])] == [2], f.lockstep
    for log in (f.out / "logs").glob("*.log"):
        assert "Traceback" not in log.read_text(errors="replace"), log
