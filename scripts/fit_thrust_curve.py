#!/usr/bin/env python3
"""Fit the experiment file's ``thrust_curve`` to a recorded flight: what thrust the vehicle really made for the
commands it was sent.

    python scripts/fit_thrust_curve.py RUN/flight.mcap --config config/paper_flight.yaml [--vehicle 2] [--json]

For every tick of the formation phase (the law flown in OFFBOARD) it takes the collective thrust the controller
asked for (``/vehicle{k}/control/terms`` ``thrust`` [N]), which the vehicle link sent as ``u = curve.command(T)``,
and the thrust the vehicle made, from its motion capture: ``T_meas = m |g e3 - a|`` with ``a`` the acceleration
[m/s^2, NED] differentiated from the twist and ``m`` the experiment's mass (ticks near the floor, which carries
part of the weight, and with large accelerations are left out). The curve keeps its shape and is scaled
by ``s = median(T_meas / T_cmd)`` (a hover mostly sees one command, which fixes a scale and nothing else): for
``arctan`` a and d times s, for ``linear`` hover_throttle divided by s, for ``quadratic`` max_thrust_n times s.
The output is the experiment file's ``vehicle: {thrust_curve: ...}`` for each vehicle, the hover command of the
fitted curve (what PX4's MPC_THR_HOVER should be near, docs/hardware.md), and the spread of the ratios.

A wrong mass is absorbed into the curve (the law thinks in the experiment's mass, and the curve is what turns its
Newtons into PX4's command), so the fitted curve is right for the mass in the file. Drag is neglected (small at
the arena's speeds). Exit code 0, 1 when a vehicle has too few formation ticks to fit, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpe_quadrotor_ros.control.geometry import GRAVITY  # noqa: E402
from bpe_quadrotor_ros.errors import BpeError  # noqa: E402

MIN_TICKS = 30  # formation ticks a fit needs
SMOOTH_S = 0.1  # [s] moving average of the velocity before it is differentiated
MAX_ACCEL = 4.0  # [m/s^2] ticks with a larger measured acceleration are left out (transients, mocap glitches)
MIN_ALTITUDE_M = 0.2  # [m] ticks closer to the floor are left out (the floor carries part of the weight)


@dataclass(frozen=True)
class ThrustFit:
    """The fitted scale of one vehicle's thrust curve.

    Attributes:
        vehicle: vehicle id.
        scale: median of measured over commanded thrust (1.0: the curve is right).
        spread: the 10th and 90th percentiles of the ratio.
        ticks: formation ticks used.
        curve: the fitted ``thrust_curve`` mapping for the experiment file.
        hover_command: the fitted curve's command at hover, ``u(m g)`` (normalised).
        hover_command_before: the file's curve's command at hover.
    """

    vehicle: int
    scale: float
    spread: tuple[float, float]
    ticks: int
    curve: dict[str, Any]
    hover_command: float
    hover_command_before: float


def measured_thrust(t: np.ndarray, v: np.ndarray, at: np.ndarray, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Thrust [N] and acceleration norm [m/s^2] at times ``at`` [s] from velocities ``v`` (k, 3) [m/s, NED] at
    times ``t`` (k,) [s]: ``m |g e3 - a|``, with ``a`` differentiated from the smoothed velocity."""
    order = np.argsort(t)
    t, v = t[order], v[order]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    n = max(1, round(SMOOTH_S / dt)) if dt > 0 else 1
    kernel = np.ones(n) / n
    vs = np.stack([np.convolve(v[:, c], kernel, mode="same") for c in range(3)], axis=1)
    a = np.stack([np.gradient(vs[:, c], t) for c in range(3)], axis=1)
    a_at = np.stack([np.interp(at, t, a[:, c]) for c in range(3)], axis=1)
    f = np.array([0.0, 0.0, GRAVITY]) - a_at
    return mass * np.linalg.norm(f, axis=1), np.linalg.norm(a_at, axis=1)


def scaled_curve(spec: Mapping[str, Any], scale: float) -> dict[str, Any]:
    """The experiment file's ``thrust_curve`` mapping scaled by ``scale`` (thrust of every command times it)."""
    out = dict(spec)
    kind = str(out.get("type", "arctan"))
    if kind == "arctan":
        from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve

        base = ArctanThrustCurve()
        out["a"] = float(out.get("a", base.a)) * scale
        out["d"] = float(out.get("d", base.d)) * scale
    elif kind == "linear":
        out["hover_throttle"] = float(out["hover_throttle"]) / scale
    elif kind == "quadratic":
        out["max_thrust_n"] = float(out["max_thrust_n"]) * scale
    else:
        raise BpeError(f"thrust_curve type {kind!r}: no fit for it")
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in out.items()}


def fit_vehicle(rec: Any, config: Any, k: int) -> ThrustFit | None:
    """Fit vehicle ``k`` from a recording (``flight.report.read_recording``); None with too few formation ticks."""
    from bpe_quadrotor_ros.config.parse import parse_config
    from bpe_quadrotor_ros.supervision.mission import PHASE_CODES, Phase

    terms, track = rec.terms.get(k), rec.tracks.get(k)
    if terms is None or track is None or track.vt.size < 10:
        return None
    agent = config.agent(k)
    mass = float(agent.vehicle.mass)
    thrust = terms.values.get("thrust")
    phase = terms.values.get("phase")
    t = terms.values.get("t", terms.t)
    if thrust is None or phase is None:
        return None
    clipped = terms.values.get("thrust_clipped", np.zeros_like(thrust))
    keep = (phase == PHASE_CODES[Phase.FORMATION]) & np.isfinite(thrust) & (thrust > 0) & ~(clipped > 0.5)
    keep &= (t >= track.vt[0]) & (t <= track.vt[-1])
    if keep.sum() < MIN_TICKS:
        return None
    t_meas, a_norm = measured_thrust(track.vt, track.v, t[keep], mass)
    altitude = -np.interp(t[keep], track.t, track.p[:, 2])
    calm = (a_norm < MAX_ACCEL) & (altitude > MIN_ALTITUDE_M)
    if calm.sum() < MIN_TICKS:
        return None
    ratio = t_meas[calm] / thrust[keep][calm]
    scale = float(np.median(ratio))
    spec = dict(agent.vehicle.thrust_curve_spec)
    fitted = scaled_curve(spec, scale)
    # The fitted curve as the loader builds it (the same checks as the experiment file).
    raw = dict(config.raw)
    raw_agents = [dict(a) for a in raw["agents"]]
    for a in raw_agents:
        if int(a["id"]) == k:
            a["vehicle"] = {**dict(a.get("vehicle") or {}), "thrust_curve": fitted}
    raw["agents"] = raw_agents
    new_curve = parse_config(raw, "fit").agent(k).vehicle.thrust_curve
    return ThrustFit(k, scale, (float(np.percentile(ratio, 10)), float(np.percentile(ratio, 90))), int(calm.sum()),
                     fitted, float(new_curve.command(mass * GRAVITY)[0]),
                     float(agent.vehicle.thrust_curve.command(mass * GRAVITY)[0]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fit_thrust_curve", description=__doc__.split("\n", 1)[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", type=Path, help="flight.mcap of a flight (or the flight's output folder)")
    p.add_argument("--config", required=True, help="the experiment YAML the flight flew")
    p.add_argument("--vehicle", type=int, action="append", default=[], help="vehicle id (repeatable; default all)")
    p.add_argument("--json", action="store_true", help="print the fits as JSON")
    args = p.parse_args(argv)
    from bpe_quadrotor_ros.config.paths import resolve_config
    from bpe_quadrotor_ros.config.yaml_loader import load_config
    from bpe_quadrotor_ros.flight.report import read_recording

    path = args.recording / "flight.mcap" if args.recording.is_dir() else args.recording
    try:
        config = load_config(resolve_config(args.config))
        ids = args.vehicle or [int(a.id) for a in config.agents]
        for k in ids:
            config.agent(k)
        rec = read_recording(path, node_time=True)
    except (BpeError, OSError) as exc:
        print(f"fit_thrust_curve: {exc}", file=sys.stderr)
        return 2
    fits = {k: fit_vehicle(rec, config, k) for k in ids}
    if args.json:
        print(json.dumps({str(k): None if f is None else {
            "scale": f.scale, "spread": list(f.spread), "ticks": f.ticks, "thrust_curve": f.curve,
            "hover_command": f.hover_command, "hover_command_before": f.hover_command_before}
            for k, f in fits.items()}, indent=2))
    else:
        for k, f in fits.items():
            if f is None:
                print(f"vehicle {k}: fewer than {MIN_TICKS} usable formation ticks in {path}: no fit")
                continue
            print(f"vehicle {k}: thrust made / thrust asked = {f.scale:.4f} (10-90 %: {f.spread[0]:.4f} .. "
                  f"{f.spread[1]:.4f}, {f.ticks} ticks); hover command {f.hover_command_before:.3f} -> "
                  f"{f.hover_command:.3f} (MPC_THR_HOVER)")
            print(f"  - {{id: {k}, vehicle: {{thrust_curve: {json.dumps(f.curve)}}}}}")
    return 0 if all(f is not None for f in fits.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
