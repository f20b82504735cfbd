"""Fuzz test of every ROS input of the controllers, on real processes: a fleet-layout flight (one mock_fleet, one
formation process hosting every vehicle's node) of ``config/paper_flight.yaml``, shortened, while this test
publishes hostile messages on the topics the nodes read.

On the ground: hostile datagrams at every vehicle link's UDP port from another port (junk, corrupted frames, frames
of other systems) and junk on the state topics; every vehicle must still arm, take off and fly the formation. In
the formation, every ROS input: ``/vehicle{j}/mocap/pose`` (NaN, inf, huge, zero and unnormalised quaternions,
extreme stamps), ``/vehicle{j}/mocap/twist`` (NaN, inf, huge), ``/vehicle{j}/state`` (typed VehicleState messages
with hostile fields: another vehicle's id, huge strings, thousands of faults, unknown phases, NaN times, extreme
counters and junk tags), motion capture of vehicles nobody flies, ``/formation/start`` times over the whole int64
range (only once the leader's own start is out: a t0 far ahead announced before it would keep READY vehicles
holding with no timeout, as mission.py applies start_timeout_s only while no t0 is known), and at the end a junk
``/formation/land`` reason (an unsigned flight obeys any land-all, by design). Seeded
(``BPE_FUZZ_SEED``), bounded (about 4 s of fuzz at ~400 messages/s). Pure tests of the state parser, the
motion-capture conversions and the report's reading of malformed samples come first.

Passes only if: every process stays alive through the fuzz; no exception, raised or caught by a node's edge guard
(``tick: ...Error``, ``input: ...Error`` lines); every vehicle's node keeps answering (its state
message keeps coming during and after the fuzz); no log holds a traceback or an "unexpected error";
the mock never received a non-finite setpoint; and every vehicle ends safe: landed and disarmed after the land
request, every controller exiting 0 or 1 (1: the safe path, which hostile motion capture may rightly cause).

The flight on a leased ROS domain and MAVLink port offset (conftest).
"""

from __future__ import annotations

import math
import re
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import wait_while_alive
from fuzzgen import FLOAT_EXTREMES, SEED, case_rng, corrupt, frame, pick, random_bytes
from test_fuzz_mavlink import link_hostile

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.launch_plan import plan_formation
from bpe_quadrotor_ros.flight.runner import ProcessGroup, wait_for_ports
from bpe_quadrotor_ros.mavlink.codec import parse_datagram
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

pytest.importorskip("bpe_quadrotor_ros.mock.fleet_node")

DURATION_S = 8.0  # formation phase [s]
FUZZ_S = 2.0  # per phase (on the ground, then in the formation) [s]
IDS = (1, 2, 3)
DOUBLES = tuple(FLOAT_EXTREMES) + (1e300, -1e300, 5e-324)


class Hostile:
    """A node of this test in its own context: publishes hostile inputs and counts the vehicles' state messages."""

    def __init__(self, domain: int, offset: int) -> None:
        import rclpy
        from bpe_quadrotor_interfaces.msg import FormationLand, FormationStart, VehicleState
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from bpe_quadrotor_ros.ros import io as ros_io

        self.offset = offset
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fuzz_hostile", context=self.ctx, start_parameter_services=False)
        self.PoseStamped, self.TwistStamped = PoseStamped, TwistStamped
        ids = (*IDS, 9)  # 9: a vehicle nobody flies
        self.pose = {k: self.node.create_publisher(PoseStamped, f"/vehicle{k}/mocap/pose", ros_io.SENSOR_QOS)
                     for k in ids}
        self.twist = {k: self.node.create_publisher(TwistStamped, f"/vehicle{k}/mocap/twist", ros_io.SENSOR_QOS)
                      for k in ids}
        self.state = {k: self.node.create_publisher(VehicleState, f"/vehicle{k}/state", ros_io.STATUS_QOS)
                      for k in IDS}
        self.land = self.node.create_publisher(FormationLand, "/formation/land", ros_io.LATCHED_QOS)
        self.start = self.node.create_publisher(FormationStart, "/formation/start", ros_io.LATCHED_QOS)
        self.FormationStart, self.FormationLand = FormationStart, FormationLand
        self.states: dict[int, list[tuple[float, dict[str, Any]]]] = {k: [] for k in IDS}
        self.bad_states: list[str] = []
        for k in IDS:
            self.node.create_subscription(VehicleState, f"/vehicle{k}/state", self._on_state(k), ros_io.STATUS_QOS)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def _on_state(self, k: int) -> Callable[[Any], None]:
        from bpe_quadrotor_ros.ros.formation_msgs import state_dict

        def cb(msg: Any) -> None:
            s = state_dict(msg)
            # The node's own (its counter is a wall clock in ns), not our junk (the state topic is shared).
            if s["id"] == k and s["sender"] == k and s["counter"] > JUNK_COUNTER_MAX:
                self.states[k].append((time.monotonic(), s))
        return cb

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def phase(self, k: int) -> str:
        return str(self.states[k][-1][1].get("phase")) if self.states[k] else ""

    def burst(self, rng: np.random.Generator, n: int, start: bool = False, mocap: bool = True) -> None:
        """``n`` hostile messages on random inputs (``start``: the formation start too, one message in 20;
        ``mocap`` False: the state topics only)."""
        for _ in range(n):
            if start and rng.random() < 0.05:
                start = self.FormationStart()
                start.t0_ns = int(pick(rng, (0, -1, -(2**63), 2**63 - 1, -(10**15), 10**18, 10**9)))
                start.auth.sender_id = int(pick(rng, (0, 1, 2, 65535)))
                start.auth.tag = bytes(rng.integers(0, 256, int(pick(rng, (0, 32, 33)))).astype(np.uint8))
                self.start.publish(start)
                continue
            k = int(pick(rng, (*IDS, 9)))
            kind = int(rng.integers(3)) if mocap else 2
            if kind == 0:
                msg = self.PoseStamped()
                msg.header.frame_id = "fuzz"
                msg.header.stamp.sec = int(pick(rng, (0, 1, -1, 2**31 - 1, -(2**31), int(time.time()))))
                msg.header.stamp.nanosec = int(pick(rng, (0, 999_999_999, 2**32 - 1)))
                p, q = msg.pose.position, msg.pose.orientation
                p.x, p.y, p.z = (float(pick(rng, DOUBLES)) if rng.random() < 0.6 else float(rng.normal(0, 3))
                                 for _ in range(3))
                q.w, q.x, q.y, q.z = pick(rng, ((0.0, 0.0, 0.0, 0.0), (math.nan,) * 4, (1e300, 0.0, 0.0, 0.0),
                                                (1e-300, 0.0, 0.0, 0.0), (math.inf, 1.0, 0.0, 0.0),
                                                (2.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
                self.pose[k].publish(msg)
            elif kind == 1:
                msg = self.TwistStamped()
                msg.header.frame_id = "fuzz"
                lin, ang = msg.twist.linear, msg.twist.angular
                lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(pick(rng, DOUBLES)) for _ in range(6))
                self.twist[k].publish(msg)
            elif k in self.state:
                self.state[k].publish(hostile_state(rng, k))

    def mavlink_burst(self, rng: np.random.Generator, n: int) -> None:
        """``n`` hostile datagrams at the vehicle links' UDP ports, from another port: junk, corrupted frames, and
        well-formed frames of other systems (never of the link's own vehicle: that would be spoofing, which only
        MAVLink signing can refuse)."""
        for _ in range(n):
            k = int(pick(rng, IDS))
            kind = int(rng.integers(3))
            if kind == 0:
                data = random_bytes(rng)
            elif kind == 1:
                data = corrupt(rng, frame(link_hostile(rng), (k, 1)))
                if any(m.get_srcSystem() == k for m in parse_datagram(data) if m.get_type() != "BAD_DATA"):
                    continue  # the corruption left the vehicle's own frame whole
            else:
                data = frame(link_hostile(rng), (int(pick(rng, [j for j in (*IDS, 0, 200, 255) if j != k])), 1))
            self.udp.sendto(data, ("127.0.0.1", sitl_ports(k, self.offset)[1]))

    def close(self) -> None:
        import rclpy

        self.udp.close()

        self.executor.shutdown(timeout_sec=0.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


JUNK_COUNTER_MAX = 10**15  # hostile states carry counters up to this; a node's counter is its wall clock [ns]
HOSTILE_TEXT = ("", "READY", "FORMATION", "SAFE_HOLD", "\x00", "\u2603" * 50, "x" * 300, "Z" * 100, "x" * 200_000)


def hostile_state(rng: np.random.Generator, k: int) -> Any:
    """A VehicleState with hostile fields for the topic of vehicle ``k``: another id or its own, huge and odd
    strings, many faults, NaN and extreme numbers, a junk tag and counter; never a well-formed state of vehicle ``k``
    (that is a spoof, which only a formation key can refuse)."""
    from bpe_quadrotor_interfaces.msg import VehicleState

    msg = VehicleState()
    msg.id = int(pick(rng, (k, k, 0, 9, 65535)))
    msg.role = str(pick(rng, ("follower", "leader", "fuzz", "")))
    msg.phase = str(pick(rng, HOSTILE_TEXT))
    msg.t = float(pick(rng, DOUBLES))
    msg.t0 = float(pick(rng, DOUBLES))
    msg.ready, msg.healthy, msg.armed = (bool(rng.random() < 0.5) for _ in range(3))
    msg.faults = [str(pick(rng, HOSTILE_TEXT[:7])) for _ in range(int(pick(rng, (0, 1, 8, 65, 3000))))]
    msg.failures = [str(pick(rng, HOSTILE_TEXT))] * int(pick(rng, (0, 0, 1, 100)))
    msg.ticks = int(pick(rng, (0, 2**64 - 1)))
    msg.rejected_topics = ["/x"] * int(pick(rng, (0, 5)))
    msg.auth.sender_id = int(pick(rng, (k, 0, 65535)))
    msg.auth.counter = int(rng.integers(0, JUNK_COUNTER_MAX))
    msg.auth.tag = bytes(rng.integers(0, 256, int(pick(rng, (0, 32, 1000)))).astype(np.uint8))
    if msg.id == k and len(msg.phase) <= 32 and len(msg.faults) <= 64 and len(msg.failures) <= 64 and all(
            len(x) <= 1000 for x in msg.failures):
        # Well-formed and of the topic's vehicle: a spoof only a formation key refuses (test/test_spoof_flights.py);
        # here every hostile state must be refusable on its own.
        msg.phase = "Y" * 33
    return msg


@pytest.mark.unit
def test_fuzz_state_parser() -> None:
    """health.parse_state (every node's reading of /vehicle{j}/state) on typed messages with hostile fields: only
    InputError (one line) or a bounded, well-typed PeerState may come out."""
    from bpe_quadrotor_ros.errors import InputError
    from bpe_quadrotor_ros.supervision.health import parse_state

    refused = 0
    for case in range(1500):
        rng = case_rng("state", case)
        msg = hostile_state(rng, 2)
        try:
            st = parse_state(msg, 1.0)
        except InputError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 200, exc
            refused += 1
            continue
        except Exception as exc:  # noqa: BLE001 - the finding itself
            pytest.fail(f"case state#{case} (BPE_FUZZ_SEED={SEED}): {type(exc).__name__}: {exc}")
        assert isinstance(st.id, int) and isinstance(st.phase, str) and len(st.phase) <= 32
        assert all(isinstance(f, str) and len(f) <= 200 for f in st.faults) and len(st.faults) <= 8
    assert 0 < refused < 1500


@pytest.mark.ros
def test_a_recording_with_malformed_states_still_reads(tmp_path: Path) -> None:
    """The flight report reads every state message of a recording: a sample that does not decode (raw bytes on the
    typed topic) is skipped and counted, never an exception that loses the report."""
    from fakes import state_msg
    from rclpy.serialization import serialize_message

    from bpe_quadrotor_ros.flight.recorder import McapSink
    from bpe_quadrotor_ros.flight.report import read_recording

    sink = McapSink(tmp_path / "junk.mcap")
    sink.add_channel("/vehicle2/state", "bpe_quadrotor_interfaces/msg/VehicleState")
    good = bytes(serialize_message(state_msg({"id": 2, "phase": "READY"})))
    samples = [b"", b"\x00\x01\x00\x00" + b"\xff" * 40, good, good[:-7], b"\x00" * 3]
    for i, data in enumerate(samples):
        sink.write("/vehicle2/state", data, log_time_ns=10**9 * (i + 1))
    sink.close()
    rec = read_recording(tmp_path / "junk.mcap")
    assert [s["phase"] for _, s in rec.states[2]] == ["READY"]
    assert rec.malformed["/vehicle2/state"] >= 3


@pytest.mark.unit
def test_fuzz_mocap_conversions() -> None:
    """ros_io's pose, twist and bearing conversions (every motion-capture sample goes through them) with every
    extreme a float64 field can hold: they never raise, keep their shapes, and a quaternion that cannot be normalised
    gives a NaN attitude (which the core rejects) rather than a wrong finite one."""
    from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped

    from bpe_quadrotor_ros.ros import io as ros_io

    for case in range(2000):
        rng = case_rng("mocap", case)
        pose = PoseStamped()
        p, q = pose.pose.position, pose.pose.orientation
        p.x, p.y, p.z = (float(pick(rng, DOUBLES)) for _ in range(3))
        w, x, y, z = (float(pick(rng, DOUBLES)) if rng.random() < 0.5 else float(rng.normal()) for _ in range(4))
        q.w, q.x, q.y, q.z = w, x, y, z
        p_ned, R = ros_io.pose_to_ned(pose)
        assert p_ned.shape == (3,) and R.shape == (3, 3)
        with np.errstate(over="ignore", invalid="ignore"):
            n = math.sqrt(sum(v * v for v in (w, x, y, z))) if all(math.isfinite(v) for v in (w, x, y, z)) else 0.0
        if np.all(np.isfinite(R)):
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-6), (case, (w, x, y, z), R)
        else:
            assert not (1e-100 < n < 1e100), (case, (w, x, y, z))  # only a degenerate quaternion fails
        tw = TwistStamped()
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(pick(rng, DOUBLES)) for _ in range(3))
        assert ros_io.twist_to_ned(tw).shape == (3,)
        b = Vector3Stamped()
        b.vector.x, b.vector.y, b.vector.z = (float(pick(rng, DOUBLES)) for _ in range(3))
        assert ros_io.bearing_to_ned(b).shape == (3,)


@pytest.mark.flight
def test_fuzz_ros_inputs_of_a_flying_formation(tmp_path: Path, ros_domain: int, port_offset: int) -> None:
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    plan = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=port_offset, duration_s=DURATION_S)
    env = plan.environment(child_environment())
    rng = case_rng("ros", 0)
    hostile = Hostile(ros_domain, port_offset)
    codes: dict[str, int | None] = {}
    try:
        with ProcessGroup(tmp_path / "logs") as group:
            mocks = []
            for s in plan.mocks:
                child = group.start(s.name, s.command(sys.executable), env)
                mocks += [(child, sitl_ports(k, port_offset)[0]) for k in s.vehicle_ids]
            wait_for_ports(group, mocks, 20.0)
            for s in plan.controllers:
                group.start(s.name, s.command(sys.executable), env)

            def answering(since: float) -> bool:
                hostile.spin(0.05)
                return all(any(t > since for t, _ in hostile.states[k]) for k in IDS)

            wait_while_alive(lambda: answering(0.0), 30.0, "the nodes' first state", group)
            # 1. On the ground and through take-off: the vehicle links' UDP ports and the state topics at ~400
            # messages/s each. Everything here must be ignored: every vehicle still arms, takes off and flies.
            end = time.monotonic() + FUZZ_S
            while time.monotonic() < end:
                hostile.burst(rng, 8, mocap=False)
                hostile.mavlink_burst(rng, 8)
                hostile.spin(0.02)
                assert not group.exited(), f"{[c.name for c in group.exited()]} died; logs in {group.log_dir}"
            t1 = time.monotonic()
            wait_while_alive(lambda: answering(t1), 5.0, "state after the ground fuzz", group)
            wait_while_alive(lambda: (hostile.spin(0.05), all(hostile.phase(k) == "FORMATION" for k in IDS))[1], 45.0,
                  "every vehicle in FORMATION after the ground fuzz", group)
            # 2. In the formation: every input, motion capture and the formation start included (the safe path is
            # then a right answer).
            end = time.monotonic() + FUZZ_S
            while time.monotonic() < end:
                hostile.burst(rng, 8, start=True)
                hostile.spin(0.02)
                assert not group.exited(), f"{[c.name for c in group.exited()]} died; logs in {group.log_dir}"
            t2 = time.monotonic()
            wait_while_alive(lambda: answering(t2), 5.0, "state after the flight fuzz", group)
            # 3. A junk land request lands everyone; every controller ends.
            hostile.land.publish(hostile.FormationLand(reason="\x00" * 3 + "fuzz " * 1000))
            controllers = [s.name for s in plan.controllers]
            wait_while_alive(
                lambda: (hostile.spin(0.05), all(group.child(n).returncode is not None for n in controllers))[1],
                40.0, "the controllers to land and exit", group)
            codes = group.stop()
        logs = {p.name: p.read_text(errors="replace") for p in (tmp_path / "logs").glob("*.log")}
    finally:
        hostile.close()
    where = f"BPE_FUZZ_SEED={SEED}; logs in {tmp_path / 'logs'}"
    for name, text in logs.items():
        assert "Traceback" not in text and "unexpected error" not in text, f"{name}: {where}"
        # the nodes' edge guards turn an exception of a tick or of an input into a fault and log it: none may occur
        guarded = re.findall(r"\]: ((?:tick|input): \w+(?:Error|Exception)\b.*)", text)
        assert not guarded, f"{name}: exceptions caught by the node's guards: {guarded[:3]}; {where}"
    mock_log = "\n".join(t for n, t in logs.items() if n.startswith("mock"))
    assert "non-finite" not in mock_log, where
    for s in plan.controllers:
        assert codes[s.name] in (0, 1), (s.name, codes, where)
    for k in IDS:
        assert re.search(rf"vehicle {k}: disarmed", mock_log), (k, where)
        final = hostile.states[k][-1][1]
        assert final.get("phase") in ("DONE", "FAILED"), (k, final, where)
        assert not final.get("armed", False), (k, final, where)
