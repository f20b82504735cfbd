"""The interface package (``interfaces/bpe_quadrotor_interfaces``) as a ROS tool sees it: rosidl's introspection
from Python names every field with its type (what ``ros2 topic echo`` and the plotting tools read), every message
the formation sends to itself has the ``auth`` field, and the terms carry the fields the readers name."""

from __future__ import annotations

import pytest

from bpe_quadrotor_ros.ros.formation_msgs import TERMS_FIELDS

pytestmark = pytest.mark.ros

AUTHENTICATED = ("VehicleState", "FormationStart", "FormationLand", "LockstepAnswer")


def _fields(name: str) -> dict[str, str]:
    from bpe_quadrotor_interfaces import msg

    return dict(getattr(msg, name).get_fields_and_field_types())


def test_introspection_names_every_field_with_its_type() -> None:
    for name in ("Auth", "ControlTerms", *AUTHENTICATED):
        fields = _fields(name)
        print(f"{name}: {', '.join(f'{k} ({v})' for k, v in fields.items())}")
        assert fields and all(k and v for k, v in fields.items())
    assert _fields("Auth") == {"sender_id": "uint16", "counter": "uint64", "tag": "sequence<uint8>"}
    state = _fields("VehicleState")
    assert {"id": "uint16", "phase": "string", "healthy": "boolean", "faults": "sequence<string>",
            "t0": "double"}.items() <= state.items()
    assert _fields("FormationStart")["t0_ns"] == "int64" and _fields("FormationLand")["reason"] == "string"


def test_formation_messages_carry_the_auth_field_and_outputs_do_not() -> None:
    for name in AUTHENTICATED:
        assert _fields(name)["auth"] == "bpe_quadrotor_interfaces/Auth", name
    assert "auth" not in _fields("ControlTerms")


def test_terms_fields_are_the_readers_names_in_order() -> None:
    fields = _fields("ControlTerms")
    assert tuple(fields)[: len(TERMS_FIELDS)] == TERMS_FIELDS
    assert {"neighbours": "sequence<uint16>", "g_x": "sequence<double>", "g_y": "sequence<double>",
            "g_z": "sequence<double>"}.items() <= fields.items()
    assert fields["phase"] == "uint8" and fields["late"] == "boolean" and fields["late_ticks"] == "uint64"
