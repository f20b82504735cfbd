"""The verdict of a flight: did the formation do its job? Pure: read from ``summary.json``'s content alone.

A flight passes only when every one of these holds (each broken rule is one reason, in this order):

- the runner saw no failure: every controller exited 0, no mock failed, nothing was interrupted (``ok``,
  ``message``, ``interrupted`` of the runner's keys);
- the lockstep clock reported no fault (``lockstep.fault_messages``);
- the formation started (no ``error`` in the summary) and nobody asked for a land-all (``land_all``: a real one
  after a failure, or one a stranger published; either way the formation did not fly as planned);
- every vehicle, leader and followers, entered FORMATION within :data:`FORMATION_ENTRY_S` of t0 and stayed in it
  until ``duration_s - FORMATION_EXIT_SLACK_S`` (so a leader flying alone while its followers hover, or a follower
  that joined late, fails), ended in DONE and never reported a failure;
- every follower's RMS position error over the RMS window is known and at most ``max_rms_error_m`` (the experiment
  file's ``mission.max_rms_error_m``, copied into the summary by the report). The bound is judged only over a window
  that starts where convergence is expected (``rms_window_judged``: the file's ``mission.rms_window_start_s``, or an
  explicit ``--rms-window-start``); a formation shorter than twice that has its window cut to half its length, the
  initial convergence inside, and its RMS is reported but not judged (a note says so).

:func:`verdict_line` is the console's last line: ``OK: ...`` or ``FAILED: reason; reason; ...``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

# Time PX4 may take to confirm OFFBOARD after t0 before a vehicle's formation counts as late [s]: the mock takes
# about one control period plus its mode-switch delay (about 1 s); a real vehicle over radio a little more.
FORMATION_ENTRY_S = 3.0
# A vehicle ends its formation when its own clock passes t0 + duration; the recorder dates the state on receipt, so
# the change may be stamped a few samples early or late [s].
FORMATION_EXIT_SLACK_S = 0.5
DONE_PHASE = "DONE"
FORMATION_PHASE = "FORMATION"


@dataclass(frozen=True)
class Verdict:
    """Whether a flight did its job.

    Attributes:
        ok: True only when no rule of the module docstring is broken.
        reasons: one short text per broken rule (empty when ``ok``).
        notes: what was not judged, and why (a formation too short for the RMS bound).
    """

    ok: bool
    reasons: tuple[str, ...]
    notes: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """``{"ok": bool, "reasons": [str, ...], "notes": [str, ...]}`` for ``summary.json``."""
        return {"ok": self.ok, "reasons": list(self.reasons), "notes": list(self.notes)}


def _formation_span(events: Sequence[Mapping[str, Any]]) -> tuple[float | None, float | None]:
    """(entry, exit) of the first FORMATION stretch in ``events`` [s after t0]; exit None if it never left."""
    entered: float | None = None
    for ev in events:
        phase = ev.get("phase")
        if entered is None and phase == FORMATION_PHASE:
            entered = float(ev["t_s"])
        elif entered is not None and phase != FORMATION_PHASE:
            return entered, float(ev["t_s"])
    return entered, None


def _vehicle_reasons(name: str, entry: Mapping[str, Any], duration_s: float, landed_all: bool) -> list[str]:
    """What went wrong with one vehicle's mission (its summary entry: ``health_events``, ``final_phase``); after a
    land-all an early end of the formation is not repeated per vehicle (the land-all is the reason)."""
    out: list[str] = []
    events: Sequence[Mapping[str, Any]] = entry.get("health_events") or []
    failures = [f for ev in events for f in (ev.get("failures") or [])]
    if failures:
        out.append(f"{name} failed ({failures[0]})")
    entered, left = _formation_span(events)
    if entered is None:
        out.append(f"{name} never flew the formation")
    elif not -FORMATION_ENTRY_S <= entered <= FORMATION_ENTRY_S:
        out.append(f"{name} entered FORMATION at t0 + {entered:.1f} s, not at the start")
    elif left is not None and left < duration_s - FORMATION_EXIT_SLACK_S and not landed_all:
        out.append(f"{name} left FORMATION at t0 + {left:.1f} s of {duration_s:.1f} s")
    phase = entry.get("final_phase")
    if phase != DONE_PHASE and not failures:
        out.append(f"{name} ended in {phase or 'no known phase'}, not {DONE_PHASE}")
    return out


def flight_verdict(summary: Mapping[str, Any]) -> Verdict:
    """The verdict of one flight from its summary (``compute_summary``'s keys plus the runner's).

    Args:
        summary: ``summary.json`` content: ``ok``/``message``/``interrupted`` (runner; absent = no failure seen),
            ``lockstep``, ``error``, ``land_all`` (``t_s`` after t0 [s], ``reason``), ``duration_s`` [s],
            ``max_rms_error_m`` [m], ``leader`` and ``followers`` (per id: ``health_events``, ``final_phase``,
            ``rms_position_error_m`` [m]).
    """
    reasons: list[str] = []
    if summary.get("interrupted"):
        reasons.append("interrupted")
    elif summary.get("ok") is False:
        reasons.append(f"flight failed: {summary.get('message') or 'no message'}")
    faults = (summary.get("lockstep") or {}).get("fault_messages") or []
    if faults:
        reasons.append(f"lockstep fault: {faults[0]}")
    if summary.get("error"):
        reasons.append(str(summary["error"]))
    for land in summary.get("land_all") or []:
        reasons.append(f"land-all at t0 + {float(land.get('t_s', 0.0)):.1f} s (\"{land.get('reason', '')}\")")
        break  # the first one is why; the others repeat it
    landed_all = bool(summary.get("land_all"))
    duration = float(summary.get("duration_s") or 0.0)
    if not summary.get("error"):
        leader = summary.get("leader") or {}
        if leader:
            reasons += _vehicle_reasons(f"leader {leader.get('id', 1)}", leader, duration, landed_all)
        else:
            reasons.append("no leader in the summary")
        for k, entry in (summary.get("followers") or {}).items():
            reasons += _vehicle_reasons(f"follower {k}", entry, duration, landed_all)
    bound = summary.get("max_rms_error_m")
    notes: list[str] = []
    if bound is not None and summary.get("rms_window_judged") is False:
        start = float(summary.get("rms_window_start_s") or 0.0)
        notes.append(f"RMS bound not judged: the window from t0 + {start:.1f} s includes the initial convergence "
                     "(formation shorter than twice mission.rms_window_start_s)")
        bound = None
    for k, entry in (summary.get("followers") or {}).items():
        rms = entry.get("rms_position_error_m")
        if rms is None:
            if not summary.get("error"):
                reasons.append(f"follower {k}: no RMS error (no motion capture in the window)")
        elif bound is not None and not float(rms) <= float(bound):  # NaN fails too
            reasons.append(f"follower {k} RMS {float(rms):.2f} m > {float(bound):.3g} m")
    return Verdict(ok=not reasons, reasons=tuple(reasons), notes=tuple(notes))


def verdict_line(verdict: Verdict, n_vehicles: int) -> str:
    """The console's last line: ``[fly] OK: ...`` or ``[fly] FAILED: reason; reason``."""
    if verdict.ok:
        return (f"[fly] OK: all {n_vehicles} vehicles flew the formation and landed as planned, "
                + ("errors within bound" if not verdict.notes else "; ".join(verdict.notes)))
    return "[fly] FAILED: " + "; ".join(verdict.reasons)


__all__ = ["FORMATION_ENTRY_S", "FORMATION_EXIT_SLACK_S", "Verdict", "flight_verdict", "verdict_line"]
