"""Lockstep flights (issue 10): ``scripts/fly --clock lockstep`` on mock vehicles, real processes, real DDS and UDP.

The same short ``paper_flight`` (3 vehicles, formation ``DURATION`` s) is flown twice in lockstep: once as the
machine is, once squeezed onto one core that a busy loop shares (``taskset -c 0`` on the whole process tree and
on the busy loop), when ``taskset`` and core 0 are available. Asserted:

- convergence: both flights end every mission, with no lockstep fault, and each follower's final error is below
  ``FINAL_BOUND_M`` (the real-time suite's bound, test_flight_formation.py);
- determinism: the follower errors (RMS, final, max) of the two flights agree within 1 % + 1 mm, and the
  formation starts at the same simulated time: in lockstep the machine's load changes how long a flight takes,
  never what it does;
- the report gives the real-time factor, and dates the health events on the simulated clock;
- failure propagation (vehicle 2's PX4 refuses OFFBOARD, ``fault_refuse_modes``), flown the same two ways: the same
  phase changes at the same simulated times (2 SAFE_HOLD, 3 leaves the formation, the leader flies on to DONE).

Each flight on a ROS domain and MAVLink port offset leased for it (harness.Allocator). The real-time flight tests
stay as they are (test_flight_formation.py keeps the timing path honest).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.flight.fly_cli import child_environment

pytestmark = pytest.mark.flight

pytest.importorskip("rosgraph_msgs.msg")

DURATION = 10.0
FINAL_BOUND_M = 0.15
FLIGHT_TIMEOUT_S = 400.0  # [s, wall] a squeezed CI machine is slow, never wrong


def _can_squeeze() -> bool:
    return shutil.which("taskset") is not None and 0 in os.sched_getaffinity(0)


def _fly(out: Path, squeeze: bool, extra: Sequence[str] = (), code: int = 0,
         duration: float = DURATION) -> dict[str, Any]:
    """One lockstep flight through the CLI, on a domain and port offset leased for it; its summary.json. Every
    process started here is ended here."""
    with Allocator() as lease:
        return _fly_on(out, lease.domain(), lease.port_offset(3), squeeze, extra, code, duration)


def _fly_on(out: Path, domain: int, offset: int, squeeze: bool, extra: Sequence[str], code: int,
            duration: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight", "--duration", str(duration),
           "--out", str(out), "--clock", "lockstep", "--domain-id", str(domain), "--port-offset", str(offset),
           "--no-plots", *extra]
    busy = None
    if squeeze:
        cmd = ["taskset", "-c", "0", *cmd]
        busy = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"])
    fly = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    try:
        text, timed_out = finish_flight(fly, FLIGHT_TIMEOUT_S)
        if timed_out:
            pytest.fail(f"lockstep flight timed out after {FLIGHT_TIMEOUT_S} s:\n{text[-3000:]}")
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    (out / "fly.out").write_text(text)
    assert fly.returncode == code, text[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    base = tmp_path_factory.mktemp("lockstep")
    idle = _fly(base / "idle", squeeze=False)
    loaded = _fly(base / "loaded", squeeze=_can_squeeze())
    yield idle, loaded


def test_lockstep_converges(flights: tuple[dict[str, Any], dict[str, Any]]) -> None:
    for summary in flights:
        assert summary["ok"], summary["message"]
        assert summary["clock"] == "lockstep"
        ls = summary["lockstep"]
        assert ls["fault_messages"] == [] and ls["faults"] == [], ls
        assert ls["real_time_factor"] > 0.0 and ls["sim_s"] > DURATION, ls
        for k, f in summary["followers"].items():
            assert f["final_position_error_m"] < FINAL_BOUND_M, (k, f)
            # health events on the nodes' (simulated) clock, as t0: FORMATION within a second or so of the start
            formation = [e["t_s"] for e in f["health_events"] if e["phase"] == "FORMATION"]
            assert formation and 0.0 <= formation[0] <= 2.0, (k, f["health_events"])


def test_lockstep_is_deterministic_under_load(flights: tuple[dict[str, Any], dict[str, Any]]) -> None:
    idle, loaded = flights
    assert idle["t0_unix_s"] == pytest.approx(loaded["t0_unix_s"], abs=1e-6)  # simulated formation start
    for k, a in idle["followers"].items():
        b = loaded["followers"][k]
        for name in ("rms_position_error_m", "final_position_error_m", "max_position_error_m",
                     "rms_velocity_error_mps"):
            assert b[name] == pytest.approx(a[name], rel=0.01, abs=0.001), (k, name, a[name], b[name])


@pytest.fixture(scope="module")
def refused(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """Failure propagation in lockstep: vehicle 2's PX4 refuses OFFBOARD at the start (fault_refuse_modes)."""
    base = tmp_path_factory.mktemp("lockstep_refused")
    extra = ["--mock-param", "all:fault_refuse_modes=2:OFFBOARD"]
    idle = _fly(base / "idle", squeeze=False, extra=extra, code=1, duration=8.0)
    loaded = _fly(base / "loaded", squeeze=_can_squeeze(), extra=extra, code=1, duration=8.0)
    yield idle, loaded


def _events(summary: dict[str, Any], k: str) -> list[tuple[float, str]]:
    row = summary["leader"] if k == "1" else summary["followers"][k]
    return [(round(float(e["t_s"]), 6), str(e["phase"])) for e in row["health_events"] if e["t_s"] >= 0.0]


def test_lockstep_failure_propagation_is_deterministic(refused: tuple[dict[str, Any], dict[str, Any]]) -> None:
    """Vehicle 2 falls back to SAFE_HOLD, follower 3 (which senses 2) leaves the formation, the leader (which
    senses nobody) flies on to DONE; from the start on, the two flights' phase changes happen at the same simulated
    times, idle or squeezed onto a busy core."""
    idle, loaded = refused
    for summary in refused:
        assert summary["lockstep"]["fault_messages"] == [], summary["lockstep"]
        assert summary["followers"]["2"]["final_phase"] == "FAILED"
        assert summary["followers"]["3"]["final_phase"] in ("FAILED", "DONE")
        assert "SAFE_HOLD" in [p for _, p in _events(summary, "3")]
        assert summary["leader"]["final_phase"] == "DONE"
    assert idle["t0_unix_s"] == pytest.approx(loaded["t0_unix_s"], abs=1e-6)
    for k in ("1", "2", "3"):
        assert _events(idle, k) == _events(loaded, k), k
