"""The per-tick control terms message (``/vehicle{k}/control/terms``, bpe_quadrotor_interfaces/ControlTerms).

The scalar fields are :data:`ros.formation_msgs.TERMS_FIELDS`, in the message's order, then the neighbour ids and
one NED bearing per neighbour, in the order of the agent's neighbour list. :class:`TermsBuilder` fills values by
name and serialises them straight to CDR (``Publisher.publish(bytes)``): a tick converts no message through rclpy.
"""

from __future__ import annotations

import array
import math
import struct
import sys
from collections.abc import Iterable, Sequence
from typing import Any

from bpe_quadrotor_ros.ros.formation_msgs import (
    BOOL_TERMS,
    INT_TERMS,
    TERMS_FIELDS,
    terms_labels,
    terms_message,
)

__all__ = ["TERMS_FIELDS", "TermsBuilder", "terms_labels"]

# XCDR1 little-endian layout of ControlTerms' scalar part, offsets from the payload start (natural alignment):
# t, t_formation; phase, stream; pad to 24; u_b, u_c, u, omega (12), thrust; the 4 saturation flags; pad to 136;
# min_distance; e_p, e_v; tick_lateness_s; late; pad to 208; late_ticks; tick_period_s and the two pose ages.
_SCALARS = struct.Struct("<ddBB6x13d????4xd6dd?7xQ3d")
_ENCAPSULATION_LE = b"\x00\x01\x00\x00"


class TermsBuilder:
    """Values by field name -> one ControlTerms per tick. Unset fields are NaN (flags False).

    Args:
        neighbours: the agent's neighbour ids, in the order of its neighbour list.
    """

    def __init__(self, neighbours: Sequence[int]) -> None:
        self.neighbours = tuple(int(j) for j in neighbours)
        self.labels = terms_labels(self.neighbours)
        self._index = {name: k for k, name in enumerate(self.labels)}
        self._nan = array.array("d", [math.nan]) * len(self.labels)
        self.values = array.array("d", self._nan)
        n = len(self.neighbours)
        self._ns = len(TERMS_FIELDS)
        self._flags = tuple(k for k, name in enumerate(TERMS_FIELDS) if name in BOOL_TERMS)
        self._ints = tuple(k for k, name in enumerate(TERMS_FIELDS) if name in INT_TERMS)
        # The sequences after the scalars (offset 240, 4-aligned): count + uint16 ids, then per axis a count
        # (4-aligned) and the doubles (8-aligned).
        off = _SCALARS.size + 4 + 2 * n
        tail = struct.pack(f"<I{n}H", n, *self.neighbours)
        self._axes: list[tuple[bytes, int]] = []
        for _ in range(3):
            pad4 = -off % 4
            off += pad4 + 4
            pad8 = -off % 8  # fastcdr aligns an empty sequence of doubles too
            off += pad8
            self._axes.append((b"\x00" * pad4 + struct.pack("<I", n) + b"\x00" * pad8, off))
            off += 8 * n
        self._ids = tail
        self._native = sys.byteorder == "little"

    def reset(self) -> None:
        """Every field back to NaN (start of a tick)."""
        self.values[:] = self._nan

    def set(self, name: str, value: float) -> None:
        """One field (KeyError for a name not in the layout)."""
        self.values[self._index[name]] = value

    def set3(self, prefix: str, vec: Iterable[float]) -> None:
        """``prefix_x``, ``prefix_y``, ``prefix_z`` from a 3-vector."""
        k = self._index[prefix + "_x"]
        x, y, z = vec
        self.values[k], self.values[k + 1], self.values[k + 2] = x, y, z

    def _scalars(self) -> list[Any]:
        v: list[Any] = list(self.values[: self._ns])
        for k in self._flags:
            v[k] = v[k] == 1.0
        for k in self._ints:
            v[k] = int(v[k]) if math.isfinite(v[k]) else 0
        return v

    def message(self) -> Any:
        """The message of the current values."""
        values = dict(zip(TERMS_FIELDS, self.values[: self._ns], strict=True))
        g = self.values[self._ns:]
        return terms_message(values, self.neighbours, [g[3 * i:3 * i + 3] for i in range(len(self.neighbours))])

    def serialized(self) -> bytes:
        """:meth:`message` serialised (CDR, for ``Publisher.publish(bytes)``), packed from the values."""
        if not self._native:  # pragma: no cover - big-endian hosts: rclpy's own serialiser
            from rclpy.serialization import serialize_message

            return bytes(serialize_message(self.message()))
        g = self.values[self._ns:]
        parts = [_ENCAPSULATION_LE, _SCALARS.pack(*self._scalars()), self._ids]
        for axis, (head, _) in enumerate(self._axes):
            parts.append(head)
            parts.append(g[axis::3].tobytes())
        return b"".join(parts)
