"""flight.cpu: /proc parsing against fake texts, the sampler's arithmetic, and real busy/sleeping child processes."""

from __future__ import annotations

import os
import selectors
import subprocess
import sys

import pytest
from harness import Reaper

from bpe_quadrotor_ros.flight.cpu import (
    CpuSampler,
    MachineTimes,
    ProcessTimes,
    machine_times,
    parse_machine_stat,
    parse_process_stat,
    process_times,
)

pytestmark = pytest.mark.process

# Field 2 (comm) with spaces and parentheses; utime 250, stime 50, cutime 7000, cstime 9000 (children: not ours),
# starttime 98765.
FAKE_STAT = ("4242 (fly (runner) x) ) S 1 4242 4242 0 -1 4194304 100 0 0 0 250 50 7000 9000 20 0 3 0 98765 "
             "123456789 2000 18446744073709551615 1 1 0 0 0 0 0 16781312 16386 0 0 0 17 1 0 0 0 0 0\n")
FAKE_PROC_STAT = """cpu  100 5 50 800 40 3 2 0 60 0
cpu0 50 2 25 400 20 1 1 0 30 0
cpu1 50 3 25 400 20 2 1 0 30 0
intr 12345 0 0
ctxt 999
cpu_total_is_not_a_core 1
btime 1700000000
procs_running 2
"""


def test_parse_process_stat_counts_fields_after_the_last_parenthesis() -> None:
    t = parse_process_stat(FAKE_STAT, ticks_per_s=100.0)
    assert t == ProcessTimes(cpu_s=3.0, start_ticks=98765)  # (250 + 50) / 100, children's times left out
    with pytest.raises(ValueError, match="not a /proc"):
        parse_process_stat("garbage", 100.0)
    with pytest.raises(ValueError, match="fields"):
        parse_process_stat("1 (x) S 1 2", 100.0)


def test_parse_machine_stat_idle_total_cores() -> None:
    m = parse_machine_stat(FAKE_PROC_STAT)
    # idle + iowait; user..steal (guest 60 is inside user already).
    assert m == MachineTimes(idle_ticks=840, total_ticks=1000, cores=2)
    assert parse_machine_stat("cpu 1 2 3 4\ncpu0 1 2 3 4\n") == MachineTimes(4, 10, 1)  # short, old-kernel line
    with pytest.raises(ValueError, match="aggregate"):
        parse_machine_stat("cpu0 1 2 3 4\n")


def test_this_machine_and_process_are_readable() -> None:
    mine = process_times(os.getpid())
    assert mine is not None
    used = os.times()
    assert mine.cpu_s == pytest.approx(used.user + used.system, abs=0.05)
    m = machine_times()
    assert m is not None and m.cores == os.cpu_count() and 0 < m.idle_ticks < m.total_ticks
    assert process_times(2**22 + 1) is None  # above pid_max's ceiling: never a process


def test_sampler_arithmetic_exited_and_reused_pids() -> None:
    """Fake clock and readings: shares over each process's own first..last span; an exited process keeps its last."""
    now = [0.0]
    procs: dict[int, ProcessTimes | None] = {1: ProcessTimes(10.0, 5), 2: ProcessTimes(0.5, 7)}
    machine = [MachineTimes(1000, 2000, 2)]
    sampler = CpuSampler(clock=lambda: now[0], read_process=procs.get, read_machine=lambda: machine[0])
    sampler.sample({"busy": 1, "short": 2})
    now[0], machine[0] = 2.0, MachineTimes(1030, 2400, 2)
    procs[1], procs[2] = ProcessTimes(11.0, 5), ProcessTimes(0.9, 7)
    sampler.sample({"busy": 1, "short": 2})
    now[0], machine[0] = 4.0, MachineTimes(1060, 2800, 2)
    procs[1], procs[2] = ProcessTimes(12.6, 5), None  # "short" exited: its sample at t = 2 s counts
    sampler.sample({"busy": 1, "short": 2, "late": 3})  # "late" never readable: not reported
    procs[1] = ProcessTimes(99.0, 6)  # pid 1 reused by another process: ignored
    now[0] = 5.0
    sampler.sample({"busy": 1})
    r = sampler.result()
    assert r.per_process_pct["busy"] == pytest.approx(100.0 * 2.6 / 4.0)
    assert r.per_process_pct["short"] == pytest.approx(100.0 * 0.4 / 2.0)
    assert r.per_process_cpu_s == pytest.approx({"busy": 2.6, "short": 0.4})
    assert "late" not in r.per_process_pct
    assert r.total_pct == pytest.approx(65.0 + 20.0)
    assert r.machine_idle_pct == pytest.approx(100.0 * 60 / 800) and r.saturated  # 7.5 % < 10 %
    assert r.cores == 2 and r.span_s == pytest.approx(5.0)  # machine: first (t = 0) to last sample (t = 5)
    doc = r.to_json()
    assert set(doc) >= {"per_process_pct", "total_pct", "machine_idle_pct", "saturated", "cores"}


def test_sampler_with_one_sample_reports_nothing_it_cannot_know() -> None:
    sampler = CpuSampler(clock=lambda: 1.0, read_process=lambda pid: ProcessTimes(1.0, 1),
                         read_machine=lambda: MachineTimes(10, 20, 4))
    sampler.sample({"p": 1})
    r = sampler.result()
    assert r.per_process_pct == {"p": None} and r.total_pct == 0.0
    assert r.machine_idle_pct is None and not r.saturated and r.cores == 4


# Waits for "go" on stdin, burns 1.0 s of its own CPU time (process_time, so a busy machine cannot shorten it),
# says "done", then blocks until stdin closes.
BURNER = """
import sys, time
print("ready", flush=True)
sys.stdin.readline()
t = time.process_time()
while time.process_time() - t < 1.0:
    pass
print("done", flush=True)
sys.stdin.read()
"""
SLEEPER = """
import sys
print("ready", flush=True)
sys.stdin.read()
"""


def _child(code: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _expect(proc: subprocess.Popen[str], line: str, timeout_s: float) -> None:
    """Wait, at most ``timeout_s``, for ``line`` on the child's stdout."""
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise AssertionError(f"child did not say {line!r} within {timeout_s} s")
    assert proc.stdout.readline().strip() == line


@pytest.fixture()
def children(reaper: Reaper) -> tuple[subprocess.Popen[str], subprocess.Popen[str]]:
    return reaper.add(_child(BURNER)), reaper.add(_child(SLEEPER))


def test_busy_and_sleeping_children(children: tuple[subprocess.Popen[str], subprocess.Popen[str]]) -> None:
    burner, sleeper = children
    for p in children:
        _expect(p, "ready", 30.0)
    sampler = CpuSampler()
    pids = {"burner": burner.pid, "sleeper": sleeper.pid, "test": os.getpid()}
    sampler.sample(pids)
    assert burner.stdin is not None
    burner.stdin.write("go\n")
    burner.stdin.flush()
    _expect(burner, "done", 30.0)
    sampler.sample(pids)
    burner.stdin.close()
    assert burner.wait(timeout=10.0) == 0
    sampler.sample(pids)  # the burner is gone (reaped): its last sample stands
    r = sampler.result()
    assert 0.95 <= r.per_process_cpu_s["burner"] <= 1.3
    burner_pct = r.per_process_pct["burner"]
    sleeper_pct = r.per_process_pct["sleeper"]
    assert burner_pct is not None and sleeper_pct is not None
    # One busy thread: at most one core, and far above the sleeper however loaded the machine is (its share of the
    # wall time depends on the other work of the host, its CPU seconds do not).
    assert 10.0 * max(sleeper_pct, 0.1) < burner_pct <= 105.0
    assert sleeper_pct < 10.0 and r.per_process_cpu_s["sleeper"] < 0.05
    assert r.total_pct >= burner_pct + sleeper_pct
    assert r.machine_idle_pct is not None and 0.0 <= r.machine_idle_pct <= 100.0
    assert r.cores == os.cpu_count() and r.span_s > 0.9
