"""Seeded generators for the fuzz tests: MAVLink messages with extreme field values, corrupted frames.

Every generator takes a ``numpy.random.Generator``; a fuzz test seeds it from ``BPE_FUZZ_SEED`` (default 0) and
its case number, so a failure names the seed and case that reproduce it (``BPE_FUZZ_SEED=... pytest -k ...``).
Values are the extremes the wire can carry (a float32 field holds NaN, +-inf, +-FLT_MAX, denormals; an integer field
its type's minimum and maximum), because a peer can send nothing else.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

SEED = int(os.environ.get("BPE_FUZZ_SEED", "0"))
FLT_MAX = struct.unpack("<f", struct.pack("<f", 3.4028234663852886e38))[0]
FLOAT_EXTREMES: tuple[float, ...] = (
    math.nan, math.inf, -math.inf, FLT_MAX, -FLT_MAX, 1e-45, -1e-45, 0.0, -0.0, 1.0, -1.0, 0.5, 2.0,
    65535.0, 65536.0, 2.0**31, 2.0**32, -(2.0**31), 1e10, -1e10, 1e30, 21196.0, 2989.0,
)
DOUBLE_EXTREMES: tuple[float, ...] = FLOAT_EXTREMES + (1e300, -1e300, 5e-324)
INT_RANGES: dict[str, tuple[int, int]] = {
    "uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "uint16_t": (0, 0xFFFF), "int16_t": (-0x8000, 0x7FFF),
    "uint32_t": (0, 0xFFFFFFFF), "int32_t": (-0x80000000, 0x7FFFFFFF), "uint64_t": (0, 0xFFFFFFFFFFFFFFFF),
    "int64_t": (-0x8000000000000000, 0x7FFFFFFFFFFFFFFF), "uint8_t_mavlink_version": (0, 0xFF),
}
ALL_TYPES: tuple[type, ...] = tuple(sorted(mavlink2.mavlink_map.values(), key=lambda c: c.id))


def case_rng(test: str, case: int) -> np.random.Generator:
    """The generator of one fuzz case: seeded by ``BPE_FUZZ_SEED``, the test's name and the case number."""
    return np.random.default_rng([SEED, sum(test.encode()), case])


def reproducer(test: str, case: int) -> str:
    """Text naming how to rerun one failing case."""
    return f"fuzz case {test}#{case} (BPE_FUZZ_SEED={SEED})"


def _field_layout(cls: type) -> list[tuple[str, str, int]]:
    """(name, C type, array length or 0) of each field, in the constructor's order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(n, t, lengths[n]) for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def extreme_scalar(rng: np.random.Generator, ctype: str) -> Any:
    """One extreme (or random) value a field of C type ``ctype`` can carry."""
    if ctype == "float":
        return float(FLOAT_EXTREMES[rng.integers(len(FLOAT_EXTREMES))]) if rng.random() < 0.8 else \
            float(np.float32(rng.normal(0.0, 10.0 ** rng.integers(0, 38))))
    if ctype == "double":
        return float(DOUBLE_EXTREMES[rng.integers(len(DOUBLE_EXTREMES))])
    lo, hi = INT_RANGES[ctype]
    pick = rng.integers(6)
    if pick == 0:
        return lo
    if pick == 1:
        return hi
    if pick == 2:
        return 0
    if pick == 3:
        return max(lo, -1) if lo < 0 else min(hi, 1)
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo == 0 else np.int64))


def extreme_field(rng: np.random.Generator, ctype: str, length: int) -> Any:
    """A value of a whole field: scalar, array, or char[] (random bytes, maybe unterminated, maybe non-ASCII)."""
    if ctype == "char":
        n = int(rng.integers(0, max(length, 1) + 1))
        if rng.random() < 0.5:
            return bytes(rng.integers(0, 256, n).astype(np.uint8))
        return bytes(rng.integers(32, 127, n).astype(np.uint8))
    if length:
        return [extreme_scalar(rng, ctype) for _ in range(length)]
    return extreme_scalar(rng, ctype)


def extreme_message(rng: np.random.Generator, cls: type, **fixed: Any) -> Any:
    """A message of type ``cls`` with every field extreme or random, except the ``fixed`` ones."""
    values = [fixed[n] if n in fixed else extreme_field(rng, t, ln) for n, t, ln in _field_layout(cls)]
    return cls(*values)


def frame(msg: Any, src: tuple[int, int], seq: int = 0, mavlink1: bool = False) -> bytes:
    """The wire bytes of ``msg`` sent by system/component ``src`` (MAVLink 2, or 1 where the id fits)."""
    mav = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq
    if mavlink1 and msg.get_msgId() < 256:
        mav.WIRE_PROTOCOL_VERSION = "1.0"
        return bytes(msg.pack(mav, force_mavlink1=True))
    return bytes(msg.pack(mav))


def corrupt(rng: np.random.Generator, data: bytes, other: bytes = b"") -> bytes:
    """One mutation of a valid frame: bit flips, truncation, a changed length / id / flag byte, junk around it,
    a signature claimed but absent or random, or a splice with ``other``."""
    b = bytearray(data)
    kind = int(rng.integers(9))
    if kind == 0 and b:  # flip 1-4 bits anywhere
        for _ in range(int(rng.integers(1, 5))):
            i = int(rng.integers(len(b)))
            b[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # truncated
        b = b[: int(rng.integers(0, max(len(b), 1)))]
    elif kind == 2 and len(b) > 1:  # payload length byte lies
        b[1] = int(rng.integers(256))
    elif kind == 3 and len(b) > 9 and b[0] == 0xFD:  # another message id, same payload (CRC then fails)
        b[7:10] = bytes(rng.integers(0, 256, 3).astype(np.uint8))
    elif kind == 4 and len(b) > 2 and b[0] == 0xFD:  # incompat flags: "signed" (13-byte signature) or unknown bits
        b[2] = int(rng.choice([0x01, 0x02, 0x80, 0xFF]))
        if rng.random() < 0.5:
            b += bytes(rng.integers(0, 256, 13).astype(np.uint8))
    elif kind == 5:  # junk before and after
        b = bytearray(rng.integers(0, 256, int(rng.integers(1, 20))).astype(np.uint8)) + b + bytearray(
            rng.integers(0, 256, int(rng.integers(0, 20))).astype(np.uint8))
    elif kind == 6:  # a stray magic byte announcing a long frame, then the frame
        b = bytearray([0xFD, 0xFF, 0, 0, 0, 1, 1, 0, 0, 0]) + b
    elif kind == 7 and other:  # two frames spliced
        cut = int(rng.integers(len(b) + 1))
        b = b[:cut] + bytearray(other[int(rng.integers(len(other) + 1)):])
    else:  # payload zero-extended beyond its length (trailing-zero truncation undone wrongly)
        b += bytes(int(rng.integers(1, 40)))
    return bytes(b)


def random_bytes(rng: np.random.Generator, max_len: int = 300) -> bytes:
    """Random datagram, sometimes starting with a MAVLink magic byte."""
    data = bytearray(rng.integers(0, 256, int(rng.integers(0, max_len + 1))).astype(np.uint8))
    if data and rng.random() < 0.5:
        data[0] = 0xFD if rng.random() < 0.7 else 0xFE
    return bytes(data)


def pick(rng: np.random.Generator, seq: Sequence[Any]) -> Any:
    """A random element of ``seq``."""
    return seq[int(rng.integers(len(seq)))]


def cases(n: int) -> Iterator[int]:
    """The case numbers of a test of ``n`` cases (``BPE_FUZZ_CASES`` scales every test, e.g. 10 for a long run)."""
    scale = float(os.environ.get("BPE_FUZZ_SCALE", "1"))
    return iter(range(max(1, round(n * scale))))


Check = Callable[[], None]
