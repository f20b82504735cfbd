"""Pure tests of the mission / safety state machine (no ROS, no MAVLink)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.supervision.mission import (
    Command,
    CommandFeedback,
    Mission,
    MissionSettings,
    Observation,
    Phase,
    Step,
    Stream,
    TickClock,
    VehicleStatus,
    accept_start,
    formation_start,
    inside_box,
    shutdown_command,
    stale_ids,
)

pytestmark = pytest.mark.unit

DT = 1.0 / 33.0
SETTINGS = MissionSettings(duration_s=5.0, hold_before_land_s=1.0, ready_hold_s=0.5, prestream_s=1.0)


class Sim:
    """A scripted vehicle that answers commands the way PX4 does (accept, then the heartbeat shows it)."""

    def __init__(self, mission: Mission) -> None:
        self.m = mission
        self.t = 0.0
        self.status = VehicleStatus(alive=True, armed=False, mode="HOLD", on_ground=True)
        self.ack: CommandFeedback | None = None
        self.obs = Observation(t=0.0, link=self.status, altitude_error=1.0)
        self.refuse: set[Command] = set()
        self.silent: set[Command] = set()  # commands that never get an answer
        self.climb_error = 0.05  # |z - z*(0)| once PX4 holds after the take-off [m]
        self.log: list[Step] = []
        self.commands: list[Command] = []

    def react(self, cmd: Command) -> None:
        self.commands.append(cmd)
        if cmd in self.silent:
            self.ack = CommandFeedback(cmd, done=False, ok=False)
            return
        if cmd in self.refuse:
            self.ack = CommandFeedback(cmd, done=True, ok=False, reason="TEMPORARILY_REJECTED")
            return
        self.ack = CommandFeedback(cmd, done=True, ok=True)
        st = self.status
        if cmd == Command.ARM:
            st = replace(st, armed=True)
        elif cmd == Command.TAKEOFF:
            st = replace(st, mode="TAKEOFF", on_ground=False)  # climbs, then holds (see run())
            self.obs = replace(self.obs, altitude_error=self.climb_error)
        elif cmd == Command.OFFBOARD:
            st = replace(st, mode="OFFBOARD")
        elif cmd == Command.HOLD:
            st = replace(st, mode="HOLD")
        elif cmd == Command.LAND:
            st = replace(st, mode="LAND", armed=False, on_ground=True)
        self.status = st

    def run(self, seconds: float, **obs_changes: object) -> Step:
        step = None
        for _ in range(round(seconds / DT)):
            self.t += DT
            self.obs = replace(self.obs, t=self.t, link=self.status, ack=self.ack, **obs_changes)  # type: ignore[arg-type]
            step = self.m.step(self.obs)
            if self.status.mode == "TAKEOFF" and Command.TAKEOFF not in self.silent:
                self.status = replace(self.status, mode="HOLD")  # PX4: take-off done -> AUTO.LOITER
            self.log.append(step)
            if step.command is not None:
                self.react(step.command)
        assert step is not None
        return step

    def phases(self) -> list[Phase]:
        out: list[Phase] = []
        for s in self.log:
            if not out or out[-1] != s.phase:
                out.append(s.phase)
        return out


def fly_to_ready(sim: Sim) -> None:
    sim.run(3.5)
    assert sim.m.phase == Phase.READY
    assert sim.log[-1].ready


def test_happy_path_runs_every_phase_in_order_and_finishes_with_success() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    step = sim.run(1.0, t0=sim.t + 0.5)
    assert step.phase == Phase.FORMATION and step.stream == Stream.LAW
    step = sim.run(6.0)
    assert step.finished and step.success and step.phase == Phase.DONE
    assert sim.phases() == [
        Phase.PRESTREAM, Phase.ARMING, Phase.TAKEOFF, Phase.READY, Phase.OFFBOARD, Phase.FORMATION,
        Phase.LANDING, Phase.DONE,
    ]
    assert sim.commands == [Command.ARM, Command.TAKEOFF, Command.OFFBOARD, Command.LAND]
    assert sim.m.failures == ()


def test_streams_hover_before_offboard_and_law_in_formation() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.status = replace(sim.status, alive=False)
    sim.run(0.5)
    sim.status = replace(sim.status, alive=True)
    sim.run(3.5)
    streams = {s.phase: s.stream for s in sim.log}
    assert streams[Phase.WAIT_LINK] == Stream.NONE
    assert streams[Phase.PRESTREAM] == streams[Phase.ARMING] == streams[Phase.TAKEOFF] == Stream.HOVER
    # the stream runs for prestream_s before ARM is issued (PX4: OFFBOARD needs a live stream)
    first_stream = next(k for k, s in enumerate(sim.log) if s.stream != Stream.NONE)
    arm = next(k for k, s in enumerate(sim.log) if s.command == Command.ARM)
    assert (arm - first_stream) * DT >= SETTINGS.prestream_s - DT


def test_formation_lasts_the_configured_duration() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    t0 = sim.t + 0.2
    sim.run(8.0, t0=t0)
    k_land = next(k for k, s in enumerate(sim.log) if s.command == Command.LAND)
    t_land = (k_land + 1) * DT
    assert t_land - t0 == pytest.approx(SETTINGS.duration_s, abs=2 * DT)


def test_waits_for_link_and_fresh_data_then_times_out() -> None:
    settings = replace(SETTINGS, link_timeout_s=2.0)
    sim = Sim(Mission(settings))
    sim.status = replace(sim.status, alive=False)
    step = sim.run(1.0)
    assert step.phase == Phase.WAIT_LINK and "no heartbeat" in step.faults
    sim.status = replace(sim.status, alive=True)
    step = sim.run(0.5, stale=(2,))
    assert step.phase == Phase.WAIT_LINK and step.faults == ("neighbour 2 stale",)
    step = sim.run(1.0, stale=(2,))
    assert step.phase == Phase.FAILED and step.finished and not step.success
    assert sim.commands == []


@pytest.mark.parametrize(
    ("refuse", "silent", "expect_cmds"),
    [
        ({Command.ARM}, set(), [Command.ARM]),
        (set(), {Command.ARM}, [Command.ARM]),
    ],
)
def test_arming_refused_or_unanswered_fails_on_the_ground(
    refuse: set[Command], silent: set[Command], expect_cmds: list[Command]
) -> None:
    sim = Sim(Mission(SETTINGS))
    sim.refuse, sim.silent = refuse, silent
    step = sim.run(SETTINGS.prestream_s + SETTINGS.arm_timeout_s + 1.0)
    assert step.phase == Phase.FAILED and not step.success
    assert sim.commands == expect_cmds
    assert any("arming" in f for f in sim.m.failures)


def test_takeoff_refused_lands() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.refuse = {Command.TAKEOFF}
    step = sim.run(4.0)
    assert sim.commands == [Command.ARM, Command.TAKEOFF, Command.LAND]
    assert step.phase == Phase.FAILED
    assert any("take-off refused" in f for f in sim.m.failures)


def test_takeoff_timeout_lands() -> None:
    settings = replace(SETTINGS, takeoff_timeout_s=2.0)
    sim = Sim(Mission(settings))
    sim.silent = {Command.TAKEOFF}
    sim.run(1.2 + 1.9)
    assert sim.m.phase == Phase.TAKEOFF
    step = sim.run(1.0)
    assert sim.commands[-1] == Command.LAND and step.phase == Phase.FAILED
    assert any("take-off timed out" in f for f in sim.m.failures)


def test_takeoff_needs_the_start_altitude() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.climb_error = 1.0
    sim.run(2.0)  # take-off accepted and holding, but not high enough yet
    assert sim.m.phase == Phase.TAKEOFF
    sim.run(0.1, altitude_error=0.1)
    assert sim.m.phase == Phase.READY


def test_no_start_announced_times_out_and_lands() -> None:
    settings = replace(SETTINGS, start_timeout_s=3.0)
    sim = Sim(Mission(settings))
    fly_to_ready(sim)
    step = sim.run(2.5)
    assert step.phase == Phase.FAILED and sim.commands[-1] == Command.LAND
    assert any("no formation start" in f for f in sim.m.failures)


def test_offboard_refused_or_not_shown_goes_to_hold_then_lands_at_the_end() -> None:
    for refuse, silent in (({Command.OFFBOARD}, set()), (set(), {Command.OFFBOARD})):
        sim = Sim(Mission(SETTINGS))
        fly_to_ready(sim)
        sim.refuse, sim.silent = refuse, silent
        t0 = sim.t + 0.1
        sim.run(SETTINGS.mode_timeout_s + 0.5, t0=t0)
        assert sim.m.phase == Phase.SAFE_HOLD
        assert sim.commands[-2:] == [Command.OFFBOARD, Command.HOLD]
        step = sim.run(SETTINGS.duration_s, t0=t0)  # the fault cleared: hold until the formation end, then land
        assert step.phase == Phase.FAILED and sim.commands[-1] == Command.LAND


def test_stale_neighbour_in_formation_holds_then_lands_if_it_persists() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    t0 = sim.t + 0.1
    sim.run(1.0, t0=t0)
    assert sim.m.phase == Phase.FORMATION
    step = sim.run(DT, stale=(2,))
    assert step.phase == Phase.SAFE_HOLD and step.command == Command.HOLD
    assert step.stream == Stream.LAW  # the law (collision term included) flies until PX4 shows HOLD
    sim.run(SETTINGS.hold_before_land_s - 3 * DT, stale=(2,))
    assert sim.m.phase == Phase.SAFE_HOLD
    sim.run(4 * DT, stale=(2,))
    assert sim.commands[-1] == Command.LAND
    step = sim.run(0.2, stale=(2,))
    assert step.phase == Phase.FAILED and step.finished and not step.success
    assert any("neighbour 2 stale" in f for f in sim.m.failures)


def test_neighbour_back_after_hold_does_not_resume_formation() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    t0 = sim.t + 0.1
    sim.run(1.0, t0=t0)
    sim.run(0.3, stale=(3,))
    assert sim.m.phase == Phase.SAFE_HOLD
    sim.run(2.0, stale=())  # fresh again, longer than hold_before_land_s
    assert sim.m.phase == Phase.SAFE_HOLD
    assert Command.OFFBOARD not in sim.commands[sim.commands.index(Command.HOLD):]
    step = sim.run(SETTINGS.duration_s, stale=())
    assert step.phase == Phase.FAILED and sim.commands[-1] == Command.LAND


@pytest.mark.parametrize(
    ("fault", "text"),
    [
        ({"own_fresh": False}, "own motion capture stale"),
        ({"in_geofence": False}, "outside the geofence"),
        ({"command_fault": "u_star: contains a non-finite value"}, "bad command: u_star"),
    ],
)
def test_every_fault_in_formation_goes_to_hold(fault: dict[str, object], text: str) -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    step = sim.run(DT, **fault)
    assert step.phase == Phase.SAFE_HOLD and step.command == Command.HOLD
    assert any(text in f for f in step.faults)


def test_geofence_ignored_on_the_ground() -> None:
    sim = Sim(Mission(SETTINGS))
    step = sim.run(0.5, in_geofence=False)
    assert step.phase == Phase.PRESTREAM and step.faults == ()


def test_hold_refused_lands_at_once() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    sim.refuse = {Command.HOLD}
    sim.run(2 * DT, stale=(2,))
    assert sim.commands[-2:] == [Command.HOLD, Command.LAND]


def test_land_all_lands_from_formation_and_counts_as_success() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    step = sim.run(0.5, land_requested=True)
    assert sim.commands[-1] == Command.LAND and sim.commands.count(Command.LAND) == 1
    assert step.phase == Phase.DONE and step.success


def test_land_all_before_arming_ends_without_commands() -> None:
    sim = Sim(Mission(SETTINGS))
    step = sim.run(0.5, land_requested=True)
    assert step.phase == Phase.DONE and sim.commands == []


def test_autopilot_leaving_offboard_stops_the_stream_and_is_not_fought() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    sim.status = replace(sim.status, mode="RTL")
    step = sim.run(DT)
    assert step.phase == Phase.EXTERNAL and step.command is None and step.stream == Stream.NONE
    sim.status = replace(sim.status, armed=False, on_ground=True)
    step = sim.run(DT)
    assert step.phase == Phase.FAILED


def test_land_is_resent_until_shown() -> None:
    settings = replace(SETTINGS, land_retry_s=0.5, land_timeout_s=2.0)
    sim = Sim(Mission(settings))
    fly_to_ready(sim)
    sim.silent = {Command.LAND}
    sim.run(1.0, land_requested=True)
    assert sim.commands.count(Command.LAND) >= 2
    step = sim.run(1.5, land_requested=True)
    assert step.phase == Phase.FAILED and "landing not confirmed" in sim.m.failures[-1]


def test_shutdown_in_offboard_commands_hold_only_there() -> None:
    assert shutdown_command(VehicleStatus(True, True, "OFFBOARD")) == Command.HOLD
    # OFFBOARD accepted, the 1 Hz heartbeat still says HOLD: the stream would stop all the same
    assert shutdown_command(VehicleStatus(True, True, "HOLD"), offboard_requested=True) == Command.HOLD
    assert shutdown_command(VehicleStatus(True, False, "HOLD"), offboard_requested=True) is None
    assert shutdown_command(VehicleStatus(False, True, "OFFBOARD")) == Command.HOLD  # try even if heartbeat late
    assert shutdown_command(VehicleStatus(True, True, "HOLD")) is None
    assert shutdown_command(VehicleStatus(True, False, "OFFBOARD")) is None


def test_helpers() -> None:
    assert stale_ids(10.0, {1: 9.8, 2: 9.6, 3: None}, 0.3) == (2, 3)
    assert inside_box([0.0, 1.0, -1.0], (-1.0, -1.0, -2.0), (1.0, 1.0, 0.0))
    assert not inside_box([0.0, 1.5, -1.0], (-1.0, -1.0, -2.0), (1.0, 1.0, 0.0))
    assert formation_start(5.0, {1: True, 2: True}, [1, 2, 3], 1.0) is None
    assert formation_start(5.0, {1: True, 2: True, 3: True}, [1, 2, 3], 1.0) == 6.0


def test_tick_clock_counts_late_ticks_once_per_stall() -> None:
    # rcl timers keep their grid: after a stall the next call is the first grid point after now (0.21, 0.24)
    clock = TickClock(0.03)
    starts = [0.0, 0.03, 0.06, 0.0905, 0.2, 0.21, 0.24]
    timings = [clock.tick(t) for t in starts]
    assert [t.late for t in timings] == [False, False, False, False, True, False, False]
    assert clock.late_ticks == 1 and clock.ticks == 7
    assert math.isnan(timings[0].period_s) and timings[1].period_s == pytest.approx(0.03)


def test_tick_clock_one_skipped_period_is_one_late_tick() -> None:
    # the grid point 0.09 was skipped: the tick at 0.12 ran for it (late), the following ones are on time
    clock = TickClock(0.03)
    timings = [clock.tick(t) for t in [0.0, 0.03, 0.06, 0.12, 0.15, 0.18, 0.21]]
    assert [t.late for t in timings] == [False, False, False, True, False, False, False]
    assert clock.late_ticks == 1


def test_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="duration_s"):
        MissionSettings(duration_s=0.0)
    with pytest.raises(ConfigError, match="hold_before_land_s"):
        MissionSettings(duration_s=1.0, hold_before_land_s=float("nan"))


def test_takeoff_not_done_on_the_hold_shown_before_the_climb() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.silent = {Command.TAKEOFF}  # the command hangs: the heartbeat still shows the boot HOLD, on the ground
    sim.run(1.5)
    assert sim.m.phase == Phase.TAKEOFF
    # accepted, altitude fine, mode HOLD - but PX4 never showed TAKEOFF or in-air: not done
    sim.ack = CommandFeedback(Command.TAKEOFF, done=True, ok=True)
    sim.status = replace(sim.status, on_ground=False)  # EXTENDED_SYS_STATE is faster than the heartbeat
    sim.run(0.3, altitude_error=0.0)
    assert sim.m.phase == Phase.TAKEOFF
    sim.status = replace(sim.status, mode="TAKEOFF", on_ground=False)
    sim.run(DT, altitude_error=0.0)
    sim.status = replace(sim.status, mode="HOLD")
    sim.run(DT, altitude_error=0.0)
    assert sim.m.phase == Phase.READY


def test_short_gap_on_the_ground_delays_arming_only() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.run(0.5)
    assert sim.m.phase == Phase.PRESTREAM
    step = sim.run(1.0, own_fresh=False)
    assert step.phase == Phase.PRESTREAM and step.stream == Stream.HOVER and sim.commands == []
    sim.run(DT, own_fresh=True)
    assert sim.commands == [Command.ARM]


def test_transient_fault_while_ready_withholds_readiness_without_hold() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    step = sim.run(0.3, stale=(2,))
    assert step.phase == Phase.READY and not step.ready and sim.commands[-1] == Command.TAKEOFF
    step = sim.run(DT, stale=())
    assert step.phase == Phase.READY and step.ready
    sim.run(SETTINGS.hold_before_land_s + 2 * DT, stale=(2,))  # persists: land
    assert sim.commands[-1] == Command.LAND
    assert any("fault persists while holding" in f for f in sim.m.failures)


def test_takeoff_done_without_seeing_takeoff_after_the_confirmation_time() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.silent = {Command.TAKEOFF}
    sim.run(1.2)
    assert sim.m.phase == Phase.TAKEOFF
    sim.ack = CommandFeedback(Command.TAKEOFF, done=True, ok=True)
    sim.status = replace(sim.status, on_ground=False)  # a short climb fell between two heartbeats
    sim.run(1.0, altitude_error=0.0)
    assert sim.m.phase == Phase.TAKEOFF
    sim.run(1.5, altitude_error=0.0)
    assert sim.m.phase == Phase.READY


# ---------------------------------------------------------------------------------------------- failure propagation


def test_a_failed_watched_vehicle_in_formation_holds_then_lands() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    step = sim.run(DT, peer_faults=("vehicle 1 SAFE_HOLD",))
    assert step.phase == Phase.SAFE_HOLD and step.command == Command.HOLD
    assert "vehicle 1 SAFE_HOLD" in step.faults
    step = sim.run(SETTINGS.hold_before_land_s + 0.5)
    assert step.finished and not step.success and sim.commands[-1] == Command.LAND


def test_a_failed_watched_vehicle_before_the_start_withholds_readiness_then_lands() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    step = sim.run(DT, peer_faults=("vehicle 1 FAILED",))
    assert step.phase == Phase.READY and not step.ready  # not ready: the leader cannot start the formation
    step = sim.run(SETTINGS.hold_before_land_s + 0.5)
    assert step.phase in (Phase.LANDING, Phase.FAILED) and Command.OFFBOARD not in sim.commands


def test_a_watched_vehicle_landing_as_planned_ends_the_formation_with_success() -> None:
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    step = sim.run(0.5, peers_ended=(1,))
    assert Command.HOLD not in sim.commands and sim.commands[-1] == Command.LAND
    assert step.phase == Phase.DONE and step.success and sim.m.failures == ()


def test_a_land_all_does_not_fight_the_autopilot_or_a_pilot() -> None:
    """EXTERNAL (PX4 or a pilot took over): a land-all changes nothing; no LAND, no stream."""
    sim = Sim(Mission(SETTINGS))
    fly_to_ready(sim)
    sim.run(1.0, t0=sim.t + 0.1)
    sim.status = replace(sim.status, mode="POSCTL")
    step = sim.run(DT)
    assert step.phase == Phase.EXTERNAL
    n = len(sim.commands)
    step = sim.run(4.0, land_requested=True)
    assert step.phase == Phase.EXTERNAL and step.stream == Stream.NONE and len(sim.commands) == n


def test_a_watched_vehicle_never_heard_from_withholds_readiness() -> None:
    sim = Sim(Mission(SETTINGS))
    sim.run(3.5, peers_missing=True)
    assert sim.m.phase == Phase.READY and not sim.log[-1].ready and sim.log[-1].faults == ()
    step = sim.run(DT, peers_missing=False)
    assert step.ready


def test_only_the_first_plausible_start_time_is_taken() -> None:
    now = 100.0
    assert accept_start(101.0, None, now) is None
    assert accept_start(101.0, 101.0, now) is None  # the same one again (latched, re-sent)
    assert "second start" in str(accept_start(150.0, 101.0, now))  # cannot move the formation's start
    assert "in the past" in str(accept_start(90.0, None, now))  # would end the formation at once
    assert "ahead" in str(accept_start(2.0**31, None, now))  # would keep the vehicles hovering
    assert "finite" in str(accept_start(math.nan, None, now))
