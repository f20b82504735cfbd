"""The ``formation`` process: several agent nodes in one process, one control timer, ROS parameter rules.

In-process with fake vehicle links, and as a subprocess for start-up errors and SIGTERM (nothing answers on its
MAVLink ports, the nodes wait for a heartbeat); each test on a leased ROS domain and port offset (conftest).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from bpe_quadrotor_interfaces.msg import FormationLand
from fakes import FakeLink, sigterm_once_up
from harness import Reaper
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, CommandResult, PendingCommand
from bpe_quadrotor_ros.nodes.agent_host import shutdown_all
from bpe_quadrotor_ros.nodes.agent_node import FollowerNode, LeaderNode
from bpe_quadrotor_ros.nodes.formation import FormationHost
from bpe_quadrotor_ros.ros.io import LATCHED_QOS
from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription
from bpe_quadrotor_ros.supervision.mission import Command, Phase

REPO = Path(__file__).resolve().parents[1]


def _context(monkeypatch: pytest.MonkeyPatch, domain: int, args: list[str]) -> Context:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = Context()
    rclpy.init(context=context, domain_id=domain, args=["formation", "--ros-args", *args])
    return context


@pytest.fixture
def fakes() -> dict[int, FakeLink]:
    return {}


def _factory(fakes: dict[int, FakeLink]):  # type: ignore[no-untyped-def]
    def make(params, agent, log):  # type: ignore[no-untyped-def]
        fakes[params.vehicle_id] = FakeLink()
        return fakes[params.vehicle_id]

    return make


@pytest.fixture
def host(monkeypatch: pytest.MonkeyPatch, tmp_path: Path, fakes: dict[int, FakeLink],
         ros_domain: int) -> Iterator[FormationHost]:
    per_node = tmp_path / "per_node.yaml"
    per_node.write_text("follower_3:\n  ros__parameters:\n    kp: 0.5\n    staleness_s: 0.4\n")
    # 3300: a parameter value to see in every node; the fake links open no port
    ctx = _context(monkeypatch, ros_domain, ["-p", "config_file:=paper_flight", "-p", "duration_s:=7.0",
                                             "-p", "mavlink_port_offset:=3300", "--params-file", str(per_node)])
    h = FormationHost(ctx, _factory(fakes))
    yield h
    h.close_agents()
    h.destroy_node()
    rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_one_node_per_vehicle_with_global_and_per_node_parameters(host: FormationHost,
                                                                  fakes: dict[int, FakeLink]) -> None:
    names = [a.get_name() for a in host.agents]
    assert names == ["leader_1", "follower_2", "follower_3"]
    assert isinstance(host.agents[0], LeaderNode) and all(isinstance(a, FollowerNode) for a in host.agents[1:])
    assert [a.vid for a in host.agents] == [1, 2, 3]  # the host sets each node's id
    assert all(a.params.duration_s == 7.0 for a in host.agents)  # a global -p reaches every node
    assert all(a.params.mavlink_port_offset == 3300 for a in host.agents)
    f2, f3 = host.agents[1], host.agents[2]
    assert (f3.gains.kp, f3.params.staleness_s) == (0.5, 0.4)  # its own params-file section
    assert f2.gains.kp == 5.5 and f2.params.staleness_s == 0.3  # the file's values: the section is not global
    assert sorted(fakes) == [1, 2, 3] and all(f.started for f in fakes.values())  # one link per vehicle


@pytest.mark.ros
def test_one_timer_ticks_every_vehicle(host: FormationHost) -> None:
    executor = SingleThreadedExecutor(context=host.context)
    for node in (host, *host.agents):
        executor.add_node(node)
    assert all(a._timer is None for a in host.agents)  # no per-node timer: the host ticks them
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and min(a.tick_clock.ticks for a in host.agents) < 10:
        executor.spin_once(timeout_sec=0.05)
    ticks = [a.tick_clock.ticks for a in host.agents]
    assert min(ticks) >= 10, ticks
    assert max(ticks) - min(ticks) <= 1, ticks  # ticked together, in id order
    executor.shutdown()


@pytest.mark.ros
def test_shutdown_holds_every_vehicle_that_may_be_in_offboard_and_closes_every_link(
    host: FormationHost, fakes: dict[int, FakeLink]
) -> None:
    fakes[1].armed, fakes[1].mode = True, "OFFBOARD"  # the heartbeat shows OFFBOARD
    fakes[2].armed, fakes[2].mode = True, "HOLD"  # OFFBOARD asked for: the 1 Hz heartbeat may not show it yet
    host.agents[1]._pending = (Command.OFFBOARD, fakes[2].set_mode("OFFBOARD"))
    slow_hold = PendingCommand("set_mode(HOLD)")

    def hold_after_a_while(name: str) -> PendingCommand:  # vehicle 1 acknowledges HOLD only after 0.2 s
        fakes[1].commands.append((time.monotonic(), f"set_mode({name})"))
        threading.Timer(0.2, slow_hold._resolve, [CommandResult(CommandOutcome.ACCEPTED, name, "")]).start()
        return slow_hold

    fakes[1].set_mode = hold_after_a_while  # type: ignore[method-assign]
    fakes[3].armed, fakes[3].mode = True, "LAND"  # PX4 flies on its own: nothing to send
    for f in fakes.values():
        f.commands.clear()
    shutdown_all(host.agents)
    assert fakes[1].names() == ["set_mode(HOLD)"] and fakes[2].names() == ["set_mode(HOLD)"] and fakes[3].names() == []
    assert all(f.closed for f in fakes.values())
    # while it waited for HOLD it streamed level hover setpoints: zero body rates
    assert fakes[1].setpoints and all(not w.any() for _, w, _ in fakes[1].setpoints)


def _host_with_a_dead_link(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, fakes: dict[int, FakeLink], dead: int, domain: int,
) -> tuple[FormationHost, Any, PolledSubscription[Any], SingleThreadedExecutor]:
    """A host whose vehicle ``dead`` never gets a heartbeat: its mission gives up (link_timeout_s 0.3 s)."""
    per_node = tmp_path / "per_node.yaml"
    role = "leader" if dead == 1 else "follower"
    per_node.write_text(f"{role}_{dead}:\n  ros__parameters:\n    link_timeout_s: 0.3\n")
    ctx = _context(monkeypatch, domain, ["--params-file", str(per_node)])
    factory = _factory(fakes)

    def with_dead(params, agent, log):  # type: ignore[no-untyped-def]
        link = factory(params, agent, log)
        link.alive = params.vehicle_id != dead
        return link

    h = FormationHost(ctx, with_dead)
    listener = rclpy.create_node("listener", context=ctx)
    land = PolledSubscription(listener, FormationLand, "/formation/land", LATCHED_QOS, PolledGroup())
    executor = SingleThreadedExecutor(context=ctx)
    for node in (h, *h.agents, listener):
        executor.add_node(node)
    return h, ctx, land, executor


def _spin(executor: SingleThreadedExecutor, seconds: float, cond: Any = lambda: False) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not cond():
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.ros
def test_a_follower_that_fails_before_the_start_lands_the_formation(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path, fakes: dict[int, FakeLink], ros_domain: int) -> None:
    """Follower 3 fails on the ground (its link never comes up): the formation needs every vehicle ready, so the
    leader announces land-all naming it, as across processes (nobody hovers until the start timeout). After the
    start a failed follower that nobody senses disturbs nobody: test_flight_failures (follower2_killed) and
    test_health show that side."""
    h, ctx, land, executor = _host_with_a_dead_link(monkeypatch, tmp_path, fakes, dead=3, domain=ros_domain)
    try:
        _spin(executor, 10.0, lambda: land.poll(time.time()))
        assert h.agents[2].mission.phase == Phase.FAILED
        assert land.message is not None and land.message.reason == "the formation cannot start: vehicle 3 FAILED"
    finally:
        executor.shutdown()
        h.close_agents()
        h.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_a_failed_leader_lands_everyone(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                        fakes: dict[int, FakeLink], ros_domain: int) -> None:
    h, ctx, land, executor = _host_with_a_dead_link(monkeypatch, tmp_path, fakes, dead=1, domain=ros_domain)
    try:
        _spin(executor, 10.0, lambda: land.poll(time.time()))
        assert land.message is not None and land.message.reason.startswith("leader failed"), land.message
        _spin(executor, 3.0, lambda: all(a.finished for a in h.agents))
        assert all(a.finished for a in h.agents), [a.mission.phase for a in h.agents]
        assert Command.OFFBOARD.value not in " ".join(fakes[2].names() + fakes[3].names())
    finally:
        executor.shutdown()
        h.close_agents()
        h.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_bad_ids_and_unknown_parameters_are_refused(monkeypatch: pytest.MonkeyPatch,
                                                    fakes: dict[int, FakeLink], ros_domain: int) -> None:
    for args, match in ((["-p", "ids:=[2, 9]"], "ids"), (["-p", "ids:=[2, 2]"], "ids"),
                        (["-p", "kpp:=1.0"], "kpp")):
        ctx = _context(monkeypatch, ros_domain, args)
        try:
            with pytest.raises(ConfigError, match=match):
                FormationHost(ctx, _factory(fakes))
        finally:
            rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_ids_selects_the_vehicles(monkeypatch: pytest.MonkeyPatch, fakes: dict[int, FakeLink],
                                  ros_domain: int) -> None:
    ctx = _context(monkeypatch, ros_domain, ["-p", "ids:=[3, 2]"])
    try:
        h = FormationHost(ctx, _factory(fakes))
        assert [a.get_name() for a in h.agents] == ["follower_2", "follower_3"]
        h.close_agents()
        h.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_hosted_services_answer_a_waiting_request_and_sweep_each_node(monkeypatch: pytest.MonkeyPatch,
                                                                      ros_domain: int) -> None:
    # The host's cheap check: one rcl wait set says which hosted node has a request waiting, and only its executor
    # runs; every node's executor also runs in turn (the sweep), on the fake clock.
    from rcl_interfaces.srv import GetParameters
    from rclpy.node import Node

    from bpe_quadrotor_ros.nodes import agent_host

    ctx = _context(monkeypatch, ros_domain, [])
    try:
        hosted = [Node(f"hosted_{i}", context=ctx) for i in range(3)]
        for i, n in enumerate(hosted):
            n.declare_parameter("answer", 40 + i)
        now = [0.0]
        services = agent_host.HostedServices(hosted, ctx, clock=lambda: now[0])
        asker = Node("asker", context=ctx)
        client = asker.create_client(GetParameters, "/hosted_1/get_parameters")
        asker_ex = SingleThreadedExecutor(context=ctx)
        asker_ex.add_node(asker)
        assert client.wait_for_service(timeout_sec=10.0)
        assert services.waiting() == set()
        future = client.call_async(GetParameters.Request(names=["answer"]))
        # The request reaches the node's service (DDS delivers it asynchronously): seen by the wait set.
        deadline = time.monotonic() + 10.0
        while services.waiting() != {1} and time.monotonic() < deadline:
            asker_ex.spin_once(timeout_sec=0.01)
        assert services.waiting() == {1}
        services.after_spin(agent_host.SERVICE_EVERY - 1)  # not yet its turn: nothing served
        assert services.served == 0 and not future.done()
        services.after_spin(agent_host.SERVICE_EVERY)
        assert services.served == 1
        while not future.done() and time.monotonic() < deadline:
            asker_ex.spin_once(timeout_sec=0.01)
        assert future.result() is not None and future.result().values[0].integer_value == 41
        assert services.waiting() == set()
        # The sweep: without ticks, each node's executor in turn, one per SWEEP_PERIOD_S / 3 of wall time.
        turns = []
        monkeypatch.setattr(services, "_run", turns.append)
        for _ in range(6):
            now[0] += 1.01 * agent_host.SWEEP_PERIOD_S / 3
            services.after_spin(agent_host.SERVICE_EVERY)
        assert turns == [0, 1, 2, 0, 1, 2]
        # Calls further apart than the turns (many nodes, a slow pass) catch up: still a sweep per SWEEP_PERIOD_S.
        turns.clear()
        now[0] += 2.5 * agent_host.SWEEP_PERIOD_S / 3
        services.after_spin(agent_host.SERVICE_EVERY)
        now[0] += 0.6 * agent_host.SWEEP_PERIOD_S / 3
        services.after_spin(agent_host.SERVICE_EVERY)
        assert turns == [0, 1, 2]
        now[0] += 10 * agent_host.SWEEP_PERIOD_S  # a long stall: one sweep, not ten
        services.after_spin(agent_host.SERVICE_EVERY)
        assert turns == [0, 1, 2, 0, 1, 2]
        for n in (*hosted, asker):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------------------------------- subprocesses


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _argv(offset: int, *params: str) -> list[str]:
    return [sys.executable, "-m", "bpe_quadrotor_ros.nodes.formation", "--ros-args",
            "-p", f"mavlink_port_offset:={offset}", *params]


@pytest.mark.process
def test_bad_parameter_exits_2_with_one_line(ros_domain: int, port_offset: int) -> None:
    r = subprocess.run(_argv(port_offset, "-p", "ids:=[7]"), capture_output=True, text=True, timeout=30,
                       env=_env(ros_domain), cwd=REPO)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "ids" in lines[0] and "paper_flight.yaml" in lines[0] and "Traceback" not in r.stderr


@pytest.mark.process
def test_sigterm_stops_every_node_cleanly(ros_domain: int, port_offset: int, reaper: Reaper) -> None:
    proc = reaper.add(subprocess.Popen(_argv(port_offset), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                       env=_env(ros_domain), cwd=REPO))
    code, head, err = sigterm_once_up(proc, "formation:")
    assert code == 0, head + err
    assert "stopped by signal SIGTERM" in err and "Traceback" not in err
