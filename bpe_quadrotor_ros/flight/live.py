"""``fly --live``: the running flight served to Foxglove over its WebSocket protocol (``foxglove-sdk``).

:class:`LiveView` is a second sink of the flight recorder, beside the MCAP file: the recorder's subscriptions (one
set, polled at ``recorder.POLL_PERIOD_S``) hand it each message as the DDS sample's CDR bytes, and it logs them
unchanged on a Foxglove channel with the topic's ROS 2 message definition (schema encoding ``ros2msg``, message
encoding ``cdr``), stamped with the DDS receive time. So a Foxglove client decodes them as it decodes the MCAP file,
and the shipped layout (``layouts/foxglove_formation.json``) works on both. Only :data:`LIVE_TOPICS` are served: the
markers, every vehicle's state and control terms, and the motion capture. The server binds ``127.0.0.1`` unless told
otherwise (the flight's data stays on the machine).

Connect Foxglove to ``ws://127.0.0.1:PORT`` ("Open connection", Foxglove WebSocket); ``fly`` prints the URL.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from typing import Any

from bpe_quadrotor_ros.flight.recorder import message_definition

LIVE_HOST = "127.0.0.1"
LIVE_PORT = 8765  # Foxglove's default WebSocket port
# What the live view serves: the markers, every vehicle's state and terms, and the motion capture.
LIVE_TOPICS = re.compile(r"/formation/markers|/vehicle\d+/(state|control/terms|mocap/pose|mocap/twist)")


def served(topic: str) -> bool:
    """Whether the live view serves ``topic`` (:data:`LIVE_TOPICS`)."""
    return LIVE_TOPICS.fullmatch(topic) is not None


class LiveView:
    """A Foxglove WebSocket server fed with recorded messages (the recorder's sink protocol).

    Args:
        host: address to bind (default ``LIVE_HOST``, loopback only).
        port: TCP port; 0 picks a free one (:attr:`port` says which).
        include: which topics to serve (default :func:`served`).

    Raises:
        RuntimeError: the SDK cannot bind the port (``FoxgloveError: Failed to bind port: ...``).
    """

    def __init__(self, host: str = LIVE_HOST, port: int = LIVE_PORT,
                 include: Callable[[str], bool] = served) -> None:
        import foxglove  # here: ``fly`` without --live does not load the SDK

        self._foxglove = foxglove
        self._include = include
        self._context = foxglove.Context()
        self._server = foxglove.start_server(name="bpe_quadrotor_ros fly", host=host, port=port,
                                             context=self._context)
        self.host = host
        self.port = int(self._server.port)
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._closed = False

    @property
    def url(self) -> str:
        """``ws://HOST:PORT``, what a Foxglove client connects to."""
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, topic: str, type_name: str) -> None:
        """Advertise ``topic`` (``pkg/msg/Type``) if it is served; idempotent."""
        if not self._include(topic):
            return
        with self._lock:
            if topic in self._channels or self._closed:
                return
            fg = self._foxglove
            schema = fg.Schema(name=type_name, encoding="ros2msg", data=message_definition(type_name).encode())
            self._channels[topic] = fg.Channel(topic, schema=schema, message_encoding="cdr", context=self._context)

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        """Send one CDR message of ``topic`` to the subscribed clients (nothing if not served or nobody listens)."""
        channel = self._channels.get(topic)
        if channel is not None and not self._closed:
            channel.log(data, log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server (clients are disconnected). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for channel in self._channels.values():
                channel.close()
        self._server.stop()
