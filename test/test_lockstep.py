"""Lockstep simulated time (issue 10) without processes: the fleet's tick schedule and answer bookkeeping, the
launch plan's rules, a driven VehicleLink whose decisions follow an injected clock, and a scan proving that the
package reads the wall clock only where it measures (or where the wall clock is the point).
"""

from __future__ import annotations

import ast
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace

import pytest

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import plan_formation
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, VehicleLink
from bpe_quadrotor_ros.mock.vehicle_core import MockVehicleCore, VehicleSpec
from bpe_quadrotor_ros.nodes.lockstep_answer import tick_and_answer
from bpe_quadrotor_ros.ros.lockstep import AckTracker, TickSchedule, decode_ack, encode_ack, timer_period_ns

PACKAGE = Path(__file__).resolve().parents[1] / "bpe_quadrotor_ros"
WALL_CLOCK = {"time", "monotonic", "perf_counter", "time_ns", "monotonic_ns", "perf_counter_ns", "sleep"}

# Every read of the wall clock in the package: (module, enclosing function, time.<name>) -> why it is not a
# decision on ROS time. Anything else fails the scan: a new wall-clock read must say here why it may be one.
ALLOWED: dict[tuple[str, str, str], str] = {
    ("flight/cpu.py", "CpuSampler.__init__", "monotonic"): "CPU measurement (default clock of the sampler)",
    ("ros/auth.py", "FormationAuth.__init__", "time_ns"): "the formation tags' counters start at the wall clock, as "
                                                           "MAVLink signing timestamps do (a restart is no replay)",
    ("flight/fly_cli.py", "main", "time"): "the flight's start, written to summary.json",
    ("flight/recorder.py", "FlightRecorder.poll", "monotonic"): "topic discovery period of the recorder",
    ("flight/recorder.py", "FlightRecorder.poll", "time_ns"): "MCAP log time of the recording",
    ("flight/recorder.py", "McapSink.write", "time_ns"): "MCAP log time of the recording",
    ("flight/recorder.py", "FlightMonitor._on_diagnostics", "monotonic"): "console reminder period of the link "
                                                                           "health",
    ("nodes/preflight.py", "MocapCollector.poll", "time_ns"): "a sample's reception time when DDS gives none "
                                                              "(system clock, as the stamps)",
    ("nodes/preflight.py", "observe", "monotonic"): "preflight observes real vehicles on the wall clock",
    ("nodes/preflight.py", "observe", "sleep"): "preflight observes real vehicles on the wall clock",
    ("flight/relay.py", "UdpRelay.step", "monotonic"): "the fault relay models a wall-clock network",
    ("flight/relay.py", "main", "monotonic"): "the fault relay models a wall-clock network",
    ("flight/runner.py", "ProcessGroup.start", "monotonic"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "_land_others", "monotonic"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "_land_others", "sleep"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "_wait_all", "monotonic"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "run_flight", "monotonic"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "run_flight", "sleep"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "wait_for_ports", "monotonic"): "process supervision (wall-time bounds)",
    ("flight/runner.py", "wait_for_ports", "sleep"): "process supervision (wall-time bounds)",
    ("mock/udp.py", "UdpAutopilotEndpoint.__init__", "monotonic"): "log throttle of signing rejects",
    ("mavlink/link.py", "VehicleLink.__init__", "monotonic"): "default clock; nodes on sim time inject theirs",
    ("mavlink/link.py", "VehicleLink.wait_heartbeat", "monotonic"): "blocking helper for scripts, not nodes",
    ("mavlink/link.py", "VehicleLink.wait_heartbeat", "sleep"): "blocking helper for scripts, not nodes",
    ("mavlink/signing.py", "Signer.__init__", "time"): "MAVLink signing timestamps are UNIX time by the spec",
    ("mavlink/signing.py", "Throttle.__init__", "monotonic"): "log throttle",
    ("nodes/agent_node.py", "AgentNode._log_throttled", "monotonic"): "log throttle",
    ("nodes/markers.py", "MarkerPublisher.after_tick", "monotonic"): "log throttle (the rate is on node time)",
    ("nodes/agent_node.py", "AgentNode._setup", "monotonic"): "clock real: the link dates PX4's telemetry on the "
                                                              "monotonic clock (the motion-capture cross-check)",
    ("nodes/input_trust.py", "InputTrust.check", "monotonic"): "the rate of the graph look-ups (a cost bound, "
                                                               "no flight decision)",
    ("flight/domain_check.py", "formation_topics", "monotonic"): "fly's discovery period before any process starts",
    ("flight/recorder.py", "FlightMonitor._watch_clock_publishers", "monotonic"):
        "the rate of fly's /clock publisher count (no flight decision)",
    ("flight/domain_check.py", "formation_topics", "sleep"): "fly's discovery period before any process starts",
    ("nodes/agent_node.py", "AgentNode.begin_tick", "monotonic"): "tick lateness measurement (terms, late ticks)",
    ("nodes/agent_node.py", "AgentNode._wait_streaming", "monotonic"): "shutdown bound: must end if the clock "
                                                                       "owner is gone",
    ("nodes/agent_node.py", "AgentNode._wait_streaming", "sleep"): "shutdown bound: must end if the clock owner "
                                                                   "is gone",
    ("mock/fleet_node.py", "MockFleetNode.__init__", "monotonic"): "clock real: the mock runs on the wall clock",
    ("mock/fleet_node.py", "MockFleetNode.summary", "monotonic"): "exit statistics",
    ("mock/fleet_node.py", "_wait_for", "monotonic"): "lockstep: the wall-time bound of an answer",
    ("nodes/agent_host.py", "HostedServices.__init__", "monotonic"): "the hosted nodes' services: checked at least "
                                                                      "once a wall second, swept in wall time",
    ("ros/polled.py", "PolledSubscription.wait", "sleep"): "a closed subscription: the wait's wall-time bound",
    ("mock/fleet_node.py", "spin", "monotonic"): "clock real: the deadline loop on the wall clock",
    ("mock/fleet_node.py", "spin", "sleep"): "clock real: the deadline loop on the wall clock",
    ("mock/fleet_node.py", "spin_lockstep", "monotonic"): "lockstep: real-time factor and service period",
    ("mock/fleet_node.py", "spin_lockstep", "sleep"): "lockstep: pacing once every mission is over",
    ("sim/simulator.py", "_simulate_sampled", "perf_counter"): "offline simulator's run time",
    ("sim/simulator.py", "simulate", "perf_counter"): "offline simulator's run time",
    ("analysis/simulate.py", "run", "monotonic"): "console progress of the offline simulator",
    ("analysis/simulate.py", "run.progress", "monotonic"): "console progress of the offline simulator",
}


def wall_clock_reads() -> set[tuple[str, str, str]]:
    """(module, enclosing function, name) of every ``time.<wall clock>`` in the package; ``from time import``
    of a wall-clock function gives ``(module, "<import>", name)`` (it would hide reads from the scan)."""
    found: set[tuple[str, str, str]] = set()
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        stack: list[str] = []

        def visit(node: ast.AST, rel: str = rel, stack: list[str] = stack) -> None:
            named = isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            if named:
                stack.append(node.name)  # type: ignore[union-attr]
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "time"
                    and node.attr in WALL_CLOCK):
                found.add((rel, ".".join(stack) or "<module>", node.attr))
            if isinstance(node, ast.ImportFrom) and node.module == "time":
                found.update((rel, "<import>", a.name) for a in node.names if a.name in WALL_CLOCK)
            if isinstance(node, ast.Import):
                found.update((rel, "<import>", a.asname) for a in node.names if a.name == "time" and a.asname)
            for child in ast.iter_child_nodes(node):
                visit(child)
            if named:
                stack.pop()

        visit(ast.parse(path.read_text()))
    return found


@pytest.mark.unit
def test_no_wall_clock_in_decision_paths() -> None:
    found = wall_clock_reads()
    unexpected = sorted(found - set(ALLOWED))
    assert not unexpected, f"wall-clock reads outside the allow-list (decide on ROS time, or say why): {unexpected}"
    core = [f for f in found if f[0].startswith(("control/", "supervision/",
                                                 "mock/vehicle_core.py", "ros/lockstep.py"))]
    assert not core, core  # the pure cores take time as an argument, always


@pytest.mark.unit
def test_tick_schedule_matches_rcl_timers() -> None:
    period = timer_period_ns(33.0)
    assert period == int(1.0 / 33.0 * 1e9)
    s = TickSchedule(period)
    step = 10_000_000
    fired = [t for t in range(step, 200_000_001, step) if s.fires(t)]
    # a timer created at 0 fires at the first clock value >= n * period, once per crossing
    expected = sorted({-(-n * period // step) * step for n in range(1, 7)})
    assert fired == [t for t in expected if t <= 200_000_000]
    s = TickSchedule(period)
    assert s.fires(10 * period) and not s.fires(10 * period + 1) and s.fires(11 * period)  # a jump fires once


@pytest.mark.unit
def test_ack_tracker() -> None:
    assert decode_ack(encode_ack(5, [1, 2], [3])) == (5, (1, 2), (3,))
    assert decode_ack([]) == (-1, (), ())
    acks = AckTracker((1, 2, 3))
    assert acks.missing(0) == (1, 2, 3)
    acks.take(encode_ack(0, [1, 2, 3]))
    assert acks.missing(0) == () and acks.missing(30) == (1, 2, 3)
    acks.take(encode_ack(30, [1, 9], [2]))  # 9: unknown, ignored; 2 released
    assert acks.missing(30) == (3,) and acks.waited() == (1, 3)
    acks.fault([3], 30)
    assert acks.missing(30) == () and acks.waited() == (1,) and acks.faulted == [(3, 30)]


class _Agent:
    """A vehicle's controller as ``tick_and_answer`` sees it: finishes after ``ticks_left`` ticks."""

    def __init__(self, vid: int, ticks_left: int, exit_when_done: bool = True) -> None:
        self.vid, self.finished, self.ticks, self._left = vid, False, 0, ticks_left
        self.params = SimpleNamespace(exit_when_done=exit_when_done)

    def tick(self) -> None:
        self.ticks += 1
        self._left -= 1
        self.finished = self._left <= 0


class _Answer:
    def __init__(self) -> None:
        self.t_ns, self.sent = 0, []  # type: ignore[var-annotated]

    def now_ns(self) -> int:
        return self.t_ns

    def answer(self, t_ns: int, ticked: Sequence[int], released: Sequence[int] = ()) -> None:
        self.sent.append(encode_ack(t_ns, ticked, released))


@pytest.mark.unit
def test_tick_and_answer_releases_a_finished_vehicle_and_answers_after_the_ticks() -> None:
    a, b, stays = _Agent(1, 2), _Agent(2, 5), _Agent(3, 1, exit_when_done=False)
    answer = _Answer()
    for t in (30, 60, 90):
        answer.t_ns = t
        tick_and_answer([a, b, stays], answer)  # type: ignore[arg-type]
    # vehicle 1 finishes at its 2nd tick: released in that answer, never ticked again; 3 stays up and keeps ticking
    assert answer.sent == [[30, 1, 2, 3], [60, 2, 3, -1], [90, 2, 3, -1]]
    assert (a.ticks, b.ticks, stays.ticks) == (2, 3, 3)
    acks = AckTracker((1, 2, 3))
    for data in answer.sent:
        acks.take(data)
    assert acks.waited() == (2, 3) and acks.missing(90) == ()
    tick_and_answer([b], None)  # on the wall clock: the same ticks, no answer
    assert b.ticks == 4


@pytest.mark.unit
def test_plan_lockstep() -> None:
    path = resolve_config("paper_flight")
    config = load_config(path)
    # domain 70 and offset 7000 are values in the plans: nothing joins or binds them
    plan = plan_formation(config, str(path), domain_id=70, port_offset=7000, clock="lockstep")
    assert plan.clock == "lockstep"
    assert plan.process("mock_fleet").parameter_dict()["clock"] == "lockstep"
    assert plan.process("formation").parameter_dict()["use_sim_time"] is True
    real = plan_formation(config, str(path), domain_id=70, port_offset=7000)
    assert "clock" not in real.process("mock_fleet").parameter_dict()
    assert "use_sim_time" not in real.process("formation").parameter_dict()
    # per-vehicle controllers, each answering for its own vehicle, and one mock_fleet owning the time
    per = plan_formation(config, str(path), domain_id=70, port_offset=7000, layout="per-vehicle", clock="lockstep")
    assert [s.name for s in per.processes] == ["mock_fleet", "leader_1", "follower_2", "follower_3"]
    assert per.process("mock_fleet").parameter_dict()["clock"] == "lockstep"
    assert all(s.parameter_dict()["use_sim_time"] is True for s in per.controllers)
    with pytest.raises(ConfigError, match="one set"):  # one fleet: per-vehicle mock values cannot be honoured
        plan_formation(config, str(path), domain_id=70, layout="per-vehicle", clock="lockstep",
                       mock_parameters={2: {"mocap_pos_std": 0.01}})
    with pytest.raises(ConfigError, match="mock vehicles"):
        plan_formation(config, str(path), domain_id=70, mock_vehicles=False, clock="lockstep")
    # the clock owner waits at the controllers' one rate: a rate passed to the controllers reaches it too
    fast = plan_formation(config, str(path), domain_id=70, layout="per-vehicle", clock="lockstep",
                          controller_parameters={k: {"control_hz": 50.0} for k in (1, 2, 3)})
    assert fast.process("mock_fleet").parameter_dict()["control_hz"] == 50.0
    assert per.process("mock_fleet").parameter_dict()["control_hz"] == config.rates.control_hz
    with pytest.raises(ConfigError, match="same control_hz"):
        plan_formation(config, str(path), domain_id=70, layout="per-vehicle", clock="lockstep",
                       controller_parameters={2: {"control_hz": 50.0}})
    with pytest.raises(ConfigError, match="clock"):
        plan_formation(config, str(path), domain_id=70, clock="fast")


class _Wire:
    """Both ends of an in-memory datagram link: the VehicleLink's transport; the test moves frames to the core."""

    def __init__(self) -> None:
        self.to_link: deque[bytes] = deque()
        self.to_vehicle: list[bytes] = []

    def recv(self, timeout_s: float) -> bytes:
        return self.to_link.popleft() if self.to_link else b""

    def send(self, data: bytes) -> bool:
        self.to_vehicle.append(data)
        return True

    def close(self) -> None:
        pass


@pytest.mark.unit
def test_driven_link_decides_on_its_clock() -> None:
    """A driven link has no threads and takes every decision on the injected clock: a heartbeat loss and a
    command timeout happen when the fake clock says, with no wall time passing."""
    now = [0.0]
    wire = _Wire()
    core = MockVehicleCore(VehicleSpec(1), 0.0)
    link = VehicleLink("custom", 1, ArctanThrustCurve(), clock=lambda: now[0], transport=wire, driven=True,
                       stream_rates_hz=None)
    threads = threading.active_count()
    link.start()
    try:
        assert threading.active_count() == threads  # driven: no reader, no ticker
        wire.to_link.extend(core.step(0.0).frames)  # the mock's first HEARTBEAT
        link.service()
        assert link.status.alive
        now[0] = 1.4  # heartbeat_timeout_s 1.5: still alive by the injected clock
        assert link.status.alive
        now[0] = 1.6
        assert not link.status.alive
        pending = link.arm()  # nobody answers: 4 sends 0.5 s apart on the injected clock, then a timeout
        for t in (1.7, 2.0, 2.2, 2.7, 3.2, 3.7, 4.2):
            now[0] = t
            link.service()
        assert pending.done and pending.result is not None
        assert pending.result.outcome == CommandOutcome.TIMED_OUT, pending.result
        assert link.commands_sent == 4
    finally:
        link.close()


class _FakeFleet:
    """What mock_fleet's lockstep wait uses of the node: acks, clock, step, logger."""

    def __init__(self, ids: tuple[int, ...]) -> None:
        self.acks = AckTracker(ids)
        self.inbox: list[list[int]] = []
        self.clocks: list[int] = []
        self.steps: list[float] = []
        self.errors: list[str] = []
        self.waits: list[float] = []

    def take_acks(self) -> None:
        for data in self.inbox:
            self.acks.take(data)
        self.inbox.clear()

    def publish_clock(self, t_ns: int) -> None:
        self.clocks.append(t_ns)

    def wait_acks(self, timeout_s: float) -> None:  # nothing arrives meanwhile: the wait runs its bound
        self.waits.append(timeout_s)
        time.sleep(timeout_s)

    def step(self, now: float, ros_now_ns: int | None = None) -> None:
        self.steps.append(now)

    def get_logger(self) -> object:
        return type("L", (), {"error": lambda _self, text: self.errors.append(text)})()


@pytest.mark.ros
def test_a_controller_that_does_not_answer_is_a_named_fault_not_a_hang() -> None:
    pytest.importorskip("rclpy")
    from bpe_quadrotor_ros.mock.fleet_node import _wait_for

    fleet = _FakeFleet((1, 2, 3))
    fleet.inbox.append(encode_ack(30_000_000, [1, 3]))  # vehicle 2 never answers the tick at 30 ms
    waited = _wait_for(fleet, False, 30_000_000, 0.05, "its control tick")  # type: ignore[arg-type]
    assert 0.05 <= waited < 2.0
    assert fleet.waits and max(fleet.waits) <= 0.05 + 1e-9  # blocking waits, each within the bound
    assert fleet.acks.faulted == [(2, 30_000_000)] and fleet.acks.waited() == (1, 3)
    assert len(fleet.errors) == 1 and "lockstep fault" in fleet.errors[0] and "[2]" in fleet.errors[0]
    assert fleet.steps == [pytest.approx(0.03)]  # then one step at the tick's time: the answers act from there
    fleet.inbox.append(encode_ack(60_000_000, [1, 3]))
    assert _wait_for(fleet, False, 60_000_000, 0.05, "its control tick") < 0.05  # type: ignore[arg-type]
    assert len(fleet.errors) == 1  # the faulted one is not waited for again


@pytest.mark.unit
def test_fly_gives_the_link_faults_to_the_fleet_in_lockstep_and_to_the_relay_on_the_wall_clock() -> None:
    from bpe_quadrotor_ros.flight.conditions import conditions_for
    from bpe_quadrotor_ros.flight.fault_model import parse_faults
    from bpe_quadrotor_ros.flight.fly_cli import ALL_VEHICLES, condition_mock_items

    arena = conditions_for("arena", 0.410)
    faults = parse_faults([*arena.link_items(), "down:loss=0.1"])  # the command line's item after the arena's wins
    lockstep = dict((name, value) for k, name, value in condition_mock_items(arena, faults, "lockstep", 3)
                    if k == ALL_VEHICLES)
    assert lockstep["mavlink_fault_down"] == "loss=0.1,delay_s=0.003,jitter_s=0.012"
    assert lockstep["mavlink_fault_up"] == "loss=0.01,delay_s=0.003,jitter_s=0.012"
    assert lockstep["mavlink_fault_seed"] == 3 and lockstep["thrust_tau"] == 0.03
    real = {name for _k, name, _v in condition_mock_items(arena, faults, "real", 3)}
    assert not {n for n in real if n.startswith("mavlink_fault")} and "drag_rotor_xy" in real  # the relay does it


@pytest.mark.ros
def test_the_fleet_waits_for_answers_without_polling(ros_domain: int) -> None:
    """PolledSubscription.wait blocks until a message is waiting (True at once when one is), else runs its bound."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from std_msgs.msg import Int64MultiArray

    from bpe_quadrotor_ros.ros.io import LOCKSTEP_QOS
    from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        node = Node("wait_test", context=context)
        sub = PolledSubscription(node, Int64MultiArray, "/lockstep/ack", LOCKSTEP_QOS, PolledGroup())
        pub = node.create_publisher(Int64MultiArray, "/lockstep/ack", LOCKSTEP_QOS)
        t = time.monotonic()
        assert sub.wait(0.2, context) is False and time.monotonic() - t >= 0.19  # nothing: the whole bound
        threading.Timer(0.1, lambda: pub.publish(Int64MultiArray(data=[30, 1]))).start()
        t = time.monotonic()
        assert sub.wait(10.0, context) is True and time.monotonic() - t < 5.0  # woken by the message
        assert [list(m.data) for m, _ in sub.take_all()] == [[30, 1]]
        node.destroy_node()
        t = time.monotonic()
        assert sub.wait(0.05, context) is False and time.monotonic() - t >= 0.04  # closed: sleeps out its bound
    finally:
        rclpy.try_shutdown(context=context)
