"""Process-group management for a formation flight: start, watch and always stop the children (no rclpy here).

Every child runs in its own session / process group (``start_new_session``), so a Ctrl-C in the terminal
reaches only the runner, and the runner can signal a child together with anything the child started. Stopping
escalates SIGINT -> SIGTERM -> SIGKILL with timeouts, for every child still alive, from ``close()``, from an
``atexit`` hook and from the SIGINT/SIGTERM/SIGHUP handlers (which turn the signal into ``Interrupted`` in the
main thread, so the flight loop can land the vehicles first). The one case left is a SIGKILL of the runner
itself: its children then keep running until their own mission ends (they exit after landing).

``run_flight`` is the flight loop ``scripts/fly`` uses: mocks first (waits until their autopilot UDP port is
bound), then the controllers; it ends when every controller has exited, when a mock fails (the others are told to
land through the observer's land-all), on timeout, or on Ctrl-C. A controller that fails does not end the flight:
the formation answers it itself (``health``, ``safety.on_failure``: whoever depends on it leaves the formation), as
it must on hardware where no runner watches; the flight's result names it.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any, Protocol, Self

from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.flight.cpu import CpuSampler
from bpe_quadrotor_ros.flight.launch_plan import LaunchPlan, ProcessSpec
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports
from bpe_quadrotor_ros.ros.lockstep import CLOCK_LOCKSTEP

# Default range the runner picks a domain id from (tests use 80-89 explicitly; other suites use other ranges).
AUTO_DOMAIN_IDS = tuple(range(90, 100))
DOMAIN_ENV = "BPE_FLY_DOMAIN_ID"
PORT_OFFSET_ENV = "BPE_FLY_PORT_OFFSET"
RUNNER_PROCESS = "fly"  # the runner's own process in the CPU figures (it hosts the recorder)


class Interrupted(BpeError, KeyboardInterrupt):
    """The runner received SIGINT/SIGTERM/SIGHUP (the message names the signal)."""


class FlightError(BpeError, RuntimeError):
    """A flight could not start (a child died at start-up, a port never came up, ...)."""


@dataclass
class Child:
    """One started process.

    Attributes:
        name: process name (``ProcessSpec.name``), also the log file stem.
        popen: the process; its pid is also its process group id.
        log_path: file holding its stdout and stderr.
        started: ``time.monotonic()`` at start [s].
        critical: a non-zero exit of this child ends the flight.
    """

    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    started: float
    critical: bool = True
    _log: IO[bytes] | None = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    @property
    def returncode(self) -> int | None:
        """Exit code (negative: killed by that signal), None while running."""
        return self.popen.poll()

    def signal_group(self, sig: int) -> bool:
        """Send ``sig`` to the child's process group; False if the group is gone."""
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            return False
        return True


def describe_exit(code: int | None) -> str:
    """Readable exit status: ``exit code 1``, ``killed by SIGKILL``, ``running``."""
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class ProcessGroup:
    """Children of one flight, each in its own process group, stopped for sure.

    Args:
        log_dir: folder for ``<name>.log`` (created).
        sigint_timeout_s: how long a child gets to exit after SIGINT [s] before SIGTERM.
        sigterm_timeout_s: how long after SIGTERM [s] before SIGKILL.
        install_signal_handlers: turn SIGINT/SIGTERM/SIGHUP into ``Interrupted`` (main thread only).
    """

    def __init__(
        self,
        log_dir: Path,
        *,
        sigint_timeout_s: float = 8.0,
        sigterm_timeout_s: float = 3.0,
        install_signal_handlers: bool = True,
    ) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.sigint_timeout_s = sigint_timeout_s
        self.sigterm_timeout_s = sigterm_timeout_s
        self.children: list[Child] = []
        self._previous: dict[int, Any] = {}
        self._stopping = False
        atexit.register(self.close)
        if install_signal_handlers:
            import threading

            if threading.current_thread() is threading.main_thread():
                for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                    self._previous[sig] = signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._stopping:
            return  # already stopping everything; a second Ctrl-C must not cut the clean-up short
        raise Interrupted(f"received {signal.Signals(signum).name}")

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None, *,
              critical: bool = True) -> Child:
        """Start ``argv`` in its own session, stdout+stderr to ``<log_dir>/<name>.log``."""
        if any(c.name == name for c in self.children):
            raise ConfigError(f"process name {name!r} is already used in this flight")
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "wb")  # noqa: SIM115 (kept open for the child's lifetime, closed in close())
        try:
            popen = subprocess.Popen(
                list(argv), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                env=dict(env) if env is not None else None, start_new_session=True,
            )
        except OSError as exc:
            log.close()
            raise FlightError(f"{name}: cannot start {argv[0]!r}: {exc}") from exc
        child = Child(name, popen, log_path, time.monotonic(), critical, log)
        self.children.append(child)
        return child

    def child(self, name: str) -> Child:
        """The child called ``name`` (KeyError if none)."""
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def alive(self) -> list[Child]:
        return [c for c in self.children if c.returncode is None]

    def exited(self) -> list[Child]:
        return [c for c in self.children if c.returncode is not None]

    def stop(self, names: Iterable[str] | None = None) -> dict[str, int | None]:
        """Stop the named children (default all): SIGINT, then SIGTERM, then SIGKILL, each with its timeout.

        The whole process group of each child is signalled (grandchildren too). Returns name -> exit code.
        """
        wanted = set(names) if names is not None else None
        targets = [c for c in self.children if wanted is None or c.name in wanted]
        was_stopping, self._stopping = self._stopping, True
        try:
            for sig, timeout in ((signal.SIGINT, self.sigint_timeout_s), (signal.SIGTERM, self.sigterm_timeout_s),
                                 (signal.SIGKILL, 5.0)):
                running = [c for c in targets if c.returncode is None]
                if not running:
                    break
                for c in running:
                    c.signal_group(sig)
                    if sig == signal.SIGKILL:
                        continue
                    c.signal_group(signal.SIGCONT)  # a SIGSTOPped child must run to handle the signal
                _wait_all(running, timeout)
            for c in targets:  # leftovers of a group whose leader has exited (best effort)
                c.signal_group(signal.SIGKILL)
        finally:
            self._stopping = was_stopping
        return {c.name: c.returncode for c in targets}

    def close(self) -> None:
        """Stop every child, close the log files, restore the signal handlers. Idempotent."""
        self._stopping = True
        try:
            self.stop()
        finally:
            for c in self.children:
                if c._log is not None:
                    c._log.close()
                    c._log = None
            for sig, handler in self._previous.items():
                with contextlib.suppress(ValueError, TypeError):
                    signal.signal(sig, handler)
            self._previous.clear()
            atexit.unregister(self.close)
            self._stopping = False


def _wait_all(children: Sequence[Child], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    for c in children:
        remaining = deadline - time.monotonic()
        try:
            c.popen.wait(timeout=max(remaining, 0.0))
        except subprocess.TimeoutExpired:
            pass


# --- isolation: domain id and MAVLink port offset per flight --------------------------------------------------


@dataclass
class Isolation:
    """A flight's ROS_DOMAIN_ID and MAVLink port offset, with the lock that reserves them on this host."""

    domain_id: int
    port_offset: int
    _lock: IO[str] | None = field(default=None, repr=False)

    def release(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def default_port_offset(domain_id: int) -> int:
    """Port offset tied to a domain id: 4000 + 100 * (domain_id mod 60), in 4000-9900 (room for 40 vehicles)."""
    return 4000 + 100 * (domain_id % 60)


def udp_port_free(port: int) -> bool:
    """True if nothing is bound to UDP ``127.0.0.1:port``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return False
            raise
    return True


def _ports(n_vehicles: int, offset: int) -> list[int]:
    """Every MAVLink UDP port of a flight of ``n_vehicles`` at ``offset``.

    Raises:
        ConfigError: a negative offset, or one that puts a port past 65535 (binding it would raise OverflowError).
    """
    ports = [p for k in range(1, n_vehicles + 1) for p in sitl_ports(k, max(offset, 0))]
    if offset < 0 or max(ports, default=0) > 65_535:
        raise ConfigError(f"port offset {offset}: must put every MAVLink port in 1-65535 (>= 0, ports up to "
                          f"{max(ports, default=0)})")
    return ports


def lock_domain(domain_id: int, lock_dir: Path | None = None) -> IO[str] | None:
    """Take the host-wide lock of a ROS domain id (an exclusive ``flock`` on ``bpe_quadrotor_ros-domain-<id>.lock``
    in ``lock_dir``, default the temporary folder), which every flight and every test takes before it uses the id.

    Returns:
        The open lock file (closing it gives the id back; so does the end of this process), or None if another
        holder has it.
    """
    folder = Path(tempfile.gettempdir()) if lock_dir is None else lock_dir
    path = folder / f"bpe_quadrotor_ros-domain-{domain_id}.lock"
    f = open(path, "a")  # noqa: SIM115 (held for the flight)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


def reserve_isolation(
    n_vehicles: int,
    domain_id: int | None = None,
    port_offset: int | None = None,
    *,
    env: Mapping[str, str] | None = None,
    candidates: Sequence[int] = AUTO_DOMAIN_IDS,
) -> Isolation:
    """Pick the flight's domain id and port offset.

    Order: the arguments, then ``BPE_FLY_DOMAIN_ID`` / ``BPE_FLY_PORT_OFFSET`` from ``env``, then the first id of
    ``candidates`` not locked by another flight on this host whose MAVLink ports are free. The port offset
    defaults to ``default_port_offset(domain_id)``.

    Raises:
        ConfigError: bad values in the environment, an explicit port offset whose ports are taken, or no free id.
    """
    env = os.environ if env is None else env
    try:
        if domain_id is None and env.get(DOMAIN_ENV):
            domain_id = int(env[DOMAIN_ENV])
        if port_offset is None and env.get(PORT_OFFSET_ENV):
            port_offset = int(env[PORT_OFFSET_ENV])
    except ValueError as exc:
        raise ConfigError(f"{DOMAIN_ENV}/{PORT_OFFSET_ENV}: must be integers ({exc})") from exc
    if domain_id is not None and not 0 <= domain_id <= 232:  # DDS maps ids 0-232 to UDP ports
        raise ConfigError(f"ROS domain id {domain_id}: must be in 0-232")
    if domain_id is not None:
        offset = default_port_offset(domain_id) if port_offset is None else port_offset
        busy = [p for p in _ports(n_vehicles, offset) if not udp_port_free(p)]
        if busy:
            raise ConfigError(f"port offset {offset}: UDP ports {busy} are in use (another flight?); pick another")
        return Isolation(domain_id, offset, lock_domain(domain_id))
    for d in candidates:
        offset = default_port_offset(d) if port_offset is None else port_offset
        lock = lock_domain(d)
        if lock is None:
            continue
        if all(udp_port_free(p) for p in _ports(n_vehicles, offset)):
            return Isolation(d, offset, lock)
        lock.close()
    raise ConfigError(f"no free ROS domain id in {list(candidates)}: set --domain-id / {DOMAIN_ENV}")


# --- the flight loop --------------------------------------------------------------------------------------------


class FlightObserver(Protocol):
    """What the flight loop needs from the ROS side (recorder.FlightMonitor implements it)."""

    def status_line(self) -> str:
        """One line of progress (phase of each vehicle, ...)."""
        ...

    def land_all(self) -> None:
        """Ask every controller to land now (land-all topic)."""
        ...

    def release_lockstep(self, ids: Sequence[int]) -> None:
        """Lockstep: the clock owner must stop waiting for the controllers of ``ids`` (their process ended)."""
        ...


@dataclass(frozen=True)
class FlightResult:
    """How a flight ended.

    Attributes:
        ok: every controller exited 0 and nothing failed.
        message: one line, naming the failed child if any.
        returncodes: name -> exit code of every child (negative: signal).
        failed: names of the children that failed (in the order noticed).
        interrupted: the runner got SIGINT/SIGTERM/SIGHUP.
        elapsed_s: wall time from the first start to the end of the stop [s].
    """

    ok: bool
    message: str
    returncodes: dict[str, int | None]
    failed: tuple[str, ...]
    interrupted: bool
    elapsed_s: float


def wait_for_ports(group: ProcessGroup, mocks: Sequence[tuple[Child, int]], timeout_s: float) -> None:
    """Wait until every mock has bound its autopilot UDP port.

    Raises:
        FlightError: a mock exited, or a port was not bound within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    pending = list(mocks)
    while pending:
        for child, port in list(pending):
            if child.returncode is not None:
                raise FlightError(f"{child.name} exited at start-up ({describe_exit(child.returncode)}); "
                                  f"see {child.log_path}")
            if not udp_port_free(port):
                pending.remove((child, port))
        if pending and time.monotonic() > deadline:
            names = ", ".join(f"{c.name} (UDP {p})" for c, p in pending)
            raise FlightError(f"{names}: autopilot port not bound after {timeout_s:.0f} s; see the logs")
        time.sleep(0.05)


def run_flight(
    plan: LaunchPlan,
    group: ProcessGroup,
    *,
    python: str = sys.executable,
    observer: FlightObserver | None = None,
    timeout_s: float | None = None,
    land_timeout_s: float = 30.0,
    ready_timeout_s: float = 20.0,
    progress_period_s: float = 2.0,
    console: Callable[[str], None] = print,
    env: Mapping[str, str] | None = None,
    cpu: CpuSampler | None = None,
    cpu_period_s: float = 1.0,
) -> FlightResult:
    """Fly ``plan``: start its processes in ``group``, watch them, stop them all. Never leaves a child running.

    Args:
        plan: from ``launch_plan.plan_formation``.
        group: where the children go (their logs are in ``group.log_dir``).
        python: interpreter that runs the nodes.
        observer: progress and land-all (None: no ROS side; a failure then only stops the processes).
        timeout_s: the flight fails if the controllers are not all done after this [s]
            (default: duration + 90 s for take-off, landing and start-up).
        land_timeout_s: after a failure, how long the others get to land after land-all [s].
        ready_timeout_s: how long the mocks get to bind their MAVLink ports [s].
        progress_period_s: console progress period [s].
        console: where progress and the result go.
        env: base environment of the children (default ``os.environ``), plus the plan's isolation.
        cpu: sampled every ``cpu_period_s`` [s] with every child and this process (``RUNNER_PROCESS``, which
            hosts the recorder), from right after each start to right before the stop.
    """
    t_start = time.monotonic()
    timeout = plan.duration_s + 90.0 if timeout_s is None else timeout_s
    child_env = plan.environment(os.environ if env is None else env)
    failed: list[str] = []
    interrupted = False
    message = ""
    controllers: list[Child] = []

    def sample_cpu() -> None:
        if cpu is not None:
            cpu.sample({RUNNER_PROCESS: os.getpid(), **{c.name: c.pid for c in group.children}})

    try:
        mocks = []
        for spec in plan.mocks:
            child = group.start(spec.name, _command(spec, python, group.log_dir), child_env)
            mocks += [(child, sitl_ports(k, plan.port_offset)[0]) for k in spec.vehicle_ids]
        sample_cpu()
        wait_for_ports(group, mocks, ready_timeout_s)
        controllers = [group.start(s.name, _command(s, python, group.log_dir), child_env) for s in plan.controllers]
        # Lockstep: a controller process that ends, however (a crash at start-up, a kill), no longer holds the clock:
        # the fleet would otherwise wait for it up to its wall-time bounds (120 s at the start, 10 s per tick).
        unreleased = dict(zip((c.name for c in controllers), (s.vehicle_ids for s in plan.controllers), strict=True))
        lockstep = plan.clock == CLOCK_LOCKSTEP and observer is not None
        sample_cpu()
        next_cpu = time.monotonic() + cpu_period_s
        console(f"[fly] started {len(group.children)} processes (ROS_DOMAIN_ID={plan.domain_id}, "
                f"port offset {plan.port_offset}, logs in {group.log_dir})")
        next_progress = time.monotonic()
        controller_failures: list[str] = []
        while True:
            if lockstep and observer is not None:
                for c in controllers:
                    if c.returncode is not None and c.name in unreleased:
                        observer.release_lockstep(unreleased.pop(c.name))
            bad = _failures(group.children, controllers)
            for c in (c for c in bad if c in controllers and c.name not in failed):
                failed.append(c.name)
                controller_failures.append(f"{c.name} failed ({describe_exit(c.returncode)}, log {c.log_path})")
                console(f"[fly] {controller_failures[-1]}; the formation answers it (safety.on_failure)")
            bad_mocks = [c for c in bad if c not in controllers]
            if bad_mocks:
                failed += [c.name for c in bad_mocks]
                message = "; ".join(
                    f"{c.name} failed ({describe_exit(c.returncode)}, log {c.log_path})" for c in bad_mocks)
                console(f"[fly] FAILED: {message}; landing the others")
                _land_others(group, controllers, observer, land_timeout_s, console)
                message = "; ".join([*controller_failures, message])
                break
            if all(c.returncode is not None for c in controllers):
                if controller_failures:
                    message = "; ".join(controller_failures)
                    console(f"[fly] FAILED: {message}")
                else:
                    n_vehicles = len(plan.vehicle_ids)
                    message = (f"all {n_vehicles} vehicles finished their mission ({len(controllers)} controller "
                               f"process{'es' if len(controllers) != 1 else ''})")
                break
            elapsed = time.monotonic() - t_start
            if elapsed > timeout:
                running = [c.name for c in controllers if c.returncode is None]
                failed += running
                message = f"timeout after {elapsed:.0f} s: {', '.join(running)} still running"
                console(f"[fly] FAILED: {message}; landing")
                _land_others(group, controllers, observer, land_timeout_s, console)
                break
            if time.monotonic() >= next_cpu:
                sample_cpu()
                next_cpu += cpu_period_s
            if time.monotonic() >= next_progress:
                status = observer.status_line() if observer is not None else ""
                console(f"[fly] t={elapsed:6.1f} s  {status}".rstrip())
                next_progress += progress_period_s
            time.sleep(0.1)
    except Interrupted as exc:
        interrupted = True
        message = f"interrupted ({exc}); landing and stopping"
        console(f"[fly] {message}")
        with contextlib.suppress(Interrupted):
            _land_others(group, controllers, observer, min(land_timeout_s, 15.0), console)
    except FlightError as exc:
        message = str(exc)
        failed.append(message.split(" ", 1)[0].rstrip(":"))
        console(f"[fly] FAILED: {message}")
    finally:
        sample_cpu()  # before the stop: a child's last sample while it still runs
        codes = group.stop()
    ok = not failed and not interrupted and bool(controllers) and all(c.returncode == 0 for c in controllers)
    return FlightResult(ok, message, codes, tuple(failed), interrupted, time.monotonic() - t_start)


def _command(spec: ProcessSpec, python: str, folder: Path) -> tuple[str, ...]:
    """The child's argv; per-node parameters go to ``<folder>/<name>.params.yaml`` (its ``--params-file``)."""
    if not spec.node_parameters:
        return spec.command(python)
    path = folder / f"{spec.name}.params.yaml"
    path.write_text(spec.params_file_text())
    return spec.command(python, params_file=str(path))


def _failures(children: Sequence[Child], controllers: Sequence[Child]) -> list[Child]:
    """Children that ended the flight: a non-zero exit, or a mock that exited while a controller still runs."""
    controllers_running = any(c.returncode is None for c in controllers)
    out = []
    for c in children:
        code = c.returncode
        if code is None or not c.critical:
            continue
        if code != 0 or (c not in controllers and controllers_running):
            out.append(c)
    return out


def _land_others(group: ProcessGroup, controllers: Sequence[Child], observer: FlightObserver | None,
                 timeout_s: float, console: Callable[[str], None]) -> None:
    """Land-all through the observer, then give the controllers still running ``timeout_s`` to finish."""
    running = [c for c in controllers if c.returncode is None]
    if not running:
        return
    if observer is None:
        console("[fly] no ROS observer: cannot send land-all; stopping the controllers (PX4 failsafe lands them)")
        return
    observer.land_all()
    deadline = time.monotonic() + timeout_s
    while any(c.returncode is None for c in running) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [c.name for c in running if c.returncode is None]
    if left:
        console(f"[fly] {', '.join(left)} did not finish within {timeout_s:.0f} s of land-all; stopping them")


def child_summary(result: FlightResult, specs: Sequence[ProcessSpec]) -> list[dict[str, Any]]:
    """Per process: name, kind, vehicle ids, exit code and its description (for summary.json)."""
    return [
        {"name": s.name, "kind": s.kind, "vehicle_ids": list(s.vehicle_ids),
         "exit_code": result.returncodes.get(s.name),
         "exit": describe_exit(result.returncodes.get(s.name))}
        for s in specs
    ]
