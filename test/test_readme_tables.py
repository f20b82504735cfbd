"""The README's parameter tables are generated from the parameter declarations: they must match the code."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpe_quadrotor_ros.analysis.param_docs import TABLES, render, update
from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS as FLEET_PARAMETERS
from bpe_quadrotor_ros.mock.vehicle_node import PARAMETERS as MOCK_PARAMETERS
from bpe_quadrotor_ros.ros.params import PARAMETERS as AGENT_PARAMETERS

pytestmark = pytest.mark.unit

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tables_match_the_declarations() -> None:
    text = README.read_text()
    assert update(text) == text, "README parameter tables are out of date: run scripts/readme_tables"


@pytest.mark.parametrize(("name", "declared"), [
    ("follower", [p.name for p in AGENT_PARAMETERS]), ("mock_vehicle", list(MOCK_PARAMETERS)),
    ("mock_fleet", list(FLEET_PARAMETERS)), ("formation", ["config_file", "ids"]),
])
def test_every_declared_parameter_has_its_row(name: str, declared: list[str]) -> None:
    rows = [line.split("|")[1].strip().strip("`") for line in render(name).splitlines()[2:]]
    assert rows == declared


def test_a_stale_table_is_caught() -> None:
    text = README.read_text()
    stale = text.replace("| `physics_hz` | float | `250.0` |", "| `physics_hz` | float | `200.0` |", 1)
    assert stale != text and update(stale) == text
    with pytest.raises(ValueError, match="mock_fleet"):
        update(text.replace("<!-- BEGIN params mock_fleet -->", ""))
    assert set(TABLES) == {"follower", "formation", "mock_vehicle", "mock_fleet"}
