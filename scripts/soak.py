#!/usr/bin/env python3
"""Soak: a long lockstep flight, with the memory, open files and threads of every one of its processes sampled.

Flies ``fly CONFIG --clock lockstep --duration D --no-plots`` (default: the paper's flight for one simulated hour,
faster than real time), reads every process of the flight's session from /proc every ``--sample-s`` wall seconds
(resident memory, open file descriptors, threads) and the size of the recording, and judges each process after a
warm-up: its memory may grow by at most ``--max-rss-growth-mb`` per simulated hour (least-squares slope), its
descriptor and thread counts may move by at most ``--max-count-change``. Then every vehicle must have landed as
planned (fly's verdict). Prints one table; exit 0 when everything holds, 1 otherwise.

    python scripts/soak.py [CONFIG] [--duration 3600] [--out runs/soak] [--record-every 1] [--write-docs]

``--write-docs [PATH]`` writes the table into section ``soak_{duration}s`` of docs/measurements.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
WARMUP_FRACTION = 0.1  # the first tenth of the formation phase is not judged
sys.path.insert(0, str(ROOT))
from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES  # noqa: E402

# module (last part) -> executable name, and fly's own module
EXECUTABLES = {m.rsplit(".", 1)[-1]: exe for exe, m in EXECUTABLE_MODULES.items()} | {"fly_cli": "fly"}


@dataclass
class Track:
    """One process's samples: wall time [s since the flight started], resident memory [MB], descriptors, threads."""

    name: str
    t: list[float] = field(default_factory=list)
    rss_mb: list[float] = field(default_factory=list)
    fds: list[int] = field(default_factory=list)
    threads: list[int] = field(default_factory=list)


def slope(t: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of y over t (0 for fewer than two distinct times)."""
    n = len(t)
    if n < 2:
        return 0.0
    mt, my = sum(t) / n, sum(y) / n
    var = sum((a - mt) ** 2 for a in t)
    return 0.0 if var == 0.0 else sum((a - mt) * (b - my) for a, b in zip(t, y, strict=True)) / var


def judge(track: Track, sim_per_wall: float, *, max_rss_growth_mb: float, max_count_change: int,
          warmup_fraction: float = WARMUP_FRACTION, window: tuple[float, float] | None = None) -> dict[str, Any]:
    """The verdict on one process: memory slope [MB per simulated hour] and count changes after the warm-up.

    Args:
        track: the process's samples.
        sim_per_wall: simulated seconds per wall second of the flight (its real-time factor).
        max_rss_growth_mb: bound on the memory slope [MB per simulated hour].
        max_count_change: bound on max - min of the descriptor and thread counts.
        warmup_fraction: leading fraction of the window left out.
        window: (first, last) wall time [s] judged, before the warm-up cut: the flight itself (``fly``'s start-up
            and report are not); None: the track's own span.
    """
    lo, hi = window if window is not None else ((track.t[0], track.t[-1]) if track.t else (0.0, 0.0))
    t_cut = lo + warmup_fraction * (hi - lo)
    keep = [i for i, t in enumerate(track.t) if t_cut <= t <= hi]
    if not keep:
        return {"name": track.name, "samples": 0, "ok": False, "why": "never sampled during the flight"}
    t = [track.t[i] for i in keep]
    rss = [track.rss_mb[i] for i in keep]
    fds = [track.fds[i] for i in keep]
    thr = [track.threads[i] for i in keep]
    growth = slope(t, rss) * 3600.0 / sim_per_wall if sim_per_wall > 0.0 else math.inf
    d_fds, d_thr = max(fds) - min(fds), max(thr) - min(thr)
    why = []
    if len(keep) < 3:
        why.append(f"only {len(keep)} samples after the warm-up")
    if growth > max_rss_growth_mb:
        why.append(f"memory grows {growth:.1f} MB per simulated hour (bound {max_rss_growth_mb:g})")
    if d_fds > max_count_change:
        why.append(f"open files moved by {d_fds} (bound {max_count_change})")
    if d_thr > max_count_change:
        why.append(f"threads moved by {d_thr} (bound {max_count_change})")
    return {"name": track.name, "samples": len(keep), "rss_mb_first": rss[0], "rss_mb_last": rss[-1],
            "rss_growth_mb_per_sim_h": growth, "fds": (min(fds), max(fds)), "threads": (min(thr), max(thr)),
            "ok": not why, "why": "; ".join(why)}


def flight_pids(root: int) -> dict[int, str]:
    """``root`` (the flight's ``fly``) and every live descendant of it: pid -> short name."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            parent[int(entry)] = int(stat[stat.rindex(")") + 2:].split()[1])  # field 4 of stat: the parent
        except (OSError, ValueError, IndexError):
            continue  # gone between listdir and read
    family, grew = {root}, True
    while grew:
        more = {pid for pid, pp in parent.items() if pp in family and pid not in family}
        family |= more
        grew = bool(more)
    out: dict[int, str] = {}
    for pid in family:
        try:
            out[pid] = process_name(Path(f"/proc/{pid}/cmdline").read_bytes())
        except OSError:
            continue
    return out


def process_name(cmdline: bytes) -> str:
    """A short name from a command line: the executable or ``-m`` module's last part (``fly_cli`` -> ``fly``)."""
    argv = [a.decode(errors="replace") for a in cmdline.split(b"\0") if a]
    if not argv:
        return "?"
    name = Path(argv[0]).name
    if name.startswith("python") and len(argv) > 1:
        name = argv[argv.index("-m") + 1].rsplit(".", 1)[-1] if "-m" in argv else Path(argv[1]).name
    return EXECUTABLES.get(name, name)


def peak_rss_mb(pid: int) -> float | None:
    """The peak resident memory of ``pid`` so far [MB] (VmHWM), None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def sample(pid: int) -> tuple[float, int, int] | None:
    """(resident memory [MB], open descriptors, threads) of ``pid``, None if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    vals = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    if "VmRSS" not in vals:  # a zombie: exited, not yet reaped
        return None
    return int(vals["VmRSS"].split()[0]) / 1024.0, fds, int(vals["Threads"])


def in_formation(console: Path) -> bool:
    """The console's newest status line shows every vehicle in FORMATION (``[fly] t= ... v1 FORMATION | ...``)."""
    try:
        lines = [ln for ln in console.read_text(errors="replace").splitlines() if ln.startswith("[fly] t=")]
    except OSError:
        return False
    if not lines:
        return False
    phases = re.findall(r"v\d+ (\S+)", lines[-1])
    return bool(phases) and all(p == "FORMATION" for p in phases)


def recording_bytes(out: Path) -> int:
    """Size of the flight's recording so far [bytes] (0 before it exists)."""
    try:
        return (out / "flight.mcap").stat().st_size
    except OSError:
        return 0


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Fly the soak and sample it; returns the figures (see :func:`judge`)."""
    out = Path(args.out)
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", args.config, "--duration", str(args.duration),
           "--out", str(out), "--no-plots", "--clock", "lockstep"]
    if args.record_every > 1:
        cmd += ["--record-every", str(args.record_every)]
    log = out.with_suffix(".console.log")
    log.parent.mkdir(parents=True, exist_ok=True)
    tracks: dict[str, Track] = {}
    keys: dict[int, str] = {}  # pid -> its track's name
    t_formation: float | None = None  # wall time [s] the console first showed every vehicle in FORMATION
    fly_peak = 0.0  # fly's peak resident memory [MB]: its report reads the whole recording
    rec_size: list[tuple[float, int]] = []  # (wall s, bytes of the recording)
    with open(log, "w") as console:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=console, stderr=subprocess.STDOUT, start_new_session=True)
        t0 = time.monotonic()
        t_end = t0
        try:
            while proc.poll() is None:
                now = time.monotonic() - t0
                for pid, name in flight_pids(proc.pid).items():
                    got = sample(pid)
                    if got is None:
                        continue
                    key = keys.get(pid)
                    if key is None:  # a name per process: the second of a name gets its pid too
                        key = keys[pid] = name if name not in tracks else f"{name}:{pid}"
                    tr = tracks.setdefault(key, Track(key))
                    tr.t.append(now)
                    tr.rss_mb.append(got[0])
                    tr.fds.append(got[1])
                    tr.threads.append(got[2])
                rec_size.append((now, recording_bytes(out)))
                if t_formation is None and in_formation(log):
                    t_formation = now
                fly_peak = max(fly_peak, peak_rss_mb(proc.pid) or 0.0)
                try:
                    proc.wait(timeout=args.sample_s)
                except subprocess.TimeoutExpired:
                    pass
            t_end = time.monotonic()
        finally:
            if proc.poll() is None:  # interrupted: end the whole flight, by its process group
                os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    ls = summary.get("lockstep") or {}
    sim_s, wall_s = float(ls.get("sim_s") or 0.0), float(ls.get("wall_s") or 0.0)
    rtf = sim_s / wall_s if wall_s > 0 else 0.0
    # The formation phase: from the console's first all-FORMATION line to the last sample of a child (the
    # controllers done); start-up, take-off, landing and fly's report are not judged.
    children = [tr for tr in tracks.values() if tr.name != "fly"]
    window = None
    if children and t_formation is not None:
        window = (t_formation, max(tr.t[-1] for tr in children))
    verdicts = [judge(tr, rtf, max_rss_growth_mb=args.max_rss_growth_mb, max_count_change=args.max_count_change,
                      window=window) for tr in tracks.values()]
    rec_bytes = rec_size[-1][1] if rec_size else 0
    return {"exit": proc.returncode, "flight_ok": bool(summary.get("ok")) and proc.returncode == 0,
            "message": summary.get("message", f"no summary.json (console: {log})"), "sim_s": sim_s,
            "wall_s": wall_s, "rtf": rtf, "processes": verdicts,
            "recording_mb": rec_bytes / 1e6, "recording_kb_per_sim_s": rec_bytes / 1e3 / sim_s if sim_s else None,
            "record_every": args.record_every, "fly_peak_rss_mb": fly_peak,
            "report_wall_s": (t_end - t0) - window[1] if window is not None else None}


def table(fig: dict[str, Any], args: argparse.Namespace) -> str:
    """The figures as a Markdown table and its notes."""
    rows = ["| process | samples | memory first -> last [MB] | growth [MB per simulated h] | open files | threads "
            "| flat |", "|---|---|---|---|---|---|---|"]
    for v in fig["processes"]:
        if not v["samples"]:
            rows.append(f"| {v['name']} | 0 | | | | | no: {v['why']} |")
            continue
        rows.append(f"| {v['name']} | {v['samples']} | {v['rss_mb_first']:.1f} -> {v['rss_mb_last']:.1f} | "
                    f"{v['rss_growth_mb_per_sim_h']:+.1f} | {v['fds'][0]}-{v['fds'][1]} | "
                    f"{v['threads'][0]}-{v['threads'][1]} | {'yes' if v['ok'] else 'no: ' + v['why']} |")
    rec = fig["recording_kb_per_sim_s"]
    notes = [
        "",
        f"{fig['sim_s']:.0f} s simulated in {fig['wall_s']:.0f} s wall ({fig['rtf']:.2f}x real time); flight: "
        f"{'OK' if fig['flight_ok'] else 'NOT OK'} ({fig['message']}).",
        f"Bounds, after the first {WARMUP_FRACTION:.0%} of the flight: memory growth <= {args.max_rss_growth_mb:g} "
        f"MB per simulated hour (least-squares slope), open files and threads within {args.max_count_change}.",
        f"Recording (one stream message in {fig['record_every']}): {fig['recording_mb']:.1f} MB, "
        + (f"{rec:.1f} kB per simulated second ({rec * 3.6:.0f} MB per hour)." if rec else "no growth figure."),
    ]
    if fig["report_wall_s"] is not None:
        notes.append(f"The report after the flight (fly reads the whole recording): {fig['report_wall_s']:.0f} s wall, "
                     f"fly's peak memory {fig['fly_peak_rss_mb']:.0f} MB.")
    return "\n".join(rows + notes)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="paper_flight", help="experiment YAML or shipped name")
    p.add_argument("--duration", type=float, default=3600.0, help="formation phase [simulated s] (default 3600)")
    p.add_argument("--out", default=str(ROOT / "runs" / "soak"), help="flight folder (default runs/soak)")
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples (default 5)")
    p.add_argument("--max-rss-growth-mb", type=float, default=10.0,
                   help="memory growth bound [MB per simulated hour] (default 10)")
    p.add_argument("--max-count-change", type=int, default=2, help="bound on descriptor/thread changes (default 2)")
    p.add_argument("--record-every", type=int, default=1, help="passed to fly: record one stream message in N")
    p.add_argument("--write-docs", nargs="?", const=str(ROOT / "docs" / "measurements.md"), default=None,
                   metavar="PATH", help="write the table into docs/measurements.md (section soak_{duration}s)")
    args = p.parse_args(argv)
    if not (args.duration > 0 and args.sample_s > 0 and args.max_rss_growth_mb >= 0 and args.max_count_change >= 0):
        p.error("--duration and --sample-s must be > 0, the bounds >= 0")
    fig = run(args)
    text = table(fig, args)
    print(text)
    ok = fig["flight_ok"] and all(v["ok"] for v in fig["processes"])
    if args.write_docs:
        sys.path.insert(0, str(ROOT))
        from bpe_quadrotor_ros.analysis.doc_sections import write_measurement
        cmd = (f"python scripts/soak.py {args.config} --duration {args.duration:g} --sample-s {args.sample_s:g} "
               "--write-docs")
        if args.record_every > 1:
            cmd += f" --record-every {args.record_every}"
        write_measurement(args.write_docs, f"soak_{args.duration:g}s", text, cmd)
    print("soak: " + ("OK" if ok else "NOT OK"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
