"""The quadrotor model shared by the offline simulator and the mock vehicle node.

The paper's model (``p' = v``, ``m v' = -T R e3 + m g e3 + f_ext``, ``R' = R [Omega]x``), NED world, FRD body,
vectorised over ``n`` vehicles, with an optional first-order inner loop on body rates and thrust (PX4's rate
controller and motor response) and ground contact. Time is always passed in; nothing here reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from bpe_quadrotor_ros.control.geometry import GRAVITY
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
        vectorise: how the model is evaluated, not what it is: on whole arrays (True) or row by row (False, cheaper
            for a few vehicles); None: by the number of vehicles (``VECTORISE_FROM``). Same result to rounding.
    """

    mass: float
    rate_tau: float = 0.0
    thrust_tau: float = 0.0
    floor_z: float | None = None
    vectorise: bool | None = None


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



def _accel_row(r02: float, r12: float, r22: float, thrust: float, inv_mass: float) -> tuple[float, float, float]:
    """``-(T/m) R e3 + g e3`` for one vehicle from the third column of R."""
    a = -thrust * inv_mass
    return a * r02, a * r12, a * r22 + GRAVITY


def translational_accel(R: FloatArray, thrust: FloatArray, mass: float, force: FloatArray | None) -> FloatArray:
    """``v' = -(T/m) R e3 + g e3 (+ f_ext/m)`` for (n, 3, 3) R and (n,) T [N]; returns (n, 3) [m/s^2, NED]."""
    inv_m = 1.0 / mass
    acc = np.array(
        [_accel_row(c[0], c[1], c[2], T, inv_m) for c, T in zip(R[:, :, 2].tolist(), thrust.tolist(), strict=True)],
        dtype=np.float64,
    ).reshape(-1, 3)
    if force is not None:
        acc += force / mass
    return acc


# From this many vehicles on, packed_derivative and orthonormalize_rows9 (and the simulator's law) run on whole numpy
# arrays; below it, row loops on plain floats, which cost ~1 us per row and nothing per call where numpy costs
# microseconds per call. Measured on the project's 2-core machine (scripts/bench_sim.py): the two break even between
# 6 and 10 vehicles; S2 (4 agents) stays on the rows, the 48-agent tree runs several times faster on arrays.
# A span within this fraction of a step of a whole number of steps takes that number (the mock's advance_to,
# the simulator's held steps): float sums
# of loop periods never add a sliver step.
STEP_TOL = 1e-6
VECTORISE_FROM = 8


def _batched(n: int, vectorise: bool | None) -> bool:
    return n >= VECTORISE_FROM if vectorise is None else vectorise


# Packed state layout (n, 19): [p (3), v (3), R row-major (9), omega (3), thrust (1)]; RK sums become one operation.
PACKED_SIZE = 19


def pack(x: VehicleState) -> FloatArray:
    """(n, 19) packed copy of a state."""
    return np.concatenate([x.p, x.v, x.R.reshape(-1, 9), x.omega, x.thrust[:, None]], axis=1)


def unpack(X: FloatArray) -> VehicleState:
    """State viewing a packed (n, 19) array (no copy)."""
    return VehicleState(X[:, 0:3], X[:, 3:6], X[:, 6:15].reshape(-1, 3, 3), X[:, 15:18], X[:, 18])


def packed_derivative(
    X: FloatArray,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> FloatArray:
    """Time derivative of a packed (n, 19) state: the model itself (``derivative`` wraps it).

    Args:
        X: (n, 19) packed state (see ``pack``).
        omega_cmd: (n, 3) commanded body rates [rad/s, FRD].
        thrust_cmd: (n,) commanded collective thrust [N].
        params: vehicle parameters.
        force: optional (n, 3) external force [N, NED] (wind, disturbance).
    """
    if _batched(X.shape[0], params.vectorise):
        return _packed_derivative_batched(X, omega_cmd, thrust_cmd, params, force)
    inv_m = 1.0 / params.mass
    lag_w, lag_t = params.rate_tau > 0.0, params.thrust_tau > 0.0
    inv_tw = 1.0 / params.rate_tau if lag_w else 0.0
    inv_tt = 1.0 / params.thrust_tau if lag_t else 0.0
    forces = force.tolist() if force is not None else None
    rows = []
    # A loop over vehicles: for the few vehicles simulated here, plain floats cost less than numpy's per-call overhead.
    for k, (x, wc, tc) in enumerate(zip(X.tolist(), omega_cmd.tolist(), thrust_cmd.tolist(), strict=True)):
        w0, w1, w2 = x[15:18] if lag_w else wc
        T = x[18] if lag_t else tc
        ax, ay, az = _accel_row(x[8], x[11], x[14], T, inv_m)
        if forces is not None:
            ax, ay, az = ax + forces[k][0] * inv_m, ay + forces[k][1] * inv_m, az + forces[k][2] * inv_m
        row = [x[3], x[4], x[5], ax, ay, az]
        for i in (6, 9, 12):  # R' = R [w]x: row i of it is (row i of R) x w
            r0, r1, r2 = x[i], x[i + 1], x[i + 2]
            row += (r1 * w2 - r2 * w1, r2 * w0 - r0 * w2, r0 * w1 - r1 * w0)
        if lag_w:
            row += ((wc[0] - w0) * inv_tw, (wc[1] - w1) * inv_tw, (wc[2] - w2) * inv_tw)
        else:
            row += (0.0, 0.0, 0.0)
        row.append((tc - T) * inv_tt if lag_t else 0.0)
        rows.append(row)
    K: FloatArray = np.array(rows, dtype=np.float64).reshape(-1, PACKED_SIZE)
    return K


def _packed_derivative_batched(
    X: FloatArray,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> FloatArray:
    """:func:`packed_derivative` on whole arrays (the same model; equal to rounding)."""
    inv_m = 1.0 / params.mass
    lag_w, lag_t = params.rate_tau > 0.0, params.thrust_tau > 0.0
    w = X[:, 15:18] if lag_w else omega_cmd
    T = X[:, 18] if lag_t else thrust_cmd
    K = np.empty_like(X)
    K[:, 0:3] = X[:, 3:6]
    K[:, 3:6] = (-T * inv_m)[:, None] * X[:, 8:15:3]  # -(T/m) R e3 + g e3
    K[:, 5] += GRAVITY
    if force is not None:
        K[:, 3:6] += force * inv_m
    Rr = X[:, 6:15].reshape(-1, 3, 3)  # R' = R [w]x: row i of it is (row i of R) x w
    Kr = K[:, 6:15].reshape(-1, 3, 3)
    w0, w1, w2 = w[:, 0:1], w[:, 1:2], w[:, 2:3]
    Kr[:, :, 0] = Rr[:, :, 1] * w2 - Rr[:, :, 2] * w1
    Kr[:, :, 1] = Rr[:, :, 2] * w0 - Rr[:, :, 0] * w2
    Kr[:, :, 2] = Rr[:, :, 0] * w1 - Rr[:, :, 1] * w0
    K[:, 6:15] = Kr.reshape(-1, 9)
    K[:, 15:18] = (omega_cmd - w) * (1.0 / params.rate_tau) if lag_w else 0.0
    K[:, 18] = (thrust_cmd - T) * (1.0 / params.thrust_tau) if lag_t else 0.0
    return K


def derivative(
    x: VehicleState,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> VehicleState:
    """Time derivative of the state, as a ``VehicleState`` of rates of change (see ``packed_derivative``)."""
    return unpack(packed_derivative(pack(x), omega_cmd, thrust_cmd, params, force))


def orthonormalize_rows9(R9: FloatArray, vectorise: bool | None = None) -> FloatArray:
    """Flat (n, 9) row-major matrices put back on SO(3): Gram-Schmidt on the rows (x, then y, z = x cross y).

    Exact to rounding in one pass whatever the drift (a big rotation per RK4 step drifts more); after an RK4 step
    the drift is ~1e-9, so the bias of Gram-Schmidt towards the first row is far below the integration error.
    ``vectorise``: on whole arrays or row by row (None: by the number of rows, ``VECTORISE_FROM``).
    """
    if _batched(R9.shape[0], vectorise):
        return _orthonormalize_batched(R9)
    out = []
    for x0, x1, x2, y0, y1, y2, _, _, _ in R9.tolist():
        k = 1.0 / math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 * k, x1 * k, x2 * k
        d = x0 * y0 + x1 * y1 + x2 * y2
        y0, y1, y2 = y0 - d * x0, y1 - d * x1, y2 - d * x2
        k = 1.0 / math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
        y0, y1, y2 = y0 * k, y1 * k, y2 * k
        out.append((x0, x1, x2, y0, y1, y2, x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0))
    return np.array(out, dtype=np.float64).reshape(-1, 9)


def _orthonormalize_batched(R9: FloatArray) -> FloatArray:
    """:func:`orthonormalize_rows9` on whole arrays (the same Gram-Schmidt; equal to rounding)."""
    x = R9[:, 0:3] / np.sqrt(np.einsum("ij,ij->i", R9[:, 0:3], R9[:, 0:3]))[:, None]
    y = R9[:, 3:6] - np.einsum("ij,ij->i", x, R9[:, 3:6])[:, None] * x
    y = y / np.sqrt(np.einsum("ij,ij->i", y, y))[:, None]
    out = np.empty_like(R9)
    out[:, 0:3], out[:, 3:6] = x, y
    out[:, 6] = x[:, 1] * y[:, 2] - x[:, 2] * y[:, 1]
    out[:, 7] = x[:, 2] * y[:, 0] - x[:, 0] * y[:, 2]
    out[:, 8] = x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]
    return out


def orthonormalize_batch(R: FloatArray, vectorise: bool | None = None) -> FloatArray:
    """Put (n, 3, 3) matrices back on SO(3) (see ``orthonormalize_rows9``)."""
    return orthonormalize_rows9(R.reshape(-1, 9), vectorise).reshape(-1, 3, 3)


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
    method: str = "rk4",
) -> VehicleState:
    """Advance the state by ``dt`` [s] with the commands held constant (R kept on SO(3), ground contact).

    Args:
        x: state of n vehicles.
        omega_cmd: (n, 3) body-rate command [rad/s, FRD].
        thrust_cmd: (n,) thrust command [N].
        dt: step [s].
        params: vehicle parameters.
        force: optional (n, 3) external force [N, NED].
        method: ``"rk4"`` (classical Runge-Kutta, the offline simulator's), ``"midpoint"`` (second order at the
            cost of one model evaluation: the mock's, see ``midpoint_step``) or ``"euler"`` (semi-implicit Euler,
            first order: at 250 Hz its error costs a formation on 1 m/s circles millimetres of tracking,
            docs/measurements.md, error budget).
    """
    X = pack(x)
    if method == "midpoint":
        return finish_step(midpoint_step(X, omega_cmd, thrust_cmd, dt, params, force), omega_cmd, thrust_cmd, params)
    k1 = packed_derivative(X, omega_cmd, thrust_cmd, params, force)
    if method == "euler":
        Xn = X + dt * k1
        Xn[:, 0:3] = X[:, 0:3] + dt * Xn[:, 3:6]  # position from the updated velocity (symplectic)
        # the first-order inner loops have an exact step response: use it rather than Euler's
        if params.rate_tau > 0.0:
            Xn[:, 15:18] = omega_cmd + (X[:, 15:18] - omega_cmd) * math.exp(-dt / params.rate_tau)
        if params.thrust_tau > 0.0:
            Xn[:, 18] = thrust_cmd + (X[:, 18] - thrust_cmd) * math.exp(-dt / params.thrust_tau)
        return finish_step(Xn, omega_cmd, thrust_cmd, params)
    if method != "rk4":
        raise ValueError(f"method: 'rk4', 'midpoint' or 'euler', got {method!r}")
    k2 = packed_derivative(X + (0.5 * dt) * k1, omega_cmd, thrust_cmd, params, force)
    k3 = packed_derivative(X + (0.5 * dt) * k2, omega_cmd, thrust_cmd, params, force)
    k4 = packed_derivative(X + dt * k3, omega_cmd, thrust_cmd, params, force)
    return finish_step(X + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), omega_cmd, thrust_cmd, params)


def midpoint_step(
    X: FloatArray,
    omega_cmd: FloatArray,
    thrust_cmd: FloatArray,
    h: float,
    params: VehicleParams,
    force: FloatArray | None = None,
) -> FloatArray:
    """One step of ``h`` [s] of a packed (n, 19) state under held commands, second order with one model evaluation.

    The first-order loops are solved exactly (``omega``, ``T`` after the step) and their means over the step taken;
    the attitude turns by the mean rate, ``R+ = R Exp(h omega_mean)``; velocity and position use the acceleration at
    the middle of the step, ``a = -(T_mean/m) R Exp(h omega_mean / 2) e3 + g e3 + f/m``:
    ``v+ = v + h a``, ``p+ = p + h v + h^2/2 a``. Semi-implicit Euler (``step(method="euler")``) evaluates the
    acceleration and the rotation at the start of the step, which delays the thrust axis by about half a step.
    Returns the packed state after the step (R not yet re-orthonormalised: ``finish_step`` does it).
    """
    inv_m = 1.0 / params.mass
    lag_w, lag_t = params.rate_tau > 0.0, params.thrust_tau > 0.0
    ew = math.exp(-h / params.rate_tau) if lag_w else 0.0
    et = math.exp(-h / params.thrust_tau) if lag_t else 0.0
    mw = params.rate_tau / h * (1.0 - ew) if lag_w else 0.0  # mean of the exponential over the step
    mt = params.thrust_tau / h * (1.0 - et) if lag_t else 0.0
    forces = force.tolist() if force is not None else None
    rows = []
    for k, (x, wc, tc) in enumerate(zip(X.tolist(), omega_cmd.tolist(), thrust_cmd.tolist(), strict=True)):
        w0, w1, w2 = x[15:18]
        T = x[18]
        if lag_w:
            m0, m1, m2 = wc[0] + (w0 - wc[0]) * mw, wc[1] + (w1 - wc[1]) * mw, wc[2] + (w2 - wc[2]) * mw
            n0, n1, n2 = wc[0] + (w0 - wc[0]) * ew, wc[1] + (w1 - wc[1]) * ew, wc[2] + (w2 - wc[2]) * ew
        else:
            m0, m1, m2 = n0, n1, n2 = wc
        T_mean, T_new = (tc + (T - tc) * mt, tc + (T - tc) * et) if lag_t else (tc, tc)
        r = x[6:15]
        # Exp(theta) with theta = h * mean rate (Rodrigues), and Exp(theta / 2) e3 for the mid-step thrust axis
        t0, t1, t2 = h * m0, h * m1, h * m2
        ang = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if ang > 1e-12:
            k0, k1, k2 = t0 / ang, t1 / ang, t2 / ang
            s, c = math.sin(ang), 1.0 - math.cos(ang)
            sh, ch = math.sin(0.5 * ang), 1.0 - math.cos(0.5 * ang)
        else:
            k0 = k1 = k2 = s = c = sh = ch = 0.0
        E = (
            1.0 - c * (k1 * k1 + k2 * k2),
            c * k0 * k1 - s * k2,
            c * k0 * k2 + s * k1,
            c * k0 * k1 + s * k2,
            1.0 - c * (k0 * k0 + k2 * k2),
            c * k1 * k2 - s * k0,
            c * k0 * k2 - s * k1,
            c * k1 * k2 + s * k0,
            1.0 - c * (k0 * k0 + k1 * k1),
        )
        # Exp(phi) e3 = e3 + sin(a) k x e3 + (1 - cos(a)) k x (k x e3), k x e3 = (k1, -k0, 0)
        b0, b1, b2 = sh * k1 + ch * k0 * k2, -sh * k0 + ch * k1 * k2, 1.0 + ch * (k2 * k2 - 1.0)
        a = -T_mean * inv_m
        ax = a * (r[0] * b0 + r[1] * b1 + r[2] * b2)
        ay = a * (r[3] * b0 + r[4] * b1 + r[5] * b2)
        az = a * (r[6] * b0 + r[7] * b1 + r[8] * b2) + GRAVITY
        if forces is not None:
            ax, ay, az = ax + forces[k][0] * inv_m, ay + forces[k][1] * inv_m, az + forces[k][2] * inv_m
        hh = 0.5 * h * h
        row = [
            x[0] + h * x[3] + hh * ax,
            x[1] + h * x[4] + hh * ay,
            x[2] + h * x[5] + hh * az,
            x[3] + h * ax,
            x[4] + h * ay,
            x[5] + h * az,
        ]
        for i in (0, 3, 6):  # R+ = R Exp(theta), row by row
            ra, rb, rc = r[i], r[i + 1], r[i + 2]
            row += (
                ra * E[0] + rb * E[3] + rc * E[6],
                ra * E[1] + rb * E[4] + rc * E[7],
                ra * E[2] + rb * E[5] + rc * E[8],
            )
        row += (n0, n1, n2, T_new)
        rows.append(row)
    out: FloatArray = np.array(rows, dtype=np.float64).reshape(-1, PACKED_SIZE)
    return out


def finish_step(X: FloatArray, omega_cmd: FloatArray, thrust_cmd: FloatArray, params: VehicleParams) -> VehicleState:
    """State after an integration step of packed ``X``: R back on SO(3), ideal loops equal their command, ground."""
    out = unpack(X)
    omega = np.array(omega_cmd, dtype=np.float64) if params.rate_tau <= 0.0 else out.omega.copy()
    thrust = np.array(thrust_cmd, dtype=np.float64) if params.thrust_tau <= 0.0 else out.thrust.copy()
    x = VehicleState(out.p.copy(), out.v.copy(), orthonormalize_batch(out.R, params.vectorise), omega, thrust)
    return apply_ground(x, params)
