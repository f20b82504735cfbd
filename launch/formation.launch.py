"""Start a whole formation on a real ROS 2 install: ``ros2 launch bpe_quadrotor_ros formation.launch.py``.

Arguments (``name:=value``):
    config       experiment YAML path or shipped name (default ``paper_flight``)
    duration     formation phase length [s] (default: the config's mission.duration_s)
    port_offset  MAVLink UDP port offset added to the SITL ports (default 0: plain PX4 SITL)
    domain_id    ROS_DOMAIN_ID of every node (default: inherited from the environment, else 0)
    mock         ``true`` starts mock vehicles; ``false`` for PX4 SITL / real vehicles (default true)
    layout       ``fleet``: one mock_fleet and one formation process (default); ``per-vehicle``: a process per node
    formation_processes  fleet layout: the controllers in this many formation processes (default 1)

The set of nodes and their parameters come from ``bpe_quadrotor_ros.flight.launch_plan.plan_formation``, the same
function ``scripts/fly`` uses, so both start the same flight.
"""

from __future__ import annotations  # noqa: I001 (ruff takes the repo's launch/ folder for the launch package)

import os
import tempfile
from typing import Any

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable, UnsetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import DDS_OVERRIDDEN, PACKAGE, plan_formation


def _int_arg(context: Any, name: str) -> int:
    value = LaunchConfiguration(name).perform(context)
    try:
        return int(value)
    except ValueError:
        raise ConfigError(f"{name}:= must be an integer, got {value!r}") from None


def _setup(context: Any, *args: Any, **kwargs: Any) -> list[Any]:
    """Resolve the launch arguments, plan the flight, and return its actions."""
    path = resolve_config(LaunchConfiguration("config").perform(context))
    duration = LaunchConfiguration("duration").perform(context)
    domain = LaunchConfiguration("domain_id").perform(context)
    plan = plan_formation(
        load_config(path),
        str(path),
        domain_id=int(domain) if domain else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0),
        port_offset=_int_arg(context, "port_offset"),
        duration_s=float(duration) if duration else None,
        mock_vehicles=LaunchConfiguration("mock").perform(context).lower() in ("true", "1", "yes"),
        layout=LaunchConfiguration("layout").perform(context),
        formation_processes=_int_arg(context, "formation_processes"),
    )
    # The DDS variables the plan does not set are dropped, as fly drops them (launch_plan.flight_environment).
    actions: list[Any] = [UnsetEnvironmentVariable(name=k) for k in DDS_OVERRIDDEN if k not in dict(plan.env)]
    actions += [SetEnvironmentVariable(name=k, value=v) for k, v in plan.env]
    for p in plan.processes:
        params: list[Any] = [p.parameter_dict()]
        if p.node_parameters:  # per-node sections of a process hosting several nodes
            fd, path_ = tempfile.mkstemp(prefix=f"{p.name}_", suffix=".yaml")
            with os.fdopen(fd, "w") as f:
                f.write(p.params_file_text())
            params.append(path_)
        # A name remaps every node of the process (__node:=): only for a process of one node.
        named: dict[str, Any] = {} if p.hosts_several_nodes else {"name": p.name}
        if p.remaps:  # e.g. formation:__node:=formation_2 (only that node of the process)
            named["ros_arguments"] = [x for source, target in p.remaps for x in ("-r", f"{source}:={target}")]
        actions.append(Node(package=PACKAGE, executable=p.executable, parameters=params, output="screen", **named))
    return actions


def generate_launch_description() -> Any:
    """Launch description: the arguments above and one OpaqueFunction that plans the flight."""
    return LaunchDescription([
        DeclareLaunchArgument("config", default_value="paper_flight", description="experiment YAML or name"),
        DeclareLaunchArgument("duration", default_value="", description="formation phase [s]; empty: config"),
        DeclareLaunchArgument("port_offset", default_value="0", description="MAVLink UDP port offset"),
        DeclareLaunchArgument("domain_id", default_value="", description="ROS_DOMAIN_ID; empty: environment"),
        DeclareLaunchArgument("mock", default_value="true", description="start mock vehicles (false: PX4)"),
        DeclareLaunchArgument("layout", default_value="fleet", description="fleet or per-vehicle"),
        DeclareLaunchArgument("formation_processes", default_value="1",
                              description="fleet layout: the controllers in this many formation processes"),
        OpaqueFunction(function=_setup),
    ])
