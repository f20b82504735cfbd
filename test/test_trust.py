"""Trust without a key, the pure rules: the publisher-sequence latch, the graph schedule, motion-capture
plausibility, the geofence on the predicted position, and the mission after an interrupted setpoint stream.

The flights that show each finding of the threat model end to end are test_trust_findings.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.supervision.mission import (
    Command,
    Mission,
    MissionSettings,
    Observation,
    Phase,
    Stream,
    VehicleStatus,
    predicted_in_box,
    shutdown_command,
)
from bpe_quadrotor_ros.supervision.plausibility import MocapLimits, PoseJudge, TwistJudge, attitude_error_deg
from bpe_quadrotor_ros.supervision.publishers import (
    SECOND_PUBLISHER,
    SEQ_SLACK,
    GraphSchedule,
    SequenceLatch,
    WatchedTopic,
)

pytestmark = pytest.mark.unit

PACKAGE_ROOT = Path(__file__).resolve().parents[1]


# ---- the sequence latch ------------------------------------------------------------------------------------------

def test_the_latch_keeps_the_first_writer_and_refuses_a_second_one() -> None:
    latch = SequenceLatch(100.0)
    assert latch.accept(500, 0.0)  # the first sample latches, whatever its number
    assert latch.accept(501, 0.01) and latch.accept(503, 0.03)  # losses are gaps, not another writer
    assert not latch.accept(1, 0.04)  # a writer that started later counts from 1
    assert not latch.accept(503, 0.04)  # a repeat
    assert not latch.accept(100_000, 0.05)  # further ahead than 100 Hz can reach
    assert latch.accept(505, 0.05)
    assert latch.refused == 3 and latch.reason is not None and "another publisher" in latch.reason


def test_the_latch_allows_what_the_rate_can_reach() -> None:
    latch = SequenceLatch(100.0)
    latch.accept(10, 0.0)
    top = latch.limit(1.0)  # a second later: up to twice the rate, plus the slack
    assert top == 10 + SEQ_SLACK + 200
    assert latch.accept(top, 1.0)


def test_an_unknown_sequence_is_accepted_and_a_relatch_takes_the_next_writer() -> None:
    latch = SequenceLatch(10.0)
    for seq in (None, 0, 2**64 - 1):
        assert latch.accept(seq, 0.0)
    assert latch.last is None
    latch.accept(50, 0.0)
    assert not latch.accept(1, 0.1)
    latch.relatch()  # the graph shows one publisher: the first writer was replaced (a restarted bridge)
    assert latch.accept(1, 0.2) and latch.accept(2, 0.3)


def test_the_graph_is_asked_for_one_topic_per_call_and_each_topic_once_a_period() -> None:
    topics = [WatchedTopic("/a"), WatchedTopic("/b")]
    sched = GraphSchedule(topics, period_s=2.0)
    assert [t.topic if t else None for t in (sched.next_topic(0.0), sched.next_topic(0.03),
                                               sched.next_topic(0.06))] == ["/a", "/b", None]
    assert sched.next_topic(1.9) is None
    assert sched.next_topic(2.0) is not None


def test_a_second_publisher_is_a_named_warning_once() -> None:
    topic = WatchedTopic("/formation/land", 1, ("fly_monitor",), latched=False)
    sched = GraphSchedule([topic], 1.0)
    assert sched.report(topic, ["leader_1", "fly_monitor"]) is None  # the flight tool may land everyone
    line = sched.report(topic, ["leader_1", "fly_monitor", "intruder"])
    assert line is not None and line.startswith(f"{SECOND_PUBLISHER} on /formation/land") and "intruder" in line
    assert line.endswith("every sample is taken")  # land-all is obeyed whoever sends it
    assert sched.report(topic, ["leader_1", "fly_monitor", "intruder"]) is None  # said once
    assert sched.warnings
    sched.report(topic, ["leader_1"])
    assert not sched.warnings


def test_a_publisher_whose_node_is_not_discovered_yet_is_no_warning() -> None:
    """The flight tool's land-all publisher may show as ``_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_``: it stands
    for the allowed extra publisher then; a second unnamed one, or a named stranger, is still a warning."""
    unknown = "_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_"
    topic = WatchedTopic("/formation/land", 1, ("fly_monitor",), latched=False)
    sched = GraphSchedule([topic], 1.0)
    assert sched.report(topic, ["leader_1", unknown]) is None
    assert not sched.warnings
    assert sched.report(topic, ["leader_1", unknown, "intruder"]) is not None
    assert sched.report(topic, ["leader_1", unknown, unknown]) is not None
    assert sched.report(topic, ["leader_1", "fly_monitor", unknown]) is not None


# ---- motion-capture plausibility -----------------------------------------------------------------------------------

def test_a_pose_jump_a_replayed_stamp_and_a_future_stamp_are_refused() -> None:
    judge = PoseJudge(MocapLimits(max_speed=10.0))
    eye = np.eye(3)
    assert judge(np.zeros(3), eye, 1.00, 1.00) is None
    assert judge(np.array([0.05, 0, 0]), eye, 1.01, 1.01) is None  # 5 m/s: possible
    why = judge(np.array([1.05, 0, 0]), eye, 1.02, 1.02)  # 1 m in 10 ms
    assert why is not None and "jump" in why
    assert "not after" in str(judge(np.array([0.05, 0, 0]), eye, 1.01, 1.03))
    assert "ahead of the clock" in str(judge(np.array([0.05, 0, 0]), eye, 9.0, 1.03))
    assert judge(np.array([0.06, 0, 0]), eye, 1.03, 1.03) is None  # the last good one is the reference


def test_an_impossible_acceleration_or_speed_of_the_twist_is_refused() -> None:
    judge = TwistJudge(MocapLimits(max_speed=10.0, max_accel=40.0))
    assert judge(np.zeros(3), 0.0, 0.0) is None
    assert "m/s^2" in str(judge(np.array([3.0, 0, 0]), 0.01, 0.01))  # 300 m/s^2
    assert "speed" in str(judge(np.array([20.0, 0, 0]), 5.0, 5.0))
    assert judge(np.array([0.3, 0, 0]), 0.02, 0.02) is None


def test_the_own_data_is_cross_checked_with_px4() -> None:
    limits = MocapLimits(max_velocity_error=1.0, max_attitude_error_deg=20.0)
    c, s = math.cos(math.radians(45)), math.sin(math.radians(45))
    yawed = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    assert attitude_error_deg(np.eye(3), yawed) == pytest.approx(45.0)
    pose, twist = PoseJudge(limits), TwistJudge(limits)
    pose.reference = twist.reference = lambda: (yawed, np.array([2.0, 0, 0]))
    assert "PX4" in str(pose(np.zeros(3), np.eye(3), 0.0, 0.0))
    assert "PX4" in str(twist(np.zeros(3), 0.0, 0.0))
    pose.reference = twist.reference = lambda: (None, None)  # no fresh estimate: nothing to compare
    assert pose(np.zeros(3), np.eye(3), 0.0, 0.0) is None and twist(np.zeros(3), 0.0, 0.0) is None


def test_the_limits_come_from_the_experiment_file_and_bad_ones_are_one_line(tmp_path: Path) -> None:
    safety = load_config(PACKAGE_ROOT / "config" / "paper_flight.yaml").safety
    assert safety.mocap_max_speed > 0 and safety.geofence_stop_time_s >= 0
    text = (PACKAGE_ROOT / "config" / "paper_flight.yaml").read_text()
    for bad, match in (("mocap_max_speed: -1.0", "safety.mocap_max_speed: must be > 0"),
                       ("geofence_stop_time_s: .nan", "geofence_stop_time_s"),
                       ("mocap_max_attitude_error_deg: 500.0", "must be <= 180")):
        path = tmp_path / "c.yaml"
        path.write_text(text.replace("safety:\n", f"safety:\n  {bad}\n", 1))
        with pytest.raises(ConfigError, match=match) as info:
            load_config(path)
        assert "\n" not in str(info.value)


# ---- the geofence and the mission ------------------------------------------------------------------------------------

def test_the_fence_acts_on_the_predicted_position() -> None:
    lo, hi = (-2.0, -3.0, -2.6), (2.0, 3.0, 0.5)
    assert predicted_in_box([0.0, 2.5, -1.0], [0.0, 1.0, 0.0], 0.3, lo, hi)
    assert not predicted_in_box([0.0, 2.8, -1.0], [0.0, 1.0, 0.0], 0.3, lo, hi)  # 3.1 m in 0.3 s
    assert predicted_in_box([0.0, 2.8, -1.0], [0.0, -1.0, 0.0], 0.3, lo, hi)  # heading back in
    assert predicted_in_box([0.0, 2.8, -1.0], None, 0.3, lo, hi)
    assert not predicted_in_box([0.0, 3.1, -1.0], [0.0, -5.0, 0.0], 0.3, lo, hi)  # outside now


def _flying(settings: MissionSettings | None = None) -> tuple[Mission, float]:
    """A mission in FORMATION at t = 10 s (t0 = 5 s)."""
    m = Mission(settings or MissionSettings(duration_s=60.0))
    m._s.phase, m._s.entered, m._s.last_stream = Phase.FORMATION, 5.0, 10.0
    return m, 10.0


OFFBOARD = VehicleStatus(alive=True, armed=True, mode="OFFBOARD")


def test_an_interrupted_stream_never_resumes_offboard() -> None:
    m, t = _flying()
    step = m.step(Observation(t=t + 0.03, link=OFFBOARD, t0=5.0))
    assert step.phase == Phase.FORMATION and step.stream == Stream.LAW
    # the process was stopped 1.5 s: PX4 may be in RTL already, its heartbeat not seen yet
    step = m.step(Observation(t=t + 1.53, link=OFFBOARD, t0=5.0))
    assert step.phase == Phase.EXTERNAL and step.stream == Stream.NONE and step.command is None
    assert "interrupted" in step.events[0]
    # a land-all afterwards does not pull the vehicle back either
    step = m.step(Observation(t=t + 1.56, link=VehicleStatus(True, True, "RTL"), t0=5.0, land_requested=True))
    assert step.phase == Phase.EXTERNAL and step.stream == Stream.NONE and step.command is None
    assert shutdown_command(OFFBOARD, offboard_requested=True, external=True) is None
    assert shutdown_command(OFFBOARD, offboard_requested=True) == Command.HOLD


def test_a_gap_while_px4_already_holds_is_harmless() -> None:
    m, t = _flying()
    m._s.phase = Phase.SAFE_HOLD
    step = m.step(Observation(t=t + 1.5, link=VehicleStatus(True, True, "HOLD"), t0=5.0))
    assert step.phase == Phase.SAFE_HOLD


def test_a_vehicle_outside_the_fence_returns_to_launch_instead_of_landing_there() -> None:
    m, t = _flying(MissionSettings(duration_s=60.0, hold_before_land_s=1.0))
    step = m.step(Observation(t=t, link=OFFBOARD, t0=5.0, in_geofence=False, outside_geofence=True))
    assert step.phase == Phase.SAFE_HOLD and step.command == Command.HOLD
    held = VehicleStatus(True, True, "HOLD")
    step = m.step(Observation(t=t + 1.1, link=held, t0=5.0, in_geofence=False, outside_geofence=True))
    assert step.phase == Phase.LANDING and step.command == Command.RTL
    assert "returning to launch" in step.events[0]
    # RTL shown: no LAND re-sent over it; landed and disarmed ends the mission
    rtl = VehicleStatus(True, True, "RTL")
    assert m.step(Observation(t=t + 6.0, link=rtl, t0=5.0, in_geofence=False, outside_geofence=True)).command is None
    assert m.step(Observation(t=t + 20.0, link=VehicleStatus(True, False, "RTL", on_ground=True), t0=5.0)).finished


def test_a_vehicle_inside_the_fence_still_lands_where_it_is() -> None:
    m, t = _flying()
    step = m.step(Observation(t=t, link=OFFBOARD, t0=5.0, land_requested=True))
    assert step.phase == Phase.LANDING and step.command == Command.LAND
