"""A UDP fault-injection relay between the vehicle links and the vehicles: loss, delay, jitter, duplication and
reordering, set per direction (``tc netem`` is not available on these machines).

Pure core: :class:`FaultModel` decides, for each datagram pushed at time ``now``, whether it is lost, when each of
its copies is due, and hands the due ones back in order (seeded generator, no clock, no socket), so its behaviour is
tested exactly. Thin edge: :class:`UdpRelay` moves datagrams between sockets through two models per vehicle, in one
``select`` loop; ``python -m bpe_quadrotor_ros.flight.relay`` runs it as a process of a flight
(:func:`plan_with_relay`, ``scripts/fly --mavlink-fault ...``).

Ports of vehicle k (PX4 SITL rule plus the flight's offset, docs/px4.md section 1): the vehicle binds
``A = 14580+k-1`` and sends to ``C = 14540+k-1`` (14549 past instance 9). With the relay the vehicle link listens on
``L = 14540+k-1+RELAY_PORT_SHIFT`` instead (``udpin``, its ``mavlink_endpoint``). The relay binds C (vehicles 1-10)
and sends the vehicle's datagrams from its link-side socket to L, so the link latches onto the relay; it sends the
link's datagrams to A from its vehicle-side socket, so the vehicle latches onto the relay too. "up" is vehicle ->
link (HEARTBEAT, telemetry, ACKs), "down" is link -> vehicle (setpoints, commands).
"""

from __future__ import annotations

import heapq
import math
import re
import select
import signal
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from types import FrameType
from typing import Any

import numpy as np

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import LaunchPlan, ParamValue, ProcessSpec, plan_formation
from bpe_quadrotor_ros.mavlink import px4

RELAY_PORT_SHIFT = 200  # the link's port L = 14540+k-1 + offset + this (never a SITL port of vehicles 1-40)
DIRECTIONS = ("up", "down")
MAX_QUEUE = 10_000  # datagrams held per direction; beyond it new ones are dropped (counted as overflow)


@dataclass(frozen=True)
class FaultSpec:
    """What one direction of the relay does to each datagram.

    Attributes:
        loss: probability in [0, 1] that a datagram is lost.
        delay_s: added delay [s], >= 0.
        jitter_s: extra delay drawn uniformly in [0, jitter_s] per copy [s], >= 0; copies overtake each other when
            it exceeds the gap between datagrams (as netem's jitter does).
        duplicate: probability in [0, 1] that a datagram is delivered twice (each copy its own jitter).
        reorder: probability in [0, 1] that a datagram is held back ``reorder_s`` more, so later ones overtake it.
        reorder_s: the hold of a reordered datagram [s], >= 0.
    """

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_s: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"fault {f.name}: must be a finite number >= 0, got {v!r}")
        for name in ("loss", "duplicate", "reorder"):
            if getattr(self, name) > 1.0:
                raise ConfigError(f"fault {name}: a probability in [0, 1], got {getattr(self, name)!r}")

    @property
    def active(self) -> bool:
        """True if the direction changes anything."""
        return self != FaultSpec()

    def text(self) -> str:
        """``loss=0.1,delay_s=0.05`` (only what differs from no fault); '' for none."""
        base = FaultSpec()
        return ",".join(f"{f.name}={getattr(self, f.name):g}" for f in fields(self)
                        if getattr(self, f.name) != getattr(base, f.name))


_ALIASES = {"delay": "delay_s", "jitter": "jitter_s", "dup": "duplicate", "duplication": "duplicate"}


def parse_faults(items: Sequence[str]) -> dict[str, FaultSpec]:
    """Per direction, from ``[up:|down:]name=value,name=value`` items (no prefix: both directions).

    Names: ``loss``, ``delay_s`` (``delay``), ``jitter_s`` (``jitter``), ``duplicate`` (``dup``), ``reorder``,
    ``reorder_s``; later items override earlier ones. Example: ``loss=0.1`` ``down:delay=0.05,jitter=0.01``.

    Raises:
        ConfigError: an unknown direction or name, or a bad value.
    """
    values: dict[str, dict[str, float]] = {d: {} for d in DIRECTIONS}
    known = {f.name for f in fields(FaultSpec)}
    for item in items:
        m = re.fullmatch(r"(?:(\w+):)?(.*)", item.strip())
        assert m is not None
        where = m.group(1)
        if where is not None and where not in DIRECTIONS:
            raise ConfigError(f"fault {item!r}: direction must be up or down, got {where!r}")
        for part in filter(None, (p.strip() for p in m.group(2).split(","))):
            name, sep, raw = part.partition("=")
            name = _ALIASES.get(name.strip(), name.strip())
            if not sep or name not in known:
                raise ConfigError(f"fault {part!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(known))}")
            try:
                value = float(raw)
            except ValueError:
                raise ConfigError(f"fault {part!r}: {raw!r} is not a number") from None
            for d in (where,) if where else DIRECTIONS:
                values[d][name] = value
    return {d: FaultSpec(**values[d]) for d in DIRECTIONS}


@dataclass
class FaultStats:
    """Counters of one direction."""

    received: int = 0
    lost: int = 0
    duplicated: int = 0
    reordered: int = 0
    overflow: int = 0
    delivered: int = 0


@dataclass
class FaultModel:
    """One direction of the relay, pure: :meth:`push` a datagram at ``now``, :meth:`due` takes what is due.

    Args:
        spec: what happens to each datagram.
        rng: the generator every random decision draws from (seed it for a reproducible run).
    """

    spec: FaultSpec
    rng: np.random.Generator
    stats: FaultStats = field(default_factory=FaultStats)
    _heap: list[tuple[float, int, bytes]] = field(default_factory=list)
    _seq: int = 0

    def push(self, now: float, data: bytes) -> None:
        """A datagram arrives at ``now`` [s]: lose it, or schedule its copy (copies)."""
        s, st = self.spec, self.stats
        st.received += 1
        if s.loss > 0.0 and self.rng.random() < s.loss:
            st.lost += 1
            return
        copies = 1
        if s.duplicate > 0.0 and self.rng.random() < s.duplicate:
            copies = 2
            st.duplicated += 1
        held = 0.0
        if s.reorder > 0.0 and self.rng.random() < s.reorder:
            held = s.reorder_s
            st.reordered += 1
        for _ in range(copies):
            if len(self._heap) >= MAX_QUEUE:
                st.overflow += 1
                continue
            jitter = float(self.rng.uniform(0.0, s.jitter_s)) if s.jitter_s > 0.0 else 0.0
            heapq.heappush(self._heap, (now + s.delay_s + jitter + held, self._seq, data))
            self._seq += 1

    def due(self, now: float) -> list[bytes]:
        """The datagrams due at ``now`` [s], in the order they are due (ties: the order they came)."""
        out: list[bytes] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        self.stats.delivered += len(out)
        return out

    def next_due(self) -> float:
        """When the next datagram is due [s]; inf if none is held."""
        return self._heap[0][0] if self._heap else math.inf

    def __len__(self) -> int:
        return len(self._heap)


def models_for(specs: Mapping[str, FaultSpec], seed: int, vehicle_id: int) -> dict[str, FaultModel]:
    """The up and down models of one vehicle; each draws from ``default_rng([seed, vehicle_id, direction])``."""
    return {d: FaultModel(specs.get(d, FaultSpec()), np.random.default_rng([seed, vehicle_id, i]))
            for i, d in enumerate(DIRECTIONS)}


def link_port(vehicle_id: int, offset: int = 0) -> int:
    """UDP port L the vehicle link of vehicle k listens on behind the relay."""
    return 14540 + vehicle_id - 1 + offset + RELAY_PORT_SHIFT


def link_endpoint(vehicle_id: int, offset: int = 0) -> str:
    """The link's ``mavlink_endpoint`` behind the relay (``udpin:127.0.0.1:L``)."""
    return f"udpin:127.0.0.1:{link_port(vehicle_id, offset)}"


# ---------------------------------------------------------------------------------------------------- the sockets

class UdpRelay:
    """The relay of several vehicles on localhost, one ``select`` loop (:meth:`step`), each direction through its
    :class:`FaultModel`.

    Args:
        vehicle_ids: the vehicles k.
        offset: the flight's MAVLink port offset.
        specs: fault per direction (``up``, ``down``).
        seed: seed of every model's generator.
        host: address of everything (localhost).

    Raises:
        OSError: a port cannot be bound (another relay or a link already uses it).
    """

    def __init__(self, vehicle_ids: Sequence[int], offset: int, specs: Mapping[str, FaultSpec], seed: int = 0,
                 host: str = "127.0.0.1") -> None:
        self.vehicles: list[dict[str, Any]] = []
        self._by_fd: dict[int, tuple[dict[str, Any], str]] = {}
        try:
            for k in vehicle_ids:
                autopilot_port, client_port = px4.sitl_ports(k, offset)
                v_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                v_sock.bind((host, client_port if k <= 10 else 0))  # past 9 every PX4 sends to 14549: not ours
                v_sock.setblocking(False)
                l_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                l_sock.bind((host, 0))
                l_sock.setblocking(False)
                veh = {"id": k, "v_sock": v_sock, "l_sock": l_sock, "models": models_for(specs, seed, k),
                       "to_vehicle": (host, autopilot_port), "to_link": (host, link_port(k, offset)),
                       "send_errors": 0}
                self.vehicles.append(veh)
                self._by_fd[v_sock.fileno()] = (veh, "up")
                self._by_fd[l_sock.fileno()] = (veh, "down")
        except BaseException:
            self.close()
            raise

    def step(self, now: float, max_wait_s: float) -> float:
        """Receive what is waiting (at most ``max_wait_s`` [s] of waiting), send what is due; returns the time."""
        wait = max(0.0, min(max_wait_s, self.next_due() - now))
        readable, _, _ = select.select(list(self._by_fd), [], [], wait)
        now = time.monotonic()
        for fd in readable:
            veh, direction = self._by_fd[fd]
            sock = veh["v_sock"] if direction == "up" else veh["l_sock"]
            for _ in range(64):
                try:
                    data, _addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # ICMP port unreachable of an earlier send (nobody listening yet)
                    break
                veh["models"][direction].push(now, data)
        self.flush(now)
        return now

    def flush(self, now: float) -> None:
        """Send every datagram due at ``now``."""
        for veh in self.vehicles:
            for direction, sock, dest in (("up", veh["l_sock"], veh["to_link"]),
                                          ("down", veh["v_sock"], veh["to_vehicle"])):
                for data in veh["models"][direction].due(now):
                    try:
                        sock.sendto(data, dest)
                    except OSError:  # the link is not up yet (refused), or a full buffer: a lost datagram
                        veh["send_errors"] += 1

    def next_due(self) -> float:
        """When the next held datagram is due [s]; inf if none."""
        return min((m.next_due() for v in self.vehicles for m in v["models"].values()), default=math.inf)

    def summary(self) -> str:
        """One line of counters per direction, summed over the vehicles."""
        parts = []
        for d in DIRECTIONS:
            tot = FaultStats()
            for v in self.vehicles:
                st = v["models"][d].stats
                for f in fields(FaultStats):
                    setattr(tot, f.name, getattr(tot, f.name) + getattr(st, f.name))
            parts.append(f"{d}: " + ", ".join(f"{f.name} {getattr(tot, f.name)}" for f in fields(FaultStats)))
        errors = sum(v["send_errors"] for v in self.vehicles)
        return "; ".join(parts) + f"; send errors {errors}"

    def close(self) -> None:
        """Close every socket."""
        for v in self.vehicles:
            v["v_sock"].close()
            v["l_sock"].close()


# -------------------------------------------------------------------------------------------- in a flight's plan

@dataclass(frozen=True)
class RelaySpec(ProcessSpec):
    """The relay as a process of a launch plan: kind "mock" (the runner starts it with the mocks, before the
    controllers, and a relay that dies fails the flight as a dead vehicle would)."""

    @property
    def module(self) -> str:
        return __name__


def relay_spec(vehicle_ids: Sequence[int], offset: int, specs: Mapping[str, FaultSpec], seed: int = 0) -> RelaySpec:
    """The process that relays ``vehicle_ids`` with ``specs``."""
    params: list[tuple[str, ParamValue]] = [("ids", [int(k) for k in vehicle_ids]), ("mavlink_port_offset", offset),
                                            ("seed", int(seed))]
    params += [(d, specs[d].text() or "none") for d in DIRECTIONS if d in specs]
    return RelaySpec("relay", "relay", "mock", tuple(int(k) for k in vehicle_ids), tuple(params))


def plan_with_relay(config: Any, config_file: str, specs: Mapping[str, FaultSpec], *, seed: int = 0,
                    controller_parameters: Mapping[int, Mapping[str, ParamValue]] | None = None,
                    **plan_kwargs: Any) -> LaunchPlan:
    """:func:`~bpe_quadrotor_ros.flight.launch_plan.plan_formation` with the relay between every link and its
    vehicle: each controller node gets ``mavlink_endpoint`` = :func:`link_endpoint`, and the relay process comes
    right after the mocks."""
    offset = int(plan_kwargs.get("port_offset", 0))
    ids = [int(a.id) for a in config.agents]
    ctrl = {k: dict((controller_parameters or {}).get(k, {})) for k in ids}
    for k in ids:
        ctrl[k].setdefault("mavlink_endpoint", link_endpoint(k, offset))
    plan = plan_formation(config, config_file, controller_parameters=ctrl, **plan_kwargs)
    relay = relay_spec(ids, offset, specs, seed)
    return replace(plan, processes=(*plan.mocks, relay, *plan.controllers))


# ----------------------------------------------------------------------------------------------------- the process

def _parse_ros_args(argv: Sequence[str]) -> dict[str, str]:
    """``--ros-args -p name:=value ...`` (what a launch plan's process gets) as a dict of raw values."""
    out: dict[str, str] = {}
    it = iter(argv)
    for a in it:
        if a == "-p":
            name, sep, value = next(it, "").partition(":=")
            if not sep:
                raise ConfigError(f"expected -p name:=value, got {name!r}")
            out[name] = value
        elif a != "--ros-args":
            raise ConfigError(f"unexpected argument {a!r}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m bpe_quadrotor_ros.flight.relay --ros-args -p ids:=[1,2] -p mavlink_port_offset:=N
    [-p up:=loss=0.1,delay_s=0.05] [-p down:=...] [-p seed:=0]``: relay until SIGINT/SIGTERM (exit 0)."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        p = _parse_ros_args(args)
        unknown = sorted(set(p) - {"ids", "mavlink_port_offset", "seed", *DIRECTIONS})
        if unknown:
            raise ConfigError(f"unknown parameter(s) {unknown}")
        ids = [int(v) for v in re.findall(r"\d+", p.get("ids", ""))]
        if not ids or any(not 1 <= k <= 254 for k in ids):
            raise ConfigError(f"ids: vehicle ids in 1..254 required, got {p.get('ids')!r}")
        offset = int(p.get("mavlink_port_offset", "0"))
        seed = int(p.get("seed", "0"))
        items = [f"{d}:{p[d]}" for d in DIRECTIONS if p.get(d, "none") != "none"]
        specs = parse_faults(items)
        relay = UdpRelay(ids, offset, specs, seed)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"relay: error: {exc}", file=sys.stderr)
        return 2
    stop: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.append(signum)

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    print(f"relay: vehicles {ids}, offset {offset}, up [{specs['up'].text() or 'none'}], "
          f"down [{specs['down'].text() or 'none'}], seed {seed}", file=sys.stderr, flush=True)
    try:
        now = time.monotonic()
        while not stop:
            now = relay.step(now, 0.05)
    finally:
        print(f"relay: stopped; {relay.summary()}", file=sys.stderr, flush=True)
        relay.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
