"""Fakes shared by the tests: the part of an experiment config that the launch plan reads; a vehicle link."""

from __future__ import annotations

import importlib.util
import math
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np

from bpe_quadrotor_ros.control.validate import check_array
from bpe_quadrotor_ros.mavlink.link import CommandOutcome, CommandResult, PendingCommand, SetpointReport


@dataclass(frozen=True)
class FakeAgent:
    id: int
    role: str


@dataclass(frozen=True)
class FakeMission:
    duration_s: float = 120.0


@dataclass(frozen=True)
class FakeRates:
    mocap_hz: float = 50.0


@dataclass(frozen=True)
class FakeTrajectory:
    p0: np.ndarray

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros_like(self.p0)
        return self.p0 + t, z, z, z


@dataclass(frozen=True)
class FakeConfig:
    agents: tuple[FakeAgent, ...]
    trajectory: FakeTrajectory
    mission: FakeMission = field(default_factory=FakeMission)
    rates: FakeRates = field(default_factory=FakeRates)


def fake_config(n: int = 3, duration_s: float = 120.0) -> FakeConfig:
    """n agents (1 the leader), agent k desired at [k, -k, -1] m NED at t = 0."""
    agents = (FakeAgent(1, "leader"),) + tuple(FakeAgent(k, "follower") for k in range(2, n + 1))
    p0 = np.array([[float(k), -float(k), -1.0] for k in range(1, n + 1)])
    return FakeConfig(agents, FakeTrajectory(p0), FakeMission(duration_s))


class FakeLink:
    """The vehicle link's surface, answering like PX4 at once; records setpoints and commands."""

    def __init__(self) -> None:
        self.alive, self.armed, self.mode, self.landed_state = True, False, "HOLD", 1
        self.setpoints: list[tuple[float, np.ndarray, float]] = []
        self.commands: list[tuple[float, str]] = []
        self.started = self.closed = False
        self.lock = threading.Lock()

    def start(self) -> None:
        self.started = True

    def close(self) -> None:
        self.closed = True

    @property
    def status(self) -> SimpleNamespace:
        return SimpleNamespace(alive=self.alive, armed=self.armed, mode=self.mode, landed_state=self.landed_state)

    @property
    def telemetry(self) -> None:
        return None

    def send_rates_thrust(self, omega_frd: np.ndarray, thrust_n: float) -> SetpointReport:
        omega = check_array("omega_frd", omega_frd, (3,))
        with self.lock:
            self.setpoints.append((time.monotonic(), omega.copy(), float(thrust_n)))
        return SetpointReport(0.5, False)

    def _done(self, name: str, ok: bool = True) -> PendingCommand:
        with self.lock:
            self.commands.append((time.monotonic(), name))
        pending = PendingCommand(name)
        pending._resolve(CommandResult(CommandOutcome.ACCEPTED if ok else CommandOutcome.REJECTED, name, ""))
        return pending

    def arm(self) -> PendingCommand:
        self.armed = True
        return self._done("arm")

    def takeoff(self, altitude_amsl_m: float = math.nan) -> PendingCommand:
        self.takeoff_alt = altitude_amsl_m
        self.mode, self.landed_state = "HOLD", 2  # climbed and holding (the fake mocap already shows p*(0))
        return self._done("takeoff")

    def land(self) -> PendingCommand:
        self.mode, self.armed, self.landed_state = "LAND", False, 1
        return self._done("land")

    def set_mode(self, name: str) -> PendingCommand:
        self.mode = name
        return self._done(f"set_mode({name})")

    def names(self) -> list[str]:
        with self.lock:
            return [c for _, c in self.commands]


def sigterm_once_up(proc: subprocess.Popen[str], marker: str, pause_s: float = 0.0) -> tuple[int, str, str]:
    """Wait (20 s at most) for ``marker`` on a node process's stderr, SIGTERM it, and return (exit code, the
    stderr up to the marker, the rest). Kills the process if it is still running at the end."""
    try:
        assert proc.stderr is not None
        head: list[str] = []
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            head.append(line)
            if marker in line or not line:
                break
        assert proc.poll() is None, "".join(head)
        if pause_s > 0.0:
            time.sleep(pause_s)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
        return int(proc.returncode), "".join(head), err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------------------------------------- real-process flights

LOG_LINE = re.compile(r"^\[(\w+)\] \[(\d+\.\d+)\] \[[^\]]+\]: (.*)$")  # an rclpy log line: severity, time, message


def log_events(path: Path, pattern: str) -> list[tuple[float, str]]:
    """(ROS time [s], message) of the log lines of a node whose message matches ``pattern`` (``re.search``)."""
    out = []
    for line in path.read_text(errors="replace").splitlines():
        m = LOG_LINE.match(line)
        if m and re.search(pattern, m.group(3)):
            out.append((float(m.group(2)), m.group(3)))
    return out


def wait_while_alive(cond: Callable[[], bool], timeout_s: float, what: str, group: Any,
                     allowed_exits: tuple[str, ...] = ()) -> None:
    """Poll ``cond`` until it holds; fail at once, naming them, if a child of ``group`` (``runner.ProcessGroup``)
    other than ``allowed_exits`` has exited, or after ``timeout_s`` [s]."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        dead = [f"{c.name} ({c.returncode})" for c in group.exited() if c.name not in allowed_exits]
        if dead:
            raise AssertionError(f"while waiting for {what}: {', '.join(dead)} exited; logs in {group.log_dir}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timeout waiting for {what}; logs in {group.log_dir}")
        time.sleep(0.02)


def load_script(path: Path, name: str | None = None) -> ModuleType:
    """Import a script that is not a package module (``scripts/error_budget.py``) under ``name``, default its
    file's stem (``launch/formation.launch.py`` needs a name without the dot). The one way the tests import a
    script: no ``sys.path`` changes of their own."""
    name = path.stem if name is None else name
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up while the script executes
    spec.loader.exec_module(mod)
    return mod


def state_msg(fields: dict[str, Any]) -> Any:
    """A VehicleState from a dict of its fields (``id``, ``phase``, ... as ``ros.formation_msgs.state_dict`` gives
    them; missing ones take a healthy default)."""
    from bpe_quadrotor_ros.ros.formation_msgs import state_message

    msg = state_message(
        vid=int(fields["id"]), role=str(fields.get("role", "follower")), t=float(fields.get("t", 0.0)),
        phase=str(fields["phase"]), ready=bool(fields.get("ready", False)), faults=list(fields.get("faults", [])),
        failures=list(fields.get("failures", [])), link_alive=bool(fields.get("link_alive", True)),
        armed=bool(fields.get("armed", True)), mode=str(fields.get("mode", "")), t0=fields.get("t0"),
        finished=bool(fields.get("finished", False)), success=bool(fields.get("success", False)),
        ticks=int(fields.get("ticks", 0)), late_ticks=int(fields.get("late_ticks", 0)),
        rejected=dict(fields.get("rejected_samples", {})),
    )
    if "healthy" in fields:  # a state may claim health against its faults (a hostile or buggy sender)
        msg.healthy = bool(fields["healthy"])
    return msg
