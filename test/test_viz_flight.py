"""The formation where ROS users look, on one short lockstep flight (``fly --live 0``: real processes, DDS, UDP).

- the live view: a WebSocket client (test/foxglove_ws.py) subscribes while the flight runs and receives marker,
  state, terms and motion-capture messages, decoded with their ROS 2 types; only the served topics are advertised;
- the recording holds ``/formation/markers`` MarkerArray messages for every vehicle and sensing edge, in ``world``,
  with the edges coloured as the vehicles fly;
- the shipped layouts (``layouts/``) name only topics and fields that exist in that recording, and each terms
  series plots the field its label names.

A leased ROS domain and MAVLink port offset; the live view on a free port, read from fly's output.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from foxglove_ws import FoxgloveClient, Message
from harness import Allocator
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message

from bpe_quadrotor_ros.analysis.layouts import FOXGLOVE_FILE, LAYOUT_DIR, PLOTJUGGLER_FILE
from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.fly_cli import child_environment
from bpe_quadrotor_ros.flight.live import served
from bpe_quadrotor_ros.flight.recorder import message_class
from bpe_quadrotor_ros.ros.marker_scene import HEALTH_COLOURS, MARKERS_TOPIC, WORLD_FRAME, Health, edge_id

pytestmark = pytest.mark.flight

pytest.importorskip("rosgraph_msgs.msg")
pytest.importorskip("foxglove")

DURATION = 4.0
FLIGHT_TIMEOUT_S = 300.0  # [s, wall] a loaded machine is slow in lockstep, never wrong
LIVE_WANTED = ("/formation/markers", "/vehicle1/state", "/vehicle2/state", "/vehicle3/state",
               "/vehicle2/control/terms", "/vehicle3/mocap/pose")
CONFIG = load_config(resolve_config("paper_flight"))
FIELD = re.compile(r"(\w+)(?:\[(\d+)\])?")


@dataclass
class Flight:
    out: Path
    text: str
    live: dict[str, list[Message]]  # topic -> messages received by the live client
    advertised: dict[str, str]  # topic -> schema name


def _live_client(port: int, deadline: float) -> tuple[dict[str, list[Message]], dict[str, str]]:
    """Subscribe to each wanted channel as it is advertised; return once every one delivered a message."""
    got: dict[str, list[Message]] = {}
    subscribed: dict[int, tuple[int, str]] = {}  # subscription id -> (channel id, topic)
    next_id = 1
    with FoxgloveClient("127.0.0.1", port) as client:
        assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        while not all(got.get(t) for t in LIVE_WANTED):
            assert time.monotonic() < deadline, f"live view: only {sorted(got)} received"
            try:
                op = client.receive()
            except ConnectionError as exc:
                pytest.fail(f"live view: {exc} after {sorted((t, len(m)) for t, m in got.items())}; advertised "
                            f"{sorted(ch['topic'] for ch in client.channels.values())}")
            if isinstance(op, Message):
                got.setdefault(subscribed[op.subscription][1], []).append(op)
            elif op.get("op") == "status" and (m := re.search(r"[Uu]nknown channel ID: (\d+)", op["message"])):
                # A subscription that raced the channel's advertisement: ask again below.
                subscribed = {s: v for s, v in subscribed.items() if v[0] != int(m.group(1))}
            wanted = {cid: ch["topic"] for cid, ch in client.channels.items() if ch["topic"] in LIVE_WANTED}
            new = {cid: t for cid, t in wanted.items() if cid not in {c for c, _ in subscribed.values()}}
            if new:
                batch = {}
                for cid, topic in new.items():
                    batch[next_id] = cid
                    subscribed[next_id] = (cid, topic)
                    next_id += 1
                client.subscribe(batch)
        advertised = {ch["topic"]: ch["schemaName"] for ch in client.channels.values()}
    return got, advertised


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory, module_alloc: Allocator) -> Flight:
    out = tmp_path_factory.mktemp("viz") / "flight"
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight", "--duration", str(DURATION),
           "--out", str(out), "--clock", "lockstep", "--domain-id", str(module_alloc.domain()), "--port-offset",
           str(module_alloc.port_offset()), "--no-plots", "--live", "0"]
    fly = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    lines: queue.Queue[str | None] = queue.Queue()
    seen: list[str] = []

    def read() -> None:
        assert fly.stdout is not None
        for line in fly.stdout:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + FLIGHT_TIMEOUT_S
    try:
        port = None
        while port is None:  # fly prints the URL once the server listens
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            assert line is not None, "fly ended before serving:\n" + "".join(seen)
            seen.append(line)
            if m := re.search(r"live view: ws://127\.0\.0\.1:(\d+)", line):
                port = int(m.group(1))
        live, advertised = _live_client(port, deadline)
        fly.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if fly.poll() is None:
            os.killpg(fly.pid, signal.SIGINT)  # fly's runner ends its children on SIGINT
            try:
                fly.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                os.killpg(fly.pid, signal.SIGKILL)
                fly.wait()
        reader.join(timeout=10.0)
    while not lines.empty():
        line = lines.get_nowait()
        if line is not None:
            seen.append(line)
    text = "".join(seen)
    assert fly.returncode == 0, text[-3000:]
    return Flight(out, text, live, advertised)


def _recording(path: Path) -> dict[str, list[Any]]:
    """topic -> decoded messages, in log-time order."""
    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


@pytest.fixture(scope="module")
def recording(flight: Flight) -> dict[str, list[Any]]:
    return _recording(flight.out / "flight.mcap")


# --- live view -------------------------------------------------------------------------------------------------


def test_live_view_serves_markers_states_terms_and_mocap(flight: Flight) -> None:
    types = {t: message_class(flight.advertised[t]) for t in LIVE_WANTED}
    markers = [deserialize_message(m.data, types[MARKERS_TOPIC]) for m in flight.live[MARKERS_TOPIC]]
    assert any(mk.header.frame_id == WORLD_FRAME and mk.ns == "body" for msg in markers for mk in msg.markers)
    for k in (1, 2, 3):
        state = deserialize_message(flight.live[f"/vehicle{k}/state"][0].data, types[f"/vehicle{k}/state"])
        assert state.id == k and state.phase
    terms = deserialize_message(flight.live["/vehicle2/control/terms"][0].data, types["/vehicle2/control/terms"])
    assert list(terms.neighbours) == [1] and len(terms.g_x) == 1 and hasattr(terms, "e_p_x")
    pose = deserialize_message(flight.live["/vehicle3/mocap/pose"][0].data, types["/vehicle3/mocap/pose"])
    assert pose.header.frame_id == "world"
    assert all(m.log_time_ns > 0 for msgs in flight.live.values() for m in msgs)


def test_live_view_serves_only_its_topics(flight: Flight) -> None:
    assert flight.advertised, "nothing advertised"
    assert all(served(t) for t in flight.advertised), sorted(flight.advertised)
    assert flight.advertised[MARKERS_TOPIC] == "visualization_msgs/msg/MarkerArray"


# --- markers in the recording ------------------------------------------------------------------------------------


def test_recording_has_markers_for_every_vehicle_and_edge(recording: dict[str, list[Any]]) -> None:
    msgs = recording[MARKERS_TOPIC]
    keys = {(mk.ns, mk.id) for msg in msgs for mk in msg.markers}
    for agent in CONFIG.agents:
        k = int(agent.id)
        assert {("body", k), ("label", k), ("slot", k), ("collision", k)} <= keys
        for j in agent.neighbours:
            assert ("edge", edge_id(k, int(j))) in keys
    assert {("geofence", 0), ("leader_path", 0)} <= keys
    assert all(mk.header.frame_id == WORLD_FRAME for msg in msgs for mk in msg.markers)
    # While every vehicle flies the law, every edge is drawn green.
    green = HEALTH_COLOURS[Health.LAW]
    flying = [msg for msg in msgs
              if sum(mk.ns == "label" and mk.text.endswith("\nFORMATION") for mk in msg.markers) == CONFIG.n]
    assert flying, "no marker message with every vehicle in FORMATION"
    for msg in flying:
        for mk in msg.markers:
            if mk.ns == "edge":
                assert (mk.color.r, mk.color.g, mk.color.b, mk.color.a) == pytest.approx(green)


# --- layouts against the recording -------------------------------------------------------------------------------


def _resolve(msg: Any, path: str, sep: str) -> Any:
    """The value at ``path`` (fields joined by ``sep``, ``[i]`` for elements) in ``msg``; raises if missing."""
    value = msg
    for part in path.split(sep):
        m = FIELD.fullmatch(part)
        assert m is not None, f"bad path part {part!r}"
        value = getattr(value, m.group(1))
        if m.group(2) is not None:
            value = value[int(m.group(2))]
    return value


def _split(path: str, topics: set[str], sep: str) -> tuple[str, str]:
    """(recorded topic, field path) of a layout path; fails if no recorded topic starts it."""
    for t in sorted(topics, key=len, reverse=True):
        if path.startswith(t + sep):
            return t, path[len(t) + 1:]
    raise AssertionError(f"{path}: no recorded topic")


def test_foxglove_layout_names_only_recorded_topics_and_fields(recording: dict[str, list[Any]]) -> None:
    doc = json.loads((LAYOUT_DIR / FOXGLOVE_FILE).read_text())
    topics = set(recording)
    checked = 0
    for panel, cfg in doc["configById"].items():
        kind = panel.split("!")[0]
        if kind == "3D":
            assert set(cfg["topics"]) <= topics
            checked += len(cfg["topics"])
        for series in cfg.get("paths", []):
            topic, field = _split(series["value"], topics, ".")
            msg = recording[topic][-1]
            _resolve(msg, field, ".")
            if topic.endswith("/control/terms"):
                assert field == series["label"].split(" ", 1)[1], series
            checked += 1
        if kind == "RawMessages":
            assert cfg["topicPath"] in topics, cfg
            checked += 1
    assert checked >= 30  # 29 plotted or state series, 3 state panels, the 3D panel's markers


def test_plotjuggler_layout_names_only_recorded_topics_and_fields(recording: dict[str, list[Any]]) -> None:
    root = ET.fromstring((LAYOUT_DIR / PLOTJUGGLER_FILE).read_text())
    topics = set(recording)
    names = []
    for curve in root.iter("curve"):
        if "curve_x" in curve.attrib:  # an XY curve: its two series name the data, its name is a caption
            names += [curve.attrib["curve_x"], curve.attrib["curve_y"]]
        else:
            names.append(curve.attrib["name"])
    assert len(names) >= 30
    for name in names:
        topic, field = _split(name, topics, "/")
        _resolve(recording[topic][-1], field, "/")
    plugin = next(p for p in root.iter("plugin") if p.attrib["ID"] == "ROS2 Topic Subscriber")
    selected = plugin.find("selected_topics")
    assert selected is not None and set(selected.attrib["value"].split(";")) <= topics


def test_fly_live_on_a_taken_port_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         ros_domain: int, port_offset: int) -> None:
    from bpe_quadrotor_ros.flight.fly_cli import main
    from bpe_quadrotor_ros.flight.live import LiveView

    taken = LiveView("127.0.0.1", 0)
    try:
        code = main(["paper_flight", "--out", str(tmp_path / "out"), "--domain-id", str(ros_domain),
                     "--port-offset", str(port_offset), "--live", str(taken.port)])
    finally:
        taken.close()
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and f"127.0.0.1:{taken.port}" in err, err
