"""After ``colcon build`` the executables exist where ``ros2 run`` looks, and run from there."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "install" / "bpe_quadrotor_ros" / "lib" / "bpe_quadrotor_ros"
SHARE = ROOT / "install" / "bpe_quadrotor_ros" / "share"
EXECUTABLES = ("follower", "leader", "mock_vehicle", "simulate", "fly", "preflight")

pytestmark = pytest.mark.skipif(
    not LIB.is_dir() and not os.environ.get("CI"), reason="no colcon build here (scripts/setup.sh builds it)"
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # what `source install/setup.bash` sets for an ament_python package
    site = next((ROOT / "install" / "bpe_quadrotor_ros" / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env["AMENT_PREFIX_PATH"] = str(ROOT / "install" / "bpe_quadrotor_ros")
    env["ROS_DOMAIN_ID"] = "98"
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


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


def test_installed_follower_runs_and_refuses_an_unknown_id(tmp_path: Path) -> None:
    proc = subprocess.run([str(LIB / "follower"), "--ros-args", "-p", "id:=9"], capture_output=True, text=True,
                          env=_env(), cwd=tmp_path, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "id 9" in lines[0] and "paper_flight.yaml" in lines[0], proc.stderr


def test_installed_simulate_runs(tmp_path: Path) -> None:
    proc = subprocess.run([str(LIB / "simulate"), "paper_s2", "--out", str(tmp_path), "--duration", "5", "--quiet",
                           "--no-plots"], capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "summary.json").is_file()


def test_installed_preflight_runs_and_refuses_a_missing_experiment(tmp_path: Path) -> None:
    proc = subprocess.run([str(LIB / "preflight"), "--ros-args", "-p", "config_file:=no_such_experiment"],
                          capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and "no_such_experiment" in lines[0], proc.stderr
