"""One mock PX4 vehicle as a pure object: MAVLink in, autopilot tick, physics, MAVLink out, motion capture due.

:class:`MockVehicleCore` is what one ``mock_vehicle`` process did per loop iteration, with the time passed in, so
that ``mock_vehicle`` (one vehicle) and ``mock_fleet`` (every vehicle of an experiment, one process) run the
same code and cannot drift apart. It owns a :class:`~bpe_quadrotor_ros.mock.autopilot.MockAutopilot` (PX4's
MAVLink behaviour, docs/px4.md section 11) and its :class:`~bpe_quadrotor_ros.mock.model.MockModel`
(physics in steps of at most 1 / physics_hz that land on every loop time); it reads no clock, opens no socket and
knows no ROS. The caller moves the datagrams (:class:`~bpe_quadrotor_ros.mock.udp.UdpAutopilotEndpoint`)
and publishes the motion-capture samples (``ros_io`` turns them into ENU/FLU messages).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink import px4
from bpe_quadrotor_ros.mavlink.codec import MAVLinkMessage, Sendable
from bpe_quadrotor_ros.mavlink.signing import Signer
from bpe_quadrotor_ros.mock.autopilot import LogOnce, MockAutopilot
from bpe_quadrotor_ros.mock.model import MockModel, MockModelParams, Setpoint
from bpe_quadrotor_ros.mock.px4_params import Px4Params

# Reported when the model had to jump its clock (the caller fell more than MAX_CATCH_UP_S behind).
PHYSICS_BEHIND = "physics fell behind real time; skipped time"
# Tolerance [s] of the motion-capture schedule (sums of periods on a float clock): a sample due at t is taken at
# now >= t - _TIME_TOL, a latency-queued one published once capture + latency <= now + _TIME_TOL.
_TIME_TOL = 1e-6
# The gusts of vehicle k draw from default_rng([seed, k, WIND_STREAM]), apart from its motion-capture noise
# ([seed, k]), so turning the wind on leaves the noise of a seed as it was.
WIND_STREAM = 1


@dataclass(frozen=True)
class MocapParams:
    """The motion-capture system that sees one vehicle (names as the node parameters).

    Attributes:
        mocap_hz: publication rate [Hz], > 0.
        mocap_pos_std: position noise, standard deviation [m], >= 0 (per axis, NED).
        mocap_vel_std: velocity noise, standard deviation [m/s], >= 0 (per axis, NED).
        mocap_latency_s: delay from capture to publication [s], >= 0 (stamps are capture times).
        mocap_dropout: probability in [0, 1) that a sample is lost.
    """

    mocap_hz: float = 100.0
    mocap_pos_std: float = 0.0
    mocap_vel_std: float = 0.0
    mocap_latency_s: float = 0.0
    mocap_dropout: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mocap_hz) and self.mocap_hz > 0.0):
            raise ConfigError(f"mocap_hz: must be a finite number > 0, got {self.mocap_hz!r}")
        for name in ("mocap_pos_std", "mocap_vel_std", "mocap_latency_s", "mocap_dropout"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"{name}: must be a finite number >= 0, got {v!r}")
        if not self.mocap_dropout < 1.0:
            raise ConfigError(f"mocap_dropout: must be in [0, 1), got {self.mocap_dropout!r}")


MOCAP_FAULTS = ("hz", "mirror_y")  # fault_mocap items: ID:hz=RATE, ID:mirror_y


def parse_mocap_faults(text: str) -> tuple[tuple[int, tuple[tuple[str, float], ...]], ...]:
    """``fault_mocap`` ('2:hz=50,3:mirror_y') as (id, ((fault, value), ...)) pairs, in id order.

    ``ID:hz=RATE`` publishes vehicle ID's motion capture at RATE [Hz] instead of mocap_hz; ``ID:mirror_y`` mirrors
    its y axis (:attr:`VehicleSpec.mocap_mirror_y`).

    Raises:
        ConfigError: an item that is not one of those forms.
    """
    out: dict[int, list[tuple[str, float]]] = {}
    for item in (s.strip() for s in text.split(",") if s.strip()):
        vid, sep, fault = item.partition(":")
        name, eq, value = fault.strip().partition("=")
        ok = bool(sep) and vid.strip().isdigit() and name in MOCAP_FAULTS and (eq == "") == (name == "mirror_y")
        try:
            number = float(value) if eq else 1.0
        except ValueError:
            ok = False
        if not ok or not (math.isfinite(number) and number > 0.0):
            raise ConfigError(f"fault_mocap: expected ID:hz=RATE or ID:mirror_y items, got {item[:40]!r}")
        out.setdefault(int(vid), []).append((name, number))
    return tuple((k, tuple(v)) for k, v in sorted(out.items()))


def mocap_fault_fields(mocap: MocapParams, faults: Iterable[tuple[str, float]]) -> dict[str, Any]:
    """The :class:`VehicleSpec` fields ``mocap`` and ``mocap_mirror_y`` for one vehicle's ``fault_mocap`` items."""
    mirror = False
    for name, value in faults:
        if name == "hz":
            mocap = replace(mocap, mocap_hz=value)
        else:
            mirror = True
    return {"mocap": mocap, "mocap_mirror_y": mirror}


def hover_command(model: MockModelParams) -> float:
    """The normalised thrust that hovers the true vehicle (true mass, true thrust): a tuned PX4's MPC_THR_HOVER."""
    u, _ = model.thrust_curve.command(model.mass * model.mass_scale * GRAVITY / model.thrust_scale)
    return float(u)


@dataclass(frozen=True)
class VehicleSpec:
    """Everything that defines one mock vehicle.

    Attributes:
        vehicle_id: vehicle id k >= 1: PX4 SITL instance k-1, MAVLink system id k (docs/px4.md section 1).
        model: physical parameters.
        px4: PX4 parameters the autopilot honours; a NaN MPC_THR_HOVER becomes the vehicle's true hover thrust
            (:func:`hover_command`).
        initial_position: (3,) start position [m, NED] (z: the floor).
        initial_yaw: start heading [rad, NED].
        physics_hz: physics rate [Hz]: the longest step is 1 / physics_hz (> 0; the nodes require >= 50); each loop
            period is flown in the fewest equal steps no longer than that, landing on the loop time.
        mocap: the motion-capture model.
        seed: noise seed; the vehicle draws from ``numpy.random.default_rng([seed, vehicle_id])``, so vehicles
            of one seed have independent noise, and vehicle k draws the same in ``mock_vehicle`` and ``mock_fleet``;
            its gusts from ``default_rng([seed, vehicle_id, WIND_STREAM])``.
        refuse_modes: fault injection for tests: PX4 mode names this vehicle refuses (``MockAutopilot.refused_modes``).
        mocap_mirror_y: fault injection for tests: the motion capture's y axis is mirrored (NED y -> -y, attitude and
            rates mirrored with it), as a bridge with a wrong axis convention publishes it.
    """

    vehicle_id: int
    model: MockModelParams = field(default_factory=MockModelParams)
    px4: Px4Params = field(default_factory=Px4Params)
    initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw: float = 0.0
    physics_hz: float = 250.0
    mocap: MocapParams = field(default_factory=MocapParams)
    seed: int = 0
    refuse_modes: tuple[str, ...] = ()
    mocap_mirror_y: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.vehicle_id <= 254:
            raise ConfigError(f"id: must be in 1..254 (MAVLink system id), got {self.vehicle_id!r}")
        if not (math.isfinite(self.physics_hz) and self.physics_hz > 0.0):
            raise ConfigError(f"physics_hz: must be a finite number > 0, got {self.physics_hz!r}")
        if self.seed < 0:
            raise ConfigError(f"seed: must be >= 0, got {self.seed!r}")
        if math.isnan(self.px4.MPC_THR_HOVER):  # a tuned PX4 hovers its own vehicle
            object.__setattr__(self, "px4", replace(self.px4, MPC_THR_HOVER=hover_command(self.model)))


class MocapSample(NamedTuple):
    """One motion-capture sample, in the core's frames (``ros_io.fill_pose`` / ``fill_twist`` convert to ENU/FLU).

    Attributes:
        capture_time: when the arena saw the vehicle [s], on the caller's clock (the stamp; earlier than the
            publication by the latency).
        p: (3,) position [m, NED], with noise.
        R: (3, 3) attitude, body FRD -> world NED.
        v: (3,) velocity [m/s, NED], with noise.
        omega: (3,) body rates [rad/s, FRD].
    """

    capture_time: float
    p: FloatArray
    R: FloatArray
    v: FloatArray
    omega: FloatArray


class StepOutput(NamedTuple):
    """What one :meth:`MockVehicleCore.step` gives the caller to move.

    Attributes:
        frames: MAVLink 2 frames to send to the partner, one datagram each.
        mocap: motion-capture samples due for publication now, oldest first (usually none or one).
        events: autopilot state-machine events (mode changes, arming) for the info log.
    """

    frames: list[bytes]
    mocap: list[MocapSample]
    events: list[str]


@dataclass
class CoreStats:
    """Counters of one vehicle since its start (for the exit summary and the bench)."""

    steps: int = 0  # physics steps taken (a 10 ms loop period at 250 Hz: 3 steps of 3.33 ms)
    skipped_s: float = 0.0  # physics time skipped because the caller fell behind [s]
    mocap: int = 0  # samples handed out for publication
    dropped: int = 0  # samples lost to mocap_dropout
    rx_messages: int = 0  # MAVLink messages handled
    tx_frames: int = 0  # MAVLink frames produced


class MockVehicleCore:
    """One mock PX4 vehicle, stepped by the caller: :meth:`step` does one loop iteration at time ``now``.

    Args:
        spec: the vehicle.
        now: start time [s] on the caller's clock (boot time, model time, first motion-capture sample).
        log: log-once sink shared by the autopilot and the core (bad input, clamps, real-time loss); one is made
            if None.
        signer: MAVLink 2 signing of the frames :meth:`step` returns (docs/px4.md section 12); the caller's transport
            checks incoming frames with the same signer. None: unsigned.
    """

    def __init__(self, spec: VehicleSpec, now: float, log: LogOnce | None = None,
                 signer: Signer | None = None) -> None:
        self.spec = spec
        self.log = log if log is not None else LogOnce()
        self.model = MockModel(spec.model, np.array(spec.initial_position, dtype=np.float64), spec.initial_yaw,
                               dt=1.0 / spec.physics_hz, t0=now, wind_seed=(spec.seed, spec.vehicle_id, WIND_STREAM))
        self.autopilot = MockAutopilot(px4.system_id_for(spec.vehicle_id), spec.px4, self.model, boot_time=now,
                                       log=self.log, signer=signer)
        self.autopilot.refused_modes = frozenset(spec.refuse_modes)
        self.stats = CoreStats()
        self._rng = np.random.default_rng([spec.seed, spec.vehicle_id])
        self._mocap_period = 1.0 / spec.mocap.mocap_hz
        self._next_mocap = now
        self._queue: deque[MocapSample] = deque()

    @property
    def vehicle_id(self) -> int:
        """Vehicle id k."""
        return self.spec.vehicle_id

    def step(self, now: float, received: Iterable[MAVLinkMessage] = ()) -> StepOutput:
        """One iteration at time ``now`` [s]: advance the physics to exactly ``now`` (``MockModel.advance_to``: equal
        steps of at most 1 / physics_hz, the last landing on ``now``), handle ``received`` messages, tick the
        autopilot, and take a motion-capture sample if one is due.

        The order is causal: ``received`` arrived at some time since the previous iteration, so the physics up to
        ``now`` flies the setpoint that was in force before it, and what arrived acts from ``now`` on (up to one
        loop period late, never early; the other order would let a setpoint fly the interval before it arrived,
        which flatters the tracking by 1-2 mm: docs/measurements.md, error budget). Commands act before the state
        machine runs, and the sample stamped ``now`` holds the state at ``now`` (physics on a grid of its own would
        hold a state up to half a physics step away from its stamp: at 250 Hz against a 100 Hz loop, 2 ms at
        every other loop step). If the caller fell behind by more than the
        model's catch-up bound, the physics time jumps to ``now`` (counted in ``stats.skipped_s``, logged once); a
        late motion-capture tick never bursts: the next one is a period after ``now``.

        Never raises on peer input: the autopilot ignores and logs what it cannot use.
        """
        steps, skipped, clamps = self.model.advance_to(now, self.setpoint(now))
        return self.after_physics(now, received, steps, skipped, clamps)

    def setpoint(self, now: float) -> Setpoint:
        """The setpoint the physics flies up to ``now`` [s] (what :meth:`step` hands ``MockModel.advance_to``)."""
        return self.autopilot.setpoint(now)

    def after_physics(self, now: float, received: Iterable[MAVLinkMessage], steps: int, skipped: float,
                      clamps: list[str]) -> StepOutput:
        """The rest of :meth:`step` once the model is at ``now`` [s] (``mock.fleet_physics`` advanced a whole fleet
        under :meth:`setpoint`): ``steps``, ``skipped`` [s] and ``clamps`` as ``MockModel.advance_to`` returns
        them."""
        ap = self.autopilot
        replies: list[Sendable] = []
        n_rx = 0
        for msg in received:
            replies.extend(ap.handle(msg, now))
            n_rx += 1
        replies.extend(ap.tick(now))
        frames = ap.pack(replies)
        events = ap.events
        if events:
            ap.events = []
        st = self.stats
        st.steps += steps
        st.rx_messages += n_rx
        st.tx_frames += len(frames)
        if skipped > 0.0:
            st.skipped_s += skipped
            self.log(PHYSICS_BEHIND, f"{skipped:.3f} s")
        for c in clamps:
            self.log(c, f"at {self.model.p.round(2).tolist()} m NED")
        mocap: list[MocapSample] = []
        if now >= self._next_mocap - _TIME_TOL:
            self._next_mocap += self._mocap_period
            if self._next_mocap < now:  # fell behind: no burst, keep the rate from here
                self._next_mocap = now + self._mocap_period
            mocap = self._capture(now)
        return StepOutput(frames, mocap, events)

    def _capture(self, now: float) -> list[MocapSample]:
        """Sample the state at ``now`` (noise, dropout) and return the samples whose latency has elapsed."""
        mp = self.spec.mocap
        m = self.model
        if mp.mocap_dropout > 0.0 and self._rng.random() < mp.mocap_dropout:
            self.stats.dropped += 1
        else:
            p, v = m.p.copy(), m.v.copy()
            if mp.mocap_pos_std > 0.0:
                p += self._rng.normal(0.0, mp.mocap_pos_std, 3)
            if mp.mocap_vel_std > 0.0:
                v += self._rng.normal(0.0, mp.mocap_vel_std, 3)
            sample = MocapSample(now, p, m.R.copy(), v, m.omega.copy())
            if self.spec.mocap_mirror_y:
                sample = _mirrored_y(sample)
            if mp.mocap_latency_s <= 0.0:
                self.stats.mocap += 1
                return [sample]
            self._queue.append(sample)
        due: list[MocapSample] = []
        q = self._queue
        while q and q[0].capture_time <= now - mp.mocap_latency_s + _TIME_TOL:
            due.append(q.popleft())
        self.stats.mocap += len(due)
        return due


_MIRROR_Y = np.diag([1.0, -1.0, 1.0])


def _mirrored_y(s: MocapSample) -> MocapSample:
    """``s`` seen through a mirrored y axis: positions and velocities S x, attitude S R S (a rotation again), body
    rates -S w (an axial vector under a reflection), with S = diag(1, -1, 1)."""
    S = _MIRROR_Y
    return MocapSample(s.capture_time, S @ s.p, S @ s.R @ S, S @ s.v, -(S @ s.omega))
