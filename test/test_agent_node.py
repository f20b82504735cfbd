"""In-process node tests: a follower/leader spun with a fake vehicle link and fake motion capture; plus the
command-line start-up errors and SIGTERM handling in a subprocess (each test on a leased ROS domain and MAVLink port
offset, conftest)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from bpe_quadrotor_interfaces.msg import ControlTerms, FormationLand, FormationStart, VehicleState
from fakes import FakeLink, sigterm_once_up, state_msg
from geometry_msgs.msg import PoseStamped, TwistStamped
from harness import Reaper
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.law import follower_command, relative_desired
from bpe_quadrotor_ros.nodes.agent_node import TERMS_FIELDS, AgentNode, make_agent
from bpe_quadrotor_ros.ros.formation_msgs import land_message, start_message, start_time, state_dict, terms_dict
from bpe_quadrotor_ros.ros.io import LATCHED_QOS, SENSOR_QOS, STATUS_QOS, fill_pose, fill_twist
from bpe_quadrotor_ros.supervision.mission import PHASE_CODES, Phase

REPO = Path(__file__).resolve().parents[1]
CONFIG = resolve_config("paper_flight")
CFG = load_config(CONFIG)
HOSTILE_PHASE = "X" * 100  # a typed state cannot be malformed, but its strings can be of any length


class World:
    """Fake motion capture: static vehicles at given NED positions, level and facing north, at 100 Hz; and the
    other vehicles' state topics at 10 Hz (``states[k]``: the state's fields, healthy in FORMATION by default;
    ``silent_states``: not published)."""

    def __init__(self, node: Node, positions: dict[int, np.ndarray], own: int) -> None:
        self.node = node
        self.positions = positions
        self.silent: set[int] = set()
        self.silent_states: set[int] = set()
        self.pubs = {
            k: (node.create_publisher(PoseStamped, f"/vehicle{k}/mocap/pose", SENSOR_QOS),
                node.create_publisher(TwistStamped, f"/vehicle{k}/mocap/twist", SENSOR_QOS))
            for k in positions
        }
        self.states: dict[int, Any] = {
            k: {"id": k, "phase": "FORMATION", "ready": True, "healthy": True, "faults": [], "failures": []}
            for k in positions if k != own
        }
        self.state_pubs = {k: node.create_publisher(VehicleState, f"/vehicle{k}/state", STATUS_QOS)
                           for k in self.states}
        node.create_timer(0.01, self.publish)
        node.create_timer(0.1, self.publish_states)

    def publish_states(self) -> None:
        for k, pub in self.state_pubs.items():
            if k not in self.silent_states:
                pub.publish(state_msg(self.states[k]))

    def publish(self) -> None:
        for k, (pose_pub, twist_pub) in self.pubs.items():
            if k in self.silent:
                continue
            pose, twist = PoseStamped(), TwistStamped()
            pose.header.frame_id = twist.header.frame_id = "world"
            pose.header.stamp = twist.header.stamp = self.node.get_clock().now().to_msg()  # as a bridge stamps them
            fill_pose(pose, self.positions[k], np.eye(3))
            fill_twist(twist, np.zeros(3), np.zeros(3))
            pose_pub.publish(pose)
            twist_pub.publish(twist)


@pytest.fixture
def ctx(monkeypatch: pytest.MonkeyPatch, ros_domain: int) -> Iterator[Context]:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    yield context
    rclpy.try_shutdown(context=context)


def p_star0() -> np.ndarray:
    return CFG.trajectory.sample(0.0)[0]


def make_node(ctx: Context, role: str, vid: int, fake: FakeLink, **params: Any) -> AgentNode:
    overrides = [Parameter("id", value=vid), Parameter("ready_hold_s", value=0.0), *(
        Parameter(k, value=v) for k, v in params.items())]
    return make_agent(role, link_factory=lambda p, a, log: fake, node_name=f"{role}_{vid}_test", context=ctx,
                     parameter_overrides=overrides)


def spin_until(executor: SingleThreadedExecutor, cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
        if cond():
            return True
    return False


class Harness:
    def __init__(self, ctx: Context, role: str = "follower", vid: int = 2, **params: Any) -> None:
        self.fake = FakeLink()
        self.node = make_node(ctx, role, vid, fake=self.fake, **params)
        self.aux = Node("test_world", context=ctx)
        p0 = p_star0()
        self.positions = {k: p0[k - 1].copy() for k in (1, 2, 3)}
        self.positions[2] = self.positions[2] + np.array([0.2, -0.1, 0.05])  # off the formation: a non-trivial law
        self.world = World(self.aux, self.positions, vid)
        self.terms: list[ControlTerms] = []
        self.states: list[dict[str, Any]] = []
        self.aux.create_subscription(ControlTerms, f"/vehicle{vid}/control/terms", self.terms.append, STATUS_QOS)
        self.aux.create_subscription(
            VehicleState, f"/vehicle{vid}/state", lambda m: self.states.append(state_dict(m)), STATUS_QOS
        )
        self.start_pub = self.aux.create_publisher(FormationStart, "/formation/start", LATCHED_QOS)
        self.land_pub = self.aux.create_publisher(FormationLand, "/formation/land", LATCHED_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.aux)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def phase(self) -> str:
        return self.node.mission.phase.value

    def until(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        return spin_until(self.ex, cond, timeout_s)

    def fly_to_formation(self) -> float:
        assert self.until(lambda: self.phase() == "READY", 5.0), self.phase()
        t0 = self.now() + 0.2
        self.start_pub.publish(start_message(t0))
        assert self.until(lambda: self.phase() == "FORMATION", 3.0), self.phase()
        return t0

    def close(self) -> None:
        self.ex.shutdown()
        self.node.shutdown_vehicle()
        self.node.destroy_node()
        self.aux.destroy_node()


@pytest.fixture
def follower(ctx: Context) -> Iterator[Harness]:
    h = Harness(ctx)
    yield h
    h.close()


@pytest.mark.slow
@pytest.mark.ros
def test_follower_flies_the_mission_and_streams_the_law_at_33_hz(follower: Harness) -> None:
    h = follower
    t0 = h.fly_to_formation()
    assert h.fake.names() == ["arm", "takeoff", "set_mode(OFFBOARD)"]
    assert h.fake.takeoff_alt == pytest.approx(488.0 - p_star0()[1][2])  # home AMSL + start altitude of agent 2
    n0 = len(h.fake.setpoints)
    t_start = time.monotonic()
    h.until(lambda: time.monotonic() - t_start >= 1.5, 2.0)
    sent = list(h.fake.setpoints[n0:])
    rate = (len(sent) - 1) / (sent[-1][0] - sent[0][0])
    assert 29.0 <= rate <= 36.0, rate
    assert h.phase() == "FORMATION"

    # every setpoint sent in formation is the law's output for the data the node had (static mocap here)
    checked = 0
    for msg in h.terms[-20:]:
        d = terms_dict(msg)
        if d["phase"] != PHASE_CODES[Phase.FORMATION]:
            continue
        tau = d["t_formation"]
        assert tau == pytest.approx(d["t"] - t0, abs=1e-6)
        p, v, a, j = CFG.trajectory.sample(tau)
        pij_s, vij_s = relative_desired(2, (1,), (1, 2, 3), p, v)
        p_ij = h.positions[1] - h.positions[2]
        out = follower_command(
            (p_ij / np.linalg.norm(p_ij))[None], np.zeros((1, 3)), np.array([np.linalg.norm(p_ij)]), np.eye(3),
            pij_s, vij_s, a[1], j[1], CFG.agent(2).gains, CFG.agent(2).vehicle.mass, CFG.collision, CFG.limits,
        )
        omega = np.array([d["omega_x"], d["omega_y"], d["omega_z"]])
        np.testing.assert_allclose(omega, out.omega, atol=1e-9)
        assert d["thrust"] == pytest.approx(out.thrust, rel=1e-9)
        np.testing.assert_allclose([d["u_b_x"], d["u_b_y"], d["u_b_z"]], out.u_b, atol=1e-9)
        assert any(np.allclose(o, omega, atol=1e-12) and th == pytest.approx(out.thrust) for _, o, th in sent)
        np.testing.assert_allclose([d["g_1_x"], d["g_1_y"], d["g_1_z"]], p_ij / np.linalg.norm(p_ij), atol=1e-9)  # g_21
        assert d["newest_pose_age_s"] < 0.1
        checked += 1
    assert checked >= 10
    labels = list(terms_dict(h.terms[-1]))
    assert labels[: len(TERMS_FIELDS)] == list(TERMS_FIELDS) and labels[-3:] == ["g_1_x", "g_1_y", "g_1_z"]
    assert list(h.terms[-1].neighbours) == [1]
    assert h.states[-1]["phase"] == "FORMATION" and h.states[-1]["healthy"] is True


@pytest.mark.slow
@pytest.mark.ros
def test_stale_neighbour_sends_hold_within_half_a_second(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.until(lambda: False, 0.3)
    t_stop = time.monotonic()
    h.world.silent.add(1)  # the leader's mocap stops
    assert h.until(lambda: "set_mode(HOLD)" in h.fake.names(), 1.0)
    t_hold = next(t for t, c in h.fake.commands if c == "set_mode(HOLD)")
    assert t_hold - t_stop < 0.5
    assert h.phase() == "SAFE_HOLD"
    assert h.until(lambda: any("neighbour 1 stale" in f for f in h.states[-1]["faults"]), 0.5)
    # it persists: LAND after hold_before_land_s (2 s in paper_flight), and the mission ends on the safe path
    assert h.until(lambda: h.node.finished, 3.5)
    assert h.fake.names()[-1] == "land" and h.node.exit_code == 1


@pytest.mark.slow
@pytest.mark.ros
def test_nan_neighbour_pose_sends_hold_and_names_the_problem(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.world.positions[1] = np.full(3, math.nan)  # motion capture loses the leader: its pose turns NaN for good
    assert h.until(lambda: "set_mode(HOLD)" in h.fake.names(), 1.0)  # refused samples: stale after 0.3 s
    assert h.phase() == "SAFE_HOLD"
    assert h.until(lambda: any("neighbour 1 stale" in f for f in h.states[-1]["faults"]), 0.5), h.states[-1]
    assert h.states[-1]["rejected_samples"] == {"/vehicle1/mocap/pose": "non-finite position"}, h.states[-1]
    assert all(np.isfinite(sp[1]).all() and math.isfinite(sp[2]) for sp in h.fake.setpoints)  # never sent NaN


@pytest.mark.slow
@pytest.mark.ros
def test_one_motion_capture_glitch_is_no_fault(follower: Harness) -> None:
    """A few NaN samples (50 ms of lost tracking) are refused; the last good sample stands in for them."""
    h = follower
    h.fly_to_formation()
    good = h.world.positions[1].copy()
    h.world.positions[1] = np.full(3, math.nan)
    h.until(lambda: False, 0.05)
    h.world.positions[1] = good
    h.until(lambda: False, 1.0)
    assert h.phase() == "FORMATION" and "set_mode(HOLD)" not in h.fake.names()
    assert h.node.measurements.pose[1].rejected >= 1


@pytest.mark.slow
@pytest.mark.ros
def test_land_all_topic_lands(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.land_pub.publish(land_message("test: land-all"))
    assert h.until(lambda: h.node.finished, 2.0)
    assert h.fake.names()[-1] == "land" and h.node.exit_code == 0


@pytest.mark.slow
@pytest.mark.ros
def test_shutdown_in_offboard_commands_hold_before_closing(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    n = len(h.fake.setpoints)
    h.node.shutdown_vehicle(timeout_s=1.0)
    assert h.fake.names()[-1] == "set_mode(HOLD)" and h.fake.closed
    assert len(h.fake.setpoints) >= n  # no error; stream kept up to the acknowledgement


@pytest.mark.ros
def test_gain_update_in_flight_is_validated(follower: Harness) -> None:
    node = follower.node
    bad = node.set_parameters([Parameter("kp", value=-1.0)])[0]
    assert not bad.successful and "kp" in bad.reason and "> 0" in bad.reason
    assert node.gains.kp == CFG.agent(2).gains.kp
    good = node.set_parameters([Parameter("kp", value=3.0), Parameter("ko", value=0.0)])
    assert all(r.successful for r in good)
    assert node.gains.kp == 3.0 and node.gains.ko == 0.0
    assert node.get_parameter("kp").value == 3.0
    ro = node.set_parameters([Parameter("staleness_s", value=1.0)])[0]
    assert not ro.successful  # read-only in flight


@pytest.mark.slow
@pytest.mark.ros
def test_leader_announces_start_once_every_vehicle_is_ready(ctx: Context) -> None:
    h = Harness(ctx, role="leader", vid=1)
    try:
        starts: list[float] = []
        h.aux.create_subscription(FormationStart, "/formation/start", lambda m: starts.append(start_time(m)),
                                  LATCHED_QOS)
        pubs = {k: h.aux.create_publisher(VehicleState, f"/vehicle{k}/state", STATUS_QOS) for k in (2, 3)}
        ready = {2: True, 3: False}

        def publish_states() -> None:
            for k, pub in pubs.items():
                pub.publish(state_msg({"id": k, "phase": "READY", "ready": ready[k]}))

        h.world.silent_states = {2, 3}  # this test publishes them itself
        h.aux.create_timer(0.05, publish_states)
        assert h.until(lambda: h.phase() == "READY", 5.0)
        h.until(lambda: False, 0.5)
        assert starts == []  # vehicle 3 is not ready
        ready[3] = True
        assert h.until(lambda: bool(starts), 2.0)
        assert starts[0] == pytest.approx(h.now() + 1.0, abs=0.3)  # t0 = now + start_delay_s
        assert h.until(lambda: h.phase() == "FORMATION", 3.0)
    finally:
        h.close()


# ---------------------------------------------------------------------------------------------- failure propagation


@pytest.mark.slow
@pytest.mark.ros
def test_follower_leaves_when_the_leader_reports_safe_hold(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.world.states[1] = {**h.world.states[1], "phase": "SAFE_HOLD", "healthy": False, "failures": ["x"]}
    assert h.until(lambda: "set_mode(HOLD)" in h.fake.names(), 1.0)
    assert h.phase() == "SAFE_HOLD"
    assert h.until(lambda: any("vehicle 1 SAFE_HOLD" in f for f in h.states[-1]["faults"]), 0.5), h.states[-1]
    assert h.until(lambda: h.node.finished, 3.5)  # the leader does not come back: LAND after hold_before_land_s
    assert h.fake.names()[-1] == "land" and h.node.exit_code == 1


@pytest.mark.slow
@pytest.mark.ros
def test_follower_leaves_when_the_leader_state_stops(follower: Harness) -> None:
    """The leader's controller dies: its motion capture keeps coming (the mocap system is not the controller),
    only its state stops. Stale after 0.5 s (staleness_s 0.3 s in paper_flight, floored at 5 periods of the 10 Hz
    state topic: health.state_staleness_s) + one tick."""
    h = follower
    h.fly_to_formation()
    h.until(lambda: False, 0.3)
    t_stop = time.monotonic()
    h.world.silent_states.add(1)
    assert h.until(lambda: "set_mode(HOLD)" in h.fake.names(), 1.5)
    t_hold = next(t for t, c in h.fake.commands if c == "set_mode(HOLD)")
    assert 0.4 < t_hold - t_stop < 0.5 + 0.1 + 0.15, t_hold - t_stop  # bound - one state period .. + ticks
    assert h.until(lambda: any("vehicle 1 state stale" in f for f in h.states[-1]["faults"]), 0.5)


@pytest.mark.slow
@pytest.mark.ros
def test_follower_lands_with_a_leader_that_lands_as_planned(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.world.states[1] = {**h.world.states[1], "phase": "LANDING"}  # no failure: its formation time is over
    assert h.until(lambda: "land" in h.fake.names(), 1.0)
    assert "set_mode(HOLD)" not in h.fake.names()
    h.fake.armed, h.fake.landed_state = False, 1
    assert h.until(lambda: h.node.finished, 2.0)
    assert h.node.exit_code == 0 and h.node.mission.failures == ()


@pytest.mark.slow
@pytest.mark.ros
def test_a_malformed_neighbour_state_is_ignored_then_goes_stale(follower: Harness) -> None:
    h = follower
    h.fly_to_formation()
    h.world.states[1] = {**h.world.states[1], "phase": HOSTILE_PHASE}
    h.until(lambda: False, 0.2)
    assert h.phase() == "FORMATION"  # one bad message is no fault (the previous good state is still fresh) ...
    assert h.until(lambda: h.phase() == "SAFE_HOLD", 1.0)  # ... but only junk means the state is stale
    assert h.until(lambda: any("vehicle 1 state stale" in f for f in h.states[-1]["faults"]), 0.5), h.states[-1]


@pytest.mark.slow
@pytest.mark.ros
def test_junk_between_good_states_hides_nothing(follower: Harness) -> None:
    """Junk on a neighbour's state topic, faster than the control rate, between its good states: each tick keeps
    the newest valid state, so the follower flies on."""
    h = follower
    h.fly_to_formation()
    junk = h.aux.create_publisher(VehicleState, "/vehicle1/state", STATUS_QOS)
    h.aux.create_timer(0.005, lambda: junk.publish(state_msg({"id": 1, "phase": HOSTILE_PHASE})))
    h.until(lambda: False, 1.5)
    assert h.phase() == "FORMATION", h.states[-1]


@pytest.mark.slow
@pytest.mark.ros
def test_a_follower_takes_only_the_first_plausible_start(follower: Harness) -> None:
    h = follower
    assert h.until(lambda: h.phase() == "READY", 5.0), h.phase()
    h.start_pub.publish(start_message(h.now() + 3600.0))  # an hour ahead: ignored (would hover without a timeout)
    h.until(lambda: False, 0.3)
    assert h.node._t0 is None
    t0 = h.now() + 0.2
    h.start_pub.publish(start_message(t0))
    assert h.until(lambda: h.phase() == "FORMATION", 3.0), h.phase()
    h.start_pub.publish(start_message(h.now() - 100.0))  # a second start cannot end the formation
    h.until(lambda: False, 0.5)
    assert h.phase() == "FORMATION" and h.node._t0 == pytest.approx(t0, abs=1e-6)


@pytest.mark.ros
def test_leader_lands_everyone_when_a_follower_fails_before_the_start(ctx: Context) -> None:
    h = Harness(ctx, role="leader", vid=1)
    try:
        land = _land_listener(h)
        h.world.states[3] = {**h.world.states[3], "phase": "FAILED", "ready": False, "failures": ["arming refused"]}
        assert h.until(lambda: bool(land), 5.0), h.phase()
        assert land[0] == "the formation cannot start: vehicle 3 FAILED", land
    finally:
        h.close()


def _land_listener(h: Harness) -> list[str]:
    got: list[str] = []
    h.aux.create_subscription(FormationLand, "/formation/land", lambda m: got.append(m.reason), LATCHED_QOS)
    return got


def _leader_to_formation(h: Harness) -> None:
    assert h.until(lambda: h.phase() == "READY", 5.0), h.phase()
    assert h.until(lambda: h.phase() == "FORMATION", 4.0), h.phase()  # it announces t0 itself (start_delay_s)


@pytest.mark.slow
@pytest.mark.ros
def test_leader_that_falls_back_to_safe_hold_announces_land_all(ctx: Context) -> None:
    h = Harness(ctx, role="leader", vid=1)
    try:
        land = _land_listener(h)
        _leader_to_formation(h)
        h.world.silent.add(1)  # its own motion capture stops
        assert h.until(lambda: bool(land), 1.5), h.phase()
        assert land[0].startswith("leader failed") and "own motion capture stale" in land[0], land
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.ros
def test_leader_flies_on_when_a_follower_fails_under_dependents(ctx: Context) -> None:
    h = Harness(ctx, role="leader", vid=1)
    try:
        land = _land_listener(h)
        _leader_to_formation(h)
        h.world.states[2] = {**h.world.states[2], "phase": "SAFE_HOLD", "failures": ["x"]}
        h.until(lambda: False, 0.8)
        assert h.phase() == "FORMATION" and land == []
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.ros
def test_leader_lands_everyone_when_a_follower_fails_under_all(ctx: Context, tmp_path: Path) -> None:
    cfg = tmp_path / "all.yaml"
    cfg.write_text(CONFIG.read_text().replace("safety:\n", "safety:\n  on_failure: all\n", 1))
    h = Harness(ctx, role="leader", vid=1, config_file=str(cfg))
    try:
        land = _land_listener(h)
        _leader_to_formation(h)
        h.world.states[3] = {**h.world.states[3], "phase": "FAILED", "failures": ["x"]}
        assert h.until(lambda: bool(land), 1.0), h.phase()
        assert "vehicle 3 FAILED" in land[0], land
        assert h.until(lambda: "land" in h.fake.names(), 1.0)  # the leader obeys its own land-all
    finally:
        h.close()


# ---------------------------------------------------------------------------------------------- subprocesses


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _run(args: list[str], domain: int, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "bpe_quadrotor_ros.nodes.follower", "--ros-args", *args],
                          capture_output=True, text=True, timeout=timeout, env=_env(domain), cwd=REPO)


@pytest.mark.process
def test_unknown_id_exits_non_zero_with_one_line_naming_id_and_file(ros_domain: int) -> None:
    r = _run(["-p", "id:=9"], ros_domain)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "9" in lines[0] and "paper_flight.yaml" in lines[0] and "Traceback" not in r.stderr


@pytest.mark.process
def test_malformed_config_exits_non_zero_with_one_line(tmp_path: Path, ros_domain: int) -> None:
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: broken\nagents: [1, 2\n")
    r = _run(["-p", "id:=2", "-p", f"config_file:={bad}"], ros_domain)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "broken.yaml" in lines[0] and "id 2" in lines[0], r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.process
def test_sigterm_stops_a_waiting_follower_cleanly(ros_domain: int, port_offset: int, reaper: Reaper) -> None:
    proc = reaper.add(subprocess.Popen(
        [sys.executable, "-m", "bpe_quadrotor_ros.nodes.follower", "--ros-args", "-p", "id:=2",
         "-p", f"mavlink_port_offset:={port_offset}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(ros_domain), cwd=REPO,
    ))
    code, head, err = sigterm_once_up(proc, "follower 2:", pause_s=0.3)
    assert code == 0, head + err
    assert "stopped by signal SIGTERM" in err and "Traceback" not in err
