"""One test per shipped ``config/*.yaml``: it loads, validates, fits its geofence and matches the paper."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bpe_quadrotor_ros.config.checks import gain_condition_warnings
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve

pytestmark = pytest.mark.unit

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"  # the source tree's files, not an installed copy
SHIPPED = sorted(CONFIG_DIR.glob("*.yaml"))
INT_KEYS = {"id", "neighbours", "seed"}  # the only keys whose numbers are integers


def _numbers(node: Any, key: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _numbers(v, str(k))
    elif isinstance(node, list):
        for v in node:
            yield from _numbers(v, key)
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        yield key, node


def _load(name: str) -> FormationConfig:
    return load_config(CONFIG_DIR / f"{name}.yaml")


def test_the_three_paper_configs_are_shipped() -> None:
    assert {p.stem for p in SHIPPED} >= {"paper_s1", "paper_s2", "paper_flight"}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_config_loads_and_is_well_formed(path: Path) -> None:
    text = path.read_text()
    assert text.startswith("#"), "each config opens with a comment header"
    header = text.split("\nname:")[0]
    for word in ("Purpose", "Vehicles", "Frames", "Gains"):
        assert word in header, f"header lacks {word}"
    c = load_config(path)
    assert c.name == path.stem
    # rclpy rejects an int for a double parameter: every number but ids, neighbours and seeds is a float.
    ints = [(k, v) for k, v in _numbers(c.raw) if isinstance(v, int) and k not in INT_KEYS]
    assert ints == [], f"write these as floats: {ints}"
    # the desired trajectory starts inside the geofence, and stays inside it for the whole mission
    lo, hi = np.array(c.safety.geofence_min), np.array(c.safety.geofence_max)
    p0 = c.trajectory.sample(0.0)[0]
    assert np.all(p0 > lo) and np.all(p0 < hi)
    p = c.trajectory.sample_many(np.linspace(0.0, c.mission.duration_s, 2001))[0]
    assert np.all(p > lo) and np.all(p < hi)
    assert c.trajectory.ids == tuple(a.id for a in c.agents)


def _topology(c: FormationConfig) -> dict[int, tuple[int, ...]]:
    return {a.id: a.neighbours for a in c.agents}


def test_paper_s1() -> None:
    c = _load("paper_s1")
    assert c.n == 4 and c.leader.id == 1
    assert _topology(c) == {1: (), 2: (1,), 3: (2,), 4: (2, 3)}  # the paper's text (docs/control.md E5)
    for a in c.followers:
        assert (a.gains.kp, a.gains.kd, a.gains.n, a.gains.ko) == (1.9, 3.0, 20.0, 0.0)
    assert all(a.vehicle.mass == 0.42 for a in c.agents)
    assert c.mission.duration_s == 82.0
    np.testing.assert_allclose(c.trajectory.sample(0.0)[0][1], [-1.0, 0.0, 1.0])
    assert gain_condition_warnings(c) == []


def test_paper_s2() -> None:
    c = _load("paper_s2")
    assert c.n == 4
    assert _topology(c) == {1: (), 2: (1,), 3: (2,), 4: (3,)}
    for a in c.followers:
        assert (a.gains.kp, a.gains.kd, a.gains.n, a.gains.ko) == (1.9, 3.0, 20.0, 0.0)
    assert c.mission.duration_s == 80.0
    assert c.trajectory.breakpoints == (40.0,)
    assert gain_condition_warnings(c) == []


def test_paper_flight() -> None:
    c = _load("paper_flight")
    assert c.n == 3
    assert _topology(c) == {1: (), 2: (1,), 3: (1, 2)}
    for a in c.followers:
        assert (a.gains.kp, a.gains.kd, a.gains.ko, a.gains.n) == (5.5, 5.2, 0.4, 5.0)
    assert (c.leader.gains.kp, c.leader.gains.kd) == (2.0, 3.0)
    assert c.collision.r == 0.10 and c.rates.control_hz == 33.0 and c.mission.duration_s == 130.0
    for a in c.agents:
        assert a.vehicle.mass == 0.410
        assert a.vehicle.thrust_curve == ArctanThrustCurve(12.38808, 0.01430, -0.54490, 6.22994)
    # the paper's flight gains violate the sufficient gain condition: warned about, not refused
    assert len(gain_condition_warnings(c)) == 2
    # the geofence contains the whole desired trajectory with at least 0.4 m margin, and the floor (take-off)
    lo, hi = np.array(c.safety.geofence_min), np.array(c.safety.geofence_max)
    p = c.trajectory.sample_many(np.linspace(0.0, 130.0, 5201))[0].reshape(-1, 3)
    assert np.all(p.min(axis=0) - lo >= 0.4) and np.all(hi - p.max(axis=0) >= 0.4)
    assert hi[2] > 0.0
    np.testing.assert_allclose(p.min(axis=0), [-1.5, -1.5, -2.1], atol=1e-3)
    np.testing.assert_allclose(p.max(axis=0), [1.5, 1.5, -0.5], atol=1e-3)


def test_example_custom_composes_building_blocks() -> None:
    c = _load("example_custom")
    assert "scenario" not in c.raw["trajectory"]
    assert _topology(c) == {1: (), 2: (1,), 3: (1, 2)}
    assert c.trajectory.breakpoints == (20.0, 25.0, 30.0, 40.0)
    assert gain_condition_warnings(c) == []
    # the leader's circle closes at 40 s, where it switches to a hover at its start point
    p0 = c.trajectory[1].sample(0.0).p
    np.testing.assert_allclose(c.trajectory[1].sample(40.0 - 1e-9).p, p0, atol=1e-8)
    np.testing.assert_allclose(c.trajectory[1].sample(45.0).v, 0.0)
