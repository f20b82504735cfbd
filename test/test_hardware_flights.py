"""The hardware guide's flights on mock vehicles (docs/hardware.md): real processes, real DDS and UDP.

- ``scripts/fly config/paper_flight.yaml --duration 8 --mavlink-fault loss=0.1``: every controller measures the
  loss on its link (sequence gaps), warns on the console and in summary.json (``link_health``);
- a lockstep hover (config/hover_leader.yaml) of a vehicle whose true thrust is 0.9 of the experiment's curve
  (``thrust_scale``), then ``scripts/fit_thrust_curve.py`` on its recording finds that 0.9 and PX4's hover command
  of the true vehicle; the same flight, without link faults, reports no link-health warning.

ROS domains and MAVLink port offsets leased from the harness. One flight at a time.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import load_script
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.report import Recording, Terms, Track
from bpe_quadrotor_ros.mock.model import MockModelParams
from bpe_quadrotor_ros.mock.vehicle_core import hover_command
from bpe_quadrotor_ros.supervision.mission import PHASE_CODES, Phase

pytestmark = pytest.mark.flight

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_flight.yaml"
HOVER = ROOT / "config" / "hover_leader.yaml"
FIT = load_script(ROOT / "scripts" / "fit_thrust_curve.py")
TIMEOUT_S = 400.0


def fly(out: Path, *args: str, config: Path = CONFIG) -> tuple[int, str, dict[str, Any]]:
    """One flight through fly's CLI; (exit code, console, summary.json). Every process started here ends here."""
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", str(config), "--out", str(out), "--no-plots",
           *args]
    proc = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, cwd=ROOT)
    text, timed_out = finish_flight(proc, TIMEOUT_S)
    if timed_out:
        pytest.fail(f"flight timed out after {TIMEOUT_S} s:\n{text[-3000:]}")
    (out / "fly.out").write_text(text)
    return proc.returncode, text, json.loads((out / "summary.json").read_text())


def test_a_flight_losing_10_percent_warns_on_the_console_and_in_the_summary(tmp_path: Path, alloc: Allocator) -> None:
    code, text, summary = fly(tmp_path, "--duration", "8", "--mavlink-fault", "loss=0.1", "--domain-id",
                              str(alloc.domain()), "--port-offset", str(alloc.port_offset()))
    # A link losing 10 % of its datagrams can tip a follower into its geofence failsafe during the convergence from
    # the spawn points on the wall clock (seen once in a full suite run): the test is about the warning, so either
    # verdict passes; bad input (2), a crash or a timeout does not.
    assert code in (0, 1) and "Traceback" not in text, text[-3000:]
    console = [ln for ln in text.splitlines() if "link health: WARN packet_loss" in ln]
    assert console and all(ln.startswith("[fly] vehicle ") for ln in console), text[-3000:]
    health = summary["link_health"]
    assert set(health) == {"1", "2", "3"}
    warned = {k: e for k, e in health.items() if not e["ok"]}
    assert warned, health
    for e in warned.values():
        assert e["worst"]["max_packet_loss_pct"] > 2.0
        assert any("packet_loss" in w["text"] for w in e["warnings"])
    assert "link health vehicle" in text  # format_summary's line


def test_the_thrust_fit_finds_the_true_curve_of_a_mock_flight(tmp_path: Path, alloc: Allocator) -> None:
    code, text, summary = fly(tmp_path, "--duration", "10", "--clock", "lockstep", "--domain-id",
                              str(alloc.domain()), "--port-offset", str(alloc.port_offset()), "--mock-param",
                              "all:thrust_scale=0.9", config=HOVER)
    assert code == 0 and "no lockstep fault" in text, text[-3000:]
    assert summary["link_health"]["1"]["ok"], summary["link_health"]  # no link fault injected: no warning
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "fit_thrust_curve.py"), str(tmp_path), "--config",
                           str(HOVER), "--json"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    fit = json.loads(proc.stdout)["1"]
    assert fit["scale"] == pytest.approx(0.9, abs=0.01) and fit["ticks"] >= 200
    agent = load_config(HOVER).agent(1)
    true_vehicle = MockModelParams(mass=agent.vehicle.mass, thrust_curve=agent.vehicle.thrust_curve, thrust_scale=0.9)
    assert fit["hover_command"] == pytest.approx(hover_command(true_vehicle), abs=0.005)  # the mock's MPC_THR_HOVER
    assert fit["hover_command_before"] == pytest.approx(agent.vehicle.thrust_curve.command(
        agent.vehicle.mass * GRAVITY)[0], abs=1e-9)
    assert fit["thrust_curve"]["type"] == "arctan" and fit["thrust_curve"]["b"] == agent.vehicle.thrust_curve_spec.get(
        "b", 0.0143)


def _synthetic(ratio: float, accel: float) -> Recording:
    """A vehicle hovering 1 m up (with a sinusoidal vertical acceleration of amplitude ``accel``) whose controller
    asked for ``1 / ratio`` of the thrust it made."""
    cfg = load_config(CONFIG)
    mass = float(cfg.agent(1).vehicle.mass)
    t = np.arange(0.0, 10.0, 0.01)
    w = 2.0
    vz = accel / w * np.sin(w * t)
    az = accel * np.cos(w * t)
    v = np.stack([np.zeros_like(t), np.zeros_like(t), vz], axis=1)
    p = np.stack([np.zeros_like(t), np.zeros_like(t), np.full_like(t, -1.0)], axis=1)
    tick = np.arange(0.5, 9.5, 1 / 33.0)
    made = mass * np.abs(GRAVITY - np.interp(tick, t, az))
    values = {"t": tick, "thrust": made / ratio, "phase": np.full_like(tick, PHASE_CODES[Phase.FORMATION]),
              "thrust_clipped": np.zeros_like(tick)}
    return Recording({1: Track(t, p, t, v)}, 0.0, {}, {1: Terms(tick, values)}, [])


@pytest.mark.parametrize(("ratio", "accel"), [(1.0, 0.0), (0.9, 0.0), (1.1, 1.5)])
def test_the_fit_recovers_the_ratio_of_made_to_asked_thrust(ratio: float, accel: float) -> None:
    cfg = load_config(CONFIG)
    fit = FIT.fit_vehicle(_synthetic(ratio, accel), cfg, 1)
    assert fit is not None and fit.scale == pytest.approx(ratio, abs=0.01)
    spec = dict(cfg.agent(1).vehicle.thrust_curve_spec)
    assert fit.curve["a"] == pytest.approx(spec["a"] * fit.scale) and fit.curve["d"] == pytest.approx(
        spec["d"] * fit.scale)
    assert FIT.scaled_curve({"type": "linear", "hover_throttle": 0.4}, 0.8)["hover_throttle"] == pytest.approx(0.5)
    assert FIT.scaled_curve({"type": "quadratic", "max_thrust_n": 10.0}, 0.8)["max_thrust_n"] == pytest.approx(8.0)


def test_too_few_formation_ticks_give_no_fit() -> None:
    rec = _synthetic(1.0, 0.0)
    terms = rec.terms[1]
    values = dict(terms.values)
    values["phase"] = np.full_like(terms.t, PHASE_CODES[Phase.READY])
    assert FIT.fit_vehicle(Recording(rec.tracks, 0.0, {}, {1: Terms(terms.t, values)}, []), load_config(CONFIG),
                           1) is None
