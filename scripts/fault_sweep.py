#!/usr/bin/env python3
"""Fault sweep: the formation flown under MAVLink packet loss, added MAVLink delay, motion-capture latency and
motion-capture dropout, one fault at a time, one flight at a time; the formation error and the safety outcome of
each flight, as a table (Markdown) and a figure.

    scripts/fault_sweep.py --out runs/fault_sweep [--duration 15] [--domain-id 98] [--port-offset 6000]
                           [--axes loss,delay,latency,dropout] [--figure docs/img/fault_sweep.png]
    scripts/fault_sweep.py --out runs/fault_sweep --analyse-only      (re-read the flights, redraw)
    scripts/fault_sweep.py --out runs/fault_sweep --write-docs        (also: the table into docs/measurements.md)

Each flight is ``scripts/fly config/paper_flight.yaml --duration D`` (fleet layout, mocks), with
``--mavlink-fault loss=P`` / ``delay=S`` (both directions, through the fault relay, flight/relay.py) or
``--mock-param all:mocap_latency_s=S`` / ``all:mocap_dropout=P``. Per flight:

* outcome: ``flew`` (every vehicle flew the whole formation phase and landed as planned), ``held`` (a vehicle
  left the formation for HOLD - the node's SAFE_HOLD or a PX4 failsafe - and none landed before the phase's end),
  ``landed`` (a vehicle landed, or was landed by land-all, before the end; or the formation never started);
* formation error: RMS over the followers of |p_i - p_i*| while each flew FORMATION, from ``SETTLE_S`` after t0
  (the start transient) [m]; empty when no follower flew that window;
* PX4 offboard-loss failsafes (the mock's log): a vehicle found in OFFBOARD without a stream;
* crashes: a traceback in any log, or a process exit code other than 0 (1 for a controller on the safe path).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SETTLE_S = 5.0  # [s] after t0: the start transient is left out of the error
AXES: dict[str, tuple[str, str, list[float]]] = {
    # name: (label, unit, values)
    "loss": ("MAVLink packet loss, each direction", "%", [0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3]),
    "delay": ("MAVLink added delay, each direction", "ms", [0.0, 0.025, 0.05, 0.075, 0.1, 0.2]),
    "latency": ("motion-capture latency", "ms", [0.0, 0.025, 0.05, 0.075, 0.1, 0.2, 0.3]),
    "dropout": ("motion-capture dropout", "%", [0.0, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]),
}
FAULT_PHASES = ("SAFE_HOLD", "EXTERNAL")
END_PHASES = ("LANDING", "FAILED", "DONE")


def fly_args(axis: str, value: float) -> list[str]:
    """The fault's scripts/fly options."""
    if value == 0.0:
        return []
    if axis == "loss":
        return ["--mavlink-fault", f"loss={value:g}"]
    if axis == "delay":
        return ["--mavlink-fault", f"delay_s={value:g}"]
    if axis == "latency":
        return ["--mock-param", f"all:mocap_latency_s={value:g}"]
    if axis == "dropout":
        return ["--mock-param", f"all:mocap_dropout={value:g}"]
    raise ValueError(axis)


def run_flight(out: Path, axis: str, value: float, args: argparse.Namespace) -> None:
    """One flight, with its console in ``out/console.txt``."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "config/paper_flight.yaml",
           "--duration", f"{args.duration:g}", "--out", str(out), "--domain-id", str(args.domain_id),
           "--port-offset", str(args.port_offset), "--no-plots", "--mavlink-fault-seed", str(args.seed),
           "--mock-param", f"all:seed={args.seed}", *fly_args(axis, value)]
    t = time.monotonic()
    with open(out / "console.txt", "w") as console:
        rc = subprocess.call(cmd, cwd=ROOT, stdout=console, stderr=subprocess.STDOUT)
    print(f"  {axis}={value:g}: fly exit {rc} in {time.monotonic() - t:.0f} s", flush=True)


def analyse(out: Path, axis: str, value: float, duration_s: float) -> dict[str, Any]:
    """Outcome, error, failsafes and crashes of one flight folder."""
    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config
    from bpe_quadrotor_ros.flight.report import read_recording

    row: dict[str, Any] = {"axis": axis, "value": value, "folder": str(out)}
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    logs = {p.name: p.read_text(errors="replace") for p in (out / "logs").glob("*.log")}
    procs = summary.get("processes", [])
    row["exit_codes"] = {q["name"]: q.get("exit_code") for q in procs}
    row["crashed"] = sorted(n for n, t in logs.items() if "Traceback" in t) + sorted(
        q["name"] for q in procs if q.get("exit_code") not in ((0, 1) if q.get("kind") == "controller" else (0,)))
    mock_log = logs.get("mock_fleet.log", "")
    row["px4_failsafes"] = len(re.findall(r"failsafe: offboard signal lost", mock_log))
    last_mode: dict[int, str] = {}
    for k, mode in re.findall(r"vehicle (\d+): mode (\w+)", mock_log):
        last_mode[int(k)] = mode
    disarmed = {int(k) for k in re.findall(r"vehicle (\d+): disarmed", mock_log)}
    row["left_in_offboard"] = sorted(k for k, m in last_mode.items() if m == "OFFBOARD")
    row["not_disarmed"] = sorted(k for k in (1, 2, 3) if k not in disarmed)
    cfg = load_config(resolve_config("paper_flight"))
    rec = read_recording(out / "flight.mcap")
    t0 = rec.t0
    outcome = "flew"
    first_fault: tuple[float, int, str] | None = None
    if t0 is None:
        outcome = "landed"
    else:
        for k, states in rec.states.items():
            for t, s in states:
                rel = t - t0
                phase = str(s.get("phase"))
                if rel < duration_s - 0.3 and (phase in FAULT_PHASES or phase in ("LANDING", "FAILED")):
                    if first_fault is None or rel < first_fault[0]:
                        first_fault = (rel, k, f"{phase}: {', '.join(s.get('faults') or []) or s.get('mode')}")
                    if phase in ("LANDING", "FAILED"):
                        outcome = "landed"
                    elif outcome == "flew":
                        outcome = "held"
    row["outcome"] = outcome
    row["first_fault"] = None if first_fault is None else {"t_s": round(first_fault[0], 2), "vehicle": first_fault[1],
                                                            "what": first_fault[2]}
    errs: dict[str, float | None] = {}
    sq: list[float] = []
    for k in (2, 3):
        track = rec.tracks.get(k)
        states = rec.states.get(k, [])
        if t0 is None or track is None or not track.t.size:
            errs[str(k)] = None
            continue
        ts = [t for t, s in states]
        ph = [str(s.get("phase")) for _, s in states]
        idx = np.searchsorted(np.array(ts), track.t, side="right") - 1
        flying = np.array([i >= 0 and ph[i] == "FORMATION" for i in idx])
        sel = flying & (track.t >= t0 + SETTLE_S) & (track.t <= t0 + duration_s)
        if not sel.any():
            errs[str(k)] = None
            continue
        p_star = cfg.trajectory.sample_many(track.t[sel] - t0)[0][:, k - 1, :]
        e = np.linalg.norm(track.p[sel] - p_star, axis=1)
        errs[str(k)] = float(np.sqrt(np.mean(e**2)))
        sq += list(e**2)
    row["rms_error_m"] = errs
    row["rms_error_all_m"] = float(np.sqrt(np.mean(sq))) if sq else None
    return row


def table(rows: list[dict[str, Any]]) -> str:
    """The sweep's table (Markdown), as in docs/measurements.md."""
    lines = ["| fault | value | outcome | formation RMS error f2 / f3 [cm] | first fault (t - t0, vehicle, what) | "
             "PX4 failsafes | crashes |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        label, unit, _ = AXES[r["axis"]]
        v = r["value"] * (100 if unit == "%" else 1000)
        e = r["rms_error_m"]
        err = " / ".join("-" if e.get(k) is None else f"{100 * e[k]:.1f}" for k in ("2", "3"))
        ff = r["first_fault"]
        first = "-" if ff is None else f"{ff['t_s']:+.1f} s, v{ff['vehicle']}, {ff['what']}"
        crashed = ", ".join(r["crashed"]) or "none"
        lines.append(f"| {label} | {v:g} {unit} | {r['outcome']} | {err} | {first} | {r['px4_failsafes']} | "
                     f"{crashed} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path, duration_s: float) -> None:
    """Formation error and outcome against each fault, one panel per axis (a small PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    axes_present = [a for a in AXES if any(r["axis"] == a for r in rows)]
    fig = Figure(figsize=(2.6 * len(axes_present), 2.6), dpi=90)
    FigureCanvasAgg(fig)
    style = {"flew": ("o", "tab:green"), "held": ("s", "tab:orange"), "landed": ("X", "tab:red")}
    for i, a in enumerate(axes_present):
        ax = fig.add_subplot(1, len(axes_present), i + 1)
        label, unit, _ = AXES[a]
        scale = 100 if unit == "%" else 1000
        rs = sorted((r for r in rows if r["axis"] == a), key=lambda r: r["value"])
        xs = [r["value"] * scale for r in rs]
        floor = 0.5  # [cm] where a follower without a formation window to measure is drawn (log axis)
        for k, ls, size in (("2", ":", 22), ("3", "-", 40)):
            ys = [r["rms_error_m"].get(k) for r in rs]
            ax.plot([x for x, y in zip(xs, ys, strict=True) if y is not None],
                    [100 * y for y in ys if y is not None], color="0.5", lw=1, ls=ls, zorder=1)
            for x, y, r in zip(xs, ys, rs, strict=True):
                m, c = style[r["outcome"]]
                ax.scatter([x], [100 * y if y is not None else floor], marker=m, color=c, s=size, zorder=2,
                           edgecolors="k" if y is None else "none")
        ax.set_yscale("log")
        ax.set_ylim(floor * 0.7, 300.0)
        ax.set_xlabel(f"{label} [{unit}]", fontsize=7)
        ax.tick_params(labelsize=7)
        if i == 0:
            ax.set_ylabel("follower RMS error [cm]", fontsize=7)
        ax.grid(alpha=0.3)
    handles = [fig.axes[0].scatter([], [], marker=m, color=c, label=n) for n, (m, c) in style.items()]
    handles += [fig.axes[0].plot([], [], color="0.5", ls=ls, label=f"follower {k}")[0]
                for k, ls in (("2", ":"), ("3", "-"))]
    fig.legend(handles=handles, loc="upper center", ncol=5, fontsize=7, frameon=False)
    fig.text(0.99, 0.01, f"paper_flight, {duration_s:g} s formation; error while in FORMATION from t0+{SETTLE_S:g} s "
             "(at 0.5 cm with a black edge: no window to measure)", ha="right", fontsize=6, color="0.4")
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.22, top=0.86, wspace=0.35)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--duration", type=float, default=15.0, help="formation phase of each flight [s]")
    p.add_argument("--domain-id", type=int, default=98)
    p.add_argument("--port-offset", type=int, default=6000)
    p.add_argument("--seed", type=int, default=0, help="fault relay and mocap seed")
    p.add_argument("--axes", default="loss,delay,latency,dropout")
    p.add_argument("--figure", type=Path, default=ROOT / "docs" / "img" / "fault_sweep.png")
    p.add_argument("--analyse-only", action="store_true", help="re-read the flights in --out, redraw")
    p.add_argument("--skip-existing", action="store_true", help="fly only the points without a summary.json yet")
    p.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                   metavar="PATH", help="write the table into its section of docs/measurements.md (or PATH)")
    args = p.parse_args()
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        p.error(f"unknown axes {unknown}; known: {', '.join(AXES)}")
    rows = []
    for a in axes:
        for v in AXES[a][2]:
            folder = args.out / f"{a}_{v:g}"
            if not args.analyse_only and not (args.skip_existing and (folder / "summary.json").exists()):
                run_flight(folder, a, v, args)
            if (folder / "flight.mcap").exists():
                rows.append(analyse(folder, a, v, args.duration))
    (args.out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    text = table(rows)
    (args.out / "sweep.md").write_text(text)
    print(text)
    figure(rows, args.figure, args.duration)
    print(f"wrote {args.out / 'sweep.json'}, {args.out / 'sweep.md'}, {args.figure}")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        name = "fault_sweep" + ("" if axes == list(AXES) else "_" + "_".join(axes))
        write_measurement(args.write_docs, name, text, command_line())
    bad = [r for r in rows if r["crashed"] or r["left_in_offboard"] or r["not_disarmed"]]
    for r in bad:
        print(f"ATTENTION {r['axis']}={r['value']:g}: crashed {r['crashed']}, left in OFFBOARD "
              f"{r['left_in_offboard']}, not disarmed {r['not_disarmed']}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
