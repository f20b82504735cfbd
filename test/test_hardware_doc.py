"""docs/hardware.md against the code: every command it says runs here is run by a test, and its PX4 parameter table
is preflight's (names, types, PX4 defaults, the mock's values)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from bpe_quadrotor_ros.mock.px4_params import Px4Params
from bpe_quadrotor_ros.supervision.preflight import PARAM_RULES

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "hardware.md").read_text()

# Command of the guide (a line of a ```sh block) -> (test file, test function, fragments its code must contain).
RUN_BY: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "python -m bpe_quadrotor_ros.mock.fleet_node --ros-args -p config_file:=config/paper_flight.yaml": (
        "test_preflight_mock.py", "Fleet.__init__", ("bpe_quadrotor_ros.mock.fleet_node", "config_file:={CONFIG}")),
    "scripts/preflight config/paper_flight.yaml": (
        "test_preflight_mock.py", "preflight", ("PREFLIGHT", "config/paper_flight.yaml")),
    "python -c \"from pymavlink import mavutil; from bpe_quadrotor_ros.mavlink import px4; c = "
    "mavutil.mavlink_connection('udpin:127.0.0.1:14541'); c.wait_heartbeat(); c.mav.param_set_send(2, 1, "
    "b'EKF2_EV_CTRL', px4.int32_as_param_float(0), px4.MAV_PARAM_TYPE_INT32)\"": (
        "test_preflight_mock.py", "test_ekf2_ev_ctrl_set_to_0_over_mavlink_fails_naming_the_vehicle_and_the_parameter",
        ("mavlink_connection", "param_set_send(2, 1, b\"EKF2_EV_CTRL\", px4.int32_as_param_float(0)")),
    "python -m bpe_quadrotor_ros.mock.fleet_node --ros-args -p config_file:=config/paper_flight.yaml -p "
    "fault_mocap:=2:hz=50": ("test_preflight_mock.py", "test_motion_capture_at_50_hz_warns", ("fault_mocap:=2:hz=50",)),
    "python -m bpe_quadrotor_ros.mock.fleet_node --ros-args -p config_file:=config/paper_flight.yaml -p "
    "fault_mocap:=3:mirror_y": ("test_preflight_mock.py",
                                "test_motion_capture_mirrored_in_y_fails_the_estimator_agreement",
                                ("fault_mocap:=3:mirror_y",)),
    "scripts/fly config/paper_flight.yaml --duration 8 --mavlink-fault loss=0.1 --out runs/loss": (
        "test_hardware_flights.py", "test_a_flight_losing_10_percent_warns_on_the_console_and_in_the_summary",
        ('"--duration", "8", "--mavlink-fault", "loss=0.1"',)),
    "scripts/fly config/hover_leader.yaml --duration 10 --clock lockstep --mock-param all:thrust_scale=0.9 --out "
    "runs/hover": ("test_hardware_flights.py", "test_the_thrust_fit_finds_the_true_curve_of_a_mock_flight",
                   ('"--duration", "10", "--clock", "lockstep"', "all:thrust_scale=0.9", "config=HOVER")),
    "python scripts/fit_thrust_curve.py runs/hover --config config/hover_leader.yaml": (
        "test_hardware_flights.py", "test_the_thrust_fit_finds_the_true_curve_of_a_mock_flight",
        ("fit_thrust_curve.py", '"--config",', "str(HOVER)")),
}


def sh_commands(text: str) -> list[str]:
    """The lines of the guide's ```sh blocks (the commands it says run here)."""
    return [ln.strip() for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S)
            for ln in block.splitlines() if ln.strip()]


def function_source(test_file: str, name: str) -> str:
    """The source of function ``name`` (``Class.method`` for a method) of a test file, its decorators included."""
    source = (ROOT / "test" / test_file).read_text()
    scope: ast.AST = ast.parse(source)
    *owners, func = name.split(".")
    for owner in owners:
        scope = next(n for n in ast.walk(scope) if isinstance(n, ast.ClassDef) and n.name == owner)
    for node in ast.walk(scope):
        if isinstance(node, ast.FunctionDef) and node.name == func:
            first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
            return "\n".join(source.splitlines()[first - 1:node.end_lineno])
    raise AssertionError(f"{test_file} has no function {name}")


def test_every_command_that_runs_here_is_run_by_a_test() -> None:
    commands = sh_commands(DOC)
    assert commands and set(commands) == set(RUN_BY), set(commands) ^ set(RUN_BY)
    for cmd, (test_file, name, fragments) in RUN_BY.items():
        body = function_source(test_file, name)
        missing = [f for f in fragments if f not in body]
        assert not missing, f"{name} in {test_file} does not run {cmd!r}: {missing}"


def test_the_px4_parameter_table_is_preflights() -> None:
    section = DOC.split('<a id="s3"></a>')[1].split('<a id="s4"></a>')[0]
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in section.splitlines()
            if ln.startswith("| `")]
    table = {r[0].strip("`"): r for r in rows}
    assert list(table) == [r.name for r in PARAM_RULES]
    mock = Px4Params()
    for rule in PARAM_RULES:
        row = table[rule.name]
        assert row[1].split()[0] == {6: "INT32", 9: "REAL32"}[rule.param_type], rule.name
        assert float(row[2].split()[0]) == float(rule.px4_default), rule.name
        if rule.name != "MPC_THR_HOVER":  # the mock's is its vehicle's own hover thrust
            assert float(row[5].split()[0]) == float(getattr(mock, rule.name)), rule.name


def test_the_guide_cites_sections_that_exist() -> None:
    anchors = set(re.findall(r'<a id="(s\d+)"></a>', DOC))
    assert set(re.findall(r"\]\(#(s\d+)\)", DOC)) <= anchors
    px4 = (ROOT / "docs" / "px4.md").read_text()
    cited = {int(n) for n in re.findall(r"docs/px4\.md sections? (\d+)", DOC)}
    present = {int(n) for n in re.findall(r'<a id="s(\d+)"></a>', px4)}
    assert cited and cited <= present
