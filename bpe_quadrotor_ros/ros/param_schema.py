"""Declarative ROS parameters: one :class:`Schema` per node kind, and everything else generated from it.

A schema is data: one :class:`Param` per parameter (name, type, default, unit, range or choices, read-only or
settable in flight, description). From it, never by hand:

- the declarations with their ``ParameterDescriptor`` (type, description, read_only, additional_constraints, and a
  ``FloatingPointRange`` / ``IntegerRange`` when the rule is an interval rclpy can state: rclpy always admits a
  range's edges, so an open float bound such as ``> 0`` goes to ``additional_constraints`` and is enforced here);
  :meth:`Schema.declare`, :meth:`Schema.declare_from_file`;
- the validation of start-up values and in-flight updates alike, one line naming the parameter, the rule and the
  value (``parameter control_hz: must be > 0, got -1.0``); :meth:`Param.check`;
- the unknown-parameter check (:meth:`Schema.refuse_unknown`);
- the typed frozen records: :func:`fill` builds a dataclass from the values by field name;
- the parameter tables of the docs (:meth:`Schema.rows`, rendered by ``analysis/param_docs``) and each
  executable's ``--help`` (:func:`wants_help`, :meth:`Schema.help_text`).

A default is a value, :data:`UNSET` (typed but without a value; reads as None) or :class:`FromConfig` (a field of
the experiment file, declared once the file is loaded). The values given from outside (``-p``, ``--params-file``,
``parameter_overrides=``) are read by :func:`parameter_overrides` only.
"""

from __future__ import annotations

import array
import dataclasses
import fnmatch
import math
import textwrap
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Final, Literal, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.fields import short
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.errors import ConfigError

Kind = Literal["bool", "int", "float", "str", "int[]", "float[]", "str[]"]
Row = tuple[str, str, str, str, str, str, str]  # name, type, unit, default, range, description, settable
ROW_HEADER: Final[Row] = ("name", "type", "unit", "default", "range", "description", "settable")

# Names rclpy itself declares or reads on every node; never an "unknown parameter" (fnmatch patterns).
RCLPY_RESERVED: Final[tuple[str, ...]] = ("use_sim_time", "start_type_description_service", "qos_overrides.*")

_ROS_TYPES: Final[dict[str, Parameter.Type]] = {
    "bool": Parameter.Type.BOOL, "int": Parameter.Type.INTEGER, "float": Parameter.Type.DOUBLE,
    "str": Parameter.Type.STRING, "int[]": Parameter.Type.INTEGER_ARRAY, "float[]": Parameter.Type.DOUBLE_ARRAY,
    "str[]": Parameter.Type.STRING_ARRAY,
}
_TYPE_WORDS: Final[dict[Parameter.Type, str]] = {
    Parameter.Type.NOT_SET: "no value", Parameter.Type.BOOL: "a bool", Parameter.Type.INTEGER: "an integer",
    Parameter.Type.DOUBLE: "a float", Parameter.Type.STRING: "a string", Parameter.Type.BYTE_ARRAY: "a byte array",
    Parameter.Type.BOOL_ARRAY: "a bool array", Parameter.Type.INTEGER_ARRAY: "an integer array",
    Parameter.Type.DOUBLE_ARRAY: "a float array", Parameter.Type.STRING_ARRAY: "a string array",
}
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
AGENT_FIELD: Final = "agents[id]."  # FromConfig prefix: this vehicle's agent entry


class _Unset:
    """Type of :data:`UNSET`."""

    def __repr__(self) -> str:
        return "UNSET"


UNSET: Final = _Unset()  # default of a typed parameter without a value (it reads as None)


@dataclass(frozen=True)
class FromConfig:
    """A default taken from the experiment file, once it is loaded.

    Attributes:
        field: dotted path of a :class:`~bpe_quadrotor_ros.config.schema.FormationConfig` field, as in the YAML
            (``"mission.duration_s"``); a leading ``agents[id].`` is this vehicle's agent (``"agents[id].gains.kp"``).
    """

    field: str

    def value(self, config: FormationConfig, vehicle_id: int) -> Any:
        """The field's value in ``config`` (``agents[id]`` = agent ``vehicle_id``)."""
        obj: Any = config
        path = self.field
        if path.startswith(AGENT_FIELD):
            obj, path = config.agent(vehicle_id), path[len(AGENT_FIELD):]
        for part in path.split("."):
            obj = getattr(obj, part)
        return obj


@dataclass(frozen=True)
class Range:
    """An interval of allowed numbers (each element of an array); None = unbounded on that side.

    Attributes:
        lo, hi: bounds (same unit as the parameter).
        lo_open, hi_open: the bound itself is excluded.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def text(self) -> str:
        """``"> 0"``, ``">= 50"``, ``"<= 5"``, or ``"[0, 1)"`` when bounded on both sides."""
        if self.lo is not None and self.hi is not None:
            return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return ""

    def violation(self, v: float) -> str | None:
        """The rule ``v`` breaks (``"must be > 0"``, ``"must be <= 254 (range [1, 254])"``), or None."""
        both = self.lo is not None and self.hi is not None
        suffix = f" (range {self.text()})" if both else ""
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return f"must be {'>' if self.lo_open else '>='} {self.lo:g}{suffix}"
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return f"must be {'<' if self.hi_open else '<='} {self.hi:g}{suffix}"
        return None

    def float_range(self) -> FloatingPointRange | None:
        """The rclpy range of exactly these floats, or None if an end is open (rclpy admits its edges)."""
        if (self.lo is not None and self.lo_open) or (self.hi is not None and self.hi_open):
            return None
        return FloatingPointRange(from_value=-math.inf if self.lo is None else float(self.lo),
                                  to_value=math.inf if self.hi is None else float(self.hi), step=0.0)

    def integer_range(self) -> IntegerRange:
        """The rclpy range of exactly these integers (open ends move to the next integer)."""
        lo = _INT64_MIN if self.lo is None else math.floor(self.lo) + 1 if self.lo_open else math.ceil(self.lo)
        hi = _INT64_MAX if self.hi is None else math.ceil(self.hi) - 1 if self.hi_open else math.floor(self.hi)
        return IntegerRange(from_value=lo, to_value=hi, step=1)


def above(lo: float) -> Range:
    """``> lo``."""
    return Range(lo=lo, lo_open=True)


def at_least(lo: float) -> Range:
    """``>= lo``."""
    return Range(lo=lo)


def within(lo: float, hi: float, hi_open: bool = False) -> Range:
    """``[lo, hi]``, or ``[lo, hi)`` with ``hi_open``."""
    return Range(lo=lo, hi=hi, hi_open=hi_open)


def _type_of(value: Any) -> Parameter.Type | None:
    """rclpy's type of a Python value (None: no parameter type fits)."""
    if isinstance(value, array.array):
        value = value.tolist()
    try:
        return Parameter.Type.from_parameter_value(value)
    except TypeError:
        return None


@dataclass(frozen=True)
class Param:
    """One parameter of a node: everything its declaration, validation, docs and ``--help`` need.

    Attributes:
        name: ROS parameter name.
        kind: ``bool``, ``int``, ``float``, ``str``, ``int[]``, ``float[]`` or ``str[]`` (rclpy's static types: a
            float must be written as one, ``1.0``).
        default: the value when none is given; :data:`UNSET`; or :class:`FromConfig`.
        description: meaning, one line (unit and range have their own fields).
        unit: unit of the value (``"s"``, ``"Hz"``, ``"m, NED"``; ``""`` for none).
        range: allowed numbers (every element of an array), or None.
        choices: allowed strings (empty: any).
        contains: substrings a string must contain (topic patterns: ``"{id}"``).
        length: exact number of elements of an array, or None.
        distinct: the elements of an array must differ.
        finite: floats must be finite (False: NaN and inf are values, e.g. "not set").
        settable: may change while the node runs (``ros2 param set``); otherwise read-only.
    """

    name: str
    kind: Kind
    default: Any
    description: str
    unit: str = ""
    range: Range | None = None
    choices: tuple[str, ...] = ()
    contains: tuple[str, ...] = ()
    length: int | None = None
    distinct: bool = False
    finite: bool = True
    settable: bool = False

    def __post_init__(self) -> None:
        if self.kind not in _ROS_TYPES:
            raise TypeError(f"parameter {self.name}: unknown kind {self.kind!r}")
        if not (self.default is UNSET or isinstance(self.default, FromConfig)):
            self._check_type(self.default)  # a schema mistake fails at import

    @property
    def is_array(self) -> bool:
        """An array parameter (``int[]``, ``float[]``, ``str[]``)."""
        return self.kind.endswith("[]")

    def _error(self, rule: str, value: Any) -> ConfigError:
        return ConfigError(f"parameter {self.name}: {rule}, got {short(value)}")

    def _check_type(self, value: Any) -> None:
        want = _ROS_TYPES[self.kind]
        got = _type_of(value)
        if got == want:
            return
        hint = ""
        if (want, got) in ((Parameter.Type.DOUBLE, Parameter.Type.INTEGER),
                           (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY)):
            hint = " (write 1.0, not 1)"
        got_words = "an unsupported value" if got is None else _TYPE_WORDS[got]
        raise ConfigError(f"parameter {self.name}: must be {_TYPE_WORDS[want]}{hint}, got {short(value)} "
                          f"({got_words})")

    def check(self, value: Any) -> Any:
        """``value`` if it has this parameter's type and keeps its rules (an array as a list), else the reason.

        Raises:
            ConfigError: ``"parameter <name>: <rule>, got <value>"``, one line.
        """
        if isinstance(value, array.array):
            value = value.tolist()
        self._check_type(value)
        items = list(value) if self.is_array else [value]
        if self.kind in ("float", "float[]") and self.finite and not all(math.isfinite(v) for v in items):
            raise self._error("must be finite" if not self.is_array else "each must be finite", value)
        if self.range is not None:
            for v in items:
                if isinstance(v, float) and math.isnan(v):
                    continue  # only where finite=False: NaN is a value of its own ("not set")
                broken = self.range.violation(v)
                if broken is not None:
                    raise self._error("each " + broken if self.is_array else broken, value)
        if self.choices and value not in self.choices:
            raise self._error(f"must be one of {', '.join(self.choices)}", value)
        for key in self.contains:
            if key not in value:
                raise self._error(f"pattern must contain {key}", value)
        if self.length is not None and len(items) != self.length:
            raise self._error(f"must have {self.length} values", value)
        if self.distinct and len(set(items)) != len(items):
            raise ConfigError(f"parameter {self.name}: duplicates in {short(items)}")
        return list(value) if self.is_array else value

    def rule_text(self) -> str:
        """Every rule in words (the docs' range column, the descriptor's additional_constraints)."""
        parts = []
        if self.range is not None:
            parts.append(("each " if self.is_array else "") + self.range.text())
        if self.choices:
            parts.append("one of " + ", ".join(self.choices))
        parts += [f"contains {key}" for key in self.contains]
        if self.length is not None:
            parts.append(f"{self.length} values")
        if self.distinct:
            parts.append("distinct")
        return "; ".join(parts)

    def default_text(self) -> str:
        """The default as the docs show it: a literal, ``unset``, or the experiment-file field."""
        if self.default is UNSET:
            return "unset"
        if isinstance(self.default, FromConfig):
            return f"experiment file `{self.default.field}`"
        if isinstance(self.default, float) and math.isnan(self.default):
            return "NaN"
        return f"`{self.default!r}`"

    def row(self) -> Row:
        """(name, type, unit, default, range, description, settable) of the docs and ``--help``."""
        return (self.name, self.kind, self.unit, self.default_text(), self.rule_text(), self.description,
                "yes" if self.settable else "no")

    def descriptor(self) -> ParameterDescriptor:
        """The rclpy descriptor (shown by ``ros2 param describe``)."""
        d = ParameterDescriptor(
            name=self.name, type=_ROS_TYPES[self.kind].value, read_only=not self.settable,
            description=self.description + (f" [{self.unit}]" if self.unit else ""),
            additional_constraints=self.rule_text(),
        )
        if self.range is not None and self.kind == "int":
            d.integer_range = [self.range.integer_range()]
        elif self.range is not None and self.kind == "float":
            fp = self.range.float_range()
            if fp is not None:
                d.floating_point_range = [fp]
        return d


def is_reserved(name: str) -> bool:
    """A parameter rclpy owns on every node (:data:`RCLPY_RESERVED`)."""
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in RCLPY_RESERVED)


def parameter_overrides(node: Node) -> Mapping[str, Parameter]:
    """The values given to ``node`` from outside, by name: ``-p``, ``--params-file`` (its own and ``/**``
    sections) and the ``parameter_overrides=`` of its constructor (read-only view).

    The one place the package reads them: rclpy 7 keeps them in a private attribute and has no public accessor
    (``declare_parameter`` applies one to a declared name, but nothing lists the names that were given, which the
    unknown-parameter check and the validation before declaring need).
    """
    return MappingProxyType(node._parameter_overrides)


@dataclass(frozen=True)
class Schema:
    """The parameters of one node kind, in the order of the docs.

    Attributes:
        node: the executable(s) it belongs to (``"mock_fleet"``; ``"follower / leader"``).
        summary: what the node is, one line (``--help``).
        params: the parameters; names are unique.
    """

    node: str
    summary: str
    params: tuple[Param, ...]

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise TypeError(f"{self.node}: parameters declared twice: {dup}")

    def __iter__(self) -> Iterator[Param]:
        return iter(self.params)

    def __len__(self) -> int:
        return len(self.params)

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self.params)

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names, in order."""
        return tuple(p.name for p in self.params)

    def unknown(self, node: Node, also_known: Iterable[str] = ()) -> list[str]:
        """Names given to ``node`` that it does not declare (sorted); ``also_known``: names of the hosting process
        (a global ``-p`` reaches every node of it) and rclpy's own are not unknown."""
        known = {*self.names, *also_known}
        return sorted(n for n in parameter_overrides(node) if n not in known and not is_reserved(n))

    def refuse_unknown(self, node: Node, also_known: Iterable[str] = ()) -> None:
        """Raise if ``node`` was given a name it does not declare (a typo in a gain file must never pass).

        Raises:
            ConfigError: ``"unknown parameter(s) <names> (known: <names>)"``.
        """
        also = tuple(also_known)
        unknown = self.unknown(node, also)
        if unknown:
            raise ConfigError(f"unknown parameter(s) {', '.join(unknown)} "
                              f"(known: {', '.join(sorted({*self.names, *also}))})")

    def _declare(self, node: Node, param: Param, default: Any) -> Any:
        given = parameter_overrides(node).get(param.name)
        if given is not None and given.type_ == Parameter.Type.NOT_SET and default is UNSET:
            value = None  # rclpy reads "-p ids:=[]" as no value: unset, as if not given
        elif given is not None:
            value = param.check(given.value)  # no value for a parameter with a default is refused
        elif default is UNSET:
            value = None
        else:
            value = param.check(default)
        # The checked value is declared as it is (ignore_override): rclpy's own checks cannot disagree.
        if value is None:
            node.declare_parameter(param.name, _ROS_TYPES[param.kind], param.descriptor(), ignore_override=True)
        else:
            node.declare_parameter(param.name, value, param.descriptor(), ignore_override=True)
        return value

    def declare(self, node: Node) -> dict[str, Any]:
        """Declare, check and return (by name) every parameter whose default is not from the experiment file.

        Raises:
            ConfigError: a value of the wrong type or breaking its rule (one line, see :meth:`Param.check`).
        """
        return {p.name: self._declare(node, p, p.default) for p in self.params if not isinstance(p.default, FromConfig)}

    def declare_from_file(self, node: Node, config: FormationConfig, vehicle_id: int) -> dict[str, Any]:
        """Declare, check and return the parameters whose default is a field of ``config`` (for ``vehicle_id``)."""
        out = {}
        for p in self.params:
            if isinstance(p.default, FromConfig):
                v = p.default.value(config, vehicle_id)
                out[p.name] = self._declare(node, p, float(v) if p.kind == "float" else v)
        return out

    def read(self, node: Node, also_known: Iterable[str] = ()) -> dict[str, Any]:
        """:meth:`refuse_unknown`, then :meth:`declare`: the values of a node without experiment-file defaults."""
        self.refuse_unknown(node, also_known)
        return self.declare(node)

    def rows(self) -> list[Row]:
        """One :data:`Row` per parameter (the docs' tables and ``--help``)."""
        return [p.row() for p in self.params]

    def help_text(self, prog: str, note: str = "") -> str:
        """``--help`` of executable ``prog``: usage, :attr:`summary`, then every row of :meth:`rows`."""
        lines = [f"usage: {prog} [--help] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE]]", "",
                 *textwrap.wrap(f"{prog}: {self.summary}", 100), ""]
        if note:
            lines += textwrap.wrap(note, 100) + [""]
        lines.append(f"parameters ({len(self.params)}; read-only once the node runs unless settable in flight):")
        for name, kind, unit, default, rule, text, settable in self.rows():
            head = f"  {name} ({kind}{', ' + unit if unit else ''}): default {default.replace('`', '')}"
            head += f"; allowed: {rule}" if rule else ""
            head += "; settable in flight" if settable == "yes" else ""
            lines.append(head)
            lines += textwrap.wrap(text, 100, initial_indent=" " * 6, subsequent_indent=" " * 6)
        return "\n".join(lines) + "\n"


def wants_help(argv: Sequence[str]) -> bool:
    """``--help`` or ``-h`` among the program's own arguments (those before ``--ros-args``; ``argv[0]`` is the
    program)."""
    own = list(argv[1:])
    if "--ros-args" in own:
        own = own[: own.index("--ros-args")]
    return "--help" in own or "-h" in own


T = TypeVar("T")


def fill(cls: type[T], values: Mapping[str, Any], **derived: Any) -> T:
    """``cls(...)`` (a dataclass) with each field from ``derived``, else the parameter value of the same name, else
    the field's own default.

    Raises:
        TypeError: a field with no default gets no value, or ``derived`` names a field ``cls`` does not have.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    extra = sorted(set(derived) - set(fields))
    if extra:
        raise TypeError(f"{cls.__name__}: no field(s) {extra}")
    kwargs = {name: derived[name] if name in derived else values[name]
              for name in fields if name in derived or name in values}
    return cls(**kwargs)
