"""What a flight cost in CPU: per process, in total, and how idle the machine was (Linux ``/proc``).

A flight's timing figures (late ticks, pose age) only mean something if the machine had CPU to spare: on a
saturated machine every process waits for a core, and the figures measure the machine, not the code. The
runner calls ``CpuSampler.sample({name: pid})`` every 0.5-2 s and hands ``CpuSampler.result()`` to the report.

Per process: cumulative user + system CPU time of all its threads (``/proc/<pid>/stat`` utime + stime); its
share of one core is the CPU time between its first and last sample over the wall time between them. The
machine: ``/proc/stat``'s aggregate ``cpu`` line, idle = (idle + iowait) / all, over the first and last sample.
Pure parsing functions take the file's text, so they are tested against fake ``/proc`` contents.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# Below this machine idle share [%] over the flight, the flight counts as CPU-saturated.
SATURATED_IDLE_PCT = 10.0


@dataclass(frozen=True)
class ProcessTimes:
    """Cumulative CPU time of one process.

    Attributes:
        cpu_s: user + system time of all its threads since it started [s].
        start_ticks: its start time after boot [clock ticks]; tells a reused pid from the same process.
    """

    cpu_s: float
    start_ticks: int


@dataclass(frozen=True)
class MachineTimes:
    """Cumulative CPU time of the whole machine (all cores), from ``/proc/stat``.

    Attributes:
        idle_ticks: idle + iowait [clock ticks].
        total_ticks: user + nice + system + idle + iowait + irq + softirq + steal [clock ticks] (guest time is
            already inside user and nice).
        cores: number of ``cpuN`` lines.
    """

    idle_ticks: int
    total_ticks: int
    cores: int


@dataclass(frozen=True)
class CpuResult:
    """CPU cost of a flight.

    Attributes:
        per_process_pct: name -> CPU [% of one core] averaged between its first and last sample; None with
            fewer than two samples.
        per_process_cpu_s: name -> CPU time used between its first and last sample [s].
        total_pct: sum of ``per_process_pct`` [% of one core] (``cores * 100`` is the machine).
        machine_idle_pct: idle share of all cores over the sampled span [%]; None with fewer than two samples.
        saturated: ``machine_idle_pct < SATURATED_IDLE_PCT``.
        cores: number of cores.
        span_s: wall time between the first and last machine sample [s].
    """

    per_process_pct: Mapping[str, float | None]
    per_process_cpu_s: Mapping[str, float]
    total_pct: float
    machine_idle_pct: float | None
    saturated: bool
    cores: int
    span_s: float

    def to_json(self) -> dict[str, Any]:
        """Plain dict for ``summary.json`` (the report's ``cpu`` section)."""
        return {
            "per_process_pct": dict(self.per_process_pct), "per_process_cpu_s": dict(self.per_process_cpu_s),
            "total_pct": self.total_pct, "machine_idle_pct": self.machine_idle_pct, "saturated": self.saturated,
            "cores": self.cores, "span_s": self.span_s,
        }


def parse_process_stat(text: str, ticks_per_s: float) -> ProcessTimes:
    """``/proc/<pid>/stat`` text -> its CPU times.

    The command name (field 2) is in parentheses and may itself hold spaces and parentheses, so the fields are
    counted from the *last* ``)``: then state (3), ..., utime (14), stime (15), ..., starttime (22).

    Args:
        text: the file's content.
        ticks_per_s: ``SC_CLK_TCK`` [1/s].

    Raises:
        ValueError: not a stat line.
    """
    close = text.rfind(")")
    if close < 0:
        raise ValueError(f"not a /proc/<pid>/stat line: {text[:60]!r}")
    fields = text[close + 1:].split()
    if len(fields) < 20:
        raise ValueError(f"/proc/<pid>/stat: {len(fields)} fields after the name, expected >= 20")
    utime, stime, start = int(fields[11]), int(fields[12]), int(fields[19])
    return ProcessTimes((utime + stime) / ticks_per_s, start)


def parse_machine_stat(text: str) -> MachineTimes:
    """``/proc/stat`` text -> the machine's idle and total ticks over all cores.

    Raises:
        ValueError: no aggregate ``cpu`` line.
    """
    idle = total = cores = 0
    found = False
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if name == "cpu":
            v = [int(x) for x in rest.split()]
            v += [0] * (8 - len(v))  # old kernels have fewer columns
            # user nice system idle iowait irq softirq steal [guest guest_nice]: guest is counted in user already.
            idle, total, found = v[3] + v[4], sum(v[:8]), True
        elif name.startswith("cpu") and name[3:].isdigit():
            cores += 1
    if not found:
        raise ValueError("/proc/stat: no aggregate 'cpu' line")
    return MachineTimes(idle, total, cores)


def _ticks_per_s() -> float:
    return float(os.sysconf("SC_CLK_TCK"))


def process_times(pid: int, proc: Path = Path("/proc")) -> ProcessTimes | None:
    """CPU times of process ``pid``; None if it is gone (a zombie not yet reaped still answers)."""
    try:
        return parse_process_stat((proc / str(pid) / "stat").read_text(), _ticks_per_s())
    except (OSError, ValueError):
        return None


def machine_times(proc: Path = Path("/proc")) -> MachineTimes | None:
    """The machine's CPU times; None where ``/proc/stat`` is not readable (not Linux)."""
    try:
        return parse_machine_stat((proc / "stat").read_text())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class _Sample:
    t_s: float  # monotonic [s]
    times: ProcessTimes


class CpuSampler:
    """Keeps the first and last CPU sample of each named process and of the machine.

    Call ``sample({name: pid})`` periodically (every 0.5-2 s) during the flight, the runner's own process
    included; a process that has exited keeps its last sample. ``result()`` at the end.

    Args:
        clock: monotonic time [s].
        read_process: pid -> its times, None if gone.
        read_machine: the machine's times, None if unknown.
    """

    def __init__(self, *, clock: Callable[[], float] = time.monotonic,
                 read_process: Callable[[int], ProcessTimes | None] = process_times,
                 read_machine: Callable[[], MachineTimes | None] = machine_times) -> None:
        self._clock = clock
        self._read_process = read_process
        self._read_machine = read_machine
        self._first: dict[str, _Sample] = {}
        self._last: dict[str, _Sample] = {}
        self._machine: list[tuple[float, MachineTimes]] = []  # [first, last]

    def sample(self, pids: Mapping[str, int]) -> None:
        """Read the machine and every process ``name -> pid`` now."""
        now = self._clock()
        m = self._read_machine()
        if m is not None:
            if len(self._machine) < 2:
                self._machine.append((now, m))
            else:
                self._machine[1] = (now, m)
        for name, pid in pids.items():
            times = self._read_process(pid)
            if times is not None:
                self.record(name, times, now)

    def record(self, name: str, times: ProcessTimes, t_s: float) -> None:
        """Add one sample of process ``name`` taken at ``t_s`` [s, monotonic].

        A sample whose start time differs from the first one is another process with a reused pid: ignored.
        """
        first = self._first.get(name)
        if first is None:
            self._first[name] = self._last[name] = _Sample(t_s, times)
        elif times.start_ticks == first.times.start_ticks:
            self._last[name] = _Sample(t_s, times)

    def result(self) -> CpuResult:
        """Per process CPU [% of one core], their total, and the machine's idle share over the samples."""
        pct: dict[str, float | None] = {}
        cpu_s: dict[str, float] = {}
        for name, first in self._first.items():
            last = self._last[name]
            used = max(0.0, last.times.cpu_s - first.times.cpu_s)
            wall = last.t_s - first.t_s
            cpu_s[name] = used
            pct[name] = 100.0 * used / wall if wall > 0.0 else None
        idle: float | None = None
        span = 0.0
        cores = os.cpu_count() or 1
        if self._machine:
            cores = self._machine[-1][1].cores or cores
        if len(self._machine) == 2:
            (t_a, a), (t_b, b) = self._machine
            span = t_b - t_a
            d_total = b.total_ticks - a.total_ticks
            if d_total > 0:
                idle = 100.0 * (b.idle_ticks - a.idle_ticks) / d_total
        total = sum(p for p in pct.values() if p is not None)
        return CpuResult(pct, cpu_s, total, idle, idle is not None and idle < SATURATED_IDLE_PCT, cores, span)


__all__ = [
    "SATURATED_IDLE_PCT", "CpuResult", "CpuSampler", "MachineTimes", "ProcessTimes", "machine_times",
    "parse_machine_stat", "parse_process_stat", "process_times",
]
