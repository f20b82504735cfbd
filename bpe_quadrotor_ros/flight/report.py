"""Flight report: read a flight's MCAP recording, compute ``summary.json`` and plots like the offline simulator's.

Analysis only: the position error of a vehicle is ``|p_i(t) - p_i*(t - t0)|`` with ``p_i`` from motion capture
and ``t0`` the shared formation start (``/formation/start``); the controllers never see absolute positions.

Metrics per follower (``summary["followers"][str(id)]``), over the formation phase ``[t0, t0 + duration]``:

- ``final_position_error_m``: median error over the last ``FINAL_WINDOW_S`` of the phase (a median, so one
  noisy mocap sample does not decide it);
- ``rms_position_error_m``: RMS error over ``[t0 + rms_window_start_s, t0 + duration]``; ``rms_window_start_s``
  is ``min(mission.rms_window_start_s, duration / 2)`` unless given (the report states the value it used);
- ``rms_velocity_error_mps``: the same window's RMS of ``|v_i(t) - v_i*(t - t0)|`` (mocap twist), when recorded;
- ``max_collision_term_mps2`` (largest |u_c| the follower sent), ``min_neighbour_distance_m`` (mocap, over its
  neighbours N_i), ``ticks`` and ``late_ticks`` (a tick starting more than half a period after it was due), and
  the health events (state changes) with their times relative to t0.

Per sensing edge i -> j (``summary["relative_errors"]["i-j"]``, follower i senses j), the paper's Fig. 11 in numbers:
the relative position error ``|p~_ij| = |(p_j - p_i) - (p_j* - p_i*)|`` [m] and velocity error ``|v~_ij|`` [m/s] (mocap
poses and twists against the trajectory), the quantities the law drives to zero: RMS over the RMS window, final (the
median of the last ``FINAL_WINDOW_S``), the largest over the formation phase (``max_*``, the initial convergence
included) and the largest inside the RMS window (``window_max_*``). See :func:`relative_errors`.

Per sensing edge i -> j (``summary["pairs"]["i-j"]``), the paper's Fig. 12 in numbers over the formation phase: the
largest projection of the collision term on the bearing, ``-u_i^c . g_ij`` [m/s^2] (positive: pushing i away from
j) and when, the smallest distance ``|p_ij|`` [m] and when, and how long the pair spent inside ``r + eps1`` (where the
term is on). See :func:`collision_pairs`.

Link health (``summary["link_health"]``, per vehicle): the worst of each value the controller published on
``/diagnostics`` (motion-capture rate and age, packet loss, round trip, setpoint rate: supervision/link_health.py)
and every time the link left its band.

Timing figures (for the benchmark report): control-timer period error (p50/p99) and the age of the newest
neighbour pose when a setpoint leaves (median/p99), from the controllers' per-tick terms.

CPU (``summary["cpu"]``, when the runner passes ``cpu=CpuSampler.result()``): per process CPU [% of one core],
the total, the machine's idle share [%] and ``saturated``. Timing figures of a saturated flight measure the
machine, not the code; ``format_summary`` says so.

Plots (:func:`write_plots`): ``paths_3d.png`` (flown and desired 3D paths from the spawn points, the formation and
its sensing graph drawn at a few instants: the paper's Fig. 10), ``relative_errors.png`` (per sensing edge,
``|p~_ij|`` and ``|v~_ij|`` over the formation on linear axes with the RMS window marked, and beside them the
leader's own tracking error: the paper's Fig. 11), ``errors.png`` (per follower, the absolute errors
``|p_i - p_i*|`` and ``|v_i - v_i*|``, log axes) and ``collision_vs_distance.png`` (per sensing edge,
``-u_i^c . g_ij`` against the gap ``d_ij = |p_ij| - r`` over time, with the threshold ``eps1`` where the term starts
acting: the paper's Fig. 12).

Times: message stamps for the mocap tracks; for states, terms and land-all the MCAP log time, which the recorder
sets to the DDS receive time (not the time it polled), so a sample written up to a poll period late keeps its
exact time, and the reader yields messages in log-time order whatever order they were written in.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.flight.cpu import SATURATED_IDLE_PCT, CpuResult
from bpe_quadrotor_ros.flight.verdict import flight_verdict
from bpe_quadrotor_ros.ros.formation_msgs import start_time, state_dict, terms_dict
from bpe_quadrotor_ros.ros.io import pose_to_ned, stamp_to_sec, topic_for, twist_to_ned
from bpe_quadrotor_ros.supervision.link_health import (
    DIAGNOSTIC_KEYS,
    LINK_HEALTH_KEY,
    WORST_IS_LOW,
    out_of_band_key,
)

FINAL_WINDOW_S = 1.0
CONVERGENCE_PLOT_S = 6.0  # Fig. 12 is drawn over the first this many seconds of the formation [s] (the convergence)
POSE_TOPIC = "/vehicle{id}/mocap/pose"
TWIST_TOPIC = "/vehicle{id}/mocap/twist"
STATE_TOPIC = "/vehicle{id}/state"
TERMS_TOPIC = "/vehicle{id}/control/terms"
START_TOPIC = "/formation/start"
LAND_TOPIC = "/formation/land"
DIAGNOSTICS_TOPIC = "/diagnostics"


@dataclass(frozen=True)
class Track:
    """Motion-capture track of one vehicle.

    Attributes:
        t: (k,) sample times [s, UNIX, from the message stamps].
        p: (k, 3) positions [m, NED].
        vt: (m,) twist sample times [s, UNIX]; v: (m, 3) velocities [m/s, NED]; empty when no twist was recorded.
    """

    t: FloatArray
    p: FloatArray
    vt: FloatArray = field(default_factory=lambda: np.zeros(0))
    v: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class Terms:
    """Per-tick control terms one controller published.

    Attributes:
        t: (k,) receive times [s, UNIX].
        values: field name -> (k,) values, as laid out by the node (see ``parse_terms``).
    """

    t: FloatArray
    values: Mapping[str, FloatArray]


@dataclass(frozen=True)
class Recording:
    """What the report reads from one flight's MCAP file.

    Attributes:
        tracks: vehicle id -> mocap track.
        t0: formation start [s, UNIX]; None if never announced.
        states: vehicle id -> [(time [s, UNIX], parsed state JSON object)] in order.
        terms: vehicle id -> per-tick terms.
        land: [(time [s, UNIX], reason)] land-all requests (with a formation key: only those with a valid tag).
        counts: topic -> number of messages in the file.
        diagnostics: vehicle id -> [(time [s], the controller's diagnostic key/values)] in order (``/diagnostics``,
            the status whose hardware_id is ``vehicle<k>``).
    """

    tracks: Mapping[int, Track]
    t0: float | None
    states: Mapping[int, list[tuple[float, dict[str, Any]]]]
    terms: Mapping[int, Terms]
    land: list[tuple[float, str]]
    counts: Mapping[str, int] = field(default_factory=dict)
    diagnostics: Mapping[int, list[tuple[float, dict[str, str]]]] = field(default_factory=dict)
    refused: Mapping[str, int] = field(default_factory=dict)  # "topic: cause" -> land-all requests refused
    malformed: Mapping[str, int] = field(default_factory=dict)  # topic -> messages that do not decode (skipped)


def _vehicle_of(topic: str, pattern: str) -> int | None:
    head, _, tail = pattern.partition("{id}")
    if topic.startswith(head) and topic.endswith(tail):
        middle = topic[len(head):len(topic) - len(tail)]
        if middle.isdigit():
            return int(middle)
    return None


def parse_terms(msg: Any) -> dict[str, float]:
    """One ``/vehicle{id}/control/terms`` ControlTerms -> field name -> value (``ros.formation_msgs.terms_dict``)."""
    return terms_dict(msg)


def _node_time(value: Any, fallback: float) -> float:
    """A message's own node-clock time ``t`` [s] if it is a finite number, else ``fallback``."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        return fallback
    return t if math.isfinite(t) else fallback


def read_recording(path: Path, node_time: bool = False, formation_key: bytes | None = None) -> Recording:
    """Read the flight topics of an MCAP recording (poses, twists, states, terms, start, land-all).

    ``node_time``: date states and terms by the node clock they carry (their ``t``), and land-all by the node time
    of the states around it, instead of the MCAP log time (the recorder's wall clock). A lockstep flight needs it:
    its stamps and node clocks are simulated time, its log times are not.

    ``formation_key``: the flight's formation key (``supervision.auth``): a land-all or a vehicle state without a
    valid tag was refused by the vehicles, and is counted in ``refused`` instead of read (the new-sender window does
    not apply: the recording is read after the flight).
    """
    from bpe_quadrotor_ros.ros.auth import FormationAuth

    auth = FormationAuth(formation_key, 0, wall_ns=lambda: 0) if formation_key is not None else None
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    poses: dict[int, tuple[list[float], list[FloatArray]]] = {}
    twists: dict[int, tuple[list[float], list[FloatArray]]] = {}
    states: dict[int, list[tuple[float, dict[str, Any]]]] = {}
    terms_rows: dict[int, tuple[list[float], list[dict[str, float]]]] = {}
    land: list[tuple[float, str]] = []
    diagnostics: dict[int, list[tuple[float, dict[str, str]]]] = {}
    clock_pairs: list[tuple[float, float]] = []  # (log time, node time) of the states, for node_time
    t0: float | None = None
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[cid].topic] = int(n)
        wanted = [c.topic for c in (summary.channels.values() if summary else [])
                  if c.topic in (START_TOPIC, LAND_TOPIC, DIAGNOSTICS_TOPIC) or any(
                      _vehicle_of(c.topic, pat) is not None
                      for pat in (POSE_TOPIC, TWIST_TOPIC, STATE_TOPIC, TERMS_TOPIC))]
        decoders: dict[int, Any] = {}
        factory = DecoderFactory()
        malformed: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages(topics=wanted):
            topic = channel.topic
            # Decoded one by one: a malformed sample (anyone on the domain can publish one) is skipped and counted.
            decoder = decoders.get(channel.schema_id)
            if decoder is None and schema is not None:
                decoder = decoders[channel.schema_id] = factory.decoder_for(channel.message_encoding, schema)
            try:
                msg = decoder(message.data) if decoder is not None else None
            except Exception:  # noqa: BLE001 - the decoder's errors are of many kinds
                msg = None
            if msg is None:
                malformed[topic] = malformed.get(topic, 0) + 1
                continue
            t_log = message.log_time * 1e-9
            if topic == START_TOPIC:
                t0 = start_time(msg)
            elif topic == LAND_TOPIC:
                if auth is None or _authentic(auth, message.data, "FormationLand", topic, None):
                    land.append((t_log, str(msg.reason)))
            elif topic == DIAGNOSTICS_TOPIC:
                t_diag = stamp_to_sec(msg.header.stamp) if node_time else t_log
                for status in msg.status:
                    hw = str(status.hardware_id)
                    if hw.startswith("vehicle") and hw[7:].isdigit():
                        values = {str(kv.key): str(kv.value) for kv in status.values}
                        diagnostics.setdefault(int(hw[7:]), []).append((t_diag, values))
            elif (k := _vehicle_of(topic, POSE_TOPIC)) is not None:
                p, _ = pose_to_ned(msg)
                ts, ps = poses.setdefault(k, ([], []))
                ts.append(stamp_to_sec(msg.header.stamp))
                ps.append(p)
            elif (k := _vehicle_of(topic, TWIST_TOPIC)) is not None:
                ts, vs = twists.setdefault(k, ([], []))
                ts.append(stamp_to_sec(msg.header.stamp))
                vs.append(twist_to_ned(msg))
            elif (k := _vehicle_of(topic, STATE_TOPIC)) is not None:
                if auth is not None and not _authentic(auth, message.data, "VehicleState", topic, frozenset({k})):
                    continue
                state = state_dict(msg)
                if node_time:
                    clock_pairs.append((t_log, _node_time(state.get("t"), math.nan)))
                states.setdefault(k, []).append((_node_time(state.get("t"), t_log) if node_time else t_log, state))
            elif (k := _vehicle_of(topic, TERMS_TOPIC)) is not None:
                ts, rows = terms_rows.setdefault(k, ([], []))
                row = parse_terms(msg)
                ts.append(_node_time(row.get("t"), t_log) if node_time else t_log)
                rows.append(row)
    pairs = sorted((a, b) for a, b in clock_pairs if math.isfinite(b))
    if node_time and pairs:  # log time -> node time, from the states (log time order)
        logs, nodes = np.array([a for a, _ in pairs]), np.maximum.accumulate(np.array([b for _, b in pairs]))
        land = [(float(np.interp(t, logs, nodes)), text) for t, text in land]
    if node_time:
        for k in states:
            states[k].sort(key=lambda item: item[0])
    tracks = {}
    for k, (ts, ps) in poses.items():
        order = np.argsort(ts, kind="stable")
        vts, vs = twists.get(k, ([], []))
        vorder = np.argsort(vts, kind="stable")
        tracks[k] = Track(np.asarray(ts)[order], np.asarray(ps).reshape(-1, 3)[order],
                          np.asarray(vts, dtype=float)[vorder], np.asarray(vs, dtype=float).reshape(-1, 3)[vorder])
    terms = {}
    for k, (ts, rows) in terms_rows.items():
        names = sorted({n for r in rows for n in r})
        terms[k] = Terms(np.asarray(ts), {n: np.array([r.get(n, math.nan) for r in rows]) for n in names})
    for diag in diagnostics.values():
        diag.sort(key=lambda item: item[0])
    return Recording(tracks, t0, states, terms, land, counts, diagnostics, {} if auth is None else auth.refused(),
                     malformed)


def _authentic(auth: Any, data: bytes, type_name: str, topic: str, allowed: frozenset[int] | None) -> bool:
    """A recorded formation message's tag is valid (``auth``: a ``ros.auth.FormationAuth`` with the flight's key;
    ``allowed``: its possible senders, None: any)."""
    from bpe_quadrotor_interfaces import msg as messages
    from rclpy.serialization import deserialize_message

    try:
        msg = deserialize_message(data, getattr(messages, type_name))
    except Exception:  # noqa: BLE001 - a malformed sample is not one the vehicles obeyed
        return False
    return bool(auth.check(msg, topic, allowed).accepted)


def _interp(track: Track, t: FloatArray) -> FloatArray:
    """(k, 3) positions of ``track`` at times ``t`` (linear interpolation)."""
    return np.stack([np.interp(t, track.t, track.p[:, c]) for c in range(3)], axis=1)


def _interp_v(track: Track, t: FloatArray) -> FloatArray | None:
    """(k, 3) velocities of ``track`` at times ``t`` [m/s, NED]; None without twist samples."""
    if track.vt.size == 0:
        return None
    return np.stack([np.interp(t, track.vt, track.v[:, c]) for c in range(3)], axis=1)


@dataclass(frozen=True)
class EdgeError:
    """The paper's Fig. 11 for one sensing edge: follower ``i`` senses ``j``.

    Attributes:
        i, j: follower id and neighbour id.
        t: (k,) follower i's motion-capture sample times in the formation phase [s] relative to t0.
        position: (k,) ``|p~_ij| = |(p_j - p_i) - (p_j* - p_i*)|`` [m] (j's track interpolated at i's samples).
        velocity: (k,) ``|v~_ij| = |(v_j - v_i) - (v_j* - v_i*)|`` [m/s] from the twists; None when either vehicle's
            twist was not recorded.
    """

    i: int
    j: int
    t: FloatArray
    position: FloatArray
    velocity: FloatArray | None


def relative_errors(rec: Recording, config: Any, duration_s: float) -> list[EdgeError]:
    """Fig. 11 data for every sensing edge i -> j with both tracks, over the formation phase ``[t0, t0 + duration]``
    (empty without a formation start)."""
    out: list[EdgeError] = []
    if rec.t0 is None:
        return out
    t0 = rec.t0
    for a in config.followers:
        i = int(a.id)
        if i not in rec.tracks:
            continue
        ti = rec.tracks[i]
        m = (ti.t >= t0) & (ti.t <= t0 + duration_s)
        t = ti.t[m]
        if not t.size:
            continue
        p_star, v_star = config.trajectory.sample_many(t - t0)[:2]
        v_i = _interp_v(ti, t)
        for j in a.neighbours:
            j = int(j)
            if j not in rec.tracks:
                continue
            tj = rec.tracks[j]
            p_err = (_interp(tj, t) - ti.p[m]) - (p_star[:, j - 1] - p_star[:, i - 1])
            v_j = _interp_v(tj, t)
            v_err = None
            if v_i is not None and v_j is not None:
                v_err = np.linalg.norm((v_j - v_i) - (v_star[:, j - 1] - v_star[:, i - 1]), axis=1)
            out.append(EdgeError(i, j, t - t0, np.linalg.norm(p_err, axis=1), v_err))
    return out


def _window_figures(t: FloatArray, err: FloatArray, window_start: float, duration_s: float,
                    unit: str) -> dict[str, float | None]:
    """RMS over ``[window_start, duration]``, final (median of the last ``FINAL_WINDOW_S``) and max of ``err``
    at times ``t`` [s, from t0], and the max inside the RMS window; keys ``rms_<unit>``, ``final_<unit>``,
    ``max_<unit>``, ``window_max_<unit>``."""
    rms = err[t >= window_start]
    final = err[t >= duration_s - FINAL_WINDOW_S]
    return {
        f"rms_{unit}": float(np.sqrt(np.mean(rms**2))) if rms.size else None,
        f"final_{unit}": float(np.median(final)) if final.size else float(err[-1]),
        f"max_{unit}": float(err.max()),
        f"window_max_{unit}": float(rms.max()) if rms.size else None,
    }


def _relative_error_section(edges: Sequence[EdgeError], window_start: float, duration_s: float) -> dict[str, Any]:
    """``summary["relative_errors"]``: per edge, the Fig. 11 figures (see the module docstring)."""
    out: dict[str, Any] = {}
    for e in edges:
        entry = _window_figures(e.t, e.position, window_start, duration_s, "position_error_m")
        if e.velocity is not None:
            entry.update(_window_figures(e.t, e.velocity, window_start, duration_s, "velocity_error_mps"))
        out[f"{e.i}-{e.j}"] = entry
    return out


@dataclass(frozen=True)
class PairCollision:
    """The paper's Fig. 12 for one sensing edge: follower ``i`` senses ``j``.

    Attributes:
        i, j: follower id and neighbour id.
        t: (k,) follower i's control ticks [s] relative to t0.
        projection: (k,) ``-u_i^c . g_ij`` [m/s^2]: the collision term i sent, projected on the bearing to j with the
            sign flipped, so positive pushes i away from j. ``u_i^c`` sums over every neighbour, so another
            neighbour's term shows here through its component along ``g_ij`` (as in the paper).
        gap: (k,) ``d_ij = |p_j - p_i| - r`` [m] from motion capture; the term acts for ``d_ij < eps1``.
        bearing_source: ``"terms"`` (the bearings the controller used, ``g_<j>_x/y/z`` of its terms) or
            ``"mocap"`` (computed from the recorded poses, when the terms carry no bearing).
    """

    i: int
    j: int
    t: FloatArray
    projection: FloatArray
    gap: FloatArray
    bearing_source: str


def collision_pairs(rec: Recording, config: Any) -> list[PairCollision]:
    """Fig. 12 data for every sensing edge i -> j whose follower published terms with ``u_c`` and both tracks exist.

    At each of follower i's ticks that streamed the law (``stream`` 2, when the terms carry it) with a finite
    collision term: ``-u_c . g_ij`` with the bearing
    the controller published (else from the mocap positions at the tick), and the gap ``d_ij`` from the mocap
    positions interpolated at the tick. Times are relative to t0 (or to the first tick without a start).
    """
    out: list[PairCollision] = []
    r = float(config.collision.r)
    for a in config.followers:
        i = int(a.id)
        terms = rec.terms.get(i)
        comps = None if terms is None else [_first(terms.values, f"u_c_{c}", f"uc_{c}") for c in "xyz"]
        if terms is None or comps is None or any(c is None for c in comps) or i not in rec.tracks:
            continue
        uc = np.stack(comps, axis=1)  # type: ignore[arg-type]
        ref = rec.t0 if rec.t0 is not None else float(terms.t[0]) if terms.t.size else 0.0
        for j in a.neighbours:
            j = int(j)
            if j not in rec.tracks:
                continue
            p_ij = _interp(rec.tracks[j], terms.t) - _interp(rec.tracks[i], terms.t)
            dist = np.linalg.norm(p_ij, axis=1)
            g_cols = [terms.values.get(f"g_{j}_{c}") for c in "xyz"]
            if all(g is not None for g in g_cols):
                g = np.stack(g_cols, axis=1)  # type: ignore[arg-type]
                source = "terms"
            else:
                with np.errstate(invalid="ignore", divide="ignore"):
                    g = p_ij / dist[:, None]
                source = "mocap"
            proj = -np.sum(uc * g, axis=1)
            keep = np.isfinite(proj)
            stream = terms.values.get("stream")
            if stream is not None:  # only what the law sent (2); before t0 the node computes but streams hover
                keep &= stream == 2.0
            out.append(PairCollision(i, j, terms.t[keep] - ref, proj[keep], dist[keep] - r, source))
    return out


def _pair_section(pairs: Sequence[PairCollision], config: Any, duration_s: float) -> dict[str, Any]:
    """``summary["pairs"]``: per edge, over the formation phase, the Fig. 12 extremes (see the module docstring)."""
    out: dict[str, Any] = {}
    r, eps1 = float(config.collision.r), float(config.collision.eps1)
    for pc in pairs:
        m = (pc.t >= 0.0) & (pc.t <= duration_s)
        entry: dict[str, Any] = {"bearing_source": pc.bearing_source, "threshold_distance_m": r + eps1}
        if m.any():
            t, proj, gap = pc.t[m], pc.projection[m], pc.gap[m]
            kp, kd = int(np.argmax(proj)), int(np.argmin(gap))
            dt = np.diff(t, append=t[-1])
            entry.update({
                "max_projection_mps2": float(proj[kp]), "t_max_projection_s": round(float(t[kp]), 3),
                "min_distance_m": float(gap[kd] + r), "t_min_distance_s": round(float(t[kd]), 3),
                "inside_threshold_s": round(float(dt[gap < eps1].sum()), 3),
            })
        out[f"{pc.i}-{pc.j}"] = entry
    return out


def _nan_to_none(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _percentiles(x: FloatArray, qs: Sequence[float]) -> list[float | None]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return [None for _ in qs]
    return [float(v) for v in np.percentile(x, qs)]


def _first(values: Mapping[str, FloatArray], *names: str) -> FloatArray | None:
    for n in names:
        if n in values:
            return values[n]
    return None


def _health_events(states: list[tuple[float, dict[str, Any]]], t0: float) -> list[dict[str, Any]]:
    """Changes of phase, health, faults, failures and autopilot mode, with their time relative to t0 [s]."""
    events: list[dict[str, Any]] = []
    last: tuple[Any, ...] | None = None
    for t, s in states:
        key = (s.get("phase"), s.get("healthy"), tuple(s.get("faults") or ()), tuple(s.get("failures") or ()),
               s.get("mode"))
        if key != last:
            ev: dict[str, Any] = {"t_s": round(t - t0, 3), "phase": key[0], "healthy": key[1], "mode": key[4]}
            if key[2]:
                ev["faults"] = list(key[2])
            if key[3]:
                ev["failures"] = list(key[3])
            events.append(ev)
            last = key
    return events


def _last_state(states: list[tuple[float, dict[str, Any]]]) -> dict[str, Any]:
    return states[-1][1] if states else {}


def _tick_counts(terms: Terms | None, state: Mapping[str, Any]) -> tuple[int | None, int | None]:
    """(ticks, late_ticks): the node's own counters in its last state if present, else counted from the terms."""
    ticks = state.get("ticks")
    late = state.get("late_ticks")
    if ticks is None and terms is not None:
        ticks = int(terms.t.size)
    if late is None and terms is not None:
        flags = _first(terms.values, "late")
        if flags is not None:
            late = int(np.nansum(flags > 0.5))
    return (None if ticks is None else int(ticks)), (None if late is None else int(late))


def _window_start(config: Any, duration_s: float, rms_window_start_s: float | None) -> float:
    """Where the RMS window starts after t0 [s]: the value given, else ``min(mission.rms_window_start_s,
    duration / 2)``."""
    if rms_window_start_s is not None:
        return float(rms_window_start_s)
    return min(float(config.mission.rms_window_start_s), 0.5 * duration_s)


def link_health_section(rec: Recording, ref: float) -> dict[str, Any]:
    """``summary["link_health"]``: per vehicle the worst of each link-health value its controller published (lowest
    rates, highest age, loss and round trip; None if never judged), and every time its link left its band
    (``warnings``: time relative to ``ref`` [s] and the controller's text); ``ok`` when it never did."""
    out: dict[str, Any] = {}
    for k, rows in sorted(rec.diagnostics.items()):
        worst: dict[str, float | None] = {}
        for name in DIAGNOSTIC_KEYS.values():
            texts = [r[name] for _, r in rows if name in r and _is_number(r[name])]
            vals = [float(v) for v in texts if math.isfinite(float(v))]
            low = name in WORST_IS_LOW
            worst[("min_" if low else "max_") + name] = (min(vals) if low else max(vals)) if vals else None
        warnings: list[dict[str, Any]] = []
        last: tuple[str, ...] = ()
        for t, r in rows:
            text = r.get(LINK_HEALTH_KEY, "OK")
            bands = out_of_band_key(text)
            if bands and bands != last:
                warnings.append({"t_s": round(t - ref, 3), "text": text})
            last = bands
        out[str(k)] = {"ok": not warnings, "worst": worst, "warnings": warnings}
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def compute_summary(
    rec: Recording,
    config: Any,
    *,
    duration_s: float,
    rms_window_start_s: float | None = None,
    cpu: CpuResult | Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``summary.json`` content for one flight.

    Args:
        rec: from ``read_recording``.
        config: the flight's ``FormationConfig``.
        duration_s: formation phase length [s] the controllers were given.
        rms_window_start_s: start of the RMS window after t0 [s]; None:
            ``min(mission.rms_window_start_s, duration_s / 2)``.
        cpu: ``CpuSampler.result()`` of the flight (or its ``to_json()``); becomes the ``cpu`` section.
    """
    window_start = _window_start(config, duration_s, rms_window_start_s)
    out: dict[str, Any] = {
        "config": str(config.source), "name": config.name, "duration_s": duration_s,
        "rms_window_start_s": window_start, "max_rms_error_m": float(config.mission.max_rms_error_m),
        # the bound is judged over a window that starts where the experiment (or the caller) says the formation has
        # converged; a flight too short for that window has its window cut to half the formation, convergence included
        "rms_window_judged": rms_window_start_s is not None
        or window_start >= float(config.mission.rms_window_start_s),
        "final_window_s": FINAL_WINDOW_S, "t0_unix_s": rec.t0, "followers": {}, "leader": {},
        "land_all": [], "timing": {},
    }
    t0 = rec.t0
    if t0 is None:
        out["error"] = "no formation start (/formation/start) in the recording: the formation never started"
    ref = t0 if t0 is not None else min((tr.t[0] for tr in rec.tracks.values() if tr.t.size), default=0.0)
    out["land_all"] = [{"t_s": round(t - ref, 3), "reason": r} for t, r in rec.land]
    periods: list[FloatArray] = []
    ages: list[FloatArray] = []
    for agent in config.agents:
        k = int(agent.id)
        track = rec.tracks.get(k)
        terms = rec.terms.get(k)
        states = rec.states.get(k, [])
        entry: dict[str, Any] = {"health_events": _health_events(states, ref)}
        last = _last_state(states)
        if last.get("phase") is not None:
            entry["final_phase"] = last.get("phase")
        ticks, late = _tick_counts(terms, last)
        entry["ticks"], entry["late_ticks"] = ticks, late
        if terms is not None:
            phase_mask = _formation_mask(terms, t0, duration_s)
            period = _first(terms.values, "tick_period_s")
            periods.append((period if period is not None else np.diff(terms.t, prepend=np.nan))[phase_mask])
            age = _first(terms.values, "newest_pose_age_s")
            if age is not None:
                ages.append(age[phase_mask])
            late_flags = _first(terms.values, "late")
            t_node = _first(terms.values, "t")
            if t_node is not None:
                period_s = 1.0 / float(config.rates.control_hz)
                lat = grid_lateness(t_node[phase_mask], period_s)
                entry["formation_late_ticks_grid"] = int((lat > 0.5 * period_s).sum())
            entry["formation_ticks"] = int(phase_mask.sum())
            entry["formation_late_ticks"] = None if late_flags is None else int((late_flags[phase_mask] > 0.5).sum())
        if track is not None and track.t.size and t0 is not None:
            in_phase = (track.t >= t0) & (track.t <= t0 + duration_s)
            t = track.t[in_phase]
            if t.size:
                p_star = config.trajectory.sample_many(t - t0)[0][:, k - 1, :]
                err = np.linalg.norm(track.p[in_phase] - p_star, axis=1)
                final = err[t >= t0 + duration_s - FINAL_WINDOW_S]
                rms = err[t >= t0 + window_start]
                entry["final_position_error_m"] = float(np.median(final)) if final.size else float(err[-1])
                entry["rms_position_error_m"] = float(np.sqrt(np.mean(rms**2))) if rms.size else None
                entry["max_position_error_m"] = float(err.max())
                v = _interp_v(track, t)
                if v is not None:
                    v_star = config.trajectory.sample_many(t - t0)[1][:, k - 1, :]
                    ev = np.linalg.norm(v - v_star, axis=1)[t >= t0 + window_start]
                    entry["rms_velocity_error_mps"] = float(np.sqrt(np.mean(ev**2))) if ev.size else None
                dists = [np.linalg.norm(_interp(rec.tracks[j], t) - track.p[in_phase], axis=1)
                         for j in agent.neighbours if j in rec.tracks]
                entry["min_neighbour_distance_m"] = float(min(d.min() for d in dists)) if dists else None
        if agent.role == "follower":
            uc = None if terms is None else _collision_norm(terms)
            if uc is not None and terms is not None and t0 is not None:
                mask = _formation_mask(terms, t0, duration_s) & np.isfinite(uc)
                entry["max_collision_term_mps2"] = float(np.max(uc[mask])) if mask.any() else 0.0
            else:
                entry["max_collision_term_mps2"] = None
            for key in ("final_position_error_m", "rms_position_error_m", "min_neighbour_distance_m"):
                entry.setdefault(key, None)
            out["followers"][str(k)] = entry
        else:
            out["leader"] = {"id": k, **entry}
    out["relative_errors"] = _relative_error_section(relative_errors(rec, config, duration_s), window_start, duration_s)
    out["pairs"] = _pair_section(collision_pairs(rec, config), config, duration_s) if t0 is not None else {}
    out["link_health"] = link_health_section(rec, ref)
    if periods:
        p = np.concatenate(periods)
        nominal = 1.0 / float(config.rates.control_hz)
        err = np.abs(p - nominal) * 1e3
        p50, p99 = _percentiles(err, (50, 99))
        out["timing"]["period_error_ms"] = {"p50": p50, "p99": p99, "nominal_period_ms": nominal * 1e3}
    if ages:
        a50, a99 = _percentiles(np.concatenate(ages) * 1e3, (50, 99))
        out["timing"]["neighbour_pose_age_ms"] = {"median": a50, "p99": a99}
    total = sum(e["ticks"] or 0 for e in [*out["followers"].values(), out["leader"]] if e)
    late_total = sum(e["late_ticks"] or 0 for e in [*out["followers"].values(), out["leader"]] if e)
    out["timing"]["ticks"], out["timing"]["late_ticks"] = total, late_total
    out["timing"]["late_fraction"] = late_total / total if total else None
    cpu_section = _cpu_section(cpu)
    if cpu_section is not None:
        out["cpu"] = cpu_section
    return out


def _cpu_section(cpu: CpuResult | Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The ``cpu`` section of ``summary.json`` from a ``CpuResult`` or its JSON form; None if not measured."""
    if cpu is None:
        return None
    doc = cpu.to_json() if isinstance(cpu, CpuResult) else dict(cpu)
    idle = doc.get("machine_idle_pct")
    # Recomputed, not trusted, so a hand-made mapping cannot contradict its own idle figure.
    doc["saturated"] = idle is not None and float(idle) < SATURATED_IDLE_PCT
    return doc


def _formation_mask(terms: Terms, t0: float | None, duration_s: float) -> np.ndarray:
    """(k,) ticks of the formation phase: the node's own ``t_formation`` in [0, duration], else receive times."""
    tf = _first(terms.values, "t_formation")
    if tf is None:
        if t0 is None:
            return np.zeros(terms.t.shape, dtype=bool)
        tf = terms.t - t0
    with np.errstate(invalid="ignore"):
        return np.asarray((tf >= 0.0) & (tf <= duration_s))


def grid_lateness(t: FloatArray, period_s: float) -> FloatArray:
    """(k,) lateness [s] of ticks started at ``t`` (k,) [s] against the timer's own grid ``c + m * period``.

    A ROS timer keeps its phase (rcl skips missed periods), so each tick's due time is the grid point just before
    it; the grid phase ``c`` is the most common start-time residue (0.5 ms bins), i.e. where on-time ticks fall.
    A tick later than 0.9 period aliases to its lateness modulo the period (then undercounted).
    """
    t = np.asarray(t, dtype=float)
    t = t[np.isfinite(t)]
    if t.size == 0:
        return np.zeros(0)
    r = np.mod(t - t[0], period_s)
    bins = max(1, int(round(period_s / 5e-4)))
    hist, edges = np.histogram(r, bins=bins, range=(0.0, period_s))
    c = edges[int(np.argmax(hist))]
    early = 0.1 * period_s  # ticks up to this much before the phase are early (negative lateness), not late
    return np.asarray(np.mod(r - c + early, period_s) - early)


def _collision_norm(terms: Terms) -> FloatArray | None:
    """(k,) |u_c| [m/s^2] per tick from the terms (``uc_norm`` or the components ``uc_x``..``uc_z``)."""
    direct = _first(terms.values, "uc_norm", "u_c_norm", "collision_norm")
    if direct is not None:
        return np.abs(direct)
    comps = [_first(terms.values, f"uc_{c}", f"u_c_{c}") for c in "xyz"]
    if all(c is not None for c in comps):
        return np.linalg.norm(np.stack(comps, axis=1), axis=1)  # type: ignore[arg-type]
    return None


def snapshot_times(config: Any, duration_s: float, most: int = 5) -> list[float]:
    """Instants [s] at which the 3D figure draws the formation: the start, the trajectory's knots inside the
    formation phase, and the end; at most ``most`` of them (evenly thinned), at least start, middle and end."""
    knots = [float(b) for b in getattr(config.trajectory, "breakpoints", ()) if 0.0 < float(b) < duration_s - 1.0]
    times = sorted({0.0, *knots, float(duration_s)})
    if len(times) < 3:
        times = [0.0, 0.5 * duration_s, float(duration_s)]
    if len(times) > most:
        keep = np.unique(np.linspace(0, len(times) - 1, most).round().astype(int))
        times = [times[k] for k in keep]
    return times


def write_plots(out_dir: Path, rec: Recording, config: Any, duration_s: float,
                rms_window_start_s: float | None = None) -> list[Path]:
    """The paper's experiment figures from the recording (see the module docstring): ``paths_3d.png``,
    ``relative_errors.png``, ``errors.png`` and ``collision_vs_distance.png``. ``rms_window_start_s``: where the
    RMS window starts after t0 [s], as :func:`compute_summary` takes it."""
    from bpe_quadrotor_ros.analysis import plotting

    written: list[Path] = []
    ids = [int(a.id) for a in config.agents]
    if rec.t0 is None or not all(k in rec.tracks for k in ids):
        return written
    t0 = rec.t0
    dt = 0.05
    t = np.arange(0.0, duration_s + 0.5 * dt, dt)
    p = np.stack([_interp(rec.tracks[k], t + t0) for k in ids], axis=1)
    p_star = config.trajectory.sample_many(t)[0]
    edges = [(int(a.id), int(j)) for a in config.agents for j in a.neighbours]

    # 3D: from the first mocap sample (on the floor at the spawn point), so the take-off and the flight to the
    # slots show; the desired paths exist from t0 on.
    first = max(float(rec.tracks[k].t[0]) for k in ids) - t0
    t_pre = np.arange(min(first, 0.0), 0.0, dt)
    t_all = np.concatenate([t_pre, t])
    p_all = np.concatenate([np.stack([_interp(rec.tracks[k], t_pre + t0) for k in ids], axis=1), p])
    p_star_all = np.concatenate([np.full((t_pre.size, len(ids), 3), np.nan), p_star])
    path = out_dir / "paths_3d.png"
    plotting.plot_paths_3d(path, t_all, p_all, p_star_all, ids, edges,
                           f"{config.name}: 3D paths (motion capture), times t - t0",
                           snapshot_times=snapshot_times(config, duration_s), lw=0.6 if duration_s > 40 else 1.2,
                           elev=25.0, azim=60.0)  # seen from the north-east: the paper_flight spawn row in front
    written.append(path)

    window_start = _window_start(config, duration_s, rms_window_start_s)
    edge_errors = relative_errors(rec, config, duration_s)
    if edge_errors:
        leader = config.agents[0]
        tl = rec.tracks[int(leader.id)]
        m = (tl.t >= t0) & (tl.t <= t0 + duration_s)
        p1_star, v1_star = config.trajectory.sample_many(tl.t[m] - t0)[:2]
        v1 = _interp_v(tl, tl.t[m])
        path = out_dir / "relative_errors.png"
        plotting.plot_relative_errors(
            path, [(e.i, e.j, e.t, e.position, e.velocity) for e in edge_errors],
            (int(leader.id), tl.t[m] - t0, np.linalg.norm(tl.p[m] - p1_star[:, 0], axis=1),
             None if v1 is None else np.linalg.norm(v1 - v1_star[:, 0], axis=1)),
            (window_start, duration_s),
            f"{config.name}: relative position and velocity errors per sensing edge i -> j (mocap), and the "
            "leader's own tracking error")
        written.append(path)

    followers = [int(a.id) for a in config.followers]
    panels: list[tuple[str, Mapping[int, FloatArray]]] = [
        ("|p_i - p_i*| [m]", {k: np.linalg.norm(p[:, k - 1] - p_star[:, k - 1], axis=1) for k in followers})]
    v_star = config.trajectory.sample_many(t)[1]
    vel = {k: v for k in followers if (v := _interp_v(rec.tracks[k], t + t0)) is not None}
    if vel:
        panels.append(("|v_i - v_i*| [m/s]", {k: np.linalg.norm(v - v_star[:, k - 1], axis=1) for k, v in vel.items()}))
    path = out_dir / "errors.png"
    plotting.plot_error_panels(path, t, panels,
                               f"{config.name}: follower absolute position and velocity errors (mocap)")
    written.append(path)

    pairs = collision_pairs(rec, config)
    if pairs:
        path = out_dir / "collision_vs_distance.png"
        window = min(duration_s, CONVERGENCE_PLOT_S)
        plotting.plot_collision_pairs(
            path, [(pc.i, pc.j, pc.t, pc.projection, pc.gap) for pc in pairs], float(config.collision.eps1),
            f"{config.name}: collision term along the bearing and gap per edge i -> j, first {window:.0f} s "
            f"(r = {config.collision.r:g} m)", window_s=window)
        written.append(path)
    return written


def write_report(out_dir: Path, recording: Path, config: Any, *, duration_s: float,
                 rms_window_start_s: float | None = None,
                 extra: Mapping[str, Any] | None = None, plots: bool = True,
                 cpu: CpuResult | Mapping[str, Any] | None = None, node_time: bool = False,
                 formation_key: bytes | None = None) -> dict[str, Any]:
    """Read ``recording``, write ``out_dir/summary.json`` (plus ``extra`` keys, then the ``verdict`` of
    :func:`~bpe_quadrotor_ros.flight.verdict.flight_verdict` over both) and the plots; returns the summary.

    Args:
        node_time: date states, terms and land-all on the nodes' clock (:func:`read_recording`; lockstep flights).
        formation_key: the flight's formation key: land-all requests and states without a valid tag are not read
            but counted under ``refused_messages``.
        cpu: ``CpuSampler.result()`` of the flight, written as the ``cpu`` section (a ``"cpu"`` key of ``extra``
            is taken the same way).
    """
    extra = dict(extra or {})
    extra_cpu = extra.pop("cpu", None)  # a CpuResult is not JSON: it goes through compute_summary
    cpu = extra_cpu if cpu is None else cpu
    rec = read_recording(recording, node_time=node_time, formation_key=formation_key)
    summary = compute_summary(rec, config, duration_s=duration_s, rms_window_start_s=rms_window_start_s, cpu=cpu)
    if rec.refused:
        summary["refused_messages"] = dict(rec.refused)
    summary["recording"] = str(recording)
    summary["topics"] = dict(sorted(rec.counts.items()))
    summary.update(extra)
    summary["verdict"] = flight_verdict(summary).to_json()
    if plots:
        try:
            summary["plots"] = [str(p) for p in write_plots(out_dir, rec, config, duration_s, rms_window_start_s)]
        except ImportError as exc:  # plotting.py missing or matplotlib absent: the numbers still count
            summary["plots"] = []
            summary["plot_error"] = str(exc)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=_nan_to_none) + "\n")
    return summary


def format_summary(summary: Mapping[str, Any]) -> str:
    """A few console lines: per follower final/RMS error, min distance, late ticks; CPU per process if measured."""
    lines = [f"RMS window from t0 + {summary['rms_window_start_s']:.1f} s, formation {summary['duration_s']:.1f} s"]
    for k, e in summary.get("followers", {}).items():
        def f(x: Any, fmt: str = "{:.3f}") -> str:
            return "n/a" if x is None else fmt.format(x)

        lines.append(
            f"  follower {k}: final error {f(e.get('final_position_error_m'))} m, "
            f"RMS {f(e.get('rms_position_error_m'))} m ({f(e.get('rms_velocity_error_mps'))} m/s), "
            f"min neighbour distance {f(e.get('min_neighbour_distance_m'))} m, |u_c| max "
            f"{f(e.get('max_collision_term_mps2'))} m/s^2, late ticks {e.get('late_ticks')}/{e.get('ticks')}"
        )
    for edge, e in summary.get("relative_errors", {}).items():
        def g(x: Any, fmt: str = "{:.3f}") -> str:
            return "n/a" if x is None else fmt.format(x)

        lines.append(
            f"  edge {edge.replace('-', ' -> ')}: relative error |p~| RMS {g(e.get('rms_position_error_m'))} m, "
            f"final {g(e.get('final_position_error_m'))} m, max {g(e.get('max_position_error_m'))} m; |v~| RMS "
            f"{g(e.get('rms_velocity_error_mps'))} m/s"
        )
    for edge, e in summary.get("pairs", {}).items():
        if e.get("min_distance_m") is None:
            continue
        lines.append(
            f"  edge {edge.replace('-', ' -> ')}: closest {e['min_distance_m']:.3f} m at t0 + "
            f"{e['t_min_distance_s']:.1f} s, {e['inside_threshold_s']:.1f} s inside r + eps1 = "
            f"{e['threshold_distance_m']:.2f} m, -u_c . g max "
            f"{e['max_projection_mps2']:.3f} m/s^2 at t0 + {e['t_max_projection_s']:.1f} s"
        )
    for k, e in summary.get("link_health", {}).items():
        if not e.get("ok", True):
            first = e["warnings"][0]
            lines.append(f"  link health vehicle {k}: {len(e['warnings'])} warning(s), first at t0 + "
                         f"{first['t_s']:.1f} s: {first['text']}")
    if summary.get("error"):
        lines.append(f"  {summary['error']}")
    lines += _cpu_lines(summary.get("cpu"))
    return "\n".join(lines)


def _cpu_lines(cpu: Mapping[str, Any] | None) -> list[str]:
    """One line per process [% of one core], the total and the machine's idle share; a WARNING if saturated."""
    if not cpu:
        return []
    per = cpu.get("per_process_pct") or {}
    width = max((len(n) for n in per), default=0)
    lines = [f"  cpu {n:<{width}} " + ("  n/a (sampled once)" if p is None else f"{p:5.1f} % of one core")
             for n, p in per.items()]
    idle = cpu.get("machine_idle_pct")
    cores = cpu.get("cores")
    lines.append(f"  cpu {'total':<{width}} {cpu.get('total_pct', 0.0):5.1f} % of one core "
                 f"({cores} cores = {100 * (cores or 0)} %), machine idle "
                 f"{'n/a' if idle is None else f'{idle:.1f} %'}")
    if cpu.get("saturated"):
        lines.append(f"  WARNING: the machine was CPU-saturated (idle {idle:.1f} % < {SATURATED_IDLE_PCT:.0f} %): "
                     "timing figures of a saturated flight mean nothing")
    return lines


__all__ = [
    "EdgeError", "PairCollision", "Recording", "Terms", "Track", "collision_pairs", "compute_summary",
    "format_summary", "parse_terms", "read_recording", "relative_errors", "snapshot_times", "topic_for", "write_plots",
    "write_report",
]
