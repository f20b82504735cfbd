"""runner: process groups, SIGINT -> SIGTERM -> SIGKILL escalation, no orphans, the flight loop on fake nodes.

The fake nodes are one small script run as ``python``: it reads ``-m <module> --ros-args -p id:=k ...`` as the
real nodes would, binds the mock's autopilot UDP port, and behaves as ``FAKE_<name>`` in its environment says.
Each flight on a leased port offset and domain id (conftest; nothing here opens DDS). A test that acts during a
flight acts on the runner's own announcement that every process has started (its console line), never after a
guessed delay.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from fakes import fake_config
from harness import Allocator, Reaper, wait_for

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.launch_plan import (
    EXECUTABLE_MODULES,
    LaunchPlan,
    flight_dds,
    flight_environment,
    isolation_env,
    plan_formation,
)
from bpe_quadrotor_ros.flight.runner import (
    FlightResult,
    Isolation,
    ProcessGroup,
    default_port_offset,
    describe_exit,
    reserve_isolation,
    run_flight,
    udp_port_free,
)
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

pytestmark = pytest.mark.process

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


def _plan(alloc: Allocator, layout: str = "per-vehicle") -> LaunchPlan:
    return plan_formation(fake_config(3, duration_s=0.6), "/nonexistent.yaml", domain_id=alloc.domain(),
                          port_offset=alloc.port_offset(3), layout=layout)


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
    plan: LaunchPlan, tmp_path: Path, python: str, env: dict[str, str],
    on_started: Callable[[ProcessGroup], None] | None = None, **kw: object
) -> tuple[FlightResult, list[str]]:
    """Fly ``plan`` on the fake nodes; ``on_started`` is called (in the flight loop's thread) the moment the runner
    announces that every process has started: the mocks' ports are bound and the controllers are running."""
    lines: list[str] = []
    with ProcessGroup(tmp_path / "logs", sigint_timeout_s=2.0, sigterm_timeout_s=1.0) as group:

        def console(line: str) -> None:
            lines.append(line)
            if on_started is not None and line.startswith("[fly] started "):
                on_started(group)

        result = run_flight(plan, group, python=python, console=console, env={**os.environ, **env},
                            progress_period_s=0.2, **kw)  # type: ignore[arg-type]
        assert not group.alive()
    return result, lines


def test_flight_ends_when_controllers_finish(tmp_path: Path, fake_python: str, alloc: Allocator) -> None:
    plan = _plan(alloc)
    result, lines = _fly(plan, tmp_path, fake_python, {}, observer=_Observer())
    assert result.ok, result.message
    assert result.returncodes == {
        "mock_vehicle_1": 0, "mock_vehicle_2": 0, "mock_vehicle_3": 0, "leader_1": 0, "follower_2": 0, "follower_3": 0,
    }
    assert any("phase FAKE" in line for line in lines)  # progress on the console
    log = (tmp_path / "logs" / "follower_3.log").read_text()
    assert "fake follower_3" in log and "mission done" in log
    assert all(udp_port_free(14580 + i + plan.port_offset) for i in range(3))


def test_fleet_layout_flight_waits_for_every_port_and_per_node_parameters(tmp_path: Path, fake_python: str,
                                                                          alloc: Allocator) -> None:
    plan = plan_formation(fake_config(3, duration_s=0.6), "/nonexistent.yaml", domain_id=alloc.domain(),
                          port_offset=alloc.port_offset(3), controller_parameters={3: {"kp": 0.5}})
    result, _ = _fly(plan, tmp_path, fake_python, {}, observer=_Observer())
    assert result.ok, result.message
    assert result.returncodes == {"mock_fleet": 0, "formation": 0}
    params = (tmp_path / "logs" / "formation.params.yaml").read_text()
    assert params == "follower_3:\n  ros__parameters:\n    kp: 0.5\n"
    assert all(udp_port_free(14580 + i + plan.port_offset) for i in range(3))


def test_failing_controller_is_named_and_the_others_fly_on(tmp_path: Path, fake_python: str, alloc: Allocator) -> None:
    """The formation answers a failed controller itself (health, safety.on_failure); the runner only reports it."""
    obs = _Observer()
    env = {"FAKE_follower_3": "exit3@0.2"}
    result, lines = _fly(_plan(alloc), tmp_path, fake_python, env, observer=obs, land_timeout_s=0.5)
    assert not result.ok and result.failed == ("follower_3",)
    assert "follower_3 failed (exit code 3" in result.message
    assert any("FAILED" in line and "follower_3" in line for line in lines)
    assert obs.land_calls == 0  # no land-all from the runner
    assert result.returncodes["follower_3"] == 3
    assert result.returncodes["leader_1"] == 0 and result.returncodes["follower_2"] == 0  # finished their missions


def test_killed_mock_ends_the_flight(tmp_path: Path, fake_python: str, alloc: Allocator) -> None:
    """A mock killed while the controllers fly. The kill comes from the flight loop's own thread once the runner has
    started everything; a timer thread that reads the mock's pid from its log after a fixed delay races the start:
    on a loaded machine the fake has not written its pid yet (the thread dies on an empty log and the flight runs
    to its timeout), or the kill lands while the runner still waits for the ports (a start-up failure)."""
    plan = _plan(alloc)

    def kill_mock(group: ProcessGroup) -> None:
        os.kill(group.child("mock_vehicle_2").pid, signal.SIGKILL)

    env = {"FAKE_leader_1": "forever", "FAKE_follower_2": "forever", "FAKE_follower_3": "forever"}
    result, _ = _fly(plan, tmp_path, fake_python, env, on_started=kill_mock, observer=None, land_timeout_s=0.2)
    assert not result.ok and "mock_vehicle_2" in result.failed
    assert "killed by SIGKILL" in result.message


@pytest.mark.slow
def test_timeout_fails_the_flight(tmp_path: Path, fake_python: str, alloc: Allocator) -> None:
    # The timeout runs from the first start: it must outlast a loaded machine's start-up and the others' 0.6 s
    # missions, or it names them too.
    result, _ = _fly(_plan(alloc), tmp_path, fake_python, {"FAKE_follower_2": "forever"}, observer=_Observer(),
                     timeout_s=4.0, land_timeout_s=0.2)
    assert not result.ok and result.failed == ("follower_2",) and "timeout" in result.message


def test_ctrl_c_stops_everything(tmp_path: Path, fake_python: str, alloc: Allocator) -> None:
    """Ctrl-C while the controllers fly: the runner lands them (land-all) and stops everything. The SIGINT is sent
    once the runner has started every process; a timer firing after a fixed delay races the start (on a loaded
    machine it lands while the runner still waits for the mocks' ports: no controller to land, no land-all)."""
    env = {"FAKE_leader_1": "forever", "FAKE_follower_2": "forever", "FAKE_follower_3": "forever"}
    plan = _plan(alloc)
    sent = threading.Event()

    def ctrl_c(group: ProcessGroup) -> None:  # from another thread, as a terminal's Ctrl-C arrives
        threading.Thread(target=lambda: (sent.set(), os.kill(os.getpid(), signal.SIGINT))).start()

    obs = _Observer()
    result, _ = _fly(plan, tmp_path, fake_python, env, on_started=ctrl_c, observer=obs, land_timeout_s=0.2)
    assert sent.is_set()
    assert result.interrupted and not result.ok and obs.land_calls == 1
    assert all(code is not None for code in result.returncodes.values())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored after close()


def test_escalation_sigint_sigterm_sigkill_and_grandchildren(tmp_path: Path) -> None:
    ready = "print('ready', flush=True); time.sleep(60)"  # once its handlers are in place
    stubborn = f"import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); {ready}"
    deaf = ("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
            f"signal.signal(signal.SIGTERM, signal.SIG_IGN); {ready}")
    parent = "import subprocess, time; p = subprocess.Popen(['sleep', '60']); print(p.pid, flush=True); time.sleep(60)"
    with ProcessGroup(tmp_path, sigint_timeout_s=0.5, sigterm_timeout_s=0.5, install_signal_handlers=False) as group:
        group.start("polite", ["sleep", "60"])
        ignoring = [group.start("stubborn", [sys.executable, "-c", stubborn]),
                    group.start("deaf", [sys.executable, "-c", deaf])]
        p = group.start("parent", [sys.executable, "-c", parent])
        for c in ignoring:
            wait_for(lambda c=c: "ready" in c.log_path.read_text(), 20.0, f"{c.name}'s signal handlers")
        grandchild = int(wait_for(lambda: p.log_path.read_text().split(), 20.0, "the grandchild's pid")[0])
        t0 = time.monotonic()
        codes = group.stop()
        dt = time.monotonic() - t0
    assert codes["polite"] == -signal.SIGINT
    assert codes["stubborn"] == -signal.SIGTERM
    assert codes["deaf"] == -signal.SIGKILL
    assert 1.0 <= dt < 3.0
    wait_for(lambda: not _pid_alive(grandchild), 5.0, "the grandchild's end")  # the whole group was signalled
    assert describe_exit(-9) == "killed by SIGKILL" and describe_exit(2) == "exit code 2"


def test_no_orphans_when_runner_gets_sigterm(tmp_path: Path, reaper: Reaper) -> None:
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
    runner = reaper.add(subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True))
    assert runner.stdout is not None
    pid = int(runner.stdout.readline())
    assert _pid_alive(pid)
    runner.send_signal(signal.SIGTERM)
    runner.wait(timeout=10)
    wait_for(lambda: not _pid_alive(pid), 5.0, "the runner's child's end")


def test_reserve_isolation(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, alloc: Allocator) -> None:
    """The runner's own pick of a domain id and port offset. Its lock files go to a folder of this test's (the host's
    are the allocator's, which holds this test's ids there), and every id and offset is one this test leased."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    # The first pick's ports are its default offset's, outside the leased blocks: take two leased ids whose default
    # ports nothing holds now.
    leased = [alloc.domain() for _ in range(6)]
    free = [d for d in leased[:4] if all(udp_port_free(p) for k in (1, 2, 3)
                                         for p in sitl_ports(k, default_port_offset(d)))]
    d1, d2, d3, d4 = *free[:2], *leased[4:]
    o1, o2, o3 = (alloc.port_offset(3) for _ in range(3))
    a = reserve_isolation(3, env={}, candidates=(d1, d2))
    b = reserve_isolation(3, env={}, candidates=(d1, d2))
    try:
        assert (a.domain_id, b.domain_id) == (d1, d2)  # d1 is locked by the first flight
        assert a.port_offset == 4000 + 100 * (d1 % 60) == default_port_offset(d1)
        with pytest.raises(ConfigError, match="no free"):
            reserve_isolation(3, env={}, candidates=(d1, d2))
    finally:
        a.release()
        b.release()
    c: Isolation = reserve_isolation(3, env={"BPE_FLY_DOMAIN_ID": str(d3), "BPE_FLY_PORT_OFFSET": str(o1)})
    assert (c.domain_id, c.port_offset) == (d3, o1)
    c.release()
    d = reserve_isolation(2, d4, o2, env={"BPE_FLY_DOMAIN_ID": "1"})
    assert d.domain_id == d4
    d.release()

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 14580 + o3))
        with pytest.raises(ConfigError, match="in use"):
            reserve_isolation(2, d4, o3, env={})
    with pytest.raises(ConfigError):
        reserve_isolation(2, env={"BPE_FLY_DOMAIN_ID": "x"})


# A participant made with the flight's environment, then its threads: Fast DDS names its shared-memory listeners
# dds.shm.*; with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (and any FASTDDS_BUILTIN_TRANSPORTS) they are there.
_THREADS = """
import os, rclpy
rclpy.init()
node = rclpy.create_node("transport_probe")
names = sorted(open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
print(" ".join(names))
node.destroy_node()
rclpy.shutdown()
"""


def test_flight_processes_have_no_shared_memory_transport(ros_domain: int) -> None:
    def threads(env: dict[str, str]) -> list[str]:
        run = subprocess.run([sys.executable, "-c", _THREADS], env=env, capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr[-500:]
        return run.stdout.split()

    flight = threads(flight_environment(os.environ, isolation_env(ros_domain)))
    assert any(n.startswith("dds.udp") for n in flight) and not any(n.startswith("dds.shm") for n in flight), flight
    # A shell's ROS_LOCALHOST_ONLY=1 (older tutorials) or profile file would bring shared memory back: dropped.
    inherited = threads(flight_environment({**os.environ, "ROS_LOCALHOST_ONLY": "1",
                                            "FASTRTPS_DEFAULT_PROFILES_FILE": "/nonexistent.xml"},
                                           isolation_env(ros_domain)))
    assert not any(n.startswith("dds.shm") for n in inherited), inherited
    localhost = threads(dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                             FASTDDS_BUILTIN_TRANSPORTS="UDPv4"))
    assert any(n.startswith("dds.shm") for n in localhost), localhost  # what the profile is for


# fly's own participants (its domain check, its monitor and recorder), made inside launch_plan.flight_dds in a
# process whose environment says otherwise.
_OWN_THREADS = """
import os, rclpy
from rclpy.context import Context
from bpe_quadrotor_ros.flight.launch_plan import flight_dds
before = dict(os.environ)
context = Context()
with flight_dds():
    rclpy.init(context=context)
    node = rclpy.create_node("monitor_probe", context=context)
assert dict(os.environ) == before, "flight_dds left the environment changed"
names = sorted(open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
print(" ".join(names))
node.destroy_node()
rclpy.shutdown(context=context)
"""


def test_fly_s_own_participants_take_the_flight_profile(ros_domain: int) -> None:
    """With rmw_fastrtps's localhost set-up fly's monitor kept the system's 212 kB UDP receive buffer and dropped
    motion capture of a 100-vehicle fleet: inside ``flight_dds`` it is made as the children are (UDP only, the
    profile's buffers), whatever the process inherited, and the environment is given back after the block."""
    env = dict(child_environment(), ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOCALHOST_ONLY="1")
    run = subprocess.run([sys.executable, "-c", _OWN_THREADS], env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-800:]
    names = run.stdout.split()
    assert any(n.startswith("dds.udp") for n in names) and not any(n.startswith("dds.shm") for n in names), names
    with pytest.raises(ConfigError, match="dds"):
        with flight_dds("carrier-pigeon"):
            pass
    # None: a process that made participants before (the profile can no longer apply): localhost, as rmw sets it up.
    before = dict(os.environ)
    with flight_dds(None):
        assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ
    assert dict(os.environ) == before
