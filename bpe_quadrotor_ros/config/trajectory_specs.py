"""The experiment file's ``trajectory`` block -> :mod:`bpe_quadrotor_ros.control.trajectory` objects, and the spec
helpers every part of the config package reads YAML values with.

:func:`build_formation_trajectory` builds the whole block, :func:`build_trajectory` one agent's block,
:func:`build_scalar` a scalar function of time; :func:`check_keys`, :func:`spec_number`, :func:`spec_vector` and
:func:`spec_str` check one mapping or value. Every error is a :class:`~bpe_quadrotor_ros.errors.ConfigError` of the
form ``"<where>.<key>: <reason>"``.

YAML schema (the experiment file's ``trajectory`` block, parsed by :func:`build_formation_trajectory`)
-----------------------------------------------------------------------------------------------------
Either a paper scenario::

    trajectory: {scenario: paper_s1}          # paper_s1 | paper_s2 | paper_flight

or one block per agent id (keys exactly the agent ids)::

    trajectory:
      agents:
        1: {type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, 0.2, 0.0]}
        2: {type: sum, terms: [<block>, <block>]}

Blocks (vectors are ``[x, y, z]`` in NED metres; times in s; angles in rad; every key not marked optional is
required, unknown keys are an error)::

    {type: static,  point: [x, y, z]}                        p = point
    {type: linear,  start: [x, y, z], velocity: [vx, vy, vz]} p = start + velocity t
    {type: scaled,  offset: [x, y, z], scale: <scalar>}       p = s(t) offset
    {type: rotation, axis: [ax, ay, az], rate: w,             p = center + s(t) Rot(axis, w t + phase) r0
       offset: [x, y, z] | radius: r,                         (right-hand rotation about the unit axis;
       phase: 0.0, center: [0, 0, 0], scale: 1.0}             phase, center, scale optional)
    {type: sum, terms: [<block>, ...]}                        p = sum of the terms (e.g. leader path + offset)
    {type: piecewise, time: relative, segments:               segment k is active on [start_k, start_k+1);
       [{start: t0, block: <block>}, ...]}                    the first one also before t0, the last one forever

``rotation`` takes exactly one of ``offset`` (the vector from the centre at angle 0) or ``radius`` (then the
vector at angle 0 is ``radius`` times north, ``[1, 0, 0]``, projected onto the plane normal to the axis, or east
if the axis is north). ``piecewise``: ``time: relative`` (the default) evaluates segment k's block at
``t - start_k``; ``time: absolute`` evaluates it at ``t``. Segment starts must increase strictly and the desired
position must be continuous at every switch (a jump would be an impulsive command); velocity may jump, and
the switch times are breakpoints.

Scalars (``scale``) are a number or one of::

    {type: constant, value: c}
    {type: piecewise_linear, times: [t0, t1, ...], values: [s0, s1, ...], extrapolate: hold}   # or linear
    {type: sinusoid, amplitude: A, rate: w, mean: 0.0, phase: 0.0}    s = mean + A sin(w t + phase)

``piecewise_linear`` times increase strictly; ``extrapolate: hold`` (default) keeps the end values outside
``[t0, tn]``, ``linear`` continues the end slopes. Its knots where the slope changes are breakpoints.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bpe_quadrotor_ros.control.trajectory import (
    SCENARIOS,
    ConstantScalar,
    FormationTrajectory,
    LinearMotion,
    PiecewiseLinearScalar,
    PiecewiseTrajectory,
    Rotation,
    ScalarFunction,
    ScaledOffset,
    SinusoidScalar,
    StaticPoint,
    SumTrajectory,
    Trajectory,
)
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import ConfigError, InputError


def check_keys(spec: Any, where: str, required: Sequence[str] = (), optional: Sequence[str] = ()) -> Mapping[str, Any]:
    """Check that ``spec`` is a mapping with all ``required`` keys and no key outside ``required + optional``.

    Raises:
        ConfigError: ``"<where>: ..."`` naming the missing or unknown key (with the closest known key).
    """
    if not isinstance(spec, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(spec).__name__} ({spec!r})")
    known = list(required) + list(optional)
    for key in spec:
        if not isinstance(key, str) or key not in known:
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}.{key}: unknown key{hint}; known keys: {', '.join(known)}")
    for key in required:
        if key not in spec:
            raise ConfigError(f"{where}.{key}: required key is missing")
    return spec


def spec_number(value: Any, where: str) -> float:
    """A finite number (int or float, not bool) as float; ConfigError naming ``where`` otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: expected a number, got {type(value).__name__} ({value!r})")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return float(value)


def spec_vector(value: Any, where: str, length: int | None = 3) -> FloatArray:
    """A list of finite numbers (of ``length`` entries when given) as a float64 array."""
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{where}: expected a list of numbers, got {type(value).__name__} ({value!r})")
    if length is not None and len(value) != length:
        raise ConfigError(f"{where}: expected {length} numbers, got {len(value)}")
    return np.array([spec_number(x, f"{where}[{k}]") for k, x in enumerate(value)], dtype=np.float64)


def spec_str(value: Any, where: str, choices: Sequence[str] | None = None) -> str:
    """A string (one of ``choices`` when given)."""
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {type(value).__name__} ({value!r})")
    if choices is not None and value not in choices:
        close = difflib.get_close_matches(value, list(choices), n=1, cutoff=0.6)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ConfigError(f"{where}: unknown value {value!r}{hint}; expected one of {', '.join(choices)}")
    return value


def _block_type(spec: Any, where: str, types: Sequence[str]) -> str:
    if not isinstance(spec, Mapping):
        raise ConfigError(f"{where}: expected a mapping with a 'type' key, got {type(spec).__name__} ({spec!r})")
    if "type" not in spec:
        raise ConfigError(f"{where}.type: required key is missing (one of {', '.join(types)})")
    return spec_str(spec["type"], f"{where}.type", types)


_SCALAR_TYPES = ("constant", "piecewise_linear", "sinusoid")


def build_scalar(spec: Any, where: str) -> ScalarFunction:
    """A scalar function of time from its YAML spec (a number or a typed mapping, see the module docstring)."""
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        return ConstantScalar(spec_number(spec, where))
    kind = _block_type(spec, where, _SCALAR_TYPES)
    try:
        if kind == "constant":
            check_keys(spec, where, ("type", "value"))
            return ConstantScalar(spec_number(spec["value"], f"{where}.value"))
        if kind == "sinusoid":
            check_keys(spec, where, ("type", "amplitude", "rate"), ("mean", "phase"))
            return SinusoidScalar(
                amplitude=spec_number(spec["amplitude"], f"{where}.amplitude"),
                rate=spec_number(spec["rate"], f"{where}.rate"),
                mean=spec_number(spec.get("mean", 0.0), f"{where}.mean"),
                phase=spec_number(spec.get("phase", 0.0), f"{where}.phase"),
            )
        check_keys(spec, where, ("type", "times", "values"), ("extrapolate",))
        times = spec_vector(spec["times"], f"{where}.times", None)
        values = spec_vector(spec["values"], f"{where}.values", len(times))
        extrapolate = spec_str(spec.get("extrapolate", "hold"), f"{where}.extrapolate", ("hold", "linear"))
        return PiecewiseLinearScalar(times.tolist(), values.tolist(), extrapolate)
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None


_BLOCK_TYPES = ("static", "linear", "scaled", "rotation", "sum", "piecewise")


def build_trajectory(spec: Any, where: str) -> Trajectory:
    """One agent's trajectory from its YAML block (schema in the module docstring).

    Raises:
        ConfigError: ``"<where>.<key>: <reason>"`` for an unknown block type or key, a missing key, a wrong type.
    """
    kind = _block_type(spec, where, _BLOCK_TYPES)
    try:
        if kind == "static":
            check_keys(spec, where, ("type", "point"))
            return StaticPoint(spec_vector(spec["point"], f"{where}.point"))
        if kind == "linear":
            check_keys(spec, where, ("type", "start", "velocity"))
            return LinearMotion(
                spec_vector(spec["start"], f"{where}.start"), spec_vector(spec["velocity"], f"{where}.velocity")
            )
        if kind == "scaled":
            check_keys(spec, where, ("type", "offset", "scale"))
            return ScaledOffset(
                spec_vector(spec["offset"], f"{where}.offset"), build_scalar(spec["scale"], f"{where}.scale")
            )
        if kind == "rotation":
            check_keys(spec, where, ("type", "axis", "rate"), ("offset", "radius", "phase", "center", "scale"))
            axis = spec_vector(spec["axis"], f"{where}.axis")
            if ("offset" in spec) == ("radius" in spec):
                raise ConfigError(f"{where}: give exactly one of 'offset' or 'radius'")
            if "offset" in spec:
                offset = spec_vector(spec["offset"], f"{where}.offset")
            else:
                offset = Rotation.offset_for_radius(axis, spec_number(spec["radius"], f"{where}.radius"))
            return Rotation(
                axis=axis,
                offset=offset,
                rate=spec_number(spec["rate"], f"{where}.rate"),
                phase=spec_number(spec.get("phase", 0.0), f"{where}.phase"),
                center=spec_vector(spec.get("center", [0.0, 0.0, 0.0]), f"{where}.center"),
                scale=build_scalar(spec.get("scale", 1.0), f"{where}.scale"),
            )
        if kind == "sum":
            check_keys(spec, where, ("type", "terms"))
            terms = spec["terms"]
            if not isinstance(terms, list) or not terms:
                raise ConfigError(f"{where}.terms: expected a non-empty list of blocks, got {terms!r}")
            return SumTrajectory([build_trajectory(b, f"{where}.terms[{k}]") for k, b in enumerate(terms)])
        check_keys(spec, where, ("type", "segments"), ("time",))
        relative = spec_str(spec.get("time", "relative"), f"{where}.time", ("relative", "absolute")) == "relative"
        segs = spec["segments"]
        if not isinstance(segs, list) or not segs:
            raise ConfigError(f"{where}.segments: expected a non-empty list of {{start, block}}, got {segs!r}")
        parsed: list[tuple[float, Trajectory]] = []
        for k, seg in enumerate(segs):
            w = f"{where}.segments[{k}]"
            check_keys(seg, w, ("start", "block"))
            parsed.append((spec_number(seg["start"], f"{w}.start"), build_trajectory(seg["block"], f"{w}.block")))
        return PiecewiseTrajectory(parsed, relative=relative)
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _agent_key(key: Any, where: str) -> int:
    if isinstance(key, bool):
        raise ConfigError(f"{where}: agent key {key!r} is not an integer id")
    if isinstance(key, int):
        return key
    if isinstance(key, str) and key.strip().isdigit():
        return int(key)
    raise ConfigError(f"{where}: agent key {key!r} is not an integer id")


def build_formation_trajectory(spec: Mapping[str, Any], where: str) -> FormationTrajectory:
    """The formation's trajectories from the YAML ``trajectory`` block.

    Args:
        spec: ``{scenario: <name>}`` (one of :data:`~bpe_quadrotor_ros.control.trajectory.SCENARIOS`) or
            ``{agents: {<id>: <block>, ...}}``.
        where: prefix for error messages, e.g. ``"flight.yaml: trajectory"``.

    Raises:
        ConfigError: unknown scenario (listing the known ones), unknown block type or key, ids not 1..n.
    """
    if not isinstance(spec, Mapping):
        raise ConfigError(f"{where}: expected a mapping with 'scenario' or 'agents', got {type(spec).__name__}")
    if ("scenario" in spec) == ("agents" in spec):
        check_keys(spec, where, (), ("scenario", "agents"))
        raise ConfigError(f"{where}: give exactly one of 'scenario' ({', '.join(SCENARIOS)}) or 'agents'")
    if "scenario" in spec:
        check_keys(spec, where, ("scenario",))
        name = spec["scenario"]
        if not isinstance(name, str) or name not in SCENARIOS:
            close = difflib.get_close_matches(str(name), list(SCENARIOS), n=1, cutoff=0.6)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"{where}.scenario: unknown scenario {name!r}{hint}; known: {', '.join(SCENARIOS)}")
        return SCENARIOS[name]()
    check_keys(spec, where, ("agents",))
    agents = spec["agents"]
    if not isinstance(agents, Mapping) or not agents:
        raise ConfigError(f"{where}.agents: expected a mapping agent id -> block, got {agents!r}")
    built: dict[int, Trajectory] = {}
    for key, block in agents.items():
        agent_id = _agent_key(key, f"{where}.agents")
        if agent_id in built:
            raise ConfigError(f"{where}.agents.{agent_id}: duplicate agent id")
        built[agent_id] = build_trajectory(block, f"{where}.agents.{agent_id}")
    try:
        return FormationTrajectory(built)
    except InputError as exc:
        raise ConfigError(f"{where}.{exc}") from None


# The scenario names are part of the config language (``trajectory.scenario``), as a tuple for CLIs listing them.
SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)
