"""Flight recording to MCAP (ROS 2 profile, CDR): readable by PlotJuggler, Foxglove and ``mcap_ros2``.

``FlightRecorder`` subscribes to every topic of the flight's ROS graph (known ones from the start, the rest as
they appear, like ``ros2 bag record -a``) and writes each message as serialized CDR with the message definition
found in the installed ``.msg`` files, so readers need no ROS install.

Its subscriptions are *polled*: they sit in a ``PolledGroup`` that no executor ever serves, so DDS queues the
samples (KEEP_LAST ``HISTORY_DEPTH``) without waking Python, and ``poll()`` (about 10 Hz) drains each queue with
``take_message(raw=True)``. An executor wake-up costs about 1 ms of Python per message; a 3-vehicle flight
delivers ~700 messages/s, which made the recorder the third-largest CPU user of a 2-core machine. Each message
keeps the time DDS received it (``received_timestamp``) as its MCAP log time and the publisher's
``source_timestamp`` as its publish time, so draining late does not blur timing analysis.

``FlightMonitor`` is the runner's ROS side (``runner.FlightObserver``): one node in the runner's process, polled
by one background thread (no executor), that owns the recorder, follows the vehicles' mission state for the
console from the recorded state messages, prints a line when a vehicle's link health (``/diagnostics``) leaves
its band or comes back, and publishes land-all.

Run alone: ``python -m bpe_quadrotor_ros.flight.recorder OUT.mcap [--ids 1 2 ...]`` records until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import IO, Any, Protocol, Self

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import flight_dds
from bpe_quadrotor_ros.ros.marker_scene import MARKERS_TOPIC
from bpe_quadrotor_ros.ros.polled import PolledGroup, take_all

# Poll period of the recorder's subscriptions [s]: ~10 Hz keeps the Python work per message small (one drain per
# topic per poll) and the console status fresh.
POLL_PERIOD_S = 0.1
# Samples DDS keeps per recorded topic between polls: 200 holds 2 s of a 100 Hz topic, 20 poll periods of margin
# for a late poll on a saturated machine before the oldest samples are overwritten.
HISTORY_DEPTH = 200
# Longest wait for the monitor's polling thread in close() [s].
CLOSE_TIMEOUT_S = 3.0
# Topics never worth recording (parameter chatter of every node).
IGNORED_TOPICS = frozenset({"/parameter_events"})
# Land-all request the controllers obey (node_params land_topic): FormationLand with the reason, reliable and
# latched (ros_io.LATCHED_QOS) so a late joiner still lands.
LAND_ALL_TOPIC = "/formation/land"
LAND_ALL_TYPE = "bpe_quadrotor_interfaces/msg/FormationLand"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"  # of ros.marker_scene.MARKERS_TOPIC
# Per-vehicle health/mission state (node_params state_topic).
STATE_TOPIC = "/vehicle{id}/state"
STATE_TYPE = "bpe_quadrotor_interfaces/msg/VehicleState"
# The controllers' diagnostics (diagnostic_msgs/DiagnosticArray, one status per vehicle, with its link health).
DIAGNOSTICS_TOPIC = "/diagnostics"
LINK_REMINDER_S = 10.0  # [s] a link out of band is reported again this often
CLOCK_WATCH_PERIOD_S = 0.5  # [s] lockstep: the publishers of /clock are counted this often (one graph call, ~75 us)
CLOCK_TOPIC = "/clock"
# Topics a decimating recorder (``record_every`` > 1) still keeps whole: the events the report reads phase changes,
# land-alls, the start time and the link health from, and the log.
EVENT_TOPICS = re.compile(r"^(/vehicle\d+/state|/formation/start|/formation/land|/diagnostics|/rosout)$")

_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32",
    "int64", "uint64", "string", "wstring", "time", "duration",
})
_SEPARATOR = "=" * 80


def _share_dirs() -> list[Path]:
    """Folders holding ``<package>/msg/<Type>.msg``: AMENT_PREFIX_PATH entries and this interpreter's prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes += [sys.prefix, "/opt/ros/jazzy"]
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d.is_dir() and d not in out:
            out.append(d)
    return out


def _msg_file(type_name: str, dirs: Sequence[Path]) -> Path:
    pkg, kind, name = _split_type(type_name)
    for d in dirs:
        f = d / pkg / kind / f"{name}.msg"
        if f.is_file():
            return f
    raise ConfigError(f"{type_name}: no {pkg}/{kind}/{name}.msg under {[str(d) for d in dirs]}")


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise ConfigError(f"message type {type_name!r}: expected 'pkg/msg/Type'")


def _dependencies(text: str, pkg: str) -> list[str]:
    """Message types a .msg text uses, as 'pkg/msg/Type', in order of first use."""
    deps: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = re.sub(r"(\[.*?\]|<=\d+)$", "", line.split()[0])
        ftype = re.sub(r"<=\d+", "", ftype)
        if ftype in _PRIMITIVES or "=" in line.split()[0]:
            continue
        if ftype == "Header":
            ftype = "std_msgs/Header"
        p, _, name = ftype.rpartition("/")
        full = f"{p or pkg}/msg/{name}" if "/msg/" not in ftype else ftype
        if full not in deps:
            deps.append(full)
    return deps


def message_definition(type_name: str, dirs: Sequence[Path] | None = None) -> str:
    """Full ROS 2 message definition of ``type_name`` (e.g. ``geometry_msgs/msg/PoseStamped``) for an MCAP schema.

    The type's own .msg text, then every nested type once, each after a ``====`` line and ``MSG: pkg/msg/Type``
    (the ``ros2msg`` schema encoding rosbag2 writes).

    Raises:
        ConfigError: a .msg file is not found.
    """
    dirs = _share_dirs() if dirs is None else list(dirs)
    pkg, _, _ = _split_type(type_name)
    main = _msg_file(type_name, dirs).read_text()
    parts = [main.rstrip("\n")]
    seen = {type_name}
    queue = _dependencies(main, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_file(dep, dirs).read_text()
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue += [d for d in _dependencies(text, dep.split("/")[0]) if d not in seen]
    return "\n".join(parts) + "\n"


def message_class(type_name: str) -> Any:
    """The Python class of ``pkg/msg/Type``."""
    pkg, kind, name = _split_type(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"{type_name}: cannot import its Python class ({exc})") from exc


def _compression() -> CompressionType:
    for name, ctype in (("zstandard", CompressionType.ZSTD), ("lz4", CompressionType.LZ4)):
        try:
            importlib.import_module(name)
        except ImportError:
            continue
        return ctype
    return CompressionType.NONE


class McapSink:
    """Thread-safe MCAP writer of serialized ROS 2 messages (one schema per type, one channel per topic)."""

    def __init__(self, path: Path, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file, compression=_compression())
        self._writer.start(profile="ros2", library="bpe_quadrotor_ros recorder")
        if metadata:
            self._writer.add_metadata("flight", metadata)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def add_channel(self, topic: str, type_name: str) -> None:
        """Declare ``topic`` with message type ``pkg/msg/Type`` (schema looked up once per type)."""
        with self._lock:
            if topic in self._channels or self._closed:
                return
            schema = self._schemas.get(type_name)
            if schema is None:
                schema = self._writer.register_schema(
                    type_name, SchemaEncoding.ROS2, message_definition(type_name).encode()
                )
                self._schemas[type_name] = schema
            self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.CDR, schema)
            self._seq[topic] = 0
            self.counts[topic] = 0

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Write one serialized (CDR) message of a declared topic.

        Args:
            topic: a topic declared with ``add_channel``.
            data: the message, CDR-serialized.
            log_time_ns: when it was received [ns, UNIX]; None: now.
            publish_time_ns: when it was published [ns, UNIX]; None: the log time.
        """
        t = time.time_ns() if log_time_ns is None else log_time_ns
        with self._lock:
            if self._closed:
                return
            self._seq[topic] += 1
            self.counts[topic] += 1
            self._writer.add_message(self._channels[topic], log_time=t, data=data,
                                     publish_time=t if publish_time_ns is None else publish_time_ns,
                                     sequence=self._seq[topic])

    def close(self) -> None:
        """Finish the file (summary, index); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()


class Sink(Protocol):
    """Where recorded messages go: :class:`McapSink`, a live view (``flight.live.LiveView``), or both."""

    def add_channel(self, topic: str, type_name: str) -> None: ...

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None: ...


class TeeSink:
    """Hands every channel and message to each of ``sinks``, in order."""

    def __init__(self, *sinks: Sink) -> None:
        self.sinks = sinks

    def add_channel(self, topic: str, type_name: str) -> None:
        """Declare ``topic`` in every sink."""
        for s in self.sinks:
            s.add_channel(topic, type_name)

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Write one message to every sink."""
        for s in self.sinks:
            s.write(topic, data, log_time_ns, publish_time_ns)


class FlightRecorder:
    """Records the topics of a ROS graph into a sink (an ``McapSink``, or more) through an existing node, by polling.

    Args:
        node: rclpy node that owns the subscriptions.
        sink: where messages go.
        topics: ``(topic, "pkg/msg/Type")`` subscribed at once (so the first samples are not lost); QoS from
            their publishers, best effort and volatile if none is up yet (matches every publisher).
        discover: also subscribe to every other topic that appears (checked every ``discovery_period_s`` [s]).
        include: only record topics for which this returns True (default: all but ``IGNORED_TOPICS``).
        poll_period_s: period [s] of a node timer that calls ``poll()`` (the caller then spins the node; the
            executor wakes only for the timer); None: no timer, the caller calls ``poll()`` itself.
        depth: samples DDS keeps per topic between two polls (KEEP_LAST).
        record_every: write one message in this many of every stream (motion capture, terms, markers, clock, ...),
            the first of each run; the event topics (``EVENT_TOPICS``) are kept whole, and watchers see every
            message. 1 (default): everything. It caps a long flight's recording at a fraction of its growth.

    ``poll()``, ``subscribe()`` and ``discover()`` are meant for one thread at a time (the timer's or the
    caller's loop); ``topics`` may be read from any thread.
    """

    def __init__(self, node: Any, sink: Sink, topics: Iterable[tuple[str, str]] = (), *,
                 discover: bool = True, discovery_period_s: float = 0.5,
                 include: Callable[[str], bool] | None = None,
                 poll_period_s: float | None = POLL_PERIOD_S, depth: int = HISTORY_DEPTH,
                 record_every: int = 1) -> None:
        if record_every < 1:
            raise ConfigError(f"recorder: record_every must be >= 1, got {record_every}")
        self.node = node
        self._every = int(record_every)
        self._seen: dict[str, int] = {}  # messages taken per decimated topic
        self.sink = sink
        self.group = PolledGroup()
        self._include = include or (lambda t: t not in IGNORED_TOPICS)
        self._depth = int(depth)
        self._lock = threading.Lock()  # guards _subs against topics read from another thread
        self._subs: dict[str, Any] = {}
        self._own_topics: set[str] = set()
        self._watchers: dict[str, list[Callable[[bytes, int], None]]] = {}
        self._discover = discover
        self._discovery_period_s = float(discovery_period_s)
        self._next_discovery_s = -math.inf
        for topic, type_name in topics:
            self.subscribe(topic, type_name)
        self._timer = node.create_timer(poll_period_s, self.poll) if poll_period_s is not None else None

    def ignore(self, topic: str) -> None:
        """Do not record ``topic`` (e.g. the recorder node's own publications)."""
        self._own_topics.add(topic)

    def watch(self, topic: str, fn: Callable[[bytes, int], None]) -> None:
        """Also hand every recorded message of ``topic`` to ``fn(cdr_bytes, log_time_ns)``, from ``poll()``."""
        self._watchers.setdefault(topic, []).append(fn)

    def subscribe(self, topic: str, type_name: str, qos: Any | None = None) -> bool:
        """Start recording ``topic`` of type ``pkg/msg/Type``; False if already recorded or filtered out.

        Args:
            qos: rclpy QoSProfile to subscribe with; None: mirror the publishers (see below).
        """
        with self._lock:
            if topic in self._subs or not self._include(topic) or topic in self._own_topics:
                return False
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        if qos is None:
            # Mirror the publishers: a reliable+latched reader only where every publisher offers it, so the
            # subscription matches all of them and still gets latched samples (formation start time, land-all).
            infos = self.node.get_publishers_info_by_topic(topic)
            reliable = bool(infos) and all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = bool(infos) and all(
                i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=self._depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
        try:
            cls = message_class(type_name)
            self.sink.add_channel(topic, type_name)
        except ConfigError as exc:
            self.node.get_logger().warning(f"not recording {topic}: {exc}")
            with self._lock:
                self._subs[topic] = None
            return False
        # The callback never runs (PolledGroup); poll() takes the samples.
        sub = self.node.create_subscription(cls, topic, _never_called, qos, raw=True, callback_group=self.group)
        with self._lock:
            self._subs[topic] = sub
        return True

    def discover(self) -> None:
        """Subscribe to topics that appeared since the last call."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic not in self._subs and types:
                self.subscribe(topic, types[0])

    def poll(self, *, discover: bool = True) -> int:
        """Write every queued sample of every recorded topic; discover new topics when due. Returns the count
        written (a decimating recorder takes more).

        Log time is the DDS receive time, publish time the publisher's source time (now if unknown), so a
        sample written up to a poll period late keeps its exact timing.
        """
        if discover and self._discover and time.monotonic() >= self._next_discovery_s:
            self._next_discovery_s = time.monotonic() + self._discovery_period_s
            self.discover()
        with self._lock:
            subs = [(t, s) for t, s in self._subs.items() if s is not None]
        written = 0
        write = self.sink.write
        for topic, sub in subs:
            samples = take_all(sub)
            if not samples:
                continue
            now = time.time_ns()
            watchers = self._watchers.get(topic, ())
            every = 1 if self._every == 1 or EVENT_TOPICS.match(topic) else self._every
            seen = self._seen.get(topic, 0)
            for data, received, source in samples:
                log_ns = received or now
                if seen % every == 0:
                    write(topic, data, log_ns, source or log_ns)
                    written += 1
                seen += 1
                for fn in watchers:
                    fn(data, log_ns)
            self._seen[topic] = seen
        return written

    @property
    def topics(self) -> list[str]:
        """Recorded topics, sorted."""
        with self._lock:
            return sorted(t for t, s in self._subs.items() if s is not None)


def _never_called(_msg: Any) -> None:
    """Callback of the polled subscriptions: their group never lets an executor run it."""


def mocap_topics(ids: Iterable[int]) -> list[tuple[str, str]]:
    """The motion-capture topics of vehicles ``ids`` with their types (ros_io.POSE_TOPIC / TWIST_TOPIC)."""
    from bpe_quadrotor_ros.ros.io import POSE_TOPIC, TWIST_TOPIC, topic_for

    out: list[tuple[str, str]] = []
    for k in ids:
        out += [(topic_for(POSE_TOPIC, k), "geometry_msgs/msg/PoseStamped"),
                (topic_for(TWIST_TOPIC, k), "geometry_msgs/msg/TwistStamped")]
    return out


class FlightMonitor:
    """The runner's ROS side: recorder, console status, land-all (``runner.FlightObserver``).

    One node polled by one daemon thread every ``poll_period_s`` (no executor: nothing wakes Python per
    message). The thread records every topic and parses the vehicles' ``/vehicle{k}/state`` messages it
    drained into ``phases``; ``status_line``, ``land_all`` and ``close`` are called from the runner's thread.

    Args:
        out: MCAP file to write.
        ids: vehicle ids of the flight.
        domain_id: ROS_DOMAIN_ID of the flight (the context is created for it; the runner's own environment is
            left alone).
        metadata: key/values stored in the MCAP ``flight`` metadata record.
        poll_period_s: recorder poll period [s].
        record_every: keep one message in this many of every stream, the events whole (``FlightRecorder``).
        watch_clock: lockstep: count the publishers of ``/clock`` every ``CLOCK_WATCH_PERIOD_S`` and once at
            ``close``; more than the clock owner is a named warning on the console and in
            :attr:`second_publishers` (the controllers take every ``/clock`` sample, and one served between two
            real ones may leave no trace in the flight).
        dds: the flight's DDS set-up, which this participant takes too (``launch_plan.flight_dds``; fly, whose
            domain check made the process's first participant under it); None: rmw_fastrtps's localhost one.
        console: where the link-health lines go (from the polling thread), one line each.
        live: a second sink that gets every recorded message too (``fly --live``: ``flight.live.LiveView``);
            the caller closes it.

    Attributes:
        phases: vehicle id -> phase of its newest state message (written by the polling thread).
        error: first exception the polling thread met (the thread keeps polling), None if none.
    """

    def __init__(self, out: Path, ids: Sequence[int], domain_id: int, metadata: dict[str, str] | None = None,
                 *, poll_period_s: float = POLL_PERIOD_S, console: Callable[[str], None] = print,
                 live: Sink | None = None, formation_key: bytes | None = None, record_every: int = 1,
                 watch_clock: bool = False, dds: str | None = None) -> None:
        import rclpy
        from bpe_quadrotor_interfaces.msg import FormationLand
        from rclpy.context import Context
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        from bpe_quadrotor_ros.ros.auth import FormationAuth
        from bpe_quadrotor_ros.ros.io import LATCHED_QOS, topic_for

        self.ids = list(ids)
        self._console = console
        self.phases: dict[int, str] = {}
        # The flight tool is sender 0 of the formation's messages (its land-all is tagged like the leader's); with a
        # key the console shows only states with a valid tag.
        self._auth = FormationAuth(formation_key, 0)
        self.error: str | None = None
        self._watch_clock = bool(watch_clock)
        self._next_clock_check = 0.0
        self.second_publishers: list[str] = []  # warnings of the /clock watch, in order
        self._period_s = float(poll_period_s)
        self._context = Context()
        # The children's DDS set-up (read when the participant is made): UDP only, as they have, with the profile's
        # socket buffers, so that this participant takes every motion-capture burst a large fleet sends.
        with flight_dds(dds):
            # The runner owns SIGINT (it lands the vehicles first): rclpy must not install its handler.
            rclpy.init(context=self._context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
            # Nothing spins this node, so parameter services would never answer (``ros2 param`` would hang on it).
            self.node = rclpy.create_node("fly_monitor", context=self._context, start_parameter_services=False)
        self.sink = McapSink(out, metadata)
        sink: Sink = self.sink if live is None else TeeSink(self.sink, live)
        self.recorder = FlightRecorder(self.node, sink, mocap_topics(self.ids), poll_period_s=None,
                                       record_every=record_every)
        # Vehicle states from the start, reliable like the controllers' STATUS_QOS, so no phase change is lost
        # before discovery would have found the topic.
        state_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=HISTORY_DEPTH,
                               reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        for k in self.ids:
            topic = topic_for(STATE_TOPIC, k)
            self.recorder.subscribe(topic, STATE_TYPE, state_qos)
            self.recorder.watch(topic, self._on_state(k))
        # Every land-all, whoever sends it (the leader on a failure, this monitor, a user): recorded from the topic,
        # this monitor's own included (DDS hands a process its own samples).
        land_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=HISTORY_DEPTH,  # several between two polls
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.recorder.subscribe(LAND_ALL_TOPIC, LAND_ALL_TYPE, land_qos)
        # Link health of every controller (/diagnostics, supervision/link_health.py): a line on the console when a
        # vehicle's link leaves its band or comes back.
        self._link_health: dict[int, tuple[tuple[str, ...], float]] = {}
        self.recorder.subscribe(DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", state_qos)
        self.recorder.watch(DIAGNOSTICS_TOPIC, self._on_diagnostics)
        # The markers from their first message (the controllers publish them reliably, a few a second).
        self.recorder.subscribe(MARKERS_TOPIC, MARKERS_TYPE, state_qos)
        self._land_pub = self.node.create_publisher(FormationLand, LAND_ALL_TOPIC, LATCHED_QOS)
        self._ack_pub: Any = None  # lockstep releases (release_lockstep), made on first use
        self._stop = threading.Event()
        self._close_lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fly_monitor", daemon=True)
        self._thread.start()

    def _on_state(self, k: int) -> Callable[[bytes, int], None]:
        from bpe_quadrotor_interfaces.msg import VehicleState
        from rclpy.serialization import deserialize_message

        from bpe_quadrotor_ros.ros.io import topic_for

        topic = topic_for(STATE_TOPIC, k)

        def on_state(data: bytes, _t_ns: int) -> None:
            try:
                msg = deserialize_message(data, VehicleState)
            except Exception:  # noqa: BLE001 - a malformed sample: the recording keeps it, the console does not
                return
            if self._auth.check(msg, topic, frozenset({k})).accepted:  # a spoofed state is not shown either
                self.phases[k] = str(msg.phase)[:20]

        return on_state

    def _on_diagnostics(self, data: bytes, _t_ns: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        from bpe_quadrotor_ros.supervision.link_health import LINK_HEALTH_KEY, out_of_band_key

        for status in deserialize_message(data, DiagnosticArray).status:
            hw = str(status.hardware_id)
            if not hw.startswith("vehicle") or not hw[7:].isdigit():
                continue
            values = {kv.key: kv.value for kv in status.values}
            text = values.get(LINK_HEALTH_KEY)
            if text is None:
                continue
            k, key, now = int(hw[7:]), out_of_band_key(text), time.monotonic()
            last = self._link_health.get(k)
            if last is None and not key:
                continue
            if last is None or last[0] != key or (key and now - last[1] >= LINK_REMINDER_S):
                self._link_health[k] = (key, now)
                self._console(f"[fly] vehicle {k} link health: {text if key else 'back in band'}")

    def _poll(self) -> None:
        try:
            self.recorder.poll()
        except Exception as exc:  # keep recording the other topics; the console shows it
            if self.error is None:
                self.error = f"{type(exc).__name__}: {exc}"

    def _watch_clock_publishers(self) -> None:
        now = time.monotonic()
        if not self._watch_clock or now < self._next_clock_check:
            return
        self._next_clock_check = now + CLOCK_WATCH_PERIOD_S
        from bpe_quadrotor_ros.supervision.publishers import second_publisher_line

        nodes = sorted(str(i.node_name) for i in self.node.get_publishers_info_by_topic(CLOCK_TOPIC))
        if len(nodes) > 1:
            line = second_publisher_line(CLOCK_TOPIC, nodes, 1, latched=False)
            if line not in self.second_publishers:
                self.second_publishers.append(line)
                self._console(f"[fly] WARNING: {line}")

    def _run(self) -> None:
        # Event.wait, not sleep: close() wakes the thread at once.
        while not self._stop.wait(self._period_s):
            self._poll()
            try:
                self._watch_clock_publishers()
            except Exception as exc:  # noqa: BLE001 - a graph call on a context shutting down: not worth a crash
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"

    def status_line(self) -> str:
        """``v1 FORMATION | v2 FORMATION | ...`` (``?`` until a state arrives), plus the recorded topic count."""
        phases = " | ".join(f"v{k} {self.phases.get(k, '?')}" for k in self.ids)
        line = f"{phases}  ({len(self.recorder.topics)} topics recorded)"
        return f"{line}  [recorder error: {self.error}]" if self.error else line

    def land_all(self, reason: str = "fly: land-all") -> None:
        """Publish land-all (latched) with ``reason`` (recorded from the topic). Not after ``close()``."""
        from bpe_quadrotor_ros.ros.formation_msgs import land_message

        self._land_pub.publish(self._auth.seal(land_message(reason), LAND_ALL_TOPIC))

    def release_lockstep(self, ids: Sequence[int]) -> None:
        """Lockstep: tell the clock owner not to wait for the controllers of ``ids`` (their process ended), on
        ``/lockstep/ack`` as a controller that stops does (ros/lockstep.py). Not after ``close()``."""
        from bpe_quadrotor_interfaces.msg import LockstepAnswer

        from bpe_quadrotor_ros.ros.io import LOCKSTEP_QOS
        from bpe_quadrotor_ros.ros.lockstep import ACK_TOPIC

        if self._ack_pub is None:
            self._ack_pub = self.node.create_publisher(LockstepAnswer, ACK_TOPIC, LOCKSTEP_QOS)
        msg = LockstepAnswer()
        msg.finished = [int(k) for k in ids]
        self._ack_pub.publish(self._auth.seal(msg, ACK_TOPIC))

    def close(self) -> None:
        """Stop polling, record what is still queued, finish the MCAP file, shut the context down. Idempotent.

        Bounded: the thread is woken at once and waited for at most ``CLOSE_TIMEOUT_S``; if it is still busy
        then, the last drain is skipped and the node left to the context shutdown.
        """
        import rclpy

        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._thread.join(timeout=CLOSE_TIMEOUT_S)
        stopped = not self._thread.is_alive()
        if stopped:
            self._poll()  # what arrived since the thread's last poll
            self._next_clock_check = 0.0
            try:
                self._watch_clock_publishers()  # once more at the end: a short-lived foreign clock of a fast flight
            except Exception as exc:  # noqa: BLE001 - a graph call on a context shutting down: not worth a crash
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
        self.sink.close()
        if stopped:
            self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone recorder: ``python -m bpe_quadrotor_ros.flight.recorder OUT.mcap [--ids 1 2 3]``; stops on Ctrl-C."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--ids", type=int, nargs="*", default=[], help="vehicle ids whose mocap is subscribed at once")
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node("flight_recorder")
    sink = McapSink(args.out)
    # The node's executor wakes only for the recorder's poll timer (the subscriptions are polled).
    recorder = FlightRecorder(node, sink, mocap_topics(args.ids))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            recorder.poll(discover=False)  # the samples of the last poll period
        except Exception:  # the context may be shut down already; the file must still be finished
            pass
        sink.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
