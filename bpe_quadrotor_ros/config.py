"""The one YAML -> validated configuration module: one file per experiment describes the whole formation.

:func:`load_config` reads an experiment YAML (see ``config/*.yaml``) into a frozen :class:`FormationConfig`.
Every problem is a :class:`~bpe_quadrotor_ros.errors.ConfigError` of the form ``"<file>: <key path>: <reason>"``
(graph problems a :class:`~bpe_quadrotor_ros.errors.TopologyError`): malformed YAML, unknown keys (with the
closest known key), missing keys, wrong types (a bool is not a number), non-finite numbers, bad gains, a sensing
graph that is not a leader-follower tree numbered as CONTROL_SPEC requires (with the renumbering that fixes it),
eps ordering (CONTROL_SPEC E2), trajectory ids that do not match the agents, a desired trajectory that leaves
the geofence.

Layout (every section but ``name``, ``agents``, ``mission`` and ``trajectory`` optional)::

    name: paper_flight                       # str
    description: "..."                        # optional free text
    defaults:                                 # merged under every agent's own values
      gains: {kp: 5.5, kd: 5.2, n: 5.0, ko: 0.4, k_yaw: 1.0}
      vehicle: {mass: 0.410, thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}}
    agents:                                   # ids exactly 1..n, agent 1 the leader
      - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0}}
      - {id: 2, role: follower, neighbours: [1]}
      - {id: 3, role: follower, neighbours: [1, 2], yaw_deg: 0.0, vehicle: {mass: 0.42}}
    collision: {r: 0.10, eps1: 0.5, eps2: 0.1, z_floor: 0.001}       # [m]
    limits: {max_accel: 19.62, max_tilt_deg: 45.0}                  # [m/s^2], [deg]
    rates: {control_hz: 33.0, mocap_hz: 100.0}
    safety: {staleness_s: 0.3, geofence_min: [x, y, z], geofence_max: [x, y, z], hold_before_land_s: 2.0}
    mission: {duration_s: 130.0, takeoff_altitude_m: 1.0, start_tolerance_m: 0.3, settle_s: 10.0}
    sim: {dt: 0.01, initial_position_offset_m: 1.5, initial_velocity_offset_mps: 1.0, seed: 0,
          rate_tau: 0.0, thrust_tau: 0.0}
    trajectory: {scenario: paper_flight}      # or {agents: {1: <block>, ...}}, see control.trajectory

Thrust curves: ``{type: linear, hover_throttle: u}`` (hover thrust = mass g), ``{type: quadratic,
max_thrust_n: T}``, ``{type: arctan, a, b, c, d}`` (``T = a atan(b x + c) + d``, x in %; missing coefficients
take the paper's Kopis fit). An agent's ``vehicle.thrust_curve`` replaces the default one as a whole.
"""

from __future__ import annotations

import dataclasses
import difflib
import heapq
import math
import os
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
    """

    id: int
    role: str
    neighbours: tuple[int, ...]
    gains: Gains
    vehicle: VehicleConfig
    yaw_deg: float = 0.0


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
    """

    staleness_s: float = 0.3
    geofence_min: tuple[float, float, float] = (-50.0, -50.0, -30.0)
    geofence_max: tuple[float, float, float] = (50.0, 50.0, 1.0)
    hold_before_land_s: float = 2.0


@dataclass(frozen=True)
class MissionConfig:
    """Mission timing.

    Attributes:
        duration_s: length [s] of the formation phase (trajectory time 0..duration_s).
        takeoff_altitude_m: take-off height [m] above the start point.
        start_tolerance_m: largest distance [m] from the trajectory's start point before the formation starts.
        settle_s: time [s] given to reach the start points.
    """

    duration_s: float
    takeoff_altitude_m: float = 1.0
    start_tolerance_m: float = 0.3
    settle_s: float = 10.0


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

    def agent(self, agent_id: int) -> AgentConfig:
        """The agent with id ``agent_id``; ConfigError naming the known ids and the file if there is none."""
        for a in self.agents:
            if a.id == agent_id and not isinstance(agent_id, bool):
                return a
        raise ConfigError(f"{self.source}: no agent with id {agent_id!r}; known ids {[a.id for a in self.agents]}")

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
) -> float:
    if key not in spec:
        if default is None:
            raise ConfigError(f"{where}.{key}: required key is missing")
        return default
    v = spec_number(spec[key], f"{where}.{key}")
    if lo is not None and (v <= lo if lo_strict else v < lo):
        raise ConfigError(f"{where}.{key}: must be {'>' if lo_strict else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"{where}.{key}: must be <= {hi:g}, got {v:g}")
    return v


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: expected an integer, got {type(value).__name__} ({value!r})")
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
    ``0 < k_p < 4/N_i - 4/(k_d^2 N_i^3)`` (CONTROL_SPEC: sufficient, not necessary; never a refusal)."""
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
        raise ConfigError(f"{where}: expected a mapping with 'type' (one of {', '.join(_THRUST_TYPES)}), got {spec!r}")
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
    """CONTROL_SPEC conventions: agent 1 the leader, N_i a non-empty subset of {1..i-1}, acyclic."""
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
            f"{where}agents[{index[leader.id]}]: the leader must be agent 1 (CONTROL_SPEC conventions), "
            f"it is agent {leader.id}; renumber old->new: {_mapping_text(mapping)} "
            "(and rename the neighbours and trajectory keys accordingly)"
        )
    for a in agents:
        higher = [j for j in a.neighbours if j > a.id]
        if higher:
            mapping = _renumbering(graph, leader.id)
            raise TopologyError(
                f"{where}agents[{index[a.id]}].neighbours: agent {a.id} senses {higher}, a higher number "
                f"(CONTROL_SPEC: N_i must be a subset of 1..i-1); renumber old->new: {_mapping_text(mapping)} "
                "(and rename the neighbours and trajectory keys accordingly)"
            )


# ----------------------------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------------------------
_TOP_REQUIRED = ("name", "agents", "mission", "trajectory")
_TOP_OPTIONAL = ("description", "defaults", "collision", "limits", "rates", "safety", "sim")
_AGENT_KEYS = ("id", "role", "neighbours", "gains", "vehicle", "yaw_deg")


def _agents(data: Mapping[str, Any], where: str) -> tuple[tuple[AgentConfig, ...], dict[int, int]]:
    defaults = _section(data, "defaults", where, (), ("gains", "vehicle"))
    dgains = defaults.get("gains") or {}
    check_keys(dgains, f"{where}defaults.gains", (), _GAIN_KEYS)
    dvehicle = defaults.get("vehicle") or {}
    check_keys(dvehicle, f"{where}defaults.vehicle", (), ("mass", "thrust_curve"))

    raw_agents = data["agents"]
    if not isinstance(raw_agents, list) or not raw_agents:
        raise ConfigError(f"{where}agents: expected a non-empty list of agents, got {raw_agents!r}")
    agents: list[AgentConfig] = []
    index: dict[int, int] = {}
    for k, spec in enumerate(raw_agents):
        w = f"{where}agents[{k}]"
        check_keys(spec, w, ("id", "role"), ("neighbours", "gains", "vehicle", "yaw_deg"))
        agent_id = _int(spec["id"], f"{w}.id")
        if agent_id in index:
            raise ConfigError(f"{w}.id: duplicate id {agent_id} (also agents[{index[agent_id]}])")
        index[agent_id] = k
        role = spec_str(spec["role"], f"{w}.role", ROLES)
        nbrs_raw = spec.get("neighbours", [])
        if nbrs_raw is None:
            nbrs_raw = []
        if not isinstance(nbrs_raw, list):
            raise ConfigError(f"{w}.neighbours: expected a list of agent ids, got {nbrs_raw!r}")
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
        agents.append(AgentConfig(id=agent_id, role=role, neighbours=nbrs, gains=gains, vehicle=vehicle, yaw_deg=yaw))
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


def _check_geofence(traj: FormationTrajectory, safety: SafetyConfig, duration_s: float, where: str) -> None:
    """The desired trajectories over [0, duration] must stay inside the geofence (else the mission would abort)."""
    k = max(2, math.ceil(duration_s / GEOFENCE_CHECK_DT_S) + 1)
    t = np.linspace(0.0, duration_s, k)
    p = traj.sample_many(t)[0]  # (k, n, 3)
    lo, hi = np.array(safety.geofence_min), np.array(safety.geofence_max)
    outside = np.any((p < lo) | (p > hi), axis=2)  # (k, n)
    if np.any(outside):
        ti, ai = np.argwhere(outside)[0]
        raise ConfigError(
            f"{where}safety: the desired trajectory of agent {traj.ids[ai]} leaves the geofence "
            f"{list(safety.geofence_min)}..{list(safety.geofence_max)} at t = {t[ti]:.2f} s "
            f"(p* = {np.round(p[ti, ai], 3).tolist()} m NED); desired extent over the mission: "
            f"min {np.round(p.min(axis=(0, 1)), 3).tolist()}, max {np.round(p.max(axis=(0, 1)), 3).tolist()}"
        )


def parse_config(data: Mapping[str, Any], source: str) -> FormationConfig:
    """Validate an already-parsed experiment mapping.

    Args:
        data: the YAML document as a mapping.
        source: file name (or any label) used as the prefix of every error message.

    Raises:
        ConfigError: ``"<source>: <key path>: <reason>"``; TopologyError for graph problems.
    """
    where = f"{source}: "
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: the document must be a mapping, got {type(data).__name__}")
    # Top-level keys without the "<key path>." prefix of check_keys, which would read "<source>: .key".
    for key in data:
        if key not in _TOP_REQUIRED + _TOP_OPTIONAL:
            known = list(_TOP_REQUIRED + _TOP_OPTIONAL)
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}{key}: unknown key{hint}; known keys: {', '.join(known)}")
    for key in _TOP_REQUIRED:
        if key not in data:
            raise ConfigError(f"{where}{key}: required key is missing")
    name = spec_str(data["name"], f"{where}name")
    if "description" in data:
        spec_str(data["description"], f"{where}description")

    agents, _ = _agents(data, where)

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
        control_hz=_num(r, "control_hz", rw, RatesConfig.control_hz, lo=0.0),
        mocap_hz=_num(r, "mocap_hz", rw, RatesConfig.mocap_hz, lo=0.0),
    )

    s = _section(data, "safety", where, (), ("staleness_s", "geofence_min", "geofence_max", "hold_before_land_s"))
    sw = f"{where}safety"
    ds = SafetyConfig()
    safety = SafetyConfig(
        staleness_s=_num(s, "staleness_s", sw, ds.staleness_s, lo=0.0),
        geofence_min=_vec3(s, "geofence_min", sw, ds.geofence_min),
        geofence_max=_vec3(s, "geofence_max", sw, ds.geofence_max),
        hold_before_land_s=_num(s, "hold_before_land_s", sw, ds.hold_before_land_s, lo=0.0, lo_strict=False),
    )
    for axis, lo, hi in zip("xyz", safety.geofence_min, safety.geofence_max, strict=False):
        if not lo < hi:
            raise ConfigError(f"{sw}.geofence_min: {axis} = {lo:g} must be below geofence_max {axis} = {hi:g}")

    m = _section(data, "mission", where, ("duration_s",), ("takeoff_altitude_m", "start_tolerance_m", "settle_s"))
    mw = f"{where}mission"
    mission = MissionConfig(
        duration_s=_num(m, "duration_s", mw, lo=0.0),
        takeoff_altitude_m=_num(m, "takeoff_altitude_m", mw, MissionConfig.takeoff_altitude_m, lo=0.0),
        start_tolerance_m=_num(m, "start_tolerance_m", mw, MissionConfig.start_tolerance_m, lo=0.0),
        settle_s=_num(m, "settle_s", mw, MissionConfig.settle_s, lo=0.0, lo_strict=False),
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
        dt=_num(sm, "dt", smw, SimConfig.dt, lo=0.0),
        initial_position_offset_m=_num(
            sm, "initial_position_offset_m", smw, SimConfig.initial_position_offset_m, lo=0.0, lo_strict=False
        ),
        initial_velocity_offset_mps=_num(
            sm, "initial_velocity_offset_mps", smw, SimConfig.initial_velocity_offset_mps, lo=0.0, lo_strict=False
        ),
        seed=_int(sm.get("seed", SimConfig.seed), f"{smw}.seed"),
        rate_tau=_num(sm, "rate_tau", smw, SimConfig.rate_tau, lo=0.0, lo_strict=False),
        thrust_tau=_num(sm, "thrust_tau", smw, SimConfig.thrust_tau, lo=0.0, lo_strict=False),
    )
    if sim.seed < 0:
        raise ConfigError(f"{smw}.seed: must be >= 0, got {sim.seed}")

    tw = f"{where}trajectory"
    trajectory = build_formation_trajectory(data["trajectory"], tw)
    want = tuple(a.id for a in agents)
    if trajectory.ids != want:
        what = f"scenario {data['trajectory'].get('scenario')!r}" if "scenario" in data["trajectory"] else "agents"
        raise ConfigError(
            f"{tw}: {what} defines agents {list(trajectory.ids)} but the formation has agents {list(want)}"
        )
    _check_geofence(trajectory, safety, mission.duration_s, where)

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


def load_config(path: str | os.PathLike[str]) -> FormationConfig:
    """Read and validate an experiment YAML.

    Args:
        path: the file (a shipped name such as ``"paper_flight"`` goes through :func:`resolve_config` first).

    Raises:
        ConfigError: ``"<file>: <key path>: <reason>"`` (unreadable file, malformed YAML with its line, ...).
    """
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the file ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{source}: malformed YAML: {at}{problem}") from None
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
