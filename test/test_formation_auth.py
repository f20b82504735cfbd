"""The formation's message tags: the pure rules (``supervision.auth``) and their use on typed messages
(``ros.auth``): a good tag passes once; a tampered field, a replay, a wrong key, a missing tag, a sender not allowed
on the topic, and an old recording replayed into a fresh receiver are refused and counted with the topic."""

from __future__ import annotations

import os

import pytest

from bpe_quadrotor_ros.supervision.auth import (
    FORMATION_KEY_LABEL,
    NEW_STREAM_WINDOW_NS,
    Counter,
    TagChecker,
    TagVerdict,
    formation_key,
    tag,
)

NOW = 1_797_000_000 * 10**9  # a wall clock [ns since 1970]
KEY = formation_key(bytes(range(32)))


@pytest.mark.unit
def test_formation_key_is_derived_not_the_mavlink_key() -> None:
    mavlink = bytes(range(32))
    assert len(KEY) == 32 and KEY != mavlink and formation_key(mavlink) == KEY
    assert formation_key(bytes(32 * [7])) != KEY and FORMATION_KEY_LABEL in b"bpe_quadrotor_ros formation messages v1"


@pytest.mark.unit
def test_a_good_tag_passes_once_and_a_replay_is_refused() -> None:
    c = TagChecker(KEY)
    body = b"state of vehicle 2, counter NOW"
    good = tag(KEY, "VehicleState", body)
    assert c.check("/vehicle2/state", "VehicleState", 2, NOW, good, body, NOW) is TagVerdict.OK
    verdict = c.check("/vehicle2/state", "VehicleState", 2, NOW, good, body, NOW)
    print(f"replayed state: {verdict.value}")
    assert verdict is TagVerdict.REPLAY
    assert c.refused == {("/vehicle2/state", TagVerdict.REPLAY): 1} and c.total_refused() == 1


@pytest.mark.unit
@pytest.mark.parametrize(("case", "expected"), [
    ("tampered", TagVerdict.BAD_TAG),
    ("wrong key", TagVerdict.BAD_TAG),
    ("missing", TagVerdict.MISSING),
    ("short", TagVerdict.BAD_TAG),
    ("other type", TagVerdict.BAD_TAG),
    ("wrong sender", TagVerdict.WRONG_SENDER),
    ("old recording", TagVerdict.REPLAY),
])
def test_bad_tags_are_refused_and_counted(case: str, expected: TagVerdict) -> None:
    c = TagChecker(KEY)
    body, sender, counter, type_name = b"t0 = 12.5 s", 1, NOW, "FormationStart"
    got = tag(KEY, type_name, body)
    if case == "tampered":
        body = b"t0 = 99.5 s"
    elif case == "wrong key":
        got = tag(formation_key(os.urandom(32)), type_name, body)
    elif case == "missing":
        got = b""
    elif case == "short":
        got = got[:16]
    elif case == "other type":  # a land-all's tag does not pass for a start
        got = tag(KEY, "FormationLand", body)
    elif case == "wrong sender":  # a vehicle's valid tag, but only the leader may send the start
        sender, got = 2, tag(KEY, type_name, body)
    elif case == "old recording":  # a fresh receiver: a tag older than the window is a replay of another flight
        counter = NOW - NEW_STREAM_WINDOW_NS - 1
    verdict = c.check("/formation/start", type_name, sender, counter, got, body, NOW, frozenset({1}))
    print(f"{case}: {verdict.value}")
    assert verdict is expected
    assert c.refused == {("/formation/start", expected): 1}


@pytest.mark.unit
def test_a_forged_huge_counter_cannot_lock_a_sender_out() -> None:
    c = TagChecker(KEY)
    body = b"x"
    assert c.check("/t", "T", 1, 2**63, b"\x00" * 32, body, NOW) is TagVerdict.BAD_TAG  # checked before the counter
    assert c.check("/t", "T", 1, NOW, tag(KEY, "T", body), body, NOW) is TagVerdict.OK


@pytest.mark.unit
def test_streams_are_per_topic_and_sender() -> None:
    c = TagChecker(KEY)
    good = tag(KEY, "T", b"x")
    for topic, sender in (("/a", 1), ("/a", 2), ("/b", 1)):
        assert c.check(topic, "T", sender, NOW, good, b"x", NOW) is TagVerdict.OK


@pytest.mark.unit
def test_counter_never_goes_backwards() -> None:
    c = Counter()
    assert c.next(NOW) == NOW
    assert c.next(NOW - 10**9) == NOW + 1  # the wall clock stepped back
    assert c.next(NOW + 5) == NOW + 5


@pytest.mark.ros
def test_the_tag_survives_serialisation_whatever_the_padding() -> None:
    """rclpy leaves CDR padding uninitialised: the tag is over canonical field bytes, so a state serialised,
    received and checked by another process verifies."""
    from bpe_quadrotor_interfaces.msg import VehicleState
    from fakes import state_msg
    from rclpy.serialization import deserialize_message, serialize_message

    from bpe_quadrotor_ros.ros.auth import FormationAuth, canonical

    sender, receiver = FormationAuth(KEY, 2), FormationAuth(KEY, 3)
    for k in range(20):
        msg = sender.seal(state_msg({"id": 2, "phase": "FORMATION", "faults": ["x" * k], "t": 0.1 * k,
                                     "rejected_samples": {"/a": "b"}}), "/vehicle2/state")
        got = deserialize_message(serialize_message(msg), VehicleState)
        assert canonical(got) == canonical(msg)
        assert receiver.check(got, "/vehicle2/state", frozenset({2})).accepted, k


@pytest.mark.ros
def test_sealed_typed_messages_verify_and_tampering_is_refused() -> None:
    from bpe_quadrotor_interfaces.msg import FormationStart
    from rclpy.serialization import deserialize_message, serialize_message

    from bpe_quadrotor_ros.ros.auth import FormationAuth
    from bpe_quadrotor_ros.ros.formation_msgs import land_message, start_message

    clock = [NOW]
    leader = FormationAuth(KEY, 1, wall_ns=lambda: clock[0])
    follower = FormationAuth(KEY, 2, wall_ns=lambda: clock[0])
    msg = leader.seal(start_message(12.5), "/formation/start")
    assert msg.auth.sender_id == 1 and msg.auth.counter == NOW and len(msg.auth.tag) == 32
    received = deserialize_message(serialize_message(msg), FormationStart)  # as a subscriber gets it
    assert follower.check(received, "/formation/start", frozenset({1})).accepted
    assert len(msg.auth.tag) == 32  # the check leaves the message as it was
    assert follower.check(msg, "/formation/start", frozenset({1})) is TagVerdict.REPLAY
    clock[0] += 1
    forged = leader.seal(start_message(12.5), "/formation/start")
    forged.t0_ns += 10**9
    assert follower.check(forged, "/formation/start", frozenset({1})) is TagVerdict.BAD_TAG
    stranger = FormationAuth(None, 1).seal(land_message("spoofed"), "/formation/land")
    assert follower.check(stranger, "/formation/land", frozenset({1, 0})) is TagVerdict.MISSING
    assert follower.refused() == {"/formation/land: no tag": 1, "/formation/start: bad tag": 1,
                                  "/formation/start: replayed or old counter": 1}
    unkeyed = FormationAuth(None, 2)
    assert unkeyed.check(stranger, "/formation/land").accepted and unkeyed.refused() == {}  # as without signing
