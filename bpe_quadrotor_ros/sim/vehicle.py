"""The quadrotor model shared by the offline simulator and the mock vehicle node.

The paper's model (``p' = v``, ``m v' = -T R e3 + m g e3 + f_ext``, ``R' = R [Omega]x``), NED world, FRD body,
vectorised over ``n`` vehicles, with an optional first-order inner loop on body rates and thrust (PX4's rate
controller and motor response) and ground contact. Time is always passed in; nothing here reads a clock.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from bpe_quadrotor_ros.control.geometry import E3, GRAVITY
from bpe_quadrotor_ros.control.validate import FloatArray


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of one vehicle model (shared by all ``n`` vehicles of a state).

    Attributes:
        mass: true mass [kg] (may differ from the controller's to test robustness).
        rate_tau: time constant [s] of the first-order body-rate response; 0 = rates follow the command
            exactly (the paper's model).
        thrust_tau: time constant [s] of the first-order thrust response; 0 = ideal.
        floor_z: NED z [m] of the floor (the vehicle rests on it); ``None`` = no ground (free flight).
    """

    mass: float
    rate_tau: float = 0.0
    thrust_tau: float = 0.0
    floor_z: float | None = None


@dataclass(frozen=True)
class VehicleState:
    """State of ``n`` vehicles.

    Attributes:
        p: (n, 3) position [m, NED].
        v: (n, 3) velocity [m/s, NED].
        R: (n, 3, 3) attitude, body FRD -> world NED.
        omega: (n, 3) body rates [rad/s, FRD] (equals the command when ``rate_tau`` is 0).
        thrust: (n,) collective thrust [N] (equals the command when ``thrust_tau`` is 0).
    """

    p: FloatArray
    v: FloatArray
    R: FloatArray
    omega: FloatArray
    thrust: FloatArray

    @property
    def n(self) -> int:
        """Number of vehicles."""
        return int(self.p.shape[0])


def hover_state(p: FloatArray, mass: float, yaw: float = 0.0) -> VehicleState:
    """State of vehicles at rest at positions ``p`` (n, 3) [m, NED], level, facing ``yaw`` [rad], hover thrust."""
    p = np.atleast_2d(np.asarray(p, dtype=np.float64))
    n = p.shape[0]
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.repeat(np.array([[[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]]), n, axis=0)
    return VehicleState(p.copy(), np.zeros((n, 3)), R, np.zeros((n, 3)), np.full(n, mass * GRAVITY))


def skew_batch(w: FloatArray) -> FloatArray:
    """(n, 3, 3) skew matrices of (n, 3) vectors."""
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def translational_accel(R: FloatArray, thrust: FloatArray, mass: float, force: FloatArray | None) -> FloatArray:
    """``v' = -(T/m) R e3 + g e3 (+ f_ext/m)`` for (n, 3, 3) R and (n,) T [N]; returns (n, 3) [m/s^2, NED]."""
    acc = -(thrust / mass)[:, None] * R[:, :, 2]
    acc[:, 2] += GRAVITY
    if force is not None:
        acc += force / mass
    return acc


def derivative(
    x: VehicleState,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> VehicleState:
    """Time derivative of the state (as a ``VehicleState`` of rates of change).

    Args:
        x: current state of n vehicles.
        omega_cmd: (n, 3) commanded body rates [rad/s, FRD].
        thrust_cmd: (n,) commanded collective thrust [N].
        params: vehicle parameters.
        force: optional (n, 3) external force [N, NED] (wind, disturbance).
    """
    omega = omega_cmd if params.rate_tau <= 0.0 else x.omega
    thrust = thrust_cmd if params.thrust_tau <= 0.0 else x.thrust
    d_omega = np.zeros_like(x.omega) if params.rate_tau <= 0.0 else (omega_cmd - x.omega) / params.rate_tau
    d_thrust = np.zeros_like(x.thrust) if params.thrust_tau <= 0.0 else (thrust_cmd - x.thrust) / params.thrust_tau
    return VehicleState(
        p=x.v,
        v=translational_accel(x.R, thrust, params.mass, force),
        R=x.R @ skew_batch(omega),
        omega=d_omega,
        thrust=d_thrust,
    )


def axpy(x: VehicleState, h: float, dx: VehicleState) -> VehicleState:
    """``x + h * dx`` field by field."""
    return VehicleState(x.p + h * dx.p, x.v + h * dx.v, x.R + h * dx.R, x.omega + h * dx.omega, x.thrust + h * dx.thrust)


def rk4_combine(x: VehicleState, h: float, k1: VehicleState, k2: VehicleState, k3: VehicleState, k4: VehicleState) -> VehicleState:
    """Classical RK4 update ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""
    w = h / 6.0
    return VehicleState(
        x.p + w * (k1.p + 2.0 * k2.p + 2.0 * k3.p + k4.p),
        x.v + w * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v),
        x.R + w * (k1.R + 2.0 * k2.R + 2.0 * k3.R + k4.R),
        x.omega + w * (k1.omega + 2.0 * k2.omega + 2.0 * k3.omega + k4.omega),
        x.thrust + w * (k1.thrust + 2.0 * k2.thrust + 2.0 * k3.thrust + k4.thrust),
    )


def orthonormalize_batch(R: FloatArray) -> FloatArray:
    """Project (n, 3, 3) matrices back onto SO(3) (one Newton step of the polar decomposition).

    After an RK4 step R is within ~1e-9 of orthonormal, where ``R (3 I - R^T R) / 2`` is exact to second order.
    """
    RtR = np.swapaxes(R, -1, -2) @ R
    out: FloatArray = 0.5 * R @ (3.0 * np.eye(3) - RtR)
    return out


def apply_ground(x: VehicleState, params: VehicleParams) -> VehicleState:
    """Ground contact: a vehicle at or below the floor whose thrust cannot lift it rests there, level, at rest.

    A vehicle with enough thrust to climb is left free, so take-off works; nothing ever falls through the floor.
    """
    if params.floor_z is None:
        return x
    below = x.p[:, 2] >= params.floor_z
    if not np.any(below):
        return x
    lift = x.thrust * x.R[:, 2, 2]  # vertical component of thrust [N]
    resting = below & ((lift <= params.mass * GRAVITY) | (x.v[:, 2] > 0.0))
    p, v, R, omega = x.p.copy(), x.v.copy(), x.R.copy(), x.omega.copy()
    p[below, 2] = params.floor_z
    v[below, 2] = np.minimum(v[below, 2], 0.0)
    if np.any(resting):
        v[resting] = 0.0
        omega[resting] = 0.0
        yaw = np.arctan2(R[resting, 1, 0], R[resting, 0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        level = np.zeros((int(resting.sum()), 3, 3))
        level[:, 0, 0], level[:, 0, 1], level[:, 1, 0], level[:, 1, 1], level[:, 2, 2] = c, -s, s, c, 1.0
        R[resting] = level
    return replace(x, p=p, v=v, R=R, omega=omega)


def step(
    x: VehicleState,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    dt: float,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> VehicleState:
    """Advance the state by ``dt`` [s] with the commands held constant (RK4, R kept on SO(3), ground contact).

    Args:
        x: state of n vehicles.
        omega_cmd: (n, 3) body-rate command [rad/s, FRD].
        thrust_cmd: (n,) thrust command [N].
        dt: step [s].
        params: vehicle parameters.
        force: optional (n, 3) external force [N, NED].
    """
    k1 = derivative(x, omega_cmd, thrust_cmd, params, force)
    k2 = derivative(axpy(x, 0.5 * dt, k1), omega_cmd, thrust_cmd, params, force)
    k3 = derivative(axpy(x, 0.5 * dt, k2), omega_cmd, thrust_cmd, params, force)
    k4 = derivative(axpy(x, dt, k3), omega_cmd, thrust_cmd, params, force)
    out = rk4_combine(x, dt, k1, k2, k3, k4)
    out = replace(out, R=orthonormalize_batch(out.R))
    if params.rate_tau <= 0.0:
        out = replace(out, omega=np.array(omega_cmd, dtype=np.float64))
    if params.thrust_tau <= 0.0:
        out = replace(out, thrust=np.array(thrust_cmd, dtype=np.float64))
    return apply_ground(out, params)
