"""Physics of the mock PX4 vehicle: ``sim/vehicle.py`` plus PX4's inner loops, for one vehicle (numpy only).

The mock autopilot hands this model a setpoint; the model turns it into body rates [rad/s, FRD] and a
collective thrust [N] and integrates ``sim/vehicle.py`` in steps of at most ``dt``, whatever the command rate, landing
exactly on every time it is advanced to (:meth:`MockModel.advance_to`), so that a state read at ``t`` is the state
at ``t`` and a setpoint given at ``t`` acts from ``t``:

- :class:`RateSetpoint` (OFFBOARD, SET_ATTITUDE_TARGET with attitude ignored): rates pass to the first-order
  rate loop; a NaN rate means "hold the current rate on that axis" (docs/px4.md section 3, [S15]).
- :class:`AttitudeSetpoint` (OFFBOARD with a quaternion): a proportional attitude loop gives the rates.
- :class:`PositionSetpoint` (HOLD, TAKEOFF, LAND, RTL): a cascaded P position / PI velocity controller, the
  mock's stand-in for PX4's multicopter position controller, with velocity limits and a tilt limit.
- :class:`IdleSetpoint` (disarmed, or armed on the ground): zero thrust, zero rates.

The normalised thrust ``u`` in [0, 1] becomes Newtons through the vehicle's thrust curve, scaled by
``thrust_scale``; the true mass is ``mass * mass_scale``. The external force (:meth:`MockModel.external_force`) is the
constant ``wind`` force plus the aerodynamic drag (``sim/aero.py``) in the air of ``sim/wind.py``, evaluated once per
physics step from the state at its start (the steps are <= 4 ms, far below the drag's time constant m / k of about
2 s). The position controller believes the nominal
curve and mass (as PX4 believes its hover-thrust estimate), so the mismatch options test robustness.
Time is always passed in; nothing here reads a clock, and nothing here logs: :meth:`MockModel.step` returns
the names of the clamps it had to apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bpe_quadrotor_ros.control.geometry import E3, GRAVITY, wrap_angle
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, ThrustCurve
from bpe_quadrotor_ros.control.validate import FloatArray, check_array, check_positive
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim.aero import AeroParams, aero_force_row
from bpe_quadrotor_ros.sim.vehicle import STEP_TOL, VehicleParams, VehicleState, hover_state, step
from bpe_quadrotor_ros.sim.wind import Wind, WindParams

DEFAULT_MASS = 0.410  # [kg] the paper's Kopis CineWhoop 3" (docs/control.md#scenarios, flight experiment)
MAX_CATCH_UP_S = 0.5  # [s] a stall of the caller up to this long is integrated (250 Hz: 125 steps, ~5 ms of CPU)
MAX_RATE = math.radians(1000.0)  # [rad/s] commanded body rates are clipped here (PX4 MC_*RATE_MAX order)

# Names of the clamps step() may report (the node logs each once).
CLAMP_ALTITUDE = "altitude above the ceiling clamped"
CLAMP_SPEED = "speed above the limit clamped"
CLAMP_RANGE = "horizontal position beyond the range clamped"
CLAMP_NONFINITE = "non-finite state reset to rest"


@dataclass(frozen=True)
class MockModelParams:
    """Physical parameters of the mock vehicle.

    Attributes:
        mass: nominal mass [kg] (what the autopilot's controller believes).
        thrust_curve: nominal normalised-thrust curve (``u`` in [0, 1] -> N).
        mass_scale: true mass = ``mass * mass_scale`` (robustness tests), > 0.
        thrust_scale: true thrust = ``thrust_scale * thrust_curve.thrust(u)``, > 0.
        rate_tau: time constant [s] of the first-order body-rate loop (PX4's rate controller), >= 0.
        thrust_tau: time constant [s] of the first-order thrust (motor) response, >= 0.
        wind: (3,) constant external force [N, NED] (a disturbance; the moving air is ``wind_velocity``).
        drag_rotor_xy: rotor drag in the body x-y plane at the nominal hover thrust ``mass * g`` [N/(m/s)], >= 0
            (``sim/aero.py``; it scales with the square root of the thrust).
        drag_rotor_z: rotor induced-inflow drag along the body z axis at the nominal hover thrust [N/(m/s)], >= 0.
        drag_frame: (3,) parasitic drag along body x, y, z [N/(m/s)^2], >= 0.
        wind_velocity: (3,) mean air velocity [m/s, NED] (``sim/wind.py``); the moving air acts through the drag only,
            so without drag coefficients it changes nothing.
        gust_std: (3,) gust standard deviation per NED axis [m/s], >= 0.
        gust_tau_s: gust correlation time [s], > 0.
        floor_z: NED z [m] of the floor.
        ceiling: height [m] above the floor past which the state is clamped (never crash on thrust 1.0 forever).
        max_speed: speed [m/s] past which the velocity is clamped.
        max_range: horizontal distance [m] from the origin past which the position is clamped.
        integrator: ``"midpoint"`` (second order with one model evaluation per step, cheap enough for real time
            at 250 Hz: ``sim/vehicle.midpoint_step``), ``"rk4"``, or ``"euler"`` (semi-implicit, first order: it
            delays the thrust axis by about half a step, which costs the main job's followers 3-6 mm of tracking on
            their 1.2-2.4 m/s circles, a numerical error no real vehicle has; docs/measurements.md, error budget).
    """

    mass: float = DEFAULT_MASS
    thrust_curve: ThrustCurve = field(default_factory=ArctanThrustCurve)
    mass_scale: float = 1.0
    thrust_scale: float = 1.0
    rate_tau: float = 0.02
    thrust_tau: float = 0.0
    wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drag_rotor_xy: float = 0.0
    drag_rotor_z: float = 0.0
    drag_frame: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_tau_s: float = 2.0
    floor_z: float = 0.0
    ceiling: float = 100.0
    max_speed: float = 30.0
    max_range: float = 1000.0
    integrator: str = "midpoint"

    def __post_init__(self) -> None:
        for name in ("mass", "mass_scale", "thrust_scale", "ceiling", "max_speed", "max_range"):
            check_positive(name, getattr(self, name))
        for name in ("rate_tau", "thrust_tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"{name}: must be a finite number >= 0, got {v!r}")
        check_array("wind", self.wind, (3,))
        for name in ("drag_frame", "wind_velocity", "gust_std"):
            check_array(name, getattr(self, name), (3,))
        self.aero()  # the records check their own ranges
        self.air()
        check_array("floor_z", [self.floor_z], (1,))
        if self.integrator not in ("midpoint", "rk4", "euler"):
            raise InputError(f"integrator: 'midpoint', 'rk4' or 'euler', got {self.integrator!r}")
        if self.thrust_curve.thrust(1.0) * self.thrust_scale <= self.mass * self.mass_scale * GRAVITY:
            raise InputError("thrust_curve: full thrust cannot lift the (scaled) mass")

    def aero(self) -> AeroParams:
        """The drag coefficients as ``sim/aero.py`` takes them (reference thrust: the nominal hover thrust)."""
        f = self.drag_frame
        return AeroParams(float(self.drag_rotor_xy), float(self.drag_rotor_z),
                          (float(f[0]), float(f[1]), float(f[2])), self.mass * GRAVITY)

    def air(self) -> WindParams:
        """The moving air as ``sim/wind.py`` takes it."""
        m, g = self.wind_velocity, self.gust_std
        return WindParams((float(m[0]), float(m[1]), float(m[2])), (float(g[0]), float(g[1]), float(g[2])),
                          float(self.gust_tau_s))


@dataclass(frozen=True)
class PositionGains:
    """Gains and limits of the mock's autopilot position controller (PX4 MPC_* defaults, rounded).

    Attributes:
        kp_pos: position gain [1/s].
        kp_vel: velocity gain [1/s].
        ki_vel: velocity integral gain [1/s^2].
        i_max: bound of the integral term [m/s^2].
        k_att: attitude gain [1/s] (tilt).
        k_yaw: yaw gain [1/s].
        max_vel_xy: horizontal speed limit [m/s].
        max_vel_up: climb speed limit [m/s].
        max_vel_down: descent speed limit [m/s].
        max_tilt: tilt limit [rad].
    """

    kp_pos: float = 1.0
    kp_vel: float = 3.0
    ki_vel: float = 2.0
    i_max: float = 6.0
    k_att: float = 10.0
    k_yaw: float = 2.0
    max_vel_xy: float = 2.0
    max_vel_up: float = 1.5
    max_vel_down: float = 1.0
    max_tilt: float = 0.6


@dataclass(frozen=True)
class IdleSetpoint:
    """Motors off (disarmed) or at ground idle (armed, landed)."""


@dataclass(frozen=True)
class RateSetpoint:
    """Body rates and normalised collective thrust (OFFBOARD rate stream).

    Attributes:
        rates: (3,) body rates [rad/s, FRD]; NaN on an axis = no correction there (hold the current rate).
        thrust: normalised collective thrust in [0, 1].
    """

    rates: FloatArray
    thrust: float


@dataclass(frozen=True)
class AttitudeSetpoint:
    """Attitude and normalised collective thrust (OFFBOARD attitude stream).

    Attributes:
        R: (3, 3) desired attitude, body FRD -> world NED.
        thrust: normalised collective thrust in [0, 1].
    """

    R: FloatArray
    thrust: float


@dataclass(frozen=True)
class PositionSetpoint:
    """Target of the autopilot position controller (HOLD, TAKEOFF, LAND, RTL).

    Attributes:
        p: (3,) target position [m, NED].
        yaw: heading to hold [rad, NED].
        vz: if not None, vertical velocity to track instead of the z target [m/s, NED, down positive].
    """

    p: FloatArray
    yaw: float
    vz: float | None = None


Setpoint = IdleSetpoint | RateSetpoint | AttitudeSetpoint | PositionSetpoint


def _vee_attitude_error(R: FloatArray, R_d: FloatArray) -> FloatArray:
    """``0.5 vee(R_d^T R - R^T R_d)``: (3,) attitude error [rad, body FRD] (small-angle: the rotation vector)."""
    E = R_d.T @ R - R.T @ R_d
    return 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])


def substeps(span: float, dt: float) -> int:
    """The number of equal steps, none longer than ``dt`` [s], that :meth:`MockModel.advance_to` divides a ``span``
    [s] into: ``ceil(span / dt)`` (a span within ``STEP_TOL`` of a step of a whole number of steps takes that
    number); 0 for ``span <= 0``. E.g. 10 ms at ``dt`` = 4 ms: 3 steps of 3.33 ms (the offline simulator's
    ``physics_grid`` divides its spans the same way)."""
    if not span > 0.0:
        return 0
    return max(1, math.ceil(span / dt - STEP_TOL))


class MockModel:
    """One mock vehicle: state, the autopilot's inner controllers, and integration in steps of at most ``dt``.

    Args:
        params: physical parameters.
        p0: (3,) initial position [m, NED] (``z`` is usually the floor).
        yaw0: initial heading [rad, NED].
        dt: longest physics step [s] (1 / physics rate; >= 250 Hz is the design rate; :meth:`advance_to` divides
            each span it is asked to cover into equal steps no longer than this).
        gains: position-controller gains.
        t0: time [s] of the initial state (any clock; only differences matter: the gusts are a function of the time
            since ``t0``).
        wind_seed: seed of the gusts (``sim/wind.Wind``), e.g. ``[seed, vehicle id, stream]``.
    """

    def __init__(
        self,
        params: MockModelParams,
        p0: FloatArray,
        yaw0: float = 0.0,
        dt: float = 1.0 / 250.0,
        gains: PositionGains | None = None,
        t0: float = 0.0,
        wind_seed: int | tuple[int, ...] = 0,
    ) -> None:
        self.params = params
        self.gains = gains or PositionGains()
        self.dt = check_positive("dt", dt)
        p0 = check_array("p0", p0, (3,))
        true_mass = params.mass * params.mass_scale
        self._vparams = VehicleParams(
            mass=true_mass, rate_tau=params.rate_tau, thrust_tau=params.thrust_tau, floor_z=params.floor_z,
        )
        self._force = np.asarray(params.wind, dtype=np.float64).reshape(1, 3)
        self._force_or_none = self._force if np.any(self._force != 0.0) else None
        self._aero = params.aero()
        air = params.air()
        self._wind: Wind | None = Wind(air, wind_seed) if air.active else None
        self._aero_on = self._aero.active  # drag acts in still air too (the vehicle's own motion)
        self._t0 = float(t0)
        x = hover_state(p0.reshape(1, 3), true_mass, yaw0)
        self.state: VehicleState = VehicleState(x.p, x.v, x.R, x.omega, np.zeros(1))
        self._last_good = self.state
        self.t = float(t0)
        self._integral = np.zeros(3)
        self.last_thrust_u = 0.0  # normalised thrust of the last step [0, 1]
        self.last_rates_cmd = np.zeros(3)  # body-rate command of the last step [rad/s, FRD]
        self._hover_u = params.thrust_curve.command(params.mass * GRAVITY)[0]

    # --- read-only views of the state -------------------------------------------------------------------
    @property
    def p(self) -> FloatArray:
        """(3,) position [m, NED]."""
        return self.state.p[0]

    @property
    def v(self) -> FloatArray:
        """(3,) velocity [m/s, NED]."""
        return self.state.v[0]

    @property
    def R(self) -> FloatArray:
        """(3, 3) attitude, body FRD -> world NED."""
        return self.state.R[0]

    @property
    def omega(self) -> FloatArray:
        """(3,) body rates [rad/s, FRD]."""
        return self.state.omega[0]

    @property
    def hover_throttle(self) -> float:
        """Normalised thrust that hovers the *nominal* vehicle."""
        return float(self._hover_u)

    @property
    def height(self) -> float:
        """Height above the floor [m]."""
        return float(self.params.floor_z - self.state.p[0, 2])

    def on_ground(self, tol: float = 0.02) -> bool:
        """True when resting on (within ``tol`` [m] of) the floor and not moving fast."""
        if self.height > tol:
            return False
        v0, v1, v2 = self.v.tolist()  # plain floats: the autopilot asks several times per tick
        return math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) < 0.3

    def parked(self) -> bool:
        """True when the vehicle rests exactly on the floor, level and still, its thrust cannot lift it, and no
        external force acts: then an :class:`IdleSetpoint` step changes nothing but the decay of a lagged thrust."""
        x = self.state
        if (self._force_or_none is not None or x.p[0, 2] != self.params.floor_z
                or not x.thrust[0] <= self._vparams.mass * GRAVITY):
            return False
        R = x.R[0]
        return (R[2, 2] == 1.0 and R[0, 2] == 0.0 and R[1, 2] == 0.0 and R[2, 0] == 0.0 and R[2, 1] == 0.0
                and not x.v[0].any() and not x.omega[0].any())

    def air_velocity(self, t: float) -> FloatArray:
        """(3,) air velocity [m/s, NED] at the vehicle at time ``t`` [s] (model clock)."""
        if self._wind is None:
            return np.zeros(3)
        return self._wind.velocity(t - self._t0)

    def external_force(self, t: float, state: VehicleState) -> FloatArray:
        """(3,) external force [N, NED] on this vehicle at time ``t`` [s] (model clock) in ``state`` (one row): the
        constant ``wind`` force plus the drag of ``sim/aero.py`` in the air of ``sim/wind.py``. A vehicle resting on the
        floor (at or below it, its thrust not lifting it) feels no drag: the floor holds it.

        The physics calls it once per step with the state at the step's start; the batched physics may call it per
        row (it reads nothing but its arguments, the parameters and the seeded wind)."""
        base = self._force[0]
        if not self._aero_on:
            return base.copy()
        p, v, R, thrust = state.p[0], state.v[0], state.R[0], float(state.thrust[0])
        if p[2] >= self.params.floor_z and thrust * R[2, 2] <= self._vparams.mass * GRAVITY:
            return base.copy()
        w = self.air_velocity(t).tolist()
        fx, fy, fz = aero_force_row(v.tolist(), R.tolist(), w, self._aero, thrust)
        return np.array([base[0] + fx, base[1] + fy, base[2] + fz])

    def reset_integrator(self) -> None:
        """Forget the position controller's integral (on mode changes that restart the controller)."""
        self._integral[:] = 0.0

    # --- controllers ------------------------------------------------------------------------------------
    def _position_control(self, sp: PositionSetpoint, dt: float) -> tuple[FloatArray, float]:
        """Cascaded P position / PI velocity control -> (rates (3,) [rad/s, FRD], normalised thrust)."""
        g = self.gains
        p, v, R = self.p, self.v, self.R
        v_sp = g.kp_pos * (sp.p - p)
        n_xy = math.hypot(v_sp[0], v_sp[1])
        if n_xy > g.max_vel_xy:
            v_sp[:2] *= g.max_vel_xy / n_xy
        if sp.vz is not None:
            v_sp[2] = sp.vz
        v_sp[2] = min(max(v_sp[2], -g.max_vel_up), g.max_vel_down)
        e_v = v_sp - v
        self._integral = np.clip(self._integral + g.ki_vel * e_v * dt, -g.i_max, g.i_max)
        a = g.kp_vel * e_v + self._integral
        f = GRAVITY * E3 - a  # specific force the rotors must give, NED (docs/control.md#e3)
        f[2] = max(f[2], 0.3 * GRAVITY)  # never command rotors to push down
        f_xy = math.hypot(f[0], f[1])
        max_xy = f[2] * math.tan(g.max_tilt)
        if f_xy > max_xy:
            f[:2] *= max_xy / f_xy
        thrust_n = self.params.mass * float(np.linalg.norm(f))
        b = R.T @ (f / np.linalg.norm(f))  # desired body z axis in body coordinates
        rates = g.k_att * np.array([-b[1], b[0], 0.0])  # n [e3]x R^T r3* (docs/control.md#rates)
        yaw = math.atan2(R[1, 0], R[0, 0])
        rates[2] = -g.k_yaw * wrap_angle(yaw - sp.yaw)
        u, _ = self.params.thrust_curve.command(thrust_n)
        return rates, u

    def command_for(self, sp: Setpoint, dt: float) -> tuple[FloatArray, float]:
        """Body-rate command (3,) [rad/s, FRD] and normalised thrust [0, 1] for a setpoint."""
        if isinstance(sp, RateSetpoint):
            # NaN: hold rate (PX4 [S15]). Floats, not np.where/np.clip: this runs every physics step in offboard.
            rates = np.array([min(max(r if math.isfinite(r) else w, -MAX_RATE), MAX_RATE)
                              for r, w in zip(sp.rates.tolist(), self.omega.tolist(), strict=True)])
            u = sp.thrust if math.isfinite(sp.thrust) else 0.0
            return rates, min(max(u, 0.0), 1.0)
        elif isinstance(sp, AttitudeSetpoint):
            rates = -self.gains.k_att * _vee_attitude_error(self.R, sp.R)
            u = sp.thrust if math.isfinite(sp.thrust) else 0.0
        elif isinstance(sp, PositionSetpoint):
            rates, u = self._position_control(sp, dt)
        else:
            self._integral[:] = 0.0
            return np.zeros(3), 0.0
        return np.clip(rates, -MAX_RATE, MAX_RATE), min(max(u, 0.0), 1.0)

    # --- integration ------------------------------------------------------------------------------------
    def step(self, sp: Setpoint, dt: float | None = None) -> list[str]:
        """Advance one physics step of ``dt`` [s] (default: the model's step) under setpoint ``sp``.

        Returns:
            The names of the clamps applied (``CLAMP_*``), usually empty.
        """
        h = self.dt if dt is None else dt
        if isinstance(sp, IdleSetpoint) and self.parked():
            # Motors off, resting on the floor: ground contact keeps p, v, omega and the level R as they are (to
            # rounding) and only a lagged thrust decays, so skip the integration, ~90 us of a parked vehicle's step.
            self._integral[:] = 0.0
            self.last_rates_cmd, self.last_thrust_u = np.zeros(3), 0.0
            x = self.state
            if x.thrust[0] != 0.0:  # the exact first-order step of the motor lag towards 0 (sim/vehicle.step)
                tau = self.params.thrust_tau
                thrust = x.thrust * math.exp(-h / tau) if tau > 0.0 else np.zeros(1)
                self.state = self._last_good = VehicleState(x.p, x.v, x.R, x.omega, thrust)
            self.t += h
            return []
        rates, u = self.command_for(sp, h)
        self.last_rates_cmd, self.last_thrust_u = rates, u
        thrust_n = self.params.thrust_scale * self.params.thrust_curve.thrust(u) if u > 0.0 else 0.0
        force = self.external_force(self.t, self.state).reshape(1, 3) if self._aero_on else self._force_or_none
        x = step(
            self.state, rates.reshape(1, 3), np.array([thrust_n]), h, self._vparams, force,
            method=self.params.integrator,
        )
        self.t += h
        self.state, events = self._clamp(x)
        return events

    def advance_to(self, t: float, sp: Setpoint, max_steps: int | None = None) -> tuple[int, float, list[str]]:
        """Integrate from the model time to exactly ``t`` [s] under ``sp``: the span in :func:`substeps` equal steps,
        none longer than the model's step, the last landing on ``t`` (the model time is then ``t``, bit for bit).

        So the state after the call is the state at ``t`` and a setpoint handed over at ``t`` acts from ``t``,
        whatever the caller's period (real time or lockstep, any loop or motion-capture rate); the same calls give
        the same steps (lockstep stays deterministic). A ``t`` at or before the model time does nothing.

        At most ``max_steps`` steps are taken (default: ``MAX_CATCH_UP_S`` of them); if the caller fell further
        behind, that many whole steps are flown and the model time then jumps to ``t`` (real-time catch-up is
        bounded) and the skipped time is returned. A stall shorter than the bound is flown, with the setpoint in
        force, as a vehicle flies through a link stall; a jump freezes the vehicle while the formation's time goes
        on, which no vehicle does.

        Returns:
            ``(steps taken, skipped time [s], clamp names)``.
        """
        span = t - self.t
        n = substeps(span, self.dt)
        if n == 0:
            return 0, 0.0, []
        events: list[str] = []
        limit = max_steps if max_steps is not None else math.ceil(MAX_CATCH_UP_S / self.dt)
        if n <= limit:
            h = span / n
            for _ in range(n):
                events.extend(self.step(sp, h))
            self.t = float(t)  # the sum of the steps is t to rounding: land on it exactly
            return n, 0.0, events
        for _ in range(limit):
            events.extend(self.step(sp))
        skipped = t - self.t
        self.t = float(t)
        return limit, skipped, events

    def _clamp(self, x: VehicleState) -> tuple[VehicleState, list[str]]:
        """Keep the state sane: finite, below the ceiling, under the speed limit, within range."""
        events: list[str] = []
        # One scalar test (a NaN or inf anywhere makes the sum non-finite): this runs every physics step, so on plain
        # floats (one vehicle: five numpy reductions cost more than the lists).
        (p0, p1, p2), (v0, v1, v2), R, w = x.p[0].tolist(), x.v[0].tolist(), x.R[0].tolist(), x.omega[0].tolist()
        if not math.isfinite(p0 + p1 + p2 + v0 + v1 + v2 + sum(R[0]) + sum(R[1]) + sum(R[2]) + sum(w)
                             + sum(x.thrust.tolist())):
            good = self._last_good
            p = good.p.copy()
            p[:, 2] = self.params.floor_z
            rest = hover_state(p, self._vparams.mass, math.atan2(good.R[0, 1, 0], good.R[0, 0, 0]))
            self._integral[:] = 0.0
            return VehicleState(rest.p, rest.v, rest.R, rest.omega, np.zeros(1)), [CLAMP_NONFINITE]
        p, v = x.p, x.v
        top = self.params.floor_z - self.params.ceiling
        if p2 < top:
            p, v = p.copy(), v.copy()
            p[0, 2] = top
            v[0, 2] = max(v[0, 2], 0.0)
            v2 = float(v[0, 2])
            events.append(CLAMP_ALTITUDE)
        speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if speed > self.params.max_speed:
            v = v * (self.params.max_speed / speed)
            events.append(CLAMP_SPEED)
        r = math.hypot(p0, p1)
        if r > self.params.max_range:
            p = p.copy()
            p[0, :2] *= self.params.max_range / r
            events.append(CLAMP_RANGE)
        if events:
            x = VehicleState(p, v, x.R, x.omega, x.thrust)
        self._last_good = x
        return x, events
