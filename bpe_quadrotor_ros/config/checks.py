"""Checks of the parts of an experiment that need more than a range: gains, vehicles and the sensing graph.

:func:`validate_gains` checks a gain set (from a file, or a ROS parameter change in flight);
:func:`gain_condition_warnings` reports the followers that violate the paper's gain condition (never a refusal).
``_vehicle`` builds an agent's :class:`~bpe_quadrotor_ros.config.schema.VehicleConfig` from its own ``vehicle``
values over the defaults, with its thrust curve (the kinds are in :mod:`bpe_quadrotor_ros.config.schema`), whose full
thrust must exceed the hover thrust. ``_check_topology`` refuses a sensing graph that is not a leader-follower tree
numbered as docs/control.md requires (a :class:`~bpe_quadrotor_ros.errors.TopologyError`, with the renumbering that
fixes it when one exists).
"""

from __future__ import annotations

import dataclasses
import heapq
from collections.abc import Mapping, Sequence
from typing import Any

from bpe_quadrotor_ros.config.fields import _num, _params, short
from bpe_quadrotor_ros.config.schema import AgentConfig, FormationConfig, VehicleConfig
from bpe_quadrotor_ros.config.trajectory_specs import check_keys, spec_number, spec_str
from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.params import GAIN_NAMES, REQUIRED_GAINS, Gains
from bpe_quadrotor_ros.control.thrust_curve import (
    ArctanThrustCurve,
    LinearThrustCurve,
    QuadraticThrustCurve,
    ThrustCurve,
)
from bpe_quadrotor_ros.errors import ConfigError, TopologyError

# ----------------------------------------------------------------------------------------------------------------
# Gains
# ----------------------------------------------------------------------------------------------------------------

def validate_gains(gains: Gains | Mapping[str, Any], where: str) -> Gains:
    """Check a gain set (e.g. after a ROS parameter change in flight) and return it as :class:`Gains`.

    Args:
        gains: a :class:`Gains`, or a mapping with its fields as keys (those without a default required).
        where: prefix of the error message (file and key, or node and parameter).

    Raises:
        ConfigError: ``"<where>.<gain>: <reason>"`` (finite numbers within the bounds of :class:`Gains`).
    """
    if isinstance(gains, Gains):
        values: dict[str, Any] = dataclasses.asdict(gains)
    else:
        check_keys(gains, where, REQUIRED_GAINS, tuple(k for k in GAIN_NAMES if k not in REQUIRED_GAINS))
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
