"""Offline closed-loop simulator of a whole formation (numpy only).

The paper's vehicle model (``sim/vehicle.py``) in closed loop with the control law (``control/law.py`` primitives,
vectorised over the formation). Control either at every integrator stage (``control_hz=None``: continuous, the paper's
simulation) or computed at a fixed rate and held (33 Hz, like the flights), optional first-order lag on body rates and
thrust. Fixed-step RK4, attitude kept on SO(3); every discontinuity of the desired trajectory (the S2 kink at
t = 40 s) is made a step boundary, so no RK stage straddles it.

The simulator evaluates the followers' law exactly as a follower could: from bearings, relative velocities and distances
formed from the simulated states; absolute positions enter only the leader's law and the error records.
``SimOptions.law = "as_published"`` flies the paper's MATLAB law instead (``control/as_published.py``), whose
absolute damping uses each follower's own velocity: what the published figures were made with, not what a follower
can measure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from bpe_quadrotor_ros.control import as_published, law
from bpe_quadrotor_ros.control.law import BoolArray
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.thrust_curve import ThrustCurve
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim import vehicle
from bpe_quadrotor_ros.sim.vehicle import STEP_TOL


class TrajectoryLike(Protocol):
    """What the simulator needs of a desired formation trajectory (``control.trajectory.FormationTrajectory``)."""

    @property
    def ids(self) -> tuple[int, ...]: ...

    @property
    def breakpoints(self) -> tuple[float, ...]: ...

    def sample_many(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class SimAgent:
    """One agent of the simulated formation.

    Attributes:
        id: agent id (1 = leader); role: "leader" or "follower"; neighbours: neighbour ids.
        gains: control gains; mass: the controller's mass [kg]; yaw_ref: desired yaw [rad].
    """

    id: int
    role: str
    neighbours: tuple[int, ...]
    gains: Gains
    mass: float
    yaw_ref: float = 0.0


@dataclass(frozen=True)
class SimOptions:
    """Simulation options.

    Attributes:
        duration: simulated time [s].
        dt: integrator step [s] (continuous control: also the control step).
        control_hz: None = continuous control (at every RK stage); else a held command at this rate [Hz].
        rate_tau, thrust_tau: first-order inner-loop time constants [s] (0 = ideal, the paper's model).
        position_offset: largest initial follower position offset from its desired position [m].
        velocity_offset: largest initial follower velocity offset [m/s].
        seed: seed of the initial offsets.
        record_every: keep every k-th step in the result.
        mass_scale: true mass / controller mass (robustness tests).
        initial_p, initial_v: optional (n, 3) initial positions/velocities overriding the seeded offsets.
        vectorise: the law and the vehicle model on whole arrays (True) or row by row (False); None: by formation
            size, from ``VECTORISE_FROM`` agents on. Both give the same result to rounding.
        law: ``"corrected"`` (the project's, ``control/law.py``) or ``"as_published"`` (the paper's MATLAB,
            ``control/as_published.py``: absolute damping, the printed feed-forward sign, no saturation, no
            collision term, no yaw hold; the agents' gains are used as they are).

    Sampled-data effects of a flight (docs/measurements.md). Each is off by default; with all of them off the run is
    exactly the one above. Any of them needs ``control_hz`` (a held command) and selects the event-driven path: the
    control ticks, motion-capture samples and command arrivals are events on the time line, the plant is integrated
    between them in steps of at most ``dt`` (``"rk4"``: the grid ``k dt`` with every event added as a step
    boundary; ``"midpoint"``/``"euler"``: as the mock's physics does, :func:`physics_grid`: every event, every loop
    time of ``autopilot_hz`` and every ``physics_stops`` time is a stop, each span between two stops flown in the
    fewest equal steps no longer than ``dt``). Random draws come from ``default_rng([seed, 1])`` (clock phase) and
    ``default_rng([seed, 2])`` (tick jitter).

    Attributes:
        mocap_hz: motion-capture rate [Hz]: the law sees the newest sample, held (None: the state at the tick).
        mocap_latency: capture -> available to the controller [s] (a latency L delays every measurement by L).
        control_jitter: scale [s] of the control tick's lateness, |N(0, control_jitter)| per tick (< a period/2).
        command_latency: tick -> the command reaches the vehicle [s] (the law's compute time + MAVLink transport).
        autopilot_hz: the vehicle's loop rate [Hz]: a command that arrived takes effect at its next loop time
            (None: on arrival). Motion capture is taken on the same clock.
        autopilot_early: the command taken at a loop time flies from the previous loop time (the mock's loop
            handles the received setpoint first, then integrates the physics up to now with it).
        vehicle_clock_phase: offset [s] of the vehicle's clock (motion-capture and loop times are
            ``phase + k / rate``); None: seeded, uniform over one period.
        integrator: plant integration (``sim/vehicle.step``): ``"rk4"``, or the mock's steps of at most dt
            landing on every stop, ``"midpoint"`` (its physics) or ``"euler"`` (semi-implicit Euler, for comparison).
        physics_stops: further times [s] the plant integration stops at exactly (step boundaries), e.g. a lockstep
            flight's loop times, where the mock's physics lands whether or not a control event happens there
            (scripts/compare_lockstep.py); times outside ``[0, duration]`` are ignored.
        fixed_physics_grid: physics on a fixed grid of its own instead of landing on the loop times
            (``"midpoint"``/``"euler"`` only; a row of the error budget): the plant on the grid ``k dt``, every
            event taking effect at the nearest step boundary (stepped while ``t + dt/2 <= now``), so a sample holds
            the state up to ``dt/2`` from its time and a command acts up to ``dt/2`` off its loop time.
        thrust_curve: the controller's thrust curve: the law's thrust [N] becomes a command in [0, 1] (clipped)
            and back through ``vehicle_thrust_curve`` (None: no conversion).
        vehicle_thrust_curve: the vehicle's curve (None: the controller's; another one is a thrust-curve mismatch).
        mavlink_float32: the rates and normalised thrust travel as float32 (SET_ATTITUDE_TARGET).
        max_rate: body-rate commands are clipped to +-max_rate [rad/s] by the vehicle (None: no clip).
        timeline: an explicit control time line instead of the one above: ``(tick, measured, applied)``, three
            (k,) arrays [s], per control tick the time the desired trajectory is sampled at, the time of the state
            it measures and the time from which its command flies (``measured`` and ``applied`` non-decreasing,
            ``applied >= measured``), e.g. the ticks of a lockstep flight (scripts/compare_lockstep.py). It
            replaces ``control_jitter``, ``mocap_hz``, ``mocap_latency``, ``command_latency``, ``autopilot_hz``
            and ``autopilot_early`` (giving one of them too is an error); ``control_hz`` must still be set (the
            command is held). Ticks measuring after ``duration`` are dropped.
    """

    duration: float
    dt: float = 0.01
    control_hz: float | None = None
    rate_tau: float = 0.0
    thrust_tau: float = 0.0
    position_offset: float = 1.5
    velocity_offset: float = 1.0
    seed: int = 0
    record_every: int = 1
    mass_scale: float = 1.0
    initial_p: FloatArray | None = None
    initial_v: FloatArray | None = None
    vectorise: bool | None = None
    law: str = "corrected"
    mocap_hz: float | None = None
    mocap_latency: float = 0.0
    control_jitter: float = 0.0
    command_latency: float = 0.0
    autopilot_hz: float | None = None
    autopilot_early: bool = False
    vehicle_clock_phase: float | None = None
    integrator: str = "rk4"
    thrust_curve: ThrustCurve | None = None
    vehicle_thrust_curve: ThrustCurve | None = None
    mavlink_float32: bool = False
    max_rate: float | None = None
    timeline: tuple[FloatArray, FloatArray, FloatArray] | None = None
    physics_stops: FloatArray | None = None
    fixed_physics_grid: bool = False

    @property
    def sampled(self) -> bool:
        """Whether any sampled-data effect is on (the event-driven path)."""
        return (
            self.mocap_hz is not None
            or self.mocap_latency != 0.0
            or self.control_jitter != 0.0
            or self.command_latency != 0.0
            or self.autopilot_hz is not None
            or self.autopilot_early
            or self.integrator != "rk4"
            or self.thrust_curve is not None
            or self.vehicle_thrust_curve is not None
            or self.mavlink_float32
            or self.max_rate is not None
            or self.timeline is not None
            or self.physics_stops is not None
            or self.fixed_physics_grid
        )


@dataclass(frozen=True)
class SimResult:
    """Recorded time series (k samples, n agents in id order).

    Attributes:
        t: (k,) [s]; ids: agent ids of the rows.
        p, v: (k, n, 3) [m], [m/s] NED; R: (k, n, 3, 3); p_star, v_star: (k, n, 3) desired.
        u_c: (k, n, 3) collision term [m/s^2].
        min_distance: (k, n) smallest neighbour distance [m] (inf for the leader).
        accel_saturated, tilt_saturated, inside_safety_radius: (k, n) bool flags of the command in force.
        r3_star: (k, n, 3) desired body axis; thrust: (k, n) [N].
        wall_time_s: wall-clock time of the run [s].
    """

    t: FloatArray
    ids: tuple[int, ...]
    p: FloatArray
    v: FloatArray
    R: FloatArray
    p_star: FloatArray
    v_star: FloatArray
    u_c: FloatArray
    min_distance: FloatArray
    accel_saturated: FloatArray
    tilt_saturated: FloatArray
    inside_safety_radius: FloatArray
    r3_star: FloatArray
    thrust: FloatArray
    wall_time_s: float = 0.0
    edges: tuple[tuple[int, int], ...] = field(default=())

    @property
    def position_error(self) -> FloatArray:
        """(k, n) |p - p*| [m]."""
        out: FloatArray = np.linalg.norm(self.p - self.p_star, axis=-1)
        return out

    @property
    def velocity_error(self) -> FloatArray:
        """(k, n) |v - v*| [m/s]."""
        out: FloatArray = np.linalg.norm(self.v - self.v_star, axis=-1)
        return out

    @property
    def attitude_error(self) -> FloatArray:
        """(k, n) |R e3 - r3*| (thrust-axis tracking error)."""
        out: FloatArray = np.linalg.norm(self.R[..., :, 2] - self.r3_star, axis=-1)
        return out


class _Command(NamedTuple):
    omega: FloatArray
    thrust: FloatArray
    u_c: FloatArray
    r3: FloatArray
    edge_dist: FloatArray
    acc_sat: BoolArray
    tilt_sat: BoolArray
    inside: BoolArray


class _Recording:
    """The recorded samples of a run: every ``record_every``-th grid step and the last one."""

    def __init__(self, k_total: int, record_every: int, n: int) -> None:
        idx = np.arange(0, k_total, max(1, record_every))
        if idx[-1] != k_total - 1:
            idx = np.append(idx, k_total - 1)
        self.idx = idx
        self.due = np.zeros(k_total, dtype=bool)
        self.due[idx] = True
        m = len(idx)
        self.p, self.v, self.R = np.zeros((m, n, 3)), np.zeros((m, n, 3)), np.zeros((m, n, 3, 3))
        self.u_c, self.r3 = np.zeros((m, n, 3)), np.zeros((m, n, 3))
        self.thrust, self.dist = np.zeros((m, n)), np.zeros((m, n))
        self.acc, self.tilt, self.inside = (np.zeros((m, n), dtype=bool) for _ in range(3))
        self._k = 0

    def record(self, p: FloatArray, v: FloatArray, R: FloatArray, c: _Command, ctrl: FormationController) -> None:
        """The state and the command in force at the next recorded step."""
        k = self._k
        self.p[k], self.v[k], self.R[k] = p, v, R
        self.u_c[k], self.r3[k], self.thrust[k], self.dist[k] = c.u_c, c.r3, c.thrust, ctrl.min_distances(
            c.edge_dist)
        self.acc[k], self.tilt[k], self.inside[k] = c.acc_sat, c.tilt_sat, c.inside
        self._k = k + 1

    def result(self, grid: FloatArray, p_star: FloatArray, v_star: FloatArray, ctrl: FormationController,
               wall_time_s: float) -> SimResult:
        """The run's :class:`SimResult` (``p_star``, ``v_star``: desired values on the whole grid)."""
        i = self.idx
        return SimResult(
            t=grid[i], ids=ctrl.ids, p=self.p, v=self.v, R=self.R, p_star=p_star[i], v_star=v_star[i],
            u_c=self.u_c, min_distance=self.dist, accel_saturated=self.acc, tilt_saturated=self.tilt,
            inside_safety_radius=self.inside, r3_star=self.r3, thrust=self.thrust, wall_time_s=wall_time_s,
            edges=ctrl.edges,
        )


class _LawOps(NamedTuple):
    """The law's primitives one formation path uses (``control.law``: row by row, or ``*_batched``)."""

    bearing_terms: Callable[..., FloatArray]
    collision_terms: Callable[..., tuple[FloatArray, BoolArray]]
    saturate: Callable[..., tuple[FloatArray, BoolArray, BoolArray]]
    thrust_and_axis: Callable[..., tuple[FloatArray, FloatArray]]
    yaw_errors: Callable[..., FloatArray]
    body_rates: Callable[..., FloatArray]


def _law_ops(batched: bool) -> _LawOps:
    """The primitives, looked up in ``control.law`` at each call (the errata tests swap a printed equation in)."""
    if batched:
        return _LawOps(law.bearing_terms_batched, law.collision_terms_batched, law.saturate_batched,
                       law.thrust_and_axis_batched, law.yaw_errors_batched, law.body_rates_batched)
    return _LawOps(law.bearing_terms, law.collision_terms, law.saturate, law.thrust_and_axis, law.yaw_errors,
                   law.body_rates)


class FormationController:
    """The control law of a whole formation, vectorised: every agent's command from the stacked state.

    Followers use only g_ij (from p_j - p_i), v_ij, |p_ij| (collision term), their attitude and the desired
    trajectories.
    """

    def __init__(
        self, agents: Sequence[SimAgent], collision: CollisionParams, limits: Limits, vectorise: bool | None = None,
        law: str = "corrected",
    ) -> None:
        if law not in as_published.LAWS:
            raise InputError(f"law: one of {', '.join(as_published.LAWS)}, got {law!r}")
        self.law = law
        self.ids = tuple(a.id for a in agents)
        self.vectorise = len(agents) >= VECTORISE_FROM if vectorise is None else bool(vectorise)
        row = {a.id: r for r, a in enumerate(agents)}
        self.n = len(agents)
        leaders = [r for r, a in enumerate(agents) if a.role == "leader"]
        if len(leaders) != 1:
            raise InputError(f"agents: need exactly one leader, got {len(leaders)}")
        self.leader = leaders[0]
        ei, ej = [], []
        for r, a in enumerate(agents):
            if a.role == "leader":
                continue
            if not a.neighbours:
                raise InputError(f"agent {a.id}: a follower needs at least one neighbour")
            for j in a.neighbours:
                ei.append(r)
                ej.append(row[j])
        self.edges = tuple((agents[i].id, agents[j].id) for i, j in zip(ei, ej, strict=True))
        self.I, self.J = np.array(ei, dtype=int), np.array(ej, dtype=int)
        self.M = np.zeros((self.n, len(ei)))  # incidence: sums edge terms into their follower's row
        self.M[self.I, np.arange(len(ei))] = 1.0
        self.D = np.zeros((len(ei), self.n))  # signed incidence: (D @ x)_e = x_j - x_i
        self.D[np.arange(len(ei)), self.J] += 1.0
        self.D[np.arange(len(ei)), self.I] -= 1.0
        self.kp_e = np.array([agents[i].gains.kp for i in ei])
        self.kd_e = np.array([agents[i].gains.kd for i in ei])
        self.edge_rows = self.I
        self.ko_e = np.array([agents[i].gains.ko for i in ei])
        self.use_collision = bool(np.any(self.ko_e > 0.0))
        la = agents[self.leader]
        self.kp_l, self.kd_l = la.gains.kp, la.gains.kd
        self.kp_rows, self.kd_rows = np.zeros((self.n, 1)), np.zeros((self.n, 1))
        self.kp_rows[self.leader], self.kd_rows[self.leader] = self.kp_l, self.kd_l
        self.mass = np.array([a.mass for a in agents])
        self.kd_agents = np.array([a.gains.kd for a in agents])
        self.n_gain = np.array([a.gains.n for a in agents])
        self.k_yaw = np.array([a.gains.k_yaw for a in agents])
        self.yaw_ref = np.array([a.yaw_ref for a in agents])
        self.collision, self.limits = collision, limits

    def relative(self, ps: FloatArray, vs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Desired relative positions and velocities per edge: (..., E, 3) from (..., n, 3) desired p*, v*."""
        return ps[..., self.J, :] - ps[..., self.I, :], vs[..., self.J, :] - vs[..., self.I, :]

    def command(self, p: FloatArray, v: FloatArray, R: FloatArray, d: Desired) -> _Command:
        """Commands of all agents from (n, 3) p, v, (n, 3, 3) R and the desired values at this time.

        One sequence of operations, on the law's row-by-row primitives (a few vehicles) or its batched ones (large
        formations, :attr:`vectorise`): the same result to rounding. ``law = "as_published"``:
        :meth:`command_as_published`."""
        if self.law == "as_published":
            return self.command_as_published(p, v, R, d)
        ops = _law_ops(self.vectorise)
        if self.vectorise:
            p_ij = p[self.J] - p[self.I]  # the rows D @ p gives: 1 p_j - 1 p_i plus exact zeros
            dist = np.sqrt(np.einsum("ij,ij->i", p_ij, p_ij))
            v_ij = v[self.J] - v[self.I]
        else:
            p_ij = self.D @ p  # p_j - p_i per edge, as one product with the signed incidence matrix
            dist = np.sqrt((p_ij * p_ij) @ _ONES3)
            v_ij = self.D @ v
        g = p_ij / dist[:, None]
        terms = ops.bearing_terms(g, d.p_ij, v_ij - d.v_ij, self.kp_e, self.kd_e)
        # leader row: its PD law on its own position (kp_rows/kd_rows are zero on every follower row)
        u = d.u + self.M @ terms - self.kp_rows * (p - d.p) - self.kd_rows * (v - d.v)
        u_c: FloatArray = _ZEROS3
        inside: BoolArray = _FALSE
        if self.use_collision:
            cterms, cin = ops.collision_terms(g, v_ij, dist, self.ko_e, self.collision)
            u_c = self.M @ cterms
            inside = (self.M @ cin.astype(float)) > 0.0
            u = u + u_c
        u, acc_sat, tilt_sat = ops.saturate(u, self.limits)
        T, r3 = ops.thrust_and_axis(u, self.mass)
        yaw_err = ops.yaw_errors(R, self.yaw_ref)
        omega = ops.body_rates(R, r3, T, d.j, self.mass, self.n_gain, self.k_yaw, yaw_err)
        return _Command(omega, T, u_c, r3, dist, acc_sat, tilt_sat, inside)

    def command_as_published(self, p: FloatArray, v: FloatArray, R: FloatArray, d: Desired) -> _Command:
        """Commands of all agents under the paper's MATLAB law (``control/as_published.py``, docs/control.md#as-
        published): ``u_i = u_i* + sum_j -k_p P(g_ij) p_ij* - k_d (v_i - v_i*)`` for every agent, the leader's PD on
        top, thrust and axis as corrected (E3), the printed "+" feed-forward, no saturation, collision or yaw term."""
        p_ij = p[self.J] - p[self.I]
        dist = np.sqrt(np.einsum("ij,ij->i", p_ij, p_ij))
        g = p_ij / dist[:, None]
        u = (d.u + self.M @ as_published.bearing_terms(g, d.p_ij, self.kp_e)
             + as_published.damping(v, d.v, self.kd_agents) - self.kp_rows * (p - d.p) - self.kd_rows * (v - d.v))
        T, r3 = law.thrust_and_axis_batched(u, self.mass)
        omega = as_published.body_rates(R, r3, T, d.j, self.mass, self.n_gain)
        none = np.zeros(self.n, dtype=bool)
        return _Command(omega, T, np.zeros((self.n, 3)), r3, dist, none, none, none)

    def min_distances(self, edge_dist: FloatArray) -> FloatArray:
        """(n,) smallest neighbour distance per agent from (E,) edge distances (inf for the leader)."""
        if self.vectorise:
            out_v = np.full(self.n, math.inf)
            np.minimum.at(out_v, self.I, edge_dist)
            return out_v
        out = [math.inf] * self.n
        for i, d in zip(self.I.tolist(), edge_dist.tolist(), strict=True):
            out[i] = min(out[i], d)
        return np.array(out)


# From this many agents on, the controller and the vehicle model take their batched numpy paths (fewer: the row loops,
# tuned for a few vehicles); sim/vehicle.py holds the measured break-even.
VECTORISE_FROM = vehicle.VECTORISE_FROM

_ZEROS3 = np.zeros(3)
_ONES3 = np.ones(3)
_FALSE = np.zeros(1, dtype=bool)


@dataclass(frozen=True)
class Desired:
    """Desired values at one time: (n, 3) p, v, u (= a*), j for all agents, (E, 3) p_ij*, v_ij* per edge."""

    p: FloatArray
    v: FloatArray
    u: FloatArray
    j: FloatArray
    p_ij: FloatArray
    v_ij: FloatArray


class _DesiredTable:
    """Desired values at a set of times, evaluated once and vectorised over time."""

    def __init__(self, trajectory: TrajectoryLike, t: FloatArray, ctrl: FormationController) -> None:
        self.P, self.V, self.A, self.J = trajectory.sample_many(t)
        self.Pij, self.Vij = ctrl.relative(self.P, self.V)

    def __getitem__(self, k: int) -> Desired:
        return Desired(self.P[k], self.V[k], self.A[k], self.J[k], self.Pij[k], self.Vij[k])


def initial_state(
    agents: Sequence[SimAgent], p0: FloatArray, v0: FloatArray, options: SimOptions, true_mass: float
) -> vehicle.VehicleState:
    """Initial state: the leader on its trajectory, followers offset by seeded random vectors (the paper's protocol)."""
    rng = np.random.default_rng(options.seed)
    n = len(agents)
    p, v = p0.copy(), v0.copy()
    for r, a in enumerate(agents):
        if a.role == "leader":
            continue
        for arr, mag in ((p, options.position_offset), (v, options.velocity_offset)):
            d = rng.normal(size=3)
            arr[r] += mag * rng.uniform(0.5, 1.0) * d / np.linalg.norm(d)
    if options.initial_p is not None:
        p = np.array(options.initial_p, dtype=np.float64)
    if options.initial_v is not None:
        v = np.array(options.initial_v, dtype=np.float64)
    x = vehicle.hover_state(p, true_mass)
    yaw = np.array([a.yaw_ref for a in agents])
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return vehicle.VehicleState(p, v, R, x.omega, np.array([a.mass for a in agents]) * 9.81)


def _time_grid(duration: float, dt: float, breakpoints: Sequence[float], control_dt: float | None) -> FloatArray:
    """Step boundaries: uniform steps of at most dt (held control: each control period split evenly), plus every
    trajectory breakpoint, so that no RK stage straddles a discontinuity of the desired trajectory."""
    if control_dt is None:
        n = int(math.ceil(duration / dt - 1e-9))
        base = np.linspace(0.0, n * dt, n + 1)
    else:
        sub = max(1, int(math.ceil(control_dt / dt - 1e-9)))
        n = int(math.ceil(duration / control_dt - 1e-9)) * sub
        base = np.linspace(0.0, n * control_dt / sub, n + 1)
    bps = np.array([b for b in breakpoints if 0.0 < b < duration])
    grid = np.unique(np.round(np.concatenate([base, bps]), 12))
    grid = grid[grid <= duration + 1e-12]
    # drop slivers next to breakpoints so no step is much shorter than dt/100 (keep the breakpoints themselves)
    keep = np.concatenate([[True], np.diff(grid) > dt * 1e-2])
    keep |= np.isin(grid, bps)
    out: FloatArray = grid[keep]
    return out


def simulate(
    agents: Sequence[SimAgent],
    trajectory: TrajectoryLike,
    collision: CollisionParams,
    limits: Limits,
    options: SimOptions,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Run the closed loop and record it.

    Args:
        agents: the agents, ids 1..n in order (id 1 the leader).
        trajectory: desired formation trajectory (rows in the same id order).
        collision, limits: law parameters.
        options: simulation options.
        progress: optional callback receiving the simulated time [s] about once per simulated second.
    """
    if tuple(a.id for a in agents) != tuple(trajectory.ids):
        raise InputError(f"agents {[a.id for a in agents]} do not match the trajectory's ids {list(trajectory.ids)}")
    if options.duration <= 0.0 or options.dt <= 0.0:
        raise InputError("options: duration and dt must be > 0")
    wall0 = time.perf_counter()
    ctrl = FormationController(agents, collision, limits, options.vectorise, options.law)
    true_mass = float(np.mean(ctrl.mass)) * options.mass_scale
    params = vehicle.VehicleParams(
        mass=true_mass, rate_tau=options.rate_tau, thrust_tau=options.thrust_tau, vectorise=ctrl.vectorise
    )
    if np.ptp(ctrl.mass) > 0.0:
        raise InputError("simulate: agents with different masses are not supported by the offline simulator")
    control_dt = None if options.control_hz is None else 1.0 / options.control_hz
    if options.sampled:
        return _simulate_sampled(agents, trajectory, ctrl, params, options, true_mass, progress, wall0)
    grid = _time_grid(options.duration, options.dt, trajectory.breakpoints, control_dt)
    # Desired states at every step start, midpoint and end, evaluated once, vectorised over time.
    mids = 0.5 * (grid[:-1] + grid[1:])
    # Stage times sit strictly inside a step or at its start: a breakpoint is only ever a step start, where sample()
    # returns the right-hand limit; the end stage of a step uses the left-hand limit (evaluated just before).
    ends = grid[1:] - 1e-9
    D0, Dm, De = (_DesiredTable(trajectory, tt, ctrl) for tt in (grid, mids, ends))
    if control_dt is None and options.dt * float(ctrl.n_gain.max()) > 2.5:
        # RK4 is stable on the real axis up to |lambda dt| = 2.78; the attitude loop has lambda = -n.
        raise InputError(
            f"dt: {options.dt} s is too long for continuous control with attitude gain n = {ctrl.n_gain.max()}: "
            f"use dt <= {2.5 / ctrl.n_gain.max():.3g} s"
        )

    x = initial_state(agents, D0.P[0], D0.V[0], options, true_mass)
    k_total = len(grid)
    rec = _Recording(k_total, options.record_every, len(agents))

    held: _Command | None = None
    next_control = 0.0
    next_progress = 1.0
    X = vehicle.pack(x)  # the state travels packed (n, 19): RK sums are single operations
    for k in range(k_total):
        t = grid[k]
        p, v, R = X[:, 0:3], X[:, 3:6], X[:, 6:15].reshape(-1, 3, 3)
        if control_dt is None:
            cmd0 = ctrl.command(p, v, R, D0[k])
        elif held is None or t >= next_control - 1e-9:
            held = ctrl.command(p, v, R, D0[k])
            next_control += control_dt
        if rec.due[k]:
            rec.record(p, v, R, held if held is not None else cmd0, ctrl)
        if k == k_total - 1:
            break
        h = grid[k + 1] - t
        if held is not None:
            X = vehicle.pack(vehicle.step(vehicle.unpack(X), held.omega, held.thrust, h, params))
        else:
            X = _rk4_closed_loop(X, h, ctrl, params, cmd0, Dm[k], De[k])
        if progress is not None and t >= next_progress:
            progress(float(t))
            next_progress += 1.0
        if not math.isfinite(X[:, 0:6].sum()):
            raise InputError(f"simulation diverged at t = {t:.3f} s (non-finite state)")
    return rec.result(grid, D0.P, D0.V, ctrl, time.perf_counter() - wall0)


def _rk4_closed_loop(
    X: FloatArray,
    h: float,
    ctrl: FormationController,
    params: vehicle.VehicleParams,
    c1: _Command,
    mid: Desired,
    end: Desired,
) -> FloatArray:
    """One RK4 step of the shared vehicle model (packed (n, 19) state) with the control law evaluated at every
    stage (continuous control); R is put back on SO(3) and ideal inner loops take the last stage's command."""
    k1 = vehicle.packed_derivative(X, c1.omega, c1.thrust, params)
    X2 = X + (0.5 * h) * k1
    c2 = ctrl.command(X2[:, 0:3], X2[:, 3:6], X2[:, 6:15].reshape(-1, 3, 3), mid)
    k2 = vehicle.packed_derivative(X2, c2.omega, c2.thrust, params)
    X3 = X + (0.5 * h) * k2
    c3 = ctrl.command(X3[:, 0:3], X3[:, 3:6], X3[:, 6:15].reshape(-1, 3, 3), mid)
    k3 = vehicle.packed_derivative(X3, c3.omega, c3.thrust, params)
    X4 = X + h * k3
    c4 = ctrl.command(X4[:, 0:3], X4[:, 3:6], X4[:, 6:15].reshape(-1, 3, 3), end)
    k4 = vehicle.packed_derivative(X4, c4.omega, c4.thrust, params)
    Xn = X + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    Xn[:, 6:15] = vehicle.orthonormalize_rows9(Xn[:, 6:15], params.vectorise)
    if params.rate_tau <= 0.0:
        Xn[:, 15:18] = c4.omega
    if params.thrust_tau <= 0.0:
        Xn[:, 18] = c4.thrust
    return Xn


def _check_sampled(options: SimOptions) -> None:
    """The sampled-data options are usable (InputError naming the option otherwise)."""
    if options.control_hz is None or not (math.isfinite(options.control_hz) and options.control_hz > 0.0):
        raise InputError("options: the sampled-data effects need a held command (control_hz > 0)")
    for name in ("mocap_hz", "autopilot_hz", "max_rate"):
        v = getattr(options, name)
        if v is not None and not (math.isfinite(v) and v > 0.0):
            raise InputError(f"options.{name}: must be a finite number > 0 or None, got {v!r}")
    for name in ("mocap_latency", "control_jitter", "command_latency"):
        v = getattr(options, name)
        if not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"options.{name}: must be a finite number >= 0, got {v!r}")
    if options.vehicle_clock_phase is not None and not math.isfinite(options.vehicle_clock_phase):
        raise InputError("options.vehicle_clock_phase: must be finite or None")
    if options.integrator not in ("rk4", "midpoint", "euler"):
        raise InputError(f"options.integrator: 'rk4', 'midpoint' or 'euler', got {options.integrator!r}")
    if options.autopilot_early and options.autopilot_hz is None:
        raise InputError("options.autopilot_early: needs autopilot_hz")
    if options.vehicle_thrust_curve is not None and options.thrust_curve is None:
        raise InputError("options.vehicle_thrust_curve: needs thrust_curve (the controller's)")
    if options.fixed_physics_grid and options.integrator == "rk4":
        raise InputError("options.fixed_physics_grid: the mock's old grid needs integrator 'midpoint' or 'euler'")
    if options.physics_stops is not None:
        stops = np.asarray(options.physics_stops, dtype=np.float64)
        if stops.ndim != 1 or not np.isfinite(stops).all():
            raise InputError("options.physics_stops: must be a (k,) array of finite times")
        if options.fixed_physics_grid:
            raise InputError("options.physics_stops: the fixed grid has no stops; give one or the other")
    if options.timeline is not None:
        clash = [name for name, on in (
            ("control_jitter", options.control_jitter != 0.0), ("mocap_hz", options.mocap_hz is not None),
            ("mocap_latency", options.mocap_latency != 0.0), ("command_latency", options.command_latency != 0.0),
            ("autopilot_hz", options.autopilot_hz is not None), ("autopilot_early", options.autopilot_early)) if on]
        if clash:
            raise InputError(f"options.timeline: replaces {', '.join(clash)}; give one or the other")
        if len(options.timeline) != 3:
            raise InputError("options.timeline: expected (tick, measured, applied)")
        tick, measured, applied = (np.asarray(a, dtype=np.float64) for a in options.timeline)
        if tick.ndim != 1 or tick.shape != measured.shape or tick.shape != applied.shape or tick.size == 0:
            raise InputError("options.timeline: tick, measured and applied must be (k,) arrays of one length k > 0")
        if not (np.isfinite(tick).all() and np.isfinite(measured).all() and np.isfinite(applied).all()):
            raise InputError("options.timeline: non-finite time")
        if measured.min() < 0.0 or np.any(np.diff(measured) < 0.0) or np.any(np.diff(applied) < 0.0):
            raise InputError("options.timeline: measured must be >= 0, measured and applied non-decreasing")
        if np.any(applied < measured):
            raise InputError("options.timeline: a command cannot fly before the state it was computed from")


class _Events(NamedTuple):
    """The sampled-data time line: per control tick k, its time, the time of the state it measures and the time from
    which its command flies [s]."""

    tick: FloatArray
    measured: FloatArray
    applied: FloatArray


def vehicle_clock_phase(options: SimOptions) -> float:
    """The offset [s] of the vehicle's clock (motion capture and loop at ``phase + k / rate``): the option, or
    seeded, uniform over one period (of the motion capture, else of the loop)."""
    if options.vehicle_clock_phase is not None:
        return float(options.vehicle_clock_phase)
    vehicle_period = 1.0 / (options.mocap_hz or options.autopilot_hz or 1.0)
    return float(np.random.default_rng([options.seed, 1]).uniform(0.0, vehicle_period))


def physics_grid(stops: FloatArray, dt: float) -> FloatArray:
    """The mock's physics steps through increasing ``stops`` [s]: each span between two consecutive stops in the
    fewest equal steps no longer than ``dt`` (``mock.model.substeps``, as ``MockModel.advance_to`` flies the span
    from one loop time to the next); the stops are grid points, bit for bit."""
    s = np.asarray(stops, dtype=np.float64)
    if s.ndim != 1 or s.size == 0 or np.any(np.diff(s) <= 0.0):
        raise InputError("physics_grid: stops must be a non-empty increasing (k,) array")
    span = np.diff(s)
    n = np.maximum(1, np.ceil(span / dt - STEP_TOL)).astype(np.int64)
    first = np.repeat(np.cumsum(n) - n, n)  # index of each step's span start in the grid
    m = np.arange(int(n.sum())) - first  # step number within its span
    out: FloatArray = np.append(np.repeat(s[:-1], n) + np.repeat(span / n, n) * m, s[-1])
    return out


def physics_stop_times(options: SimOptions, ev: _Events) -> FloatArray:
    """Where the mock-like physics stops (``"midpoint"``/``"euler"`` without the fixed grid): 0, the duration, every
    measurement and command time, every loop time of ``autopilot_hz`` and the ``physics_stops`` in between; times
    closer than ``_STOP_MERGE_S`` merged."""
    dur = options.duration
    parts = [np.array([0.0, dur]), ev.measured, ev.applied]
    if options.autopilot_hz is not None:
        ta, phase = 1.0 / options.autopilot_hz, vehicle_clock_phase(options)
        k = np.arange(math.ceil(-phase / ta - 1e-9), math.floor((dur - phase) / ta + 1e-9) + 1)
        parts.append(phase + k * ta)
    if options.physics_stops is not None:
        parts.append(np.asarray(options.physics_stops, dtype=np.float64))
    t = np.unique(np.concatenate(parts))
    t = t[(t >= 0.0) & (t < dur - _STOP_MERGE_S)]  # 0 is in: the run starts there; the end is appended
    t = t[np.concatenate([[True], np.diff(t) > _STOP_MERGE_S])]
    out: FloatArray = np.append(t, dur)
    return out


# Stops of the physics closer than this [s] are one (float sums of periods); events are matched to the stop within it.
_STOP_MERGE_S = 1e-9


def sampled_events(options: SimOptions) -> _Events:
    """Control ticks, the measurement each uses and when its command takes effect (pure; seeded by ``options``).

    With ``options.timeline``: that time line (ticks measuring after the end dropped). Otherwise ticks at
    ``k / control_hz`` plus a lateness ``|N(0, control_jitter)|`` (below half a period); the measurement is
    the newest motion-capture sample captured at least ``mocap_latency`` before the tick (continuous measurement:
    the state ``mocap_latency`` before it); the command reaches the vehicle ``command_latency`` after the tick and
    takes effect then, or at the vehicle's next loop time (``autopilot_hz``), or at the loop time before that
    (``autopilot_early``). No time is before 0 or before the measurement it was computed from.
    """
    assert options.control_hz is not None
    if options.timeline is not None:  # explicit (checked by _check_sampled); ticks measuring after the end dropped
        given = [np.asarray(a, dtype=np.float64) for a in options.timeline]
        keep = given[1] <= options.duration + 1e-9
        return _Events(given[0][keep], given[1][keep], given[2][keep])
    period = 1.0 / options.control_hz
    n_ticks = int(math.ceil(options.duration / period - 1e-9))
    tick = np.arange(n_ticks) * period
    if options.control_jitter > 0.0:
        late = np.abs(np.random.default_rng([options.seed, 2]).normal(0.0, options.control_jitter, n_ticks))
        tick = tick + np.minimum(late, 0.49 * period)
    phase = vehicle_clock_phase(options)
    tol = 1e-9
    if options.mocap_hz is not None:
        tm = 1.0 / options.mocap_hz
        m = np.floor((tick - options.mocap_latency - phase) / tm + tol)
        measured = np.where(m >= 0.0, phase + m * tm, 0.0)
    else:
        measured = tick - options.mocap_latency
    measured = np.maximum(measured, 0.0)
    arrival = tick + options.command_latency
    if options.autopilot_hz is not None:
        ta = 1.0 / options.autopilot_hz
        j = np.ceil((arrival - phase) / ta - tol)
        applied = phase + (j - 1.0 if options.autopilot_early else j) * ta
    else:
        applied = arrival
    applied = np.maximum(applied, measured)
    return _Events(np.asarray(tick, dtype=np.float64), measured, applied)


def _simulate_sampled(
    agents: Sequence[SimAgent],
    trajectory: TrajectoryLike,
    ctrl: FormationController,
    params: vehicle.VehicleParams,
    options: SimOptions,
    true_mass: float,
    progress: Callable[[float], None] | None,
    wall0: float,
) -> SimResult:
    """The event-driven run of ``simulate`` (sampled-data effects on; see ``SimOptions``)."""
    _check_sampled(options)
    ev = sampled_events(options)
    dur, dt = options.duration, options.dt
    n_steps = int(math.ceil(dur / dt - 1e-9))
    base = np.linspace(0.0, n_steps * dt, n_steps + 1)
    base = base[base <= dur + 1e-12]
    if base[-1] < dur - 1e-12:
        base = np.append(base, dur)
    if options.fixed_physics_grid:
        # physics on a fixed grid of its own: a fixed step; an event acts at the step boundary nearest to it
        # (stepped while t + dt/2 <= now)
        grid = base

        def index(t: FloatArray) -> FloatArray:
            return np.minimum(np.floor(t / dt + 0.5 + 1e-9), len(grid) - 1).astype(int)
    elif options.integrator != "rk4":
        # the mock's physics: every event and loop time a stop, the spans between in equal steps of at most dt
        grid = physics_grid(physics_stop_times(options, ev), dt)

        def index(t: FloatArray) -> FloatArray:
            # an event is its stop (the stops merged within _STOP_MERGE_S keep the first: an event is at most that
            # much after its stop)
            return np.minimum(np.searchsorted(grid, np.asarray(t) - _STOP_MERGE_S), len(grid) - 1).astype(int)
    else:
        events = np.concatenate([ev.measured, ev.applied])
        if options.physics_stops is not None:
            events = np.concatenate([events, np.asarray(options.physics_stops, dtype=np.float64)])
        events = events[(events >= 0.0) & (events < dur)]
        grid = np.unique(np.round(np.concatenate([base, events]), 12))

        def index(t: FloatArray) -> FloatArray:
            return np.minimum(np.searchsorted(grid, np.round(t, 12)), len(grid) - 1).astype(int)

    meas_idx = index(ev.measured)
    app_idx = np.maximum(index(ev.applied), meas_idx)
    P, V, A, J = trajectory.sample_many(ev.tick)
    Pij, Vij = ctrl.relative(P, V)
    Ps, Vs, _, _ = trajectory.sample_many(grid)

    x = initial_state(agents, Ps[0], Vs[0], options, true_mass)
    n, k_total = len(agents), len(grid)
    rec = _Recording(k_total, options.record_every, n)

    # Until the first command takes effect the vehicles hover as they started (rates 0, thrust m g).
    hover = _Command(
        x.omega.copy(),
        x.thrust.copy(),
        np.zeros((n, 3)),
        np.tile(np.array([0.0, 0.0, 1.0]), (n, 1)),
        np.full(len(ctrl.I), math.inf),
        np.zeros(n, dtype=bool),
        np.zeros(n, dtype=bool),
        np.zeros(n, dtype=bool),
    )
    current, current_u = hover, (hover.omega, hover.thrust)
    pending: list[tuple[int, _Command, tuple[FloatArray, FloatArray]]] = []
    k_next, n_ticks = 0, len(ev.tick)
    method = options.integrator
    next_progress = 1.0
    for i in range(k_total):
        t = grid[i]
        p, v, R = x.p, x.v, x.R
        while k_next < n_ticks and meas_idx[k_next] == i:
            d = Desired(P[k_next], V[k_next], A[k_next], J[k_next], Pij[k_next], Vij[k_next])
            c = ctrl.command(p, v, R, d)
            pending.append((int(app_idx[k_next]), c, _actuate(c, options)))
            k_next += 1
        while pending and pending[0][0] <= i:
            _, current, current_u = pending.pop(0)
        if rec.due[i]:
            rec.record(p, v, R, current, ctrl)
        if i == k_total - 1:
            break
        x = vehicle.step(x, current_u[0], current_u[1], grid[i + 1] - t, params, method=method)
        if progress is not None and t >= next_progress:
            progress(float(t))
            next_progress += 1.0
        if not math.isfinite(float(x.p.sum() + x.v.sum())):
            raise InputError(f"simulation diverged at t = {t:.3f} s (non-finite state)")
    return rec.result(grid, Ps, Vs, ctrl, time.perf_counter() - wall0)


def _actuate(c: _Command, options: SimOptions) -> tuple[FloatArray, FloatArray]:
    """What the vehicle flies for a command: (n, 3) rates [rad/s, FRD] and (n,) thrust [N] after the MAVLink edge
    (thrust curves, float32) and the vehicle's rate clip."""
    omega, thrust = c.omega, c.thrust
    if options.mavlink_float32:
        omega = omega.astype(np.float32).astype(np.float64)
    if options.thrust_curve is not None:
        ctrl_curve = options.thrust_curve
        veh_curve = options.vehicle_thrust_curve or ctrl_curve
        u = [ctrl_curve.command(T)[0] for T in thrust.tolist()]
        if options.mavlink_float32:
            u = np.array(u, dtype=np.float32).astype(np.float64).tolist()
        # the mock flies no thrust at u = 0 (MockModel.step)
        thrust = np.array([veh_curve.thrust(x) if x > 0.0 else 0.0 for x in u], dtype=np.float64)
    if options.max_rate is not None:
        omega = np.clip(omega, -options.max_rate, options.max_rate)
    return omega, thrust
