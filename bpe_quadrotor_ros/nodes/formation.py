"""``formation``: every vehicle's controller in one process, as one ground computer flies a formation over radios.

    ros2 run bpe_quadrotor_ros formation --ros-args -p config_file:=paper_flight [-p ids:=[1,2,3]]
        [--params-file per_node.yaml]

Still one node per quadrotor (``leader_1``, ``follower_2``, ...), each with its own name, parameters, MAVLink
link, topics and mission, exactly as the ``follower`` / ``leader`` executables run them one per computer. What the
process shares is the executor and the control clock: one timer of the ``formation`` host node ticks every
vehicle it hosts, in id order, at the control rate (vehicles with another ``control_hz`` get a timer of their
own), so the process wakes up once per period instead of once per vehicle - rclpy's wake-up costs about 1 ms. A failed
vehicle affects the others exactly as across processes: through its state topic (``health``, docs/safety.md), so
the same failure gives the same reaction in both layouts.

Parameters:
- ``-p name:=value`` reaches every node of the process (ROS's rule for a global ``-p``), so ``config_file``,
  ``mavlink_port_offset``, ``duration_s``, ... set the whole formation; ``id`` is set by the host per node.
- ``--params-file`` sections per node name (``follower_2: {ros__parameters: {kp: 0.4}}``, ``/**`` for all) set
  one vehicle, as ROS users expect.
- the host's own: ``config_file`` (the experiment) and ``ids`` (which of its agents this process flies; default
  all, e.g. ``[2, 3]`` when the leader runs elsewhere).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from functools import partial
from typing import Any

from rclpy.clock import JumpThreshold, ROSClock
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.nodes.agent_host import run_agents
from bpe_quadrotor_ros.nodes.agent_node import FLUSH_TIMEOUT_S, AgentNode, make_agent
from bpe_quadrotor_ros.nodes.link_protocol import LinkFactory
from bpe_quadrotor_ros.nodes.lockstep_answer import LockstepAnswer, tick_and_answer
from bpe_quadrotor_ros.nodes.markers import MarkerPublisher
from bpe_quadrotor_ros.ros import params as agent_params
from bpe_quadrotor_ros.ros.param_schema import UNSET, Param, Schema, wants_help
from bpe_quadrotor_ros.ros.polled import SharedSubscriptions

HOST_NAME = "formation"
# From this many vehicles on a timer, the followers' laws are evaluated in one batched call (equal, bit for bit, to
# each vehicle's own): below it numpy's fixed cost per call is more than the per-vehicle float math it replaces
# (docs/measurements.md, hot_path_cost: even at about 20 followers).
BATCH_FROM = 20
# The host node's own parameters (every agent node of the process has the follower / leader ones).
PARAMETERS = Schema(HOST_NAME, "every vehicle's controller in one process (one node per vehicle, one executor, one "
                    "control clock)", (
    Param("config_file", "str", agent_params.DEFAULT_CONFIG, "experiment YAML (path or shipped name); a global -p "
          "reaches every agent node too"),
    Param("ids", "int[]", UNSET, "agent ids this process flies, e.g. [2, 3] when the leader runs elsewhere; unset: "
          "every agent of config_file", distinct=True),
))
HELP_NOTE = ("A global -p reaches every node of the process: the host takes the parameters below, and every agent "
             "node (leader_1, follower_2, ...) takes the follower / leader ones (follower --help); --params-file "
             "sections per node name set one vehicle.")


class FormationHost(Node):
    """The ``formation`` node: reads which agents to fly, builds one agent node each, ticks them.

    Args:
        context: the rclpy context of every node of the process.
        link_factory: vehicle link factory handed to every agent (tests inject fakes).
        **node_kwargs: passed to ``rclpy.node.Node`` (cli_args, parameter_overrides, ...).

    Raises:
        ConfigError: a bad ``ids``, ``config_file`` or unknown parameter (one line); an agent's own start-up
            error (a bad parameter, or a LinkError naming the endpoint). Agents already built are closed again.
    """

    def __init__(self, context: Context, link_factory: LinkFactory | None = None, **node_kwargs: Any) -> None:
        super().__init__(HOST_NAME, context=context, **node_kwargs)
        self.agents: list[AgentNode] = []
        values = PARAMETERS.read(self, also_known=agent_params.PARAMETERS.names)
        # Loaded once for the whole process: every agent node reuses it (unless its config_file names another).
        self.config: FormationConfig = load_config(resolve_config(str(values["config_file"])))
        self.ids = self._ids(values["ids"])
        shared = SharedSubscriptions()  # each motion-capture topic taken and converted once for every agent
        try:
            for k in self.ids:
                role = str(self.config.agent(k).role)
                self.agents.append(make_agent(
                    role, link_factory=link_factory, node_name=f"{role}_{k}", own_timer=False,
                    extra_known=PARAMETERS.names, config=self.config, shared=shared, context=context,
                    parameter_overrides=[Parameter("id", value=k)],
                ))
        except BaseException:
            self.close_agents()
            raise
        by_period: dict[float, list[AgentNode]] = {}
        for a in self.agents:
            by_period.setdefault(1.0 / a.params.control_hz, []).append(a)
        self._answer: LockstepAnswer | None = None
        if bool(self.get_parameter("use_sim_time").value):
            self._start_lockstep(by_period)
        markers = MarkerPublisher(self, self.agents, max(a.params.markers_hz for a in self.agents))
        for period, group in by_period.items():
            self.create_timer(period, markers.following(partial(tick_and_answer, group, self._answer, BATCH_FROM)))
        if self._answer is not None:  # the timer exists (created at simulated time 0): the clock may start
            self._answer.ready()
        self.get_logger().info(
            f"formation: {self.config.source}, vehicles {list(self.ids)} ("
            + ", ".join(f"{a.get_name()} at {a.params.control_hz:g} Hz" for a in self.agents) + ")")

    def _ids(self, value: list[int] | None) -> tuple[int, ...]:
        """The agents to fly: ``value`` (the ``ids`` parameter, distinct already), or every agent if unset."""
        known = [int(a.id) for a in self.config.agents]
        if not value:
            return tuple(known)
        ids = tuple(int(v) for v in value)
        if any(k not in known for k in ids):
            raise ConfigError(f"{self.config.source}: parameter ids: {list(ids)} must be distinct agent ids of "
                              f"the experiment ({', '.join(str(k) for k in known)})")
        return tuple(sorted(ids))

    def _start_lockstep(self, by_period: dict[float, list[AgentNode]]) -> None:
        """Simulated time (use_sim_time): every agent reads the host's clock, and each tick answers the clock
        owner on /lockstep/ack (ros/lockstep.py).

        Raises:
            ConfigError: the agents have different control rates (the clock owner waits at one period).
        """
        if len(by_period) > 1:
            raise ConfigError("use_sim_time: every agent of a formation needs the same control_hz in lockstep (the "
                              f"clock owner waits at one control period), got {sorted(1.0 / p for p in by_period)}")
        clock = self.get_clock()
        # Simulated time moves only when a /clock message is taken, so within a callback it is one value: read once
        # and kept until the clock moves (a jump callback forgets it), where a tick asked the clock about ten times
        # per vehicle (rclpy's Clock.now costs ~10 us). Equal to reading the clock each time.
        cached: list[float | None] = [None]

        def now() -> float:
            t = cached[0]
            if t is None:
                t = cached[0] = clock.now().nanoseconds * 1e-9
            return t

        def moved(_jump: object) -> None:
            cached[0] = None

        self._time_jump = clock.create_jump_callback(
            JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=Duration(nanoseconds=-1),
                          on_clock_change=True), post_callback=moved)
        for a in self.agents:
            a.use_time_of(now)
            # One /clock subscription for the process: each agent's clock follows the host's time source, so a
            # /clock message is taken once, not once per hosted node (rclpy exposes a node's TimeSource only
            # privately).
            agent_clock = a.get_clock()
            if isinstance(agent_clock, ROSClock):  # always: a node's clock is ROS time
                a._time_source.detach_node()
                self._time_source.attach_clock(agent_clock)
        self._answer = LockstepAnswer(self, self.ids, self.agents[0].auth.key)  # one key for the whole flight

    def release_lockstep(self) -> None:
        """Lockstep: tell the clock owner none of the hosted vehicles will tick again (before making them safe)."""
        if self._answer is not None:
            self._answer.release()

    def flush_outputs(self, timeout_s: float = FLUSH_TIMEOUT_S) -> None:
        """Wait, bounded [s, wall], until the clock owner has the last answers (the process is about to end)."""
        if self._answer is not None:
            self._answer.flush(timeout_s)

    def close_agents(self) -> None:
        """Close the links of the agents built so far and destroy them (start-up failure)."""
        for a in self.agents:
            a.shutdown_vehicle()
            a.destroy_node()
        self.agents = []


def run(args: Sequence[str] | None = None, link_factory: LinkFactory | None = None) -> int:
    """Run the formation process until every mission is over or SIGINT/SIGTERM; returns the exit code
    (``--help``: the parameter table, exit 0, before ROS starts)."""
    if wants_help(sys.argv if args is None else args):
        print(PARAMETERS.help_text(HOST_NAME, HELP_NOTE), end="")
        return 0

    def build(context: Context) -> tuple[list[AgentNode], list[Node]]:
        host = FormationHost(context, link_factory)
        return list(host.agents), [host]

    return run_agents(HOST_NAME, args, build)


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point (``formation``)."""
    try:
        sys.exit(run(args))
    except BpeError as exc:  # pragma: no cover - run() reports its own errors; last guard
        print(f"{HOST_NAME}: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
