"""The shared quadrotor model (sim/vehicle.py): hover, free fall, rate lag, ground contact, SO(3) over many steps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.control.geometry import GRAVITY, quat_wxyz_to_rotmat, rot_x, skew
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.vehicle import VehicleParams, VehicleState

pytestmark = pytest.mark.unit

MASS = 0.42


def so3_error(R: np.ndarray) -> float:
    return float(np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max())


def expm_so3(w: np.ndarray, t: float) -> np.ndarray:
    """exp(t [w]x) by Rodrigues."""
    th = float(np.linalg.norm(w)) * t
    K = skew(w / np.linalg.norm(w))
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * K @ K


def test_pack_unpack_round_trip(rng: np.random.Generator) -> None:
    n = 3
    R = np.stack([quat_wxyz_to_rotmat(rng.normal(size=4)) for _ in range(n)])
    x = VehicleState(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), R, rng.normal(size=(n, 3)), rng.uniform(1, 5, n))
    X = vehicle.pack(x)
    assert X.shape == (n, vehicle.PACKED_SIZE)
    y = vehicle.unpack(X)
    for a, b in ((x.p, y.p), (x.v, y.v), (x.R, y.R), (x.omega, y.omega), (x.thrust, y.thrust)):
        assert np.array_equal(a, b)


def test_derivative_is_the_papers_model(rng: np.random.Generator) -> None:
    # p' = v, m v' = -T R e3 + m g e3 + f, R' = R [omega]x
    R = quat_wxyz_to_rotmat(rng.normal(size=4))
    x = VehicleState(np.zeros((1, 3)), np.array([[0.1, 0.2, 0.3]]), R[None], np.zeros((1, 3)), np.array([3.0]))
    w, T, f = np.array([[0.3, -0.4, 0.5]]), np.array([5.0]), np.array([[0.2, 0.0, -0.1]])
    dx = vehicle.derivative(x, w, T, VehicleParams(mass=MASS), force=f)
    assert dx.p[0] == pytest.approx([0.1, 0.2, 0.3])
    assert dx.v[0] == pytest.approx(-(5.0 / MASS) * R[:, 2] + GRAVITY * np.array([0, 0, 1.0]) + f[0] / MASS)
    assert dx.R[0] == pytest.approx(R @ skew(w[0]))


def test_hover_stays_put() -> None:
    p0 = np.array([[1.0, -2.0, -1.5], [0.0, 0.0, -3.0]])
    x = vehicle.hover_state(p0, MASS, yaw=0.7)
    params = VehicleParams(mass=MASS)
    for _ in range(1000):
        x = vehicle.step(x, np.zeros((2, 3)), np.full(2, MASS * GRAVITY), 0.01, params)
    assert np.abs(x.p - p0).max() < 1e-9
    assert np.abs(x.v).max() < 1e-9
    assert math.atan2(x.R[0, 1, 0], x.R[0, 0, 0]) == pytest.approx(0.7)


def test_free_fall_accelerates_at_g() -> None:
    x = vehicle.hover_state(np.array([[0.0, 0.0, -100.0]]), MASS)
    params = VehicleParams(mass=MASS)
    t, dt = 0.0, 0.01
    for _ in range(200):
        x = vehicle.step(x, np.zeros((1, 3)), np.zeros(1), dt, params)
        t += dt
    assert x.v[0] == pytest.approx([0.0, 0.0, GRAVITY * t], abs=1e-9)  # NED: +z is down
    assert x.p[0] == pytest.approx([0.0, 0.0, -100.0 + 0.5 * GRAVITY * t * t], abs=1e-9)


def test_rate_lag_is_first_order() -> None:
    tau, dt = 0.05, 0.002
    params = VehicleParams(mass=MASS, rate_tau=tau)
    x = vehicle.hover_state(np.zeros((1, 3)), MASS)
    cmd = np.array([[1.0, -0.5, 0.2]])
    for k in range(1, 101):
        x = vehicle.step(x, cmd, np.array([MASS * GRAVITY]), dt, params)
        t = k * dt
        assert x.omega[0] == pytest.approx(cmd[0] * (1.0 - math.exp(-t / tau)), abs=1e-6)
    # without lag, the rate is the command at once
    x = vehicle.step(vehicle.hover_state(np.zeros((1, 3)), MASS), cmd, np.array([1.0]), dt, VehicleParams(mass=MASS))
    assert np.array_equal(x.omega, cmd)


def test_thrust_lag_is_first_order() -> None:
    tau, dt = 0.03, 0.001
    params = VehicleParams(mass=MASS, thrust_tau=tau)
    x = vehicle.hover_state(np.array([[0.0, 0.0, -10.0]]), MASS)
    T0, T1 = MASS * GRAVITY, 2.0 * MASS * GRAVITY
    for _ in range(60):
        x = vehicle.step(x, np.zeros((1, 3)), np.array([T1]), dt, params)
    assert x.thrust[0] == pytest.approx(T1 + (T0 - T1) * math.exp(-0.06 / tau), rel=1e-6)


def test_ground_contact_rests_and_does_not_fall_through() -> None:
    params = VehicleParams(mass=MASS, floor_z=0.0)
    # resting on the floor with idle thrust
    x = vehicle.hover_state(np.array([[0.0, 0.0, 0.0]]), MASS)
    for _ in range(100):
        x = vehicle.step(x, np.zeros((1, 3)), np.array([0.1]), 0.01, params)
    assert x.p[0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert np.abs(x.v).max() == 0.0
    # dropped from 1 m above the floor: lands and rests, never below z = 0
    x = vehicle.hover_state(np.array([[0.0, 0.0, -1.0]]), MASS)
    zmax = -math.inf
    for _ in range(300):
        x = vehicle.step(x, np.zeros((1, 3)), np.zeros(1), 0.01, params)
        zmax = max(zmax, float(x.p[0, 2]))
    assert zmax <= 0.0
    assert x.p[0, 2] == 0.0 and np.abs(x.v).max() == 0.0


def test_ground_contact_levels_a_tilted_landed_vehicle_keeping_yaw() -> None:
    params = VehicleParams(mass=MASS, floor_z=0.0)
    x = vehicle.hover_state(np.array([[0.0, 0.0, 0.0]]), MASS, yaw=1.0)
    x = VehicleState(x.p, np.array([[0.0, 0.0, 0.5]]), x.R @ rot_x(0.3), x.omega, np.array([0.0]))
    y = vehicle.apply_ground(x, params)
    assert y.R[0, 2, 2] == pytest.approx(1.0)
    assert math.atan2(y.R[0, 1, 0], y.R[0, 0, 0]) == pytest.approx(1.0)


def test_ground_allows_take_off() -> None:
    params = VehicleParams(mass=MASS, floor_z=0.0)
    x = vehicle.hover_state(np.array([[0.0, 0.0, 0.0]]), MASS)
    for _ in range(100):
        x = vehicle.step(x, np.zeros((1, 3)), np.array([1.5 * MASS * GRAVITY]), 0.01, params)
    # climbing: NED z negative, at the rate of a net 0.5 g upward acceleration
    assert x.p[0, 2] < -0.5
    assert x.v[0, 2] == pytest.approx(-0.5 * GRAVITY * 1.0, rel=0.05)


def test_attitude_stays_on_so3_and_matches_the_exact_rotation() -> None:
    w = np.array([0.3, -0.2, 0.5])
    x = vehicle.hover_state(np.zeros((1, 3)), MASS)
    R0 = x.R[0].copy()
    dt, steps = 0.02, 2000
    params = VehicleParams(mass=MASS)
    worst = 0.0
    for _ in range(steps):
        x = vehicle.step(x, w[None], np.array([MASS * GRAVITY]), dt, params)
        worst = max(worst, so3_error(x.R))
    assert worst < 1e-12
    assert np.linalg.det(x.R[0]) == pytest.approx(1.0, abs=1e-12)
    # body rates: R' = R [w]x, so R(t) = R0 exp(t [w]x)
    assert np.abs(x.R[0] - R0 @ expm_so3(w, dt * steps)).max() < 1e-8


def test_orthonormalize_batch_pulls_a_perturbed_matrix_back(rng: np.random.Generator) -> None:
    R = np.stack([quat_wxyz_to_rotmat(rng.normal(size=4)) for _ in range(4)])
    noisy = R + 1e-6 * rng.normal(size=R.shape)
    assert so3_error(noisy) > 1e-7
    assert so3_error(vehicle.orthonormalize_batch(noisy)) < 1e-10  # second order: ~(1e-6)^2


def test_apply_ground_leaves_a_climbing_vehicle_free() -> None:
    # on the floor, enough thrust to climb and already rising: not clamped to rest (take-off is not undone)
    params = VehicleParams(mass=MASS, floor_z=0.0)
    x = vehicle.hover_state(np.array([[0.0, 0.0, 0.0]]), MASS)
    v, w = np.array([[0.1, 0.0, -0.5]]), np.array([[0.2, 0.0, 0.0]])
    x = VehicleState(x.p, v, x.R, w, np.array([1.5 * MASS * GRAVITY]))
    y = vehicle.apply_ground(x, params)
    assert y.v[0] == pytest.approx([0.1, 0.0, -0.5])
    assert y.omega[0] == pytest.approx([0.2, 0.0, 0.0])
    # the same vehicle with too little thrust is put to rest
    weak = VehicleState(x.p, x.v, x.R, x.omega, np.array([0.5 * MASS * GRAVITY]))
    z = vehicle.apply_ground(weak, params)
    assert np.abs(z.v).max() == 0.0 and np.abs(z.omega).max() == 0.0
