#!/usr/bin/env python3
"""Error budget: what each effect of a flight on mock vehicles costs the followers' tracking, offline.

    .venv/bin/python scripts/error_budget.py [--config paper_flight] [--duration 30] [--rms-window-start 10]
        [--mock runs/f1 --mock runs/f2 ...]

Starts from the offline figure (the law's command held at the control rate, a first-order body-rate lag, RK4) and adds
the effects of ``scripts/fly`` on ``mock_fleet`` one at a time, cumulatively, with the mock's own parameters: the
motion-capture rate (sample and hold), its latency, the control timer's jitter, the command's latency (the law and
MAVLink over UDP), the mock's 100 Hz loop (a command acts at its next iteration), the thrust round trip (thrust
curve to [0, 1] and back, float32 on the wire, rate clip) and the mock's physics (midpoint steps of at most 4 ms
that land on every loop time: a sample holds the state at its stamp, a setpoint acts from its loop time). Three
last rows take three of the mock's properties away one at a time, to show what each is worth: physics on a fixed
4 ms grid of its own (a sample holds the state up to 2 ms from its stamp, a setpoint starts up to 2 ms off its loop
time), a loop that lets a received setpoint fly from the previous iteration on, before it arrived, and a
semi-implicit Euler step. Each row prints the RMS position error per follower over ``[rms_window_start, duration]``
(the window ``scripts/fly`` reports in summary.json) and what the row added; the offline errors are taken at the
state's own time.
``--mock DIR`` reads the summary.json of mock flights of the same config, duration and window, prints their median
and the ratio of the "mock now" row to it. ``--write-docs [PATH]`` writes the table into the ``error_budget`` section
of docs/measurements.md.

The main job adds no noise (mocap_pos_std = mocap_vel_std = 0, no dropout), so no row for it. Latencies and jitter
that the mock does not set are estimates for this machine (the flight's summary.json timing: timer period error
p50 0.15 ms, p99 3 ms); their rows show what they are worth.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bpe_quadrotor_ros.analysis.simulate import (  # noqa: E402
    MOCK_COMMAND_LATENCY_S,
    MOCK_CONTROL_JITTER_S,
    MOCK_LOOP_HZ,
    MOCK_MOCAP_LATENCY_S,
    MOCK_PHYSICS_HZ,
    sim_agents,
)
from bpe_quadrotor_ros.config.paths import resolve_config  # noqa: E402
from bpe_quadrotor_ros.config.schema import FormationConfig  # noqa: E402
from bpe_quadrotor_ros.config.yaml_loader import load_config  # noqa: E402
from bpe_quadrotor_ros.mock.model import MAX_RATE, MockModelParams  # noqa: E402
from bpe_quadrotor_ros.sim.simulator import SimOptions, SimResult, simulate  # noqa: E402


@dataclass(frozen=True)
class Row:
    """One row of the budget: its label, the options it ran with, RMS per follower [m] and the wall time [s]."""

    label: str
    options: SimOptions
    rms: dict[int, float]
    wall_s: float


def rms_after(res: SimResult, start_s: float) -> dict[int, float]:
    """RMS position error [m] per follower id over ``t >= start_s``."""
    m = res.t >= start_s - 1e-9
    e = res.position_error[m]
    return {a: float(np.sqrt(np.mean(e[:, r] ** 2))) for r, a in enumerate(res.ids) if r > 0}


def ladder(
    cfg: FormationConfig,
    duration: float,
    *,
    seed: int = 0,
    mocap_latency: float = MOCK_MOCAP_LATENCY_S,
    control_jitter: float = MOCK_CONTROL_JITTER_S,
    command_latency: float = MOCK_COMMAND_LATENCY_S,
) -> list[tuple[str, SimOptions]]:
    """The cumulative rows (label, options); the first is the offline figure, the one labelled "=" the mock as it
    flies, each row after it takes one more of the mock's properties away (what each is worth)."""
    mock = MockModelParams()
    mocap_hz = float(cfg.rates.mocap_hz)
    loop_hz = max(MOCK_LOOP_HZ, mocap_hz)  # mock_fleet raises loop_hz to mocap_hz
    curve = cfg.agents[0].vehicle.thrust_curve
    dt = 1.0 / MOCK_PHYSICS_HZ
    o = SimOptions(
        duration=duration,
        dt=dt,
        control_hz=float(cfg.rates.control_hz),
        rate_tau=mock.rate_tau,
        thrust_tau=mock.thrust_tau,
        position_offset=cfg.sim.initial_position_offset_m,
        velocity_offset=cfg.sim.initial_velocity_offset_mps,
        seed=seed,
    )
    hz = f"{cfg.rates.control_hz:g} Hz"
    steps: list[tuple[str, dict[str, Any]]] = [
        (f"offline: command held at {hz}, rate lag {mock.rate_tau * 1e3:g} ms, RK4 dt {dt * 1e3:g} ms", {}),
        (f"+ motion capture at {mocap_hz:g} Hz, sample and hold", {"mocap_hz": mocap_hz}),
        (f"+ motion-capture latency {mocap_latency * 1e3:g} ms (DDS)", {"mocap_latency": mocap_latency}),
        (
            f"+ control timer jitter (half-normal, scale {control_jitter * 1e3:g} ms)",
            {"control_jitter": control_jitter},
        ),
        (f"+ command latency {command_latency * 1e3:g} ms (law, MAVLink UDP)", {"command_latency": command_latency}),
        (f"+ mock loop {loop_hz:g} Hz: a command acts at its next iteration", {"autopilot_hz": loop_hz}),
        (
            "+ thrust curve round trip, float32 on the wire, rate clip",
            {"thrust_curve": curve, "mavlink_float32": True, "max_rate": MAX_RATE},
        ),
        (
            f"= the mock now: its physics (midpoint, steps of at most {dt * 1e3:g} ms landing on every loop time)",
            {"integrator": "midpoint"},
        ),
        # The mock without its properties (each of these flatters or hurts the tracking in ways no vehicle does):
        (
            f"  without landing on the loop times: + physics on its own {dt * 1e3:g} ms grid (state and setpoint up to "
            f"{0.5 * dt * 1e3:g} ms off the loop time)",
            {"fixed_physics_grid": True},
        ),
        (
            "  without the causal loop: + the command flies from the iteration before it arrives",
            {"autopilot_early": True},
        ),
        (f"  without the midpoint steps: + semi-implicit Euler {MOCK_PHYSICS_HZ:g} Hz", {"integrator": "euler"}),
    ]
    rows = []
    for label, change in steps:
        o = replace(o, **change)
        rows.append((label, o))
    return rows


def run_rows(cfg: FormationConfig, rows: list[tuple[str, SimOptions]], window_start: float) -> list[Row]:
    """Simulate every row of the ladder."""
    out = []
    agents = sim_agents(cfg)
    for label, opts in rows:
        t0 = time.perf_counter()
        res = simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, opts)
        out.append(Row(label, opts, rms_after(res, window_start), time.perf_counter() - t0))
    return out


def read_mock(
    folders: list[Path], cfg: FormationConfig, duration: float, window_start: float
) -> dict[int, list[float]]:
    """RMS per follower [m] from the summary.json of mock flights; refuses flights of another duration or window."""
    out: dict[int, list[float]] = {}
    for f in folders:
        s = json.loads((f / "summary.json").read_text())
        if not s.get("ok", True) or "followers" not in s:
            raise SystemExit(f"error_budget: {f}: no report of a successful flight ({s.get('message')})")
        flown, window = float(s["duration_s"]), float(s["rms_window_start_s"])
        if abs(flown - duration) > 1e-6 or abs(window - window_start) > 1e-6:
            raise SystemExit(
                f"error_budget: {f}: flown for {flown:g} s with the RMS window from {window:g} s; this budget is for"
                f" {duration:g} s from {window_start:g} s: compare like with like"
            )
        if s.get("name") != cfg.name:
            raise SystemExit(f"error_budget: {f}: a flight of {s.get('name')!r}, not {cfg.name!r}")
        for k, v in s["followers"].items():
            out.setdefault(int(k), []).append(float(v["rms_position_error_m"]))
    return out


def mock_now(rows: list[Row]) -> Row:
    """The row that models the mock as it is (its label starts with "="); the rows after it take its properties away."""
    return next(r for r in rows if r.label.startswith("="))


def format_table(rows: list[Row], mock: dict[int, list[float]] | None = None) -> str:
    """The budget as a Markdown table: RMS per follower [mm] and the increment over the previous row."""
    ids = sorted(rows[0].rms)
    head = "| effect (cumulative) | " + " | ".join(f"follower {a} RMS [mm] (+ added)" for a in ids) + " |"
    lines = [head, "|---|" + "---|" * len(ids)]
    prev: dict[int, float] | None = None
    for r in rows:
        base = prev  # cumulative: each row adds its effect to the row above
        cells = []
        for a in ids:
            v = r.rms[a] * 1e3
            cells.append(f"{v:.1f}" if base is None else f"{v:.1f} ({(r.rms[a] - base[a]) * 1e3:+.1f})")
        lines.append(f"| {r.label} | " + " | ".join(cells) + " |")
        prev = r.rms
    if mock:
        cells = []
        for a in ids:
            vals = mock.get(a, [])
            cells.append(
                f"{statistics.median(vals) * 1e3:.1f} (median of {len(vals)}: "
                f"{', '.join(f'{v * 1e3:.1f}' for v in vals)})"
                if vals
                else "-"
            )
        lines.append("| mock flights (`scripts/fly`, summary.json) | " + " | ".join(cells) + " |")
        now = mock_now(rows)
        cells = [f"{now.rms[a] / statistics.median(mock[a]):.2f}" if mock.get(a) else "-" for a in ids]
        lines.append("| offline like the mock now / mock median | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--config", default="paper_flight", help="experiment YAML (path or shipped name)")
    ap.add_argument("--duration", type=float, default=30.0, help="formation phase [s] (scripts/fly --duration)")
    ap.add_argument(
        "--rms-window-start",
        type=float,
        default=None,
        help="RMS from this time [s] (default: the config's mission.rms_window_start_s, at most duration/2,"
        " as scripts/fly)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the initial offsets, clock phase and jitter")
    ap.add_argument("--mocap-latency", type=float, default=MOCK_MOCAP_LATENCY_S, help="capture -> tick [s] (estimate)")
    ap.add_argument("--control-jitter", type=float, default=MOCK_CONTROL_JITTER_S, help="tick lateness scale [s]")
    ap.add_argument("--command-latency", type=float, default=MOCK_COMMAND_LATENCY_S, help="tick -> mock [s]")
    ap.add_argument(
        "--mock",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="a scripts/fly output folder of the same config, duration and window (repeat)",
    )
    ap.add_argument(
        "--write-docs",
        type=Path,
        nargs="?",
        const=Path(__file__).resolve().parents[1] / "docs" / "measurements.md",
        default=None,
        metavar="PATH",
        help="write the table into the error_budget section of docs/measurements.md (or PATH)",
    )
    args = ap.parse_args(argv)
    cfg = load_config(resolve_config(args.config))
    if not (math.isfinite(args.duration) and args.duration > 0.0):
        ap.error("--duration must be > 0")
    window = (
        min(float(cfg.mission.rms_window_start_s), 0.5 * args.duration)
        if args.rms_window_start is None
        else float(args.rms_window_start)
    )
    mock = read_mock(args.mock, cfg, args.duration, window) if args.mock else None
    rows = run_rows(
        cfg,
        ladder(
            cfg,
            args.duration,
            seed=args.seed,
            mocap_latency=args.mocap_latency,
            control_jitter=args.control_jitter,
            command_latency=args.command_latency,
        ),
        window,
    )
    print(
        f"error budget: {cfg.source}, {args.duration:g} s, RMS over [{window:g}, {args.duration:g}] s, "
        f"seed {args.seed} ({sum(r.wall_s for r in rows):.1f} s of simulation)"
    )
    print(format_table(rows, mock))
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        name = "error_budget" if cfg.name == "paper_flight" else f"error_budget_{cfg.name}"
        command = command_line(None if argv is None else [__file__, *argv])
        write_measurement(args.write_docs, name, format_table(rows, mock), command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
