#!/usr/bin/env python3
"""The main job, N times in a row: does it succeed every time, and at what cost?

Runs ``fly config/paper_flight.yaml --duration 30`` (the main job shortened to 30 s of formation; give ``--duration
130`` for the whole experiment) ``--runs`` times, optionally while ``--busy`` other processes each keep a core busy (a
plain Python loop), and prints per run: success, the whole flight's CPU (all processes and the recording, in % of one
core, averaged over the flight, from summary.json's ``cpu`` section), the whole command's CPU measured from outside
(fly and every process it started, start-up and report included: getrusage of the waited-for children over the wall
time), the machine's idle share, the late control ticks of the formation phase and the followers' RMS position error;
then the totals. ``--write-docs`` also writes them into their section of docs/measurements.md (``main_job_30s``,
``main_job_30s_busy1``, ``main_job_30s_per_vehicle``, ...: see :func:`section_name`).

    python scripts/bench_main_job.py [--runs 10] [--busy 1] [--layout fleet] [--duration 30] [--out runs/bench_main]
        [--dds udp|shm] [--plots] [--write-docs [PATH]]
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
BUSY_LOOP = "while True: pass"


def one_run(k: int, args: argparse.Namespace) -> dict[str, Any]:
    out = args.out / f"run{k:02d}"
    t = time.monotonic()
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", args.config, "--duration", str(args.duration),
           "--out", str(out), "--layout", args.layout, "--dds", args.dds, *([] if args.plots else ["--no-plots"])]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=args.duration + 300)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.monotonic() - t
    # The whole command from outside: fly and every process it started (each waited for), start-up and report too.
    command_cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    path = out / "summary.json"
    s: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    rows = [*s.get("followers", {}).values(), s.get("leader") or {}]
    ticks = sum(r.get("formation_ticks") or 0 for r in rows)
    late = sum(r.get("formation_late_ticks") or 0 for r in rows)
    rms = [r.get("rms_position_error_m") for r in s.get("followers", {}).values()]
    cpu = s.get("cpu") or {}
    return {
        "ok": proc.returncode == 0 and bool(s.get("ok")), "exit": proc.returncode, "wall_s": wall,
        "cpu_pct": cpu.get("total_pct"), "command_pct": 100.0 * command_cpu_s / wall,
        "idle_pct": cpu.get("machine_idle_pct"), "saturated": cpu.get("saturated"),
        "late": late, "ticks": ticks, "late_pct": 100.0 * late / ticks if ticks else math.nan,
        "rms_m": [x for x in rms if x is not None], "message": s.get("message") or proc.stderr.strip()[-300:],
    }


def section_name(args: argparse.Namespace) -> str:
    """The docs/measurements.md section of this configuration: ``main_job_30s[_per_vehicle][_busyN]``."""
    return (f"main_job_{args.duration:g}s" + ("_per_vehicle" if args.layout == "per-vehicle" else "")
            + (f"_busy{args.busy}" if args.busy else "") + ("_shm" if args.dds == "shm" else "")).replace(".", "_")


def docs_table(results: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """The totals of ``results`` as the Markdown table of docs/measurements.md."""
    cpus = [r["cpu_pct"] for r in results if r["cpu_pct"] is not None]
    idle = [r["idle_pct"] for r in results if r["idle_pct"] is not None]
    late, ticks = sum(r["late"] for r in results), sum(r["ticks"] for r in results)
    per = [[r["rms_m"][i] for r in results if len(r["rms_m"]) > i] for i in range(max(
        (len(r["rms_m"]) for r in results), default=0))]
    rms = ", ".join(f"{100 * min(x):.1f}-{100 * max(x):.1f}" for x in per if x) or "n/a"
    cpu = f"{statistics.median(cpus):.0f} (max {max(cpus):.0f})" if cpus else "n/a"
    whole = [r["command_pct"] for r in results]
    command = f"{statistics.median(whole):.0f} (max {max(whole):.0f})" if whole else "n/a"
    return "\n".join([
        "| layout | busy cores beside it | formation [s] | runs that succeeded | whole-flight CPU, median [% of one "
        "core] | whole command from outside, median [% of one core] | machine idle, median [%] "
        "| late control ticks (formation phase) | follower RMS position error "
        "[cm] (range per follower) |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| {args.layout} | {args.busy} | {args.duration:g} | {sum(r['ok'] for r in results)}/{len(results)} | {cpu} "
        f"| {command} | {f'{statistics.median(idle):.0f}' if idle else 'n/a'} | "
        f"{f'{100.0 * late / ticks:.2f} %' if ticks else 'n/a'} ({late} of {ticks}) | {rms} |",
    ])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--busy", type=int, default=0, help="processes that each keep one core busy meanwhile")
    ap.add_argument("--config", default="config/paper_flight.yaml")
    ap.add_argument("--duration", type=float, default=30.0, help="formation phase [s]")
    ap.add_argument("--layout", default="fleet", choices=("fleet", "per-vehicle"))
    ap.add_argument("--dds", default="udp", choices=("udp", "shm"), help="fly's DDS transport (fly --dds)")
    ap.add_argument("--plots", action="store_true", help="make the plots too, as the README's main job does")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_main")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the totals into their section of docs/measurements.md (or PATH)")
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(args.busy)]
    results = []
    try:
        print(f"main job x {args.runs}: {args.config}, {args.duration:g} s formation, layout {args.layout}, "
              f"{args.busy} busy core(s) beside it")
        print(f"{'run':>3} {'ok':>3} {'CPU %core':>9} {'command':>7} {'idle %':>7} {'late/ticks':>11} {'late %':>7} "
              f"{'RMS m (followers)':>20} {'wall s':>7}")
        for k in range(1, args.runs + 1):
            r = one_run(k, args)
            results.append(r)

            def f(x: Any, fmt: str = "{:.1f}") -> str:
                return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt.format(x)

            print(f"{k:3d} {'yes' if r['ok'] else 'NO':>3} {f(r['cpu_pct']):>9} {f(r['command_pct']):>7} "
                  f"{f(r['idle_pct']):>7} "
                  f"{r['late']:4d}/{r['ticks']:<6d} {f(r['late_pct'], '{:.2f}'):>7} "
                  f"{' '.join(f(x, '{:.3f}') for x in r['rms_m']):>20} {r['wall_s']:7.1f}", flush=True)
            if not r["ok"]:
                print(f"    failed: {r['message']}")
    finally:
        for p in busy:
            p.kill()
            p.wait()
    ok = sum(r["ok"] for r in results)
    cpus = [r["cpu_pct"] for r in results if r["cpu_pct"] is not None]
    late = sum(r["late"] for r in results)
    ticks = sum(r["ticks"] for r in results)
    rms = [x for r in results for x in r["rms_m"]]
    whole = [r["command_pct"] for r in results]
    print(f"successes {ok}/{len(results)}; flight CPU median {statistics.median(cpus) if cpus else math.nan:.1f} % "
          f"of one core (max {max(cpus) if cpus else math.nan:.1f}); whole command median "
          f"{statistics.median(whole) if whole else math.nan:.1f} % of one core; late ticks {late}/{ticks} "
          f"({100.0 * late / ticks if ticks else math.nan:.2f} %); follower RMS max "
          f"{max(rms) if rms else math.nan:.3f} m")
    if args.write_docs:
        sys.path.insert(0, str(ROOT))
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, section_name(args), docs_table(results, args), command_line())
    return 0 if ok == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
