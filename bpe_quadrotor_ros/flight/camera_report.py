"""The ``cameras`` section of a camera flight's ``summary.json``: bearing freshness per edge, and the cost of cameras.

Per sensing edge i -> j (``"i-j"``), over the follower's control ticks of the formation phase ``[t0, t0 +
duration]`` (the tick grid of ``rates.control_hz``), from the image stamps of ``/vehicle{i}/bearing/vehicle{j}``:

- ``fresh_fraction``: ticks whose newest bearing (image time at or before the tick) is at most ``staleness_s`` old:
  the ticks the follower may fly on (an older one is stale, docs/safety.md);
- ``in_view_fraction``: ticks whose newest bearing is from the last frames (at most ``latency_s + 1.5 / rate_hz``
  old): the neighbour was in view;
- ``longest_gap_s`` and ``longest_gap_at_s`` (after t0): the longest time without a new image of j, inside the phase;
- ``bearings``: images of j in the phase.

Per follower (``"followers"``), the RMS position error of this flight beside that of the reference flight on
motion-capture bearings of the same trajectory (``reference``: its summary), and their ratio. The collision term
needs distances, which the cameras do not give: ``collision_term`` says it was off.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.control.validate import FloatArray

BEARING_PATTERN = "/vehicle{i}/bearing/vehicle{j}"
COLLISION_NOTE = ("off: a camera gives bearings, not distances, and no distance is estimated (docs/cameras.md, "
                  "collision term)")


def read_bearing_stamps(path: Path, edges: list[tuple[int, int]]) -> dict[tuple[int, int], FloatArray]:
    """Image times [s] (the header stamps) of every recorded bearing of ``edges``, sorted, per edge."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    topics = {BEARING_PATTERN.format(i=i, j=j): (i, j) for i, j in edges}
    out: dict[tuple[int, int], list[float]] = {e: [] for e in edges}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, msg in reader.iter_decoded_messages(topics=list(topics)):
            s = msg.header.stamp
            out[topics[channel.topic]].append(s.sec + 1e-9 * s.nanosec)
    return {e: np.sort(np.asarray(v, dtype=float)) for e, v in out.items()}


def edge_freshness(stamps: FloatArray, ticks: FloatArray, fresh_s: float, in_view_s: float,
                   t0: float, t_end: float) -> dict[str, Any]:
    """The figures of one edge: image ``stamps`` (sorted) [s] against the control ``ticks`` [s] of ``[t0, t_end]``."""
    if len(stamps):
        idx = np.searchsorted(stamps, ticks, side="right") - 1
        age = np.where(idx >= 0, ticks - stamps[np.maximum(idx, 0)], math.inf)
    else:  # never seen
        age = np.full(len(ticks), math.inf)
    inside = stamps[(stamps >= t0) & (stamps <= t_end)]
    edges = np.concatenate(([t0], inside, [t_end]))
    gaps = np.diff(edges)
    k = int(np.argmax(gaps)) if len(gaps) else 0
    return {
        "fresh_fraction": float(np.mean(age <= fresh_s)) if len(ticks) else None,
        "in_view_fraction": float(np.mean(age <= in_view_s)) if len(ticks) else None,
        "longest_gap_s": float(gaps[k]) if len(gaps) else None,
        "longest_gap_at_s": float(edges[k] - t0) if len(gaps) else None,
        "bearings": int(len(inside)),
    }


def camera_section(config: FormationConfig, stamps: Mapping[tuple[int, int], FloatArray], t0: float | None,
                   duration_s: float, summary: Mapping[str, Any],
                   reference: Mapping[str, Any] | None, reference_source: str = "") -> dict[str, Any]:
    """The ``cameras`` section (see the module docstring); ``summary``: this flight's, ``reference``: the motion-
    capture flight's (None: not flown)."""
    cams = config.cameras
    out: dict[str, Any] = {
        "bearing_source": config.bearing_source, "hfov_deg": cams.hfov_deg, "vfov_deg": cams.vfov_deg,
        "rate_hz": cams.rate_hz, "pixel_std_px": cams.pixel_std_px, "latency_s": cams.latency_s,
        "dropout": cams.dropout, "yaw_gain": cams.yaw_gain, "yaw_policy": "on" if cams.yaw_gain > 0 else "off",
        "collision_term": COLLISION_NOTE if config.bearing_source == "topic" else "as configured (mocap distances)",
        "staleness_s": float(config.safety.staleness_s), "edges": {}, "followers": {},
        "reference": reference_source or None,
    }
    if t0 is not None:
        dt = 1.0 / float(config.rates.control_hz)
        ticks: FloatArray = t0 + dt * np.arange(int(math.floor(duration_s / dt)) + 1, dtype=np.float64)
        in_view_s = cams.latency_s + 1.5 / cams.rate_hz
        for (i, j), st in sorted(stamps.items()):
            out["edges"][f"{i}-{j}"] = edge_freshness(st, ticks, float(config.safety.staleness_s), in_view_s, t0,
                                                      t0 + duration_s)
    ref_f = (reference or {}).get("followers", {})
    for k, entry in summary.get("followers", {}).items():
        rms = entry.get("rms_position_error_m")
        ref = ref_f.get(k, {}).get("rms_position_error_m") if isinstance(ref_f.get(k), Mapping) else None
        ratio = rms / ref if isinstance(rms, float) and isinstance(ref, float) and ref > 0 else None
        out["followers"][k] = {"rms_position_error_m": rms, "reference_rms_position_error_m": ref,
                               "ratio_to_reference": ratio}
    return out


def load_reference(path: Path) -> dict[str, Any] | None:
    """The reference flight's summary (``path``: its folder or its summary.json), or None if it has none."""
    p = path / "summary.json" if path.is_dir() else path
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def format_camera_section(section: Mapping[str, Any]) -> str:
    """Console lines of the section."""
    lines = [f"cameras: {section['hfov_deg']:g} deg, yaw policy {section['yaw_policy']}, bearings from "
             f"{section['bearing_source']}; collision term {section['collision_term'].split(':')[0]}"]
    for e, v in section["edges"].items():
        lines.append(f"  edge {e.replace('-', ' -> ')}: fresh {v['fresh_fraction']:.1%} of ticks, in view "
                     f"{v['in_view_fraction']:.1%}, longest gap {v['longest_gap_s']:.2f} s at t0 + "
                     f"{v['longest_gap_at_s']:.1f} s")
    for k, v in section["followers"].items():
        def f(x: Any) -> str:
            return f"{x:.3f} m" if isinstance(x, float) else "n/a"
        lines.append(f"  follower {k}: RMS {f(v['rms_position_error_m'])} on cameras, "
                     f"{f(v['reference_rms_position_error_m'])} on motion capture")
    return "\n".join(lines)
