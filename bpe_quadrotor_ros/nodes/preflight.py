"""``preflight``: check every vehicle of an experiment before the props spin, and print one table.

    ros2 run bpe_quadrotor_ros preflight --ros-args -p config_file:=EXP [-p ids:=[1,2]] [-p mavlink_port_offset:=N]
        [-p signing_key_file:=PATH] [-p "mavlink_endpoints:=['2=udpin:0.0.0.0:14541']"]
    scripts/preflight EXP [--port-offset N] [--domain-id N]

It connects to every vehicle over the endpoint its controller uses (``mavlink_endpoint``'s default,
``default_endpoint(id, mavlink_port_offset)``, or one given here), listens to its motion capture, observes for
``duration_s`` and changes nothing: no HEARTBEAT of its own, no setpoint, no command but MAV_CMD_REQUEST_MESSAGE,
no PARAM_SET (``mavlink/probe.py``). The checks are ``supervision/preflight.py``'s (docs/hardware.md lists them):
the link (system id, PX4 and its version, packet loss, round trip, signing), PX4's parameters, the battery, PX4's
estimate against the motion capture, and the motion capture itself (topics, rate, age, jitter, values, start point,
geofence, distances between vehicles).

Exit code: 0 nothing failed (warnings allowed), 1 a check failed, 2 bad input (parameters, experiment file,
endpoint), 130 interrupted. Stdout: the table; stderr: one line per start-up error.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import MIN_SPAWN_SEPARATION_M, FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.geometry import GRAVITY, euler_zyx
from bpe_quadrotor_ros.errors import BpeError, ConfigError
from bpe_quadrotor_ros.mavlink.endpoint import default_endpoint
from bpe_quadrotor_ros.mavlink.probe import VehicleProbe
from bpe_quadrotor_ros.mavlink.signing import read_key_file
from bpe_quadrotor_ros.ros import io as ros_io
from bpe_quadrotor_ros.ros.param_schema import UNSET, Param, Schema, above, at_least, wants_help, within
from bpe_quadrotor_ros.ros.polled import PolledGroup, take_all
from bpe_quadrotor_ros.supervision.preflight import (
    EXIT_INPUT,
    PARAM_NAMES,
    LinkObservation,
    MocapObservation,
    PreflightSettings,
    evaluate,
    exit_code,
    median_angles,
    render,
)

PROG = "preflight"
EXIT_INTERRUPTED = 130  # SIGINT: the checks did not finish
LOOP_S = 0.005  # [s] the probes and the motion capture are read this often
MOCAP_DEPTH = 200  # samples DDS keeps per topic between two reads (2 s at 100 Hz)
MOCAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=MOCAP_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)

PARAMETERS = Schema(PROG, "checks every vehicle of an experiment before a flight (link, PX4 parameters, estimator, "
                    "motion capture, battery) and changes nothing", (
    Param("config_file", "str", "", "experiment YAML (path or shipped name), required"),
    Param("ids", "int[]", UNSET, "vehicle ids to check; unset: every agent of config_file", range=within(1, 254),
          distinct=True),
    Param("mavlink_port_offset", "int", 0, "added to the PX4 SITL ports of every vehicle, as for the controllers",
          range=at_least(0)),
    Param("signing_key_file", "str", "", "the experiment's MAVLink 2 signing key file (64 hex characters); '' = "
          "unsigned"),
    Param("mavlink_endpoints", "str[]", UNSET, "per-vehicle endpoints 'ID=ENDPOINT' (as the controllers' "
          "mavlink_endpoint), e.g. ['1=udpin:0.0.0.0:14540']; unset ids use default_endpoint(id, "
          "mavlink_port_offset)"),
    Param("pose_topic", "str", ros_io.POSE_TOPIC, "motion-capture pose topic pattern, {id} = vehicle id (as the "
          "controllers')", contains=("{id}",)),
    Param("twist_topic", "str", ros_io.TWIST_TOPIC, "motion-capture twist topic pattern, {id} = vehicle id",
          contains=("{id}",)),
    Param("connect_timeout_s", "float", 5.0, "wait at most this long for every vehicle's heartbeat and motion "
          "capture", unit="s", range=above(0.0)),
    Param("duration_s", "float", 3.0, "observe this long once connected (packet loss, rates, round trips)", unit="s",
          range=above(0.0)),
))


@dataclass(frozen=True)
class PreflightParams:
    """The node's parameters, checked (see :data:`PARAMETERS`)."""

    config: FormationConfig
    ids: tuple[int, ...]
    endpoints: dict[int, str]
    signing_key: bytes | None = field(repr=False)
    pose_topic: str
    twist_topic: str
    connect_timeout_s: float
    duration_s: float


def read_parameters(node: Node) -> PreflightParams:
    """Declare and read the parameters, load the experiment.

    Raises:
        ConfigError: a missing or bad value, an unknown parameter, a bad experiment file or key file.
    """
    values = PARAMETERS.read(node)

    def get(name: str) -> Any:
        return values[name]

    path = str(get("config_file"))
    if not path:
        raise ConfigError("config_file: required (-p config_file:=EXPERIMENT.yaml)")
    config = load_config(resolve_config(path))
    known = [int(a.id) for a in config.agents]
    raw_ids = get("ids")
    ids = tuple(known) if not raw_ids else tuple(int(v) for v in raw_ids)
    if any(k not in known for k in ids) or len(set(ids)) != len(ids):
        raise ConfigError(f"ids: {list(ids)} must be distinct agent ids of {config.source} ({known})")
    offset = int(get("mavlink_port_offset"))
    endpoints = {k: default_endpoint(k, offset) for k in ids}
    for item in get("mavlink_endpoints") or ():
        vid, sep, ep = str(item).partition("=")
        if not sep or not vid.strip().isdigit() or int(vid) not in ids or not ep.strip():
            raise ConfigError(f"mavlink_endpoints: expected 'ID=ENDPOINT' for a checked id, got {str(item)[:60]!r}")
        endpoints[int(vid)] = ep.strip()
    key_file = str(get("signing_key_file"))
    key = read_key_file(key_file) if key_file else None
    topics = {n: str(get(n)) for n in ("pose_topic", "twist_topic")}
    times = {n: float(get(n)) for n in ("connect_timeout_s", "duration_s")}
    return PreflightParams(config, ids, endpoints, key, topics["pose_topic"], topics["twist_topic"], **times)


def settings_from(config: FormationConfig, ids: Sequence[int], signing: bool) -> PreflightSettings:
    """The experiment's numbers the checks compare against."""
    hover = {}
    for k in ids:
        agent = config.agent(k)
        u, _ = agent.vehicle.thrust_curve.command(float(agent.vehicle.mass) * GRAVITY)
        hover[k] = float(u)
    safety = config.safety
    return PreflightSettings(
        ids=tuple(ids), mocap_hz=float(config.rates.mocap_hz), staleness_s=float(safety.staleness_s),
        geofence_min=_xyz(safety.geofence_min), geofence_max=_xyz(safety.geofence_max),
        collision_r=float(config.collision.r), min_separation_m=max(MIN_SPAWN_SEPARATION_M, float(config.collision.r)),
        start_xy={k: config.start_xy(k) for k in ids}, yaw_deg={k: float(config.agent(k).yaw_deg) for k in ids},
        hover_thrust=hover, min_battery_pct=float(config.preflight.min_battery_pct), signing=signing,
    )


def _xyz(v: Sequence[float]) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


class MocapCollector:
    """One vehicle's motion-capture samples (stamps, reception times, poses), for :meth:`observation`."""

    def __init__(self, node: Node, vehicle_id: int, pose_topic: str, twist_topic: str, group: PolledGroup) -> None:
        self._node = node
        self.vehicle_id = vehicle_id
        self.pose_topic, self.twist_topic = pose_topic, twist_topic
        self._pose = node.create_subscription(PoseStamped, pose_topic, _never, MOCAP_QOS, callback_group=group)
        self._twist = node.create_subscription(TwistStamped, twist_topic, _never, MOCAP_QOS, callback_group=group)
        self.recording = False
        self.poses: list[tuple[float, float, Any]] = []  # (stamp [s], reception [s, system clock], message)
        self.twists: list[tuple[float, Any]] = []  # (stamp [s], message)
        self.heard = False

    def poll(self) -> None:
        """Take what arrived; keep it once :attr:`recording` (before that, only note that the topic is alive)."""
        for msg, rx, _ in take_all(self._pose):
            self.heard = True
            if self.recording:
                self.poses.append((ros_io.stamp_to_sec(msg.header.stamp), (rx or time.time_ns()) * 1e-9, msg))
        for msg, _rx, _ in take_all(self._twist):
            if self.recording:
                self.twists.append((ros_io.stamp_to_sec(msg.header.stamp), msg))

    def observation(self) -> MocapObservation:
        """Counts, rates, ages, jitter, bad values, median position and attitude of what was recorded."""
        poses, twists = self.poses, self.twists
        nonfinite = bad_q = 0
        points: list[Any] = []
        angles: list[tuple[float, float, float]] = []
        for _stamp, _rx, msg in poses:
            p, o = msg.pose.position, msg.pose.orientation
            values = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
            if not all(math.isfinite(v) for v in values):
                nonfinite += 1
                continue
            if abs(math.sqrt(o.x * o.x + o.y * o.y + o.z * o.z + o.w * o.w) - 1.0) > 1e-3:
                bad_q += 1
                continue
            p_ned, R = ros_io.pose_to_ned(msg)
            points.append(p_ned)
            roll, pitch, yaw = euler_zyx(R)
            angles.append((float(roll), float(pitch), float(yaw)))
        for _stamp, msg in twists:
            v, w = msg.twist.linear, msg.twist.angular
            if not all(math.isfinite(x) for x in (v.x, v.y, v.z, w.x, w.y, w.z)):
                nonfinite += 1
        stamps = np.array([s for s, _, _ in poses])
        ages = np.array([rx - s for s, rx, _ in poses])
        p_med = tuple(float(x) for x in np.median(np.array(points), axis=0)) if points else None
        rpy = median_angles(angles) if angles else None
        return MocapObservation(
            vehicle=self.vehicle_id, pose_topic=self.pose_topic, twist_topic=self.twist_topic,
            pose_count=len(poses), twist_count=len(twists), pose_hz=_rate(stamps),
            twist_hz=_rate(np.array([s for s, _ in twists])),
            age_median_s=float(np.median(ages)) if ages.size else math.nan,
            age_max_s=float(ages.max()) if ages.size else math.nan,
            jitter_s=_jitter(stamps),
            nonfinite=nonfinite, bad_quaternions=bad_q, p=p_med,  # type: ignore[arg-type]
            rpy=rpy, pose_publishers=self._node.count_publishers(self.pose_topic),
            twist_publishers=self._node.count_publishers(self.twist_topic),
        )


def _never(_msg: Any) -> None:  # the subscriptions are polled (PolledGroup): no executor runs this
    return None


def _jitter(stamps: np.ndarray) -> float:
    """How far the sample intervals stray from their median [s]: the median of |dt - median(dt)|. Robust: a few
    long gaps (skipped samples, a loaded computer) do not count here; the rate and the age show those."""
    if stamps.size < 3:
        return math.nan
    dt = np.diff(np.sort(stamps))
    return float(np.median(np.abs(dt - np.median(dt))))


def _rate(stamps: np.ndarray) -> float:
    """Samples per second from the stamps [s] (NaN with fewer than two, or no time between them)."""
    if stamps.size < 2:
        return math.nan
    span = float(stamps.max() - stamps.min())
    return (stamps.size - 1) / span if span > 0.0 else math.nan


def observe(node: Node, prm: PreflightParams) -> tuple[dict[int, LinkObservation], dict[int, MocapObservation]]:
    """Connect, wait for every vehicle (bounded), observe ``duration_s``; returns the link and mocap observations.

    Raises:
        LinkError: an endpoint cannot be opened.
    """
    probes: dict[int, VehicleProbe] = {}
    group = PolledGroup()
    try:
        for k in prm.ids:
            probes[k] = VehicleProbe(k, prm.endpoints[k], PARAM_NAMES, prm.signing_key)
        mocap = {k: MocapCollector(node, k, ros_io.topic_for(prm.pose_topic, k), ros_io.topic_for(prm.twist_topic, k),
                                   group) for k in prm.ids}
        start = time.monotonic()
        deadline = start + prm.connect_timeout_s
        while time.monotonic() < deadline:
            now = time.monotonic()
            for probe in probes.values():
                probe.service(now)
            for c in mocap.values():
                c.poll()
            if all(p.heard for p in probes.values()) and all(c.heard for c in mocap.values()):
                break
            time.sleep(LOOP_S)
        for c in mocap.values():
            c.recording = True
        end = time.monotonic() + prm.duration_s
        while time.monotonic() < end:
            now = time.monotonic()
            for probe in probes.values():
                probe.service(now)
            for c in mocap.values():
                c.poll()
            time.sleep(LOOP_S)
        links = {k: p.observation() for k, p in probes.items()}
        return links, {k: c.observation() for k, c in mocap.items()}
    finally:
        for probe in probes.values():
            probe.close()


def run(args: Sequence[str] | None = None) -> int:
    """Run the checks; returns the exit code (0 nothing failed, 1 a check failed, 2 bad input)."""
    import rclpy

    argv = list(sys.argv if args is None else args)
    if wants_help(argv):
        print(PARAMETERS.help_text(PROG))
        return 0
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
        print(f"{PROG}: error: cannot initialise ROS: {exc}".replace("\n", " "), file=sys.stderr)
        return EXIT_INPUT
    node = None
    try:
        node = rclpy.create_node(PROG, start_parameter_services=False)
        prm = read_parameters(node)
        settings = settings_from(prm.config, prm.ids, prm.signing_key is not None)
        print(f"{PROG}: {prm.config.source}, vehicles {list(prm.ids)}, endpoints "
              + ", ".join(f"{k}: {prm.endpoints[k]}" for k in prm.ids)
              + f"; observing {prm.duration_s:g} s", flush=True)
        links, mocap = observe(node, prm)
        rows = evaluate(settings, links, mocap)
        print(render(rows), flush=True)
        return exit_code(rows)
    except BpeError as exc:  # ConfigError, LinkError: bad input or an endpoint that cannot be opened
        print(f"{PROG}: error: {exc}".replace("\n", " "), file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted: no verdict", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point (``preflight``)."""
    sys.exit(run(args))


if __name__ == "__main__":
    main()
