"""Mock PX4 vehicle node: a SITL-like quadrotor on MAVLink, plus the motion-capture system that sees it.

One process per vehicle id k. It behaves like PX4 SITL instance k-1 on the offboard/API link (system id k, binds UDP
127.0.0.1:14580+k-1+offset, sends to 14540+k-1+offset, then to whoever spoke first; docs/px4.md section 11)
and publishes the vehicle's pose and twist as a motion-capture arena would (REP 103 ENU/FLU, frame "world").
It is :mod:`~bpe_quadrotor_ros.mock.fleet_node` with one vehicle: the same per-vehicle core
(:class:`~bpe_quadrotor_ros.mock.vehicle_core.MockVehicleCore`) and the same executor-less deadline loop; only the
parameters differ (``id``, and this vehicle's ``initial_position`` / ``initial_yaw_deg``).

Topics out:
    ``/vehicle{id}/mocap/pose``  geometry_msgs/PoseStamped   position ENU [m], orientation FLU->ENU, SENSOR_QOS
    ``/vehicle{id}/mocap/twist`` geometry_msgs/TwistStamped  linear ENU [m/s], angular FLU body [rad/s], SENSOR_QOS
    ``/vehicle{id}/bearing/vehicle{j}`` geometry_msgs/Vector3Stamped  with the experiment's ``cameras``: the other
        vehicles' positions come from their motion capture (``/vehicle{j}/mocap/pose``, the arena's view of them)

Run: ``python -m bpe_quadrotor_ros.mock.vehicle_node --ros-args -p id:=1`` (installed as ``mock_vehicle``).
SIGINT / SIGTERM end it cleanly with exit code 0. Parameters: see :data:`PARAMETERS`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence

from rclpy.node import Node

from bpe_quadrotor_ros.mock.cameras import camera_plan
from bpe_quadrotor_ros.mock.fleet_node import (
    COMMON_PARAMETERS,
    MockFleetNode,
    MockFleetParams,
    check_fault_ids,
    config_entries,
    load_experiment,
    read_common,
    run_node,
    vehicle_spec,
)
from bpe_quadrotor_ros.ros.lifecycle import peek_id
from bpe_quadrotor_ros.ros.param_schema import UNSET, Param, Schema, fill, within


def _schema() -> Schema:
    """``id``, the shared parameters, and this vehicle's start pose after ``wind`` (the order of the docs)."""
    common = COMMON_PARAMETERS.params
    after = common.index(COMMON_PARAMETERS["wind"]) + 1
    return Schema("mock_vehicle", "one mock PX4 vehicle on MAVLink, and the motion capture that sees it", (
        Param("id", "int", 0, "vehicle id k (PX4 SITL instance k-1, MAVLink system id k); required",
              range=within(1, 254)),
        *common[:after],
        Param("initial_position", "float[]", UNSET, "start position [x, y] on the floor; unset: from config_file "
              "(the agent's spawn, else its desired x, y at t = 0), else [0, 0]", unit="m, NED", length=2),
        Param("initial_yaw_deg", "float", math.nan, "start heading; NaN: the agent's yaw_deg from config_file, "
              "else 0", unit="deg, NED", finite=False),
        *common[after:],
    ))


PARAMETERS = _schema()


def read_parameters(node: Node) -> MockFleetParams:
    """Declare every parameter (with descriptors), read them once, validate, and merge the experiment YAML.

    Returns:
        The parameters of a fleet of this one vehicle.

    Raises:
        ConfigError: a missing/bad value, an unknown ``-p`` override, or a bad config file.
    """
    values = PARAMETERS.read(node)
    vid = int(values["id"])
    c = read_common(values)
    cfg = load_experiment(c.config_file) if c.config_file else None
    entry = config_entries(cfg, [vid])[vid] if cfg is not None else None
    ip: list[float] | None = values["initial_position"]
    xy = None if ip is None else (float(ip[0]), float(ip[1]))
    spec = vehicle_spec(c, vid, entry, xy, float(values["initial_yaw_deg"]))
    check_fault_ids(c, [vid])
    return fill(MockFleetParams, values, loop_hz=c.loop_hz, vehicles=(spec,), signing_key=c.signing_key,
                cameras=camera_plan(cfg, [vid], c.seed))


class MockVehicleNode(MockFleetNode):
    """The fleet node with one vehicle, read from mock_vehicle's parameters; logs untagged (the name says it)."""

    def __init__(self, node_name: str = "mock_vehicle") -> None:
        super().__init__(node_name, read_parameters, tag_logs=False)


def run(args: Sequence[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; returns the exit code (0 on a signal, 2 on a bad configuration)."""

    def make(argv: list[str]) -> MockFleetNode:
        vid = peek_id(argv)
        return MockVehicleNode(f"mock_vehicle_{vid}" if vid.isdigit() else "mock_vehicle")

    return run_node(args, "mock_vehicle", make, PARAMETERS)


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point (``mock_vehicle``)."""
    sys.exit(run(args))


if __name__ == "__main__":
    main()
