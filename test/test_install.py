"""After ``colcon build`` the executables exist where ``ros2 run`` looks, and run from there: every node
executable (``launch_plan.EXECUTABLE_MODULES``) and the ``simulate`` and ``fly`` commands, each started from the
install folder with an argument that ends it at once (a bad parameter: exit 2 with one line; ``--help``)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "install" / "bpe_quadrotor_ros" / "lib" / "bpe_quadrotor_ros"
SHARE = ROOT / "install" / "bpe_quadrotor_ros" / "share"
COMMANDS = ("simulate", "fly")  # console scripts that are no ROS node
EXECUTABLES = (*EXECUTABLE_MODULES, *COMMANDS)
NEEDS_ID = {"follower": 2, "leader": 1, "mock_vehicle": 1}  # the node executables that need a vehicle id first

pytestmark = [
    pytest.mark.process,
    pytest.mark.skipif(not LIB.is_dir() and not os.environ.get("CI"),
                       reason="no colcon build here (scripts/setup.sh builds it)"),
]


@pytest.fixture
def env(ros_domain: int) -> dict[str, str]:
    return _env(ros_domain)


def _bad_parameter(name: str) -> list[str]:
    """A good id (if the node needs one) and a port offset that every node refuses before it opens anything."""
    ids = ["-p", f"id:={NEEDS_ID[name]}"] if name in NEEDS_ID else []
    return ["--ros-args", *ids, "-p", "mavlink_port_offset:=-5"]


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    # what `source install/setup.bash` sets for an ament_python package
    site = next((ROOT / "install" / "bpe_quadrotor_ros" / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env["AMENT_PREFIX_PATH"] = str(ROOT / "install" / "bpe_quadrotor_ros")
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def test_the_list_is_every_console_script() -> None:
    text = (ROOT / "setup.py").read_text()
    scripts = set(re.findall(r'^\s*f?"(\w+) = ', text, re.M))
    assert scripts == set(EXECUTABLES), (scripts, EXECUTABLES)


def test_executables_installed_for_ros2_run() -> None:
    for name in EXECUTABLES:
        exe = LIB / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe
    assert (SHARE / "ament_index" / "resource_index" / "packages" / "bpe_quadrotor_ros").is_file()
    for cfg in ("paper_flight.yaml", "paper_s1.yaml", "paper_s2.yaml"):
        assert (SHARE / "bpe_quadrotor_ros" / "config" / cfg).is_file()
    for layout in ("foxglove_formation.json", "plotjuggler_formation.xml"):
        installed = SHARE / "bpe_quadrotor_ros" / "layouts" / layout
        assert installed.read_text() == (ROOT / "layouts" / layout).read_text(), installed


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EXECUTABLE_MODULES))
def test_installed_node_runs_and_refuses_a_bad_parameter(name: str, tmp_path: Path, env: dict[str, str]) -> None:
    proc = subprocess.run([str(LIB / name), *_bad_parameter(name)], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(name) and "mavlink_port_offset" in lines[0] and "Traceback" not in proc.stderr


@pytest.mark.parametrize("name", COMMANDS)
def test_installed_command_runs(name: str, tmp_path: Path, env: dict[str, str]) -> None:
    proc = subprocess.run([str(LIB / name), "--help"], capture_output=True, text=True, env=env, cwd=tmp_path,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"usage: {name} "), proc.stdout


def test_installed_follower_runs_and_refuses_an_unknown_id(tmp_path: Path, env: dict[str, str]) -> None:
    proc = subprocess.run([str(LIB / "follower"), "--ros-args", "-p", "id:=9"], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "id 9" in lines[0] and "paper_flight.yaml" in lines[0], proc.stderr


def test_installed_simulate_runs(tmp_path: Path, env: dict[str, str]) -> None:
    proc = subprocess.run([str(LIB / "simulate"), "paper_s2", "--out", str(tmp_path), "--duration", "5", "--quiet",
                           "--no-plots"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "summary.json").is_file()


def test_installed_preflight_runs_and_refuses_a_missing_experiment(tmp_path: Path, env: dict[str, str]) -> None:
    proc = subprocess.run([str(LIB / "preflight"), "--ros-args", "-p", "config_file:=no_such_experiment"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "no_such_experiment" in lines[0], proc.stderr


# What `source install/setup.bash`, an activated venv or the ROS wheels' start-up (its library path and the mark that
# it ran) add to an environment: a fresh shell has none of it.
SOURCED = ("PYTHONPATH", "AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH", "LD_LIBRARY_PATH", "COLCON_PREFIX_PATH",
           "VIRTUAL_ENV", "_ROS_WHEELS_BOOTSTRAP_COMPLETE")


@pytest.mark.slow
@pytest.mark.parametrize("script", ["fly", "preflight"])
def test_the_wrapper_scripts_run_from_a_fresh_shell(script: str, tmp_path: Path, ros_domain: int) -> None:
    """The README's commands from a shell that sourced nothing: the wrapper puts the colcon install (the interface
    package's module and type support) on the environment itself; a bad option is one line and exit 2, not an
    import error."""
    env = {k: v for k, v in os.environ.items() if k not in SOURCED}
    env.update(VENV=sys.prefix, ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    args = {"fly": ["paper_flight", "--out", str(tmp_path / "out"), "--duration", "0"],
            "preflight": ["paper_flight", "--port-offset", "-5"]}[script]
    proc = subprocess.run([str(ROOT / "scripts" / script), *args], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)
    assert "Traceback" not in proc.stderr and "ModuleNotFoundError" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
