"""Spoofed formation messages against a signed flight (``fly --signing``: the MAVLink key and the formation key
derived from it), each a short lockstep flight of ``paper_flight`` through the CLI (real processes, DDS, UDP), an
attacker on the same domain who has no key:

- a fake ``/formation/start`` (latched, t0 = 25 s, claiming to be the leader), published before the leader's: the
  followers refuse it and take the leader's, the formation flies, exit 0;
- a fake ``/vehicle2/state`` FAILED, published at 20 Hz once the formation flies: the other vehicles refuse it,
  follower 3 flies on, exit 0;
- a fake ``/formation/land`` once the formation flies: refused by every vehicle and by the report, exit 0 (without
  a key every vehicle obeys it and the verdict says FAILED: test_flight_verdict.py).
- a fake ``/lockstep/ack`` releasing every vehicle, at 20 Hz once the formation flies: refused by the clock owner
  (``mock_fleet``), exit 0.

Each prints its outcome. ROS domains and MAVLink port offsets leased from the harness.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from harness import Allocator, finish_flight

pytestmark = [pytest.mark.flight, pytest.mark.slow]

FLIGHT_TIMEOUT_S = 400.0  # [s, wall] a loaded machine is slow, never wrong
DURATION_S = 30.0  # [s, simulated] long enough on a fast machine for an attack sent at FORMATION to land in it


def _forged(msg: Any, sender: int) -> Any:
    """``msg`` as an attacker without the key sends it: a plausible sender and counter, a random tag."""
    msg.auth.sender_id = sender
    msg.auth.counter = time.time_ns()
    msg.auth.tag = os.urandom(32)
    return msg


def _fly_attacked(tmp_path: Path, alloc: Allocator, trigger: str,
                  attack: Callable[[Any], Callable[[], None]]) -> tuple[int, str, str]:
    """Fly ``paper_flight`` signed; when a console line contains ``trigger``, ``attack(node)`` sets the attack up
    and returns what to call repeatedly (every 50 ms, on a thread) until fly ends. (exit code, console, logs)."""
    import rclpy
    from rclpy.context import Context

    from bpe_quadrotor_ros.flight.fly_cli import child_environment

    domain, offset, out = alloc.domain(), alloc.port_offset(), tmp_path / "out"
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight", "--duration", str(DURATION_S),
           "--out", str(out), "--clock", "lockstep", "--domain-id", str(domain), "--port-offset", str(offset),
           "--no-plots", "--signing"]
    fly = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("attacker", context=ctx)
    stop = threading.Event()
    thread: threading.Thread | None = None
    seen: list[str] = []
    try:
        assert fly.stdout is not None
        for line in fly.stdout:
            seen.append(line)
            if trigger in line:
                step = attack(node)

                def repeat(step: Callable[[], None] = step) -> None:
                    while not stop.wait(0.05):
                        step()

                step()
                thread = threading.Thread(target=repeat, daemon=True)
                thread.start()
                break
        text, _ = finish_flight(fly, FLIGHT_TIMEOUT_S)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=2.0)
        if fly.poll() is None:
            finish_flight(fly, FLIGHT_TIMEOUT_S)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    logs = "\n".join(p.read_text(errors="replace") for p in sorted((out / "logs").glob("*.log")))
    return int(fly.returncode), "".join(seen) + text, logs


def _last_line(text: str) -> str:
    return [line for line in text.splitlines() if line.strip()][-1]


def test_a_fake_start_before_the_leaders_is_refused(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_interfaces.msg import FormationStart

    from bpe_quadrotor_ros.ros.formation_msgs import start_message
    from bpe_quadrotor_ros.ros.io import LATCHED_QOS

    def attack(node: Any) -> Callable[[], None]:
        pub = node.create_publisher(FormationStart, "/formation/start", LATCHED_QOS)
        pub.publish(_forged(start_message(25.0), sender=1))  # latched: every follower gets it when it subscribes
        return lambda: None

    code, text, logs = _fly_attacked(tmp_path, alloc, "[fly] started", attack)
    line = _last_line(text)
    refused = [x for x in logs.splitlines() if "/formation/start: message refused (bad tag, sender 1" in x]
    print(f"fake start: {len(refused)} refusal line(s) logged; {line}")
    assert refused, logs[-3000:]
    assert code == 0 and line.startswith("[fly] OK: all 3 vehicles flew the formation"), text[-3000:]


def test_a_fake_failed_state_of_vehicle_2_is_refused(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_interfaces.msg import VehicleState

    from bpe_quadrotor_ros.ros.formation_msgs import state_message
    from bpe_quadrotor_ros.ros.io import STATUS_QOS

    def attack(node: Any) -> Callable[[], None]:
        pub = node.create_publisher(VehicleState, "/vehicle2/state", STATUS_QOS)

        def send() -> None:
            pub.publish(_forged(state_message(
                vid=2, role="follower", t=0.0, phase="FAILED", ready=False, faults=["spoofed"], failures=["spoofed"],
                link_alive=True, armed=False, mode="LAND", t0=None, finished=True, success=False, ticks=1,
                late_ticks=0, rejected={}), sender=2))

        return send

    code, text, logs = _fly_attacked(tmp_path, alloc, "v1 FORMATION", attack)
    line = _last_line(text)
    refused = [x for x in logs.splitlines() if "/vehicle2/state: message refused (bad tag, sender 2" in x]
    print(f"fake vehicle 2 FAILED: {len(refused)} refusal line(s) logged; {line}")
    assert refused, logs[-3000:]
    assert "vehicle 2 FAILED" not in logs, logs[-3000:]
    assert code == 0 and line.startswith("[fly] OK: all 3 vehicles flew the formation"), text[-3000:]


def test_a_fake_land_all_is_refused_with_the_key(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_interfaces.msg import FormationLand

    from bpe_quadrotor_ros.ros.formation_msgs import land_message
    from bpe_quadrotor_ros.ros.io import LATCHED_QOS

    def attack(node: Any) -> Callable[[], None]:
        pub = node.create_publisher(FormationLand, "/formation/land", LATCHED_QOS)
        pub.publish(_forged(land_message("stranger"), sender=1))
        return lambda: None

    code, text, logs = _fly_attacked(tmp_path, alloc, "v1 FORMATION", attack)
    line = _last_line(text)
    refused = [x for x in logs.splitlines() if "/formation/land: message refused (bad tag, sender 1" in x]
    print(f"fake land-all: {len(refused)} refusal line(s) logged; {line}")
    assert refused, logs[-3000:]
    assert "[fly] refused formation messages: /formation/land: bad tag x1" in text, text[-3000:]
    assert code == 0 and line.startswith("[fly] OK: all 3 vehicles flew the formation"), text[-3000:]


def test_a_fake_lockstep_release_is_refused(tmp_path: Path, alloc: Allocator) -> None:
    """A forged answer releasing every vehicle (the fleet would stop waiting for the controllers and run the
    simulation ahead of them): refused by the clock owner, the flight exits 0."""
    from bpe_quadrotor_interfaces.msg import LockstepAnswer

    from bpe_quadrotor_ros.ros.io import LOCKSTEP_QOS
    from bpe_quadrotor_ros.ros.lockstep import ACK_TOPIC

    def attack(node: Any) -> Callable[[], None]:
        pub = node.create_publisher(LockstepAnswer, ACK_TOPIC, LOCKSTEP_QOS)

        def send() -> None:
            msg = LockstepAnswer()
            msg.finished = [1, 2, 3]
            pub.publish(_forged(msg, sender=1))

        return send

    code, text, logs = _fly_attacked(tmp_path, alloc, "v1 FORMATION", attack)
    line = _last_line(text)
    refused = [x for x in logs.splitlines() if "/lockstep/ack: answer refused (bad tag, sender 1" in x]
    print(f"fake lockstep release: {len(refused)} refusal line(s) logged; {line}")
    assert refused, logs[-3000:]
    assert code == 0 and line.startswith("[fly] OK: all 3 vehicles flew the formation"), text[-3000:]
