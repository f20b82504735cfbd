"""A minimal Foxglove WebSocket client for the tests (RFC 6455 over a plain socket; no third-party package).

Just what a test needs of the Foxglove WebSocket protocol: the handshake with the ``foxglove.sdk.v1`` (or the older
``foxglove.websocket.v1``) subprotocol, the server's JSON ``serverInfo`` and ``advertise`` operations, a
``subscribe`` request, and the binary ``messageData`` frames (opcode 0x01, then the subscription id as uint32 and
the log time as uint64 [ns], little endian, then the message bytes). Every read blocks on the socket with a
timeout: the client waits for data, never sleeps.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
from dataclasses import dataclass
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG = 0x1, 0x2, 0x8, 0x9, 0xA
MESSAGE_DATA = 0x01  # the server's binary opcode for a message on a subscription


@dataclass(frozen=True)
class Message:
    """One ``messageData``: subscription id, log time [ns] and the message bytes (CDR for ROS 2 channels)."""

    subscription: int
    log_time_ns: int
    data: bytes


class FoxgloveClient:
    """Connects to ``ws://host:port`` and speaks just enough of the protocol to subscribe and receive.

    Args:
        host, port: the server.
        timeout_s: bound of every blocking read [s].

    Attributes:
        subprotocol: the one the server chose; channels: channel id -> its ``advertise`` entry.
    """

    def __init__(self, host: str, port: int, timeout_s: float = 10.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self._buf = b""
        self.channels: dict[int, dict[str, Any]] = {}
        key = base64.b64encode(os.urandom(16)).decode()
        request = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                   f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                   f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n")
        self.sock.sendall(request.encode())
        head = self._read_until(b"\r\n\r\n").decode(errors="replace")
        status = head.split("\r\n", 1)[0]
        if " 101 " not in status + " ":
            raise ConnectionError(f"handshake refused: {status}")
        headers = {k.strip().lower(): v.strip() for k, _, v in
                   (line.partition(":") for line in head.split("\r\n")[1:] if line)}
        self.subprotocol = headers.get("sec-websocket-protocol", "")

    def close(self) -> None:
        """Send a close frame and close the socket."""
        try:
            self._send(OP_CLOSE, b"")
        except OSError:
            pass
        self.sock.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- framing ---------------------------------------------------------------------------------------------

    def _read_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("server closed the connection")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _read_until(self, marker: bytes) -> bytes:
        while marker not in self._buf:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("server closed the connection during the handshake")
            self._buf += chunk
        head, _, self._buf = self._buf.partition(marker)
        return head

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)  # a client masks every frame (RFC 6455 section 5.3)
        n = len(payload)
        header = bytes([0x80 | opcode])
        if n < 126:
            header += bytes([0x80 | n])
        elif n < 1 << 16:
            header += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            header += bytes([0x80 | 127]) + struct.pack(">Q", n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(header + mask + masked)

    def _frame(self) -> tuple[int, bytes]:
        """The next complete message (fragments joined), answering pings on the way."""
        parts: list[bytes] = []
        first_op = 0
        while True:
            b0, b1 = self._read_exact(2)
            opcode, fin = b0 & 0x0F, bool(b0 & 0x80)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read_exact(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read_exact(8))
            mask = self._read_exact(4) if b1 & 0x80 else b""
            payload = self._read_exact(n)
            if mask:
                payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            if opcode == OP_PING:
                self._send(OP_PONG, payload)
                continue
            if opcode == OP_CLOSE:
                raise ConnectionError("server sent close")
            if opcode != 0:
                first_op = opcode
            parts.append(payload)
            if fin:
                return first_op, b"".join(parts)

    # --- protocol ----------------------------------------------------------------------------------------------

    def receive(self) -> dict[str, Any] | Message:
        """The next server message: a JSON operation (advertised channels are kept) or a ``Message``."""
        while True:
            opcode, payload = self._frame()
            if opcode == OP_TEXT:
                op = json.loads(payload)
                if op.get("op") == "advertise":
                    for ch in op.get("channels", []):
                        self.channels[int(ch["id"])] = ch
                elif op.get("op") == "unadvertise":
                    for cid in op.get("channelIds", []):
                        self.channels.pop(int(cid), None)
                return dict(op)
            if opcode == OP_BINARY and payload and payload[0] == MESSAGE_DATA:
                sub, t_ns = struct.unpack_from("<IQ", payload, 1)
                return Message(sub, t_ns, payload[13:])
            # other binary operations (time, service responses) are not used here

    def subscribe(self, subscriptions: dict[int, int]) -> None:
        """Subscribe: subscription id -> channel id."""
        body = {"op": "subscribe", "subscriptions": [{"id": s, "channelId": c} for s, c in subscriptions.items()]}
        self._send(OP_TEXT, json.dumps(body).encode())
