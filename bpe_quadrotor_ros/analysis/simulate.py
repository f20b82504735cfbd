"""``simulate CONFIG --out DIR``: run one experiment YAML in the offline simulator, write summary, time series, plots.

Installed as the executable ``simulate`` (``ros2 run bpe_quadrotor_ros simulate paper_s2 --out out/s2``) and wrapped by
``scripts/simulate``. Bad input ends with a one-line error naming the file, key and reason, exit code 2.

``--law as_published`` (paper_s1, paper_s2) flies the law, topology, gains and initial conditions of the paper's MATLAB
(``control/as_published.py``, docs/control.md#as-published) and, from the same start over the same graph, the corrected
law, and draws the two side by side in ``laws.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bpe_quadrotor_ros.config.checks import gain_condition_warnings
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import MAX_DURATION_S, MAX_RATE_HZ, MAX_SEED, MAX_TAU_S, MIN_DT_S, FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control import as_published
from bpe_quadrotor_ros.control.bpe import bpe_mu
from bpe_quadrotor_ros.control.params import GAIN_NAMES
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.mock.model import MAX_RATE, MockModelParams
from bpe_quadrotor_ros.sim.simulator import SimAgent, SimOptions, SimResult, TrajectoryLike, simulate

REPORT_TIMES_S = (20.0, 40.0, 60.0)
BPE_WINDOW_S = 10.0
MAX_SIM_STEPS = 2_000_000  # duration / dt: the simulator keeps arrays of this length (the paper's runs: 13 000)


def sim_agents(cfg: FormationConfig) -> list[SimAgent]:
    """The simulator's view of a config's agents."""
    return [SimAgent(a.id, a.role, a.neighbours, a.gains, a.vehicle.mass, math.radians(a.yaw_deg)) for a in cfg.agents]


@dataclass(frozen=True)
class Setup:
    """One run of the simulator: its agents, desired trajectory and options (the config's, or the MATLAB's)."""

    agents: tuple[SimAgent, ...]
    trajectory: TrajectoryLike
    options: SimOptions

    @property
    def neighbours(self) -> dict[int, tuple[int, ...]]:
        """Follower id -> neighbour ids of this run."""
        return {a.id: a.neighbours for a in self.agents if a.role == "follower"}


def published_run(cfg: FormationConfig) -> as_published.PublishedRun:
    """The paper's MATLAB run of the config's scenario; ConfigError naming the file otherwise."""
    scenario = cfg.raw.get("trajectory", {}).get("scenario") if isinstance(cfg.raw.get("trajectory"), dict) else None
    try:
        return as_published.published_run(str(scenario))
    except BpeError as exc:
        raise ConfigError(f"{cfg.source}: --law as_published: {exc}") from None


def published_setups(cfg: FormationConfig, options: SimOptions) -> tuple[Setup, Setup]:
    """The two runs of ``--law as_published``: the MATLAB's (its law, graph, gains, initial conditions and, in
    S2, its desired jerk) and the corrected law from the same start over the same graph, with the config's gains.
    ``options`` give duration, step and control rate; the seeded offsets are replaced by the MATLAB's start."""
    pub = published_run(cfg)
    p0, v0 = as_published.initial_conditions(pub, cfg.trajectory.sample(0.0)[0])
    start = replace(options, initial_p=p0, initial_v=v0)

    def agents(gains: bool) -> tuple[SimAgent, ...]:
        return tuple(SimAgent(a.id, a.role, pub.neighbours.get(a.id, ()),
                              as_published.GAINS if gains else a.gains, a.vehicle.mass, math.radians(a.yaw_deg))
                     for a in cfg.agents)

    trajectory: TrajectoryLike = as_published.CodedJerk(cfg.trajectory) if pub.jerk_z_from_x else cfg.trajectory
    return (Setup(agents(True), trajectory, replace(start, law="as_published")),
            Setup(agents(False), cfg.trajectory, replace(start, law="corrected")))


def run(cfg: FormationConfig, options: SimOptions, quiet: bool = False, setup: Setup | None = None) -> SimResult:
    """Simulate a config (or ``setup``, a variant of it), printing progress on runs that take more than a couple
    of seconds."""
    start = time.monotonic()
    last = [start]

    def progress(t_sim: float) -> None:
        now = time.monotonic()
        if not quiet and now - start > 2.0 and now - last[0] > 1.0:
            last[0] = now
            print(f"simulate: t = {t_sim:6.1f} / {options.duration:.1f} s", file=sys.stderr, flush=True)

    if setup is None:
        return simulate(sim_agents(cfg), cfg.trajectory, cfg.collision, cfg.limits, options, progress=progress)
    return simulate(setup.agents, setup.trajectory, cfg.collision, cfg.limits, setup.options, progress=progress)


def summarize(cfg: FormationConfig, res: SimResult, options: SimOptions,
              neighbours: dict[int, tuple[int, ...]] | None = None) -> dict[str, Any]:
    """The run's summary.json content (``neighbours``: follower id -> neighbour ids flown, if not the config's)."""
    e_p, e_v = res.position_error, res.velocity_error
    graph = neighbours if neighbours is not None else {a.id: a.neighbours for a in cfg.followers}
    t_bpe = np.arange(0.0, options.duration + 1e-9, 0.05)
    window = min(BPE_WINDOW_S, options.duration / 2.0)
    mu = bpe_mu(t_bpe, cfg.trajectory.sample_many(t_bpe)[0], res.ids, graph, window)
    followers: dict[str, Any] = {}
    for r, a in enumerate(res.ids):
        if r == 0:
            continue
        at = {f"{ts:g}": float(np.interp(ts, res.t, e_p[:, r])) for ts in REPORT_TIMES_S if ts <= res.t[-1]}
        at["end"] = float(e_p[-1, r])
        followers[str(a)] = {
            "neighbours": list(graph[a]),
            "final_position_error_m": float(e_p[-1, r]),
            "final_velocity_error_mps": float(e_v[-1, r]),
            "max_position_error_m": float(e_p[:, r].max()),
            "position_error_at_s": at,
            "bpe_mu": mu[a],
            "max_collision_term_mps2": float(np.linalg.norm(res.u_c[:, r], axis=-1).max()),
            "min_neighbour_distance_m": float(res.min_distance[:, r].min()),
            "accel_saturated_fraction": float(res.accel_saturated[:, r].mean()),
            "tilt_saturated_fraction": float(res.tilt_saturated[:, r].mean()),
            "inside_safety_radius_samples": int(res.inside_safety_radius[:, r].sum()),
        }
    effects: dict[str, Any] = {}
    if options.sampled:  # the sampled-data effects of a flight (--like-mock)
        effects = {
            k: getattr(options, k)
            for k in (
                "mocap_hz",
                "mocap_latency",
                "control_jitter",
                "command_latency",
                "autopilot_hz",
                "autopilot_early",
                "integrator",
                "mavlink_float32",
                "max_rate",
                "rate_tau",
            )
        }
        effects["thrust_curve"] = None if options.thrust_curve is None else type(options.thrust_curve).__name__
    return {
        **({"flight_effects": effects} if effects else {}),
        "config": cfg.source,
        "name": cfg.name,
        "law": options.law,
        "duration_s": float(res.t[-1]),
        "wall_time_s": res.wall_time_s,
        "sim_to_wall_ratio": float(res.t[-1] / max(res.wall_time_s, 1e-9)),
        "control": "continuous" if options.control_hz is None else f"held at {options.control_hz:g} Hz",
        "dt_s": options.dt,
        "seed": options.seed,
        "bpe_window_s": window,
        "leader": {"final_position_error_m": float(e_p[-1, 0]), "max_position_error_m": float(e_p[:, 0].max())},
        "followers": followers,
        "gain_condition_warnings": gain_condition_warnings(cfg),
    }


def published_section(cfg: FormationConfig, setup: Setup, corrected: SimResult) -> dict[str, Any]:
    """summary.json's ``as_published`` section: where the run comes from, its start, and the corrected law's
    final errors from the same start over the same graph."""
    pub = published_run(cfg)
    opts = setup.options
    assert opts.initial_p is not None and opts.initial_v is not None
    e = corrected.position_error
    return {
        "matlab": f"SDoodeman/bpe_quadrotor {pub.script}",
        "docs": "docs/control.md#as-published",
        "neighbours": {str(k): list(v) for k, v in pub.neighbours.items()},
        "gains": {name: getattr(as_published.GAINS, name) for name in GAIN_NAMES},
        "jerk_z_from_x": pub.jerk_z_from_x,
        "initial_position_m": np.round(opts.initial_p, 6).tolist(),
        "initial_velocity_mps": np.round(opts.initial_v, 6).tolist(),
        "corrected_same_start": {
            str(a): {"final_position_error_m": float(e[-1, r]), "max_position_error_m": float(e[:, r].max())}
            for r, a in enumerate(corrected.ids) if r > 0
        },
    }


def write_comparison(cfg: FormationConfig, published: SimResult, corrected: SimResult, out: Path) -> None:
    """``laws.png``: the published run beside the corrected law from the same start, per follower."""
    from bpe_quadrotor_ros.analysis import plotting

    if published.t.shape != corrected.t.shape or not np.allclose(published.t, corrected.t):
        raise BpeError("laws.png: the two runs have different time grids")
    fol = {a: r for r, a in enumerate(published.ids) if r > 0}

    def series(res: SimResult) -> list[dict[int, np.ndarray]]:
        e_p, e_v = res.position_error, res.velocity_error
        pos = {a: e_p[:, r] for a, r in fol.items()}
        return [pos, pos, {a: e_v[:, r] for a, r in fol.items()}]

    end = published.t[-1]
    worst_pub = max(float(published.position_error[-1, r]) for r in fol.values())
    worst_cor = max(float(corrected.position_error[-1, r]) for r in fol.values())
    plotting.plot_side_by_side(
        out / "laws.png", published.t,
        [(f"as published (the paper's MATLAB): worst {worst_pub:.2g} m at {end:g} s", series(published)),
         (f"corrected (this project's law): worst {worst_cor:.2g} m at {end:g} s", series(corrected))],
        [("|p_i - p_i*| [m]", False), ("|p_i - p_i*| [m] (log)", True), ("|v_i - v_i*| [m/s] (log)", True)],
        f"{cfg.name}: the law of the published figures beside the corrected law, same start and graph",
        marks=[b for b in cfg.trajectory.breakpoints if 0.0 < b < end],
    )


def write_outputs(cfg: FormationConfig, res: SimResult, summary: dict[str, Any], out: Path, plots: bool) -> None:
    """summary.json, timeseries.npz and the PNG figures."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    save_npz(
        out / "timeseries.npz",
        t=res.t,
        ids=np.array(res.ids),
        p=res.p,
        v=res.v,
        p_star=res.p_star,
        v_star=res.v_star,
        R=res.R,
        r3_star=res.r3_star,
        thrust=res.thrust,
        u_c=res.u_c,
        min_distance=res.min_distance,
    )
    if not plots:
        return
    from bpe_quadrotor_ros.analysis import plotting  # matplotlib only when figures are wanted

    fol = {a: r for r, a in enumerate(res.ids) if r > 0}
    label = f"{cfg.name}{' (as published)' if summary.get('law') == 'as_published' else ''}: "
    # each error property computes the norms of the whole record: once per figure, not once per follower
    e_p, e_v, e_att = res.position_error, res.velocity_error, res.attitude_error
    plotting.plot_paths_3d(out / "paths_3d.png", res.t, res.p, res.p_star, res.ids, res.edges, label + "3D paths")
    plotting.plot_errors(
        out / "position_error.png",
        res.t,
        {a: e_p[:, r] for a, r in fol.items()},
        "|p_i - p_i*| [m]",
        label + "position error per follower",
    )
    plotting.plot_errors(
        out / "velocity_error.png",
        res.t,
        {a: e_v[:, r] for a, r in fol.items()},
        "|v_i - v_i*| [m/s]",
        label + "velocity error per follower",
    )
    plotting.plot_errors(
        out / "attitude_error.png",
        res.t,
        {a: e_att[:, r] for a, r in fol.items()},
        "|R_i e3 - r3*|",
        label + "thrust-axis tracking error per follower",
    )
    if any(a.gains.ko > 0.0 for a in cfg.followers):
        u_c = np.linalg.norm(res.u_c, axis=-1)
        plotting.plot_collision(
            out / "collision.png",
            res.t,
            {a: u_c[:, r] for a, r in fol.items()},
            {a: res.min_distance[:, r] for a, r in fol.items()},
            label + "collision term and neighbour distance",
        )


NPZ_COMPRESS_MAX_BYTES = 4_000_000  # larger time series are stored, not deflated


def save_npz(path: Path, **arrays: np.ndarray) -> None:
    """An .npz of ``arrays`` (``np.load`` reads it): deflated (zlib level 1) up to ``NPZ_COMPRESS_MAX_BYTES`` of data,
    stored above. Floating-point states deflate by a third only, and slowly: a 48-agent run's 33 MB took a second
    (numpy's ``savez_compressed``) where storing takes 0.1 s."""
    small = sum(np.asanyarray(v).nbytes for v in arrays.values()) <= NPZ_COMPRESS_MAX_BYTES
    mode = zipfile.ZIP_DEFLATED if small else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=mode, compresslevel=1 if small else None) as zf:
        for name, value in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simulate", description=__doc__.splitlines()[0] if __doc__ else None)
    p.add_argument("config", help="experiment YAML path, or a shipped config name (paper_s1, paper_s2, paper_flight)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the config's mission.duration_s)")
    p.add_argument("--dt", type=float, help="integrator step [s] (default: the config's sim.dt)")
    p.add_argument(
        "--control-hz",
        type=float,
        help="hold the command at this rate [Hz] (default: continuous control, the paper's simulation)",
    )
    p.add_argument("--seed", type=int, help="seed of the initial errors (default: the config's sim.seed)")
    p.add_argument("--rate-tau", type=float, help="body-rate lag time constant [s] (default: the config's)")
    p.add_argument(
        "--like-mock",
        action="store_true",
        help="fly the effects of a scripts/fly flight on mock_fleet (docs/measurements.md): the config's control and "
        "motion-capture rates, sample and hold, the mock's 100 Hz loop and 250 Hz physics, latencies, thrust curve; "
        "--dt, --control-hz and --rate-tau still override",
    )
    p.add_argument(
        "--law",
        choices=as_published.LAWS,
        default="corrected",
        help="corrected: this project's law (docs/control.md, errata E1-E5); as_published: the law, graph, gains, "
        "signs and initial conditions of the paper's MATLAB, which drew its simulation figures (paper_s1 and "
        "paper_s2 only; docs/control.md#as-published), drawn beside the corrected law from the same start in "
        "laws.png",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress or result lines")
    return p


def options_for(cfg: FormationConfig, args: argparse.Namespace) -> SimOptions:
    """Simulation options from the config's sim section and the command line."""
    s = cfg.sim
    _check_cli(cfg, args)
    opts = SimOptions(
        duration=args.duration if args.duration is not None else cfg.mission.duration_s,
        dt=args.dt if args.dt is not None else s.dt,
        control_hz=args.control_hz,
        rate_tau=args.rate_tau if args.rate_tau is not None else s.rate_tau,
        thrust_tau=s.thrust_tau,
        position_offset=s.initial_position_offset_m,
        velocity_offset=s.initial_velocity_offset_mps,
        seed=args.seed if args.seed is not None else s.seed,
    )
    if getattr(args, "like_mock", False):
        opts = like_mock(cfg, opts)
        overrides = {"dt": args.dt, "control_hz": args.control_hz, "rate_tau": args.rate_tau}
        opts = replace(opts, **{k: v for k, v in overrides.items() if v is not None})
    return opts


# Timing of a mock flight that the mock does not set: estimates for this machine (docs/measurements.md).
MOCK_MOCAP_LATENCY_S = 0.0003  # capture -> the controller's tick (DDS on loopback)
MOCK_CONTROL_JITTER_S = 0.001  # scale of the control timer's lateness
MOCK_COMMAND_LATENCY_S = 0.001  # tick -> the mock (the law of every node of the formation process, MAVLink UDP)
MOCK_PHYSICS_HZ = 250.0  # mock/fleet_node.py physics_hz and loop_hz defaults (test_error_budget holds them equal)
MOCK_LOOP_HZ = 100.0


def like_mock(cfg: FormationConfig, base: SimOptions) -> SimOptions:
    """``base`` with every effect of a ``scripts/fly`` flight on ``mock_fleet`` (the error budget's last row): the
    config's control rate and motion-capture rate (sample and hold), the mock's loop (a command acts at its next
    iteration), its physics
    (midpoint step at 250 Hz, 20 ms rate lag), the thrust round trip through the vehicle's curve, float32 on the wire,
    the rate clip, and the estimated latencies and jitter above."""
    mock = MockModelParams()
    return replace(
        base,
        dt=1.0 / MOCK_PHYSICS_HZ,
        control_hz=float(cfg.rates.control_hz),
        rate_tau=mock.rate_tau,
        thrust_tau=mock.thrust_tau,
        mocap_hz=float(cfg.rates.mocap_hz),
        mocap_latency=MOCK_MOCAP_LATENCY_S,
        control_jitter=MOCK_CONTROL_JITTER_S,
        command_latency=MOCK_COMMAND_LATENCY_S,
        autopilot_hz=max(MOCK_LOOP_HZ, float(cfg.rates.mocap_hz)),  # mock_fleet raises loop_hz to mocap_hz
        integrator=mock.integrator,
        thrust_curve=cfg.agents[0].vehicle.thrust_curve,
        mavlink_float32=True,
        max_rate=MAX_RATE,
    )


def _check_cli(cfg: FormationConfig, args: argparse.Namespace) -> None:
    """Bound the command-line overrides as the config bounds its own values, and the number of steps."""
    where = f"{cfg.source}: command line"
    checks = (
        ("--duration", args.duration, 0.0, MAX_DURATION_S),
        ("--dt", args.dt, MIN_DT_S, 1.0),
        ("--control-hz", args.control_hz, 0.0, MAX_RATE_HZ),
        ("--rate-tau", args.rate_tau, 0.0, MAX_TAU_S),
    )
    for flag, value, lo, hi in checks:
        if value is None:
            continue
        ok = (
            math.isfinite(value)
            and (lo < value if flag in ("--duration", "--control-hz") else lo <= value)
            and value <= hi
        )
        if not ok:
            raise ConfigError(f"{where}: {flag} must be in [{lo:g}, {hi:g}] (> 0 for duration and rate), got {value:g}")
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise ConfigError(f"{where}: --seed must be in [0, 2**63 - 1], got {args.seed}")
    if getattr(args, "law", "corrected") == "as_published":
        published_run(cfg)  # refuses a config without a published run
        for flag, given, why in (
            ("--seed", args.seed is not None, "it starts from the MATLAB's own initial conditions"),
            ("--like-mock", getattr(args, "like_mock", False), "it is the MATLAB's simulation, not a mock flight"),
        ):
            if given:
                raise ConfigError(f"{where}: {flag} does not apply to --law as_published ({why})")
    duration = args.duration if args.duration is not None else cfg.mission.duration_s
    dt = args.dt if args.dt is not None else cfg.sim.dt
    steps = duration / dt
    if steps > MAX_SIM_STEPS:
        raise ConfigError(
            f"{cfg.source}: sim.dt: {duration:g} s of simulation at dt = {dt:g} s is {steps:.3g} steps, more than "
            f"{MAX_SIM_STEPS}; use a larger sim.dt (--dt) or a shorter mission.duration_s (--duration)"
        )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(resolve_config(args.config))
        options = options_for(cfg, args)
        if args.law == "as_published":
            pub, cor = published_setups(cfg, options)
            res = run(cfg, pub.options, args.quiet, pub)
            corrected = run(cfg, cor.options, args.quiet, cor)
            summary = summarize(cfg, res, pub.options, pub.neighbours)
            summary["as_published"] = published_section(cfg, pub, corrected)
            write_outputs(cfg, res, summary, args.out, not args.no_plots)
            if not args.no_plots:
                write_comparison(cfg, res, corrected, args.out)
        else:
            res = run(cfg, options, args.quiet)
            summary = summarize(cfg, res, options)
            write_outputs(cfg, res, summary, args.out, not args.no_plots)
    except BpeError as exc:
        print(f"simulate: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"simulate: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        worst = max(f["final_position_error_m"] for f in summary["followers"].values())
        print(
            f"simulate: {cfg.name}{' (as published)' if args.law == 'as_published' else ''}: "
            f"{summary['duration_s']:.1f} s simulated in {res.wall_time_s:.2f} s "
            f"({summary['control']}); worst final follower position error {worst:.3g} m; wrote {args.out}"
        )
        for w in summary["gain_condition_warnings"]:
            print(f"simulate: warning: {w}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
