"""Which processes a formation flight starts, with which parameters and environment (pure: no rclpy, no launch).

``plan_formation`` is the one function both ``scripts/fly`` (through ``runner.py``) and
``launch/formation.launch.py`` call, so a flight on mock vehicles and a ``ros2 launch`` on a real install start
the same set of nodes with the same parameters. Two layouts of the same nodes:

- ``fleet`` (the default): one ``mock_fleet`` process simulates every vehicle (left out for real vehicles / PX4
  SITL) and one ``formation`` process hosts every vehicle's controller node - one ground computer flying the
  formation over MAVLink radios, as in the paper's experiment. Cheapest: two rclpy processes whatever the size.
- ``per-vehicle``: one ``mock_vehicle`` per agent, then the leader (agent 1) and the followers in id order
  (``leader`` / ``follower``), each in its own process: the shape of one computer per vehicle. In lockstep
  (``clock="lockstep"``) one ``mock_fleet`` simulates the vehicles instead, since one process owns simulated time.

Mocks start first so the autopilot ports are bound before a controller talks to them.

Isolation (so that flights and tests side by side do not hear each other): every flight gets its own
``ROS_DOMAIN_ID``, DDS over UDP on this host only (:data:`DDS_ENV`) and a MAVLink UDP port offset added to the SITL
ports of every vehicle (``mavlink/px4.py: sitl_ports``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.ros.lockstep import CLOCK_LOCKSTEP, CLOCK_REAL, CLOCKS

PACKAGE = "bpe_quadrotor_ros"
# The module behind every ROS executable (setup.py's console scripts name the same; test_install checks); the
# flights start the first five, preflight runs before them.
EXECUTABLE_MODULES: dict[str, str] = {
    "follower": f"{PACKAGE}.nodes.follower",
    "leader": f"{PACKAGE}.nodes.leader",
    "formation": f"{PACKAGE}.nodes.formation",
    "mock_vehicle": f"{PACKAGE}.mock.vehicle_node",
    "mock_fleet": f"{PACKAGE}.mock.fleet_node",
    "preflight": f"{PACKAGE}.nodes.preflight",
}

# ROS_DOMAIN_ID values that map to valid DDS ports on Linux (RTPS port rule with the default ephemeral range).
DOMAIN_ID_MAX = 101
# Largest port offset that keeps 14580 + (n - 1) + offset below 65536 for a generous formation size.
PORT_OFFSET_MAX = 50_000

# AMSL altitude [m] of the mock vehicle's floor (mock/autopilot.py Px4Params.origin_alt_m, PX4 SITL's default
# home). The controllers turn their take-off height into PX4's AMSL param7 with it (node_params home_amsl_m).
MOCK_HOME_AMSL_M = 488.0

ParamValue = bool | int | float | str | Sequence[float] | Sequence[int] | Sequence[str]

LAYOUT_FLEET = "fleet"
LAYOUT_PER_VEHICLE = "per-vehicle"
LAYOUTS = (LAYOUT_FLEET, LAYOUT_PER_VEHICLE)
HOST_NODE = "formation"  # the formation process's host node (nodes/formation.py HOST_NAME)
MULTI_NODE_EXECUTABLES = frozenset({"formation"})  # mock_fleet is one node for every vehicle: it may be named


class ConfigLike(Protocol):
    """The part of ``config.schema.FormationConfig`` the plan reads: ``agents`` (sorted by id 1..n, each with ``id``
    and ``role``, optionally ``spawn``), ``trajectory.sample(t)``, ``mission.duration_s`` and ``rates.mocap_hz``."""

    @property
    def agents(self) -> Sequence[Any]: ...

    @property
    def rates(self) -> Any: ...

    @property
    def trajectory(self) -> Any: ...

    @property
    def mission(self) -> Any: ...


def format_param(value: ParamValue) -> str:
    """A parameter value as rclpy parses it from ``-p name:=value`` (YAML), keeping its type.

    Floats always carry a decimal point (rclpy refuses an int for a double parameter); lists are YAML flow
    sequences; strings are passed as they are (quoted when YAML would read them as another type).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"parameter value must be finite, got {value!r}")
        return repr(value)
    if isinstance(value, str):
        if value == "" or value.lower() in ("true", "false", "yes", "no", "on", "off", "null", "~") or _numeric(value):
            return "'" + value.replace("'", "''") + "'"
        return value
    items: list[ParamValue] = list(value)
    if not items:
        raise ConfigError("parameter value: empty lists have no type for rclpy")
    return "[" + ", ".join(format_param(v) for v in items) + "]"


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class ProcessSpec:
    """One process of a flight.

    Attributes:
        name: unique readable name (``mock_vehicle_2``, ``leader_1``, ``follower_3``, ``mock_fleet``,
            ``formation``), also its log file stem.
        executable: console script name, a key of :data:`EXECUTABLE_MODULES`
            (``mock_vehicle``, ``leader``, ``follower``, ``mock_fleet``, ``formation``).
        kind: ``"mock"`` (vehicles) or ``"controller"`` (leader and/or followers; its exit ends the mission).
        vehicle_ids: agent ids k (1 = leader) the process serves.
        parameters: ROS parameters as ordered ``(name, value)`` pairs (every node of the process gets them).
        node_parameters: per-node sections ``(node name, ((name, value), ...))`` for a process that hosts several
            nodes; given to it as a ``--params-file`` (:meth:`params_file_text`).
        remaps: ROS remapping rules ``(from, to)`` (``-r from:=to``), e.g. ``("formation:__node", "formation_2")``
            renames only the node named ``formation`` of a process hosting several.
    """

    name: str
    executable: str
    kind: str
    vehicle_ids: tuple[int, ...]
    parameters: tuple[tuple[str, ParamValue], ...]
    node_parameters: tuple[tuple[str, tuple[tuple[str, ParamValue], ...]], ...] = ()
    remaps: tuple[tuple[str, str], ...] = ()

    @property
    def hosts_several_nodes(self) -> bool:
        """The process holds several nodes (``formation``): a node-name remap would rename every one of them."""
        return self.executable in MULTI_NODE_EXECUTABLES

    @property
    def vehicle_id(self) -> int:
        """The one vehicle of a per-vehicle process (ValueError for a fleet or formation process)."""
        if len(self.vehicle_ids) != 1:
            raise ValueError(f"{self.name} serves vehicles {list(self.vehicle_ids)}, not one")
        return self.vehicle_ids[0]

    @property
    def module(self) -> str:
        """Python module that runs it (``python -m <module>``)."""
        return EXECUTABLE_MODULES[self.executable]

    def parameter_dict(self) -> dict[str, ParamValue]:
        """Parameters as a dict (what ``launch_ros.actions.Node(parameters=[...])`` takes)."""
        return dict(self.parameters)

    def ros_args(self) -> tuple[str, ...]:
        """``--ros-args -p name:=value ... -r from:=to ...`` for the command line."""
        args: list[str] = ["--ros-args"]
        for name, value in self.parameters:
            args += ["-p", f"{name}:={format_param(value)}"]
        for source, target in self.remaps:
            args += ["-r", f"{source}:={target}"]
        return tuple(args)

    def params_file_text(self) -> str:
        """The ``--params-file`` YAML of :attr:`node_parameters` ('' when there are none)."""
        if not self.node_parameters:
            return ""
        lines: list[str] = []
        for node, params in self.node_parameters:
            lines += [f"{node}:", "  ros__parameters:"]
            lines += [f"    {name}: {format_param(value)}" for name, value in params]
        return "\n".join(lines) + "\n"

    def command(self, python: str, params_file: str | None = None) -> tuple[str, ...]:
        """Full argv: ``python -m bpe_quadrotor_ros.nodes.<executable> --ros-args ...``.

        ``params_file``: where :meth:`params_file_text` was written (required when there are node parameters).
        """
        if self.node_parameters and not params_file:
            raise ConfigError(f"{self.name}: per-node parameters need a --params-file path")
        extra = ("--params-file", params_file) if self.node_parameters and params_file else ()
        return (python, "-m", self.module, *self.ros_args(), *extra)


@dataclass(frozen=True)
class LaunchPlan:
    """Everything a flight starts.

    Attributes:
        config_file: experiment YAML (absolute path) every node reads.
        duration_s: formation phase length [s] passed to the controllers.
        domain_id: ROS_DOMAIN_ID of every process of the flight.
        port_offset: MAVLink UDP port offset of every vehicle.
        processes: mocks first (id order), then the controllers (leader first, followers in id order).
        env: environment variables to set in every child.
        layout: ``"fleet"`` or ``"per-vehicle"`` (see the module docstring).
        clock: ``"real"`` (wall clock) or ``"lockstep"`` (the fleet owns simulated time, ros/lockstep.py).
    """

    config_file: str
    duration_s: float
    domain_id: int
    port_offset: int
    processes: tuple[ProcessSpec, ...]
    env: tuple[tuple[str, str], ...] = field(default=())
    layout: str = LAYOUT_FLEET
    clock: str = CLOCK_REAL

    @property
    def mocks(self) -> tuple[ProcessSpec, ...]:
        return tuple(p for p in self.processes if p.kind == "mock")

    @property
    def controllers(self) -> tuple[ProcessSpec, ...]:
        return tuple(p for p in self.processes if p.kind == "controller")

    @property
    def vehicle_ids(self) -> tuple[int, ...]:
        return tuple(k for p in self.controllers for k in p.vehicle_ids)

    def process(self, name: str) -> ProcessSpec:
        """The process called ``name`` (KeyError if none)."""
        for p in self.processes:
            if p.name == name:
                return p
        raise KeyError(name)

    def environment(self, base: Mapping[str, str]) -> dict[str, str]:
        """``base`` (e.g. ``os.environ``) with the flight's isolation variables set, and without the DDS variables
        of :data:`DDS_OVERRIDDEN` that the plan does not set (an inherited ``ROS_LOCALHOST_ONLY=1`` would force
        rmw_fastrtps's localhost set-up, shared memory included, and an inherited profile would replace the plan's)."""
        return flight_environment(base, self.env)


# Fast DDS transports of every flight process: UDP on the loopback interface only, no shared memory. Fast DDS 2.14's
# shared-memory transport can hang a process whose peer was killed (SIGKILL, a crash) while it held a port (Fast-DDS
# GitHub #6484 and #6485, and older reports); a call into DDS then blocks with Python's lock held, so not even the
# stop watchdog runs. Crash isolation between the processes of one computer is what failure propagation relies on.
# The profile (dds_udp_localhost.xml) is read under ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: under LOCALHOST,
# rmw_fastrtps (Jazzy) installs shared memory plus UDP itself, whatever FASTDDS_BUILTIN_TRANSPORTS says. Measured
# against shared memory, it costs nothing measurable (docs/measurements.md, dds_transport_cpu).
DDS_PROFILE = Path(__file__).resolve().with_name("dds_udp_localhost.xml")
DDS_ENV = (("ROS_AUTOMATIC_DISCOVERY_RANGE", "SYSTEM_DEFAULT"), ("FASTRTPS_DEFAULT_PROFILES_FILE", str(DDS_PROFILE)))
# ``shm``: rmw_fastrtps's own localhost set-up (shared memory plus UDP), for measuring what the profile costs; a
# killed process may then hang the others. ``subnet``: UDP only, discovery over the subnet, for a formation split
# over several computers (docs/architecture.md section 5); under SUBNET Fast DDS's built-in transports are used, so
# FASTDDS_BUILTIN_TRANSPORTS does choose them.
DDS_UDP, DDS_SHM, DDS_SUBNET = "udp", "shm", "subnet"
# Variables of the caller's environment that would change a flight's DDS set-up; a plan sets those it needs.
DDS_OVERRIDDEN = ("ROS_LOCALHOST_ONLY", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                  "FASTDDS_BUILTIN_TRANSPORTS")
# The profile's discovery reaches participant indices 0 to 63 of the host (maxInitialPeersRange): two processes
# with higher indices would never discover each other, so a flight on it starts at most this many processes.
DDS_MAX_PROCESSES = 62  # and two for fly's own participants (the domain check, the recorder)
DDS_CHOICES = (DDS_UDP, DDS_SHM, DDS_SUBNET)
_DDS_ENVS = {
    DDS_UDP: DDS_ENV,
    DDS_SHM: (("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),),
    DDS_SUBNET: (("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"), ("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")),
}


def flight_environment(base: Mapping[str, str], env: Iterable[tuple[str, str]]) -> dict[str, str]:
    """``base`` without :data:`DDS_OVERRIDDEN`, then ``env`` (:func:`isolation_env`) over it."""
    out = {k: v for k, v in base.items() if k not in DDS_OVERRIDDEN}
    out.update(env)
    return out


@contextmanager
def flight_dds(dds: str | None = DDS_UDP) -> Iterator[None]:
    """Within the block, participants that this process makes get a flight's DDS set-up (``dds``, as its children
    get from :func:`isolation_env`); the environment is restored after it.

    For fly's own participants (its domain check, its monitor and recorder): with rmw_fastrtps's localhost defaults
    the monitor's UDP socket kept the system's 212 kB receive buffer, and in a 100-vehicle lockstep flight it dropped
    thousands of the fleet's motion-capture datagrams (``ss -uamp``: its socket's drop counter), so the recording
    and the report made from it lost samples. Fast DDS reads the profile file once per process, at its first
    participant: make that one inside this block. In a process that made participants before, the profile no longer
    takes effect and ``SYSTEM_DEFAULT`` would give Fast DDS's built-in transports on every interface: there pass
    ``dds=None``, rmw_fastrtps's localhost set-up (this host only, the system's socket buffers).
    """
    if dds is not None and dds not in _DDS_ENVS:
        raise ConfigError(f"dds: must be one of {', '.join(DDS_CHOICES)}, got {dds!r}")
    env = _DDS_ENVS[dds] if dds is not None else (("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),)
    saved = {k: os.environ.get(k) for k in (*DDS_OVERRIDDEN, *(k for k, _ in env))}
    try:
        for k in DDS_OVERRIDDEN:
            os.environ.pop(k, None)
        os.environ.update(dict(env))
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def isolation_env(domain_id: int, dds: str = DDS_UDP) -> tuple[tuple[str, str], ...]:
    """Environment that keeps a flight's DDS traffic on this host and in its own domain, over UDP only
    (:data:`DDS_ENV`; ``dds``: see :func:`plan_formation`)."""
    if dds not in _DDS_ENVS:
        raise ConfigError(f"dds: must be one of {', '.join(DDS_CHOICES)}, got {dds!r}")
    return (
        ("ROS_DOMAIN_ID", str(domain_id)),
        *_DDS_ENVS[dds],
        ("ROS_STATIC_PEERS", ""),
        ("PYTHONUNBUFFERED", "1"),  # child logs reach their files as they happen, also when killed
    )


def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"{name}: must be an integer in [{lo}, {hi}], got {value!r}")


def plan_formation(
    config: ConfigLike,
    config_file: str,
    *,
    domain_id: int,
    port_offset: int = 0,
    duration_s: float | None = None,
    mock_vehicles: bool = True,
    mock_parameters: Mapping[int, Mapping[str, ParamValue]] | None = None,
    controller_parameters: Mapping[int, Mapping[str, ParamValue]] | None = None,
    layout: str = LAYOUT_FLEET,
    signing_key_file: str | None = None,
    clock: str = CLOCK_REAL,
    dds: str = DDS_UDP,
    formation_processes: int = 1,
) -> LaunchPlan:
    """The processes of one formation flight.

    Args:
        config: the loaded experiment (``config.yaml_loader.load_config``): agents sorted by id 1..n, agent 1 the
            leader.
        config_file: path of the experiment YAML, passed to every node as ``config_file``.
        domain_id: ROS_DOMAIN_ID of the flight, in [0, 101].
        port_offset: MAVLink UDP port offset (>= 0) added to the SITL ports of every vehicle.
        duration_s: formation phase length [s] (> 0); None: the config's ``mission.duration_s``.
        mock_vehicles: start a mock vehicle per agent (False on PX4 SITL or real vehicles).
        mock_parameters: extra mock parameters per vehicle id (noise, dropout, ...), override the plan's. The
            fleet simulates every vehicle with one set: there they must be the same for every vehicle.
        controller_parameters: extra leader/follower parameters per vehicle id (the formation process gets them
            as per-node sections of a params file).
        layout: ``"fleet"`` (mock_fleet + formation, the default) or ``"per-vehicle"`` (a process per node).
        signing_key_file: MAVLink 2 signing: the key file every mock and every controller gets as
            ``signing_key_file`` (docs/px4.md section 12); None: unsigned. The plan holds the path, never the key.
        clock: ``"real"`` (default) or ``"lockstep"``: the mock fleet owns simulated time (``clock:=lockstep``)
            and every controller runs on it (``use_sim_time:=true``) and answers it (nodes/lockstep_answer.py);
            mock vehicles only. One process owns time, so in lockstep the per-vehicle layout keeps a process per
            controller but simulates the vehicles in one ``mock_fleet`` (mock parameters: one set for all).
        dds: ``"udp"`` (default: DDS over UDP on this host only, :data:`DDS_ENV`), ``"shm"`` (Fast DDS shared
            memory plus UDP, to measure what UDP costs; no crash isolation) or ``"subnet"`` (UDP over the subnet:
            a formation over several computers).
        formation_processes: the fleet layout's controllers in this many ``formation`` processes, each flying a
            contiguous block of ids (``-p ids:=[...]``) and named ``formation_1``, ``formation_2``, ... (process and
            host node): on a computer with several cores they tick in parallel. 1: one ``formation`` process.

    Returns:
        The plan. Each mock starts on the floor under its agent's desired position at t = 0
        (``initial_position`` = x, y of p_i*(0) [m, NED]; the fleet reads it from the experiment itself), so the
        take-off ends near the formation; with mocks the controllers get ``home_amsl_m`` = ``MOCK_HOME_AMSL_M``
        (the mock's floor altitude, for take-off param7).

    Raises:
        ConfigError: bad domain id, port offset, duration, layout or agent list; per-vehicle mock parameters in
            the fleet layout or in lockstep; lockstep without mock vehicles.
    """
    if layout not in LAYOUTS:
        raise ConfigError(f"layout: must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if isinstance(formation_processes, bool) or not isinstance(formation_processes, int) or not (
            1 <= formation_processes <= max(1, len(config.agents))):
        raise ConfigError(f"formation_processes: must be an integer from 1 to the number of vehicles "
                          f"({len(config.agents)}), got {formation_processes!r}")
    if formation_processes > 1 and layout != LAYOUT_FLEET:
        raise ConfigError("formation_processes: only the fleet layout hosts controllers in formation processes")
    if clock not in CLOCKS:
        raise ConfigError(f"clock: must be one of {', '.join(CLOCKS)}, got {clock!r}")
    lockstep = clock == CLOCK_LOCKSTEP
    if lockstep and not mock_vehicles:
        raise ConfigError("clock lockstep: needs mock vehicles (the mock_fleet owns the simulated time); real "
                          "vehicles and PX4 SITL fly on the wall clock (--clock real)")
    _check_int("domain_id", domain_id, 0, DOMAIN_ID_MAX)
    _check_int("port_offset", port_offset, 0, PORT_OFFSET_MAX)
    duration = float(config.mission.duration_s if duration_s is None else duration_s)
    if not math.isfinite(duration) or duration <= 0.0:
        raise ConfigError(f"duration_s: must be a finite number > 0, got {duration_s!r}")
    agents = list(config.agents)
    ids = [int(a.id) for a in agents]
    if ids != list(range(1, len(ids) + 1)) or not ids:
        raise ConfigError(f"agents: ids must be 1..n in order, got {ids}")
    if agents[0].role != "leader" or any(a.role != "follower" for a in agents[1:]):
        raise ConfigError("agents: agent 1 must be the only leader, the others followers")
    extra_mock = dict(mock_parameters or {})
    extra_ctrl = dict(controller_parameters or {})
    for name, extra in (("mock_parameters", extra_mock), ("controller_parameters", extra_ctrl)):
        unknown = sorted(set(extra) - set(ids))
        if unknown:
            raise ConfigError(f"{name}: no agent with id {unknown}")

    p0 = config.trajectory.sample(0.0)[0]  # (n, 3) desired positions at t = 0 [m, NED], rows by id
    common: list[tuple[str, ParamValue]] = [("config_file", str(config_file)), ("mavlink_port_offset", port_offset)]
    if signing_key_file is not None:
        if not signing_key_file:
            raise ConfigError("signing_key_file: empty path")
        common.append(("signing_key_file", str(signing_key_file)))
    ctrl_common: list[tuple[str, ParamValue]] = [*common, ("duration_s", duration)]
    if mock_vehicles:
        ctrl_common.append(("home_amsl_m", MOCK_HOME_AMSL_M))
    mocap: list[tuple[str, ParamValue]] = [("mocap_hz", float(config.rates.mocap_hz))]
    if lockstep:
        ctrl_common.append(("use_sim_time", True))
    processes: list[ProcessSpec] = []
    if mock_vehicles and (layout == LAYOUT_FLEET or lockstep):  # in lockstep one process owns time: the fleet
        shared = _fleet_wide(extra_mock, ids)
        params = dict([*common, ("ids", list(ids)), *mocap])
        params.update(shared)
        if lockstep:
            params["clock"] = CLOCK_LOCKSTEP
            params["control_hz"] = _lockstep_rate(config, extra_ctrl, ids)
        processes.append(ProcessSpec("mock_fleet", "mock_fleet", "mock", tuple(ids), tuple(params.items())))
    if layout == LAYOUT_FLEET:
        sections = tuple(
            (f"{a.role}_{int(a.id)}", tuple(extra_ctrl[int(a.id)].items()))
            for a in agents if extra_ctrl.get(int(a.id)))
        for block, group in enumerate(_blocks(ids, formation_processes), start=1):
            name = "formation" if formation_processes == 1 else f"formation_{block}"
            params_ = tuple(ctrl_common) if formation_processes == 1 else (*ctrl_common, ("ids", list(group)))
            processes.append(ProcessSpec(
                name, "formation", "controller", tuple(group), params_,
                tuple(sec for sec in sections if int(sec[0].rsplit("_", 1)[1]) in group),
                () if formation_processes == 1 else ((f"{HOST_NODE}:__node", name),)))
    else:
        if mock_vehicles and not lockstep:
            for row, k in enumerate(ids):
                spawn = getattr(agents[row], "spawn", None)  # the experiment's spawn point, else under the slot
                xy = spawn if spawn is not None else (p0[row][0], p0[row][1])
                params = dict([("id", k), *common, ("initial_position", [float(xy[0]), float(xy[1])]), *mocap])
                params.update(extra_mock.get(k, {}))
                processes.append(ProcessSpec(f"mock_vehicle_{k}", "mock_vehicle", "mock", (k,), tuple(params.items())))
        for a in agents:
            k = int(a.id)
            params = dict([("id", k), *ctrl_common])
            params.update(extra_ctrl.get(k, {}))
            processes.append(ProcessSpec(f"{a.role}_{k}", str(a.role), "controller", (k,), tuple(params.items())))
    if dds == DDS_UDP and len(processes) > DDS_MAX_PROCESSES:
        raise ConfigError(f"{len(processes)} processes: the flight DDS profile discovers at most {DDS_MAX_PROCESSES} "
                          f"on one host (the per-vehicle layout starts two per vehicle; use the fleet layout, fewer "
                          f"formation processes, or dds subnet)")
    return LaunchPlan(
        config_file=str(config_file),
        duration_s=duration,
        domain_id=domain_id,
        port_offset=port_offset,
        processes=tuple(processes),
        env=isolation_env(domain_id, dds),
        layout=layout,
        clock=clock,
    )


def _blocks(ids: Sequence[int], count: int) -> list[list[int]]:
    """``ids`` in ``count`` contiguous blocks of sizes differing by at most one (the first ones larger)."""
    size, extra = divmod(len(ids), count)
    out, start = [], 0
    for b in range(count):
        end = start + size + (1 if b < extra else 0)
        out.append(list(ids[start:end]))
        start = end
    return out


def _lockstep_rate(config: ConfigLike, extra: Mapping[int, Mapping[str, ParamValue]], ids: Sequence[int]) -> float:
    """The one control rate [Hz] of a lockstep flight: the clock owner waits at its period, so every controller
    must tick at it (the experiment's ``rates.control_hz`` unless ``control_hz`` is passed to a controller)."""
    rates = {k: float(extra.get(k, {}).get("control_hz", config.rates.control_hz)) for k in ids}
    if len(set(rates.values())) > 1:
        raise ConfigError(f"clock lockstep: every controller needs the same control_hz (the clock owner waits at one "
                          f"control period), got {rates}")
    return next(iter(rates.values()))


def _fleet_wide(extra: Mapping[int, Mapping[str, ParamValue]], ids: Sequence[int]) -> dict[str, ParamValue]:
    """The mock parameters of a fleet: one set for every vehicle (ConfigError if they differ by vehicle)."""
    if not extra:
        return {}
    sets = [dict(extra.get(k, {})) for k in ids]
    if any(s != sets[0] for s in sets[1:]):
        raise ConfigError("mock parameters differ between vehicles; one mock_fleet (the fleet layout, and every "
                          "layout in lockstep) simulates every vehicle with one set: give the same to all, or fly "
                          "--layout per-vehicle --clock real")
    return sets[0]
