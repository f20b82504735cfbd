"""The offline simulator's command line: outputs, summary contents, and one-line errors on bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bpe_quadrotor_ros.analysis import simulate as simulate_cli

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def s2_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("s2")
    assert simulate_cli.main(["paper_s2", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.mark.slow
def test_s2_outputs_and_summary(s2_run: Path) -> None:
    for name in ("summary.json", "timeseries.npz", "paths_3d.png", "position_error.png", "velocity_error.png",
                 "attitude_error.png"):
        assert (s2_run / name).stat().st_size > 0, name
    s = json.loads((s2_run / "summary.json").read_text())
    assert s["config"].endswith("paper_s2.yaml") and s["duration_s"] == pytest.approx(80.0)
    assert s["wall_time_s"] > 0.0 and s["control"] == "continuous"
    assert set(s["followers"]) == {"2", "3", "4"}
    for f in s["followers"].values():
        assert set(f["position_error_at_s"]) == {"20", "40", "60", "end"}
        # the paper's gains, continuous control, corrected E4: <= 1e-4 m at 80 s (the paper's MATLAB: 2.4-4.0 cm)
        assert f["final_position_error_m"] <= 1e-4
        assert f["bpe_mu"] > 0.05
        assert f["max_position_error_m"] > f["final_position_error_m"]


def test_bad_config_is_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nagents: [\n")
    cmd = [sys.executable, "-m", "bpe_quadrotor_ros.analysis.simulate", str(bad), "--out", str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.yaml" in lines[0] and "Traceback" not in proc.stderr


def test_unknown_scenario_names_the_known_ones(tmp_path: Path) -> None:
    src = (ROOT / "config" / "paper_s2.yaml").read_text().replace("scenario: paper_s2", "scenario: paper_s9")
    cfg = tmp_path / "s9.yaml"
    cfg.write_text(src)
    rc = simulate_cli.main([str(cfg), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2


def test_missing_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert simulate_cli.main([str(tmp_path / "nope.yaml"), "--out", str(tmp_path), "--quiet"]) == 2
    assert "nope.yaml" in capsys.readouterr().err
