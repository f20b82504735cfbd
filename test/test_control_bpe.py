"""Bearing persistent excitation (docs/control.md#bpe): the checker and what it predicts.

Without BPE (one neighbour, constant desired bearing) a follower cannot recover its distance: mu = 0 and, in the
simulator, the along-bearing part of its position error stays. With BPE (scenario S2) mu > 0 for every follower and
the same kind of along-bearing offset is removed.
"""

from __future__ import annotations

import numpy as np
import pytest

from bpe_quadrotor_ros.control.bpe import bpe_mu, projector_sum_series
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.trajectory import FormationTrajectory, LinearMotion, StaticPoint, paper_s2
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim.simulator import SimAgent, SimOptions, SimResult, simulate

pytestmark = pytest.mark.unit

MASS = 0.42
GAINS = Gains(kp=1.9, kd=3.0, n=20.0)
S2_NEIGHBOURS = {2: (1,), 3: (2,), 4: (3,)}
# Leader and follower flying east side by side, follower 2 m south of the leader: g_21* = +x (north), constant.
CONSTANT_BEARING = FormationTrajectory(
    {1: LinearMotion([1.0, 0.0, -1.0], [0.0, 0.4, 0.0]), 2: LinearMotion([-1.0, 0.0, -1.0], [0.0, 0.4, 0.0])}
)
G_STAR = np.array([1.0, 0.0, 0.0])
ALONG_OFFSET = 0.5  # initial follower offset along the bearing [m]
NORMAL_OFFSET = np.array([0.0, 0.3, -0.2])  # and normal to it [m]


def sample_positions(traj: FormationTrajectory, t: np.ndarray) -> np.ndarray:
    p, _, _, _ = traj.sample_many(t)
    return p


def test_constant_bearing_with_one_neighbour_is_not_bpe() -> None:
    t = np.arange(0.0, 40.0, 0.1)
    mu = bpe_mu(t, sample_positions(CONSTANT_BEARING, t), CONSTANT_BEARING.ids, {2: (1,)}, window_s=5.0)
    assert mu[2] == pytest.approx(0.0, abs=1e-12)
    # the null direction is the bearing itself: P(g*) g* = 0
    S = projector_sum_series(sample_positions(CONSTANT_BEARING, t), CONSTANT_BEARING.ids, 2, (1,))
    assert np.abs(S @ G_STAR).max() < 1e-12


def test_s2_is_bpe_for_every_follower() -> None:
    traj = paper_s2()
    t = np.arange(0.0, 80.0, 0.1)
    mu = bpe_mu(t, sample_positions(traj, t), traj.ids, S2_NEIGHBOURS, window_s=10.0)
    assert set(mu) == {2, 3, 4}
    for i in (2, 3, 4):
        assert mu[i] > 0.3  # measured 0.404 with a 10 s window
    # over a short window the bearing hardly turns, so its own direction is barely excited (measured mu 0.005)
    short = bpe_mu(t, sample_positions(traj, t), traj.ids, S2_NEIGHBOURS, window_s=0.5)
    assert all(short[i] < mu[i] for i in (2, 3, 4))


def test_two_non_collinear_constant_bearings_are_bpe() -> None:
    # mu measures the projector sum, not just time variation: two fixed, independent bearings suffice
    traj = FormationTrajectory(
        {1: StaticPoint([0.0, 0.0, -1.0]), 2: StaticPoint([1.0, 0.0, -1.0]), 3: StaticPoint([0.0, 1.0, -1.0])}
    )
    t = np.arange(0.0, 10.0, 0.1)
    mu = bpe_mu(t, sample_positions(traj, t), traj.ids, {2: (1,), 3: (1, 2)}, window_s=2.0)
    assert mu[2] == pytest.approx(0.0, abs=1e-12)
    assert mu[3] == pytest.approx(1.0 - np.sqrt(0.5), abs=1e-9)  # smallest eigenvalue of P(g1) + P(g2) at 45 deg


def test_bpe_checker_validates_its_input() -> None:
    t = np.arange(0.0, 5.0, 0.1)
    p = sample_positions(CONSTANT_BEARING, t)
    with pytest.raises(InputError, match="window_s"):
        bpe_mu(t, p, CONSTANT_BEARING.ids, {2: (1,)}, window_s=10.0)
    with pytest.raises(InputError, match="p_star"):
        bpe_mu(t, p[:, :1], CONSTANT_BEARING.ids, {2: (1,)}, window_s=1.0)
    same = FormationTrajectory({1: StaticPoint([0.0, 0.0, 0.0]), 2: StaticPoint([0.0, 0.0, 0.0])})
    with pytest.raises(InputError, match="coincide"):
        bpe_mu(t, sample_positions(same, t), same.ids, {2: (1,)}, window_s=1.0)


@pytest.fixture(scope="module")
def constant_bearing_run() -> SimResult:
    """Follower 2 starts 0.5 m along the bearing (and 0.36 m normal to it) from p2*, at the desired velocity; 40 s."""
    p0, v0, _, _ = CONSTANT_BEARING.sample(0.0)
    p0 = p0.copy()
    p0[1] += ALONG_OFFSET * G_STAR + NORMAL_OFFSET
    agents = [SimAgent(1, "leader", (), GAINS, MASS), SimAgent(2, "follower", (1,), GAINS, MASS)]
    return simulate(
        agents,
        CONSTANT_BEARING,
        CollisionParams(),
        Limits(),
        SimOptions(duration=40.0, dt=0.1, initial_p=p0, initial_v=v0),
    )


def test_without_bpe_the_distance_error_does_not_converge(constant_bearing_run: SimResult) -> None:
    res = constant_bearing_run
    e = res.p[:, 1] - res.p_star[:, 1]
    err = res.position_error[:, 1]
    # the normal part is corrected by the bearing term ...
    assert np.linalg.norm(e[-1] - G_STAR * (e[-1] @ G_STAR)) < 1e-6
    # ... the along-bearing part is not: it stays near its initial value (measured 0.46 m from 0.5 m)
    assert e[-1] @ G_STAR == pytest.approx(ALONG_OFFSET, rel=0.3)
    assert err[-1] > 0.5 * err[0]
    late = err[res.t >= 30.0]
    assert late.max() - late.min() < 1e-3 * late.max()  # settled: no slow convergence either


@pytest.fixture(scope="module")
def s2_along_bearing_run() -> SimResult:
    """S2, every follower starting 0.5 m along its initial desired bearing from p_i*, at the desired velocity."""
    traj = paper_s2()
    p0, v0, _, _ = traj.sample(0.0)
    p0 = p0.copy()
    for i, (j,) in S2_NEIGHBOURS.items():
        d = p0[j - 1] - p0[i - 1]
        p0[i - 1] += ALONG_OFFSET * d / np.linalg.norm(d)
    agents = [SimAgent(1, "leader", (), GAINS, MASS)] + [
        SimAgent(i, "follower", nb, GAINS, MASS) for i, nb in S2_NEIGHBOURS.items()
    ]
    return simulate(
        agents, traj, CollisionParams(), Limits(), SimOptions(duration=80.0, dt=0.1, initial_p=p0, initial_v=v0)
    )


def test_with_bpe_the_same_offset_converges(s2_along_bearing_run: SimResult) -> None:
    err = s2_along_bearing_run.position_error
    assert err[0, 1:] == pytest.approx([ALONG_OFFSET] * 3, rel=1e-9)
    assert np.all(err[-1, 1:] < 1e-3 * ALONG_OFFSET)
