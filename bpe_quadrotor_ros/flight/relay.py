"""A UDP fault-injection relay between the vehicle links and the vehicles: loss, delay, jitter, duplication and
reordering, set per direction (``tc netem`` is not available on these machines).

The decisions are :class:`~bpe_quadrotor_ros.flight.fault_model.FaultModel`'s (a seeded model with the time passed
in, tested exactly, in ``flight/fault_model.py``); this module is the thin edge around it: :class:`UdpRelay` moves
datagrams between sockets through two models per vehicle, in one ``select`` loop, and
``python -m bpe_quadrotor_ros.flight.relay`` runs it as a process of a flight (:func:`plan_with_relay`,
``scripts/fly --mavlink-fault ...``).

Ports of vehicle k (PX4 SITL rule plus the flight's offset, docs/px4.md section 1): the vehicle binds
``A = 14580+k-1`` and sends to ``C = 14540+k-1`` (14549 past instance 9). With the relay the vehicle link listens on
``L = 14540+k-1+RELAY_PORT_SHIFT`` instead (``udpin``, its ``mavlink_endpoint``). The relay binds C and sends the
vehicle's datagrams from its link-side socket to L, so the link latches onto the relay; it sends the link's datagrams
to A from its vehicle-side socket, so the vehicle latches onto the relay too. Vehicles 1-10 only
(:data:`MAX_RELAY_VEHICLE_ID`): vehicles 11 and up send to vehicle 10's C, and a udpin link never speaks first, so
they would never connect; the relay refuses them. "up" is vehicle ->
link (HEARTBEAT, telemetry, ACKs), "down" is link -> vehicle (setpoints, commands).
"""

from __future__ import annotations

import math
import re
import select
import signal
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from types import FrameType
from typing import Any

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.fault_model import (
    DIRECTIONS,
    FaultModel,
    FaultSpec,
    FaultStats,
    models_for,
    parse_faults,
)
from bpe_quadrotor_ros.flight.launch_plan import LaunchPlan, ParamValue, ProcessSpec, plan_formation
from bpe_quadrotor_ros.mavlink import px4

RELAY_PORT_SHIFT = 200  # the link's port L = 14540+k-1 + offset + this (never a SITL port of vehicles 1-40)
# Past instance 9 every PX4 (and mock) sends to 14549, vehicle 10's client port (docs/px4.md section 1): the relay
# cannot own that port for them, and the udpin link behind it never speaks first, so the vehicle would never latch.
MAX_RELAY_VEHICLE_ID = 10
__all__ = ["DIRECTIONS", "MAX_RELAY_VEHICLE_ID", "FaultModel", "FaultSpec", "FaultStats", "RELAY_PORT_SHIFT",
           "RelaySpec", "UdpRelay", "check_relay_ids", "link_endpoint", "link_port", "main", "parse_faults",
           "plan_with_relay", "relay_spec"]


def check_relay_ids(vehicle_ids: Sequence[int]) -> None:
    """Refuse vehicle ids the relay cannot serve (above :data:`MAX_RELAY_VEHICLE_ID`).

    Raises:
        ConfigError: names the ids, the limit and why.
    """
    over = sorted(int(k) for k in vehicle_ids if int(k) > MAX_RELAY_VEHICLE_ID)
    if over:
        raise ConfigError(
            f"MAVLink fault relay (--mavlink-fault): vehicle ids 1..{MAX_RELAY_VEHICLE_ID} only, got {over}: "
            f"past id {MAX_RELAY_VEHICLE_ID} every PX4 SITL instance (and mock) sends to client port 14549 (+ offset), "
            f"vehicle {MAX_RELAY_VEHICLE_ID}'s, and the links behind the relay (udpin) never speak first, so those "
            "vehicles would never connect; fly them without --mavlink-fault")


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
        host: address of the vehicles (localhost: the mock binds 127.0.0.1).
        link_hosts: address of each vehicle's link, when it runs elsewhere (another computer, a network
            namespace); default ``host``. The link-side sockets then listen on every interface.

    Raises:
        ConfigError: a vehicle id above :data:`MAX_RELAY_VEHICLE_ID` (:func:`check_relay_ids`).
        OSError: a port cannot be bound (another relay or a link already uses it).
    """

    def __init__(self, vehicle_ids: Sequence[int], offset: int, specs: Mapping[str, FaultSpec], seed: int = 0,
                 host: str = "127.0.0.1", link_hosts: Mapping[int, str] | None = None) -> None:
        check_relay_ids(vehicle_ids)
        self.vehicles: list[dict[str, Any]] = []
        self._by_fd: dict[int, tuple[dict[str, Any], str]] = {}
        try:
            for k in vehicle_ids:
                autopilot_port, client_port = px4.sitl_ports(k, offset)
                v_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                v_sock.bind((host, client_port))
                v_sock.setblocking(False)
                link_host = (link_hosts or {}).get(k, host)
                l_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                l_sock.bind((host if link_host == host else "0.0.0.0", 0))
                l_sock.setblocking(False)
                veh = {"id": k, "v_sock": v_sock, "l_sock": l_sock, "models": models_for(specs, seed, k),
                       "to_vehicle": (host, autopilot_port), "to_link": (link_host, link_port(k, offset)),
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
    right after the mocks.

    Raises:
        ConfigError: a vehicle id above :data:`MAX_RELAY_VEHICLE_ID` (:func:`check_relay_ids`), or what
            ``plan_formation`` raises.
    """
    offset = int(plan_kwargs.get("port_offset", 0))
    ids = [int(a.id) for a in config.agents]
    check_relay_ids(ids)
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
