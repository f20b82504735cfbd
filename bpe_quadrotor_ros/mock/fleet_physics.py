"""The rigid-body physics of a whole mock fleet in one vectorised step (numpy only).

:class:`FleetPhysics` advances several :class:`~bpe_quadrotor_ros.mock.model.MockModel` objects to a time ``t``
as :meth:`MockModel.advance_to` does one by one (equal substeps of at most ``dt``, the last landing on ``t``, the
same catch-up bound), but integrates the vehicles together: per substep, each vehicle's inner controller gives its
command (``MockModel.command_for``, the vehicle's own PX4-like state: integrators, held rates), then one array
evaluation of ``sim/vehicle.py``'s midpoint step (:func:`midpoint_rows`, per-row mass, lags and external force),
R back on SO(3), ground contact and the model's clamps for every vehicle at once. Each model keeps its state
(``MockModel.state``, a view of its row), so the autopilots read it exactly as before.

The same results as the per-vehicle model, bit for bit (tested): the array code does the per-vehicle step's floating-
point operations in its order (numpy's arithmetic and square root round as Python's floats do; the sines, cosines
and exponentials are ``math``'s, row by row), so a vehicle flies the same whether it is stepped alone
(``mock_vehicle``) or with a fleet, and groups under ``VECTORISE_FROM`` vehicles, where numpy's cost per call
outweighs the rows, simply take the per-vehicle path. Vehicles whose model is not on the midpoint integrator, or
that rest parked with the motors off (``MockModel.parked``: nothing to integrate), take it too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.mock.model import MAX_CATCH_UP_S, IdleSetpoint, MockModel, Setpoint, substeps
from bpe_quadrotor_ros.sim.vehicle import PACKED_SIZE, VECTORISE_FROM, VehicleState, unpack

StepResult = tuple[int, float, list[str]]  # (steps taken, skipped time [s], clamp names), as MockModel.advance_to


def _lag(tau: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """Exact step factor ``exp(-h/tau)`` and its mean over the step ``tau/h (1 - exp(-h/tau))`` of first-order
    lags (n,); 0 and 0 where ``tau`` is 0 (no lag). ``math.exp`` per row, as the per-vehicle step."""
    e = np.array([math.exp(-h / t) if t > 0.0 else 0.0 for t in tau.tolist()])
    safe = np.where(tau > 0.0, tau, 0.0)
    return e, safe / h * (1.0 - e)


def _rows(f: Callable[[float], float], x: FloatArray) -> FloatArray:
    """``f`` (a ``math`` function) on every element: numpy's sin/cos may differ from ``math``'s in the last bit."""
    return np.array([f(v) for v in x.tolist()])


def midpoint_rows(X: FloatArray, omega_cmd: FloatArray, thrust_cmd: FloatArray, h: float, inv_m: FloatArray,
                  rate_tau: FloatArray, thrust_tau: FloatArray, force: FloatArray) -> FloatArray:
    """``sim.vehicle.midpoint_step`` on whole arrays, with per-row parameters.

    Args:
        X: (n, 19) packed states (``sim.vehicle.pack``).
        omega_cmd: (n, 3) body-rate commands [rad/s, FRD].
        thrust_cmd: (n,) thrust commands [N].
        h: step [s].
        inv_m: (n,) 1 / true mass [1/kg].
        rate_tau, thrust_tau: (n,) time constants [s] of the rate and thrust lags (0: none).
        force: (n, 3) external force [N, NED].

    Returns:
        (n, 19) packed states after the step, R not yet re-orthonormalised (:func:`finish_rows`).
    """
    ew, mw = _lag(rate_tau, h)
    et, mt = _lag(thrust_tau, h)
    lag_w = (rate_tau > 0.0)[:, None]
    w = X[:, 15:18]
    mean_w = np.where(lag_w, omega_cmd + (w - omega_cmd) * mw[:, None], omega_cmd)
    new_w = np.where(lag_w, omega_cmd + (w - omega_cmd) * ew[:, None], omega_cmd)
    T = X[:, 18]
    lag_t = thrust_tau > 0.0
    T_mean = np.where(lag_t, thrust_cmd + (T - thrust_cmd) * mt, thrust_cmd)
    T_new = np.where(lag_t, thrust_cmd + (T - thrust_cmd) * et, thrust_cmd)
    t0, t1, t2 = h * mean_w[:, 0], h * mean_w[:, 1], h * mean_w[:, 2]
    ang = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    turning = ang > 1e-12
    safe = np.where(turning, ang, 1.0)
    k0, k1, k2 = np.where(turning, t0 / safe, 0.0), np.where(turning, t1 / safe, 0.0), np.where(turning, t2 / safe, 0.0)
    half = 0.5 * ang
    s = np.where(turning, _rows(math.sin, ang), 0.0)
    c = np.where(turning, 1.0 - _rows(math.cos, ang), 0.0)
    sh = np.where(turning, _rows(math.sin, half), 0.0)
    ch = np.where(turning, 1.0 - _rows(math.cos, half), 0.0)
    E0, E1, E2 = 1.0 - c * (k1 * k1 + k2 * k2), c * k0 * k1 - s * k2, c * k0 * k2 + s * k1
    E3, E4, E5 = c * k0 * k1 + s * k2, 1.0 - c * (k0 * k0 + k2 * k2), c * k1 * k2 - s * k0
    E6, E7, E8 = c * k0 * k2 - s * k1, c * k1 * k2 + s * k0, 1.0 - c * (k0 * k0 + k1 * k1)
    b0, b1, b2 = sh * k1 + ch * k0 * k2, -sh * k0 + ch * k1 * k2, 1.0 + ch * (k2 * k2 - 1.0)
    a = -T_mean * inv_m
    r = X[:, 6:15]
    ax = a * (r[:, 0] * b0 + r[:, 1] * b1 + r[:, 2] * b2)
    ay = a * (r[:, 3] * b0 + r[:, 4] * b1 + r[:, 5] * b2)
    az = a * (r[:, 6] * b0 + r[:, 7] * b1 + r[:, 8] * b2) + GRAVITY
    pushed = force.any(axis=1)
    if pushed.any():  # only where a force acts: x + 0.0 would turn a -0.0 into 0.0
        ax[pushed] += force[pushed, 0] * inv_m[pushed]
        ay[pushed] += force[pushed, 1] * inv_m[pushed]
        az[pushed] += force[pushed, 2] * inv_m[pushed]
    hh = 0.5 * h * h
    out = np.empty_like(X)
    out[:, 0] = X[:, 0] + h * X[:, 3] + hh * ax
    out[:, 1] = X[:, 1] + h * X[:, 4] + hh * ay
    out[:, 2] = X[:, 2] + h * X[:, 5] + hh * az
    out[:, 3] = X[:, 3] + h * ax
    out[:, 4] = X[:, 4] + h * ay
    out[:, 5] = X[:, 5] + h * az
    for i in (0, 3, 6):  # R+ = R Exp(theta), row by row
        ra, rb, rc = r[:, i], r[:, i + 1], r[:, i + 2]
        out[:, 6 + i] = ra * E0 + rb * E3 + rc * E6
        out[:, 7 + i] = ra * E1 + rb * E4 + rc * E7
        out[:, 8 + i] = ra * E2 + rb * E5 + rc * E8
    out[:, 15:18] = new_w
    out[:, 18] = T_new
    return out


def finish_rows(X: FloatArray, omega_cmd: FloatArray, thrust_cmd: FloatArray, rate_tau: FloatArray,
                thrust_tau: FloatArray, mass: FloatArray, floor_z: FloatArray) -> FloatArray:
    """``sim.vehicle.finish_step`` on whole arrays, in place on ``X`` (n, 19): R back on SO(3) (Gram-Schmidt on the
    rows), ideal loops equal to their command, ground contact at the per-row ``floor_z`` [m, NED] with the per-row
    true ``mass`` [kg]. Returns ``X``."""
    x0, x1, x2, y0, y1, y2 = X[:, 6], X[:, 7], X[:, 8], X[:, 9], X[:, 10], X[:, 11]
    k = 1.0 / np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 * k, x1 * k, x2 * k
    d = x0 * y0 + x1 * y1 + x2 * y2
    y0, y1, y2 = y0 - d * x0, y1 - d * x1, y2 - d * x2
    k = 1.0 / np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    y0, y1, y2 = y0 * k, y1 * k, y2 * k
    X[:, 6], X[:, 7], X[:, 8], X[:, 9], X[:, 10], X[:, 11] = x0, x1, x2, y0, y1, y2
    X[:, 12], X[:, 13], X[:, 14] = x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0
    ideal_w = rate_tau <= 0.0
    X[ideal_w, 15:18] = omega_cmd[ideal_w]
    ideal_t = thrust_tau <= 0.0
    X[ideal_t, 18] = thrust_cmd[ideal_t]
    below = X[:, 2] >= floor_z
    if below.any():
        lift = X[:, 18] * X[:, 14]  # vertical component of thrust [N]
        resting = below & ((lift <= mass * GRAVITY) | (X[:, 5] > 0.0))
        X[below, 2] = floor_z[below]
        X[below, 5] = np.minimum(X[below, 5], 0.0)
        if resting.any():
            X[resting, 3:6] = 0.0
            X[resting, 15:18] = 0.0
            yaw = np.arctan2(X[resting, 9], X[resting, 6])
            c, s = np.cos(yaw), np.sin(yaw)
            level = np.zeros((int(resting.sum()), 9))
            level[:, 0], level[:, 1], level[:, 3], level[:, 4], level[:, 8] = c, -s, s, c, 1.0
            X[resting, 6:15] = level
    return X


class FleetPhysics:
    """The physics of ``models`` stepped together (see the module docstring).

    Args:
        models: the fleet's vehicle models, in the fleet's order; their parameters are read once here.
    """

    def __init__(self, models: Sequence[MockModel]) -> None:
        self.models = list(models)
        self._batched = [m.params.integrator == "midpoint" for m in self.models]
        vp = [m._vparams for m in self.models]
        self._mass = np.array([p.mass for p in vp])
        self._inv_m = 1.0 / self._mass
        self._rate_tau = np.array([p.rate_tau for p in vp])
        self._thrust_tau = np.array([p.thrust_tau for p in vp])
        self._floor = np.array([math.nan if p.floor_z is None else p.floor_z for p in vp])
        self._force = np.array([m._force.reshape(3) for m in self.models]).reshape(-1, 3)
        prm = [m.params for m in self.models]
        self._top = np.array([p.floor_z - p.ceiling for p in prm])
        self._max_speed = np.array([p.max_speed for p in prm])
        self._max_range = np.array([p.max_range for p in prm])

    def advance_to(self, t: float, setpoints: Sequence[Setpoint]) -> list[StepResult]:
        """Every model to exactly ``t`` [s] under its setpoint (``setpoints[k]`` for ``models[k]``), as
        ``models[k].advance_to(t, setpoints[k])`` would; returns each one's ``(steps, skipped [s], clamps)``."""
        results: list[StepResult] = [(0, 0.0, [])] * len(self.models)
        groups: dict[tuple[float, float], list[int]] = {}
        for k, m in enumerate(self.models):
            if self._batched[k]:
                groups.setdefault((m.t, m.dt), []).append(k)
            else:
                results[k] = m.advance_to(t, setpoints[k])
        for (t_m, dt), rows in groups.items():
            if len(rows) < VECTORISE_FROM:  # numpy's cost per call outweighs a few rows: the same steps one by one
                for k in rows:
                    results[k] = self.models[k].advance_to(t, setpoints[k])
                continue
            span = t - t_m
            n = substeps(span, dt)
            if n == 0:
                continue
            limit = math.ceil(MAX_CATCH_UP_S / dt)
            events: dict[int, list[str]] = {k: [] for k in rows}
            if n <= limit:
                h = span / n
                for _ in range(n):
                    self._step(rows, setpoints, h, events)
                skipped = 0.0
            else:
                for _ in range(limit):
                    self._step(rows, setpoints, dt, events)
                n, skipped = limit, t - self.models[rows[0]].t
            for k in rows:
                self.models[k].t = float(t)  # land on t exactly, as MockModel.advance_to
                results[k] = (n, skipped, events[k])
        return results

    def _step(self, rows: list[int], setpoints: Sequence[Setpoint], h: float, events: dict[int, list[str]]) -> None:
        """One substep of ``h`` [s] of the models ``rows``."""
        models = self.models
        active: list[int] = []
        for k in rows:
            m, sp = models[k], setpoints[k]
            if isinstance(sp, IdleSetpoint) and m.parked():
                events[k].extend(m.step(sp, h))  # nothing to integrate: the model's own shortcut
            else:
                active.append(k)
        if not active:
            return
        n = len(active)
        X = np.empty((n, PACKED_SIZE))
        W = np.empty((n, 3))
        T = np.empty(n)
        F = np.empty((n, 3))
        for i, k in enumerate(active):
            m = models[k]
            x = m.state
            X[i, 0:3], X[i, 3:6], X[i, 6:15], X[i, 15:18], X[i, 18] = x.p[0], x.v[0], x.R[0].reshape(9), \
                x.omega[0], x.thrust[0]
            # Wind and drag from the state at the step's start, as MockModel.step takes them.
            F[i] = m.external_force(m.t, x) if m._aero_on else self._force[k]
            rates, u = m.command_for(setpoints[k], h)
            m.last_rates_cmd, m.last_thrust_u = rates, u
            W[i] = rates
            prm = m.params
            T[i] = prm.thrust_scale * prm.thrust_curve.thrust(u) if u > 0.0 else 0.0
        idx = np.array(active)
        rate_tau, thrust_tau = self._rate_tau[idx], self._thrust_tau[idx]
        Xn = midpoint_rows(X, W, T, h, self._inv_m[idx], rate_tau, thrust_tau, F)
        finish_rows(Xn, W, T, rate_tau, thrust_tau, self._mass[idx], self._floor[idx])
        # The models' clamps (MockModel._clamp), tested at once; a vehicle that needs one takes the model's own code.
        p0, p1, p2, v0, v1, v2 = Xn[:, 0], Xn[:, 1], Xn[:, 2], Xn[:, 3], Xn[:, 4], Xn[:, 5]
        odd = (~np.isfinite(Xn.sum(axis=1)) | (p2 < self._top[idx])
               | (np.sqrt(v0 * v0 + v1 * v1 + v2 * v2) > self._max_speed[idx])
               | (np.hypot(p0, p1) > self._max_range[idx])).tolist()
        for i, k in enumerate(active):
            m = models[k]
            new: VehicleState = unpack(Xn[i:i + 1])
            m.t += h
            if odd[i]:
                m.state, clamps = m._clamp(new)
                events[k].extend(clamps)
            else:
                m.state = m._last_good = new
