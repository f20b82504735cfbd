"""fly refuses a bad command line before it starts anything: one line on stderr, exit 2, no process, no folder.

Every case runs fly's ``main()`` in this process; each is refused before a ROS domain is reserved or a process
started (no domain id or port offset of this file is ever used).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bpe_quadrotor_ros.flight.fly_cli import build_parser, check_against_config, check_numbers, main

pytestmark = pytest.mark.unit

FILE = "<a file>"  # placeholders the test replaces with paths in its tmp_path
UNDER_FILE = "<under a file>"

CASES = {
    "timeout negative": (["--timeout", "-3"], "--timeout: must be a finite number in (0, "),
    "timeout nan": (["--timeout", "nan"], "--timeout: must be a finite number"),
    "timeout inf": (["--timeout", "inf"], "--timeout: must be a finite number"),
    "duration zero": (["--duration", "0"], "--duration: must be a finite number in (0, 86400]"),
    "duration nan": (["--duration", "nan"], "--duration: must be a finite number"),
    "duration text": (["--duration", "abc"], "argument --duration: invalid float value: 'abc'"),
    "rms window nan": (["--rms-window-start", "nan"], "--rms-window-start: must be a finite number"),
    "rms window negative": (["--rms-window-start", "-1"], "--rms-window-start: must be a finite number in [0, "),
    "rms window past the formation": (["--duration", "8", "--rms-window-start", "8"],
                                      "--rms-window-start: must be below the formation's 8 s"),
    "fault seed negative": (["--mavlink-fault-seed", "-1"], "--mavlink-fault-seed: must be a finite number in [0, "),
    "fault delay huge": (["--mavlink-fault", "delay_s=1e9"], "fault delay_s: at most 10 s, got 1000000000.0"),
    "fault jitter nan": (["--mavlink-fault", "jitter_s=nan"], "fault jitter_s: must be a finite number >= 0"),
    "fault unknown": (["--mavlink-fault", "lag=1"], "fault 'lag=1': expected NAME=VALUE"),
    "port offset past UDP": (["--port-offset", "70000"], "--port-offset: must be a finite number in [0, 65535]"),
    "port offset negative": (["--port-offset", "-1"], "--port-offset: must be a finite number in [0, 65535]"),
    "port offset puts ports past UDP": (["--port-offset", "51000"], "--port-offset: 51000 puts vehicle ports up to"),
    "domain id negative": (["--domain-id", "-1"], "--domain-id: must be a finite number in [0, 232]"),
    "domain id too large": (["--domain-id", "300"], "--domain-id: must be a finite number in [0, 232]"),
    "live port past UDP": (["--live", "70000"], "--live: must be a finite number in [0, 65535]"),
    "record every zero": (["--record-every", "0"], "--record-every: must be a finite number in [1, 1000]"),
    "record every text": (["--record-every", "1.5"], "argument --record-every: invalid int value: '1.5'"),
    "out an existing file": (["--out", FILE], "exists and is not a folder"),
    "out /dev/null": (["--out", "/dev/null"], "--out /dev/null: exists and is not a folder"),
    "out under a file": (["--out", UNDER_FILE], "is not a folder"),
    "node param not a float": (["--node-param", "2:kp=abc"],
                               "--node-param 2:kp: parameter kp: must be a float, got 'abc'"),
    "node param out of range": (["--node-param", "all:staleness_s=-0.5"], "--node-param all:staleness_s: parameter"),
    "node param unknown": (["--node-param", "2:kpp=1.0"], "follower / leader has no parameter 'kpp' (did you mean"),
    "node param malformed": (["--node-param", "2:kp"], "argument --node-param: '2:kp': expected ID:NAME=VALUE"),
    "mock param an integer": (["--mock-param", "all:mass_scale=0"], "--mock-param all:mass_scale: parameter "
                              "mass_scale: must be a float (write 1.0, not 1), got 0"),
    "mock param zero": (["--mock-param", "all:mass_scale=0.0"], "parameter mass_scale: must be > 0, got 0.0"),
    "mock param unknown": (["--mock-param", "all:nosuch=1.0"], "mock_fleet has no parameter 'nosuch'"),
    # per vehicle on the wall clock the mocks are mock_vehicle processes: the fleet's ids is not theirs
    "mock param of the other mock": (["--layout", "per-vehicle", "--mock-param", "2:ids=[2]"],
                                     "mock_vehicle has no parameter 'ids'"),
    "fault items past their caps": (["--clock", "lockstep", "--mavlink-fault", "delay_s=11"], "10"),
}


@pytest.mark.parametrize(("argv", "expected"), CASES.values(), ids=CASES.keys())
def test_a_bad_command_line_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   argv: list[str], expected: str) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder\n")
    argv = [str(a_file) if a == FILE else str(a_file / "sub") if a == UNDER_FILE else a for a in argv]
    out = [] if "--out" in argv else ["--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as stop:  # argparse's refusals exit; fly's own return 2
        raise SystemExit(main(["paper_flight", *out, *argv]))
    err = capsys.readouterr().err
    print(f"{' '.join(argv)} -> exit {stop.value.code}: {err.strip()}")
    assert stop.value.code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("fly: ") and expected in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing was written


@pytest.mark.parametrize(("env", "expected"), [
    ({"BPE_FLY_PORT_OFFSET": "70000"}, "fly: port offset 70000: must put every MAVLink port in 1-65535"),
    ({"BPE_FLY_PORT_OFFSET": "-5"}, "fly: port offset -5: must put every MAVLink port in 1-65535"),
    ({"BPE_FLY_DOMAIN_ID": "300"}, "fly: ROS domain id 300: must be in 0-232"),
    ({"BPE_FLY_DOMAIN_ID": "x"}, "must be integers"),
])
def test_a_bad_isolation_environment_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch, env: dict[str, str],
                                                            expected: str) -> None:
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    code = main(["paper_flight", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    print(f"{env} -> exit {code}: {err.strip()}")
    assert code == 2 and len(err.splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_the_documented_examples_pass_the_checks(tmp_path: Path) -> None:
    from bpe_quadrotor_ros.config.yaml_loader import load_config

    config = load_config(Path(__file__).resolve().parents[1] / "config" / "paper_flight.yaml")
    for argv in (["--node-param", "3:kp=0.5", "--node-param", "all:staleness_s=0.5", "--mock-param",
                  "all:mocap_pos_std=0.002", "--timeout", "30", "--rms-window-start", "2", "--duration", "8",
                  "--port-offset", "4400", "--mavlink-fault-seed", "3", "--live", "0", "--record-every", "10"],
                 ["--layout", "per-vehicle", "--mock-param", "2:initial_yaw_deg=10.0", "--node-param",
                  "2:use_sim_time=false"]):
        args = build_parser().parse_args(["paper_flight", "--out", str(tmp_path), *argv])
        check_numbers(args)
        check_against_config(args, config)
