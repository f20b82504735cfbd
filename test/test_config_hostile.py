"""Hostile and malformed experiment files (issue 9): each gives one ConfigError line naming the file and the key,
never a traceback, a hang or a memory blow-up. The loader bounds its work by construction (file size, alias
expansion, depth, scalar length), so these tests need no timeouts; the alias bombs also check peak memory."""

from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from bpe_quadrotor_ros.analysis import simulate as simulate_cli
from bpe_quadrotor_ros.config.fields import short
from bpe_quadrotor_ros.config.paths import config_dir
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import MAX_EXPANDED_CHARS, MAX_FILE_BYTES, load_config
from bpe_quadrotor_ros.errors import ConfigError
from bpe_quadrotor_ros.flight.launch_plan import EXECUTABLE_MODULES

SHIPPED = sorted(config_dir().glob("*.yaml"))
BASE = (config_dir() / "paper_s1.yaml").read_text()


def write(tmp_path: Path, text: str | bytes, name: str = "hostile.yaml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def refused(path: Path, pattern: str) -> str:
    """Loading ``path`` raises a one-line ConfigError that starts with the file and matches ``pattern``."""
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg and len(msg) < 600, msg
    return msg


def replaced(old: str, new: str, text: str = BASE) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


def bomb(levels: int = 9, width: int = 9) -> str:
    """A flow-style "billion laughs" value: width**levels strings once expanded."""
    parts = ["&a0 [" + ", ".join(["lol"] * width) + "]"]
    for k in range(1, levels):
        parts.append(f"&a{k} [" + ", ".join([f"*a{k - 1}"] * width) + "]")
    return "[" + ", ".join(parts) + "]"


# --------------------------------------------------------------------------------------------------------------
# The file itself
# --------------------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_binary_file_is_refused_with_the_file_name(tmp_path: Path) -> None:
    p = write(tmp_path, b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    refused(p, r"not a UTF-8 text file \(byte 0x89 at offset 0\)")


@pytest.mark.unit
def test_control_characters_are_malformed_yaml(tmp_path: Path) -> None:
    refused(write(tmp_path, "name: x\x00\x01\n"), r"malformed YAML")


@pytest.mark.unit
def test_oversized_file_is_refused_unread(tmp_path: Path) -> None:
    # the probe's 10 MB list under an unknown key: refused from its size, before any parsing
    p = write(tmp_path, BASE + "\nzzz: [" + "1, " * 3_500_000 + "1]\n")
    refused(p, rf"larger than {MAX_FILE_BYTES} bytes")


@pytest.mark.unit
def test_long_list_under_an_unknown_key_is_a_cheap_unknown_key_error(tmp_path: Path) -> None:
    msg = refused(write(tmp_path, BASE + "\nzzz: [" + "1, " * 40_000 + "1]\n"), r"hostile\.yaml: zzz: unknown key")
    assert "1, 1" not in msg


@pytest.mark.unit
def test_many_nodes_under_an_unknown_key_are_refused_by_size(tmp_path: Path) -> None:
    refused(write(tmp_path, BASE + "\nzzz: [" + "1," * 120_000 + "1]\n"), r"zzz: the document is too large")


@pytest.mark.unit
def test_huge_unknown_key_name_is_cut_in_the_message(tmp_path: Path) -> None:
    msg = refused(write(tmp_path, BASE + "\n" + "k" * 1000 + ": 1\n"), r"kkkk\.\.\.: unknown key")
    assert len(msg) < 400


# --------------------------------------------------------------------------------------------------------------
# Alias bombs, recursion, depth, long scalars
# --------------------------------------------------------------------------------------------------------------
BOMB_SITES: dict[str, Callable[[str], str]] = {
    "name": lambda b: replaced("name: paper_s1", f"name: {b}"),
    "description": lambda b: replaced('description: "', f'description: {b}\n_was: "'),
    "collision": lambda b: replaced("collision: ", f"collision: {b}\n_was: "),
    "defaults.gains.kp": lambda b: replaced("kp: 1.9", f"kp: {b}"),
    "agents[1]": lambda b: replaced("  - {id: 2", f"  - {b}\n  - {{id: 2"),
}


@pytest.mark.unit
@pytest.mark.parametrize("key", list(BOMB_SITES))
def test_alias_bomb_fails_fast_naming_the_key(tmp_path: Path, key: str) -> None:
    p = write(tmp_path, BOMB_SITES[key](bomb()))
    tracemalloc.start()
    try:
        msg = refused(p, r"the document is too large once its aliases are expanded")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    head = key.split(".")[0].split("[")[0]
    assert f": {head}" in msg, msg
    assert peak < 50e6, f"peak {peak / 1e6:.1f} MB"  # the expansion (9**9 strings) is never built


@pytest.mark.unit
def test_moderate_alias_reuse_is_fine(tmp_path: Path) -> None:
    # example_custom.yaml reuses a trajectory block by alias: aliases as such are allowed
    assert "*leader" in (config_dir() / "example_custom.yaml").read_text()
    load_config(config_dir() / "example_custom.yaml")


@pytest.mark.unit
def test_recursive_alias_is_refused(tmp_path: Path) -> None:
    refused(write(tmp_path, replaced("name: paper_s1", "name: &r [*r]")), r"name\[0\]: recursive alias")


@pytest.mark.unit
def test_deep_nesting_is_refused(tmp_path: Path) -> None:
    deep = "[" * 200 + "]" * 200
    refused(write(tmp_path, replaced("name: paper_s1", f"name: {deep}")), r"name(\[0\])+: nested deeper than|malformed")


@pytest.mark.unit
def test_long_scalar_is_refused_naming_the_key(tmp_path: Path) -> None:
    refused(write(tmp_path, replaced("name: paper_s1", "name: " + "x" * 20_000)), r"name: value at line \d+ is 20000")


@pytest.mark.unit
def test_large_value_is_cut_to_80_characters_in_the_message(tmp_path: Path) -> None:
    value = "[" + ", ".join(["a" * 50] * 500) + "]"
    msg = refused(write(tmp_path, replaced("name: paper_s1", f"name: {value}")), r"hostile\.yaml: name: expected a str")
    assert len(msg) < 200, msg


@pytest.mark.unit
def test_messages_from_the_trajectory_helpers_are_cut_too(tmp_path: Path) -> None:
    value = "[" + ", ".join(["a" * 50] * 500) + "]"
    msg = refused(write(tmp_path, replaced("scenario: paper_s1", f"scenario: {value}")), r"trajectory\.scenario")
    assert len(msg) <= 400, msg


@pytest.mark.unit
def test_short_is_bounded_and_cheap() -> None:
    nested: list[Any] = ["lol"] * 10
    for _ in range(8):
        nested = [nested] * 10  # 10**9 leaves shared: repr() would never return
    assert len(short(nested)) <= 80
    assert len(short("x" * 10**6)) <= 80
    assert len(short({str(k): k for k in range(10**5)})) <= 80


# --------------------------------------------------------------------------------------------------------------
# Numbers: sizes, ranges, seed
# --------------------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_huge_duration_is_refused_with_its_range(tmp_path: Path) -> None:
    for spelling in ("1.0e7", "1.0e+7", "10000000.0"):
        p = write(tmp_path, replaced("duration_s: 82.0", f"duration_s: {spelling}"))
        refused(p, r"mission\.duration_s: must be <= 86400 \(range \(0, 86400\] s\), got 1e\+07")


@pytest.mark.unit
def test_exponent_without_sign_or_dot_reads_as_a_float(tmp_path: Path) -> None:
    # YAML 1.1 makes "1e-3" / "1.0e7" strings ("expected a number, got str"); the loader reads them as floats
    cfg = load_config(write(tmp_path, replaced("duration_s: 82.0", "duration_s: 8.2e1")))
    assert cfg.mission.duration_s == 82.0


@pytest.mark.unit
def test_tiny_dt_is_refused(tmp_path: Path) -> None:
    for spelling in ("1e-300", "1.0e-300"):
        refused(write(tmp_path, replaced("dt: 0.1", f"dt: {spelling}")), r"sim\.dt: must be >= 1e-05 \(range")


@pytest.mark.unit
def test_huge_seed_is_refused_without_converting_it(tmp_path: Path) -> None:
    refused(write(tmp_path, replaced("seed: 0", "seed: " + "9" * 5000)), r"sim\.seed: integer at line \d+ has 5000")
    refused(write(tmp_path, replaced("seed: 0", f"seed: {2**64}")), r"sim\.seed: must be >= 0 and <= 2\*\*63 - 1")


RANGES = [
    ("control_hz: 100.0", "control_hz: 1.0e9", r"rates\.control_hz: must be <= 1000 \(range \(0, 1000\] Hz\)"),
    ("mocap_hz: 100.0", "mocap_hz: 5000.0", r"rates\.mocap_hz: must be <= 1000 \(range \(0, 1000\] Hz\)"),
    ("duration_s: 82.0", "duration_s: 1.0e9", r"mission\.duration_s: must be <= 86400"),
    ("rms_window_start_s: 10.0", "rms_window_start_s: 1.0e9", r"mission\.rms_window_start_s: must be <= 3600"),
    ("start_tolerance_m: 0.3", "start_tolerance_m: 1.0e6", r"mission\.start_tolerance_m: must be <= 1000"),
    ("dt: 0.1", "dt: 5.0", r"sim\.dt: must be <= 1 \(range \(0, 1\] s\)"),
    ("rate_tau: 0.0", "rate_tau: 100.0", r"sim\.rate_tau: must be <= 10"),
    ("initial_position_offset_m: 1.5", "initial_position_offset_m: 1.0e9", r"sim\.initial_position_offset_m"),
]


@pytest.mark.unit
@pytest.mark.parametrize(("old", "new", "pattern"), RANGES, ids=[r[0].split(":")[0] for r in RANGES])
def test_every_rate_duration_and_step_has_a_range(tmp_path: Path, old: str, new: str, pattern: str) -> None:
    refused(write(tmp_path, replaced(old, new)), pattern)


@pytest.mark.unit
def test_staleness_and_hold_have_ranges(tmp_path: Path) -> None:
    refused(write(tmp_path, replaced("staleness_s: 0.3", "staleness_s: 1.0e6")), r"safety\.staleness_s: must be <= 60")
    refused(
        write(tmp_path, replaced("hold_before_land_s: 2.0", "hold_before_land_s: 1.0e6")),
        r"safety\.hold_before_land_s: must be <= 3600 \(range \[0, 3600\] s\)",
    )


@pytest.mark.unit
def test_agent_count_is_bounded(tmp_path: Path) -> None:
    agents = "agents:\n" + "".join(f"  - {{id: {k}, role: follower, neighbours: [1]}}\n" for k in range(1, 300))
    lines = BASE.splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("agents:"))
    end = next(k for k in range(start + 1, len(lines)) if lines[k] and not lines[k].startswith((" ", "#")))
    text = "\n".join(lines[:start]) + "\n" + agents + "\n".join(lines[end:]) + "\n"
    refused(write(tmp_path, text), r"agents: at most 254 agents")


# --------------------------------------------------------------------------------------------------------------
# Duplicate keys, at any level
# --------------------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_duplicate_section_names_both_lines(tmp_path: Path) -> None:
    first = next(k for k, line in enumerate(BASE.splitlines(), 1) if line.startswith("safety:"))
    second = len(BASE.splitlines()) + 2
    p = write(tmp_path, BASE + "\nsafety: {staleness_s: 30.0}\n")
    refused(p, rf"hostile\.yaml: safety: duplicate key at line {second}, column 1 \(first at line {first}, column 1\)")


@pytest.mark.unit
def test_duplicate_nested_key_names_the_path(tmp_path: Path) -> None:
    p = write(tmp_path, replaced("control_hz: 100.0,", "control_hz: 100.0, control_hz: 5.0,"))
    refused(p, r"rates\.control_hz: duplicate key at line (\d+), column \d+ \(first at line \1, column \d+\)")


@pytest.mark.unit
def test_duplicate_key_in_an_agent(tmp_path: Path) -> None:
    refused(write(tmp_path, replaced("{id: 2,", "{id: 2, id: 3,")), r"agents\[1\]\.id: duplicate key")


@pytest.mark.unit
def test_duplicate_key_in_block_style(tmp_path: Path) -> None:
    text = "name: a\nmission:\n  duration_s: 10.0\n  rms_window_start_s: 1.0\n  duration_s: 20.0\n"
    refused(write(tmp_path, text), r"mission\.duration_s: duplicate key at line 5, column 3 \(first at line 3")


@pytest.mark.unit
def test_equal_keys_written_differently_are_duplicates(tmp_path: Path) -> None:
    text = "name: a\ntrajectory: {agents: {1: {type: static, point: [0, 0, 0]}, 0x1: {type: static}}}\n"
    refused(write(tmp_path, text), r"duplicate key 1 \(line 2, first at line 2\)")


@pytest.mark.unit
def test_merge_keys_may_be_overridden(tmp_path: Path) -> None:
    text = replaced("rates: {control_hz: 100.0, mocap_hz: 100.0}", "rates: {<<: {control_hz: 50.0}, control_hz: 100.0}")
    assert load_config(write(tmp_path, text)).rates.control_hz == 100.0


# --------------------------------------------------------------------------------------------------------------
# The executables: one line, exit code 2
# --------------------------------------------------------------------------------------------------------------
@pytest.mark.unit
def test_simulate_bad_file_is_one_line_rc_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for text in (b"\xff\xfe\x00binary", replaced("dt: 0.1", "dt: 1e-300").encode()):
        p = write(tmp_path, text)
        assert simulate_cli.main([str(p), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"simulate: error: {p}: ") and "\n" not in err, err


@pytest.mark.unit
def test_simulate_bounds_the_number_of_steps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [str(config_dir() / "paper_s1.yaml"), "--out", str(tmp_path / "out"), "--quiet", "--no-plots"]
    assert simulate_cli.main([*args, "--dt", "1e-5"]) == 2
    assert "steps, more than 2000000" in capsys.readouterr().err
    assert simulate_cli.main([*args, "--duration", "1e9"]) == 2
    assert "--duration must be in" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize(
    ("module", "params", "pattern"),
    [
        ("mock_vehicle", ["id:=abc"], "parameter id: must be an integer, got 'abc' (a string)"),
        ("mock_vehicle", ["id:=1", "mavlink_port_offset:=-5"], "mavlink_port_offset: must be >= 0"),
        ("mock_vehicle", ["id:=300"], "parameter id: must be <= 254 (range [1, 254]), got 300"),
        ("mock_fleet", ["ids:=[1]", "mavlink_port_offset:=-5"], "mavlink_port_offset: must be >= 0"),
    ],
)
def test_mock_bad_parameters_are_one_line_rc_2(module: str, params: list[str], pattern: str, ros_domain: int) -> None:
    argv = [sys.executable, "-m", EXECUTABLE_MODULES[module], "--ros-args"]
    for p in params:
        argv += ["-p", p]
    env = {**os.environ, "ROS_DOMAIN_ID": str(ros_domain)}
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60, env=env, check=False)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{module}: error: ") and pattern in lines[0], r.stderr


# --------------------------------------------------------------------------------------------------------------
# Seeded fuzz of the shipped configs
# --------------------------------------------------------------------------------------------------------------
_RETYPES: list[Any] = [None, "x", "", 1, -1, 0, 1.5, -1e300, 1e300, True, [], {}, [1, 2, 3], {"a": 1}, [[1]], 10**40]


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            out += _paths(v, (*prefix, k))
    return out


def _mutate_data(data: Any, rng: np.random.Generator) -> Any:
    paths = _paths(data)
    path = paths[int(rng.integers(len(paths)))]
    parent = data
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    op = int(rng.integers(3))
    if op == 0:  # drop
        del parent[key]
    elif op == 1:  # retype
        parent[key] = _RETYPES[int(rng.integers(len(_RETYPES)))]
    elif isinstance(parent, dict):  # rename to a near-miss
        parent[f"{key}x"] = parent.pop(key)
    else:
        parent.append(parent[key])
    return data


def _mutate_text(text: str, rng: np.random.Generator) -> bytes:
    raw = bytearray(text.encode())
    op = int(rng.integers(3))
    if op == 0:  # duplicate a line (a duplicate key at some level, or a repeated list item)
        lines = text.splitlines(keepends=True)
        k = int(rng.integers(len(lines)))
        lines.insert(k, lines[k])
        return "".join(lines).encode()
    for _ in range(int(rng.integers(1, 8))):
        pos = int(rng.integers(len(raw)))
        if op == 1:  # overwrite with random bytes
            raw[pos] = int(rng.integers(256))
        else:  # insert a YAML-significant character
            special = b"&*[]{}:,-!|>'\"#%@`\t\n"
            c = int(rng.integers(len(special)))
            raw[pos:pos] = special[c : c + 1]
    return bytes(raw)


@pytest.mark.slow
@pytest.mark.unit
def test_fuzzed_shipped_configs_are_valid_or_config_errors(tmp_path: Path, rng: np.random.Generator) -> None:
    originals = [(p, p.read_text()) for p in SHIPPED]
    outcomes = {"valid": 0, "refused": 0}
    for case in range(300):
        path, text = originals[case % len(originals)]
        if rng.random() < 0.5:
            data = _mutate_data(yaml.safe_load(text), rng)
            body: bytes = yaml.safe_dump(data, sort_keys=False).encode()
        else:
            body = _mutate_text(text, rng)
        p = write(tmp_path, body, f"fuzz_{case}_{path.name}")
        try:
            cfg = load_config(p)
        except ConfigError as exc:
            msg = str(exc)
            assert msg.startswith(f"{p}"), msg
            assert len(msg) < 2 * MAX_EXPANDED_CHARS
            outcomes["refused"] += 1
        else:
            assert isinstance(cfg, FormationConfig)
            outcomes["valid"] += 1
    assert outcomes["refused"] > 100 and outcomes["valid"] > 10, outcomes
