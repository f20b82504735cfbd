"""The batched (whole-array) path of the law and the vehicle model against the row path tuned for a few vehicles.

The simulator picks the batched path from ``VECTORISE_FROM`` agents on (issue 10: a 48-agent formation). Both must
give the same result to rounding: primitive by primitive on random inputs that hit every branch (saturation, tilt,
collision inside and near the safety radius), and for a whole closed-loop run.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from fakes import load_script

from bpe_quadrotor_ros.analysis.simulate import sim_agents
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control import law
from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx
from bpe_quadrotor_ros.control.params import CollisionParams, Limits
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.simulator import VECTORISE_FROM, FormationController, SimOptions, simulate

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    return load_script(ROOT / "scripts" / "bench_sim.py")


def rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.array([rotmat_from_euler_zyx(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3)) for _ in range(n)])


def test_law_primitives_batched_equal_the_rows(rng: np.random.Generator) -> None:
    n = 200
    g = rng.normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    s, w = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    kp, kd = rng.uniform(0.5, 6.0, n), rng.uniform(1.0, 6.0, n)
    np.testing.assert_allclose(
        law.bearing_terms_batched(g, s, w, kp, kd), law.bearing_terms(g, s, w, kp, kd), rtol=1e-13, atol=1e-13
    )
    # collision: distances inside r, in (r, r + eps2), the cosine ramp, and beyond eps1
    cp = CollisionParams(r=0.1, eps1=0.5, eps2=0.1)
    dist = rng.uniform(0.0, 1.2, n)
    ko = rng.uniform(0.0, 1.0, n)
    a_terms, a_in = law.collision_terms(g, w, dist, ko, cp)
    b_terms, b_in = law.collision_terms_batched(g, w, dist, ko, cp)
    np.testing.assert_allclose(b_terms, a_terms, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(b_in, a_in)
    assert a_in.any() and (~a_in).any() and np.any(a_terms == 0.0) and np.any(a_terms != 0.0)
    # saturation: small, beyond max_accel, too steep, pulling down
    u = rng.normal(scale=12.0, size=(n, 3))
    u[:20, 2] = rng.uniform(9.0, 30.0, 20)  # f_z below 0.2 g
    lim = Limits()
    a_u, a_acc, a_tilt = law.saturate(u, lim)
    b_u, b_acc, b_tilt = law.saturate_batched(u, lim)
    np.testing.assert_allclose(b_u, a_u, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(b_acc, a_acc)
    np.testing.assert_array_equal(b_tilt, a_tilt)
    assert a_acc.any() and (~a_acc).any() and a_tilt.any() and (~a_tilt).any()
    mass = rng.uniform(0.3, 1.5, n)
    T_a, r3_a = law.thrust_and_axis(a_u, mass)
    T_b, r3_b = law.thrust_and_axis_batched(a_u, mass)
    np.testing.assert_allclose(T_b, T_a, rtol=1e-14)
    np.testing.assert_allclose(r3_b, r3_a, rtol=1e-14, atol=1e-15)
    R = rotations(rng, n)
    ref = rng.uniform(-3.0, 3.0, n)
    np.testing.assert_allclose(law.yaw_errors_batched(R, ref), law.yaw_errors(R, ref), rtol=0.0, atol=1e-14)
    ye = law.yaw_errors(R, ref)
    args = (R, r3_a, T_a, rng.normal(size=(n, 3)), mass, rng.uniform(1, 20, n), rng.uniform(0, 2, n), ye)
    np.testing.assert_allclose(law.body_rates_batched(*args), law.body_rates(*args), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("rate_tau, thrust_tau, wind", [(0.0, 0.0, False), (0.02, 0.01, True)])
def test_vehicle_model_batched_equals_the_rows(
    rng: np.random.Generator, rate_tau: float, thrust_tau: float, wind: bool
) -> None:
    n = 30
    x = vehicle.hover_state(rng.normal(size=(n, 3)), 0.42)
    X = vehicle.pack(x)
    X[:, 3:6] = rng.normal(size=(n, 3))
    X[:, 6:15] = rotations(rng, n).reshape(n, 9)
    X[:, 15:18] = rng.normal(size=(n, 3))
    X[:, 18] = rng.uniform(2.0, 8.0, n)
    w, T = rng.normal(size=(n, 3)), rng.uniform(2.0, 8.0, n)
    force = rng.normal(size=(n, 3)) if wind else None
    rows = vehicle.VehicleParams(mass=0.42, rate_tau=rate_tau, thrust_tau=thrust_tau, vectorise=False)
    arrays = replace(rows, vectorise=True)
    np.testing.assert_allclose(
        vehicle.packed_derivative(X, w, T, arrays, force),
        vehicle.packed_derivative(X, w, T, rows, force),
        rtol=1e-14,
        atol=1e-14,
    )
    drift = X[:, 6:15] + 1e-6 * rng.normal(size=(n, 9))
    np.testing.assert_allclose(
        vehicle.orthonormalize_rows9(drift, True), vehicle.orthonormalize_rows9(drift, False), rtol=0.0, atol=1e-15
    )
    a = vehicle.step(vehicle.unpack(X), w, T, 0.01, arrays, force)
    b = vehicle.step(vehicle.unpack(X), w, T, 0.01, rows, force)
    np.testing.assert_allclose(a.R, b.R, atol=1e-15)
    np.testing.assert_allclose(a.p, b.p, atol=1e-14)


def test_path_is_picked_by_formation_size(bench: ModuleType) -> None:
    s2 = load_config(resolve_config("paper_s2"))
    assert len(s2.agents) < VECTORISE_FROM
    assert not FormationController(sim_agents(s2), s2.collision, s2.limits).vectorise  # S2 stays on the rows
    tree = bench.tree_config(VECTORISE_FROM)
    assert FormationController(sim_agents(tree), tree.collision, tree.limits).vectorise
    assert not FormationController(sim_agents(tree), tree.collision, tree.limits, vectorise=False).vectorise
    assert vehicle.VECTORISE_FROM == VECTORISE_FROM


@pytest.mark.slow
@pytest.mark.parametrize("control_hz", [None, 33.0])
def test_closed_loop_batched_equals_the_rows(bench: ModuleType, control_hz: float | None) -> None:
    """A 12-agent tree: follower 4 starts 0.25 m from its neighbour 2 and closing in (the collision term acts),
    follower 7 at 8 m/s (saturation acts), the others 0.35 m off; continuous and held control."""
    cfg = bench.tree_config(12)
    p0, v0 = (x[0] for x in cfg.trajectory.sample_many(np.array([0.0]))[:2])
    p0, v0 = p0 + 0.2, v0.copy()
    p0[3] = p0[1] + np.array([0.25, 0.0, 0.0])
    v0[3] = np.array([-1.0, 0.0, 0.0])
    v0[6] = np.array([0.0, 8.0, 0.0])
    opts = SimOptions(
        duration=4.0,
        dt=0.01,
        control_hz=control_hz,
        rate_tau=0.02 if control_hz else 0.0,
        initial_p=p0,
        initial_v=v0,
    )
    runs = [
        simulate(sim_agents(cfg), cfg.trajectory, cfg.collision, cfg.limits, replace(opts, vectorise=v))
        for v in (False, True)
    ]
    a, b = runs
    assert np.linalg.norm(a.u_c, axis=-1).max() > 0.1  # the collision term acted
    assert a.accel_saturated.any() or a.tilt_saturated.any()  # and so did the saturation
    for f in ("p", "v", "R", "thrust", "u_c", "r3_star"):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=1e-9, atol=1e-9, err_msg=f)
    np.testing.assert_allclose(b.min_distance, a.min_distance, rtol=1e-9, atol=1e-9)
    for f in ("accel_saturated", "tilt_saturated", "inside_safety_radius"):
        np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)


def test_tree_config_generator_matches_the_shipped_file(bench: ModuleType) -> None:
    shipped = ROOT / "config" / "tree48.yaml"
    assert shipped.read_text() == bench.tree_config_text(48)
    cfg = load_config(shipped)
    assert len(cfg.agents) == 48
    assert all(a.neighbours == (a.id // 2,) for a in cfg.followers)
