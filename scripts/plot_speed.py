#!/usr/bin/env python3
"""The speed-against-fleet-size figure of docs/measurements.md: this project beside published simulator figures.

Reads what the benchmarks wrote: the lockstep real-time factor per size (``scripts/bench_lockstep.py``:
``<lockstep>/bench_lockstep.json``, every file given) and the real-time formation sizes (``scripts/bench_formation.py``:
``<formation>/bench_formation.json``, a size that flew in real time counts as 1.0x), and draws them on log axes beside
the figures the other simulators' users report (:data:`ANCHORS`, each labelled with its source). Writes
``docs/img/speed_vs_size.png`` (or ``--out``) and prints the points it drew.

    python scripts/plot_speed.py [--lockstep runs/bench_lockstep ...] [--formation runs/bench_formation ...]
        [--out docs/img/speed_vs_size.png] [--write-docs [PATH]]

``--write-docs`` writes the points and the figure's link into its section of docs/measurements.md
(``speed_vs_size``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# (label with its source, vehicles, real-time factor, note): figures as the simulators' users report them; none of
# them runs a MAVLink autopilot stand-in and one ROS node per vehicle in Python.
ANCHORS: tuple[tuple[str, int, float, str], ...] = (
    ("gym-pybullet-drones (users' report)", 10, 2.1, ""),
    ("crazyswarm2 crazyflie_sim (users' report)", 16, 0.05, ""),
    ("PX4 SITL + Gazebo Classic (users' report)", 30, 0.6, ""),
    ("FastSwarmSim, trimmed PX4 in lockstep (users' report)", 100, 4.0, ""),
    ("MRS multirotor simulator (users' report: hundreds in real time)", 200, 1.0, "hundreds"),
)


def _read(path: Path) -> list[dict[str, Any]]:
    try:
        rows = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(f"plot_speed: skipping {path}: {exc}", file=sys.stderr)
        return []
    return rows if isinstance(rows, list) else []


def lockstep_points(folders: list[Path]) -> list[tuple[int, float, bool, int]]:
    """(vehicles, real-time factor, missions completed, formation processes) of every lockstep flight in
    ``folders``."""
    out = []
    for folder in folders:
        for r in _read(folder / "bench_lockstep.json"):
            if r.get("rtf") is not None:
                out.append((int(r["n"]), float(r["rtf"]), bool(r.get("ok")), int(r.get("formation_processes", 1))))
    return sorted(out, key=lambda x: (x[3], x[0]))


def realtime_points(folders: list[Path]) -> list[tuple[int, bool, int]]:
    """(vehicles, flew in real time, formation processes) of every real-time formation flight in ``folders``."""
    return sorted(((int(r["n"]), bool(r.get("real_time")), int(r.get("formation_processes", 1)))
                   for folder in folders for r in _read(folder / "bench_formation.json")), key=lambda x: (x[2], x[0]))


LOCKSTEP_COLOURS = ("C0", "C1", "C4")  # C2: the real-time points, C3: a lockstep flight that did not complete


def _procs(k: int) -> str:
    return "" if k == 1 else f", {k} formation processes"


def draw(lockstep: list[tuple[int, float, bool, int]], realtime: list[tuple[int, bool, int]], out: Path) -> None:
    fig = Figure(figsize=(7.0, 6.9), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.11, 0.42, 0.85, 0.52))
    ax.set_xscale("log")
    ax.set_yscale("log")
    for i, k in enumerate(sorted({x[3] for x in lockstep})):
        pts = [(n, r) for n, r, _, kk in lockstep if kk == k]
        ax.plot([n for n, _ in pts], [r for _, r in pts], "o-" if k == 1 else "o--",
                color=LOCKSTEP_COLOURS[i % len(LOCKSTEP_COLOURS)], lw=2,
                label=f"this project, lockstep{_procs(k)} (scripts/bench_lockstep.py)")
    bad = [(n, r) for n, r, ok, _ in lockstep if not ok]
    if bad:
        ax.plot([n for n, _ in bad], [r for _, r in bad], "x", color="C3", ms=10, mew=2,
                label="lockstep flight whose missions did not all complete")
    for k in sorted({x[2] for x in realtime}):
        ok = [n for n, rt, kk in realtime if rt and kk == k]
        no = [n for n, rt, kk in realtime if not rt and kk == k]
        mk = "s" if k == 1 else "D"
        if ok:
            ax.plot(ok, [1.0] * len(ok), mk, color="C2", ms=8,
                    label=f"this project, real time{_procs(k)}: flew (scripts/bench_formation.py)")
        if no:
            ax.plot(no, [1.0] * len(no), mk, mfc="none", color="C2", ms=8, mew=1.5,
                    label=f"this project, real time{_procs(k)}: late ticks or a fault")
    markers = "v^<>D"
    for (label, n, rtf, note), mk in zip(ANCHORS, markers, strict=True):
        ax.plot([n], [rtf], mk, color="0.35", ms=8, label=label)
        if note:
            ax.annotate(note, (n, rtf), textcoords="offset points", xytext=(6, -12), fontsize=8, color="0.35")
    ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
    ax.set_xlabel("vehicles")
    ax.set_ylabel("real-time factor (simulated s per wall s)")
    ax.set_title("Speed against fleet size (this project's shared 2-core machine)", fontsize=10)
    ax.set_xlim(2, 400)
    ax.set_ylim(0.01, 10)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(loc="upper left", bbox_to_anchor=(-0.02, -0.13), fontsize=8, frameon=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n", 1)[0])
    ap.add_argument("--lockstep", type=Path, nargs="+", default=[ROOT / "runs" / "bench_lockstep"])
    ap.add_argument("--formation", type=Path, nargs="+", default=[ROOT / "runs" / "bench_formation"])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "speed_vs_size.png")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the points into their section of docs/measurements.md (or PATH)")
    args = ap.parse_args()
    lockstep = lockstep_points(args.lockstep)
    realtime = realtime_points(args.formation)
    for n, rtf, ok, k in lockstep:
        print(f"lockstep  {n:4d} vehicles  {rtf:6.2f}x  {'missions completed' if ok else 'missions not completed'}"
              f"{_procs(k)}")
    for n, rt, k in realtime:
        print(f"real time {n:4d} vehicles  {'flew in real time' if rt else 'not real time'}{_procs(k)}")
    for label, n, rtf, _ in ANCHORS:
        print(f"anchor    {n:4d} vehicles  {rtf:6.2f}x  {label}")
    draw(lockstep, realtime, args.out)
    print(f"wrote {args.out}")
    if args.write_docs:
        sys.path.insert(0, str(ROOT))
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "speed_vs_size", docs_table(lockstep, realtime, args.out, args.write_docs),
                          command_line())
    return 0


def docs_table(lockstep: list[tuple[int, float, bool, int]], realtime: list[tuple[int, bool, int]], png: Path,
               doc: Path) -> str:
    """The figure's link and its points as the Markdown of docs/measurements.md."""
    try:
        link = png.resolve().relative_to(doc.resolve().parent).as_posix()
    except ValueError:
        link = png.as_posix()
    lines = [f"![speed against fleet size]({link})", "",
             "| source | vehicles | real-time factor |", "|---|---|---|"]
    lines += [f"| this project, lockstep{_procs(k)}{'' if ok else ' (missions not completed)'} | {n} | {rtf:.2f}x |"
              for n, rtf, ok, k in lockstep]
    lines += [f"| this project, real time{_procs(k)} | {n} | {'real time' if rt else 'not real time'} |"
              for n, rt, k in realtime]
    lines += [f"| {label} | {'hundreds' if note else n} | {rtf:g}x |" for label, n, rtf, note in ANCHORS]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
