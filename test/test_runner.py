"""runner: process groups, SIGINT -> SIGTERM -> SIGKILL escalation, no orphans, the flight loop on fake nodes.

The fake nodes are one small script run as ``python``: it reads ``-m <module> --ros-args -p id:=k ...`` as the
real nodes would, binds the mock's autopilot UDP port, and behaves as ``FAKE_<name>`` in its environment says.
Port offsets 4000-9999 and domain ids 80-89 (this suite's range); nothing here opens DDS.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from fakes import fake_config

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES, LaunchPlan, plan_formation
from bpe_quadrotor_ros.flight.runner import (
    FlightResult,
    Isolation,
    ProcessGroup,
    describe_exit,
    reserve_isolation,
    run_flight,
    udp_port_free,
)

FAKE_NODE = textwrap.dedent(
    f"""\
    #!{sys.executable}
    # Fake node: python -m <module of exe> --ros-args -p id:=k -p mavlink_port_offset:=o ...
    import os, signal, socket, sys, time
    args = sys.argv
    exe = {{v: k for k, v in {dict(EXECUTABLE_MODULES)!r}.items()}}[args[args.index("-m") + 1]]
    params = dict(a.split(":=", 1) for a in args if ":=" in a)
    off = int(params["mavlink_port_offset"])
    fleet = exe in ("mock_fleet", "formation")  # one process for every vehicle: no id
    ids = [int(v) for v in params["ids"].strip("[]").split(",")] if "ids" in params else []
    k = 0 if fleet else int(params["id"])
    name = exe if fleet else exe + "_" + str(k)
    how = os.environ.get("FAKE_" + name, "")
    print("fake", name, "pid", os.getpid(), "behaviour", repr(how), flush=True)
    if exe in ("mock_vehicle", "mock_fleet"):
        socks = []
        for j in (ids or [k]):
            socks.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            socks[-1].bind(("127.0.0.1", 14580 + j - 1 + off))
        signal.signal(signal.SIGINT, lambda *a: sys.exit(0))
        time.sleep(600)
    if how.startswith("exit"):
        code, after = how[4:].split("@")
        time.sleep(float(after))
        sys.exit(int(code))
    if how == "forever":
        time.sleep(600)
    time.sleep(float(params["duration_s"]))
    print("mission done", flush=True)
    """
)


@pytest.fixture()
def fake_python(tmp_path: Path) -> str:
    path = tmp_path / "fakepy"
    path.write_text(FAKE_NODE)
    path.chmod(0o755)
    return str(path)


def _plan(offset: int, layout: str = "per-vehicle") -> LaunchPlan:
    return plan_formation(fake_config(3, duration_s=0.6), "/nonexistent.yaml", domain_id=81, port_offset=offset,
                          layout=layout)


class _Observer:
    def __init__(self) -> None:
        self.land_calls = 0

    def status_line(self) -> str:
        return "phase FAKE"

    def land_all(self) -> None:
        self.land_calls += 1


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); it has exited (reaped by its parent later).
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


def _fly(
    plan: LaunchPlan, tmp_path: Path, python: str, env: dict[str, str], **kw: object
) -> tuple[FlightResult, list[str]]:
    lines: list[str] = []
    with ProcessGroup(tmp_path / "logs", sigint_timeout_s=2.0, sigterm_timeout_s=1.0) as group:
        result = run_flight(plan, group, python=python, console=lines.append, env={**os.environ, **env},
                            progress_period_s=0.2, **kw)  # type: ignore[arg-type]
        assert not group.alive()
    return result, lines


def test_flight_ends_when_controllers_finish(tmp_path: Path, fake_python: str) -> None:
    result, lines = _fly(_plan(4000), tmp_path, fake_python, {}, observer=_Observer())
    assert result.ok, result.message
    assert result.returncodes == {
        "mock_vehicle_1": 0, "mock_vehicle_2": 0, "mock_vehicle_3": 0, "leader_1": 0, "follower_2": 0, "follower_3": 0,
    }
    assert any("phase FAKE" in line for line in lines)  # progress on the console
    log = (tmp_path / "logs" / "follower_3.log").read_text()
    assert "fake follower_3" in log and "mission done" in log
    assert all(udp_port_free(14580 + i + 4000) for i in range(3))


def test_fleet_layout_flight_waits_for_every_port_and_per_node_parameters(tmp_path: Path, fake_python: str) -> None:
    plan = plan_formation(fake_config(3, duration_s=0.6), "/nonexistent.yaml", domain_id=81, port_offset=4020,
                          controller_parameters={3: {"kp": 0.5}})
    result, _ = _fly(plan, tmp_path, fake_python, {}, observer=_Observer())
    assert result.ok, result.message
    assert result.returncodes == {"mock_fleet": 0, "formation": 0}
    params = (tmp_path / "logs" / "formation.params.yaml").read_text()
    assert params == "follower_3:\n  ros__parameters:\n    kp: 0.5\n"
    assert all(udp_port_free(14580 + i + 4020) for i in range(3))


def test_failing_controller_is_named_and_the_others_fly_on(tmp_path: Path, fake_python: str) -> None:
    """The formation answers a failed controller itself (health, safety.on_failure); the runner only reports it."""
    obs = _Observer()
    env = {"FAKE_follower_3": "exit3@0.2"}
    result, lines = _fly(_plan(4010), tmp_path, fake_python, env, observer=obs, land_timeout_s=0.5)
    assert not result.ok and result.failed == ("follower_3",)
    assert "follower_3 failed (exit code 3" in result.message
    assert any("FAILED" in line and "follower_3" in line for line in lines)
    assert obs.land_calls == 0  # no land-all from the runner
    assert result.returncodes["follower_3"] == 3
    assert result.returncodes["leader_1"] == 0 and result.returncodes["follower_2"] == 0  # finished their missions


def test_killed_mock_ends_the_flight(tmp_path: Path, fake_python: str) -> None:
    plan = _plan(4020)
    result_box: list[FlightResult] = []

    def killer() -> None:
        time.sleep(0.3)
        pid = int((tmp_path / "logs" / "mock_vehicle_2.log").read_text().split()[3])
        os.kill(pid, signal.SIGKILL)

    threading.Thread(target=killer, daemon=True).start()
    env = {"FAKE_leader_1": "forever", "FAKE_follower_2": "forever", "FAKE_follower_3": "forever"}
    result, _ = _fly(plan, tmp_path, fake_python, env, observer=None, land_timeout_s=0.2)
    result_box.append(result)
    assert not result.ok and "mock_vehicle_2" in result.failed
    assert "killed by SIGKILL" in result.message


def test_timeout_fails_the_flight(tmp_path: Path, fake_python: str) -> None:
    result, _ = _fly(_plan(4030), tmp_path, fake_python, {"FAKE_follower_2": "forever"}, observer=_Observer(),
                     timeout_s=1.0, land_timeout_s=0.2)
    assert not result.ok and result.failed == ("follower_2",) and "timeout" in result.message


def test_ctrl_c_stops_everything(tmp_path: Path, fake_python: str) -> None:
    env = {"FAKE_leader_1": "forever", "FAKE_follower_2": "forever", "FAKE_follower_3": "forever"}
    plan = _plan(4040)  # before the timer: a failure here must not leave a SIGINT armed against pytest
    timer = threading.Timer(0.8, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    obs = _Observer()
    try:
        result, _ = _fly(plan, tmp_path, fake_python, env, observer=obs, land_timeout_s=0.2)
    finally:
        timer.cancel()
    assert result.interrupted and not result.ok and obs.land_calls == 1
    assert all(code is not None for code in result.returncodes.values())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored after close()


def test_escalation_sigint_sigterm_sigkill_and_grandchildren(tmp_path: Path) -> None:
    stubborn = "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(60)"
    deaf = ("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
            "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)")
    parent = "import subprocess, time; p = subprocess.Popen(['sleep', '60']); print(p.pid, flush=True); time.sleep(60)"
    with ProcessGroup(tmp_path, sigint_timeout_s=0.5, sigterm_timeout_s=0.5, install_signal_handlers=False) as group:
        group.start("polite", ["sleep", "60"])
        group.start("stubborn", [sys.executable, "-c", stubborn])
        group.start("deaf", [sys.executable, "-c", deaf])
        p = group.start("parent", [sys.executable, "-c", parent])
        time.sleep(0.5)  # let the interpreters install their handlers
        grandchild = int(p.log_path.read_text().split()[0])
        t0 = time.monotonic()
        codes = group.stop()
        dt = time.monotonic() - t0
    assert codes["polite"] == -signal.SIGINT
    assert codes["stubborn"] == -signal.SIGTERM
    assert codes["deaf"] == -signal.SIGKILL
    assert 1.0 <= dt < 3.0
    time.sleep(0.1)
    assert not _pid_alive(grandchild)  # the whole group was signalled
    assert describe_exit(-9) == "killed by SIGKILL" and describe_exit(2) == "exit code 2"


def test_no_orphans_when_runner_gets_sigterm(tmp_path: Path) -> None:
    """A runner process killed with SIGTERM stops its children (signal handler + close/atexit)."""
    script = textwrap.dedent(
        f"""\
        import sys, time
        from pathlib import Path
        from bpe_quadrotor_ros.flight.runner import ProcessGroup
        g = ProcessGroup(Path({str(tmp_path)!r}), sigint_timeout_s=1.0, sigterm_timeout_s=1.0)
        c = g.start("sleeper", ["sleep", "60"])
        print(c.pid, flush=True)
        time.sleep(60)
        """
    )
    runner = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert runner.stdout is not None
        pid = int(runner.stdout.readline())
        assert _pid_alive(pid)
        runner.send_signal(signal.SIGTERM)
        runner.wait(timeout=10)
        time.sleep(0.1)
        assert not _pid_alive(pid)
    finally:
        runner.kill()
        runner.wait()


def test_reserve_isolation(tmp_path: Path) -> None:
    a = reserve_isolation(3, env={}, candidates=(86, 87))
    b = reserve_isolation(3, env={}, candidates=(86, 87))
    try:
        assert (a.domain_id, b.domain_id) == (86, 87)  # 86 is locked by the first flight
        assert a.port_offset == 4000 + 100 * (86 % 60)
        with pytest.raises(ConfigError, match="no free"):
            reserve_isolation(3, env={}, candidates=(86, 87))
    finally:
        a.release()
        b.release()
    c: Isolation = reserve_isolation(3, env={"BPE_FLY_DOMAIN_ID": "88", "BPE_FLY_PORT_OFFSET": "4500"})
    assert (c.domain_id, c.port_offset) == (88, 4500)
    c.release()
    assert reserve_isolation(2, 89, 4600, env={"BPE_FLY_DOMAIN_ID": "1"}).domain_id == 89
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 14580 + 4700))
        with pytest.raises(ConfigError, match="in use"):
            reserve_isolation(2, 89, 4700, env={})
    with pytest.raises(ConfigError):
        reserve_isolation(2, env={"BPE_FLY_DOMAIN_ID": "x"})
