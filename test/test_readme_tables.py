"""docs/parameters.md: its parameter tables are generated from the declarations and must match the code."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpe_quadrotor_ros.analysis.param_docs import TABLES, render, update
from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS as FLEET_PARAMETERS
from bpe_quadrotor_ros.mock.vehicle_node import PARAMETERS as MOCK_PARAMETERS
from bpe_quadrotor_ros.nodes.formation import PARAMETERS as HOST_PARAMETERS
from bpe_quadrotor_ros.nodes.preflight import PARAMETERS as PREFLIGHT_PARAMETERS
from bpe_quadrotor_ros.ros.params import PARAMETERS as AGENT_PARAMETERS

pytestmark = pytest.mark.unit

PARAMETERS_DOC = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"


def test_readme_tables_match_the_declarations() -> None:
    text = PARAMETERS_DOC.read_text()
    assert update(text) == text, "docs/parameters.md: parameter tables are out of date: run scripts/readme_tables"


@pytest.mark.parametrize(("name", "declared"), [
    ("follower", list(AGENT_PARAMETERS.names)), ("mock_vehicle", list(MOCK_PARAMETERS.names)),
    ("mock_fleet", list(FLEET_PARAMETERS.names)), ("formation", list(HOST_PARAMETERS.names)),
    ("preflight", list(PREFLIGHT_PARAMETERS.names)),
])
def test_every_declared_parameter_has_its_row(name: str, declared: list[str]) -> None:
    rows = [line.split("|")[1].strip().strip("`") for line in render(name).splitlines()[2:]]
    assert rows == declared


def test_a_stale_table_is_caught() -> None:
    text = PARAMETERS_DOC.read_text()
    stale = text.replace("| `physics_hz` | float | Hz | `250.0` |", "| `physics_hz` | float | Hz | `200.0` |", 1)
    assert stale != text and update(stale) == text
    with pytest.raises(ValueError, match="mock_fleet"):
        update(text.replace("<!-- BEGIN params mock_fleet -->", ""))
    assert set(TABLES) == {"follower", "formation", "mock_vehicle", "mock_fleet", "preflight"}
