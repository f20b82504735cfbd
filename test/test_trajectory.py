"""Desired trajectories: analytic derivatives, the paper's scenarios, the S2 breakpoint, YAML building blocks."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from bpe_quadrotor_ros.config.trajectory_specs import build_formation_trajectory, build_trajectory
from bpe_quadrotor_ros.control.geometry import rot_y
from bpe_quadrotor_ros.control.trajectory import (
    ConstantScalar,
    FormationTrajectory,
    LinearMotion,
    PiecewiseLinearScalar,
    PiecewiseTrajectory,
    Rotation,
    ScaledOffset,
    SinusoidScalar,
    StaticPoint,
    SumTrajectory,
    Trajectory,
    TrajectorySample,
    paper_flight,
    paper_s1,
    paper_s2,
)
from bpe_quadrotor_ros.errors import ConfigError, InputError

pytestmark = pytest.mark.unit

H = 1e-5  # finite-difference step [s]
FD_TOL = 1e-6  # central differences: O(H^2) truncation + O(eps/H) round-off, far below this


def _times_away_from(
    bps: tuple[float, ...], rng: np.random.Generator, lo: float, hi: float, k: int = 200
) -> np.ndarray:
    t = rng.uniform(lo, hi, k)
    for b in bps:
        t = t[np.abs(t - b) > 10 * H]
    assert t.size > k // 2
    return t


def _check_derivatives(tr: Trajectory, t: np.ndarray) -> None:
    p0, v0, a0, j0 = tr.sample_many(t)
    pp, vp, ap, _ = tr.sample_many(t + H)
    pm, vm, am, _ = tr.sample_many(t - H)
    scale = 1.0 + np.max(np.abs(p0))
    np.testing.assert_allclose(v0, (pp - pm) / (2 * H), atol=FD_TOL * scale, err_msg="v vs dp/dt")
    np.testing.assert_allclose(a0, (vp - vm) / (2 * H), atol=FD_TOL * scale, err_msg="a vs dv/dt")
    np.testing.assert_allclose(j0, (ap - am) / (2 * H), atol=FD_TOL * scale, err_msg="j vs da/dt")


SCENARIOS = {"s1": (paper_s1, 82.0), "s2": (paper_s2, 80.0), "flight": (paper_flight, 140.0)}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_scenario_derivatives_match_finite_differences(name: str, rng: np.random.Generator) -> None:
    make, duration = SCENARIOS[name]
    ft = make()
    for agent_id in ft.ids:
        t = _times_away_from(ft.breakpoints, rng, -5.0, duration + 5.0)
        _check_derivatives(ft[agent_id], t)


def _blocks() -> dict[str, Trajectory]:
    pl = PiecewiseLinearScalar([0.0, 2.0, 5.0], [1.0, 3.0, 0.5])
    return {
        "static": StaticPoint([1.0, -2.0, -3.0]),
        "linear": LinearMotion([1.0, 2.0, -1.0], [0.3, -0.2, 0.1]),
        "scaled_sinusoid": ScaledOffset([0.5, -1.0, 2.0], SinusoidScalar(amplitude=0.7, rate=1.3, mean=0.2, phase=0.4)),
        "scaled_piecewise_linear": ScaledOffset([1.0, 0.0, -1.0], pl),
        "rotation": Rotation(axis=[1.0, 2.0, -0.5], offset=[0.3, -1.0, 0.7], rate=0.9, phase=0.3, center=[1, 2, 3]),
        "rotation_scaled": Rotation(
            axis=[0.0, 0.0, 1.0],
            offset=[1.0, 0.0, 0.2],
            rate=-1.7,
            scale=SinusoidScalar(amplitude=0.5, rate=0.8, mean=1),
        ),
        "rotation_pl_scale": Rotation(axis=[0.0, 1.0, 0.0], offset=[0.0, 0.0, 1.0], rate=0.5, scale=pl),
        "sum": SumTrajectory(
            [LinearMotion([0, 0, -1], [0.1, 0.2, 0.0]), Rotation(axis=[0, 0, 1], offset=[1, 0, 0], rate=2.0)]
        ),
        "piecewise_relative": PiecewiseTrajectory(
            [
                (0.0, LinearMotion([0, 0, -1], [1.0, 0, 0])),
                (3.0, Rotation(axis=[0, 0, 1], offset=[3, 0, -1], rate=0.5)),
            ],
            relative=True,
        ),
        "piecewise_absolute": PiecewiseTrajectory(
            [(0.0, StaticPoint([0.0, 0.0, -1.0])), (2.0, LinearMotion([-2.0, 0.0, -1.0], [1.0, 0.0, 0.0]))],
            relative=False,
        ),
    }


@pytest.mark.parametrize("name", sorted(_blocks()))
def test_block_derivatives_match_finite_differences(name: str, rng: np.random.Generator) -> None:
    tr = _blocks()[name]
    _check_derivatives(tr, _times_away_from(tr.breakpoints, rng, -3.0, 10.0))


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_sample_many_equals_sample(name: str, rng: np.random.Generator) -> None:
    make, duration = SCENARIOS[name]
    ft = make()
    t = np.concatenate([rng.uniform(0.0, duration, 20), np.array(ft.breakpoints)])
    P, V, A, J = ft.sample_many(t)
    assert P.shape == (t.size, ft.n, 3)
    for k, tk in enumerate(t):
        p, v, a, j = ft.sample(float(tk))
        np.testing.assert_array_equal(p, P[k])
        np.testing.assert_array_equal(v, V[k])
        np.testing.assert_array_equal(a, A[k])
        np.testing.assert_array_equal(j, J[k])
        for row, agent_id in enumerate(ft.ids):
            s = ft[agent_id].sample(float(tk))
            assert isinstance(s, TrajectorySample)
            np.testing.assert_array_equal(s.p, P[k, row])
            np.testing.assert_array_equal(s.j, J[k, row])


# The fast path may differ from numpy's only where math.sin/cos and np.sin/cos round differently: a few ulp.
FAST_RTOL, FAST_ATOL = 1e-13, 1e-13


def _assert_rows_match(ft: FormationTrajectory, t: float, agent_ids: list[int]) -> None:
    ref = ft.sample(t)
    fast = ft.sample_agents(t, agent_ids)
    rows = [agent_id - 1 for agent_id in agent_ids]
    for q, name in enumerate("pvaj"):
        assert fast[q].shape == (len(agent_ids), 3) and fast[q].dtype == np.float64
        np.testing.assert_allclose(fast[q], ref[q][rows], rtol=FAST_RTOL, atol=FAST_ATOL, err_msg=f"{name} at t={t}")


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_sample_agents_equals_the_rows_of_sample(name: str, rng: np.random.Generator) -> None:
    make, duration = SCENARIOS[name]
    ft = make()
    # random times, every breakpoint (the right-hand limit) and just before it, before the start and after the end
    bps = np.array(ft.breakpoints)
    times = np.concatenate([rng.uniform(-5.0, duration + 20.0, 200), bps, bps - 1e-9])
    for t in times:
        agent_ids = [int(x) for x in rng.choice(ft.ids, size=int(rng.integers(1, ft.n + 1)), replace=False)]
        _assert_rows_match(ft, float(t), agent_ids)
    _assert_rows_match(ft, 7.0, [1, 1, ft.n])  # repeats allowed, order kept


def test_sample_agents_equals_sample_for_every_block(rng: np.random.Generator) -> None:
    blocks = _blocks()
    ft = FormationTrajectory({k + 1: blocks[name] for k, name in enumerate(sorted(blocks))})
    bps = np.array(ft.breakpoints)
    for t in np.concatenate([rng.uniform(-3.0, 10.0, 300), bps, bps - 1e-9]):
        _assert_rows_match(ft, float(t), list(ft.ids))


def test_sample_agents_falls_back_on_eval_for_other_subclasses(rng: np.random.Generator) -> None:
    class Cubic(Trajectory):  # only the vectorised _eval, as a user's block would have
        def _eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            o = np.ones((t.shape[0], 3))
            return (t**3)[:, None] * o, (3 * t**2)[:, None] * o, (6 * t)[:, None] * o, 6.0 * o

        @property
        def breakpoints(self) -> tuple[float, ...]:
            return ()

    class Square(ConstantScalar):  # a scalar without its own eval1
        def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            z = np.zeros_like(t)
            return t * t, 2.0 * t, z + 2.0, z

        def eval1(self, t: float) -> tuple[float, float, float, float]:
            return super(ConstantScalar, self).eval1(t)

    ft = FormationTrajectory({1: Cubic(), 2: ScaledOffset([1.0, -2.0, 0.5], Square(0.0))})
    for t in rng.uniform(-3.0, 3.0, 20):
        _assert_rows_match(ft, float(t), [2, 1])


def test_sample_agents_rejects_bad_time_and_unknown_ids() -> None:
    ft = paper_flight()
    for bad in (float("nan"), float("inf"), "soon"):
        with pytest.raises(InputError, match="t:"):
            ft.sample_agents(bad, [1])  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"agent 4.*known ids \[1, 2, 3\]"):
        ft.sample_agents(1.0, [1, 4])
    p, v, a, j = ft.sample_agents(np.float64(2.5), [])
    assert p.shape == v.shape == a.shape == j.shape == (0, 3)


def test_sample_agents_is_much_faster_than_sample() -> None:
    ft = paper_flight()
    n = 300

    def cost(f: object) -> float:  # best of 3 [s]: the machine is shared
        best = math.inf
        for _ in range(3):
            start = time.perf_counter()
            for k in range(n):
                f(0.03 * k)  # type: ignore[operator]
            best = min(best, time.perf_counter() - start)
        return best

    full = cost(ft.sample)
    fast = cost(lambda t: ft.sample_agents(t, (3, 1, 2)))
    assert fast < 0.5 * full, f"sample_agents {fast / n * 1e6:.1f} us vs sample {full / n * 1e6:.1f} us per call"


def test_s1_matches_the_paper_formula(rng: np.random.Generator) -> None:
    ft = paper_s1()
    assert ft.ids == (1, 2, 3, 4) and ft.breakpoints == ()
    for t in rng.uniform(0.0, 82.0, 10):
        p = ft.sample(float(t))[0]
        s = math.sin(t)
        want = [[1, t / 5, 1], [-1 - 0.75 * s, t / 5, 1 + 0.75 * s], [-1, t / 5, -1], [1, t / 5, -1]]
        np.testing.assert_allclose(p, want, atol=1e-12)
        a = ft.sample(float(t))[2]
        np.testing.assert_allclose(a[1], [0.75 * s, 0.0, -0.75 * s], atol=1e-12)


def _s2_formula(t: float) -> np.ndarray:
    p1 = np.array([0.0, 0.4 * t, 0.0])
    d2 = (1.0 + abs(t - 40.0) / 20.0) * np.array([0.0, 0.0, 1.0])
    ds = [d2, rot_y(-2 * math.pi / 3) @ d2, rot_y(-4 * math.pi / 3) @ d2]
    return np.array([p1] + [p1 + rot_y(t / 2) @ d for d in ds])


def test_s2_matches_the_paper_formula(rng: np.random.Generator) -> None:
    ft = paper_s2()
    for t in np.concatenate([rng.uniform(-10.0, 90.0, 20), [0.0, 40.0, 80.0]]):
        np.testing.assert_allclose(ft.sample(float(t))[0], _s2_formula(float(t)), atol=1e-12)


def test_s2_breakpoint_velocity_jump_and_right_hand_limit() -> None:
    ft = paper_s2()
    assert ft.breakpoints == (40.0,)
    eps = 1e-9
    _, v_left, _, _ = ft.sample(40.0 - eps)
    p_at, v_at, _, _ = ft.sample(40.0)
    _, v_right, _, _ = ft.sample(40.0 + eps)
    jump = np.linalg.norm(v_right - v_left, axis=1)
    # d/dt of the radius 1 + |t-40|/20 goes from -1/20 to +1/20: |dv| = 2/20 = 0.1 m/s for agents 2..4.
    np.testing.assert_allclose(jump, [0.0, 0.1, 0.1, 0.1], atol=1e-7)
    np.testing.assert_allclose(v_at, v_right, atol=1e-8)  # right-hand limit
    # the one-sided analytic velocities agree with one-sided finite differences
    np.testing.assert_allclose(v_at, (ft.sample(40.0 + 2e-5)[0] - p_at) / 2e-5, atol=1e-5)
    np.testing.assert_allclose(v_left, (p_at - ft.sample(40.0 - 2e-5)[0]) / 2e-5, atol=1e-5)


def test_s2_desired_distances_are_smallest_at_40() -> None:
    ft = paper_s2()
    t = np.linspace(0.0, 80.0, 801)
    p = ft.sample_many(t)[0]
    edges = [(1, 0), (2, 1), (3, 2)]  # N_i = {i - 1} (rows 0-based)
    d = np.stack([np.linalg.norm(p[:, j] - p[:, i], axis=1) for i, j in edges], axis=1)
    k40 = int(np.argmin(np.abs(t - 40.0)))
    assert np.all(np.argmin(d, axis=0) == k40)
    np.testing.assert_allclose(d[k40, 0], 1.0, atol=1e-12)  # |d_2| = 1 at t = 40
    np.testing.assert_allclose(d[0, 0], 3.0, atol=1e-12)
    # a rotating, rescaled equilateral triangle: |p_3 - p_2| = sqrt(3) |d_2|
    np.testing.assert_allclose(d[k40, 1], math.sqrt(3.0), atol=1e-12)


def _flight_formula(t: float) -> np.ndarray:
    w = 2 * math.pi * 0.25
    tc = min(max(t, 0.0), 130.0)
    out = [[0.0, 0.0, -1.0 - 1.1 * tc / 130.0]]
    z = float(np.interp(tc, [0, 30, 80, 130], [-0.5, -0.5, -1.25, -2.0]))
    for i in (1, 2):
        amp = float(np.interp(tc, [0, 30, 80, 130], [0.75 * i, 0.75 * i, 0.25 * i, 0.75 * i]))
        out.append([amp * math.sin(w * t - i * math.pi / 2), amp * math.cos(w * t - i * math.pi / 2), z])
    return np.array(out)


def test_flight_matches_the_published_formula(rng: np.random.Generator) -> None:
    ft = paper_flight()
    assert ft.ids == (1, 2, 3)
    assert ft.breakpoints == (0.0, 30.0, 80.0, 130.0)
    for t in np.concatenate([rng.uniform(-5.0, 150.0, 30), [0.0, 30.0, 80.0, 130.0, 200.0]]):
        np.testing.assert_allclose(ft.sample(float(t))[0], _flight_formula(float(t)), atol=1e-12)


def test_flight_holds_end_values_and_velocity_jumps_at_amplitude_knots() -> None:
    ft = paper_flight()
    p = ft.sample_many(np.array([130.0, 150.0, 500.0]))[0]
    np.testing.assert_allclose(p[:, :, 2], [[-2.1, -2.0, -2.0]] * 3, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(p[:, 2, :2], axis=1), 1.5, atol=1e-12)  # A_2 back to 1.5 m
    for tb in (30.0, 80.0):
        v_left = ft.sample(tb - 1e-9)[1]
        v_right = ft.sample(tb)[1]
        assert np.linalg.norm(v_right[2] - v_left[2]) > 1e-3  # amplitude slope changes: v* jumps
        np.testing.assert_allclose(v_right[0], v_left[0], atol=1e-9)  # the leader's z is linear through 30, 80


def test_formation_rows_follow_ids_whatever_the_insertion_order() -> None:
    trajs = {3: StaticPoint([3.0, 0.0, 0.0]), 1: StaticPoint([1.0, 0.0, 0.0]), 2: StaticPoint([2.0, 0.0, 0.0])}
    ft = FormationTrajectory(trajs)
    assert ft.ids == (1, 2, 3) and len(ft) == 3 and list(ft) == [1, 2, 3] and 2 in ft and 4 not in ft
    np.testing.assert_array_equal(ft.sample(0.0)[0][:, 0], [1.0, 2.0, 3.0])
    P = ft.sample_many(np.array([0.0, 1.0]))[0]
    assert P.shape == (2, 3, 3)
    np.testing.assert_array_equal(P[1, :, 0], [1.0, 2.0, 3.0])
    assert ft[3] is trajs[3]
    with pytest.raises(InputError, match=r"known ids \[1, 2, 3\]"):
        ft[4]


def test_formation_ids_must_be_one_to_n() -> None:
    with pytest.raises(InputError, match="1..n"):
        FormationTrajectory({1: StaticPoint([0, 0, 0]), 3: StaticPoint([0, 0, 0])})


def test_breakpoints_are_the_union_and_piecewise_shifts_them() -> None:
    pl = PiecewiseLinearScalar([1.0, 2.0], [1.0, 2.0])  # hold: kinks at 1 and 2
    assert pl.breakpoints == (1.0, 2.0)
    assert PiecewiseLinearScalar([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], extrapolate="linear").breakpoints == ()
    seg = PiecewiseTrajectory(
        [(0.0, StaticPoint([1.0, 0.0, 0.0])), (10.0, ScaledOffset([1.0, 0.0, 0.0], pl))], relative=True
    )
    assert seg.breakpoints == (10.0, 11.0, 12.0)
    ft = FormationTrajectory({1: seg, 2: ScaledOffset([0, 0, 1], PiecewiseLinearScalar([5.0, 6.0], [0.0, 1.0]))})
    assert ft.breakpoints == (5.0, 6.0, 10.0, 11.0, 12.0)


def test_piecewise_rejects_a_position_jump() -> None:
    with pytest.raises(InputError, match=r"segments\[1\].*jumps by 1 m at t = 2"):
        PiecewiseTrajectory([(0.0, StaticPoint([0, 0, 0])), (2.0, StaticPoint([1, 0, 0]))])


def test_rotation_radius_starts_north_and_stays_on_the_circle() -> None:
    np.testing.assert_allclose(Rotation.offset_for_radius([0, 0, 1], 2.0), [2.0, 0.0, 0.0])
    np.testing.assert_allclose(Rotation.offset_for_radius([1, 0, 0], 2.0), [0.0, 2.0, 0.0])
    tr = build_trajectory(
        {"type": "rotation", "axis": [0, 0, 1], "radius": 2.0, "rate": 1.0, "center": [0, 0, -1]}, "w"
    )
    p = tr.sample_many(np.linspace(0.0, 7.0, 50))[0]
    np.testing.assert_allclose(np.linalg.norm(p[:, :2], axis=1), 2.0, atol=1e-12)
    np.testing.assert_allclose(p[:, 2], -1.0)
    # right-hand about +z (down): north turns towards east
    assert tr.sample(0.1).p[1] > 0.0


def test_yaml_blocks_rebuild_s2_exactly(rng: np.random.Generator) -> None:
    leader = {"type": "linear", "start": [0, 0, 0], "velocity": [0, 0.4, 0]}
    scale = {"type": "piecewise_linear", "times": [0, 40, 80], "values": [3, 1, 3], "extrapolate": "linear"}
    agents = {1: leader}
    for i, phase in ((2, 0.0), (3, -2 * math.pi / 3), (4, -4 * math.pi / 3)):
        rot = {"type": "rotation", "axis": [0, 1, 0], "offset": [0, 0, 1], "rate": 0.5, "phase": phase, "scale": scale}
        agents[i] = {"type": "sum", "terms": [leader, rot]}
    ft = build_formation_trajectory({"agents": agents}, "x.yaml: trajectory")
    ref = paper_s2()
    assert ft.breakpoints == ref.breakpoints
    t = rng.uniform(0.0, 80.0, 100)
    for mine, theirs in zip(ft.sample_many(t), ref.sample_many(t), strict=False):
        np.testing.assert_allclose(mine, theirs, atol=1e-12)


def test_yaml_scalars_and_piecewise_block() -> None:
    spec = {
        "type": "piecewise",
        "time": "absolute",
        "segments": [
            {"start": 0.0, "block": {"type": "static", "point": [0, 0, -1]}},
            {"start": 5, "block": {"type": "scaled", "offset": [0, 0, -1], "scale": {"type": "constant", "value": 1}}},
            {
                "start": 6.0,
                "block": {
                    "type": "scaled",
                    "offset": [0, 0, -1],
                    "scale": {"type": "sinusoid", "amplitude": 0.5, "rate": 1.0, "mean": 1.0, "phase": -6.0},
                },
            },
        ],
    }
    tr = build_trajectory(spec, "f: trajectory.agents.1")
    assert tr.breakpoints == (5.0, 6.0)
    s = tr.sample(6.0 + math.pi / 2)
    # absolute time: s = 1 + 0.5 sin(t - 6) = 1.5 at t = 6 + pi/2 (relative time would give 1 + 0.5 sin(pi/2 - 6))
    np.testing.assert_allclose(s.p, [0.0, 0.0, -1.5], atol=1e-12)
    assert isinstance(build_trajectory({"type": "scaled", "offset": [1, 0, 0], "scale": 2}, "w"), ScaledOffset)
    assert ConstantScalar(2.0).breakpoints == ()


@pytest.mark.parametrize(
    ("spec", "pattern"),
    [
        (
            {"scenario": "paper_s3"},
            r"f\.yaml: trajectory\.scenario: unknown scenario 'paper_s3'.*paper_s1, paper_s2, paper_flight",
        ),
        ({"scenario": "paper_s1", "agents": {}}, r"trajectory: give exactly one of 'scenario'"),
        ({"scenaro": "paper_s1"}, r"trajectory\.scenaro: unknown key \(did you mean 'scenario'\?\)"),
        ({"agents": {1: {"type": "spiral"}}}, r"trajectory\.agents\.1\.type: unknown value 'spiral'"),
        ({"agents": {1: {"point": [0, 0, 0]}}}, r"trajectory\.agents\.1\.type: required key is missing"),
        (
            {"agents": {1: {"type": "static", "pont": [0, 0, 0]}}},
            r"agents\.1\.pont: unknown key \(did you mean 'point'\?\)",
        ),
        ({"agents": {1: {"type": "static"}}}, r"agents\.1\.point: required key is missing"),
        ({"agents": {1: {"type": "static", "point": [0, 0]}}}, r"agents\.1\.point: expected 3 numbers, got 2"),
        ({"agents": {1: {"type": "static", "point": [0, True, 0]}}}, r"agents\.1\.point\[1\]: expected a number"),
        ({"agents": {1: {"type": "static", "point": [0, float("nan"), 0]}}}, r"agents\.1\.point\[1\]: must be finite"),
        (
            {"agents": {1: {"type": "linear", "start": [0, 0, 0], "velocity": "fast"}}},
            r"agents\.1\.velocity: expected a list",
        ),
        (
            {"agents": {1: {"type": "rotation", "axis": [0, 0, 1], "rate": 1.0, "radius": 1.0, "offset": [1, 0, 0]}}},
            r"agents\.1: give exactly one of 'offset' or 'radius'",
        ),
        (
            {"agents": {1: {"type": "rotation", "axis": [0, 0, 0], "rate": 1.0, "offset": [1, 0, 0]}}},
            r"agents\.1: axis: must be non-zero",
        ),
        (
            {
                "agents": {
                    1: {
                        "type": "scaled",
                        "offset": [1, 0, 0],
                        "scale": {"type": "piecewise_linear", "times": [1, 0], "values": [0, 1]},
                    }
                }
            },
            r"agents\.1\.scale: times: must increase strictly",
        ),
        (
            {
                "agents": {
                    1: {
                        "type": "scaled",
                        "offset": [1, 0, 0],
                        "scale": {"type": "sinusoid", "amplitude": 1, "rate": 1, "phse": 0},
                    }
                }
            },
            r"agents\.1\.scale\.phse: unknown key \(did you mean 'phase'\?\)",
        ),
        ({"agents": {1: {"type": "sum", "terms": []}}}, r"agents\.1\.terms: expected a non-empty list"),
        (
            {
                "agents": {
                    1: {
                        "type": "piecewise",
                        "segments": [
                            {"start": 0, "block": {"type": "static", "point": [0, 0, 0]}},
                            {"start": 1, "block": {"type": "static", "point": [1, 0, 0]}},
                        ],
                    }
                }
            },
            r"agents\.1: segments\[1\]: the desired position jumps",
        ),
        (
            {"agents": {1: {"type": "static", "point": [0, 0, 0]}, 3: {"type": "static", "point": [0, 0, 0]}}},
            r"ids must be exactly 1..n",
        ),
        ({"agents": {"one": {"type": "static", "point": [0, 0, 0]}}}, r"agent key 'one' is not an integer id"),
        ([1, 2], r"trajectory: expected a mapping"),
    ],
)
def test_bad_specs_raise_config_error_naming_where_and_key(spec: object, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        build_formation_trajectory(spec, "f.yaml: trajectory")  # type: ignore[arg-type]


def test_sample_rejects_non_finite_time() -> None:
    with pytest.raises(InputError, match="t:"):
        paper_s1().sample(float("nan"))
    with pytest.raises(InputError, match="t:"):
        paper_s1().sample_many(np.zeros((2, 2)))


def test_sample_many_is_vectorised_fast_enough() -> None:
    ft = paper_flight()
    t = np.linspace(0.0, 130.0, 13001)
    start = time.perf_counter()
    P = ft.sample_many(t)[0]
    elapsed = time.perf_counter() - start
    assert P.shape == (13001, 3, 3)
    assert elapsed < 0.5, f"sample_many over 1.3e4 times took {elapsed:.3f} s"
