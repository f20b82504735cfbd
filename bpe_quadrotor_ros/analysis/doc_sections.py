"""Generated sections of the Markdown docs: text between ``<!-- BEGIN {kind} {name} -->`` and
``<!-- END {kind} {name} -->``.

Two kinds live in ``docs/``: ``params`` (the parameter tables of ``docs/parameters.md``, rendered from the
declarations) and ``measure`` (the measurement tables of ``docs/measurements.md``, written by the scripts that
measure them). A measurement section holds its date, the machine, the version of the code (``git describe``), the
command that regenerates it and the table::

    <!-- BEGIN measure tick_cost -->
    - measured: 2026-12-16
    - machine: 2 cores, ..., Linux x86_64, Python 3.12, reference loop 11.2 ms, load average 0.50 at the end
    - version: `09c45f5`
    - command: `python scripts/bench_tick.py --n 2000 --write-docs`

    | stage | median [us] | p99 [us] |
    ...
    <!-- END measure tick_cost -->

A section assembled by hand from several runs says so with ``- hand-assembled from:`` lines instead of
``- command:`` (one per command that was run).
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from bpe_quadrotor_ros.errors import InputError

MEASURE = "measure"
_SECTION = re.compile(
    r"<!-- BEGIN (?P<kind>[\w-]+) (?P<name>[\w.-]+) -->\n(?P<body>.*?)<!-- END (?P=kind) (?P=name) -->", re.DOTALL)
_FIELD = re.compile(r"^- (?P<key>measured|machine|version|command|hand-assembled from): (?P<value>.+)$", re.MULTILINE)


def begin_marker(kind: str, name: str) -> str:
    """``<!-- BEGIN {kind} {name} -->``."""
    return f"<!-- BEGIN {kind} {name} -->"


def end_marker(kind: str, name: str) -> str:
    """``<!-- END {kind} {name} -->``."""
    return f"<!-- END {kind} {name} -->"


def replace_section(text: str, kind: str, name: str, body: str) -> str:
    """``text`` with the lines between the section's BEGIN and END markers replaced by ``body`` (a newline is added
    if ``body`` lacks one). Raises InputError naming the section when a marker is missing, doubled or out of order."""
    begin, end = begin_marker(kind, name), end_marker(kind, name)
    for marker in (begin, end):
        count = text.count(marker)
        if count != 1:
            raise InputError(f"section {kind} {name!r}: {'no' if count == 0 else count} '{marker}' marker"
                             f"{'' if count == 0 else 's'} (exactly one BEGIN and one END are needed)")
    start = text.index(begin) + len(begin)
    stop = text.index(end)
    if stop < start:
        raise InputError(f"section {kind} {name!r}: '{end}' comes before '{begin}'")
    if body and not body.endswith("\n"):
        body += "\n"
    return text[:start] + "\n" + body + text[stop:]


def sections(text: str, kind: str) -> dict[str, str]:
    """Name -> body of every well-formed section of ``kind`` in ``text``."""
    return {m["name"]: m["body"] for m in _SECTION.finditer(text) if m["kind"] == kind}


def fields(body: str) -> dict[str, list[str]]:
    """The ``- key: value`` lines of a measurement section (``measured``, ``machine``, ``version``, ``command``,
    ``hand-assembled from``), key -> values in order; the first backticked text of a value is the value."""
    out: dict[str, list[str]] = {}
    for m in _FIELD.finditer(body):
        value = m["value"].strip()
        if m["key"] in ("version", "command", "hand-assembled from"):
            cmd = re.match(r"`([^`]+)`", value)
            value = cmd.group(1) if cmd else value
        out.setdefault(m["key"], []).append(value)
    return out


REFERENCE_LOOP_N = 200_000  # iterations of :func:`reference_loop_ms`'s loop


def reference_loop_ms(rounds: int = 5) -> float:
    """CPU time [ms] of a fixed pure-Python loop, best of ``rounds``: how fast this machine runs Python now.

    On a shared virtual machine the same code may cost twice as much CPU in one minute as in the next (the host's
    other tenants): the figure tells a reader of a measurement section which speed the machine had when it was
    written.
    """
    best = math.inf
    for _ in range(rounds):
        t = time.process_time()
        acc = 0
        for i in range(REFERENCE_LOOP_N):
            acc += i * i
        best = min(best, time.process_time() - t)
    return 1e3 * best


def machine_description() -> str:
    """Cores, CPU model, OS and Python of this machine, its speed now (:func:`reference_loop_ms`) and its load,
    in one line."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    parts = [f"{os.cpu_count()} cores"] + ([model] if model else [])
    parts.append(f"{platform.system()} {platform.machine()}, Python {platform.python_version()}")
    parts.append(f"reference loop {reference_loop_ms():.1f} ms")
    try:
        load = os.getloadavg()
        parts.append(f"load average {load[0]:.2f} at the end")
    except OSError:
        pass
    return ", ".join(parts)


def code_version(where: Path | str = ".") -> str:
    """``git describe --always --dirty`` of the checkout holding ``where`` ("unknown" outside one)."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(where).resolve(),
                             capture_output=True, text=True, timeout=10.0)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that ran this script, as a user types it from the repository root:
    ``python scripts/NAME.py ARGS`` (arguments shell-quoted)."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0])
    shown = f"scripts/{script.name}" if script.resolve().parent.name == "scripts" else str(script)
    return shlex.join(["python", shown, *argv[1:]])


def measurement_body(table_markdown: str, commands: Sequence[str], date: str, machine: str, version: str, *,
                     hand_assembled: bool = False) -> str:
    """The text of a measurement section (between its markers)."""
    key = "hand-assembled from" if hand_assembled else "command"
    lines = [f"- measured: {date}", f"- machine: {machine}", f"- version: `{version}`",
             *(f"- {key}: `{c}`" for c in commands), ""]
    return "\n".join(lines) + "\n" + table_markdown.strip("\n") + "\n"


def write_measurement(path: Path | str, name: str, table_markdown: str, command: str, date: str | None = None, *,
                      machine: str | None = None) -> None:
    """Write measurement section ``name`` of the Markdown file ``path`` (docs/measurements.md): the table, today's
    date (or ``date``, ISO), this machine (or ``machine``), the code's version (:func:`code_version` of ``path``)
    and the ``command`` that regenerates it. A section that does not exist yet is appended under a heading of its
    name; the text around the markers is kept."""
    path = Path(path)
    if not re.fullmatch(r"[\w.-]+", name):
        raise InputError(f"measurement section name {name!r}: letters, digits, '_', '-' and '.' only")
    if "`" in command:
        raise InputError(f"measurement {name!r}: the command may not contain a backtick: {command!r}")
    date = date or datetime.datetime.now(datetime.UTC).date().isoformat()
    body = measurement_body(table_markdown, [command], date, machine or machine_description(),
                            code_version(path.parent))
    text = path.read_text() if path.exists() else "# Measurements\n"
    if begin_marker(MEASURE, name) not in text and end_marker(MEASURE, name) not in text:
        text = text.rstrip("\n") + f"\n\n## {name}\n\n{begin_marker(MEASURE, name)}\n{end_marker(MEASURE, name)}\n"
    path.write_text(replace_section(text, MEASURE, name, body))
    print(f"{path}: measurement section {name!r} written")
