"""Authentication of the messages the formation sends to itself (pure: bytes in, verdicts out; no ROS, no clock).

With a key, every formation message (start, land-all, vehicle states, lockstep answers) carries an ``Auth`` field
(``bpe_quadrotor_interfaces/msg/Auth``): the sender's id, a counter and a tag. The tag is HMAC-SHA256 over the
message's type name and its serialisation with an empty tag, so it covers the content, the sender id and the
counter (``ros.auth`` does the serialising). A receiver accepts a message when (:meth:`TagChecker.check`):

* it has a tag, and the tag matches the key (else MISSING or BAD_TAG);
* its counter is above the last one accepted from that sender on that topic (else REPLAY); a sender seen for the
  first time on a topic is accepted only if its counter is at most :data:`NEW_STREAM_WINDOW_NS` behind the
  receiver's wall clock (a recording of an earlier flight cannot be replayed into a fresh receiver).

Counters start at the sender's wall clock [ns since 1970] and never go backwards (:class:`Counter`), as MAVLink 2
signing timestamps do, so a restarted sender is not mistaken for a replay. The check verifies the tag before it
looks at the counter: a forged message with a huge counter cannot lock a real sender out.

The formation key is derived from the flight's MAVLink signing key with a domain-separation label
(:func:`formation_key`): a tag is never a MAVLink signature and the other way round. The key never goes into a
message. What this protects and what it does not: docs/security.md.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
from dataclasses import dataclass, field

__all__ = [
    "FORMATION_KEY_LABEL", "MAX_STREAMS", "NEW_STREAM_WINDOW_NS", "TAG_BYTES", "Counter", "TagChecker", "TagVerdict",
    "formation_key", "tag",
]

FORMATION_KEY_LABEL = b"bpe_quadrotor_ros formation messages v1"
TAG_BYTES = 32  # HMAC-SHA256, untruncated
NEW_STREAM_WINDOW_NS = 60 * 10**9  # a sender first seen may be up to one minute behind the receiver's wall clock
MAX_STREAMS = 1024  # (topic, sender) pairs tracked; more are refused (a flood of forged senders cannot grow memory)


def formation_key(signing_key: bytes) -> bytes:
    """The key of the formation's message tags, derived from the 32-byte MAVLink signing key [32 bytes]."""
    return hmac.new(signing_key, FORMATION_KEY_LABEL, hashlib.sha256).digest()


def tag(key: bytes, type_name: str, body: bytes) -> bytes:
    """The tag of one message: HMAC-SHA256(key, type name + NUL + body) [32 bytes].

    Args:
        type_name: the message type (``VehicleState``, ...): a tag of one type never passes for another.
        body: the message serialised with an empty tag (its sender id and counter included).
    """
    return hmac.new(key, type_name.encode() + b"\x00" + body, hashlib.sha256).digest()


class TagVerdict(enum.Enum):
    """What the check decided for one message."""

    OK = "ok"
    MISSING = "no tag"
    BAD_TAG = "bad tag"
    REPLAY = "replayed or old counter"
    WRONG_SENDER = "sender not allowed on this topic"
    TOO_MANY_STREAMS = "too many senders"

    @property
    def accepted(self) -> bool:
        return self is TagVerdict.OK


class Counter:
    """A sender's counter: the larger of the wall clock [ns] and the last value plus one."""

    def __init__(self) -> None:
        self._last = 0

    def next(self, wall_ns: int) -> int:
        """The next counter at wall time ``wall_ns`` [ns since 1970]."""
        self._last = max(int(wall_ns), self._last + 1)
        return self._last


@dataclass
class TagChecker:
    """The receiving side: verifies tags and counters, and counts what it refused.

    Args:
        key: the formation key (:func:`formation_key`).

    Attributes:
        refused: (topic, verdict) -> messages refused so far.
    """

    key: bytes
    refused: dict[tuple[str, TagVerdict], int] = field(default_factory=dict)
    _last: dict[tuple[str, int], int] = field(default_factory=dict)

    def check(self, topic: str, type_name: str, sender: int, counter: int, got: bytes, body: bytes,
              wall_ns: int, allowed: frozenset[int] | None = None) -> TagVerdict:
        """Judge one message received on ``topic`` at wall time ``wall_ns`` [ns since 1970].

        Args:
            sender, counter, got: the message's ``auth`` fields (``got``: its tag).
            body: the message serialised with an empty tag.
            allowed: sender ids allowed on this topic (None: any).
        """
        verdict = self._judge(topic, type_name, sender, counter, got, body, wall_ns, allowed)
        if not verdict.accepted:
            self.refused[(topic, verdict)] = self.refused.get((topic, verdict), 0) + 1
        return verdict

    def _judge(self, topic: str, type_name: str, sender: int, counter: int, got: bytes, body: bytes,
               wall_ns: int, allowed: frozenset[int] | None) -> TagVerdict:
        if not got:
            return TagVerdict.MISSING
        if len(got) != TAG_BYTES or not hmac.compare_digest(got, tag(self.key, type_name, body)):
            return TagVerdict.BAD_TAG
        if allowed is not None and sender not in allowed:
            return TagVerdict.WRONG_SENDER
        stream = (topic, int(sender))
        last = self._last.get(stream)
        if last is None:
            if counter < wall_ns - NEW_STREAM_WINDOW_NS:
                return TagVerdict.REPLAY
            if len(self._last) >= MAX_STREAMS:
                return TagVerdict.TOO_MANY_STREAMS
        elif counter <= last:
            return TagVerdict.REPLAY
        self._last[stream] = int(counter)
        return TagVerdict.OK

    def total_refused(self) -> int:
        """Messages refused so far, every topic and cause."""
        return sum(self.refused.values())
