"""The pre-compiled hot MAVLink messages (mavlink/codec.py HOT) against pymavlink, on random field values.

What is checked: for every hot message and many random field values (signed and unsigned extremes, zeros that MAVLink
2 cuts from the payload's end, NaN and infinities, float32 rounding), the frame is byte for byte pymavlink's, signed
and unsigned; parsing it gives pymavlink's message (type, fields, header, raw bytes); a datagram of several frames
parses whole; anything the fast parser does not take (another message, MAVLink 1, a bad CRC, junk, a cut frame) is
left to pymavlink, so its handling is pymavlink's.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bpe_quadrotor_ros.mavlink import codec
from bpe_quadrotor_ros.mavlink.codec import HOT, MavlinkCodec, parse_datagram, parse_hot
from bpe_quadrotor_ros.mavlink.signing import Signer

pytestmark = pytest.mark.unit

CASES = 300  # per message
KEY = bytes(range(1, 33))

_INT_RANGE = {
    "int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, (1 << 8) - 1),
    "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
    "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
    "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1),
}
_SPECIAL_FLOATS = (0.0, -0.0, math.nan, math.inf, -math.inf, 3.4028234e38, -3.4028234e38, 1e-45, 1.0)


def _value(rng: np.random.Generator, ftype: str, zero: bool) -> float | int:
    if zero:
        return 0.0 if ftype in ("float", "double") else 0
    if ftype in ("float", "double"):
        r = rng.random()
        if r < 0.25:
            return float(_SPECIAL_FLOATS[rng.integers(len(_SPECIAL_FLOATS))])
        return float(rng.normal(0.0, 10.0 ** rng.integers(-3, 6)))
    lo, hi = _INT_RANGE[ftype]
    r = rng.random()
    if r < 0.3:
        return lo if rng.random() < 0.5 else hi
    return int(lo + int(rng.integers(0, 1 << 62)) % (hi - lo + 1))


def _fields(rng: np.random.Generator, cls: type) -> list[object]:
    """Random fields in declaration order; the trailing ones zero in a third of the cases (MAVLink 2 cuts them)."""
    n = len(cls.fieldnames)
    cut = int(rng.integers(0, n + 1)) if rng.random() < 0.33 else n
    wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    out: list[object] = []
    for k, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        zero = k >= cut
        length = wire_len[name]
        out.append([_value(rng, ftype, zero) for _ in range(length)] if length else _value(rng, ftype, zero))
    return out


def _same(a: object, b: object) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b) or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


def _pymavlink_frame(cls: type, fields: list[object], seq: int, sysid: int, compid: int,
                     timestamp: int | None) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if timestamp is not None:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 7
        mav.signing.timestamp = timestamp
    return bytes(cls(*fields).pack(mav))


def _check_parsed(mine: object, ref: object) -> None:
    assert mine.get_type() == ref.get_type()
    for name in ref.fieldnames:
        assert _same(getattr(mine, name), getattr(ref, name)), name
    assert bytes(mine.get_msgbuf()) == bytes(ref.get_msgbuf())
    assert mine.get_header().__dict__ == ref.get_header().__dict__
    assert (mine.get_seq(), mine.get_srcSystem(), mine.get_srcComponent()) == (
        ref.get_seq(), ref.get_srcSystem(), ref.get_srcComponent())
    assert mine.get_crc() == ref.get_crc() and bytes(mine.get_payload()) == bytes(ref.get_payload())
    assert mine.get_signed() == ref.get_signed()


@pytest.mark.parametrize("name", sorted(HOT))
def test_frames_and_parses_like_pymavlink(name: str, rng: np.random.Generator) -> None:
    hot = HOT[name]
    cls = hot.cls
    for case in range(CASES):
        fields = _fields(rng, cls)
        seq, sysid, compid = (int(x) for x in rng.integers(0, 256, 3))
        signed = case % 3 == 0
        ts = int(rng.integers(0, 1 << 48)) if signed else None
        signer = Signer(KEY, link_id=7, clock=lambda: 0.0) if signed else None
        if signer is not None:
            signer.timestamp = ts - 1  # its next timestamp is ts
        try:
            ref = _pymavlink_frame(cls, fields, seq, sysid, compid, ts)
        except struct.error:
            with pytest.raises(struct.error):
                hot.frame(fields, seq, sysid, compid, signer)
            continue
        mine = hot.frame(fields, seq, sysid, compid, signer)
        assert mine == ref, f"{name} case {case}: {fields}"
        parsed = parse_hot(mine)
        assert parsed is not None and len(parsed) == 1
        reference = codec.new_parser().parse_buffer(mine)
        assert reference is not None and len(reference) == 1
        _check_parsed(parsed[0], reference[0])


def test_a_datagram_of_several_frames(rng: np.random.Generator) -> None:
    frames = [HOT[n].frame(_fields(rng, HOT[n].cls), k, 1, 1) for k, n in enumerate(sorted(HOT))]
    data = b"".join(frames)
    mine = parse_hot(data)
    ref = codec.new_parser().parse_buffer(data)
    assert mine is not None and len(mine) == len(ref) == len(frames)
    for a, b in zip(mine, ref, strict=True):
        _check_parsed(a, b)
    assert [m.get_type() for m in parse_datagram(data)] == [m.get_type() for m in ref]


def test_what_the_fast_parser_leaves_to_pymavlink(rng: np.random.Generator) -> None:
    good = HOT["ATTITUDE"].frame(_fields(rng, HOT["ATTITUDE"].cls), 1, 1, 1)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    text = bytes(mav.statustext_encode(6, b"hello").pack(mav))
    mav1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    bad_crc = good[:-1] + bytes(((good[-1] + 1) % 256,))
    for data in (text, good + text, bad_crc, good[:-3], b"\x00" + good, good + b"\x01", b"", b"\xfd"):
        if data:
            assert parse_hot(data) is None, data
        ref = codec.new_parser().parse_buffer(data) or []
        assert [m.get_type() for m in parse_datagram(data)] == [m.get_type() for m in ref]
    assert parse_hot(b"") == []


@pytest.mark.parametrize("signed", [False, True])
def test_the_codec_sends_what_pymavlink_sends(signed: bool) -> None:
    """The link's encoders (hot path) against the same message packed by pymavlink, unsigned and signed."""
    mine = MavlinkCodec(3, 191, Signer(KEY, 2, clock=lambda: 1.7e9) if signed else None)
    ref_mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=191)
    ref_signer = Signer(KEY, 2, clock=lambda: 1.7e9)
    if signed:
        ref_signer.setup_pymavlink(ref_mav)

    def ref(msg: object) -> bytes:
        if signed:
            ref_mav.signing.timestamp = ref_signer.next_timestamp()
        out = bytes(msg.pack(ref_mav))
        ref_mav.seq = (ref_mav.seq + 1) % 256
        return out

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert mine.heartbeat() == ref(ref_mav.heartbeat_encode(18, 8, 0, 0, 4, 3))
    assert mine.rates_thrust(123456, 1, 1, np.array([0.1, -0.2, 0.3]), 0.55) == ref(
        ref_mav.set_attitude_target_encode(123456, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.3, 0.55))
    assert mine.timesync_request(99) == ref(ref_mav.timesync_encode(0, 99))
    assert mine.command_long(1, 1, 400, 300, (1.0,)) == ref(
        ref_mav.command_long_encode(1, 1, 400, 300 & 0xFF, 1.0, *[math.nan] * 6))
    q = [float(x) for x in codec.rotmat_to_quat_wxyz(R)]
    v_body = R.T @ np.array([0.5, 0.0, 0.0])
    cov = [math.nan] + [0.0] * 20
    assert mine.odometry(5, np.array([1.0, 2.0, -3.0]), R, np.array([0.5, 0.0, 0.0])) == ref(
        ref_mav.odometry_encode(5, 1, 12, 1.0, 2.0, -3.0, q, *(float(x) for x in v_body), math.nan, math.nan,
                                math.nan, cov, cov, 0, 6, 0))
    assert mine.vision_position_estimate(5, np.array([1.0, 2.0, -3.0]), R) == ref(
        ref_mav.vision_position_estimate_encode(5, 1.0, 2.0, -3.0, *codec.euler_zyx(R), [math.nan] + [0.0] * 20))
