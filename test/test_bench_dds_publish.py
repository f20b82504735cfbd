"""scripts/bench_dds_publish.py end to end, in its smallest case: it starts its reader, measures both shapes of a
frame and writes its section (the figures themselves are the benchmark's, not asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bpe_quadrotor_ros.analysis.doc_sections import MEASURE, sections

pytestmark = [pytest.mark.process, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def test_the_benchmark_measures_both_shapes_and_writes_its_section(tmp_path: Path) -> None:
    doc = tmp_path / "measurements.md"
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_dds_publish.py"), "--vehicles", "1",
                          "--readers", "1", "--seconds", "0.3", "--write-docs", str(doc)],
                         capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [line for line in sections(doc.read_text(), MEASURE)["dds_publish_cost"].splitlines()
            if line.startswith("| 1 |")]
    assert [r.split(" | ")[1:4] for r in rows] == [["2 topics (pose, twist)", "1", "2"], ["one message", "1", "1"]]
    for r in rows:  # every figure a number: the reader matched, took its frames and was measured
        assert all(float(x) == float(x) for x in r.strip("| ").split(" | ")[4:]), r
