"""The control law (control/law.py): invariants, the validated one-agent commands against the vectorised primitives
and an independent restatement of docs/control.md, saturation, validation at the edge, the follower's signature, gains.

The errata E1-E4 have their own file (test_control_errata.py); the closed-loop runs are in test_sim_convergence.py.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re

import numpy as np
import pytest

from bpe_quadrotor_ros.control import law
from bpe_quadrotor_ros.control.geometry import E3, GRAVITY, projector, quat_wxyz_to_rotmat, rot_x, rot_z, skew
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.validate import check_array, check_floats
from bpe_quadrotor_ros.errors import InputError

pytestmark = pytest.mark.unit

MASS = 0.42
SIM_GAINS = Gains(kp=1.9, kd=3.0, n=20.0, ko=0.0, k_yaw=1.0)
COLL = CollisionParams()
LIMITS = Limits()


def unit_rows(rng: np.random.Generator, k: int) -> np.ndarray:
    g = rng.normal(size=(k, 3))
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def small_rotation(rng: np.random.Generator, spread: float = 0.2) -> np.ndarray:
    q = np.concatenate([[1.0], spread * rng.normal(size=3)])
    return quat_wxyz_to_rotmat(q)


def spec_body_rates(R: np.ndarray, r3: np.ndarray, T: float, du: np.ndarray, m: float, n: float) -> np.ndarray:
    """docs/control.md#rates written out literally (without yaw term): n [e3]x R^T r3* - (m/T) P(e3) R^T [r3*]x du."""
    return n * skew(E3) @ R.T @ r3 - (m / T) * projector(E3) @ R.T @ skew(r3) @ du


def follower_kwargs(rng: np.random.Generator, k: int = 2, **over: object) -> dict[str, object]:
    g = unit_rows(rng, k)
    kw: dict[str, object] = dict(
        bearings=g,
        rel_velocities=0.3 * rng.normal(size=(k, 3)),
        distances=None,
        R=small_rotation(rng),
        p_ij_star=2.0 * g + 0.3 * rng.normal(size=(k, 3)),
        v_ij_star=0.2 * rng.normal(size=(k, 3)),
        u_star=0.5 * rng.normal(size=3),
        j_star=0.5 * rng.normal(size=3),
        gains=SIM_GAINS,
        mass=MASS,
        collision=COLL,
        limits=LIMITS,
        yaw_ref=0.0,
    )
    kw.update(over)
    return kw


# ------------------------------------------------------------------------------------------------------------------
# Invariants
# ------------------------------------------------------------------------------------------------------------------
def test_projector_apply_matches_the_projector(rng: np.random.Generator) -> None:
    g, x = unit_rows(rng, 20), rng.normal(size=(20, 3))
    out = law.projector_apply(g, x)
    for k in range(20):
        assert out[k] == pytest.approx(projector(g[k]) @ x[k], abs=1e-12)
    assert np.abs(law.projector_apply(g, g)).max() < 1e-12  # P(g) g = 0


def test_bearing_terms_match_the_spec_formula(rng: np.random.Generator) -> None:
    E = 6
    g, ps, vt = unit_rows(rng, E), rng.normal(size=(E, 3)), rng.normal(size=(E, 3))
    kp, kd = rng.uniform(0.5, 3, E), rng.uniform(0.5, 3, E)
    out = law.bearing_terms(g, ps, vt, kp, kd)
    for e in range(E):
        # docs/control.md#follower: -k_p P(g_ij) p_ij* + k_d vt_ij
        assert out[e] == pytest.approx(-kp[e] * projector(g[e]) @ ps[e] + kd[e] * vt[e], abs=1e-12)


def test_bearing_term_is_zero_at_the_exact_formation(rng: np.random.Generator) -> None:
    # g = g* (bearing of p_ij*), v_ij = v_ij*: the follower is where it should be, no correction
    ps = rng.normal(size=(5, 3)) * 3.0
    g = ps / np.linalg.norm(ps, axis=1, keepdims=True)
    out = law.bearing_terms(g, ps, np.zeros((5, 3)), np.full(5, 1.9), np.full(5, 3.0))
    assert np.abs(out).max() < 1e-12
    # and the full follower command returns exactly the feed-forward u*
    kw = follower_kwargs(rng, k=5, bearings=g, p_ij_star=ps)
    kw["rel_velocities"] = kw["v_ij_star"]
    out_cmd = law.follower_command(**kw)  # type: ignore[arg-type]
    assert out_cmd.u_b == pytest.approx(kw["u_star"], abs=1e-12)


def test_bearing_term_is_nonzero_off_formation(rng: np.random.Generator) -> None:
    # the zero above is not vacuous: a bearing off by a small angle gives a correction normal to it
    ps = np.array([[2.0, 0.0, 0.0]])
    g = np.array([[math.cos(0.1), math.sin(0.1), 0.0]])
    out = law.bearing_terms(g, ps, np.zeros((1, 3)), np.array([1.9]), np.array([3.0]))
    assert abs(out[0] @ g[0]) < 1e-12  # the bearing term is normal to the measured bearing
    assert np.linalg.norm(out) > 0.1


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_zero_command_error_at_hover(yaw: float) -> None:
    R = rot_z(yaw)
    z = np.zeros(3)
    out = law.leader_command(
        np.array([1.0, 2.0, -1.0]), z, R, np.array([1.0, 2.0, -1.0]), z, z, z, SIM_GAINS, MASS, LIMITS, yaw_ref=yaw
    )
    assert out.thrust == pytest.approx(MASS * GRAVITY, rel=1e-12)
    assert out.r3_star == pytest.approx(E3, abs=1e-12)
    assert out.omega == pytest.approx(z, abs=1e-12)
    assert not (out.accel_saturated or out.tilt_saturated or out.inside_safety_radius)
    # a follower exactly in formation, level, on a hover trajectory: the same zero command
    g = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    ps = np.array([[0.0, 2.0, 0.0], [1.5, 0.0, 0.0]])
    fo = law.follower_command(
        g,
        np.zeros((2, 3)),
        np.array([2.0, 1.5]),
        R,
        ps,
        np.zeros((2, 3)),
        z,
        z,
        Gains(kp=1.9, kd=3.0, n=20.0, ko=0.4),
        MASS,
        COLL,
        LIMITS,
        yaw_ref=yaw,
    )
    assert fo.thrust == pytest.approx(MASS * GRAVITY, rel=1e-12)
    assert fo.r3_star == pytest.approx(E3, abs=1e-12)
    assert fo.omega == pytest.approx(z, abs=1e-12)
    assert fo.u_c == pytest.approx(z, abs=1e-12)


def test_follower_command_equals_the_vectorised_primitives(rng: np.random.Generator) -> None:
    gains = Gains(kp=1.9, kd=3.0, n=20.0, ko=0.4, k_yaw=0.8)
    for _ in range(20):
        k = int(rng.integers(1, 4))
        yaw_ref = float(rng.uniform(-3, 3))
        kw = follower_kwargs(rng, k=k, gains=gains, distances=rng.uniform(0.2, 0.7, k), yaw_ref=yaw_ref)
        out = law.follower_command(**kw)  # type: ignore[arg-type]
        g, v_ij = np.asarray(kw["bearings"]), np.asarray(kw["rel_velocities"])
        R, u_s, j_s = np.asarray(kw["R"]), np.asarray(kw["u_star"]), np.asarray(kw["j_star"])
        ps, vs = np.asarray(kw["p_ij_star"]), np.asarray(kw["v_ij_star"])
        u_b = u_s + law.bearing_terms(g, ps, v_ij - vs, np.full(k, 1.9), np.full(k, 3.0)).sum(axis=0)
        terms, inside = law.collision_terms(g, v_ij, np.asarray(kw["distances"]), np.full(k, 0.4), COLL)
        u, acc, tilt = law.saturate((u_b + terms.sum(axis=0))[None], LIMITS)
        T, r3 = law.thrust_and_axis(u, np.array([MASS]))
        yaw_err = law.yaw_errors(R[None], np.array([kw["yaw_ref"]]))
        om = law.body_rates(R[None], r3, T, j_s[None], np.array([MASS]), np.array([20.0]), np.array([0.8]), yaw_err)
        assert out.u_b == pytest.approx(u_b, abs=1e-12)
        assert out.u_c == pytest.approx(terms.sum(axis=0), abs=1e-12)
        assert out.u == pytest.approx(u[0], abs=1e-12)
        assert out.thrust == pytest.approx(T[0], rel=1e-12)
        assert out.r3_star == pytest.approx(r3[0], abs=1e-12)
        assert out.omega == pytest.approx(om[0], abs=1e-12)
        assert out.inside_safety_radius == bool(inside.any())
        assert out.min_distance == pytest.approx(float(np.min(np.asarray(kw["distances"]))))
        assert (out.accel_saturated, out.tilt_saturated) == (bool(acc[0]), bool(tilt[0]))
        # and the primitives are the spec: independent restatement of the rate law
        ref = spec_body_rates(R, r3[0], float(T[0]), j_s, MASS, 20.0)
        assert out.omega[:2] == pytest.approx(ref[:2], abs=1e-10)
        assert out.omega[2] == pytest.approx(-0.8 * float(yaw_err[0]), abs=1e-12)


# The one-agent commands compute in plain floats, row by row; the vectorised primitives are the reference. The two
# run the same operations in the same order, so they differ at most where math.cos and np.cos round differently.
FAST_TOL = 1e-13


def _reference_finish(
    u_b: np.ndarray,
    u_c: np.ndarray,
    R: np.ndarray,
    j_s: np.ndarray,
    gains: Gains,
    mass: float,
    limits: Limits,
    yaw_ref: float,
) -> dict[str, object]:
    u, acc, tilt = law.saturate((u_b + u_c)[None], limits)
    T, r3 = law.thrust_and_axis(u, np.array([mass]))
    yaw_err = law.yaw_errors(R[None], np.array([yaw_ref]))
    om = law.body_rates(
        R[None], r3, T, j_s[None], np.array([mass]), np.array([gains.n]), np.array([gains.k_yaw]), yaw_err
    )
    return dict(u=u[0], thrust=float(T[0]), r3_star=r3[0], omega=om[0], acc=bool(acc[0]), tilt=bool(tilt[0]))


def _assert_output_matches(out: law.ControlOutput, ref: dict[str, object], u_b: np.ndarray, u_c: np.ndarray) -> None:
    for name, got, want in (
        ("u_b", out.u_b, u_b),
        ("u_c", out.u_c, u_c),
        ("u", out.u, ref["u"]),
        ("r3_star", out.r3_star, ref["r3_star"]),
        ("omega", out.omega, ref["omega"]),
        ("thrust", out.thrust, ref["thrust"]),
    ):
        np.testing.assert_allclose(got, want, rtol=FAST_TOL, atol=FAST_TOL, err_msg=name)  # type: ignore[call-overload]
    for field in ("u_b", "u_c", "u", "r3_star", "omega"):
        arr = getattr(out, field)
        assert isinstance(arr, np.ndarray) and arr.shape == (3,) and arr.dtype == np.float64, field
    assert isinstance(out.thrust, float)
    assert (out.accel_saturated, out.tilt_saturated) == (ref["acc"], ref["tilt"])


def test_fast_follower_command_equals_the_primitives_on_random_inputs(rng: np.random.Generator) -> None:
    coll = CollisionParams(r=0.1, eps1=0.5, eps2=0.1)
    branches = {"acc": 0, "tilt": 0, "inside": 0, "collision": 0, "none": 0}
    for trial in range(600):
        k = int(rng.integers(1, 5))
        ko = 0.0 if trial % 4 == 0 else float(rng.uniform(0.1, 2.0))
        gains = Gains(
            kp=float(rng.uniform(0.5, 6)),
            kd=float(rng.uniform(1, 6)),
            n=float(rng.uniform(1, 20)),
            ko=ko,
            k_yaw=float(rng.uniform(0, 2)),
        )
        limits = Limits(max_accel=float(rng.uniform(2.0, 25.0)), max_tilt_deg=float(rng.uniform(10.0, 80.0)))
        scale = float(rng.choice([0.1, 1.0, 10.0]))  # small errors, and large ones that saturate
        dist = None if trial % 5 == 0 else rng.uniform(0.0, 1.0, k)  # inside r, in the ramp, beyond eps1
        kw = follower_kwargs(
            rng,
            k=k,
            gains=gains,
            limits=limits,
            collision=coll,
            distances=dist,
            yaw_ref=float(rng.uniform(-7, 7)),
            R=quat_wxyz_to_rotmat(rng.normal(size=4)),
        )
        kw["bearings"] = np.asarray(kw["bearings"]) * rng.uniform(0.5, 3.0, (k, 1))  # re-normalised by the law
        kw["rel_velocities"] = scale * np.asarray(kw["rel_velocities"])
        kw["p_ij_star"] = scale * np.asarray(kw["p_ij_star"])
        kw["u_star"] = scale * np.asarray(kw["u_star"])
        out = law.follower_command(**kw)  # type: ignore[arg-type]

        g = np.asarray(kw["bearings"])
        g = g / np.linalg.norm(g, axis=1, keepdims=True)
        v_ij, ps, vs = (np.asarray(kw[n]) for n in ("rel_velocities", "p_ij_star", "v_ij_star"))
        u_b = np.asarray(kw["u_star"]) + law.bearing_terms(
            g, ps, v_ij - vs, np.full(k, gains.kp), np.full(k, gains.kd)
        ).sum(axis=0)
        u_c, inside = np.zeros(3), False
        if dist is not None and ko > 0.0:
            terms, ins = law.collision_terms(g, v_ij, dist, np.full(k, ko), coll)
            u_c, inside = terms.sum(axis=0), bool(ins.any())
        elif dist is not None:
            inside = bool(np.any(dist <= coll.r))
        R, j_s = np.asarray(kw["R"]), np.asarray(kw["j_star"])
        ref = _reference_finish(u_b, u_c, R, j_s, gains, MASS, limits, float(kw["yaw_ref"]))  # type: ignore[arg-type]
        _assert_output_matches(out, ref, u_b, u_c)
        assert out.inside_safety_radius == inside
        assert out.min_distance == (math.inf if dist is None else float(dist.min()))
        branches["acc"] += out.accel_saturated
        branches["tilt"] += out.tilt_saturated
        branches["inside"] += inside
        branches["collision"] += bool(np.any(u_c != 0.0))
        branches["none"] += not (out.accel_saturated or out.tilt_saturated)
    assert min(branches.values()) >= 20, branches  # every branch was exercised


def test_fast_leader_command_equals_the_reference(rng: np.random.Generator) -> None:
    for _ in range(300):
        gains = Gains(
            kp=float(rng.uniform(0.5, 8)),
            kd=float(rng.uniform(0.5, 8)),
            n=float(rng.uniform(1, 20)),
            k_yaw=float(rng.uniform(0, 2)),
        )
        p, v, ps, vs, us, js = (float(rng.choice([0.1, 1.0, 10.0])) * rng.normal(size=3) for _ in range(6))
        R = quat_wxyz_to_rotmat(rng.normal(size=4))
        yaw_ref = float(rng.uniform(-4, 4))
        out = law.leader_command(p, v, R, ps, vs, us, js, gains, MASS, LIMITS, yaw_ref)
        u_b = us - gains.kp * (p - ps) - gains.kd * (v - vs)
        _assert_output_matches(
            out, _reference_finish(u_b, np.zeros(3), R, js, gains, MASS, LIMITS, yaw_ref), u_b, np.zeros(3)
        )
        assert not out.inside_safety_radius and out.min_distance == math.inf


def test_commands_accept_lists_and_other_dtypes(rng: np.random.Generator) -> None:
    # the fast validation path takes float64 arrays; anything else goes through check_array, with the same result
    kw = follower_kwargs(rng, k=2, distances=np.array([0.3, 0.45]), gains=Gains(kp=1.9, kd=3.0, n=20.0, ko=0.4))
    a = law.follower_command(**kw)  # type: ignore[arg-type]
    as_lists = {n: (np.asarray(x).tolist() if isinstance(x, np.ndarray) else x) for n, x in kw.items()}
    b = law.follower_command(**as_lists)  # type: ignore[arg-type]
    as_f32 = {
        n: (np.asarray(x, dtype=np.float64).astype(">f8") if isinstance(x, np.ndarray) else x) for n, x in kw.items()
    }  # big-endian float64: another dtype object, same values
    c = law.follower_command(**as_f32)  # type: ignore[arg-type]
    for other in (b, c):
        for field in ("u", "u_b", "u_c", "omega", "r3_star"):
            np.testing.assert_array_equal(getattr(a, field), getattr(other, field))
        assert a.thrust == other.thrust


def test_commands_take_an_overflowing_sum_down_the_checked_path(rng: np.random.Generator) -> None:
    # one sum proves a call's arrays finite; finite entries whose sum overflows take the per-argument checks instead
    kw = follower_kwargs(rng, k=2, distances=np.array([0.3, 0.45]), gains=Gains(kp=1.9, kd=3.0, n=20.0, ko=0.4))
    kw["p_ij_star"] = np.array([[1e308, 1e308, 0.0], [0.0, 1.0, 2.0]])
    a = law.follower_command(**kw)  # type: ignore[arg-type]
    b = law.follower_command(**{n: (x.tolist() if isinstance(x, np.ndarray) else x) for n, x in kw.items()})
    for field in ("u", "u_b", "u_c", "omega", "r3_star"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes()
    assert repr((a.thrust, a.min_distance)) == repr((b.thrust, b.min_distance))


def test_command_output_is_the_dataclass(rng: np.random.Generator) -> None:
    out = law.follower_command(**follower_kwargs(rng))  # type: ignore[arg-type]
    names = [f.name for f in dataclasses.fields(law.ControlOutput)]
    assert type(out) is law.ControlOutput and list(vars(out)) == names
    same = law.ControlOutput(**{n: getattr(out, n) for n in names})
    assert repr(same) == repr(out)
    for n in ("omega", "u", "u_b", "u_c", "r3_star"):
        v = getattr(out, n)
        assert v.shape == (3,) and v.dtype == np.float64
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.thrust = 1.0  # type: ignore[misc]


def test_follower_renormalises_bearings(rng: np.random.Generator) -> None:
    kw = follower_kwargs(rng)
    a = law.follower_command(**kw)  # type: ignore[arg-type]
    kw["bearings"] = 3.7 * np.asarray(kw["bearings"])
    b = law.follower_command(**kw)  # type: ignore[arg-type]
    assert a.u == pytest.approx(b.u, abs=1e-12)


def test_body_rates_batch_matches_the_spec(rng: np.random.Generator) -> None:
    n = 8
    R = np.stack([quat_wxyz_to_rotmat(rng.normal(size=4)) for _ in range(n)])
    r3 = unit_rows(rng, n)
    T, du = rng.uniform(2, 6, n), rng.normal(size=(n, 3))
    m, ng = rng.uniform(0.3, 1.0, n), rng.uniform(1, 20, n)
    out = law.body_rates(R, r3, T, du, m, ng, np.zeros(n), np.zeros(n))
    for i in range(n):
        assert out[i] == pytest.approx(spec_body_rates(R[i], r3[i], T[i], du[i], m[i], ng[i]), abs=1e-10)


def test_leader_pd_pulls_towards_the_desired_state() -> None:
    z = np.zeros(3)
    p_star = np.array([0.0, 0.0, -1.0])
    gains = Gains(kp=2.0, kd=3.0, n=5.0)
    # displaced 0.5 m north of p*: pulled back south
    out = law.leader_command(p_star + [0.5, 0, 0], z, np.eye(3), p_star, z, z, z, gains, MASS, LIMITS)
    assert out.u_b == pytest.approx([-1.0, 0.0, 0.0])
    # too low (NED z larger): pulled up (negative z), so the thrust exceeds hover
    out = law.leader_command(p_star + [0, 0, 0.5], z, np.eye(3), p_star, z, z, z, gains, MASS, LIMITS)
    assert out.u_b[2] == pytest.approx(-1.0)
    assert out.thrust > MASS * GRAVITY
    # moving east faster than desired: braked
    out = law.leader_command(p_star, np.array([0.0, 1.0, 0.0]), np.eye(3), p_star, z, z, z, gains, MASS, LIMITS)
    assert out.u_b == pytest.approx([0.0, -3.0, 0.0])
    # the feed-forward is added
    out = law.leader_command(p_star, z, np.eye(3), p_star, z, np.array([0.1, 0.2, 0.3]), z, gains, MASS, LIMITS)
    assert out.u_b == pytest.approx([0.1, 0.2, 0.3])
    assert out.u_c == pytest.approx(z)


def test_leader_pd_converges_on_a_double_integrator() -> None:
    # p'' = u_1 with the leader law drives p to p* (sign check in closed loop)
    z = np.zeros(3)
    p, v = np.array([1.0, -1.0, 0.5]), np.zeros(3)
    gains = Gains(kp=2.0, kd=3.0, n=5.0)
    for _ in range(1000):
        u = law.leader_command(p, v, np.eye(3), z, z, z, z, gains, MASS, LIMITS).u
        p, v = p + 0.01 * v, v + 0.01 * u
    assert np.linalg.norm(p) < 1e-3


def test_relative_desired_is_neighbour_minus_self_in_id_order() -> None:
    ids = (3, 1, 2)  # rows deliberately not in id order
    p_star = np.array([[30.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    v_star = np.array([[0, 3.0, 0], [0, 1.0, 0], [0, 2.0, 0]])
    p_ij, v_ij = law.relative_desired(3, (1, 2), ids, p_star, v_star)
    assert p_ij == pytest.approx(np.array([[-20.0, 0, 0], [-10.0, 0, 0]]))  # p_j* - p_i*, in neighbour order
    assert v_ij == pytest.approx(np.array([[0, -2.0, 0], [0, -1.0, 0]]))
    p_ij, _ = law.relative_desired(2, (3,), ids, p_star, v_star)
    assert p_ij == pytest.approx(np.array([[10.0, 0, 0]]))
    with pytest.raises(InputError, match="7"):
        law.relative_desired(2, (7,), ids, p_star, v_star)


def test_relative_desired_equals_row_differences_on_random_inputs(rng: np.random.Generator) -> None:
    for _ in range(100):
        n = int(rng.integers(2, 7))
        ids = [int(x) for x in rng.permutation(np.arange(1, n + 1))]
        p_star, v_star = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
        i = ids[int(rng.integers(n))]
        nbrs = [int(x) for x in rng.choice([a for a in ids if a != i], size=int(rng.integers(0, n)), replace=False)]
        p_ij, v_ij = law.relative_desired(i, nbrs, ids, p_star, v_star)
        rows, ri = [ids.index(j) for j in nbrs], ids.index(i)
        assert p_ij.shape == v_ij.shape == (len(nbrs), 3)
        np.testing.assert_array_equal(p_ij, p_star[rows] - p_star[ri])
        np.testing.assert_array_equal(v_ij, v_star[rows] - v_star[ri])


@pytest.mark.parametrize(
    ("psi", "psi_ref", "expected_error"),
    [
        (0.3, 0.0, 0.3),
        (-0.3, 0.0, -0.3),
        (3.0, -3.0, 6.0 - 2 * math.pi),  # across pi: the short way, not -6 rad
        (-3.0, 3.0, 2 * math.pi - 6.0),
        (0.5, 0.5 + 4 * math.pi, 0.0),
    ],
)
def test_yaw_hold_term(psi: float, psi_ref: float, expected_error: float) -> None:
    # docs/control.md#yaw: Omega_z = -k_yaw wrap(psi - psi*)
    z = np.zeros(3)
    gains = Gains(kp=1.0, kd=2.0, n=5.0, k_yaw=0.7)
    out = law.leader_command(z, z, rot_z(psi), z, z, z, z, gains, MASS, LIMITS, yaw_ref=psi_ref)
    assert out.omega[2] == pytest.approx(-0.7 * expected_error, abs=1e-9)
    assert out.omega[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    err = law.yaw_errors(rot_z(psi)[None], np.array([psi_ref]))
    assert err[0] == pytest.approx(expected_error, abs=1e-9)


def test_yaw_hold_turns_towards_the_reference() -> None:
    # integrate psi' = Omega_z (level vehicle): psi reaches psi* from across the +-pi seam
    psi, ref = 3.0, -3.0
    gains = Gains(kp=1.0, kd=2.0, n=5.0, k_yaw=1.0)
    z = np.zeros(3)
    for _ in range(500):
        psi += 0.01 * law.leader_command(z, z, rot_z(psi), z, z, z, z, gains, MASS, LIMITS, yaw_ref=ref).omega[2]
    assert math.remainder(psi - ref, 2 * math.pi) == pytest.approx(0.0, abs=0.01)
    assert psi > 3.0  # went through pi, not the long way round through 0


# ------------------------------------------------------------------------------------------------------------------
# Saturation
# ------------------------------------------------------------------------------------------------------------------
def tilt_deg(r3: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(r3 @ E3)))))


def test_saturation_limits_the_acceleration_norm() -> None:
    lim = Limits(max_accel=5.0, max_tilt_deg=80.0)
    u = np.array([[0.0, 0.0, -30.0], [1.0, 1.0, -1.0]])
    us, acc, tilt = law.saturate(u, lim)
    assert np.linalg.norm(us[0]) == pytest.approx(5.0)
    assert us[0] == pytest.approx([0.0, 0.0, -5.0])  # direction kept
    assert acc.tolist() == [True, False] and not tilt.any()
    assert us[1] == pytest.approx(u[1])  # untouched below the limit


def test_saturation_limits_tilt_and_reports_it() -> None:
    lim = Limits(max_accel=100.0, max_tilt_deg=30.0)
    us, acc, tilt = law.saturate(np.array([[20.0, 0.0, 0.0]]), lim)
    _, r3 = law.thrust_and_axis(us, np.array([MASS]))
    assert tilt_deg(r3[0]) == pytest.approx(30.0, abs=1e-9)
    assert tilt[0] and not acc[0]
    # below the limit nothing changes
    us, _, tilt = law.saturate(np.array([[3.0, 0.0, 0.0]]), lim)
    assert not tilt[0] and us[0] == pytest.approx([3.0, 0.0, 0.0])


def test_saturation_keeps_the_thrust_pointing_up() -> None:
    # asking to accelerate downwards faster than gravity would need the rotors to pull: f_z kept >= 0.2 g
    lim = Limits(max_accel=30.0, max_tilt_deg=60.0)
    us, _, tilt = law.saturate(np.array([[0.0, 0.0, 25.0], [5.0, 0.0, 12.0]]), lim)
    fz = GRAVITY - us[:, 2]
    assert fz == pytest.approx([0.2 * GRAVITY] * 2)
    assert tilt.all()
    _, r3 = law.thrust_and_axis(us, np.full(2, MASS))
    assert r3[0] == pytest.approx(E3)
    assert tilt_deg(r3[1]) <= 60.0 + 1e-9


def test_saturation_is_reported_by_the_commands(rng: np.random.Generator) -> None:
    z = np.zeros(3)
    out = law.leader_command(np.array([50.0, 0.0, 0.0]), z, np.eye(3), z, z, z, z, SIM_GAINS, MASS, Limits())
    assert out.accel_saturated and out.tilt_saturated
    assert np.linalg.norm(out.u) <= Limits().max_accel + 1e-9
    assert tilt_deg(out.r3_star) <= Limits().max_tilt_deg + 1e-9
    assert np.linalg.norm(out.u_b) == pytest.approx(1.9 * 50.0)  # the unsaturated term is kept for diagnosis


# ------------------------------------------------------------------------------------------------------------------
# Validation at the edge
# ------------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "bad"),
    [
        ("bearings", np.array([[np.nan, 0.0, 1.0], [0.0, 1.0, 0.0]])),
        ("bearings", np.ones((2, 2))),
        ("rel_velocities", np.array([[np.inf, 0, 0], [0, 0, 0]])),
        ("rel_velocities", np.zeros((3, 3))),
        ("p_ij_star", np.zeros(3)),
        ("v_ij_star", np.full((2, 3), np.nan)),
        ("u_star", np.zeros(2)),
        ("j_star", np.array([0.0, np.nan, 0.0])),
        ("distances", np.array([1.0, np.nan])),
        ("distances", np.array([1.0])),
        ("distances", np.array([1.0, -0.5])),
        ("R", np.eye(4)),
        ("R", np.full((3, 3), np.nan)),
        ("mass", 0.0),
        ("mass", math.nan),
        ("yaw_ref", math.inf),
    ],
)
def test_follower_rejects_bad_input_naming_the_argument(rng: np.random.Generator, name: str, bad: object) -> None:
    kw = follower_kwargs(rng, k=2, distances=np.array([1.0, 1.2]))
    kw[name] = bad
    with pytest.raises(InputError, match=name):
        law.follower_command(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("value", "shape"),
    [
        (np.array([[np.nan, 0.0, 1.0]]), (None, 3)),
        (np.array([np.inf, -np.inf, 0.0]), (3,)),  # inf + -inf: a NaN sum, still caught
        (np.zeros((2, 3)), (3, 3)),
        (np.zeros(3), (None, 3)),
        (np.full((1, 1, 3), np.nan), (1, 1, 3)),  # 3-D: always the full path
        (np.array(math.nan), ()),
        ("abc", (3,)),
        ([1.0, math.nan, 2.0], (3,)),
    ],
)
def test_check_floats_raises_what_check_array_raises(value: object, shape: tuple[int | None, ...]) -> None:
    with pytest.raises(InputError, match="^x: ") as fast:
        check_floats("x", value, shape)
    with pytest.raises(InputError) as full:
        check_array("x", value, shape)
    assert str(fast.value) == str(full.value)


def test_check_floats_returns_the_values_and_survives_an_overflowing_sum(rng: np.random.Generator) -> None:
    for shape in ((3,), (4, 3), (3, 3), (0, 3)):
        x = rng.normal(size=shape)
        assert check_floats("x", x, shape) == x.tolist()
    assert check_floats("x", np.float64(2.5), ()) == 2.5
    big = np.array([[1e308, 1e308, 0.0]])  # finite entries whose sum overflows: the full check decides
    assert check_floats("x", big, (None, 3)) == big.tolist()


def test_follower_rejects_zero_bearing_and_no_neighbour(rng: np.random.Generator) -> None:
    kw = follower_kwargs(rng, k=2)
    kw["bearings"] = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(InputError, match="bearings.*zero"):
        law.follower_command(**kw)  # type: ignore[arg-type]
    kw = follower_kwargs(rng, k=1)
    kw.update(
        bearings=np.zeros((0, 3)),
        rel_velocities=np.zeros((0, 3)),
        p_ij_star=np.zeros((0, 3)),
        v_ij_star=np.zeros((0, 3)),
    )
    with pytest.raises(InputError, match="bearings"):
        law.follower_command(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "R",
    [
        np.diag([1.0, 1.0, -1.0]),  # a reflection: orthogonal, det -1
        2.0 * np.eye(3),  # scaled
        np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # sheared
    ],
)
def test_non_rotation_attitude_is_rejected(rng: np.random.Generator, R: np.ndarray) -> None:
    with pytest.raises(InputError, match="R"):
        law.follower_command(**follower_kwargs(rng, R=R))  # type: ignore[arg-type]
    z = np.zeros(3)
    with pytest.raises(InputError, match="R"):
        law.leader_command(z, z, R, z, z, z, z, SIM_GAINS, MASS, LIMITS)


def test_a_rotation_is_accepted(rng: np.random.Generator) -> None:
    out = law.follower_command(**follower_kwargs(rng, R=rot_x(0.4) @ rot_z(2.0)))  # type: ignore[arg-type]
    assert np.isfinite(out.omega).all() and math.isfinite(out.thrust)


@pytest.mark.parametrize("name", ["p", "v", "p_star", "v_star", "u_star", "j_star"])
def test_leader_rejects_bad_input_naming_the_argument(name: str) -> None:
    z = np.zeros(3)
    kw: dict[str, object] = dict(
        p=z, v=z, R=np.eye(3), p_star=z, v_star=z, u_star=z, j_star=z, gains=SIM_GAINS, mass=MASS, limits=LIMITS
    )
    kw[name] = np.array([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match=f"^{name}:"):
        law.leader_command(**kw)  # type: ignore[arg-type]
    kw[name] = np.zeros(4)
    with pytest.raises(InputError, match=f"^{name}:"):
        law.leader_command(**kw)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------------------------
# The follower cannot see absolute positions
# ------------------------------------------------------------------------------------------------------------------
_POSITION_NAME = re.compile(r"^(p|p_i|p_j|pos|position|positions|p_ned|p_world|x|xyz)$|position")


def absolute_position_parameters(fn: object) -> list[str]:
    return [n for n in inspect.signature(fn).parameters if _POSITION_NAME.search(n)]  # type: ignore[arg-type]


def test_follower_signature_takes_no_absolute_position() -> None:
    # Intent (docs/control.md#follower): a follower's law uses only bearings g_ij, relative velocities v_ij, its own
    # attitude and the desired trajectories; never its own or a neighbour's absolute position (that is what makes the
    # law bearing-based). Distances enter only the optional collision term. Desired *relative* positions are allowed.
    params = list(inspect.signature(law.follower_command).parameters)
    assert absolute_position_parameters(law.follower_command) == []
    assert {"bearings", "rel_velocities", "R", "p_ij_star"} <= set(params)
    # the check is not vacuous: the leader, which does know its position, is caught by it
    assert absolute_position_parameters(law.leader_command) == ["p"]


# ------------------------------------------------------------------------------------------------------------------
# Gain condition
# ------------------------------------------------------------------------------------------------------------------
def test_gain_condition_holds_for_the_simulation_gains() -> None:
    holds, bound = law.gain_condition(1.9, 3.0, 1)
    assert holds
    assert bound == pytest.approx(4.0 - 4.0 / 9.0)


def test_gain_condition_fails_for_the_flight_gains_without_refusing() -> None:
    # docs/control.md#gains: sufficient, not necessary; the paper's flight gains violate it -> a warning, never an error
    holds, bound = law.gain_condition(5.5, 5.2, 1)
    assert not holds
    assert bound == pytest.approx(4.0 - 4.0 / 5.2**2)
    assert bound < 5.5
    Gains(kp=5.5, kd=5.2, n=5.0, ko=0.4)  # still constructible


@pytest.mark.parametrize(("kp", "kd", "n", "holds"), [(1.0, 0.9, 1, False), (0.5, 3.0, 2, True), (2.0, 3.0, 2, False)])
def test_gain_condition_edges(kp: float, kd: float, n: int, holds: bool) -> None:
    assert law.gain_condition(kp, kd, n)[0] is holds
