"""scripts/error_budget.py: the ladder of effects, its table, and the like-with-like check of mock flights."""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType

import pytest
from fakes import load_script

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.mock.model import MockModelParams

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def eb() -> ModuleType:
    return load_script(ROOT / "scripts" / "error_budget.py")


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return load_config(resolve_config("paper_flight"))


def test_the_budget_uses_the_mocks_own_defaults(eb: ModuleType) -> None:
    from bpe_quadrotor_ros.mock.fleet_node import COMMON_PARAMETERS

    assert eb.MOCK_PHYSICS_HZ == COMMON_PARAMETERS["physics_hz"].default
    assert eb.MOCK_LOOP_HZ == COMMON_PARAMETERS["loop_hz"].default
    assert COMMON_PARAMETERS["rate_tau"].default == MockModelParams().rate_tau
    assert COMMON_PARAMETERS["thrust_tau"].default == MockModelParams().thrust_tau
    # the main job adds no noise: no row for it
    for name in ("mocap_pos_std", "mocap_vel_std", "mocap_latency_s", "mocap_dropout"):
        assert COMMON_PARAMETERS[name].default == 0.0


def test_ladder_starts_at_todays_offline_row_and_adds_one_effect_per_row(eb: ModuleType, cfg) -> None:  # type: ignore[no-untyped-def]
    rows = eb.ladder(cfg, 30.0)
    first = rows[0][1]
    assert not first.sampled
    assert (first.control_hz, first.rate_tau, first.dt, first.duration) == (33.0, 0.02, 0.004, 30.0)
    assert rows[1][1].mocap_hz == cfg.rates.mocap_hz
    now = next(o for label, o in rows if label.startswith("="))
    assert now.integrator == "midpoint" and not now.autopilot_early and now.autopilot_hz == 100.0
    assert now.thrust_curve is not None and now.mavlink_float32
    assert not now.fixed_physics_grid and now.physics_stops is None  # the physics lands on every loop time
    # after it, the mock's history: its own fixed physics grid, the command flying before it arrived, the Euler step
    assert rows[-3][1].fixed_physics_grid and not rows[-3][1].autopilot_early
    assert rows[-2][1].fixed_physics_grid and rows[-2][1].autopilot_early and rows[-2][1].integrator == "midpoint"
    assert rows[-1][1].fixed_physics_grid and rows[-1][1].autopilot_early and rows[-1][1].integrator == "euler"
    assert rows[-4][1] is now
    fields = ("mocap_hz", "mocap_latency", "control_jitter", "command_latency", "autopilot_hz", "autopilot_early",
              "integrator", "thrust_curve", "fixed_physics_grid")
    for (_, a), (_, b) in zip(rows, rows[1:], strict=False):
        changed = [f for f in fields if getattr(a, f) != getattr(b, f)]
        assert len(changed) == 1  # one effect at a time, cumulatively


def test_the_last_row_is_simulate_like_mock(eb: ModuleType, cfg) -> None:  # type: ignore[no-untyped-def]
    from bpe_quadrotor_ros.analysis.simulate import build_parser, like_mock, options_for

    rows = eb.ladder(cfg, 30.0)
    assert like_mock(cfg, rows[0][1]) == next(o for label, o in rows if label.startswith("="))
    args = build_parser().parse_args(["paper_flight", "--out", "x", "--duration", "30", "--like-mock", "--seed", "0"])
    opts = options_for(cfg, args)
    assert opts.sampled and opts.integrator == "midpoint" and opts.dt == 0.004 and opts.control_hz == 33.0
    args = build_parser().parse_args(["paper_flight", "--out", "x", "--like-mock", "--dt", "0.002"])
    assert options_for(cfg, args).dt == 0.002  # an explicit option still wins


@pytest.mark.slow
def test_table_of_a_short_budget(eb: ModuleType, cfg) -> None:  # type: ignore[no-untyped-def]
    rows = eb.run_rows(cfg, eb.ladder(cfg, 8.0), 4.0)
    assert len(rows) == 11 and all(set(r.rms) == {2, 3} for r in rows)
    assert rows[1].rms[2] > rows[0].rms[2]  # holding 100 Hz samples costs tracking
    # the mock's physics lands on the loop times: its row is the RK4 row above it to well under a millimetre, and
    # its old fixed grid (state and setpoint up to 2 ms off the loop time) is another run
    now = next(i for i, r in enumerate(rows) if r.label.startswith("="))
    for a in (2, 3):
        assert abs(rows[now].rms[a] - rows[now - 1].rms[a]) < 0.05 * rows[now - 1].rms[a]
        assert rows[now + 1].rms[a] != rows[now].rms[a]
    table = eb.format_table(rows, {2: [0.01, 0.012, 0.011], 3: [0.02, 0.02, 0.03]})
    lines = table.splitlines()
    assert len(lines) == 2 + 11 + 2
    assert "median of 3: 10.0, 12.0, 11.0" in lines[-2]
    assert lines[-1].startswith("| offline like the mock now / mock median |")


def test_mock_flights_must_match_duration_and_window(eb: ModuleType, cfg, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    good = tmp_path / "good"
    good.mkdir()
    summary = {
        "ok": True,
        "name": cfg.name,
        "duration_s": 30.0,
        "rms_window_start_s": 10.0,
        "followers": {"2": {"rms_position_error_m": 0.011}, "3": {"rms_position_error_m": 0.019}},
    }
    (good / "summary.json").write_text(json.dumps(summary))
    assert eb.read_mock([good], cfg, 30.0, 10.0) == {2: [0.011], 3: [0.019]}
    with pytest.raises(SystemExit, match="like with like"):
        eb.read_mock([good], cfg, 130.0, 10.0)
    with pytest.raises(SystemExit, match="like with like"):
        eb.read_mock([good], cfg, 30.0, 5.0)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text(json.dumps({"ok": True, "report_error": "x"}))
    with pytest.raises(SystemExit, match="no report"):
        eb.read_mock([bad], cfg, 30.0, 10.0)
