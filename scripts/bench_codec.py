#!/usr/bin/env python3
"""Per-call cost of the hot paths, in-process: MAVLink framing and parsing (pre-compiled layouts against
pymavlink), and the followers' law (one batched call against one call per follower).

MAVLink: per message of ``mavlink/codec.py``'s ``HOT`` table that the streams use most, the CPU time of framing one
message (pymavlink's ``<name>_encode(...).pack(mav)``, then the pre-compiled layout) and of parsing one datagram
(pymavlink's parser, then ``parse_hot``). Law: ``control.law.follower_command`` once per follower against
``follower_commands`` of all of them, for formations of several sizes (random rows of two neighbours at distances
beyond the collision term's reach, the flight's common case). CPU time (``time.process_time``), best of
``--repeat`` rounds, so that a loaded machine reads close to an idle one.

    python scripts/bench_codec.py [--n 20000] [--repeat 5] [--sizes 3 12 24 48 96] [--write-docs [PATH]]

``--write-docs`` writes both tables into their section of docs/measurements.md (``hot_path_cost``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx  # noqa: E402
from bpe_quadrotor_ros.control.law import FollowerInputs, follower_command, follower_commands  # noqa: E402
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits  # noqa: E402
from bpe_quadrotor_ros.mavlink.codec import HOT, new_parser, parse_hot  # noqa: E402

# name -> fields in declaration order (typical values of the streams)
MESSAGES: dict[str, tuple[object, ...]] = {
    "SET_ATTITUDE_TARGET": (123456, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.05, 0.52),
    "ATTITUDE": (123456, 0.01, -0.02, 1.2, 0.1, 0.2, 0.3),
    "ATTITUDE_QUATERNION": (123456, 0.99, 0.01, 0.02, 0.1, 0.1, 0.2, 0.3, [0.0] * 4),
    "LOCAL_POSITION_NED": (123456, 1.0, 2.0, -1.5, 0.1, 0.2, 0.0),
    "ODOMETRY": (123456789, 1, 12, 1.0, 2.0, -1.5, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.0, math.nan, math.nan,
                 math.nan, [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, 6, 0),
    "HEARTBEAT": (2, 12, 157, 393216, 4, 3),
}


def cpu_us(fn: Callable[[], object], n: int, repeat: int) -> float:
    """Best-of-``repeat`` CPU time of one call [us]."""
    best = math.inf
    for _ in range(repeat):
        t = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, (time.process_time() - t) / n)
    return best * 1e6


def codec_rows(n: int, repeat: int) -> list[tuple[str, float, float, float, float]]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rows = []
    for name, fields in MESSAGES.items():
        hot = HOT[name]
        encode = getattr(mav, f"{name.lower()}_encode")
        frame = hot.frame(fields, 7, 1, 1)
        assert bytes(encode(*fields).pack(mav)) == hot.frame(fields, mav.seq, 1, 1)
        rows.append((name,
                     cpu_us(lambda e=encode, f=fields: e(*f).pack(mav), n, repeat),  # type: ignore[misc]
                     cpu_us(lambda h=hot, f=fields: h.frame(f, 7, 1, 1), n, repeat),  # type: ignore[misc]
                     cpu_us(lambda b=frame: new_parser().parse_buffer(b), n, repeat),  # type: ignore[misc]
                     cpu_us(lambda b=frame: parse_hot(b), n, repeat)))  # type: ignore[misc]
    return rows


def law_rows(sizes: list[int], repeat: int) -> list[tuple[int, float, float]]:
    rng = np.random.default_rng(0)
    gains, collision, limits = Gains(kp=5.5, kd=5.2, n=5.0, ko=0.4, k_yaw=1.0), CollisionParams(), Limits()
    out = []
    for size in sizes:
        rows = []
        for _ in range(size):
            g = rng.normal(size=(2, 3))
            g /= np.linalg.norm(g, axis=1, keepdims=True)
            rows.append(FollowerInputs(g, 0.3 * rng.normal(size=(2, 3)), rng.uniform(1.0, 3.0, 2),
                                       rotmat_from_euler_zyx(*rng.uniform(-0.2, 0.2, 3)), rng.normal(size=(2, 3)),
                                       0.3 * rng.normal(size=(2, 3)), 0.2 * rng.normal(size=3),
                                       0.2 * rng.normal(size=3), gains, 0.41, collision, limits, 0.0))
        calls = max(20, 4000 // size)
        one = cpu_us(lambda r=rows: [follower_command(*x) for x in r], calls, repeat)  # type: ignore[misc]
        batch = cpu_us(lambda r=rows: follower_commands(r), calls, repeat)  # type: ignore[misc]
        out.append((size, one, batch))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n", 1)[0])
    ap.add_argument("--n", type=int, default=20000, help="calls per round (MAVLink)")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (the best counts)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 12, 24, 48, 96], help="followers (law)")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    metavar="PATH", help="write the tables into their section of docs/measurements.md (or PATH)")
    args = ap.parse_args()
    codec = codec_rows(args.n, args.repeat)
    law = law_rows(args.sizes, args.repeat)
    md = ["| message | frame: pymavlink [us] | frame: layout [us] | parse: pymavlink [us] | parse: layout [us] |",
          "|---|---|---|---|---|"]
    print(f"{'message':<22} {'frame pymavlink':>16} {'frame layout':>13} {'parse pymavlink':>16} {'parse layout':>13}")
    for name, a, b, c, d in codec:
        print(f"{name:<22} {a:13.1f} us {b:10.1f} us {c:13.1f} us {d:10.1f} us")
        md.append(f"| {name} | {a:.1f} | {b:.1f} | {c:.1f} | {d:.1f} |")
    md += ["", "| followers | one call each [us] | one batched call [us] | per follower, one call / batched [us] |",
           "|---|---|---|---|"]
    print(f"\n{'followers':>9} {'one call each':>14} {'batched':>10} {'per follower':>20}")
    for size, one, batch in law:
        print(f"{size:9d} {one:11.0f} us {batch:7.0f} us {one / size:10.1f} / {batch / size:.1f} us")
        md.append(f"| {size} | {one:.0f} | {batch:.0f} | {one / size:.1f} / {batch / size:.1f} |")
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "hot_path_cost", "\n".join(md), command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
