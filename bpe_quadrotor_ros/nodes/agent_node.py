"""Shared machinery of the follower and leader nodes: parameters, subscriptions, the control timer, the mission,
safety, diagnostics, and the Jazzy ``main()`` with a safe shutdown of the vehicle.

The node is thin: frames via ``ros_io``, the law via ``control.law``, MAVLink via ``mavlink.link``, the mission
and safety decisions via ``mission``. Each control tick (``create_timer`` at ``control_hz``):

1. reads the link status and the freshness of the stored motion-capture samples (NED, converted once in the
   subscription callbacks);
2. computes the law's command (follower: bearings, relative velocities and, with mocap bearings, distances;
   leader: its own position) - or records why it cannot;
3. steps the mission state machine and issues its command (non-blocking: the link acknowledges in the background);
4. sends the setpoint stream the mission asks for, then publishes the terms and the state.

Topics (all per vehicle k unless formation-wide; names are parameters, see ``node_params``):

- in  ``/vehicle{j}/mocap/pose``   geometry_msgs/PoseStamped, ENU/FLU (own and neighbours), SENSOR_QOS
- in  ``/vehicle{j}/mocap/twist``  geometry_msgs/TwistStamped, linear ENU, SENSOR_QOS
- in  ``/vehicle{k}/bearing/vehicle{j}`` geometry_msgs/Vector3Stamped unit ENU (``bearing_source: topic``)
- in  ``/formation/start``         builtin_interfaces/Time, t0 on the node clock, LATCHED_QOS
- in  ``/formation/land``          std_msgs/String (reason), LATCHED_QOS: every node lands
- out ``/vehicle{k}/state``        std_msgs/String JSON (see ``state_json``), control rate, STATUS_QOS
- out ``/vehicle{k}/control/terms`` std_msgs/Float64MultiArray, layout :data:`TERMS_FIELDS` (+ bearings), control
  rate, STATUS_QOS; ``layout.dim[0].label`` carries the field names
- out ``/diagnostics``             diagnostic_msgs/DiagnosticArray, 1 Hz
- leader only: out ``/formation/start`` (once every vehicle is ready), out ``/formation/land``, service
  ``/formation/land_all`` std_srvs/Trigger, in ``/vehicle{j}/state`` of every vehicle.
"""

from __future__ import annotations

import array
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from bpe_quadrotor_ros.config import AgentConfig, FormationConfig
from bpe_quadrotor_ros.control.geometry import GRAVITY, bearing
from bpe_quadrotor_ros.control.law import (
    ControlOutput,
    follower_command,
    gain_condition,
    leader_command,
    relative_desired,
)
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mission import (
    PHASE_CODES,
    Command,
    CommandFeedback,
    Mission,
    MissionSettings,
    Observation,
    Phase,
    Step,
    Stream,
    TickClock,
    VehicleStatus,
    formation_start,
    inside_box,
    shutdown_command,
    stale_ids,
)
from bpe_quadrotor_ros.node_params import NodeParams, expand, read_params, updated_gains
from bpe_quadrotor_ros.nodes.lifecycle import StopSignals, peek_id
from bpe_quadrotor_ros.ros_io import (
    LATCHED_QOS,
    SENSOR_QOS,
    STATUS_QOS,
    bearing_to_ned,
    pose_to_ned,
    sec_to_stamp,
    stamp_to_sec,
    twist_to_ned,
)

EXIT_OK = 0  # mission completed (or land-all), or stopped by SIGINT/SIGTERM with the vehicle left safe
EXIT_FAILED = 1  # mission ended on the safe path, or an unexpected error
EXIT_CONFIG = 2  # bad parameters / experiment file / endpoint at start-up
STATE_READY_MAX_AGE_S = 1.0  # leader: a vehicle's ready flag counts only if its state is this fresh [s]
LOG_THROTTLE_S = 1.0
DIAGNOSTICS_PERIOD_S = 1.0
STATE_PERIOD_S = 0.1  # [s] state topic period when nothing changes (changes are published at once)
_STATE_VOLATILE = frozenset({"t", "ticks", "late_ticks"})  # fields that change every tick

# Layout of /vehicle{k}/control/terms (std_msgs/Float64MultiArray). NED [m, m/s, m/s^2], FRD [rad/s], N, s.
# Flags are 0.0/1.0; unknown values are NaN. After these fields: 3 entries per neighbour (bearing g_ij, NED), in
# the order of the agent's neighbour list.
TERMS_FIELDS: tuple[str, ...] = (
    "t",  # node clock [s]
    "t_formation",  # t - t0 [s], NaN before the start
    "phase",  # mission.PHASE_CODES
    "stream",  # 0 none, 1 hover, 2 law
    "u_b_x", "u_b_y", "u_b_z",  # bearing (leader: PD) term incl. u* [m/s^2, NED]
    "u_c_x", "u_c_y", "u_c_z",  # collision term [m/s^2, NED]
    "u_x", "u_y", "u_z",  # virtual acceleration used, after saturation [m/s^2, NED]
    "omega_x", "omega_y", "omega_z",  # body-rate setpoint sent [rad/s, FRD]
    "thrust",  # collective thrust setpoint sent [N]
    "thrust_clipped",  # the thrust curve clipped the request
    "accel_saturated", "tilt_saturated", "inside_safety_radius",
    "min_distance",  # smallest neighbour distance [m] (inf: unknown / none)
    "e_p_x", "e_p_y", "e_p_z",  # p - p* from motion capture [m, NED] (followers: analysis only, not the law's)
    "e_v_x", "e_v_y", "e_v_z",  # v - v* [m/s, NED]
    "tick_lateness_s",  # tick start minus its due time [s, steady clock]
    "late",  # tick started more than half a period late
    "late_ticks",  # late ticks so far
    "tick_period_s",  # time since the previous tick [s] (jitter)
    "newest_pose_age_s",  # age of the newest neighbour pose when the setpoint left [s] (own pose for the leader)
    "oldest_pose_age_s",  # age of the oldest neighbour pose used [s]
)
STREAM_CODES = {Stream.NONE: 0.0, Stream.HOVER: 1.0, Stream.LAW: 2.0}


class LinkLike(Protocol):
    """What the node uses of ``mavlink.link.VehicleLink`` (tests inject a fake with the same surface)."""

    def start(self) -> None: ...
    def close(self) -> None: ...
    @property
    def status(self) -> Any: ...
    @property
    def telemetry(self) -> Any: ...
    def send_rates_thrust(self, omega_frd: FloatArray, thrust_n: float) -> Any: ...
    def arm(self) -> Any: ...
    def takeoff(self, altitude_amsl_m: float = math.nan) -> Any: ...
    def land(self) -> Any: ...
    def set_mode(self, name: str) -> Any: ...


LinkFactory = Callable[[NodeParams, AgentConfig, Callable[[str], None]], LinkLike]


def default_link_factory(params: NodeParams, agent: AgentConfig, log: Callable[[str], None]) -> LinkLike:
    """The real MAVLink link to this vehicle (PX4, PX4 SITL or the mock)."""
    from bpe_quadrotor_ros.mavlink.link import VehicleLink

    return VehicleLink(
        params.mavlink_endpoint, px4.system_id_for(params.vehicle_id), agent.vehicle.thrust_curve, logger=log,
    )


def hover_setpoint(mass: float) -> tuple[FloatArray, float]:
    """Level, hover-thrust setpoint: zero body rates [rad/s, FRD] and m g [N] (keeps PX4's offboard signal)."""
    return np.zeros(3), mass * GRAVITY


@dataclass(frozen=True)
class _FailedResult:
    reason: str
    ok: bool = False

    def __str__(self) -> str:
        return self.reason


class _FailedCommand:
    """A command the link refused to send (closed link, bad argument): done, not ok, with the reason."""

    done = True

    def __init__(self, reason: str) -> None:
        self.result = _FailedResult(reason)


class _Sample:
    """A stored measurement and its receive time on the node clock [s].

    With ``convert``, the message is kept as received and converted to NED (``ros_io``) on first use: a callback
    runs for every motion-capture message (hundreds per second), a control tick uses only the newest one.
    """

    __slots__ = ("_raw", "_convert", "_value", "t_rx")

    def __init__(self, value: Any, t_rx: float, convert: Callable[[Any], Any] | None = None) -> None:
        self._raw, self._convert, self._value, self.t_rx = value, convert, value, t_rx

    @property
    def value(self) -> Any:
        if self._convert is not None:
            self._value, self._convert = self._convert(self._raw), None
        return self._value


class AgentNode(Node):
    """A follower or leader: one vehicle of the formation.

    Args:
        role: "follower" or "leader".
        link_factory: builds the vehicle link from the parameters (default: the real MAVLink link).
        node_name: ROS node name (default ``<role>_<id>`` as given by :func:`run`, else ``<role>``).
        **node_kwargs: passed to ``rclpy.node.Node`` (context, cli_args, parameter_overrides, ...).

    Raises:
        ConfigError: bad parameters, experiment file or id (one-line message naming them).
        LinkError: the MAVLink endpoint cannot be opened.
    """

    def __init__(
        self, role: str, *, link_factory: LinkFactory | None = None, node_name: str | None = None,
        **node_kwargs: Any,
    ) -> None:
        if role not in ("follower", "leader"):
            raise ConfigError(f"role: must be 'follower' or 'leader', got {role!r}")
        super().__init__(node_name or role, **node_kwargs)
        self.role = role
        self._link: LinkLike | None = None
        try:
            self._setup(link_factory or default_link_factory)
        except BaseException:
            self._close_link()
            raise

    # ------------------------------------------------------------------------------------------------ set-up

    def _setup(self, link_factory: LinkFactory) -> None:
        params, config = read_params(self, self.role)
        self.params: NodeParams = params
        self.config: FormationConfig = config
        p = params
        self.agent: AgentConfig = self.config.agent(p.vehicle_id)
        self.vid = p.vehicle_id
        self.neighbours: tuple[int, ...] = tuple(self.agent.neighbours) if self.role == "follower" else ()
        self.ids: tuple[int, ...] = tuple(int(a.id) for a in self.config.agents)
        self.row = self.ids.index(self.vid)
        self.gains: Gains = p.gains
        self.mass = float(self.agent.vehicle.mass)
        self.yaw_ref = math.radians(float(self.agent.yaw_deg))
        self.use_bearing_topic = self.role == "follower" and p.bearing_source == "topic"
        self.p0_star = np.asarray(self.config.trajectory.sample(0.0)[0][self.row], dtype=float)  # [m, NED]
        self._desired_cache: tuple[float, Any] | None = None
        self._terms_dim: MultiArrayDimension | None = None
        self._state_key, self._next_state = "", -math.inf
        safety = self.config.safety
        self.geofence = (tuple(safety.geofence_min), tuple(safety.geofence_max))
        self.mission = Mission(MissionSettings(
            duration_s=p.duration_s, hold_before_land_s=float(safety.hold_before_land_s),
            start_tolerance_m=float(self.config.mission.start_tolerance_m), settle_s=p.ready_settle_s,
            link_timeout_s=p.link_timeout_s, takeoff_timeout_s=p.takeoff_timeout_s,
            start_timeout_s=p.start_timeout_s,
        ))
        self.tick_clock = TickClock(1.0 / p.control_hz)

        # stored samples, NED, by vehicle id
        self._pose: dict[int, _Sample] = {}
        self._twist: dict[int, _Sample] = {}
        self._bearing: dict[int, _Sample] = {}
        self._t0: float | None = None
        self._land_reason: str | None = None
        self._ready: dict[int, _Sample] = {}
        self._pending: tuple[Command, Any] | None = None
        self._last_step: Step | None = None
        self._last_out: ControlOutput | None = None
        self._last_setpoint: tuple[FloatArray, float] | None = None
        self._edge_fault: str | None = None
        self._throttle: dict[str, float] = {}
        self._next_diag = 0.0
        self.finished = False
        self.exit_code = EXIT_OK

        self._link = link_factory(p, self.agent, lambda line: self.get_logger().info(f"link: {line}"))
        self._link.start()

        for j in (self.vid, *self.neighbours):
            self.create_subscription(PoseStamped, expand(p.pose_topic, j), self._edge(self._on_pose, j), SENSOR_QOS)
            self.create_subscription(
                TwistStamped, expand(p.twist_topic, j), self._edge(self._on_twist, j), SENSOR_QOS
            )
        if self.use_bearing_topic:
            for j in self.neighbours:
                self.create_subscription(
                    Vector3Stamped, expand(p.bearing_topic, self.vid, j), self._edge(self._on_bearing, j),
                    SENSOR_QOS,
                )
            self.get_logger().warning(
                "bearing_source: topic: distances are unknown, the collision term is OFF for this follower"
            )
        self.create_subscription(TimeMsg, p.start_topic, self._edge(self._on_start), LATCHED_QOS)
        self.create_subscription(String, p.land_topic, self._edge(self._on_land), LATCHED_QOS)
        self._state_pub = self.create_publisher(String, expand(p.state_topic, self.vid), STATUS_QOS)
        self._terms_pub = self.create_publisher(Float64MultiArray, expand(p.terms_topic, self.vid), STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", STATUS_QOS)
        if self.role == "leader":
            self._start_pub = self.create_publisher(TimeMsg, p.start_topic, LATCHED_QOS)
            self._land_pub = self.create_publisher(String, p.land_topic, LATCHED_QOS)
            self.create_service(Trigger, p.land_service, self._on_land_all)
            for k in self.ids:
                self.create_subscription(
                    String, expand(p.state_topic, k), self._edge(self._on_state, k), STATUS_QOS
                )
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.role == "follower":
            ok, bound = gain_condition(self.gains.kp, self.gains.kd, len(self.neighbours))
            if not ok:
                self.get_logger().warning(
                    f"gains kp={self.gains.kp}, kd={self.gains.kd} violate the paper's sufficient condition "
                    f"(kd > 1, kp < {bound:.3g} for N_i = {len(self.neighbours)}); flying anyway (CONTROL_SPEC)"
                )
        self._timer = self.create_timer(1.0 / p.control_hz, self._on_tick)
        self.get_logger().info(
            f"{self.role} {self.vid}: {self.config.source}, neighbours {list(self.neighbours)}, endpoint "
            f"{p.mavlink_endpoint}, {p.control_hz:g} Hz, formation {p.duration_s:g} s"
        )

    # ------------------------------------------------------------------------------------------------ callbacks

    def _edge(self, fn: Callable[..., None], *bound: Any) -> Callable[[Any], None]:
        """Wrap a callback: an exception is logged (throttled) and becomes a fault, never a traceback."""

        def cb(msg: Any) -> None:
            try:
                fn(*bound, msg)
            except Exception as exc:  # noqa: BLE001 - node edge: stay up, go to the safe path
                self._edge_fault = f"{fn.__name__}: {type(exc).__name__}: {exc}"
                self._log_throttled("edge", self._edge_fault)

        return cb

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, j: int, msg: PoseStamped) -> None:
        self._pose[j] = _Sample(msg, self._now(), pose_to_ned)

    def _on_twist(self, j: int, msg: TwistStamped) -> None:
        self._twist[j] = _Sample(msg, self._now(), twist_to_ned)

    def _on_bearing(self, j: int, msg: Vector3Stamped) -> None:
        self._bearing[j] = _Sample(msg, self._now(), bearing_to_ned)

    def _on_start(self, msg: TimeMsg) -> None:
        t0 = stamp_to_sec(msg)
        if self._t0 is None:
            self.get_logger().info(f"formation start t0 = {t0:.3f} s (now {self._now():.3f} s)")
        self._t0 = t0

    def _on_land(self, msg: String) -> None:
        if self._land_reason is None:
            self.get_logger().warning(f"land-all: {msg.data}")
        self._land_reason = msg.data or "land-all"

    def _on_state(self, k: int, msg: String) -> None:
        state = json.loads(msg.data)
        self._ready[k] = _Sample(bool(state.get("ready", False)), self._now())

    def _on_land_all(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            self.land_all("land_all service")
            response.success, response.message = True, f"land-all published on {self.params.land_topic}"
        except Exception as exc:  # noqa: BLE001 - node edge
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
        return response

    def land_all(self, reason: str) -> None:
        """Leader: publish the latched land-all request (every node obeys it, this one included)."""
        self._land_reason = reason
        self._land_pub.publish(String(data=reason))

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        try:
            new = updated_gains(self.gains, params, f"{self.get_name()}")
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if new != self.gains:
            self.get_logger().info(f"gains updated: {new}")
        self.gains = new
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------------------------------------ control tick

    def _on_tick(self) -> None:
        try:
            self._tick()
        except Exception as exc:  # noqa: BLE001 - node edge: never a traceback in flight; the next tick sees the fault
            self._edge_fault = f"tick: {type(exc).__name__}: {exc}"
            self._log_throttled("tick", self._edge_fault)
            self._send_hover_if_streaming()

    def _tick(self) -> None:
        timing = self.tick_clock.tick(time.monotonic())
        now = self._now()
        status = self._vehicle_status()
        out, fault = self._compute(now)
        p_own = self._pose[self.vid].value[0] if self.vid in self._pose else None
        if self.role == "leader" and self._t0 is None and self._last_step is not None:
            self._maybe_announce_start(now)
        stale = self._stale_neighbours(now)
        in_fence = True if p_own is None else inside_box(p_own, *self.geofence)
        if p_own is not None and not in_fence:
            self._log_throttled("geofence", f"outside the geofence {self.geofence} at p = {np.round(p_own, 3)} m NED")
        obs = Observation(
            t=now,
            link=status,
            own_fresh=not self._own_stale(now),
            stale=stale,
            altitude_error=None if p_own is None else abs(float(p_own[2]) - float(self.p0_star[2])),
            in_geofence=in_fence,
            t0=self._t0,
            land_requested=self._land_reason is not None,
            command_fault=fault or self._edge_fault,
            ack=self._ack(),
        )
        self._edge_fault = None
        step = self.mission.step(obs)
        if step.command is not None:
            self._issue(step.command)  # first: nothing below may keep a safety command from leaving
        for event in step.events:
            self._log_event(event)
        omega, thrust, clipped = self._stream(step.stream, out)
        self._last_step = step
        self._publish_terms(now, step, out, omega, thrust, clipped, timing)
        self._publish_state(now, step, status)
        if now >= self._next_diag:
            self._next_diag = now + DIAGNOSTICS_PERIOD_S
            self._publish_diagnostics(step, status)
        if step.finished and not self.finished:
            self.finished = True
            self.exit_code = EXIT_OK if step.success else EXIT_FAILED
            self.get_logger().info(
                f"mission {'completed' if step.success else 'ended on the safe path'}: {step.phase.value}"
                + (f" ({'; '.join(self.mission.failures)})" if self.mission.failures else "")
            )

    def _require_link(self) -> LinkLike:
        if self._link is None:
            raise BpeError("vehicle link closed")
        return self._link

    def _vehicle_status(self) -> VehicleStatus:
        st = self._require_link().status
        landed = int(getattr(st, "landed_state", 0))
        on_ground = None if landed == px4.MAV_LANDED_STATE_UNDEFINED else landed == px4.MAV_LANDED_STATE_ON_GROUND
        return VehicleStatus(alive=bool(st.alive), armed=bool(st.armed), mode=str(st.mode), on_ground=on_ground)

    def _own_stale(self, now: float) -> bool:
        s = self.params.staleness_s
        return bool(stale_ids(now, {0: self._rx(self._pose, self.vid), 1: self._rx(self._twist, self.vid)}, s))

    def _stale_neighbours(self, now: float) -> tuple[int, ...]:
        last: dict[int, float | None] = {}
        for j in self.neighbours:
            times = [self._rx(self._twist, j), self._rx(self._bearing if self.use_bearing_topic else self._pose, j)]
            last[j] = None if None in times else min(t for t in times if t is not None)
        return stale_ids(now, last, self.params.staleness_s)

    @staticmethod
    def _rx(store: dict[int, _Sample], j: int) -> float | None:
        s = store.get(j)
        return None if s is None else s.t_rx

    def _formation_time(self, now: float) -> float:
        # Before the start (and during take-off) the law is evaluated at the start point of the trajectory.
        return 0.0 if self._t0 is None else max(0.0, now - self._t0)

    def _desired(self, now: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Desired (p, v, a, j) of every agent at the formation time of ``now``, sampled once per tick."""
        t = self._formation_time(now)
        if self._desired_cache is None or self._desired_cache[0] != t:
            self._desired_cache = (t, self.config.trajectory.sample(t))
        return self._desired_cache[1]

    def _compute(self, now: float) -> tuple[ControlOutput | None, str | None]:
        """The law's command from the stored data, or (None, reason) if it cannot be computed."""
        need_pose = (self.vid,) if self.use_bearing_topic else (self.vid, *self.neighbours)
        need_bearing = self.neighbours if self.use_bearing_topic else ()
        if (
            any(j not in self._pose for j in need_pose)
            or any(j not in self._twist for j in (self.vid, *self.neighbours))
            or any(j not in self._bearing for j in need_bearing)
        ):
            return None, None  # no data yet: staleness reports it, not a command fault
        p_star, v_star, a_star, j_star = self._desired(now)
        (p_i, R_i), v_i = self._pose[self.vid].value, self._twist[self.vid].value
        try:
            if self.role == "leader":
                out = leader_command(
                    p_i, v_i, R_i, p_star[self.row], v_star[self.row], a_star[self.row], j_star[self.row],
                    self.gains, self.mass, self.config.limits, self.yaw_ref,
                )
            else:
                out = self._follower(p_i, R_i, v_i, p_star, v_star, a_star, j_star)
        except BpeError as exc:  # InputError from the core: non-finite or degenerate input
            return None, str(exc)
        self._last_out = out
        return out, None

    def _follower(
        self, p_i: FloatArray, R_i: FloatArray, v_i: FloatArray, p_star: FloatArray, v_star: FloatArray,
        a_star: FloatArray, j_star: FloatArray,
    ) -> ControlOutput:
        if self.use_bearing_topic:
            g = np.array([self._bearing[j].value for j in self.neighbours])
            d: FloatArray | None = None
        else:
            pairs = [bearing(self._pose[j].value[0] - p_i) for j in self.neighbours]  # own p only forms bearings
            g = np.array([gj for gj, _ in pairs])
            d = np.array([dj for _, dj in pairs])
        v_ij = np.array([self._twist[j].value for j in self.neighbours]) - v_i
        p_ij_s, v_ij_s = relative_desired(self.vid, self.neighbours, self.ids, p_star, v_star)
        return follower_command(
            g, v_ij, d, R_i, p_ij_s, v_ij_s, a_star[self.row], j_star[self.row], self.gains, self.mass,
            self.config.collision, self.config.limits, self.yaw_ref,
        )

    def _maybe_announce_start(self, now: float) -> None:
        ready = {k: s.value and now - s.t_rx <= STATE_READY_MAX_AGE_S for k, s in self._ready.items()}
        ready[self.vid] = bool(self._last_step and self._last_step.ready)
        t0 = formation_start(now, ready, self.ids, self.params.start_delay_s)
        if t0 is not None:
            self._t0 = t0
            self._start_pub.publish(sec_to_stamp(t0))
            self.get_logger().info(f"every vehicle ready: formation start t0 = {t0:.3f} s (in "
                                   f"{self.params.start_delay_s:g} s)")

    def _ack(self) -> CommandFeedback | None:
        if self._pending is None:
            return None
        cmd, pending = self._pending
        if not pending.done:
            return CommandFeedback(cmd, done=False, ok=False)
        result = pending.result
        ok = bool(result is not None and result.ok)
        reason = "" if result is None else str(result)
        if not ok:
            self._log_throttled(f"ack-{cmd.value}", f"{cmd.value} failed: {reason}")
        return CommandFeedback(cmd, done=True, ok=ok, reason=reason)

    def _log_event(self, event: str) -> None:
        # rclpy fixes a call site's severity on first use: one call site per severity.
        if "FAILED" in event or "SAFE_HOLD" in event or "re-sent" in event:
            self.get_logger().warning(event)
        else:
            self.get_logger().info(event)

    def _issue(self, cmd: Command) -> None:
        """Hand a mission command to the link; a link error becomes a failed command the mission sees."""
        try:
            link = self._require_link()
            if cmd == Command.ARM:
                pending = link.arm()
            elif cmd == Command.TAKEOFF:
                # PX4 takes param7 as AMSL; the local z of home is 0, so home AMSL + the start altitude -z*(0).
                pending = link.takeoff(self.params.home_amsl_m - float(self.p0_star[2]))
            elif cmd == Command.LAND:
                pending = link.land()
            else:
                pending = link.set_mode(cmd.value)
        except BpeError as exc:
            pending = _FailedCommand(f"{cmd.value}: {exc}")
        self.get_logger().info(f"command {cmd.value}")
        self._pending = (cmd, pending)

    def _stream(self, stream: Stream, out: ControlOutput | None) -> tuple[FloatArray | None, float, bool]:
        if stream == Stream.NONE:
            return None, math.nan, False
        if stream == Stream.LAW and out is not None:
            omega, thrust = out.omega, out.thrust
        else:
            omega, thrust = hover_setpoint(self.mass)
        report = self._require_link().send_rates_thrust(omega, thrust)
        self._last_setpoint = (omega, thrust)
        return omega, thrust, bool(getattr(report, "clipped", False))

    def _send_hover_if_streaming(self) -> None:
        try:
            if self._link is not None and self._last_step is not None and self._last_step.stream != Stream.NONE:
                self._link.send_rates_thrust(*hover_setpoint(self.mass))
        except Exception as exc:  # noqa: BLE001 - node edge
            self._log_throttled("hover", f"hover setpoint failed: {exc}")

    # ------------------------------------------------------------------------------------------------ publishing

    def _pose_ages(self, now: float) -> tuple[float, float]:
        ids = self.neighbours or (self.vid,)
        store = self._bearing if self.use_bearing_topic else self._pose
        ages = [now - store[j].t_rx for j in ids if j in store]
        return (min(ages), max(ages)) if ages else (math.nan, math.nan)

    def _publish_terms(
        self, now: float, step: Step, out: ControlOutput | None, omega: FloatArray | None, thrust: float,
        clipped: bool, timing: Any,
    ) -> None:
        nan3 = [math.nan] * 3
        e_p, e_v = nan3, nan3
        if self.vid in self._pose and self.vid in self._twist:
            p_star, v_star, _, _ = self._desired(now)
            e_p = list(self._pose[self.vid].value[0] - p_star[self.row])
            e_v = list(self._twist[self.vid].value - v_star[self.row])
        newest, oldest = self._pose_ages(now)
        t_f = math.nan if self._t0 is None else now - self._t0
        values: list[float] = [now, t_f, float(PHASE_CODES[step.phase]), STREAM_CODES[step.stream]]
        if out is not None:
            values += [*out.u_b, *out.u_c, *out.u]
        else:
            values += nan3 * 3
        values += [*(omega if omega is not None else nan3), thrust, float(clipped)]
        if out is not None:
            values += [float(out.accel_saturated), float(out.tilt_saturated), float(out.inside_safety_radius),
                       float(out.min_distance)]
        else:
            values += [math.nan] * 4
        values += [*e_p, *e_v, timing.lateness_s, float(timing.late), float(self.tick_clock.late_ticks),
                   timing.period_s, newest, oldest]
        for j in self.neighbours:
            values += self._bearing_of(j)
        msg = Float64MultiArray()
        if self._terms_dim is None or self._terms_dim.size != len(values):
            labels = list(TERMS_FIELDS) + [f"g_{j}_{a}" for j in self.neighbours for a in "xyz"]
            self._terms_dim = MultiArrayDimension(label=",".join(labels), size=len(values), stride=len(values))
        msg.layout.dim = [self._terms_dim]
        # array('d') is taken as is by the rclpy setter (a list is type-checked element by element)
        msg.data = array.array("d", values)
        self._terms_pub.publish(msg)

    def _bearing_of(self, j: int) -> list[float]:
        if self.use_bearing_topic:
            return list(self._bearing[j].value) if j in self._bearing else [math.nan] * 3
        if j in self._pose and self.vid in self._pose:
            g, _ = bearing(self._pose[j].value[0] - self._pose[self.vid].value[0])
            return list(g)
        return [math.nan] * 3

    def state_json(self, now: float, step: Step, status: VehicleStatus) -> dict[str, Any]:
        """The state topic's JSON object."""
        return {
            "id": self.vid, "role": self.role, "t": round(now, 3), "phase": step.phase.value, "ready": step.ready,
            "healthy": not step.faults, "faults": list(step.faults), "failures": list(self.mission.failures),
            "link_alive": status.alive, "armed": status.armed, "mode": status.mode, "t0": self._t0,
            "finished": step.finished, "success": step.success, "ticks": self.tick_clock.ticks,
            "late_ticks": self.tick_clock.late_ticks,
        }

    def _publish_state(self, now: float, step: Step, status: VehicleStatus) -> None:
        """Publish the state at once when it changes, else every STATE_PERIOD_S (it is JSON, read by every node)."""
        state = self.state_json(now, step, status)
        key = json.dumps({k: v for k, v in state.items() if k not in _STATE_VOLATILE})
        if key == self._state_key and now < self._next_state:
            return
        self._state_key, self._next_state = key, now + STATE_PERIOD_S
        self._state_pub.publish(String(data=json.dumps(state)))

    def _publish_diagnostics(self, step: Step, status: VehicleStatus) -> None:
        st = DiagnosticStatus()
        st.name = f"bpe_quadrotor_ros: {self.role} {self.vid}"
        st.hardware_id = f"vehicle{self.vid}"
        if step.phase == Phase.FAILED or (step.faults and step.phase not in (Phase.WAIT_LINK,)):
            st.level = DiagnosticStatus.ERROR
        elif self.mission.failures or step.faults:
            st.level = DiagnosticStatus.WARN
        else:
            st.level = DiagnosticStatus.OK
        st.message = step.phase.value + (": " + "; ".join(step.faults) if step.faults else "")
        out = self._last_out
        kv = {
            "phase": step.phase.value, "ready": str(step.ready), "armed": str(status.armed), "mode": status.mode,
            "link_alive": str(status.alive), "ticks": str(self.tick_clock.ticks),
            "late_ticks": str(self.tick_clock.late_ticks), "failures": "; ".join(self.mission.failures),
            "min_distance_m": "nan" if out is None else f"{out.min_distance:.3f}",
            "gains": f"kp={self.gains.kp} kd={self.gains.kd} n={self.gains.n} ko={self.gains.ko} "
                     f"k_yaw={self.gains.k_yaw}",
        }
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self._diag_pub.publish(arr)

    def _log_throttled(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._throttle.get(key, -math.inf) >= LOG_THROTTLE_S:
            self._throttle[key] = now
            self.get_logger().error(text)

    # ------------------------------------------------------------------------------------------------ shutdown

    def shutdown_vehicle(self, timeout_s: float | None = None) -> None:
        """Leave the vehicle safe, then close the link: armed in OFFBOARD -> HOLD (bounded wait), else LAND.

        While waiting for the acknowledgement the last setpoint keeps streaming, so PX4 never sees OFFBOARD
        without a stream. Idempotent; never raises.
        """
        link, self._link = self._link, None
        if link is None:
            return
        timeout = self.params.shutdown_timeout_s if timeout_s is None and hasattr(self, "params") else (
            timeout_s or 2.0)
        try:
            st = link.status
            status = VehicleStatus(alive=bool(st.alive), armed=bool(st.armed), mode=str(st.mode))
            cmd = shutdown_command(status)
            if cmd is not None:
                self.get_logger().warning(f"shutdown while armed in {status.mode}: commanding {cmd.value}")
                ok = self._wait_streaming(link, link.set_mode(cmd.value), timeout)
                if not ok:
                    self.get_logger().error("HOLD not confirmed on shutdown: commanding LAND")
                    self._wait_streaming(link, link.land(), timeout)
        except Exception as exc:  # noqa: BLE001 - never let a shutdown problem hide the original exit
            self.get_logger().error(f"safe shutdown: {type(exc).__name__}: {exc}")
        finally:
            try:
                link.close()
            except Exception as exc:  # noqa: BLE001 - shutdown path
                self.get_logger().error(f"closing the link: {exc}")

    def _wait_streaming(self, link: LinkLike, pending: Any, timeout_s: float) -> bool:
        setpoint = self._last_setpoint or hover_setpoint(getattr(self, "mass", 1.0))
        deadline = time.monotonic() + timeout_s
        period = 1.0 / getattr(getattr(self, "params", None), "control_hz", 33.0)
        while time.monotonic() < deadline and not pending.done:
            try:
                link.send_rates_thrust(*setpoint)
            except Exception as exc:  # noqa: BLE001 - the link may be failing; keep waiting for the answer
                self._log_throttled("shutdown-stream", f"setpoint on shutdown: {exc}")
            time.sleep(period)
        result = pending.result if pending.done else None
        return bool(result is not None and result.ok)

    def _close_link(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            try:
                link.close()
            except Exception as exc:  # noqa: BLE001 - start-up failed already; report that one
                print(f"closing the link: {exc}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------- main


def run(role: str, args: Sequence[str] | None = None, link_factory: LinkFactory | None = None) -> int:
    """Run one follower/leader node until its mission is over or it is stopped; returns the exit code.

    Jazzy form: ``rclpy.init`` / try / ``KeyboardInterrupt`` / finally (safe shutdown of the vehicle,
    ``destroy_node``, ``rclpy.try_shutdown``). SIGINT and SIGTERM stop the spin loop (our own handlers, so that
    the vehicle is made safe before the context goes down).
    """
    argv = list(sys.argv if args is None else args)
    vid = peek_id(argv, missing="?")
    with StopSignals() as stop:
        try:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
            print(f"{role} (id {vid}): error: cannot initialise ROS: {exc}".replace("\n", " "), file=sys.stderr)
            return EXIT_CONFIG
        node: AgentNode | None = None
        code = EXIT_OK
        try:
            name = f"{role}_{vid}" if vid.isdigit() else role
            node = AgentNode(role, link_factory=link_factory, node_name=name)
            if stop:  # a signal during start-up
                return EXIT_OK
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop and not node.finished:
                executor.spin_once(timeout_sec=0.05)
            if node.finished and not node.params.exit_when_done:
                while not stop:
                    executor.spin_once(timeout_sec=0.1)
            code = node.exit_code if node.finished else EXIT_OK
            if stop:
                node.get_logger().info(f"stopped by signal {stop.name}")
        except KeyboardInterrupt:
            code = EXIT_OK
        except BpeError as exc:
            print(f"{role} (id {vid}): error: {exc}".replace("\n", " "), file=sys.stderr)
            code = EXIT_CONFIG if node is None else EXIT_FAILED
        except Exception as exc:  # noqa: BLE001 - unexpected: still one line and a safe vehicle
            print(f"{role} (id {vid}): unexpected error: {type(exc).__name__}: {exc}".replace("\n", " "),
                  file=sys.stderr)
            code = EXIT_FAILED
        finally:
            if node is not None:
                node.shutdown_vehicle()
                node.destroy_node()
            rclpy.try_shutdown()
    return code


def main_for(role: str, args: Sequence[str] | None = None) -> None:
    """Console entry point body: run and exit with its code."""
    sys.exit(run(role, args))

