"""The simulated onboard camera (sim/camera.py) and the view-keeping yaw policy (control/view_yaw.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.control.law import follower_command
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.view_yaw import view_yaw
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.sim.camera import CameraSet, CameraSpec, in_view, occluded

pytestmark = pytest.mark.unit


def yaw_R(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame(cams: CameraSet, positions: dict[int, np.ndarray], R: np.ndarray, t: float = 0.0) -> dict[int, np.ndarray]:
    """Bearings of one frame taken at t, read once published."""
    cams.step(t, positions, R)
    return {d.target: d.g for d in cams.step(t + 10.0, positions, R)}


def test_inside_and_outside_the_view():
    spec = CameraSpec(hfov_deg=90.0, vfov_deg=60.0, range_m=5.0)
    d = np.array([
        [1.0, 0.0, 0.0],     # straight ahead: in
        [1.0, 0.99, 0.0],    # 44.7 deg right: in
        [1.0, 1.01, 0.0],    # 45.3 deg right: out
        [1.0, 0.0, 0.57],    # 29.7 deg down: in
        [1.0, 0.0, -0.59],   # 30.5 deg up: out
        [-1.0, 0.0, 0.0],    # behind: out
        [6.0, 0.0, 0.0],     # beyond the range: out
    ])
    assert in_view(spec, d).tolist() == [True, True, False, True, False, False, False]


def test_mount_and_attitude_turn_the_view():
    side = CameraSet(1, [CameraSpec(yaw_deg=90.0, pixel_std_px=0.0, latency_s=0.0)], [2], 0, 0.1)
    east = {1: np.zeros(3), 2: np.array([0.0, 2.0, 0.0])}
    assert 2 in frame(side, east, np.eye(3))  # right-looking camera, heading north: sees east
    fwd = CameraSet(1, [CameraSpec(pixel_std_px=0.0, latency_s=0.0)], [2], 0, 0.1)
    assert 2 not in frame(fwd, east, np.eye(3))
    fwd2 = CameraSet(1, [CameraSpec(pixel_std_px=0.0, latency_s=0.0)], [2], 0, 0.1)
    g = frame(fwd2, east, yaw_R(math.pi / 2))[2]  # heading east: sees it, bearing exact without noise
    np.testing.assert_allclose(g, [0.0, 1.0, 0.0], atol=1e-12)


def test_pitched_camera_looks_up():
    from bpe_quadrotor_ros.sim.camera import mount_rotation

    np.testing.assert_allclose(mount_rotation(0.0, 30.0)[:, 0], [math.cos(math.pi / 6), 0.0, -0.5], atol=1e-12)
    above = {1: np.zeros(3), 2: np.array([1.0, 0.0, -1.0])}  # 45 deg above, ahead (NED: z up is negative)
    up = CameraSet(1, [CameraSpec(pitch_deg=30.0, vfov_deg=60.0, pixel_std_px=0.0, latency_s=0.0)], [2], 0, 0.1)
    level = CameraSet(1, [CameraSpec(pitch_deg=0.0, vfov_deg=60.0, pixel_std_px=0.0, latency_s=0.0)], [2], 0, 0.1)
    assert 2 in frame(up, above, np.eye(3)) and 2 not in frame(level, above, np.eye(3))


def test_occlusion_by_a_vehicle_on_the_line_of_sight():
    p = {1: np.zeros(3), 2: np.array([3.0, 0.0, 0.0]), 3: np.array([1.5, 0.05, 0.0])}
    assert occluded(p[1], p[2], np.array([p[3]]), 0.1)
    assert not occluded(p[1], p[2], np.array([p[3]]), 0.04)  # thinner than its offset from the line
    assert not occluded(p[1], p[2], np.array([[4.0, 0.0, 0.0]]), 0.1)  # behind the target
    cams = CameraSet(1, [CameraSpec(latency_s=0.0)], [2, 3], 0, 0.1)
    seen = frame(cams, p, np.eye(3))
    assert 3 in seen and 2 not in seen


def test_latency_rate_and_stamps():
    cams = CameraSet(1, [CameraSpec(rate_hz=30.0, latency_s=0.05)], [2], 0, 0.1)
    p = {1: np.zeros(3), 2: np.array([2.0, 0.0, 0.0])}
    out = []
    for k in range(101):  # 1 s at 100 Hz
        out += cams.step(k * 0.01, p, np.eye(3))
    assert 29 <= len(out) <= 31
    for d in out:
        assert d.publish_time == pytest.approx(d.image_time + 0.05)
    # frames on the 30 Hz grid, each taken at the first 100 Hz step at or after its grid time
    gaps = np.diff([d.image_time for d in out])
    assert gaps.min() >= 0.03 - 1e-9 and gaps.max() <= 0.04 + 1e-9


def test_noise_statistics_follow_the_pinhole_model():
    spec = CameraSpec(hfov_deg=90.0, width_px=640.0, pixel_std_px=2.0, latency_s=0.0)
    cams = CameraSet(1, [spec], [2], 7, 0.1)
    p = {1: np.zeros(3), 2: np.array([3.0, 0.0, 0.0])}
    errs = []
    for k in range(4000):
        for d in cams.step(k / 30.0, p, np.eye(3)):
            errs.append(d.g[1:] / d.g[0])  # image-plane offsets / f, on the optical axis
    e = np.array(errs)
    expected = 2.0 / spec.focal_px  # [rad] at the image centre
    assert len(e) > 3900
    np.testing.assert_allclose(e.std(axis=0), expected, rtol=0.05)
    assert abs(e.mean()) < 4 * expected / math.sqrt(len(e))


def test_dropout_fraction():
    cams = CameraSet(1, [CameraSpec(dropout=0.3, latency_s=0.0)], [2], 1, 0.1)
    p = {1: np.zeros(3), 2: np.array([2.0, 0.0, 0.0])}
    n = sum(len(cams.step(k / 30.0, p, np.eye(3))) for k in range(3000))
    assert n / 3000 == pytest.approx(0.7, abs=0.03)


def test_deterministic_from_the_seed():
    p = {1: np.zeros(3), 2: np.array([2.0, 0.3, 0.1])}

    def run(seed: int) -> list[list[float]]:
        cams = CameraSet(1, [CameraSpec(pixel_std_px=1.0, dropout=0.2, latency_s=0.0)], [2], seed, 0.1)
        return [d.g.tolist() for k in range(50) for d in cams.step(k / 30.0, p, np.eye(3))]

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_bad_camera_values_are_refused():
    for kwargs in ({"hfov_deg": 180.0}, {"rate_hz": 0.0}, {"dropout": 1.0}, {"pixel_std_px": math.nan}):
        with pytest.raises(InputError, match="camera"):
            CameraSpec(**kwargs)


# ------------------------------------------------------------------------------------------- yaw policy

def test_yaw_policy_holds_while_every_neighbour_is_well_inside():
    g = np.array([[1.0, 0.2, 0.0], [1.0, -0.3, 0.0]])
    assert view_yaw(0.1, g, 0.0, math.radians(90.0), math.radians(10.0)) == 0.1


def test_yaw_policy_brings_neighbours_from_outside_into_view():
    spec = CameraSpec(hfov_deg=90.0, vfov_deg=60.0)
    # two neighbours behind and to the left of a vehicle heading north: outside the view
    p_i = np.zeros(3)
    p_j = np.array([[-2.0, -1.0, 0.0], [-1.5, -2.0, 0.0]])
    g = (p_j - p_i) / np.linalg.norm(p_j - p_i, axis=1)[:, None]
    psi, k_yaw, dt = 0.0, 3.0, 0.01
    assert not in_view(spec, (yaw_R(psi).T @ (p_j - p_i).T).T).any()
    for _ in range(500):  # 5 s of the law's yaw loop, Omega_z = -k_yaw wrap(psi - psi*)
        ref = view_yaw(psi, g, 0.0, math.radians(90.0), math.radians(10.0))
        psi += -k_yaw * ((psi - ref + math.pi) % (2 * math.pi) - math.pi) * dt
    assert in_view(spec, (yaw_R(psi).T @ (p_j - p_i).T).T).all()


def test_thrust_direction_does_not_depend_on_the_yaw_reference(rng):
    g = rng.normal(size=(2, 3))
    g /= np.linalg.norm(g, axis=1)[:, None]
    args = (g, rng.normal(size=(2, 3)) * 0.3, None, yaw_R(0.4), rng.normal(size=(2, 3)), rng.normal(size=(2, 3)),
            rng.normal(size=3), rng.normal(size=3), Gains(kp=5.5, kd=5.2, n=5.0, ko=0.0, k_yaw=3.0), 0.41,
            CollisionParams(), Limits())
    outs = [follower_command(*args, yaw_ref=ref) for ref in (-2.5, 0.0, 0.4, 1.7)]
    for o in outs[1:]:
        np.testing.assert_array_equal(o.u, outs[0].u)
        assert o.thrust == outs[0].thrust
        np.testing.assert_array_equal(o.r3_star, outs[0].r3_star)
        np.testing.assert_array_equal(o.omega[:2], outs[0].omega[:2])  # roll/pitch rates: the thrust axis
    assert len({round(float(o.omega[2]), 9) for o in outs}) == len(outs)  # only the yaw rate differs


# ------------------------------------------------------------------------------------------- experiment file

def _camera_file(**cams: object) -> dict:
    import yaml

    from bpe_quadrotor_ros.config.paths import config_dir

    data = yaml.safe_load((config_dir() / "paper_flight_camera.yaml").read_text())
    data["cameras"].update(cams)
    return data


def test_camera_file_loads_and_flies_on_cameras():
    from bpe_quadrotor_ros.config.parse import parse_config
    from bpe_quadrotor_ros.mock.cameras import camera_plan

    cfg = parse_config(_camera_file(), "cam.yaml")
    assert cfg.cameras.enabled and cfg.bearing_source == "topic" and cfg.cameras.hfov_deg == 90.0
    plan = camera_plan(cfg, [1, 2, 3], 0)
    assert plan is not None and plan.edges == ((2, 1), (3, 1), (3, 2)) and plan.observers == (2, 3)
    no_cams = dict(_camera_file())
    del no_cams["cameras"]
    cfg2 = parse_config(no_cams, "nocam.yaml")
    assert not cfg2.cameras.enabled and cfg2.bearing_source == "mocap" and camera_plan(cfg2, [1, 2, 3], 0) is None


@pytest.mark.parametrize("cams, pattern", [
    ({"hfov_deg": 200.0}, r"cameras\.hfov_deg: must be <= 179"),
    ({"hfov_deg": float("nan")}, r"cameras\.hfov_deg"),
    ({"vfov_deg": True}, r"cameras\.vfov_deg"),
    ({"rate_hz": 0.0}, r"cameras\.rate_hz: must be > 0"),
    ({"dropout": 1.0}, r"cameras\.dropout: must be <= 0\.99"),
    ({"pixel_std_px": -1.0}, r"cameras\.pixel_std_px: must be >= 0"),
    ({"bearing_source": "lidar"}, r"cameras\.bearing_source: must be one of mocap, topic"),
    ({"yaw_margin_deg": 45.0}, r"cameras\.yaw_margin_deg: must be below half"),
    ({"latency_s": 1.6}, r"cameras\.latency_s: 1\.6 s is not below safety\.staleness_s"),
    ({"mounts": []}, r"cameras\.mounts: expected a list of 1 to 8"),
    ({"mounts": [{"yaw_deg": 0.0}] * 9}, r"cameras\.mounts: expected a list of 1 to 8"),
    ({"mounts": [{"roll_deg": 0.0}]}, r"cameras\.mounts\[0\]\.roll_deg: unknown key"),
    ({"mounts": [{"pitch_deg": 120.0}]}, r"cameras\.mounts\[0\]\.pitch_deg: must be <= 90"),
    ({"fov": 90.0}, r"cameras\.fov: unknown key"),
])
def test_hostile_camera_values_are_refused_in_one_line(cams, pattern):
    from bpe_quadrotor_ros.config.parse import parse_config
    from bpe_quadrotor_ros.errors import ConfigError

    with pytest.raises(ConfigError, match=pattern) as info:
        parse_config(_camera_file(**cams), "cam.yaml")
    assert "\n" not in str(info.value) and str(info.value).startswith("cam.yaml: cameras")


def test_fleet_cameras_see_a_vehicle_simulated_elsewhere():
    from bpe_quadrotor_ros.mock.cameras import CameraPlan, FleetCameras

    plan = CameraPlan(((2, 1),), (CameraSpec(latency_s=0.0),), 0.1, 0, (1, 2))
    assert plan.others([2]) == (1,)
    cams = FleetCameras(plan, [2])
    states = {2: (np.array([-1.0, 0.0, -0.5]), np.eye(3))}
    assert cams.step(0.0, states) == []  # vehicle 1 unknown yet: never seen
    cams.set_remote(1, np.array([0.0, 0.0, -0.5]))
    found = cams.step(1.0, states)
    assert [(d.observer, d.target) for d in found] == [(2, 1)]
    np.testing.assert_allclose(found[0].g, [1.0, 0.0, 0.0], atol=0.02)


def test_predicted_bearings_carry_a_lost_neighbour_forward():
    from bpe_quadrotor_ros.nodes.camera_follower import predicted_bearings

    g = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    p_star = np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    v = np.array([[0.0, 2.0, 0.0], [5.0, 0.0, 0.0]])
    out = predicted_bearings(g, np.array([0.5, 0.05]), v, p_star)
    # neighbour 1: 2 m ahead (desired distance), moving 2 m/s to the right for 0.5 s -> 1 m to the right
    np.testing.assert_allclose(out[0], np.array([2.0, 1.0, 0.0]) / math.sqrt(5.0), atol=1e-12)
    np.testing.assert_array_equal(out[1], g[1])  # fresh (younger than the threshold): as measured
    comp = predicted_bearings(g, np.array([0.5, 0.05]), v, p_star, after_s=0.0)
    assert comp[1][0] > 0.2  # with no threshold (latency compensation) the young one moves too
    assert np.allclose(np.linalg.norm(comp, axis=1), 1.0)


def test_edge_freshness_counts_fresh_and_in_view_ticks_and_the_longest_gap():
    from bpe_quadrotor_ros.flight.camera_report import edge_freshness

    ticks = np.arange(0.0, 10.0 + 1e-9, 0.1)  # 101 ticks over [0, 10] s
    stamps = np.concatenate([np.arange(0.0, 4.0, 0.05), np.arange(6.0, 10.0, 0.05)])  # out of view 4..6 s
    f = edge_freshness(stamps, ticks, fresh_s=0.5, in_view_s=0.1, t0=0.0, t_end=10.0)
    assert f["longest_gap_s"] == pytest.approx(2.05) and f["longest_gap_at_s"] == pytest.approx(3.95)
    # not in view: the ticks 4.1 .. 5.9 (19); not fresh: 4.5 .. 5.9 (15)
    assert f["in_view_fraction"] == pytest.approx(1 - 19 / 101)
    assert f["fresh_fraction"] == pytest.approx(1 - 15 / 101)
    assert f["bearings"] == len(stamps)
    never = edge_freshness(np.zeros(0), ticks, 0.5, 0.1, 0.0, 10.0)
    assert never["fresh_fraction"] == 0.0 and never["longest_gap_s"] == pytest.approx(10.0)
