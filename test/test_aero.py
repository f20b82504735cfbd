"""The aerodynamic model (sim/aero.py) against RotorPy's, and what it does to a vehicle.

RotorPy (PyPI ``rotorpy``, requirements-dev.txt) computes the wrench of its ``Multirotor`` in a z-up world and an
FLU body; this package flies NED / FRD. Both are right-handed, so the same physical state is ``D x`` with
``D = diag(1, -1, -1)`` (a half turn about x) for vectors and ``D R D`` for attitudes, and a force comes back as
``D F``. RotorPy's translational lift (``k_h``) changes the thrust, which our model leaves to the controllers' thrust
loop, so the comparison sets it to 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rotorpy.vehicles.crazyflie_params import quad_params as crazyflie_params
from rotorpy.vehicles.hummingbird_params import quad_params as hummingbird_params
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.flight.conditions import arena_parts
from bpe_quadrotor_ros.mock.model import MockModel, MockModelParams, RateSetpoint
from bpe_quadrotor_ros.sim.aero import AeroParams, aero_force, aero_force_row
from bpe_quadrotor_ros.sim.vehicle import translational_accel

pytestmark = pytest.mark.unit

D = np.diag([1.0, -1.0, -1.0])  # NED <-> RotorPy's z-up world, FRD <-> FLU body
TOL_N = 1e-9  # [N] equal rotor speeds: the two models are the same formula, so they agree to rounding


def _rotorpy(params: dict, aero: bool = True) -> Multirotor:
    p = dict(params)
    p["k_h"] = 0.0  # translational lift is a thrust change, not modelled (module docstring)
    return Multirotor(p, aero=aero)


def _ours(params: dict) -> AeroParams:
    return AeroParams.from_rotorpy(params["k_d"], params["k_z"], params["k_eta"], params["mass"],
                                   (params["c_Dx"], params["c_Dy"], params["c_Dz"]), params["num_rotors"])


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(n, 3) velocity, (n, 3, 3) attitude (tilts up to 57 deg, any heading), (n, 3) wind, (n, 3) body rates."""
    v = rng.uniform(-4.0, 4.0, (n, 3))
    R = Rotation.from_euler("zyx", np.column_stack([rng.uniform(-math.pi, math.pi, n),
                                                     rng.uniform(-1.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])).as_matrix()
    wind = rng.uniform(-3.0, 3.0, (n, 3))
    omega = rng.uniform(-3.0, 3.0, (n, 3))
    return v, R, wind, omega


def _rotorpy_aero_force(vehicle: Multirotor, v: np.ndarray, R: np.ndarray, wind: np.ndarray, omega: np.ndarray,
                        rotor_speeds: np.ndarray) -> np.ndarray:
    """RotorPy's aerodynamic force [N, NED] of one state: its body wrench minus the rotor thrust, in the world."""
    Rr = D @ R @ D
    airspeed_b = Rr.T @ (D @ v - D @ wind)
    f_body, _m = vehicle.compute_body_wrench(D @ omega, rotor_speeds, airspeed_b)
    thrust = np.array([0.0, 0.0, vehicle.k_eta * float(np.sum(rotor_speeds**2))])
    result: np.ndarray = D @ (Rr @ (f_body - thrust))
    return result


@pytest.mark.parametrize("params", [hummingbird_params, crazyflie_params], ids=["hummingbird", "crazyflie"])
def test_force_equals_rotorpy_for_equal_rotor_speeds(params: dict) -> None:
    vehicle, ours = _rotorpy(params), _ours(params)
    rng = np.random.default_rng(7)
    n = 40
    v, R, wind, omega = _random_states(rng, n)
    hover = math.sqrt(params["mass"] * GRAVITY / (4 * params["k_eta"]))
    speeds = hover * rng.uniform(0.6, 1.4, n)  # from 36 % to 196 % of the hover thrust
    thrust = 4 * params["k_eta"] * speeds**2
    expected = np.array([_rotorpy_aero_force(vehicle, v[k], R[k], wind[k], omega[k], np.full(4, speeds[k]))
                         for k in range(n)])
    got = aero_force(v, R, wind, ours, thrust)
    assert np.abs(expected).max() > 0.05 * params["mass"]  # the forces are not trivially small
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=TOL_N)
    rows = np.array([aero_force_row(v[k].tolist(), R[k].tolist(), wind[k].tolist(), ours, float(thrust[k]))
                     for k in range(n)])
    np.testing.assert_allclose(rows, got, rtol=0.0, atol=1e-12)


def test_acceleration_equals_rotorpy_with_thrust_and_gravity() -> None:
    """The whole translational model, thrust and gravity included: our ``v'`` against RotorPy's state derivative."""
    params = hummingbird_params
    vehicle, ours = _rotorpy(params), _ours(params)
    rng = np.random.default_rng(3)
    v, R, wind, omega = _random_states(rng, 10)
    for k in range(10):
        speed = math.sqrt(params["mass"] * GRAVITY / (4 * params["k_eta"])) * rng.uniform(0.8, 1.2)
        state = {"x": np.array([0.0, 0.0, 10.0]), "v": D @ v[k], "q": Rotation.from_matrix(D @ R[k] @ D).as_quat(),
                 "w": D @ omega[k], "wind": D @ wind[k], "rotor_speeds": np.full(4, speed)}
        sdot = vehicle._s_dot_fn(0.0, Multirotor._pack_state(state), np.full(4, speed))
        thrust = np.array([4 * params["k_eta"] * speed**2])
        force = aero_force(v[k:k + 1], R[k:k + 1], wind[k:k + 1], ours, thrust)
        acc = translational_accel(R[k:k + 1], thrust, params["mass"], force)[0]
        np.testing.assert_allclose(acc, D @ sdot[3:6], rtol=0.0, atol=1e-8)


def test_unequal_rotor_speeds_stay_within_two_percent() -> None:
    """Rotor speeds spread +-5 % around their mean (what an attitude loop asks for) move RotorPy's force away from the
    equal-speed model by the rotors' body-rate airspeed ``omega x r_i`` and the spread of ``sqrt``: within 2 % of the
    force (plus 1 mN) over random states."""
    params = hummingbird_params
    vehicle, ours = _rotorpy(params), _ours(params)
    rng = np.random.default_rng(11)
    n = 40
    v, R, wind, omega = _random_states(rng, n)
    hover = math.sqrt(params["mass"] * GRAVITY / (4 * params["k_eta"]))
    worst = 0.0
    for k in range(n):
        speeds = hover * (1.0 + rng.uniform(-0.05, 0.05, 4))
        thrust = np.array([params["k_eta"] * float(np.sum(speeds**2))])
        expected = _rotorpy_aero_force(vehicle, v[k], R[k], wind[k], omega[k], speeds)
        got = aero_force(v[k:k + 1], R[k:k + 1], wind[k:k + 1], ours, thrust)[0]
        err = float(np.linalg.norm(got - expected))
        assert err <= 0.02 * float(np.linalg.norm(expected)) + 1e-3
        worst = max(worst, err / max(float(np.linalg.norm(expected)), 1e-9))
    assert worst > 1e-6  # the spread does change RotorPy's force: the bound is tested, not trivially met


def test_arena_coefficients_are_rotorpys_hummingbird_scaled_to_the_kopis() -> None:
    aero = dict(arena_parts(0.410)[0].mock)
    hb = _ours(hummingbird_params)
    scaled = hb.scaled(0.410 / 0.500)
    assert aero["drag_rotor_xy"] == pytest.approx(scaled.rotor_xy, abs=1e-4)
    assert aero["drag_rotor_z"] == pytest.approx(scaled.rotor_z, abs=1e-4)
    assert aero["drag_frame"] == pytest.approx(list(scaled.frame), abs=1e-5)
    assert scaled.rotor_xy / 0.410 == pytest.approx(hb.rotor_xy / 0.500)  # the drag per unit mass is kept
    assert hb.rotor_xy == pytest.approx(0.2233, abs=1e-4)  # k_d * 4 omega_hover = 1.19e-4 * 1876.7


def test_drag_opposes_airspeed_and_vanishes_with_it() -> None:
    p = AeroParams(rotor_xy=0.2, rotor_z=0.3, frame=(0.01, 0.01, 0.02), thrust_ref=4.0)
    R = np.repeat(np.eye(3)[None], 3, axis=0)
    v = np.array([[1.0, 0.0, 0.0], [0.5, -0.5, 0.2], [2.0, 1.0, -1.0]])
    f = aero_force(v, R, v.copy(), p)  # moving with the air: no airspeed, no drag
    np.testing.assert_array_equal(f, np.zeros((3, 3)))
    f = aero_force(v, R, np.zeros((3, 3)), p)
    assert np.all(np.einsum("ij,ij->i", f, v) < 0.0)  # dissipative
    np.testing.assert_allclose(f[0], [-0.2 - 0.01, 0.0, 0.0])  # level, 1 m/s north: k_xy + c_x
    f4 = aero_force(v[:1], R[:1], np.zeros((1, 3)), p, thrust=np.array([16.0]))
    np.testing.assert_allclose(f4[0, 0], -2.0 * 0.2 - 0.01)  # 4x the thrust: twice the rotor speeds, twice the drag
    with pytest.raises(ValueError, match="rotor_xy"):
        AeroParams(rotor_xy=-1.0)


def test_mock_vehicle_coasting_loses_speed_at_the_drag_rate() -> None:
    """A level vehicle at hover thrust, gliding north at 2 m/s in still air: rotor drag k = 0.2 N/(m/s) on 0.41 kg
    slows it as exp(-k t / m) (frame drag off); after 1 s the speed is 2 exp(-0.488) = 1.23 m/s, against 2.0 without
    drag."""
    m = 0.410
    params = MockModelParams(mass=m, drag_rotor_xy=0.2, rate_tau=0.0)
    model = MockModel(params, np.array([0.0, 0.0, -2.0]))
    model.state = type(model.state)(model.state.p, np.array([[2.0, 0.0, 0.0]]), model.state.R, model.state.omega,
                                    model.state.thrust)
    sp = RateSetpoint(np.zeros(3), model.hover_throttle)
    for k in range(1, 11):  # 100 ms loop periods, as the mock's loop advances it
        model.advance_to(0.1 * k, sp)
    assert model.v[0] == pytest.approx(2.0 * math.exp(-0.2 / m), rel=2e-3)
    assert abs(model.v[2]) < 0.01
    still = MockModel(MockModelParams(mass=m, rate_tau=0.0), np.array([0.0, 0.0, -2.0]))
    still.state = type(still.state)(still.state.p, np.array([[2.0, 0.0, 0.0]]), still.state.R, still.state.omega,
                                    still.state.thrust)
    for k in range(1, 11):
        still.advance_to(0.1 * k, sp)
    assert still.v[0] == pytest.approx(2.0, abs=1e-9)


def test_external_force_is_drag_in_the_air_and_nothing_on_the_floor() -> None:
    params = MockModelParams(drag_rotor_xy=0.18, drag_rotor_z=0.35, drag_frame=(0.004, 0.004, 0.009),
                             wind_velocity=(0.5, -0.2, 0.0), gust_std=(0.2, 0.2, 0.05), wind=(0.01, 0.0, 0.0))
    parked = MockModel(params, np.zeros(3))
    np.testing.assert_array_equal(parked.external_force(0.0, parked.state), [0.01, 0.0, 0.0])  # the floor holds it
    flying = MockModel(params, np.array([0.0, 0.0, -1.0]), wind_seed=(0, 2, 1), t0=5.0)
    x = flying.state
    f = flying.external_force(7.5, x)
    air = flying.air_velocity(7.5)
    expected = aero_force(x.v, x.R, air[None], params.aero(), x.thrust)[0] + np.array([0.01, 0.0, 0.0])
    np.testing.assert_allclose(f, expected, atol=1e-12)
    assert float(np.dot(f - [0.01, 0.0, 0.0], air)) > 0.0  # a hovering vehicle is pushed downwind
    again = MockModel(params, np.array([0.0, 0.0, -1.0]), wind_seed=(0, 2, 1), t0=5.0)
    np.testing.assert_array_equal(again.external_force(7.5, again.state), f)  # seeded, on the time since t0
