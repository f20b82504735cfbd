"""Physics of the mock vehicle (numpy only): hover, floor, takeoff, rate lag, NaN axes, clamps, mismatch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.control.geometry import GRAVITY, rotmat_from_euler_zyx
from bpe_quadrotor_ros.control.thrust_curve import LinearThrustCurve
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.mock.model import (
    CLAMP_ALTITUDE,
    AttitudeSetpoint,
    IdleSetpoint,
    MockModel,
    MockModelParams,
    PositionSetpoint,
    RateSetpoint,
    substeps,
)

pytestmark = pytest.mark.unit

DT = 1.0 / 250.0


def run(m: MockModel, sp: object, seconds: float) -> list[str]:
    events: list[str] = []
    for _ in range(round(seconds / DT)):
        events.extend(m.step(sp))  # type: ignore[arg-type]
    return events


def test_hover_thrust_in_the_air_stays_put() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -2.0]))
    m.state.thrust[:] = m.params.mass * GRAVITY
    run(m, RateSetpoint(np.zeros(3), m.hover_throttle), 2.0)
    assert m.p == pytest.approx([0.0, 0.0, -2.0], abs=1e-3)
    assert m.params.thrust_curve.thrust(m.hover_throttle) == pytest.approx(m.params.mass * GRAVITY, rel=1e-9)


def test_rests_on_the_floor_with_idle_and_low_thrust() -> None:
    m = MockModel(MockModelParams(), np.array([1.0, 2.0, 0.0]))
    run(m, IdleSetpoint(), 1.0)
    assert m.p == pytest.approx([1.0, 2.0, 0.0]) and m.on_ground()
    run(m, RateSetpoint(np.array([0.3, 0.0, 0.0]), 0.9 * m.hover_throttle), 1.0)
    assert m.p[2] == pytest.approx(0.0) and m.R[2, 2] == pytest.approx(1.0)  # level, not tipping over the floor


def test_position_controller_takes_off_holds_and_moves() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, 0.0]))
    run(m, PositionSetpoint(np.array([0.0, 0.0, -2.5]), 0.0), 5.0)
    assert m.p == pytest.approx([0.0, 0.0, -2.5], abs=0.1) and not m.on_ground()
    run(m, PositionSetpoint(np.array([2.0, -1.0, -2.5]), 0.5), 6.0)
    assert m.p == pytest.approx([2.0, -1.0, -2.5], abs=0.1)
    assert math.atan2(m.R[1, 0], m.R[0, 0]) == pytest.approx(0.5, abs=0.02)
    run(m, PositionSetpoint(m.p.copy(), 0.5, vz=0.7), 1.5)
    assert m.v[2] == pytest.approx(0.7, abs=0.1)  # descends at the commanded speed
    run(m, PositionSetpoint(m.p.copy(), 0.5, vz=0.7), 4.0)
    assert m.on_ground()


def test_mass_and_thrust_mismatch_is_absorbed_by_the_integrator() -> None:
    m = MockModel(MockModelParams(mass_scale=1.2, thrust_scale=0.9), np.array([0.0, 0.0, 0.0]))
    run(m, PositionSetpoint(np.array([0.0, 0.0, -1.0]), 0.0), 10.0)
    assert m.p[2] == pytest.approx(-1.0, abs=0.05)
    ideal = MockModel(MockModelParams(), np.array([0.0, 0.0, -1.0]))
    assert m.last_thrust_u > ideal.hover_throttle * 1.2  # it needed more thrust than the nominal hover


def test_rate_lag_is_first_order_with_rate_tau() -> None:
    tau = 0.05
    m = MockModel(MockModelParams(rate_tau=tau), np.array([0.0, 0.0, -5.0]))
    n = round(tau / DT)
    run(m, RateSetpoint(np.array([1.0, 0.0, 0.0]), m.hover_throttle), n * DT)
    assert m.omega[0] == pytest.approx(1.0 - math.exp(-n * DT / tau), abs=0.01)  # ~63 % after one time constant
    fast = MockModel(MockModelParams(rate_tau=0.0), np.array([0.0, 0.0, -5.0]))
    fast.step(RateSetpoint(np.array([1.0, 0.0, 0.0]), fast.hover_throttle))
    assert fast.omega[0] == pytest.approx(1.0)


def test_nan_rate_axis_holds_the_current_rate() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -5.0]))
    run(m, RateSetpoint(np.array([0.0, 0.0, 0.8]), m.hover_throttle), 0.5)
    run(m, RateSetpoint(np.array([0.0, 0.0, math.nan]), m.hover_throttle), 0.5)
    assert m.omega[2] == pytest.approx(0.8, abs=1e-3)  # no correction on yaw
    run(m, RateSetpoint(np.array([0.0, 0.0, 0.0]), m.hover_throttle), 0.5)
    assert m.omega[2] == pytest.approx(0.0, abs=1e-3)


def test_attitude_setpoint_is_tracked() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -5.0]))
    R_d = rotmat_from_euler_zyx(0.2, -0.1, 0.4)
    run(m, AttitudeSetpoint(R_d, m.hover_throttle), 1.5)
    assert m.R == pytest.approx(R_d, abs=1e-3)


def test_full_thrust_forever_is_clamped_not_crashed() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, 0.0]))
    events = run(m, RateSetpoint(np.zeros(3), 1.0), 8.0)
    assert CLAMP_ALTITUDE in events
    assert m.height == pytest.approx(100.0) and np.all(np.isfinite(m.p))
    assert float(np.linalg.norm(m.v)) <= 30.0 + 1e-9


def test_wind_pushes_and_fixed_step_catch_up(rng: np.random.Generator) -> None:
    m = MockModel(MockModelParams(wind=(0.41, 0.0, 0.0)), np.array([0.0, 0.0, -5.0]), t0=10.0)
    m.state.thrust[:] = m.params.mass * GRAVITY
    n, skipped, _ = m.advance_to(11.0, RateSetpoint(np.zeros(3), m.hover_throttle), max_steps=1000)
    assert n == 250 and skipped == 0.0 and m.t == 11.0
    assert m.p[0] == pytest.approx(0.5 * 1.0 * 1.0**2, rel=1e-9)  # a = F / m = 1 m/s^2 (exact for the midpoint)
    jitter = rng.uniform(0.0, 0.02, 50).cumsum() + 11.0
    total = 0
    for t in jitter:
        span = float(t) - m.t
        n, skipped, _ = m.advance_to(float(t), IdleSetpoint())
        assert n == substeps(span, DT) == math.ceil(span / DT - 1e-6) and skipped == 0.0
        assert m.t == float(t)  # landed on the call's time, bit for bit
        total += n
    assert total >= round((jitter[-1] - 11.0) / DT)  # no step longer than dt: steps follow time and calls
    assert m.advance_to(m.t, IdleSetpoint()) == (0, 0.0, []) and m.advance_to(m.t - 1.0, IdleSetpoint())[0] == 0
    target = m.t + 5.0
    n, skipped, _ = m.advance_to(target, IdleSetpoint(), max_steps=50)
    assert n == 50 and skipped == pytest.approx(5.0 - 50 * DT) and m.t == target  # bounded catch-up, then a jump


def test_substeps() -> None:
    assert substeps(0.01, 0.004) == 3  # a 10 ms loop at 250 Hz: three steps of 3.33 ms
    assert substeps(0.008, 0.004) == 2 and substeps(0.004, 0.004) == 1 and substeps(0.001, 0.004) == 1
    assert substeps(0.8 - 0.5, 0.004) == 75  # 0.30000000000000004 s: no sliver step for the rounding
    assert substeps(0.3 + 1e-8, 0.004) == 76  # a real 10 ns more is a step more
    assert substeps(0.0, 0.004) == 0 and substeps(-1.0, 0.004) == 0


def _free_fall(t0: float) -> MockModel:
    """A vehicle 50 m up, motors off: it falls at exactly g (no drag), level, from rest at ``t0``."""
    m = MockModel(MockModelParams(), np.array([0.3, -0.2, -50.0]), t0=t0)
    assert not m.parked()
    return m


def test_the_state_after_advance_to_is_the_state_at_that_time(rng: np.random.Generator) -> None:
    """The fix of the mock's stamps: the model lands on every time it is advanced to, whatever the caller's period
    (here 10 ms, 2.5 physics steps, and a jittered loop), so its state is the state at that time; before, it
    stopped within half a step of it (+-2 ms at 250 Hz). Free fall is exact for the midpoint step."""
    for t0, times in ((100.0037, 100.0037 + 0.01 * np.arange(1, 101)),
                      (3.0, 3.0 + rng.uniform(0.0005, 0.0175, 80).cumsum())):
        m = _free_fall(t0)
        for t in times.tolist():
            m.advance_to(t, IdleSetpoint())
            tau = t - t0
            assert m.t == t
            assert m.p[2] == pytest.approx(-50.0 + 0.5 * GRAVITY * tau**2, abs=1e-10)
            assert m.v[2] == pytest.approx(GRAVITY * tau, abs=1e-11)
        assert m.p[:2].tolist() == [0.3, -0.2] and m.R[2, 2] == 1.0


def test_a_setpoint_acts_from_the_time_it_is_given() -> None:
    """advance_to(t1, a) then advance_to(t2, b): b flies exactly from t1 (t1 off the 4 ms step grid of t0)."""
    t0, t1, t2 = 0.0, 0.0153, 0.5
    m = _free_fall(t0)
    u = 1.3 * m.hover_throttle
    a2 = GRAVITY - m.params.thrust_curve.thrust(u) / m.params.mass  # [m/s^2, NED z], level: thrust straight up
    m.advance_to(t1, IdleSetpoint())
    z1, v1 = -50.0 + 0.5 * GRAVITY * t1**2, GRAVITY * t1
    sp = RateSetpoint(np.zeros(3), u)
    for t in np.linspace(t1, t2, 49)[1:].tolist():
        m.advance_to(t, sp)
        tau = t - t1
        assert m.p[2] == pytest.approx(z1 + v1 * tau + 0.5 * a2 * tau**2, abs=1e-10)
        assert m.v[2] == pytest.approx(v1 + a2 * tau, abs=1e-11)


def test_advance_to_is_deterministic() -> None:
    """The same calls give the same states bit for bit (lockstep flights repeat)."""
    times = (np.arange(1, 301) * 10_000_000 * 1e-9).tolist()

    def fly() -> MockModel:
        m = MockModel(MockModelParams(), np.array([0.0, 0.0, -3.0]))
        m.state.thrust[:] = m.params.mass * GRAVITY
        for i, t in enumerate(times):
            m.advance_to(t, RateSetpoint(np.array([0.4 * math.sin(i / 7.0), 0.2, -0.1]), m.hover_throttle))
        return m

    a, b = fly(), fly()
    assert a.t == b.t == times[-1]
    for x, y in zip((a.p, a.v, a.R, a.omega), (b.p, b.v, b.R, b.omega), strict=True):
        np.testing.assert_array_equal(x, y)


def test_parameter_validation() -> None:
    with pytest.raises(InputError, match="mass_scale"):
        MockModelParams(mass_scale=0.0)
    with pytest.raises(InputError, match="rate_tau"):
        MockModelParams(rate_tau=-1.0)
    with pytest.raises(InputError, match="lift"):
        MockModelParams(thrust_curve=LinearThrustCurve(0.9, 0.41), mass=0.41, mass_scale=1.2)


def _full_idle_step(m: MockModel) -> None:
    """One idle step through the integrator, bypassing the parked shortcut."""
    parked = MockModel.parked
    try:
        MockModel.parked = lambda self: False  # type: ignore[method-assign]
        m.step(IdleSetpoint())
    finally:
        MockModel.parked = parked  # type: ignore[method-assign]


@pytest.mark.parametrize("thrust_tau", [0.0, 0.05])
def test_parked_shortcut_equals_the_integrated_step(thrust_tau: float) -> None:
    m = MockModel(MockModelParams(thrust_tau=thrust_tau), np.array([1.0, -2.0, 0.0]), yaw0=0.7)
    assert m.parked()  # boot: on the floor, motors off
    m.state.thrust[:] = 0.5 * m.params.mass * GRAVITY  # spinning down: still parked (cannot lift)
    m.state.v[0, 2] = 0.1
    assert not m.parked()  # moving
    _full_idle_step(m)
    assert m.parked()
    ref = MockModel(MockModelParams(thrust_tau=thrust_tau), np.array([1.0, -2.0, 0.0]), yaw0=0.7)
    ref.state, ref.t = m.state, m.t
    for _ in range(20):
        m.step(IdleSetpoint())  # shortcut
        _full_idle_step(ref)  # the integrator
    assert m.t == pytest.approx(ref.t, abs=1e-12)
    for a, b in zip((m.p, m.v, m.R, m.omega, m.state.thrust), (ref.p, ref.v, ref.R, ref.omega, ref.state.thrust),
                    strict=True):
        assert a == pytest.approx(b, abs=1e-12)
    assert m.state.thrust[0] == (pytest.approx(0.5 * m.params.mass * GRAVITY * math.exp(-21 * DT / thrust_tau))
                                 if thrust_tau else 0.0)
    assert m.last_thrust_u == 0.0 and not m.last_rates_cmd.any()


def test_parked_shortcut_needs_rest_no_wind_and_idle() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, 0.0]))
    run(m, IdleSetpoint(), 0.1)
    assert m.parked()
    run(m, RateSetpoint(np.zeros(3), 1.1 * m.hover_throttle), 0.02)  # lifting off: not parked
    assert not m.parked()
    run(m, IdleSetpoint(), 1.0)
    assert m.parked() and m.p[2] == 0.0
    windy = MockModel(MockModelParams(wind=(0.1, 0.0, 0.0)), np.array([0.0, 0.0, 0.0]))
    run(windy, IdleSetpoint(), 0.1)
    assert not windy.parked()  # a force on a resting vehicle moves it (the integrator decides)


def test_rate_command_holds_nan_axes_and_clips() -> None:
    m = MockModel(MockModelParams(), np.array([0.0, 0.0, -5.0]))
    m.state.omega[0] = [0.1, -0.2, 0.3]
    rates, u = m.command_for(RateSetpoint(np.array([math.nan, 1e6, -1e6]), 1.5), DT)
    assert rates.tolist() == [0.1, math.radians(1000.0), -math.radians(1000.0)] and u == 1.0
    rates, u = m.command_for(RateSetpoint(np.array([0.5, 0.0, math.inf]), math.nan), DT)
    assert rates.tolist() == [0.5, 0.0, 0.3] and u == 0.0
