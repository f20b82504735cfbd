"""The link's protocol state machine (``supervision.link_session.LinkSession``), driven with explicit times: no sockets,
no threads, no sleeps.

What is checked: our heartbeat schedule; command accept, resends after ``command_timeout_s`` with the confirmation
count, timeout after all retries, the IN_PROGRESS extension, the STATUSTEXT grace window of a rejection (also
chunked texts), mode confirmation by a later HEARTBEAT, the offboard precondition, link loss and regain (also a
gap the ticker missed), the stream-rate plan (one request at a time, its own lane, re-requested after a loss and
a reboot, given up on a vehicle that never answers), ACKs for other clients, close, and settings validation.
"""

from __future__ import annotations

import math

import pytest

from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import VehicleHeartbeat, message_id
from bpe_quadrotor_ros.supervision.link_session import (
    DEFAULT_STREAM_RATES_HZ,
    IN_PROGRESS_TIMEOUT_S,
    LOSS_CHECK_MARGIN_S,
    NOTHING,
    STATUSTEXT_GRACE_S,
    STREAM_GIVE_UP,
    CommandOut,
    CommandOutcome,
    CommandResult,
    HeartbeatOut,
    LinkSession,
    SessionSettings,
    Update,
    stream_plan,
)

pytestmark = pytest.mark.unit

SYSID, SRC_COMP = 3, 191
LABEL = "udpin:127.0.0.1:14542"
ARM = px4.MAV_CMD_COMPONENT_ARM_DISARM
SET_INTERVAL = px4.MAV_CMD_SET_MESSAGE_INTERVAL
ACCEPTED, REJECTED = px4.MAV_RESULT_ACCEPTED, px4.MAV_RESULT_TEMPORARILY_REJECTED


def hb(mode: str = "HOLD", armed: bool = False) -> VehicleHeartbeat:
    m = px4.MODES[mode]
    return VehicleHeartbeat(armed, m.main, m.sub, m.name, px4.MAV_STATE_ACTIVE if armed else px4.MAV_STATE_STANDBY)


def session(streams: dict[str, float] | None = None, **settings: float) -> LinkSession:
    return LinkSession(SessionSettings(streams=stream_plan(streams), **settings), SYSID, SYSID, SRC_COMP, LABEL)  # type: ignore[arg-type]


def commands(update: Update) -> list[CommandOut]:
    return [f for f in update.send if isinstance(f, CommandOut)]


def results(update: Update) -> dict[int, CommandResult]:
    return dict(update.done)


def ack(s: LinkSession, command: int, result: int, now: float, target: tuple[int, int] = (SYSID, SRC_COMP)) -> Update:
    return s.on_ack(command, result, target[0], target[1], now)


# ---------------------------------------------------------------------------------------------- heartbeats


def test_our_heartbeat_every_period_and_retried_when_the_vehicle_speaks() -> None:
    s = session()
    assert s.service(0.0).send == (HeartbeatOut(),)
    assert s.next_due() == 1.0
    assert s.service(0.99) is NOTHING
    assert s.service(1.0).send == (HeartbeatOut(),)
    # udpin without a peer: the send failed; the next try waits a period, or the vehicle's first HEARTBEAT
    s.heartbeat_not_sent(1.0)
    assert s.heartbeat_waiting and s.next_due() == 2.0
    s.on_heartbeat(hb(), 1.3)
    assert s.next_due() == 1.3
    assert s.service(1.3).send == (HeartbeatOut(),) and not s.heartbeat_waiting


def test_link_loss_and_regain_counted_and_logged_once() -> None:
    s = session(heartbeat_timeout_s=1.5)
    assert not s.alive(0.0)
    up = s.on_heartbeat(hb(), 0.0)
    assert up.log == (f"link {LABEL!r}: HEARTBEAT from system {SYSID}",)
    assert s.alive(1.5) and not s.alive(1.5 + 1e-9)
    s.service(0.0)  # our heartbeat
    assert s.next_due() == pytest.approx(1.0)  # our next heartbeat comes first
    s.service(1.0)
    assert s.next_due() == pytest.approx(1.5 + LOSS_CHECK_MARGIN_S)  # then the vehicle's heartbeat deadline
    lost = s.service(1.5 + LOSS_CHECK_MARGIN_S)
    assert any("lost (nothing from it for 1.5 s, or no HEARTBEAT for 3.5 s)" in line for line in lost.log)
    assert s.link_losses == 1
    assert s.service(1.9).log == ()  # logged once
    back = s.on_heartbeat(hb(), 3.0)
    assert back.log == (f"link {LABEL!r}: HEARTBEAT from system {SYSID}",) and s.link_losses == 1


def test_a_gap_the_ticker_missed_still_counts_as_a_loss() -> None:
    s = session(heartbeat_timeout_s=1.5)
    s.on_heartbeat(hb(), 0.0)
    up = s.on_heartbeat(hb(), 2.4)  # no service() in between (loaded machine)
    assert s.link_losses == 1
    assert "was lost (no HEARTBEAT for 2.40 s)" in up.log[0] and "HEARTBEAT from system" in up.log[1]


def test_telemetry_keeps_the_link_alive_through_lost_heartbeats() -> None:
    """On a lossy radio one or two 1 Hz HEARTBEATs go missing; the vehicle's 10-15 Hz telemetry still shows it alive.
    Silence of everything for heartbeat_timeout_s, or no HEARTBEAT for heartbeat_gap_max_s, is a loss."""
    s = session(heartbeat_timeout_s=1.5)
    s.on_heartbeat(hb(), 0.0)
    for k in range(1, 35):
        s.on_traffic(0.1 * k)  # telemetry until 3.4 s, the HEARTBEATs at 1, 2 and 3 s lost
        assert s.alive(0.1 * k), 0.1 * k
    assert s.service(3.4).log == () and s.link_losses == 0
    s.on_traffic(3.55)
    assert not s.alive(3.55)  # 3.55 s without a HEARTBEAT: its mode is unknown too long
    assert s.next_due() <= 3.5 + LOSS_CHECK_MARGIN_S
    assert any("lost" in line for line in s.service(3.55).log) and s.link_losses == 1
    # back, then everything goes silent: lost 1.5 s after the last frame, not after the last HEARTBEAT's 3.5 s
    s.on_heartbeat(hb(), 10.0)
    s.on_traffic(10.5)
    assert s.alive(12.0) and not s.alive(12.0 + 1e-6)
    assert s.next_due() <= 12.0 + LOSS_CHECK_MARGIN_S


def test_mode_and_arming_changes_are_logged() -> None:
    s = session()
    s.on_heartbeat(hb("HOLD"), 0.0)
    assert s.on_heartbeat(hb("HOLD"), 0.5) is NOTHING
    assert s.on_heartbeat(hb("OFFBOARD", armed=True), 1.0).log == (f"vehicle {SYSID}: armed, mode OFFBOARD",)


# ---------------------------------------------------------------------------------------------- commands


def test_accepted_command() -> None:
    s = session(heartbeat_period_s=100.0)
    s.service(0.0)  # our first heartbeat; the next one is far away
    ticket, up = s.submit("arm", ARM, (1.0,), 0.0)
    assert commands(up) == [CommandOut(ARM, 0, (1.0,))]  # sent at once: the lane was free
    assert s.busy and s.next_due() == pytest.approx(0.5)
    done = results(ack(s, ARM, ACCEPTED, 0.05))
    assert done[ticket] == CommandResult(CommandOutcome.ACCEPTED, "arm", "ACCEPTED")
    assert not s.busy


def test_resends_after_the_timeout_then_times_out() -> None:
    s = session(command_timeout_s=0.5, command_retries=3, heartbeat_period_s=100.0, heartbeat_timeout_s=100.0)
    s.service(10.0)  # our heartbeat
    ticket, up = s.submit("land", px4.MAV_CMD_NAV_LAND, (), 10.0)
    sends = commands(up)
    assert s.service(10.49).send == ()  # not yet
    for k in range(1, 4):
        up = s.service(10.0 + 0.5 * k)
        sends += commands(up)
        assert ticket not in results(up)
    assert [c.confirmation for c in sends] == [0, 1, 2, 3]  # confirmation counts the resends
    up = s.service(12.0)
    res = results(up)[ticket]
    assert res.outcome is CommandOutcome.TIMED_OUT and commands(up) == []
    assert res.reason == f"no final COMMAND_ACK after 4 sends over 2.00 s (endpoint {LABEL!r})"
    assert str(res) in up.log


def test_commands_run_one_at_a_time_in_order() -> None:
    s = session()
    t1, up1 = s.submit("arm", ARM, (1.0,), 0.0)
    t2, up2 = s.submit("takeoff", px4.MAV_CMD_NAV_TAKEOFF, (), 0.01)
    assert len(commands(up1)) == 1 and commands(up2) == []  # queued behind the arm
    up = ack(s, ARM, ACCEPTED, 0.02)
    assert t1 in results(up) and [c.command for c in commands(up)] == [px4.MAV_CMD_NAV_TAKEOFF]  # next at once
    assert results(ack(s, px4.MAV_CMD_NAV_TAKEOFF, ACCEPTED, 0.03))[t2].ok


def test_in_progress_extends_the_wait_without_resending() -> None:
    s = session(command_timeout_s=0.5, heartbeat_period_s=100.0)
    s.service(0.0)
    ticket, _ = s.submit("takeoff", px4.MAV_CMD_NAV_TAKEOFF, (), 0.0)
    assert ack(s, px4.MAV_CMD_NAV_TAKEOFF, px4.MAV_RESULT_IN_PROGRESS, 0.1) is NOTHING
    assert s.next_due() == pytest.approx(0.1 + IN_PROGRESS_TIMEOUT_S)
    assert commands(s.service(0.6)) == []  # no resend while in progress
    assert commands(s.service(3.0)) == []
    up = s.service(0.1 + IN_PROGRESS_TIMEOUT_S)
    assert results(up)[ticket].outcome is CommandOutcome.TIMED_OUT and commands(up) == []
    # ... and a final ACK inside the extension ends it normally
    ticket, _ = s.submit("takeoff", px4.MAV_CMD_NAV_TAKEOFF, (), 10.0)
    ack(s, px4.MAV_CMD_NAV_TAKEOFF, px4.MAV_RESULT_IN_PROGRESS, 10.1)
    assert results(ack(s, px4.MAV_CMD_NAV_TAKEOFF, ACCEPTED, 12.0))[ticket].ok


def test_rejection_waits_for_its_statustext() -> None:
    s = session(heartbeat_period_s=100.0)
    s.service(0.0)
    ticket, _ = s.submit("arm", ARM, (1.0,), 0.0)
    up = ack(s, ARM, REJECTED, 0.01)
    assert ticket not in results(up)
    assert s.next_due() == pytest.approx(0.01 + STATUSTEXT_GRACE_S)  # the ticker must wake for the window
    text = s.on_statustext(2, "Arming denied: Resolve system health failures first", 0, 0.05)
    assert text.log == (f"vehicle {SYSID} [sev 2]: Arming denied: Resolve system health failures first",)
    assert s.service(0.01 + STATUSTEXT_GRACE_S - 1e-6).done == ()
    res = results(s.service(0.01 + STATUSTEXT_GRACE_S))[ticket]
    assert res.outcome is CommandOutcome.REJECTED
    assert res.reason == "TEMPORARILY_REJECTED: Arming denied: Resolve system health failures first"
    # FAILED is a failure, not a rejection; a text after the window is not attached
    ticket, _ = s.submit("arm", ARM, (1.0,), 1.0)
    ack(s, ARM, px4.MAV_RESULT_FAILED, 1.01)
    res = results(s.service(1.2))[ticket]
    assert (res.outcome, res.reason) == (CommandOutcome.FAILED, "FAILED")
    s.on_statustext(4, "late", 0, 1.3)
    assert s.statustexts[-1][1:] == (4, "late")


def test_long_statustext_chunks_are_joined() -> None:
    s = session()
    text = "x" * 50 + "y" * 50 + "tail"
    assert s.on_statustext(2, text[:50], 7, 0.0) is NOTHING
    assert s.on_statustext(2, text[50:100], 7, 0.01) is NOTHING
    assert s.on_statustext(2, text[100:], 7, 0.02).log == (f"vehicle {SYSID} [sev 2]: {text}",)
    assert s.statustexts[-1] == (0.02, 2, text)


def test_set_mode_waits_for_a_later_heartbeat_showing_the_mode() -> None:
    s = session(mode_confirm_timeout_s=2.5, heartbeat_period_s=100.0, heartbeat_timeout_s=100.0)
    s.service(0.0)
    s.on_heartbeat(hb("HOLD", armed=True), 0.0)
    ticket, up = s.set_mode(px4.MODES["LAND"], 0.1)
    (cmd,) = commands(up)
    assert cmd == CommandOut(px4.MAV_CMD_DO_SET_MODE, 0, (1.0 + 128.0, 4.0, 6.0))  # custom | armed, AUTO, LAND
    assert ack(s, px4.MAV_CMD_DO_SET_MODE, ACCEPTED, 0.2) is NOTHING  # accepted, not yet shown
    assert s.next_due() == pytest.approx(0.2 + 2.5)
    assert ticket not in results(s.on_heartbeat(hb("HOLD", armed=True), 0.5))
    res = results(s.on_heartbeat(hb("LAND", armed=True), 1.0))[ticket]
    assert res.ok and res.reason == "ACCEPTED; HEARTBEAT shows LAND"


def test_set_mode_shown_before_the_ack_does_not_count_and_times_out() -> None:
    s = session(mode_confirm_timeout_s=2.5)
    ticket, up = s.set_mode(px4.MODES["POSCTL"], 0.0)
    assert commands(up)[0].params == (1.0, 3.0, 0.0)  # disarmed: custom mode flag only
    s.on_heartbeat(hb("POSCTL"), 0.1)  # before the ACK: not an answer to this command
    ack(s, px4.MAV_CMD_DO_SET_MODE, ACCEPTED, 0.2)
    assert s.service(2.69).done == ()
    res = results(s.service(2.7))[ticket]
    assert res.outcome is CommandOutcome.TIMED_OUT
    assert res.reason == "ACCEPTED but no HEARTBEAT showed POSCTL within 2.5 s (last shows POSCTL)"


def test_offboard_needs_a_running_setpoint_stream() -> None:
    s = session(offboard_min_stream_s=0.5, offboard_min_setpoints=10, offboard_max_gap_s=0.25)
    offboard = px4.MODES["OFFBOARD"]
    ticket, up = s.set_mode(offboard, 0.0)
    assert commands(up) == [] and not s.busy  # nothing asked of PX4
    res = results(up)[ticket]
    assert res.outcome is CommandOutcome.FAILED and "no setpoint stream" in res.reason
    assert up.log == (f"set_mode(OFFBOARD): not sent: {res.reason}",)
    for k in range(10):  # 10 setpoints over 0.18 s: too young
        s.on_setpoint(1.0 + 0.02 * k)
    ok, why = s.offboard_ready(1.2)
    assert not ok and "too young: 10 setpoints over 0.18 s" in why
    for k in range(10, 30):  # ... 30 over 0.58 s: ready
        s.on_setpoint(1.0 + 0.02 * k)
    assert s.offboard_ready(1.6) == (True, "setpoint stream running")
    assert not s.offboard_ready(1.58 + 0.26)[0]  # stopped for longer than the largest gap
    assert "stopped 0.26 s ago" in s.offboard_ready(1.58 + 0.26)[1]
    s.on_setpoint(2.0)  # after a gap a new stream starts from zero
    assert "too young: 1 setpoints" in s.offboard_ready(2.0)[1]
    for k in range(1, 30):
        s.on_setpoint(2.0 + 0.02 * k)
    _, up = s.set_mode(offboard, 2.6)
    assert commands(up)[0].params[1] == float(px4.MAIN_OFFBOARD)


def test_acks_for_other_clients_or_other_commands_are_ignored() -> None:
    s = session()
    ticket, _ = s.submit("arm", ARM, (1.0,), 0.0)
    assert ack(s, ARM, ACCEPTED, 0.01, target=(245, 190)) is NOTHING  # MAVSDK's command, not ours
    assert ack(s, px4.MAV_CMD_NAV_LAND, ACCEPTED, 0.02) is NOTHING  # a late ACK of something else
    assert s.busy
    assert results(ack(s, ARM, ACCEPTED, 0.03, target=(0, 0)))[ticket].ok  # broadcast target is fine


def test_close_fails_everything_in_flight() -> None:
    s = session()
    t1, _ = s.submit("arm", ARM, (1.0,), 0.0)
    t2, _ = s.submit("land", px4.MAV_CMD_NAV_LAND, (), 0.0)
    t3, _ = s.set_mode(px4.MODES["HOLD"], 0.0)
    done = results(s.close())
    assert set(done) == {t1, t2, t3}
    assert all(r.outcome is CommandOutcome.FAILED and r.reason == "link closed" for r in done.values())
    assert not s.busy


# ---------------------------------------------------------------------------------------------- stream rates


PLAN = {"ATTITUDE": 0.0, "ATTITUDE_QUATERNION": 10.0, "EXTENDED_SYS_STATE": 5.0}


def test_stream_plan_checks_its_entries() -> None:
    plan = stream_plan(PLAN)
    assert [(r.name, r.msg_id, r.rate_hz) for r in plan] == [("ATTITUDE", 30, 0.0), ("ATTITUDE_QUATERNION", 31, 10.0),
                                                            ("EXTENDED_SYS_STATE", 245, 5.0)]  # fmt: skip
    assert [r.interval_us for r in plan] == [-1.0, 100000.0, 200000.0]  # -1 stops a stream (section 6)
    assert stream_plan(None) == () and stream_plan({}) == ()
    assert [r.name for r in stream_plan(DEFAULT_STREAM_RATES_HZ)][:2] == ["ATTITUDE", "ATTITUDE_QUATERNION"]
    assert message_id("LOCAL_POSITION_NED") == 32
    bad_plans = [
        ({"ATTITUDEZ": 1.0}, "ATTITUDEZ"),
        ({"HEARTBEAT": 1.0}, "HEARTBEAT"),
        ({"ATTITUDE": -1.0}, "ATTITUDE"),
        ({"ATTITUDE": math.nan}, "ATTITUDE"),
        ([1, 2], "mapping"),
    ]
    for bad, match in bad_plans:
        with pytest.raises(InputError, match=match):
            stream_plan(bad)  # type: ignore[arg-type]


def test_rates_requested_one_at_a_time_after_the_first_heartbeat() -> None:
    s = session(PLAN)
    assert commands(s.service(0.0)) == []  # nothing before the vehicle is heard
    up = s.on_heartbeat(hb(), 0.1)
    assert commands(up) == [CommandOut(SET_INTERVAL, 0, (30.0, -1.0))]
    assert s.stream_requests == 1
    up = ack(s, SET_INTERVAL, ACCEPTED, 0.11)
    assert commands(up) == [CommandOut(SET_INTERVAL, 0, (31.0, 100000.0))]
    up = ack(s, SET_INTERVAL, px4.MAV_RESULT_FAILED, 0.12)  # e.g. a stream this vehicle does not have
    assert commands(up) == [CommandOut(SET_INTERVAL, 0, (245.0, 200000.0))]
    up = ack(s, SET_INTERVAL, ACCEPTED, 0.13)
    assert commands(up) == [] and not s.busy
    assert up.log == (
        f"link {LABEL!r}: stream rates set: ATTITUDE off, EXTENDED_SYS_STATE 5 Hz; "
        "not set: ATTITUDE_QUATERNION (FAILED)",
    )
    assert s.on_heartbeat(hb(), 1.0) is NOTHING  # an ordinary heartbeat does not ask again


def test_rate_requests_never_delay_a_vehicle_command() -> None:
    s = session(PLAN)
    s.on_heartbeat(hb(), 0.0)  # rate request 1 in flight
    ticket, up = s.submit("arm", ARM, (1.0,), 0.01)
    assert commands(up) == [CommandOut(ARM, 0, (1.0,))]  # sent at once, beside the rate request
    up = ack(s, ARM, ACCEPTED, 0.02)  # the ARM ack ends the arm, not the rate request
    assert results(up)[ticket].ok and commands(up) == []
    assert commands(ack(s, SET_INTERVAL, ACCEPTED, 0.03))[0].params == (31.0, 100000.0)


def test_rates_re_requested_after_a_loss_and_after_a_reboot() -> None:
    s = session(PLAN, heartbeat_timeout_s=1.5)
    s.on_heartbeat(hb(), 0.0)
    for t in (0.01, 0.02, 0.03):
        ack(s, SET_INTERVAL, ACCEPTED, t)
    assert s.on_boot_time(5000, 0.1) is NOTHING and s.on_boot_time(5100, 0.2) is NOTHING
    assert s.on_boot_time(4500, 0.3) is NOTHING  # small step back (reordering): not a reboot
    # the vehicle is lost and comes back: it may have rebooted, so its rates are asked for again
    s.service(1.6)
    up = s.on_heartbeat(hb(), 5.0)
    assert commands(up) == [CommandOut(SET_INTERVAL, 0, (30.0, -1.0))] and s.stream_requests == 2
    for t in (5.01, 5.02, 5.03):
        ack(s, SET_INTERVAL, ACCEPTED, t)
    # a reboot faster than the heartbeat timeout shows as time_boot_ms going back
    s.on_boot_time(900_000, 5.1)
    up = s.on_boot_time(200, 5.2)
    assert f"vehicle {SYSID} rebooted (time_boot_ms 900000 -> 200)" in up.log[0]
    assert commands(up) == [CommandOut(SET_INTERVAL, 0, (30.0, -1.0))] and s.stream_requests == 3


def test_unanswered_rate_requests_retry_once_then_give_up() -> None:
    plan = {name: 0.0 for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "ALTITUDE", "VFR_HUD", "HIGHRES_IMU")}
    s = session(plan, command_timeout_s=0.5)
    s.service(0.0)  # our heartbeat
    sent = commands(s.on_heartbeat(hb(), 0.0))
    log: list[str] = []
    t = 0.0
    while s.busy and t < 30.0:
        t = s.next_due()
        up = s.service(t)
        sent += commands(up)
        log += [line for line in up.log if "stream rates" in line]
        s.on_heartbeat(hb(), t)  # the vehicle is alive, it just ignores MAV_CMD_SET_MESSAGE_INTERVAL
    assert [c.confirmation for c in sent] == [0, 1] * STREAM_GIVE_UP  # one resend each
    assert [c.params[0] for c in sent[::2]] == [30.0, 33.0, 141.0]
    assert t == pytest.approx(STREAM_GIVE_UP * 2 * 0.5)
    assert log == [
        f"link {LABEL!r}: stream rates set: none; not set: ATTITUDE (no answer), GLOBAL_POSITION_INT (no answer), "
        "ALTITUDE (no answer); vehicle does not answer SET_MESSAGE_INTERVAL, left at its rates: VFR_HUD, HIGHRES_IMU"
    ]


def test_no_plan_no_requests() -> None:
    s = session(None)
    assert commands(s.on_heartbeat(hb(), 0.0)) == [] and s.stream_requests == 0
    s.service(2.0)
    assert commands(s.on_heartbeat(hb(), 5.0)) == []


# ---------------------------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"heartbeat_timeout_s": 0.0}, "heartbeat_timeout_s"),
        ({"command_timeout_s": math.inf}, "command_timeout_s"),
        ({"heartbeat_period_s": -1.0}, "heartbeat_period_s"),
        ({"mode_confirm_timeout_s": math.nan}, "mode_confirm_timeout_s"),
        ({"offboard_max_gap_s": 0}, "offboard_max_gap_s"),
        ({"offboard_min_stream_s": -0.1}, "offboard_min_stream_s"),
        ({"command_retries": -1}, "command_retries"),
        ({"offboard_min_setpoints": 2.5}, "offboard_min_setpoints"),
    ],
)
def test_settings_name_the_bad_value(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(InputError, match=match):
        SessionSettings(**kwargs)  # type: ignore[arg-type]


def test_telemetry_ahead_of_the_heartbeat_after_a_loss_still_restarts_the_streams() -> None:
    s = session(PLAN, heartbeat_timeout_s=1.5)
    s.on_traffic(0.0)
    s.on_heartbeat(hb(), 0.0)
    requests = s.stream_requests
    s.on_traffic(2.0)  # back after 2 s of silence (a reboot): a frame first, then the HEARTBEAT
    s.on_traffic(2.01)
    up = s.on_heartbeat(hb(), 2.02)
    assert s.link_losses == 1 and s.stream_requests == requests + 1
    assert "was lost" in up.log[0]
