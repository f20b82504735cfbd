"""The formation's own messages (``bpe_quadrotor_interfaces``): builders, and readers into plain Python values.

- ``/vehicle{k}/state``          VehicleState: :func:`state_message` builds one, :func:`state_dict` reads one back
  into the field dictionary the flight report and the tests use;
- ``/vehicle{k}/control/terms``  ControlTerms: the fields of :data:`TERMS_FIELDS` in that order, then the neighbour
  ids and one bearing per neighbour; :func:`terms_dict` reads one into ``name -> value`` (flags as 0.0/1.0, the
  bearings as ``g_<j>_x/y/z``);
- ``/formation/start``           FormationStart (t0 in integer nanoseconds of the node clock): :func:`start_message`,
  :func:`start_time`;
- ``/formation/land``            FormationLand (the reason): :func:`land_message`.

The ``auth`` field of a formation message is filled by ``ros.auth.FormationAuth``, not here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from bpe_quadrotor_interfaces.msg import ControlTerms, FormationLand, FormationStart, VehicleState

__all__ = [
    "AXES", "BOOL_TERMS", "INT_TERMS", "TERMS_FIELDS", "land_message", "start_message", "start_time", "state_dict",
    "state_message", "terms_dict", "terms_labels", "terms_message",
]

# The scalar fields of ControlTerms, in the message's order. NED [m, m/s, m/s^2], FRD [rad/s], N, s.
TERMS_FIELDS: tuple[str, ...] = (
    "t", "t_formation", "phase", "stream",
    "u_b_x", "u_b_y", "u_b_z", "u_c_x", "u_c_y", "u_c_z", "u_x", "u_y", "u_z", "omega_x", "omega_y", "omega_z",
    "thrust", "thrust_clipped", "accel_saturated", "tilt_saturated", "inside_safety_radius", "min_distance",
    "e_p_x", "e_p_y", "e_p_z", "e_v_x", "e_v_y", "e_v_z",
    "tick_lateness_s", "late", "late_ticks", "tick_period_s", "newest_pose_age_s", "oldest_pose_age_s",
)
BOOL_TERMS = frozenset({"thrust_clipped", "accel_saturated", "tilt_saturated", "inside_safety_radius", "late"})
INT_TERMS = frozenset({"phase", "stream", "late_ticks"})
AXES = ("x", "y", "z")


def terms_labels(neighbours: Sequence[int]) -> tuple[str, ...]:
    """The names :func:`terms_dict` gives: :data:`TERMS_FIELDS`, then ``g_<j>_x/y/z`` per neighbour j."""
    return TERMS_FIELDS + tuple(f"g_{j}_{a}" for j in neighbours for a in AXES)


def terms_dict(msg: Any) -> dict[str, float]:
    """One ControlTerms message -> field name -> value (flags and codes as floats; bearings as ``g_<j>_<axis>``,
    as many as the shortest of its neighbour and bearing arrays)."""
    out = {name: float(getattr(msg, name)) for name in TERMS_FIELDS}
    for j, x, y, z in zip(msg.neighbours, msg.g_x, msg.g_y, msg.g_z, strict=False):
        out[f"g_{j}_x"], out[f"g_{j}_y"], out[f"g_{j}_z"] = float(x), float(y), float(z)
    return out


def terms_message(values: Mapping[str, float], neighbours: Sequence[int],
                  bearings: Sequence[Sequence[float]]) -> Any:
    """A ControlTerms message from ``name -> value`` (missing: NaN, flags False) and one bearing per neighbour."""
    msg = ControlTerms()
    for name in TERMS_FIELDS:
        v = float(values.get(name, math.nan))
        if name in BOOL_TERMS:
            setattr(msg, name, v == 1.0)
        elif name in INT_TERMS:
            setattr(msg, name, int(v) if math.isfinite(v) else 0)
        else:
            setattr(msg, name, v)
    msg.neighbours = [int(j) for j in neighbours]
    msg.g_x = [float(g[0]) for g in bearings]
    msg.g_y = [float(g[1]) for g in bearings]
    msg.g_z = [float(g[2]) for g in bearings]
    return msg


def state_message(
    *, vid: int, role: str, t: float, phase: str, ready: bool, faults: Sequence[str], failures: Sequence[str],
    link_alive: bool, armed: bool, mode: str, t0: float | None, finished: bool, success: bool, ticks: int,
    late_ticks: int, rejected: Mapping[str, str],
) -> Any:
    """A VehicleState (``auth`` left for ``FormationAuth.seal``); ``t0`` None -> NaN, ``healthy`` = no fault."""
    msg = VehicleState()
    msg.id = int(vid)
    msg.role = str(role)
    msg.t = float(t)
    msg.phase = str(phase)
    msg.ready = bool(ready)
    msg.healthy = not faults
    msg.faults = [str(f) for f in faults]
    msg.failures = [str(f) for f in failures]
    msg.link_alive = bool(link_alive)
    msg.armed = bool(armed)
    msg.mode = str(mode)
    msg.t0 = math.nan if t0 is None else float(t0)
    msg.finished = bool(finished)
    msg.success = bool(success)
    msg.ticks = int(ticks)
    msg.late_ticks = int(late_ticks)
    topics = sorted(rejected)
    msg.rejected_topics = topics
    msg.rejected_reasons = [str(rejected[k]) for k in topics]
    return msg


def state_dict(msg: Any) -> dict[str, Any]:
    """A VehicleState -> its fields as plain values (``t0`` None when unknown, ``rejected_samples`` topic -> why,
    ``sender``/``counter`` from its auth field)."""
    t0 = float(msg.t0)
    return {
        "id": int(msg.id), "role": str(msg.role), "t": float(msg.t), "phase": str(msg.phase),
        "ready": bool(msg.ready), "healthy": bool(msg.healthy), "faults": [str(f) for f in msg.faults],
        "failures": [str(f) for f in msg.failures], "link_alive": bool(msg.link_alive), "armed": bool(msg.armed),
        "mode": str(msg.mode), "t0": t0 if math.isfinite(t0) else None, "finished": bool(msg.finished),
        "success": bool(msg.success), "ticks": int(msg.ticks), "late_ticks": int(msg.late_ticks),
        "rejected_samples": dict(zip(msg.rejected_topics, msg.rejected_reasons, strict=False)),
        "sender": int(msg.auth.sender_id), "counter": int(msg.auth.counter),
    }


def start_message(t0: float) -> Any:
    """A FormationStart for t0 [s, node clock]."""
    msg = FormationStart()
    msg.t0_ns = int(round(t0 * 1e9))
    return msg


def start_time(msg: Any) -> float:
    """t0 [s, node clock] of a FormationStart."""
    return int(msg.t0_ns) * 1e-9


def land_message(reason: str) -> Any:
    """A FormationLand with ``reason``."""
    msg = FormationLand()
    msg.reason = str(reason)
    return msg
