"""The fault model of the UDP fault-injection relay, pure: what happens to each datagram in one direction (loss, delay,
jitter, duplication, reordering), decided by a seeded generator for the time the caller passes in. No clock, no
socket, no thread: the relay (:mod:`bpe_quadrotor_ros.flight.relay`) moves the datagrams on the wall clock, and in
lockstep the mock fleet applies the same model on simulated time (:class:`SimulatedLink`), where a relay on the wall
clock would see no delay at all.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Generic, TypeVar

import numpy as np

from bpe_quadrotor_ros.errors import ConfigError

DIRECTIONS = ("up", "down")  # up: vehicle -> link (HEARTBEAT, telemetry, ACKs); down: link -> vehicle
# Longest delay, jitter or reorder hold [s]: past it a link is dead rather than slow (the controllers' staleness
# limits are a fraction of a second), and the relay would hold every datagram of the flight.
MAX_FAULT_DELAY_S = 10.0
MAX_QUEUE = 10_000  # datagrams held per direction; beyond it new ones are dropped (counted as overflow)
Item = TypeVar("Item")  # what a model holds: a datagram (the relay) or a decoded message (the fleet's down link)


@dataclass(frozen=True)
class FaultSpec:
    """What one direction of the relay does to each datagram.

    Attributes:
        loss: probability in [0, 1] that a datagram is lost.
        delay_s: added delay [s], in [0, MAX_FAULT_DELAY_S].
        jitter_s: extra delay drawn uniformly in [0, jitter_s] per copy [s], in [0, MAX_FAULT_DELAY_S]; copies
            overtake each other when it exceeds the gap between datagrams (as netem's jitter does).
        duplicate: probability in [0, 1] that a datagram is delivered twice (each copy its own jitter).
        reorder: probability in [0, 1] that a datagram is held back ``reorder_s`` more, so later ones overtake it.
        reorder_s: the hold of a reordered datagram [s], in [0, MAX_FAULT_DELAY_S].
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
        for name in ("delay_s", "jitter_s", "reorder_s"):
            if getattr(self, name) > MAX_FAULT_DELAY_S:
                raise ConfigError(f"fault {name}: at most {MAX_FAULT_DELAY_S:g} s, got {getattr(self, name)!r}")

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
class FaultModel(Generic[Item]):
    """One direction of the relay, pure: :meth:`push` a datagram at ``now``, :meth:`due` takes what is due.

    Args:
        spec: what happens to each datagram.
        rng: the generator every random decision draws from (seed it for a reproducible run).
    """

    spec: FaultSpec
    rng: np.random.Generator
    stats: FaultStats = field(default_factory=FaultStats)
    _heap: list[tuple[float, int, Item]] = field(default_factory=list)
    _seq: int = 0

    def push(self, now: float, data: Item) -> None:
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

    def due(self, now: float) -> list[Item]:
        """The datagrams due at ``now`` [s], in the order they are due (ties: the order they came)."""
        out: list[Item] = []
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


def models_for(specs: Mapping[str, FaultSpec], seed: int, vehicle_id: int) -> dict[str, FaultModel[bytes]]:
    """The up and down models of one vehicle; each draws from ``default_rng([seed, vehicle_id, direction])``."""
    return {d: FaultModel(specs.get(d, FaultSpec()), np.random.default_rng([seed, vehicle_id, i]))
            for i, d in enumerate(DIRECTIONS)}


class SimulatedLink(Generic[Item]):
    """Both directions of one vehicle's link on the caller's clock: what the relay does, for a caller that owns the
    time (the lockstep mock fleet). The caller hands over what it read and what it is about to send at each of its
    steps and moves what comes back; a datagram due between two steps goes at the second (the caller's step is the
    grid of delivery, as a vehicle that reads its socket once per loop sees a real network).

    Args:
        specs: fault per direction (``up`` vehicle -> link, ``down`` link -> vehicle).
        seed: seed of the decisions; each direction draws from ``default_rng([seed, vehicle_id, direction])``, as
            the relay's do.
        vehicle_id: vehicle id k.
    """

    def __init__(self, specs: Mapping[str, FaultSpec], seed: int, vehicle_id: int) -> None:
        self.up_model: FaultModel[bytes] = FaultModel(specs.get("up", FaultSpec()),
                                                      np.random.default_rng([seed, vehicle_id, 0]))
        self.down_model: FaultModel[Item] = FaultModel(specs.get("down", FaultSpec()),
                                                       np.random.default_rng([seed, vehicle_id, 1]))

    def down(self, now: float, received: Sequence[Item]) -> list[Item]:
        """What the vehicle gets at ``now`` [s]: ``received`` (read from the link at ``now``) through the faults, with
        whatever earlier came due."""
        m = self.down_model
        for item in received:
            m.push(now, item)
        return m.due(now) if m else []

    def up(self, now: float, frames: Sequence[bytes]) -> list[bytes]:
        """What goes to the link at ``now`` [s]: the vehicle's ``frames`` through the faults, with earlier ones due."""
        m = self.up_model
        for f in frames:
            m.push(now, f)
        return m.due(now) if m else []
