"""Several computers: each vehicle's controller in its own Linux network namespace, as separate computers would be.

Topology (made by the test, removed after it), named after the test's leased ROS domain d, so that two runs never
share it: a bridge ``bpe<d>br`` (10.199.d.1/24) in the root namespace, and per vehicle k a namespace ``bpe<d>_k``
joined to it by a veth pair (10.199.d.(10+k)/24 inside, default route via the bridge). The root namespace is the
arena: ``mock_fleet`` (every vehicle and the motion capture, MAVLink on 127.0.0.1 as PX4 SITL) and the fault relay
(flight/relay.py, no faults) that bridges each vehicle's MAVLink between 127.0.0.1 and its namespace's address, as
the radio link of a real vehicle would. The controllers (leader_1, follower_2, follower_3, the per-vehicle layout)
run with ``ip netns exec``: their DDS traffic (motion capture, states, start) crosses the veths (UDPv4 only, shared
memory off: no shortcut between "computers"; discovery over the subnet), and each link listens on its namespace's
own interface.

Passes if every controller completes its mission (exit 0), every follower flew the formation, and nothing crashed.
Skips, saying why, where network namespaces cannot be made (not Linux, not root, no ``ip``, or the kernel refuses).

A leased ROS domain and MAVLink port offset (conftest; the block holds the relay's link ports too).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import Allocator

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


def _names(domain: int) -> tuple[str, str, str]:
    """(name prefix of the namespaces and links, bridge, subnet) of the topology of ``domain``."""
    return f"bpe{domain}", f"bpe{domain}br", f"10.199.{domain}"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _why_no_netns(tag: str) -> str:
    """'' if network namespaces can be made here, else why not."""
    if not sys.platform.startswith("linux"):
        return f"network namespaces are Linux-only (platform {sys.platform})"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN); run as root to fly the several-computers test"
    if shutil.which("ip") is None:
        return "the 'ip' tool (iproute2) is not installed"
    probe = _ip("netns", "add", f"{tag}_probe", check=False)
    if probe.returncode != 0:
        return f"the kernel refused a network namespace: {probe.stderr.strip()}"
    _ip("netns", "del", f"{tag}_probe", check=False)
    return ""


def _teardown(domain: int) -> None:
    tag, bridge, _ = _names(domain)
    for k in IDS:
        _ip("netns", "del", f"{tag}_{k}", check=False)
        _ip("link", "del", f"{tag}h{k}", check=False)
    _ip("link", "del", bridge, check=False)


@pytest.fixture
def namespaces(ros_domain: int) -> Iterator[dict[int, str]]:
    tag, bridge, subnet = _names(ros_domain)
    why = _why_no_netns(tag)
    if why:
        pytest.skip(why)
    _teardown(ros_domain)  # a previous run killed half-way
    try:
        _ip("link", "add", bridge, "type", "bridge", "mcast_snooping", "0")
        _ip("addr", "add", f"{subnet}.1/24", "dev", bridge)
        _ip("link", "set", bridge, "up")
        addrs = {}
        for k in IDS:
            ns, host, peer = f"{tag}_{k}", f"{tag}h{k}", f"{tag}n{k}"
            _ip("netns", "add", ns)
            _ip("link", "add", host, "type", "veth", "peer", "name", peer)
            _ip("link", "set", peer, "netns", ns)
            _ip("link", "set", host, "master", bridge)
            _ip("link", "set", host, "up")
            addrs[k] = f"{subnet}.{10 + k}"
            _ip("-n", ns, "addr", "add", f"{addrs[k]}/24", "dev", peer)
            _ip("-n", ns, "link", "set", peer, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "default", "via", f"{subnet}.1")
        yield addrs
    finally:
        _teardown(ros_domain)


def test_each_controller_on_its_own_computer(namespaces: dict[int, str], tmp_path: Path, ros_domain: int,
                                             alloc: Allocator) -> None:
    offset = alloc.port_offset(RELAY_PORT_SHIFT + MAX_RELAY_VEHICLE_ID)  # the relay's link ports L too
    tag, _, _ = _names(ros_domain)
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    ctrl = {k: {"mavlink_endpoint": f"udpin:{namespaces[k]}:{link_port(k, offset)}"} for k in IDS}
    plan = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=offset, duration_s=DURATION_S,
                          layout="per-vehicle", controller_parameters=ctrl)
    fleet = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=offset, duration_s=DURATION_S)
    env = plan.environment(child_environment())
    # Separate computers: discovery over the subnet, no shared-memory transport between the "computers".
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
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
