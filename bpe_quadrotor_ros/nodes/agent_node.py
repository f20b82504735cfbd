"""The follower and leader nodes: one vehicle of the formation each (parameters, inputs, the control tick, the
mission, safety, outputs), and the Jazzy ``main()`` with a safe shutdown of the vehicle.

The node is thin: measurements via ``nodes.measurements`` (frames via ``ros_io``), the law via ``control.law``,
MAVLink via ``mavlink.link`` (typed by ``nodes.link_protocol``), the mission and safety decisions via ``mission``,
the terms message via ``nodes.terms``. Each control tick (:meth:`AgentNode.tick`: the node's own ``create_timer``
at ``control_hz``, or the ``formation`` process's timer, which ticks every vehicle it hosts):

1. takes the newest samples of every input (polled subscriptions: no Python runs per message);
2. computes the law's command (follower: bearings, relative velocities and, with mocap bearings, distances;
   leader: its own position) - or records why it cannot;
3. steps the mission state machine and issues its command (non-blocking: the link acknowledges in the background);
4. sends the setpoint stream the mission asks for, then publishes the terms and the state.

Topics (all per vehicle k unless formation-wide; names are parameters, see ``ros.params``):

- in  ``/vehicle{j}/mocap/pose``   geometry_msgs/PoseStamped, ENU/FLU (own and neighbours), SENSOR_QOS
- in  ``/vehicle{j}/mocap/twist``  geometry_msgs/TwistStamped, linear ENU, SENSOR_QOS
- in  ``/vehicle{k}/bearing/vehicle{j}`` geometry_msgs/Vector3Stamped unit ENU (``bearing_source: topic``)
- in  ``/formation/start``         bpe_quadrotor_interfaces/FormationStart, t0 on the node clock, LATCHED_QOS; taken
  from the leader only
- in  ``/formation/land``          bpe_quadrotor_interfaces/FormationLand (reason), LATCHED_QOS: every node lands
- in  ``/vehicle{j}/state``        of the vehicles it watches (``health.watched_ids``: a follower its neighbours and
  the leader): a failed one is a fault, so the failure follows the sensing graph (``health``, docs/safety.md)
- out ``/vehicle{k}/state``        bpe_quadrotor_interfaces/VehicleState (see ``state_fields``), STATUS_QOS, at once
  on a change
- out ``/vehicle{k}/control/terms`` bpe_quadrotor_interfaces/ControlTerms (``nodes.terms``), control rate, STATUS_QOS
- out ``/diagnostics``             diagnostic_msgs/DiagnosticArray, 1 Hz
- leader only: out ``/formation/start`` (once every vehicle is ready), out ``/formation/land`` (on the service,
  when the leader's own mission fails, or with ``safety.on_failure: all`` when any vehicle fails), service
  ``/formation/land_all`` std_srvs/Trigger, in ``/vehicle{j}/state`` of every vehicle.

With a MAVLink signing key (``signing_key_file``), start, land-all and states carry an HMAC tag over their content,
sender id and counter (``ros.auth``, ``supervision.auth``); one without a valid tag, from the wrong sender or
replayed is refused, counted (``/diagnostics``: ``auth_refused``) and logged with its topic.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import numpy as np
from bpe_quadrotor_interfaces.msg import ControlTerms, FormationLand, FormationStart, VehicleState
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from bpe_quadrotor_ros.config.schema import AgentConfig, FormationConfig
from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.law import (
    ControlOutput,
    FollowerInputs,
    follower_command,
    gain_condition,
    leader_command,
    relative_desired,
)
from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.nodes.camera_follower import BEARING_PHASES, VelocityBroadcast, ViewYawPolicy
from bpe_quadrotor_ros.nodes.input_trust import InputTrust, latched, mocap_limits, px4_estimate
from bpe_quadrotor_ros.nodes.link_protocol import (
    FailedCommand,
    LinkFactory,
    PendingLike,
    VehicleLinkLike,
    default_link_factory,
)
from bpe_quadrotor_ros.nodes.lockstep_answer import LockstepAnswer, tick_and_answer
from bpe_quadrotor_ros.nodes.markers import MarkerPublisher
from bpe_quadrotor_ros.nodes.measurements import MeasurementStore
from bpe_quadrotor_ros.nodes.terms import TERMS_FIELDS, TermsBuilder
from bpe_quadrotor_ros.ros.auth import FormationAuth
from bpe_quadrotor_ros.ros.formation_msgs import land_message, start_message, start_time, state_message
from bpe_quadrotor_ros.ros.io import LATCHED_QOS, STATUS_QOS
from bpe_quadrotor_ros.ros.params import NodeParams, expand, read_params, updated_gains
from bpe_quadrotor_ros.ros.polled import PolledGroup, PolledSubscription, SharedSubscriptions
from bpe_quadrotor_ros.supervision.auth import formation_key
from bpe_quadrotor_ros.supervision.health import (
    STATE_PERIOD_S,
    PeerState,
    Verdict,
    leader_land_all,
    parse_state,
    peer_verdict,
    watched_ids,
)
from bpe_quadrotor_ros.supervision.link_health import LinkWatch
from bpe_quadrotor_ros.supervision.mission import (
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
    TickTiming,
    VehicleStatus,
    accept_start,
    formation_start,
    inside_box,
    predicted_in_box,
    shutdown_command,
)

__all__ = [
    "EXIT_CONFIG", "EXIT_FAILED", "EXIT_OK", "TERMS_FIELDS", "AgentNode", "FollowerNode", "LeaderNode",
    "hover_setpoint", "make_agent",
]

EXIT_OK = 0  # mission completed (or land-all), or stopped by SIGINT/SIGTERM with the vehicle left safe
EXIT_FAILED = 1  # mission ended on the safe path, or an unexpected error
EXIT_CONFIG = 2  # bad parameters / experiment file / endpoint at start-up
STATE_READY_MAX_AGE_S = 1.0  # leader: a vehicle's ready flag counts only if its state is this fresh [s]
LOG_THROTTLE_S = 1.0
DIAGNOSTICS_PERIOD_S = 1.0
FLUSH_TIMEOUT_S = 0.5  # [s, wall] at the end, how long the last state may take to reach its readers
_STATE_VOLATILE = frozenset({"t", "ticks", "late_ticks"})  # fields that change every tick
STREAM_CODES = {Stream.NONE: 0.0, Stream.HOVER: 1.0, Stream.LAW: 2.0}


class TickStart(NamedTuple):
    """What the first half of a tick read (:meth:`AgentNode.begin_tick`)."""

    timing: TickTiming
    now: float
    status: VehicleStatus


def _state_of(k: int) -> Callable[[Any], bool]:
    """Whether a state message reads as vehicle k's (what counts for its topic's publisher latch)."""
    def valid(msg: Any) -> bool:
        try:
            return parse_state(msg, 0.0).id == k
        except BpeError:
            return False
    return valid


def hover_setpoint(mass: float) -> tuple[FloatArray, float]:
    """Level, hover-thrust setpoint: zero body rates [rad/s, FRD] and m g [N] (keeps PX4's offboard signal)."""
    return np.zeros(3), mass * GRAVITY


class AgentNode(Node):
    """One vehicle of the formation: what followers and the leader share. Use :class:`FollowerNode` or
    :class:`LeaderNode` (or :func:`make_agent`); ``nodes.agent_host`` runs them in a process.

    Args:
        link_factory: builds the vehicle link from the parameters (default: the real MAVLink link).
        node_name: ROS node name (``agent_host.run_agent`` and the formation host give ``<role>_<id>``;
            default ``<role>``).
        own_timer: the node runs its own control timer; False when a host (the ``formation`` process) calls
            :meth:`tick` at ``params.control_hz``.
        extra_known: parameter names of the hosting process that may reach this node (not typos).
        config: the experiment the hosting process loaded already (read again only if ``config_file`` names
            another file).
        shared: the process's motion-capture subscriptions, one per topic for every node that reads it (the
            ``formation`` host gives every agent the same); None: the node's own.
        **node_kwargs: passed to ``rclpy.node.Node`` (context, cli_args, parameter_overrides, ...).

    Raises:
        ConfigError: bad parameters, experiment file or id (one-line message naming them).
        LinkError: the MAVLink endpoint cannot be opened.
    """

    role = "agent"

    def __init__(
        self, *, link_factory: LinkFactory | None = None, node_name: str | None = None, own_timer: bool = True,
        extra_known: Iterable[str] = (), config: FormationConfig | None = None,
        shared: SharedSubscriptions | None = None, **node_kwargs: Any,
    ) -> None:
        super().__init__(node_name or self.role, **node_kwargs)
        self._link: VehicleLinkLike | None = None
        self._shared = shared
        try:
            self._setup(link_factory or default_link_factory, own_timer, tuple(extra_known), config)
        except BaseException:
            self._close_link()
            raise

    # ------------------------------------------------------------------------------------------------ set-up

    def _neighbour_ids(self) -> tuple[int, ...]:
        return ()

    def _setup(self, link_factory: LinkFactory, own_timer: bool, extra_known: tuple[str, ...],
               loaded: FormationConfig | None) -> None:
        params, config = read_params(self, self.role, extra_known, loaded)
        self.params: NodeParams = params
        self.config: FormationConfig = config
        p = params
        self.agent: AgentConfig = self.config.agent(p.vehicle_id)
        self.vid = p.vehicle_id
        self.ids: tuple[int, ...] = tuple(int(a.id) for a in self.config.agents)
        self.neighbours: tuple[int, ...] = self._neighbour_ids()
        self.leader_id = next(int(a.id) for a in self.config.agents if a.role == "leader")
        self.on_failure = str(self.config.safety.on_failure)
        # Whose health counts for this vehicle (health.watched_ids); the leader also reads every state for readiness.
        self.watched: tuple[int, ...] = watched_ids(self.vid, self.role, self.neighbours, self.leader_id, self.ids,
                                                    self.on_failure)
        self.peer_states: dict[int, PeerState] = {}
        self.verdict = Verdict()
        # The desired trajectory is sampled for these agents only, this vehicle first (row 0).
        self.sampled: tuple[int, ...] = (self.vid, *self.neighbours)
        self.gains: Gains = p.gains
        self.mass = float(self.agent.vehicle.mass)
        self.yaw_ref = math.radians(float(self.agent.yaw_deg))
        self.p0_star = np.asarray(self.config.trajectory.sample_agents(0.0, (self.vid,))[0][0], dtype=float)  # [m, NED]
        self._desired_cache: tuple[float, Any] | None = None
        self._state_key: list[Any] | None = None
        self._next_state = -math.inf
        safety = self.config.safety
        self.geofence = (tuple(safety.geofence_min), tuple(safety.geofence_max))
        self.stop_time_s = float(safety.geofence_stop_time_s)
        self.mission = Mission(MissionSettings(
            duration_s=p.duration_s, hold_before_land_s=float(safety.hold_before_land_s),
            start_tolerance_m=float(self.config.mission.start_tolerance_m), ready_hold_s=p.ready_hold_s,
            link_timeout_s=p.link_timeout_s, takeoff_timeout_s=p.takeoff_timeout_s,
            start_timeout_s=p.start_timeout_s,
        ))
        self.tick_clock = TickClock(1.0 / p.control_hz)
        self._t0: float | None = None
        self._land_reason: str | None = None
        self._pending: tuple[Command, PendingLike] | None = None
        self._last_step: Step | None = None
        self._last_t = -math.inf  # node time [s] of the last step
        self._last_out: ControlOutput | None = None
        self._edge_fault: str | None = None
        self._rejected: dict[str, str] = {}  # topic -> why its last refused motion-capture sample was refused
        self._throttle: dict[str, float] = {}
        self._next_diag = 0.0
        # Formation message tags: keyed by the MAVLink signing key, else no tags (every message accepted).
        self.auth = FormationAuth(formation_key(p.signing_key) if p.signing_key else None, self.vid)
        self.finished = False
        self.exit_code = EXIT_OK

        self._time_fn: Callable[[], float] | None = None  # use_time_of: another node's clock (formation lockstep)
        log_line: Callable[[str], None] = lambda line: self.get_logger().info(f"link: {line}")  # noqa: E731
        if bool(self.get_parameter("use_sim_time").value):
            # Simulated time: the link's heartbeat-alive, command and offboard-stream timeouts run on ROS time too.
            self._link = link_factory(p, self.agent, log_line, clock=self._now)
        else:
            self._link = link_factory(p, self.agent, log_line)
        self._link.start()

        # Inputs are polled at the tick: a callback per motion-capture message would wake the executor hundreds
        # of times a second (about 1 ms of Python each).
        self._polled = PolledGroup()
        on_system_clock = not bool(self.get_parameter("use_sim_time").value)
        self.measurements = MeasurementStore(self, self.vid, self.neighbours, p, self._polled,
                                             on_system_clock=on_system_clock, shared=self._shared,
                                             mocap_hz=float(self.config.rates.mocap_hz),
                                             limits=mocap_limits(self.config.safety))
        link_clock = self._now if not on_system_clock else time.monotonic
        self.measurements.compare_own_with(px4_estimate(lambda: self._link, link_clock))
        # Each input latches onto its first publisher (nodes/input_trust.py); land-all is taken from anyone. With a
        # key the tags authenticate the formation's own messages instead: a latch there would let a forged first
        # message lock the real sender out.
        tagged = self.auth.enabled
        self._start_sub: PolledSubscription[Any] = PolledSubscription(
            self, FormationStart, p.start_topic, LATCHED_QOS, self._polled, on_system_clock=on_system_clock,
            latch_rate_hz=None if tagged else 1.0)
        self._land_sub: PolledSubscription[Any] = PolledSubscription(
            self, FormationLand, p.land_topic, LATCHED_QOS, self._polled, on_system_clock=on_system_clock)
        self._state_subs: dict[int, PolledSubscription[Any]] = {
            k: PolledSubscription(self, VehicleState, expand(p.state_topic, k), STATUS_QOS, self._polled,
                                  on_system_clock=on_system_clock, latch_rate_hz=None if tagged else p.control_hz,
                                  latch_valid=_state_of(k))
            for k in self._state_ids()
        }
        self._trust = InputTrust(
            self, {**self.measurements.latches(), **latched([self._start_sub, *self._state_subs.values()])},
            p.land_topic, not on_system_clock, self.get_logger().warning)
        self._state_topic = expand(p.state_topic, self.vid)
        self._state_pub = self.create_publisher(VehicleState, self._state_topic, STATUS_QOS)
        self._terms_pub = self.create_publisher(ControlTerms, expand(p.terms_topic, self.vid), STATUS_QOS)
        self._terms = TermsBuilder(self.neighbours)
        self._velocity = VelocityBroadcast(self, expand(p.velocity_topic, self.vid)) if p.velocity_broadcast else None
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", STATUS_QOS)
        # Link health on /diagnostics and the console (supervision/link_health.py); ages and round trips only on the
        # system clock (simulated time dates receptions by the tick).
        self.link_watch = LinkWatch(self.config.rates.mocap_hz, p.staleness_s, p.control_hz, on_system_clock)
        self._setup_role(on_system_clock)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._timer = None
        self._answer: LockstepAnswer | None = None
        if own_timer:
            # Lockstep (use_sim_time): this process answers the clock owner for its vehicle after each tick; the
            # timer exists from here, at simulated time 0 (nodes/lockstep_answer.py).
            self._answer = answer = LockstepAnswer(self, (self.vid,), self.auth.key) if not on_system_clock else None
            markers = MarkerPublisher(self, (self,), p.markers_hz)
            self._timer = self.create_timer(1.0 / p.control_hz,
                                            markers.following(lambda: tick_and_answer((self,), answer)))
            if answer is not None:
                answer.ready()
        self.get_logger().info(
            f"{self.role} {self.vid}: {self.config.source}, neighbours {list(self.neighbours)}, endpoint "
            f"{p.mavlink_endpoint}, {p.control_hz:g} Hz, formation {p.duration_s:g} s"
        )

    @property
    def owns_timer(self) -> bool:
        """The node runs its own control timer (False: a host calls :meth:`tick`)."""
        return getattr(self, "_timer", None) is not None

    def _setup_role(self, on_system_clock: bool) -> None:
        """Role-specific topics and services (after the shared ones)."""

    def _state_ids(self) -> tuple[int, ...]:
        """Vehicles whose state topic this node reads (the watched ones; the leader: every other vehicle)."""
        return self.watched

    # ------------------------------------------------------------------------------------------------ inputs

    def _now(self) -> float:
        """The node's time [s, ROS time: simulated with use_sim_time], or the clock given to :meth:`use_time_of`."""
        if self._time_fn is not None:
            return self._time_fn()
        return self.get_clock().now().nanoseconds * 1e-9

    def use_time_of(self, clock: Callable[[], float]) -> None:
        """Read time from ``clock`` [s] instead of this node's own ROS clock.

        The ``formation`` host hands its clock to every agent in lockstep: each node has its own ``/clock``
        subscription, and the host's timer may fire before an agent's subscription took the newest ``/clock``; one
        clock for the whole tick makes every vehicle of the tick see the same time.
        """
        self._time_fn = clock

    @property
    def t0(self) -> float | None:
        """The shared formation start [s, node clock], None until it is known."""
        return self._t0

    def _poll_inputs(self, now: float) -> None:
        """Take every input that arrived since the last tick (motion capture, start, land-all, ...)."""
        self._trust.check()
        self.measurements.poll(now)
        self.link_watch.mocap.update(now, *self.measurements.own_pose_receipt())
        rejected = self.measurements.rejected()
        if rejected != self._rejected:
            self._rejected = rejected
            self._log_throttled("rejected", "motion capture refused (the last good sample is kept): " + "; ".join(
                f"{topic}: {why}" for topic, why in sorted(rejected.items())))
        if self.role != "leader":  # the leader is the start's only source
            for msg, _t_rx in self._start_sub.take_dated(now):
                if not self._authentic(msg, self.params.start_topic, frozenset({self.leader_id})):
                    continue
                t0 = start_time(msg)
                why = accept_start(t0, self._t0, now)
                if why is not None:
                    self._log_throttled("start", f"{why}: ignored")
                elif self._t0 is None:
                    self.get_logger().info(f"formation start t0 = {t0:.3f} s (now {now:.3f} s)")
                    self._t0 = t0
        for msg, _t_rx in self._land_sub.take_dated(now):
            # The leader, or the flight tool (sender 0), which lands everyone on Ctrl-C or a stalled vehicle.
            if not self._authentic(msg, self.params.land_topic, frozenset({self.leader_id, 0})):
                continue
            reason = str(msg.reason)[:200] or "land-all"
            if self._land_reason is None:
                self.get_logger().warning(f"land-all: {reason}")
            self._land_reason = reason
        for k, sub in self._state_subs.items():
            self._take_states(k, sub, now)

    def _authentic(self, msg: Any, topic: str, allowed: frozenset[int]) -> bool:
        """Check a formation message's tag (always True without a key); a refused one is counted and logged."""
        verdict = self.auth.check(msg, topic, allowed)
        if verdict.accepted:
            return True
        refused = self.auth.refused()
        self._log_throttled(f"auth-{topic}", f"{topic}: message refused ({verdict.value}, sender "
                                             f"{int(msg.auth.sender_id)}; {sum(refused.values())} refused so far)")
        return False

    def _take_states(self, k: int, sub: PolledSubscription[Any], now: float) -> None:
        """Keep vehicle k's newest *valid* state of those that arrived: junk (malformed, another id) is skipped and
        logged, and cannot hide a good state that came just before it; only junk means the state goes stale."""
        for msg, t_rx in sub.take_dated(now):
            try:
                if not self._authentic(msg, expand(self.params.state_topic, k), frozenset({k})):
                    continue
                state = parse_state(msg, t_rx)
            except BpeError as exc:
                self._log_throttled(f"state-{k}", f"vehicle {k} state ignored: {exc}")
                continue
            if state.id != k:
                self._log_throttled(f"state-{k}", f"vehicle {k} state ignored: it says id {state.id}")
                continue
            self.peer_states[k] = state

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

    def tick(self) -> None:
        """One control tick; never raises (a fault goes to the safe path at the next tick)."""
        start = self.begin_tick()
        if start is not None:
            self.finish_tick(start)

    def begin_tick(self) -> TickStart | None:
        """The first half of :meth:`tick`: read the vehicle and the newest inputs. None: the tick failed (handled
        as in :meth:`tick`). The ``formation`` host runs this for every vehicle, evaluates the followers' laws in one
        batched call (:meth:`law_inputs`), then :meth:`finish_tick` of each; never raises."""
        try:
            self._service_link()  # a driven link (simulated time) reads the vehicle here, in the tick's thread
            timing = self.tick_clock.tick(time.monotonic())
            now = self._now()
            try:
                self._poll_inputs(now)
            except Exception as exc:  # noqa: BLE001 - a bad input message is a fault, not a crash
                self._edge_fault = f"input: {type(exc).__name__}: {exc}"
                self._log_throttled("input", self._edge_fault)
            return TickStart(timing, now, self._vehicle_status())
        except Exception as exc:  # noqa: BLE001 - node edge: never a traceback in flight
            self._tick_failed(exc)
            return None

    def finish_tick(self, start: TickStart, computed: tuple[ControlOutput | None, str | None] | None = None) -> None:
        """The rest of :meth:`tick` after :meth:`begin_tick`, with the law's result (``computed``: the host's
        batched result for this vehicle; None: computed here); never raises."""
        try:
            self._tick(start, computed)
        except Exception as exc:  # noqa: BLE001 - node edge: never a traceback in flight; the next tick sees the fault
            self._tick_failed(exc)

    def _tick_failed(self, exc: Exception) -> None:
        self._edge_fault = f"tick: {type(exc).__name__}: {exc}"
        self._log_throttled("tick", self._edge_fault)
        self._send_hover_if_streaming()

    def law_inputs(self, now: float) -> FollowerInputs | None:
        """The law's arguments at ``now`` for a batched evaluation (a follower with complete measurements); None:
        the tick computes its own command (the leader, missing data, or an input the law refuses, which the tick
        then reports)."""
        return None

    def take_output(self, out: ControlOutput) -> tuple[ControlOutput | None, str | None]:
        """A batched law's result for this vehicle, as :meth:`_compute` would return it."""
        self._last_out = out
        return out, None

    def _tick(self, start: TickStart, computed: tuple[ControlOutput | None, str | None] | None) -> None:
        timing, now, status = start
        out, fault = self._compute(now) if computed is None else computed
        m = self.measurements
        p_own = m.own_position()
        self._before_step(now)
        v_own = m.own_velocity()
        outside = p_own is not None and not inside_box(p_own.tolist(), *self.geofence)
        in_fence = p_own is None or predicted_in_box(
            p_own.tolist(), None if v_own is None else v_own.tolist(), self.stop_time_s, *self.geofence)
        if p_own is not None and not in_fence:
            where = "outside the geofence" if outside else f"predicted outside the geofence in {self.stop_time_s:g} s"
            self._log_throttled("geofence", f"{where} {self.geofence} at p = {np.round(p_own, 3)} m NED")
        started = self._t0 is not None and now >= self._t0
        self.verdict = peer_verdict(now, self.watched, self.peer_states, self.params.staleness_s, started)
        own_verdict = self.verdict if self.role != "leader" else Verdict()  # the leader answers by land-all
        obs = Observation(
            t=now,
            link=status,
            own_fresh=not m.own_stale(now, self.params.staleness_s),
            stale=m.stale_neighbours(now, self.params.staleness_s, bearings=self._last_step is not None
                                     and self._last_step.phase in BEARING_PHASES),
            altitude_error=None if p_own is None else abs(float(p_own[2]) - float(self.p0_star[2])),
            in_geofence=in_fence,
            outside_geofence=outside,
            t0=self._t0,
            land_requested=self._land_reason is not None,
            command_fault=fault or self._edge_fault,
            ack=self._ack(),
            peer_faults=own_verdict.faults,
            peers_ended=own_verdict.ended,
            peers_missing=bool(own_verdict.missing),
        )
        self._edge_fault = None
        step = self.mission.step(obs)
        if step.command is not None:
            self._issue(step.command)  # first: nothing below may keep a safety command from leaving
        for event in step.events:
            self._log_event(event)
        self._after_step(step)
        omega, thrust, clipped = self._stream(step.stream, out, now)
        self._last_step, self._last_t = step, now
        self._publish_terms(now, step, out, omega, thrust, clipped, timing)
        self._publish_state(now, step, status)
        if self._velocity is not None:
            self._velocity.publish(now, m.own_velocity())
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

    def _before_step(self, now: float) -> None:
        """Role hook, after the law and before the mission step (the leader announces the start here)."""

    def _after_step(self, step: Step) -> None:
        """Role hook, after the mission step and its command (the leader announces land-all here)."""

    def _require_link(self) -> VehicleLinkLike:
        if self._link is None:
            raise BpeError("vehicle link closed")
        return self._link

    def _vehicle_status(self) -> VehicleStatus:
        st = self._require_link().status
        landed = int(st.landed_state)
        on_ground = None if landed == px4.MAV_LANDED_STATE_UNDEFINED else landed == px4.MAV_LANDED_STATE_ON_GROUND
        return VehicleStatus(alive=bool(st.alive), armed=bool(st.armed), mode=str(st.mode), on_ground=on_ground)

    def _formation_time(self, now: float) -> float:
        # Before the start (and during take-off) the law is evaluated at the start point of the trajectory.
        return 0.0 if self._t0 is None else max(0.0, now - self._t0)

    def _desired(self, now: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Desired (p, v, a, j) of :attr:`sampled` (this vehicle, then its neighbours), each (len, 3) in that
        order, at the formation time of ``now``; sampled once per tick."""
        t = self._formation_time(now)
        if self._desired_cache is None or self._desired_cache[0] != t:
            self._desired_cache = (t, self.config.trajectory.sample_agents(t, self.sampled))
        return self._desired_cache[1]

    def _compute(self, now: float) -> tuple[ControlOutput | None, str | None]:
        """The law's command from the newest measurements, or (None, reason) if it cannot be computed."""
        if not self.measurements.complete():
            return None, None  # no data yet: staleness reports it, not a command fault
        try:
            out = self._law(self._desired(now))
        except (BpeError, ValueError) as exc:  # InputError from the core or a conversion: bad or degenerate input
            return None, str(exc)
        self._last_out = out
        return out, None

    def _law(self, desired: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> ControlOutput:
        raise NotImplementedError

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
        pending: PendingLike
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
            pending = FailedCommand(f"{cmd.value}: {exc}")
        self.get_logger().info(f"command {cmd.value}")
        self._pending = (cmd, pending)

    def _stale_tick(self, now: float) -> bool:
        """The tick that began at ``now`` [s, node clock] is ``stream_gap_s`` old already: the process was stopped
        inside it (SIGSTOP, a frozen machine), PX4 may have failed safe meanwhile, and a setpoint now would pull it
        back into OFFBOARD (docs/safety.md section 4). The next step sees the gap and stops streaming."""
        late = self._now() - now
        if late <= self.mission.settings.stream_gap_s:
            return False
        self._log_throttled("stale-tick", f"setpoint not sent: the tick is {late:.2f} s old")
        return True

    def _stream(self, stream: Stream, out: ControlOutput | None,
                now: float) -> tuple[FloatArray | None, float, bool]:
        if stream == Stream.NONE or self._stale_tick(now):
            return None, math.nan, False
        if stream == Stream.LAW and out is not None:
            omega, thrust = out.omega, out.thrust
        else:
            omega, thrust = hover_setpoint(self.mass)
        report = self._require_link().send_rates_thrust(omega, thrust)
        return omega, thrust, bool(report.clipped)

    def _send_hover_if_streaming(self) -> None:
        try:
            last = self._last_step
            if self._link is not None and last is not None and last.stream != Stream.NONE and not self._stale_tick(
                    self._last_t):
                self._link.send_rates_thrust(*hover_setpoint(self.mass))
        except Exception as exc:  # noqa: BLE001 - node edge
            self._log_throttled("hover", f"hover setpoint failed: {exc}")

    # ------------------------------------------------------------------------------------------------ publishing

    def _publish_terms(
        self, now: float, step: Step, out: ControlOutput | None, omega: FloatArray | None, thrust: float,
        clipped: bool, timing: TickTiming,
    ) -> None:
        b = self._terms
        b.reset()
        m = self.measurements
        p_own, v_own = m.own_position(), m.own_velocity()
        if p_own is not None and v_own is not None:
            p_star, v_star, _, _ = self._desired(now)
            b.set3("e_p", p_own - p_star[0])
            b.set3("e_v", v_own - v_star[0])
        newest, oldest = m.pose_ages(now)
        b.set("t", now)
        b.set("t_formation", math.nan if self._t0 is None else now - self._t0)
        b.set("phase", float(PHASE_CODES[step.phase]))
        b.set("stream", STREAM_CODES[step.stream])
        if out is not None:
            b.set3("u_b", out.u_b)
            b.set3("u_c", out.u_c)
            b.set3("u", out.u)
            b.set("accel_saturated", float(out.accel_saturated))
            b.set("tilt_saturated", float(out.tilt_saturated))
            b.set("inside_safety_radius", float(out.inside_safety_radius))
            b.set("min_distance", float(out.min_distance))
        if omega is not None:
            b.set3("omega", omega)
        b.set("thrust", thrust)
        b.set("thrust_clipped", float(clipped))
        b.set("tick_lateness_s", timing.lateness_s)
        b.set("late", float(timing.late))
        b.set("late_ticks", float(self.tick_clock.late_ticks))
        b.set("tick_period_s", timing.period_s)
        b.set("newest_pose_age_s", newest)
        b.set("oldest_pose_age_s", oldest)
        for j in self.neighbours:
            b.set3(f"g_{j}", m.bearing_of(j))
        self._terms_pub.publish(b.serialized())

    def state_fields(self, now: float, step: Step, status: VehicleStatus) -> dict[str, Any]:
        """The state message's fields (``ros.formation_msgs.state_message``)."""
        return {
            "vid": self.vid, "role": self.role, "t": now, "phase": step.phase.value, "ready": step.ready,
            "faults": tuple(step.faults), "failures": tuple(self.mission.failures),
            "link_alive": status.alive, "armed": status.armed, "mode": status.mode, "t0": self._t0,
            "finished": step.finished, "success": step.success, "ticks": self.tick_clock.ticks,
            "late_ticks": self.tick_clock.late_ticks, "rejected": self._rejected,
        }

    def _publish_state(self, now: float, step: Step, status: VehicleStatus) -> None:
        """Publish the state at once when it changes, else every STATE_PERIOD_S (read by every node)."""
        state = self.state_fields(now, step, status)
        # Compared as values, not as messages: building (and tagging) the state on every tick to find it unchanged
        # cost more than sending it at its rate.
        key = [v for k, v in state.items() if k not in _STATE_VOLATILE]
        if key == self._state_key and now < self._next_state:
            return
        self._state_key, self._next_state = key, now + STATE_PERIOD_S
        self._state_pub.publish(self.auth.seal(state_message(**state), self._state_topic))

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
        health = getattr(self._link, "health", None)
        link_kv, out_of_band, lines = self.link_watch.update(self._now(), health() if health is not None else None)
        for level, line in lines:
            if level == "PASS":
                self.get_logger().info(line)
            else:
                self.get_logger().warning(line)
        if out_of_band:
            st.level = max(st.level, DiagnosticStatus.WARN)
            st.message += "; link: " + out_of_band
        trust_kv = self._trust.diagnostics()
        if trust_kv:
            st.level = max(st.level, DiagnosticStatus.WARN)
            st.message += "; " + "; ".join(trust_kv.values())
        out = self._last_out
        kv = {
            "phase": step.phase.value, "ready": str(step.ready), "armed": str(status.armed), "mode": status.mode,
            "link_alive": str(status.alive), "ticks": str(self.tick_clock.ticks),
            "late_ticks": str(self.tick_clock.late_ticks), "failures": "; ".join(self.mission.failures),
            "min_distance_m": "nan" if out is None else f"{out.min_distance:.3f}",
            "gains": " ".join(f"{k}={v}" for k, v in dataclasses.asdict(self.gains).items()),
            **link_kv, **trust_kv,
            **self._auth_kv(),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self._diag_pub.publish(arr)

    def _auth_kv(self) -> dict[str, str]:
        """The diagnostics of the formation tags: on or off, and what was refused (``auth_refused``)."""
        if not self.auth.enabled:
            return {"auth": "off (no signing_key_file)"}
        refused = self.auth.refused()
        return {"auth": "on", "auth_refused": "; ".join(f"{k} x{n}" for k, n in refused.items()) or "none"}

    def _service_link(self, link: Any = None) -> None:
        """Run a driven link's step (``VehicleLink.service``): nothing for a link with its own threads."""
        link = self._link if link is None else link
        if link is not None and getattr(link, "driven", False):
            link.service()

    def _log_throttled(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._throttle.get(key, -math.inf) >= LOG_THROTTLE_S:
            self._throttle[key] = now
            self.get_logger().error(text)

    # ------------------------------------------------------------------------------------------------ shutdown

    def release_lockstep(self) -> None:
        """Lockstep, own timer: tell the clock owner this vehicle will not tick again (before making it safe)."""
        if self._answer is not None:
            self._answer.release()

    def flush_outputs(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait, bounded [s, wall], until the readers have this node's last state (and lockstep answer): the
        process is about to end, and a reliable message not yet delivered would be lost with the node."""
        try:
            self._state_pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))
            if self._answer is not None:
                self._answer.flush(timeout_s)
        except Exception as exc:  # noqa: BLE001 - shutting down: a failed wait only loses the courtesy
            self.get_logger().debug(f"flush: {type(exc).__name__}: {exc}")

    def shutdown_vehicle(self, timeout_s: float | None = None) -> None:
        """Leave the vehicle safe, then close the link: armed in OFFBOARD -> HOLD (bounded wait), else LAND.

        While waiting for the acknowledgement a level hover setpoint keeps streaming, so PX4 never sees OFFBOARD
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
            last = getattr(self, "_pending", None)
            pending = last[0] if last is not None else None
            phase = self.mission.phase if hasattr(self, "mission") else None
            requested = phase in (Phase.OFFBOARD, Phase.FORMATION) or pending == Command.OFFBOARD
            cmd = shutdown_command(status, offboard_requested=requested, external=phase == Phase.EXTERNAL)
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

    def _wait_streaming(self, link: VehicleLinkLike, pending: PendingLike, timeout_s: float) -> bool:
        # Level at hover thrust, not the last law command repeated open loop (its body rates would keep turning
        # the vehicle until PX4 takes over).
        setpoint = hover_setpoint(getattr(self, "mass", 1.0))
        deadline = time.monotonic() + timeout_s
        period = 1.0 / getattr(getattr(self, "params", None), "control_hz", 33.0)
        while time.monotonic() < deadline and not pending.done:
            try:
                self._service_link(link)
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


class FollowerNode(AgentNode):
    """A follower: the bearing law from its neighbours' bearings and relative velocities, plus its attitude."""

    role = "follower"

    def _neighbour_ids(self) -> tuple[int, ...]:
        return tuple(self.agent.neighbours)

    def _setup_role(self, on_system_clock: bool) -> None:
        self.view_yaw = ViewYawPolicy(self.config.cameras)
        if self.measurements.use_bearing_topic:
            self.get_logger().warning(
                "bearing_source: topic: distances are unknown, the collision term is OFF for this follower"
            )
        ok, bound = gain_condition(self.gains.kp, self.gains.kd, len(self.neighbours))
        if not ok:
            self.get_logger().warning(
                f"gains kp={self.gains.kp}, kd={self.gains.kd} violate the paper's sufficient condition "
                f"(kd > 1, kp < {bound:.3g} for N_i = {len(self.neighbours)}); flying anyway"
            )

    def _law(self, desired: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> ControlOutput:
        return follower_command(*self._inputs(desired))

    def _inputs(self, desired: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> FollowerInputs:
        p_star, v_star, a_star, j_star = desired
        p_i, R_i, v_i = self.measurements.own()
        g, v_ij, d = self.measurements.relative(p_i, v_i)  # own p only forms bearings
        p_ij_s, v_ij_s = relative_desired(self.vid, self.neighbours, self.sampled, p_star, v_star)
        ages = self.measurements.bearing_ages(self._now())  # None with motion-capture bearings
        yaw_ref, gains = self.view_yaw.apply(R_i, g, self.yaw_ref, self.gains, ages, v_ij, p_ij_s)  # off: unchanged
        g = self.view_yaw.law_bearings(g, ages, v_ij, p_ij_s)
        return FollowerInputs(g, v_ij, d, R_i, p_ij_s, v_ij_s, a_star[0], j_star[0], gains, self.mass,
                              self.config.collision, self.config.limits, yaw_ref)

    def law_inputs(self, now: float) -> FollowerInputs | None:
        if not self.measurements.complete():
            return None
        try:
            return self._inputs(self._desired(now))
        except (BpeError, ValueError):  # the tick's own _compute reports it
            return None


class LeaderNode(AgentNode):
    """The leader: the PD law on its own position; announces the formation start and relays land-all."""

    role = "leader"

    def _setup_role(self, on_system_clock: bool) -> None:
        p = self.params
        self._start_pub = self.create_publisher(FormationStart, p.start_topic, LATCHED_QOS)
        self._land_pub = self.create_publisher(FormationLand, p.land_topic, LATCHED_QOS)
        self.create_service(Trigger, p.land_service, self._on_land_all)
        self._land_announced = False
        self._prestart = Verdict()

    def _state_ids(self) -> tuple[int, ...]:
        return tuple(k for k in self.ids if k != self.vid)  # readiness of every vehicle; watched ones among them

    def _before_step(self, now: float) -> None:
        if self._t0 is None:
            # Before the start every vehicle counts, whatever the policy: the formation needs them all.
            self._prestart = peer_verdict(now, self._state_ids(), self.peer_states, self.params.staleness_s, False)
        else:
            self._prestart = Verdict()
        if self._t0 is None and self._last_step is not None:
            self._maybe_announce_start(now)

    def _after_step(self, step: Step) -> None:
        if self._land_announced or step.finished and not self.mission.failures:
            return
        reason = leader_land_all(self.role, self.mission.failures, self.verdict, self.on_failure, self._prestart)
        if reason is not None:
            self._land_announced = True
            self.get_logger().error(f"land-all: {reason}")
            self.land_all(reason)

    def _law(self, desired: tuple[FloatArray, FloatArray, FloatArray, FloatArray]) -> ControlOutput:
        p_star, v_star, a_star, j_star = desired
        p_i, R_i, v_i = self.measurements.own()
        return leader_command(
            p_i, v_i, R_i, p_star[0], v_star[0], a_star[0], j_star[0],
            self.gains, self.mass, self.config.limits, self.yaw_ref,
        )

    def _maybe_announce_start(self, now: float) -> None:
        ready = {k: s.ready and now - s.t <= STATE_READY_MAX_AGE_S for k, s in self.peer_states.items()}
        ready[self.vid] = bool(self._last_step and self._last_step.ready)
        t0 = formation_start(now, ready, self.ids, self.params.start_delay_s)
        if t0 is not None:
            self._t0 = t0
            self._start_pub.publish(self.auth.seal(start_message(t0), self.params.start_topic))
            self.get_logger().info(f"every vehicle ready: formation start t0 = {t0:.3f} s (in "
                                   f"{self.params.start_delay_s:g} s)")

    def _on_land_all(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            self.land_all("land_all service")
            response.success, response.message = True, f"land-all published on {self.params.land_topic}"
        except Exception as exc:  # noqa: BLE001 - node edge
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
        return response

    def land_all(self, reason: str) -> None:
        """Publish the latched land-all request (every node obeys it, this one included)."""
        self._land_reason = reason
        self._land_pub.publish(self.auth.seal(land_message(reason), self.params.land_topic))


ROLES: dict[str, type[AgentNode]] = {"follower": FollowerNode, "leader": LeaderNode}


def make_agent(role: str, **kwargs: Any) -> AgentNode:
    """A :class:`FollowerNode` or :class:`LeaderNode` (``kwargs`` as for :class:`AgentNode`).

    Raises:
        ConfigError: an unknown role, or whatever the node's start-up raises.
    """
    if role not in ROLES:
        raise ConfigError(f"role: must be 'follower' or 'leader', got {role!r}")
    return ROLES[role](**kwargs)
