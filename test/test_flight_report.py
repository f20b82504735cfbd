"""flight_report: metrics from a synthetic MCAP recording whose answers are known (no processes, no DDS)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import state_msg
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.recorder import McapSink
from bpe_quadrotor_ros.flight.report import compute_summary, format_summary, read_recording, write_report
from bpe_quadrotor_ros.ros.formation_msgs import start_message, terms_message
from bpe_quadrotor_ros.ros.io import fill_pose, sec_to_stamp

pytestmark = pytest.mark.ros

T0 = 1_700_000_000.0  # formation start [s, UNIX]
DURATION = 8.0
FIELDS = ["t", "t_formation", "u_c_x", "u_c_y", "u_c_z", "min_distance", "late", "tick_period_s", "newest_pose_age_s"]


def _offset(k: int, tf: float) -> np.ndarray:
    """Synthetic tracking error of vehicle k at formation time tf [m, NED]: follower 3 decays from 0.4 m to 0.02."""
    if k == 3:
        return np.array([0.02 + 0.38 * math.exp(-tf), 0.0, 0.0])
    return np.array([0.0, 0.01, 0.0])


RECEIVE_LATENCY_NS = 1_500_000  # publish -> DDS receive in the "polled" recording [ns]


class _PolledWriter:
    """Writes like the polling recorder: per topic, in batches of one poll period (file order is then not
    log-time order across topics), log time = receive time (stamp + latency), publish time = the stamp."""

    def __init__(self, sink: McapSink, batch: int) -> None:
        self.sink, self.batch = sink, batch
        self.queued: dict[str, list[tuple[bytes, int]]] = {}
        self.steps = 0

    def write(self, topic: str, data: bytes, t_ns: int) -> None:
        self.queued.setdefault(topic, []).append((data, t_ns))

    def step(self) -> None:
        self.steps += 1
        if self.steps % self.batch == 0:
            self.flush()

    def flush(self) -> None:
        for topic, items in self.queued.items():
            for data, t_ns in items:
                self.sink.write(topic, data, t_ns + RECEIVE_LATENCY_NS, t_ns)
        self.queued = {}


@pytest.fixture(scope="module", params=["direct", "polled"])
def flight(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FormationConfig]:
    """The synthetic flight, written in time order ("direct") or as the polling recorder writes it ("polled")."""
    cfg = load_config(resolve_config("paper_flight"))
    out = tmp_path_factory.mktemp(f"report_{request.param}")
    sink = McapSink(out / "flight.mcap")
    for k in (1, 2, 3):
        sink.add_channel(f"/vehicle{k}/mocap/pose", "geometry_msgs/msg/PoseStamped")
        sink.add_channel(f"/vehicle{k}/state", "bpe_quadrotor_interfaces/msg/VehicleState")
        sink.add_channel(f"/vehicle{k}/control/terms", "bpe_quadrotor_interfaces/msg/ControlTerms")
    sink.add_channel("/formation/start", "bpe_quadrotor_interfaces/msg/FormationStart")
    sink.write("/formation/start", serialize_message(start_message(T0)), int((T0 - 1.0) * 1e9))
    polled = _PolledWriter(sink, batch=10) if request.param == "polled" else None
    write = polled.write if polled is not None else sink.write
    for step in range(-100, int((DURATION + 1.0) * 100)):  # 100 Hz from 1 s before t0 to 1 s after the end
        tf = step / 100.0
        p_star = cfg.trajectory.sample(max(tf, 0.0))[0]
        t_ns = int((T0 + tf) * 1e9)
        for k in (1, 2, 3):
            msg = fill_pose(PoseStamped(), p_star[k - 1] + _offset(k, max(tf, 0.0)), np.eye(3))
            msg.header.stamp = sec_to_stamp(T0 + tf)
            write(f"/vehicle{k}/mocap/pose", serialize_message(msg), t_ns)
            if step % 3 == 0:  # ~33 Hz terms and state
                late = 1.0 if (k == 2 and step in (300, 303)) else 0.0
                uc = 0.5 if (k == 3 and step == 201) else 0.1 * k
                values = [T0 + tf, tf if tf >= 0 else math.nan, uc, 0.0, 0.0, 1.0, late, 0.0303 + 0.001 * (step % 2),
                          0.004]
                terms = terms_message({**dict(zip(FIELDS, values, strict=True)), "stream": 2.0}, (), ())
                write(f"/vehicle{k}/control/terms", serialize_message(terms), t_ns)
                phase = "READY" if tf < 0 else ("FORMATION" if tf < 5.0 or k != 2 else "SAFE_HOLD")
                state = {"id": k, "phase": phase, "healthy": phase != "SAFE_HOLD", "faults": [], "mode": "OFFBOARD",
                         "ticks": step // 3 + 34, "late_ticks": 2 if k == 2 and step > 303 else 0}
                write(f"/vehicle{k}/state", serialize_message(state_msg(state)), t_ns)
        if polled is not None:
            polled.step()
    if polled is not None:
        polled.flush()
    sink.close()
    return out, cfg


def test_recording_reads_back_every_sample_in_time_order(flight: tuple[Path, FormationConfig]) -> None:
    """Batched, topic by topic (the polling recorder) or not, each vehicle's samples come back in time order;
    every other test of this file runs on both recordings, so the metrics hold under the recorder's log times."""
    out, _cfg = flight
    rec = read_recording(out / "flight.mcap")
    for k in (1, 2, 3):
        assert np.all(np.diff(rec.terms[k].t) > 0)
        assert np.all(np.diff([t for t, _ in rec.states[k]]) > 0)
        assert np.all(np.diff(rec.tracks[k].t) > 0)
    assert rec.counts["/vehicle1/mocap/pose"] == int((DURATION + 2.0) * 100)


def test_position_errors_and_windows(flight: tuple[Path, FormationConfig]) -> None:
    out, cfg = flight
    s = compute_summary(read_recording(out / "flight.mcap"), cfg, duration_s=DURATION, rms_window_start_s=4.0)
    f3 = s["followers"]["3"]
    assert f3["final_position_error_m"] == pytest.approx(0.02 + 0.38 * math.exp(-7.5), abs=2e-3)
    expected_rms = math.sqrt(np.mean([(0.02 + 0.38 * math.exp(-t)) ** 2 for t in np.arange(4.0, 8.0001, 0.01)]))
    assert f3["rms_position_error_m"] == pytest.approx(expected_rms, rel=0.02)
    assert f3["max_position_error_m"] == pytest.approx(0.40, abs=2e-3)
    assert s["followers"]["2"]["final_position_error_m"] == pytest.approx(0.01, abs=1e-6)
    assert s["rms_window_start_s"] == 4.0 and s["t0_unix_s"] == pytest.approx(T0)


def test_relative_errors_per_edge(flight: tuple[Path, FormationConfig]) -> None:
    """Fig. 11's quantity: p~_ij = (p_j - p_i) - (p_j* - p_i*). The leader and follower 2 are both 1 cm east of their
    slots, so follower 2's absolute error is 1 cm and its relative error to the leader is zero; follower 3, offset
    0.02 + 0.38 exp(-t) north, is that north and 1 cm west of its place relative to either."""
    out, cfg = flight
    s = compute_summary(read_recording(out / "flight.mcap"), cfg, duration_s=DURATION, rms_window_start_s=4.0)
    rel = s["relative_errors"]
    assert set(rel) == {"2-1", "3-1", "3-2"}
    assert s["followers"]["2"]["rms_position_error_m"] == pytest.approx(0.01, abs=1e-6)
    assert rel["2-1"]["rms_position_error_m"] == pytest.approx(0.0, abs=1e-6)  # stamps rounded to the nanosecond
    assert rel["2-1"]["max_position_error_m"] == pytest.approx(0.0, abs=1e-6)

    def err3(t: float) -> float:
        return math.hypot(0.02 + 0.38 * math.exp(-t), 0.01)

    expected_rms = math.sqrt(np.mean([err3(t) ** 2 for t in np.arange(4.0, 8.0001, 0.01)]))
    for edge in ("3-1", "3-2"):
        assert rel[edge]["rms_position_error_m"] == pytest.approx(expected_rms, rel=0.02)
        assert rel[edge]["final_position_error_m"] == pytest.approx(err3(7.5), abs=2e-3)
        assert rel[edge]["max_position_error_m"] == pytest.approx(err3(0.0), abs=2e-3)
        assert rel[edge]["window_max_position_error_m"] == pytest.approx(err3(4.0), abs=2e-3)  # inside the window
        assert "rms_velocity_error_mps" not in rel[edge]  # no twists recorded
    assert "edge 3 -> 2: relative error" in format_summary(s)


def test_collision_distance_ticks_events_timing(flight: tuple[Path, FormationConfig]) -> None:
    out, cfg = flight
    s = compute_summary(read_recording(out / "flight.mcap"), cfg, duration_s=DURATION)
    assert s["rms_window_start_s"] == min(cfg.mission.rms_window_start_s, DURATION / 2)
    f2, f3 = s["followers"]["2"], s["followers"]["3"]
    assert f3["max_collision_term_mps2"] == pytest.approx(0.5)
    assert f2["max_collision_term_mps2"] == pytest.approx(0.2)
    # Follower 3's neighbours are 1 and 2; desired distances from the trajectory, minus the synthetic offsets.
    t = np.arange(0.0, DURATION, 0.01)
    p = cfg.trajectory.sample_many(t)[0]
    off3 = np.array([[0.02 + 0.38 * math.exp(-x), 0.0, 0.0] for x in t])
    off12 = np.array([0.0, 0.01, 0.0])
    d = min(np.linalg.norm(p[:, j] + off12 - p[:, 2] - off3, axis=1).min() for j in (0, 1))
    assert f3["min_neighbour_distance_m"] == pytest.approx(d, abs=5e-3)
    assert f2["late_ticks"] == 2 and f2["formation_late_ticks"] == 2 and f3["late_ticks"] == 0
    assert f2["ticks"] > 250
    phases = [e["phase"] for e in f2["health_events"]]
    assert phases == ["READY", "FORMATION", "SAFE_HOLD"]
    hold = f2["health_events"][2]
    assert hold["t_s"] == pytest.approx(5.0, abs=0.04) and hold["healthy"] is False
    timing = s["timing"]
    assert timing["period_error_ms"]["p50"] == pytest.approx(0.0, abs=1.1)
    assert timing["neighbour_pose_age_ms"]["median"] == pytest.approx(4.0)
    assert timing["late_fraction"] == pytest.approx(2 / timing["ticks"])


def test_write_report_files(flight: tuple[Path, FormationConfig]) -> None:
    out, cfg = flight
    summary = write_report(out, out / "flight.mcap", cfg, duration_s=DURATION, extra={"ok": True})
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["ok"] is True and set(on_disk["followers"]) == {"2", "3"}
    for key in ("final_position_error_m", "rms_position_error_m", "max_collision_term_mps2",
                "min_neighbour_distance_m", "late_ticks", "ticks", "health_events"):
        assert key in on_disk["followers"]["3"]
    for name in ("paths_3d.png", "relative_errors.png", "errors.png", "collision_vs_distance.png"):
        assert (out / name).stat().st_size > 1000
    assert "follower 3: final error" in format_summary(summary)


def test_no_start_is_reported(tmp_path: Path) -> None:
    cfg = load_config(resolve_config("paper_flight"))
    sink = McapSink(tmp_path / "empty.mcap")
    sink.close()
    s = compute_summary(read_recording(tmp_path / "empty.mcap"), cfg, duration_s=5.0)
    assert "never started" in s["error"]
    assert s["followers"]["2"]["final_position_error_m"] is None


def test_grid_lateness_counts_late_ticks_once(rng: np.random.Generator) -> None:
    """Lateness against the timer's own grid: a stall is one late tick, not every tick after it."""
    from bpe_quadrotor_ros.flight.report import grid_lateness

    period = 1.0 / 33.0
    t = 100.0 + np.arange(330) * period + rng.normal(0.0, 3e-4, 330)
    t[40] += 0.02  # late by 20 ms > 15 ms
    t[80] += 0.01  # 10 ms: not late
    t = np.delete(t, 120)  # a skipped tick (rcl keeps the phase)
    lat = grid_lateness(t, period)
    assert np.flatnonzero(lat > 0.5 * period).tolist() == [40]
    assert lat[40] == pytest.approx(0.02, abs=2e-3) and lat[80] == pytest.approx(0.01, abs=2e-3)


CPU: dict[str, Any] = {
    "per_process_pct": {"fly": 4.2, "mock_vehicle_1": 30.5, "follower_2": 41.0},
    "per_process_cpu_s": {"fly": 1.0, "mock_vehicle_1": 7.2, "follower_2": 9.8}, "total_pct": 75.7,
    "machine_idle_pct": 55.0, "saturated": False, "cores": 2, "span_s": 24.0,
}


def test_cpu_section_and_lines(flight: tuple[Path, FormationConfig], tmp_path: Path) -> None:
    from bpe_quadrotor_ros.flight.cpu import CpuResult

    out, cfg = flight
    result = CpuResult(CPU["per_process_pct"], CPU["per_process_cpu_s"], 75.7, 55.0, False, 2, 24.0)
    summary = write_report(tmp_path, out / "flight.mcap", cfg, duration_s=DURATION, cpu=result, plots=False)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["cpu"] == CPU and summary["cpu"] == CPU
    text = format_summary(summary)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("cpu ")]
    assert [ln.split()[1] for ln in lines] == ["fly", "mock_vehicle_1", "follower_2", "total"]
    assert "30.5 % of one core" in lines[1] and "75.7 %" in lines[3] and "idle 55.0 %" in lines[3]
    assert "WARNING" not in text
    # Passed inside extra (as the JSON mapping) it lands in the same section.
    again = write_report(tmp_path, out / "flight.mcap", cfg, duration_s=DURATION, extra={"cpu": CPU}, plots=False)
    assert again["cpu"] == CPU


def test_saturated_flight_is_flagged(flight: tuple[Path, FormationConfig]) -> None:
    out, cfg = flight
    busy = {**CPU, "machine_idle_pct": 3.5, "saturated": False}  # saturated is recomputed from the idle share
    s = compute_summary(read_recording(out / "flight.mcap"), cfg, duration_s=DURATION, cpu=busy)
    assert s["cpu"]["saturated"] is True
    warning = [ln for ln in format_summary(s).splitlines() if "WARNING" in ln]
    assert len(warning) == 1 and "timing figures of a saturated flight mean nothing" in warning[0]
    assert "3.5 %" in warning[0]
    assert "cpu" not in compute_summary(read_recording(out / "flight.mcap"), cfg, duration_s=DURATION)
