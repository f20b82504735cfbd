"""Mock PX4 fleet node: every mock vehicle of an experiment in one process, and the motion capture that sees them.

Each vehicle k is still its own PX4 SITL-like MAVLink endpoint (system id k, binds UDP 127.0.0.1:14580+k-1+offset,
sends to 14540+k-1+offset, then to whoever spoke first; docs/px4.md section 11), with its own arming rules,
modes and failsafes: one :class:`~bpe_quadrotor_ros.mock.vehicle_core.MockVehicleCore` and one UDP endpoint per
vehicle. One node (``mock_fleet``) publishes every vehicle's motion capture, as a motion-capture bridge does
(REP 103 ENU/FLU, frame "world"). ``mock_vehicle`` is this node with one vehicle.

Topics out, per vehicle id k:
    ``/vehicle{k}/mocap/pose``  geometry_msgs/PoseStamped   position ENU [m], orientation FLU->ENU, SENSOR_QOS
    ``/vehicle{k}/mocap/twist`` geometry_msgs/TwistStamped  linear ENU [m/s], angular FLU body [rad/s], SENSOR_QOS
    ``/vehicle{k}/bearing/vehicle{j}`` geometry_msgs/Vector3Stamped  unit bearing ENU, stamped with the image time,
        only with the experiment's ``cameras`` section and only while vehicle k's cameras see j (mock/cameras.py)

The loop is a plain deadline loop at ``loop_hz``, no executor per iteration (an rclpy executor wake-up costs about
a millisecond; seven rclpy processes saturated two cores): sleep to the next deadline, then for every vehicle read
its socket (non-blocking), step it, send, publish from preallocated messages. ``executor.spin_once(timeout_sec=0)``
serves the parameter services at :data:`SERVICE_HZ` only. A late loop skips the missed deadlines (no burst),
counts and logs them once; the physics catches up to the loop time in steps of at most 1/physics_hz within its
bound, then jumps (logged once).

Run: ``python -m bpe_quadrotor_ros.mock.fleet_node --ros-args -p config_file:=paper_flight [-p ids:=[1,2,3]]``
(installed as ``mock_fleet``). SIGINT / SIGTERM end it cleanly with exit code 0, 2 on a bad parameter (one line).
Parameters: see :data:`PARAMETERS`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import select
import struct
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from bpe_quadrotor_interfaces.msg import LockstepAnswer
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rclpy.exceptions import NameValidationException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve, ThrustCurve
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.flight.fault_model import FaultSpec, SimulatedLink, parse_faults
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.signing import Signer, read_key_file
from bpe_quadrotor_ros.mock.autopilot import LogOnce
from bpe_quadrotor_ros.mock.cameras import CameraPlan, FleetCameras, camera_plan
from bpe_quadrotor_ros.mock.fleet_physics import FleetPhysics
from bpe_quadrotor_ros.mock.model import DEFAULT_MASS, MockModelParams
from bpe_quadrotor_ros.mock.px4_params import OFFBOARD_LOSS_ACTIONS, Px4Params
from bpe_quadrotor_ros.mock.udp import UdpAutopilotEndpoint, check_address
from bpe_quadrotor_ros.mock.vehicle_core import (
    MocapParams,
    MockVehicleCore,
    VehicleSpec,
    mocap_fault_fields,
    parse_mocap_faults,
)
from bpe_quadrotor_ros.ros import io as ros_io
from bpe_quadrotor_ros.ros.auth import FormationAuth
from bpe_quadrotor_ros.ros.lifecycle import StartupInterrupted, StopSignals, StopWatchdog
from bpe_quadrotor_ros.ros.lockstep import (
    ACK_TOPIC,
    CLOCK_LOCKSTEP,
    CLOCK_REAL,
    CLOCK_TOPIC,
    CLOCKS,
    LOCKSTEP_FAULT,
    SUMMARY_TAG,
    AckTracker,
    TickSchedule,
    encode_ack,
    timer_period_ns,
)
from bpe_quadrotor_ros.ros.param_schema import UNSET, Param, Schema, above, at_least, fill, wants_help, within
from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription

EXIT_OK, EXIT_FAILED, EXIT_CONFIG = 0, 1, 2
MAX_PORT_OFFSET = 65535 - 14580 - 253  # vehicle 254's SITL port 14580+253+offset must stay a UDP port
SERVICE_HZ = 5.0  # [Hz] parameter services are served this often (a wake-up of the executor costs ~1 ms)
SERVICE_MAX_GAP_S = 1.0  # [s, wall] lockstep: the services are served at least this often
CLOCK_REPEAT_S = 0.5  # [s, wall] lockstep: /clock is published again this often while the fleet waits
WAIT_BLOCK_MAX_S = 0.05  # [s, wall] lockstep: longest single wait for answers (a stop signal is seen this soon)
LOOP_BEHIND = "loop fell behind its deadlines (machine loaded); skipped periods"

MODE_NAMES = frozenset(px4.MODES)  # PX4 mode names the mock knows (fault_refuse_modes)

# The parameters mock_fleet and mock_vehicle share (mock_vehicle adds its id and start pose, mock_fleet its ids and
# clock).
COMMON_PARAMETERS = Schema("mock_fleet / mock_vehicle", "mock PX4 vehicles on MAVLink and the motion capture that "
                           "sees them", (
    Param("config_file", "str", "", "experiment YAML (name of a shipped config or a path); '' = default quad at the "
          "origin"),
    Param("mavlink_port_offset", "int", 0, "added to both SITL ports (14580+k-1, 14540+k-1); 0 on a real SITL "
          "layout", range=within(0, MAX_PORT_OFFSET)),
    Param("mavlink_address", "str", "127.0.0.1", "IPv4 address every vehicle's MAVLink endpoint binds and first "
          "sends to (PX4 SITL: 127.0.0.1); 0.0.0.0 or this host's address serves links on other hosts, which then "
          "speak first (udpout:HOST:14580+k-1+offset; docs/architecture.md section 5)"),
    Param("signing_key_file", "str", "", "MAVLink 2 signing (PX4's rules, docs/px4.md section 12): a file holding "
          "the 32-byte secret key as 64 hex characters; every frame is then signed, and unsigned, badly signed or "
          "replayed ones are dropped (PX4 lets HEARTBEAT and RADIO_STATUS through unsigned); '' = no signing, "
          "everything accepted (PX4 without a key)"),
    Param("physics_hz", "float", 250.0, "physics integration rate: the longest step is 1/physics_hz; each loop "
          "period is flown in the fewest equal steps no longer than that, landing on the loop time (100 Hz loop at "
          "250 Hz: 3 steps of 3.33 ms), independent of the command rate", unit="Hz", range=at_least(50.0)),
    Param("loop_hz", "float", 100.0, "rate of the node's loop (MAVLink in/out, physics to the loop time, mocap); "
          "raised to mocap_hz if lower. Fewer, larger wake-ups cost less CPU than one per physics step", unit="Hz",
          range=above(0.0)),
    Param("mocap_hz", "float", 100.0, "motion-capture publication rate", unit="Hz", range=above(0.0)),
    Param("mocap_pos_std", "float", 0.0, "motion-capture position noise, standard deviation", unit="m",
          range=at_least(0.0)),
    Param("mocap_vel_std", "float", 0.0, "motion-capture velocity noise, standard deviation", unit="m/s",
          range=at_least(0.0)),
    Param("mocap_latency_s", "float", 0.0, "motion-capture latency (stamps are capture times)", unit="s",
          range=at_least(0.0)),
    Param("mocap_dropout", "float", 0.0, "probability that a motion-capture sample is lost",
          range=within(0.0, 1.0, hi_open=True)),
    Param("seed", "int", 0, "seed of the motion-capture noise and dropout; vehicle k draws from numpy "
          "default_rng([seed, k]) (independent per vehicle, the same in mock_vehicle and mock_fleet)",
          range=at_least(0)),
    Param("pose_topic", "str", ros_io.POSE_TOPIC, "pose topic pattern, '{id}' is replaced by the vehicle id"),
    Param("twist_topic", "str", ros_io.TWIST_TOPIC, "twist topic pattern, '{id}' is replaced by the vehicle id"),
    Param("frame_id", "str", ros_io.WORLD_FRAME, "frame_id of the motion-capture messages (REP 103 ENU world)"),
    Param("rate_tau", "float", 0.02, "time constant of the body-rate loop (PX4's rate controller)", unit="s",
          range=at_least(0.0)),
    Param("thrust_tau", "float", 0.0, "time constant of the thrust (motor) response", unit="s", range=at_least(0.0)),
    Param("mass_scale", "float", 1.0, "true mass / nominal mass (robustness tests)", range=above(0.0)),
    Param("thrust_scale", "float", 1.0, "true thrust / thrust curve (robustness tests)", range=above(0.0)),
    Param("wind", "float[]", [0.0, 0.0, 0.0], "constant external force", unit="N, NED", length=3),
    Param("drag_rotor_xy", "float", 0.0, "rotor drag in the body x-y plane, linear in airspeed, at the nominal "
          "hover thrust (scales with sqrt(thrust); sim/aero.py)", unit="N/(m/s)", range=at_least(0.0)),
    Param("drag_rotor_z", "float", 0.0, "rotor induced-inflow drag along the body z axis, linear in airspeed, at "
          "the nominal hover thrust", unit="N/(m/s)", range=at_least(0.0)),
    Param("drag_frame", "float[]", [0.0, 0.0, 0.0], "parasitic drag along body x, y, z, quadratic in airspeed",
          unit="N/(m/s)^2, FRD", length=3),
    Param("wind_velocity", "float[]", [0.0, 0.0, 0.0], "mean air velocity (acts through the drag; sim/wind.py)",
          unit="m/s, NED", length=3),
    Param("gust_std", "float[]", [0.0, 0.0, 0.0], "gust standard deviation per NED axis (first-order spectrum, "
          "drawn from default_rng([seed, k, 1]))", unit="m/s, NED", length=3),
    Param("gust_tau_s", "float", 2.0, "gust correlation time", unit="s", range=above(0.0)),
    Param("COM_OF_LOSS_T", "float", 1.0, "PX4 offboard-loss timeout", unit="s", range=above(0.0)),
    Param("offboard_loss_action", "str", "RTL", "fallback on offboard loss: RTL (headless PX4), HOLD or LAND",
          choices=OFFBOARD_LOSS_ACTIONS),
    Param("MIS_TAKEOFF_ALT", "float", 2.5, "PX4 takeoff altitude above home", unit="m", range=above(0.0)),
    Param("COM_DISARM_LAND", "float", 2.0, "PX4 auto-disarm delay after landing", unit="s", range=above(0.0)),
    Param("COM_DISARM_PRFLT", "float", 10.0, "PX4 auto-disarm delay if never taken off; <= 0 disables", unit="s"),
    Param("RTL_RETURN_ALT", "float", 2.5, "RTL return height above home (PX4's 60 m default is for outdoors)",
          unit="m", range=above(0.0)),
    Param("MPC_LAND_SPEED", "float", 0.7, "PX4 landing descent speed", unit="m/s", range=above(0.0)),
    Param("fault_refuse_modes", "str", "", "fault injection for tests: 'ID:MODE,...' - vehicle ID refuses MODE "
          "(e.g. '1:OFFBOARD') as PX4 refuses a mode it cannot run; '' = none"),
    Param("fault_mocap", "str", "", "fault injection for tests: 'ID:hz=RATE,ID:mirror_y,...' - vehicle ID's motion "
          "capture at RATE [Hz], or with its y axis mirrored (a bridge's frame mistake); '' = none"),
))

PARAMETERS = Schema("mock_fleet", "every mock PX4 vehicle of an experiment in one process, and the motion capture "
                    "that sees them", (
    Param("ids", "int[]", UNSET, "vehicle ids k (PX4 SITL instance k-1, MAVLink system id k, UDP ports 14580+k-1 / "
          "14540+k-1 plus the offset); unset: every agent of config_file", range=within(1, 254), distinct=True),
    dataclasses.replace(COMMON_PARAMETERS["config_file"], description="experiment YAML (name of a shipped config or "
                        "a path): the agents and, per vehicle, mass, thrust curve, start x, y (the agent's spawn, else "
                        "its desired position at t = 0) and yaw; '' = default quads at the origin (ids required)"),
    *(p for p in COMMON_PARAMETERS if p.name != "config_file"),
    Param("clock", "str", CLOCK_REAL, "'real': the loop runs on the wall clock; 'lockstep': the fleet owns "
          "simulated time: it steps every vehicle in loop_hz steps as fast as the controllers answer, and at each "
          "control period publishes /clock and waits for every controller's answer on /lockstep/ack (controllers "
          "need use_sim_time:=true; ros/lockstep.py)", choices=CLOCKS),
    Param("control_hz", "float", 0.0, "lockstep: the controllers' control rate (their timer's period is where the "
          "fleet waits); <= 0: the experiment's rates.control_hz", unit="Hz"),
    Param("lockstep_timeout_s", "float", 10.0, "lockstep: a controller that has not answered a control tick after "
          "this long (wall clock) is a fault, logged and no longer waited for", unit="s", range=above(0.0)),
    Param("lockstep_settle_s", "float", 4.0, "lockstep: once every controller is ready, the clock stays at 0 this "
          "long more (wall clock) so that DDS discovery settles and recorders see the first states", unit="s",
          range=at_least(0.0)),
    Param("lockstep_start_timeout_s", "float", 120.0, "lockstep: the clock stays at 0 until every controller is "
          "ready, at most this long (wall clock); then the missing ones are faults", unit="s", range=above(0.0)),
    Param("mavlink_fault_up", "str", "", "MAVLink faults vehicle -> link applied inside the fleet on its own clock "
          "(the fault relay's model, flight/fault_model.py; fly uses it in lockstep, where a relay on the wall clock "
          "would delay nothing), e.g. 'loss=0.02,delay_s=0.005,jitter_s=0.02'; '' = none"),
    Param("mavlink_fault_down", "str", "", "MAVLink faults link -> vehicle (setpoints, commands), as "
          "mavlink_fault_up; a datagram due between two loop steps is delivered at the second"),
    Param("mavlink_fault_seed", "int", 0, "seed of the MAVLink faults; vehicle k, direction d (0 up, 1 down) draws "
          "from default_rng([seed, k, d]), as the relay does", range=at_least(0)),
))
DEFAULT_CONTROL_HZ = 33.0  # [Hz] lockstep without an experiment file: the controllers' default rate


@dataclass(frozen=True)
class MockFleetParams:
    """The node's parameters, read once and validated (see :data:`PARAMETERS` for units).

    Attributes:
        config_file: the experiment YAML ('' = none).
        mavlink_port_offset: added to every vehicle's SITL ports.
        loop_hz: loop rate [Hz] (>= mocap_hz).
        pose_topic: pose topic pattern ('{id}' = vehicle id).
        twist_topic: twist topic pattern.
        frame_id: frame_id of the motion-capture messages.
        vehicles: one spec per vehicle, in id order.
        signing_key: MAVLink 2 signing key (32 bytes) of every vehicle, or None (no signing); never printed.
    """

    config_file: str
    mavlink_port_offset: int
    loop_hz: float
    pose_topic: str
    twist_topic: str
    frame_id: str
    vehicles: tuple[VehicleSpec, ...]
    signing_key: bytes | None = field(default=None, repr=False)
    clock: str = CLOCK_REAL  # 'real' or 'lockstep' (mock_fleet only)
    control_hz: float = DEFAULT_CONTROL_HZ  # lockstep: the controllers' timer rate [Hz]
    lockstep_timeout_s: float = 10.0  # lockstep: wall-time bound of one controller answer [s]
    lockstep_start_timeout_s: float = 120.0  # lockstep: wall-time bound of the start [s]
    lockstep_settle_s: float = 4.0  # lockstep: wall time the clock stays at 0 once everyone is ready [s]
    link_faults: dict[str, FaultSpec] = field(default_factory=dict)  # MAVLink faults per direction ({}: none)
    mavlink_fault_seed: int = 0  # seed of the MAVLink faults
    mavlink_address: str = "127.0.0.1"  # IPv4 address the vehicles' MAVLink endpoints bind
    cameras: CameraPlan | None = None  # the experiment's simulated cameras (None: none)

    @property
    def ids(self) -> tuple[int, ...]:
        """Vehicle ids, in order."""
        return tuple(v.vehicle_id for v in self.vehicles)


@dataclass(frozen=True)
class AgentEntry:
    """What the mock takes from one agent of the experiment file."""

    mass: float  # nominal mass [kg]
    thrust_curve: ThrustCurve
    xy: tuple[float, float]  # start x, y [m, NED] on the floor: the agent's spawn, else its desired x, y at t = 0
    yaw_deg: float  # start heading [deg, NED]


def load_experiment(name: str) -> FormationConfig:
    """The experiment file ``name`` (shipped name or path), loaded once per process by the caller.

    Raises:
        ConfigError: no such file, or a bad one.
    """
    from bpe_quadrotor_ros.config.paths import resolve_config  # only needed with a config file
    from bpe_quadrotor_ros.config.yaml_loader import load_config

    return load_config(resolve_config(name))


def config_entries(cfg: FormationConfig, ids: Sequence[int] | None) -> dict[int, AgentEntry]:
    """Per vehicle id (default: every agent), mass, thrust curve, start x, y and yaw from the experiment.

    The start x, y is the agent's ``spawn`` point when it has one, else its desired position at t = 0
    (``FormationConfig.start_xy``).

    Raises:
        ConfigError: the experiment has no usable entry for an id.
    """
    wanted = list([int(a.id) for a in cfg.agents] if ids is None else ids)
    out = {}
    for vid in wanted:
        try:
            agent = cfg.agent(vid)
            out[vid] = AgentEntry(float(agent.vehicle.mass), agent.vehicle.thrust_curve, cfg.start_xy(vid),
                                  float(agent.yaw_deg))
        except BpeError:
            raise
        except (KeyError, ValueError, AttributeError, IndexError) as exc:
            raise ConfigError(f"config_file {cfg.source}: no usable entry for vehicle {vid} ({exc})") from None
    return out


@dataclass(frozen=True)
class _Common:
    """The fleet-wide settings, validated (fields not listed are the parameters of the same name).

    Attributes:
        loop_hz: loop rate [Hz], raised to mocap_hz.
        mocap: the motion-capture model; px4: the PX4 parameters; model_kwargs: MockModelParams fields that are
            parameters (the rest come from the experiment per vehicle).
        refuse_modes: fault injection, (id, modes) pairs; signing_key: 32 bytes or None (never printed).
    """

    config_file: str
    mavlink_port_offset: int
    physics_hz: float
    loop_hz: float
    mocap: MocapParams
    seed: int
    pose_topic: str
    twist_topic: str
    frame_id: str
    model_kwargs: dict[str, Any]
    px4: Px4Params
    refuse_modes: tuple[tuple[int, tuple[str, ...]], ...] = ()  # fault injection: (id, modes) pairs
    mocap_faults: tuple[tuple[int, tuple[tuple[str, float], ...]], ...] = ()  # fault injection: fault_mocap
    signing_key: bytes | None = field(default=None, repr=False)


def parse_refuse_modes(text: str) -> tuple[tuple[int, tuple[str, ...]], ...]:
    """``fault_refuse_modes`` ('1:OFFBOARD,2:HOLD') as (id, modes) pairs.

    Raises:
        ConfigError: an item that is not ID:MODE with a vehicle id and a mode name the mock knows.
    """
    out: dict[int, list[str]] = {}
    for item in (s.strip() for s in text.split(",") if s.strip()):
        vid, sep, mode = item.partition(":")
        if not sep or not vid.strip().isdigit() or mode.strip().upper() not in MODE_NAMES:
            raise ConfigError(f"fault_refuse_modes: expected ID:MODE items (modes {', '.join(sorted(MODE_NAMES))}), "
                              f"got {item[:40]!r}")
        out.setdefault(int(vid), []).append(mode.strip().upper())
    return tuple((k, tuple(v)) for k, v in sorted(out.items()))


def check_fault_ids(c: _Common, ids: Sequence[int]) -> None:
    """A ``fault_refuse_modes`` or ``fault_mocap`` item for a vehicle this process does not simulate is a mistake,
    not a no-op: a test would pass with no fault injected.

    Raises:
        ConfigError: naming the ids.
    """
    unknown = sorted({k for k, _ in (*c.refuse_modes, *c.mocap_faults) if k not in ids})
    if unknown:
        raise ConfigError(f"fault_refuse_modes/fault_mocap: vehicle(s) {unknown} are not simulated here (ids "
                          f"{sorted(ids)})")


def read_common(values: Mapping[str, Any]) -> _Common:
    """The settings mock_fleet and mock_vehicle share, from their checked parameter ``values`` (by name).

    Raises:
        ConfigError: an unreadable signing key file, bad fault_refuse_modes, or a record's own refusal.
    """
    check_address(str(values["mavlink_address"]))
    key_file = str(values["signing_key_file"])
    signing_key = read_key_file(key_file) if key_file else None  # ConfigError names the file, never the key
    refuse_modes = parse_refuse_modes(str(values["fault_refuse_modes"]))
    model_kwargs: dict[str, Any] = {f.name: values[f.name] for f in dataclasses.fields(MockModelParams)
                                    if f.name in values}
    for name in ("wind", "drag_frame", "wind_velocity", "gust_std"):
        model_kwargs[name] = tuple(model_kwargs[name])
    try:
        MockModelParams(**model_kwargs)  # validate once here (a thrust curve that cannot lift is checked per vehicle)
        mocap, px4_params = fill(MocapParams, values), fill(Px4Params, values)
    except ValueError as exc:  # InputError / ConfigError name the parameter
        raise ConfigError(f"parameter: {exc}") from None
    return fill(_Common, values, loop_hz=max(values["loop_hz"], values["mocap_hz"]), mocap=mocap,
                model_kwargs=model_kwargs, px4=px4_params, refuse_modes=refuse_modes,
                mocap_faults=parse_mocap_faults(str(values["fault_mocap"])), signing_key=signing_key)


def vehicle_spec(c: _Common, vid: int, entry: AgentEntry | None, xy: tuple[float, float] | None = None,
                 yaw_deg: float = math.nan) -> VehicleSpec:
    """The spec of vehicle ``vid``: the experiment's ``entry`` (None: the default quad at the origin), with
    optional start ``xy`` [m, NED] and ``yaw_deg`` [deg, NED] overrides (NaN: the entry's, else 0)."""
    mass, curve = (entry.mass, entry.thrust_curve) if entry is not None else (DEFAULT_MASS, ArctanThrustCurve())
    x, y = xy if xy is not None else entry.xy if entry is not None else (0.0, 0.0)
    yaw = yaw_deg if math.isfinite(yaw_deg) else entry.yaw_deg if entry is not None else 0.0
    try:
        model = MockModelParams(mass=mass, thrust_curve=curve, **c.model_kwargs)
    except ValueError as exc:
        raise ConfigError(f"parameter: vehicle {vid}: {exc}") from None
    return VehicleSpec(vehicle_id=vid, model=model, px4=c.px4, initial_position=(x, y, model.floor_z),
                       initial_yaw=math.radians(yaw), physics_hz=c.physics_hz, seed=c.seed,
                       **mocap_fault_fields(c.mocap, dict(c.mocap_faults).get(vid, ())),
                       refuse_modes=dict(c.refuse_modes).get(vid, ()))


def read_fleet_parameters(node: Node) -> MockFleetParams:
    """Declare and read mock_fleet's parameters, merge the experiment YAML (loaded once).

    Raises:
        ConfigError: a missing/bad value, an unknown ``-p`` override, or a bad config file.
    """
    values = PARAMETERS.read(node)
    c = read_common(values)
    ids: list[int] | None = values["ids"]
    cfg = load_experiment(c.config_file) if c.config_file else None
    if cfg is None:
        if ids is None:
            raise ConfigError("parameter ids: required without config_file (e.g. -p ids:=[1,2,3])")
        entries: dict[int, AgentEntry | None] = dict.fromkeys(ids)
    else:
        entries = dict(config_entries(cfg, ids))
    specs = tuple(vehicle_spec(c, vid, e) for vid, e in sorted(entries.items()))
    check_fault_ids(c, [s.vehicle_id for s in specs])
    control_hz = float(values["control_hz"])
    if not control_hz > 0.0:
        control_hz = float(cfg.rates.control_hz) if cfg is not None else DEFAULT_CONTROL_HZ
    if values["clock"] == CLOCK_LOCKSTEP and control_hz > c.loop_hz:
        raise ConfigError(f"clock lockstep: control_hz {control_hz:g} must not exceed loop_hz {c.loop_hz:g} (the "
                          f"clock moves in loop steps, one tick at most per step)")
    items = [f"{d}:{values[f'mavlink_fault_{d}']}" for d in ("up", "down") if values[f"mavlink_fault_{d}"]]
    faults = parse_faults(items) if items else {}  # ConfigError names the bad item
    if faults and not any(f.active for f in faults.values()):
        faults = {}
    return fill(MockFleetParams, values, loop_hz=c.loop_hz, vehicles=specs, signing_key=c.signing_key,
                control_hz=control_hz, link_faults=faults,
                cameras=camera_plan(cfg, [s.vehicle_id for s in specs], c.seed))


def _tagged(sink: Callable[[str], Any], tag: str) -> Callable[[str], Any]:
    """``sink`` with ``tag`` in front of every line."""
    return sink if not tag else (lambda text: sink(tag + text))


_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation header: plain CDR, little endian (what rmw_fastrtps writes)


class MocapCdr:
    """PoseStamped and TwistStamped of one ``frame_id`` serialised in one ``struct`` call each (CDR, little endian).

    ``Publisher.publish(bytes)`` hands the buffer to the middleware as it is: no Python -> C message conversion
    and no serialisation in rclpy, which cost more than the rest of a motion-capture sample. The layout is the
    ROS 2 (XCDR1) one: header (stamp sec int32, nanosec uint32, frame_id as uint32 length with the NUL, bytes,
    NUL), padding to 8 bytes from the start of the payload, then the float64 fields in message order.
    The bytes equal ``rclpy.serialization.serialize_message`` of the same message but for the padding (which
    that leaves uninitialised); tested.
    """

    def __init__(self, frame_id: str) -> None:
        fid = frame_id.encode() + b"\x00"
        pad = -(12 + len(fid)) % 8
        head = f"<4siII{len(fid)}s{pad}x"
        self._fid = fid
        self._pose = struct.Struct(head + "7d")
        self._twist = struct.Struct(head + "6d")

    def pose(self, sec: int, nanosec: int, msg: PoseStamped) -> bytes:
        """Serialised ``msg`` with this stamp (its pose fields; its header is ignored)."""
        p, o = msg.pose.position, msg.pose.orientation
        return self._pose.pack(_CDR_LE, sec, nanosec, len(self._fid), self._fid, p.x, p.y, p.z, o.x, o.y, o.z, o.w)

    def twist(self, sec: int, nanosec: int, msg: TwistStamped) -> bytes:
        """Serialised ``msg`` with this stamp (its twist fields; its header is ignored)."""
        v, w = msg.twist.linear, msg.twist.angular
        return self._twist.pack(_CDR_LE, sec, nanosec, len(self._fid), self._fid, v.x, v.y, v.z, w.x, w.y, w.z)


class _Vehicle:
    """One vehicle's moving parts in the node: its core, socket, publishers and preallocated messages."""

    __slots__ = ("core", "endpoint", "pose_pub", "twist_pub", "pose", "twist", "cdr", "tag", "link")

    def __init__(self, core: MockVehicleCore, endpoint: UdpAutopilotEndpoint, pose_pub: Publisher,
                 twist_pub: Publisher, frame_id: str, tag: str, link: SimulatedLink[Any] | None = None) -> None:
        self.core = core
        self.endpoint = endpoint
        self.link = link  # MAVLink faults on the fleet's clock, or None
        self.pose_pub = pose_pub
        self.twist_pub = twist_pub
        # Scratch messages ros_io fills (frames converted there, the one boundary), then serialised by MocapCdr.
        self.pose = PoseStamped()
        self.twist = TwistStamped()
        self.cdr = MocapCdr(frame_id)
        self.tag = tag  # prefix of its log lines


class MockFleetNode(Node):
    """Thin node: one :class:`MockVehicleCore` + UDP endpoint + mocap publishers per vehicle, stepped by :func:`spin`.

    Args:
        node_name: ROS node name.
        read: reads and validates the parameters of this node (mock_fleet's or mock_vehicle's table).
        tag_logs: prefix every vehicle's log lines with ``vehicle k:`` (a fleet; a single vehicle's node name says it).
    """

    def __init__(self, node_name: str = "mock_fleet",
                 read: Callable[[Node], MockFleetParams] = read_fleet_parameters, tag_logs: bool = True) -> None:
        super().__init__(node_name)
        self.params = prm = read(self)
        logger = self.get_logger()
        self.lockstep = prm.clock == CLOCK_LOCKSTEP
        # Lockstep: simulated time starts at 0 (the controllers' timers are created at 0, ros/lockstep.py).
        now = 0.0 if self.lockstep else time.monotonic()
        self.vehicles: list[_Vehicle] = []
        self.stats = {"start": time.monotonic(), "iterations": 0, "skipped_periods": 0}
        self._log = LogOnce(logger.warning)
        try:
            for spec in prm.vehicles:
                k = spec.vehicle_id
                tag = f"vehicle {k}: " if tag_logs else ""
                log = LogOnce(_tagged(logger.warning, tag))
                ap_port, cl_port = px4.sitl_ports(k, prm.mavlink_port_offset)
                # One signer per vehicle, as each PX4 has its own signing state (docs/px4.md section 12).
                signer = Signer(prm.signing_key) if prm.signing_key is not None else None
                endpoint = UdpAutopilotEndpoint(ap_port, cl_port, prm.mavlink_address, log=log, signer=signer)
                topics = (ros_io.topic_for(prm.pose_topic, k), ros_io.topic_for(prm.twist_topic, k))
                try:
                    pose_pub = self.create_publisher(PoseStamped, topics[0], ros_io.SENSOR_QOS)
                    twist_pub = self.create_publisher(TwistStamped, topics[1], ros_io.SENSOR_QOS)
                except NameValidationException as exc:
                    endpoint.close()
                    raise ConfigError(f"pose_topic/twist_topic: invalid topic name {topics} "
                                      f"({str(exc).splitlines()[0]})") from None
                core = MockVehicleCore(spec, now, log=log, signer=signer)
                link: SimulatedLink[Any] | None = (SimulatedLink(prm.link_faults, prm.mavlink_fault_seed, k)
                                                   if prm.link_faults else None)
                self.vehicles.append(_Vehicle(core, endpoint, pose_pub, twist_pub, prm.frame_id, tag, link))
                m = spec.model
                logger.info(
                    f"mock PX4 vehicle {k}: sysid {core.autopilot.system_id}, UDP {prm.mavlink_address}:{ap_port} -> "
                    f"{cl_port}, start {spec.initial_position} m NED, mass {m.mass:g} kg x{m.mass_scale:g}, "
                    f"physics {spec.physics_hz:g} Hz (loop {prm.loop_hz:g} Hz), mocap {spec.mocap.mocap_hz:g} Hz on "
                    f"{topics[0]}, MAVLink signing {'on' if signer is not None else 'off'}")
        except BaseException:
            self.close()
            raise
        self._physics = FleetPhysics([v.core.model for v in self.vehicles])
        self._cameras: FleetCameras | None = None
        self._remote_poses: dict[int, PolledSubscription[Any]] = {}
        self._bearing_pubs: dict[tuple[int, int], Publisher] = {}
        if prm.cameras is not None:
            self._cameras = FleetCameras(prm.cameras, prm.ids)
            self._bearing_msg = Vector3Stamped()
            self._bearing_msg.header.frame_id = prm.frame_id
            for i, j in prm.cameras.edges:
                topic = ros_io.BEARING_TOPIC.replace("{id}", str(i)).replace("{j}", str(j))
                self._bearing_pubs[(i, j)] = self.create_publisher(Vector3Stamped, topic, ros_io.SENSOR_QOS)
            # Vehicles simulated elsewhere (mock_vehicle: all but its own) are seen where their motion capture is.
            self._remote_poses = {
                j: PolledSubscription(self, PoseStamped, ros_io.topic_for(prm.pose_topic, j), ros_io.SENSOR_QOS,
                                      PolledGroup(), convert=ros_io.pose_to_ned)
                for j in prm.cameras.others(prm.ids)}
            cam = prm.cameras.specs[0]
            logger.info(f"cameras: {len(prm.cameras.specs)} per vehicle, {cam.hfov_deg:g} x {cam.vfov_deg:g} deg, "
                        f"{cam.rate_hz:g} Hz, {cam.pixel_std_px:g} px noise, latency {cam.latency_s:g} s; "
                        f"bearings on {len(self._bearing_pubs)} edge(s)")
        self.acks = AckTracker(prm.ids)
        # With signing, only tagged answers of the flight's controllers (or fly, sender 0) step the clock.
        self._ack_auth = FormationAuth.from_signing_key(prm.signing_key, 0)
        self._ack_senders = frozenset((0, *prm.ids))
        if self.lockstep:
            self._clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, ros_io.LATCHED_QOS)
            self._clock_msg = Clock()
            self._ack_sub: PolledSubscription[LockstepAnswer] = PolledSubscription(
                self, LockstepAnswer, ACK_TOPIC, ros_io.LOCKSTEP_QOS, PolledGroup())

            logger.info(f"clock lockstep: /clock from 0 in {1e3 / prm.loop_hz:g} ms steps, waiting for every "
                        f"controller at each {prm.control_hz:g} Hz tick (bound {prm.lockstep_timeout_s:g} s wall)")
        if prm.link_faults:
            logger.info("MAVLink faults on the fleet's clock: " + "; ".join(
                f"{d} [{spec.text() or 'none'}]" for d, spec in prm.link_faults.items())
                + f", seed {prm.mavlink_fault_seed}")
        # One poll() per iteration tells which sockets have data: cheaper than a failing recvfrom() per vehicle.
        self._poll = select.poll()
        self._by_fd: dict[int, _Vehicle] = {}
        for veh in self.vehicles:
            self._poll.register(veh.endpoint.fileno(), select.POLLIN)
            self._by_fd[veh.endpoint.fileno()] = veh

    def publish_clock(self, t_ns: int) -> None:
        """Lockstep: publish ``/clock`` = ``t_ns`` [ns, simulated]."""
        sec, nsec = divmod(t_ns, 1_000_000_000)
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
        self._clock_pub.publish(self._clock_msg)

    def wait_acks(self, timeout_s: float) -> None:
        """Lockstep: block until a controller answer is waiting or ``timeout_s`` [s, wall] has passed."""
        self._ack_sub.wait(timeout_s, self.context)

    def take_acks(self) -> None:
        """Lockstep: account for every controller answer that arrived."""
        for msg, _rx in self._ack_sub.take_all():
            verdict = self._ack_auth.check(msg, ACK_TOPIC, self._ack_senders)
            if not verdict.accepted:
                refused = sum(self._ack_auth.refused().values())
                if refused == 1 or refused % 100 == 0:  # the first, then every 100th: a flood cannot flood the log
                    self.get_logger().error(f"{ACK_TOPIC}: answer refused ({verdict.value}, sender "
                                            f"{int(msg.auth.sender_id)}; {refused} refused so far)")
                continue
            self.acks.take(encode_ack(msg.t_ns, msg.ticked, msg.finished))

    def step(self, now: float, ros_now_ns: int | None = None) -> None:
        """One loop iteration at ``now`` [s, monotonic or simulated]: every vehicle's MAVLink in, step, MAVLink out,
        mocap. ``ros_now_ns``: the ROS time [ns] of ``now`` for the stamps (lockstep: simulated); None = read the
        node's clock."""
        info = None
        readable = {self._by_fd[fd] for fd, _ in self._poll.poll(0)}
        # One vectorised physics step for the fleet (mock.fleet_physics), then each vehicle's autopilot in turn;
        # in lockstep a simulated link (the fault relay's model on simulated time) sits between it and its socket.
        physics = self._physics.advance_to(now, [veh.core.setpoint(now) for veh in self.vehicles])
        for veh, (steps, skipped, clamps) in zip(self.vehicles, physics, strict=True):
            received = veh.endpoint.receive() if veh in readable else ()
            link = veh.link
            if link is not None:
                received = link.down(now, received)
            out = veh.core.after_physics(now, received, steps, skipped, clamps)
            veh.endpoint.send(out.frames if link is None else link.up(now, out.frames))
            if out.events:
                info = info or self.get_logger().info
                for text in out.events:
                    info(veh.tag + text)
            if not out.mocap:
                continue
            if ros_now_ns is None:  # one clock read per iteration; stamps are capture times on the ROS clock
                ros_now_ns = self.get_clock().now().nanoseconds
            pose, twist, cdr, pose_pub, twist_pub = veh.pose, veh.twist, veh.cdr, veh.pose_pub, veh.twist_pub
            for s in out.mocap:
                sec, nsec = divmod(ros_now_ns - round((now - s.capture_time) * 1e9), 1_000_000_000)
                # ros_io converts NED/FRD -> ENU/FLU into the scratch messages; publish(bytes) skips rclpy's
                # message conversion and serialisation (2.4x cheaper per sample, measured; see MocapCdr).
                pose_pub.publish(cdr.pose(sec, nsec, ros_io.fill_pose(pose, s.p, s.R)))
                twist_pub.publish(cdr.twist(sec, nsec, ros_io.fill_twist(twist, s.v, s.omega)))
        if self._cameras is not None:
            self._publish_bearings(now, ros_now_ns)
        self.stats["iterations"] += 1

    def _publish_bearings(self, now: float, ros_now_ns: int | None) -> None:
        """The camera detections due by ``now``, each stamped with its image time."""
        assert self._cameras is not None
        for j, sub in self._remote_poses.items():
            if sub.poll(now) and sub.has_value:
                self._cameras.set_remote(j, sub.value[0])
        found = self._cameras.step(now, {v.core.vehicle_id: (v.core.model.p, v.core.model.R) for v in self.vehicles})
        if not found:
            return
        if ros_now_ns is None:
            ros_now_ns = self.get_clock().now().nanoseconds
        msg = self._bearing_msg
        for d in found:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                ros_now_ns - round((now - d.image_time) * 1e9), 1_000_000_000)
            self._bearing_pubs[(d.observer, d.target)].publish(ros_io.fill_bearing(msg, d.g))

    def fell_behind(self, periods: int, late_s: float) -> None:
        """The loop missed ``periods`` deadlines (it was ``late_s`` [s] late): count, log once."""
        self.stats["skipped_periods"] += periods
        self._log(LOOP_BEHIND, f"{periods} period(s), {late_s * 1e3:.0f} ms late")

    def lockstep_summary(self, sim_s: float, wall_s: float, wait_s: float, ticks: int) -> dict[str, Any]:
        """Lockstep figures (fly's report reads them from the log line :data:`SUMMARY_TAG`)."""
        return {"sim_s": round(sim_s, 3), "wall_s": round(wall_s, 3),
                "real_time_factor": round(sim_s / max(wall_s, 1e-9), 3), "control_ticks": ticks,
                "wait_wall_s": round(wait_s, 3), "vehicles": len(self.vehicles),
                "faults": [{"vehicle": k, "t_s": t * 1e-9} for k, t in self.acks.faulted],
                "released": sorted(self.acks.released), "refused_answers": self._ack_auth.refused()}

    def summary(self) -> str:
        """One line of run statistics (the bench parses it); physics figures are the slowest vehicle's."""
        s = self.stats
        elapsed = max(time.monotonic() - float(s["start"]), 1e-9)
        cores = [v.core for v in self.vehicles]
        steps = min(c.stats.steps for c in cores)
        skipped = max(c.stats.skipped_s for c in cores)
        hz = self.params.vehicles[0].physics_hz
        return (f"physics: {steps} steps in {elapsed:.2f} s ({steps / elapsed:.1f} Hz, target {hz:g}), "
                f"skipped {skipped:.3f} s (slowest of {len(cores)} vehicle(s)); "
                f"loop: {s['iterations']} iterations ({s['iterations'] / elapsed:.1f} Hz, target "
                f"{self.params.loop_hz:g}), {s['skipped_periods']} periods skipped; "
                f"mocap: {sum(c.stats.mocap for c in cores)} published, {sum(c.stats.dropped for c in cores)} "
                f"dropped; mavlink: {sum(v.endpoint.rx_datagrams for v in self.vehicles)} rx, "
                f"{sum(v.endpoint.tx_datagrams for v in self.vehicles)} tx datagrams, "
                f"{sum(v.endpoint.rx_junk for v in self.vehicles)} junk rx, "
                f"{sum(v.endpoint.rx_rejected for v in self.vehicles)} rejected by signing{self._link_summary()}")

    def _link_summary(self) -> str:
        """``; link up: L lost of N; link down: ...`` over the vehicles when the fleet applies MAVLink faults."""
        links = [v.link for v in self.vehicles if v.link is not None]
        if not links:
            return ""
        up = (sum(k.up_model.stats.lost for k in links), sum(k.up_model.stats.received for k in links))
        down = (sum(k.down_model.stats.lost for k in links), sum(k.down_model.stats.received for k in links))
        return f"; link up: {up[0]} lost of {up[1]}; link down: {down[0]} lost of {down[1]}"

    def close(self) -> None:
        """Release the UDP sockets."""
        for v in self.vehicles:
            v.endpoint.close()


def spin(node: MockFleetNode, stop: StopSignals, service_hz: float = SERVICE_HZ) -> None:
    """Run ``node`` until ``stop``: a deadline loop at the node's ``loop_hz`` without executor work per iteration.

    Deadlines sit on a fixed grid (as rcl timers do): after a stall the loop runs once at once and skips the
    missed deadlines (no burst). It never sleeps longer than one period and checks ``stop`` on every pass, so a
    signal ends it within a period even when the machine starves it. The executor only serves services
    (``spin_once(timeout_sec=0)``) at ``service_hz``.
    """
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    period = 1.0 / node.params.loop_hz
    service_period = 1.0 / service_hz
    deadline = time.monotonic()
    next_service = deadline + service_period
    try:
        while not stop:
            now = time.monotonic()
            if now < deadline:
                time.sleep(deadline - now)  # < one period: the deadline is never further ahead
                continue
            late = now - deadline
            if late >= period:
                missed = int(late / period)
                deadline += missed * period
                node.fell_behind(missed, late)
            deadline += period
            node.step(now)
            if now >= next_service:
                executor.spin_once(timeout_sec=0.0)
                next_service = now + service_period
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)


def _wait_for(node: MockFleetNode, stop: StopSignals, t_ns: int, bound_s: float, what: str) -> float:
    """Lockstep: wait (wall clock, bounded by ``bound_s``) until every waited-for controller answered ``t_ns``.

    While it waits, ``/clock`` is published again every :data:`CLOCK_REPEAT_S` (it is best effort for rclpy's
    subscribers); the vehicles are not stepped, so nothing they send depends on how long the wait took (before the
    start, a first HEARTBEAT sent while a controller's socket was not bound yet would be lost, and the flight would
    start a heartbeat period later). Then one step at ``t``: at a tick, the answers act at once, as PX4's lockstep
    applies the actuator outputs before the next physics step.
    Controllers still missing at the bound are lockstep faults (logged, never waited for again). Returns the
    wall time waited [s].
    """
    start = time.monotonic()
    repeat = start + CLOCK_REPEAT_S
    while not stop:
        node.take_acks()
        missing = node.acks.missing(t_ns)
        if not missing:
            break
        wall = time.monotonic()
        if wall - start >= bound_s:
            node.acks.fault(missing, t_ns)
            node.get_logger().error(
                f"{LOCKSTEP_FAULT}: controller(s) of vehicle(s) {list(missing)} did not answer {what} at "
                f"t = {t_ns * 1e-9:.3f} s within {bound_s:g} s (wall clock); no longer waited for")
            break
        if wall >= repeat:
            node.publish_clock(t_ns)
            repeat = wall + CLOCK_REPEAT_S
        # Blocks until an answer arrives (no polling: a poll loop's cost grows with the wall time a tick takes,
        # which grows with the fleet); bounded so that a stop signal, the repeat and the bound are seen in time.
        node.wait_acks(min(WAIT_BLOCK_MAX_S, repeat - wall, start + bound_s - wall))
    waited = time.monotonic() - start
    node.step(t_ns * 1e-9, t_ns)  # what the answers sent acts from this step's time on
    return waited


def spin_lockstep(node: MockFleetNode, stop: StopSignals, service_hz: float = SERVICE_HZ) -> None:
    """Run ``node`` in lockstep until ``stop``: the fleet owns simulated time (ros/lockstep.py).

    The clock stays at 0 until every controller is ready (its ack at 0), then moves in loop steps
    ``1 / loop_hz`` as fast as the machine allows: step every vehicle at ``t`` (physics to exactly ``t`` in steps
    of at most 1/physics_hz, MAVLink, motion capture stamped ``t``), and when ``t`` fires the controllers' timer,
    publish ``/clock`` = ``t`` and wait for every controller's answer. With nobody left to wait for (every mission
    over), the loop paces itself on the wall clock so that the vehicles' last seconds still pass; the summary's
    real-time factor is taken up to that moment.
    """
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    prm = node.params
    step_ns = round(1e9 / prm.loop_hz)
    ticks = TickSchedule(timer_period_ns(prm.control_hz))
    service_period_ns = round(1e9 / service_hz)
    wall0 = time.monotonic()
    next_service, next_service_ns = wall0 + SERVICE_MAX_GAP_S, service_period_ns
    t_ns, n_ticks, wait_s = 0, 0, 0.0
    try:
        node.publish_clock(0)
        wait_s += _wait_for(node, stop, 0, prm.lockstep_start_timeout_s, "ready")
        # Every controller is ready; let DDS discovery settle (wall time, the clock stays at 0) so that observers
        # such as fly's recorder see the first states too. It cannot change the flight: nothing moves meanwhile.
        settle = time.monotonic() + prm.lockstep_settle_s
        while not stop and time.monotonic() < settle:
            time.sleep(0.05)
        wall0 = time.monotonic()
        wait_s = 0.0
        active: tuple[float, float] | None = None  # (simulated, wall) [s] when the last mission ended
        while not stop:
            t_ns += step_ns
            node.step(t_ns * 1e-9, t_ns)
            if ticks.fires(t_ns):
                # /clock only where a controller's timer fires: every /clock message wakes the formation process's
                # executor once per node (rclpy gives each node its own /clock subscription), and nothing there
                # reads time between ticks (the links are driven by the tick, the mocap stamps carry their time).
                node.publish_clock(t_ns)
                n_ticks += 1
                if node.acks.waited():
                    wait_s += _wait_for(node, stop, t_ns, prm.lockstep_timeout_s, "its control tick")
            if not node.acks.waited():
                if active is None:
                    active = (t_ns * 1e-9, time.monotonic() - wall0)
                time.sleep(step_ns * 1e-9)  # every mission over: real time from here
            # Parameter services at service_hz of simulated time (at least once a wall second): on the wall clock
            # alone their cost per simulated second would grow as the fleet slows down.
            wall = time.monotonic()
            if t_ns >= next_service_ns or wall >= next_service:
                executor.spin_once(timeout_sec=0.0)
                next_service = wall + SERVICE_MAX_GAP_S
                next_service_ns = t_ns + service_period_ns
    finally:
        sim_s, wall_s = active if active is not None else (t_ns * 1e-9, time.monotonic() - wall0)
        summary = node.lockstep_summary(sim_s, wall_s, wait_s, n_ticks)
        node.get_logger().info(SUMMARY_TAG + json.dumps(summary))
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)


def run_node(args: Sequence[str] | None, prog: str, make_node: Callable[[list[str]], MockFleetNode],
             schema: Schema) -> int:
    """The process around a mock node: ROS up, node, :func:`spin` until SIGINT/SIGTERM, everything down.
    ``--help`` prints the node's ``schema`` and returns 0 before ROS starts.

    Returns:
        The exit code: 0 on a signal, 2 on a bad configuration (one line on stderr), 1 on a failure in flight.
    """
    argv = list(sys.argv if args is None else args)
    if wants_help(argv):
        print(schema.help_text(prog), end="")
        return EXIT_OK
    node: MockFleetNode | None = None
    code = EXIT_OK
    with StopSignals() as stop:
        # The mock is the vehicle: nothing to make safe, so a loop stuck past the grace just ends the process.
        watchdog = StopWatchdog(stop, prog, lambda: EXIT_OK, lambda: 5.0).start()
        try:
            with stop.starting():  # a signal abandons a slow start-up (config load, sockets) at once
                rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except StartupInterrupted:
            watchdog.done()
            return EXIT_OK
        except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
            print(f"{prog}: error: cannot initialise ROS: {exc}".replace("\n", " "), file=sys.stderr)
            watchdog.done()
            return EXIT_CONFIG
        try:
            with stop.starting():
                node = make_node(argv)
            if node.lockstep:
                spin_lockstep(node, stop)
            else:
                spin(node, stop)
            watchdog.shutting_down()
            node.get_logger().info(f"stopped by signal {stop.name}; {node.summary()}")
        except StartupInterrupted:
            print(f"{prog}: stopped by signal {stop.name} during start-up", file=sys.stderr)
            code = EXIT_OK
        except KeyboardInterrupt:
            code = EXIT_OK
        except BpeError as exc:
            print(f"{prog}: error: {exc}".replace("\n", " "), file=sys.stderr)
            code = EXIT_CONFIG if node is None else EXIT_FAILED
        finally:
            watchdog.shutting_down()
            if node is not None:
                node.close()
                node.destroy_node()
            rclpy.try_shutdown()
            watchdog.done()
    return code


def run(args: Sequence[str] | None = None) -> int:
    """Run the fleet until SIGINT/SIGTERM; returns the exit code (0 on a signal, 2 on a bad configuration)."""
    return run_node(args, "mock_fleet", lambda argv: MockFleetNode("mock_fleet", read_fleet_parameters),
                    PARAMETERS)


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point (``mock_fleet``)."""
    sys.exit(run(args))


if __name__ == "__main__":
    main()
