"""Parameter schema of the follower/leader nodes: the schema itself, declaration from the experiment file,
validation of start-up values and of in-flight gain updates (in-process rclpy, no communication)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.params import GAIN_NAMES, Gains
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.ros.param_schema import FromConfig
from bpe_quadrotor_ros.ros.params import PARAMETERS, NodeParams, expand, read_params, updated_gains

pytestmark = pytest.mark.ros

CFG = load_config(resolve_config("paper_flight"))


@pytest.fixture
def ctx(ros_domain: int) -> Iterator[Context]:
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    yield context
    rclpy.try_shutdown(context=context)


def node_with(ctx: Context, **overrides: object) -> Node:
    return Node("params_test", context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_table_is_complete_and_only_gains_are_dynamic() -> None:
    for spec in PARAMETERS:
        assert spec.description and spec.descriptor().name == spec.name
        assert spec.descriptor().read_only == (spec.name not in GAIN_NAMES), spec.name
    required = {"id", "config_file", "mavlink_port_offset", "mavlink_endpoint", "duration_s", "bearing_source"}
    assert required <= set(PARAMETERS.names)


def test_the_gains_are_the_fields_of_gains() -> None:
    # One parameter per field, in field order, default from the agent's gains in the file, bound from the field.
    gains = [p for p in PARAMETERS if p.settable]
    assert tuple(p.name for p in gains) == GAIN_NAMES == tuple(f.name for f in dataclasses.fields(Gains))
    assert all(p.default == FromConfig(f"agents[id].gains.{p.name}") for p in gains)
    assert [p.range.text() for p in gains if p.range] == ["> 0", "> 0", "> 0", ">= 0", ">= 0"]


def test_every_parameter_reaches_the_record() -> None:
    # NodeParams is built from the schema by field name: each parameter is a field, except id (vehicle_id) and
    # the gains (one Gains record).
    fields = {f.name for f in dataclasses.fields(NodeParams)}
    assert set(PARAMETERS.names) - fields == {"id", *GAIN_NAMES}
    assert fields - set(PARAMETERS.names) == {"vehicle_id", "gains", "signing_key"}


def test_defaults_come_from_the_experiment_file(ctx: Context) -> None:
    node = node_with(ctx, id=3)
    params, cfg = read_params(node, "follower")
    assert params.vehicle_id == 3 and cfg.source == CFG.source
    assert params.gains == CFG.agent(3).gains
    assert params.duration_s == CFG.mission.duration_s
    assert params.staleness_s == CFG.safety.staleness_s
    assert params.control_hz == CFG.rates.control_hz
    assert params.mavlink_endpoint == "udpin:127.0.0.1:14542"  # PX4 SITL convention for vehicle 3
    assert node.get_parameter("kp").value == CFG.agent(3).gains.kp
    assert not params.velocity_broadcast  # no cameras: nobody reads the broadcast
    node.destroy_node()


def test_the_velocity_broadcast_follows_the_cameras(ctx: Context) -> None:
    # On by default exactly when the file has cameras: a follower on their bearings takes its neighbours'
    # velocities from it (also one switched to them by its bearing_source parameter).
    camera = node_with(ctx, id=2, config_file="paper_flight_camera")
    params, cfg = read_params(camera, "follower")
    assert cfg.bearing_source == "topic" and params.velocity_broadcast
    camera.destroy_node()
    forced = node_with(ctx, id=2, velocity_broadcast=True)
    assert read_params(forced, "follower")[0].velocity_broadcast
    forced.destroy_node()


def test_overrides_win_and_offset_moves_the_endpoint(ctx: Context) -> None:
    node = node_with(ctx, id=2, kp=3.0, duration_s=7.5, mavlink_port_offset=3300)
    params, _ = read_params(node, "follower")
    assert params.gains.kp == 3.0 and params.gains.kd == CFG.agent(2).gains.kd
    assert params.duration_s == 7.5
    assert params.mavlink_endpoint == "udpin:127.0.0.1:17841"
    node.destroy_node()


def test_leader_id_defaults_to_the_files_leader(ctx: Context) -> None:
    node = node_with(ctx)
    params, _ = read_params(node, "leader")
    assert params.vehicle_id == CFG.leader.id
    node.destroy_node()


@pytest.mark.parametrize(
    ("role", "overrides", "match"),
    [
        ("follower", {"id": 9}, r"paper_flight\.yaml: parameter id: no agent with id 9"),
        ("follower", {}, r"no agent with id 0.*-p id:="),
        ("follower", {"id": 1}, r"agent 1 is a leader, not a follower"),
        ("leader", {"id": 2}, r"agent 2 is a follower, not a leader"),
        ("follower", {"id": 2, "kp": -1.0}, r"kp: must be > 0"),
        ("follower", {"id": 2, "kp": 1}, r"parameter kp: must be a float"),
        ("follower", {"id": 2, "kpp": 1.0}, r"unknown parameter\(s\) kpp"),
        ("follower", {"id": 2, "bearing_source": "camera"}, r"bearing_source: must be one of"),
        ("follower", {"id": 2, "pose_topic": "/mocap/pose"}, r"pose_topic: pattern must contain \{id\}"),
        ("follower", {"id": 2, "staleness_s": 0.0}, r"parameter staleness_s: must be > 0, got 0\.0"),
        ("follower", {"id": 2, "control_hz": float("inf")}, r"parameter control_hz: must be finite, got inf"),
        ("follower", {"id": 2, "mavlink_port_offset": -5}, r"parameter mavlink_port_offset: must be >= 0, got -5"),
        ("follower", {"id": 2, "bearing_topic": "/b/{id}"}, r"bearing_topic: pattern must contain \{j\}"),
        ("follower", {"id": 2, "config_file": "no_such_experiment"}, r"no_such_experiment"),
    ],
)
def test_bad_start_up_values_are_refused_with_a_reason(
    ctx: Context, role: str, overrides: dict[str, object], match: str
) -> None:
    node = node_with(ctx, **overrides)
    with pytest.raises(ConfigError, match=match):
        read_params(node, role)
    node.destroy_node()


def test_gain_updates_use_the_start_up_rules() -> None:
    g = Gains(kp=5.5, kd=5.2, n=5.0, ko=0.4)
    assert updated_gains(g, [Parameter("kd", value=4.0)], "node") == Gains(kp=5.5, kd=4.0, n=5.0, ko=0.4)
    with pytest.raises(ConfigError, match=r"^node: parameter n: must be > 0, got 0\.0$"):
        updated_gains(g, [Parameter("n", value=0.0)], "node")
    with pytest.raises(ConfigError, match=r"^node: parameter ko: must be >= 0, got -0\.1$"):
        updated_gains(g, [Parameter("ko", value=-0.1)], "node")
    with pytest.raises(ConfigError, match=r"parameter kp: must be a float, got 'fast' \(a string\)"):
        updated_gains(g, [Parameter("kp", value="fast")], "node")
    with pytest.raises(ConfigError, match=r"parameter kp: must be finite, got nan"):
        updated_gains(g, [Parameter("kp", value=float("nan"))], "node")
    # unrelated names pass through untouched (rclpy refuses read-only ones itself)
    assert updated_gains(g, [Parameter("duration_s", value=3.0)], "node") == g


def test_expand_patterns() -> None:
    assert expand("/vehicle{id}/bearing/vehicle{j}", 3, 1) == "/vehicle3/bearing/vehicle1"
    assert expand("/vehicle{id}/state", 2) == "/vehicle2/state"
