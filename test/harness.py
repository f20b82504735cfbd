"""Test harness shared by every test module (the fixtures in ``conftest.py`` wrap it).

* :func:`wait_for`: poll a predicate with a deadline; a timeout fails naming what was awaited.
* :class:`Allocator`: ROS domain ids and MAVLink port-offset blocks leased under OS file locks (``fcntl.flock`` on
  files in the temporary folder, ``/tmp``), held until the lease is closed: two tests never share a domain or a
  port, neither inside one pytest run nor between pytest runs (or ``scripts/fly`` flights) on the same host.
* :class:`Reaper`: ends the processes a test registered, each by its pid (its process group if it has its own):
  SIGINT, then SIGTERM, then SIGKILL.

Domain ids: 1..101. 0 is where every unconfigured ROS 2 process talks, and 101 is the last id whose Fast DDS ports
(7400 + 250 * id + ...) fit the default port mapping (the ROS_DOMAIN_ID rule). A domain id's lock file is the one
``flight.runner.reserve_isolation`` takes, so a test never gets the domain of a flight that ``scripts/fly`` runs.

Port blocks: a vehicle k with offset o uses UDP 14540 + k - 1 + o and 14580 + k - 1 + o (PX4 SITL), and a MAVSDK
client the client port + 100. A block is :data:`BLOCK_PORTS` consecutive ports from 14540 + o, enough for
:data:`BLOCK_VEHICLES` vehicles; bigger formations get several consecutive blocks. The blocks sit above the
kernel's ephemeral port range (``/proc/sys/net/ipv4/ip_local_port_range``, where sockets bound to port 0 land) and
above every Fast DDS port of domains 0..101, so neither an unrelated socket nor a DDS participant takes one.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, TypeVar

from bpe_quadrotor_ros.flight.launch_plan import PORT_OFFSET_MAX
from bpe_quadrotor_ros.flight.runner import lock_domain, udp_port_free

T = TypeVar("T")

# ---------------------------------------------------------------------------------------------------------- waiting


def wait_for(predicate: Callable[[], T], timeout_s: float, what: str | Callable[[], str], *, poll_s: float = 0.005,
             between: Callable[[float], object] | None = None,
             ignore: tuple[type[Exception], ...] = ()) -> T:
    """Poll ``predicate`` until it returns something truthy, and return that.

    Args:
        predicate: the condition (called at least once, and once more at the deadline).
        timeout_s: how long to wait [s].
        what: what is awaited, for the failure message ("the vehicle's HEARTBEAT"); a callable is called then
            (to show the state that was not reached).
        poll_s: pause between two polls [s].
        between: called with ``poll_s`` instead of sleeping, e.g. to spin a ROS executor while waiting.
        ignore: exceptions of ``predicate`` that mean "not yet" (telemetry not there yet).

    Raises:
        AssertionError: still false after ``timeout_s``; the message names ``what``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            value = predicate()
        except ignore:
            value = None  # type: ignore[assignment]
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what() if callable(what) else what}")
        if between is None:
            time.sleep(poll_s)
        else:
            between(poll_s)


# ------------------------------------------------------------------------------------------------------ allocation

SITL_CLIENT_PORT = 14540  # PX4 SITL: vehicle k's client (offboard API) port is 14540 + k - 1 + offset
MAVSDK_EXTRA = 100  # a MAVSDK client of vehicle k listens on its client port + 100
BLOCK_PORTS = 200
BLOCK_VEHICLES = BLOCK_PORTS - (14580 - SITL_CLIENT_PORT) - MAVSDK_EXTRA  # 60: the autopilot port is the highest
DOMAIN_IDS = tuple(range(1, 102))
DDS_PORT_END = 7400 + 250 * (DOMAIN_IDS[-1] + 1)  # Fast DDS: domain d uses 7400 + 250 d .. 7400 + 250 (d + 1) - 1
UDP_PORT_END = 65536
LOCK_PREFIX = "bpe_quadrotor_ros-ports-"


def finish_flight(fly: subprocess.Popen[str], timeout_s: float) -> tuple[str, bool]:
    """Wait for a ``scripts/fly`` process started in a session of its own (``start_new_session=True``, output piped as
    text); past ``timeout_s`` end it by its process group: SIGINT (fly lands the vehicles and stops its children), then
    SIGKILL 30 s later. Returns (console, whether it timed out)."""
    try:
        text, _ = fly.communicate(timeout=timeout_s)
        return text, False
    except subprocess.TimeoutExpired:
        os.killpg(fly.pid, signal.SIGINT)
        try:
            text, _ = fly.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            os.killpg(fly.pid, signal.SIGKILL)
            text, _ = fly.communicate()
        return text, True


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's ephemeral UDP/TCP port range ``(first, last)`` (Linux's default if it cannot be read)."""
    try:
        first, last = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(first), int(last)
    except (OSError, ValueError):
        return 32768, 60999


def port_window() -> tuple[int, int]:
    """The UDP ports ``[start, end)`` that port blocks are cut from: above the ephemeral range if a block fits
    there (with an offset launch_plan accepts), else between the DDS ports and the ephemeral range, else (an
    ephemeral range covering everything) above the DDS ports anyway."""
    eph_first, eph_last = ephemeral_ports()
    end = min(UDP_PORT_END, SITL_CLIENT_PORT + PORT_OFFSET_MAX + BLOCK_PORTS)
    for start, stop in ((max(eph_last + 1, DDS_PORT_END), end), (DDS_PORT_END, min(eph_first, end))):
        if stop - start >= BLOCK_PORTS:
            return start, stop
    return DDS_PORT_END, end


def blocks_for(n_vehicles: int) -> int:
    """Consecutive blocks a formation of ``n_vehicles`` needs (its ports run from 14540 + o to 14580 + n - 1 + o,
    and MAVSDK's to 14640 + n - 1 + o)."""
    if n_vehicles < 1:
        raise ValueError(f"n_vehicles: must be >= 1, got {n_vehicles}")
    span = (14580 - SITL_CLIENT_PORT) + MAVSDK_EXTRA + n_vehicles
    return math.ceil(span / BLOCK_PORTS)


def _lock(path: Path) -> IO[str] | None:
    f = open(path, "a")  # noqa: SIM115 (held for the lease)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


class Allocator:
    """Leases of ROS domain ids and MAVLink port offsets, each held under an exclusive ``flock`` until
    :meth:`close`. The lock goes with the process holding it (a killed pytest frees its leases); a lease is
    taken only if its lock is free, and a port block only if every port in it can be bound as well.

    Args:
        lock_dir: folder of the lock files (the temporary folder: one per host).
    """

    def __init__(self, lock_dir: Path | None = None) -> None:
        self.lock_dir = Path(tempfile.gettempdir()) if lock_dir is None else Path(lock_dir)
        self._locks: list[IO[str]] = []
        self.domains: list[int] = []
        self.port_offsets: list[int] = []

    def domain(self) -> int:
        """A ROS domain id (1..101) nobody else on this host holds.

        Raises:
            RuntimeError: every id is held.
        """
        for d in DOMAIN_IDS:
            lock = lock_domain(d, self.lock_dir)
            if lock is not None:
                self._locks.append(lock)
                self.domains.append(d)
                return d
        raise RuntimeError(f"no free ROS domain id in {DOMAIN_IDS[0]}..{DOMAIN_IDS[-1]} (lock files in "
                           f"{self.lock_dir})")

    def port_offset(self, n_vehicles: int = 48) -> int:
        """A MAVLink port offset o whose ports (vehicles 1..``n_vehicles`` and their MAVSDK ports) nobody else on
        this host holds or has bound.

        Raises:
            RuntimeError: no run of free blocks is left.
        """
        start, stop = port_window()
        need = blocks_for(n_vehicles)
        n_blocks = (stop - start) // BLOCK_PORTS
        for first in range(n_blocks - need + 1):
            locks: list[IO[str]] = []
            for b in range(first, first + need):
                lock = _lock(self.lock_dir / f"{LOCK_PREFIX}{start + b * BLOCK_PORTS}.lock")
                if lock is None:
                    break
                locks.append(lock)
            else:
                lo = start + first * BLOCK_PORTS
                if all(udp_port_free(p) for p in range(lo, lo + need * BLOCK_PORTS)):
                    self._locks += locks
                    offset = lo - SITL_CLIENT_PORT
                    self.port_offsets.append(offset)
                    return offset
            for lock in locks:
                lock.close()
        raise RuntimeError(f"no {need} free MAVLink port block(s) of {BLOCK_PORTS} in UDP {start}..{stop - 1} "
                           f"(lock files in {self.lock_dir})")

    def close(self) -> None:
        """Give every lease back. Idempotent."""
        for lock in self._locks:
            lock.close()
        self._locks.clear()
        self.domains.clear()
        self.port_offsets.clear()

    def __enter__(self) -> Allocator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------------------- reaper


def _own_group(pid: int) -> bool:
    """The process leads its own process group (started with ``start_new_session``)."""
    try:
        return os.getpgid(pid) == pid
    except ProcessLookupError:
        return False


class Reaper:
    """The processes a test started, ended by their pid when the test ends, however it ends.

    Each registered process still running gets SIGINT, then SIGTERM after ``sigint_s``, then SIGKILL after
    ``sigterm_s``; one that leads its own process group (``start_new_session``) gets them as a group, so what it
    started goes too. Every process is reaped (waited for) and its pipes are closed.
    """

    def __init__(self, sigint_s: float = 3.0, sigterm_s: float = 2.0) -> None:
        self.sigint_s = sigint_s
        self.sigterm_s = sigterm_s
        self._procs: list[tuple[subprocess.Popen[Any], bool]] = []

    def add(self, proc: subprocess.Popen[Any], *, group: bool | None = None) -> subprocess.Popen[Any]:
        """Register ``proc`` (returned, to wrap a ``Popen(...)`` call); ``group``: signal its process group
        (default: if it leads one)."""
        self._procs.append((proc, _own_group(proc.pid) if group is None else group))
        return proc

    def __iter__(self) -> Iterator[subprocess.Popen[Any]]:
        return (p for p, _ in self._procs)

    def _signal(self, proc: subprocess.Popen[Any], group: bool, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if group:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)

    def reap(self) -> list[int]:
        """End every registered process; returns the pids that were still running."""
        procs, self._procs = self._procs, []
        running = [(p, g) for p, g in procs if p.poll() is None]
        for sig, timeout_s in ((signal.SIGINT, self.sigint_s), (signal.SIGTERM, self.sigterm_s),
                               (signal.SIGKILL, 10.0)):
            left = [(p, g) for p, g in running if p.poll() is None]
            if not left:
                break
            for p, g in left:
                self._signal(p, g, sig)
                if sig != signal.SIGKILL:
                    self._signal(p, g, signal.SIGCONT)  # a stopped process must run to handle the signal
            deadline = time.monotonic() + timeout_s
            for p, _ in left:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=max(deadline - time.monotonic(), 0.0))
        for p, g in procs:
            if g:  # what the group leader left behind
                self._signal(p, g, signal.SIGKILL)
            for pipe in (p.stdin, p.stdout, p.stderr):
                if pipe is not None:
                    with contextlib.suppress(OSError):
                        pipe.close()
        return [p.pid for p, _ in running]
