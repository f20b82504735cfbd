"""Preflight's checks (supervision/preflight.py): observations in, rows out. Each check is shown to pass on what a
healthy arena shows and to warn or fail on the mistake it is there for."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.supervision.preflight import (
    EXIT_FAILED,
    EXIT_OK,
    FAIL,
    PARAM_NAMES,
    PARAM_RULES,
    PASS,
    WARN,
    LinkObservation,
    MocapObservation,
    PreflightSettings,
    evaluate,
    exit_code,
    median_angles,
    render,
)

IDS = (1, 2)
SETTINGS = PreflightSettings(
    ids=IDS, mocap_hz=100.0, staleness_s=0.3, geofence_min=(-2.0, -3.0, -2.6), geofence_max=(2.0, 3.0, 0.5),
    collision_r=0.1, min_separation_m=0.3, start_xy={1: (0.0, 2.0), 2: (-1.0, 2.0)}, yaw_deg={1: 0.0, 2: 0.0},
    hover_thrust={1: 0.255, 2: 0.255}, min_battery_pct=60.0,
)

pytestmark = pytest.mark.unit
ARENA = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 3, "RTL_RETURN_ALT": 2.5, "COM_DL_LOSS_T": 10, "NAV_DLL_ACT": 0,
         "COM_RC_IN_MODE": 4, "NAV_RCL_ACT": 3, "EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "COM_ARM_WO_GPS": 1,
         "MPC_THR_HOVER": 0.255}
SW = (1 << 24) | (15 << 16) | 255


def link(k: int, **changes: Any) -> LinkObservation:
    p = (*SETTINGS.start_xy[k], 0.0)
    obs = LinkObservation(
        vehicle=k, endpoint=f"udpin:127.0.0.1:{14539 + k}", heartbeats={(k, 1): (px4.MAV_AUTOPILOT_PX4, 2)},
        sw_version=SW, frames=300, missing=0, round_trips=(0.005,) * 10, timesync_requests=10, unsigned=300,
        params=dict(ARENA), param_types={r.name: r.param_type for r in PARAM_RULES}, battery_pct=100,
        battery_v=16.2, estimate_p=p, estimate_rpy=(0.0, 0.0, 0.0), estimate_source="LOCAL_POSITION_NED")
    return replace(obs, **changes)


def mocap(k: int, **changes: Any) -> MocapObservation:
    obs = MocapObservation(vehicle=k, pose_topic=f"/vehicle{k}/mocap/pose", twist_topic=f"/vehicle{k}/mocap/twist",
                           pose_count=300, twist_count=300, pose_hz=100.0, twist_hz=100.0, age_median_s=0.001,
                           age_max_s=0.005, jitter_s=0.0005, p=(*SETTINGS.start_xy[k], 0.0), rpy=(0.0, 0.0, 0.0))
    return replace(obs, **changes)


def rows_of(links: dict[int, LinkObservation] | None = None, mocaps: dict[int, MocapObservation] | None = None,
            settings: PreflightSettings = SETTINGS) -> list[Any]:
    ls = {k: link(k) for k in IDS}
    ls.update(links or {})
    ms = {k: mocap(k) for k in IDS}
    ms.update(mocaps or {})
    return evaluate(settings, ls, ms)


def not_passed(rows: list[Any]) -> set[tuple[str, str, str]]:
    return {(r.check, r.vehicle, r.status) for r in rows if r.status != PASS}


def test_a_healthy_arena_passes_every_check() -> None:
    rows = rows_of()
    assert not_passed(rows) == set() and exit_code(rows) == EXIT_OK
    checks = {r.check for r in rows}
    assert set(PARAM_NAMES) <= checks
    assert {"heartbeat", "autopilot", "PX4 version", "packet loss", "round trip", "signing", "battery",
            "estimator agreement", "mocap topics", "mocap rate", "mocap age", "mocap jitter", "mocap values",
            "on the floor at its start", "inside geofence", "pair distance"} <= checks
    text = render(rows)
    assert text.splitlines()[0].split()[:6] == ["check", "vehicle", "status", "seen", "wanted", "why"]
    assert text.endswith(f"{len(rows)} PASS, 0 WARN, 0 FAIL")


def test_ekf2_ev_ctrl_off_fails_naming_the_vehicle_and_the_parameter() -> None:
    rows = rows_of({2: link(2, params={**ARENA, "EKF2_EV_CTRL": 0})})
    assert not_passed(rows) == {("EKF2_EV_CTRL", "2", FAIL)} and exit_code(rows) == EXIT_FAILED
    assert not_passed(rows_of({2: link(2, params={**ARENA, "EKF2_EV_CTRL": 3})})) == {("EKF2_EV_CTRL", "2", WARN)}


@pytest.mark.parametrize(("changes", "expected"), [
    ({"COM_OBL_RC_ACT": 4}, set()),
    ({"COM_OBL_RC_ACT": 3, "RTL_RETURN_ALT": 60.0}, {("COM_OBL_RC_ACT", FAIL), ("RTL_RETURN_ALT", WARN)}),
    ({"COM_OBL_RC_ACT": 0}, {("COM_OBL_RC_ACT", FAIL)}),
    ({"COM_OBL_RC_ACT": 5}, {("COM_OBL_RC_ACT", WARN)}),
    ({"COM_OF_LOSS_T": 5.0}, {("COM_OF_LOSS_T", FAIL)}),
    ({"COM_OF_LOSS_T": 0.1}, {("COM_OF_LOSS_T", WARN)}),
    ({"NAV_DLL_ACT": 2}, {("NAV_DLL_ACT", WARN)}),
    ({"COM_RC_IN_MODE": 0}, {("COM_RC_IN_MODE", WARN)}),
    ({"COM_RC_IN_MODE": 0, "NAV_RCL_ACT": 2}, {("COM_RC_IN_MODE", WARN), ("NAV_RCL_ACT", WARN)}),
    ({"NAV_RCL_ACT": 2}, set()),  # manual control disabled: the RC-loss action never runs
    ({"EKF2_HGT_REF": 0}, {("EKF2_HGT_REF", WARN)}),
    ({"COM_ARM_WO_GPS": 0}, {("COM_ARM_WO_GPS", FAIL)}),
    ({"MPC_THR_HOVER": 0.35}, {("MPC_THR_HOVER", WARN)}),
    ({"MPC_THR_HOVER": 0.5}, {("MPC_THR_HOVER", FAIL)}),
])
def test_parameter_rules(changes: dict[str, Any], expected: set[tuple[str, str]]) -> None:
    rows = rows_of({1: link(1, params={**ARENA, **changes})})
    assert {(c, s) for c, _v, s in not_passed(rows)} == expected


def test_an_unanswered_or_mistyped_parameter_fails() -> None:
    params = {k: v for k, v in ARENA.items() if k != "EKF2_HGT_REF"}
    rows = rows_of({1: link(1, params=params)})
    row = next(r for r in rows if r.check == "EKF2_HGT_REF")
    assert row.status == FAIL and row.seen == "no answer"
    types = {r.name: r.param_type for r in PARAM_RULES} | {"COM_OF_LOSS_T": px4.MAV_PARAM_TYPE_INT32}
    assert not_passed(rows_of({1: link(1, param_types=types)})) == {("COM_OF_LOSS_T", "1", FAIL)}


def test_a_wrong_system_id_fails_and_skips_the_vehicle_checks() -> None:
    rows = rows_of({2: link(2, heartbeats={(1, 1): (12, 2)})})
    hb = next(r for r in rows if r.check == "heartbeat" and r.vehicle == "2")
    assert hb.status == FAIL and "[1]" in hb.seen
    assert not any(r.vehicle == "2" and r.check in PARAM_NAMES for r in rows)
    other = rows_of({2: link(2, heartbeats={(2, 1): (12, 2), (1, 1): (12, 2)})})
    assert ("heartbeat", "2", WARN) in not_passed(other)


def test_link_checks() -> None:
    assert not_passed(rows_of({1: link(1, heartbeats={(1, 1): (3, 2)})})) == {("autopilot", "1", FAIL)}
    assert not_passed(rows_of({1: link(1, sw_version=(1 << 24) | (13 << 16) | 255)})) == {("PX4 version", "1", WARN)}
    assert not_passed(rows_of({1: link(1, frames=270, missing=30)})) == {("packet loss", "1", WARN)}
    assert not_passed(rows_of({1: link(1, frames=200, missing=100)})) == {("packet loss", "1", FAIL)}
    assert not_passed(rows_of({1: link(1, round_trips=())})) == {("round trip", "1", FAIL)}
    assert not_passed(rows_of({1: link(1, round_trips=(0.08,) * 5)})) == {("round trip", "1", WARN)}
    assert not_passed(rows_of({1: link(1, error="cannot open UDP socket")})) == {("endpoint", "1", FAIL)}


def test_signing_state_against_the_experiment() -> None:
    signed = replace(SETTINGS, signing=True)
    assert not_passed(rows_of({1: link(1, signed=300, unsigned=0), 2: link(2, signed=300, unsigned=0)},
                              settings=signed)) == set()
    assert ("signing", "1", FAIL) in not_passed(rows_of(settings=signed))  # the vehicle has no key
    assert not_passed(rows_of({1: link(1, signed=300, unsigned=0)})) == {("signing", "1", FAIL)}  # it has one
    assert ("signing", "1", FAIL) in not_passed(rows_of({1: link(1, signed=0, unsigned=0, bad_signature=300)},
                                                        settings=signed))


def test_battery() -> None:
    assert not_passed(rows_of({1: link(1, battery_pct=40)})) == {("battery", "1", FAIL)}
    assert not_passed(rows_of({1: link(1, battery_pct=-1)})) == {("battery", "1", WARN)}
    assert not_passed(rows_of({1: link(1, battery_pct=None)})) == {("battery", "1", FAIL)}


def test_a_mirrored_axis_fails_the_estimator_agreement_and_the_start_point() -> None:
    x, y = SETTINGS.start_xy[2]
    rows = rows_of(mocaps={2: mocap(2, p=(x, -y, 0.0))})
    assert {("estimator agreement", "2", FAIL), ("on the floor at its start", "2", FAIL)} <= not_passed(rows)


def test_estimator_agreement_bands() -> None:
    assert not_passed(rows_of({1: link(1, estimate_p=(0.08, 2.0, 0.0))})) == {("estimator agreement", "1", WARN)}
    yaw = math.radians(10.0)
    assert not_passed(rows_of({1: link(1, estimate_rpy=(0.0, 0.0, yaw))})) == {("estimator agreement", "1", WARN)}
    assert not_passed(rows_of({1: link(1, estimate_rpy=(0.0, 0.0, math.radians(30)))})) == {
        ("estimator agreement", "1", FAIL)}
    assert not_passed(rows_of({1: link(1, estimate_p=None)})) == {("estimator agreement", "1", FAIL)}
    # Headings near +-180 deg agree across the wrap.
    both = math.radians(179.0), math.radians(-179.0)
    assert not_passed(rows_of({1: link(1, estimate_rpy=(0.0, 0.0, both[0]))},
                              {1: mocap(1, rpy=(0.0, 0.0, both[1]))})) == {("on the floor at its start", "1", WARN)}


def test_motion_capture_checks() -> None:
    assert not_passed(rows_of(mocaps={2: mocap(2, pose_hz=50.0, twist_hz=50.0)})) == {("mocap rate", "2", WARN)}
    assert not_passed(rows_of(mocaps={2: mocap(2, pose_hz=20.0, twist_hz=20.0)})) == {("mocap rate", "2", FAIL)}
    assert ("mocap topics", "2", FAIL) in not_passed(rows_of(mocaps={2: mocap(2, twist_count=0, twist_hz=math.nan)}))
    assert not_passed(rows_of(mocaps={2: mocap(2, age_median_s=0.05)})) == {("mocap age", "2", WARN)}
    assert not_passed(rows_of(mocaps={2: mocap(2, age_median_s=0.5)})) == {("mocap age", "2", FAIL)}
    assert not_passed(rows_of(mocaps={2: mocap(2, jitter_s=0.004)})) == {("mocap jitter", "2", WARN)}
    assert not_passed(rows_of(mocaps={2: mocap(2, bad_quaternions=3)})) == {("mocap values", "2", FAIL)}
    for p in ((0.2, 2.3, 0.0), (0.0, 2.0, -0.3)):  # a bit off its start; lifted off the floor
        rows = rows_of({1: link(1, estimate_p=p)}, {1: mocap(1, p=p)})
        assert not_passed(rows) == {("on the floor at its start", "1", WARN)}
    outside = (0.0, 3.5, 0.0)
    fence = rows_of({1: link(1, estimate_p=outside)}, {1: mocap(1, p=outside)},
                    settings=replace(SETTINGS, start_xy={1: (0.0, 3.5), 2: (-1.0, 2.0)}))
    assert not_passed(fence) == {("inside geofence", "1", FAIL)}
    two = rows_of(mocaps={2: mocap(2, pose_publishers=2)})
    assert not_passed(two) == {("mocap topics", "2", FAIL)}
    seen = next(r.seen for r in two if r.check == "mocap topics" and r.vehicle == "2")
    assert "2 pose and 1 twist publishers" in seen
    none = rows_of(mocaps={1: MocapObservation(1)})
    assert {("mocap topics", "1", FAIL), ("estimator agreement", "1", FAIL)} <= not_passed(none)


def test_pair_distances() -> None:
    close = replace(SETTINGS, start_xy={1: (0.0, 2.0), 2: (0.0, 2.2)})
    rows = rows_of({2: link(2, estimate_p=(0.0, 2.2, 0.0))}, {2: mocap(2, p=(0.0, 2.2, 0.0))}, settings=close)
    assert not_passed(rows) == {("pair distance", "1-2", WARN)}
    touching = replace(SETTINGS, start_xy={1: (0.0, 2.0), 2: (0.0, 2.05)})
    rows = rows_of({2: link(2, estimate_p=(0.0, 2.05, 0.0))}, {2: mocap(2, p=(0.0, 2.05, 0.0))}, settings=touching)
    assert not_passed(rows) == {("pair distance", "1-2", FAIL)}


def test_median_angles_across_the_wrap() -> None:
    r, p, y = median_angles([(0.0, 0.0, math.radians(a)) for a in (178.0, 179.0, -179.0, -178.0, 180.0)])
    assert abs(math.degrees(math.atan2(math.sin(y), math.cos(y)))) == pytest.approx(180.0, abs=0.01)
