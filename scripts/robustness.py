#!/usr/bin/env python3
"""Robustness of the formation under the paper's arena conditions, and the error budget of those conditions.

    python scripts/robustness.py --out runs/robustness [--duration 30] [--budget] [--sweep] [--write-docs [PATH]]
    python scripts/robustness.py --out runs/robustness --analyse-only --budget --sweep    (re-read the flights)

Every flight is ``fly CONFIG --clock lockstep --no-plots --duration D --conditions C`` (mocks, fleet layout), so each
one is deterministic (the gusts, the noise and the link faults are seeded, the link faults applied on simulated time)
and the machine's load changes how long it takes, not what it measures. From its summary.json, per sensing edge
i -> j: the RMS relative position error ``|p~_ij|`` over the RMS window (``relative_errors``) and the worst inside the
window (``window_max_position_error_m``), and whether a failsafe acted (a vehicle unhealthy, in HOLD or LAND
before its mission ended, or the flight failed).

``--budget``: the arena's conditions one at a time, from ideal (``--conditions ideal``) to each part alone
(``arena:aero``, ``arena:aero,wind`` - the wind acts through the drag -, ``arena:motor``, ``arena:mocap``,
``arena:link``) and all of them (``arena``).
``--sweep``: under the arena's conditions, the mean wind speed (towards the north-east, the gusts as the arena's),
the link's one-way delay (both ways, the arena's jitter and loss on top) and the mass mismatch (the mock's
``mass_scale``: the true mass over the one the controllers assume) one at a time; the gain condition
(docs/control.md section 9) is evaluated for the effective gains ``k_p / mass_scale``, ``k_d / mass_scale`` (a
heavier vehicle gets less acceleration from the same command). Writes ``OUT/robustness.png``.
``--write-docs [PATH]`` writes the tables into the ``arena_budget`` and ``arena_robustness`` sections of
docs/measurements.md and the figure into docs/img/arena_robustness.png.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bpe_quadrotor_ros.config.paths import resolve_config  # noqa: E402
from bpe_quadrotor_ros.config.yaml_loader import load_config  # noqa: E402
from bpe_quadrotor_ros.control.law import gain_condition  # noqa: E402
from bpe_quadrotor_ros.errors import BpeError  # noqa: E402

EDGES = ("2-1", "3-1", "3-2")
ARENA_WIND, ARENA_DELAY = 0.3, 0.003  # [m/s], [s]: the arena's (flight/conditions.py; its wind is 0.297 m/s)
WIND_SPEEDS = (0.0, ARENA_WIND, 1.0, 2.0, 3.0)  # [m/s] mean
LINK_DELAYS = (ARENA_DELAY, 0.05, 0.1, 0.2, 0.3)  # [s] one way
MASS_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2, 1.3)  # 1.0 is the arena's
BUDGET = (("ideal", "ideal"), ("aero", "arena:aero"), ("aero + wind", "arena:aero,wind"), ("motor", "arena:motor"),
          ("mocap", "arena:mocap"), ("link", "arena:link"), ("arena (all)", "arena"))
# The paper's Fig. 11 as read off the published figure: relative position errors of roughly 10-30 cm once converged.
PAPER_BAND_M = (0.10, 0.30)


@dataclass(frozen=True)
class Flight:
    """One flight: its folder name, label, axis value and the fly arguments beyond the common ones."""

    name: str
    label: str
    conditions: str
    extra: tuple[str, ...] = ()
    axis: str = ""
    value: float = math.nan


def budget_flights() -> list[Flight]:
    return [Flight(f"budget_{c.replace(':', '_').replace(',', '+')}", label, c) for label, c in BUDGET]


def sweep_flights() -> list[Flight]:
    """The sweep; its arena points (the arena's own wind, delay and mass) fly the arena as it is."""
    out = []
    for w in WIND_SPEEDS:
        v = round(w / math.sqrt(2.0), 4)
        extra = () if w == ARENA_WIND else ("--mock-param", f"all:wind_velocity=[{v}, {v}, 0.0]")
        out.append(Flight(f"wind_{w:g}", f"wind {w:g} m/s", "arena", extra, "wind", w))
    for d in LINK_DELAYS:
        extra = () if d == ARENA_DELAY else ("--mavlink-fault", f"delay_s={d:g}")
        out.append(Flight(f"delay_{d:g}", f"delay {d * 1e3:g} ms", "arena", extra, "delay", d))
    for m in MASS_SCALES:
        extra = () if m == 1.0 else ("--mock-param", f"all:mass_scale={m:g}")
        out.append(Flight(f"mass_{m:g}", f"mass x{m:g}", "arena", extra, "mass", m))
    return out


def fly(config: Path, f: Flight, out: Path, duration: float) -> tuple[int, float]:
    """Fly ``f`` into ``out``; (exit code, wall time [s])."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", str(config), "--duration", f"{duration:g}",
           "--clock", "lockstep", "--no-plots", "--conditions", f.conditions, "--out", str(out), *f.extra]
    t = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    (out / "fly_console.txt").write_text(" ".join(cmd) + "\n" + proc.stdout + proc.stderr)
    return proc.returncode, time.monotonic() - t


SAFE_LINE = re.compile(r"\[(?:leader|follower)_(\d+)\]: \w+ -> (SAFE_\w+): (.*)$")


def failsafe(summary: dict[str, Any], log: Path | None = None) -> str:
    """'' when no failsafe acted, else what acted first (vehicle, time, phase or mode) and, from the controllers'
    ``log``, why (the first ``-> SAFE_*`` transition)."""
    if not summary:
        return "no summary"
    why = ""
    if log is not None and log.exists():
        for line in log.read_text(errors="replace").splitlines():
            m = SAFE_LINE.search(line)
            if m:
                why = f": {m.group(3).strip()}"
                break
    events = []
    for k, entry in {**(summary.get("followers") or {}), "1": summary.get("leader") or {}}.items():
        for e in entry.get("health_events") or []:
            t = float(e.get("t_s", 0.0))
            if t <= 0.0 or t >= float(summary.get("duration_s", math.inf)):
                continue
            if not e.get("healthy", True) or e.get("mode") in ("HOLD", "LAND", "RTL") or "SAFE" in str(e.get("phase")):
                events.append((t, f"v{k} {e.get('phase')}/{e.get('mode')} at t0 + {t:.1f} s"))
    if events:
        return min(events)[1] + why
    if not summary.get("ok", False):
        return "flight failed: " + str(summary.get("message", ""))[:60]
    return ""


def figures(folder: Path) -> dict[str, Any]:
    """One flight's row from ``folder/summary.json``."""
    path = folder / "summary.json"
    s = json.loads(path.read_text()) if path.exists() else {}
    rel = s.get("relative_errors") or {}
    row: dict[str, Any] = {"ok": bool(s.get("ok")), "failsafe": failsafe(s, folder / "logs" / "formation.log")}
    for e in EDGES:
        r = rel.get(e) or {}
        row[e] = {"rms": r.get("rms_position_error_m"), "worst": r.get("window_max_position_error_m")}
    rms = [row[e]["rms"] for e in EDGES if row[e]["rms"] is not None]
    row["rms_mean"] = sum(rms) / len(rms) if rms else None
    worst = [row[e]["worst"] for e in EDGES if row[e]["worst"] is not None]
    row["worst"] = max(worst) if worst else None
    row["lowest_m"] = lowest_follower_altitude(folder, s)
    return row


def lowest_follower_altitude(folder: Path, summary: dict[str, Any]) -> float | None:
    """The lowest altitude [m] a follower reached inside the RMS window (motion capture of ``folder/flight.mcap``): 0
    means it sat on the floor. None without a recording."""
    path = folder / "flight.mcap"
    if not path.exists() or not summary:
        return None
    from bpe_quadrotor_ros.flight.report import read_recording

    rec = read_recording(path, node_time=summary.get("clock") == "lockstep")
    if rec.t0 is None:
        return None
    start, end = rec.t0 + float(summary.get("rms_window_start_s", 0.0)), rec.t0 + float(summary["duration_s"])
    lows = []
    for k, track in rec.tracks.items():
        if str(k) in (summary.get("followers") or {}):
            inside = (track.t >= start) & (track.t <= end)
            if inside.any():
                lows.append(float(-track.p[inside, 2].max()))
    return max(min(lows), 0.0) if lows else None


def _cm(x: Any) -> str:
    return "n/a" if x is None else f"{100.0 * x:.1f}"


def budget_table(rows: dict[str, dict[str, Any]], flights: list[Flight]) -> str:
    ideal = rows[flights[0].name]["rms_mean"]
    lines = ["| conditions | RMS \\|p~_21\\| [cm] | RMS \\|p~_31\\| [cm] | RMS \\|p~_32\\| [cm] | mean [cm] | "
             "x ideal | added in quadrature [cm] | worst in window [cm] | failsafe |", "|---|" + "---|" * 8]
    for f in flights:
        r = rows[f.name]
        m = r["rms_mean"]
        ratio = f"{m / ideal:.1f}" if m is not None and ideal else "n/a"
        added = _cm(math.sqrt(max(m * m - ideal * ideal, 0.0))) if m is not None and ideal is not None else "n/a"
        lines.append(f"| {f.label} (`{f.conditions}`) | " + " | ".join(_cm(r[e]["rms"]) for e in EDGES)
                     + f" | {_cm(m)} | {ratio} | {added} | {_cm(r['worst'])} | {r['failsafe'] or 'none'} |")
    return "\n".join(lines)


def gain_note(cfg: Any, mass_scale: float) -> str:
    """Whether the gain condition holds for every follower at the effective gains of ``mass_scale``."""
    bad = []
    for a in cfg.agents:
        if a.role != "follower":
            continue
        ok, _bound = gain_condition(a.gains.kp / mass_scale, a.gains.kd / mass_scale, len(a.neighbours))
        if not ok:
            bad.append(str(a.id))
    return "holds" if not bad else f"followers {', '.join(bad)}"


def sweep_table(rows: dict[str, dict[str, Any]], flights: list[Flight], cfg: Any) -> str:
    lines = ["| arena, with | RMS \\|p~_21\\| [cm] | RMS \\|p~_31\\| [cm] | RMS \\|p~_32\\| [cm] | mean [cm] | "
             "worst in window [cm] | lowest follower altitude [m] | gain condition (violated for) | failsafe |",
             "|---|" + "---|" * 8]
    for f in flights:
        r = rows[f.name]
        gain = gain_note(cfg, f.value if f.axis == "mass" else 1.0)
        low = "n/a" if r.get("lowest_m") is None else f"{r['lowest_m']:.2f}"
        lines.append(f"| {f.label} | " + " | ".join(_cm(r[e]["rms"]) for e in EDGES)
                     + f" | {_cm(r['rms_mean'])} | {_cm(r['worst'])} | {low} | {gain} | {r['failsafe'] or 'none'} |")
    return "\n".join(lines)


def mass_threshold(cfg: Any) -> dict[int, float | None]:
    """Per follower, the smallest mass_scale from which the gain condition holds at the effective gains (None: not
    below 10)."""
    out: dict[int, float | None] = {}
    for a in cfg.agents:
        if a.role != "follower":
            continue
        found = None
        for i in range(50, 1000):
            ms = i / 100.0
            if gain_condition(a.gains.kp / ms, a.gains.kd / ms, len(a.neighbours))[0]:
                found = ms
                break
        out[int(a.id)] = found
    return out


def plot(rows: dict[str, dict[str, Any]], flights: list[Flight], cfg: Any, path: Path, duration: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_spec = (("wind", "mean wind speed [m/s]", 1.0, "arena: 0.3 m/s"),
                 ("delay", "link delay, one way [ms]", 1e3, "arena: 3 ms + 0-12 ms jitter"),
                 ("mass", "true mass / assumed mass", 1.0, "arena: 1.0"))
    fig, axs = plt.subplots(1, 3, figsize=(14, 4.4), sharey=True)
    colors = {"2-1": "tab:blue", "3-1": "tab:orange", "3-2": "tab:green"}
    top = 0.0
    for ax, (axis, xlabel, scale, note) in zip(axs, axes_spec, strict=True):
        fs = [f for f in flights if f.axis == axis]
        x = [f.value * scale for f in fs]
        ax.axhspan(PAPER_BAND_M[0] * 100, PAPER_BAND_M[1] * 100, color="0.88", zorder=0,
                   label="paper's Fig. 11, converged (read off)")
        for e in EDGES:
            y = [rows[f.name][e]["rms"] for f in fs]
            w = [rows[f.name][e]["worst"] for f in fs]
            ax.plot(x, [100 * v if v is not None else math.nan for v in y], "o-", color=colors[e],
                    label=f"RMS |p~_{e.replace('-', '')}|")
            ax.plot(x, [100 * v if v is not None else math.nan for v in w], "^:", color=colors[e], alpha=0.6,
                    label=f"worst |p~_{e.replace('-', '')}| in window")
            top = max([top, *[100 * v for v in w if v is not None]])
        for f, xv in zip(fs, x, strict=True):
            r = rows[f.name]
            mark = "failsafe" if r["failsafe"] else "on the floor" if r.get("lowest_m") == 0.0 else ""
            if mark:
                ax.axvline(xv, color="tab:red" if r["failsafe"] else "tab:purple", lw=6, alpha=0.2)
                ax.text(xv, 0.03, mark, color="tab:red" if r["failsafe"] else "tab:purple", rotation=90,
                        va="bottom", ha="center", transform=ax.get_xaxis_transform(), fontsize=8)
        if axis == "mass":
            thr = mass_threshold(cfg)
            text = "; ".join(f"follower {k}: from x{v:g}" if v else f"follower {k}: never below x10"
                             for k, v in thr.items())
            ax.text(0.02, 0.97, "gain condition at k_p/m, k_d/m: violated\nover this range (" + text + ")",
                    transform=ax.transAxes, va="top", fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_title(f"{axis}  ({note})", fontsize=10)
        ax.grid(True, alpha=0.3)
    axs[0].set_ylabel("relative position error [cm] (log)")
    axs[0].set_yscale("log")
    axs[0].set_ylim(3.0, max(100.0, 1.5 * top))
    handles, labels = axs[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=7, frameon=False)
    fig.suptitle(f"{cfg.name} under the arena conditions (lockstep, formation {duration:g} s, RMS window from "
                 f"t0 + {cfg.mission.rms_window_start_s:g} s): one parameter varied at a time", fontsize=11)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--config", default="paper_flight", help="experiment (name or path; default paper_flight)")
    ap.add_argument("--out", type=Path, required=True, help="output folder, one subfolder per flight")
    ap.add_argument("--duration", type=float, default=30.0, help="formation phase per flight [s] (default 30)")
    ap.add_argument("--budget", action="store_true", help="fly the error budget (one condition at a time)")
    ap.add_argument("--sweep", action="store_true", help="fly the robustness sweep (wind, delay, mass)")
    ap.add_argument("--analyse-only", action="store_true", help="read the flights in OUT, fly none")
    ap.add_argument("--write-docs", type=Path, nargs="?", default=None, metavar="PATH",
                    const=ROOT / "docs" / "measurements.md",
                    help="write the tables into docs/measurements.md (or PATH) and the figure into docs/img/")
    args = ap.parse_args(argv)
    if not (args.budget or args.sweep):
        args.budget = args.sweep = True
    try:
        config = resolve_config(args.config).resolve()
        cfg = load_config(config)
    except BpeError as exc:
        print(f"robustness: error: {exc}", file=sys.stderr)
        return 2
    if not args.duration > float(cfg.mission.rms_window_start_s):
        print("robustness: error: --duration must exceed the RMS window start "
              f"({cfg.mission.rms_window_start_s:g} s)", file=sys.stderr)
        return 2
    plan = (budget_flights() if args.budget else []) + (sweep_flights() if args.sweep else [])
    # The arena flight of the budget and the sweep's arena points (wind 0.3, delay 3 ms, mass 1.0) are the same flight.
    if not args.analyse_only:
        done: dict[tuple[str, tuple[str, ...]], str] = {}
        for f in plan:
            key = (f.conditions, f.extra)
            target = args.out / f.name
            if key in done:
                shutil.rmtree(target, ignore_errors=True)
                shutil.copytree(args.out / done[key], target)
                print(f"robustness: {f.name}: the same flight as {done[key]}", file=sys.stderr, flush=True)
                continue
            rc, wall = fly(config, f, target, args.duration)
            done[key] = f.name
            print(f"robustness: {f.name}: exit {rc}, {wall:.0f} s", file=sys.stderr, flush=True)
    rows = {f.name: figures(args.out / f.name) for f in plan}
    (args.out / "robustness.json").write_text(json.dumps(rows, indent=2) + "\n")
    head = (f"{cfg.name}, lockstep, formation {args.duration:g} s, RMS window from t0 + "
            f"{cfg.mission.rms_window_start_s:g} s, relative position errors per sensing edge:\n")
    tables = {}
    if args.budget:
        tables["arena_budget"] = budget_table(rows, budget_flights())
        print(head + "\nError budget (one condition at a time):\n\n" + tables["arena_budget"] + "\n")
    if args.sweep:
        tables["arena_robustness"] = sweep_table(rows, sweep_flights(), cfg)
        print(head + "\nRobustness (arena, one parameter varied):\n\n" + tables["arena_robustness"] + "\n")
        plot(rows, sweep_flights(), cfg, args.out / "robustness.png", args.duration)
        print(f"robustness: wrote {args.out / 'robustness.png'}")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        command = command_line(None if argv is None else [__file__, *argv])
        for name, table in tables.items():
            write_measurement(args.write_docs, name, table, command)
        if args.sweep:
            img = args.write_docs.parent / "img" / "arena_robustness.png"
            shutil.copyfile(args.out / "robustness.png", img)
            print(f"robustness: wrote {img}")
    return 0 if all(r["ok"] for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
