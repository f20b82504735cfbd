"""MAVLink 2 message signing with PX4's rules: the key file, outgoing signatures, and the incoming check.

A signature (MAVLink 2 only) is 13 bytes after the CRC: ``link_id`` (1 byte), a 48-bit ``timestamp`` in units of
10 us since 2015-01-01 00:00 UTC (little-endian), and the first 6 bytes of SHA-256(secret key + the frame from its
0xFD through the CRC + link_id + timestamp). The header's incompat flag 0x01 says a frame is signed; the CRC covers
that flag. docs/px4.md section 12 states what PX4 does and what this module follows:

* **Outgoing**: with a key, every frame is signed. The timestamp never goes backwards: it is the larger of the
  wall clock and the last one used plus one, and it follows the newest timestamp accepted from a peer.
* **Incoming**: a signed frame is accepted when its signature matches *and* its timestamp is newer than the last one
  accepted on its stream (``link_id``, system id, component id); a stream seen for the first time is accepted only
  if its timestamp is at most one minute behind ours. The signature is checked before the timestamp is looked at,
  so a forged frame with a huge timestamp cannot lock a real stream out (pymavlink 2.4.50 records the timestamp
  first; the MAVLink C library, which PX4 uses, checks the signature first). At most 16 streams are tracked, as in
  the C library (``MAVLINK_MAX_SIGNING_STREAMS``).
* **Unsigned, badly signed or replayed** frames (and a 17th stream's) are dropped, except the messages PX4's
  accept-unsigned rule lets through on every link (``mavlink_sign_control.cpp``, PX4 main 2026, v1.18): HEARTBEAT
  and RADIO_STATUS (:data:`UNSIGNED_ALLOWED`). The C library asks that rule on any failed check, so a replayed
  HEARTBEAT passes like an unsigned one, and a replayed ARM does not. ADSB_VEHICLE and COLLISION pass unsigned
  only on a link configured for a traffic receiver, which the offboard link is not.

The counters say why frames were dropped; callers log them throttled. The key itself is never put in a message.
"""

from __future__ import annotations

import enum
import hashlib
import os
import re
import stat
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.errors import ConfigError

KEY_BYTES = 32
SIGNATURE_LEN = 13  # link_id 1 + timestamp 6 + signature 6
IFLAG_SIGNED = 0x01
EPOCH_2015 = 1420070400  # [s] Unix time of 2015-01-01 00:00 UTC, the signing timestamp's origin
NEW_STREAM_WINDOW = 6_000_000  # [10 us] a new stream may be up to one minute behind our timestamp
MAX_STREAMS = 16  # MAVLINK_MAX_SIGNING_STREAMS of the MAVLink C library
MAX_TIMESTAMP = (1 << 48) - 1

# PX4's accept-unsigned rule on a non-traffic link (mavlink_sign_control.cpp: unsigned_messages).
UNSIGNED_ALLOWED = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})

_TS = struct.Struct("<Q")


class Verdict(enum.Enum):
    """What the incoming check decided for one frame."""

    SIGNED = "signed"  # good signature, new timestamp: accepted
    UNSIGNED_ALLOWED = "unsigned allowed"  # failed a check (any below), but on PX4's accept-unsigned list: accepted
    UNSIGNED = "unsigned"  # dropped: no signature (or a MAVLink 1 frame)
    BAD_SIGNATURE = "bad signature"  # dropped: signature does not match the key
    REPLAY = "replayed or old timestamp"  # dropped: timestamp not newer than the stream's, or a stale new stream
    TOO_MANY_STREAMS = "too many signing streams"  # dropped: a 17th stream

    @property
    def accepted(self) -> bool:
        return self in (Verdict.SIGNED, Verdict.UNSIGNED_ALLOWED)


def read_key_file(path: str) -> bytes:
    """The 32-byte secret key from ``path``: 64 hexadecimal characters (surrounding white space allowed).

    A key file readable or writable by group or others is refused, as ssh refuses such a private key: whoever can
    read the key can sign commands to every vehicle (``chmod 600`` it; :func:`write_key_file` writes mode 0600).

    Raises:
        ConfigError: unreadable file, a mode open to group or others, not exactly 64 hex characters, or an all-zero
            key (PX4 reads a blank key as "signing off"). The message names the file and the problem, never the
            file's content.
    """
    if not isinstance(path, str) or not path:
        raise ConfigError("signing_key_file: expected a path")
    try:
        with open(path, "rb") as f:
            mode = stat.S_IMODE(os.fstat(f.fileno()).st_mode)  # of the file opened, not of a path swapped meanwhile
            if mode & 0o077:
                raise ConfigError(f"signing_key_file {path!r}: mode {mode:04o} lets group or others read or change "
                                  "the key; chmod 600 it")
            raw = f.read(4096 + 1)
    except OSError as exc:
        raise ConfigError(f"signing_key_file {path!r}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > 4096:
        raise ConfigError(f"signing_key_file {path!r}: too large for a key (expected 64 hex characters)")
    text = raw.strip()
    if not re.fullmatch(rb"[0-9a-fA-F]{64}", text):
        raise ConfigError(
            f"signing_key_file {path!r}: expected the 32-byte key as 64 hex characters, got "
            f"{len(text)} characters" + ("" if re.fullmatch(rb"[0-9a-fA-F]*", text) else " with non-hex ones")
        )
    key = bytes.fromhex(text.decode("ascii"))
    if not any(key):
        raise ConfigError(f"signing_key_file {path!r}: an all-zero key means 'signing off' to PX4 (a blank key); "
                          "use a random key, or no signing_key_file for no signing")
    return key


def write_key_file(path: str, key: bytes | None = None) -> bytes:
    """Create ``path`` (mode 0600, must not exist) holding ``key`` (random if None) as 64 hex characters.

    Returns the key. Raises OSError if the file exists or cannot be written.
    """
    key = os.urandom(KEY_BYTES) if key is None else key
    if len(key) != KEY_BYTES:
        raise ConfigError(f"key: expected {KEY_BYTES} bytes, got {len(key)}")
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def unix_to_timestamp(unix_s: float) -> int:
    """Signing timestamp [10 us since 2015-01-01 UTC] of a Unix time [s] (0 before 2015)."""
    return min(max(int((unix_s - EPOCH_2015) * 100_000), 0), MAX_TIMESTAMP)


class Signer:
    """Signing state of one MAVLink endpoint: the key, our link id and timestamp, and the peers' streams.

    Thread-safe (the link signs from its sending threads and checks from its reader thread).

    Args:
        key: the 32-byte secret.
        link_id: our link id in outgoing signatures (0..255).
        clock: wall clock [s, Unix time] for outgoing timestamps.
    """

    def __init__(self, key: bytes, link_id: int = 0, clock: Callable[[], float] = time.time) -> None:
        if not isinstance(key, bytes) or len(key) != KEY_BYTES:
            raise ConfigError(f"signing key: expected {KEY_BYTES} bytes")
        if not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ConfigError(f"link_id: must be an int in 0..255, got {link_id!r}")
        self._key = key
        self.link_id = link_id
        self._clock = clock
        self._lock = threading.Lock()
        self.timestamp = unix_to_timestamp(clock())  # the last timestamp used or seen [10 us]
        self._streams: dict[tuple[int, int, int], int] = {}
        self.counts: dict[Verdict, int] = {v: 0 for v in Verdict}

    def __repr__(self) -> str:  # never show the key
        return f"Signer(link_id={self.link_id}, timestamp={self.timestamp})"

    # --- outgoing ------------------------------------------------------------------------------------------------
    def next_timestamp(self) -> int:
        """The timestamp for the next outgoing frame: newer than any used or seen, and at least the wall clock."""
        with self._lock:
            self.timestamp = min(max(self.timestamp + 1, unix_to_timestamp(self._clock())), MAX_TIMESTAMP)
            return self.timestamp

    def signature(self, frame: bytes, timestamp: int | None = None) -> bytes:
        """The 13 signature bytes for ``frame`` (a MAVLink 2 frame with IFLAG_SIGNED set, through its CRC)."""
        ts = self.next_timestamp() if timestamp is None else timestamp
        tail = bytes((self.link_id,)) + _TS.pack(ts)[:6]
        return tail + hashlib.sha256(self._key + frame + tail).digest()[:6]

    def setup_pymavlink(self, mav: Any) -> None:
        """Make a pymavlink ``MAVLink`` object sign what it packs with this key and link id (the caller sets
        ``mav.signing.timestamp = next_timestamp()`` before each pack, so that timestamps stay ours)."""
        mav.signing.secret_key = self._key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = self.link_id
        mav.signing.timestamp = self.timestamp

    # --- incoming ------------------------------------------------------------------------------------------------
    def check(self, msg: Any) -> Verdict:
        """Decide on one parsed pymavlink message (its raw frame is ``msg.get_msgbuf()``); counts the verdict.

        Non-messages (BAD_DATA) are not judged here: the caller drops them anyway.
        """
        verdict = self._check(bytes(msg.get_msgbuf()), msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            self.counts[verdict] += 1
        return verdict

    def _check(self, buf: bytes, msgid: int, sysid: int, compid: int) -> Verdict:
        signed = len(buf) > 10 + SIGNATURE_LEN and buf[0] == 0xFD and buf[2] & IFLAG_SIGNED
        if not signed:
            return Verdict.UNSIGNED_ALLOWED if msgid in UNSIGNED_ALLOWED else Verdict.UNSIGNED
        body, tail = buf[:-SIGNATURE_LEN], buf[-SIGNATURE_LEN:]
        expected = hashlib.sha256(self._key + body + tail[:7]).digest()[:6]
        if expected != tail[7:]:
            # PX4 (C library) gives a frame that fails the signature check the same chance as an unsigned one.
            return Verdict.UNSIGNED_ALLOWED if msgid in UNSIGNED_ALLOWED else Verdict.BAD_SIGNATURE
        ts = _TS.unpack(tail[1:7] + b"\x00\x00")[0]
        key = (tail[0], sysid, compid)
        with self._lock:
            last = self._streams.get(key)
            if last is None:
                if len(self._streams) >= MAX_STREAMS:
                    failed = Verdict.TOO_MANY_STREAMS
                elif ts + NEW_STREAM_WINDOW < self.timestamp:
                    failed = Verdict.REPLAY
                else:
                    failed = None
            else:
                failed = Verdict.REPLAY if ts <= last else None
            if failed is None:
                self._streams[key] = ts
                self.timestamp = max(self.timestamp, ts)
                return Verdict.SIGNED
        # The C library runs the accept-unsigned callback on any failed check (mavlink_helpers.h: the callback is
        # asked whenever mavlink_signature_check() fails), so PX4 takes a replayed HEARTBEAT too; the stream's
        # timestamp is left alone, as there.
        return Verdict.UNSIGNED_ALLOWED if msgid in UNSIGNED_ALLOWED else failed

    def dropped(self) -> int:
        """Frames dropped so far (every verdict but the accepted ones)."""
        with self._lock:
            return sum(n for v, n in self.counts.items() if not v.accepted)


def sign_v2_frame(frame: bytes, signer: Signer) -> bytes:
    """Signed copy of an *unsigned* MAVLink 2 frame: set IFLAG_SIGNED, recompute the CRC, append the signature."""
    if frame[0] != 0xFD:
        raise ValueError("only MAVLink 2 frames can be signed")
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    body = bytearray(frame[:-2])
    body[2] |= IFLAG_SIGNED
    crc = mavlink2.x25crc(bytes(body[1:]))
    crc.accumulate(bytes((mavlink2.mavlink_map[msgid].crc_extra,)))
    signed = bytes(body) + struct.pack("<H", crc.crc)
    return signed + signer.signature(signed)


class Throttle:
    """True for the first event of a cause and then at most once per ``period_s`` (a throttled log).

    Args:
        period_s: shortest time between two True answers for one cause [s].
        clock: monotonic clock [s].
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}

    def __call__(self, cause: str) -> bool:
        now = self._clock()
        last = self._last.get(cause)
        if last is not None and now - last < self.period_s:
            return False
        self._last[cause] = now
        return True
