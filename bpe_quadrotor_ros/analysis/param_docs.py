"""The docs' parameter tables, generated from the nodes' parameter schemas (never copied by hand).

Each node kind has one :class:`~bpe_quadrotor_ros.ros.param_schema.Schema` (``ros.params.PARAMETERS`` for the
follower and leader, ``nodes.formation.PARAMETERS`` for the formation host, the mocks' ``PARAMETERS``), and every
table is rendered the same way from its rows (name, type, unit, default, range, description, settable), the rows
``--help`` prints too. :func:`render` turns one into Markdown, and :func:`update` replaces the text between
``<!-- BEGIN params NAME -->`` and ``<!-- END params NAME -->``. ``scripts/readme_tables`` rewrites docs/parameters.md;
``test/test_readme_tables.py`` fails when the document and the code disagree.
"""

from __future__ import annotations

import re
from collections.abc import Callable

from bpe_quadrotor_ros.ros.param_schema import ROW_HEADER, Row


def agent_rows() -> list[Row]:
    """Rows of the follower/leader table (``ros.params.PARAMETERS``)."""
    from bpe_quadrotor_ros.ros.params import PARAMETERS

    return PARAMETERS.rows()


def _mock_vehicle() -> list[Row]:
    from bpe_quadrotor_ros.mock.vehicle_node import PARAMETERS

    return PARAMETERS.rows()


def _mock_fleet() -> list[Row]:
    from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS

    return PARAMETERS.rows()


def _formation() -> list[Row]:
    from bpe_quadrotor_ros.nodes.formation import PARAMETERS

    return PARAMETERS.rows()


def _preflight() -> list[Row]:
    from bpe_quadrotor_ros.nodes.preflight import PARAMETERS

    return PARAMETERS.rows()


TABLES: dict[str, Callable[[], list[Row]]] = {
    "follower": agent_rows, "mock_vehicle": _mock_vehicle, "mock_fleet": _mock_fleet, "formation": _formation,
    "preflight": _preflight,
}


def render(name: str) -> str:
    """The Markdown table of node ``name`` (a key of :data:`TABLES`)."""
    lines = ["| " + " | ".join(ROW_HEADER) + " |", "|" + "---|" * len(ROW_HEADER)]
    for pname, *cells in TABLES[name]():
        lines.append(f"| `{pname}` | " + " | ".join(c.replace("|", "/") for c in cells) + " |")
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
