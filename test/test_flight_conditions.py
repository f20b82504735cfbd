"""Flights in the arena's conditions (``fly --conditions arena``, lockstep): the conditions reach the mocks, the link
faults are applied on simulated time by the fleet, and the flight repeats to the last digit (the gusts, the motion-
capture noise and the link's decisions are seeded).

Two short lockstep flights of ``paper_flight`` (leased ROS domains and MAVLink port offsets). Every process
they start is ended by fly's runner, which the test ends by its process group if it hangs.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from harness import Allocator, finish_flight

from bpe_quadrotor_ros.flight.fly_cli import child_environment

pytestmark = pytest.mark.flight

pytest.importorskip("rosgraph_msgs.msg")

DURATION = 6.0
FLIGHT_TIMEOUT_S = 400.0  # [s, wall] a loaded machine is slow in lockstep, never wrong


def _fly(out: Path, domain: int, offset: int) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.flight.fly_cli", "paper_flight", "--duration", str(DURATION),
           "--out", str(out), "--clock", "lockstep", "--conditions", "arena", "--domain-id", str(domain),
           "--port-offset", str(offset), "--no-plots"]
    fly = subprocess.Popen(cmd, env=child_environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    text, timed_out = finish_flight(fly, FLIGHT_TIMEOUT_S)
    if timed_out:
        pytest.fail(f"arena flight timed out after {FLIGHT_TIMEOUT_S} s:\n{text[-3000:]}")
    (out / "fly.out").write_text(text)
    assert fly.returncode == 0, text[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory,
            module_alloc: Allocator) -> Iterator[tuple[Path, dict[str, Any], dict[str, Any]]]:
    base = tmp_path_factory.mktemp("arena")
    first = _fly(base / "first", module_alloc.domain(), module_alloc.port_offset())
    second = _fly(base / "second", module_alloc.domain(), module_alloc.port_offset())
    yield base, first, second


def test_the_arena_reaches_the_mocks_and_the_link_faults_act_on_simulated_time(
        flights: tuple[Path, dict[str, Any], dict[str, Any]]) -> None:
    base, first, _ = flights
    assert first["ok"], first["message"]
    cond = first["conditions"]
    assert cond["name"] == "arena" and cond["parts"] == ["aero", "wind", "motor", "mocap", "link"]
    plan = json.loads((base / "first" / "plan.json").read_text())
    fleet = next(p for p in plan["processes"] if p["name"] == "mock_fleet")
    params = fleet["parameters"]
    assert params["drag_rotor_xy"] == pytest.approx(0.1831) and params["mocap_latency_s"] == 0.008
    assert params["mavlink_fault_down"] == "loss=0.01,delay_s=0.003,jitter_s=0.012"
    assert not any(p["name"] == "relay" for p in plan["processes"])  # in lockstep the fleet applies the faults
    log = (base / "first" / "logs" / "mock_fleet.log").read_text()
    assert "MAVLink faults on the fleet's clock" in log
    m = re.search(r"link up: (\d+) lost of (\d+); link down: (\d+) lost of (\d+)", log)
    assert m is not None, log[-2000:]
    up_lost, up_all, down_lost, down_all = (int(g) for g in m.groups())
    assert up_all > 500 and down_all > 500  # every datagram went through the model
    assert 0 < up_lost < 0.03 * up_all and 0 < down_lost < 0.03 * down_all  # 1 % loss


def test_an_arena_flight_repeats_to_the_last_digit(flights: tuple[Path, dict[str, Any], dict[str, Any]]) -> None:
    _, first, second = flights
    assert second["ok"], second["message"]
    assert first["relative_errors"] == second["relative_errors"]
    for k in first["followers"]:
        for key in ("rms_position_error_m", "final_position_error_m", "max_collision_term_mps2"):
            assert first["followers"][k][key] == second["followers"][k][key], (k, key)
