"""The mock carries the PX4 parameters preflight reads (PX4's names, types, arena values), honours PARAM_SET on
them, follows COM_OBL_RC_ACT on offboard loss, answers TIMESYNC as PX4 does, and its motion-capture faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_mock_autopilot import OFFBOARD, OK, SYSID, Rig

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.thrust_curve import ArctanThrustCurve
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import parse_datagram
from bpe_quadrotor_ros.mock.model import MockModelParams
from bpe_quadrotor_ros.mock.px4_params import PARAM_TABLE, Px4Params
from bpe_quadrotor_ros.mock.vehicle_core import (
    MockVehicleCore,
    VehicleSpec,
    hover_command,
    mocap_fault_fields,
    parse_mocap_faults,
)
from bpe_quadrotor_ros.supervision.preflight import PARAM_RULES

pytestmark = pytest.mark.unit

INT32, REAL32 = px4.MAV_PARAM_TYPE_INT32, px4.MAV_PARAM_TYPE_REAL32


def read(rig: Rig, name: str) -> tuple[float | int, int]:
    (reply,) = rig.send(rig.cli.param_request_read_encode(SYSID, 1, name.encode(), -1))
    assert reply.get_type() == "PARAM_VALUE" and reply.param_id == name
    return px4.decode_param_value(reply.param_value, reply.param_type), int(reply.param_type)


def test_every_parameter_preflight_reads_is_carried_with_px4s_type_and_an_arena_value() -> None:
    rig = Rig(Px4Params(MPC_THR_HOVER=0.3))
    for rule in PARAM_RULES:
        assert PARAM_TABLE[rule.name] == rule.param_type, rule.name
        value, ptype = read(rig, rule.name)
        assert ptype == rule.param_type and value == pytest.approx(getattr(rig.ap.params, rule.name), rel=1e-6)
    # The arena values differ from PX4's defaults where an arena needs it, and are what preflight wants.
    assert (read(rig, "EKF2_EV_CTRL")[0], read(rig, "EKF2_HGT_REF")[0], read(rig, "COM_RC_IN_MODE")[0]) == (11, 3, 4)
    assert {r.name: r.px4_default for r in PARAM_RULES}["EKF2_EV_CTRL"] == 0


def test_param_set_stores_px4s_bytewise_int32_and_refuses_what_the_mock_cannot_model() -> None:
    rig = Rig()
    (ack,) = rig.send(rig.cli.param_set_encode(SYSID, 1, b"EKF2_EV_CTRL", px4.int32_as_param_float(0), INT32))
    assert px4.param_float_as_int32(ack.param_value) == 0 and rig.ap.params.EKF2_EV_CTRL == 0
    assert read(rig, "EKF2_EV_CTRL") == (0, INT32)
    (ack,) = rig.send(rig.cli.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", px4.int32_as_param_float(9), INT32))
    assert px4.param_float_as_int32(ack.param_value) == 3 and rig.ap.params.COM_OBL_RC_ACT == 3  # refused: kept
    assert rig.send(rig.cli.param_set_encode(SYSID, 7, b"EKF2_EV_CTRL", 0.0, INT32)) == []  # another component
    (ack,) = rig.send(rig.cli.param_set_encode(SYSID, 1, b"MPC_THR_HOVER", 0.31, REAL32))
    assert ack.param_value == pytest.approx(0.31) and rig.ap.params.MPC_THR_HOVER == pytest.approx(0.31)


@pytest.mark.parametrize(("action", "mode", "armed"), [
    (4, "LAND", True), (5, "HOLD", True), (3, "RTL", True), (0, "RTL", True), (6, "TERMINATION", False),
    (7, "OFFBOARD", False),
])
def test_offboard_loss_follows_com_obl_rc_act_set_over_mavlink(action: int, mode: str, armed: bool) -> None:
    rig = Rig()
    rig.send(rig.cli.param_set_encode(SYSID, 1, b"COM_OBL_RC_ACT", px4.int32_as_param_float(action), INT32))
    assert rig.ap.params.COM_OBL_RC_ACT == action
    rig.run(0.2, rig.hover_stream)
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD) == [OK]
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    rig.run(1.5, lambda: rig.rates(thrust=0.4))
    rig.run(1.0, rig.hover_stream)
    assert rig.model.height > 0.5
    rig.run(1.2)  # the stream stops: longer than COM_OF_LOSS_T
    assert rig.ap.nav.name == mode and rig.ap.armed == armed


def test_px4params_checks_and_the_node_parameter_alias() -> None:
    assert Px4Params(offboard_loss_action="LAND").COM_OBL_RC_ACT == 4
    assert Px4Params(offboard_loss_action="HOLD").offboard_loss_mode == "HOLD"
    for bad in ({"COM_OBL_RC_ACT": 8}, {"EKF2_EV_CTRL": 1.5}, {"MPC_THR_HOVER": 1.2}, {"COM_RC_IN_MODE": True}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            Px4Params(**bad)  # type: ignore[arg-type]


def test_timesync_is_answered_as_px4_does() -> None:
    rig = Rig()
    rig.t = 2.5
    (reply,) = rig.send(rig.cli.timesync_encode(0, 123456789))
    assert reply.get_type() == "TIMESYNC" and reply.ts1 == 123456789 and reply.tc1 == 2_500_000_000
    assert rig.send(rig.cli.timesync_encode(5, 123456789)) == []  # an answer (tc1 != 0) is not answered


def test_the_mock_hovers_its_own_vehicle_mpc_thr_hover() -> None:
    curve = ArctanThrustCurve()
    model = MockModelParams(mass=0.41, thrust_curve=curve, thrust_scale=0.9)
    spec = VehicleSpec(1, model=model)
    assert spec.px4.MPC_THR_HOVER == pytest.approx(hover_command(model))
    assert 0.9 * curve.thrust(spec.px4.MPC_THR_HOVER) == pytest.approx(0.41 * GRAVITY, rel=1e-6)
    assert VehicleSpec(1, model=model, px4=Px4Params(MPC_THR_HOVER=0.4)).px4.MPC_THR_HOVER == 0.4


def test_fault_mocap_items() -> None:
    assert parse_mocap_faults("2:hz=50, 3:mirror_y") == ((2, (("hz", 50.0),)), (3, (("mirror_y", 1.0),)))
    assert parse_mocap_faults("") == ()
    for bad in ("2:hz", "x:mirror_y", "2:mirror_y=1", "2:rate=50", "2:hz=-1", "2:hz=nan"):
        with pytest.raises(ConfigError, match="fault_mocap"):
            parse_mocap_faults(bad)


def _samples(spec: VehicleSpec, seconds: float) -> list:
    core = MockVehicleCore(spec, 0.0)
    out = []
    for k in range(1, round(seconds * 100) + 1):
        out += core.step(k * 0.01).mocap
    return out


def test_fault_mocap_rate_and_mirrored_y_samples() -> None:
    base = VehicleSpec(2, initial_position=(1.0, 2.0, 0.0), initial_yaw=0.3)
    slow = VehicleSpec(2, initial_position=(1.0, 2.0, 0.0), **mocap_fault_fields(base.mocap, (("hz", 50.0),)))
    assert len(_samples(base, 2.0)) == 200 and abs(len(_samples(slow, 2.0)) - 100) <= 1
    mirrored = VehicleSpec(2, initial_position=(1.0, 2.0, 0.0), initial_yaw=0.3,
                           **mocap_fault_fields(base.mocap, (("mirror_y", 1.0),)))
    s = _samples(mirrored, 0.05)[-1]
    assert s.p == pytest.approx([1.0, -2.0, 0.0])
    assert np.linalg.det(s.R) == pytest.approx(1.0) and math.atan2(s.R[1, 0], s.R[0, 0]) == pytest.approx(-0.3)
    # The autopilot's own estimate is not mirrored: what preflight compares against.
    core = MockVehicleCore(mirrored, 0.0)
    frames = core.step(0.01).frames
    local = [m for f in frames for m in parse_datagram(f) if m.get_type() == "LOCAL_POSITION_NED"]
    assert local and (local[0].x, local[0].y) == pytest.approx((1.0, 2.0))
