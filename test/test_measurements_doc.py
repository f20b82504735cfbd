"""docs/measurements.md: every measurement section is well formed, dated and regenerable, and every script that can
regenerate one has its section; the section library (analysis/doc_sections.py) replaces exactly what it should."""

from __future__ import annotations

import datetime
import re
import shlex
from pathlib import Path

import pytest
from fakes import load_script

from bpe_quadrotor_ros.analysis.doc_sections import (
    MEASURE,
    command_line,
    fields,
    machine_description,
    measurement_body,
    reference_loop_ms,
    replace_section,
    sections,
    write_measurement,
)

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "measurements.md"
SCRIPTS = ROOT / "scripts"
MARKER = re.compile(r"<!-- (BEGIN|END) (\S+) (\S+) -->")
PATH = re.compile(r"(?:^|[\s=])((?:scripts|test)/[\w./-]+)")


def writes_docs(script: Path) -> bool:
    """Whether a script offers ``--write-docs`` and writes through ``write_measurement``."""
    text = script.read_text(errors="replace")
    return '"--write-docs"' in text and "write_measurement" in text


def problems(text: str) -> list[str]:
    """Everything wrong with the measurement sections of ``text`` (empty: nothing)."""
    out: list[str] = []
    open_name: str | None = None
    seen: set[str] = set()
    for m in MARKER.finditer(text):
        what, kind, name = m.groups()
        if kind != MEASURE:
            out.append(f"marker of another kind {kind!r} in docs/measurements.md: {m.group(0)}")
            continue
        if what == "BEGIN":
            if open_name is not None:
                out.append(f"BEGIN {name} inside the open section {open_name}")
            if name in seen:
                out.append(f"section {name} twice")
            open_name = name
            seen.add(name)
        else:
            if open_name != name:
                out.append(f"END {name} does not close the open section {open_name}")
            open_name = None
    if open_name is not None:
        out.append(f"section {open_name} has no END marker")
    body = sections(text, MEASURE)
    if set(body) != seen:
        out.append(f"sections without a matching END: {sorted(seen - set(body))}")
    for name, b in body.items():
        f = fields(b)
        dates = f.get("measured", [])
        if len(dates) != 1:
            out.append(f"{name}: {len(dates)} 'measured' dates, one needed")
        else:
            try:
                datetime.date.fromisoformat(dates[0])
            except ValueError:
                out.append(f"{name}: the date {dates[0]!r} is not YYYY-MM-DD")
        if len(f.get("machine", [])) != 1:
            out.append(f"{name}: no 'machine' line")
        if len(f.get("version", [])) != 1:
            out.append(f"{name}: no 'version' line")
        if "|---" not in b:
            out.append(f"{name}: no table")
        commands, hand = f.get("command", []), f.get("hand-assembled from", [])
        if bool(commands) == bool(hand):
            out.append(f"{name}: needs either one 'command' or 'hand-assembled from' lines")
        if len(commands) > 1:
            out.append(f"{name}: {len(commands)} commands; one regenerates a section")
        for cmd in commands:
            paths = PATH.findall(cmd)
            script = ROOT / paths[0] if paths else None
            if script is None or not script.is_file() or script.parent != SCRIPTS:
                out.append(f"{name}: the command {cmd!r} names no script of scripts/")
            elif not writes_docs(script):
                out.append(f"{name}: {paths[0]} has no --write-docs")
            elif "--write-docs" not in shlex.split(cmd):
                out.append(f"{name}: the command {cmd!r} does not pass --write-docs")
        for cmd in hand:
            paths = PATH.findall(cmd)
            if not paths or not all((ROOT / p).is_file() for p in paths):
                out.append(f"{name}: the hand-assembled command {cmd!r} names no existing script or test")
    return out


def test_every_section_has_markers_a_date_and_a_command_of_an_existing_script() -> None:
    text = DOC.read_text()
    assert sections(text, MEASURE), "docs/measurements.md has no measurement section"
    assert problems(text) == []


def test_every_script_with_write_docs_has_its_section() -> None:
    body = sections(DOC.read_text(), MEASURE)
    named = {Path(p).name for b in body.values() for c in fields(b).get("command", []) for p in PATH.findall(c)}
    scripts = sorted(p.name for p in SCRIPTS.glob("*.py") if writes_docs(p))
    assert scripts, "no script has --write-docs"
    assert [s for s in scripts if s not in named] == []


def test_the_measuring_scripts_all_write_their_docs() -> None:
    expected = {"bench_formation.py", "bench_lockstep.py", "bench_main_job.py", "bench_mock.py", "bench_sim.py",
                "bench_tick.py", "compare_lockstep.py", "error_budget.py", "fault_sweep.py"}
    assert {p.name for p in SCRIPTS.glob("*.py") if writes_docs(p)} >= expected


def test_the_checks_catch_a_broken_doc() -> None:
    text = DOC.read_text()
    name = next(iter(sections(text, MEASURE)))
    assert problems(text.replace(f"<!-- END measure {name} -->", "", 1))  # unclosed
    body = sections(text, MEASURE)[name]
    assert problems(text.replace(body, body.replace("- measured: ", "- measured: yesterday ", 1), 1))
    bogus = measurement_body("| a |\n|---|\n| 1 |", ["python scripts/no_such_script.py --write-docs"],
                             "2026-01-01", "m", "v")
    assert problems(replace_section(text, MEASURE, name, bogus))
    no_option = measurement_body("| a |\n|---|\n| 1 |", ["python scripts/bench_tick.py"], "2026-01-01", "m", "v")
    assert problems(replace_section(text, MEASURE, name, no_option))


def test_replace_section_round_trips_and_leaves_the_rest_alone() -> None:
    text = "intro\n<!-- BEGIN measure a -->\nold\n<!-- END measure a -->\nmiddle\n<!-- BEGIN measure b -->\nkeep\n" \
           "<!-- END measure b -->\nend\n"
    new = replace_section(text, MEASURE, "a", "| x |\n|---|\n| 1 |")
    assert sections(new, MEASURE) == {"a": "| x |\n|---|\n| 1 |\n", "b": "keep\n"}
    assert new.startswith("intro\n") and "\nmiddle\n" in new and new.endswith("end\n")
    assert replace_section(new, MEASURE, "a", "old\n") == text  # round trip
    assert replace_section(new, MEASURE, "a", "| x |\n|---|\n| 1 |\n") == new  # idempotent
    assert replace_section(text, MEASURE, "a", "") == text.replace("old\n", "")


@pytest.mark.parametrize("broken", [
    "no markers at all\n",
    "<!-- BEGIN measure a -->\nbody\n",
    "body\n<!-- END measure a -->\n",
    "<!-- END measure a -->\n<!-- BEGIN measure a -->\n",
    "<!-- BEGIN measure a -->\n<!-- END measure a -->\n<!-- BEGIN measure a -->\n<!-- END measure a -->\n",
])
def test_replace_section_fails_naming_the_section(broken: str) -> None:
    with pytest.raises(ValueError, match=r"measure 'a'"):
        replace_section(broken, MEASURE, "a", "x\n")


def test_replace_section_is_per_kind() -> None:
    text = "<!-- BEGIN params a -->\nold\n<!-- END params a -->\n"
    with pytest.raises(ValueError, match="measure 'a'"):
        replace_section(text, MEASURE, "a", "x")
    assert replace_section(text, "params", "a", "x") == "<!-- BEGIN params a -->\nx\n<!-- END params a -->\n"


def test_write_measurement_appends_then_replaces_a_section(tmp_path: Path) -> None:
    doc = tmp_path / "measurements.md"
    doc.write_text("# Measurements\n\nprose stays\n")
    write_measurement(doc, "bench_x", "| a |\n|---|\n| 1 |", "python scripts/bench_x.py --write-docs",
                      date="2026-12-16", machine="test machine")
    write_measurement(doc, "bench_y", "| b |\n|---|\n| 2 |", "python scripts/bench_y.py --write-docs")
    write_measurement(doc, "bench_x", "| a |\n|---|\n| 3 |", "python scripts/bench_x.py --n 5 --write-docs",
                      date="2026-12-17", machine="test machine")
    text = doc.read_text()
    assert text.startswith("# Measurements\n\nprose stays\n") and text.count("## bench_x") == 1
    body = sections(text, MEASURE)
    assert set(body) == {"bench_x", "bench_y"}
    f = fields(body["bench_x"])
    assert f["measured"] == ["2026-12-17"] and f["machine"] == ["test machine"] and len(f["version"]) == 1
    assert f["command"] == ["python scripts/bench_x.py --n 5 --write-docs"]
    assert body["bench_x"].rstrip().endswith("| 3 |") and "| 1 |" not in body["bench_x"]
    assert fields(body["bench_y"])["measured"] == [datetime.datetime.now(datetime.UTC).date().isoformat()]
    with pytest.raises(ValueError, match="name"):
        write_measurement(doc, "bad name", "| a |", "python scripts/bench_x.py --write-docs")


def test_command_line_is_what_a_user_types_from_the_root() -> None:
    assert command_line([str(SCRIPTS / "bench_tick.py"), "--n", "2000", "--write-docs"]) == \
        "python scripts/bench_tick.py --n 2000 --write-docs"
    assert command_line(["scripts/error_budget.py", "--mock", "runs/a b"]) == \
        "python scripts/error_budget.py --mock 'runs/a b'"


def test_the_machine_line_says_how_fast_the_machine_runs_python_now() -> None:
    ms = reference_loop_ms(rounds=2)
    assert 0.0 < ms < 10_000.0
    assert re.search(r", reference loop \d+\.\d ms(, |$)", machine_description())


def test_a_script_regenerates_its_section(tmp_path: Path) -> None:
    """scripts/error_budget.py --write-docs end to end (a short budget), into a copy of docs/measurements.md."""
    doc = tmp_path / "measurements.md"
    doc.write_text(DOC.read_text())
    eb = load_script(SCRIPTS / "error_budget.py")
    assert eb.main(["--duration", "1", "--rms-window-start", "0.5", "--write-docs", str(doc)]) == 0
    text = doc.read_text()
    assert problems(text) == []
    body = sections(text, MEASURE)["error_budget"]
    assert fields(body)["command"] == ["python scripts/error_budget.py --duration 1 --rms-window-start 0.5 "
                                       f"--write-docs {doc}"]
    assert "| offline: command held at 33 Hz" in body
    others = {k: v for k, v in sections(DOC.read_text(), MEASURE).items() if k != "error_budget"}
    assert {k: v for k, v in sections(text, MEASURE).items() if k != "error_budget"} == others


def _table_lines(md: str) -> list[str]:
    return [line for line in md.splitlines() if line.startswith("|")]


def test_the_scripts_format_their_tables() -> None:
    """Each script's table formatter on synthetic figures: a Markdown table, one row per flight or run."""
    import argparse

    main_job = load_script(SCRIPTS / "bench_main_job.py")
    runs = [{"ok": True, "cpu_pct": 35.0 + k, "command_pct": 28.0 + k, "idle_pct": 70.0, "late": k, "ticks": 1000,
             "rms_m": [0.014, 0.025]} for k in range(3)]
    args = argparse.Namespace(layout="fleet", busy=1, duration=30.0, dds="udp")
    md = main_job.docs_table(runs, args)
    assert len(_table_lines(md)) == 3 and "| 3/3 |" in md and "1.4-1.4, 2.5-2.5" in md and "| 29 (max 30) |" in md
    assert main_job.section_name(args) == "main_job_30s_busy1"
    assert main_job.section_name(argparse.Namespace(layout="per-vehicle", busy=0, duration=130.0, dds="shm")) == \
        "main_job_130s_per_vehicle_shm"

    formation = load_script(SCRIPTS / "bench_formation.py")
    flight = {"n": 12, "ok": True, "late": 0, "ticks": 3959, "late_fraction": 0.0, "stale": False, "cpu_pct": 108.0,
              "timing": {"period_error_ms": {"p50": 0.17, "p99": 2.3}, "neighbour_pose_age_ms": {"median": 4.8}},
              "rms_max_m": 0.2939, "within_bound": False}
    md = formation.docs_table([(flight, True), ({**flight, "n": 15, "cpu_pct": None, "timing": {}}, False)])
    assert len(_table_lines(md)) == 4
    assert "| 12 | yes | 0 of 3959 (0.00 %) | no | 108 | 9.0 | 0.2 / 2.3 | 4.8 / n/a | 29.4 (no) | yes |" in md

    lockstep = load_script(SCRIPTS / "bench_lockstep.py")
    rows = [{"n": 3, "ok": True, "rtf": 3.39, "sim_s": 25.0, "lockstep_wall_s": 7.4,
             "cpu_ms_per_vehicle_per_sim_s": 113.0, "rms_max_m": 0.006, "faults": None, "within_bound": True},
            {"n": 30, "ok": False, "rtf": None, "sim_s": 0.0, "lockstep_wall_s": None,
             "cpu_ms_per_vehicle_per_sim_s": None, "rms_max_m": None, "faults": ["vehicle 7: no answer"]}]
    md = lockstep.docs_table(rows)
    assert len(_table_lines(md)) == 4 and "| 3 | yes | 3.39x | 25.0 | 7.4 | 113 | 0.6 (yes) | none |" in md
    assert lockstep.section_name(argparse.Namespace(duration=20.0, cpus="0,1", dds="udp")) == "lockstep_20s_cpus0_1"

    mock = load_script(SCRIPTS / "bench_mock.py")
    md = mock.docs_table({"parked": 4.0, "position": 40.0, "rates": 43.0},
                         [("mock_vehicle", 1, "idle", [14.0, 15.0, 13.0], None),
                          ("mock_fleet", 3, "stream", [13.0, 12.0, 14.0], True)])
    assert "| `mock_fleet` | 3 | stream | 13.0 | 13.0, 12.0, 14.0 | yes |" in md and "| n/a |" in md

    sweep = load_script(SCRIPTS / "fault_sweep.py")
    md = sweep.table([{"axis": "loss", "value": 0.05, "rms_error_m": {"2": 0.013, "3": None}, "first_fault": None,
                       "outcome": "flew", "px4_failsafes": 0, "crashed": []}])
    assert "| MAVLink packet loss, each direction | 5 % | flew | 1.3 / - | - | 0 | none |" in md

    compare = load_script(SCRIPTS / "compare_lockstep.py")
    result = {"config": "paper_flight", "n": 3, "duration_s": 30.0, "pass": True, "track_difference_m": 1.3e-9,
              "flight_key": "k", "lockstep": {"rtf": 4.1, "cpu_ms_per_vehicle_per_sim_s": 89.0},
              "followers": {str(k): {"rms_ratio": r, "final_ratio": 2.0 - r, "flight_rms_m": 0.004 * k,
                                     "flight_final_m": 0.005 * k} for k, r in ((2, 1.0), (3, 0.99999), (4, 1.0))},
              "variants": [{"label": "  the real-time mock model instead", "rms_ratio_median": 2.7}]}
    name, md = compare.docs_section([result, result])
    assert name == "compare_lockstep_n3_30s"
    assert ("| paper_flight | 3 | 30 | 1.00000 (0.99999) | 1.00000 (1.00001) | 1.3e-09 | 2.70 | 4.1 | 89 "
            "| yes (20%) |") in md
    assert "2 flights" in md and "bit-identical" in md
