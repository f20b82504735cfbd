"""PX4's UDP link for one mock vehicle: the mock's only I/O.

:class:`UdpAutopilotEndpoint` is a non-blocking socket bound to 127.0.0.1:autopilot_port (or another address of the
host) that sends to the same address's client_port until the first well-formed MAVLink frame arrives, then to that
frame's sender (PX4's partner latching; a later well-formed sender takes over). Datagrams without a well-formed frame
are junk: counted, logged once, never answered, and they never choose the partner. MAVLink 2 out; MAVLink 1 and 2 in.
"""

from __future__ import annotations

import ipaddress
import socket
import time
from collections.abc import Callable

from bpe_quadrotor_ros.errors import ConfigError, LinkError
from bpe_quadrotor_ros.mavlink.codec import MAVLinkMessage, parse_datagram, well_formed
from bpe_quadrotor_ros.mavlink.signing import Signer, Throttle, Verdict
from bpe_quadrotor_ros.mock.autopilot import REJECT_LOG_PERIOD_S, LogOnce


def check_address(text: str) -> str:
    """``text`` if it is an IPv4 address the endpoints can bind (``mavlink_address``: 127.0.0.1, 0.0.0.0, an address
    of this host).

    Raises:
        ConfigError: not an IPv4 address in dotted form (one line naming the parameter).
    """
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        raise ConfigError(f"mavlink_address: expected an IPv4 address such as 127.0.0.1 or 0.0.0.0, got "
                          f"{text[:40]!r}") from None
    return text


class UdpAutopilotEndpoint:
    """PX4's UDP link for one mock: bound to ``host:autopilot_port``, sends to ``host:client_port`` until the first
    well-formed MAVLink frame arrives, then to that frame's sender (partner latching, docs/px4.md section 1); a
    well-formed frame from another address later takes over, as in PX4.

    Only a datagram holding at least one well-formed frame (:func:`well_formed`) may choose or change the partner.
    Any other datagram (garbage, a bad CRC, a truncated frame) is junk: counted in ``rx_junk``, logged once, and its
    sender is never answered.

    With a ``signer`` (MAVLink 2 signing, docs/px4.md section 12) every message is checked: unsigned, badly signed
    and replayed ones are dropped before the autopilot sees them (counted in ``rx_rejected`` and per cause in
    ``signer.counts``, logged at most every ``REJECT_LOG_PERIOD_S`` per cause), except PX4's accept-unsigned list
    (HEARTBEAT, RADIO_STATUS), which passes on as in PX4. Only a validly signed frame may choose the partner.

    Args:
        autopilot_port: local UDP port (PX4: 14580 + instance).
        client_port: initial remote port (PX4: 14540 + instance).
        host: IPv4 address to bind and first send to (127.0.0.1 as PX4 SITL; another host's links then speak first).
        log: log-once sink for transport trouble.
        signer: check incoming signatures with this signer (the autopilot's); None: no signing.
        clock: monotonic clock [s] of the throttled rejection log.

    Raises:
        LinkError: the port cannot be bound (e.g. another mock uses it).
    """

    def __init__(self, autopilot_port: int, client_port: int, host: str = "127.0.0.1",
                 log: LogOnce | None = None, signer: Signer | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.log = log if log is not None else LogOnce()
        self.signer = signer
        self.rx_rejected = 0  # messages dropped by the signing check
        self._throttle = Throttle(REJECT_LOG_PERIOD_S, clock)
        self.partner: tuple[str, int] = (host, int(client_port))
        self.latched = False
        self.rx_datagrams = 0
        self.rx_junk = 0  # datagrams without a well-formed MAVLink frame
        self.tx_datagrams = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, int(autopilot_port)))
        except (OSError, OverflowError) as exc:  # in use; or a port past 65535
            self._sock.close()
            raise LinkError(f"autopilot_port: cannot bind UDP {host}:{autopilot_port} ({exc})") from None
        self._sock.setblocking(False)

    def fileno(self) -> int:
        """The socket's file descriptor (to poll many endpoints with one system call)."""
        return self._sock.fileno()

    @property
    def local_address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        addr = self._sock.getsockname()
        return str(addr[0]), int(addr[1])

    def receive(self, max_datagrams: int = 64) -> list[MAVLinkMessage]:
        """All messages of the datagrams waiting now (never blocks); garbage is dropped and logged once."""
        out: list[MAVLinkMessage] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later recv
                self.log("UDP receive error", repr(exc))
                break
            self.rx_datagrams += 1
            sender = (str(addr[0]), int(addr[1]))
            try:
                msgs = parse_datagram(data)
            except Exception as exc:  # noqa: BLE001 - pymavlink must never take the vehicle down
                self.log("MAVLink parser error", repr(exc))
                msgs = []
            if not well_formed(msgs):
                self.rx_junk += 1
                self.log("datagram without a well-formed MAVLink frame ignored (no latching, no reply)",
                         f"{len(data)} bytes from {sender[0]}:{sender[1]}")
            elif self.signer is not None:
                msgs, signed = self._check_signatures(msgs, sender)
                if signed:  # only a validly signed frame chooses whom the vehicle answers
                    self.latch(sender)
            else:
                self.latch(sender)
            out.extend(msgs)  # BAD_DATA goes on to the autopilot, which logs and never answers it
        return out

    def _check_signatures(self, msgs: list[MAVLinkMessage],
                          sender: tuple[str, int]) -> tuple[list[MAVLinkMessage], bool]:
        """The messages of one datagram that pass the signing check, and whether one of them was validly signed."""
        signer = self.signer
        assert signer is not None
        kept: list[MAVLinkMessage] = []
        signed = False
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                kept.append(m)  # the autopilot logs and ignores these
                continue
            verdict = signer.check(m)
            if verdict is Verdict.SIGNED:
                signed = True
                kept.append(m)
            elif verdict is Verdict.UNSIGNED_ALLOWED:
                kept.append(m)  # PX4's accept-unsigned list (HEARTBEAT, RADIO_STATUS)
            else:
                self.rx_rejected += 1
                if self._throttle(verdict.value):
                    self.log.sink_throttled(f"MAVLink signing: dropped {kind} ({verdict.value})",
                                            f"from {m.get_srcSystem()}/{m.get_srcComponent()} at {sender[0]}:"
                                            f"{sender[1]}; {signer.counts[verdict]} so far")
        return kept, signed

    def latch(self, sender: tuple[str, int]) -> None:
        """Make ``sender`` the partner (the sender of a well-formed frame): the first one latches, a later one from
        another address takes over (PX4's behaviour)."""
        if self.latched and sender == self.partner:
            return
        if self.latched:
            self.log("partner re-latched to a new sender", f"{self.partner[0]}:{self.partner[1]} -> "
                                                            f"{sender[0]}:{sender[1]}")
        else:
            self.log("partner latched", f"{sender[0]}:{sender[1]}")
        self.partner = sender
        self.latched = True

    def send(self, frames: list[bytes]) -> None:
        """Send packed frames to the partner, one datagram each (errors logged once, never raised)."""
        for f in frames:
            try:
                self._sock.sendto(f, self.partner)
                self.tx_datagrams += 1
            except OSError as exc:  # nobody listening yet (ECONNREFUSED), buffer full, ...
                self.log("UDP send error", repr(exc))

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
