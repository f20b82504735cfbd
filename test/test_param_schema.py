"""The declarative parameter layer (ros/param_schema.py): every node kind's schema is what its node declares,
validates, documents and prints with ``--help`` (in-process rclpy without communication, plus one short
``--help`` subprocess per executable; a leased ROS domain)."""

from __future__ import annotations

import ast
import dataclasses
import math
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from harness import Allocator
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.analysis import param_docs
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES, LAYOUTS, plan_formation
from bpe_quadrotor_ros.mock import fleet_node, vehicle_node
from bpe_quadrotor_ros.nodes import agent_host, formation, preflight
from bpe_quadrotor_ros.ros import param_schema
from bpe_quadrotor_ros.ros import params as agent_params
from bpe_quadrotor_ros.ros.param_schema import UNSET, FromConfig, Param, Range, Schema, fill, wants_help

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "bpe_quadrotor_ros"

# executable -> (module holding its schema, the node kind's docs table); formation's agents take the agent schema.
EXECUTABLES: dict[str, tuple[Any, str]] = {
    "follower": (agent_params, "follower"), "leader": (agent_params, "follower"),
    "formation": (formation, "formation"), "mock_vehicle": (vehicle_node, "mock_vehicle"),
    "mock_fleet": (fleet_node, "mock_fleet"), "preflight": (preflight, "preflight"),
}
SCHEMAS: dict[str, Schema] = {
    "follower": agent_params.PARAMETERS, "formation": formation.PARAMETERS,
    "mock_vehicle": vehicle_node.PARAMETERS, "mock_fleet": fleet_node.PARAMETERS,
    "preflight": preflight.PARAMETERS,
}
RUNS: dict[str, Callable[[list[str]], int]] = {
    "follower": lambda argv: agent_host.run_agent("follower", argv),
    "leader": lambda argv: agent_host.run_agent("leader", argv),
    "formation": formation.run, "mock_vehicle": vehicle_node.run, "mock_fleet": fleet_node.run,
    "preflight": preflight.run,
}
ROS_TYPES = {"bool": ParameterType.PARAMETER_BOOL, "int": ParameterType.PARAMETER_INTEGER,
             "float": ParameterType.PARAMETER_DOUBLE, "str": ParameterType.PARAMETER_STRING,
             "int[]": ParameterType.PARAMETER_INTEGER_ARRAY, "float[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
             "str[]": ParameterType.PARAMETER_STRING_ARRAY}


@pytest.fixture
def ctx() -> Iterator[Context]:
    context = Context()
    rclpy.init(context=context, domain_id=_domain())
    yield context
    rclpy.try_shutdown(context=context)


def node_with(ctx: Context, name: str = "schema_test", **overrides: Any) -> Node:
    return Node(name, context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def declared_by_its_node(ctx: Context, kind: str) -> Node:
    """A node on which the node kind's own reading code declared its parameters."""
    if kind == "follower":
        node = node_with(ctx, id=2)
        agent_params.read_params(node, "follower")
    elif kind == "formation":
        node = node_with(ctx)
        formation.PARAMETERS.read(node, also_known=agent_params.PARAMETERS.names)  # what FormationHost reads
    elif kind == "mock_vehicle":
        node = node_with(ctx, id=2, config_file="paper_flight")
        vehicle_node.read_parameters(node)
    elif kind == "preflight":
        node = node_with(ctx, config_file="paper_flight")
        preflight.read_parameters(node)
    else:
        node = node_with(ctx, config_file="paper_flight")
        fleet_node.read_fleet_parameters(node)
    return node


# ---------------------------------------------------------------------------------------------- declarations


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_every_schema_entry_is_declared_with_its_descriptor(ctx: Context, kind: str) -> None:
    node = declared_by_its_node(ctx, kind)
    try:
        schema = SCHEMAS[kind]
        own = [n for n in node.list_parameters([], 0).names if not param_schema.is_reserved(n)]
        assert sorted(own) == sorted(schema.names)
        for p in schema:
            d = node.describe_parameter(p.name)
            assert d.type == ROS_TYPES[p.kind], p.name
            assert d.read_only == (not p.settable), p.name
            assert d.description.startswith(p.description), p.name
            assert d.additional_constraints == p.rule_text(), p.name
            exact = p.range is not None and p.range.float_range() is not None
            assert bool(d.floating_point_range) == (p.kind == "float" and exact), p.name
            assert bool(d.integer_range) == (p.kind == "int" and p.range is not None), p.name
            if p.default is UNSET:
                with pytest.raises(ParameterUninitializedException):
                    node.get_parameter(p.name)
                continue
            value = node.get_parameter(p.name).value
            if not isinstance(p.default, FromConfig) and not (isinstance(p.default, float) and math.isnan(p.default)):
                given = {"follower": {"id": 2}, "mock_vehicle": {"id": 2, "config_file": "paper_flight"},
                         "mock_fleet": {"config_file": "paper_flight"},
                         "preflight": {"config_file": "paper_flight"}}.get(kind, {})
                expected = given.get(p.name, p.default)
                assert (list(value) if p.is_array else value) == (list(expected) if p.is_array else expected), p.name
    finally:
        node.destroy_node()


def test_descriptor_ranges_state_exactly_the_allowed_values() -> None:
    # rclpy admits a range's edges: a closed float bound is a FloatingPointRange, an open one is not (it would
    # advertise the edge as valid); an integer's open bound moves to the next integer.
    closed = Param("x", "float", 60.0, "d", range=param_schema.at_least(50.0)).descriptor()
    assert (closed.floating_point_range[0].from_value, closed.floating_point_range[0].to_value) == (50.0, math.inf)
    assert Param("x", "float", 1.0, "d", range=param_schema.above(0.0)).descriptor().floating_point_range == []
    ints = Param("x", "int", 1, "d", range=Range(lo=0, hi=10, lo_open=True, hi_open=True)).descriptor()
    assert (ints.integer_range[0].from_value, ints.integer_range[0].to_value) == (1, 9)
    assert Param("x", "float", 1.0, "d", range=param_schema.above(0.0)).descriptor().additional_constraints == "> 0"


def test_the_gain_entries_come_from_the_gains_record() -> None:
    from bpe_quadrotor_ros.control.params import GAIN_NAMES, Gains

    settable = [p for p in agent_params.PARAMETERS if p.settable]
    assert tuple(p.name for p in settable) == GAIN_NAMES == tuple(f.name for f in dataclasses.fields(Gains))
    for p, f in zip(settable, dataclasses.fields(Gains), strict=True):
        assert p.unit == f.metadata["unit"] and p.description == f.metadata["meaning"]


# ---------------------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(("kind", "value", "message"), [
    ("bool", "yes", "parameter p: must be a bool, got 'yes' (a string)"),
    ("int", 1.5, "parameter p: must be an integer, got 1.5 (a float)"),
    ("int", True, "parameter p: must be an integer, got True (a bool)"),
    ("float", 1, "parameter p: must be a float (write 1.0, not 1), got 1 (an integer)"),
    ("str", 3, "parameter p: must be a string, got 3 (an integer)"),
    ("int[]", [1.0, 2.0], "parameter p: must be an integer array, got [1.0, 2.0] (a float array)"),
    ("float[]", [0, 0, 1], "parameter p: must be a float array (write 1.0, not 1), got [0, 0, 1] (an integer array)"),
    ("float[]", "0,0,1", "parameter p: must be a float array, got '0,0,1' (a string)"),
])
def test_a_bad_value_of_each_type_is_refused_in_one_line(kind: Any, value: Any, message: str) -> None:
    p = Param("p", kind, UNSET, "d")
    with pytest.raises(ConfigError) as info:
        p.check(value)
    assert str(info.value) == message


def _outside_and_inside(r: Range, integer: bool) -> tuple[list[float], list[float]]:
    step = 1 if integer else 1e-6
    out, inside = [], []
    if r.lo is not None:
        out.append(r.lo if r.lo_open else r.lo - step)
        inside.append(r.lo + step if r.lo_open else r.lo)
    if r.hi is not None:
        out.append(r.hi if r.hi_open else r.hi + step)
        inside.append(r.hi - step if r.hi_open else r.hi)
    return out, inside


def _all_params() -> list[tuple[str, Param]]:
    return [(kind, p) for kind, schema in SCHEMAS.items() for p in schema]


@pytest.mark.parametrize(("kind", "param"), [(k, p) for k, p in _all_params() if p.range is not None],
                         ids=lambda x: x if isinstance(x, str) else x.name)
def test_ranges_are_enforced(kind: str, param: Param) -> None:
    assert param.range is not None
    integer = param.kind.startswith("int")
    out, inside = _outside_and_inside(param.range, integer)
    for v in out:
        value: Any = int(v) if integer else float(v)
        value = [value] if param.is_array and param.length is None else [value] * param.length if param.is_array \
            else value
        with pytest.raises(ConfigError, match=rf"^parameter {param.name}: (each )?must be [<>]=? ") as info:
            param.check(value)
        assert "\n" not in str(info.value)
    for v in inside:
        value = int(v) if integer else float(v)
        value = [value] * (param.length or 1) if param.is_array else value
        assert param.check(value) == value


def test_the_other_rules_name_the_parameter_the_rule_and_the_value() -> None:
    fleet, agent, mock = fleet_node.PARAMETERS, agent_params.PARAMETERS, vehicle_node.PARAMETERS
    cases = [
        (agent["control_hz"], -1.0, "parameter control_hz: must be > 0, got -1.0"),
        (agent["home_amsl_m"], math.nan, "parameter home_amsl_m: must be finite, got nan"),
        (agent["bearing_source"], "camera", "parameter bearing_source: must be one of mocap, topic, got 'camera'"),
        (agent["state_topic"], "/state", "parameter state_topic: pattern must contain {id}, got '/state'"),
        (fleet["wind"], [1.0], "parameter wind: must have 3 values, got [1.0]"),
        (fleet["ids"], [1, 2, 2], "parameter ids: duplicates in [1, 2, 2]"),
        (fleet["ids"], [1, 300], "parameter ids: each must be <= 254 (range [1, 254]), got [1, 300]"),
        (fleet["mocap_dropout"], 1.0, "parameter mocap_dropout: must be < 1 (range [0, 1)), got 1.0"),
        (fleet["clock"], "fast", "parameter clock: must be one of real, lockstep, got 'fast'"),
        (mock["initial_position"], [1.0, math.inf], "parameter initial_position: each must be finite, got [1.0, inf]"),
    ]
    for param, value, message in cases:
        with pytest.raises(ConfigError) as info:
            param.check(value)
        assert str(info.value) == message
    assert math.isnan(mock["initial_yaw_deg"].check(math.nan))  # NaN means "from the experiment" here


def test_an_empty_value_unsets_an_array_and_is_refused_elsewhere(ctx: Context) -> None:
    # rclpy gives "-p name:=[]" no value (NOT_SET): an unset array stays unset, a parameter with a default refuses it
    context = Context()
    rclpy.init(context=context, domain_id=_domain(), args=["x", "--ros-args", "-p", "ids:=[]", "-p", "seed:=[]"])
    try:
        node = Node("empty_values", context=context)
        try:
            with pytest.raises(ConfigError, match=r"^parameter seed: must be an integer, got None \(no value\)$"):
                fleet_node.PARAMETERS.declare(node)
            assert node.has_parameter("ids")  # declared, typed, without a value
            with pytest.raises(ParameterUninitializedException):
                node.get_parameter("ids")
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_bad_override_is_refused_before_it_is_declared(ctx: Context) -> None:
    node = node_with(ctx, mocap_hz=100, ids=[1])  # an int for a double
    try:
        with pytest.raises(ConfigError, match=r"^parameter mocap_hz: must be a float \(write 1\.0, not 1\), got 100"):
            fleet_node.read_fleet_parameters(node)
        assert not node.has_parameter("mocap_hz")
    finally:
        node.destroy_node()


# ---------------------------------------------------------------------------------------------- unknown names


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_an_unknown_parameter_is_named(ctx: Context, kind: str) -> None:
    node = node_with(ctx, kpp=1.0, use_sim_time=False, **{"qos_overrides./clock.subscription.depth": 5})
    try:
        with pytest.raises(ConfigError, match=r"^unknown parameter\(s\) kpp \(known: ") as info:
            SCHEMAS[kind].refuse_unknown(node)
        assert "use_sim_time" not in str(info.value).split("(known:")[0]
        assert SCHEMAS[kind].unknown(node, also_known=("kpp",)) == []
    finally:
        node.destroy_node()


def test_the_overrides_are_read_in_one_place_and_rclpys_names_listed_once() -> None:
    hits: dict[str, list[str]] = {"_parameter_overrides": [], "start_type_description_service": []}
    gains: list[str] = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        rel = path.relative_to(PACKAGE).as_posix()
        for word in hits:
            hits[word] += [rel] * text.count(word)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Constant) and node.value in ("kp", "kd", "ko", "k_yaw"):
                gains.append(f"{rel}:{node.lineno}")
    assert hits == {"_parameter_overrides": ["ros/param_schema.py"],
                    "start_type_description_service": ["ros/param_schema.py"]}
    assert gains == [], "gain names come from the fields of control.params.Gains"


def test_fill_builds_a_record_by_field_name() -> None:
    @dataclasses.dataclass(frozen=True)
    class Record:
        a: int
        b: str
        c: float = 2.0

    assert fill(Record, {"a": 1, "b": "x", "unrelated": 0}) == Record(1, "x")
    assert fill(Record, {"a": 1, "b": "x"}, c=3.0) == Record(1, "x", 3.0)
    with pytest.raises(TypeError, match="no field"):
        fill(Record, {"a": 1, "b": "x"}, d=1)
    with pytest.raises(TypeError):
        fill(Record, {"a": 1})


def test_the_launch_plan_passes_only_declared_parameters_of_the_right_type() -> None:
    cfg = load_config(resolve_config("paper_flight"))
    for layout in LAYOUTS:
        for clock in ("real", "lockstep"):
            plan = plan_formation(cfg, str(resolve_config("paper_flight")), domain_id=90, port_offset=5000,
                                  layout=layout, clock=clock, signing_key_file="/tmp/key")
            for proc in plan.processes:
                module, table = EXECUTABLES[proc.executable]
                known = {p.name: p for p in module.PARAMETERS}
                if proc.executable == "formation":
                    known.update({p.name: p for p in agent_params.PARAMETERS})
                for name, value in proc.parameters:
                    if param_schema.is_reserved(name):
                        continue
                    assert name in known, (proc.name, name)
                    known[name].check(value)


# ---------------------------------------------------------------------------------------------- one load per process


@pytest.fixture
def loads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every experiment-file load of the process, by path (each module that loads one, counted)."""
    import bpe_quadrotor_ros.config.yaml_loader as yaml_loader

    seen: list[str] = []
    original = yaml_loader.load_config

    def counting(path: Any) -> Any:
        seen.append(str(path))
        return original(path)

    for module in (yaml_loader, agent_params, formation):
        monkeypatch.setattr(module, "load_config", counting)
    return seen


@pytest.mark.parametrize("kind", ["follower", "mock_vehicle", "mock_fleet"])
def test_each_node_loads_the_experiment_once(ctx: Context, loads: list[str], kind: str) -> None:
    declared_by_its_node(ctx, kind).destroy_node()  # mock_fleet: entries and the lockstep control_hz from one load
    assert loads == [str(resolve_config("paper_flight"))]


def test_the_formation_process_loads_the_experiment_once(monkeypatch: pytest.MonkeyPatch, loads: list[str]) -> None:
    from fakes import FakeLink

    context = Context()
    rclpy.init(context=context, domain_id=_domain(), args=["formation"])
    try:
        host = formation.FormationHost(context, lambda params, agent, log: FakeLink())
        try:
            assert len(host.agents) == 3 and all(a.config is host.config for a in host.agents)
        finally:
            host.close_agents()
            host.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert loads == [str(resolve_config("paper_flight"))]


# ---------------------------------------------------------------------------------------------- docs and --help


def test_wants_help_reads_only_the_programs_own_arguments() -> None:
    assert wants_help(["follower", "--help"]) and wants_help(["mock_fleet", "-h", "--ros-args", "-p", "x:=1"])
    assert not wants_help(["follower", "--ros-args", "-p", "x:=--help"]) and not wants_help(["follower"])


@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_help_prints_the_table_and_exits_0_before_ros_starts(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], executable: str
) -> None:
    def no_ros(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("rclpy.init called for --help")

    monkeypatch.setattr(rclpy, "init", no_ros)
    assert RUNS[executable]([executable, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {executable} ")
    for p in EXECUTABLES[executable][0].PARAMETERS:
        assert f"\n  {p.name} ({p.kind}" in out, p.name


@pytest.mark.parametrize("executable", sorted(EXECUTABLES))
def test_a_planted_change_in_the_schema_shows_in_the_docs_and_in_help(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], executable: str
) -> None:
    module, table = EXECUTABLES[executable]
    schema: Schema = module.PARAMETERS
    first = schema.params[0]
    planted = dataclasses.replace(first, description="PLANTED description", unit="furlong")
    extra = Param("planted_param", "float", 1.5, "PLANTED new parameter", unit="fortnight",
                  range=param_schema.above(0.0))
    monkeypatch.setattr(module, "PARAMETERS", dataclasses.replace(schema, params=(planted, *schema.params[1:], extra)))
    doc = param_docs.render(table)
    assert f"| `{first.name}` | {first.kind} | furlong |" in doc and "PLANTED description" in doc
    assert "| `planted_param` | float | fortnight | `1.5` | > 0 | PLANTED new parameter | no |" in doc
    assert RUNS[executable]([executable, "--help"]) == 0
    out = capsys.readouterr().out
    assert f"  {first.name} ({first.kind}, furlong)" in out and "PLANTED description" in out
    assert "  planted_param (float, fortnight): default 1.5; allowed: > 0\n      PLANTED new parameter" in out


def test_every_executable_answers_help_as_a_process() -> None:
    for executable in EXECUTABLES:
        r = subprocess.run([sys.executable, "-m", EXECUTABLE_MODULES[executable], "--help"], capture_output=True,
                           text=True, timeout=60, cwd=REPO, check=False)
        assert r.returncode == 0 and r.stderr == "", (executable, r.returncode, r.stderr[-2000:])
        assert r.stdout.startswith(f"usage: {executable} "), r.stdout[:200]
        for p in EXECUTABLES[executable][0].PARAMETERS:
            assert f"  {p.name} (" in r.stdout, (executable, p.name)



_DOMAIN: list[int] = []  # this module's ROS domain (in-process nodes only), leased for the module


@pytest.fixture(scope="module", autouse=True)
def _module_domain(module_alloc: Allocator) -> Iterator[None]:
    _DOMAIN[:] = [module_alloc.domain()]
    yield


def _domain() -> int:
    return _DOMAIN[0]
