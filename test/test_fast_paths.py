"""The fast paths give what the paths they replace give: motion capture decoded from its serialised bytes
(ros_io.pose_cdr_to_ned / twist_cdr_to_ned, bit for bit), the terms message serialised by hand
(TermsBuilder.serialized), one shared subscription per topic in a process (ros.polled.SharedSubscriptions), and the
fleet's vectorised physics (mock.fleet_physics) against the per-vehicle model (bit for bit).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
from bpe_quadrotor_interfaces.msg import ControlTerms
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.serialization import deserialize_message, serialize_message

from bpe_quadrotor_ros.control import geometry as geo
from bpe_quadrotor_ros.mock.fleet_physics import FleetPhysics
from bpe_quadrotor_ros.mock.model import (
    AttitudeSetpoint,
    IdleSetpoint,
    MockModel,
    MockModelParams,
    PositionSetpoint,
    RateSetpoint,
    Setpoint,
)
from bpe_quadrotor_ros.nodes.terms import TermsBuilder, terms_labels
from bpe_quadrotor_ros.ros import io as ros_io
from bpe_quadrotor_ros.ros.formation_msgs import terms_dict
from bpe_quadrotor_ros.ros.polled import PolledGroup, SharedSubscriptions

FRAME_IDS = ("", "w", "world", "abcdefg", "abcdefgh", "a frame id of 22 chars")  # every padding length


def _pose(rng: np.random.Generator, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(v) for v in rng.normal(size=7) * rng.uniform(0.1, 100.0))
    return msg


@pytest.mark.unit
def test_pose_and_twist_from_bytes_equal_the_message_conversions() -> None:
    rng = np.random.default_rng(3)
    for frame_id in FRAME_IDS:
        for _ in range(50):
            msg = _pose(rng, frame_id)
            p, R = ros_io.pose_to_ned(msg)
            p_b, R_b = ros_io.pose_cdr_to_ned(serialize_message(msg))
            np.testing.assert_array_equal(p_b, p)
            np.testing.assert_array_equal(R_b, R)
            tw = TwistStamped()
            tw.header.frame_id = frame_id
            lin, ang = tw.twist.linear, tw.twist.angular
            lin.x, lin.y, lin.z, ang.x, ang.y, ang.z = (float(v) for v in rng.normal(size=6))
            np.testing.assert_array_equal(ros_io.twist_cdr_to_ned(serialize_message(tw)), ros_io.twist_to_ned(tw))


@pytest.mark.unit
def test_pose_from_bytes_keeps_a_zero_quaternion_nan_and_refuses_a_truncated_buffer() -> None:
    msg = PoseStamped()
    msg.header.frame_id = "world"
    msg.pose.orientation.w = 0.0
    _, R = ros_io.pose_cdr_to_ned(serialize_message(msg))  # all-zero quaternion
    assert np.isnan(R).all()
    data = serialize_message(msg)
    with pytest.raises(ValueError, match="malformed"):
        ros_io.pose_cdr_to_ned(data[:-8])
    with pytest.raises(ValueError, match="malformed"):
        ros_io.twist_cdr_to_ned(b"\x00\x01")


@pytest.mark.unit
def test_relative_rows_equal_the_numpy_measurements() -> None:
    from bpe_quadrotor_ros.nodes.measurements import relative_rows

    rng = np.random.default_rng(7)
    for k in range(300):
        n = 1 + k % 4
        scale = 10.0 ** rng.integers(-8, 4)
        p_i, v_i = rng.standard_normal(3) * scale, rng.standard_normal(3)
        p_j = [p_i + rng.standard_normal(3) * scale for _ in range(n)]
        if k % 50 == 0:
            p_j[0] = p_i.copy()  # a zero distance: NaN bearing, as geometry.bearing gives
        v_j = [rng.standard_normal(3) for _ in range(n)]
        pairs = [geo.bearing(q - p_i) for q in p_j]
        g_ref, d_ref = np.array([g for g, _ in pairs]), np.array([d for _, d in pairs])
        v_ref = np.array(v_j) - v_i
        g, v, d = relative_rows(p_i, v_i, p_j, v_j)
        for got, ref in ((g, g_ref), (v, v_ref), (d, d_ref)):
            assert got.shape == ref.shape and got.dtype == ref.dtype and got.tobytes() == ref.tobytes()


@pytest.mark.unit
@pytest.mark.parametrize("neighbours", [(), (1,), (1, 2), (1, 2, 3, 4, 5, 6, 7)])
def test_terms_serialized_deserialises_to_the_message(neighbours: tuple[int, ...]) -> None:
    b = TermsBuilder(neighbours)
    rng = np.random.default_rng(len(neighbours))
    for name in terms_labels(neighbours)[::3]:
        b.set(name, float(rng.normal()))
    b.set("phase", 6.0)
    b.set("late", 1.0)
    b.set("late_ticks", 12.0)
    ref = b.message()
    got = deserialize_message(b.serialized(), ControlTerms)
    for name, kind in ControlTerms.get_fields_and_field_types().items():
        x, y = getattr(got, name), getattr(ref, name)
        if kind.startswith("sequence"):
            assert list(x) == list(y) or all(a == c or (math.isnan(a) and math.isnan(c)) for a, c in zip(x, y,
                                                                                                        strict=True))
        else:
            assert x == y or (math.isnan(x) and math.isnan(y)), name
    assert list(got.neighbours) == list(neighbours) and got.phase == 6 and got.late and got.late_ticks == 12
    assert terms_dict(got).keys() == set(terms_labels(neighbours))
    assert len(b.serialized()) == len(serialize_message(ref))  # same layout (rclpy leaves padding uninitialised)


@pytest.mark.ros
def test_shared_subscription_takes_each_sample_once_for_every_reader(ros_domain: int) -> None:
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        a = rclpy.create_node("shared_a", context=ctx)
        b = rclpy.create_node("shared_b", context=ctx)
        pub_node = rclpy.create_node("shared_pub", context=ctx)
        shared = SharedSubscriptions()
        group = PolledGroup()
        topic = "/vehicle9/mocap/pose"
        views = [shared.subscribe(n, PoseStamped, topic, ros_io.SENSOR_QOS, group, convert=ros_io.pose_cdr_to_ned,
                                  raw=True) for n in (a, b)]
        assert len(list(a.subscriptions)) == 1 and not list(b.subscriptions)  # one subscription for the process
        with pytest.raises(ValueError, match="shared with another"):
            shared.subscribe(b, PoseStamped, topic, ros_io.STATUS_QOS, group, raw=True)
        pub = pub_node.create_publisher(PoseStamped, topic, ros_io.SENSOR_QOS)
        msg = _pose(np.random.default_rng(0), "world")
        deadline = time.monotonic() + 10.0
        now = 1.0
        while not views[0].poll(now):  # discovery: publish until the first sample is taken
            assert time.monotonic() < deadline, "no sample within 10 s"
            pub.publish(msg)
            time.sleep(0.01)
            now += 0.01
        assert views[1].poll(now)  # the sample already taken, new for this reader too
        assert not views[0].poll(now) and not views[1].poll(now)
        for v in views:
            np.testing.assert_array_equal(v.value[0], ros_io.pose_to_ned(msg)[0])
            assert v.has_value and v.t_rx is not None and v.topic == topic
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_shared_subscription_on_simulated_time_takes_once_per_tick(ros_domain: int,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    # Lockstep: every node of a tick polls at the same now; the first poll takes, the others read what it took.
    from bpe_quadrotor_ros.ros.polled import PolledSubscription

    takes: list[float] = []
    real_poll = PolledSubscription.poll

    def counted(self: PolledSubscription[object], now: float) -> bool:
        takes.append(now)
        return real_poll(self, now)

    monkeypatch.setattr(PolledSubscription, "poll", counted)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        nodes = [rclpy.create_node(f"sim_{k}", context=ctx) for k in range(3)]
        pub_node = rclpy.create_node("sim_pub", context=ctx)
        shared = SharedSubscriptions()
        topic = "/vehicle8/mocap/pose"
        views = [shared.subscribe(n, PoseStamped, topic, ros_io.SENSOR_QOS, PolledGroup(), on_system_clock=False,
                                  convert=ros_io.pose_cdr_to_ned, raw=True) for n in nodes]
        pub = pub_node.create_publisher(PoseStamped, topic, ros_io.SENSOR_QOS)
        msg = _pose(np.random.default_rng(1), "world")
        deadline, now = time.monotonic() + 10.0, 0.0
        while not views[0].poll(now):  # discovery: one tick per attempt
            assert time.monotonic() < deadline, "no sample within 10 s"
            pub.publish(msg)
            time.sleep(0.01)
            now += 0.03
        assert views[1].poll(now) and views[2].poll(now)  # the same tick: what the first poll took
        assert takes.count(now) == 1
        pub.publish(msg)
        while not views[2].poll(now + 0.03):  # the next tick: its first poll takes again, in any reader order
            assert time.monotonic() < deadline, "no second sample"
            now += 0.03
        assert views[0].poll(now + 0.03) and views[1].poll(now + 0.03) and takes.count(now + 0.03) == 1
    finally:
        rclpy.try_shutdown(context=ctx)


# Drag and moving air with gusts (the arena conditions) on some rows: the batched step must take each row's force.
_ARENA_AIR: dict[str, object] = {"drag_rotor_xy": 0.18, "drag_rotor_z": 0.36, "drag_frame": (0.004, 0.004, 0.009),
                                 "wind_velocity": (0.3, -0.1, 0.0), "gust_std": (0.15, 0.15, 0.05)}


def _fleet_models(rng: np.random.Generator) -> list[MockModel]:
    """Vehicles that differ in everything the batched step takes per row, one on another integrator, some in the
    arena's moving air."""
    out = []
    for k in range(10):  # >= VECTORISE_FROM: the array path
        prm = MockModelParams(mass=0.3 + 0.03 * k, mass_scale=1.0 + 0.03 * k, thrust_scale=1.0 - 0.02 * k,
                              rate_tau=(0.0, 0.02, 0.05)[k % 3], thrust_tau=(0.0, 0.03)[k % 2],
                              wind=(0.1 * k, -0.05 * k, 0.0) if k % 4 == 3 else (0.0, 0.0, 0.0),
                              floor_z=(0.0, 0.5)[k % 2], integrator="rk4" if k == 6 else "midpoint",
                              **(_ARENA_AIR if k % 3 == 1 else {}))
        out.append(MockModel(prm, np.array([k, -k, prm.floor_z], dtype=float), yaw0=0.3 * k, dt=1 / 250, t0=2.0))
    return out


def _setpoints(t: float, models: list[MockModel], rng: np.random.Generator) -> list[Setpoint]:
    """A mix: idle (parked and not), take-off and hold (position), rate streams with NaN axes, attitude."""
    sps: list[Setpoint] = []
    for k, m in enumerate(models):
        phase = (k + int(t)) % 5
        if phase == 0:
            sps.append(IdleSetpoint())
        elif phase in (1, 2):
            sps.append(PositionSetpoint(np.array([k, -k, m.params.floor_z - 1.5]), 0.2 * k,
                                        -0.5 if phase == 1 else None))
        elif phase == 3:
            rates = rng.normal(0.0, 0.5, 3)
            rates[k % 3] = math.nan
            sps.append(RateSetpoint(rates, m.hover_throttle * rng.uniform(0.95, 1.1)))
        else:
            sps.append(AttitudeSetpoint(geo.rotmat_from_euler_zyx(0.05, -0.05, 0.1 * k), m.hover_throttle))
    return sps


@pytest.mark.unit
def test_fleet_physics_equals_the_per_vehicle_model() -> None:
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    one_by_one, fleet_models = _fleet_models(rng_a), _fleet_models(rng_b)
    fleet = FleetPhysics(fleet_models)
    t = 2.0
    for i in range(500):  # 5 s: parked, take-offs, streams, a catch-up stall and a jump, landings on the floor
        t += 0.2 if i == 250 else 0.01
        if i == 400:
            t += 0.7  # longer than MAX_CATCH_UP_S: the physics time jumps
        sps_a, sps_b = _setpoints(t, one_by_one, rng_a), _setpoints(t, fleet_models, rng_b)
        expected = [m.advance_to(t, sp) for m, sp in zip(one_by_one, sps_a, strict=True)]
        got = fleet.advance_to(t, sps_b)
        for (n_a, skip_a, ev_a), (n_b, skip_b, ev_b) in zip(expected, got, strict=True):
            assert (n_a, ev_a) == (n_b, ev_b)
            assert skip_b == pytest.approx(skip_a, abs=1e-12)
        for a, b in zip(one_by_one, fleet_models, strict=True):
            assert a.t == b.t == t
            for name in ("p", "v", "R", "omega", "thrust"):
                np.testing.assert_array_equal(getattr(b.state, name), getattr(a.state, name),
                                              err_msg=f"{name} at t = {t}")
            assert b.last_thrust_u == a.last_thrust_u
    assert any(not m.on_ground() for m in fleet_models) and any(m.on_ground() for m in fleet_models)


@pytest.mark.unit
def test_fleet_physics_rows_do_not_depend_on_the_fleet() -> None:
    # mock_vehicle steps one vehicle, mock_fleet many: the same vehicle must fly bit for bit the same.
    rng = np.random.default_rng(9)
    models = _fleet_models(rng)
    alone = _fleet_models(np.random.default_rng(9))[2]
    fleet, single = FleetPhysics(models), FleetPhysics([alone])
    t = 2.0
    for _ in range(200):
        t += 0.01
        sps = _setpoints(t, models, rng)
        fleet.advance_to(t, sps)
        single.advance_to(t, [sps[2]])
        for name in ("p", "v", "R", "omega", "thrust"):
            np.testing.assert_array_equal(getattr(alone.state, name), getattr(models[2].state, name))
