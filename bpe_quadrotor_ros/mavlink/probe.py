"""A read-mostly MAVLink client for ``preflight``: listens to one vehicle, asks PX4 questions, changes nothing.

:class:`VehicleProbe` opens the same endpoint the vehicle's controller would (``endpoint.default_endpoint`` or the
experiment's own), and in :meth:`VehicleProbe.service` (single-threaded, called by the owner's loop with the time)
reads every datagram that has arrived and sends the requests that are due: TIMESYNC (round trip), one
PARAM_REQUEST_READ per parameter until PX4 answers, and MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION and for the
telemetry PX4 has not streamed by itself. It never sends a HEARTBEAT, a setpoint, a mode or arming command, or a
PARAM_SET. :meth:`VehicleProbe.observation` sums up what it saw as a
:class:`~bpe_quadrotor_ros.supervision.preflight.LinkObservation`.

On a ``udpin`` endpoint nothing can be sent before the vehicle has spoken (PX4 latches onto whoever speaks to it,
docs/px4.md section 1); on ``udpout`` and serial endpoints the first request is what makes PX4 answer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.control.geometry import euler_zyx, quat_wxyz_to_rotmat
from bpe_quadrotor_ros.errors import LinkError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import MavlinkCodec
from bpe_quadrotor_ros.mavlink.endpoint import Transport, latch, open_transport, parse_endpoint
from bpe_quadrotor_ros.mavlink.signing import IFLAG_SIGNED, Signer, Verdict
from bpe_quadrotor_ros.supervision.link_health import RoundTrip, SequenceLoss
from bpe_quadrotor_ros.supervision.preflight import LinkObservation, median_angles

TIMESYNC_PERIOD_S = 0.2  # [s] one round-trip sample this often
PARAM_RETRY_S = 0.5  # [s] an unanswered PARAM_REQUEST_READ is sent again after this
PARAM_TRIES = 6
REQUEST_RETRY_S = 1.0  # [s] REQUEST_MESSAGE for what PX4 has not sent by itself, this often
REQUEST_TRIES = 3
MAX_DATAGRAMS = 200  # most datagrams read per service() call
MAX_SAMPLES = 2000  # estimate samples kept (a few seconds at PX4's 30 Hz)
WANTED_TELEMETRY = ("SYS_STATUS", "BATTERY_STATUS", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION")


class VehicleProbe:
    """Listens to one vehicle on its endpoint and asks PX4 for what preflight needs.

    Args:
        vehicle_id: vehicle id k: the expected MAV_SYS_ID (docs/px4.md section 1).
        endpoint: connection string (``udpin:127.0.0.1:14540``, ``udpout:...``, ``serial:/dev/ttyUSB0:57600``).
        params: PX4 parameter names to read.
        signing_key: the experiment's MAVLink 2 signing key (32 bytes), None without signing.
        transport: an open transport (tests); ``endpoint`` then only names it.

    Raises:
        LinkError: the endpoint cannot be parsed or opened (the message names it).
    """

    def __init__(self, vehicle_id: int, endpoint: str, params: Sequence[str], signing_key: bytes | None = None,
                 transport: Transport | None = None) -> None:
        self.vehicle_id = int(vehicle_id)
        self.endpoint = endpoint
        self._datagrams = True
        if transport is None:
            ep = parse_endpoint(endpoint)
            self._datagrams = ep.scheme in ("udpin", "udpout")
            transport = open_transport(ep)
        self._transport = transport
        self._signer = Signer(signing_key) if signing_key is not None else None
        self._codec = MavlinkCodec(self.vehicle_id, px4.MAV_COMP_ID_ONBOARD_COMPUTER, self._signer)
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "PARAM_VALUE": self._on_param, "TIMESYNC": self._on_timesync,
            "AUTOPILOT_VERSION": self._on_version, "SYS_STATUS": self._on_sys_status,
            "BATTERY_STATUS": self._on_battery, "LOCAL_POSITION_NED": self._on_local_position,
            "ATTITUDE_QUATERNION": self._on_attitude, "ODOMETRY": self._on_odometry,
        }
        self.heartbeats: dict[tuple[int, int], tuple[int, int]] = {}
        self.sw_version: int | None = None
        self.loss = SequenceLoss()  # its totals: the whole observation
        self.round_trip = RoundTrip(window_s=math.inf)
        self.signed = self.unsigned = self.bad_signature = 0
        self.params: dict[str, float | int] = {}
        self.param_types: dict[str, int] = {}
        self._param_tries = dict.fromkeys(params, 0)
        self._param_due = dict.fromkeys(params, -math.inf)
        self._seen: set[str] = set()
        self._requests: dict[str, tuple[int, float]] = {}  # message name -> (tries, next due)
        self._next_timesync = -math.inf
        self.battery_pct: int | None = None
        self.battery_v: float | None = None
        self._positions: list[tuple[float, float, float]] = []
        self._attitudes: list[tuple[float, float, float]] = []
        self._odometry: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
        self.bytes_received = 0
        self.t_first: float | None = None  # when the vehicle was first heard [s]

    def close(self) -> None:
        """Release the endpoint; idempotent."""
        self._transport.close()

    # ---------------------------------------------------------------------------------------------- the loop

    def service(self, now: float) -> None:
        """Read what has arrived, then send what is due, at ``now`` [s, the owner's monotonic clock]."""
        for _ in range(MAX_DATAGRAMS):
            try:
                data = self._transport.recv(0.0)
            except (OSError, LinkError):
                break
            if not data:
                break
            self._feed(data, now)
        self._send_due(now)

    @property
    def heard(self) -> bool:
        """The vehicle's autopilot has been heard."""
        return (self.vehicle_id, px4.MAV_COMP_ID_AUTOPILOT1) in self.heartbeats

    @property
    def answered(self) -> bool:
        """Every parameter and the autopilot version have answers (the observation can end early on that)."""
        return self.sw_version is not None and all(n in self.params for n in self._param_tries)

    def _feed(self, data: bytes, now: float) -> None:
        self.bytes_received += len(data)
        msgs = self._codec.parse(data, datagram=self._datagrams)
        from_vehicle = False
        for m in msgs:
            kind = m.get_type()
            if kind.startswith(("BAD_DATA", "UNKNOWN_")):
                continue
            src, comp = m.get_srcSystem(), m.get_srcComponent()
            if kind == "HEARTBEAT":
                self.heartbeats[(src, comp)] = (int(m.autopilot), int(m.type))
            if src != self.vehicle_id:
                continue
            from_vehicle = True
            if comp == px4.MAV_COMP_ID_AUTOPILOT1:
                self.loss.frame(m.get_seq(), now)
                if self.t_first is None:
                    self.t_first = now
            if not self._signature_ok(m):
                continue
            handler = self._handlers.get(kind)
            if handler is not None and comp == px4.MAV_COMP_ID_AUTOPILOT1:
                self._seen.add(kind)
                handler(m, now)
        if from_vehicle:
            latch(self._transport)

    def _signature_ok(self, m: Any) -> bool:
        """Count the frame's signing state; True if its content may be used (the link's rule, docs/px4.md 12)."""
        buf = bytes(m.get_msgbuf())
        signed = len(buf) > 10 and buf[0] == 0xFD and bool(buf[2] & IFLAG_SIGNED)
        if self._signer is None:
            if signed:
                self.signed += 1
            else:
                self.unsigned += 1
            return True
        verdict = self._signer.check(m)
        if verdict is Verdict.SIGNED:
            self.signed += 1
            return True
        if signed:
            self.bad_signature += 1
        else:
            self.unsigned += 1
        return False

    def _send(self, data: bytes) -> bool:
        try:
            return bool(self._transport.send(data))
        except (OSError, LinkError):
            return False

    def _send_due(self, now: float) -> None:
        k, comp = self.vehicle_id, px4.MAV_COMP_ID_AUTOPILOT1
        if now >= self._next_timesync:
            self._next_timesync = now + TIMESYNC_PERIOD_S
            ts1 = self.round_trip.request(now)
            if not self._send(self._codec.timesync_request(ts1)):
                self.round_trip.cancel(ts1)  # not sent (udpin before the vehicle spoke): not a lost request
        for name, tries in self._param_tries.items():
            if name in self.params or tries >= PARAM_TRIES or now < self._param_due[name]:
                continue
            if self._send(self._codec.param_request_read(k, comp, name)):
                self._param_tries[name] = tries + 1
            self._param_due[name] = now + PARAM_RETRY_S
        wanted = ["AUTOPILOT_VERSION"] if self.sw_version is None else []
        if self.t_first is not None and now - self.t_first >= REQUEST_RETRY_S:
            wanted += [n for n in WANTED_TELEMETRY if n not in self._seen]
        for name in wanted:
            tries, due = self._requests.get(name, (0, -math.inf))
            if tries >= REQUEST_TRIES or now < due:
                continue
            mid = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            sent = self._send(self._codec.command_long(k, comp, px4.MAV_CMD_REQUEST_MESSAGE, 0, (float(mid),)))
            self._requests[name] = (tries + 1 if sent else tries, now + REQUEST_RETRY_S)

    # ---------------------------------------------------------------------------------------------- messages

    def _on_param(self, m: Any, now: float) -> None:
        pid = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else str(m.param_id)
        name = pid.rstrip("\x00")
        ptype = int(m.param_type)
        self.params[name] = px4.decode_param_value(float(m.param_value), ptype)
        self.param_types[name] = ptype

    def _on_timesync(self, m: Any, now: float) -> None:
        self.round_trip.answer(int(m.tc1), int(m.ts1), now)

    def _on_version(self, m: Any, now: float) -> None:
        self.sw_version = int(m.flight_sw_version)

    def _on_sys_status(self, m: Any, now: float) -> None:
        if self.battery_pct is None or "BATTERY_STATUS" not in self._seen:
            self.battery_pct = int(m.battery_remaining)
        if int(m.voltage_battery) not in (0, 0xFFFF):
            self.battery_v = int(m.voltage_battery) * 1e-3

    def _on_battery(self, m: Any, now: float) -> None:
        self.battery_pct = int(m.battery_remaining)
        cells = [int(c) for c in m.voltages if int(c) != 0xFFFF]
        if cells and "SYS_STATUS" not in self._seen:
            self.battery_v = sum(cells) * 1e-3

    def _on_local_position(self, m: Any, now: float) -> None:
        if len(self._positions) < MAX_SAMPLES:
            self._positions.append((float(m.x), float(m.y), float(m.z)))

    def _on_attitude(self, m: Any, now: float) -> None:
        q = np.array([m.q1, m.q2, m.q3, m.q4], dtype=np.float64)
        if len(self._attitudes) < MAX_SAMPLES and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
            r, p, y = euler_zyx(quat_wxyz_to_rotmat(q / np.linalg.norm(q)))
            self._attitudes.append((float(r), float(p), float(y)))

    def _on_odometry(self, m: Any, now: float) -> None:
        if int(m.frame_id) != 1 or len(self._odometry) >= MAX_SAMPLES:  # MAV_FRAME_LOCAL_NED only
            return
        q = np.array(list(m.q), dtype=np.float64)
        if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5):
            return
        r, p, y = euler_zyx(quat_wxyz_to_rotmat(q / np.linalg.norm(q)))
        self._odometry.append(((float(m.x), float(m.y), float(m.z)), (float(r), float(p), float(y))))

    # ---------------------------------------------------------------------------------------------- result

    def observation(self) -> LinkObservation:
        """What the probe saw, as preflight reads it."""
        p: tuple[float, float, float] | None = None
        rpy: tuple[float, float, float] | None = None
        source = ""
        if self._odometry:
            p = _median3([o[0] for o in self._odometry])
            rpy = median_angles([o[1] for o in self._odometry])
            source = "ODOMETRY"
        elif self._positions:
            p = _median3(self._positions)
            rpy = median_angles(self._attitudes) if self._attitudes else None
            source = "LOCAL_POSITION_NED" + (" + ATTITUDE_QUATERNION" if rpy is not None else "")
        return LinkObservation(
            vehicle=self.vehicle_id, endpoint=self.endpoint, heartbeats=dict(self.heartbeats),
            sw_version=self.sw_version, frames=self.loss.received, missing=self.loss.missing,
            round_trips=self.round_trip.samples(), timesync_requests=self.round_trip.requests,
            signed=self.signed, unsigned=self.unsigned, bad_signature=self.bad_signature, params=dict(self.params),
            param_types=dict(self.param_types), battery_pct=self.battery_pct, battery_v=self.battery_v,
            estimate_p=p, estimate_rpy=rpy, estimate_source=source,
        )


def _median3(points: Sequence[tuple[float, float, float]]) -> tuple[float, float, float]:
    a = np.median(np.asarray(points, dtype=np.float64), axis=0)
    return float(a[0]), float(a[1]), float(a[2])
