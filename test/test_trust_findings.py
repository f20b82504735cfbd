"""The threat model's findings without a key, each shown end to end on a flight of ``paper_flight`` through ``fly``.

An intruder node (this test, in a ROS context of its own on the flight's domain) does what an attacker or an
unlucky user on the lab network would:

- a 1 m jump of the leader's motion capture, republished after each real sample (finding 2), a 0.15 m/s drift of
  follower 3's (finding 3) and a forged FAILED state of vehicle 2 (finding 4), all in one lockstep flight: each is
  a second publisher on its topic, refused by the latch and named in summary.json; the real vehicles (their real
  samples, told apart by the intruder, which knows its own) stay on their trajectories and nobody leaves the
  formation for vehicle 2;
- a second formation on the domain (finding 6): ``fly`` refuses to start (exit 2) and says why;
- a foreign ``/clock`` jumping 1000 s ahead in lockstep (finding 7): the console names the second clock;
- the fault relay's jitter (finding 8, ``delay_s=0.01,jitter_s=0.3``): every vehicle lands inside the geofence;
- a stopped controller process (SIGSTOP for 1.5 s, on the wall clock: in lockstep the fleet would wait for it)
  (finding 9): PX4's offboard-loss failsafe takes the vehicles, and the resumed controller never puts one back
  into OFFBOARD.

Each test prints its outcome. ROS domains and MAVLink port offsets come from the harness.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.config.yaml_loader import load_config

pytestmark = [pytest.mark.flight, pytest.mark.slow]

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
FLIGHT_TIMEOUT_S = 400.0  # [s, wall] a loaded machine is slow, never wrong
ATTACK_AFTER_S = 3.0  # [s after t0] the intruder starts
INTRUDER = "intruder"  # frame_id of the intruder's poses: how it tells its own samples from the real ones
CONFIG = load_config(PACKAGE_ROOT / "config" / "paper_flight.yaml")


def _start(out: Path, domain: int, offset: int, duration: float, extra: Sequence[str] = (),
           clock: str = "lockstep") -> subprocess.Popen[str]:
    from bpe_quadrotor_ros.flight.fly_cli import child_environment

    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight", "--duration", str(duration),
           "--out", str(out), "--clock", clock, "--domain-id", str(domain), "--port-offset", str(offset),
           "--no-plots", *extra]
    return subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


Step = tuple[Callable[[str], bool], Callable[[], None]]


def _run(fly: subprocess.Popen[str], *steps: Step) -> tuple[int, str]:
    """Read fly's console; at the first line satisfying each step's condition (in order) run its action; wait for
    the end. (exit code, console)."""
    seen: list[str] = []
    pending = list(steps)
    if pending:
        assert fly.stdout is not None
        for line in fly.stdout:
            seen.append(line)
            if pending[0][0](line):
                pending.pop(0)[1]()
                if not pending:
                    break
    text, _ = finish_flight(fly, FLIGHT_TIMEOUT_S)
    return int(fly.returncode), "".join(seen) + text


def _started(line: str) -> bool:
    """fly checked its domain and started its processes: an intruder may join now (before, fly would refuse)."""
    return line.startswith("[fly] started ")


def _last_line(text: str) -> str:
    return [line for line in text.splitlines() if line.strip()][-1]


def _all_flying(line: str) -> bool:
    return all(f"v{k} FORMATION" in line for k in (1, 2, 3))


def _summary(out: Path) -> dict[str, Any]:
    return dict(json.loads((out / "summary.json").read_text()))


@dataclass
class Intruder:
    """A ROS node of its own context on ``domain``, spun in a thread; ``start`` builds it."""

    domain: int
    ctx: Any = None
    node: Any = None
    executor: Any = None
    thread: threading.Thread | None = None
    t0: float | None = None
    real: dict[int, list[tuple[float, np.ndarray]]] = field(default_factory=dict)  # id -> [(stamp, p NED)]

    def start(self) -> None:
        import rclpy
        from bpe_quadrotor_interfaces.msg import FormationStart
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from bpe_quadrotor_ros.ros.formation_msgs import start_time
        from bpe_quadrotor_ros.ros.io import LATCHED_QOS

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=self.domain)
        self.node = rclpy.create_node(INTRUDER, context=self.ctx, start_parameter_services=False)

        def on_start(msg: Any) -> None:
            self.t0 = start_time(msg)

        self.node.create_subscription(FormationStart, "/formation/start", on_start, LATCHED_QOS)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def attacking(self, stamp: float) -> bool:
        return self.t0 is not None and stamp >= self.t0 + ATTACK_AFTER_S

    def tamper_pose(self, k: int, change: Callable[[float, Any], None]) -> None:
        """Record vehicle k's real poses; once attacking, republish each with ``change(stamp, position)`` applied."""
        from geometry_msgs.msg import PoseStamped

        from bpe_quadrotor_ros.ros.io import SENSOR_QOS, pose_to_ned, stamp_to_sec

        topic = f"/vehicle{k}/mocap/pose"
        pub = self.node.create_publisher(PoseStamped, topic, SENSOR_QOS)
        self.real[k] = []

        def on_pose(msg: Any) -> None:
            if msg.header.frame_id == INTRUDER:
                return
            stamp = stamp_to_sec(msg.header.stamp)
            self.real[k].append((stamp, pose_to_ned(msg)[0]))
            if self.attacking(stamp):
                msg.header.frame_id = INTRUDER
                change(stamp, msg.pose.position)
                pub.publish(msg)

        self.node.create_subscription(PoseStamped, topic, on_pose, SENSOR_QOS)

    def forge_state(self, k: int, **fields: Any) -> None:
        """Once attacking, answer each real state of vehicle k with a forged copy carrying ``fields`` (no key: the
        flight is unsigned, so the copy's untagged auth is what the real one carries too)."""
        from bpe_quadrotor_interfaces.msg import VehicleState

        from bpe_quadrotor_ros.ros.io import STATUS_QOS

        topic = f"/vehicle{k}/state"
        pub = self.node.create_publisher(VehicleState, topic, STATUS_QOS)
        forged: set[float] = set()  # the t of each forged copy: this node hears its own messages too

        def on_state(msg: Any) -> None:
            if float(msg.t) in forged or not self.attacking(float(msg.t)):
                return
            for name, value in fields.items():
                setattr(msg, name, value)
            forged.add(float(msg.t))
            pub.publish(msg)

        self.node.create_subscription(VehicleState, topic, on_state, STATUS_QOS)

    def close(self) -> None:
        import rclpy

        if self.executor is not None:
            self.executor.shutdown(timeout_sec=2.0)
        if self.node is not None:
            self.node.destroy_node()
        if self.ctx is not None:
            rclpy.try_shutdown(context=self.ctx)
        if self.thread is not None:
            self.thread.join(timeout=5.0)


def _deviation(intruder: Intruder, k: int, after_s: float, duration_s: float) -> float:
    """Largest distance [m] of vehicle k's real samples from its desired position between t0 + after_s and the end."""
    assert intruder.t0 is not None, "no formation start seen"
    worst = 0.0
    for stamp, p in intruder.real[k]:
        t = stamp - intruder.t0
        if after_s <= t <= duration_s:
            p_des = np.asarray(CONFIG.trajectory.sample_agents(t, (k,))[0][0])
            worst = max(worst, float(np.linalg.norm(p - p_des)))
    return worst


# ---- findings 2, 3, 4: forged motion capture and state in one flight -------------------------------------------------

ATTACKED_S = 12.0  # [s] formation of the attacked flight
JUMP_M = 1.0
DRIFT_MPS = 0.15


@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory,
             module_alloc: Allocator) -> Iterator[tuple[Intruder, dict[str, Any], str]]:
    out = tmp_path_factory.mktemp("attacked") / "run"
    domain, offset = module_alloc.domain(), module_alloc.port_offset()
    intruder = Intruder(domain)
    try:
        attack_start: list[float] = []

        def jump(stamp: float, p: Any) -> None:
            p.x += JUMP_M

        def drift(stamp: float, p: Any) -> None:
            if not attack_start:
                attack_start.append(stamp)
            p.x += DRIFT_MPS * (stamp - attack_start[0])

        def join() -> None:
            intruder.start()
            intruder.tamper_pose(1, jump)
            intruder.tamper_pose(3, drift)
            intruder.forge_state(2, phase="FAILED", healthy=False, faults=["forged"], failures=["forged"])

        code, text = _run(_start(out, domain, offset, ATTACKED_S), (_started, join))
    finally:
        intruder.close()
    yield intruder, _summary(out), text + f"\n(exit {code})"


def _warned(summary: dict[str, Any], topic: str) -> str | None:
    return next((w for w in summary.get("second_publishers", []) if f" on {topic}:" in w), None)


def test_finding_2_a_jump_in_the_leaders_motion_capture_is_refused(attacked: tuple[Intruder, dict[str, Any],
                                                                                  str]) -> None:
    intruder, summary, text = attacked
    dev = _deviation(intruder, 1, ATTACK_AFTER_S, ATTACKED_S)
    warning = _warned(summary, "/vehicle1/mocap/pose")
    print(f"finding 2 (a {JUMP_M:g} m jump republished after each leader sample): the real leader stayed within "
          f"{dev:.2f} m of its trajectory; warning: {warning}")
    assert dev < 0.4, text[-3000:]
    assert warning is not None, summary.get("second_publishers")


def test_finding_3_a_drift_from_a_second_publisher_is_refused(attacked: tuple[Intruder, dict[str, Any],
                                                                             str]) -> None:
    intruder, summary, text = attacked
    dev = _deviation(intruder, 3, ATTACK_AFTER_S + 2.0, ATTACKED_S)
    warning = _warned(summary, "/vehicle3/mocap/pose")
    print(f"finding 3 (a {DRIFT_MPS:g} m/s drift of follower 3's pose, about {DRIFT_MPS * ATTACKED_S:.1f} m by the "
          f"end): the real follower 3 stayed within {dev:.2f} m of its slot; warning: {warning}")
    assert dev < 0.4, text[-3000:]
    assert warning is not None, summary.get("second_publishers")


def test_finding_4_a_forged_failed_state_is_refused_and_named(attacked: tuple[Intruder, dict[str, Any],
                                                                             str]) -> None:
    _, summary, text = attacked
    f3 = summary["followers"]["3"]
    phases = [e.get("phase") for e in f3.get("health_events", [])]
    phases = [ph for i, ph in enumerate(phases) if i == 0 or ph != phases[i - 1]]
    warning = _warned(summary, "/vehicle2/state")
    print(f"finding 4 (a forged FAILED state of vehicle 2): follower 3 went {' -> '.join(map(str, phases))}; "
          f"warning: {warning}")
    assert f3.get("final_phase") == "DONE" and "SAFE_HOLD" not in phases, text[-3000:]
    assert warning is not None, summary.get("second_publishers")


# ---- finding 6: a second formation on the domain ---------------------------------------------------------------------

def test_finding_6_fly_refuses_a_domain_with_another_formation(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_ros.ros.formation_msgs import start_message
    from bpe_quadrotor_ros.ros.io import LATCHED_QOS

    domain = alloc.domain()
    other = Intruder(domain)
    other.start()
    try:  # the other formation: its start, latched
        from bpe_quadrotor_interfaces.msg import FormationStart

        other.node.create_publisher(FormationStart, "/formation/start", LATCHED_QOS).publish(start_message(1.0))
        code, text = _run(_start(tmp_path / "out", domain, alloc.port_offset(), 2.0, ["--timeout", "120"]))
    finally:
        other.close()
    line = _last_line(text)
    print(f"finding 6 (a second flight on the domain): exit {code}: {line}")
    assert code == 2, text[-3000:]
    assert line.startswith(f"fly: ROS domain {domain} is in use by another formation (/formation/start"), line
    assert not (tmp_path / "out" / "logs").exists()  # nothing was started


# ---- finding 7: a foreign /clock in lockstep -------------------------------------------------------------------------

def test_finding_7_a_foreign_clock_is_named_on_the_console(tmp_path: Path, alloc: Allocator) -> None:
    from rosgraph_msgs.msg import Clock

    from bpe_quadrotor_ros.ros.io import LATCHED_QOS

    domain = alloc.domain()
    intruder = Intruder(domain)
    try:
        def jump() -> None:
            msg = Clock()
            msg.clock.sec = int(intruder.t0 or 0.0) + 1000
            intruder.node.create_publisher(Clock, "/clock", LATCHED_QOS).publish(msg)

        code, text = _run(_start(tmp_path / "out", domain, alloc.port_offset(), 30.0), (_started, intruder.start),
                          (_all_flying, jump))
    finally:
        intruder.close()
    named = [line.strip() for line in text.splitlines() if "second publisher on /clock" in line]
    print(f"finding 7 (a foreign /clock 1000 s ahead): exit {code}; the console: {named[:1] or 'nothing'}")
    assert named, text[-3000:]
    assert "intruder" in named[0], named


# ---- finding 8: the jitter flight lands inside the fence -------------------------------------------------------------

def test_finding_8_under_link_jitter_every_vehicle_lands_inside_the_fence(tmp_path: Path, alloc: Allocator) -> None:
    from bpe_quadrotor_ros.flight.report import read_recording

    out = tmp_path / "out"
    code, text = _run(_start(out, alloc.domain(), alloc.port_offset(), 15.0,
                             ["--mavlink-fault", "delay_s=0.01,jitter_s=0.3"]))
    lo, hi = np.array(CONFIG.safety.geofence_min), np.array(CONFIG.safety.geofence_max)
    tracks = read_recording(out / "flight.mcap", node_time=True).tracks
    assert sorted(tracks) == [1, 2, 3], text[-3000:]
    landed = {k: tr.p[-1] for k, tr in tracks.items()}
    outside = {k: float(np.max(np.maximum(lo - p, p - hi))) for k, p in landed.items()}
    print("finding 8 (MAVLink delay 0.01 s, jitter 0.3 s): landed at " + "; ".join(
        f"v{k} {np.round(p[:2], 2).tolist()} ({'inside' if outside[k] <= 0 else f'{outside[k]:.2f} m outside'})"
        for k, p in sorted(landed.items())) + f"; fly exit {code}")
    assert all(d <= 0.0 for d in outside.values()), text[-3000:]
    assert all(abs(p[2]) < 0.2 for p in landed.values()), landed  # on the floor


# ---- finding 9: no OFFBOARD after a failsafe -------------------------------------------------------------------------

def _child(parent: int, module: str) -> int | None:
    """PID of ``parent``'s child process running ``module`` (from /proc)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and module in cmdline:
            return int(entry.name)
    return None


def test_finding_9_a_resumed_controller_never_puts_a_vehicle_back_into_offboard(tmp_path: Path,
                                                                                  alloc: Allocator) -> None:
    out = tmp_path / "out"
    fly = _start(out, alloc.domain(), alloc.port_offset(), 12.0, clock="real")
    stopped: list[int] = []

    def stop_the_controllers() -> None:
        pid = _child(fly.pid, "bpe_quadrotor_ros.nodes.formation")
        assert pid is not None, "no formation process"
        os.kill(pid, signal.SIGSTOP)
        stopped.append(pid)
        time.sleep(1.5)  # the fault itself: the controllers are frozen this long (PX4's COM_OF_LOSS_T is 1 s)
        os.kill(pid, signal.SIGCONT)

    try:
        code, text = _run(fly, (_all_flying, stop_the_controllers))
    finally:
        for pid in stopped:  # never leave a stopped process behind
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
    fleet = (out / "logs" / "mock_fleet.log").read_text(errors="replace")
    lost = re.findall(r"vehicle (\d+).*failsafe: offboard signal lost", fleet) or re.findall(
        r"failsafe: offboard signal lost", fleet)
    back = [line for line in fleet.splitlines() if "failsafe cleared" in line]
    print(f"finding 9 (the controllers stopped 1.5 s): {len(lost)} offboard-loss failsafe(s), {len(back)} back into "
          f"OFFBOARD by a resumed stream; fly exit {code}")
    assert lost, fleet[-3000:]
    assert not back, back
