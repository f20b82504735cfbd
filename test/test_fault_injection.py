"""The mocks' fault injection for tests (``fault_refuse_modes``): parsed strictly, handed to the right vehicle."""

from __future__ import annotations

import pytest

from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.mock.fleet_node import parse_refuse_modes
from bpe_quadrotor_ros.mock.vehicle_core import MockVehicleCore, VehicleSpec

pytestmark = pytest.mark.unit


def test_refuse_modes_are_parsed_per_vehicle() -> None:
    assert parse_refuse_modes("") == ()
    assert parse_refuse_modes("1:OFFBOARD, 3:hold,1:LAND") == ((1, ("OFFBOARD", "LAND")), (3, ("HOLD",)))


@pytest.mark.parametrize("text", ["OFFBOARD", "x:OFFBOARD", "1:WARP", "1:", ":OFFBOARD"])
def test_bad_refuse_modes_name_the_parameter(text: str) -> None:
    with pytest.raises(ConfigError, match="fault_refuse_modes"):
        parse_refuse_modes(text)


def test_the_vehicle_core_hands_them_to_its_autopilot() -> None:
    core = MockVehicleCore(VehicleSpec(vehicle_id=2, refuse_modes=("OFFBOARD",)), now=0.0)
    assert core.autopilot.refused_modes == frozenset({"OFFBOARD"})
    assert MockVehicleCore(VehicleSpec(vehicle_id=2), now=0.0).autopilot.refused_modes == frozenset()


def test_a_fault_for_a_vehicle_not_simulated_is_refused() -> None:
    from types import SimpleNamespace

    from bpe_quadrotor_ros.mock.fleet_node import check_fault_ids

    c = SimpleNamespace(refuse_modes=((1, ("OFFBOARD",)), (9, ("HOLD",))), mocap_faults=())
    with pytest.raises(ConfigError, match=r"vehicle\(s\) \[9\] are not simulated here"):
        check_fault_ids(c, [1, 2, 3])  # type: ignore[arg-type]
    check_fault_ids(c, [1, 9])  # type: ignore[arg-type]
    c = SimpleNamespace(refuse_modes=(), mocap_faults=((7, (("hz", 50.0),)),))
    with pytest.raises(ConfigError, match=r"vehicle\(s\) \[7\] are not simulated here"):
        check_fault_ids(c, [1, 2, 3])  # type: ignore[arg-type]
