"""The formation's message tags on ROS messages: seal what a node sends, check what it receives.

Each formation message (``bpe_quadrotor_interfaces``: VehicleState, FormationStart, FormationLand, LockstepAnswer)
has an ``auth`` field. :class:`FormationAuth` fills it on the way out (sender id, counter, tag) and judges it on the
way in, by the pure rules of ``supervision.auth`` over the message's canonical bytes with an empty tag
(:func:`canonical`). Without a key it fills the sender id and counter only, and accepts every message (the
behaviour of an unsigned flight).

Not the CDR serialisation: rclpy leaves its padding bytes uninitialised, so the same message serialises to
different bytes on the sender and on a receiver that serialises it again. :func:`canonical` walks the fields in
their declared order instead: each value tagged by its kind, numbers at full width, strings and sequences with
their length, so no two different messages of a type have the same bytes.
"""

from __future__ import annotations

import array
import struct
import time
from collections.abc import Callable
from typing import Any

from bpe_quadrotor_ros.mavlink.signing import read_key_file
from bpe_quadrotor_ros.supervision.auth import Counter, TagChecker, TagVerdict, formation_key, tag

__all__ = ["FormationAuth", "canonical", "formation_key_from_file"]

_DOUBLE = struct.Struct("<d")
_LEN = struct.Struct("<I")


def canonical(msg: Any) -> bytes:
    """The canonical bytes of a ROS message (generated rosidl class): every field in declared order, each value
    prefixed by its kind; strings UTF-8 and sequences with their length; floats as IEEE doubles."""
    out: list[bytes] = []
    _encode(msg, out)
    return b"".join(out)


_FIELDS: dict[type, tuple[str, ...]] = {}


def _encode(value: Any, out: list[bytes]) -> None:
    cls = type(value)
    names = _FIELDS.get(cls)
    if names is None and hasattr(cls, "get_fields_and_field_types"):
        names = _FIELDS[cls] = tuple(cls.get_fields_and_field_types())
    if names is not None:
        out.append(b"{")
        for name in names:
            _encode(getattr(value, name), out)
        out.append(b"}")
    elif isinstance(value, bool):
        out.append(b"?\x01" if value else b"?\x00")
    elif isinstance(value, int):
        text = str(value).encode()
        out += [b"i", _LEN.pack(len(text)), text]
    elif isinstance(value, float):
        out += [b"d", _DOUBLE.pack(value)]
    elif isinstance(value, str):
        data = value.encode("utf-8", "surrogatepass")
        out += [b"s", _LEN.pack(len(data)), data]
    elif isinstance(value, (bytes, bytearray)):
        out += [b"b", _LEN.pack(len(value)), bytes(value)]
    elif isinstance(value, array.array):
        data = value.tobytes() if value.typecode != "d" else b"".join(_DOUBLE.pack(v) for v in value)
        out += [b"a", value.typecode.encode(), _LEN.pack(len(value)), data]
    else:  # a list of strings or messages (rclpy gives sequences of numbers as array.array)
        items = list(value)
        out += [b"[", _LEN.pack(len(items))]
        for item in items:
            _encode(item, out)


def formation_key_from_file(path: str) -> bytes | None:
    """The formation key derived from the MAVLink signing key file at ``path`` ('' -> None: no tags).

    Raises:
        ConfigError: as ``mavlink.signing.read_key_file``.
    """
    return formation_key(read_key_file(path)) if path else None


class FormationAuth:
    """One sender's sealing and one receiver's checking.

    Args:
        key: the formation key (``supervision.auth.formation_key``), or None: no tags, everything accepted.
        sender_id: this sender's id (a vehicle id; 0 for the flight tool).
        wall_ns: the wall clock [ns since 1970] (the counters' origin and the new-sender window).
    """

    def __init__(self, key: bytes | None, sender_id: int, wall_ns: Callable[[], int] = time.time_ns) -> None:
        self.key = key
        self.sender_id = int(sender_id)
        self._wall_ns = wall_ns
        self._counters: dict[str, Counter] = {}
        self.checker = TagChecker(key) if key is not None else None

    @classmethod
    def from_signing_key(cls, signing_key: bytes | None, sender_id: int) -> FormationAuth:
        """Keyed from the flight's 32-byte MAVLink signing key (None: no tags)."""
        return cls(formation_key(signing_key) if signing_key is not None else None, sender_id)

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def seal(self, msg: Any, topic: str) -> Any:
        """Fill ``msg.auth`` (sender id, the topic's next counter, the tag with a key) and return ``msg``."""
        auth = msg.auth
        auth.sender_id = self.sender_id
        auth.counter = self._counters.setdefault(topic, Counter()).next(self._wall_ns())
        auth.tag = b""
        if self.key is not None:
            auth.tag = tag(self.key, type(msg).__name__, canonical(msg))
        return msg

    def check(self, msg: Any, topic: str, allowed: frozenset[int] | None = None) -> TagVerdict:
        """Judge a received ``msg`` on ``topic`` (``allowed``: sender ids allowed there; None: any). Always OK
        without a key."""
        if self.checker is None:
            return TagVerdict.OK
        auth = msg.auth
        got = bytes(auth.tag)
        auth.tag = b""
        try:
            body = canonical(msg)
        finally:
            auth.tag = got
        return self.checker.check(topic, type(msg).__name__, int(auth.sender_id), int(auth.counter), got, body,
                                  self._wall_ns(), allowed)

    def refused(self) -> dict[str, int]:
        """``"topic: cause"`` -> messages refused so far (empty without a key)."""
        if self.checker is None:
            return {}
        return {f"{topic}: {verdict.value}": n for (topic, verdict), n in sorted(
            self.checker.refused.items(), key=lambda item: (item[0][0], item[0][1].value))}
