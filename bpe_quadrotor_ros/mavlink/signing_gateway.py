"""A MAVLink 2 signing gateway for clients that cannot sign (MAVSDK, docs/px4.md section 12).

    python -m bpe_quadrotor_ros.mavlink.signing_gateway --key-file KEY --vehicle-port 14580 --listen-port 14540 \\
        --client-port 14600

The client (e.g. a MAVSDK program with ``udpin://0.0.0.0:14600``) talks to the gateway as to an unsigned vehicle; the
gateway talks to the signed vehicle with the key:

* vehicle -> client: the gateway listens where the vehicle sends (``--listen-port``, PX4 SITL's 14540+k-1), checks
  each frame (:meth:`~bpe_quadrotor_ros.mavlink.signing.Signer.check`: unsigned, badly signed and replayed frames are
  dropped, PX4's accept-unsigned list passes) and forwards what passes to the client, signature and all (a parser
  without a key, such as MAVSDK's, accepts signed frames);
* client -> vehicle: every MAVLink 2 frame the client sends is signed with the key (:func:`sign_v2_frame`) and sent
  to the vehicle: to ``--vehicle-port`` until the vehicle's first validly signed frame, then to that frame's sender.
  MAVLink 1 frames cannot be signed and are dropped.

Whoever holds the key file holds the vehicle: run the gateway on the client's computer only, and let the client reach
it on localhost only. Exit code 0 on SIGINT/SIGTERM, 2 on a bad key file or port.
"""

from __future__ import annotations

import argparse
import select
import signal
import socket
import sys
from collections.abc import Sequence
from types import FrameType

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mavlink.autopilot import parse_datagram
from bpe_quadrotor_ros.mavlink.signing import Signer, read_key_file, sign_v2_frame


class SigningGateway:
    """The two sockets and the signer of one gateway (see the module docstring).

    Args:
        signer: signs the client's frames and checks the vehicle's.
        listen: (host, port) where the vehicle sends (bound).
        vehicle: (host, port) of the vehicle until its first validly signed frame names its address.
        client: (host, port) where the client listens.
    """

    def __init__(self, signer: Signer, listen: tuple[str, int], vehicle: tuple[str, int],
                 client: tuple[str, int]) -> None:
        self.signer = signer
        self.vehicle = vehicle
        self.client = client
        self.to_client = 0  # frames forwarded vehicle -> client
        self.to_vehicle = 0  # frames signed and forwarded client -> vehicle
        self.dropped_from_vehicle = 0
        self.dropped_from_client = 0  # MAVLink 1 or unparsable frames
        self._vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._csock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._vsock.bind(listen)
            self._csock.bind((listen[0], 0))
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
                if sock is self._vsock:
                    self._from_vehicle(data, (str(addr[0]), int(addr[1])))
                else:
                    self._from_client(data)

    def _from_vehicle(self, data: bytes, sender: tuple[str, int]) -> None:
        for m in parse_datagram(data):
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
                self.dropped_from_vehicle += 1
                continue
            verdict = self.signer.check(m)
            if not verdict.accepted:
                self.dropped_from_vehicle += 1
                continue
            if verdict.name == "SIGNED":
                self.vehicle = sender  # the vehicle's own address (PX4 partner latching, both ways)
            self._send(self._csock, bytes(m.get_msgbuf()), self.client)
            self.to_client += 1

    def _from_client(self, data: bytes) -> None:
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
    p.add_argument("--client-port", type=int, required=True, help="where the client listens (udpin)")
    p.add_argument("--host", default="127.0.0.1", help="address of the vehicle, the gateway and the client")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM; returns the exit code."""
    args = build_parser().parse_args(argv)
    try:
        for name in ("vehicle_port", "listen_port", "client_port"):
            if not 0 < getattr(args, name) < 65536:
                raise ConfigError(f"--{name.replace('_', '-')}: must be in 1..65535, got {getattr(args, name)}")
        gw = SigningGateway(Signer(read_key_file(args.key_file)), (args.host, args.listen_port),
                            (args.host, args.vehicle_port), (args.host, args.client_port))
    except ConfigError as exc:
        print(f"signing_gateway: error: {exc}", file=sys.stderr)
        return 2
    stop = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"signing_gateway: vehicle {args.host}:{args.vehicle_port} (listening on {args.listen_port}) <-> client "
          f"{args.host}:{args.client_port}, MAVLink 2 signing with the key of {args.key_file}", flush=True)
    try:
        while not stop:
            gw.pump(0.2)
    finally:
        gw.close()
    print(f"signing_gateway: {gw.to_vehicle} frames signed to the vehicle, {gw.to_client} to the client; dropped "
          f"{gw.dropped_from_vehicle} from the vehicle, {gw.dropped_from_client} from the client", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
