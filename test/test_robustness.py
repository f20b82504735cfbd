"""scripts/robustness.py without flights: the flights it plans, what it reads from a summary.json (fakes here), where
it sees a failsafe, the tables and where the gain condition acts."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from fakes import load_script

from bpe_quadrotor_ros.config.yaml_loader import load_config

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
CONFIG = load_config(ROOT / "config" / "paper_flight.yaml")


@pytest.fixture(scope="module")
def script() -> Any:
    return load_script(ROOT / "scripts" / "robustness.py")


def _summary(folder: Path, rms: float, ok: bool = True, events: list[dict[str, Any]] | None = None) -> None:
    folder.mkdir(parents=True)
    rel = {e: {"rms_position_error_m": rms, "window_max_position_error_m": 2 * rms} for e in ("2-1", "3-1", "3-2")}
    followers = {"2": {"health_events": events or []}, "3": {"health_events": []}}
    (folder / "summary.json").write_text(json.dumps({"ok": ok, "message": "m", "duration_s": 30.0,
                                                     "relative_errors": rel, "followers": followers,
                                                     "leader": {"health_events": []}}))


def test_the_plan_flies_each_point_once_and_the_arena_as_it_is(script: Any) -> None:
    sweep = script.sweep_flights()
    arena_points = [f for f in sweep if not f.extra]
    assert {(f.axis, f.value) for f in arena_points} == {("wind", 0.3), ("delay", 0.003), ("mass", 1.0)}
    assert all(f.conditions == "arena" for f in sweep)
    assert len({f.name for f in sweep + script.budget_flights()}) == len(sweep) + len(script.budget_flights())
    wind2 = next(f for f in sweep if f.name == "wind_2")
    assert wind2.extra == ("--mock-param", "all:wind_velocity=[1.4142, 1.4142, 0.0]")
    assert [f.conditions for f in script.budget_flights()] == ["ideal", "arena:aero", "arena:aero,wind",
                                                                "arena:motor", "arena:mocap", "arena:link", "arena"]


def test_a_failsafe_is_seen_in_the_formation_phase_only(script: Any, tmp_path: Path) -> None:
    takeoff = [{"t_s": -3.0, "phase": "TAKEOFF", "healthy": True, "mode": "HOLD"},
               {"t_s": 30.5, "phase": "LANDING", "healthy": True, "mode": "LAND"}]
    _summary(tmp_path / "clean", 0.05, events=takeoff)
    row = script.figures(tmp_path / "clean")
    assert row["failsafe"] == "" and row["rms_mean"] == pytest.approx(0.05) and row["worst"] == pytest.approx(0.1)
    hold = [*takeoff, {"t_s": 12.3, "phase": "SAFE_HOLD", "healthy": False, "mode": "HOLD"}]
    _summary(tmp_path / "hold", 0.2, events=hold)
    assert script.figures(tmp_path / "hold")["failsafe"] == "v2 SAFE_HOLD/HOLD at t0 + 12.3 s"
    (tmp_path / "hold" / "logs").mkdir()
    (tmp_path / "hold" / "logs" / "formation.log").write_text(
        "[INFO] [1.0] [follower_3]: TAKEOFF -> READY: take-off done\n"
        "[WARN] [2.0] [follower_2]: FORMATION -> SAFE_HOLD: outside the geofence\n"
        "[WARN] [2.1] [follower_3]: FORMATION -> SAFE_HOLD: vehicle 2 SAFE_HOLD\n")
    assert script.figures(tmp_path / "hold")["failsafe"] == "v2 SAFE_HOLD/HOLD at t0 + 12.3 s: outside the geofence"
    _summary(tmp_path / "failed", 0.2, ok=False)
    assert script.figures(tmp_path / "failed")["failsafe"].startswith("flight failed")
    assert script.figures(tmp_path / "missing")["failsafe"] == "no summary"


def test_tables_give_the_ratio_to_ideal_and_the_gain_condition(script: Any, tmp_path: Path) -> None:
    budget = script.budget_flights()
    for k, f in enumerate(budget):
        _summary(tmp_path / f.name, 0.005 if k == 0 else 0.05)
    rows = {f.name: script.figures(tmp_path / f.name) for f in budget}
    table = script.budget_table(rows, budget)
    assert "| ideal (`ideal`) | 0.5 | 0.5 | 0.5 | 0.5 | 1.0 | 0.0 | 1.0 | none |" in table
    assert "| 5.0 | 10.0 | 5.0 | 10.0 | none |" in table  # 10x ideal, sqrt(5^2 - 0.5^2) = 5.0 added
    assert script.gain_note(CONFIG, 1.0) == "followers 2, 3"  # the paper's flight gains (docs/control.md section 9)
    thresholds = script.mass_threshold(CONFIG)
    assert thresholds[2] is not None and 1.3 < thresholds[2] < 2.0  # k_p/m, k_d/m meet it only for a heavier vehicle
    assert thresholds[3] is not None and thresholds[3] > thresholds[2]
    assert script.gain_note(CONFIG, thresholds[3]) == "holds"
