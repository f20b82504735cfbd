"""The parameter tables of docs/parameters.md, generated from the parameter declarations (never copied by hand).

Each node keeps one table of its parameters (``node_params.PARAMETERS`` for the follower and leader, the mocks'
and the formation host's ``PARAMETERS``); :func:`render` turns one into Markdown, and :func:`update` replaces the
text between ``<!-- BEGIN params NAME -->`` and ``<!-- END params NAME -->`` in docs/parameters.md.
``scripts/readme_tables`` rewrites it; ``test/test_readme_tables.py`` fails when the document and the code disagree.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

Row = tuple[str, str, str, str]  # name, type, default, description

_TYPE_NAMES = {bool: "bool", int: "int", float: "float", str: "str", list: "float[]"}
_UNSET = {"ids": "int[]", "initial_position": "float[]"}


def _default_text(value: Any) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "NaN"
    return f"`{value!r}`"


def agent_rows() -> list[Row]:
    """Rows of the follower/leader table (``node_params.PARAMETERS``)."""
    from bpe_quadrotor_ros.ros.params import PARAMETERS

    rows = []
    for spec in PARAMETERS:
        default = "from the experiment file" if spec.default is None else _default_text(spec.default)
        text = spec.description + ("" if spec.read_only else "; settable in flight (`ros2 param set`)")
        rows.append((spec.name, _TYPE_NAMES[spec.kind], default, text))
    return rows


def table_rows(table: dict[str, tuple[Any, str]]) -> list[Row]:
    """Rows of a ``name -> (default, description)`` table (mock_vehicle, mock_fleet, formation)."""
    rows = []
    for name, (default, text) in table.items():
        if default is None:
            rows.append((name, _UNSET.get(name, "float[]"), "unset", text))
        else:
            rows.append((name, _TYPE_NAMES[type(default)], _default_text(default), text))
    return rows


def _mock_vehicle() -> list[Row]:
    from bpe_quadrotor_ros.mock.vehicle_node import PARAMETERS

    return table_rows(PARAMETERS)


def _mock_fleet() -> list[Row]:
    from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS

    return table_rows(PARAMETERS)


def _formation() -> list[Row]:
    from bpe_quadrotor_ros.nodes.formation import PARAMETERS

    return table_rows(PARAMETERS)


TABLES: dict[str, Callable[[], list[Row]]] = {
    "follower": agent_rows, "mock_vehicle": _mock_vehicle, "mock_fleet": _mock_fleet, "formation": _formation,
}


def render(name: str) -> str:
    """The Markdown table of node ``name`` (a key of :data:`TABLES`)."""
    lines = ["| name | type | default | description |", "|---|---|---|---|"]
    for pname, kind, default, text in TABLES[name]():
        lines.append(f"| `{pname}` | {kind} | {default} | {text.replace('|', '/')} |")
    return "\n".join(lines)


def _block(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- BEGIN params {re.escape(name)} -->\n)(.*?)(<!-- END params {re.escape(name)} -->)",
                      re.DOTALL)


def update(text: str) -> str:
    """``text`` (docs/parameters.md) with every marked table regenerated; a missing marker is an error (ValueError)."""
    for name in TABLES:
        pattern = _block(name)
        if pattern.search(text) is None:
            raise ValueError(f"parameters.md: no '<!-- BEGIN params {name} -->' ... '<!-- END params {name} -->' block")
        m = pattern.search(text)
        assert m is not None
        text = text[:m.start(2)] + render(name) + "\n" + text[m.end(2):]
    return text
