"""Closed-loop convergence of the paper's scenarios in the offline simulator (docs/control.md#claims).

Each scenario runs once per module (module-scoped fixtures): S2 with continuous control (dt = 0.1 s, 80 s), S2 with a
33 Hz held command, S1 for 82 s. Simulation gains k_p 1.9, k_d 3, n 20, mass 0.42 kg; seeded initial offsets.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.trajectory import S2_KINK_S, paper_s1, paper_s2
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.simulator import SimAgent, SimOptions, SimResult, simulate

pytestmark = pytest.mark.unit

MASS = 0.42
GAINS = Gains(kp=1.9, kd=3.0, n=20.0)
S1_NEIGHBOURS = {2: (1,), 3: (2,), 4: (2, 3)}  # docs/control.md#e5: the paper text's N_4 = {2, 3}
S2_NEIGHBOURS = {2: (1,), 3: (2,), 4: (3,)}
FOLLOWERS = slice(1, 4)


def agents(neighbours: Mapping[int, tuple[int, ...]]) -> list[SimAgent]:
    return [SimAgent(1, "leader", (), GAINS, MASS)] + [
        SimAgent(i, "follower", nb, GAINS, MASS) for i, nb in neighbours.items()
    ]


def so3_defect(R: np.ndarray) -> float:
    return float(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max())


def at(res: SimResult, t: float) -> int:
    return int(np.argmin(np.abs(res.t - t)))


@pytest.fixture(scope="module")
def s2() -> SimResult:
    return simulate(agents(S2_NEIGHBOURS), paper_s2(), CollisionParams(), Limits(), SimOptions(duration=80.0, dt=0.1))


@pytest.fixture(scope="module")
def s2_held() -> SimResult:
    opts = SimOptions(duration=80.0, dt=1.0 / 33.0, control_hz=33.0)
    return simulate(agents(S2_NEIGHBOURS), paper_s2(), CollisionParams(), Limits(), opts)


@pytest.fixture(scope="module")
def s1() -> SimResult:
    return simulate(agents(S1_NEIGHBOURS), paper_s1(), CollisionParams(), Limits(), SimOptions(duration=82.0, dt=0.1))


def test_s2_continuous_converges(s2: SimResult) -> None:
    err = s2.position_error
    assert s2.t[-1] == pytest.approx(80.0)
    assert np.all(err[0, FOLLOWERS] > 0.5)  # seeded offsets: 0.76, 0.75, 1.07 m
    assert np.all(err[-1, FOLLOWERS] <= 1e-4)  # measured 2e-6 .. 6e-6 m
    assert np.all(s2.velocity_error[-1, FOLLOWERS] <= 1e-3)
    assert not s2.accel_saturated.any() and not s2.tilt_saturated.any()


def test_s2_held_33hz_converges_to_a_small_bound(s2_held: SimResult) -> None:
    err = s2_held.position_error
    assert np.all(err[0, FOLLOWERS] > 0.5)
    # measured: 2.4e-3, 1.7e-4, 7.5e-4 m at 80 s; at most 4.9e-3 m over the last 20 s (the hold costs accuracy)
    assert np.all(err[-1, FOLLOWERS] < 1e-2)
    assert np.all(err[s2_held.t >= 60.0][:, FOLLOWERS] < 2e-2)


def test_s1_errors_shrink_by_82_s(s1: SimResult) -> None:
    err = s1.position_error
    e20, e82 = err[at(s1, 20.0), FOLLOWERS], err[-1, FOLLOWERS]
    assert s1.t[-1] == pytest.approx(82.0)
    assert np.all(e82 < 0.4 * e20)  # measured ratios 0.08, 0.15, 0.26


def test_s2_converges_faster_than_s1(s1: SimResult, s2: SimResult) -> None:
    # the paper's claim with the same gains and the same seeded initial offsets
    assert np.all(s2.position_error[at(s2, 40.0), FOLLOWERS] < 0.1 * s1.position_error[at(s1, 40.0), FOLLOWERS])


def test_the_leader_tracks_its_trajectory(s1: SimResult, s2: SimResult) -> None:
    assert s2.position_error[:, 0].max() < 1e-6
    assert s1.position_error[:, 0].max() < 1e-6


def test_held_simulator_keeps_r_orthonormal(s2_held: SimResult) -> None:
    assert so3_defect(s2_held.R) < 1e-9
    assert np.linalg.det(s2_held.R) == pytest.approx(np.ones(s2_held.R.shape[:2]), abs=1e-9)


def test_continuous_simulator_keeps_r_orthonormal_at_dt_01(s2: SimResult) -> None:
    assert so3_defect(s2.R) < 1e-9


@pytest.mark.parametrize("omega_dt", [1.0, 2.0])
def test_one_large_step_stays_on_so3(omega_dt: float) -> None:
    x = vehicle.hover_state(np.zeros((1, 3)), MASS)
    omega = np.array([[omega_dt / 0.1, 0.0, 0.0]])
    y = vehicle.step(x, omega, np.array([MASS * 9.81]), 0.1, vehicle.VehicleParams(MASS))
    assert so3_defect(y.R) < 1e-9


def test_small_steps_stay_on_so3() -> None:
    # the same check passes where one Newton step is enough (guards the xfail above from passing for a wrong reason)
    x = vehicle.hover_state(np.zeros((1, 3)), MASS)
    y = vehicle.step(x, np.array([[2.0, 0.0, 0.0]]), np.array([MASS * 9.81]), 0.1, vehicle.VehicleParams(MASS))
    assert so3_defect(y.R) < 1e-9


def test_s2_kink_is_a_step_boundary() -> None:
    # dt = 0.07 s does not divide 40 s, so t = 40 is on the grid only because it is a trajectory breakpoint
    dt = 0.07
    assert abs(S2_KINK_S / dt - round(S2_KINK_S / dt)) > 0.1
    res = simulate(agents(S2_NEIGHBOURS), paper_s2(), CollisionParams(), Limits(), SimOptions(duration=40.3, dt=dt))
    assert S2_KINK_S in res.t
    k = int(np.nonzero(res.t == S2_KINK_S)[0][0])
    assert 0.0 < res.t[k] - res.t[k - 1] <= dt + 1e-12
    assert 0.0 < res.t[k + 1] - res.t[k] <= dt + 1e-12
    # the desired values recorded there are the right-hand limit at the kink: scale 1, growing again
    p_star, v_star, _, _ = paper_s2().sample(S2_KINK_S)
    assert res.p_star[k] == pytest.approx(p_star)
    assert res.v_star[k] == pytest.approx(v_star)


def test_s2_breakpoint_list_contains_the_kink() -> None:
    assert S2_KINK_S in paper_s2().breakpoints


def test_too_long_a_step_for_continuous_control_is_refused() -> None:
    with pytest.raises(InputError, match="dt"):
        simulate(agents(S2_NEIGHBOURS), paper_s2(), CollisionParams(), Limits(), SimOptions(duration=1.0, dt=0.2))
