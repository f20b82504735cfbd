"""launch_plan: which processes a flight starts, their parameters and isolation (pure, no ROS). The domain ids and
port offsets here are values in plans: nothing joins or binds them."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any, ClassVar

import pytest
from fakes import FakeAgent, FakeConfig, fake_config, load_script

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import DDS_MAX_PROCESSES, MOCK_HOME_AMSL_M, format_param, plan_formation

pytestmark = pytest.mark.unit


def plan_pv(*args: Any, **kwargs: Any) -> Any:
    """The per-vehicle layout: one process per node."""
    return plan_formation(*args, layout="per-vehicle", **kwargs)

REPO = Path(__file__).resolve().parents[1]


def _config(n: int = 3) -> FakeConfig:
    return fake_config(n)


def test_processes_order_names_and_kinds() -> None:
    plan = plan_pv(_config(3), "/x/paper.yaml", domain_id=81, port_offset=4100)
    assert [p.name for p in plan.processes] == [
        "mock_vehicle_1", "mock_vehicle_2", "mock_vehicle_3", "leader_1", "follower_2", "follower_3",
    ]
    assert [p.executable for p in plan.controllers] == ["leader", "follower", "follower"]
    assert plan.vehicle_ids == (1, 2, 3)
    assert all(p.kind == "mock" for p in plan.mocks)
    assert plan.process("follower_3").module == "bpe_quadrotor_ros.nodes.follower"
    with pytest.raises(KeyError):
        plan.process("follower_4")


def test_parameters_duration_offset_initial_position() -> None:
    plan = plan_pv(_config(3), "/x/paper.yaml", domain_id=81, port_offset=4100, duration_s=12)
    f3 = plan.process("follower_3").parameter_dict()
    assert f3 == {"id": 3, "config_file": "/x/paper.yaml", "mavlink_port_offset": 4100, "duration_s": 12.0,
                  "home_amsl_m": MOCK_HOME_AMSL_M}
    assert isinstance(f3["duration_s"], float)
    m2 = plan.process("mock_vehicle_2").parameter_dict()
    assert m2["initial_position"] == [2.0, -2.0]  # x, y of p_2*(0), NED
    assert m2["mocap_hz"] == 50.0  # the experiment's rates.mocap_hz
    assert m2["mavlink_port_offset"] == 4100
    # Default duration from the config's mission.
    assert plan_pv(_config(2), "c.yaml", domain_id=0).process("leader_1").parameter_dict()["duration_s"] == 120.0


def test_command_line_keeps_types() -> None:
    plan = plan_pv(_config(2), "/x/p.yaml", domain_id=82, port_offset=4200, duration_s=5.0)
    cmd = plan.process("mock_vehicle_2").command("/usr/bin/python3")
    assert cmd[:4] == ("/usr/bin/python3", "-m", "bpe_quadrotor_ros.mock.vehicle_node", "--ros-args")
    assert "id:=2" in cmd and "mavlink_port_offset:=4200" in cmd and "initial_position:=[2.0, -2.0]" in cmd
    assert "duration_s:=5.0" in plan.process("leader_1").command("py")
    assert format_param(True) == "true" and format_param(3) == "3" and format_param(3.0) == "3.0"
    assert format_param("true") == "'true'" and format_param("12") == "'12'" and format_param("a/b.yaml") == "a/b.yaml"
    assert format_param([1, 2]) == "[1, 2]"
    with pytest.raises(ConfigError):
        format_param(float("nan"))


def test_isolation_environment() -> None:
    plan = plan_pv(_config(2), "c.yaml", domain_id=83, port_offset=4300)
    env = plan.environment({"ROS_DOMAIN_ID": "0", "HOME": "/h"})
    assert env["ROS_DOMAIN_ID"] == "83"
    # No shared memory (a killed process cannot hang the others): the profile, read under SYSTEM_DEFAULT.
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()
    assert env["HOME"] == "/h"


def test_overrides_and_no_mocks() -> None:
    plan = plan_pv(
        _config(3), "c.yaml", domain_id=84, mock_parameters={2: {"mocap_hz": 120.0}},
        controller_parameters={3: {"duration_s": 1.0}},
    )
    assert plan.process("mock_vehicle_2").parameter_dict()["mocap_hz"] == 120.0
    assert plan.process("mock_vehicle_1").parameter_dict()["mocap_hz"] == 50.0  # the experiment's rate
    assert plan.process("follower_3").parameter_dict()["duration_s"] == 1.0
    real = plan_pv(_config(3), "c.yaml", domain_id=84, mock_vehicles=False)
    assert real.mocks == () and len(real.controllers) == 3
    assert "home_amsl_m" not in real.process("leader_1").parameter_dict()  # real PX4: the node's own setting


def test_mock_home_altitude_matches_the_mock() -> None:
    """Take-off param7 is AMSL: the controllers must use the mock's floor altitude, or the mock never climbs."""
    from bpe_quadrotor_ros.mock.px4_params import Px4Params

    assert Px4Params().origin_alt_m == MOCK_HOME_AMSL_M


@pytest.mark.parametrize(
    "kwargs",
    [
        {"domain_id": 102}, {"domain_id": -1}, {"domain_id": 80, "port_offset": -5},
        {"domain_id": 80, "duration_s": 0.0}, {"domain_id": 80, "duration_s": float("inf")},
        {"domain_id": 80, "mock_parameters": {7: {"x": 1}}},
    ],
)
def test_bad_arguments_raise(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        plan_formation(_config(3), "c.yaml", **kwargs)


def test_bad_agent_list_raises() -> None:
    cfg = _config(3)
    with pytest.raises(ConfigError, match="ids"):
        plan_formation(FakeConfig(cfg.agents[1:], cfg.trajectory), "c.yaml", domain_id=80)
    two_leaders = (FakeAgent(1, "leader"), FakeAgent(2, "leader"))
    with pytest.raises(ConfigError, match="leader"):
        plan_formation(FakeConfig(two_leaders, cfg.trajectory), "c.yaml", domain_id=80)


class _Recorder:
    """Stands in for a launch class: keeps its constructor arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration(_Recorder):
    values: ClassVar[dict[str, str]] = {}

    def perform(self, context: Any) -> str:
        return self.values[self.args[0]]


def _stub_launch(monkeypatch: pytest.MonkeyPatch) -> None:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = _Recorder  # type: ignore[attr-defined]
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = _Recorder  # type: ignore[attr-defined]
    actions.OpaqueFunction = _Recorder  # type: ignore[attr-defined]
    actions.SetEnvironmentVariable = _Recorder  # type: ignore[attr-defined]
    actions.UnsetEnvironmentVariable = _Recorder  # type: ignore[attr-defined]
    subs = types.ModuleType("launch.substitutions")
    subs.LaunchConfiguration = _LaunchConfiguration  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Recorder  # type: ignore[attr-defined]
    for name, mod in {
        "launch": launch, "launch.actions": actions, "launch.substitutions": subs,
        "launch_ros": launch_ros, "launch_ros.actions": ros_actions,
    }.items():
        monkeypatch.setitem(sys.modules, name, mod)


def test_launch_file_starts_the_planned_nodes(monkeypatch: pytest.MonkeyPatch) -> None:
    """launch/formation.launch.py with a stub ``launch``: its nodes are exactly the plan's, same parameters."""
    pytest.importorskip("bpe_quadrotor_ros.config.yaml_loader")
    _stub_launch(monkeypatch)
    mod = load_script(REPO / "launch" / "formation.launch.py", "formation_launch")
    desc = mod.generate_launch_description()
    entities = desc.args[0]
    declared = {e.args[0] for e in entities if isinstance(e, _Recorder) and "default_value" in e.kwargs}
    assert {"config", "duration", "port_offset", "domain_id", "mock", "layout"} <= declared
    opaque = [e for e in entities if "function" in e.kwargs]
    assert len(opaque) == 1
    _LaunchConfiguration.values = {
        "config": "paper_flight", "duration": "7.5", "port_offset": "4400", "domain_id": "85", "mock": "true",
        "layout": "per-vehicle", "formation_processes": "1",
    }
    actions = opaque[0].kwargs["function"](context=None)
    nodes = [a for a in actions if "executable" in a.kwargs]
    env = {a.kwargs["name"]: a.kwargs["value"] for a in actions if "value" in a.kwargs}
    assert env["ROS_DOMAIN_ID"] == "85" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    unset = {a.kwargs["name"] for a in actions if set(a.kwargs) == {"name"}}
    assert "ROS_LOCALHOST_ONLY" in unset and "FASTRTPS_DEFAULT_PROFILES_FILE" not in unset  # the plan sets the profile
    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config

    path = resolve_config("paper_flight")
    plan = plan_pv(load_config(path), str(path), domain_id=85, port_offset=4400, duration_s=7.5)
    assert [n.kwargs["executable"] for n in nodes] == [p.executable for p in plan.processes]
    assert [n.kwargs["name"] for n in nodes] == [p.name for p in plan.processes]
    assert [n.kwargs["parameters"] for n in nodes] == [[p.parameter_dict()] for p in plan.processes]
    assert all(n.kwargs["package"] == "bpe_quadrotor_ros" for n in nodes)


def test_fleet_layout_is_two_processes_whatever_the_size() -> None:
    plan = plan_formation(_config(5), "/x/p.yaml", domain_id=81, port_offset=4100, duration_s=12.0)
    assert plan.layout == "fleet"
    assert [(p.name, p.executable, p.kind) for p in plan.processes] == [
        ("mock_fleet", "mock_fleet", "mock"), ("formation", "formation", "controller")]
    assert plan.vehicle_ids == (1, 2, 3, 4, 5)
    fleet, formation = plan.processes
    assert fleet.vehicle_ids == formation.vehicle_ids == (1, 2, 3, 4, 5)
    assert fleet.parameter_dict() == {"config_file": "/x/p.yaml", "mavlink_port_offset": 4100,
                                      "ids": [1, 2, 3, 4, 5], "mocap_hz": 50.0}
    assert formation.parameter_dict() == {"config_file": "/x/p.yaml", "mavlink_port_offset": 4100,
                                          "duration_s": 12.0, "home_amsl_m": MOCK_HOME_AMSL_M}
    assert "id" not in formation.parameter_dict()  # the formation host sets each node's id itself
    with pytest.raises(ValueError, match="not one"):
        _ = fleet.vehicle_id


def test_fleet_layout_in_several_formation_processes() -> None:
    # Contiguous blocks of ids, each process and its host node named apart, per-node sections where they fly.
    plan = plan_formation(_config(5), "/x/p.yaml", domain_id=81, port_offset=4100, duration_s=12.0,
                          formation_processes=2, controller_parameters={4: {"kp": 0.5}})
    assert [(p.name, p.vehicle_ids) for p in plan.processes] == [
        ("mock_fleet", (1, 2, 3, 4, 5)), ("formation_1", (1, 2, 3)), ("formation_2", (4, 5))]
    first, second = plan.processes[1:]
    assert first.parameter_dict()["ids"] == [1, 2, 3] and second.parameter_dict()["ids"] == [4, 5]
    assert first.node_parameters == () and second.node_parameters == (("follower_4", (("kp", 0.5),)),)
    assert second.ros_args()[-2:] == ("-r", "formation:__node:=formation_2")
    assert [len(p.vehicle_ids) for p in plan_formation(_config(5), "c.yaml", domain_id=81,
                                                       formation_processes=5).processes[1:]] == [1] * 5
    for bad in (0, 6, True, 1.5):
        with pytest.raises(ConfigError, match="formation_processes"):
            plan_formation(_config(5), "c.yaml", domain_id=81, formation_processes=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="fleet layout"):
        plan_formation(_config(5), "c.yaml", domain_id=81, formation_processes=2, layout="per-vehicle")


def test_a_plan_stays_within_the_dds_profiles_discovery() -> None:
    # The flight profile discovers 62 processes on one host (maxInitialPeersRange): more would fly deaf.
    big = fake_config(70)
    assert len(plan_formation(big, "c.yaml", domain_id=81, formation_processes=61).processes) == DDS_MAX_PROCESSES
    with pytest.raises(ConfigError, match="discovers at most 62"):
        plan_formation(big, "c.yaml", domain_id=81, formation_processes=62)
    with pytest.raises(ConfigError, match="per-vehicle layout"):
        plan_pv(fake_config(32), "c.yaml", domain_id=81)
    assert len(plan_pv(fake_config(31), "c.yaml", domain_id=81).processes) == 62
    assert len(plan_formation(big, "c.yaml", domain_id=81, formation_processes=62, dds="subnet").processes) == 63


def test_fleet_layout_parameters_fleet_wide_and_per_node() -> None:
    plan = plan_formation(_config(3), "c.yaml", domain_id=84,
                          mock_parameters={k: {"mocap_pos_std": 0.002} for k in (1, 2, 3)},
                          controller_parameters={3: {"kp": 0.5, "bearing_source": "topic"}})
    assert plan.process("mock_fleet").parameter_dict()["mocap_pos_std"] == 0.002
    formation = plan.process("formation")
    assert formation.node_parameters == (("follower_3", (("kp", 0.5), ("bearing_source", "topic"))),)
    text = formation.params_file_text()
    assert text == "follower_3:\n  ros__parameters:\n    kp: 0.5\n    bearing_source: topic\n"
    import yaml

    assert yaml.safe_load(text) == {"follower_3": {"ros__parameters": {"kp": 0.5, "bearing_source": "topic"}}}
    cmd = formation.command("py", params_file="/tmp/f.yaml")
    assert cmd[-2:] == ("--params-file", "/tmp/f.yaml")
    with pytest.raises(ConfigError, match="params-file"):
        formation.command("py")
    with pytest.raises(ConfigError, match="per-vehicle"):
        plan_formation(_config(3), "c.yaml", domain_id=84, mock_parameters={2: {"mocap_pos_std": 0.002}})
    with pytest.raises(ConfigError, match="layout"):
        plan_formation(_config(3), "c.yaml", domain_id=84, layout="one-big-process")
    real = plan_formation(_config(3), "c.yaml", domain_id=84, mock_vehicles=False)
    assert [p.name for p in real.processes] == ["formation"]


def test_signing_key_file_reaches_every_mock_and_controller() -> None:
    """fly --signing: one key file for every process (docs/px4.md section 12); the plan holds the path only."""
    for layout in ("fleet", "per-vehicle"):
        plan = plan_formation(_config(3), "c.yaml", domain_id=94, port_offset=5500, layout=layout,
                              signing_key_file="/run/x/mavlink_signing.key")
        for p in plan.processes:
            assert p.parameter_dict()["signing_key_file"] == "/run/x/mavlink_signing.key", (layout, p.name)
    assert "signing_key_file" not in plan_formation(_config(2), "c.yaml", domain_id=94).processes[0].parameter_dict()
    with pytest.raises(ConfigError, match="signing_key_file"):
        plan_formation(_config(2), "c.yaml", domain_id=94, signing_key_file="")
