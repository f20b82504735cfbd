"""MAVLink tests of the mock PX4 autopilot without sockets: real MAVLink bytes in, real bytes out."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import Outgoing, frame_v2, parse_datagram
from bpe_quadrotor_ros.mock.autopilot import LogOnce, MockAutopilot, as_uint8, decode_set_mode
from bpe_quadrotor_ros.mock.model import MockModel, MockModelParams
from bpe_quadrotor_ros.mock.px4_params import PARAM_TABLE, Px4Params
from bpe_quadrotor_ros.mock.udp import UdpAutopilotEndpoint

pytestmark = pytest.mark.unit

SYSID = 3
NAN = math.nan
DT = 1.0 / 250.0


class Rig:
    """An autopilot, its physics, and a MAVSDK-like client (245/190) speaking bytes to it."""

    def __init__(self, params: Px4Params | None = None, p0: tuple[float, float, float] = (1.0, -2.0, 0.0)) -> None:
        self.model = MockModel(MockModelParams(), np.array(p0), dt=DT)
        self.ap = MockAutopilot(SYSID, params or Px4Params(), self.model, boot_time=0.0)
        self.cli = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
        self.t = 0.0
        self.rx: list[mavlink2.MAVLink_message] = []

    def send(self, msg: mavlink2.MAVLink_message) -> list[mavlink2.MAVLink_message]:
        """Encode ``msg`` as the client, feed it, return the decoded replies."""
        return self.feed(msg.pack(self.cli))

    def feed(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        out: list[mavlink2.MAVLink_message] = []
        for m in parse_datagram(data):
            for frame in self.ap.pack(self.ap.handle(m, self.t)):
                out.extend(parse_datagram(frame))
        return out

    def command(self, cmd: int, *params: float, target: tuple[int, int] = (SYSID, 1)) -> list[int]:
        p = list(params) + [NAN] * (7 - len(params))
        replies = self.send(self.cli.command_long_encode(target[0], target[1], cmd, 0, *p))
        return [r.result for r in replies if r.get_type() == "COMMAND_ACK" and r.command == cmd]

    def rates(self, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0, thrust: float = 0.5,
              mask: int = px4.RATES_THRUST_TYPE_MASK) -> None:
        self.send(self.cli.set_attitude_target_encode(0, SYSID, 1, mask, [0.0, 0.0, 0.0, 0.0], roll, pitch, yaw,
                                                      thrust))

    def run(self, duration: float, every_20hz: Callable[[], object] | None = None) -> None:
        """Advance time: state machine + telemetry + physics at 250 Hz, optional 20 Hz client stream."""
        n = round(duration / DT)
        for k in range(n):
            if every_20hz is not None and k % 12 == 0:
                every_20hz()
            self.t += DT
            for frame in self.ap.pack(self.ap.tick(self.t)):
                self.rx.extend(parse_datagram(frame))
            self.model.advance_to(self.t, self.ap.setpoint(self.t))

    def last(self, kind: str) -> mavlink2.MAVLink_message:
        return [m for m in self.rx if m.get_type() == kind][-1]

    def hover_stream(self) -> None:
        self.rates(thrust=self.model.hover_throttle)


OK, TEMP, DENIED, UNSUP, FAILED = (px4.MAV_RESULT_ACCEPTED, px4.MAV_RESULT_TEMPORARILY_REJECTED,
                                   px4.MAV_RESULT_DENIED, px4.MAV_RESULT_UNSUPPORTED, px4.MAV_RESULT_FAILED)
OFFBOARD = (px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4.MAIN_OFFBOARD, 0)


def test_heartbeat_fields_and_boot_mode() -> None:
    rig = Rig()
    rig.run(1.05)
    hbs = [m for m in rig.rx if m.get_type() == "HEARTBEAT"]
    assert len(hbs) in (1, 2)  # 1 Hz
    hb = hbs[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 1)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (2, 12, 29, 0x3040000, 3)
    assert hb.get_header().mlen > 0 and rig.last("EXTENDED_SYS_STATE").landed_state == px4.MAV_LANDED_STATE_ON_GROUND


def test_default_stream_rates() -> None:
    rig = Rig()
    rig.run(2.0)
    count = {k: sum(m.get_type() == k for m in rig.rx) for k in
             ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS",
              "EXTENDED_SYS_STATE", "ALTITUDE", "HOME_POSITION", "BATTERY_STATUS", "ATTITUDE_TARGET")}
    want = {"ATTITUDE": 200, "ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 60, "GLOBAL_POSITION_INT": 100,
            "SYS_STATUS": 10, "EXTENDED_SYS_STATE": 10, "ALTITUDE": 20, "HOME_POSITION": 1, "BATTERY_STATUS": 1}
    for k, n in want.items():
        assert abs(count[k] - n) <= max(2, 0.1 * n), (k, count[k])
    assert count["ATTITUDE_TARGET"] == 0  # only in OFFBOARD
    st = rig.last("SYS_STATUS")
    assert st.onboard_control_sensors_health & 32 and st.onboard_control_sensors_health & (1 << 28)
    lp = rig.last("LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, -2.0, 0.0), abs=1e-6)
    gp = rig.last("GLOBAL_POSITION_INT")
    assert gp.alt == 488000 and gp.lat > 473977420  # 1 m north of the fixed geodetic origin


def test_offboard_arm_rules_and_ack_targets() -> None:
    rig = Rig()
    # Disarmed: switching to OFFBOARD without a stream is ACCEPTED (intention), the heartbeat shows it ...
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD) == [OK]
    rig.run(1.0)
    assert rig.last("HEARTBEAT").custom_mode == 0x60000
    assert not rig.last("SYS_STATUS").onboard_control_sensors_health & (1 << 28)  # not armable
    # ... but arming in OFFBOARD without the stream is TEMPORARILY_REJECTED.
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [TEMP]
    rig.run(0.3, rig.hover_stream)
    acks = rig.send(rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = next(a for a in acks if a.get_type() == "COMMAND_ACK")
    assert ack.result == OK and (ack.target_system, ack.target_component) == (245, 190)
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (SYSID, 1)
    rig.run(1.0, rig.hover_stream)
    hb = rig.last("HEARTBEAT")
    assert (hb.base_mode, hb.custom_mode, hb.system_status) == (129, 0x60000, 4)  # rates-only offboard, armed
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]  # already armed: ACCEPTED
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 0.5 + 2.0) == [UNSUP]


def test_a_refused_mode_is_temporarily_rejected_with_a_live_stream() -> None:
    """Fault injection for the formation tests (``refused_modes``): OFFBOARD refused although the stream is live."""
    rig = Rig()
    rig.ap.refused_modes = frozenset({"OFFBOARD"})
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    rig.rates(thrust=0.2)
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1 | 128, px4.MAIN_OFFBOARD, 0) == [TEMP]
    assert rig.ap.nav.name == "HOLD"
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, px4.SUB_AUTO_LAND) == [OK]  # the others still run


def test_mode_switch_ack_rules_when_armed() -> None:
    rig = Rig()
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]  # arming in Hold is fine
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD) == [TEMP]  # armed, no stream
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_POSCTL, 0) == [TEMP]  # no RC, headless
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, 1) == [TEMP]  # AUTO.READY unsupported
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1, 42, 0) == [OK]  # unknown main: no change, ACCEPTED
    rig.rates(thrust=0.2)
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1 | 128, px4.MAIN_OFFBOARD, 0) == [OK]
    assert rig.ap.nav.name == "OFFBOARD"
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, 1, px4.MAIN_AUTO, px4.SUB_AUTO_LOITER) == [OK]
    # SET_MODE message is handled like DO_SET_MODE.
    rig.send(rig.cli.set_mode_encode(SYSID, 1, px4.encode_custom_mode(px4.MAIN_AUTO, px4.SUB_AUTO_LAND)))
    assert rig.ap.nav.name == "LAND"


def test_decode_set_mode() -> None:
    assert decode_set_mode(1, 4, 3)[0].name == "HOLD"  # type: ignore[union-attr]
    assert decode_set_mode(1, 4, 0)[0].name == "MISSION"  # type: ignore[union-attr]
    assert decode_set_mode(1, 4, 7) == (None, False)
    assert decode_set_mode(1, NAN, 0) == (None, True)
    assert decode_set_mode(4, 0, 0)[0].name == "MISSION"  # type: ignore[union-attr]


def test_set_mode_fields_are_cast_like_commander() -> None:
    """docs/px4.md section 4: PX4 casts each DO_SET_MODE field to uint8 (NaN -> 0) and needs MANUAL_INPUT for
    MANUAL; a base mode without a flag it knows changes nothing."""
    assert [as_uint8(v) for v in (NAN, math.inf, -math.inf, 3e9, 256.0, 1.9, -1.0)] == [0, 0, 0, 0, 0, 1, 255]
    assert decode_set_mode(NAN, NAN, NAN) == (None, True)
    assert decode_set_mode(0, 0, 0) == (None, True)
    assert decode_set_mode(px4.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, 0, 0)[0] == px4.MODES["MANUAL"]
    assert decode_set_mode(1, 4 + 256, 3)[0] == px4.MODES["HOLD"]  # the low byte counts
    rig = Rig()
    for params in ((NAN, NAN, NAN), (NAN,), (0.0, 0.0, 0.0), (NAN, px4.MAIN_MANUAL, 0.0)):
        assert rig.command(px4.MAV_CMD_DO_SET_MODE, *params) == [OK]
        assert (rig.ap.intention.name, rig.ap.nav.name) == ("HOLD", "HOLD")  # was MANUAL before this fix
    rig.send(rig.cli.set_mode_encode(SYSID, 0, 0))  # SET_MODE with base mode 0: no change either
    assert rig.ap.nav.name == "HOLD"
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, NAN, NAN, NAN) == [OK] and rig.ap.nav.name == "HOLD"


def test_nan_only_stream_is_an_offboard_signal_as_in_px4() -> None:
    """docs/px4.md section 3: PX4 refreshes the offboard signal from the type mask alone, so a NaN-only stream
    lets OFFBOARD and ARM through, as on PX4; what is flown is 'hold the current rates' at zero thrust."""
    rig = Rig()
    nan_stream = lambda: rig.rates(NAN, NAN, NAN, thrust=NAN)  # noqa: E731
    rig.run(0.3, nan_stream)
    assert rig.ap.offboard_ok(rig.t)
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD) == [OK]
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    rig.run(1.0, nan_stream)
    assert rig.ap.armed and rig.ap.nav.name == "OFFBOARD" and not rig.ap.failsafe
    assert rig.model.last_thrust_u == 0.0 and rig.model.height < 0.02  # NaN thrust: motors at zero, stays down


def test_invalid_quaternion_holds_current_rates_not_the_old_setpoint() -> None:
    """docs/px4.md section 3: after a zero or NaN quaternion PX4's attitude loop gives NaN rates, replaced by the
    measured ones: the previous setpoint is not flown on, the signal stays alive, and no failsafe trips."""
    rig = Rig()
    rig.run(0.3, rig.hover_stream)
    rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    tilted = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]  # 11.5 deg roll
    hover = rig.model.hover_throttle

    def attitude(q: list[float]) -> None:
        rig.send(rig.cli.set_attitude_target_encode(0, SYSID, 1, 7, q, 0.0, 0.0, 0.0, hover))

    rig.run(0.5, lambda: attitude(tilted))
    assert type(rig.ap.setpoint(rig.t)).__name__ == "AttitudeSetpoint"
    attitude([2.0 * v for v in tilted])  # not unit length: normalised, as PX4 does
    assert type(rig.ap.setpoint(rig.t)).__name__ == "AttitudeSetpoint"
    for bad in ([0.0, 0.0, 0.0, 0.0], [NAN, 0.0, 0.0, 1.0]):
        attitude(bad)
        sp = rig.ap.setpoint(rig.t)
        assert type(sp).__name__ == "RateSetpoint" and np.all(np.isnan(sp.rates))  # type: ignore[union-attr]
        assert sp.thrust == pytest.approx(hover)  # type: ignore[union-attr]
    rig.run(0.5, lambda: attitude([0.0, 0.0, 0.0, 0.0]))
    assert rig.ap.offboard_ok(rig.t) and not rig.ap.failsafe and rig.ap.nav.name == "OFFBOARD"
    assert any("invalid quaternion" in m for m in rig.ap.log.messages)


def test_position_target_signal_follows_px4s_receiver() -> None:
    """docs/px4.md section 3: a SET_POSITION_TARGET_LOCAL_NED is a signal only if some used axis is not NaN, in
    LOCAL_NED or BODY_NED, and not with FORCE_SET; the mask alone is not enough."""

    def signal(mask: int, frame: int = 1, xyz: tuple[float, float, float] = (0.0, 0.0, -1.0),
               vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> bool:
        rig = Rig()
        rig.send(rig.cli.set_position_target_local_ned_encode(0, SYSID, 1, frame, mask, *xyz, *vel, 0.0, 0.0, 0.0,
                                                              0.0, 0.0))
        return rig.ap.offboard_ok(rig.t)

    pos_only = 0b110111111000  # velocity, acceleration, yaw, yaw rate ignored
    assert signal(pos_only)
    assert not signal(pos_only, xyz=(NAN, NAN, NAN))  # every used axis NaN: PX4 says "invalid"
    assert signal(pos_only, xyz=(NAN, 1.0, -1.0))  # one finite axis is enough
    assert not signal(pos_only, frame=7)  # LOCAL_OFFSET_NED: unsupported frame
    vel_only = 0b110111000111
    assert signal(vel_only, frame=8)  # BODY_NED velocity
    assert not signal(vel_only, frame=8, vel=(NAN, NAN, NAN))
    assert not signal(0b110000111111 | 512)  # acceleration with FORCE_SET: not supported
    assert not signal(0b111111111111)  # everything ignored


def test_commands_for_other_targets_are_ignored_without_ack() -> None:
    rig = Rig()
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(SYSID + 1, 1)) == []
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(SYSID, 50)) == []
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(0, 0)) == []
    assert not rig.ap.armed
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(SYSID, 0)) == [OK]  # component broadcast
    # A setpoint for another system gives no offboard signal.
    rig.send(rig.cli.set_attitude_target_encode(0, SYSID + 1, 1, 128, [0.0] * 4, 0, 0, 0, 0.5))
    assert not rig.ap.offboard_ok(rig.t)
    assert rig.command(2000, 1.0) == [UNSUP]  # a command nobody supports


def test_set_message_interval_and_request_message() -> None:
    rig = Rig()
    att = mavlink2.MAVLINK_MSG_ID_ATTITUDE
    assert rig.command(px4.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000, 0, 0, 0, 0, 0) == [OK]  # 10 Hz
    assert rig.command(px4.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 100_000) == [FAILED]  # HEARTBEAT
    assert rig.command(px4.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000) == [FAILED]  # unknown stream
    assert rig.command(px4.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000, 1.0) == [FAILED]  # param3 != 0
    assert rig.command(px4.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, -1) == [OK]
    rig.run(2.0)
    assert abs(sum(m.get_type() == "ATTITUDE" for m in rig.rx) - 20) <= 2
    assert sum(m.get_type() == "BATTERY_STATUS" for m in rig.rx) == 0
    replies = rig.send(rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_REQUEST_MESSAGE, 0, 148, *[NAN] * 6))
    assert [r.get_type() for r in replies] == ["AUTOPILOT_VERSION", "COMMAND_ACK"]  # message before ACK
    assert replies[0].capabilities & 8192 and replies[1].result == OK
    replies = rig.send(rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_REQUEST_MESSAGE, 0, 242, *[NAN] * 6))
    assert replies[0].get_type() == "HOME_POSITION" and replies[0].x == pytest.approx(1.0)
    assert rig.command(px4.MAV_CMD_REQUEST_MESSAGE, 12345) == [DENIED]
    replies = rig.send(rig.cli.command_long_encode(0, 0, px4.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1,
                                                   *[NAN] * 6))
    assert replies[0].get_type() == "AUTOPILOT_VERSION"
    replies = rig.send(rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_GET_MESSAGE_INTERVAL, 0, att, *[NAN] * 6))
    assert replies[0].get_type() == "MESSAGE_INTERVAL" and replies[0].interval_us == 100_000


def test_takeoff_then_hold_then_land_then_disarm() -> None:
    rig = Rig()
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    assert rig.command(px4.MAV_CMD_NAV_TAKEOFF) == [OK]  # all NaN: MIS_TAKEOFF_ALT above home
    rig.run(1.0)
    assert rig.last("EXTENDED_SYS_STATE").landed_state == px4.MAV_LANDED_STATE_TAKEOFF
    assert rig.last("HEARTBEAT").custom_mode == 0x2040000
    rig.run(5.0)
    assert rig.ap.nav.name == "HOLD" and rig.last("HEARTBEAT").custom_mode == 0x3040000
    assert rig.model.p == pytest.approx([1.0, -2.0, -2.5], abs=0.2)
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == [TEMP]  # in air
    rig.run(3.0)
    assert rig.model.p == pytest.approx([1.0, -2.0, -2.5], abs=0.15)  # HOLD keeps position
    assert rig.command(px4.MAV_CMD_NAV_LAND) == [OK]
    rig.run(1.5)
    assert rig.last("EXTENDED_SYS_STATE").landed_state == px4.MAV_LANDED_STATE_LANDING
    assert rig.model.v[2] == pytest.approx(0.7, abs=0.15)  # PX4's MPC_LAND_SPEED
    rig.run(3.5)
    assert rig.ap.armed and rig.ap.landed()  # landed, COM_DISARM_LAND (2 s) not yet over
    rig.run(2.5)
    assert not rig.ap.armed and rig.last("HEARTBEAT").system_status == px4.MAV_STATE_STANDBY
    assert rig.ap.intention.name == "HOLD"


def test_preflight_auto_disarm() -> None:
    rig = Rig(Px4Params(COM_DISARM_PRFLT=2.0))
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    rig.run(1.9)
    assert rig.ap.armed
    rig.run(0.2)
    assert not rig.ap.armed


@pytest.mark.parametrize(("action", "custom_mode"), [("RTL", 0x5040000), ("HOLD", 0x3040000), ("LAND", 0x6040000)])
def test_offboard_loss_failsafe_and_recovery(action: str, custom_mode: int) -> None:
    rig = Rig(Px4Params(offboard_loss_action=action))
    rig.run(0.2, rig.hover_stream)
    assert rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD) == [OK]
    assert rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == [OK]
    rig.run(1.5, lambda: rig.rates(thrust=0.4))  # climb
    rig.run(1.5, rig.hover_stream)
    assert rig.ap.nav.name == "OFFBOARD" and rig.model.height > 1.0
    rig.run(0.9)  # stream stopped, less than COM_OF_LOSS_T
    assert rig.last("HEARTBEAT").custom_mode == 0x60000 or rig.ap.nav.name == "OFFBOARD"
    rig.run(0.3)
    assert rig.ap.failsafe and rig.ap.nav.name == action
    rig.run(1.1)
    hb = rig.last("HEARTBEAT")
    assert (hb.custom_mode, hb.system_status) == (custom_mode, px4.MAV_STATE_CRITICAL)
    rig.run(1.2, rig.hover_stream)  # stream back: OFFBOARD again, failsafe cleared
    hb = rig.last("HEARTBEAT")
    assert (hb.custom_mode, hb.system_status) == (0x60000, px4.MAV_STATE_ACTIVE)
    assert not rig.ap.failsafe


@pytest.mark.slow
def test_offboard_loss_rtl_returns_home_and_disarms() -> None:
    rig = Rig()
    rig.run(0.2, rig.hover_stream)
    rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    goto = rig.cli.set_position_target_local_ned_encode(0, SYSID, 1, 1, 0xDF8, 2.5, -2.0, -1.5, *[0.0] * 8)
    rig.run(5.0, lambda: rig.send(goto))  # position offboard: fly 1.5 m north, 1.5 m up
    assert rig.model.p == pytest.approx([2.5, -2.0, -1.5], abs=0.2)
    assert rig.last("HEARTBEAT").base_mode == 128 | 1 | 16  # offboard with a position stream
    rig.run(12.0)
    assert not rig.ap.armed
    assert rig.model.p[:2] == pytest.approx([1.0, -2.0], abs=0.3)  # back over home
    assert rig.model.height < 0.02


def test_nan_and_out_of_range_setpoints() -> None:
    rig = Rig()
    rig.run(0.2, rig.hover_stream)
    rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    rig.run(1.0, lambda: rig.rates(thrust=0.35))
    # NaN roll/pitch/yaw rates: "no correction" -> the vehicle keeps its (zero) rates, and stays armed.
    rig.run(1.0, lambda: rig.rates(NAN, NAN, NAN, thrust=NAN))
    assert rig.ap.armed and np.all(np.isfinite(rig.model.p))
    assert rig.model.omega == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert rig.model.last_thrust_u == 0.0  # NaN thrust -> 0
    assert any("non-finite thrust" in m for m in rig.ap.log.messages)
    assert any("non-finite body rate" in m for m in rig.ap.log.messages)
    rig.rates(1e6, -1e6, 0.0, thrust=7.0)
    rig.run(0.02)
    assert np.max(np.abs(rig.model.last_rates_cmd)) <= math.radians(1000.0) + 1e-9
    assert rig.model.last_thrust_u == 1.0
    n_logs = len(rig.ap.log.messages)
    rig.run(0.5, lambda: rig.rates(1e6, -1e6, 0.0, thrust=7.0))
    assert len(rig.ap.log.messages) == n_logs  # logged once per cause
    # Yaw-ignored mask (128|4) is still a valid rate stream; 0x83 (roll+pitch ignored) is no signal.
    rig.rates(0.0, 0.0, 5.0, thrust=0.3, mask=128 | 4)
    assert math.isnan(rig.ap.setpoint(rig.t).rates[2])  # type: ignore[union-attr]
    t_sig = rig.ap._last_ocm
    rig.t += 0.1
    rig.rates(mask=0x83)
    assert rig.ap._last_ocm == t_sig


def test_garbage_and_unknown_messages_never_crash() -> None:
    rig = Rig()
    rng = np.random.default_rng(0)
    for _ in range(200):
        assert rig.feed(rng.integers(0, 256, size=int(rng.integers(1, 300))).astype(np.uint8).tobytes()) == []
    frame = rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[NAN] * 6).pack(rig.cli)
    corrupted = bytearray(frame)
    corrupted[-3] ^= 0xFF  # CRC no longer matches
    assert rig.feed(bytes(corrupted)) == [] and not rig.ap.armed
    assert any("bad MAVLink data" in m for m in rig.ap.log.messages)
    # MAVLink 1 frames are accepted.
    v1 = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame1 = v1.command_long_encode(SYSID, 1, px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[NAN] * 6).pack(
        v1, force_mavlink1=True)
    assert frame1[0] == 0xFE
    assert [r.result for r in rig.feed(frame1)] == [OK]
    # Mocap input is accepted silently; a message from the autopilot's own id is ignored.
    assert rig.send(rig.cli.vision_position_estimate_encode(0, 1.0, 2.0, -1.0, 0.0, 0.0, 0.0)) == []
    own = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    assert rig.feed(own.command_long_encode(SYSID, 1, 400, 0, 0, *[NAN] * 6).pack(own)) == []


def test_log_once_and_params() -> None:
    seen: list[str] = []
    log = LogOnce(seen.append)
    assert log("cause a", "x") and not log("cause a", "y") and log("cause b")
    assert seen == ["cause a: x", "cause b"] and log.counts["cause a"] == 2
    with pytest.raises(ConfigError, match="offboard_loss_action"):
        Px4Params(offboard_loss_action="DANCE")
    with pytest.raises(ConfigError, match="COM_OF_LOSS_T"):
        Px4Params(COM_OF_LOSS_T=NAN)
    rig = Rig()
    replies = rig.send(rig.cli.param_set_encode(SYSID, 1, b"MIS_TAKEOFF_ALT", 1.5, 9))
    assert replies[0].param_value == pytest.approx(1.5) and rig.ap.params.MIS_TAKEOFF_ALT == 1.5
    listed = rig.send(rig.cli.param_request_list_encode(SYSID, 1))
    assert [m.param_id for m in listed] == list(PARAM_TABLE) and {m.param_count for m in listed} == {len(PARAM_TABLE)}


def _reference_frame(msg: mavlink2.MAVLink_message | Outgoing, seq: int, sysid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    if isinstance(msg, Outgoing):  # a stream's pre-compiled message: as pymavlink's object of the same fields
        msg = msg.hot.cls(*msg.fields)
    return bytes(msg.pack(mav))


def test_frames_are_pymavlinks_bytes() -> None:
    rig = Rig()
    rig.run(0.2, rig.hover_stream)
    rig.command(px4.MAV_CMD_DO_SET_MODE, *OFFBOARD)
    rig.command(px4.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    rig.run(2.1, rig.hover_stream)  # every stream has been due at least once, ATTITUDE_TARGET in OFFBOARD
    ap = rig.ap
    built = [ap._builders[mid](rig.t) for mid in ap._builders]
    msgs = [m for m in built if m is not None]
    assert len(msgs) == len(built)
    msgs += [ap._param_value("COM_OBL_RC_ACT"), ap.mav.command_ack_encode(400, 0, 0, 0, 245, 190),
             ap.mav.message_interval_encode(30, 10_000), ap.mav.timesync_encode(123, 456),
             mavlink2.MAVLink_system_time_message(0, 0)]  # all-zero payload: MAVLink 2 keeps one byte
    kinds = set()
    for i, m in enumerate(msgs):
        kinds.add(m.get_type())
        seq = (250 + i) % 256
        assert frame_v2(m, seq, SYSID, 1) == _reference_frame(m, seq, SYSID), m.get_type()
    assert len(kinds) == 17
    # pack() numbers the frames in order, wrapping at 256.
    ap.mav.seq = 254
    frames = ap.pack(msgs[:3])
    assert [f[4] for f in frames] == [254, 255, 0] and ap.mav.seq == 1
    assert [m.get_type() for f in frames for m in parse_datagram(f)] == [m.get_type() for m in msgs[:3]]


def test_unpackable_replies_and_builders_never_end_the_vehicle() -> None:
    rig = Rig()
    # GET_MESSAGE_INTERVAL of an id past uint16 used to raise struct.error from pack(), outside handle()'s guard.
    replies = rig.send(rig.cli.command_long_encode(SYSID, 1, px4.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 70000.0,
                                                   *[NAN] * 6))
    assert [(r.get_type(), r.result) for r in replies] == [("COMMAND_ACK", DENIED)]
    # Any message whose fields do not fit the wire is dropped by pack(), logged once, and takes no sequence number.
    seq = rig.ap.mav.seq
    bad = rig.ap.mav.message_interval_encode(1 << 20, 0)
    good = rig.ap.mav.message_interval_encode(30, 0)
    frames = rig.ap.pack([bad, good, bad])
    assert [m.message_id for f in frames for m in parse_datagram(f)] == [30] and rig.ap.mav.seq == (seq + 1) % 256
    assert sum("cannot pack MESSAGE_INTERVAL" in m for m in rig.ap.log.messages) == 1
    # A telemetry builder that raises skips its message; the others still go out.
    def broken(now: float) -> mavlink2.MAVLink_message:
        raise ValueError("boom")

    rig.ap._builders[mavlink2.MAVLINK_MSG_ID_ATTITUDE] = broken
    rig.run(1.0)
    assert any(m.get_type() == "ATTITUDE_QUATERNION" for m in rig.rx)
    assert not any(m.get_type() == "ATTITUDE" for m in rig.rx)
    assert sum("cannot build message 30" in m for m in rig.ap.log.messages) == 1


def test_endpoint_latches_only_onto_well_formed_frames() -> None:
    """Issue 9: junk (garbage, a bad CRC, a truncated frame) before or after the controller's first frame never
    chooses the partner; the real peer gets every datagram, junk senders none; the junk is counted, logged once."""

    def sock() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
        return s

    def drain(s: socket.socket) -> int:
        s.setblocking(False)
        n = 0
        try:
            while True:
                s.recv(65535)
                n += 1
        except BlockingIOError:
            pass
        s.settimeout(1.0)
        return n

    client, peer, other, junk = sock(), sock(), sock(), sock()
    ep = UdpAutopilotEndpoint(0, client.getsockname()[1])
    cli = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    hb = cli.heartbeat_encode(px4.MAV_TYPE_GCS, px4.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(cli)
    bad_crc = bytearray(hb)
    bad_crc[-1] ^= 0xFF
    junks = [b"\x00junk-datagram!!\xfd", hb[:-4], bytes(bad_crc), b"\xfd\xff" + bytes(40)]
    assert len(junks[0]) == 17

    def exchange(sends: list[tuple[socket.socket, bytes]], n_tx: int = 5) -> None:
        for s, data in sends:
            s.sendto(data, ep.local_address)
        time.sleep(0.05)
        ep.receive()
        ep.send([hb] * n_tx)
        time.sleep(0.05)

    try:
        # Junk first: telemetry still goes to the client port.
        exchange([(junk, j) for j in junks])
        assert not ep.latched and ep.rx_junk == 4
        assert drain(client) == 5 and drain(junk) == 0
        # The controller's first frame latches; junk after it changes nothing.
        exchange([(peer, hb)])
        assert ep.latched and ep.partner == peer.getsockname()
        assert drain(peer) == 5
        exchange([(junk, j) for j in junks] + [(peer, hb)] + [(junk, j) for j in junks])
        assert ep.partner == peer.getsockname() and ep.rx_junk == 12
        assert drain(peer) == 5 and drain(junk) == 0 and drain(client) == 0
        # A later well-formed sender takes over (PX4's behaviour); junk prefixing a real frame still counts as real.
        exchange([(other, b"junk" + hb)])
        assert ep.partner == other.getsockname() and ep.rx_junk == 12
        assert drain(other) == 5 and drain(peer) == 0 and drain(junk) == 0
        assert ep.rx_datagrams == 15
        assert ep.log.counts["datagram without a well-formed MAVLink frame ignored (no latching, no reply)"] == 12
        assert sum("without a well-formed" in m for m in ep.log.messages) == 1  # logged once
    finally:
        ep.close()
        for s in (client, peer, other, junk):
            s.close()
