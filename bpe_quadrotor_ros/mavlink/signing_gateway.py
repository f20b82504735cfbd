"""A MAVLink 2 signing gateway for clients that cannot sign (MAVSDK, docs/px4.md section 12).

    python -m bpe_quadrotor_ros.mavlink.signing_gateway --key-file KEY --vehicle-port 14580 --listen-port 14540 \\
        --client-port 14600 [--vehicle-host 10.0.0.5] [--listen-host 0.0.0.0] [--vehicle-system-id 1]

The client (e.g. a MAVSDK program with ``udpin://127.0.0.1:14600``) talks to the gateway as to an unsigned vehicle;
the gateway talks to the signed vehicle with the key:

* vehicle -> client: the gateway listens where the vehicle sends (``--listen-host``, ``--listen-port``, PX4 SITL's
  14540+k-1), checks each frame (:meth:`~bpe_quadrotor_ros.mavlink.signing.Signer.check`: unsigned, badly signed and
  replayed frames are dropped, PX4's accept-unsigned list passes) with the vehicle link's own-vehicle rule on top:
  a frame that passes only by that list (an unsigned HEARTBEAT, say) and claims the vehicle's system id
  (``--vehicle-system-id``) is dropped too, as a vehicle with the key signs everything. What passes goes to the
  client, signature and all (a parser without a key, such as MAVSDK's, accepts signed frames);
* client -> vehicle: every MAVLink 2 frame the client sends is signed with the key (:func:`sign_v2_frame`) and sent
  to the vehicle: to ``--vehicle-host``:``--vehicle-port`` until the vehicle's first validly signed frame, then to
  that frame's sender. MAVLink 1 frames cannot be signed and are dropped.

Whoever can reach the client side gets frames signed, so it is on 127.0.0.1 only, whatever the vehicle side binds,
and takes datagrams only from the client's own address (127.0.0.1:``--client-port``, where the client listens and
sends from); any other sender is refused, counted and logged. Run the gateway on the client's computer only.
Exit code 0 on SIGINT/SIGTERM, 2 on a bad key file, port or host.
"""

from __future__ import annotations

import argparse
import ipaddress
import select
import signal
import socket
import sys
from collections.abc import Callable, Sequence
from types import FrameType

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.codec import parse_datagram
from bpe_quadrotor_ros.mavlink.signing import Signer, Throttle, Verdict, read_key_file, sign_v2_frame

CLIENT_HOST = "127.0.0.1"  # the client side is local only: whoever reaches it gets frames signed
LOG_PERIOD_S = 10.0  # [s] at most one log line per cause per period, as the link's signing log


class SigningGateway:
    """The two sockets and the signer of one gateway (see the module docstring).

    Args:
        signer: signs the client's frames and checks the vehicle's.
        listen: (host, port) where the vehicle sends (bound by the vehicle-side socket).
        vehicle: (host, port) of the vehicle until its first validly signed frame names its address.
        client_port: the client's UDP port on 127.0.0.1: where it listens, and the only sender whose frames are signed.
        vehicle_system: the vehicle's MAVLink system id (1..255): frames that claim it must be validly signed.
        log: receives throttled log lines (refused senders, dropped vehicle frames); None for none.
    """

    def __init__(self, signer: Signer, listen: tuple[str, int], vehicle: tuple[str, int], client_port: int,
                 vehicle_system: int = 1, log: Callable[[str], None] | None = None) -> None:
        self.signer = signer
        self.vehicle = vehicle
        self.client = (CLIENT_HOST, client_port)
        self.vehicle_system = vehicle_system
        self._log = log
        self._throttle = Throttle(LOG_PERIOD_S)
        self.to_client = 0  # frames forwarded vehicle -> client
        self.to_vehicle = 0  # frames signed and forwarded client -> vehicle
        self.dropped_from_vehicle = 0
        self.dropped_from_client = 0  # MAVLink 1 or unparsable frames
        self.refused_senders = 0  # datagrams on the client side from anyone but the client
        self._vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._vsock.bind(listen)
            self._csock.bind((CLIENT_HOST, 0))
        except OSError as exc:
            self.close()
            raise ConfigError(f"listen port {listen[1]}: cannot bind ({exc.strerror or exc})") from None
        for s in (self._vsock, self._csock):
            s.setblocking(False)

    def fileno_pair(self) -> tuple[int, int]:
        """The vehicle-side and client-side socket descriptors."""
        return self._vsock.fileno(), self._csock.fileno()

    def pump(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` [s] for datagrams and forward them."""
        ready, _, _ = select.select([self._vsock, self._csock], [], [], timeout_s)
        for sock in ready:
            for _ in range(256):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable from a client that is not up yet
                    break
                sender = (str(addr[0]), int(addr[1]))
                if sock is self._vsock:
                    self._from_vehicle(data, sender)
                else:
                    self._from_client(data, sender)

    def _note(self, cause: str, line: str) -> None:
        if self._log is not None and self._throttle(cause):
            self._log(f"{line} (logged at most every {LOG_PERIOD_S:g} s per cause)")

    def _from_vehicle(self, data: bytes, sender: tuple[str, int]) -> None:
        for m in parse_datagram(data):
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                self.dropped_from_vehicle += 1
                continue
            verdict = self.signer.check(m)
            # The link's rule (docs/px4.md section 12): PX4's accept-unsigned list, but not for frames claiming the
            # vehicle, which signs everything; else anyone could fake its heartbeat (mode, arming) to the client.
            own = verdict is Verdict.UNSIGNED_ALLOWED and m.get_srcSystem() == self.vehicle_system
            if not verdict.accepted or own:
                self.dropped_from_vehicle += 1
                cause = "unsigned, claims to be the vehicle" if own else verdict.value
                self._note(cause, f"dropped {kind} from {m.get_srcSystem()}/{m.get_srcComponent()} at {sender[0]}:"
                                  f"{sender[1]} ({cause}); {self.dropped_from_vehicle} dropped from the vehicle side")
                continue
            if verdict.name == "SIGNED":
                self.vehicle = sender  # the vehicle's own address (PX4 partner latching, both ways)
            self._send(self._csock, bytes(m.get_msgbuf()), self.client)
            self.to_client += 1

    def _from_client(self, data: bytes, sender: tuple[str, int]) -> None:
        if sender != self.client:  # another local process: it must not get frames signed
            self.refused_senders += 1
            self._note("sender", f"refused a datagram from {sender[0]}:{sender[1]}: not the client "
                                 f"{self.client[0]}:{self.client[1]}; {self.refused_senders} refused so far")
            return
        for m in parse_datagram(data):
            buf = bytes(m.get_msgbuf()) if m.get_type() != "BAD_DATA" else b""
            if not buf or buf[0] != 0xFD or m.get_type().startswith("UNKNOWN"):
                self.dropped_from_client += 1  # MAVLink 1, junk, or a message pymavlink does not know
                continue
            if buf[2] & 0x01:  # already signed by the client: strip that signature, sign with ours
                buf = buf[:-13]
                buf = buf[:2] + bytes((buf[2] & ~0x01,)) + buf[3:]
            self._send(self._vsock, sign_v2_frame(buf, self.signer), self.vehicle)
            self.to_vehicle += 1

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:  # nobody listening yet; UDP loses it as the link would
            pass

    def close(self) -> None:
        """Close both sockets."""
        for s in (self._vsock, self._csock):
            s.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="signing_gateway", description=__doc__.split("\n\n")[0])
    p.add_argument("--key-file", required=True, help="the 32-byte key as 64 hex characters (signing_key_file)")
    p.add_argument("--vehicle-port", type=int, required=True, help="the vehicle's UDP port (PX4 SITL: 14580+k-1)")
    p.add_argument("--listen-port", type=int, required=True,
                   help="where the vehicle sends, bound by the gateway (PX4 SITL: 14540+k-1)")
    p.add_argument("--client-port", type=int, required=True,
                   help="where the client listens (udpin), on 127.0.0.1 always; only this address gets frames signed")
    p.add_argument("--vehicle-host", default="127.0.0.1", help="the vehicle's IPv4 address")
    p.add_argument("--listen-host", default=None,
                   help="address the vehicle side binds (default: 127.0.0.1 for a local vehicle, else 0.0.0.0)")
    p.add_argument("--vehicle-system-id", type=int, default=1,
                   help="the vehicle's MAVLink system id (MAV_SYS_ID): unsigned frames claiming it are dropped")
    return p


def _ipv4(option: str, host: str) -> ipaddress.IPv4Address:
    """``host`` as an IPv4 address (a name is resolved once, here)."""
    try:
        return ipaddress.IPv4Address(socket.gethostbyname(host))
    except (OSError, UnicodeError, ValueError) as exc:
        raise ConfigError(f"{option}: cannot resolve {host!r} to an IPv4 address ({exc})") from None


def main(argv: Sequence[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        for name in ("vehicle_port", "listen_port", "client_port"):
            if not 0 < getattr(args, name) < 65536:
                raise ConfigError(f"--{name.replace('_', '-')}: must be in 1..65535, got {getattr(args, name)}")
        if not 0 < args.vehicle_system_id < 256:
            raise ConfigError(f"--vehicle-system-id: must be in 1..255, got {args.vehicle_system_id}")
        vehicle_ip = _ipv4("--vehicle-host", args.vehicle_host)
        listen_host = args.listen_host or ("127.0.0.1" if vehicle_ip.is_loopback else "0.0.0.0")
        if _ipv4("--listen-host", listen_host).is_loopback and not vehicle_ip.is_loopback:
            raise ConfigError(f"--listen-host {listen_host}: a loopback address cannot hear the vehicle at "
                              f"{vehicle_ip}; bind 0.0.0.0 or this computer's address on the vehicle's network")
        gw = SigningGateway(Signer(read_key_file(args.key_file)), (listen_host, args.listen_port),
                            (str(vehicle_ip), args.vehicle_port), args.client_port, args.vehicle_system_id,
                            log=lambda line: print(f"signing_gateway: {line}", file=sys.stderr, flush=True))
    except ConfigError as exc:
        print(f"signing_gateway: error: {exc}", file=sys.stderr)
        return 2
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"signing_gateway: vehicle {vehicle_ip}:{args.vehicle_port} (system {args.vehicle_system_id}; listening on "
          f"{listen_host}:{args.listen_port}) <-> client {CLIENT_HOST}:{args.client_port}, MAVLink 2 signing with the "
          f"key of {args.key_file}", flush=True)
    try:
        while not stop:
            gw.pump(0.2)
    finally:
        gw.close()
    print(f"signing_gateway: {gw.to_vehicle} frames signed to the vehicle, {gw.to_client} to the client; dropped "
          f"{gw.dropped_from_vehicle} from the vehicle, {gw.dropped_from_client} from the client; refused "
          f"{gw.refused_senders} datagrams from other senders on the client side", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
