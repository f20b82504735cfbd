"""Running agent nodes in a process: one (``follower`` / ``leader``) or several (``formation``).

:func:`run_agents` is the Jazzy ``main()`` body both shapes share: ``rclpy.init`` with our own SIGINT/SIGTERM
handlers (so the vehicles are made safe before the context goes down), build the nodes (a signal during this
start-up abandons it at once: no vehicle is commanded yet), spin one
SingleThreadedExecutor until every mission is over or a signal arrives, then leave every vehicle safe - all of
them at once, each streaming its last setpoint while it waits for PX4's acknowledgement - and destroy the nodes.

A stop signal always ends the process: if the main thread is stuck (a blocked or starved tick) and has not begun its
shutdown within ``lifecycle.STOP_GRACE_S`` of the signal, a watchdog thread leaves the vehicles safe itself, the same
way, and ends the process (:class:`~bpe_quadrotor_ros.ros.lifecycle.StopWatchdog`).

Exit codes: 0 every mission completed (or stopped by a signal with the vehicles left safe), 1 a mission ended on
the safe path or an unexpected error, 2 bad parameters, experiment file or endpoint at start-up (one line).
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from bpe_quadrotor_ros.errors import BpeError
from bpe_quadrotor_ros.nodes.agent_node import (
    EXIT_CONFIG,
    EXIT_FAILED,
    EXIT_OK,
    FLUSH_TIMEOUT_S,
    AgentNode,
    make_agent,
)
from bpe_quadrotor_ros.nodes.link_protocol import LinkFactory
from bpe_quadrotor_ros.ros import params as agent_params
from bpe_quadrotor_ros.ros.lifecycle import StartupInterrupted, StopSignals, StopWatchdog, peek_id
from bpe_quadrotor_ros.ros.param_schema import wants_help

SPIN_TIMEOUT_S = 0.05  # bounds how long a signal waits to be seen [s]
# Hosted agents (ticked by their host's timer) have only services and QoS events for an executor to wait on, and an
# executor pass costs a few hundred microseconds of Python whatever it finds (rclpy builds its wait set on every
# wake-up). So they are not waited on between ticks: every SERVICE_EVERY control ticks one rcl wait set over every
# hosted node's services (a C call per service, no executor) says which nodes have a request waiting, and only
# their executors run. Each hosted node has an executor of its own (one executor holding every hosted node costs more
# than linearly in their number per pass: rclpy matches every QoS event handler against the whole wait set), and
# every one of them also runs in turn, one node per SWEEP_PERIOD_S / len(hosted) of wall time, for what is not a
# service (QoS events: a warning can wait that long). Counted in ticks, not executor passes: in lockstep a slower
# clock means more passes per tick; and at least every SERVICE_MAX_GAP_S of wall time when nothing ticks.
SERVICE_EVERY = 8
SERVICE_CALLS = 2  # ready callbacks served per node and turn (rclpy serves one per spin_once)
SERVICE_MAX_GAP_S = 1.0
SWEEP_PERIOD_S = 2.0  # [s, wall] every hosted node's executor runs at least this often


class HostedServices:
    """Serves the services of the nodes a host ticks, at the cost of one rcl wait set per check (see above).

    Args:
        nodes: the hosted nodes; each gets an executor of its own.
        context: their rclpy context.
        clock: wall time [s] (``time.monotonic``; tests pass a fake).
    """

    def __init__(self, nodes: Sequence[Node], context: Context,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.nodes = tuple(nodes)
        self.executors = [SingleThreadedExecutor(context=context) for _ in self.nodes]
        for ex, node in zip(self.executors, self.nodes, strict=True):
            ex.add_node(node)
        self._context = context
        self._clock = clock
        self._ticks = 0
        self._checked = clock()
        self._swept = clock()
        self._next = 0  # the next node of the sweep
        self.served = 0  # executor passes run for a waiting request (tests, diagnostics)

    def _pointers(self) -> dict[int, int]:
        """Service handle pointer -> index of its node, taken fresh (a node's services may grow at run time)."""
        return {srv.handle.pointer: i for i, node in enumerate(self.nodes) for srv in node.services}

    def waiting(self) -> set[int]:
        """Indices of the nodes with a service request waiting (one rcl wait set, timeout 0)."""
        pointers = self._pointers()
        if not pointers:
            return set()
        try:
            ws = _rclpy.WaitSet(0, 0, 0, 0, len(pointers), 0, self._context.handle)
            for node in self.nodes:
                for srv in node.services:
                    ws.add_service(srv.handle)
            ws.wait(0)
            return {pointers[p] for p in ws.get_ready_entities("service") if p in pointers}
        except Exception:  # noqa: BLE001 - a node being destroyed, a context shutting down: serve them all
            return set(range(len(self.nodes)))

    def _run(self, i: int) -> None:
        for _ in range(SERVICE_CALLS):
            self.executors[i].spin_once(timeout_sec=0.0)

    def after_spin(self, ticks: int) -> None:
        """Call after every pass of the control executor, with the hosted agents' tick count."""
        if not self.nodes:
            return
        now = self._clock()
        if ticks - self._ticks >= SERVICE_EVERY or now - self._checked >= SERVICE_MAX_GAP_S:
            self._ticks, self._checked = ticks, now
            for i in sorted(self.waiting()):
                self.served += 1
                self._run(i)
        # Every node whose turn has come since the last call (several when the calls are further apart than the
        # turns: many nodes, or a slow pass), at most one sweep's worth.
        n = len(self.nodes)
        period = SWEEP_PERIOD_S / n
        due = min(n, int((now - self._swept) / period))
        if due:
            self._swept = now if due == n else self._swept + due * period
            for _ in range(due):
                self._run(self._next % n)
                self._next += 1


# Builds the process's nodes in the given context: (agents, other nodes such as the formation host).
Builder = Callable[[Context], tuple[list[AgentNode], list[Node]]]


def shutdown_bound_s(agent: AgentNode) -> float:
    """Longest ``shutdown_vehicle`` can take [s]: HOLD, then LAND, each waited for ``shutdown_timeout_s``."""
    return 2.0 * agent.params.shutdown_timeout_s + 1.0 if hasattr(agent, "params") else 5.0


def shutdown_all(agents: Sequence[AgentNode]) -> None:
    """Leave every vehicle safe at once (each ``shutdown_vehicle`` streams while it waits); never raises."""
    if not agents:
        return
    if len(agents) == 1:
        agents[0].shutdown_vehicle()
        return
    threads = [threading.Thread(target=a.shutdown_vehicle, name=f"shutdown-{a.get_name()}", daemon=True)
               for a in agents]
    for th in threads:
        th.start()
    for th, a in zip(threads, agents, strict=True):
        th.join(timeout=shutdown_bound_s(a))


def exit_code(agents: Sequence[AgentNode]) -> int:
    """0 when every finished mission succeeded, else 1 (missions still running count as stopped: 0)."""
    return EXIT_FAILED if any(a.finished and a.exit_code != EXIT_OK for a in agents) else EXIT_OK


def run_agents(label: str, args: Sequence[str] | None, build: Builder) -> int:
    """Run the nodes ``build`` makes until every mission is over or SIGINT/SIGTERM; returns the exit code.

    Args:
        label: names the process in one-line errors (``follower (id 2)``, ``formation``).
        args: command line (default ``sys.argv``), ``--ros-args`` included.
        build: makes the nodes once ROS is up; a ``BpeError`` from it is a start-up error (exit 2).
    """
    argv = list(sys.argv if args is None else args)
    with StopSignals() as stop:
        agents: list[AgentNode] = []
        others: list[Node] = []
        safe_lock = threading.Lock()
        made_safe: list[bool] = []

        def make_safe() -> None:
            # Once, from whichever thread gets here first (the main thread's finally, or the watchdog when the main
            # thread is stuck); the other waits until the vehicles are safe.
            with safe_lock:
                if not made_safe:
                    made_safe.append(True)
                    # Lockstep: the clock owner must not wait for this process any more, or the vehicles it is
                    # about to make safe would never be simulated through their HOLD and LAND.
                    for node in (*others, *agents):
                        release = getattr(node, "release_lockstep", None)
                        if release is not None:
                            release()
                    shutdown_all(agents)

        def rescue() -> int:
            make_safe()
            return exit_code(agents)

        watchdog = StopWatchdog(stop, label, rescue, lambda: max((shutdown_bound_s(a) for a in agents), default=0.0)
                                + 5.0).start()
        try:
            with stop.starting():
                rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except StartupInterrupted:
            print(f"{label}: stopped by signal {stop.name} during start-up", file=sys.stderr)
            watchdog.done()
            return EXIT_OK
        except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
            print(f"{label}: error: cannot initialise ROS: {exc}".replace("\n", " "), file=sys.stderr)
            watchdog.done()
            return EXIT_CONFIG
        code = EXIT_OK
        started = False
        try:
            with stop.starting():  # a signal abandons a slow start-up at once (no vehicle is commanded yet)
                agents[:], others[:] = build(rclpy.get_default_context())
            started = True
            gc.freeze()  # start-up objects live for the whole flight: keep them out of every collection (tick p99)
            if stop:  # a signal during start-up
                (agents or others)[0].get_logger().info(f"stopped by signal {stop.name} during start-up")
                return EXIT_OK
            executor = SingleThreadedExecutor()
            hosted = [a for a in agents if not a.owns_timer]
            for node in (*others, *agents):
                if node not in hosted:
                    executor.add_node(node)
            services = HostedServices(hosted, rclpy.get_default_context())

            def spin_once(timeout_s: float) -> None:
                executor.spin_once(timeout_sec=timeout_s)
                if hosted:
                    services.after_spin(max(a.tick_clock.ticks for a in hosted))

            closing: list[tuple[threading.Thread, AgentNode]] = []
            closed: set[AgentNode] = set()

            def all_done() -> bool:
                # A vehicle whose mission is over is left safe and its link closed at once, off the executor
                # thread (the others keep flying), unless it stays up (exit_when_done false); the process ends
                # when every mission is over.
                for a in agents:
                    if a.finished and a not in closed:
                        closed.add(a)
                        if a.params.exit_when_done:
                            th = threading.Thread(target=a.shutdown_vehicle, name=f"done-{a.get_name()}",
                                                  daemon=True)
                            th.start()
                            closing.append((th, a))
                return len(closed) == len(agents)

            while not stop and not all_done():
                spin_once(SPIN_TIMEOUT_S)
            if all_done() and not all(a.params.exit_when_done for a in agents):
                while not stop:
                    spin_once(0.1)
            watchdog.shutting_down()
            for th, a in closing:
                th.join(timeout=shutdown_bound_s(a))
            code = exit_code(agents)
            if stop:
                (agents or others)[0].get_logger().info(f"stopped by signal {stop.name}")
        except StartupInterrupted:
            print(f"{label}: stopped by signal {stop.name} during start-up", file=sys.stderr)
            code = EXIT_OK
        except KeyboardInterrupt:
            code = EXIT_OK
        except BpeError as exc:
            print(f"{label}: error: {exc}".replace("\n", " "), file=sys.stderr)
            code = EXIT_FAILED if started else EXIT_CONFIG
        except Exception as exc:  # noqa: BLE001 - unexpected: still one line and safe vehicles
            print(f"{label}: unexpected error: {type(exc).__name__}: {exc}".replace("\n", " "), file=sys.stderr)
            code = EXIT_FAILED
        finally:
            watchdog.shutting_down()
            make_safe()
            # Their last state and lockstep answer reach the readers first: a share of FLUSH_TIMEOUT_S each (a dead
            # reader never acknowledges, so each wait may run its whole share; live ones take milliseconds).
            share = max(0.05, FLUSH_TIMEOUT_S / max(1, len(agents) + len(others)))
            for node in (*agents, *others):
                flush = getattr(node, "flush_outputs", None)
                if flush is not None:
                    flush(share)
            for node in (*agents, *others):
                node.destroy_node()
            rclpy.try_shutdown()
            watchdog.done()
    return code


def run_agent(role: str, args: Sequence[str] | None = None, link_factory: LinkFactory | None = None) -> int:
    """Run one follower/leader node (``ros2 run bpe_quadrotor_ros follower --ros-args -p id:=2``); ``--help``:
    the parameter table, exit 0, before ROS starts."""
    argv = list(sys.argv if args is None else args)
    if wants_help(argv):
        print(agent_params.PARAMETERS.help_text(role), end="")
        return EXIT_OK
    vid = peek_id(argv, missing="?")

    def build(context: Context) -> tuple[list[AgentNode], list[Node]]:
        name = f"{role}_{vid}" if vid.isdigit() else role
        return [make_agent(role, link_factory=link_factory, node_name=name, context=context)], []

    return run_agents(f"{role} (id {vid})", argv, build)


def main_for(role: str, args: Sequence[str] | None = None) -> None:
    """Console entry point body of ``follower`` / ``leader``: run and exit with its code."""
    sys.exit(run_agent(role, args))
