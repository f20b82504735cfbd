#!/usr/bin/env python3
"""Lockstep flight against the offline simulator: the same formation, start and effects, error by error.

For each n (default 30): ``fly --clock lockstep`` of the formation of ``scripts/bench_lockstep.py`` (n = 3:
``config/paper_flight.yaml``; other n: the rotating circle of ``scripts/bench_formation.py``) for ``--duration`` s
of formation, then ``sim/simulator.simulate`` on the same config, from the same start (every vehicle's recorded
motion-capture position and velocity at the first formation tick, t0 or the first tick after it, from
flight.mcap) and with the lockstep flight's effects (below), over the same formation phase. Both sides' follower
errors are computed as ``flight/report.py`` computes summary.json's: ``|p_i - p_i*(t - t0)|`` at the flight's
recorded motion-capture stamps, RMS over ``[t0 + rms_window_start_s, t0 + duration]`` and the final error (median
over the last ``FINAL_WINDOW_S``); the script recomputes the flight's from the recording and checks them against
summary.json. It prints per follower flight vs offline and the ratio offline / flight, their median and the
worst one (farthest from 1), the largest offline - flight position difference, the real-time factor, simulated
s / wall s and CPU per vehicle per simulated s, and a pass/fail line: every follower's RMS and final error within
20 % of the flight's. With several flights of one config and parameters it says whether they are bit-identical.

    python scripts/compare_lockstep.py [--sizes 3 30] [--duration 60] [--out runs/compare_lockstep]
        [--flight runs/compare_lockstep/n30 ...] [--plot docs/img/lockstep30_vs_offline.png] [--no-variants]
        [--write-docs [PATH]]

``--write-docs`` writes the comparison's table into its section of docs/measurements.md
(``compare_lockstep_n30_60s`` for 30 vehicles over 60 s).

The default duration is 60 s: the 30-vehicle chain converges from the front and at 30 s its followers 22-30 are
still 0.02-0.85 m off their slots (their final error is a point on a transient); at 60 s every follower is within
about 7 mm, so the RMS covers the whole convergence and the final error every follower's converged tracking.

The effects of a lockstep flight (``mock/fleet_node.py`` ``spin_lockstep``/``_wait_for``, ``mock/vehicle_core``
``MockVehicleCore.step``, ``mock/model`` ``MockModel.advance_to``, ``supervision/mission.py`` READY -> OFFBOARD), as the
offline time line (``SimOptions.timeline``) and options:

- the clock moves in loop steps of 1/loop_hz (10 ms); the control ticks are the loop times at which the
  controllers' timer (period ``int(1e9 / control_hz)`` ns from 0) fires (``lockstep.TickSchedule``): 30 or 40 ms
  apart, 33 per second, not k/33 s;
- the law takes over at the first tick at or after t0 (it sends the OFFBOARD command and its first setpoint
  together; PX4 holds the vehicle until then): the offline run starts there;
- a tick measures the newest motion-capture sample published at or before its loop time (every loop step at
  mocap_hz = loop_hz): the sample of its own step, age 0;
- its setpoint acts from the same loop time (the fleet steps again at t after the answers, before any physics);
- the physics lands on every loop time (``MockModel.advance_to``: each 10 ms loop step in the fewest equal midpoint
  steps no longer than 1/physics_hz, 3 of 3.33 ms at 250 Hz), so the sample stamped t holds the state at t and a
  setpoint starts at t; offline, every loop time is a stop of the same steps (``SimOptions.physics_stops``,
  ``simulator.physics_grid``);
- the thrust round trip (controller's curve to [0, 1], float32 on the wire, the vehicle's curve back), the rate
  clip and the mock's 20 ms body-rate lag, as in the real-time model (``analysis.simulate.like_mock``).

No jitter, no latency, no noise: lockstep has none (a flight with ``mocap_latency_s``, noise, dropout, a mass or
thrust mismatch or wind is refused). The variants (``--no-variants`` leaves them out) are offline rows without
some of these effects (what each is worth: RK4 instead of the midpoint steps; ticks every 1/control_hz instead of
on the loop) and the real-time mock model of ``scripts/error_budget.py`` from the same start.

ROS_DOMAIN_ID 90 + i and MAVLink port offset 8000 + 100 i for the i-th size (this script's range: 90-93, 8000-8300).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import bench_lockstep  # noqa: E402

from bpe_quadrotor_ros.analysis.simulate import like_mock, sim_agents  # noqa: E402
from bpe_quadrotor_ros.config.schema import FormationConfig  # noqa: E402
from bpe_quadrotor_ros.config.yaml_loader import load_config  # noqa: E402
from bpe_quadrotor_ros.control.validate import FloatArray  # noqa: E402
from bpe_quadrotor_ros.flight.report import FINAL_WINDOW_S, Recording, Track, read_recording  # noqa: E402
from bpe_quadrotor_ros.mock.model import MAX_RATE, MockModelParams  # noqa: E402
from bpe_quadrotor_ros.ros.lockstep import TickSchedule, timer_period_ns  # noqa: E402
from bpe_quadrotor_ros.sim.simulator import SimOptions, SimResult, TrajectoryLike, simulate  # noqa: E402

DOMAIN_ID, PORT_OFFSET = 90, 8000  # + i, + 100 i for the i-th size (at most 4)
BOUND = 0.20  # the bound on offline / flight - 1
DEFAULT_DURATION_S = 60.0  # [s] the default formation phase (module docstring: why)
TOL_S = 1e-6  # [s] a recorded stamp "at" t0 (stamps are integer nanoseconds of simulated time)

# mock_fleet's parameters that the offline model does not have: their defaults are required (a flight with noise,
# dropout, a mass or thrust mismatch or wind is not what this comparison models).
UNMODELLED = {"mocap_pos_std": 0.0, "mocap_vel_std": 0.0, "mocap_dropout": 0.0, "mass_scale": 1.0,
              "thrust_scale": 1.0, "wind": [0.0, 0.0, 0.0]}


# ------------------------------------------------------------------------------------------------ the lockstep clock


@dataclass(frozen=True)
class MockTiming:
    """What of a lockstep flight's mock_fleet parameters shapes its time line and vehicles.

    Attributes:
        loop_hz: the fleet's loop (clock step) rate [Hz] (mock_fleet raises it to mocap_hz).
        physics_hz: fixed physics rate [Hz].
        mocap_hz: motion-capture rate [Hz].
        mocap_latency_s: capture -> publication [s].
        control_hz: the controllers' timer rate [Hz] (where the fleet waits).
        rate_tau, thrust_tau: the mock's inner-loop lags [s].
    """

    loop_hz: float = 100.0
    physics_hz: float = 250.0
    mocap_hz: float = 100.0
    mocap_latency_s: float = 0.0
    control_hz: float = 33.0
    rate_tau: float = 0.02
    thrust_tau: float = 0.0


def mock_timing(params: Mapping[str, Any], cfg: FormationConfig) -> MockTiming:
    """The :class:`MockTiming` of a flight from its mock_fleet parameters (plan.json; what is not there has the
    mock's default). Raises ValueError if the flight was not a lockstep flight or used an effect this comparison
    does not model (noise, dropout, mismatches, wind)."""
    from bpe_quadrotor_ros.mock.fleet_node import PARAMETERS  # rclpy: imported only here

    def get(name: str) -> Any:
        return params.get(name, PARAMETERS[name].default)

    if get("clock") != "lockstep":
        raise ValueError(f"mock_fleet clock is {get('clock')!r}: not a lockstep flight")
    for name, default in UNMODELLED.items():
        if get(name) != default:
            raise ValueError(f"mock_fleet {name} = {get(name)!r}: not modelled offline (needs {default!r})")
    mocap_hz = float(get("mocap_hz"))
    control_hz = float(get("control_hz"))
    return MockTiming(
        loop_hz=max(float(get("loop_hz")), mocap_hz), physics_hz=float(get("physics_hz")), mocap_hz=mocap_hz,
        mocap_latency_s=float(get("mocap_latency_s")),
        control_hz=control_hz if control_hz > 0.0 else float(cfg.rates.control_hz),
        rate_tau=float(get("rate_tau")), thrust_tau=float(get("thrust_tau")))


@dataclass(frozen=True)
class Schedule:
    """The lockstep fleet's clock, loop step by loop step from simulated time 0 (the physics lands on every loop
    time: ``MockModel.advance_to``).

    Attributes:
        step_ns: the loop step [ns].
        physics_dt: the longest physics step [s].
        tick: (k,) bool, the controllers' timer fires at loop step i (the fleet waits for them there).
        sample: (k,) index of the loop step whose motion-capture sample is the newest published by loop step i
            (-1: none yet).
    """

    step_ns: int
    physics_dt: float
    tick: np.ndarray
    sample: np.ndarray

    def index(self, t_s: FloatArray) -> np.ndarray:
        """Loop step indices of simulated times ``t_s`` [s] (loop times: integer multiples of the step)."""
        i = np.rint(np.asarray(t_s, dtype=np.float64) * 1e9 / self.step_ns).astype(np.int64)
        if np.any(np.abs(i * self.step_ns * 1e-9 - np.asarray(t_s)) > TOL_S):
            raise ValueError("a time that is not a loop time of the lockstep clock")
        return np.asarray(i)

    def time(self, i: np.ndarray | int) -> FloatArray:
        """The time [s] of loop step(s) ``i`` (or of ``i`` loop steps), as the fleet computes it (``t_ns * 1e-9``)."""
        return np.asarray(np.asarray(i, dtype=np.int64) * self.step_ns * 1e-9, dtype=np.float64)


def lockstep_schedule(timing: MockTiming, end_s: float) -> Schedule:
    """Replay ``mock_fleet.spin_lockstep``'s clock up to ``end_s`` [s] of simulated time: the loop steps, the ticks
    (``lockstep.TickSchedule``) and the motion-capture schedule (``MockVehicleCore.step``: a sample when
    ``t >= next - 1e-6``, published once its latency passed). The physics is at every loop time when the loop is."""
    step_ns = round(1e9 / timing.loop_hz)
    n = int(math.ceil(end_s * 1e9 / step_ns)) + 1
    ticks = TickSchedule(timer_period_ns(timing.control_hz))
    tick = np.zeros(n, dtype=bool)
    sample = np.full(n, -1, dtype=np.int64)
    period = 1.0 / timing.mocap_hz
    next_mocap = 0.0
    queue: list[tuple[float, int]] = []  # (capture time, loop index) of samples not yet published
    newest = -1
    for i in range(n):
        t_ns = i * step_ns
        t = t_ns * 1e-9
        tick[i] = i > 0 and ticks.fires(t_ns)
        if t >= next_mocap - 1e-6:
            next_mocap += period
            if next_mocap < t:
                next_mocap = t + period
            queue.append((t, i))
            while queue and queue[0][0] <= t - timing.mocap_latency_s + 1e-6:
                newest = queue.pop(0)[1]
        sample[i] = newest
    return Schedule(step_ns, 1.0 / timing.physics_hz, tick, sample)


@dataclass(frozen=True)
class Timeline:
    """The offline run of one lockstep flight's formation phase.

    The law takes the vehicles over at the first tick at or after t0 (until then PX4 holds them: the mission's
    READY -> OFFBOARD happens at that tick, which sends the OFFBOARD command and the first setpoint together), so
    the offline run starts there: offline time 0 is that tick's loop time (the sample stamped with it holds the
    state then), and every later loop time is a stop of the offline physics, as it is of the mock's. The desired
    trajectory is read ``shift_s`` ahead of offline time (:class:`ShiftedTrajectory`), so that each tick samples it
    at its own loop time minus t0, as the controllers do.

    Attributes:
        tick, measured, applied: per control tick of ``[t0, t0 + duration]``: ``SimOptions.timeline``.
        stops: (k,) every loop time of the offline run in offline time [s]: ``SimOptions.physics_stops``.
        shift_s: the formation time of offline time 0 [s] (the first tick's loop time minus t0).
        duration_s: the offline duration [s] (up to t0 + duration).
        start_s: the loop time of the first tick [s] (where the recorded start state is read).
        first: the loop step index of the first tick.
    """

    tick: FloatArray
    measured: FloatArray
    applied: FloatArray
    stops: FloatArray
    shift_s: float
    duration_s: float
    start_s: float
    first: int

    def offline_time(self, sch: Schedule, t_s: FloatArray) -> FloatArray:
        """The offline times of loop times ``t_s`` [s] (recorded stamps are loop times), computed as the stops are:
        each is one of them, bit for bit, and so a time of the offline run's grid."""
        return sch.time(sch.index(t_s) - self.first)


def lockstep_timeline(sch: Schedule, t0_s: float, duration_s: float) -> Timeline:
    """The control ticks of the formation phase ``[t0, t0 + duration]`` (t0 a loop time) in offline time: each
    samples the desired trajectory at its loop time, measures the state of its newest sample (at that sample's loop
    time) and flies its command from its own loop time (see the module docstring and :class:`Timeline`)."""
    i0 = int(sch.index(np.array([t0_s]))[0])
    i1 = int(sch.index(np.array([t0_s + duration_s]))[0])
    if i1 >= len(sch.tick):
        raise ValueError("the schedule ends before t0 + duration")
    idx = np.flatnonzero(sch.tick[i0:i1 + 1]) + i0
    if idx.size == 0:
        raise ValueError("no control tick in the formation phase")
    first = int(idx[0])
    if np.any(sch.sample[idx] < first):
        raise ValueError("a formation tick reads a motion-capture sample from before the first formation tick "
                         "(latency): not modelled")
    tick = sch.time(idx - first)
    return Timeline(tick, sch.time(sch.sample[idx] - first), tick.copy(), sch.time(np.arange(i1 - first + 1)),
                    float(sch.time(first - i0)), float(sch.time(i1 - first)), float(sch.time(first)), first)


class ShiftedTrajectory:
    """A formation trajectory read ``shift_s`` later: ``sample_many(t)`` is the original's at ``t + shift_s``
    (clamped at 0: a negative shift, which no run of this script has, would read before the formation start)."""

    def __init__(self, trajectory: TrajectoryLike, shift_s: float) -> None:
        self._traj = trajectory
        self.shift_s = float(shift_s)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self._traj.ids)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(b - self.shift_s for b in self._traj.breakpoints)

    def sample_many(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        return self._traj.sample_many(np.maximum(np.asarray(t, dtype=np.float64) + self.shift_s, 0.0))


# ------------------------------------------------------------------------------------------------ the flight's start


@dataclass(frozen=True)
class StartState:
    """Every vehicle's recorded state at the offline start: (n, 3) p [m, NED] and v [m/s, NED] in id order, and
    how far from the start time the samples used were [s] (0: samples stamped with it; else interpolated)."""

    ids: tuple[int, ...]
    p: FloatArray
    v: FloatArray
    max_offset_s: float


def start_state(rec: Recording, ids: Sequence[int], at_s: float | None = None) -> StartState:
    """The positions and velocities of vehicles ``ids`` at ``at_s`` [s] (default ``rec.t0``) from their
    motion-capture tracks: the sample stamped then if recorded, else linear interpolation between the two around it
    (a track that does not cover the time is an error)."""
    if rec.t0 is None:
        raise ValueError("the recording has no formation start (t0)")
    t0 = float(rec.t0) if at_s is None else float(at_s)
    ps, vs, off = [], [], 0.0
    for k in ids:
        tr = rec.tracks.get(k)
        if tr is None or tr.t.size == 0 or tr.vt.size == 0:
            raise ValueError(f"vehicle {k}: no motion-capture track (pose and twist) in the recording")
        row = []
        for t, x in ((tr.t, tr.p), (tr.vt, tr.v)):
            if not t[0] - TOL_S <= t0 <= t[-1] + TOL_S:
                raise ValueError(f"vehicle {k}: its track [{t[0]:.3f}, {t[-1]:.3f}] s does not cover {t0:.3f} s")
            j = int(np.argmin(np.abs(t - t0)))
            if abs(t[j] - t0) <= TOL_S:
                row.append(np.asarray(x[j], dtype=np.float64))
            else:
                lo = int(np.searchsorted(t, t0)) - 1
                off = max(off, t0 - t[lo], t[lo + 1] - t0)
                row.append(np.array([np.interp(t0, t, x[:, c]) for c in range(3)]))
        ps.append(row[0])
        vs.append(row[1])
    return StartState(tuple(int(k) for k in ids), np.array(ps), np.array(vs), off)


# ------------------------------------------------------------------------------------------------ errors


@dataclass(frozen=True)
class Errors:
    """One follower's figures as summary.json has them: RMS and final (median of the last window) position error
    [m]."""

    rms: float
    final: float


def error_figures(t: FloatArray, err: FloatArray, t0: float, duration_s: float, window_start_s: float) -> Errors:
    """``flight/report.compute_summary``'s figures from errors ``err`` [m] at stamps ``t`` [s] of the formation
    phase ``[t0, t0 + duration]``: RMS over ``t >= t0 + window_start``, median over the last ``FINAL_WINDOW_S``."""
    final = err[t >= t0 + duration_s - FINAL_WINDOW_S]
    rms = err[t >= t0 + window_start_s]
    return Errors(float(np.sqrt(np.mean(rms**2))) if rms.size else math.nan,
                  float(np.median(final)) if final.size else float(err[-1]))


def phase_stamps(track: Track, t0: float, duration_s: float) -> FloatArray:
    """The track's stamps in the formation phase (the report's selection)."""
    return np.asarray(track.t[(track.t >= t0) & (track.t <= t0 + duration_s)])


def flight_errors(rec: Recording, cfg: FormationConfig, duration_s: float, window_start_s: float
                  ) -> dict[int, Errors]:
    """Per follower, its figures from the recording, as the report computes them."""
    assert rec.t0 is not None
    t0 = float(rec.t0)
    out = {}
    for a in cfg.followers:
        k = int(a.id)
        tr = rec.tracks[k]
        m = (tr.t >= t0) & (tr.t <= t0 + duration_s)
        t = tr.t[m]
        p_star = cfg.trajectory.sample_many(t - t0)[0][:, k - 1, :]
        out[k] = error_figures(t, np.linalg.norm(tr.p[m] - p_star, axis=1), t0, duration_s, window_start_s)
    return out


def offline_rows(res: SimResult, t_off: FloatArray) -> np.ndarray:
    """The rows of ``res`` (recorded every step) at offline times ``t_off`` [s], each a time of its grid (a loop
    time of the flight: a physics stop); ValueError for a time that is not one."""
    t_off = np.asarray(t_off, dtype=np.float64)
    i = np.minimum(np.searchsorted(res.t, t_off - 1e-9), len(res.t) - 1)
    if np.any(np.abs(res.t[i] - t_off) > 1e-9):
        raise ValueError("a recorded stamp that is not a time of the offline run's grid (outside the run, or not a "
                         "physics stop)")
    return np.asarray(i)


def offline_errors(res: SimResult, rec: Recording, cfg: FormationConfig, sch: Schedule, tl: Timeline,
                   duration_s: float, window_start_s: float) -> dict[int, Errors]:
    """Per follower, the offline run's figures at the flight's recorded stamps: the offline state at each stamp (a
    loop time, a stop of the offline physics as of the mock's), against the desired position at the stamp (as the
    report does the flight). Stamps before the offline start (t0 up to the first tick, PX4 still holding) are left
    out: they must not be in the RMS or final window."""
    assert rec.t0 is not None
    t0 = float(rec.t0)
    check_windows(tl.start_s - t0, window_start_s)
    row = {a: r for r, a in enumerate(res.ids)}
    out = {}
    for a in cfg.followers:
        k = int(a.id)
        t = phase_stamps(rec.tracks[k], t0, duration_s)
        t = t[t >= tl.start_s - TOL_S]
        gi = offline_rows(res, tl.offline_time(sch, t))
        if gi.size == 0:
            raise ValueError(f"follower {k}: no stamp in the offline run")
        p_star = cfg.trajectory.sample_many(t - t0)[0][:, k - 1, :]
        out[k] = error_figures(t, np.linalg.norm(res.p[gi, row[k]] - p_star, axis=1), t0, duration_s,
                               window_start_s)
    return out


def offline_errors_at_grid(res: SimResult, rec: Recording, cfg: FormationConfig, shift_s: float,
                           duration_s: float, window_start_s: float) -> dict[int, Errors]:
    """Per follower, the figures of an offline run on its own time base (a variant whose grid is not the flight's
    physics grid, started at formation time ``shift_s``): the offline state interpolated at the stamps' formation
    times minus ``shift_s`` (stamps before its start left out)."""
    assert rec.t0 is not None
    t0 = float(rec.t0)
    check_windows(shift_s, window_start_s)
    row = {a: r for r, a in enumerate(res.ids)}
    out = {}
    for a in cfg.followers:
        k = int(a.id)
        t = phase_stamps(rec.tracks[k], t0, duration_s)
        t = t[t - t0 >= shift_s - TOL_S]
        ts = t - t0 - shift_s
        p = np.stack([np.interp(ts, res.t, res.p[:, row[k], c]) for c in range(3)], axis=1)
        p_star = cfg.trajectory.sample_many(t - t0)[0][:, k - 1, :]
        out[k] = error_figures(t, np.linalg.norm(p - p_star, axis=1), t0, duration_s, window_start_s)
    return out


def check_windows(start_s: float, window_start_s: float) -> None:
    """The RMS window (and so the final one) starts after the offline run does (``start_s`` [s] after t0)."""
    if window_start_s < start_s - TOL_S:
        raise ValueError(f"the RMS window starts {window_start_s:g} s after t0, before the offline run "
                         f"({start_s:g} s, the first formation tick)")


@dataclass(frozen=True)
class Comparison:
    """Offline / flight per follower, RMS and final error."""

    flight: dict[int, Errors]
    offline: dict[int, Errors]
    rms_ratio: dict[int, float]
    final_ratio: dict[int, float]

    def median(self, which: str = "rms") -> float:
        return float(statistics.median(self._ratios(which).values()))

    def worst(self, which: str = "rms") -> tuple[int, float]:
        """The follower whose ratio is farthest from 1 (the bound's measure, ``|ratio - 1|``), and that ratio."""
        r = self._ratios(which)
        k = max(r, key=lambda a: abs(r[a] - 1.0))
        return k, r[k]

    def within(self, bound: float = BOUND, which: str = "rms") -> bool:
        return all(abs(v - 1.0) <= bound for v in self._ratios(which).values())

    def _ratios(self, which: str) -> dict[int, float]:
        return self.rms_ratio if which == "rms" else self.final_ratio


def compare(flight: Mapping[int, Errors], offline: Mapping[int, Errors]) -> Comparison:
    """Ratios offline / flight per follower (both sides must name the same followers)."""
    if set(flight) != set(offline):
        raise ValueError(f"followers differ: flight {sorted(flight)}, offline {sorted(offline)}")

    def ratio(a: float, b: float) -> float:
        return a / b if b > 0.0 else (1.0 if a == 0.0 else math.inf)

    ids = sorted(flight)
    return Comparison({k: flight[k] for k in ids}, {k: offline[k] for k in ids},
                      {k: ratio(offline[k].rms, flight[k].rms) for k in ids},
                      {k: ratio(offline[k].final, flight[k].final) for k in ids})


# ------------------------------------------------------------------------------------------------ the offline runs


def lockstep_options(cfg: FormationConfig, timing: MockTiming, tl: Timeline, start: StartState) -> SimOptions:
    """The offline options of a lockstep flight: its time line, the mock's physics (midpoint steps of at most
    1/physics_hz stopping at every loop time) and inner loops, the thrust round trip, float32 on the wire and the
    rate clip, from the flight's start."""
    mock = MockModelParams()
    return SimOptions(
        duration=tl.duration_s, dt=1.0 / timing.physics_hz, control_hz=timing.control_hz,
        rate_tau=timing.rate_tau, thrust_tau=timing.thrust_tau, initial_p=start.p, initial_v=start.v,
        timeline=(tl.tick, tl.measured, tl.applied), physics_stops=tl.stops, integrator=mock.integrator,
        thrust_curve=cfg.agents[0].vehicle.thrust_curve, mavlink_float32=True, max_rate=MAX_RATE)


def track_difference(res: SimResult, rec: Recording, sch: Schedule, tl: Timeline, duration_s: float) -> float:
    """The largest distance [m] between a vehicle's offline and recorded positions over the formation phase (every
    vehicle, every recorded stamp): how exactly the offline run is the flight."""
    assert rec.t0 is not None
    worst = 0.0
    for r, k in enumerate(res.ids):
        tr = rec.tracks[k]
        m = (tr.t >= tl.start_s - TOL_S) & (tr.t <= rec.t0 + duration_s)
        gi = offline_rows(res, tl.offline_time(sch, tr.t[m]))
        worst = max(worst, float(np.linalg.norm(res.p[gi, r] - tr.p[m], axis=1).max()))
    return worst


@dataclass(frozen=True)
class Variant:
    """One offline run: its label and figures (``track_difference_m``: see :func:`track_difference`; NaN for a run
    whose grid does not stop at the flight's loop times)."""

    label: str
    comparison: Comparison
    wall_s: float
    track_difference_m: float = math.nan


def run_offline(cfg: FormationConfig, rec: Recording, timing: MockTiming, duration_s: float, window_start_s: float,
                variants: bool = True) -> tuple[list[Variant], Timeline]:
    """The lockstep model (first) and, with ``variants``, what its effects are worth: the offline runs compared with
    the flight."""
    assert rec.t0 is not None
    t0 = float(rec.t0)
    sch = lockstep_schedule(timing, t0 + duration_s + 1.0)
    tl = lockstep_timeline(sch, t0, duration_s)
    start = start_state(rec, [a.id for a in cfg.agents], tl.start_s)
    agents = sim_agents(cfg)
    flight = flight_errors(rec, cfg, duration_s, window_start_s)
    base = lockstep_options(cfg, timing, tl, start)
    out = []

    def run(label: str, opts: SimOptions, shift: float, on_grid: bool) -> None:
        traj = ShiftedTrajectory(cfg.trajectory, shift) if shift != 0.0 else cfg.trajectory
        w = time.perf_counter()
        res = simulate(agents, traj, cfg.collision, cfg.limits, opts)
        off = (offline_errors(res, rec, cfg, sch, tl, duration_s, window_start_s) if on_grid
               else offline_errors_at_grid(res, rec, cfg, shift, duration_s, window_start_s))
        diff = track_difference(res, rec, sch, tl, duration_s) if on_grid else math.nan
        out.append(Variant(label, compare(flight, off), time.perf_counter() - w, diff))

    run("lockstep model (ticks on the 10 ms loop, sample of the tick's own step, setpoint at once, midpoint steps "
        "landing on every loop time)", base, tl.shift_s, True)
    if variants:
        # The variants start at the first tick's loop time too (formation time tl.shift_s) and stop at every loop
        # time (physics_stops), but for the real-time model, which has its own clock.
        rest = tl.duration_s
        run("  RK4 instead of the mock's midpoint steps (the same time line, every loop time a step boundary)",
            replace(base, integrator="rk4"), tl.shift_s, True)
        period = 1.0 / timing.control_hz
        k = np.asarray(np.arange(int(math.floor(rest / period + 1e-9)) + 1) * period, dtype=np.float64)
        run(f"  without the 10 ms loop: ticks every 1 / {timing.control_hz:g} s, measured and applied at the tick "
            "(RK4)", replace(base, timeline=(k, k, k), integrator="rk4"), tl.shift_s, True)
        rt = like_mock(cfg, SimOptions(duration=rest, initial_p=start.p, initial_v=start.v))
        run("  the real-time mock model instead (error_budget.py '= the mock now': sample age, jitter, latencies)",
            rt, tl.shift_s, False)
    return out, tl


# ------------------------------------------------------------------------------------------------ report


def passes(c: Comparison, bound: float = BOUND) -> bool:
    """The comparison's test: every follower's RMS and final error within ``bound`` of the flight's."""
    return c.within(bound, "rms") and c.within(bound, "final")


def format_table(c: Comparison) -> str:
    """Per follower: flight and offline RMS and final error [mm] and the ratios offline / flight."""
    lines = [f"{'follower':>8} {'RMS flight mm':>13} {'offline mm':>10} {'ratio':>8}   "
             f"{'final flight mm':>15} {'offline mm':>10} {'ratio':>8}"]
    for k in c.flight:
        f, o = c.flight[k], c.offline[k]
        lines.append(f"{k:>8} {f.rms * 1e3:>13.3f} {o.rms * 1e3:>10.3f} {c.rms_ratio[k]:>8.5f}   "
                     f"{f.final * 1e3:>15.3f} {o.final * 1e3:>10.3f} {c.final_ratio[k]:>8.5f}")
    for which in ("rms", "final"):
        k, w = c.worst(which)
        lines.append(f"{which.upper():>5} ratio offline / flight: median {c.median(which):.5f}, worst {w:.5f} "
                     f"(follower {k})")
    return "\n".join(lines)


def plot(c: Comparison, path: Path, title: str, realtime: Comparison | None = None, bound: float = BOUND) -> None:
    """Per-follower RMS, flight vs offline (top, mm, log scale; ``realtime``: the real-time model's offline run
    too) and the ratio offline / flight with the bound (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, LogLocator

    ids = list(c.flight)
    x = np.arange(len(ids))
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(max(7.5, 0.3 * len(ids) + 3.5), 6.6), sharex=True,
                                 gridspec_kw={"height_ratios": [2.4, 1.0]})
    ax.plot(x, [c.flight[k].rms * 1e3 for k in ids], "o", ms=8, mfc="none", mew=1.6, color="C0",
            label="lockstep flight (scripts/fly --clock lockstep, summary.json)")
    ax.plot(x, [c.offline[k].rms * 1e3 for k in ids], "x", ms=7, mew=1.8, color="C3",
            label="offline simulator with the lockstep effects, same start")
    if realtime is not None:
        ax.plot(x, [realtime.offline[k].rms * 1e3 for k in ids], "^", ms=5, color="0.55",
                label="offline simulator with the real-time mock's effects (error_budget.py), same start")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    ax.set_ylabel("RMS position error [mm]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8.5)
    ax.set_title(title, fontsize=10)
    r = [c.rms_ratio[k] for k in ids]
    bx.axhspan(1.0 - bound, 1.0 + bound, color="C2", alpha=0.15, label=f"\u00b1{bound:.0%} bound")
    bx.axhline(1.0, color="k", lw=0.8)
    k_w, w = c.worst()
    bx.plot(x, r, "s", ms=5, color="C3",
            label=f"offline (lockstep effects) / flight: median {c.median():.4f}, worst {w:.4f}")
    lo, hi = min(min(r), 1.0 - bound), max(max(r), 1.0 + bound)
    bx.set_ylim(lo - 0.05, hi + 0.05)
    bx.set_ylabel("RMS ratio")
    bx.set_xlabel("follower id")
    bx.set_xticks(x, [str(k) for k in ids], fontsize=8 if len(ids) > 15 else 10)
    bx.grid(True, alpha=0.3)
    bx.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check_ticks(rec: Recording, tl: Timeline, t0: float, duration_s: float) -> bool:
    """Whether every controller's recorded formation ticks (its terms' node time ``t``) are the predicted ones."""
    want = np.round(tl.tick + tl.shift_s + t0, 6)  # the ticks' loop times
    for terms in rec.terms.values():
        t = terms.values.get("t")
        if t is None:
            continue
        t = t[(t >= t0 - TOL_S) & (t <= t0 + duration_s + TOL_S)]
        if not np.isin(np.round(t, 6), want).all():
            return False
    return True


def check_flight_errors(mine: Mapping[int, Errors], summary: Mapping[str, Any]) -> list[str]:
    """Where the figures recomputed from the recording differ from summary.json's (empty: nowhere)."""
    bad = []
    for k, e in mine.items():
        s = summary["followers"][str(k)]
        if not (math.isclose(e.rms, s["rms_position_error_m"], rel_tol=1e-9, abs_tol=1e-12)
                and math.isclose(e.final, s["final_position_error_m"], rel_tol=1e-9, abs_tol=1e-12)):
            bad.append(f"follower {k}: recomputed {e}, summary.json rms {s['rms_position_error_m']}, "
                       f"final {s['final_position_error_m']}")
    return bad


def analyse(folder: Path, variants: bool, fly_figures: dict[str, Any] | None = None) -> dict[str, Any]:
    """Compare the lockstep flight in ``folder`` with the offline runs; print the tables; returns the figures."""
    summary = json.loads((folder / "summary.json").read_text())
    plan = json.loads((folder / "plan.json").read_text())
    cfg = load_config(summary["config"])
    n = len(cfg.agents)
    duration, window = float(summary["duration_s"]), float(summary["rms_window_start_s"])
    mock = next(p for p in plan["processes"] if p["kind"] == "mock")
    timing = mock_timing(mock["parameters"], cfg)
    w = time.perf_counter()
    rec = read_recording(folder / "flight.mcap", node_time=True)
    read_s = time.perf_counter() - w
    if rec.t0 is None:
        raise SystemExit(f"compare_lockstep: {folder}: no formation start in the recording")
    bad = check_flight_errors(flight_errors(rec, cfg, duration, window), summary)
    if bad:  # the comparison computes the flight's figures as the report does: they must be summary.json's
        raise SystemExit("compare_lockstep: " + "; ".join(bad))
    out, tl = run_offline(cfg, rec, timing, duration, window, variants)
    ticks_ok = check_ticks(rec, tl, float(rec.t0), duration)
    figs = fly_figures or bench_lockstep.figures(n, folder)
    main = out[0].comparison
    ok = passes(main)
    print(f"\n== {cfg.name}: {n} vehicles, formation {duration:g} s, RMS over [{window:g}, {duration:g}] s, "
          f"final = median of the last {FINAL_WINDOW_S:g} s ({folder})")
    cpu = figs["cpu_ms_per_vehicle_per_sim_s"]
    print(f"lockstep flight: real-time factor {figs['rtf']} ({figs['sim_s']:.1f} sim s in {figs['lockstep_wall_s']} "
          f"wall s), CPU {'n/a' if cpu is None else f'{cpu:.1f}'} ms per vehicle per sim s (mock_fleet + "
          f"formation), lockstep faults {figs['faults'] or 'none'}; t0 = {rec.t0:.3f} s, first formation tick "
          f"t0 + {(tl.start_s - rec.t0) * 1e3:.0f} ms (the offline start), "
          f"formation ticks as predicted: {'yes' if ticks_ok else 'NO'}")
    print(format_table(main))
    print(f"largest offline - flight position difference, any vehicle, any stamp: {out[0].track_difference_m:.2e} m "
          f"(recording read in {read_s:.1f} s)")
    if variants:
        print(f"{'offline run':<100} {'RMS ratio med':>13} {'worst':>7} {'final med':>9} {'wall s':>6}")
        for v in out:
            c = v.comparison
            print(f"{v.label:<100} {c.median():>13.4f} {c.worst()[1]:>7.4f} {c.median('final'):>9.4f} "
                  f"{v.wall_s:>6.1f}")
    k, wr = main.worst()
    kf, wf = main.worst("final")
    print(f"{'PASS' if ok else 'FAIL'}: every follower's RMS and final error within {BOUND:.0%} of the flight's "
          f"(RMS ratio median {main.median():.5f}, worst {wr:.5f} (follower {k}); final median "
          f"{main.median('final'):.5f}, worst {wf:.5f} (follower {kf}))", flush=True)
    return {
        "folder": str(folder), "config": cfg.name, "n": n, "duration_s": duration, "rms_window_start_s": window,
        "flight_key": flight_key(plan),
        "t0_s": rec.t0, "pass": ok, "ticks_as_predicted": ticks_ok,
        "track_difference_m": out[0].track_difference_m,
        "lockstep": {k2: figs[k2] for k2 in ("rtf", "sim_s", "lockstep_wall_s", "flight_wall_s",
                                             "cpu_ms_per_vehicle_per_sim_s", "cpu_s", "faults", "ok")
                     if k2 in figs},
        "followers": {str(k2): {"flight_rms_m": main.flight[k2].rms, "offline_rms_m": main.offline[k2].rms,
                                "rms_ratio": main.rms_ratio[k2], "flight_final_m": main.flight[k2].final,
                                "offline_final_m": main.offline[k2].final, "final_ratio": main.final_ratio[k2]}
                      for k2 in main.flight},
        "variants": [{"label": v.label, "rms_ratio_median": v.comparison.median(),
                      "rms_ratio_worst": v.comparison.worst()[1], "final_ratio_median": v.comparison.median("final"),
                      "rms_ratio": v.comparison.rms_ratio, "offline_rms_m": {
                          str(a): e.rms for a, e in v.comparison.offline.items()}} for v in out],
        "_variants": out,
    }


def docs_section(results: Sequence[Mapping[str, Any]]) -> tuple[str, str]:
    """The section name (``compare_lockstep_n30_60s``) and the Markdown of docs/measurements.md for ``results``."""
    def ratios(r: Mapping[str, Any], key: str) -> str:
        vals = [f[key] for f in r["followers"].values()]
        worst = max(vals, key=lambda v: abs(v - 1.0))
        return f"{statistics.median(vals):.5f} ({worst:.5f})"

    lines = ["| config | vehicles | formation [s] | RMS offline / flight, median (worst) | final offline / flight, "
             "median (worst) | largest position difference [m] | real-time mock model / flight RMS, median | "
             "real-time factor | CPU per vehicle per simulated s [ms] | within the bound |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        ls = r["lockstep"]
        rt = next((v["rms_ratio_median"] for v in r["variants"] if v["label"].strip().startswith("the real-time")),
                  None)
        cpu = ls.get("cpu_ms_per_vehicle_per_sim_s")
        lines.append(f"| {r['config']} | {r['n']} | {r['duration_s']:g} | {ratios(r, 'rms_ratio')} | "
                     f"{ratios(r, 'final_ratio')} | {r['track_difference_m']:.1e} | "
                     f"{'n/a' if rt is None else f'{rt:.2f}'} | {ls.get('rtf')} | "
                     f"{'n/a' if cpu is None else f'{cpu:.0f}'} | {'yes' if r['pass'] else 'no'} ({BOUND:.0%}) |")
    lines += ["", *same_flights(results)]
    sizes = "_".join(f"n{n}" for n in dict.fromkeys(r["n"] for r in results))
    name = f"compare_lockstep_{sizes}_{results[0]['duration_s']:g}s".replace(".", "_")
    return name, "\n".join(lines).rstrip("\n")


def flight_key(plan: Mapping[str, Any]) -> str:
    """What makes two flights the same flight: every process's parameters and node parameters (plan.json), but for
    the output-dependent ones (the config file's path, the MAVLink port offset)."""
    skip = ("config_file", "mavlink_port_offset")
    return json.dumps([[p["name"], {k: v for k, v in sorted(p["parameters"].items()) if k not in skip},
                        p.get("node_parameters", {})] for p in plan["processes"]], sort_keys=True)


def same_flights(results: Sequence[Mapping[str, Any]]) -> list[str]:
    """For flights of one config, size, duration and parameters: the largest relative difference of a follower's
    RMS and final error between them (lockstep flights should be deterministic: 0)."""
    lines = []
    groups: dict[tuple[str, int, float, str], list[Mapping[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["config"], r["n"], r["duration_s"], r["flight_key"]), []).append(r)
    for (name, n, d, _), rs in groups.items():
        if len(rs) < 2:
            continue
        worst = 0.0
        for r in rs[1:]:
            for k, f in r["followers"].items():
                f0 = rs[0]["followers"][k]
                for key in ("flight_rms_m", "flight_final_m"):
                    worst = max(worst, abs(f[key] - f0[key]) / max(abs(f0[key]), 1e-300))
        rtf = ", ".join(f"{r['lockstep'].get('rtf')}" for r in rs)
        same = "bit-identical" if worst == 0.0 else "NOT identical"
        lines.append(f"{name} ({n} vehicles, {d:g} s), {len(rs)} flights: largest relative difference of a "
                     f"follower's RMS or final error between them {worst:.1e} ({same}); real-time factors {rtf}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--sizes", "--n", type=int, nargs="+", default=[30], help="formation sizes (3: paper_flight)")
    ap.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, help="formation phase [s]")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "compare_lockstep")
    ap.add_argument("--flight", type=Path, action="append", default=[], metavar="DIR",
                    help="compare an existing lockstep flight folder (summary.json, plan.json, flight.mcap) instead "
                    "of flying (repeatable)")
    ap.add_argument("--cpus", default=None, help="taskset -c list for the flights, e.g. 0,1")
    ap.add_argument("--plot", type=Path, default=None, help="figure of the last comparison (PNG)")
    ap.add_argument("--no-variants", dest="variants", action="store_false",
                    help="only the lockstep model (no runs without its effects, no real-time model)")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the table into its section of docs/measurements.md (or PATH)")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0.0):
        ap.error("--duration must be > 0")
    if not args.flight and len(args.sizes) > 4:
        ap.error("at most 4 sizes (domain ids 90-93)")
    results = []
    if args.flight:
        for folder in args.flight:
            results.append(analyse(folder, args.variants))
    else:
        for i, n in enumerate(args.sizes):
            print(f"flying {n} vehicles in lockstep, {args.duration:g} s of formation ...", flush=True)
            figs = bench_lockstep.fly(n, args.duration, args.out, args.cpus, domain_id=DOMAIN_ID + i,
                                      port_offset=PORT_OFFSET + 100 * i)
            if not figs["ok"]:
                print(f"compare_lockstep: the {n}-vehicle flight failed: {figs['message']}")
                return 1
            results.append(analyse(args.out / f"n{n}", args.variants, figs))
    for line in same_flights(results):
        print(line)
    if args.plot is not None and results:
        r = results[-1]
        vs = r["_variants"]
        realtime = next((v.comparison for v in vs if v.label.strip().startswith("the real-time")), None)
        plot(vs[0].comparison, args.plot,
             f"{r['config']}: {r['n']} vehicles, {r['duration_s']:g} s of formation flown in lockstep vs the offline "
             f"simulator from the same start\nRMS over [{r['rms_window_start_s']:g}, {r['duration_s']:g}] s "
             f"(scripts/compare_lockstep.py; real-time factor {r['lockstep'].get('rtf')})", realtime)
        print(f"figure: {args.plot}")
    args.out.mkdir(parents=True, exist_ok=True)
    doc = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    (args.out / "compare_lockstep.json").write_text(json.dumps(doc, indent=2) + "\n")
    if args.write_docs and results:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        name, table = docs_section(results)
        write_measurement(args.write_docs, name, table, command_line(None if argv is None else [__file__, *argv]))
    return 0 if all(r["pass"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
