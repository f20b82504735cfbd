"""Mock PX4 vehicle node: a SITL-like quadrotor on MAVLink, plus the motion-capture system that sees it.

One process per vehicle id k. It behaves like PX4 SITL instance k-1 on the offboard/API link (system id k, binds UDP
127.0.0.1:14580+k-1+offset, sends to 14540+k-1+offset, then to whoever spoke first; PX4_MAVLINK.md section 11)
and publishes the vehicle's pose and twist as a motion-capture arena would (REP 103 ENU/FLU, frame "world").

Topics out:
    ``/vehicle{id}/mocap/pose``  geometry_msgs/PoseStamped   position ENU [m], orientation FLU->ENU, SENSOR_QOS
    ``/vehicle{id}/mocap/twist`` geometry_msgs/TwistStamped  linear ENU [m/s], angular FLU body [rad/s], SENSOR_QOS

Run: ``python -m bpe_quadrotor_ros.nodes.mock_vehicle --ros-args -p id:=1`` (installed as ``mock_vehicle``).
SIGINT / SIGTERM end it cleanly with exit code 0. Parameters: see :data:`PARAMETERS`.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from bpe_quadrotor_ros import ros_io
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, ThrustCurve
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.autopilot import LogOnce, MockAutopilot, Px4Params, UdpAutopilotEndpoint
from bpe_quadrotor_ros.nodes.lifecycle import StopSignals, peek_id
from bpe_quadrotor_ros.sim.mock_model import DEFAULT_MASS, MockModel, MockModelParams

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2

# name -> (default, description with unit and range). A default of None declares a typed, unset parameter.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "id": (0, "vehicle id k >= 1 (PX4 SITL instance k-1, MAVLink system id k)"),
    "config_file": ("", "experiment YAML (name of a shipped config or a path); '' = default quad at the origin"),
    "mavlink_port_offset": (0, "added to both SITL ports (14580+k-1, 14540+k-1); 0 on a real SITL layout"),
    "physics_hz": (250.0, "physics integration rate [Hz], >= 50; fixed step, independent of the command rate"),
    "loop_hz": (100.0, "rate [Hz] of the node's loop (MAVLink in/out, physics catch-up in fixed steps, mocap), "
                "> 0; raised to mocap_hz if lower. Fewer, larger wake-ups cost less CPU than one per physics step"),
    "mocap_hz": (100.0, "motion-capture publication rate [Hz], > 0"),
    "mocap_pos_std": (0.0, "motion-capture position noise, standard deviation [m], >= 0"),
    "mocap_vel_std": (0.0, "motion-capture velocity noise, standard deviation [m/s], >= 0"),
    "mocap_latency_s": (0.0, "motion-capture latency [s], >= 0 (stamps are capture times)"),
    "mocap_dropout": (0.0, "probability that a motion-capture sample is lost, in [0, 1)"),
    "seed": (0, "seed of the motion-capture noise and dropout"),
    "pose_topic": (ros_io.POSE_TOPIC, "pose topic pattern, '{id}' is replaced by the vehicle id"),
    "twist_topic": (ros_io.TWIST_TOPIC, "twist topic pattern, '{id}' is replaced by the vehicle id"),
    "frame_id": (ros_io.WORLD_FRAME, "frame_id of the motion-capture messages (REP 103 ENU world)"),
    "rate_tau": (0.02, "time constant of the body-rate loop [s], >= 0 (PX4's rate controller)"),
    "thrust_tau": (0.0, "time constant of the thrust (motor) response [s], >= 0"),
    "mass_scale": (1.0, "true mass / nominal mass (robustness tests), > 0"),
    "thrust_scale": (1.0, "true thrust / thrust curve (robustness tests), > 0"),
    "wind": ([0.0, 0.0, 0.0], "constant external force [N, NED] (3 values)"),
    "initial_position": (None, "start position [x, y] [m, NED] on the floor; unset: from config_file, else [0, 0]"),
    "initial_yaw_deg": (math.nan, "start heading [deg, NED]; NaN: the agent's yaw_deg from config_file, else 0"),
    "COM_OF_LOSS_T": (1.0, "PX4 offboard-loss timeout [s], > 0"),
    "offboard_loss_action": ("RTL", "fallback on offboard loss: RTL (headless PX4), HOLD or LAND"),
    "MIS_TAKEOFF_ALT": (2.5, "PX4 takeoff altitude above home [m], > 0"),
    "COM_DISARM_LAND": (2.0, "PX4 auto-disarm delay after landing [s], > 0"),
    "COM_DISARM_PRFLT": (10.0, "PX4 auto-disarm delay if never taken off [s]; <= 0 disables"),
    "RTL_RETURN_ALT": (2.5, "RTL return height above home [m], > 0 (PX4's 60 m default is for outdoors)"),
    "MPC_LAND_SPEED": (0.7, "PX4 landing descent speed [m/s], > 0"),
}
_KINDS = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_DOUBLE_ARRAY}
_RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


@dataclass(frozen=True)
class MockVehicleParams:
    """The node's parameters, read once and validated (see :data:`PARAMETERS` for units)."""

    id: int
    config_file: str
    mavlink_port_offset: int
    physics_hz: float
    loop_hz: float
    mocap_hz: float
    mocap_pos_std: float
    mocap_vel_std: float
    mocap_latency_s: float
    mocap_dropout: float
    seed: int
    pose_topic: str
    twist_topic: str
    frame_id: str
    model: MockModelParams
    px4: Px4Params
    initial_position: tuple[float, float, float]
    initial_yaw: float  # [rad, NED]


def _from_config(path: str, vehicle_id: int) -> tuple[float, ThrustCurve, tuple[float, float] | None, float | None]:
    """(mass [kg], thrust curve, start x, y [m, NED] of the agent's trajectory, yaw [deg]) from the experiment YAML."""
    from bpe_quadrotor_ros.config import load_config, resolve_config  # only needed with a config file

    cfg = load_config(resolve_config(path))
    agent = cfg.agent(vehicle_id)
    ids = [int(a.id) for a in cfg.agents]
    p0 = np.asarray(cfg.trajectory.sample(0.0)[0], dtype=np.float64)
    xy = (float(p0[ids.index(vehicle_id), 0]), float(p0[ids.index(vehicle_id), 1]))
    return float(agent.vehicle.mass), agent.vehicle.thrust_curve, xy, float(agent.yaw_deg)


def read_parameters(node: Node) -> MockVehicleParams:
    """Declare every parameter (with descriptors), read them once, validate, and merge the experiment YAML.

    Raises:
        ConfigError: a missing/bad value, an unknown ``-p`` override, or a bad config file.
    """
    for name, (default, text) in PARAMETERS.items():
        kind = _KINDS[list if default is None else type(default)]
        desc = ParameterDescriptor(description=text, type=kind, read_only=True)
        if default is None:
            node.declare_parameter(name, rclpy.Parameter.Type.DOUBLE_ARRAY, desc)
        else:
            node.declare_parameter(name, default, desc)
    overrides: dict[str, Any] = getattr(node, "_parameter_overrides", {})  # no public accessor in rclpy
    unknown = sorted(n for n in overrides if n not in PARAMETERS and n not in _RCLPY_PARAMETERS
                     and not n.startswith("qos_overrides."))
    if unknown:
        raise ConfigError(f"unknown parameter(s) {unknown}; known: {sorted(PARAMETERS)}")

    def get(name: str) -> Any:
        try:
            return node.get_parameter(name).value
        except ParameterUninitializedException:
            return None

    vid = int(get("id"))
    if vid < 1:
        raise ConfigError(f"id: required, must be >= 1, got {vid}")
    curve: ThrustCurve = ArctanThrustCurve()
    mass, xy, yaw_deg = DEFAULT_MASS, None, None
    cfile = str(get("config_file"))
    if cfile:
        try:
            mass, curve, xy_cfg, yaw_deg = _from_config(cfile, vid)
            xy = xy_cfg
        except BpeError:
            raise
        except (KeyError, ValueError, AttributeError, IndexError) as exc:
            raise ConfigError(f"config_file {cfile}: no usable entry for vehicle {vid} ({exc})") from None
    ip = get("initial_position")
    if ip is not None:
        if len(ip) != 2 or not all(math.isfinite(v) for v in ip):
            raise ConfigError(f"initial_position: expected 2 finite values [x, y] (NED metres), got {list(ip)}")
        xy = (float(ip[0]), float(ip[1]))
    yaw_p = float(get("initial_yaw_deg"))
    yaw = math.radians(yaw_p if math.isfinite(yaw_p) else (yaw_deg or 0.0))
    wind = [float(v) for v in get("wind")]
    if len(wind) != 3:
        raise ConfigError(f"wind: expected 3 values [N, NED], got {wind}")
    floats = {n: float(get(n)) for n in ("physics_hz", "loop_hz", "mocap_hz", "mocap_pos_std", "mocap_vel_std",
                                          "mocap_latency_s", "mocap_dropout")}
    if not floats["physics_hz"] >= 50.0 or not floats["mocap_hz"] > 0.0 or not floats["loop_hz"] > 0.0:
        raise ConfigError(f"physics_hz >= 50, loop_hz > 0 and mocap_hz > 0 required, got {floats}")
    if not all(math.isfinite(v) and v >= 0.0 for v in floats.values()) or not floats["mocap_dropout"] < 1.0:
        raise ConfigError(f"mocap noise/latency must be finite and >= 0, dropout in [0, 1): {floats}")
    try:
        model = MockModelParams(mass=mass, thrust_curve=curve, mass_scale=float(get("mass_scale")),
                                thrust_scale=float(get("thrust_scale")), rate_tau=float(get("rate_tau")),
                                thrust_tau=float(get("thrust_tau")), wind=(wind[0], wind[1], wind[2]))
        px4_params = Px4Params(**{n: get(n) for n in ("COM_OF_LOSS_T", "offboard_loss_action", "MIS_TAKEOFF_ALT",
                                                       "COM_DISARM_LAND", "COM_DISARM_PRFLT", "RTL_RETURN_ALT",
                                                       "MPC_LAND_SPEED")})
    except ValueError as exc:  # InputError / ConfigError name the parameter
        raise ConfigError(f"parameter: {exc}") from None
    x, y = xy if xy is not None else (0.0, 0.0)
    return MockVehicleParams(
        id=vid, config_file=cfile, mavlink_port_offset=int(get("mavlink_port_offset")),
        physics_hz=floats["physics_hz"], loop_hz=max(floats["loop_hz"], floats["mocap_hz"]),
        mocap_hz=floats["mocap_hz"], mocap_pos_std=floats["mocap_pos_std"],
        mocap_vel_std=floats["mocap_vel_std"], mocap_latency_s=floats["mocap_latency_s"],
        mocap_dropout=floats["mocap_dropout"], seed=int(get("seed")), pose_topic=str(get("pose_topic")),
        twist_topic=str(get("twist_topic")), frame_id=str(get("frame_id")), model=model, px4=px4_params,
        initial_position=(x, y, model.floor_z), initial_yaw=yaw,
    )


class MockVehicleNode(Node):
    """Thin node: physics, MAVLink and motion capture in one timer (SingleThreadedExecutor)."""

    def __init__(self, node_name: str = "mock_vehicle") -> None:
        super().__init__(node_name)
        self.params = prm = read_parameters(self)
        self.log = LogOnce(self.get_logger().warning)
        now = time.monotonic()
        self.model = MockModel(prm.model, np.array(prm.initial_position), prm.initial_yaw, dt=1.0 / prm.physics_hz,
                               t0=now)
        self.autopilot = MockAutopilot(px4.system_id_for(prm.id), prm.px4, self.model, boot_time=now, log=self.log)
        ap_port, cl_port = px4.sitl_ports(prm.id, prm.mavlink_port_offset)
        self.endpoint = UdpAutopilotEndpoint(ap_port, cl_port, log=self.log)
        self._pose_pub = self.create_publisher(PoseStamped, ros_io.topic_for(prm.pose_topic, prm.id),
                                               ros_io.SENSOR_QOS)
        self._twist_pub = self.create_publisher(TwistStamped, ros_io.topic_for(prm.twist_topic, prm.id),
                                                ros_io.SENSOR_QOS)
        self._rng = np.random.default_rng(prm.seed)
        self._mocap_queue: deque[tuple[float, Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque()
        self.stats = {"steps": 0, "skipped_s": 0.0, "mocap": 0, "dropped": 0, "start": now}
        # One timer: physics, MAVLink and motion capture share it, so that under CPU load the executor cannot
        # starve one of them (a second, always-late timer loses to the first in rclpy's wait set).
        self._mocap_period = 1.0 / prm.mocap_hz
        self._next_mocap = now
        self.create_timer(1.0 / prm.loop_hz, self._on_physics)
        self.get_logger().info(
            f"mock PX4 vehicle {prm.id}: sysid {prm.id}, UDP 127.0.0.1:{ap_port} -> {cl_port}, "
            f"start {prm.initial_position} m NED, mass {prm.model.mass:g} kg x{prm.model.mass_scale:g}, "
            f"physics {prm.physics_hz:g} Hz (loop {prm.loop_hz:g} Hz), mocap {prm.mocap_hz:g} Hz on "
            f"{ros_io.topic_for(prm.pose_topic, prm.id)}")

    def _on_physics(self) -> None:
        now = time.monotonic()
        ap = self.autopilot
        out = []
        for msg in self.endpoint.receive():
            out.extend(ap.handle(msg, now))
        out.extend(ap.tick(now))
        self.endpoint.send(ap.pack(out))
        for text in ap.events:
            self.get_logger().info(text)
        ap.events.clear()
        steps, skipped, clamps = self.model.advance_to(now, ap.setpoint(now))
        self.stats["steps"] += steps
        if skipped > 0.0:
            self.stats["skipped_s"] += skipped
            self.log("physics fell behind real time; skipped time", f"{skipped:.3f} s")
        for c in clamps:
            self.log(c, f"at {self.model.p.round(2).tolist()} m NED")
        if now >= self._next_mocap:
            self._next_mocap += self._mocap_period
            if self._next_mocap < now:  # fell behind: no burst, keep the rate from here
                self._next_mocap = now + self._mocap_period
            self._on_mocap()

    def _on_mocap(self) -> None:
        prm = self.params
        stamp = self.get_clock().now()
        capture = time.monotonic()
        m = self.model
        if prm.mocap_dropout > 0.0 and self._rng.random() < prm.mocap_dropout:
            self.stats["dropped"] += 1
        else:
            p, v = m.p.copy(), m.v.copy()
            if prm.mocap_pos_std > 0.0:
                p += self._rng.normal(0.0, prm.mocap_pos_std, 3)
            if prm.mocap_vel_std > 0.0:
                v += self._rng.normal(0.0, prm.mocap_vel_std, 3)
            self._mocap_queue.append((capture, stamp.to_msg(), p, m.R.copy(), v, m.omega.copy()))
        while self._mocap_queue and self._mocap_queue[0][0] <= capture - prm.mocap_latency_s + 1e-6:
            _, st, p, R, v, w = self._mocap_queue.popleft()
            pose = PoseStamped()
            pose.header.stamp, pose.header.frame_id = st, prm.frame_id
            twist = TwistStamped()
            twist.header.stamp, twist.header.frame_id = st, prm.frame_id
            self._pose_pub.publish(ros_io.fill_pose(pose, p, R))
            self._twist_pub.publish(ros_io.fill_twist(twist, v, w))
            self.stats["mocap"] += 1

    def summary(self) -> str:
        """One line of run statistics (the bench parses it)."""
        s = self.stats
        elapsed = max(time.monotonic() - float(s["start"]), 1e-9)
        return (f"physics: {s['steps']} steps in {elapsed:.2f} s ({s['steps'] / elapsed:.1f} Hz, "
                f"target {self.params.physics_hz:g}), skipped {float(s['skipped_s']):.3f} s; "
                f"mocap: {s['mocap']} published, {s['dropped']} dropped; "
                f"mavlink: {self.endpoint.rx_datagrams} rx, {self.endpoint.tx_datagrams} tx datagrams")

    def close(self) -> None:
        """Release the UDP socket."""
        self.endpoint.close()


def run(args: Sequence[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; returns the exit code (0 on a signal, 2 on a bad configuration)."""
    argv = list(sys.argv if args is None else args)
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
        print(f"mock_vehicle: error: cannot initialise ROS: {exc}".replace("\n", " "), file=sys.stderr)
        return EXIT_CONFIG
    node: MockVehicleNode | None = None
    code = EXIT_OK
    with StopSignals() as stop:
        try:
            vid = peek_id(argv)
            node = MockVehicleNode(f"mock_vehicle_{vid}" if vid.isdigit() else "mock_vehicle")
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop:
                executor.spin_once(timeout_sec=0.05)
            node.get_logger().info(f"stopped by signal {stop.name}; {node.summary()}")
        except KeyboardInterrupt:
            code = EXIT_OK
        except BpeError as exc:
            print(f"mock_vehicle: error: {exc}".replace("\n", " "), file=sys.stderr)
            code = EXIT_CONFIG if node is None else EXIT_FAILED
        finally:
            if node is not None:
                node.close()
                node.destroy_node()
            rclpy.try_shutdown()
    return code


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point (``mock_vehicle``)."""
    sys.exit(run(args))


if __name__ == "__main__":
    main()
