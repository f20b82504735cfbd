#!/usr/bin/env python3
"""Largest formation this machine flies in real time: n vehicles on mock vehicles, short flights.

For each n (default 3, 6, 9, 12, 15) a config is generated: the leader hovers at the centre, the followers turn
on a circle around it (a rotating rigid shape, so every desired bearing varies: BPE) at 0.2 rad/s, no faster than
1.5 m/s on the circle; follower 2 senses {1}, follower i > 2 senses {1, max(2, i - m)} with m = round((n - 1) / 6):
a neighbour about 60 degrees back on the circle, so that each triangle (leader, neighbour, follower) is well
conditioned and the chains are at most about six deep. (A chain {1, i - 1} of nearly tangent bearings converges
ever more slowly along the circle: at 24 vehicles its tail was still a metre off after 20 s, and at 100, on a 28 m
circle at 5.7 m/s, it left the geofence.) The formation flies with ``fly`` (``--layout``, default the fleet layout: one
mock_fleet and one formation process) for ``--duration`` s at ``--mocap-hz`` motion capture (default 100 Hz), and
the run counts as real time when every controller finished its mission, no vehicle had a staleness fault in the
formation phase, and under 0.5 % of the formation-phase control ticks were late (a tick starting more than half a
period, 15 ms, after it was due). It stops at the first n that fails. Whether the followers' RMS error was within
the experiment's bound (fly's verdict) is printed beside: the circle's chain converges more slowly the longer it is,
which says nothing of the machine.

    python scripts/bench_formation.py [--sizes 3 6 9 12] [--duration 10] [--layout fleet] [--out runs/bench_formation]
        [--write-docs [PATH]]

Also prints, per n, the whole flight's CPU (all processes and the recording, % of one core, from summary.json)
and per vehicle, the 33 Hz timer's period error (p50/p99) and the age of the newest neighbour pose when a
setpoint leaves (median/p99), from the flight's recording. ``--write-docs [PATH]`` also writes the table into its
section of docs/measurements.md (``formation_size``; ``formation_size_per_vehicle`` for that layout). The figures
of every flight go to ``<out>/bench_formation.json`` (scripts/plot_speed.py draws them).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
MAX_SPEED_MPS = 1.5  # the followers' speed on the circle at most (large circles turn more slowly)
LATE_LIMIT = 0.005  # a run is real time with fewer late control ticks than this fraction


def formation_config(n: int, duration_s: float, mocap_hz: float = 100.0) -> dict[str, Any]:
    """Experiment dict for n agents (see the module docstring); NED metres."""
    radius = max(1.0, 0.9 * (n - 1) / (2.0 * math.pi) * 2.0)  # followers >= ~0.9 m apart on the circle
    altitude = -1.5
    agents: list[dict[str, Any]] = [{"id": 1, "role": "leader", "gains": {"kp": 2.0, "kd": 3.0, "ko": 0.0}}]
    traj: dict[int, Any] = {1: {"type": "static", "point": [0.0, 0.0, altitude]}}
    back = max(1, round((n - 1) / 6))  # the neighbour about 60 degrees back on the circle
    rate = min(0.2, MAX_SPEED_MPS / radius)
    for i in range(2, n + 1):
        agents.append({"id": i, "role": "follower", "neighbours": [1] if i == 2 else [1, max(2, i - back)]})
        traj[i] = {"type": "rotation", "axis": [0.0, 0.0, 1.0], "rate": rate, "radius": radius,
                   "phase": 2.0 * math.pi * (i - 2) / (n - 1), "center": [0.0, 0.0, altitude]}
    box = radius + 1.5
    return {
        "name": f"bench_{n}",
        "description": f"benchmark: {n} vehicles, leader hovering, followers on a turning circle",
        "defaults": {
            "gains": {"kp": 3.0, "kd": 3.0, "n": 5.0, "ko": 0.4, "k_yaw": 1.0},
            "vehicle": {"mass": 0.410, "thrust_curve": {"type": "arctan", "a": 12.38808, "b": 0.01430,
                                                        "c": -0.54490, "d": 6.22994}},
        },
        "agents": agents,
        "collision": {"r": 0.10, "eps1": 0.5, "eps2": 0.1},
        "limits": {"max_accel": 19.62, "max_tilt_deg": 45.0},
        "rates": {"control_hz": 33.0, "mocap_hz": float(mocap_hz)},
        "safety": {"staleness_s": 0.3, "geofence_min": [-box, -box, -3.0], "geofence_max": [box, box, 0.5],
                   "hold_before_land_s": 2.0},
        "mission": {"duration_s": float(duration_s), "start_tolerance_m": 0.3,
                    "rms_window_start_s": 3.0},
        "trajectory": {"agents": traj},
    }


def _stale_in_formation(row: dict[str, Any]) -> bool:
    return any(e.get("t_s", -1.0) >= 0.0 and any("stale" in f for f in e.get("faults", []))
               for e in row.get("health_events", []))


def fly(n: int, duration_s: float, out: Path, mocap_hz: float, layout: str, processes: int = 1) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    cfg = out / f"bench_{n}.yaml"
    cfg.write_text(f"# bench_{n}.yaml - generated by scripts/bench_formation.py\n"
                   + yaml.safe_dump(formation_config(n, duration_s, mocap_hz), sort_keys=False))
    t = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", str(cfg), "--duration", str(duration_s),
         "--out", str(out / f"n{n}"), "--no-plots", "--layout", layout,
         *(["--formation-processes", str(min(processes, n))] if processes > 1 else [])],
        cwd=ROOT, capture_output=True, text=True, timeout=duration_s + 240,
    )
    wall = time.monotonic() - t
    summary_path = out / f"n{n}" / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    rows = [*summary.get("followers", {}).values(), summary.get("leader") or {}]
    ticks = sum(r.get("formation_ticks") or 0 for r in rows)
    late = sum(r.get("formation_late_ticks") or 0 for r in rows)
    cpu = summary.get("cpu") or {}
    # Missions completed is summary.json's ok; fly's exit code also carries the error bound (its verdict), which
    # is the benchmark circle's convergence, not the machine's speed: shown beside it.
    verdict = summary.get("verdict") or {}
    rms = [f.get("rms_position_error_m") for f in summary.get("followers", {}).values()]
    return {"n": n, "ok": bool(summary.get("ok")) and proc.returncode in (0, 1), "exit": proc.returncode,
            "within_bound": bool(verdict.get("ok")),
            "rms_max_m": max((x for x in rms if x is not None), default=None),
            "stale": any(_stale_in_formation(r) for r in rows), "cpu_pct": cpu.get("total_pct"),
            "saturated": cpu.get("saturated"),
            "ticks": ticks, "late": late, "late_fraction": late / ticks if ticks else math.nan, "wall_s": wall,
            "timing": summary.get("timing", {}), "message": summary.get("message", proc.stderr[-300:]),
            "formation_processes": min(processes, n)}


def docs_table(rows: list[tuple[dict[str, Any], bool]]) -> str:
    """The flights ``(figures of fly(), real time)`` as the Markdown table of docs/measurements.md."""
    def ms(d: dict[str, Any], a: str, b: str) -> str:
        return " / ".join("n/a" if d.get(k) is None else f"{d[k]:.1f}" for k in (a, b))

    lines = ["| vehicles | missions completed | late control ticks (formation phase) | staleness fault | whole-flight "
             "CPU [% of one core] | per vehicle | timer period error p50 / p99 [ms] | neighbour pose age median / "
             "p99 [ms] | follower RMS, max [cm] (within the bound) | real time |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r, real_time in rows:
        cpu = r["cpu_pct"]
        per = "n/a" if cpu is None else f"{cpu / r['n']:.1f}"
        bound = "yes" if r.get("within_bound") else "no"
        rms = "n/a" if r.get("rms_max_m") is None else f"{100 * r['rms_max_m']:.1f} ({bound})"
        lines.append(
            f"| {r['n']} | {'yes' if r['ok'] else 'no'} | {r['late']} of {r['ticks']} "
            f"({100 * r['late_fraction']:.2f} %) | {'yes' if r['stale'] else 'no'} | "
            f"{'n/a' if cpu is None else f'{cpu:.0f}'} | {per} | "
            f"{ms(r['timing'].get('period_error_ms', {}), 'p50', 'p99')} | "
            f"{ms(r['timing'].get('neighbour_pose_age_ms', {}), 'median', 'p99')} | {rms} | "
            f"{'yes' if real_time else 'no'} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 6, 9, 12, 15])
    ap.add_argument("--duration", type=float, default=10.0, help="formation phase per flight [s]")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_formation")
    ap.add_argument("--mocap-hz", type=float, default=100.0, help="motion-capture rate of the mocks [Hz]")
    ap.add_argument("--layout", default="fleet", choices=("fleet", "per-vehicle"))
    ap.add_argument("--formation-processes", type=int, default=1, metavar="K",
                    help="fleet layout: the controllers in K formation processes (fly --formation-processes)")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the table into its section of docs/measurements.md (or PATH)")
    args = ap.parse_args()
    if args.formation_processes > 1 and args.layout != "fleet":
        ap.error("--formation-processes: only the fleet layout hosts controllers in formation processes")
    flown: list[tuple[dict[str, Any], bool]] = []
    best: tuple[int, float | None] | None = None
    print(f"layout {args.layout}, motion capture {args.mocap_hz:g} Hz, formation {args.duration:g} s, "
          f"{args.formation_processes} formation process(es)")
    print(f"{'n':>3} {'ok':>3} {'late/ticks':>12} {'late %':>7} {'stale':>5} {'CPU %core':>9} {'/vehicle':>8} "
          f"{'period err p50/p99 ms':>22} {'pose age med/p99 ms':>20} {'wall s':>7} {'RMS max m':>9}")
    for n in args.sizes:
        r = fly(n, args.duration, args.out, args.mocap_hz, args.layout, args.formation_processes)
        pe = r["timing"].get("period_error_ms", {})
        age = r["timing"].get("neighbour_pose_age_ms", {})

        def f(x: Any) -> str:
            return "  n/a" if x is None else f"{x:5.2f}"

        real_time = r["ok"] and r["ticks"] > 0 and r["late_fraction"] < LATE_LIMIT and not r["stale"]
        flown.append((r, real_time))
        cpu = r["cpu_pct"]
        print(f"{n:3d} {'yes' if r['ok'] else 'no':>3} {r['late']:5d}/{r['ticks']:<6d} "
              f"{100 * r['late_fraction']:6.2f}% {'yes' if r['stale'] else 'no':>5} "
              f"{'n/a' if cpu is None else f'{cpu:.1f}':>9} {'n/a' if cpu is None else f'{cpu / n:.1f}':>8} "
              f"{f(pe.get('p50')):>10} / {f(pe.get('p99')):<9} "
              f"{f(age.get('median')):>8} / {f(age.get('p99')):<9} {r['wall_s']:7.1f} "
              f"{f(r.get('rms_max_m')):>9}" + ("" if r.get("within_bound") else " (over the bound)"), flush=True)
        if not real_time:
            print(f"    n = {n} is not real time: {r['message']}" + (" (staleness fault)" if r["stale"] else ""))
            break
        best = n, cpu
    if best is None:
        print("largest formation in real time: none")
    else:
        n_best, cpu_best = best
        per = "n/a" if cpu_best is None else f"{cpu_best / n_best:.1f} % of one core per vehicle"
        print(f"largest formation in real time (< {100 * LATE_LIMIT:g} % late ticks, no staleness fault, missions "
              "completed): "
              f"{n_best} vehicles ({per})")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_formation.json").write_text(json.dumps(
        [{**r, "real_time": real_time} for r, real_time in flown], indent=2, default=str) + "\n")
    if args.write_docs:
        sys.path.insert(0, str(ROOT))
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        name = "formation_size" + ("_per_vehicle" if args.layout == "per-vehicle" else "") + (
            f"_x{args.formation_processes}" if args.formation_processes > 1 else "")
        write_measurement(args.write_docs, name, docs_table(flown), command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
