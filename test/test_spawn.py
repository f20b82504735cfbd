"""Spawn points (``agents[k].spawn``): validated by the loader, taken by the mocks and the per-vehicle launch plan.

The mock tests build the mock's parameters in-process (an rclpy node with parameter overrides, no spinning): the same
path ``mock_fleet`` and ``mock_vehicle`` take at start-up.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from bpe_quadrotor_ros.config.parse import parse_config
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import MIN_SPAWN_SEPARATION_M
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import plan_formation

PAPER = resolve_config("paper_flight")


def _doc() -> dict:
    return yaml.safe_load(PAPER.read_text())


def _parse(doc: dict):  # noqa: ANN202
    return parse_config(doc, "f.yaml")


def _refused(doc: dict, pattern: str) -> str:
    with pytest.raises(ConfigError, match=pattern) as info:
        _parse(doc)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("f.yaml: ")
    return msg


# ----------------------------------------------------------------------------------------------------------------
# The loader
# ----------------------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_shipped_experiment_has_an_arena_start_inside_the_geofence() -> None:
    cfg = load_config(PAPER)
    spawns = [a.spawn for a in cfg.agents]
    assert all(s is not None for s in spawns)
    lo, hi = cfg.safety.geofence_min, cfg.safety.geofence_max
    for x, y in spawns:  # type: ignore[misc]
        assert lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]
    p0 = cfg.trajectory.sample(0.0)[0]
    # Away from the slots (else the convergence is not flown), and apart from each other.
    for k, s in enumerate(spawns):
        assert math.dist(s, p0[k, :2]) > 1.0  # type: ignore[arg-type]
        assert cfg.start_xy(k + 1) == s
    d = [math.dist(a, b) for m, a in enumerate(spawns) for b in spawns[m + 1:]]  # type: ignore[arg-type]
    assert min(d) >= MIN_SPAWN_SEPARATION_M


@pytest.mark.unit
def test_spawn_parsed_and_without_it_the_start_is_the_slot() -> None:
    doc = _doc()
    doc["agents"][2]["spawn"] = [1.25, -2]  # an int is a number here
    del doc["agents"][1]["spawn"]
    cfg = _parse(doc)
    assert cfg.agents[2].spawn == (1.25, -2.0) and isinstance(cfg.agents[2].spawn[1], float)
    assert cfg.agents[1].spawn is None
    p0 = cfg.trajectory.sample(0.0)[0]
    assert cfg.start_xy(2) == pytest.approx((p0[1, 0], p0[1, 1]))
    assert cfg.start_xy(3) == (1.25, -2.0)


@pytest.mark.unit
def test_configs_without_spawn_are_unchanged() -> None:
    # paper_s2 stacks its slots (several agents above one another): pairs without spawn are never checked.
    for name in ("paper_s1", "paper_s2", "example_custom"):
        cfg = load_config(resolve_config(name))
        assert all(a.spawn is None for a in cfg.agents)
        p0 = cfg.trajectory.sample(0.0)[0]
        for k, a in enumerate(cfg.agents):
            assert cfg.start_xy(a.id) == pytest.approx((p0[k, 0], p0[k, 1]))


@pytest.mark.unit
@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        ([0.0], r"agents\[1\]\.spawn: expected 2 numbers, got 1"),
        ([0.0, 1.0, 2.0], r"agents\[1\]\.spawn: expected 2 numbers, got 3"),
        ("east", r"agents\[1\]\.spawn: expected a list of numbers"),
        ([0.0, float("nan")], r"agents\[1\]\.spawn\[1\]"),
        ([float("inf"), 0.0], r"agents\[1\]\.spawn\[0\]"),
        ([True, 0.0], r"agents\[1\]\.spawn\[0\]"),
    ],
)
def test_bad_spawn_values_name_the_key(value: object, pattern: str) -> None:
    doc = _doc()
    doc["agents"][1]["spawn"] = value
    _refused(doc, pattern)


@pytest.mark.unit
def test_spawn_outside_the_geofence_is_refused() -> None:
    doc = _doc()
    doc["agents"][2]["spawn"] = [1.0, 3.5]  # geofence y in [-3, 3]
    msg = _refused(doc, r"agents\[2\]\.spawn: y = 3\.5 m is outside the geofence")
    assert "[-3, 3]" in msg
    doc["agents"][2]["spawn"] = [-2.01, 0.0]
    _refused(doc, r"agents\[2\]\.spawn: x = -2\.01 m is outside the geofence")
    doc["agents"][2]["spawn"] = [2.0, 3.0]  # on the boundary: inside
    _parse(doc)


@pytest.mark.unit
def test_vehicles_too_close_are_refused() -> None:
    doc = _doc()
    doc["agents"][2]["spawn"] = [0.2, 2.1]  # 0.22 m from the leader's spawn [0, 2]
    msg = _refused(doc, r"agents\[0\]\.spawn: \[0\.0, 2\.0\] is 0\.224 m from agent 3 \(its spawn")
    assert f"at least {MIN_SPAWN_SEPARATION_M:g} m apart" in msg
    doc["agents"][2]["spawn"] = [0.3, 2.0]  # exactly the minimum: allowed
    _parse(doc)
    # A vehicle without spawn stands under its slot: a spawn next to that slot is refused too.
    doc = _doc()
    del doc["agents"][1]["spawn"]  # agent 2 starts under p_2*(0) = (-0.75, 0)
    doc["agents"][2]["spawn"] = [-0.75, 0.1]
    _refused(doc, r"agents\[2\]\.spawn: .* from agent 2 \(its slot at t = 0 \(no spawn\)")
    # A larger safety radius raises the minimum.
    doc = _doc()
    doc["collision"]["r"] = 1.2
    doc["collision"]["eps1"] = 1.5
    _refused(doc, r"is 1\.000 m from agent .* at least 1\.2 m apart")


# ----------------------------------------------------------------------------------------------------------------
# The mocks and the launch plan
# ----------------------------------------------------------------------------------------------------------------
@pytest.fixture()
def ros_context(ros_domain: int) -> Iterator[object]:
    rclpy = pytest.importorskip("rclpy")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _node(ctx: object, name: str, **params: object):  # noqa: ANN202
    import rclpy
    from rclpy.node import Node

    overrides = [rclpy.Parameter(k, value=v) for k, v in params.items()]
    return Node(name, context=ctx, parameter_overrides=overrides, automatically_declare_parameters_from_overrides=False)


def _write(tmp_path: Path, doc: dict) -> str:
    path = tmp_path / "spawned.yaml"
    path.write_text(yaml.safe_dump(doc))
    return str(path)


@pytest.mark.ros
def test_mock_fleet_takes_the_spawn_points(ros_context: object, tmp_path: Path) -> None:
    from bpe_quadrotor_ros.mock.fleet_node import read_fleet_parameters

    doc = _doc()
    del doc["agents"][1]["spawn"]  # agent 2: under its slot
    node = _node(ros_context, "mock_fleet", config_file=_write(tmp_path, doc))
    try:
        prm = read_fleet_parameters(node)
    finally:
        node.destroy_node()
    start = {v.vehicle_id: v.initial_position for v in prm.vehicles}
    p0 = load_config(PAPER).trajectory.sample(0.0)[0]
    assert start[1][:2] == (0.0, 2.0) and start[3][:2] == (1.0, 2.0)
    assert start[2][:2] == pytest.approx((p0[1, 0], p0[1, 1]))
    assert all(v.initial_position[2] == v.model.floor_z for v in prm.vehicles)  # on the floor


@pytest.mark.ros
def test_mock_vehicle_takes_the_spawn_and_an_explicit_position_wins(ros_context: object, tmp_path: Path) -> None:
    from bpe_quadrotor_ros.mock.vehicle_node import read_parameters

    path = _write(tmp_path, _doc())
    node = _node(ros_context, "mock_vehicle_3", id=3, config_file=path)
    try:
        assert read_parameters(node).vehicles[0].initial_position[:2] == (1.0, 2.0)
    finally:
        node.destroy_node()
    node = _node(ros_context, "mock_vehicle_3b", id=3, config_file=path, initial_position=[-1.5, 0.5])
    try:
        assert read_parameters(node).vehicles[0].initial_position[:2] == (-1.5, 0.5)
    finally:
        node.destroy_node()


@pytest.mark.unit
def test_per_vehicle_plan_starts_the_mocks_at_the_spawn_points() -> None:
    cfg = load_config(PAPER)
    plan = plan_formation(cfg, str(PAPER), domain_id=90, port_offset=5000, layout="per-vehicle")  # values only
    for a in cfg.agents:
        assert plan.process(f"mock_vehicle_{a.id}").parameter_dict()["initial_position"] == list(a.spawn)
    doc = _doc()
    for a in doc["agents"]:
        del a["spawn"]
    cfg = _parse(doc)
    plan = plan_formation(cfg, "f.yaml", domain_id=90, port_offset=5000, layout="per-vehicle")
    p0 = np.asarray(cfg.trajectory.sample(0.0)[0])
    assert plan.process("mock_vehicle_3").parameter_dict()["initial_position"] == [p0[2, 0], p0[2, 1]]
