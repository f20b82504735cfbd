"""Sampled-data effects of the offline simulator (docs/measurements.md, error budget): each one pinned on its own.

Motion-capture rate and latency, control timer jitter, command latency, the vehicle's loop and its order, the mock's
physics (steps of at most dt landing on every loop time, and its old fixed grid), the thrust round trip. With every
effect off the simulator gives today's results bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, LinearThrustCurve
from bpe_quadrotor_ros.control.trajectory import paper_flight, paper_s2
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.mock.model import MockModel, MockModelParams, RateSetpoint
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.simulator import (
    Desired,
    FormationController,
    SimAgent,
    SimOptions,
    SimResult,
    _actuate,
    _Command,
    physics_grid,
    physics_stop_times,
    sampled_events,
    simulate,
    vehicle_clock_phase,
)

pytestmark = pytest.mark.unit

S2_GAINS = Gains(kp=1.9, kd=3.0, n=20.0)
S2_AGENTS = [SimAgent(1, "leader", (), S2_GAINS, 0.42)] + [
    SimAgent(i, "follower", (i - 1,), S2_GAINS, 0.42) for i in (2, 3, 4)
]
F_GAINS = Gains(kp=5.5, kd=5.2, n=5.0, ko=0.4, k_yaw=1.0)
FLIGHT_AGENTS = [
    SimAgent(1, "leader", (), Gains(kp=2.0, kd=3.0, n=5.0, ko=0.0, k_yaw=1.0), 0.41),
    SimAgent(2, "follower", (1,), F_GAINS, 0.41),
    SimAgent(3, "follower", (1, 2), F_GAINS, 0.41),
]
FLIGHT_COLLISION = CollisionParams(r=0.1, eps1=0.5, eps2=0.1)
HELD = SimOptions(duration=5.0, dt=0.004, control_hz=33.0, rate_tau=0.02, position_offset=0.3, velocity_offset=0.0)


def fly(options: SimOptions) -> SimResult:
    return simulate(FLIGHT_AGENTS, paper_flight(), FLIGHT_COLLISION, Limits(), options)


def sums(r: SimResult) -> tuple[float, ...]:
    return float(r.p.sum()), float(r.v.sum()), float(r.R.sum()), float(r.thrust.sum())


# --- effects off: today's results ----------------------------------------------------------------------------------
def test_effects_off_reproduce_todays_results_bit_for_bit() -> None:
    """Sums recorded from the simulator before the effects existed (commit eaa7295)."""
    assert not SimOptions(duration=1.0).sampled
    r = simulate(S2_AGENTS, paper_s2(), CollisionParams(), Limits(), SimOptions(duration=10.0, dt=0.1))
    assert sums(r) == (825.9321141029984, 172.36397380399484, 1210.8303303340754, 1667.4180333363915)
    opts = SimOptions(duration=5.0, dt=0.01, control_hz=33.0, rate_tau=0.02, thrust_tau=0.01)
    r = simulate(S2_AGENTS, paper_s2(), CollisionParams(), Limits(), opts)
    assert sums(r) == (2640.888301802912, 1369.8410452593803, 7919.28255579004, 10953.48878663256)
    assert sums(fly(HELD)) == (-3270.2742662010746, 412.99589928787145, 11642.58193185884, 16429.97816784509)


def test_event_path_without_effects_matches_the_held_path() -> None:
    """A clip no command reaches selects the event-driven path and changes nothing but rounding."""
    ref = fly(HELD)
    ev = fly(replace(HELD, max_rate=1e9))
    at = np.searchsorted(ev.t, ref.t[-1] - 1e-12)
    assert ev.t[at] == pytest.approx(ref.t[-1])
    np.testing.assert_allclose(ev.p[at], ref.p[-1], atol=1e-9)
    np.testing.assert_allclose(ev.v[at], ref.v[-1], atol=1e-8)


def test_effects_need_a_held_command_and_sane_values() -> None:
    with pytest.raises(InputError, match="control_hz"):
        fly(SimOptions(duration=1.0, dt=0.004, mocap_hz=100.0))
    for bad in (
        {"mocap_hz": 0.0},
        {"mocap_latency": -1e-3},
        {"control_jitter": math.nan},
        {"integrator": "heun"},
        {"autopilot_early": True},
        {"vehicle_thrust_curve": ArctanThrustCurve()},
        {"fixed_physics_grid": True, "integrator": "rk4"},
        {"fixed_physics_grid": True, "integrator": "midpoint", "physics_stops": np.array([0.5])},
        {"physics_stops": np.array([[0.5]])},
        {"physics_stops": np.array([math.nan])},
    ):
        with pytest.raises(InputError):
            fly(replace(HELD, duration=0.1, **bad))  # type: ignore[arg-type]


# --- the time line --------------------------------------------------------------------------------------------------
def test_latency_delays_measurements_by_exactly_l() -> None:
    L = 0.0123
    ev = sampled_events(replace(HELD, mocap_latency=L))
    np.testing.assert_allclose(ev.tick, np.arange(len(ev.tick)) / 33.0, rtol=0.0, atol=1e-15)
    late = ev.tick >= L
    np.testing.assert_allclose(ev.measured[late], ev.tick[late] - L, atol=1e-15)
    assert np.all(ev.measured[~late] == 0.0)  # before the first sample the initial state
    np.testing.assert_array_equal(ev.applied, ev.tick)  # no command latency: on the tick


def test_latency_in_closed_loop_the_command_is_the_law_on_the_state_l_earlier() -> None:
    L, D = 0.0075, 0.002
    opts = replace(HELD, duration=1.0, mocap_latency=L, command_latency=D, integrator="rk4")
    res = fly(opts)
    ctrl = FormationController(FLIGHT_AGENTS, FLIGHT_COLLISION, Limits())
    traj = paper_flight()
    for tick in (10 / 33.0, 20 / 33.0):
        k_meas = int(np.argmin(np.abs(res.t - (tick - L))))
        k_app = int(np.argmin(np.abs(res.t - (tick + D))))
        assert res.t[k_meas] == pytest.approx(tick - L, abs=1e-9) and res.t[k_app] == pytest.approx(tick + D, abs=1e-9)
        P, V, A, J = (x[0] for x in traj.sample_many(np.array([tick])))
        pij, vij = ctrl.relative(P, V)
        c = ctrl.command(res.p[k_meas], res.v[k_meas], res.R[k_meas], Desired(P, V, A, J, pij, vij))
        np.testing.assert_allclose(res.thrust[k_app], c.thrust, rtol=1e-12)  # in force from tick + D on
        assert not np.allclose(res.thrust[k_app - 1], c.thrust, rtol=1e-9)  # and not before


def test_mocap_rate_holds_the_newest_sample() -> None:
    phase = 0.0037
    ev = sampled_events(replace(HELD, mocap_hz=100.0, mocap_latency=0.0005, vehicle_clock_phase=phase))
    ok = ev.measured > 0.0
    m = (ev.measured[ok] - phase) / 0.01
    np.testing.assert_allclose(m, np.round(m), atol=1e-9)  # on the capture clock
    assert np.all(ev.measured[ok] + 0.0005 <= ev.tick[ok] + 1e-12)  # available at the tick
    assert np.all(ev.measured[ok] + 0.0005 + 0.01 > ev.tick[ok])  # and the newest one
    age = ev.tick - ev.measured
    assert 0.0005 <= age[5:].min() and age[5:].max() < 0.0105
    assert 0.004 < np.mean(age[5:]) < 0.007  # 33 Hz against 100 Hz: the age sweeps the whole period


def test_clock_phase_is_seeded_and_uniform_over_a_period() -> None:
    a = sampled_events(replace(HELD, mocap_hz=100.0))
    b = sampled_events(replace(HELD, mocap_hz=100.0))
    c = sampled_events(replace(HELD, mocap_hz=100.0, seed=1))
    np.testing.assert_array_equal(a.measured, b.measured)
    assert not np.array_equal(a.measured, c.measured)
    phase = float(np.random.default_rng([0, 1]).uniform(0.0, 0.01))
    np.testing.assert_array_equal(
        a.measured, sampled_events(replace(HELD, mocap_hz=100.0, vehicle_clock_phase=phase)).measured
    )


def test_control_jitter_makes_ticks_late_never_early_seeded() -> None:
    ev = sampled_events(replace(HELD, control_jitter=0.001))
    nominal = np.arange(len(ev.tick)) / 33.0
    late = ev.tick - nominal
    assert np.all(late >= 0.0) and np.all(late < 0.5 / 33.0)
    assert 0.0005 < np.median(late) < 0.0009  # |N(0, 1 ms)|: median 0.67 ms
    again = sampled_events(replace(HELD, control_jitter=0.001))
    np.testing.assert_array_equal(ev.tick, again.tick)
    np.testing.assert_array_equal(ev.measured, ev.tick)  # measured at the (late) tick


def test_command_latency_and_the_vehicle_loop() -> None:
    D, phase = 0.001, 0.0042
    base = replace(HELD, command_latency=D, vehicle_clock_phase=phase)
    np.testing.assert_allclose(sampled_events(base).applied, sampled_events(base).tick + D)
    ev = sampled_events(replace(base, autopilot_hz=100.0))
    j = (ev.applied - phase) / 0.01
    np.testing.assert_allclose(j, np.round(j), atol=1e-9)  # on the vehicle's loop
    assert np.all(ev.applied >= ev.tick + D - 1e-12) and np.all(ev.applied < ev.tick + D + 0.01)  # the next one
    # the mock: capture and loop on one clock; a command flies from the iteration before the one that took it
    mock = replace(base, autopilot_hz=100.0, mocap_hz=100.0)
    late, early = sampled_events(mock), sampled_events(replace(mock, autopilot_early=True))
    np.testing.assert_allclose(early.applied[1:], late.applied[1:] - 0.01, atol=1e-12)
    assert np.all(early.applied >= early.measured)  # never before the state it was computed from
    cont = sampled_events(replace(base, autopilot_hz=100.0, autopilot_early=True))
    np.testing.assert_allclose(cont.applied, np.maximum(ev.applied - 0.01, cont.measured), rtol=0.0, atol=1e-15)


@pytest.mark.slow
def test_effects_cost_tracking_in_the_expected_direction() -> None:
    """Held 33 Hz on the flight's circles: measuring older states costs tracking; the mock's order flatters it."""

    def rms(o: SimOptions) -> float:
        r = fly(replace(o, duration=8.0))
        m = r.t >= 4.0
        return float(np.sqrt(np.mean(r.position_error[m, 1:] ** 2)))

    base = rms(HELD)
    sampled = rms(replace(HELD, mocap_hz=100.0))
    late = rms(replace(HELD, mocap_hz=100.0, autopilot_hz=100.0))
    early = rms(replace(HELD, mocap_hz=100.0, autopilot_hz=100.0, autopilot_early=True))
    assert base < sampled < late and early < late


# --- the vehicle edge -----------------------------------------------------------------------------------------------
def _cmd(omega: np.ndarray, thrust: np.ndarray) -> _Command:
    n = len(thrust)
    z = np.zeros(n, dtype=bool)
    return _Command(omega, thrust, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(0), z, z, z)


def test_thrust_round_trip_float32_and_rate_clip() -> None:
    curve = ArctanThrustCurve()
    omega = np.array([[0.1 + 1e-12, -30.0, 0.2]])
    c = _cmd(omega, np.array([4.0]))
    w, T = _actuate(c, SimOptions(duration=1.0))
    assert w is omega and T[0] == 4.0  # off: untouched
    w, T = _actuate(c, SimOptions(duration=1.0, thrust_curve=curve))
    assert T[0] == pytest.approx(4.0, rel=1e-12)  # the same curve both ways: a round trip
    w, T = _actuate(c, SimOptions(duration=1.0, thrust_curve=curve, mavlink_float32=True, max_rate=17.0))
    assert w[0, 0] == float(np.float32(0.1)) and w[0, 1] == -17.0
    assert T[0] == pytest.approx(4.0, rel=1e-6) and T[0] != 4.0
    _, T = _actuate(_cmd(omega, np.array([40.0])), SimOptions(duration=1.0, thrust_curve=curve))
    assert T[0] == pytest.approx(curve.thrust(1.0))  # clipped at full throttle
    weak = LinearThrustCurve(hover_throttle=0.5, mass=0.41)
    strong = LinearThrustCurve(hover_throttle=0.4, mass=0.41)
    _, T = _actuate(c, SimOptions(duration=1.0, thrust_curve=weak, vehicle_thrust_curve=strong))
    assert T[0] == pytest.approx(4.0 * 0.5 / 0.4)  # a mismatch: the vehicle's curve gives more


# --- the mock's physics ---------------------------------------------------------------------------------------------
def _maneuver(h: float, method: str, T: float = 1.0) -> vehicle.VehicleState:
    P = vehicle.VehicleParams(mass=0.41, rate_tau=0.02, thrust_tau=0.01)
    x = vehicle.hover_state(np.zeros((1, 3)), 0.41)
    per = round(0.02 / h)  # the command changes every 20 ms, on step boundaries
    for i in range(round(T / h)):
        tc = (i // per) * 0.02
        w = np.array([[math.sin(3.0 * tc), 0.7 * math.cos(2.0 * tc), 0.3]])
        x = vehicle.step(x, w, np.array([0.41 * 9.81 * (1.1 + 0.1 * math.sin(tc))]), h, P, method=method)
    return x


def test_midpoint_step_is_second_order_and_euler_first() -> None:
    ref = _maneuver(0.0005, "rk4")

    def err(h: float, method: str) -> float:
        x = _maneuver(h, method)
        return float(max(np.abs(x.p - ref.p).max(), np.abs(x.v - ref.v).max() * 0.1))

    e4, e2 = err(0.004, "midpoint"), err(0.002, "midpoint")
    assert e4 / e2 > 3.0  # second order: ~4x per halving
    u4, u2 = err(0.004, "euler"), err(0.002, "euler")
    assert 1.6 < u4 / u2 < 2.6  # first order
    assert e4 < u4 / 20.0


def test_the_mock_flies_the_midpoint_step_of_the_shared_model() -> None:
    assert MockModelParams().integrator == "midpoint"
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -2.0]))
    sp = RateSetpoint(np.array([0.3, -0.2, 0.1]), 0.6)
    x = m.state
    for _ in range(10):
        m.step(sp)
        x = vehicle.step(
            x,
            sp.rates.reshape(1, 3),
            np.array([m.params.thrust_curve.thrust(0.6)]),
            m.dt,
            m._vparams,
            method="midpoint",
        )
    np.testing.assert_array_equal(m.p, x.p[0])
    np.testing.assert_array_equal(m.R, x.R[0])


@pytest.mark.slow
def test_mock_physics_in_the_simulator() -> None:
    """integrator='midpoint' at 250 Hz tracks as RK4 does; 'euler' (the mock before the fix) costs millimetres."""

    def rms(o: SimOptions) -> float:
        r = fly(replace(o, duration=8.0))
        m = r.t >= 4.0
        return float(np.sqrt(np.mean(r.position_error[m, 1:] ** 2)))

    for phase in (0.0, 0.001, 0.0063):  # the physics lands on the loop times, whatever their phase
        base = replace(HELD, mocap_hz=100.0, autopilot_hz=100.0, vehicle_clock_phase=phase)
        rk4, mid = rms(base), rms(replace(base, integrator="midpoint"))
        assert mid == pytest.approx(rk4, rel=0.01)
    eul = rms(replace(base, integrator="euler"))
    assert eul > rk4 + 0.002


def test_physics_grid_divides_each_span_in_equal_steps_of_at_most_dt() -> None:
    stops = np.array([0.0, 0.0042, 0.0142, 0.0242, 0.03, 0.0301, 0.05])
    g = physics_grid(stops, 0.004)
    assert np.isin(stops, g).all()  # the stops are grid points, bit for bit
    h = np.diff(g)
    assert h.max() <= 0.004 * (1.0 + 1e-9) and h.min() > 0.0
    # spans 4.2, 10, 10, 5.8, 0.1, 19.9 ms -> 2, 3, 3, 2, 1, 5 equal steps
    idx = np.searchsorted(g, stops)
    assert np.diff(idx).tolist() == [2, 3, 3, 2, 1, 5]
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        np.testing.assert_allclose(h[a:b], h[a], rtol=1e-9)
    with pytest.raises(InputError):
        physics_grid(np.array([0.0, 0.0]), 0.004)


def test_the_simulators_mock_physics_is_the_mocks_steps() -> None:
    """The event path with integrator='midpoint' steps as MockModel.advance_to does (every loop time a stop, the span
    between two in the same equal steps): the steps the mock takes at a 100 Hz loop of phase 6.3 ms are the grid."""
    opts = replace(HELD, duration=0.5, mocap_hz=100.0, autopilot_hz=100.0, vehicle_clock_phase=0.0063,
                   integrator="midpoint", command_latency=0.001)
    ev = sampled_events(opts)
    stops = physics_stop_times(opts, ev)
    loop = 0.0063 + 0.01 * np.arange(50)
    assert np.isin(np.round(loop, 12), np.round(stops, 12)).all() and np.isin(ev.applied[ev.applied < 0.5], stops).all()
    assert np.isin(ev.measured, stops).all()
    grid = physics_grid(stops, opts.dt)
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -2.0]), t0=0.0)
    ends: list[float] = []
    step = m.step

    def logged(sp: object, dt: float | None = None) -> list[str]:
        out = step(sp, dt)  # type: ignore[arg-type]
        ends.append(m.t)
        return out

    m.step = logged  # type: ignore[method-assign]
    sp = RateSetpoint(np.zeros(3), m.hover_throttle)
    for t in stops[1:].tolist():
        m.advance_to(t, sp)
        ends[-1] = m.t  # the last step of a span lands on the stop exactly
    np.testing.assert_allclose(ends, grid[1:], rtol=0.0, atol=1e-15)
    # the run is on that grid, with its samples and commands at their own times
    r = fly(opts)
    np.testing.assert_array_equal(r.t, grid)


def test_physics_stops_are_step_boundaries_and_the_old_fixed_grid() -> None:
    base = replace(HELD, duration=1.0, mocap_hz=100.0, autopilot_hz=100.0, vehicle_clock_phase=0.0,
                   integrator="midpoint")
    extra = np.array([0.1234, 0.5678, 2.0])  # 2.0: after the end, ignored
    with_stops = fly(replace(base, physics_stops=extra))
    assert np.isin(extra[:2], with_stops.t).all() and with_stops.t[-1] == 1.0
    plain = fly(base)
    assert not np.isin(extra[:2], plain.t).any()
    np.testing.assert_allclose(with_stops.p[-1], plain.p[-1], atol=1e-6)  # a stop between events changes rounding
    # the mock before the fix: the fixed grid k dt, every event at the nearest step boundary
    old = fly(replace(base, fixed_physics_grid=True))
    np.testing.assert_allclose(old.t, np.arange(251) * 0.004, atol=1e-12)
    assert np.abs(old.p[-1] - plain.p[-1]).max() > 1e-4  # state and setpoint up to 2 ms off the loop time
    rk = fly(replace(base, integrator="rk4", physics_stops=extra))
    assert np.isin(extra[:2], np.round(rk.t, 12)).all()
    assert vehicle_clock_phase(base) == 0.0
    assert vehicle_clock_phase(replace(base, vehicle_clock_phase=None)) == float(
        np.random.default_rng([0, 1]).uniform(0.0, 0.01))
