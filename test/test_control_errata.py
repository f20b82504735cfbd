"""Errata E1-E4 of the printed paper (docs/control.md#errata): each test tells the corrected law from the printed one.

Every erratum is shown both ways: the law as implemented passes, and the printed version (re-implemented here or
monkeypatched into the simulator) fails the same check. So each test could fail if law.py regressed to the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from bpe_quadrotor_ros.control import law
from bpe_quadrotor_ros.control.geometry import E3, GRAVITY, projector, skew
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.trajectory import FormationTrajectory, Rotation, paper_s2
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.simulator import SimAgent, SimOptions, SimResult, simulate

pytestmark = pytest.mark.unit

MASS = 0.42
SIM_GAINS = Gains(kp=1.9, kd=3.0, n=20.0)

BearingFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def printed_bearing_terms(
    g: np.ndarray, p_ij_star: np.ndarray, vt_ij: np.ndarray, kp: np.ndarray, kd: np.ndarray
) -> np.ndarray:
    """The paper's printed follower term: ``-k_p P(g) p_ij* - k_d vt_ij`` (E1: the wrong sign)."""
    return -kp[:, None] * law.projector_apply(g, p_ij_star) - kd[:, None] * vt_ij


def rotation_with_axis(r3: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random rotation whose third column (body z in the world) is the unit vector r3."""
    a = rng.normal(size=3)
    x = a - r3 * (a @ r3)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(r3, x), r3])


# ------------------------------------------------------------------------------------------------------------------
# E1: the velocity sign
# ------------------------------------------------------------------------------------------------------------------
def double_integrator_follower(bearing_fn: BearingFn, duration: float, dt: float = 0.01) -> tuple[float, float]:
    """Follower 2 of S2 as a double integrator ``p'' = u`` behind a leader that tracks p1* exactly.

    Returns ``(|e(0)|, |e(end)|)`` with ``e = p_2 - p_2*``; stops early once |e| > 100 m (diverged).
    """
    traj = paper_s2()
    steps = int(round(duration / dt))
    ts = np.arange(2 * steps + 1, dtype=np.float64) * (0.5 * dt)  # RK4 stage times: every half step, sampled once
    P1, V1, _, _ = traj[1].sample_many(ts)
    P2, V2, A2, _ = traj[2].sample_many(ts)
    kp, kd = np.array([SIM_GAINS.kp]), np.array([SIM_GAINS.kd])

    def accel(k: int, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u_2 at half-step index k: leader exactly on p1*, follower state (p, v)."""
        p_ij = P1[k] - p
        g = (p_ij / np.linalg.norm(p_ij))[None]
        vt = (V1[k] - v) - (V1[k] - V2[k])
        out: np.ndarray = A2[k] + bearing_fn(g, (P1[k] - P2[k])[None], vt[None], kp, kd)[0]
        return out

    p, v = P2[0] + np.array([0.4, -0.3, 0.5]), V2[0] + np.array([0.2, 0.0, -0.1])
    e0 = float(np.linalg.norm(p - P2[0]))
    k = 0
    for _ in range(steps):  # RK4 on (p, v)
        a1 = accel(k, p, v)
        p2, v2 = p + 0.5 * dt * v, v + 0.5 * dt * a1
        a2 = accel(k + 1, p2, v2)
        p3, v3 = p + 0.5 * dt * v2, v + 0.5 * dt * a2
        a3 = accel(k + 1, p3, v3)
        p4, v4 = p + dt * v3, v + dt * a3
        a4 = accel(k + 2, p4, v4)
        p = p + dt / 6.0 * (v + 2 * v2 + 2 * v3 + v4)
        v = v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        k += 2
        if np.linalg.norm(p - P2[k]) > 100.0:
            break
    return e0, float(np.linalg.norm(p - P2[k]))


def test_e1_printed_term_is_the_law_with_the_velocity_sign_flipped(rng: np.random.Generator) -> None:
    g = rng.normal(size=(4, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    ps, vt, k = rng.normal(size=(4, 3)), rng.normal(size=(4, 3)), np.full(4, 2.0)
    assert law.bearing_terms(g, ps, np.zeros((4, 3)), k, k) == pytest.approx(printed_bearing_terms(g, ps, 0 * vt, k, k))
    diff = law.bearing_terms(g, ps, vt, k, k) - printed_bearing_terms(g, ps, vt, k, k)
    assert diff == pytest.approx(2.0 * 2.0 * vt)  # corrected: + k_d vt


def test_e1_double_integrator_converges_with_plus_and_diverges_with_the_printed_minus() -> None:
    e0, e_law = double_integrator_follower(law.bearing_terms, duration=30.0)
    assert e_law < 1e-3 * e0  # converges
    e0p, e_printed = double_integrator_follower(printed_bearing_terms, duration=8.0)
    assert e_printed > 20.0 * e0p  # e'' = -k_p P(g) e + k_d e': grows like exp(k_d t)


@pytest.fixture(scope="module")
def s2_pair_result() -> SimResult:
    """Leader + follower 2 of S2 in the full simulator (continuous control), the law as implemented."""
    return _s2_pair(duration=30.0)


def _s2_pair(duration: float) -> SimResult:
    s2 = paper_s2()
    traj = FormationTrajectory({1: s2[1], 2: s2[2]})
    agents = [SimAgent(1, "leader", (), SIM_GAINS, MASS), SimAgent(2, "follower", (1,), SIM_GAINS, MASS)]
    return simulate(agents, traj, CollisionParams(), Limits(), SimOptions(duration=duration, dt=0.05))


def test_e1_simulator_follower_converges_with_the_corrected_sign(s2_pair_result: SimResult) -> None:
    e = s2_pair_result.position_error[:, 1]
    assert e[0] > 0.3
    assert e[-1] < 1e-4


def test_e1_simulator_follower_diverges_with_the_printed_sign(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(law, "bearing_terms", printed_bearing_terms)
    res = _s2_pair(duration=6.0)
    e = res.position_error[:, 1]
    assert e[-1] > 20.0 * e[0]
    assert e[-1] > e[len(e) // 2] > e[0]  # growing, not a transient


# ------------------------------------------------------------------------------------------------------------------
# E2: eps ordering and the collision weight gamma
# ------------------------------------------------------------------------------------------------------------------
EPS1, EPS2 = 0.5, 0.1
GammaFn = Callable[[np.ndarray], np.ndarray]


def c1_defects(gamma_fn: GammaFn, at: float, h: float = 1e-6) -> tuple[float, float]:
    """(value jump, one-sided slope mismatch) of gamma at ``at`` from one-sided finite differences."""
    z = np.array([at - 2 * h, at - h, at, at + h, at + 2 * h])
    f = gamma_fn(z)
    left_value = 2 * f[1] - f[0]  # linear extrapolation from the left
    right_value = 2 * f[3] - f[4]
    left_slope, right_slope = (f[1] - f[0]) / h, (f[4] - f[3]) / h
    return abs(left_value - right_value), abs(left_slope - right_slope)


def law_gamma(z: np.ndarray) -> np.ndarray:
    return law.gamma(z, EPS1, EPS2)


def test_e2_gamma_pieces() -> None:
    far = np.array([EPS1 + 1e-9, 0.6, 1.0, 10.0])
    assert np.all(law_gamma(far) == 0.0)
    near = np.array([1e-3, 0.01, 0.05, EPS2 - 1e-9])
    assert law_gamma(near) == pytest.approx(1.0 / near, rel=1e-12)
    mid = np.linspace(EPS2, EPS1, 41)
    phi = 0.5 - 0.5 * np.cos(np.pi * (mid - EPS1) / (EPS2 - EPS1))
    assert law_gamma(mid) == pytest.approx(phi / mid, abs=1e-12)
    assert law_gamma(np.array([EPS1]))[0] == pytest.approx(0.0, abs=1e-15)
    assert law_gamma(np.array([EPS2]))[0] == pytest.approx(1.0 / EPS2)


@pytest.mark.parametrize("at", [EPS1, EPS2])
def test_e2_gamma_is_continuous_and_c1(at: float) -> None:
    jump, kink = c1_defects(law_gamma, at)
    assert jump < 1e-4
    assert kink < 1e-2  # slopes ~0 at eps1 and -1/eps2^2 = -100 at eps2; FD error ~h * gamma''


def test_e2_gamma_is_nonincreasing_so_the_term_grows_as_the_gap_shrinks() -> None:
    z = np.linspace(1e-3, 1.0, 5000)
    assert np.all(np.diff(law_gamma(z)) <= 1e-12)


def test_e2_the_c1_check_catches_broken_weights() -> None:
    # The printed ordering (eps1 < eps2) taken literally: the weight jumps from 1/z to 0 at a single switch.
    def printed(z: np.ndarray) -> np.ndarray:
        return np.where(z > EPS2, 0.0, 1.0 / z)  # eps1 = 0.1 < eps2 = 0.5 leaves no blending interval

    assert c1_defects(printed, EPS2)[0] > 1.0

    # A linear blend instead of phi: continuous, but kinked at both ends
    def linear_blend(z: np.ndarray) -> np.ndarray:
        s = np.clip((EPS1 - z) / (EPS1 - EPS2), 0.0, 1.0)
        return np.where(z > EPS1, 0.0, s / z)

    assert c1_defects(linear_blend, EPS1)[0] < 1e-4 and c1_defects(linear_blend, EPS1)[1] > 1.0
    assert c1_defects(linear_blend, EPS2)[1] > 1.0


@pytest.mark.parametrize(("eps1", "eps2"), [(0.1, 0.5), (0.3, 0.3), (0.5, 0.0), (0.5, -0.1)])
def test_e2_collision_params_reject_the_printed_ordering(eps1: float, eps2: float) -> None:
    with pytest.raises(InputError, match="E2"):
        CollisionParams(r=0.1, eps1=eps1, eps2=eps2)


def closing_follower(distance: float, closing_speed: float, ko: float = 0.4) -> law.ControlOutput:
    """A follower in formation (bearing term zero) with one neighbour straight north at ``distance``."""
    g = np.array([[1.0, 0.0, 0.0]])
    z = np.zeros(3)
    v_ij = np.array([[-closing_speed, 0.0, 0.0]])  # v_j - v_i: negative along g = closing in
    return law.follower_command(
        g,
        v_ij,
        np.array([distance]),
        np.eye(3),
        distance * g,
        v_ij,
        z,
        z,
        Gains(kp=1.9, kd=3.0, n=20.0, ko=ko),
        MASS,
        CollisionParams(r=0.1, eps1=EPS1, eps2=EPS2),
        Limits(max_accel=1e6, max_tilt_deg=89.0),
    )


def test_e2_closing_in_pushes_away_from_the_neighbour() -> None:
    out = closing_follower(distance=0.3, closing_speed=0.5)
    g = np.array([1.0, 0.0, 0.0])
    assert out.u_c @ g < 0.0  # away from j
    assert np.linalg.norm(np.cross(out.u_c, g)) < 1e-12  # along the bearing
    assert out.u_c[0] == pytest.approx(0.4 * float(law_gamma(np.array([0.2]))[0]) * -0.5)
    assert not out.inside_safety_radius


def test_e2_term_vanishes_beyond_eps1_and_grows_as_the_gap_shrinks() -> None:
    assert closing_follower(distance=0.1 + EPS1 + 0.01, closing_speed=0.5).u_c == pytest.approx(np.zeros(3))
    mags = [np.linalg.norm(closing_follower(d, 0.5).u_c) for d in (0.55, 0.4, 0.3, 0.2, 0.15, 0.12)]
    assert np.all(np.diff(mags) > 0.0)


@pytest.mark.parametrize("distance", [0.1, 0.05, 0.0])
def test_e2_inside_the_safety_radius_stays_finite_and_is_reported(distance: float) -> None:
    out = closing_follower(distance=distance, closing_speed=0.5)
    assert out.inside_safety_radius
    assert np.isfinite(out.u_c).all() and np.isfinite(out.omega).all() and math.isfinite(out.thrust)
    z_floor = CollisionParams().z_floor
    assert out.u_c[0] == pytest.approx(-0.4 * 0.5 / z_floor)  # clamped at z_floor: finite, largest push
    assert out.min_distance == pytest.approx(distance)


def test_e2_inside_is_reported_even_with_the_term_switched_off() -> None:
    out = closing_follower(distance=0.05, closing_speed=0.5, ko=0.0)
    assert out.inside_safety_radius and out.u_c == pytest.approx(np.zeros(3))


# ------------------------------------------------------------------------------------------------------------------
# E3: thrust direction
# ------------------------------------------------------------------------------------------------------------------
def printed_axis(u: np.ndarray) -> np.ndarray:
    """The paper's printed ``r3* = (u - g e3)/|u - g e3|`` (E3)."""
    f = u - GRAVITY * E3
    out: np.ndarray = f / np.linalg.norm(f, axis=-1, keepdims=True)
    return out


def test_e3_hover_thrust_points_up() -> None:
    T, r3 = law.thrust_and_axis(np.zeros((1, 3)), np.array([MASS]))
    assert r3[0] == pytest.approx(E3)  # FRD z down = rotors push up
    assert T[0] == pytest.approx(MASS * GRAVITY)
    # the printed formula gives the opposite axis at hover
    assert printed_axis(np.zeros(3)) == pytest.approx(-E3)
    assert r3[0] @ printed_axis(np.zeros(3)) == pytest.approx(-1.0)


def test_e3_axis_and_thrust_realise_the_commanded_acceleration(rng: np.random.Generator) -> None:
    # With m v' = -T R e3 + m g e3 and R e3 = r3*, the vehicle accelerates at exactly u; the printed axis does not.
    u = rng.normal(size=(20, 3)) * 3.0
    T, r3 = law.thrust_and_axis(u, np.full(20, MASS))
    for k in range(20):
        R = rotation_with_axis(r3[k], rng)
        acc = vehicle.translational_accel(R[None], T[k : k + 1], MASS, None)[0]
        assert acc == pytest.approx(u[k], abs=1e-12)
        R_printed = rotation_with_axis(printed_axis(u[k]), rng)
        acc_printed = vehicle.translational_accel(R_printed[None], T[k : k + 1], MASS, None)[0]
        assert np.linalg.norm(acc_printed - u[k]) > GRAVITY  # e.g. at hover it falls at 2 g


def test_e3_hover_with_the_printed_axis_falls_at_two_g() -> None:
    R_upside_down = rotation_with_axis(-E3, np.random.default_rng(1))
    acc = vehicle.translational_accel(R_upside_down[None], np.array([MASS * GRAVITY]), MASS, None)[0]
    assert acc == pytest.approx(2.0 * GRAVITY * E3)


# ------------------------------------------------------------------------------------------------------------------
# E4: feed-forward sign
# ------------------------------------------------------------------------------------------------------------------
def test_e4_feed_forward_makes_the_body_axis_follow_the_desired_axis(rng: np.random.Generator) -> None:
    # With R e3 = r3* the proportional term vanishes; then d(R e3)/dt = R (Omega x e3) must equal
    # d r3*/dt = -(m/T) P(r3*) du (docs/control.md#e4). The "+" of the paper's MATLAB gives the negative.
    for _ in range(20):
        u, du = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
        T, r3 = law.thrust_and_axis(u, np.array([MASS]))
        R = rotation_with_axis(r3[0], rng)
        om = law.body_rates(R[None], r3, T, du, np.array([MASS]), np.array([2.0]), np.zeros(1), np.zeros(1))[0]
        d_axis = R @ np.cross(om, E3)
        d_r3 = -(MASS / T[0]) * projector(r3[0]) @ du[0]
        assert d_axis == pytest.approx(d_r3, abs=1e-12)
        # the same derivative by finite differences of r3*(u + h du)
        h = 1e-7
        _, r3h = law.thrust_and_axis(u + h * du, np.array([MASS]))
        assert (r3h[0] - r3[0]) / h == pytest.approx(d_r3, abs=1e-5)
        om_plus = law.body_rates(R[None], r3, T, -du, np.array([MASS]), np.array([2.0]), np.zeros(1), np.zeros(1))[0]
        assert R @ np.cross(om_plus, E3) == pytest.approx(-d_r3, abs=1e-12)
    assert skew(E3) @ E3 == pytest.approx(np.zeros(3))


def _circle_attitude_error(variant: str, monkeypatch: pytest.MonkeyPatch) -> float:
    """Mean |R e3 - r3*| of a leader flying a 1 m circle at 1 rad/s with a slow attitude loop (n = 2), t in [5, 10]."""
    orig = law.body_rates

    def no_feed_forward(R: np.ndarray, r3: np.ndarray, T: np.ndarray, du: np.ndarray, *rest: np.ndarray) -> np.ndarray:
        return orig(R, r3, T, np.zeros_like(du), *rest)

    def plus_sign(R: np.ndarray, r3: np.ndarray, T: np.ndarray, du: np.ndarray, *rest: np.ndarray) -> np.ndarray:
        return orig(R, r3, T, -du, *rest)  # the feed-forward is linear in du: this flips its sign

    fn = {"law": orig, "none": no_feed_forward, "plus": plus_sign}[variant]
    monkeypatch.setattr(law, "body_rates", fn)
    try:
        traj = FormationTrajectory({1: Rotation(axis=[0, 0, -1.0], offset=[1.0, 0, 0], rate=1.0, center=[0, 0, -1.0])})
        s0 = traj[1].sample(0.0)
        res = simulate(
            [SimAgent(1, "leader", (), Gains(kp=4.0, kd=4.0, n=2.0), MASS)],
            traj,
            CollisionParams(),
            Limits(),
            SimOptions(duration=10.0, dt=0.05, initial_p=s0.p[None], initial_v=s0.v[None]),
        )
    finally:
        monkeypatch.setattr(law, "body_rates", orig)
    return float(res.attitude_error[res.t >= 5.0, 0].mean())


@pytest.fixture(scope="module")
def e4_errors() -> dict[str, float]:
    mp = pytest.MonkeyPatch()
    try:
        return {v: _circle_attitude_error(v, mp) for v in ("law", "none", "plus")}
    finally:
        mp.undo()


def test_e4_feed_forward_reduces_the_attitude_error_on_a_circle(e4_errors: dict[str, float]) -> None:
    # measured: law 0.0024, none 0.055, plus 0.109
    assert e4_errors["law"] < 0.2 * e4_errors["none"]
    assert e4_errors["law"] < 0.01


def test_e4_the_printed_plus_sign_is_worse_than_no_feed_forward(e4_errors: dict[str, float]) -> None:
    assert e4_errors["plus"] > 1.5 * e4_errors["none"] > 1.5 * e4_errors["law"]
