"""The experiment file's schema: the frozen records a file is read into, and the ranges of their values.

A :class:`FormationConfig` is a whole experiment; :func:`~bpe_quadrotor_ros.config.yaml_loader.load_config` and
:func:`~bpe_quadrotor_ros.config.parse.parse_config` build one. The ``MAX_*``/``MIN_*`` constants are the sane
ranges the parser enforces (every rate, duration, distance, time constant and count has one).

Layout (every section but ``name``, ``agents``, ``mission`` and ``trajectory`` optional)::

    name: paper_flight                       # str
    description: "..."                        # optional free text
    defaults:                                 # merged under every agent's own values
      gains: {kp: 5.5, kd: 5.2, n: 5.0, ko: 0.4, k_yaw: 1.0}
      vehicle: {mass: 0.410, thrust_curve: {type: arctan, a: 12.38808, b: 0.01430, c: -0.54490, d: 6.22994}}
    agents:                                   # ids exactly 1..n, agent 1 the leader
      - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0}}
      - {id: 2, role: follower, neighbours: [1]}
      - {id: 3, role: follower, neighbours: [1, 2], yaw_deg: 0.0, vehicle: {mass: 0.42}, spawn: [0.5, 2.0]}
    collision: {r: 0.10, eps1: 0.5, eps2: 0.1, z_floor: 0.001}       # [m]
    limits: {max_accel: 19.62, max_tilt_deg: 45.0}                  # [m/s^2], [deg]
    rates: {control_hz: 33.0, mocap_hz: 100.0}
    safety: {staleness_s: 0.3, geofence_min: [x, y, z], geofence_max: [x, y, z], hold_before_land_s: 2.0,
             on_failure: dependents,                  # or all
             geofence_stop_time_s: 0.3,               # [s] the fence acts on p + v * this
             mocap_max_speed: 10.0, mocap_max_accel: 40.0,                     # [m/s], [m/s^2]
             mocap_max_velocity_error: 3.0, mocap_max_attitude_error_deg: 60.0}  # vs PX4's own estimate
    mission: {duration_s: 130.0, start_tolerance_m: 0.3, rms_window_start_s: 10.0, max_rms_error_m: 0.25}
    preflight: {min_battery_pct: 60.0}        # what preflight wants of the vehicles (docs/hardware.md)
    sim: {dt: 0.01, initial_position_offset_m: 1.5, initial_velocity_offset_mps: 1.0, seed: 0,
          rate_tau: 0.0, thrust_tau: 0.0}
    trajectory: {scenario: paper_flight}      # or {agents: {1: <block>, ...}}, see config.trajectory_specs
    cameras: {hfov_deg: 90.0, vfov_deg: 60.0, range_m: 10.0, rate_hz: 30.0, width_px: 640.0, pixel_std_px: 1.0,
              latency_s: 0.03, dropout: 0.0, body_radius_m: 0.1, mounts: [{yaw_deg: 0.0, pitch_deg: 0.0}],
              bearing_source: topic, yaw_gain: 3.0, yaw_margin_deg: 10.0}   # simulated cameras (docs/cameras.md)

Thrust curves: ``{type: linear, hover_throttle: u}`` (hover thrust = mass g), ``{type: quadratic,
max_thrust_n: T}``, ``{type: arctan, a, b, c, d}`` (``T = a atan(b x + c) + d``, x in %; missing coefficients
take the paper's Kopis fit). An agent's ``vehicle.thrust_curve`` replaces the default one as a whole.

Spawn points: an agent's optional ``spawn: [x, y]`` [m, NED] is where its vehicle stands on the floor before the
flight (an arena start). The vehicle takes off vertically there to its start altitude ``-z_i*(0)``, holds, and flies
to its slot ``p_i*(t)`` under the formation law once the formation starts, so the initial convergence is flown (and
the collision term can act). Without ``spawn`` the vehicle starts under its slot, ``(x_i*(0), y_i*(0))``. Spawn
points must be finite, inside the geofence's x-y box, and every vehicle that has one at least
:data:`MIN_SPAWN_SEPARATION_M` (and more than ``collision.r``) from every other vehicle's start on the floor.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bpe_quadrotor_ros.config.fields import short
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.thrust_curve import ThrustCurve
from bpe_quadrotor_ros.control.trajectory import FormationTrajectory
from bpe_quadrotor_ros.errors import ConfigError

ROLES = ("leader", "follower")
MAX_AGENTS = 254  # MAVLink system ids 1..254

# Sane ranges of the numbers a loop, a buffer or a timer is sized from (each error gives the range).
MAX_RATE_HZ = 1000.0  # rates.control_hz, rates.mocap_hz in (0, 1000] Hz
MAX_DURATION_S = 86_400.0  # mission.duration_s in (0, one day]
MAX_WAIT_S = 3_600.0  # mission.rms_window_start_s, safety.hold_before_land_s in [0, 1 h]
ON_FAILURE_CHOICES = ("dependents", "all")  # safety.on_failure
MAX_STALENESS_S = 60.0  # safety.staleness_s in (0, 60] s
MAX_STOP_TIME_S = 5.0  # safety.geofence_stop_time_s in [0, 5] s
MAX_MOCAP_SPEED = 100.0  # safety.mocap_max_speed, mocap_max_velocity_error in (0, 100] m/s
MAX_MOCAP_ACCEL = 1000.0  # safety.mocap_max_accel in (0, 1000] m/s^2
MAX_DISTANCE_M = 1_000.0  # start tolerance, initial offsets [m] (or [m/s])
# Closest two vehicles may stand on the floor before the flight [m]: a 3" quadrotor spans about 0.15 m, so 0.3 m
# leaves a vehicle's width between the propellers of two neighbours (a larger collision.r raises it).
MIN_SPAWN_SEPARATION_M = 0.3
MIN_DT_S, MAX_DT_S = 1e-5, 1.0  # sim.dt in [1e-5, 1] s
MAX_TAU_S = 10.0  # sim.rate_tau, sim.thrust_tau in [0, 10] s
MAX_SEED = 2**63 - 1
BEARING_SOURCES = ("mocap", "topic")  # cameras.bearing_source (the follower's parameter of the same name)
MAX_CAMERAS = 8  # cameras.mounts: at most this many cameras per vehicle
MAX_CAMERA_RANGE_M = 1_000.0
MAX_PIXELS = 100_000.0  # cameras.width_px, pixel_std_px
MAX_YAW_GAIN = 50.0  # cameras.yaw_gain [1/s]


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle's physical parameters as the controller assumes them.

    Attributes:
        mass: mass [kg].
        thrust_curve: thrust [N] <-> normalised command map.
        thrust_curve_spec: the thrust curve as written in the YAML (the mock vehicle rebuilds it).
    """

    mass: float
    thrust_curve: ThrustCurve
    thrust_curve_spec: Mapping[str, Any]


@dataclass(frozen=True)
class AgentConfig:
    """One agent of the formation.

    Attributes:
        id: agent id, 1..n (1 is the leader).
        role: ``"leader"`` or ``"follower"``.
        neighbours: ids this agent senses bearings to (``N_i``, all lower than ``id``; empty for the leader).
        gains: the agent's gains (the leader's kp/kd are its PD gains).
        vehicle: the agent's vehicle.
        yaw_deg: desired yaw psi* [deg], NED (0 = north, positive towards east).
        spawn: (x, y) [m, NED] where the vehicle stands on the floor before the flight; None: under its slot
            at t = 0, ``(x_i*(0), y_i*(0))`` (see :meth:`FormationConfig.start_xy`).
    """

    id: int
    role: str
    neighbours: tuple[int, ...]
    gains: Gains
    vehicle: VehicleConfig
    yaw_deg: float = 0.0
    spawn: tuple[float, float] | None = None


@dataclass(frozen=True)
class RatesConfig:
    """Loop rates.

    Attributes:
        control_hz: control loop rate [Hz] (the paper's flight: 33 Hz).
        mocap_hz: motion-capture publishing rate [Hz].
    """

    control_hz: float = 33.0
    mocap_hz: float = 100.0


@dataclass(frozen=True)
class SafetyConfig:
    """Safety limits of a flight.

    Attributes:
        staleness_s: a neighbour or own measurement older than this [s] is stale.
        geofence_min: NED lower corner [m] of the allowed box.
        geofence_max: NED upper corner [m] of the allowed box.
        hold_before_land_s: time [s] in HOLD before LAND after a fault.
        on_failure: how the formation answers a failed vehicle (docs/safety.md, failure propagation):
            "dependents" (default): every vehicle that senses it, directly or through a chain, leaves the
            formation; a failed leader lands everyone. "all": any failed vehicle lands everyone.
        geofence_stop_time_s: the geofence judges the predicted position p + v * this [s]: the time from the
            decision until PX4 holds (command latency and braking).
        mocap_max_speed: a motion-capture sample implying a faster motion is refused [m/s].
        mocap_max_accel: ... or a larger acceleration [m/s^2].
        mocap_max_velocity_error: the own motion-capture velocity may differ from PX4's by this much [m/s].
        mocap_max_attitude_error_deg: ... and the own attitude from PX4's by this angle [deg].
    """

    staleness_s: float = 0.3
    geofence_min: tuple[float, float, float] = (-50.0, -50.0, -30.0)
    geofence_max: tuple[float, float, float] = (50.0, 50.0, 1.0)
    hold_before_land_s: float = 2.0
    on_failure: str = "dependents"
    geofence_stop_time_s: float = 0.3
    mocap_max_speed: float = 10.0
    mocap_max_accel: float = 40.0
    mocap_max_velocity_error: float = 3.0
    mocap_max_attitude_error_deg: float = 60.0


@dataclass(frozen=True)
class MissionConfig:
    """Mission timing.

    Attributes:
        duration_s: length [s] of the formation phase (trajectory time 0..duration_s).
        start_tolerance_m: largest altitude error |z - z*(0)| [m] at which the take-off counts as done (the
            horizontal start is the spawn point or the slot: the formation's initial convergence closes that gap).
        rms_window_start_s: the flight report's RMS position error window starts this long [s] after t0.
        max_rms_error_m: largest RMS position error [m] of a follower over that window for which ``fly`` calls the
            flight a success (exit 0); above it the follower did not hold its slot (exit 1).
    """

    duration_s: float
    start_tolerance_m: float = 0.3
    rms_window_start_s: float = 10.0
    max_rms_error_m: float = 0.25


@dataclass(frozen=True)
class PreflightConfig:
    """What ``preflight`` wants of the real vehicles, where the experiment decides (docs/hardware.md).

    Attributes:
        min_battery_pct: every battery holds at least this charge [%] before the flight.
    """

    min_battery_pct: float = 60.0


@dataclass(frozen=True)
class SimConfig:
    """Offline-simulator options.

    Attributes:
        dt: integration step [s].
        initial_position_offset_m: size [m] of the random initial position error of the followers.
        initial_velocity_offset_mps: size [m/s] of the random initial velocity error of the followers.
        seed: seed of the initial-error generator.
        rate_tau: body-rate response time constant [s] (0 = ideal).
        thrust_tau: thrust response time constant [s] (0 = ideal).
    """

    dt: float = 0.01
    initial_position_offset_m: float = 1.5
    initial_velocity_offset_mps: float = 1.0
    seed: int = 0
    rate_tau: float = 0.0
    thrust_tau: float = 0.0


@dataclass(frozen=True)
class CameraConfig:
    """The simulated onboard cameras of every vehicle, and how the followers use them (docs/cameras.md).

    Attributes:
        enabled: the experiment has a ``cameras`` section (the mock simulates cameras and publishes bearings).
        mounts: (yaw_deg, pitch_deg) of each camera on the body FRD [deg]; (0, 0) looks forward.
        hfov_deg, vfov_deg: full horizontal and vertical field of view [deg].
        range_m: farthest detection [m]. rate_hz: frame rate [Hz]. width_px: image width [px] (focal length).
        pixel_std_px: detection noise per image axis [px]. latency_s: image to publication [s].
        dropout: probability a visible target is not detected. body_radius_m: vehicle radius as an occluder [m].
        bearing_source: what the followers fly on: ``"topic"`` (the cameras' bearings) or ``"mocap"``.
        yaw_gain: gain [1/s] of the yaw policy that keeps the neighbours in view; 0: off (yaw held at yaw_deg).
        yaw_margin_deg: the policy turns once a neighbour is closer than this [deg] to the edge of the view.
        latency_compensation: the follower carries each bearing from its image time to now by the relative
            velocity over the desired distance (nodes/camera_follower.py) before the law uses it.
        predict_max_s: with the compensation, bearings up to this old [s] are carried forward (a neighbour briefly
            out of view is flown on its predicted bearing); older ones are used as measured.
    """

    enabled: bool = False
    mounts: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    hfov_deg: float = 90.0
    vfov_deg: float = 60.0
    range_m: float = 10.0
    rate_hz: float = 30.0
    width_px: float = 640.0
    pixel_std_px: float = 1.0
    latency_s: float = 0.03
    dropout: float = 0.0
    body_radius_m: float = 0.1
    bearing_source: str = "mocap"
    yaw_gain: float = 0.0
    yaw_margin_deg: float = 10.0
    latency_compensation: bool = False
    predict_max_s: float = 0.2


@dataclass(frozen=True)
class FormationConfig:
    """A whole experiment: agents, graph, gains, trajectories, limits, rates, safety, mission, simulator.

    Attributes:
        name: experiment name.
        source: file the config came from (or the ``source`` passed to
            :func:`~bpe_quadrotor_ros.config.parse.parse_config`).
        agents: agents sorted by id, ids exactly 1..n.
        trajectory: desired trajectories of all agents.
        collision, limits, rates, safety, mission, sim, preflight, cameras: the sections of the same names.
        raw: the parsed YAML.
    """

    name: str
    source: str
    agents: tuple[AgentConfig, ...]
    trajectory: FormationTrajectory
    collision: CollisionParams
    limits: Limits
    rates: RatesConfig
    safety: SafetyConfig
    mission: MissionConfig
    sim: SimConfig
    raw: Mapping[str, Any]
    preflight: PreflightConfig = PreflightConfig()
    cameras: CameraConfig = CameraConfig()

    @property
    def bearing_source(self) -> str:
        """What the followers fly on: ``"topic"`` with cameras flying on their bearings, else ``"mocap"``."""
        return self.cameras.bearing_source if self.cameras.enabled else "mocap"

    def start_xy(self, agent_id: int) -> tuple[float, float]:
        """Where vehicle ``agent_id`` stands before the flight, (x, y) [m, NED]: its spawn point, else its slot
        at t = 0 (the desired position's x, y)."""
        agent = self.agent(agent_id)
        if agent.spawn is not None:
            return agent.spawn
        row = [a.id for a in self.agents].index(agent.id)
        p0 = self.trajectory.sample(0.0)[0]
        return (float(p0[row][0]), float(p0[row][1]))

    def agent(self, agent_id: int) -> AgentConfig:
        """The agent with id ``agent_id``; ConfigError naming the known ids and the file if there is none."""
        for a in self.agents:
            if a.id == agent_id and not isinstance(agent_id, bool):
                return a
        raise ConfigError(f"{self.source}: no agent with id {short(agent_id)}; known ids {[a.id for a in self.agents]}")

    @property
    def leader(self) -> AgentConfig:
        """The leader (agent 1)."""
        return self.agents[0]

    @property
    def followers(self) -> tuple[AgentConfig, ...]:
        """The followers, sorted by id."""
        return self.agents[1:]

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.agents)
