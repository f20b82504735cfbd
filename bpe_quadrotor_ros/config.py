"""The one YAML -> validated configuration module: one file per experiment describes the whole formation.

:func:`load_config` reads an experiment YAML (see ``config/*.yaml``) into a frozen :class:`FormationConfig`.
Every problem is a :class:`~bpe_quadrotor_ros.errors.ConfigError` of the form ``"<file>: <key path>: <reason>"``
(graph problems a :class:`~bpe_quadrotor_ros.errors.TopologyError`): malformed YAML, unknown keys (with the
closest known key), missing keys, wrong types (a bool is not a number), non-finite numbers, bad gains, a sensing
graph that is not a leader-follower tree numbered as docs/control.md requires (with the renumbering that fixes
it), eps ordering (docs/control.md E2), trajectory ids that do not match the agents, a desired trajectory that
leaves the geofence, numbers outside their sane range (every rate, duration, step and count has one, given in the
error), duplicate keys at any level (with both lines).

Hostile input is refused cheaply, before any work that grows with it: files over :data:`MAX_FILE_BYTES`, text that
is not UTF-8, documents whose alias expansion exceeds :data:`MAX_NODES` nodes or :data:`MAX_EXPANDED_CHARS`
characters ("billion laughs"), nesting deeper than :data:`MAX_DEPTH`, scalars longer than
:data:`MAX_SCALAR_CHARS`, integers longer than :data:`MAX_INT_DIGITS` digits. No message formats an unbounded
value: reprs are cut to about 80 characters.

Layout (every section but ``name``, ``agents``, ``mission`` and ``trajectory`` optional)::

    name: paper_flight                       # str
    description: "..."                        # optional free text
    defaults:                                 # merged under every agent's own values
      gains: {kp: 5.5, kd: 5.2, n: 5.0, ko: 0.4, k_yaw: 1.0}
      vehicle: {mass: 0.410, thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}}
    agents:                                   # ids exactly 1..n, agent 1 the leader
      - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0}}
      - {id: 2, role: follower, neighbours: [1]}
      - {id: 3, role: follower, neighbours: [1, 2], yaw_deg: 0.0, vehicle: {mass: 0.42}, spawn: [0.5, 2.0]}
    collision: {r: 0.10, eps1: 0.5, eps2: 0.1, z_floor: 0.001}       # [m]
    limits: {max_accel: 19.62, max_tilt_deg: 45.0}                  # [m/s^2], [deg]
    rates: {control_hz: 33.0, mocap_hz: 100.0}
    safety: {staleness_s: 0.3, geofence_min: [x, y, z], geofence_max: [x, y, z], hold_before_land_s: 2.0,
             on_failure: dependents}                  # or all
    mission: {duration_s: 130.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0}
    sim: {dt: 0.01, initial_position_offset_m: 1.5, initial_velocity_offset_mps: 1.0, seed: 0,
          rate_tau: 0.0, thrust_tau: 0.0}
    trajectory: {scenario: paper_flight}      # or {agents: {1: <block>, ...}}, see control.trajectory

Thrust curves: ``{type: linear, hover_throttle: u}`` (hover thrust = mass g), ``{type: quadratic,
max_thrust_n: T}``, ``{type: arctan, a, b, c, d}`` (``T = a atan(b x + c) + d``, x in %; missing coefficients
take the paper's Kopis fit). An agent's ``vehicle.thrust_curve`` replaces the default one as a whole.

Spawn points: an agent's optional ``spawn: [x, y]`` [m, NED] is where its vehicle stands on the floor before the
flight (an arena start). The vehicle takes off vertically there to its start altitude ``-z_i*(0)``, holds, and flies
to its slot ``p_i*(t)`` under the formation law once the formation starts, so the initial convergence is flown (and
the collision term can act). Without ``spawn`` the vehicle starts under its slot, ``(x_i*(0), y_i*(0))``. Spawn
points must be finite, inside the geofence's x-y box, and every vehicle that has one at least
:data:`MIN_SPAWN_SEPARATION_M` (and more than ``collision.r``) from every other vehicle's start on the floor.
"""

from __future__ import annotations

import dataclasses
import difflib
import heapq
import math
import os
import re
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.thrust_curve import (
    ArctanThrustCurve,
    LinearThrustCurve,
    QuadraticThrustCurve,
    ThrustCurve,
)
from bpe_quadrotor_ros.control.trajectory import (
    SCENARIOS,
    FormationTrajectory,
    build_formation_trajectory,
    check_keys,
    spec_number,
    spec_str,
    spec_vector,
)
from bpe_quadrotor_ros.errors import ConfigError, InputError, TopologyError

__all__ = [
    "AgentConfig",
    "CollisionParams",
    "FormationConfig",
    "Gains",
    "Limits",
    "MissionConfig",
    "RatesConfig",
    "SafetyConfig",
    "SimConfig",
    "VehicleConfig",
    "config_dir",
    "gain_condition_warnings",
    "load_config",
    "parse_config",
    "resolve_config",
    "validate_gains",
]

PACKAGE = "bpe_quadrotor_ros"
ROLES = ("leader", "follower")
GEOFENCE_CHECK_DT_S = 0.05  # desired trajectories are sampled this finely to check they stay in the geofence
_GEOFENCE_CHUNK = 20_000  # samples per block of the geofence check (bounded memory for long missions)

# Bounds on a document, checked before any work that grows with it (an experiment file is a few kB).
MAX_FILE_BYTES = 256 * 1024  # [bytes] larger files are refused unread (libyaml parses this in ~0.3 s)
MAX_NODES = 100_000  # YAML nodes after alias expansion
MAX_EXPANDED_CHARS = 2_000_000  # scalar characters after alias expansion (bounds any repr of any value)
MAX_DEPTH = 64  # nesting of mappings and sequences
MAX_SCALAR_CHARS = 10_000  # one scalar (a description included)
MAX_INT_DIGITS = 30  # one integer literal (int() of thousands of digits is slow, then refused by Python)
MAX_AGENTS = 254  # MAVLink system ids 1..254

# Sane ranges of the numbers a loop, a buffer or a timer is sized from (each error gives the range).
MAX_RATE_HZ = 1000.0  # rates.control_hz, rates.mocap_hz in (0, 1000] Hz
MAX_DURATION_S = 86_400.0  # mission.duration_s in (0, one day]
MAX_WAIT_S = 3_600.0  # mission.rms_window_start_s, safety.hold_before_land_s in [0, 1 h]
ON_FAILURE_CHOICES = ("dependents", "all")  # safety.on_failure
MAX_STALENESS_S = 60.0  # safety.staleness_s in (0, 60] s
MAX_DISTANCE_M = 1_000.0  # start tolerance, initial offsets [m] (or [m/s])
# Closest two vehicles may stand on the floor before the flight [m]: a 3" quadrotor spans about 0.15 m, so 0.3 m
# leaves a vehicle's width between the propellers of two neighbours (a larger collision.r raises it).
MIN_SPAWN_SEPARATION_M = 0.3
MIN_DT_S, MAX_DT_S = 1e-5, 1.0  # sim.dt in [1e-5, 1] s
MAX_TAU_S = 10.0  # sim.rate_tau, sim.thrust_tau in [0, 10] s
MAX_SEED = 2**63 - 1
_MSG_CHARS = 80  # values quoted in messages are cut to this
MAX_MESSAGE_CHARS = 400  # a whole error message (the geofence one, the longest, is about 250)


# ----------------------------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle's physical parameters as the controller assumes them.

    Attributes:
        mass: mass [kg].
        thrust_curve: thrust [N] <-> normalised command map.
        thrust_curve_spec: the thrust curve as written in the YAML (the mock vehicle rebuilds it).
    """

    mass: float
    thrust_curve: ThrustCurve
    thrust_curve_spec: Mapping[str, Any]


@dataclass(frozen=True)
class AgentConfig:
    """One agent of the formation.

    Attributes:
        id: agent id, 1..n (1 is the leader).
        role: ``"leader"`` or ``"follower"``.
        neighbours: ids this agent senses bearings to (``N_i``, all lower than ``id``; empty for the leader).
        gains: the agent's gains (the leader's kp/kd are its PD gains).
        vehicle: the agent's vehicle.
        yaw_deg: desired yaw psi* [deg], NED (0 = north, positive towards east).
        spawn: (x, y) [m, NED] where the vehicle stands on the floor before the flight; None: under its slot
            at t = 0, ``(x_i*(0), y_i*(0))`` (see :meth:`FormationConfig.start_xy`).
    """

    id: int
    role: str
    neighbours: tuple[int, ...]
    gains: Gains
    vehicle: VehicleConfig
    yaw_deg: float = 0.0
    spawn: tuple[float, float] | None = None


@dataclass(frozen=True)
class RatesConfig:
    """Loop rates.

    Attributes:
        control_hz: control loop rate [Hz] (the paper's flight: 33 Hz).
        mocap_hz: motion-capture publishing rate [Hz].
    """

    control_hz: float = 33.0
    mocap_hz: float = 100.0


@dataclass(frozen=True)
class SafetyConfig:
    """Safety limits of a flight.

    Attributes:
        staleness_s: a neighbour or own measurement older than this [s] is stale.
        geofence_min: NED lower corner [m] of the allowed box.
        geofence_max: NED upper corner [m] of the allowed box.
        hold_before_land_s: time [s] in HOLD before LAND after a fault.
        on_failure: how the formation answers a failed vehicle (docs/safety.md, failure propagation):
            "dependents" (default): every vehicle that senses it, directly or through a chain, leaves the
            formation; a failed leader lands everyone. "all": any failed vehicle lands everyone.
    """

    staleness_s: float = 0.3
    geofence_min: tuple[float, float, float] = (-50.0, -50.0, -30.0)
    geofence_max: tuple[float, float, float] = (50.0, 50.0, 1.0)
    hold_before_land_s: float = 2.0
    on_failure: str = "dependents"


@dataclass(frozen=True)
class MissionConfig:
    """Mission timing.

    Attributes:
        duration_s: length [s] of the formation phase (trajectory time 0..duration_s).
        start_tolerance_m: largest altitude error |z - z*(0)| [m] at which the take-off counts as done (the
            horizontal start is the spawn point or the slot: the formation's initial convergence closes that gap).
        rms_window_start_s: the flight report's RMS position error window starts this long [s] after t0.
    """

    duration_s: float
    start_tolerance_m: float = 0.3
    rms_window_start_s: float = 10.0


@dataclass(frozen=True)
class SimConfig:
    """Offline-simulator options.

    Attributes:
        dt: integration step [s].
        initial_position_offset_m: size [m] of the random initial position error of the followers.
        initial_velocity_offset_mps: size [m/s] of the random initial velocity error of the followers.
        seed: seed of the initial-error generator.
        rate_tau: body-rate response time constant [s] (0 = ideal).
        thrust_tau: thrust response time constant [s] (0 = ideal).
    """

    dt: float = 0.01
    initial_position_offset_m: float = 1.5
    initial_velocity_offset_mps: float = 1.0
    seed: int = 0
    rate_tau: float = 0.0
    thrust_tau: float = 0.0


@dataclass(frozen=True)
class FormationConfig:
    """A whole experiment: agents, graph, gains, trajectories, limits, rates, safety, mission, simulator.

    Attributes:
        name: experiment name.
        source: file the config came from (or the ``source`` passed to :func:`parse_config`).
        agents: agents sorted by id, ids exactly 1..n.
        trajectory: desired trajectories of all agents.
        collision, limits, rates, safety, mission, sim: the sections of the same names.
        raw: the parsed YAML.
    """

    name: str
    source: str
    agents: tuple[AgentConfig, ...]
    trajectory: FormationTrajectory
    collision: CollisionParams
    limits: Limits
    rates: RatesConfig
    safety: SafetyConfig
    mission: MissionConfig
    sim: SimConfig
    raw: Mapping[str, Any]

    def start_xy(self, agent_id: int) -> tuple[float, float]:
        """Where vehicle ``agent_id`` stands before the flight, (x, y) [m, NED]: its spawn point, else its slot
        at t = 0 (the desired position's x, y)."""
        agent = self.agent(agent_id)
        if agent.spawn is not None:
            return agent.spawn
        row = [a.id for a in self.agents].index(agent.id)
        p0 = self.trajectory.sample(0.0)[0]
        return (float(p0[row][0]), float(p0[row][1]))

    def agent(self, agent_id: int) -> AgentConfig:
        """The agent with id ``agent_id``; ConfigError naming the known ids and the file if there is none."""
        for a in self.agents:
            if a.id == agent_id and not isinstance(agent_id, bool):
                return a
        raise ConfigError(f"{self.source}: no agent with id {short(agent_id)}; known ids {[a.id for a in self.agents]}")

    @property
    def leader(self) -> AgentConfig:
        """The leader (agent 1)."""
        return self.agents[0]

    @property
    def followers(self) -> tuple[AgentConfig, ...]:
        """The followers, sorted by id."""
        return self.agents[1:]

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.agents)


# ----------------------------------------------------------------------------------------------------------------
# Field helpers
# ----------------------------------------------------------------------------------------------------------------
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxdict, _REPR.maxlist, _REPR.maxtuple, _REPR.maxset = 2, 4, 4, 4, 4
_REPR.maxstring, _REPR.maxlong, _REPR.maxother = _MSG_CHARS, 40, _MSG_CHARS


def short(value: Any) -> str:
    """A repr of ``value`` for an error message: at most ~80 characters, and cheap however large the value."""
    text = _REPR.repr(value)
    return text if len(text) <= _MSG_CHARS else text[: _MSG_CHARS - 3] + "..."


def _interval(lo: float | None, lo_strict: bool, hi: float | None) -> str:
    left = "(-inf" if lo is None else f"{'(' if lo_strict else '['}{lo:g}"
    right = "inf)" if hi is None else f"{hi:g}]"
    return f"{left}, {right}"


def _section(
    data: Mapping[str, Any], key: str, where: str, required: Sequence[str], optional: Sequence[str]
) -> Mapping[str, Any]:
    spec = data.get(key, {})
    if spec is None:
        spec = {}
    return check_keys(spec, f"{where}{key}", required, optional)


def _num(
    spec: Mapping[str, Any],
    key: str,
    where: str,
    default: float | None = None,
    *,
    lo: float | None = None,
    lo_strict: bool = True,
    hi: float | None = None,
    unit: str = "",
) -> float:
    if key not in spec:
        if default is None:
            raise ConfigError(f"{where}.{key}: required key is missing")
        return default
    v = spec_number(spec[key], f"{where}.{key}")
    unit_range = f" (range {_interval(lo, lo_strict, hi)}{' ' + unit if unit else ''})" if hi is not None else ""
    if lo is not None and (v <= lo if lo_strict else v < lo):
        raise ConfigError(f"{where}.{key}: must be {'>' if lo_strict else '>='} {lo:g}{unit_range}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"{where}.{key}: must be <= {hi:g}{unit_range}, got {v:g}")
    return v


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: expected an integer, got {type(value).__name__} ({short(value)})")
    return value


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {type(value).__name__} ({short(value)})")
    return value


def _choice(section: Mapping[str, Any], key: str, where: str, default: str, choices: tuple[str, ...]) -> str:
    if key not in section:
        return default
    value = _str(section[key], f"{where}.{key}")
    if value not in choices:
        raise ConfigError(f"{where}.{key}: must be one of {', '.join(choices)}, got {short(value)}")
    return value


def _params(cls: Any, where: str, **kwargs: Any) -> Any:
    """Build a control.params record, wrapping its InputError into a ConfigError naming the key path."""
    try:
        return cls(**kwargs)
    except InputError as exc:
        raise ConfigError(f"{where}.{exc}") from None


# ----------------------------------------------------------------------------------------------------------------
# Gains
# ----------------------------------------------------------------------------------------------------------------
_GAIN_KEYS = ("kp", "kd", "n", "ko", "k_yaw")


def validate_gains(gains: Gains | Mapping[str, Any], where: str) -> Gains:
    """Check a gain set (e.g. after a ROS parameter change in flight) and return it as :class:`Gains`.

    Args:
        gains: a :class:`Gains`, or a mapping with keys kp, kd, n (required), ko, k_yaw.
        where: prefix of the error message (file and key, or node and parameter).

    Raises:
        ConfigError: ``"<where>.<gain>: <reason>"`` (kp, kd, n > 0; ko, k_yaw >= 0; finite numbers).
    """
    if isinstance(gains, Gains):
        values: dict[str, Any] = dataclasses.asdict(gains)
    else:
        check_keys(gains, where, ("kp", "kd", "n"), ("ko", "k_yaw"))
        values = dict(gains)
    for key, value in values.items():
        spec_number(value, f"{where}.{key}")
    return _params(Gains, where, **{k: float(v) for k, v in values.items()})


def _gain_bound(kd: float, n_i: int) -> float:
    """Upper bound on k_p of the paper's gain condition: ``4/N_i - 4/(k_d^2 N_i^3)``."""
    return 4.0 / n_i - 4.0 / (kd**2 * n_i**3)


def gain_condition_warnings(cfg: FormationConfig) -> list[str]:
    """One warning per follower that violates the paper's gain condition ``k_d > 1``,
    ``0 < k_p < 4/N_i - 4/(k_d^2 N_i^3)`` (docs/control.md: sufficient, not necessary; never a refusal)."""
    out: list[str] = []
    for a in cfg.followers:
        n_i = len(a.neighbours)
        kp, kd = a.gains.kp, a.gains.kd
        bound = _gain_bound(kd, n_i)
        problems = []
        if not kd > 1.0:
            problems.append(f"k_d = {kd:g} is not > 1")
        if not 0.0 < kp < bound:
            problems.append(f"k_p = {kp:g} is not in (0, {bound:.4g})")
        if problems:
            out.append(
                f"{cfg.source}: agent {a.id} (N_i = {n_i}): gain condition k_d > 1 and 0 < k_p < 4/N_i - "
                f"4/(k_d^2 N_i^3) does not hold: {'; '.join(problems)}. It is sufficient, not necessary "
                "(the paper's own flight gains violate it): check convergence in simulation."
            )
    return out


# ----------------------------------------------------------------------------------------------------------------
# Vehicle
# ----------------------------------------------------------------------------------------------------------------
_THRUST_TYPES = ("linear", "quadratic", "arctan")


def _thrust_curve(spec: Any, mass: float, where: str) -> ThrustCurve:
    if not isinstance(spec, Mapping) or "type" not in spec:
        raise ConfigError(
            f"{where}: expected a mapping with 'type' (one of {', '.join(_THRUST_TYPES)}), got {short(spec)}"
        )
    kind = spec_str(spec["type"], f"{where}.type", _THRUST_TYPES)
    curve: ThrustCurve
    if kind == "linear":
        check_keys(spec, where, ("type", "hover_throttle"))
        curve = _params(LinearThrustCurve, where, hover_throttle=_num(spec, "hover_throttle", where), mass=mass)
    elif kind == "quadratic":
        check_keys(spec, where, ("type", "max_thrust_n"))
        curve = _params(QuadraticThrustCurve, where, max_thrust_n=_num(spec, "max_thrust_n", where))
    else:
        check_keys(spec, where, ("type",), ("a", "b", "c", "d"))
        dflt = ArctanThrustCurve()
        curve = _params(
            ArctanThrustCurve, where, **{k: _num(spec, k, where, getattr(dflt, k)) for k in ("a", "b", "c", "d")}
        )
    hover = mass * GRAVITY
    if not curve.thrust(1.0) > hover:
        raise ConfigError(
            f"{where}: full thrust {curve.thrust(1.0):.3f} N does not exceed the hover thrust {hover:.3f} N "
            f"of a {mass:g} kg vehicle"
        )
    return curve


def _vehicle(defaults: Mapping[str, Any], own: Any, where: str, prefix: str) -> VehicleConfig:
    keys = ("mass", "thrust_curve")
    check_keys(own, where, (), keys)
    merged = {**defaults, **own}
    if "mass" not in merged:
        raise ConfigError(f"{where}.mass: required key is missing (here or in defaults.vehicle)")
    if "thrust_curve" not in merged:
        raise ConfigError(f"{where}.thrust_curve: required key is missing (here or in defaults.vehicle)")
    mass = _num(merged, "mass", where, lo=0.0)
    tc_where = f"{where}.thrust_curve" if "thrust_curve" in own else f"{prefix}defaults.vehicle.thrust_curve"
    curve = _thrust_curve(merged["thrust_curve"], mass, tc_where)
    return VehicleConfig(mass=mass, thrust_curve=curve, thrust_curve_spec=dict(merged["thrust_curve"]))


# ----------------------------------------------------------------------------------------------------------------
# Topology
# ----------------------------------------------------------------------------------------------------------------
def _find_cycle(graph: Mapping[int, Sequence[int]]) -> list[int] | None:
    """A cycle ``[a, b, ..., a]`` of ``i -> j`` edges (i senses j), or None if the graph is acyclic."""
    state: dict[int, int] = {}  # 1 = on the current path, 2 = finished
    path: list[int] = []

    def visit(node: int) -> list[int] | None:
        state[node] = 1
        path.append(node)
        for nxt in graph.get(node, ()):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def _renumbering(graph: Mapping[int, Sequence[int]], leader: int) -> dict[int, int]:
    """old id -> new id such that the leader is 1 and every agent's neighbours have lower ids.

    A topological order of the (acyclic) sensing graph, leader first, ties broken by the old id so that the
    mapping changes as little as possible.
    """
    remaining = {i: set(graph[i]) for i in graph}
    sensed_by: dict[int, list[int]] = {i: [] for i in graph}
    for i, nbrs in graph.items():
        for j in nbrs:
            sensed_by[j].append(i)
    ready = [i for i, s in remaining.items() if not s and i != leader]
    heapq.heapify(ready)
    order: list[int] = []
    nxt: int | None = leader
    while nxt is not None or ready:
        node = nxt if nxt is not None else heapq.heappop(ready)
        nxt = None
        order.append(node)
        for i in sensed_by[node]:
            remaining[i].discard(node)
            if not remaining[i]:
                heapq.heappush(ready, i)
    return {old: new for new, old in enumerate(order, start=1)}


def _mapping_text(mapping: Mapping[int, int]) -> str:
    return ", ".join(f"{o}->{n}" for o, n in sorted(mapping.items()))


def _check_topology(agents: Sequence[AgentConfig], index: Mapping[int, int], where: str) -> None:
    """docs/control.md conventions: agent 1 the leader, N_i a non-empty subset of {1..i-1}, acyclic."""
    ids = {a.id for a in agents}
    leaders = [a for a in agents if a.role == "leader"]
    if not leaders:
        raise TopologyError(f"{where}agents: no agent has role 'leader' (exactly one must)")
    if len(leaders) > 1:
        raise TopologyError(
            f"{where}agents[{index[leaders[1].id]}].role: a second leader (ids {[a.id for a in leaders]}); "
            "exactly one agent may be the leader"
        )
    leader = leaders[0]
    if leader.neighbours:
        raise TopologyError(
            f"{where}agents[{index[leader.id]}].neighbours: the leader (id {leader.id}) senses nobody "
            f"(it knows its own position), got {list(leader.neighbours)}"
        )
    for a in agents:
        key = f"{where}agents[{index[a.id]}].neighbours"
        if a.role != "follower":
            continue
        if not a.neighbours:
            raise TopologyError(f"{key}: follower {a.id} has no neighbour; it needs at least one bearing")
        if len(set(a.neighbours)) != len(a.neighbours):
            raise TopologyError(f"{key}: duplicate neighbour in {list(a.neighbours)}")
        for j in a.neighbours:
            if j == a.id:
                raise TopologyError(f"{key}: follower {a.id} lists itself (self-loop)")
            if j not in ids:
                raise TopologyError(f"{key}: neighbour {j} of agent {a.id} does not exist; ids are {sorted(ids)}")
    graph = {a.id: list(a.neighbours) for a in agents}
    cycle = _find_cycle(graph)
    if cycle is not None:
        raise TopologyError(
            f"{where}agents: the sensing graph has a cycle {' -> '.join(map(str, cycle))} (i -> j: i senses j); "
            "it must be a leader-follower tree, so no renumbering can fix it"
        )
    if leader.id != 1:
        mapping = _renumbering(graph, leader.id)
        raise TopologyError(
            f"{where}agents[{index[leader.id]}]: the leader must be agent 1 (docs/control.md conventions), "
            f"it is agent {leader.id}; renumber old->new: {_mapping_text(mapping)} "
            "(and rename the neighbours and trajectory keys accordingly)"
        )
    for a in agents:
        higher = [j for j in a.neighbours if j > a.id]
        if higher:
            mapping = _renumbering(graph, leader.id)
            raise TopologyError(
                f"{where}agents[{index[a.id]}].neighbours: agent {a.id} senses {higher}, a higher number "
                f"(docs/control.md: N_i must be a subset of 1..i-1); renumber old->new: {_mapping_text(mapping)} "
                "(and rename the neighbours and trajectory keys accordingly)"
            )


# ----------------------------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------------------------
_TOP_REQUIRED = ("name", "agents", "mission", "trajectory")
_TOP_OPTIONAL = ("description", "defaults", "collision", "limits", "rates", "safety", "sim")
_AGENT_KEYS = ("id", "role", "neighbours", "gains", "vehicle", "yaw_deg", "spawn")


def _agents(data: Mapping[str, Any], where: str) -> tuple[tuple[AgentConfig, ...], dict[int, int]]:
    defaults = _section(data, "defaults", where, (), ("gains", "vehicle"))
    dgains = defaults.get("gains") or {}
    check_keys(dgains, f"{where}defaults.gains", (), _GAIN_KEYS)
    dvehicle = defaults.get("vehicle") or {}
    check_keys(dvehicle, f"{where}defaults.vehicle", (), ("mass", "thrust_curve"))

    raw_agents = data["agents"]
    if not isinstance(raw_agents, list) or not raw_agents:
        raise ConfigError(f"{where}agents: expected a non-empty list of agents, got {short(raw_agents)}")
    if len(raw_agents) > MAX_AGENTS:
        raise ConfigError(f"{where}agents: at most {MAX_AGENTS} agents (MAVLink system ids), got {len(raw_agents)}")
    agents: list[AgentConfig] = []
    index: dict[int, int] = {}
    for k, spec in enumerate(raw_agents):
        w = f"{where}agents[{k}]"
        check_keys(spec, w, ("id", "role"), _AGENT_KEYS[2:])
        agent_id = _int(spec["id"], f"{w}.id")
        if agent_id in index:
            raise ConfigError(f"{w}.id: duplicate id {agent_id} (also agents[{index[agent_id]}])")
        index[agent_id] = k
        role = spec_str(spec["role"], f"{w}.role", ROLES)
        nbrs_raw = spec.get("neighbours", [])
        if nbrs_raw is None:
            nbrs_raw = []
        if not isinstance(nbrs_raw, list):
            raise ConfigError(f"{w}.neighbours: expected a list of agent ids, got {short(nbrs_raw)}")
        nbrs = tuple(_int(j, f"{w}.neighbours[{m}]") for m, j in enumerate(nbrs_raw))
        own_gains = spec.get("gains") or {}
        check_keys(own_gains, f"{w}.gains", (), _GAIN_KEYS)
        merged = {**dgains, **own_gains}
        for g in ("kp", "kd", "n"):
            if g not in merged:
                raise ConfigError(f"{w}.gains.{g}: required key is missing (here or in defaults.gains)")
        gains = validate_gains(merged, f"{w}.gains")
        vehicle = _vehicle(dvehicle, spec.get("vehicle") or {}, f"{w}.vehicle", where)
        yaw = _num(spec, "yaw_deg", w, 0.0)
        spawn = None
        if "spawn" in spec:
            xy = spec_vector(spec["spawn"], f"{w}.spawn", 2)  # finite numbers, [x, y]
            spawn = (float(xy[0]), float(xy[1]))
        agents.append(AgentConfig(id=agent_id, role=role, neighbours=nbrs, gains=gains, vehicle=vehicle, yaw_deg=yaw,
                                  spawn=spawn))
    ids = sorted(index)
    if ids != list(range(1, len(ids) + 1)):
        raise ConfigError(f"{where}agents: ids must be exactly 1..{len(ids)}, got {ids}")
    agents.sort(key=lambda a: a.id)
    _check_topology(agents, index, where)
    return tuple(agents), index


def _vec3(
    spec: Mapping[str, Any], key: str, where: str, default: tuple[float, float, float]
) -> tuple[float, float, float]:
    if key not in spec:
        return default
    v = spec_vector(spec[key], f"{where}.{key}", 3)
    return (float(v[0]), float(v[1]), float(v[2]))


def _check_spawns(agents: Sequence[AgentConfig], index: Mapping[int, int], traj: FormationTrajectory,
                  safety: SafetyConfig, collision: CollisionParams, where: str) -> None:
    """Spawn points inside the geofence's x-y box, and no vehicle with one too close to another's floor start.

    Pairs of two vehicles without a spawn point are not checked: they start under their slots (a stacked formation
    may put two slots above one another).
    """
    p0 = traj.sample(0.0)[0]
    start = {a.id: a.spawn if a.spawn is not None else (float(p0[r][0]), float(p0[r][1]))
             for r, a in enumerate(agents)}
    for a in agents:
        if a.spawn is None:
            continue
        for axis, v, lo, hi in zip("xy", a.spawn, safety.geofence_min, safety.geofence_max, strict=False):
            if not lo <= v <= hi:
                raise ConfigError(
                    f"{where}agents[{index[a.id]}].spawn: {axis} = {v:g} m is outside the geofence "
                    f"({axis} in [{lo:g}, {hi:g}] m, safety.geofence_min/max)"
                )
    need = max(MIN_SPAWN_SEPARATION_M, collision.r)
    for m, a in enumerate(agents):
        for b in agents[m + 1:]:
            if a.spawn is None and b.spawn is None:
                continue
            d = math.dist(start[a.id], start[b.id])
            if d < need or d <= collision.r:
                first, other = (a, b) if a.spawn is not None else (b, a)
                what = "its spawn" if other.spawn is not None else "its slot at t = 0 (no spawn)"
                raise ConfigError(
                    f"{where}agents[{index[first.id]}].spawn: {list(first.spawn or ())} is {d:.3f} m from agent "
                    f"{other.id} ({what} {list(start[other.id])}); vehicles must stand at least {need:g} m apart"
                )


def _check_geofence(traj: FormationTrajectory, safety: SafetyConfig, duration_s: float, where: str) -> None:
    """The desired trajectories over [0, duration] must stay inside the geofence (else the mission would abort)."""
    k = max(2, math.ceil(duration_s / GEOFENCE_CHECK_DT_S) + 1)
    t_all = np.linspace(0.0, duration_s, k)
    lo, hi = np.array(safety.geofence_min), np.array(safety.geofence_max)
    p_min, p_max = np.full(3, np.inf), np.full(3, -np.inf)
    first: tuple[float, int, list[float]] | None = None
    for start in range(0, k, _GEOFENCE_CHUNK):  # blocks: memory stays bounded on a day-long mission
        t = t_all[start : start + _GEOFENCE_CHUNK]
        p = traj.sample_many(t)[0]  # (k, n, 3)
        p_min, p_max = np.minimum(p_min, p.min(axis=(0, 1))), np.maximum(p_max, p.max(axis=(0, 1)))
        outside = np.any((p < lo) | (p > hi), axis=2)  # (k, n)
        if first is None and np.any(outside):
            ti, ai = np.argwhere(outside)[0]
            first = (float(t[ti]), int(ai), np.round(p[ti, ai], 3).tolist())
    if first is not None:
        t_out, ai, p_out = first
        raise ConfigError(
            f"{where}safety: the desired trajectory of agent {traj.ids[ai]} leaves the geofence "
            f"{list(safety.geofence_min)}..{list(safety.geofence_max)} at t = {t_out:.2f} s "
            f"(p* = {p_out} m NED); desired extent over the mission: "
            f"min {np.round(p_min, 3).tolist()}, max {np.round(p_max, 3).tolist()}"
        )


def parse_config(data: Mapping[str, Any], source: str) -> FormationConfig:
    """Validate an already-parsed experiment mapping.

    Args:
        data: the YAML document as a mapping.
        source: file name (or any label) used as the prefix of every error message.

    Raises:
        ConfigError: ``"<source>: <key path>: <reason>"`` on one line of at most :data:`MAX_MESSAGE_CHARS`
            characters; TopologyError for graph problems.
    """
    try:
        return _parse_config(data, source)
    except ConfigError as exc:
        # A backstop for helpers that quote a whole value (control.trajectory's): the file, key and reason come
        # first, so cutting the tail keeps them. The value itself is bounded by the loader's expansion limits.
        msg = " ".join(str(exc).split())
        if len(msg) <= MAX_MESSAGE_CHARS:
            raise
        raise type(exc)(msg[: MAX_MESSAGE_CHARS - 5] + " ...)") from None


def _parse_config(data: Mapping[str, Any], source: str) -> FormationConfig:
    where = f"{source}: "
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the document must be a mapping, got {type(data).__name__}")
    # Top-level keys without the "<key path>." prefix of check_keys, which would read "<source>: .key".
    for key in data:
        if not isinstance(key, str) or key not in _TOP_REQUIRED + _TOP_OPTIONAL:
            known = list(_TOP_REQUIRED + _TOP_OPTIONAL)
            label = (
                (key if len(key) <= _MSG_CHARS else key[:_MSG_CHARS] + "...") if isinstance(key, str) else short(key)
            )
            close = difflib.get_close_matches(label, known, n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}{label}: unknown key{hint}; known keys: {', '.join(known)}")
    for key in _TOP_REQUIRED:
        if key not in data:
            raise ConfigError(f"{where}{key}: required key is missing")
    name = _str(data["name"], f"{where}name")
    if "description" in data:
        _str(data["description"], f"{where}description")

    agents, agent_index = _agents(data, where)

    c = _section(data, "collision", where, (), ("r", "eps1", "eps2", "z_floor"))
    cw = f"{where}collision"
    dc = CollisionParams()
    collision = _params(
        CollisionParams,
        cw,
        r=_num(c, "r", cw, dc.r),
        eps1=_num(c, "eps1", cw, dc.eps1),
        eps2=_num(c, "eps2", cw, dc.eps2),
        z_floor=_num(c, "z_floor", cw, dc.z_floor),
    )

    lm = _section(data, "limits", where, (), ("max_accel", "max_tilt_deg"))
    lw = f"{where}limits"
    dl = Limits()
    limits = _params(
        Limits,
        lw,
        max_accel=_num(lm, "max_accel", lw, dl.max_accel),
        max_tilt_deg=_num(lm, "max_tilt_deg", lw, dl.max_tilt_deg),
    )

    r = _section(data, "rates", where, (), ("control_hz", "mocap_hz"))
    rw = f"{where}rates"
    rates = RatesConfig(
        control_hz=_num(r, "control_hz", rw, RatesConfig.control_hz, lo=0.0, hi=MAX_RATE_HZ, unit="Hz"),
        mocap_hz=_num(r, "mocap_hz", rw, RatesConfig.mocap_hz, lo=0.0, hi=MAX_RATE_HZ, unit="Hz"),
    )

    s = _section(data, "safety", where, (),
                 ("staleness_s", "geofence_min", "geofence_max", "hold_before_land_s", "on_failure"))
    sw = f"{where}safety"
    ds = SafetyConfig()
    safety = SafetyConfig(
        staleness_s=_num(s, "staleness_s", sw, ds.staleness_s, lo=0.0, hi=MAX_STALENESS_S, unit="s"),
        geofence_min=_vec3(s, "geofence_min", sw, ds.geofence_min),
        geofence_max=_vec3(s, "geofence_max", sw, ds.geofence_max),
        hold_before_land_s=_num(
            s, "hold_before_land_s", sw, ds.hold_before_land_s, lo=0.0, lo_strict=False, hi=MAX_WAIT_S, unit="s"
        ),
        on_failure=_choice(s, "on_failure", sw, ds.on_failure, ON_FAILURE_CHOICES),
    )
    for axis, lo, hi in zip("xyz", safety.geofence_min, safety.geofence_max, strict=False):
        if not lo < hi:
            raise ConfigError(f"{sw}.geofence_min: {axis} = {lo:g} must be below geofence_max {axis} = {hi:g}")

    m = _section(data, "mission", where, ("duration_s",), ("start_tolerance_m", "rms_window_start_s"))
    mw = f"{where}mission"
    mission = MissionConfig(
        duration_s=_num(m, "duration_s", mw, lo=0.0, hi=MAX_DURATION_S, unit="s"),
        start_tolerance_m=_num(
            m, "start_tolerance_m", mw, MissionConfig.start_tolerance_m, lo=0.0, hi=MAX_DISTANCE_M, unit="m"
        ),
        rms_window_start_s=_num(
            m, "rms_window_start_s", mw, MissionConfig.rms_window_start_s, lo=0.0, lo_strict=False, hi=MAX_WAIT_S,
            unit="s",
        ),
    )

    sm = _section(
        data,
        "sim",
        where,
        (),
        ("dt", "initial_position_offset_m", "initial_velocity_offset_mps", "seed", "rate_tau", "thrust_tau"),
    )
    smw = f"{where}sim"
    sim = SimConfig(
        dt=_num(sm, "dt", smw, SimConfig.dt, lo=0.0, hi=MAX_DT_S, unit="s"),
        initial_position_offset_m=_num(
            sm,
            "initial_position_offset_m",
            smw,
            SimConfig.initial_position_offset_m,
            lo=0.0,
            lo_strict=False,
            hi=MAX_DISTANCE_M,
        ),
        initial_velocity_offset_mps=_num(
            sm,
            "initial_velocity_offset_mps",
            smw,
            SimConfig.initial_velocity_offset_mps,
            lo=0.0,
            lo_strict=False,
            hi=MAX_DISTANCE_M,
        ),
        seed=_int(sm.get("seed", SimConfig.seed), f"{smw}.seed"),
        rate_tau=_num(sm, "rate_tau", smw, SimConfig.rate_tau, lo=0.0, lo_strict=False, hi=MAX_TAU_S, unit="s"),
        thrust_tau=_num(sm, "thrust_tau", smw, SimConfig.thrust_tau, lo=0.0, lo_strict=False, hi=MAX_TAU_S, unit="s"),
    )
    if sim.dt < MIN_DT_S:
        raise ConfigError(f"{smw}.dt: must be >= {MIN_DT_S:g} (range [{MIN_DT_S:g}, {MAX_DT_S:g}] s), got {sim.dt:g}")
    if not 0 <= sim.seed <= MAX_SEED:
        raise ConfigError(f"{smw}.seed: must be >= 0 and <= 2**63 - 1 (range [0, {MAX_SEED}]), got {sim.seed}")

    tw = f"{where}trajectory"
    trajectory = build_formation_trajectory(data["trajectory"], tw)
    want = tuple(a.id for a in agents)
    if trajectory.ids != want:
        what = f"scenario {short(data['trajectory'].get('scenario'))}" if "scenario" in data["trajectory"] else "agents"
        raise ConfigError(
            f"{tw}: {what} defines agents {list(trajectory.ids)} but the formation has agents {list(want)}"
        )
    _check_geofence(trajectory, safety, mission.duration_s, where)
    _check_spawns(agents, agent_index, trajectory, safety, collision, where)

    return FormationConfig(
        name=name,
        source=source,
        agents=agents,
        trajectory=trajectory,
        collision=collision,
        limits=limits,
        rates=rates,
        safety=safety,
        mission=mission,
        sim=sim,
        raw=data,
    )


# ----------------------------------------------------------------------------------------------------------------
# Reading: a bounded YAML loader
# ----------------------------------------------------------------------------------------------------------------
_BaseLoader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present: a 1 MB file in ~0.1 s
_INT_TAG = "tag:yaml.org,2002:int"
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Loader(_BaseLoader):
    """SafeLoader that refuses duplicate keys (the second one silently replaced the first) and reads ``1e7`` and
    ``1.0e7`` as floats (YAML 1.2; YAML 1.1 wants ``1.0e+7`` and made them strings: "expected a number, got str")."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        # A backstop of _check_tree's (tag, text) comparison: keys written differently but equal (1 and 0x1).
        counts: dict[Any, list[int]] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue
            try:
                counts.setdefault(self.construct_object(key_node, deep=deep), []).append(key_node.start_mark.line)
            except TypeError:
                continue
        for key, lines in counts.items():
            if len(lines) > 1:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"duplicate key {short(key)} (line {lines[1] + 1}, first at line {lines[0] + 1})",
                    node.start_mark,
                )
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _check_tree(root: yaml.Node, source: str) -> None:
    """Refuse a composed document that is too big once its aliases are expanded, too deep, recursive, has an
    over-long scalar or integer, or a duplicate key; O(distinct nodes), so a billion-laughs bomb fails fast."""
    size: dict[int, tuple[int, int]] = {}  # id(node) -> (nodes, scalar chars) after expansion
    on_path: set[int] = set()

    def where(path: list[str]) -> str:
        return ".".join(path) if path else "(document)"

    def too_big(path: list[str]) -> ConfigError:
        return ConfigError(
            f"{source}: {where(path)}: the document is too large once its aliases are expanded (more than "
            f"{MAX_NODES} nodes or {MAX_EXPANDED_CHARS} characters); refused"
        )

    def walk(node: yaml.Node, path: list[str], depth: int) -> tuple[int, int]:
        nid = id(node)
        if nid in size:
            return size[nid]
        if nid in on_path:
            raise ConfigError(f"{source}: {where(path)}: recursive alias (a value contains itself)")
        if depth > MAX_DEPTH:
            raise ConfigError(f"{source}: {where(path)}: nested deeper than {MAX_DEPTH} levels")
        line = node.start_mark.line + 1
        if isinstance(node, yaml.ScalarNode):
            n_chars = len(node.value)
            if n_chars > MAX_SCALAR_CHARS:
                raise ConfigError(
                    f"{source}: {where(path)}: value at line {line} is {n_chars} characters long "
                    f"(at most {MAX_SCALAR_CHARS})"
                )
            if node.tag == _INT_TAG and n_chars > MAX_INT_DIGITS:
                raise ConfigError(
                    f"{source}: {where(path)}: integer at line {line} has {n_chars} digits (at most {MAX_INT_DIGITS})"
                )
            size[nid] = (1, n_chars + 1)
            return size[nid]
        on_path.add(nid)
        nodes, chars = 1, 0
        if isinstance(node, yaml.SequenceNode):
            children = [(item, f"[{k}]") for k, item in enumerate(node.value)]
        else:
            children = []
            first_line: dict[tuple[str, str], str] = {}
            for key_node, value_node in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != _MERGE_TAG:
                    k = (key_node.tag, key_node.value)
                    mark = key_node.start_mark
                    at = f"line {mark.line + 1}, column {mark.column + 1}"
                    if k in first_line:
                        name = key_node.value[:_MSG_CHARS]
                        raise ConfigError(
                            f"{source}: {where(path + [name])}: duplicate key at {at} (first at {first_line[k]}); "
                            "the second would silently replace the first"
                        )
                    first_line[k] = at
                label = key_node.value[:_MSG_CHARS] if isinstance(key_node, yaml.ScalarNode) else "<key>"
                children.append((key_node, label))
                children.append((value_node, label))
        for child, label in children:
            if label.startswith("[") and path:
                child_path = path[:-1] + [path[-1] + label]
            else:
                child_path = path + [label]
            c_nodes, c_chars = walk(child, child_path, depth + 1)
            nodes, chars = nodes + c_nodes, chars + c_chars
            if nodes > MAX_NODES or chars > MAX_EXPANDED_CHARS:
                raise too_big(path)
        on_path.discard(nid)
        size[nid] = (nodes, chars)
        return size[nid]

    walk(root, [], 0)


def _read_yaml(text: str, source: str) -> Any:
    """Parse one YAML document under the bounds above; ConfigError on anything wrong with it."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_tree(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = " ".join((getattr(exc, "problem", None) or str(exc)).split())  # one line
        raise ConfigError(f"{source}: malformed YAML: {at}{problem[:200]}") from None
    except ConfigError:
        raise
    except (ValueError, OverflowError) as exc:  # a constructor's int()/datetime() on a bad scalar
        raise ConfigError(f"{source}: malformed YAML: bad value ({' '.join(str(exc)[:200].split())})") from None
    except RecursionError:
        raise ConfigError(f"{source}: malformed YAML: nested too deeply") from None
    finally:
        loader.dispose()


def load_config(path: str | os.PathLike[str]) -> FormationConfig:
    """Read and validate an experiment YAML.

    Args:
        path: the file (a shipped name such as ``"paper_flight"`` goes through :func:`resolve_config` first).

    Raises:
        ConfigError: ``"<file>: <key path>: <reason>"`` (unreadable, too large or not UTF-8 file, malformed YAML
            with its line, duplicate keys, an alias bomb, ...).
    """
    p = Path(path)
    source = str(p)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)  # never more: a huge file is refused unread
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the file ({exc.strerror or exc})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(f"{source}: the file is larger than {MAX_FILE_BYTES} bytes; not an experiment config")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{source}: not a UTF-8 text file (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    data = _read_yaml(text, source)
    if data is None:
        raise ConfigError(f"{source}: the file is empty")
    return parse_config(data, source)


def config_dir() -> Path:
    """The shipped ``config/`` folder.

    The ``config/`` beside the imported package when running from a source checkout (so the files match the code
    in use), else the installed ``share/bpe_quadrotor_ros/config`` (found through ament_index_python).
    """
    source = Path(__file__).resolve().parent.parent / "config"
    if source.is_dir() and (source.parent / "package.xml").is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory  # lazy: optional outside ROS

        share = Path(get_package_share_directory(PACKAGE)) / "config"
    except Exception:  # noqa: BLE001 - not installed, no AMENT_PREFIX_PATH, or no ament_index_python at all
        return source
    return share if share.is_dir() else source


def resolve_config(name_or_path: str) -> Path:
    """``"paper_flight"`` or ``"paper_flight.yaml"`` -> the shipped file; anything else is a path.

    Raises:
        ConfigError: neither a shipped config nor an existing file (listing the shipped configs).
    """
    if os.sep not in name_or_path and "/" not in name_or_path:
        stem = name_or_path.removesuffix(".yaml")
        shipped = config_dir() / f"{stem}.yaml"
        if stem and shipped.is_file():
            return shipped
    p = Path(name_or_path).expanduser()
    if p.is_file():
        return p
    names = sorted(f.stem for f in config_dir().glob("*.yaml"))
    raise ConfigError(f"{name_or_path}: no such config file; shipped configs: {', '.join(names) or '(none)'}")


# The scenario names are part of the config language; re-exported for CLIs listing them.
SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)
