"""fly's verdict: exit 0 only when the formation did its job (flight/verdict.py), else exit 1 with the reason last.

Pure part: the verdict from summary dicts, no process. Flights: short lockstep flights of ``paper_flight`` through
the CLI (real processes, DDS, UDP): a normal one exits 0; a land-all published by a stranger (this test, on
``/formation/land``, latched) once the formation flies exits 1 naming it; a bound too tight for the flight's error
exits 1 naming the follower. ROS domains and MAVLink port offsets leased from the harness.
"""

from __future__ import annotations

import copy
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.verdict import FORMATION_ENTRY_S, flight_verdict, verdict_line

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
FLIGHT_TIMEOUT_S = 400.0  # [s, wall] a loaded machine is slow, never wrong


def _events(enter: float, leave: float, final: str = "DONE") -> list[dict[str, Any]]:
    return [{"t_s": -2.0, "phase": "READY"}, {"t_s": 0.0, "phase": "OFFBOARD"},
            {"t_s": enter, "phase": "FORMATION"}, {"t_s": leave, "phase": "LANDING"},
            {"t_s": leave + 4, "phase": final}]


def _summary(**change: Any) -> dict[str, Any]:
    """A summary of a good 8 s flight of three vehicles."""
    base: dict[str, Any] = {
        "ok": True, "message": "all 3 vehicles finished their mission", "interrupted": False,
        "duration_s": 8.0, "max_rms_error_m": 0.25, "land_all": [],
        "leader": {"id": 1, "health_events": _events(0.96, 8.0), "final_phase": "DONE"},
        "followers": {str(k): {"health_events": _events(0.96, 8.0), "final_phase": "DONE",
                               "rms_position_error_m": 0.05} for k in (2, 3)},
    }
    base.update(change)
    return base


@pytest.mark.unit
def test_a_good_flight_passes() -> None:
    v = flight_verdict(_summary())
    assert v.ok and v.reasons == ()
    assert verdict_line(v, 3).startswith("[fly] OK: all 3 vehicles")


def _followers(**entry: Any) -> dict[str, Any]:
    out = copy.deepcopy(_summary()["followers"])
    out["3"].update(entry)
    return out


@pytest.mark.unit
@pytest.mark.parametrize(("change", "reason"), [
    ({"land_all": [{"t_s": 3.0, "reason": "spoofed"}]}, 'land-all at t0 + 3.0 s ("spoofed")'),
    ({"followers": _followers(rms_position_error_m=2.7)}, "follower 3 RMS 2.70 m > 0.25 m"),
    ({"followers": _followers(rms_position_error_m=float("nan"))}, "follower 3 RMS nan m > 0.25 m"),
    ({"followers": _followers(rms_position_error_m=None)}, "follower 3: no RMS error"),
    # the leader flies alone: the followers took another t0 and joined as it landed
    ({"followers": _followers(health_events=_events(25.0, 33.0))}, "follower 3 entered FORMATION at t0 + 25.0 s"),
    ({"followers": _followers(health_events=_events(0.9, 5.0))}, "follower 3 left FORMATION at t0 + 5.0 s"),
    ({"followers": _followers(health_events=_events(0.9, 8.0)[:2])}, "follower 3 never flew the formation"),
    ({"followers": _followers(final_phase="LANDING")}, "follower 3 ended in LANDING"),
    ({"followers": _followers(health_events=[*_events(0.9, 8.0), {"t_s": 13.0, "phase": "FAILED",
                                                                  "failures": ["LANDING: no touchdown"]}],
                              final_phase="FAILED")}, "follower 3 failed (LANDING: no touchdown)"),
    ({"leader": {"id": 1, "health_events": _events(0.96, 2.0), "final_phase": "DONE"}},
     "leader 1 left FORMATION at t0 + 2.0 s"),
    ({"ok": False, "message": "formation failed (exit code 1)"}, "flight failed: formation failed (exit code 1)"),
    ({"interrupted": True}, "interrupted"),
    ({"lockstep": {"fault_messages": ["a second /clock"]}}, "lockstep fault: a second /clock"),
    ({"error": "no formation start (/formation/start) in the recording"}, "no formation start"),
])
def test_each_broken_rule_fails_with_its_reason(change: dict[str, Any], reason: str) -> None:
    v = flight_verdict(_summary(**change))
    assert not v.ok
    line = verdict_line(v, 3)
    assert line.startswith("[fly] FAILED: ") and reason in line, line


@pytest.mark.unit
def test_a_window_cut_short_reports_the_error_but_does_not_judge_it() -> None:
    followers = _followers(rms_position_error_m=2.7)
    v = flight_verdict(_summary(followers=followers, rms_window_judged=False, rms_window_start_s=4.0))
    assert v.ok and v.notes, v
    assert "RMS bound not judged: the window from t0 + 4.0 s includes the initial convergence" in verdict_line(v, 3)
    assert not flight_verdict(_summary(followers=followers, rms_window_judged=True)).ok


@pytest.mark.unit
def test_a_land_all_is_named_once_not_per_vehicle() -> None:
    land = [{"t_s": 3.0, "reason": "x"}, {"t_s": 3.1, "reason": "x"}]
    early = {"health_events": _events(0.9, 3.0), "final_phase": "DONE", "rms_position_error_m": 0.05}
    v = flight_verdict(_summary(land_all=land, leader={"id": 1, **early}, followers={"2": early, "3": early}))
    assert v.reasons == ('land-all at t0 + 3.0 s ("x")',)


@pytest.mark.unit
def test_entry_at_the_edge_of_the_allowance_passes() -> None:
    ev = _events(FORMATION_ENTRY_S, 8.0)
    assert flight_verdict(_summary(leader={"id": 1, "health_events": ev, "final_phase": "DONE"})).ok


def _write_config(tmp_path: Path, mission: dict[str, Any]) -> Path:
    doc = yaml.safe_load((PACKAGE_ROOT / "config" / "paper_flight.yaml").read_text())
    doc["mission"] = {**doc["mission"], **mission}
    path = tmp_path / "bound.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.unit
def test_the_bound_comes_from_the_experiment_file(tmp_path: Path) -> None:
    assert load_config(PACKAGE_ROOT / "config" / "paper_flight.yaml").mission.max_rms_error_m == 0.25
    assert load_config(_write_config(tmp_path, {"max_rms_error_m": 0.5})).mission.max_rms_error_m == 0.5


@pytest.mark.unit
@pytest.mark.parametrize(("value", "match"), [
    (-0.1, "mission.max_rms_error_m: must be > 0"), (0.0, "must be > 0"), (".nan", "max_rms_error_m"),
    ("abc", "max_rms_error_m"), (1e9, "must be <= 1000"),
])
def test_a_bad_bound_is_refused(tmp_path: Path, value: Any, match: str) -> None:
    path = _write_config(tmp_path, {})
    path.write_text(path.read_text().replace("mission:\n", f"mission:\n  max_rms_error_m: {value}\n", 1))
    with pytest.raises(ConfigError, match=match):
        load_config(path)


# ---- flights -----------------------------------------------------------------------------------------------------

def _start(config: str, out: Path, domain: int, offset: int, duration: float, extra: Sequence[str] = ()
           ) -> subprocess.Popen[str]:
    from bpe_quadrotor_ros.flight.fly_cli import child_environment

    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", config, "--duration", str(duration),
           "--out", str(out), "--clock", "lockstep", "--domain-id", str(domain), "--port-offset", str(offset),
           "--no-plots", *extra]
    return subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def _finish(fly: subprocess.Popen[str], seen: str = "") -> tuple[int, str]:
    """Wait for fly; on a timeout end it (SIGINT lands and stops its children) by its PID. (exit code, console)."""
    text, _ = finish_flight(fly, FLIGHT_TIMEOUT_S)
    return int(fly.returncode), seen + text


def _last_line(text: str) -> str:
    return [line for line in text.splitlines() if line.strip()][-1]


@pytest.mark.flight
def test_a_normal_flight_exits_0(tmp_path: Path, alloc: Allocator) -> None:
    code, text = _finish(_start("paper_flight", tmp_path / "out", alloc.domain(), alloc.port_offset(), 8.0))
    print(_last_line(text))
    assert code == 0, text[-3000:]
    assert _last_line(text).startswith("[fly] OK: all 3 vehicles flew the formation and landed as planned"), text


@pytest.mark.flight
def test_a_bound_too_tight_for_the_flight_exits_1(tmp_path: Path, alloc: Allocator) -> None:
    config = _write_config(tmp_path, {"max_rms_error_m": 0.001})
    # an explicit window: the bound is judged even on a formation shorter than twice mission.rms_window_start_s
    code, text = _finish(_start(str(config), tmp_path / "out", alloc.domain(), alloc.port_offset(), 6.0,
                                ["--rms-window-start", "3"]))
    line = _last_line(text)
    print(line)
    assert code == 1, text[-3000:]
    assert line.startswith("[fly] FAILED: follower 2 RMS ") and "m > 0.001 m" in line, line


@pytest.mark.flight
def test_a_land_all_from_a_stranger_exits_1(tmp_path: Path, alloc: Allocator) -> None:
    import rclpy
    from bpe_quadrotor_interfaces.msg import FormationLand, VehicleState
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from bpe_quadrotor_ros.ros.formation_msgs import land_message
    from bpe_quadrotor_ros.ros.io import LATCHED_QOS, STATUS_QOS

    domain = alloc.domain()
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("stranger", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    fly = _start("paper_flight", tmp_path / "out", domain, alloc.port_offset(), 8.0)
    seen: list[str] = []
    try:
        assert fly.stdout is not None
        for line in fly.stdout:  # fly's domain check refuses a domain with formation topics: after it, then
            seen.append(line)
            if line.startswith("[fly] started"):
                break
        # Publish once the leader's state says FORMATION (in lockstep the 8 s formation may pass between two of
        # the console's status lines); the publisher is made first, so it is discovered by then.
        land = node.create_publisher(FormationLand, "/formation/land", LATCHED_QOS)
        phases: list[str] = []
        node.create_subscription(VehicleState, "/vehicle1/state", lambda m: phases.append(str(m.phase)), STATUS_QOS)
        deadline = time.monotonic() + FLIGHT_TIMEOUT_S
        while "FORMATION" not in phases and fly.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert "FORMATION" in phases, f"the leader never reported FORMATION (phases seen: {sorted(set(phases))})"
        land.publish(land_message("stranger"))
        code, text = _finish(fly, "".join(seen))
    finally:
        if fly.poll() is None:
            _finish(fly)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    line = _last_line(text)
    print(line)
    assert code == 1, text[-3000:]
    assert line.startswith("[fly] FAILED: land-all at t0 + ") and '("stranger")' in line, line
