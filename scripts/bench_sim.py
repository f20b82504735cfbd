#!/usr/bin/env python3
"""Benchmark of the offline simulator: wall time and simulated-to-wall ratio of the paper's scenarios.

    .venv/bin/python scripts/bench_sim.py [--repeat 5]

Prints, per run: scenario, control mode, dt, median/min wall time over the repeats, sim/wall ratio, worst final
follower position error. The target (issue "control core and offline simulator"): the 80 s S2 run, continuous
control, in <= 0.5 s on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpe_quadrotor_ros.config import load_config, resolve_config  # noqa: E402
from bpe_quadrotor_ros.sim.simulator import SimOptions, simulate  # noqa: E402
from bpe_quadrotor_ros.simulate_cli import sim_agents  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    runs = [("paper_s2", None), ("paper_s1", None), ("paper_s2", 33.0)]
    print(
        f"{'scenario':10} {'control':>12} {'dt [s]':>7} {'wall med [s]':>13} {'wall min [s]':>13} "
        f"{'sim/wall':>9} {'worst final err [m]':>20}"
    )
    for name, hz in runs:
        cfg = load_config(resolve_config(name))
        opts = SimOptions(
            duration=cfg.mission.duration_s,
            dt=cfg.sim.dt if hz is None else 0.01,
            control_hz=hz,
            position_offset=cfg.sim.initial_position_offset_m,
            velocity_offset=cfg.sim.initial_velocity_offset_mps,
            seed=cfg.sim.seed,
        )
        walls, err = [], 0.0
        for _ in range(args.repeat if hz is None else 1):
            res = simulate(sim_agents(cfg), cfg.trajectory, cfg.collision, cfg.limits, opts)
            walls.append(res.wall_time_s)
            err = float(res.position_error[-1, 1:].max())
        med = statistics.median(walls)
        mode = "continuous" if hz is None else f"{hz:g} Hz held"
        print(
            f"{name:10} {mode:>12} {opts.dt:7.3f} {med:13.3f} {min(walls):13.3f} {opts.duration / med:9.1f} {err:20.3g}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
