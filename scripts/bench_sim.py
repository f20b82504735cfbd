#!/usr/bin/env python3
"""Benchmark of the offline simulator: wall time and simulated-to-wall ratio of the paper's scenarios and of a large
formation.

    .venv/bin/python scripts/bench_sim.py [--repeat 5] [--agents 48] [--plots]
    .venv/bin/python scripts/bench_sim.py --write-config config/tree48.yaml --agents 48

Prints, per run: scenario, control mode, dt, median/min wall time over the repeats, sim/wall ratio, worst final
follower position error. ``--agents N`` adds an N-agent formation on a binary tree (``tree_config_text``: follower i
senses i // 2; the rigid shape of S2, a grid in the x-z plane turning about the leader's path), 30 s, RK4 dt 0.01,
continuous control, with the vectorised path and the row path the simulator picks for a few vehicles
(``simulator.VECTORISE_FROM``); ``--plots`` also times ``scripts/simulate`` on it, figures included.
Targets: S2 80 s continuous in <= 0.5 s; the 48-agent tree in <= 3 s of simulation and <= 5 s with the plots.
``--write-docs [PATH]`` writes the table into the ``sim_speed`` section of docs/measurements.md.
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bpe_quadrotor_ros.analysis.simulate import sim_agents  # noqa: E402
from bpe_quadrotor_ros.config.paths import resolve_config  # noqa: E402
from bpe_quadrotor_ros.config.schema import FormationConfig  # noqa: E402
from bpe_quadrotor_ros.config.yaml_loader import load_config  # noqa: E402
from bpe_quadrotor_ros.sim.simulator import SimOptions, simulate  # noqa: E402

TREE_SPACING_M = 1.0  # grid spacing of the shape [m]
TREE_RATE = 0.5  # [rad/s] the shape turns about the east axis, as S2's
TREE_SPEED = 0.4  # [m/s] the leader flies east, as in S2


def tree_offsets(n_followers: int) -> list[tuple[float, float]]:
    """(x, z) offsets [m] of the followers from the leader: the grid points nearest to it, nearest first."""
    k = int(math.ceil(math.sqrt(n_followers + 1))) + 1
    pts = [
        (i * TREE_SPACING_M, j * TREE_SPACING_M) for i in range(-k, k + 1) for j in range(-k, k + 1) if (i, j) != (0, 0)
    ]
    pts.sort(key=lambda q: (q[0] ** 2 + q[1] ** 2, math.atan2(q[1], q[0])))
    return pts[:n_followers]


def tree_config_text(n_agents: int, duration: float = 30.0) -> str:
    """Experiment YAML of an n-agent formation on a binary tree (follower i senses i // 2)."""
    if n_agents < 2:
        raise ValueError("a formation needs a leader and at least one follower")
    offs = tree_offsets(n_agents - 1)
    reach = max(math.hypot(x, z) for x, z in offs) + 2.0
    lo, hi = f"[{-reach:.1f}, -2.0, {-reach:.1f}]", f"[{reach:.1f}, {TREE_SPEED * duration + 2.0:.1f}, {reach:.1f}]"
    lines = [
        f"# tree{n_agents}.yaml - a large formation for the offline simulator: {n_agents} agents on a binary tree.",
        "#",
        "# Purpose:   exercise the offline simulator on a large formation (the 48-agent benchmark). Generated",
        f"#            by scripts/bench_sim.py --write-config config/tree{n_agents}.yaml --agents {n_agents}.",
        "#            Not a paper figure; for simulation, not for flight (no spawn points, arena-free geofence).",
        "# Vehicles:  the S2 simulation quadrotor, 0.42 kg, linear thrust curve.",
        "# Frames:    NED world (x north, y east, z down), FRD body, metres, seconds.",
        f"# Topology:  agent 1 leader; follower i senses i // 2 (a binary tree of depth {int(math.log2(n_agents))}).",
        "# Gains:     the paper's simulation gains k_p 1.9, k_d 3, n 20; collision term on (k_o 0.4).",
        f"# Trajectory: S2's rigid shape: the leader flies east at {TREE_SPEED} m/s, follower i keeps the offset d_i,",
        f"#            a {TREE_SPACING_M} m grid in the x-z plane, turning about the east axis at {TREE_RATE} rad/s.",
        f"name: tree{n_agents}",
        f'description: "{n_agents} agents on a binary tree, S2 rigid shape turning at {TREE_RATE} rad/s, '
        f'{duration:g} s."',
        "defaults:",
        "  gains: {kp: 1.9, kd: 3.0, n: 20.0, ko: 0.4, k_yaw: 1.0}",
        "  vehicle:",
        "    mass: 0.42",
        "    thrust_curve: {type: linear, hover_throttle: 0.3}",
        "agents:",
        "  - {id: 1, role: leader, gains: {kp: 2.0, kd: 3.0, ko: 0.0}}",
    ]
    lines += [f"  - {{id: {i}, role: follower, neighbours: [{i // 2}]}}" for i in range(2, n_agents + 1)]
    lines += [
        "collision: {r: 0.10, eps1: 0.5, eps2: 0.1}",
        "limits: {max_accel: 19.62, max_tilt_deg: 45.0}",
        "rates: {control_hz: 100.0, mocap_hz: 100.0}",
        "safety:",
        "  staleness_s: 0.3",
        f"  geofence_min: {lo}",
        f"  geofence_max: {hi}",
        "  hold_before_land_s: 2.0",
        f"mission: {{duration_s: {duration:.1f}, start_tolerance_m: 0.3, rms_window_start_s: 10.0}}",
        "sim: {dt: 0.01, initial_position_offset_m: 0.5, initial_velocity_offset_mps: 0.2, seed: 0, rate_tau: 0.0, "
        "thrust_tau: 0.0}",
        "trajectory:",
        "  agents:",
        f"    1: {{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, {TREE_SPEED}, 0.0]}}",
    ]
    for i, (x, z) in enumerate(offs, start=2):
        leader = f"{{type: linear, start: [0.0, 0.0, -1.0], velocity: [0.0, {TREE_SPEED}, 0.0]}}"
        turn = f"{{type: rotation, axis: [0.0, 1.0, 0.0], rate: {TREE_RATE}, offset: [{x:.1f}, 0.0, {z:.1f}]}}"
        lines.append(f"    {i}: {{type: sum, terms: [{leader}, {turn}]}}")
    return "\n".join(lines) + "\n"


def tree_config(n_agents: int) -> FormationConfig:
    """The n-agent tree loaded (shipped file for 48 agents, else generated into a temporary file)."""
    shipped = ROOT / "config" / f"tree{n_agents}.yaml"
    if shipped.exists() and shipped.read_text() == tree_config_text(n_agents):
        return load_config(shipped)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"tree{n_agents}.yaml"
        path.write_text(tree_config_text(n_agents))
        return load_config(path)


def time_runs(cfg: FormationConfig, opts: SimOptions, repeat: int) -> tuple[list[float], float]:
    walls, err = [], 0.0
    for _ in range(repeat):
        res = simulate(sim_agents(cfg), cfg.trajectory, cfg.collision, cfg.limits, opts)
        walls.append(res.wall_time_s)
        err = float(res.position_error[-1, 1:].max())
    return walls, err


def row(name: str, mode: str, dt: float, duration: float, walls: list[float], err: float) -> str:
    """Print one run's figures; returns them as a row of the docs/measurements.md table."""
    med = statistics.median(walls)
    print(
        f"{name:10} {mode:>16} {dt:7.3f} {med:13.3f} {min(walls):13.3f} {duration / med:9.1f} {err:20.3g}", flush=True
    )
    return (f"| {name} | {mode} | {dt:g} | {duration:g} | {med:.2f} | {min(walls):.2f} | {duration / med:.0f} "
            f"| {err:.2g} |")


DOCS_HEAD = (
    "| scenario | control | dt [s] | simulated [s] | wall, median [s] | wall, min [s] | simulated / wall "
    "| worst final follower error [m] |\n|---|---|---|---|---|---|---|---|"
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--agents", type=int, default=0, help="also run an N-agent tree formation (e.g. 48)")
    ap.add_argument("--plots", action="store_true", help="also time scripts/simulate on the tree, plots included")
    ap.add_argument("--write-config", type=Path, help="write the --agents tree's YAML here and exit")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the table into the sim_speed section of docs/measurements.md")
    args = ap.parse_args()
    docs = [DOCS_HEAD]
    if args.write_config:
        args.write_config.write_text(tree_config_text(args.agents or 48))
        print(f"bench_sim: wrote {args.write_config}")
        return 0
    print(
        f"{'scenario':10} {'control':>16} {'dt [s]':>7} {'wall med [s]':>13} {'wall min [s]':>13} "
        f"{'sim/wall':>9} {'worst final err [m]':>20}"
    )
    for name, hz in [("paper_s2", None), ("paper_s1", None), ("paper_s2", 33.0)]:
        cfg = load_config(resolve_config(name))
        opts = SimOptions(
            duration=cfg.mission.duration_s,
            dt=cfg.sim.dt if hz is None else 0.01,
            control_hz=hz,
            position_offset=cfg.sim.initial_position_offset_m,
            velocity_offset=cfg.sim.initial_velocity_offset_mps,
            seed=cfg.sim.seed,
        )
        walls, err = time_runs(cfg, opts, args.repeat if hz is None else 1)
        docs.append(row(name, "continuous" if hz is None else f"{hz:g} Hz held", opts.dt, opts.duration, walls, err))
    if args.agents:
        cfg = tree_config(args.agents)
        opts = SimOptions(
            duration=cfg.mission.duration_s,
            dt=cfg.sim.dt,
            position_offset=cfg.sim.initial_position_offset_m,
            velocity_offset=cfg.sim.initial_velocity_offset_mps,
            seed=cfg.sim.seed,
        )
        name = f"tree{args.agents}"
        walls, err = time_runs(cfg, opts, max(1, min(args.repeat, 3)))
        docs.append(row(name, "continuous, vec", opts.dt, opts.duration, walls, err))
        walls, err = time_runs(cfg, replace(opts, vectorise=False), 1)
        docs.append(row(name, "continuous, rows", opts.dt, opts.duration, walls, err))
        if args.plots:
            with tempfile.TemporaryDirectory() as d:
                path = Path(d) / f"{name}.yaml"
                path.write_text(tree_config_text(args.agents))
                for label, target in ((name, str(path)), ("paper_s2", "paper_s2")):
                    totals = []
                    for _ in range(max(1, min(args.repeat, 3))):
                        t0 = time.perf_counter()
                        cmd = [str(ROOT / "scripts" / "simulate"), target, "--out", str(Path(d) / "out"), "--quiet"]
                        subprocess.run(cmd, check=True)
                        totals.append(time.perf_counter() - t0)
                    print(
                        f"scripts/simulate {label} --out DIR (simulation, summary, time series, plots): "
                        f"median {statistics.median(totals):.2f} s, min {min(totals):.2f} s of {len(totals)}",
                        flush=True,
                    )
                    docs.append(f"| `scripts/simulate {label}` | the whole command: simulation, summary, time series, "
                                f"plots | | | {statistics.median(totals):.2f} | {min(totals):.2f} | | |")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "sim_speed", "\n".join(docs), command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
