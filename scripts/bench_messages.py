#!/usr/bin/env python3
"""Cost per message of the state and terms topics: the typed messages against the JSON and Float64MultiArray they
replace, and the cost of the formation tags. Median over ``--n`` repetitions, in microseconds, in-process (no DDS).

- state, publish side: the typed VehicleState built from the node's fields and serialised (rclpy's conversion), or
  the same fields as JSON in a std_msgs/String, serialised; with a key also sealed (HMAC-SHA256 over the canonical
  bytes, ``ros.auth``);
- state, receive side: deserialise and read (``health.parse_state``, or ``json.loads`` + the same reading); with a
  key also the tag check;
- terms, publish side: ``TermsBuilder.serialized()`` (packed straight to CDR), against the Float64MultiArray
  builder it replaces (label-carrying layout, values appended) and rclpy's own serialisation of the message;
- terms, receive side (the flight report): deserialise and turn into ``name -> value``.

    python scripts/bench_messages.py [--n 20000] [--write-docs [PATH]]

``--write-docs`` writes the table into its section of docs/measurements.md (``message_cost``).
"""

from __future__ import annotations

import argparse
import array
import json
import math
import statistics
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpe_quadrotor_interfaces.msg import ControlTerms, VehicleState  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

from bpe_quadrotor_ros.nodes.terms import TermsBuilder, terms_labels  # noqa: E402
from bpe_quadrotor_ros.ros.auth import FormationAuth  # noqa: E402
from bpe_quadrotor_ros.ros.formation_msgs import state_message, terms_dict  # noqa: E402
from bpe_quadrotor_ros.supervision.auth import formation_key  # noqa: E402
from bpe_quadrotor_ros.supervision.health import parse_state  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NEIGHBOURS = (1, 2)  # follower 3 of paper_flight
FIELDS: dict[str, Any] = {
    "vid": 3, "role": "follower", "t": 123.456, "phase": "FORMATION", "ready": True, "faults": (),
    "failures": (), "link_alive": True, "armed": True, "mode": "OFFBOARD", "t0": 20.0, "finished": False,
    "success": False, "ticks": 4100, "late_ticks": 3, "rejected": {},
}


def timed(fn: Callable[[], object], n: int) -> float:
    """Median [us] of ``fn`` over ``n`` calls, in 20 batches (after a warm-up)."""
    for _ in range(min(n, 500)):
        fn()
    batch = max(1, n // 20)
    out = []
    for _ in range(20):
        t = time.perf_counter()
        for _ in range(batch):
            fn()
        out.append((time.perf_counter() - t) / batch * 1e6)
    return statistics.median(out)


def json_state() -> dict[str, Any]:
    f = FIELDS
    return {"id": f["vid"], "role": f["role"], "t": round(f["t"], 3), "phase": f["phase"], "ready": f["ready"],
            "healthy": True, "faults": [], "failures": [], "link_alive": True, "armed": True, "mode": f["mode"],
            "t0": f["t0"], "finished": False, "success": False, "ticks": f["ticks"], "late_ticks": f["late_ticks"],
            "rejected_samples": {}}


class OldTerms:
    """The Float64MultiArray terms builder this project used before the typed message (label-carrying layout, the
    layout's bytes built once, the values appended)."""

    def __init__(self) -> None:
        self.labels = terms_labels(NEIGHBOURS)
        self.values = array.array("d", [math.nan]) * len(self.labels)
        n = len(self.labels)
        text = ",".join(self.labels).encode() + b"\x00"
        head = struct.pack("<I", 1) + struct.pack("<I", len(text)) + text
        head += b"\x00" * (-len(head) % 4)
        head += struct.pack("<IIII", n, n, 0, n)
        head += b"\x00" * (-len(head) % 8)
        self.head = b"\x00\x01\x00\x00" + head

    def serialized(self) -> bytes:
        return self.head + self.values.tobytes()

    def message(self) -> Float64MultiArray:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=",".join(self.labels), size=len(self.labels),
                                              stride=len(self.labels))]
        msg.data = array.array("d", self.values)
        return msg


def old_parse_terms(msg: Any) -> dict[str, float]:
    names = [s.strip() for s in msg.layout.dim[0].label.split(",")]
    return dict(zip(names, [float(x) for x in msg.data], strict=False))


def measure(n: int) -> list[tuple[str, float, float, str]]:
    """Rows: (what, typed [us], old [us], note)."""
    key = formation_key(bytes(range(32)))
    sender, receiver = FormationAuth(key, 3), FormationAuth(key, 2, wall_ns=lambda: 0)
    typed_state = serialize_message(state_message(**FIELDS))
    json_bytes = serialize_message(String(data=json.dumps(json_state())))
    sealed = serialize_message(sender.seal(state_message(**FIELDS), "/vehicle3/state"))

    def receive_typed() -> object:
        return parse_state(deserialize_message(typed_state, VehicleState), 1.0)

    def receive_json() -> object:
        obj = json.loads(deserialize_message(json_bytes, String).data)
        return (obj["id"], obj["phase"], obj.get("healthy") is True, list(obj.get("faults", [])))

    def receive_sealed() -> object:
        msg = deserialize_message(sealed, VehicleState)
        msg.auth.counter = 0  # the same message again: only the cost matters here, not the replay rule
        receiver.checker._last.clear()  # type: ignore[union-attr]
        return receiver.check(msg, "/vehicle3/state", frozenset({3})), parse_state(msg, 1.0)

    b, old = TermsBuilder(NEIGHBOURS), OldTerms()
    for name in terms_labels(NEIGHBOURS):
        b.set(name, 0.25)
        old.values[old.labels.index(name)] = 0.25
    typed_terms, old_terms = b.serialized(), old.serialized()
    rows = [
        ("state: build + serialise (publish)", timed(lambda: serialize_message(state_message(**FIELDS)), n),
         timed(lambda: serialize_message(String(data=json.dumps(json_state()))), n), "old: JSON in std_msgs/String"),
        ("state: build + seal + serialise, with a key",
         timed(lambda: serialize_message(sender.seal(state_message(**FIELDS), "/vehicle3/state")), n), math.nan,
         "HMAC-SHA256 over the canonical bytes"),
        ("state: deserialise + read (receive)", timed(receive_typed, n), timed(receive_json, n),
         "old: json.loads"),
        ("state: deserialise + check tag + read, with a key", timed(receive_sealed, n), math.nan, ""),
        ("terms: serialise per tick (publish)", timed(b.serialized, n), timed(old.serialized, n),
         "both packed to CDR without rclpy"),
        ("terms: rclpy serialise of the message", timed(lambda: serialize_message(b.message()), n // 4),
         timed(lambda: serialize_message(old.message()), n // 4), "what packing avoids"),
        ("terms: deserialise + name -> value (report)",
         timed(lambda: terms_dict(deserialize_message(typed_terms, ControlTerms)), n),
         timed(lambda: old_parse_terms(deserialize_message(old_terms, Float64MultiArray)), n), ""),
    ]
    sizes = (len(typed_state), len(json_bytes), len(sealed), len(typed_terms), len(old_terms))
    rows.append(("bytes: state / JSON state / sealed state / terms / old terms", math.nan, math.nan,
                 " / ".join(str(s) for s in sizes)))
    return rows


def table(rows: list[tuple[str, float, float, str]]) -> str:
    def fmt(v: float) -> str:
        return "n/a" if math.isnan(v) else f"{v:.1f}"

    lines = ["| per message | typed [us] | before [us] | note |", "|---|---|---|---|"]
    lines += [f"| {what} | {fmt(a)} | {fmt(b)} | {note} |" for what, a, b, note in rows]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n", 1)[0])
    ap.add_argument("--n", type=int, default=20000, help="repetitions per figure")
    ap.add_argument("--write-docs", type=Path, nargs="?", const=ROOT / "docs" / "measurements.md", default=None,
                    help="write the table into docs/measurements.md (section message_cost)")
    args = ap.parse_args()
    if args.n < 100:
        print("bench_messages: --n must be at least 100", file=sys.stderr)
        return 2
    text = table(measure(args.n))
    print(text)
    if args.write_docs:
        from bpe_quadrotor_ros.analysis.doc_sections import command_line, write_measurement

        write_measurement(args.write_docs, "message_cost", text, command_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
