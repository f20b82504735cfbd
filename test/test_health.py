"""Pure tests of failure propagation (``health``): parsing states, judging watched vehicles, who watches whom."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.supervision.health import (
    MAX_PHASE_CHARS,
    MAX_STATE_ITEMS,
    MAX_STATE_TEXT,
    PeerState,
    Verdict,
    dependents,
    leader_land_all,
    parse_state,
    peer_verdict,
    state_staleness_s,
    watched_ids,
)

pytestmark = pytest.mark.unit


def state(k: int, phase: str = "FORMATION", t: float = 10.0, healthy: bool = True, failed: bool = False,
          faults: tuple[str, ...] = (), armed: bool = True) -> PeerState:
    return PeerState(id=k, phase=phase, healthy=healthy, failed=failed, faults=faults, ready=True, t=t, armed=armed)


def msg(**fields: object) -> SimpleNamespace:
    """A VehicleState-like object (the pure reader needs only its attributes)."""
    base: dict[str, object] = {"id": 2, "phase": "READY", "ready": False, "healthy": False, "faults": [],
                               "failures": [], "armed": True}
    return SimpleNamespace(**{**base, **fields})


def test_parse_state_reads_what_watchers_need() -> None:
    s = parse_state(msg(phase="SAFE_HOLD", faults=["vehicle 1 state stale (0.40 s)"], failures=["FORMATION: x"]),
                    12.5)
    assert s == PeerState(2, "SAFE_HOLD", False, True, ("vehicle 1 state stale (0.40 s)",), False, 12.5, True)
    assert not parse_state(msg(phase="WAIT_LINK", armed=False), 0.0).armed
    minimal = parse_state(msg(id=3), 1.0)
    assert not minimal.healthy and not minimal.failed and not minimal.ready


@pytest.mark.parametrize(("fields", "match"), [
    ({"phase": "x" * (MAX_PHASE_CHARS + 1)}, "phase of 33 characters"),
    ({"faults": ["f"] * (MAX_STATE_ITEMS + 1)}, "65 faults"),
    ({"failures": ["y" * (MAX_STATE_TEXT + 1)]}, "a failure longer than"),
    ({"id": "two"}, "ValueError"),
    ({"phase": None, "faults": None}, "TypeError"),
])
def test_parse_state_refuses_hostile_fields_with_a_reason(fields: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        parse_state(msg(**fields), 0.0)


def test_parse_state_bounds_what_it_keeps() -> None:
    s = parse_state(msg(faults=["y" * 300] * 10, failures=["x"]), 0.0)
    assert len(s.faults) == 8 and all(len(f) == 200 for f in s.faults)
    assert s.failed


def test_verdict_per_watched_vehicle() -> None:
    now = 10.1
    states = {
        1: state(1),  # healthy, fresh
        2: state(2, t=9.0),  # stale
        3: state(3, "SAFE_HOLD"),
        4: state(4, "LANDING", failed=True),
        5: state(5, "LANDING"),  # planned landing
        6: state(6, "FORMATION", healthy=False, faults=("own motion capture stale",)),
        7: state(7, "READY", healthy=False),  # a fault while holding before the start: its own business
        8: state(8, "EXTERNAL"),
        9: state(9, "DONE", t=2.0),  # finished long ago: its process stopped publishing, its last word stands
        11: state(11, "FAILED", t=2.0, failed=True),
        12: state(12, "TAKEOFF"),  # a controller restarted after the start
        13: state(13, "WARP"),
    }
    v = peer_verdict(now, (*range(1, 14),), states, staleness_s=0.3, started=True)
    assert v.faults == (
        "vehicle 2 state stale (1.10 s)", "vehicle 3 SAFE_HOLD", "vehicle 4 LANDING",
        "vehicle 6 unhealthy (own motion capture stale)", "vehicle 8 EXTERNAL", "vehicle 10 state never received",
        "vehicle 11 FAILED", "vehicle 12 in TAKEOFF after the start", "vehicle 13 reports an unknown phase 'WARP'",
    )
    assert v.ended == (5, 9) and v.missing == ()
    # before the start: a vehicle never heard from withholds readiness only; ground phases are normal
    before = peer_verdict(now, [1, 10, 12], states, 0.3, started=False)
    assert before == Verdict(missing=(10,))
    assert peer_verdict(now, [], states, 0.3, True) == Verdict()


def test_state_staleness_is_never_shorter_than_the_publication_allows() -> None:
    assert state_staleness_s(0.8) == 0.8
    assert state_staleness_s(0.3) == pytest.approx(0.5)  # 5 periods of the 10 Hz state topic
    v = peer_verdict(10.45, [1], {1: state(1, t=10.0)}, staleness_s=0.3, started=True)
    assert v == Verdict()  # 0.45 s of silence (a GC pause, a repaired sample): not yet a failure
    v = peer_verdict(10.55, [1], {1: state(1, t=10.0)}, staleness_s=0.3, started=True)
    assert v.faults == ("vehicle 1 state stale (0.55 s)",)
    assert peer_verdict(math.nan, [1], {1: state(1)}, 0.3, True).faults == ("vehicle 1 state stale (nan s)",)
    # a planned landing whose state then stops (the controller died while landing) is a failure again
    assert peer_verdict(11.0, [1], {1: state(1, "LANDING", t=10.0)}, 0.3, True).faults == (
        "vehicle 1 state stale (1.00 s)",)


def test_a_stale_vehicle_not_armed_yet_delays_the_start_and_an_armed_one_fails() -> None:
    """Before the start, a vehicle silent in WAIT_LINK or PRESTREAM (its ground computer stalled) is not ready,
    not failed; from ARMING on, or after the start, the same silence is a failure."""
    quiet = {1: state(1, "WAIT_LINK", t=9.0, armed=False), 2: state(2, "PRESTREAM", t=9.0, armed=False),
             3: state(3, "ARMING", t=9.0, armed=False), 4: state(4, "TAKEOFF", t=9.0), 5: state(5, "PRESTREAM"),
             6: state(6, "WAIT_LINK", t=9.0)}  # 6: a controller restarted under a vehicle that is still armed
    before = peer_verdict(10.1, [1, 2, 3, 4, 5, 6], quiet, 0.3, started=False)
    assert before.missing == (1, 2)
    assert before.faults == ("vehicle 3 state stale (1.10 s)", "vehicle 4 state stale (1.10 s)",
                             "vehicle 6 state stale (1.10 s)")
    after = peer_verdict(10.1, [1, 2], quiet, 0.3, started=True)
    assert after.faults == ("vehicle 1 state stale (1.10 s)", "vehicle 2 state stale (1.10 s)")
    assert peer_verdict(math.nan, [2], quiet, 0.3, started=False).faults == ("vehicle 2 state stale (nan s)",)


def test_who_watches_whom() -> None:
    ids = (1, 2, 3, 4)
    assert watched_ids(3, "follower", (1, 2), 1, ids, "dependents") == (1, 2)
    assert watched_ids(4, "follower", (3,), 1, ids, "dependents") == (1, 3)  # the leader, always
    assert watched_ids(1, "leader", (), 1, ids, "dependents") == ()
    assert watched_ids(1, "leader", (), 1, ids, "all") == (2, 3, 4)


def test_dependents_follow_the_sensing_graph() -> None:
    graph = {1: (), 2: (1,), 3: (1, 2), 4: (3,), 5: (1,)}
    assert dependents(graph, [2]) == {3, 4}
    assert dependents(graph, [1]) == {2, 3, 4, 5}
    assert dependents(graph, [5]) == frozenset()
    assert dependents(graph, [4]) == frozenset()


def test_the_leader_announces_land_all() -> None:
    none = Verdict()
    bad = Verdict(faults=("vehicle 3 FAILED",))
    assert leader_land_all("leader", ("FORMATION: own motion capture stale",), none, "dependents") == (
        "leader failed: FORMATION: own motion capture stale")
    assert leader_land_all("leader", (), bad, "dependents") is None
    assert leader_land_all("leader", (), bad, "all") == "safety.on_failure all: vehicle 3 FAILED"
    assert leader_land_all("follower", ("x",), bad, "all") is None


def test_the_leader_lands_everyone_when_a_vehicle_fails_before_the_start() -> None:
    """Whatever the policy: the formation needs every vehicle ready, so it cannot start without the failed one."""
    states = {2: state(2, "READY"), 3: state(3, "FAILED", failed=True)}
    prestart = peer_verdict(10.0, [2, 3], states, 0.3, started=False)
    assert leader_land_all("leader", (), Verdict(), "dependents", prestart) == (
        "the formation cannot start: vehicle 3 FAILED")
    fine = peer_verdict(10.0, [2], states, 0.3, started=False)
    assert leader_land_all("leader", (), Verdict(), "dependents", fine) is None
