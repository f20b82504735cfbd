"""The per-vehicle core of mock_vehicle and mock_fleet without sockets or ROS: MAVLink in/out, physics, the
motion-capture schedule (rate, latency, dropout, noise, seeds), falling behind; and the CDR bytes the fleet
publishes against rclpy's own serialisation."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import parse_datagram
from bpe_quadrotor_ros.mock.autopilot import LogOnce
from bpe_quadrotor_ros.mock.model import MAX_CATCH_UP_S
from bpe_quadrotor_ros.mock.vehicle_core import (
    PHYSICS_BEHIND,
    MocapParams,
    MocapSample,
    MockVehicleCore,
    VehicleSpec,
)

NAN = math.nan
LOOP_DT = 0.01  # the nodes' default 100 Hz loop


def run(core: MockVehicleCore, t0: float, seconds: float) -> tuple[list[Any], list[MocapSample]]:
    """Step at 100 Hz from t0 for ``seconds``; returns (decoded replies, mocap samples)."""
    rx: list[Any] = []
    samples: list[MocapSample] = []
    for k in range(1, round(seconds / LOOP_DT) + 1):
        out = core.step(t0 + k * LOOP_DT)
        rx.extend(m for f in out.frames for m in parse_datagram(f))
        samples.extend(out.mocap)
    return rx, samples


@pytest.mark.unit
def test_heartbeat_commands_physics_and_events_through_one_step() -> None:
    core = MockVehicleCore(VehicleSpec(vehicle_id=3, initial_position=(1.0, -2.0, 0.0), initial_yaw=0.5), now=100.0)
    cli = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    rx, _ = run(core, 100.0, 1.0)
    hb = [m for m in rx if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].get_srcSystem() == 3 and hb[0].custom_mode == 0x3040000
    arm = cli.command_long_encode(3, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[NAN] * 6).pack(cli)
    takeoff = cli.command_long_encode(3, 1, px4.MAV_CMD_NAV_TAKEOFF, 0, *[NAN] * 7).pack(cli)
    out = core.step(101.005, parse_datagram(arm) + parse_datagram(takeoff))
    acks = [m for f in out.frames for m in parse_datagram(f) if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(400, 0), (22, 0)]
    assert out.events == ["armed", "mode TAKEOFF"] and core.autopilot.events == []
    _, samples = run(core, 101.005, 6.0)
    assert core.autopilot.nav.name == "HOLD" and core.model.p == pytest.approx([1.0, -2.0, -2.5], abs=0.2)
    assert samples[-1].p == pytest.approx(core.model.p, abs=0.05)
    assert math.atan2(samples[-1].R[1, 0], samples[-1].R[0, 0]) == pytest.approx(0.5, abs=0.02)
    # 10 ms loop periods at 250 Hz: 3 steps of 3.33 ms each (the 5 ms one 2), landing on every loop time
    assert core.stats.steps == 100 * 3 + 2 + 600 * 3 and core.stats.skipped_s == 0.0
    assert core.model.t == 107.005
    assert core.stats.rx_messages == 2


@pytest.mark.unit
def test_mocap_rate_latency_and_no_burst_after_a_stall() -> None:
    core = MockVehicleCore(VehicleSpec(vehicle_id=1, mocap=MocapParams(mocap_hz=50.0, mocap_latency_s=0.05)), 0.0)
    _, samples = run(core, 0.0, 2.0)
    t = np.array([s.capture_time for s in samples])
    assert 97 <= len(t) <= 100  # 50 Hz for 2 s, the last 50 ms still in the latency queue
    assert t[0] == pytest.approx(0.01) and np.diff(t[1:]) == pytest.approx(0.02, abs=1e-9)  # first: at once
    # The caller stalls 1 s: the physics flies MAX_CATCH_UP_S of it and skips the rest (logged once), mocap does not
    # burst.
    seen: list[str] = []
    core.log = core.autopilot.log = LogOnce(seen.append)
    steps0 = core.stats.steps
    out = core.step(3.0)
    assert core.stats.steps - steps0 == round(MAX_CATCH_UP_S * 250)
    assert core.stats.skipped_s == pytest.approx(1.0 - MAX_CATCH_UP_S, abs=0.011)
    assert sum(PHYSICS_BEHIND in s for s in seen) == 1
    assert len(out.mocap) <= 3  # only what was queued for the latency, plus nothing new until capture + latency
    _, later = run(core, 3.0, 0.2)
    captures = [s.capture_time for s in later]
    assert captures[0] == pytest.approx(3.0) and np.diff(captures) == pytest.approx(0.02, abs=1e-9)  # no burst
    assert len(later) == 8  # captured 3.00 .. 3.14, published 50 ms later


@pytest.mark.unit
def test_dropout_noise_and_seeds() -> None:
    def samples(vid: int, seed: int, **mocap: float) -> list[MocapSample]:
        core = MockVehicleCore(VehicleSpec(vehicle_id=vid, seed=seed, mocap=MocapParams(**mocap)), 0.0)
        return run(core, 0.0, 10.0)[1]

    lossy = samples(1, 0, mocap_dropout=0.3)
    assert 0.6 < len(lossy) / 1000 < 0.8
    noisy = samples(1, 7, mocap_pos_std=0.01, mocap_vel_std=0.02)
    p = np.array([s.p for s in noisy])
    v = np.array([s.v for s in noisy])
    assert p.std(axis=0) == pytest.approx([0.01] * 3, rel=0.15) and abs(p.mean()) < 0.003
    assert v.std(axis=0) == pytest.approx([0.02] * 3, rel=0.15)
    again = np.array([s.p for s in samples(1, 7, mocap_pos_std=0.01, mocap_vel_std=0.02)])
    other = np.array([s.p for s in samples(2, 7, mocap_pos_std=0.01, mocap_vel_std=0.02)])
    assert np.array_equal(p, again)  # vehicle k and a seed: the same stream in mock_vehicle and mock_fleet
    assert abs(np.corrcoef(p[:, 0], other[:, 0])[0, 1]) < 0.1  # vehicles of one seed: independent noise


@pytest.mark.unit
def test_spec_validation() -> None:
    with pytest.raises(ConfigError, match="id"):
        VehicleSpec(vehicle_id=0)
    with pytest.raises(ConfigError, match="seed"):
        VehicleSpec(vehicle_id=1, seed=-1)
    with pytest.raises(ConfigError, match="mocap_dropout"):
        MocapParams(mocap_dropout=1.0)
    with pytest.raises(ConfigError, match="mocap_hz"):
        MocapParams(mocap_hz=0.0)


@pytest.mark.ros
@pytest.mark.parametrize("frame_id", ["world", "", "a_much_longer_frame_name", "mocap7"])
def test_cdr_bytes_match_rclpy(frame_id: str) -> None:
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx
    from bpe_quadrotor_ros.mock.fleet_node import MocapCdr
    from bpe_quadrotor_ros.ros import io as ros_io

    cdr = MocapCdr(frame_id)
    pose, twist = ros_io.fill_pose(PoseStamped(), np.array([1.5, -2.0, -0.7]), rotmat_from_euler_zyx(0.1, -0.2, 2.0)), \
        ros_io.fill_twist(TwistStamped(), np.array([0.3, -0.1, 0.2]), np.array([0.01, 0.02, -0.03]))
    for msg, ours in ((pose, cdr.pose(1_700_000_123, 456_789_012, pose)),
                      (twist, cdr.twist(1_700_000_123, 456_789_012, twist))):
        msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 1_700_000_123, 456_789_012, frame_id
        ref = serialize_message(msg)
        assert deserialize_message(ours, type(msg)) == msg
        assert len(ours) == len(ref)
        # Bytes equal except the alignment padding after the string, which rclpy leaves uninitialised.
        string_end = 12 + len(frame_id) + 1  # offsets from the payload start, after the 4-byte encapsulation
        pad = slice(4 + string_end, 4 + -(-string_end // 8) * 8)
        assert ours[: pad.start] == ref[: pad.start] and ours[pad.stop :] == ref[pad.stop :]
        assert set(ours[pad]) <= {0}


@pytest.mark.unit
def test_a_stall_shorter_than_the_catch_up_bound_is_flown_not_skipped() -> None:
    """A vehicle flies on through a link stall: the physics integrates it with the setpoint in force."""
    core = MockVehicleCore(VehicleSpec(vehicle_id=1), 0.0)
    run(core, 0.0, 0.5)
    steps0 = core.stats.steps
    core.step(0.5 + 0.3)
    assert core.stats.skipped_s == 0.0 and core.stats.steps - steps0 == 75  # 0.3 s at 250 Hz
    assert core.model.t == 0.8


def _msgs(*encoded: Any) -> list[Any]:
    cli = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    return [m for e in encoded for m in parse_datagram(e.pack(cli))]


@pytest.mark.unit
@pytest.mark.parametrize("jitter", [False, True])
def test_a_sample_holds_the_state_at_its_stamp_and_a_setpoint_acts_from_its_arrival(jitter: bool) -> None:
    """The mock's stamps (the fix): a 100 Hz loop is 2.5 physics steps at 250 Hz (and a jittered loop anything),
    yet every motion-capture sample holds the state at its stamp, and a setpoint received at a loop time acts from
    that time, not from a physics step up to 2 ms away. A vehicle 50 m up, level, its rates 0, falls at exactly g
    with motors off and at g - T/m under a rate setpoint of thrust T: the midpoint step is exact for both, so the
    samples must be the closed form."""
    from bpe_quadrotor_ros.control.geometry import GRAVITY

    t0 = 100.0037
    core = MockVehicleCore(VehicleSpec(vehicle_id=1, initial_position=(0.0, 0.0, -50.0)), t0)
    periods = np.random.default_rng(4).uniform(0.004, 0.016, 200) if jitter else np.full(200, LOOP_DT)
    times = (t0 + np.cumsum(periods)).tolist()
    curve, mass = core.model.params.thrust_curve, core.model.params.mass

    def stream(u: float) -> list[Any]:
        return _msgs(mavlink2.MAVLink_set_attitude_target_message(
            0, 1, 1, px4.RATES_THRUST_TYPE_MASK, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, u))

    # disarmed: free fall from rest at t0, sampled at the loop times
    samples: list[MocapSample] = []
    i = 0
    while times[i] < t0 + 0.3:
        samples.extend(core.step(times[i]).mocap)
        i += 1
    assert len(samples) > 20
    for smp in samples:
        tau = smp.capture_time - t0
        assert smp.p[2] == pytest.approx(-50.0 + 0.5 * GRAVITY * tau**2, abs=1e-9)
        assert smp.v[2] == pytest.approx(GRAVITY * tau, abs=1e-10)
        assert smp.p[:2].tolist() == [0.0, 0.0] and smp.R[2, 2] == 1.0
    # armed in OFFBOARD on a rate stream of thrust u_a, then at t1 (a loop time) the stream changes to u_b
    mode = mavlink2.MAVLink_command_long_message(1, 1, px4.MAV_CMD_DO_SET_MODE, 0,
                                                  px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD, 0,
                                                  NAN, NAN, NAN, NAN)
    arm = mavlink2.MAVLink_command_long_message(1, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[NAN] * 6)
    u_a, u_b = float(np.float32(0.45)), float(np.float32(0.62))  # the thrust travels as float32
    core.step(times[i], stream(u_a) + _msgs(mode, arm))
    assert core.autopilot.armed and core.autopilot.nav.name == "OFFBOARD"
    core.step(times[i + 1], stream(u_a))  # (the first interval in OFFBOARD holds position: no setpoint yet)
    ta = times[i + 2]
    core.step(ta, stream(u_a))
    za, va = float(core.model.p[2]), float(core.model.v[2])
    a_a, a_b = (GRAVITY - curve.thrust(u) / mass for u in (u_a, u_b))
    before: list[MocapSample] = []
    for t in times[i + 3:i + 12]:
        before.extend(core.step(t, stream(u_a)).mocap)
    t1 = times[i + 12]
    out = core.step(t1, stream(u_b))  # u_b arrives at t1: u_a flew up to t1, u_b flies from t1
    before.extend(out.mocap)
    after: list[MocapSample] = []
    for t in times[i + 13:i + 70]:
        after.extend(core.step(t, stream(u_b)).mocap)
    assert len(before) >= 5 and len(after) > 30
    for smp in before:
        tau = smp.capture_time - ta
        assert smp.p[2] == pytest.approx(za + va * tau + 0.5 * a_a * tau**2, abs=1e-9)
        assert smp.v[2] == pytest.approx(va + a_a * tau, abs=1e-10)
    z1, v1 = za + va * (t1 - ta) + 0.5 * a_a * (t1 - ta) ** 2, va + a_a * (t1 - ta)
    for smp in after:
        tau = smp.capture_time - t1
        assert smp.p[2] == pytest.approx(z1 + v1 * tau + 0.5 * a_b * tau**2, abs=1e-9)
        assert smp.v[2] == pytest.approx(v1 + a_b * tau, abs=1e-10)
    assert core.stats.skipped_s == 0.0
