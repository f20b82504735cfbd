"""scripts/soak.py's judgement of a long flight: the memory slope per simulated hour, the count bounds, the window
(the formation phase, after a warm-up), and the names it gives processes. The flight itself is the script's job."""

from __future__ import annotations

from pathlib import Path

import pytest
from fakes import load_script

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
soak = load_script(ROOT / "scripts" / "soak.py")


def track(rss: list[float], fds: list[int] | None = None, threads: list[int] | None = None,
          dt: float = 10.0) -> object:
    n = len(rss)
    return soak.Track("formation", [dt * i for i in range(n)], rss, fds or [20] * n, threads or [16] * n)


def test_slope_is_the_least_squares_one() -> None:
    assert soak.slope([0, 1, 2, 3], [1.0, 3.0, 5.0, 7.0]) == pytest.approx(2.0)
    assert soak.slope([5.0], [1.0]) == 0.0
    assert soak.slope([2.0, 2.0], [1.0, 9.0]) == 0.0


def test_flat_memory_and_counts_pass() -> None:
    v = soak.judge(track([80.0, 80.2, 79.9, 80.1] * 10), 2.0, max_rss_growth_mb=10.0, max_count_change=2)
    assert v["ok"], v["why"]
    assert abs(v["rss_growth_mb_per_sim_h"]) < 10.0


def test_memory_growth_is_scaled_to_simulated_hours() -> None:
    # 0.01 MB per wall second at 2x real time: 0.005 MB per simulated second, 18 MB per simulated hour.
    rss = [80.0 + 0.01 * 10.0 * i for i in range(40)]
    v = soak.judge(track(rss), 2.0, max_rss_growth_mb=10.0, max_count_change=2, warmup_fraction=0.0)
    assert v["rss_growth_mb_per_sim_h"] == pytest.approx(18.0)
    assert not v["ok"] and "memory grows 18.0 MB per simulated hour (bound 10)" in v["why"]


def test_a_descriptor_or_thread_leak_fails() -> None:
    n = 40
    v = soak.judge(track([80.0] * n, fds=[20 + i // 4 for i in range(n)]), 2.0, max_rss_growth_mb=10.0,
                   max_count_change=2)
    assert not v["ok"] and "open files moved by" in v["why"]
    v = soak.judge(track([80.0] * n, threads=[16 + i // 10 for i in range(n)]), 2.0, max_rss_growth_mb=10.0,
                   max_count_change=2, warmup_fraction=0.0)
    assert not v["ok"] and "threads moved by 3 (bound 2)" in v["why"]


def test_only_the_window_after_its_warm_up_is_judged() -> None:
    # Start-up: threads and memory climb for the first 100 s; the formation runs from 100 s to 390 s.
    rss = [40.0 + i for i in range(10)] + [50.0] * 30
    threads = list(range(7, 17)) + [16] * 30
    v = soak.judge(track(rss, threads=threads), 2.0, max_rss_growth_mb=10.0, max_count_change=2,
                   window=(100.0, 390.0))
    assert v["ok"], v["why"]
    v = soak.judge(track(rss, threads=threads), 2.0, max_rss_growth_mb=10.0, max_count_change=2)
    assert not v["ok"]  # the whole track: the start-up counts


def test_a_process_never_sampled_in_the_window_fails() -> None:
    v = soak.judge(track([80.0] * 5), 2.0, max_rss_growth_mb=10.0, max_count_change=2, window=(500.0, 900.0))
    assert not v["ok"] and v["why"] == "never sampled during the flight"


def test_the_formation_starts_at_the_first_all_formation_status_line(tmp_path: Path) -> None:
    log = tmp_path / "console.log"
    log.write_text("[fly] t=   8.7 s  v1 OFFBOARD | v2 FORMATION | v3 FORMATION  (19 topics recorded)\n")
    assert not soak.in_formation(log)
    log.write_text(log.read_text() + "[fly] t=  10.7 s  v1 FORMATION | v2 FORMATION | v3 FORMATION  (19 topics)\n")
    assert soak.in_formation(log)
    assert not soak.in_formation(tmp_path / "absent.log")


def test_processes_get_their_executable_names() -> None:
    def cmd(*argv: str) -> bytes:
        return b"\0".join(a.encode() for a in argv) + b"\0"

    assert soak.process_name(cmd("/v/bin/python", "-m", "bpe_quadrotor_ros.mock.fleet_node", "--ros-args")) == \
        "mock_fleet"
    assert soak.process_name(cmd("/v/bin/python3.11", "-m", "bpe_quadrotor_ros.flight.fly_cli", "x.yaml")) == "fly"
    assert soak.process_name(cmd("/install/lib/bpe_quadrotor_ros/formation", "--ros-args")) == "formation"
    assert soak.process_name(b"") == "?"
