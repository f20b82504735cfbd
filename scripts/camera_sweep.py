#!/usr/bin/env python3
"""The paper's flight on onboard-camera bearings: horizontal field of view 120, 90, 60, 40 deg, yaw policy on and off.

Each case (120, 90, 60 and 40 deg with the yaw policy, 90 deg without) is ``config/paper_flight_camera.yaml`` with
``cameras.hfov_deg`` (and ``cameras.yaw_gain``) changed, flown
with ``fly --clock lockstep`` for ``--duration`` s, beside one reference flight of the same file on motion-capture
bearings (``--node-param all:bearing_source=mocap``). ``--start spawn`` (the default) keeps the paper's spawn row
(follower 3 passes beneath its leader in the initial convergence, docs/cameras.md); ``--start slots`` removes the
spawn points, every vehicle starting under its slot facing its neighbours: the formation in flight without that start.

Per case and follower: the RMS position error over the RMS window (and whether the follower flew the whole formation
or left it on the safe path); per sensing edge: the fraction of control ticks with a bearing from the last frames
(in view) and with a fresh one (not stale), and the longest gap. Draws both to ``--figure`` (default
docs/img/camera_sweep.png, camera_sweep_slots.png with ``--start slots``) and prints a table; ``--write-docs [PATH]``
writes it into its section of docs/measurements.md (``camera_sweep``, ``camera_sweep_slots``).

    python scripts/camera_sweep.py [--duration 60] [--start slots|spawn] [--out runs/camera_sweep]
        [--figure docs/img/camera_sweep.png] [--write-docs [PATH]]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "config" / "paper_flight_camera.yaml"
CASES: list[tuple[str, float, bool]] = [("120 deg", 120.0, True), ("90 deg", 90.0, True), ("60 deg", 60.0, True),
                                        ("90 deg, yaw policy off", 90.0, False), ("40 deg", 40.0, True)]
REFERENCE = "motion capture"


def variant(base: dict[str, Any], hfov: float, yaw_policy: bool, start: str) -> dict[str, Any]:
    """The experiment dict of one case."""
    data = json.loads(json.dumps(base))
    cams = data["cameras"]
    cams["hfov_deg"] = float(hfov)
    cams["yaw_margin_deg"] = min(float(cams.get("yaw_margin_deg", 10.0)), hfov / 4.0)
    if not yaw_policy:
        cams["yaw_gain"] = 0.0
    if start == "slots":
        heading = slot_headings()
        for a in data["agents"]:
            a.pop("spawn", None)
            if a["id"] in heading:
                a["yaw_deg"] = heading[a["id"]]
    return data


def slot_headings() -> dict[int, float]:
    """Per follower, the heading [deg, NED] from its slot at t = 0 towards the circular mean of its neighbours'
    slots: each follower starts with its neighbours in view."""
    import math

    sys.path.insert(0, str(ROOT))
    from bpe_quadrotor_ros.config.yaml_loader import load_config

    cfg = load_config(BASE)
    p0 = cfg.trajectory.sample(0.0)[0]
    row = {int(a.id): k for k, a in enumerate(cfg.agents)}
    out = {}
    for a in cfg.followers:
        d = [p0[row[int(j)]] - p0[row[int(a.id)]] for j in a.neighbours]
        s = sum(math.sin(math.atan2(v[1], v[0])) for v in d)
        c = sum(math.cos(math.atan2(v[1], v[0])) for v in d)
        out[int(a.id)] = round(math.degrees(math.atan2(s, c)), 1)
    return out


def fly(config: Path, out: Path, duration: float, extra: list[str], reuse: bool = False) -> dict[str, Any]:
    """Fly one case; its summary.json (a flight that did not finish still has one). ``reuse``: take the summary of
    an earlier flight of the same case in ``out`` instead (same config file, same duration)."""
    if reuse and (out / "summary.json").exists() and (out / "case.yaml").exists() \
            and (out / "case.yaml").read_text() == config.read_text():
        old: dict[str, Any] = json.loads((out / "summary.json").read_text())
        if old.get("duration_s") == duration:
            print(f"[sweep] reusing {out}", flush=True)
            return old
    if out.exists():
        import shutil

        shutil.rmtree(out)
    cmd = [str(ROOT / "scripts" / "fly"), str(config), "--out", str(out), "--duration", f"{duration:g}",
           "--clock", "lockstep", "--no-plots", "--reference", "none", *extra]
    print("[sweep] " + " ".join(cmd[1:]), flush=True)
    rc = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL).returncode
    try:
        summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        summary = {}
    summary["exit_code"] = rc
    (out / "case.yaml").write_text(config.read_text())
    return summary


def _left(summary: dict[str, Any], k: str) -> bool:
    events = summary.get("followers", {}).get(k, {}).get("health_events", []) or []
    return any("SAFE_HOLD" in json.dumps(e) or "FAILED" in json.dumps(e) for e in events)


def rows(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per case and follower / edge."""
    out = []
    for case, s in results.items():
        for k, f in sorted(s.get("followers", {}).items()):
            edges = {e: v for e, v in s.get("cameras", {}).get("edges", {}).items() if e.startswith(f"{k}-")}
            out.append({"case": case, "follower": k, "rms_m": f.get("rms_position_error_m"), "left": _left(s, k),
                        "edges": edges})
    return out


def table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown table of the sweep."""
    lines = ["| case | follower | RMS error [m] | flew the formation | edge | in view | fresh | longest gap [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows(results):
        rms = f"{r['rms_m']:.3f}" if isinstance(r["rms_m"], float) else "n/a"
        flew = "no (safe path)" if r["left"] else "yes"
        if not r["edges"]:
            lines.append(f"| {r['case']} | {r['follower']} | {rms} | {flew} | | | | |")
        for e, v in sorted(r["edges"].items()):
            lines.append(f"| {r['case']} | {r['follower']} | {rms} | {flew} | {e.replace('-', ' -> ')} | "
                         f"{v['in_view_fraction']:.1%} | {v['fresh_fraction']:.1%} | {v['longest_gap_s']:.2f} |")
    return "\n".join(lines)


def draw(results: dict[str, dict[str, Any]], path: Path, title: str) -> None:
    """Two panels: RMS error per follower and case; in-view fraction per edge and case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cases = list(results)
    followers = sorted({k for s in results.values() for k in s.get("followers", {})})
    edges = sorted({e for s in results.values() for e in s.get("cameras", {}).get("edges", {})})
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.6))
    x = np.arange(len(cases))
    w = 0.8 / max(1, len(followers))
    for n, k in enumerate(followers):
        vals = [results[c].get("followers", {}).get(k, {}).get("rms_position_error_m") for c in cases]
        h = [v if isinstance(v, float) else np.nan for v in vals]
        bars = a.bar(x + (n - (len(followers) - 1) / 2) * w, h, w, label=f"follower {k}")
        for bar, c in zip(bars, cases, strict=True):
            if _left(results[c], k):
                a.annotate("left", (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center",
                           va="bottom", fontsize=8, color="crimson")
    a.set_yscale("log")
    a.set_xticks(x, cases, rotation=20, ha="right")
    a.set_ylabel("RMS position error [m] (log)")
    a.set_title("tracking error (\"left\": the follower left the formation)")
    a.grid(True, axis="y", which="both", alpha=0.3)
    a.legend(loc="upper left")
    cam_cases = [c for c in cases if c != REFERENCE]
    x2 = np.arange(len(cam_cases))
    w2 = 0.8 / max(1, len(edges))
    for n, e in enumerate(edges):
        h = [results[c].get("cameras", {}).get("edges", {}).get(e, {}).get("in_view_fraction", np.nan)
             for c in cam_cases]
        b.bar(x2 + (n - (len(edges) - 1) / 2) * w2, [100 * v for v in h], w2, label=f"edge {e.replace('-', ' -> ')}")
    b.set_xticks(x2, cam_cases, rotation=20, ha="right")
    b.set_ylim(0, 125)
    b.set_yticks(range(0, 101, 20))
    b.set_ylabel("control ticks with the neighbour in view [%]")
    b.set_title("in-view fraction over the formation")
    b.grid(True, axis="y", alpha=0.3)
    b.legend(loc="upper center", ncol=3, fontsize=9)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--duration", type=float, default=60.0, help="formation phase of every flight [s] (default 60)")
    p.add_argument("--start", choices=("spawn", "slots"), default="spawn", help="start on the paper's spawn row "
                   "(default) or under the slots")
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "camera_sweep", help="output folder")
    p.add_argument("--figure", type=Path, default=None,
                   help="default docs/img/camera_sweep.png (camera_sweep_slots.png with --start slots)")
    p.add_argument("--write-docs", nargs="?", const=str(ROOT / "docs" / "measurements.md"), default=None,
                   metavar="PATH", help="write the table into docs/measurements.md (section camera_sweep)")
    p.add_argument("--reuse", action="store_true", help="reuse the flights of an earlier sweep in --out (same case "
                   "file and duration)")
    args = p.parse_args(argv)
    section = "camera_sweep" if args.start == "spawn" else "camera_sweep_slots"
    if args.figure is None:
        args.figure = ROOT / "docs" / "img" / f"{section}.png"
    if not 1.0 <= args.duration <= 130.0:
        print(f"camera_sweep: --duration must be in [1, 130] s, got {args.duration:g}", file=sys.stderr)
        return 2
    base = yaml.safe_load(BASE.read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    ref_cfg = args.out / "reference.yaml"
    ref_cfg.write_text(yaml.safe_dump(variant(base, 90.0, True, args.start), sort_keys=False))
    results[REFERENCE] = fly(ref_cfg, args.out / "reference", args.duration,
                             ["--node-param", "all:bearing_source=mocap"], args.reuse)
    for n, (name, hfov, yaw) in enumerate(CASES):
        cfg = args.out / f"case{n}.yaml"
        cfg.write_text(yaml.safe_dump(variant(base, hfov, yaw, args.start), sort_keys=False))
        results[name] = fly(cfg, args.out / f"case{n}", args.duration, [], args.reuse)
    (args.out / "sweep.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    title = (f"paper flight on camera bearings, {args.duration:g} s, start "
             f"{'under the slots' if args.start == 'slots' else 'on the spawn row'} (lockstep)")
    draw(results, args.figure, title)
    md = table(results)
    print(md)
    print(f"[sweep] figure {args.figure}")
    if args.write_docs:
        sys.path.insert(0, str(ROOT))
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, section, md, command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
