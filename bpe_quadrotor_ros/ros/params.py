"""The follower and leader nodes' parameters: their schema (:data:`PARAMETERS`), read into a frozen :class:`NodeParams`.

The schema (``ros/param_schema.py``) generates the declarations, the checks, the unknown-parameter check, the docs
table and ``--help``. Defaults that come from the experiment file (:class:`~.param_schema.FromConfig`) are declared
once the file is loaded, so reading happens in two steps: first the parameters with fixed defaults (``id``,
``config_file``, ``mavlink_port_offset`` find and check the file), then the rest with the file's values as defaults.
``-p`` and ``--params-file`` override any of them; a name that is not in the schema is an error (a typo in a gain
file must never pass).

The gains are one parameter per field of :class:`~bpe_quadrotor_ros.control.params.Gains` (its metadata gives unit,
bound and meaning) and the only parameters settable while the node runs (``ros2 param set``): an update goes
through :func:`updated_gains`, the same checks as at start-up, and is refused with the reason.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.link import default_endpoint
from bpe_quadrotor_ros.mavlink.signing import read_key_file
from bpe_quadrotor_ros.ros.marker_scene import MARKERS_HZ
from bpe_quadrotor_ros.ros.param_schema import FromConfig, Param, Schema, above, at_least, fill

BEARING_SOURCES = ("mocap", "topic")
DEFAULT_CONFIG = "paper_flight"


def _gain_params() -> tuple[Param, ...]:
    """One float parameter per field of :class:`Gains`, settable in flight, default the agent's gains in the file."""
    return tuple(
        Param(f.name, "float", FromConfig(f"agents[id].gains.{f.name}"), f.metadata["meaning"],
              unit=f.metadata["unit"], range=above(0.0) if f.metadata["positive"] else at_least(0.0), settable=True)
        for f in dataclasses.fields(Gains)
    )


PARAMETERS = Schema("follower / leader", "one vehicle of the bearing-based formation (the follower flies the BPE "
                    "law from its neighbours' bearings, the leader tracks its trajectory and announces the start)", (
    Param("id", "int", 0, "vehicle id k in the experiment file (1 = leader); 0: the leader node takes the file's "
          "leader, the follower node refuses", range=at_least(0)),
    Param("config_file", "str", DEFAULT_CONFIG, "experiment YAML: a path, or the name of a shipped config "
          "(paper_flight, paper_s1, paper_s2)"),
    Param("mavlink_port_offset", "int", 0, "added to the PX4 SITL ports of this vehicle (0 on a real SITL, tests "
          "use their own)", range=at_least(0)),
    Param("mavlink_endpoint", "str", "", "MAVLink endpoint (udpin:HOST:PORT, udpout:, tcp:, serial:DEV:BAUD); "
          "empty: PX4 SITL convention for this id, default_endpoint(id, mavlink_port_offset)"),
    Param("signing_key_file", "str", "", "MAVLink 2 signing (PX4's rules, docs/px4.md section 12): a file holding "
          "the 32-byte secret key shared with the vehicle, as 64 hex characters; everything sent is signed and "
          "unsigned, badly signed or replayed frames are dropped; '' = no signing"),
    Param("pose_topic", "str", "/vehicle{id}/mocap/pose", "motion-capture pose topic pattern, {id} = vehicle id "
          "(geometry_msgs/PoseStamped, ENU/FLU, REP 103)", contains=("{id}",)),
    Param("twist_topic", "str", "/vehicle{id}/mocap/twist", "motion-capture twist topic pattern "
          "(geometry_msgs/TwistStamped, linear ENU world, angular FLU body)", contains=("{id}",)),
    Param("bearing_source", "str", FromConfig("bearing_source"), "follower: 'mocap' (bearings from poses) or "
          "'topic' (measured unit bearings, distances unknown, collision term off; the neighbours' velocities from "
          "their velocity broadcasts); default: 'topic' when the experiment file has cameras flying on their "
          "bearings (cameras.bearing_source), else 'mocap'", choices=BEARING_SOURCES),
    Param("bearing_topic", "str", "/vehicle{id}/bearing/vehicle{j}", "bearing topic pattern, {id} = this vehicle, "
          "{j} = neighbour (geometry_msgs/Vector3Stamped, unit vector ENU)", contains=("{id}", "{j}")),
    Param("velocity_topic", "str", "/vehicle{id}/velocity", "own velocity broadcast, published every tick while "
          "velocity_broadcast is on (the velocity this node flies on; geometry_msgs/TwistStamped, linear ENU); a "
          "follower with bearing_source 'topic' takes its neighbours' velocities from theirs", contains=("{id}",)),
    Param("velocity_broadcast", "bool", FromConfig("cameras.enabled"), "publish the velocity broadcast; "
          "default: on when the experiment file has cameras (whose bearings its readers fly on), else off"),
    Param("state_topic", "str", "/vehicle{id}/state", "health/mission state topic pattern "
          "(bpe_quadrotor_interfaces/VehicleState)", contains=("{id}",)),
    Param("terms_topic", "str", "/vehicle{id}/control/terms", "per-tick control terms topic pattern "
          "(bpe_quadrotor_interfaces/ControlTerms)", contains=("{id}",)),
    Param("start_topic", "str", "/formation/start", "shared formation start t0 "
          "(bpe_quadrotor_interfaces/FormationStart, latched)"),
    Param("land_topic", "str", "/formation/land", "land-all request (bpe_quadrotor_interfaces/FormationLand, latched); "
          "every node obeys"),
    Param("land_service", "str", "/formation/land_all", "leader: std_srvs/Trigger service that lands every vehicle"),
    Param("duration_s", "float", FromConfig("mission.duration_s"), "formation phase length", unit="s",
          range=above(0.0)),
    Param("staleness_s", "float", FromConfig("safety.staleness_s"), "data older than this is stale", unit="s",
          range=above(0.0)),
    Param("control_hz", "float", FromConfig("rates.control_hz"), "control loop rate", unit="Hz", range=above(0.0)),
    Param("start_delay_s", "float", 1.0, "leader: t0 = now + start_delay_s once every vehicle is ready", unit="s",
          range=above(0.0)),
    Param("home_amsl_m", "float", 488.0, "home (floor) altitude AMSL: take-off param7 = home_amsl_m - z_i*(0); "
          "488.0 = PX4 SITL's default home and the mock's origin; set it for a real vehicle", unit="m"),
    Param("link_timeout_s", "float", 60.0, "wait for heartbeat and fresh data before giving up", unit="s",
          range=above(0.0)),
    Param("takeoff_timeout_s", "float", 30.0, "take-off must reach the start altitude within this", unit="s",
          range=above(0.0)),
    Param("start_timeout_s", "float", 120.0, "ready vehicles land if no start is announced within this", unit="s",
          range=above(0.0)),
    Param("ready_hold_s", "float", 1.0, "hold after the take-off before reporting ready", unit="s",
          range=at_least(0.0)),
    Param("shutdown_timeout_s", "float", 2.0, "bounded wait for HOLD/LAND acknowledgement on shutdown", unit="s",
          range=above(0.0)),
    Param("markers_hz", "float", MARKERS_HZ, "rate of /formation/markers (visualization_msgs/MarkerArray, world "
          "ENU: this vehicle, its slot, sensing edges by health, collision radius; the leader's also the geofence "
          "and its path ahead); 0 = off. formation: the largest of its nodes' values", unit="Hz", range=at_least(0.0)),
    Param("exit_when_done", "bool", True, "exit (code 0 on success) once the mission is over; False: stay idle"),
    *_gain_params(),
))


@dataclass(frozen=True)
class NodeParams:
    """The node's parameters, read once and checked (topic patterns still contain ``{id}`` / ``{j}``); every field
    but those listed here is the parameter of the same name (:data:`PARAMETERS` gives its unit and range).

    Attributes:
        vehicle_id: this vehicle's id k (parameter ``id``; the leader node's 0 resolved to the file's leader).
        config_file: resolved path of the experiment YAML.
        mavlink_endpoint: resolved endpoint string (the SITL convention when the parameter is empty).
        markers_hz: rate of /formation/markers [Hz] (0: off).
        gains: the gains at start-up (one parameter per field; later updates live in the node).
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
    velocity_topic: str
    velocity_broadcast: bool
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


def updated_gains(current: Gains, params: Iterable[Parameter], where: str) -> Gains:
    """Gains after a ``set_parameters`` request, each value checked by its :data:`PARAMETERS` entry.

    Parameters other than the gains in the request are ignored here (rclpy refuses the read-only ones itself).

    Raises:
        ConfigError: ``"<where>: parameter <gain>: <rule>, got <value>"``.
    """
    values = dataclasses.asdict(current)
    for p in params:
        if p.name in values:
            try:
                values[p.name] = PARAMETERS[p.name].check(p.value)
            except ConfigError as exc:
                raise ConfigError(f"{where}: {exc}") from None
    return Gains(**values)


def _load(path: Path, loaded: FormationConfig | None) -> FormationConfig:
    """The experiment at ``path``: ``loaded`` when it is that file already (the formation host's), else read."""
    if loaded is not None and Path(loaded.source).resolve() == path.resolve():
        return loaded
    try:
        return load_config(path)
    except OSError as exc:  # load_config reports unreadable files itself; this is a last guard
        raise ConfigError(f"{path}: cannot read the experiment file ({exc.strerror or exc})") from None


def read_params(node: Node, role: str, extra_known: Iterable[str] = (),
                config: FormationConfig | None = None) -> tuple[NodeParams, FormationConfig]:
    """Declare every parameter on ``node``, load and check the experiment file, return (params, config).

    Args:
        node: the node (its ``-p`` / ``--params-file`` overrides are already attached).
        role: "leader" or "follower" (the id must have this role in the file).
        extra_known: parameter names of the hosting process, not of this node (see :meth:`Schema.unknown`).
        config: an experiment already loaded by the process (the formation host's); used when ``config_file``
            names the same file, so that a process reads each file once.

    Raises:
        ConfigError: a bad or missing file, an id the file does not know or with the other role, a bad value
            or an unknown parameter; the one-line message names the parameter, the id and the file.
    """
    PARAMETERS.refuse_unknown(node, extra_known)
    values = PARAMETERS.declare(node)
    vehicle_id = int(values["id"])
    path = resolve_config(str(values["config_file"]))
    config = _load(path, config)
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
    values.update(PARAMETERS.declare_from_file(node, config, vehicle_id))
    endpoint = values["mavlink_endpoint"] or default_endpoint(vehicle_id, int(values["mavlink_port_offset"]))
    key_file = str(values["signing_key_file"])
    signing_key = read_key_file(key_file) if key_file else None  # ConfigError names the file, never the key
    params = fill(NodeParams, values, vehicle_id=vehicle_id, config_file=str(path), mavlink_endpoint=endpoint,
                  gains=fill(Gains, values), signing_key=signing_key)
    return params, config


def expand(pattern: str, vehicle_id: int, neighbour: int | None = None) -> str:
    """Expand a topic pattern: ``{id}`` -> ``vehicle_id``, ``{j}`` -> ``neighbour``."""
    out = pattern.replace("{id}", str(vehicle_id))
    return out if neighbour is None else out.replace("{j}", str(neighbour))
