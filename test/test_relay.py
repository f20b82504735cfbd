"""The UDP fault-injection relay: the pure FaultModel (flight/fault_model.py; seeded, exact), fault parsing, the
plan with a relay, and real relays: plain sockets through UdpRelay, and a vehicle link flying a real mock vehicle
through the relay process.

Real sockets on leased MAVLink ports and a leased ROS domain (the mock publishes motion capture nobody reads);
the plans' domain and offset are values in a plan, nothing binds or joins them.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from harness import Allocator, Reaper, wait_for

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.fault_model import FaultModel, FaultSpec, parse_faults
from bpe_quadrotor_ros.flight.relay import (
    MAX_RELAY_VEHICLE_ID,
    RELAY_PORT_SHIFT,
    UdpRelay,
    link_endpoint,
    link_port,
    main,
    plan_with_relay,
)
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, VehicleLink

REPO = Path(__file__).resolve().parents[1]
DOWN_MIN = 10  # datagrams the link must have sent down through the relay process
RELAY_VEHICLES = RELAY_PORT_SHIFT + MAX_RELAY_VEHICLE_ID  # a port block that holds the links' ports L too


def _relay_offset(alloc: Allocator) -> int:
    """A leased port offset whose block covers the SITL ports and the relay's link ports L of vehicles 1..10."""
    return alloc.port_offset(RELAY_VEHICLES)


def feed(model: FaultModel, times: list[float]) -> list[tuple[float, bytes]]:
    """Push datagram i at times[i], then step a fine clock: (time delivered, datagram) in delivery order."""
    out: list[tuple[float, bytes]] = []
    pending = sorted(enumerate(times), key=lambda x: x[1])
    t = 0.0
    while pending or len(model):
        while pending and pending[0][1] <= t + 1e-12:
            i, ti = pending.pop(0)
            model.push(ti, i.to_bytes(4, "little"))
        out += [(t, d) for d in model.due(t)]
        nxt = min([model.next_due()] + [p[1] for p in pending[:1]])
        t = nxt if math.isfinite(nxt) else t + 1.0
    return out


def ids(out: list[tuple[float, bytes]]) -> list[int]:
    return [int.from_bytes(d, "little") for _, d in out]


@pytest.mark.unit
def test_no_fault_passes_everything_at_once_in_order() -> None:
    m = FaultModel(FaultSpec(), np.random.default_rng(0))
    times = [0.01 * i for i in range(100)]
    out = feed(m, times)
    assert ids(out) == list(range(100))
    assert [t for t, _ in out] == pytest.approx(times)
    assert m.stats.received == m.stats.delivered == 100 and m.stats.lost == 0


@pytest.mark.unit
def test_loss_is_the_generators_draws_exactly() -> None:
    m = FaultModel(FaultSpec(loss=0.3), np.random.default_rng(7))
    out = feed(m, [0.01 * i for i in range(1000)])
    draws = np.random.default_rng(7).random(1000)  # one draw per datagram: the loss decision
    assert ids(out) == [i for i in range(1000) if not draws[i] < 0.3]
    assert m.stats.lost == int(np.sum(draws < 0.3)) and 250 < m.stats.lost < 350
    assert ids(feed(FaultModel(FaultSpec(loss=1.0), np.random.default_rng(0)), [0.0, 0.1])) == []


@pytest.mark.unit
def test_delay_and_jitter_bound_every_delivery() -> None:
    times = [0.005 * i for i in range(400)]
    m = FaultModel(FaultSpec(delay_s=0.1), np.random.default_rng(0))
    out = feed(m, times)
    assert ids(out) == list(range(400))
    assert [t for t, _ in out] == pytest.approx([t + 0.1 for t in times])
    m = FaultModel(FaultSpec(delay_s=0.05, jitter_s=0.02), np.random.default_rng(1))
    out = feed(m, times)
    lag = np.array([t - times[i] for (t, _), i in zip(out, ids(out), strict=True)])
    assert sorted(ids(out)) == list(range(400))
    assert lag.min() >= 0.05 - 1e-9 and lag.max() <= 0.07 + 1e-9 and lag.std() > 0.004
    assert ids(out) != list(range(400))  # a jitter four times the gap reorders, as netem's does


@pytest.mark.unit
def test_duplication_and_reordering() -> None:
    m = FaultModel(FaultSpec(duplicate=1.0), np.random.default_rng(0))
    assert ids(feed(m, [0.0, 0.01, 0.02])) == [0, 0, 1, 1, 2, 2] and m.stats.duplicated == 3
    times = [0.01 * i for i in range(300)]
    m = FaultModel(FaultSpec(reorder=0.2, reorder_s=0.025), np.random.default_rng(3))
    out = feed(m, times)
    order = ids(out)
    assert sorted(order) == list(range(300)) and order != list(range(300))
    held = [i for (t, _), i in zip(out, order, strict=True) if t > times[i] + 1e-9]
    assert len(held) == m.stats.reordered and 30 < len(held) < 90
    for (t, _), i in zip(out, order, strict=True):
        assert t == pytest.approx(times[i] + (0.025 if i in held else 0.0))


@pytest.mark.unit
def test_same_seed_same_run_other_seed_other_run() -> None:
    spec = FaultSpec(loss=0.2, delay_s=0.01, jitter_s=0.03, duplicate=0.1, reorder=0.1)
    times = [0.003 * i for i in range(500)]
    a = feed(FaultModel(spec, np.random.default_rng([5, 1, 0])), times)
    b = feed(FaultModel(spec, np.random.default_rng([5, 1, 0])), times)
    c = feed(FaultModel(spec, np.random.default_rng([6, 1, 0])), times)
    assert a == b and a != c


@pytest.mark.unit
def test_parse_faults() -> None:
    f = parse_faults(["loss=0.1", "down:delay=0.05,jitter=0.01", "up:dup=0.02,reorder=0.1,reorder_s=0.03"])
    assert f["up"] == FaultSpec(loss=0.1, duplicate=0.02, reorder=0.1, reorder_s=0.03)
    assert f["down"] == FaultSpec(loss=0.1, delay_s=0.05, jitter_s=0.01)
    assert parse_faults([]) == {"up": FaultSpec(), "down": FaultSpec()}
    assert f["down"].text() == "loss=0.1,delay_s=0.05,jitter_s=0.01"
    for bad in ("sideways:loss=0.1", "loss", "lose=0.1", "loss=abc", "loss=1.5", "delay=-1", "jitter=nan"):
        with pytest.raises(ConfigError):
            parse_faults([bad])


@pytest.mark.unit
def test_plan_with_relay_points_every_link_at_the_relay() -> None:
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    specs = parse_faults(["loss=0.1"])
    plan = plan_with_relay(cfg, str(path), specs, domain_id=97, port_offset=6300, duration_s=5.0)
    names = [p.name for p in plan.processes]
    assert names == ["mock_fleet", "relay", "formation"]
    relay = plan.process("relay")
    assert relay.kind == "mock" and relay.command("python")[:3] == ("python", "-m", "bpe_quadrotor_ros.flight.relay")
    text = plan.process("formation").params_file_text()
    for k in (1, 2, 3):
        assert link_endpoint(k, 6300) in text
    per = plan_with_relay(cfg, str(path), specs, domain_id=97, port_offset=6300, duration_s=5.0,
                          layout="per-vehicle")
    assert dict(per.process("follower_2").parameters)["mavlink_endpoint"] == link_endpoint(2, 6300)


@pytest.mark.unit
def test_relay_refuses_vehicles_above_10(capsys: pytest.CaptureFixture[str], alloc: Allocator) -> None:
    """Vehicles 11 and up send to vehicle 10's client port 14549 and their udpin links never speak first, so they
    would never connect through the relay: the plan, the relay and its process refuse them, naming the limit."""
    assert MAX_RELAY_VEHICLE_ID == 10 and px4.sitl_ports(11)[1] == px4.sitl_ports(10)[1] == 14549
    path = resolve_config("tree48").resolve()
    cfg = load_config(path)
    assert max(int(a.id) for a in cfg.agents) > 10
    offset = _relay_offset(alloc)
    with pytest.raises(ConfigError, match=r"vehicle ids 1\.\.10 only, got \[11, .*14549.*never connect"):
        plan_with_relay(cfg, str(path), parse_faults(["loss=0.1"]), domain_id=97, port_offset=offset, duration_s=5.0)
    with pytest.raises(ConfigError, match=r"1\.\.10 only, got \[11\]"):
        UdpRelay([1, 11], offset, parse_faults([]))
    assert main(["--ros-args", "-p", "ids:=[2,12]", "-p", f"mavlink_port_offset:={offset}"]) == 2
    assert "1..10 only, got [12]" in capsys.readouterr().err


@pytest.mark.unit
def test_real_sockets_through_the_relay(alloc: Allocator) -> None:
    """Two plain sockets stand for vehicle 1 (bound to its autopilot port) and its link (bound to L): what each
    sends arrives at the other through the relay, minus exactly what the model lost, no earlier than the delay."""
    offset = _relay_offset(alloc)
    a_port, c_port = px4.sitl_ports(1, offset)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", a_port))
    link = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link.bind(("127.0.0.1", link_port(1, offset)))
    for s in (vehicle, link):
        s.settimeout(0.5)
    relay = UdpRelay([1], offset, parse_faults(["up:loss=0.25,delay=0.03", "down:delay=0.01"]), seed=4)
    stop = threading.Event()

    def run() -> None:
        now = time.monotonic()
        while not stop.is_set():
            now = relay.step(now, 0.01)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        sent: dict[int, float] = {}
        for i in range(200):  # vehicle -> C (the relay) -> L (the link)
            sent[i] = time.monotonic()
            vehicle.sendto(i.to_bytes(4, "little"), ("127.0.0.1", c_port))
            time.sleep(0.001)
        got: dict[int, float] = {}
        source = None
        while True:
            try:
                data, source = link.recvfrom(100)
            except TimeoutError:
                break
            got[int.from_bytes(data, "little")] = time.monotonic()
        up = relay.vehicles[0]["models"]["up"].stats
        assert up.received == 200 and len(got) == 200 - up.lost and 30 < up.lost < 70
        assert min(got[i] - sent[i] for i in got) >= 0.03 - 1e-3
        assert source is not None
        link.sendto(b"setpoint", source)  # the link answers whom it heard: the relay, which passes it on
        data, addr = vehicle.recvfrom(100)
        assert data == b"setpoint" and addr == ("127.0.0.1", c_port)  # the vehicle latches onto C, as without it
    finally:
        stop.set()
        th.join(2.0)
        relay.close()
        vehicle.close()
        link.close()


@pytest.mark.flight
def test_a_link_flies_a_real_mock_through_the_relay_process(alloc: Allocator, reaper: Reaper) -> None:
    """mock_vehicle and the relay process (10 % loss, 30 ms delay each way): the link hears the vehicle, arms and
    takes off, every command acknowledged through the faults (retries cover the losses)."""
    offset = _relay_offset(alloc)
    env = dict(os.environ, ROS_DOMAIN_ID=str(alloc.domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    procs = [reaper.add(p) for p in (
        subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.mock.vehicle_node", "--ros-args", "-p", "id:=1",
                          "-p", f"mavlink_port_offset:={offset}"], env=env, cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True),
        subprocess.Popen([sys.executable, "-m", "bpe_quadrotor_ros.flight.relay", "--ros-args", "-p", "ids:=[1]",
                          "-p", f"mavlink_port_offset:={offset}", "-p", "up:=loss=0.1,delay_s=0.03",
                          "-p", "down:=loss=0.1,delay_s=0.03", "-p", "seed:=1"], env=env, cwd=REPO,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True),
    )]
    link = VehicleLink(link_endpoint(1, offset), 1, ArctanThrustCurve(), command_retries=6)
    try:
        link.start()
        status = link.wait_heartbeat(20.0)
        assert status.alive
        assert link.arm().wait(10.0).outcome is CommandOutcome.ACCEPTED
        assert link.takeoff(488.0 + 1.0).wait(10.0).outcome is CommandOutcome.ACCEPTED
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and link.status.mode != "TAKEOFF":
            time.sleep(0.05)
        assert link.status.mode in ("TAKEOFF", "HOLD")
        assert link.land().wait(10.0).outcome is CommandOutcome.ACCEPTED
        # The relay's down count below is what the link sent: wait until that is enough, not for however long the
        # flight happened to take (its 1 Hz heartbeat is most of it).
        wait_for(lambda: link.heartbeats_sent + link.commands_sent > DOWN_MIN, 20.0,
                 f"more than {DOWN_MIN} datagrams from the link into the relay")
    finally:
        link.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        outs = []
        for p in procs:
            try:
                outs.append(p.communicate(timeout=10.0)[1])
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                outs.append(p.communicate()[1])
    relay_log = outs[1] or ""
    assert procs[1].returncode == 0, relay_log
    counts = re.search(r"up: received (\d+), lost (\d+).*down: received (\d+), lost (\d+)", relay_log)
    assert counts is not None, relay_log
    up_rx, up_lost, down_rx, down_lost = (int(g) for g in counts.groups())
    assert up_rx > 50 and down_rx > DOWN_MIN and up_lost > 0 and 0.03 < up_lost / up_rx < 0.2, relay_log
