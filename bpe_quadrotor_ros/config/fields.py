"""Reading one field of a YAML mapping into a typed, range-checked value, and quoting values in error messages.

:func:`short` is the bounded repr every message quotes a value with (about 80 characters, cheap however large the
value). The private helpers (``_num``, ``_int``, ``_str``, ``_choice``, ``_section``, ``_params``) are shared by
:mod:`.checks` and :mod:`.parse`; each error reads ``"<key path>: <reason>"`` and gives the allowed range.
"""

from __future__ import annotations

import reprlib
from collections.abc import Mapping, Sequence
from typing import Any

from bpe_quadrotor_ros.config.trajectory_specs import check_keys, spec_number
from bpe_quadrotor_ros.errors import ConfigError, InputError

_MSG_CHARS = 80  # values quoted in messages are cut to this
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
