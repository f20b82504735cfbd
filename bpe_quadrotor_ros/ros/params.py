"""Parameter table of the follower and leader nodes: one place, with descriptors, read into a frozen record.

Every parameter the nodes declare is listed in :data:`PARAMETERS` (name, type, unit, description, whether it may
change in flight). Defaults that come from the experiment YAML are filled in once the file is loaded, so the
declaration happens in two stages: first ``id`` / ``config_file`` / ``mavlink_port_offset`` (needed to find and
check the file), then the rest with the file's values as defaults. ``-p`` and ``--params-file`` override any of
them; an override for a name that is not in the table is an error (a typo in a gain file must never pass).

Only the gains (``kp``, ``kd``, ``n``, ``ko``, ``k_yaw``) may change while the node runs (``ros2 param set``);
an update goes through :func:`updated_gains` (the same checks as the YAML) and is refused with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.checks import validate_gains
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.link import default_endpoint
from bpe_quadrotor_ros.mavlink.signing import read_key_file
from bpe_quadrotor_ros.ros.marker_scene import MARKERS_HZ

GAIN_NAMES = ("kp", "kd", "n", "ko", "k_yaw")
BEARING_SOURCES = ("mocap", "topic")
DEFAULT_CONFIG = "paper_flight"
# Parameters rclpy itself declares on every node (never an "unknown parameter").
RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})

_ROS_TYPES: dict[type, int] = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}

Defaults = Mapping[str, Any]  # values the experiment file supplies, by parameter name


@dataclass(frozen=True)
class ParamSpec:
    """One row of the parameter table.

    Attributes:
        name: ROS parameter name.
        kind: Python type (bool, int, float, str); floats must be written as floats (``1.0``).
        description: meaning, unit and range (shown by ``ros2 param describe``).
        default: fixed default, or None when the experiment file supplies it (see :func:`config_defaults`).
        read_only: may not change after start-up.
        stage: 1 for the parameters needed to load the experiment file, 2 for the rest.
    """

    name: str
    kind: type
    description: str
    default: Any = None
    read_only: bool = True
    stage: int = 2

    def descriptor(self) -> ParameterDescriptor:
        """The rclpy descriptor of this parameter."""
        return ParameterDescriptor(
            name=self.name, type=_ROS_TYPES[self.kind], description=self.description, read_only=self.read_only,
        )


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("id", int, "vehicle id k (1 = leader) in the experiment file; 0: the leader node takes the "
              "file's leader, the follower node refuses", 0, stage=1),
    ParamSpec("config_file", str, "experiment YAML: a path, or the name of a shipped config "
              "(paper_flight, paper_s1, paper_s2)", DEFAULT_CONFIG, stage=1),
    ParamSpec("mavlink_port_offset", int, "added to the PX4 SITL ports of this vehicle (>= 0; 0 on a real "
              "SITL, tests use their own)", 0, stage=1),
    ParamSpec("mavlink_endpoint", str, "MAVLink endpoint (udpin:HOST:PORT, udpout:, tcp:, serial:DEV:BAUD); "
              "empty: PX4 SITL convention for this id, default_endpoint(id, mavlink_port_offset)", ""),
    ParamSpec("signing_key_file", str, "MAVLink 2 signing (PX4's rules, docs/px4.md section 12): a file holding the "
              "32-byte secret key shared with the vehicle, as 64 hex characters; everything sent is signed and "
              "unsigned, badly signed or replayed frames are dropped; '' = no signing", ""),
    ParamSpec("pose_topic", str, "motion-capture pose topic pattern, {id} = vehicle id "
              "(geometry_msgs/PoseStamped, ENU/FLU, REP 103)", "/vehicle{id}/mocap/pose"),
    ParamSpec("twist_topic", str, "motion-capture twist topic pattern (geometry_msgs/TwistStamped, linear ENU "
              "world, angular FLU body)", "/vehicle{id}/mocap/twist"),
    ParamSpec("bearing_source", str, "follower: 'mocap' (bearings from poses) or 'topic' (measured unit "
              "bearings, distances unknown, collision term off)", "mocap"),
    ParamSpec("bearing_topic", str, "bearing topic pattern, {id} = this vehicle, {j} = neighbour "
              "(geometry_msgs/Vector3Stamped, unit vector ENU)", "/vehicle{id}/bearing/vehicle{j}"),
    ParamSpec("state_topic", str, "health/mission state topic pattern (std_msgs/String, JSON)",
              "/vehicle{id}/state"),
    ParamSpec("terms_topic", str, "per-tick control terms topic pattern (std_msgs/Float64MultiArray)",
              "/vehicle{id}/control/terms"),
    ParamSpec("start_topic", str, "shared formation start t0 (builtin_interfaces/Time, latched)",
              "/formation/start"),
    ParamSpec("land_topic", str, "land-all request (std_msgs/String reason, latched); every node obeys",
              "/formation/land"),
    ParamSpec("land_service", str, "leader: std_srvs/Trigger service that lands every vehicle",
              "/formation/land_all"),
    ParamSpec("duration_s", float, "formation phase length [s] (> 0); default: mission.duration_s of the file"),
    ParamSpec("staleness_s", float, "data older than this is stale [s] (> 0); default: safety.staleness_s"),
    ParamSpec("control_hz", float, "control loop rate [Hz] (> 0); default: rates.control_hz"),
    ParamSpec("start_delay_s", float, "leader: t0 = now + start_delay_s once every vehicle is ready [s] (> 0)",
              1.0),
    ParamSpec("home_amsl_m", float, "home (floor) altitude AMSL [m]: take-off param7 = home_amsl_m - z_i*(0); "
              "488.0 = PX4 SITL's default home and the mock's origin; set it for a real vehicle", 488.0),
    ParamSpec("link_timeout_s", float, "wait for heartbeat and fresh data before giving up [s] (> 0)", 60.0),
    ParamSpec("takeoff_timeout_s", float, "take-off must reach the start altitude within this [s] (> 0)", 30.0),
    ParamSpec("start_timeout_s", float, "ready vehicles land if no start is announced within this [s] (> 0)",
              120.0),
    ParamSpec("ready_hold_s", float, "hold after the take-off before reporting ready [s] (>= 0)", 1.0),
    ParamSpec("shutdown_timeout_s", float, "bounded wait for HOLD/LAND acknowledgement on shutdown [s] (> 0)", 2.0),
    ParamSpec("markers_hz", float, "rate [Hz] of /formation/markers (visualization_msgs/MarkerArray, world ENU: "
              "this vehicle, its slot, sensing edges by health, collision radius; the leader's also the geofence "
              "and its path ahead); 0 = off. formation: the largest of its nodes' values", MARKERS_HZ),
    ParamSpec("exit_when_done", bool, "exit (code 0 on success) once the mission is over; False: stay idle", True),
    ParamSpec("kp", float, "bearing gain k_p [1/s^2] (> 0); leader: PD position gain. Default: the file's",
              read_only=False),
    ParamSpec("kd", float, "relative-velocity gain k_d [1/s] (> 0); leader: PD velocity gain", read_only=False),
    ParamSpec("n", float, "attitude gain n_i [1/s] (> 0)", read_only=False),
    ParamSpec("ko", float, "collision-avoidance gain k_o (>= 0, 0 = off)", read_only=False),
    ParamSpec("k_yaw", float, "yaw-hold gain [1/s] (>= 0)", read_only=False),
)
SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class NodeParams:
    """The node's parameters, read once and checked (topic patterns still contain ``{id}`` / ``{j}``).

    Attributes:
        vehicle_id: this vehicle's id k.
        config_file: resolved path of the experiment YAML.
        mavlink_port_offset: SITL port offset; mavlink_endpoint: resolved endpoint string.
        pose_topic, twist_topic, bearing_topic, state_topic, terms_topic: topic patterns.
        start_topic, land_topic, land_service: formation-wide names.
        bearing_source: "mocap" or "topic".
        duration_s [s], staleness_s [s], control_hz [Hz], start_delay_s [s], home_amsl_m [m, AMSL],
        link_timeout_s, takeoff_timeout_s, start_timeout_s, ready_hold_s, shutdown_timeout_s [s]: see
        :data:`PARAMETERS`.
        exit_when_done: leave the process when the mission is over.
        markers_hz: rate of /formation/markers [Hz] (0: off).
        gains: the gains at start-up (later updates live in the node).
        signing_key_file: the key file ('' = no signing); signing_key: its 32-byte key, or None (not in the repr).
    """

    vehicle_id: int
    config_file: str
    mavlink_port_offset: int
    mavlink_endpoint: str
    pose_topic: str
    twist_topic: str
    bearing_source: str
    bearing_topic: str
    state_topic: str
    terms_topic: str
    start_topic: str
    land_topic: str
    land_service: str
    duration_s: float
    staleness_s: float
    control_hz: float
    start_delay_s: float
    home_amsl_m: float
    link_timeout_s: float
    takeoff_timeout_s: float
    start_timeout_s: float
    ready_hold_s: float
    shutdown_timeout_s: float
    exit_when_done: bool
    gains: Gains
    markers_hz: float = MARKERS_HZ
    signing_key_file: str = ""
    signing_key: bytes | None = field(default=None, repr=False)  # never printed


def config_defaults(config: FormationConfig, vehicle_id: int) -> dict[str, Any]:
    """Defaults the experiment file supplies: the agent's gains, mission duration, staleness and control rate."""
    agent = config.agent(vehicle_id)
    out: dict[str, Any] = {name: float(getattr(agent.gains, name)) for name in GAIN_NAMES}
    out["duration_s"] = float(config.mission.duration_s)
    out["staleness_s"] = float(config.safety.staleness_s)
    out["control_hz"] = float(config.rates.control_hz)
    return out


def declare(node: Node, specs: Iterable[ParamSpec], defaults: Defaults | None = None) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` (defaults from the spec or ``defaults``) and return their values by name.

    Raises:
        ConfigError: an override of the wrong type (e.g. an int for a double), naming the parameter.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        default = spec.default if spec.default is not None else (defaults or {}).get(spec.name)
        if default is None:
            raise ConfigError(f"parameter {spec.name}: no default (internal: not supplied by the experiment file)")
        try:
            param = node.declare_parameter(spec.name, spec.kind(default), spec.descriptor())
        except (ParameterException, TypeError, ValueError) as exc:
            want = {bool: "a bool", int: "an integer", float: "a float (write 1.0, not 1)", str: "a string"}
            raise ConfigError(f"parameter {spec.name}: must be {want[spec.kind]} ({type(exc).__name__})") from None
        values[spec.name] = param.value
    return values


def unknown_overrides(node: Node, extra_known: Iterable[str] = ()) -> list[str]:
    """Names given with ``-p`` / ``--params-file`` for this node that it does not declare (sorted).

    ``extra_known``: names that belong to the process hosting the node (``formation``'s own ``ids``): a global
    ``-p`` reaches every node of the process, so they are not typos here.
    """
    # rclpy keeps the command-line and params-file overrides in this dict; there is no public accessor.
    overrides: Mapping[str, Any] = getattr(node, "_parameter_overrides", {})
    extra = frozenset(extra_known)
    return sorted(
        name for name in overrides
        if name not in SPECS and name not in RCLPY_PARAMETERS and name not in extra
        and not name.startswith("qos_overrides.")
    )


def make_gains(values: Mapping[str, Any], where: str) -> Gains:
    """Build and check :class:`Gains` from parameter values with the YAML's rules (``config.validate_gains``).

    Raises:
        ConfigError: ``"<where>.<gain>: <reason>"``.
    """
    return validate_gains({name: values[name] for name in GAIN_NAMES}, where)


def updated_gains(current: Gains, params: Iterable[Parameter], where: str) -> Gains:
    """Gains after a ``set_parameters`` request; raises ConfigError (with the reason) if the result is invalid.

    Parameters other than the gains in the request are ignored here (rclpy refuses the read-only ones itself).
    """
    values = {name: getattr(current, name) for name in GAIN_NAMES}
    for p in params:
        if p.name in GAIN_NAMES:
            if p.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER):
                raise ConfigError(f"{where}: {p.name}: must be a number, got {p.type_.name.lower()}")
            values[p.name] = p.value
    return make_gains(values, where)


def _check_positive(values: Mapping[str, Any], *names: str) -> None:
    for name in names:
        v = values[name]
        if not math.isfinite(v) or v <= 0.0:
            raise ConfigError(f"parameter {name}: must be a finite number > 0, got {v!r}")


def _check_pattern(name: str, value: str, *keys: str) -> None:
    if not value:
        raise ConfigError(f"parameter {name}: empty topic name")
    for key in keys:
        if key not in value:
            raise ConfigError(f"parameter {name}: pattern must contain {key}, got {value!r}")


def read_params(node: Node, role: str, extra_known: Iterable[str] = ()) -> tuple[NodeParams, FormationConfig]:
    """Declare every parameter on ``node``, load and check the experiment file, return (params, config).

    Args:
        node: the node (its ``-p`` / ``--params-file`` overrides are already attached).
        role: "leader" or "follower" (the id must have this role in the file).
        extra_known: parameter names of the hosting process, not of this node (see :func:`unknown_overrides`).

    Raises:
        ConfigError: a bad or missing file, an id the file does not know or with the other role, a bad value
            or an unknown parameter; the one-line message names the parameter, the id and the file.
    """
    stage1 = declare(node, (p for p in PARAMETERS if p.stage == 1))
    vehicle_id = int(stage1["id"])
    offset = int(stage1["mavlink_port_offset"])
    path = resolve_config(str(stage1["config_file"]))
    try:
        config = load_config(path)
    except OSError as exc:  # load_config reports unreadable files itself; this is a last guard
        raise ConfigError(f"{path}: cannot read the experiment file ({exc.strerror or exc})") from None
    source = config.source
    ids = [int(a.id) for a in config.agents]
    if vehicle_id == 0 and role == "leader":
        vehicle_id = int(config.leader.id)
    if vehicle_id not in ids:
        raise ConfigError(
            f"{source}: parameter id: no agent with id {vehicle_id} in this experiment (ids: "
            f"{', '.join(str(k) for k in ids)})" + ("; set -p id:=<k>" if vehicle_id == 0 else "")
        )
    agent = config.agent(vehicle_id)
    if agent.role != role:
        raise ConfigError(
            f"{source}: parameter id: agent {vehicle_id} is a {agent.role}, not a {role}: "
            f"start the {agent.role} node for it"
        )
    if offset < 0:
        raise ConfigError(f"parameter mavlink_port_offset: must be >= 0, got {offset}")
    values = declare(node, (p for p in PARAMETERS if p.stage == 2), config_defaults(config, vehicle_id))
    unknown = unknown_overrides(node, extra_known)
    if unknown:
        raise ConfigError(f"unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(SPECS))})")
    gains = make_gains(values, f"{source}: agent {vehicle_id} gains")
    _check_positive(values, "duration_s", "staleness_s", "control_hz", "start_delay_s", "link_timeout_s",
                    "takeoff_timeout_s", "start_timeout_s", "shutdown_timeout_s")
    if not math.isfinite(values["ready_hold_s"]) or values["ready_hold_s"] < 0.0:
        raise ConfigError(f"parameter ready_hold_s: must be a finite number >= 0, got {values['ready_hold_s']!r}")
    if not math.isfinite(values["markers_hz"]) or values["markers_hz"] < 0.0:
        raise ConfigError(f"parameter markers_hz: must be a finite number >= 0, got {values['markers_hz']!r}")
    if not math.isfinite(values["home_amsl_m"]):
        raise ConfigError(f"parameter home_amsl_m: must be finite, got {values['home_amsl_m']!r}")
    if values["bearing_source"] not in BEARING_SOURCES:
        raise ConfigError(f"parameter bearing_source: must be one of {BEARING_SOURCES}, got "
                          f"{values['bearing_source']!r}")
    for name in ("pose_topic", "twist_topic", "state_topic", "terms_topic"):
        _check_pattern(name, values[name], "{id}")
    _check_pattern("bearing_topic", values["bearing_topic"], "{id}", "{j}")
    endpoint = values["mavlink_endpoint"] or default_endpoint(vehicle_id, offset)
    key_file = str(values["signing_key_file"])
    signing_key = read_key_file(key_file) if key_file else None  # ConfigError names the file, never the key
    params = NodeParams(
        vehicle_id=vehicle_id, config_file=str(path), mavlink_port_offset=offset, mavlink_endpoint=endpoint,
        pose_topic=values["pose_topic"], twist_topic=values["twist_topic"], bearing_source=values["bearing_source"],
        bearing_topic=values["bearing_topic"], state_topic=values["state_topic"], terms_topic=values["terms_topic"],
        start_topic=values["start_topic"], land_topic=values["land_topic"], land_service=values["land_service"],
        duration_s=float(values["duration_s"]), staleness_s=float(values["staleness_s"]),
        control_hz=float(values["control_hz"]), start_delay_s=float(values["start_delay_s"]),
        home_amsl_m=float(values["home_amsl_m"]), link_timeout_s=float(values["link_timeout_s"]),
        takeoff_timeout_s=float(values["takeoff_timeout_s"]), start_timeout_s=float(values["start_timeout_s"]),
        ready_hold_s=float(values["ready_hold_s"]),
        shutdown_timeout_s=float(values["shutdown_timeout_s"]), exit_when_done=bool(values["exit_when_done"]),
        gains=gains, markers_hz=float(values["markers_hz"]), signing_key_file=key_file, signing_key=signing_key,
    )
    return params, config


def expand(pattern: str, vehicle_id: int, neighbour: int | None = None) -> str:
    """Expand a topic pattern: ``{id}`` -> ``vehicle_id``, ``{j}`` -> ``neighbour``."""
    out = pattern.replace("{id}", str(vehicle_id))
    return out if neighbour is None else out.replace("{j}", str(neighbour))
