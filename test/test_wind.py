"""sim/wind.py: seeded gusts as a function of time; flight/conditions.py: the condition sets fly takes; the fault
relay's model on the caller's clock (flight/fault_model.SimulatedLink, what the lockstep fleet applies)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.errors import ConfigError, InputError
from bpe_quadrotor_ros.flight.conditions import conditions_for
from bpe_quadrotor_ros.flight.fault_model import FaultSpec, SimulatedLink, parse_faults
from bpe_quadrotor_ros.mock.model import MockModelParams
from bpe_quadrotor_ros.sim.wind import Wind, WindParams

pytestmark = pytest.mark.unit

GUSTY = WindParams(mean=(0.3, -0.1, 0.0), gust_std=(0.2, 0.1, 0.05), gust_tau_s=2.0)


def test_gusts_repeat_for_a_seed_at_any_step_and_differ_between_seeds() -> None:
    t = np.linspace(0.0, 60.0, 6001)
    a = Wind(GUSTY, (0, 2, 1)).velocity_many(t)
    b = Wind(GUSTY, (0, 2, 1))
    np.testing.assert_array_equal(a[1234], b.velocity(float(t[1234])))  # one time or many: the same numbers
    np.testing.assert_allclose(a[::7], b.velocity_many(t[::7]), atol=1e-15)  # any step
    c = Wind(GUSTY, (0, 3, 1)).velocity_many(t)
    assert np.abs(a - c).max() > 0.1  # another vehicle, other gusts
    still = Wind(WindParams(mean=(1.0, 0.0, 0.0)), 0)
    np.testing.assert_array_equal(still.velocity(12.0), [1.0, 0.0, 0.0])
    assert not WindParams().active and GUSTY.active and WindParams(mean=(0.0, 0.3, 0.4)).speed == pytest.approx(0.5)


def test_gust_statistics_match_the_first_order_spectrum() -> None:
    """Over 2000 s (1000 correlation times) the mean, the standard deviation per axis and the autocorrelation at one
    correlation time (exp(-1) = 0.37 for the exponential; the frequency cut-off takes a little off the variance)
    come out as specified."""
    dt = 0.05
    t = np.arange(0.0, 2000.0, dt)
    w = Wind(GUSTY, 5).velocity_many(t)
    np.testing.assert_allclose(w.mean(axis=0), GUSTY.mean, atol=0.03)
    np.testing.assert_allclose(w.std(axis=0), GUSTY.gust_std, rtol=0.12)
    g = w[:, 0] - w[:, 0].mean()
    lag = round(GUSTY.gust_tau_s / dt)
    rho = float(np.dot(g[:-lag], g[lag:]) / np.dot(g, g))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.12)
    assert float(np.dot(g[:-1], g[1:]) / np.dot(g, g)) > 0.95  # smooth from one 50 ms sample to the next


def test_wind_and_drag_parameters_are_checked() -> None:
    with pytest.raises(InputError, match="gust_tau_s"):
        WindParams(gust_tau_s=0.0)
    with pytest.raises(InputError, match="gust_std"):
        WindParams(gust_std=(-0.1, 0.0, 0.0))
    with pytest.raises(InputError, match="drag_frame"):
        MockModelParams(drag_frame=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="rotor_xy"):
        MockModelParams(drag_rotor_xy=-0.1)


def test_conditions_compose_the_arena_and_select_parts() -> None:
    arena = conditions_for("arena", 0.410)
    assert [p.name for p in arena.parts] == ["aero", "wind", "motor", "mocap", "link"]
    mock = dict(arena.mock_items())
    assert mock["drag_rotor_xy"] == pytest.approx(0.1831, abs=1e-4)
    assert mock["thrust_tau"] == 0.03 and mock["mocap_latency_s"] == 0.008
    assert math.hypot(*mock["wind_velocity"][:2]) == pytest.approx(0.3, abs=0.01)  # type: ignore[index]
    faults = parse_faults(arena.link_items())
    assert faults["up"] == faults["down"] == FaultSpec(loss=0.01, delay_s=0.003, jitter_s=0.012)
    model_fields = set(MockModelParams.__dataclass_fields__)
    MockModelParams(**{k: tuple(v) if isinstance(v, list) else v  # type: ignore[arg-type]
                       for k, v in mock.items() if k in model_fields})  # the model takes its values
    assert set(mock) - model_fields == {"mocap_pos_std", "mocap_vel_std", "mocap_latency_s"}  # the motion capture's
    assert all(s.source for p in arena.parts for s in p.sources)  # every value has its source
    part = conditions_for("arena:link,aero", 0.410)
    assert part.name == "arena:aero,link" and [p.name for p in part.parts] == ["aero", "link"]
    assert conditions_for("ideal", 0.410).parts == ()
    assert conditions_for("arena", 0.820).mock_items()[0][1] == pytest.approx(2 * 0.1831, abs=2e-4)  # scales
    for bad in ("windy", "arena:rain", "ideal:aero", "arena:"):
        with pytest.raises(ConfigError):
            conditions_for(bad, 0.410)
    assert conditions_for("arena", 0.410).to_json()["mavlink_faults"] == ["delay_s=0.003,jitter_s=0.012,loss=0.01"]


def test_simulated_link_delays_on_the_callers_clock_and_is_seeded() -> None:
    """10 ms steps (the lockstep fleet's loop), 25 ms delay: a message read at a step is handed over at the first step
    at or after it is due (30 ms later); loss draws as the relay's model does, from the seed."""
    link: SimulatedLink[str] = SimulatedLink({"down": FaultSpec(delay_s=0.025)}, seed=0, vehicle_id=2)
    got: list[tuple[float, str]] = []
    for k in range(10):
        now = 0.01 * k
        got += [(now, m) for m in link.down(now, [f"m{k}"] if k < 3 else [])]
    assert [(round(t, 3), m) for t, m in got] == [(0.03, "m0"), (0.04, "m1"), (0.05, "m2")]
    assert link.up(0.0, [b"x"]) == [b"x"]  # the other direction is clean

    def lost(seed: int) -> list[int]:
        lossy: SimulatedLink[int] = SimulatedLink({"down": FaultSpec(loss=0.3)}, seed=seed, vehicle_id=1)
        out = []
        for k in range(200):
            out += lossy.down(float(k), [k])
        return sorted(set(range(200)) - set(out))

    assert lost(4) == lost(4) and lost(4) != lost(5)
    assert 40 <= len(lost(4)) <= 80
