"""scripts/compare_lockstep.py, the pure parts (no flight): the replayed lockstep clock against the mock's own
classes, the offline time line, the start state from a recording, the error figures against the report's, the
ratios and the bound, the options; and the simulator's explicit ``timeline`` option it relies on."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fakes import load_script

from bpe_quadrotor_ros.analysis.simulate import sim_agents
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.flight.report import Recording, Track, compute_summary
from bpe_quadrotor_ros.mock.model import MAX_RATE
from bpe_quadrotor_ros.mock.vehicle_core import MocapParams, MockVehicleCore, VehicleSpec
from bpe_quadrotor_ros.sim.simulator import (
    SimOptions,
    physics_grid,
    physics_stop_times,
    sampled_events,
    simulate,
)

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
cl = load_script(ROOT / "scripts" / "compare_lockstep.py")


@pytest.fixture(scope="module")
def cfg():
    return load_config(resolve_config("paper_flight"))


def _replay_core(latency_s: float, seconds: float) -> tuple[list[float], list[float], list[float]]:
    """A mock vehicle core stepped as spin_lockstep steps it (loop times i * 10 ms from 0, ``t_ns * 1e-9``): its
    physics time after each loop step, the capture time of the newest sample it published by then (nan: none) and
    the end time of every physics step it took."""
    spec = VehicleSpec(vehicle_id=1, physics_hz=250.0, mocap=MocapParams(mocap_hz=100.0, mocap_latency_s=latency_s))
    core = MockVehicleCore(spec, 0.0)
    model = core.model
    step = model.step
    ends: list[float] = []

    def logged(sp, dt=None):  # type: ignore[no-untyped-def]
        out = step(sp, dt)
        ends.append(model.t)
        return out

    model.step = logged  # type: ignore[method-assign]
    model_t, newest = [], []
    last = math.nan
    for i in range(int(round(seconds * 100)) + 1):
        n0 = len(ends)
        out = core.step(i * 10_000_000 * 1e-9)
        if len(ends) > n0:
            ends[-1] = model.t  # the last step of a loop step lands on it
        if out.mocap:
            last = out.mocap[-1].capture_time
        model_t.append(model.t)
        newest.append(last)
    return model_t, newest, ends


@pytest.mark.parametrize("latency_s", [0.0, 0.02])
def test_schedule_is_the_mock_cores_clock(latency_s):
    """The replay against the real MockVehicleCore: the loop steps, the samples published, and the physics, which
    is at every loop time exactly (the mock's fix; before it, 2 ms off at every other loop step)."""
    timing = cl.MockTiming(mocap_latency_s=latency_s)
    sch = cl.lockstep_schedule(timing, 5.0)
    model_t, newest, ends = _replay_core(latency_s, 5.0)
    assert len(model_t) == len(sch.tick)
    # the physics time the core reached at every loop step: the loop time, bit for bit
    np.testing.assert_array_equal(np.array(model_t), sch.time(np.arange(len(sch.tick))))
    # the newest published sample (its capture time = the loop time of the step that took it)
    want = np.array([np.nan if j < 0 else j * 0.01 for j in sch.sample])
    np.testing.assert_allclose(np.array(newest), want, atol=1e-9)
    # its physics steps: each 10 ms loop step in 3 equal steps of 3.33 ms (none longer than 4 ms)
    assert len(ends) == 3 * (len(sch.tick) - 1)
    assert np.diff(ends).max() <= 0.004


def test_the_offline_grid_is_the_mock_cores_steps(cfg):
    """The offline run of a lockstep flight steps as the mock's physics does: every loop time a stop
    (Timeline.stops, SimOptions.physics_stops), the same equal steps between: the grid of the run is the core's step
    end times, shifted to the offline start (a tick 3 loop steps after t0 = 4.0 s)."""
    sch = cl.lockstep_schedule(cl.MockTiming(), 10.0)
    tl = cl.lockstep_timeline(sch, 4.0, 3.0)
    _, _, ends = _replay_core(0.0, 7.5)
    start = cl.StartState((1, 2, 3), np.zeros((3, 3)), np.zeros((3, 3)), 0.0)
    o = cl.lockstep_options(cfg, cl.MockTiming(), tl, start)
    ev = sampled_events(o)
    grid = physics_grid(physics_stop_times(o, ev), o.dt)
    np.testing.assert_array_equal(physics_stop_times(o, ev), tl.stops)  # every loop time, and the ticks among them
    core_steps = np.array(ends)
    core_steps = core_steps[(core_steps > tl.start_s + 1e-9) & (core_steps <= tl.start_s + tl.duration_s + 1e-9)]
    np.testing.assert_allclose(grid[1:] + tl.start_s, core_steps, rtol=0.0, atol=1e-12)
    # and a recorded stamp (a loop time) finds its row of the run exactly
    res = type("R", (), {"t": grid})()
    rows = cl.offline_rows(res, tl.offline_time(sch, np.array([tl.start_s, tl.start_s + 0.5, 7.0])))
    np.testing.assert_allclose(grid[rows], [0.0, 0.5, 7.0 - tl.start_s], atol=1e-12)
    with pytest.raises(ValueError, match="not a time of the offline run"):
        cl.offline_rows(res, np.array([0.0033]))


def test_ticks_are_the_timers_on_the_loop_grid():
    sch = cl.lockstep_schedule(cl.MockTiming(), 10.0)
    ticks_ns = np.flatnonzero(sch.tick) * sch.step_ns
    period_ns = int(1e9 / 33.0)  # rclpy's create_timer(1 / 33)
    n = np.arange(1, len(ticks_ns) + 1)
    assert np.array_equal(ticks_ns, -(-n * period_ns // sch.step_ns) * sch.step_ns)  # ceil to the 10 ms loop
    assert set(np.diff(ticks_ns).tolist()) == {30_000_000, 40_000_000}
    assert sch.tick[: 100 * 3 + 1].sum() == 99  # 33 per simulated second


def test_timeline_offsets_and_latency():
    sch = cl.lockstep_schedule(cl.MockTiming(), 60.0)
    ticks = np.flatnonzero(sch.tick)
    on_tick = next(int(i) for i in ticks if i > 300 and i % 2 == 1)  # a tick at an odd loop step (2 ms off before)
    tl = cl.lockstep_timeline(sch, on_tick * 0.01, 50.0)
    assert tl.shift_s == 0.0 and tl.start_s == pytest.approx(on_tick * 0.01) and tl.first == on_tick
    assert tl.tick[0] == 0.0 and tl.measured[0] == 0.0 and tl.applied[0] == 0.0
    np.testing.assert_array_equal(tl.measured, tl.applied)  # no latency: the tick's own sample, setpoint at once
    np.testing.assert_array_equal(tl.tick, tl.applied)  # the state and the command at the tick's loop time
    # every time on the 10 ms loop grid from the offline start; the stops are every loop time up to the end
    assert np.all(np.abs(np.rint(tl.tick * 100) - tl.tick * 100) < 1e-6)
    assert set(np.rint(np.diff(tl.tick) * 1e3).tolist()) == {30.0, 40.0}
    assert tl.stops[0] == 0.0 and np.diff(tl.stops) == pytest.approx(0.01) and tl.stops[-1] == tl.duration_s
    assert tl.duration_s == pytest.approx(50.0) and np.isin(tl.tick, tl.stops).all()
    np.testing.assert_array_equal(tl.offline_time(sch, np.array([on_tick * 0.01, on_tick * 0.01 + 0.37])),
                                  [0.0, tl.stops[37]])
    # t0 between two ticks: PX4 holds until the first tick after it, where the offline run starts
    between = on_tick + 1
    nxt = int(ticks[ticks > between][0])
    tb = cl.lockstep_timeline(sch, between * 0.01, 5.0)
    assert tb.start_s == pytest.approx(nxt * 0.01) and tb.measured[0] == 0.0 and tb.tick[0] == 0.0
    assert tb.shift_s == pytest.approx((nxt - between) * 0.01)  # the law's formation time there
    assert tb.duration_s == pytest.approx(5.0 - tb.shift_s)
    cl.check_windows(tb.start_s - between * 0.01, 3.0)
    with pytest.raises(ValueError, match="RMS window"):
        cl.check_windows(tb.start_s - between * 0.01, 0.0)
    # with a motion-capture latency a tick measures the sample taken 20 ms before it: its first formation tick
    # then measures a state from before the offline start (PX4 holding), which the comparison refuses
    sch_l = cl.lockstep_schedule(cl.MockTiming(mocap_latency_s=0.02), 12.0)
    tl_ticks = np.flatnonzero(sch_l.tick)
    np.testing.assert_array_equal(sch_l.sample[tl_ticks], tl_ticks - 2)
    for t0_index in (on_tick - 1, on_tick):
        with pytest.raises(ValueError, match="before the first formation tick"):
            cl.lockstep_timeline(sch_l, t0_index * 0.01, 5.0)
    with pytest.raises(ValueError, match="loop time"):
        sch.index(np.array([3.005]))


def test_shifted_trajectory(cfg):
    sh = cl.ShiftedTrajectory(cfg.trajectory, 0.25)
    t = np.array([0.0, 1.0, 7.5])
    for a, b in zip(sh.sample_many(t), cfg.trajectory.sample_many(t + 0.25), strict=True):
        np.testing.assert_array_equal(a, b)
    neg = cl.ShiftedTrajectory(cfg.trajectory, -0.002).sample_many(np.array([0.0]))  # no run has it: clamped
    np.testing.assert_array_equal(neg[0], cfg.trajectory.sample_many(np.array([0.0]))[0])  # clamped at 0
    assert sh.ids == cfg.trajectory.ids


def _track(t, p, v=None):
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    return Track(t, p, t.copy(), p * 0.0 + (1.0 if v is None else np.asarray(v, dtype=float)))


def test_start_state_exact_and_interpolated():
    t = [1.00, 1.01, 1.02]
    p = [[0.0, 0.0, -1.0], [0.1, 0.0, -1.0], [0.3, 0.0, -1.0]]
    rec = Recording({1: _track(t, p), 2: _track(t, np.array(p) + 1.0)}, 1.01, {}, {}, [])
    st = cl.start_state(rec, [1, 2])
    np.testing.assert_array_equal(st.p, [[0.1, 0.0, -1.0], [1.1, 1.0, 0.0]])
    assert st.max_offset_s == 0.0
    rec2 = Recording(rec.tracks, 1.015, {}, {}, [])
    st2 = cl.start_state(rec2, [1, 2])
    np.testing.assert_allclose(st2.p[0], [0.2, 0.0, -1.0])
    assert st2.max_offset_s == pytest.approx(0.005)
    for bad, match in ((Recording(rec.tracks, 1.5, {}, {}, []), "does not cover"),
                       (Recording(rec.tracks, None, {}, {}, []), "no formation start")):
        with pytest.raises(ValueError, match=match):
            cl.start_state(bad, [1, 2])
    with pytest.raises(ValueError, match="vehicle 3"):
        cl.start_state(rec, [1, 2, 3])


def test_flight_errors_are_the_reports(cfg):
    """The figures the comparison computes for the flight (and, the same way, for the offline run) are
    compute_summary's, on a synthetic recording with errors that vary in time."""
    t0, dur = 2.0, 12.0
    t = np.round(np.arange(0.0, 16.0, 0.01), 9)
    rng = np.random.default_rng(3)
    tracks = {}
    for k in (1, 2, 3):
        p_star = cfg.trajectory.sample_many(np.maximum(t - t0, 0.0))[0][:, k - 1, :]
        tracks[k] = _track(t, p_star + rng.normal(0.0, 0.01 * k, p_star.shape) * (1.0 + t[:, None] / 5.0))
    rec = Recording(tracks, t0, {}, {}, [])
    summary = compute_summary(rec, cfg, duration_s=dur)
    mine = cl.flight_errors(rec, cfg, dur, float(summary["rms_window_start_s"]))
    assert set(mine) == {2, 3}
    assert cl.check_flight_errors(mine, summary) == []
    other = cl.flight_errors(rec, cfg, dur, 0.0)  # another window: must be caught
    assert cl.check_flight_errors(other, summary)


def test_compare_ratios_and_the_bound():
    E = cl.Errors
    flight = {2: E(0.010, 0.004), 3: E(0.020, 0.010)}
    c = cl.compare(flight, {2: E(0.012, 0.004), 3: E(0.019, 0.010)})
    assert c.rms_ratio == {2: pytest.approx(1.2), 3: pytest.approx(0.95)}
    assert c.median() == pytest.approx(1.075)
    assert c.worst() == (2, pytest.approx(1.2))
    assert c.within(0.2001) and cl.passes(c, 0.2001)
    c2 = cl.compare(flight, {2: E(0.0121, 0.004), 3: E(0.019, 0.010)})
    assert not c2.within(0.2) and not cl.passes(c2)
    c3 = cl.compare(flight, {2: E(0.010, 0.0049), 3: E(0.020, 0.010)})  # RMS equal, a final error 22 % off
    assert c3.within(0.2) and not cl.passes(c3)
    assert c3.worst("final") == (2, pytest.approx(1.225))
    low = cl.compare(flight, {2: E(0.0079, 0.004), 3: E(0.020, 0.010)})
    assert not low.within(0.2) and low.worst() == (2, pytest.approx(0.79))
    exact = cl.compare({2: E(0.5, 0.5)}, {2: E(0.625, 0.375)})  # ratios 1.25 and 0.75, exact in binary
    assert exact.within(0.25) and exact.within(0.25, "final") and not exact.within(0.2499)
    with pytest.raises(ValueError, match="followers differ"):
        cl.compare(flight, {2: E(0.01, 0.01)})


def test_mock_timing_from_the_plan(cfg):
    t = cl.mock_timing({"clock": "lockstep", "mocap_hz": 100.0}, cfg)
    assert t == cl.MockTiming(control_hz=33.0)
    assert cl.mock_timing({"clock": "lockstep", "mocap_hz": 200.0}, cfg).loop_hz == 200.0  # raised to mocap_hz
    with pytest.raises(ValueError, match="not a lockstep flight"):
        cl.mock_timing({}, cfg)
    for name, value in (("mocap_pos_std", 0.001), ("wind", [0.1, 0.0, 0.0]), ("mass_scale", 1.1)):
        with pytest.raises(ValueError, match=name):
            cl.mock_timing({"clock": "lockstep", name: value}, cfg)


def test_lockstep_options(cfg):
    sch = cl.lockstep_schedule(cl.MockTiming(), 10.0)
    tl = cl.lockstep_timeline(sch, 4.0, 3.0)
    p = np.arange(9.0).reshape(3, 3)
    start = cl.StartState((1, 2, 3), p, -p, 0.0)
    o = cl.lockstep_options(cfg, cl.MockTiming(), tl, start)
    assert o.timeline is not None and o.timeline[0] is tl.tick and o.physics_stops is tl.stops
    assert (o.dt, o.integrator, o.control_hz, o.rate_tau, o.thrust_tau) == (0.004, "midpoint", 33.0, 0.02, 0.0)
    assert o.thrust_curve == cfg.agents[0].vehicle.thrust_curve and o.mavlink_float32 and o.max_rate == MAX_RATE
    assert (o.control_jitter, o.mocap_latency, o.command_latency, o.mocap_hz, o.autopilot_hz) == (0, 0, 0, None, None)
    assert o.initial_p is p and o.initial_v is not None and o.duration == pytest.approx(3.0)


def test_simulator_timeline_is_the_event_line(cfg):
    """An explicit timeline equal to the one the options make gives the same run; another one changes it; bad
    ones are refused."""
    base = SimOptions(duration=2.0, dt=0.004, control_hz=33.0, rate_tau=0.02, integrator="midpoint",
                      position_offset=0.3, velocity_offset=0.0)
    effects = replace(base, mocap_hz=100.0, autopilot_hz=100.0, vehicle_clock_phase=0.0)
    ev = sampled_events(effects)
    line = (ev.tick, ev.measured, ev.applied)
    loop = 0.0 + np.arange(201) * (1.0 / 100.0)  # the loop times the options stop the physics at
    agents = sim_agents(cfg)
    a = simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, effects)
    b = simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, replace(base, timeline=line, physics_stops=loop))
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.p, b.p)
    # without the loop times as stops the physics steps differently between the events: another run, to rounding
    d = simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, replace(base, timeline=line))
    assert len(d.t) < len(a.t) and np.abs(d.p[-1] - a.p[-1]).max() < 1e-5
    later = (ev.tick, ev.measured, ev.applied + 0.008)
    c = simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, replace(base, timeline=later, physics_stops=loop))
    assert np.abs(c.p - a.p).max() > 1e-5
    z = np.zeros(3)
    for bad, match in ((replace(effects, timeline=line), "replaces mocap_hz, autopilot_hz"),
                       (replace(base, timeline=(z, np.array([0.0, 0.1, 0.05]), np.array([0.1, 0.2, 0.3]))),
                        "non-decreasing"),
                       (replace(base, timeline=(z, z + 0.1, z)), "before the state"),
                       (replace(base, timeline=(z, z[:2], z)), "one length")):
        with pytest.raises(InputError, match=match):
            simulate(agents, cfg.trajectory, cfg.collision, cfg.limits, bad)
