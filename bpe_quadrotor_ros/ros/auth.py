"""The formation's message tags on ROS messages: seal what a node sends, check what it receives.

Each formation message (``bpe_quadrotor_interfaces``: VehicleState, FormationStart, FormationLand, LockstepAnswer)
has an ``auth`` field. :class:`FormationAuth` fills it on the way out (sender id, counter, tag) and judges it on the
way in, by the pure rules of ``supervision.auth`` over the message serialised with an empty tag. Without a key it
fills the sender id and counter only, and accepts every message (the behaviour of an unsigned flight).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.serialization import serialize_message

from bpe_quadrotor_ros.mavlink.signing import read_key_file
from bpe_quadrotor_ros.supervision.auth import Counter, TagChecker, TagVerdict, formation_key, tag

__all__ = ["FormationAuth", "formation_key_from_file"]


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
            auth.tag = tag(self.key, type(msg).__name__, serialize_message(msg))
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
            body = serialize_message(msg)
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
