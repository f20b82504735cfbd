"""SIGTERM ends every node process, and a controller still leaves its vehicles safe, even when the process is stuck:
real processes with a stall patched in (test/stall.py).

* Stuck in config loading (every experiment-file load blocks): follower, formation, mock_vehicle and mock_fleet end
  on SIGTERM within ``EXIT_WITHIN_S``, exit code 0, naming the signal. Before the fix the signal was only recorded
  and the process waited for a load that never ends (only SIGKILL stopped it).
* Stuck control tick while the formation flies (the formation host's tick blocks once a trigger file exists): on
  SIGTERM the watchdog leaves every vehicle safe itself: each mock vehicle goes to HOLD on the node's command within
  the grace (1 s) plus a round trip, before PX4's offboard-loss failsafe (COM_OF_LOSS_T raised to 6 s here, so that
  the failsafe cannot be mistaken for the node's shutdown), and the process ends.
* Stuck mock loop: mock_vehicle ends on SIGTERM within the grace.

Each test on a leased ROS domain and MAVLink port offset (conftest).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fakes import log_events, wait_while_alive
from harness import Reaper

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.launch_plan import plan_formation
from bpe_quadrotor_ros.flight.recorder import FlightMonitor
from bpe_quadrotor_ros.flight.runner import ProcessGroup, wait_for_ports
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

pytest.importorskip("bpe_quadrotor_ros.mock.fleet_node")

REPO = Path(__file__).resolve().parents[1]
STALL = str(Path(__file__).resolve().parent / "stall.py")
EXIT_WITHIN_S = 3.0  # a stuck start-up: the signal's handler abandons it at once; ROS shutdown takes the rest
OF_LOSS_S = 6.0  # the mock's COM_OF_LOSS_T in the stuck-tick flight [s]


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


def _stalled(domain: int, module: str, *params: str) -> subprocess.Popen[str]:
    args = [a for p in params for a in ("-p", p)]
    return subprocess.Popen([sys.executable, STALL, "load", module, "--ros-args", *args], cwd=REPO, env=_env(domain),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_marker(proc: subprocess.Popen[str], marker: str, timeout_s: float = 20.0) -> str:
    assert proc.stderr is not None
    head: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        head.append(line)
        if marker in line or not line:
            break
    text = "".join(head)
    assert marker in text and proc.poll() is None, text
    return text


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize("module, params", [
    ("bpe_quadrotor_ros.nodes.follower", ("id:=2",)),
    ("bpe_quadrotor_ros.nodes.formation", ()),
    ("bpe_quadrotor_ros.mock.vehicle_node", ("id:=1", "config_file:=paper_flight")),
    ("bpe_quadrotor_ros.mock.fleet_node", ("config_file:=paper_flight",)),
], ids=["follower", "formation", "mock_vehicle", "mock_fleet"])
def test_sigterm_ends_a_stuck_config_load(module: str, params: tuple[str, ...], ros_domain: int, port_offset: int,
                                          reaper: Reaper) -> None:
    proc = reaper.add(_stalled(ros_domain, module, *params, f"mavlink_port_offset:={port_offset}"))
    try:
        _wait_marker(proc, "STALL: loading")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=EXIT_WITHIN_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{module} ignored SIGTERM during a stuck config load ({EXIT_WITHIN_S} s)")
        assert time.monotonic() - t0 < EXIT_WITHIN_S
        assert proc.returncode == 0, err
        assert "stopped by signal SIGTERM during start-up" in err and "Traceback" not in err, err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.slow
@pytest.mark.process
def test_sigterm_ends_a_stuck_mock_loop(tmp_path: Path, ros_domain: int, port_offset: int, reaper: Reaper) -> None:
    trigger = tmp_path / "stall"
    env = _env(ros_domain) | {"STALL_TRIGGER": str(trigger)}
    proc = reaper.add(subprocess.Popen([sys.executable, STALL, "tick", "bpe_quadrotor_ros.mock.vehicle_node",
                                        "--ros-args", "-p", "id:=1", "-p", f"mavlink_port_offset:={port_offset}"],
                                       cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                       start_new_session=True))
    try:
        _wait_marker(proc, "mock PX4 vehicle 1")
        trigger.touch()
        _wait_marker(proc, "STALL: step")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=EXIT_WITHIN_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"mock_vehicle ignored SIGTERM in a stuck loop ({EXIT_WITHIN_S} s)")
        assert time.monotonic() - t0 < EXIT_WITHIN_S
        assert proc.returncode == 0, err
        assert "main loop did not stop" in err, err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.flight
def test_sigterm_with_a_stuck_tick_leaves_the_formation_safe(tmp_path: Path, ros_domain: int,
                                                             port_offset: int) -> None:
    offset = port_offset
    path = resolve_config("paper_flight").resolve()
    cfg = load_config(path)
    plan = plan_formation(cfg, str(path), domain_id=ros_domain, port_offset=offset, duration_s=30.0,
                          mock_parameters={k: {"COM_OF_LOSS_T": OF_LOSS_S} for k in (1, 2, 3)})
    trigger = tmp_path / "stall"
    env = plan.environment(child_environment()) | {"STALL_TRIGGER": str(trigger)}
    monitor = FlightMonitor(tmp_path / "flight.mcap", plan.vehicle_ids, plan.domain_id)
    logs = tmp_path / "logs"
    try:
        with ProcessGroup(logs) as group:
            mocks = []
            for s in plan.mocks:
                child = group.start(s.name, s.command(sys.executable), env)
                mocks += [(child, sitl_ports(k, offset)[0]) for k in s.vehicle_ids]
            wait_for_ports(group, mocks, 20.0)
            (ctrl,) = plan.controllers
            argv = list(ctrl.command(sys.executable))
            assert argv[1] == "-m"
            group.start(ctrl.name, [sys.executable, STALL, "tick", *argv[2:]], env)
            wait_while_alive(lambda: all(monitor.phases.get(k) == "FORMATION" for k in (1, 2, 3)), 60.0,
                             "FORMATION", group)
            trigger.touch()
            log = logs / f"{ctrl.name}.log"
            wait_while_alive(lambda: "STALL: tick" in log.read_text(errors="replace"), 5.0, "the stall", group)
            t_stall = time.time()
            child = group.child(ctrl.name)
            os.kill(child.pid, signal.SIGTERM)
            t_term = time.time()
            deadline = time.monotonic() + 8.0
            while child.returncode is None and time.monotonic() < deadline:
                time.sleep(0.05)
            code = child.returncode
            time.sleep(0.5)  # the mock logs the last mode change
            group.stop()
    finally:
        monitor.close()
    text = (logs / f"{ctrl.name}.log").read_text(errors="replace")
    assert code is not None, f"formation ignored SIGTERM with a stuck tick; logs in {logs}"
    assert code == 0, (code, text[-2000:])
    assert "main loop did not stop within" in text, text[-2000:]
    mock_log = logs / "mock_fleet.log"
    for k in (1, 2, 3):
        holds = [t for t, _ in log_events(mock_log, rf"^vehicle {k}: mode (HOLD|LAND)") if t > t_stall]
        assert holds, f"vehicle {k} was not commanded safe; logs in {logs}"
        assert holds[0] - t_term < 2.5, (k, holds[0] - t_term)  # grace 1 s + the HOLD round trip
        lost = [t for t, _ in log_events(mock_log, rf"^vehicle {k}: failsafe: offboard signal lost") if t > t_stall]
        assert not lost or lost[0] > holds[0], f"vehicle {k}: the failsafe acted before the node's shutdown"
