"""Where the vehicle link's bytes go: connection strings and the UDP, TCP and serial transports.

:func:`parse_endpoint` reads pymavlink and MAVSDK spellings; :func:`open_transport` opens the byte transport an
:class:`Endpoint` names. The UDP and TCP transports are plain sockets so that a port in use is reported
(pymavlink's ``udpin`` sets SO_REUSEADDR and would silently share the port); serial goes through pymavlink's
``mavserial`` (needs pyserial). No MAVLink parsing happens here.
"""

from __future__ import annotations

import re
import select
import socket
from dataclasses import dataclass
from typing import Protocol

from bpe_quadrotor_ros.errors import LinkError
from bpe_quadrotor_ros.mavlink import px4

DEFAULT_SERIAL_BAUD = 57600


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string.

    Attributes:
        scheme: ``udpin`` (bind and listen), ``udpout`` (send to), ``tcp`` (connect), ``tcpin`` (listen),
            or ``serial``.
        host: host name or address, or the serial device path.
        port: UDP/TCP port, or the serial baud rate.
        text: the string as given (used in every error message).
    """

    scheme: str
    host: str
    port: int
    text: str


def default_endpoint(vehicle_id: int, offset: int = 0) -> str:
    """Endpoint of PX4 SITL's offboard/API link for vehicle id k (1-based), e.g. ``udpin:127.0.0.1:14540``.

    Vehicles 1-10: the link listens on the port PX4 instance k-1 sends to (``px4.sitl_ports``) and answers to
    whoever speaks, as PX4's partner latching expects (docs/px4.md section 1). Past instance 9 every PX4 sends
    to the same port (14549), which only one listener can bind, so for vehicles 11 and up the link speaks first to
    the port PX4 binds (``udpout:127.0.0.1:14580+k-1``) and PX4 latches onto it. ``offset`` shifts all ports.
    """
    autopilot_port, client_port = px4.sitl_ports(vehicle_id, offset)
    if vehicle_id > 10:
        return f"udpout:127.0.0.1:{autopilot_port}"
    return f"udpin:127.0.0.1:{client_port}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse a connection string (pymavlink and MAVSDK spellings).

    Accepted: ``udpin:HOST:PORT``, ``udpin://HOST:PORT``, ``udp:HOST:PORT`` (= udpin, as in pymavlink and
    MAVSDK), ``udpout:HOST:PORT``, ``tcp:HOST:PORT`` / ``tcpout://``, ``tcpin:HOST:PORT``,
    ``serial:/dev/ttyX:BAUD``, ``serial:///dev/ttyX:BAUD``, ``/dev/ttyX[:BAUD|,BAUD]`` (baud default 57600).
    An empty listening host means all interfaces.

    Raises:
        LinkError: the string cannot be parsed (the message names it).
    """
    if not isinstance(text, str) or not text.strip():
        raise LinkError(f"endpoint {text!r}: empty or not a string")
    s = text.strip()
    if s.startswith("/"):
        scheme, rest = "serial", s
    else:
        m = re.fullmatch(r"([a-z]+):(?://)?(.*)", s)
        if m is None:
            raise LinkError(f"endpoint {text!r}: expected SCHEME:HOST:PORT (e.g. udpin:127.0.0.1:14540) or /dev/...")
        scheme, rest = m.group(1), m.group(2)
    scheme = {"udp": "udpin", "tcpout": "tcp"}.get(scheme, scheme)
    if scheme == "serial":
        dev, baud_s = rest, str(DEFAULT_SERIAL_BAUD)
        bm = re.fullmatch(r"(.+?)[:,@](\d+)", rest)
        if bm is not None:
            dev, baud_s = bm.group(1), bm.group(2)
        if not dev:
            raise LinkError(f"endpoint {text!r}: no serial device")
        return Endpoint("serial", dev, int(baud_s), text)
    if scheme not in ("udpin", "udpout", "tcp", "tcpin"):
        raise LinkError(
            f"endpoint {text!r}: unknown scheme {scheme!r} (use udpin:, udpout:, tcp:, tcpin:, serial: or /dev/...)"
        )
    hm = re.fullmatch(r"(.*):(\d+)", rest)
    if hm is None:
        raise LinkError(f"endpoint {text!r}: expected {scheme}:HOST:PORT")
    host, port = hm.group(1), int(hm.group(2))
    if not 0 < port < 65536:
        raise LinkError(f"endpoint {text!r}: port {port} out of range 1..65535")
    if not host:
        if scheme in ("udpout", "tcp"):
            raise LinkError(f"endpoint {text!r}: {scheme} needs a host to send to")
        host = "0.0.0.0"
    return Endpoint(scheme, host, port, text)


# ----------------------------------------------------------------------------------------------------------------
# Transports


class Transport(Protocol):
    """Byte transport under the link (UDP, TCP, serial, or an in-memory fake in tests)."""

    def recv(self, timeout_s: float) -> bytes:
        """Bytes received within ``timeout_s`` [s]; b"" if none."""
        ...

    def send(self, data: bytes) -> bool:
        """Send one frame; False if it could not go out (no peer yet)."""
        ...

    def close(self) -> None:
        """Release the socket/port; idempotent."""
        ...


def latch(transport: Transport) -> None:
    """Tell ``transport`` that its last received bytes came from the vehicle (a no-op where there is one peer)."""
    fn = getattr(transport, "latch", None)
    if fn is not None:
        fn()


class _UdpTransport:
    """``udpin``: bind, and answer the sender the link accepted (:meth:`latch`); ``udpout``: a fixed peer.

    The peer of a ``udpin`` link is chosen by the link, not by whoever sends: only a datagram that held a
    MAVLink frame of the expected vehicle moves it (PX4 SITL instances past 9 all send to one port, and a stray or
    hostile datagram must not divert the setpoint stream).
    """

    def __init__(self, ep: Endpoint) -> None:
        self._ep = ep
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer: tuple[str, int] | None = None
        self._last_sender: tuple[str, int] | None = None
        try:
            if ep.scheme == "udpin":
                # No SO_REUSEADDR: a second listener on the same port must fail loudly, not share the port.
                self._sock.bind((ep.host, ep.port))
            else:
                self.peer = (socket.gethostbyname(ep.host), ep.port)
                self._sock.bind(("0.0.0.0", 0))
        except OSError as exc:
            self._sock.close()
            hint = " (port in use?)" if isinstance(exc, OSError) and exc.errno == 98 else ""
            raise LinkError(f"endpoint {ep.text!r}: cannot open UDP socket: {exc}{hint}") from None
        self._sock.setblocking(False)

    def recv(self, timeout_s: float) -> bytes:
        # The socket is non-blocking: without a timeout (a driven link draining what arrived) one recvfrom is
        # enough, where select + recvfrom are two system calls per datagram.
        if timeout_s > 0.0:
            r, _, _ = select.select([self._sock], [], [], timeout_s)
            if not r:
                return b""
        try:
            data, addr = self._sock.recvfrom(65535)
        except (BlockingIOError, ConnectionRefusedError):
            return b""
        self._last_sender = (addr[0], addr[1])
        return data

    def latch(self) -> None:
        """The last datagram came from the vehicle: answer its sender from now on (``udpin`` only)."""
        if self._ep.scheme == "udpin" and self._last_sender is not None:
            self.peer = self._last_sender

    def send(self, data: bytes) -> bool:
        peer = self.peer
        if peer is None:
            return False
        self._sock.sendto(data, peer)
        return True

    def close(self) -> None:
        self._sock.close()


class _TcpTransport:
    """``tcp``: connect to HOST:PORT; ``tcpin``: listen and serve the first client that connects."""

    def __init__(self, ep: Endpoint) -> None:
        self._ep = ep
        self._listen: socket.socket | None = None
        self._conn: socket.socket | None = None
        try:
            if ep.scheme == "tcp":
                self._conn = socket.create_connection((ep.host, ep.port), timeout=2.0)
                self._conn.setblocking(False)
            else:
                self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listen.bind((ep.host, ep.port))
                self._listen.listen(1)
                self._listen.setblocking(False)
        except OSError as exc:
            self.close()
            raise LinkError(f"endpoint {ep.text!r}: cannot open TCP socket: {exc}") from None

    def recv(self, timeout_s: float) -> bytes:
        if self._conn is None:
            assert self._listen is not None
            r, _, _ = select.select([self._listen], [], [], timeout_s)
            if r:
                self._conn, _ = self._listen.accept()
                self._conn.setblocking(False)
            return b""
        r, _, _ = select.select([self._conn], [], [], timeout_s)
        if not r:
            return b""
        try:
            data = self._conn.recv(65536)
        except BlockingIOError:
            return b""
        if not data:  # peer closed; a tcpin link waits for the next client
            self._conn.close()
            self._conn = None
            if self._listen is None:
                raise LinkError(f"endpoint {self._ep.text!r}: TCP peer closed the connection")
        return data

    def send(self, data: bytes) -> bool:
        conn = self._conn
        if conn is None:
            return False
        conn.sendall(data)
        return True

    def close(self) -> None:
        for s in (self._conn, self._listen):
            if s is not None:
                s.close()
        self._conn = self._listen = None


class _SerialTransport:
    """Serial port through pymavlink's ``mavserial`` (needs pyserial)."""

    def __init__(self, ep: Endpoint) -> None:
        from pymavlink import mavutil  # lazy: only serial links need it (and pyserial)

        try:
            self._port = mavutil.mavserial(ep.host, baud=ep.port)
        except Exception as exc:  # noqa: BLE001 - pyserial missing, device absent, permission denied
            raise LinkError(f"endpoint {ep.text!r}: cannot open serial port: {exc}") from None

    def recv(self, timeout_s: float) -> bytes:
        if not self._port.select(timeout_s):
            return b""
        return bytes(self._port.recv(512) or b"")

    def send(self, data: bytes) -> bool:
        self._port.write(data)
        return True

    def close(self) -> None:
        self._port.close()


def open_transport(ep: Endpoint) -> Transport:
    """Open the transport an endpoint names.

    Raises:
        LinkError: the socket/port cannot be opened (port in use, no such device, ...), naming the endpoint.
    """
    if ep.scheme in ("udpin", "udpout"):
        return _UdpTransport(ep)
    if ep.scheme in ("tcp", "tcpin"):
        return _TcpTransport(ep)
    return _SerialTransport(ep)
