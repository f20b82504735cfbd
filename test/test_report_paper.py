"""The flight report's paper figures from a synthetic recording whose answers are known (no processes, no DDS).

Fig. 12 data per sensing edge (``-u_i^c . g_ij`` and ``d_ij``), its numbers in ``summary["pairs"]``, the velocity
error from the mocap twist, Fig. 11's relative errors per edge, the formation instants of the 3D figure (Fig. 10), and
the four PNGs.

The recording: paper_flight's three agents. Leader 1 hovers at the origin (NED, 1 m up); follower 2 flies towards
it along north, ``p_2 = (X0 - S t, 0, -1)``, so ``g_21 = (-1, 0, 0)`` (south, towards 1) and ``|p_21| = X0 - S t``;
follower 3 hovers at ``(0, 2, -1)``, so ``g_31 = (0, -1, 0)`` and ``g_32`` follows from the positions. Follower 2's
collision term is ``u_2^c = (A(t), B, 0)``: along its bearing ``-u_2^c . g_21 = A(t)`` (a push north, away from 1),
the east component B never shows. Follower 3's is ``(0, C, 0)``: ``-u_3^c . g_31 = C``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.serialization import serialize_message

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.schema import FormationConfig
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.flight.recorder import McapSink
from bpe_quadrotor_ros.flight.report import (
    collision_pairs,
    compute_summary,
    read_recording,
    relative_errors,
    snapshot_times,
    write_report,
)
from bpe_quadrotor_ros.ros.formation_msgs import start_message, terms_message
from bpe_quadrotor_ros.ros.io import fill_pose, fill_twist, sec_to_stamp

pytestmark = pytest.mark.ros

T0 = 1_700_000_000.0
DURATION = 6.0
X0, S = 1.2, 0.15  # follower 2 starts 1.2 m north of the leader and closes in at 0.15 m/s
B, C = 0.7, 0.25
# The twists: each vehicle's velocity minus its desired velocity [m/s, NED] (the leader's is exact).
VELOCITY_OFFSET = {1: np.zeros(3), 2: np.array([0.1, 0.0, 0.0]), 3: np.array([0.0, 0.3, 0.0])}


def _a(tf: float) -> float:
    return 0.1 + 0.05 * tf  # follower 2's push away from the leader [m/s^2], growing as it closes in


def _positions(tf: float) -> dict[int, np.ndarray]:
    return {1: np.array([0.0, 0.0, -1.0]), 2: np.array([X0 - S * tf, 0.0, -1.0]), 3: np.array([0.0, 2.0, -1.0])}


def _fields(k: int, with_bearings: bool) -> list[str]:
    names = ["t", "t_formation", "stream", "u_c_x", "u_c_y", "u_c_z"]
    if with_bearings:
        names += [f"g_{j}_{c}" for j in {2: (1,), 3: (1, 2)}.get(k, ()) for c in "xyz"]
    return names


def _record(path: Path, cfg: FormationConfig, *, with_bearings: bool) -> None:
    sink = McapSink(path)
    for k in (1, 2, 3):
        sink.add_channel(f"/vehicle{k}/mocap/pose", "geometry_msgs/msg/PoseStamped")
        sink.add_channel(f"/vehicle{k}/mocap/twist", "geometry_msgs/msg/TwistStamped")
        sink.add_channel(f"/vehicle{k}/control/terms", "bpe_quadrotor_interfaces/msg/ControlTerms")
    sink.add_channel("/formation/start", "bpe_quadrotor_interfaces/msg/FormationStart")
    sink.write("/formation/start", serialize_message(start_message(T0)), int((T0 - 1.0) * 1e9))
    for step in range(-100, int(DURATION * 100) + 21):  # 100 Hz mocap from 1 s before t0 to 0.2 s after the end
        tf = step / 100.0
        t_ns = int(round((T0 + tf) * 1e9))
        pos = _positions(max(tf, 0.0))
        v_star = cfg.trajectory.sample(max(tf, 0.0))[1]
        for k in (1, 2, 3):
            msg = fill_pose(PoseStamped(), pos[k], np.eye(3))
            msg.header.stamp = sec_to_stamp(T0 + tf)
            sink.write(f"/vehicle{k}/mocap/pose", serialize_message(msg), t_ns)
            v = v_star[k - 1] + VELOCITY_OFFSET[k]
            tw = fill_twist(TwistStamped(), v, np.zeros(3))
            tw.header.stamp = sec_to_stamp(T0 + tf)
            sink.write(f"/vehicle{k}/mocap/twist", serialize_message(tw), t_ns)
        if step % 3 or step < -60 or tf > DURATION:  # ~33 Hz terms from 0.6 s before t0 to the end
            continue
        for k in (2, 3):
            law = tf >= 0.0
            uc = {2: [_a(tf), B, 0.0], 3: [0.0, C, 0.0]}[k]
            if not law:  # before t0 the node computes a term but streams hover: never part of Fig. 12
                uc = [50.0, 50.0, 50.0]
            values = [T0 + tf, tf if law else math.nan, 2.0 if law else 1.0, *uc]
            bearings: list[list[float]] = []
            if with_bearings:
                if k == 2:
                    bearings = [[-1.0, 0.0, 0.0]]
                else:  # the bearings the controller used: to 1 as from mocap, to 2 deliberately (0, 0, 1)
                    bearings = [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
            neighbours = {2: (1,), 3: (1, 2)}[k] if with_bearings else ()
            msg = terms_message(dict(zip(_fields(k, False), values, strict=True)), neighbours, bearings)
            sink.write(f"/vehicle{k}/control/terms", serialize_message(msg), t_ns + 1_000_000)
    sink.close()


@pytest.fixture(scope="module")
def cfg() -> FormationConfig:
    return load_config(resolve_config("paper_flight"))


@pytest.fixture(scope="module", params=["bearings in the terms", "bearings from mocap"])
def recording(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, cfg: FormationConfig) -> Path:
    path = tmp_path_factory.mktemp("paper_report") / "flight.mcap"
    _record(path, cfg, with_bearings=request.param == "bearings in the terms")
    return path


def test_fig12_projection_and_gap_per_edge(recording: Path, cfg: FormationConfig) -> None:
    rec = read_recording(recording)
    pairs = {(p.i, p.j): p for p in collision_pairs(rec, cfg)}
    assert set(pairs) == {(2, 1), (3, 1), (3, 2)}  # the sensing edges of paper_flight, N2 = {1}, N3 = {1, 2}
    p21 = pairs[(2, 1)]
    assert p21.t[0] == pytest.approx(0.001, abs=1e-6) and p21.t.min() >= 0.0  # law ticks only, from t0 on
    t_tick = p21.t - 0.001  # the terms were received 1 ms after the tick
    assert p21.projection == pytest.approx(np.array([_a(t) for t in t_tick]), abs=1e-6)
    assert p21.gap == pytest.approx(X0 - S * p21.t - cfg.collision.r, abs=1e-6)  # mocap at the receive time
    p31 = pairs[(3, 1)]
    assert p31.projection == pytest.approx(np.full(p31.t.shape, C), abs=1e-9)
    assert p31.gap == pytest.approx(np.full(p31.t.shape, 2.0 - cfg.collision.r), abs=1e-9)
    p32 = pairs[(3, 2)]
    x2 = X0 - S * p32.t
    assert p32.gap == pytest.approx(np.hypot(x2, 2.0) - cfg.collision.r, abs=1e-6)
    if p32.bearing_source == "terms":  # the published bearing (0, 0, 1) is perpendicular to u_3^c
        assert p21.bearing_source == "terms"
        assert p32.projection == pytest.approx(np.zeros(p32.t.shape), abs=1e-12)
    else:  # g_32 = (x2, -2, 0) / |.| from the positions: -u_3^c . g_32 = 2 C / |p_32|
        assert p21.bearing_source == "mocap"
        assert p32.projection == pytest.approx(2.0 * C / np.hypot(x2, 2.0), abs=1e-6)


def test_summary_pairs_and_velocity_errors(recording: Path, cfg: FormationConfig) -> None:
    s = compute_summary(read_recording(recording), cfg, duration_s=DURATION, rms_window_start_s=1.0)
    e21 = s["pairs"]["2-1"]
    assert e21["max_projection_mps2"] == pytest.approx(_a(e21["t_max_projection_s"] - 0.001), abs=1e-4)
    assert e21["t_max_projection_s"] == pytest.approx(DURATION - 0.02, abs=0.02)  # the last law tick
    assert e21["min_distance_m"] == pytest.approx(X0 - S * e21["t_min_distance_s"], abs=1e-6)
    # r + eps1 = 0.6 m: follower 2 crosses it at (X0 - 0.6) / S = 4 s and stays inside to the end (6 s).
    assert e21["threshold_distance_m"] == pytest.approx(cfg.collision.r + cfg.collision.eps1)
    assert e21["inside_threshold_s"] == pytest.approx(DURATION - (X0 - 0.6) / S, abs=0.07)  # two ticks
    assert s["pairs"]["3-1"]["inside_threshold_s"] == 0.0
    assert s["followers"]["2"]["rms_velocity_error_mps"] == pytest.approx(0.1, abs=1e-6)
    assert s["followers"]["3"]["rms_velocity_error_mps"] == pytest.approx(0.3, abs=1e-6)


def test_fig11_relative_errors_per_edge(recording: Path, cfg: FormationConfig) -> None:
    """|p~_ij| from the poses against the desired relative positions; |v~_ij| = |dv_j - dv_i| of the twists'
    offsets from the desired velocities (0.1, 0.3 and |(0.1, -0.3, 0)| m/s), on i's samples of the formation."""
    rec = read_recording(recording)
    edges = {(e.i, e.j): e for e in relative_errors(rec, cfg, DURATION)}
    assert set(edges) == {(2, 1), (3, 1), (3, 2)}
    for (i, j), e in edges.items():
        assert e.t[0] == pytest.approx(0.0) and e.t[-1] == pytest.approx(DURATION)  # 100 Hz from t0 to the end
        p_star = cfg.trajectory.sample_many(e.t)[0]
        want = [np.linalg.norm((_positions(t)[j] - _positions(t)[i]) - (ps[j - 1] - ps[i - 1]))
                for t, ps in zip(e.t, p_star, strict=True)]
        assert e.position == pytest.approx(np.array(want), abs=1e-6)
        assert e.velocity is not None
        dv = np.linalg.norm(VELOCITY_OFFSET[j] - VELOCITY_OFFSET[i])
        assert e.velocity == pytest.approx(np.full(e.t.shape, dv), abs=1e-6)
    s = compute_summary(rec, cfg, duration_s=DURATION, rms_window_start_s=1.0)
    e32 = s["relative_errors"]["3-2"]
    assert e32["rms_velocity_error_mps"] == pytest.approx(math.sqrt(0.1), abs=1e-6)
    assert e32["final_velocity_error_mps"] == pytest.approx(math.sqrt(0.1), abs=1e-6)
    w = edges[(3, 2)].t >= 1.0
    assert e32["rms_position_error_m"] == pytest.approx(float(np.sqrt(np.mean(edges[(3, 2)].position[w] ** 2))))
    assert e32["max_position_error_m"] == pytest.approx(float(edges[(3, 2)].position.max()))


def test_no_start_no_pairs(tmp_path: Path, cfg: FormationConfig) -> None:
    sink = McapSink(tmp_path / "empty.mcap")
    sink.close()
    s = compute_summary(read_recording(tmp_path / "empty.mcap"), cfg, duration_s=5.0)
    assert s["pairs"] == {} and s["relative_errors"] == {}


def test_formation_instants_of_the_3d_figure(cfg: FormationConfig) -> None:
    # paper_flight's trajectory has knots at 30 and 80 s (radius and altitude change): start, knots, end.
    assert snapshot_times(cfg, 130.0) == [0.0, 30.0, 80.0, 130.0]
    assert snapshot_times(cfg, 12.0) == [0.0, 6.0, 12.0]  # no knot inside: start, middle, end
    assert snapshot_times(cfg, 130.0, most=3) == [0.0, 80.0, 130.0]


@pytest.mark.slow
def test_report_writes_the_paper_figures(recording: Path, cfg: FormationConfig) -> None:
    pytest.importorskip("matplotlib")
    from PIL import Image

    out = recording.parent
    summary = write_report(out, recording, cfg, duration_s=DURATION)
    names = {Path(p).name for p in summary["plots"]}
    assert names == {"paths_3d.png", "relative_errors.png", "errors.png", "collision_vs_distance.png"}
    with Image.open(out / "relative_errors.png") as im:  # two rows (p~, v~), the edges beside the leader
        w, h = im.size
        assert 0.4 * w < h < 0.75 * w
    with Image.open(out / "collision_vs_distance.png") as im:  # one panel per sensing edge: taller than wide
        w, h = im.size
        assert h > 0.8 * w
    with Image.open(out / "errors.png") as im:  # position and velocity panels
        assert im.size[1] > 0.75 * im.size[0]
