"""Several computers: each vehicle's controller in its own Linux network namespace, as separate computers would be.

Topology (test/netns.py; made by the test, removed after it), named after the test's leased ROS domain d, so that
two runs never share it: a bridge ``bpe<d>br`` (10.199.d.1/24) in the root namespace, and per vehicle k a namespace
``bpe<d>_k`` joined to it by a veth pair (10.199.d.(10+k)/24 inside, default route via the bridge). The root
namespace is the arena: ``mock_fleet`` (every vehicle and the motion capture, MAVLink on 127.0.0.1 as PX4 SITL) and
the fault relay (flight/relay.py, no faults) that bridges each vehicle's MAVLink between 127.0.0.1 and its
namespace's address, as the radio link of a real vehicle would. The controllers (leader_1, follower_2, follower_3,
the per-vehicle layout) run with ``ip netns exec``: their DDS traffic (motion capture, states, start) crosses the
veths (UDPv4 only, shared memory off: no shortcut between "computers"; discovery over the subnet), and each link
listens on its namespace's own interface.

Passes if every controller completes its mission (exit 0), every follower flew the formation, and nothing crashed.
Skips, saying why, where network namespaces cannot be made (not Linux, not root, no ``ip``, or the kernel refuses).

A leased ROS domain and MAVLink port offset (conftest; the block holds the relay's link ports too).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import Allocator
from netns import hosts_or_skip, topology_names

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.launch_plan import plan_formation
from bpe_quadrotor_ros.flight.relay import MAX_RELAY_VEHICLE_ID, RELAY_PORT_SHIFT, UdpRelay, link_port
from bpe_quadrotor_ros.flight.runner import ProcessGroup, wait_for_ports
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

pytestmark = pytest.mark.flight

DURATION_S = 8.0
IDS = (1, 2, 3)


def _names(domain: int) -> tuple[str, str]:
    """(name prefix of the namespaces and links, subnet) of the topology of ``domain`` (test/netns.py)."""
    return topology_names("bpe", 199, domain)


@pytest.fixture
def namespaces(ros_domain: int) -> Iterator[dict[int, str]]:
    with hosts_or_skip(*_names(ros_domain), {str(k): 10 + k for k in IDS}) as addrs:
        yield {int(h): a for h, a in addrs.items()}


def test_each_controller_on_its_own_computer(namespaces: dict[int, str], tmp_path: Path, ros_domain: int,
                                             alloc: Allocator) -> None:
    offset = alloc.port_offset(RELAY_PORT_SHIFT + MAX_RELAY_VEHICLE_ID)  # the relay's link ports L too
    tag, _ = _names(ros_domain)
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    ctrl = {k: {"mavlink_endpoint": f"udpin:{namespaces[k]}:{link_port(k, offset)}"} for k in IDS}
    plan = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=offset, duration_s=DURATION_S,
                          layout="per-vehicle", controller_parameters=ctrl, dds="subnet")
    fleet = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=offset, duration_s=DURATION_S)
    env = plan.environment(child_environment())  # separate computers: UDP over the subnet (dds="subnet")
    relay = UdpRelay(IDS, offset, {}, link_hosts=namespaces)
    stop = threading.Event()

    def pump() -> None:
        now = time.monotonic()
        while not stop.is_set():
            now = relay.step(now, 0.02)

    pumper = threading.Thread(target=pump, daemon=True)
    codes: dict[str, int | None] = {}
    logs = tmp_path / "logs"
    try:
        with ProcessGroup(logs) as group:
            (mock,) = fleet.mocks
            child = group.start(mock.name, mock.command(sys.executable), env)
            wait_for_ports(group, [(child, sitl_ports(k, offset)[0]) for k in IDS], 20.0)
            pumper.start()
            controllers = []
            for spec in plan.controllers:
                ns = f"{tag}_{spec.vehicle_id}"
                controllers.append(group.start(spec.name, ["ip", "netns", "exec", ns,
                                                           *spec.command(sys.executable)], env))
            deadline = time.monotonic() + DURATION_S + 80.0
            while time.monotonic() < deadline and any(c.returncode is None for c in controllers):
                assert child.returncode is None, f"mock_fleet exited; logs in {logs}"
                time.sleep(0.2)
            codes = group.stop()
    finally:
        stop.set()
        if pumper.is_alive():
            pumper.join(2.0)
        relay.close()
    texts = {p.stem: p.read_text(errors="replace") for p in logs.glob("*.log")}
    for name, text in texts.items():
        assert "Traceback" not in text, f"{name}: logs in {logs}"
    for spec in plan.controllers:
        assert codes.get(spec.name) == 0, (spec.name, codes, f"logs in {logs}")
    for k in (2, 3):
        text = texts[f"follower_{k}"]
        assert "OFFBOARD -> FORMATION" in text and "mission completed: DONE" in text, f"follower {k}: logs in {logs}"
    # MAVLink really crossed the veths: the relay carried each vehicle's traffic both ways.
    for v in relay.vehicles:
        assert v["models"]["up"].stats.delivered > 100 and v["models"]["down"].stats.delivered > 100, v["id"]
