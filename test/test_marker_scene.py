"""ros.marker_scene: what /formation/markers draws, from plain inputs (pure: no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.config.paths import resolve_config
from bpe_quadrotor_ros.config.yaml_loader import load_config
from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx
from bpe_quadrotor_ros.ros.marker_scene import (
    EDGE_ID_BASE,
    HEALTH_COLOURS,
    LOOKAHEAD_POINTS,
    LOOKAHEAD_S,
    EdgeView,
    FormationView,
    Health,
    Kind,
    MarkerSpec,
    VehicleView,
    edge_id,
    enu,
    leader_path,
    quat_xyzw_enu_flu,
    removed_keys,
    scene_markers,
    vehicle_health,
    worse,
)
from bpe_quadrotor_ros.supervision.mission import Phase

pytestmark = pytest.mark.unit


def _rotate(q: tuple[float, float, float, float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return R @ v


def _rows(R: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(a), float(b), float(c)) for a, b, c in R)


def _vehicle(k: int, p: tuple[float, float, float] | None = (0.0, 0.0, -1.0), phase: str = "FORMATION",
             health: Health = Health.LAW) -> VehicleView:
    return VehicleView(id=k, role="leader" if k == 1 else "follower", phase=phase, health=health, p=p,
                       R=_rows(np.eye(3)), slot=(0.1, 0.2, -1.0))


def _by_key(specs: list[MarkerSpec]) -> dict[tuple[str, int], MarkerSpec]:
    return {s.key: s for s in specs}


@pytest.mark.parametrize(("phase", "failed", "stale", "want"), [
    ("FORMATION", False, False, Health.LAW),
    ("OFFBOARD", False, False, Health.LAW),
    ("TAKEOFF", False, False, Health.HOLDING),
    ("READY", False, False, Health.HOLDING),
    ("SAFE_HOLD", True, False, Health.HOLDING),
    ("WAIT_LINK", False, False, Health.IDLE),
    ("LANDING", False, False, Health.IDLE),
    ("DONE", False, False, Health.IDLE),
    ("LANDING", True, False, Health.FAILED),
    ("DONE", True, False, Health.FAILED),
    ("FAILED", True, False, Health.FAILED),
    ("EXTERNAL", False, False, Health.FAILED),
    ("FORMATION", False, True, Health.FAILED),  # a silent vehicle that was flying the law
    ("DONE", False, True, Health.IDLE),  # a finished process stops publishing: judged by phase
    ("NOT_A_PHASE", False, False, Health.FAILED),
])
def test_vehicle_health(phase: str, failed: bool, stale: bool, want: Health) -> None:
    assert vehicle_health(phase, failed, stale) == want


def test_every_mission_phase_has_a_health_by_name() -> None:
    # A new phase must be placed deliberately: only FAILED and EXTERNAL may fall through to "failed".
    fall_through = {p.value for p in Phase if vehicle_health(p.value) == Health.FAILED}
    assert fall_through == {"FAILED", "EXTERNAL"}


def test_worse_orders_failed_holding_idle_law() -> None:
    order = [Health.LAW, Health.IDLE, Health.HOLDING, Health.FAILED]
    for i, a in enumerate(order):
        for j, b in enumerate(order):
            assert worse(a, b) == order[max(i, j)]


def test_enu_and_attitude_follow_rep103() -> None:
    assert enu((1.0, 2.0, -3.0)) == (2.0, 1.0, 3.0)  # north 1, east 2, 3 m up
    for roll, pitch, yaw in [(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.2, -0.3, 1.1)]:
        R = rotmat_from_euler_zyx(roll, pitch, yaw)  # FRD -> NED
        q = quat_xyzw_enu_flu(_rows(R))
        # Body forward (FRD x = FLU x) and body down (FRD z = FLU -z), seen in ENU
        assert np.allclose(_rotate(q, np.array([1.0, 0.0, 0.0])), enu(R[:, 0]), atol=1e-12)
        assert np.allclose(_rotate(q, np.array([0.0, 0.0, -1.0])), enu(R[:, 2]), atol=1e-12)
    # Level, facing north: the ENU quaternion is a quarter turn about up.
    q = quat_xyzw_enu_flu(_rows(np.eye(3)))
    assert np.allclose(q, (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)))


def test_vehicle_markers_place_body_label_slot_and_sphere() -> None:
    v = _vehicle(2, p=(1.0, 2.0, -1.5))
    m = _by_key(scene_markers([v], [], collision_radius=0.6))
    assert set(m) == {("slot", 2), ("body", 2), ("heading", 2), ("label", 2), ("slot_error", 2), ("collision", 2)}
    assert m["body", 2].kind == Kind.CYLINDER and m["body", 2].position == (2.0, 1.0, 1.5)
    assert m["slot", 2].position == enu((0.1, 0.2, -1.0))
    assert m["slot_error", 2].points == ((2.0, 1.0, 1.5), enu((0.1, 0.2, -1.0)))
    assert m["label", 2].text == "follower 2\nFORMATION" and m["label", 2].position[2] > 1.5
    assert m["label", 2].colour == HEALTH_COLOURS[Health.LAW]
    assert m["collision", 2].scale == pytest.approx((1.2, 1.2, 1.2))  # diameter 2 (r + eps1)


def test_a_vehicle_without_pose_shows_only_its_slot() -> None:
    assert [s.key for s in scene_markers([_vehicle(3, p=None)], [], 0.6)] == [("slot", 3)]


def test_edges_are_coloured_by_health_and_keyed_by_their_ends() -> None:
    a, b = (0.0, 0.0, -1.0), (1.0, 0.0, -1.0)
    edges = [EdgeView(3, 1, a, b, Health.LAW), EdgeView(3, 2, a, b, Health.HOLDING),
             EdgeView(2, 1, a, b, Health.FAILED)]
    m = _by_key(scene_markers([], edges, 0.6))
    assert set(m) == {("edge", 3001), ("edge", 3002), ("edge", 2001)}
    assert m["edge", edge_id(3, 2)].colour == HEALTH_COLOURS[Health.HOLDING]
    assert m["edge", edge_id(2, 1)].colour == HEALTH_COLOURS[Health.FAILED]
    assert m["edge", edge_id(3, 1)].points == (enu(a), enu(b)) and m["edge", 3001].kind == Kind.ARROW
    assert len({HEALTH_COLOURS[h] for h in Health}) == len(Health)


def test_collision_sphere_lights_up_when_a_sensed_neighbour_is_inside() -> None:
    far = EdgeView(2, 1, (0.0, 0.0, -1.0), (0.0, 0.7, -1.0), Health.LAW)
    near = EdgeView(2, 1, (0.0, 0.0, -1.0), (0.0, 0.5, -1.0), Health.LAW)
    dim = _by_key(scene_markers([_vehicle(2)], [far], 0.6))["collision", 2].colour
    lit = _by_key(scene_markers([_vehicle(2)], [near], 0.6))["collision", 2].colour
    assert lit[3] > dim[3] and lit != dim


def test_keys_are_stable_and_unique_whatever_moves() -> None:
    rng = np.random.default_rng(0)
    fence = FormationView((-2.0, -3.0, -2.6), (2.0, 3.0, 0.5), ((0.0, 0.0, -1.0), (0.1, 0.0, -1.0)))
    keys = []
    for _ in range(3):
        ps = {k: tuple(rng.normal(size=3)) for k in (1, 2, 3)}
        vs = [_vehicle(k, p=ps[k]) for k in (1, 2, 3)]
        es = [EdgeView(2, 1, ps[2], ps[1], Health.LAW), EdgeView(3, 1, ps[3], ps[1], Health.LAW),
              EdgeView(3, 2, ps[3], ps[2], Health.IDLE)]
        specs = scene_markers(vs, es, 0.6, fence)
        assert len({s.key for s in specs}) == len(specs)  # no two markers share a key
        keys.append({s.key for s in specs})
    assert keys[0] == keys[1] == keys[2]
    with pytest.raises(ValueError, match="0 < id"):
        scene_markers([_vehicle(EDGE_ID_BASE)], [], 0.6)


def test_geofence_is_the_twelve_edges_of_the_box_in_enu() -> None:
    lo, hi = (-2.0, -3.0, -2.6), (2.0, 3.0, 0.5)
    (fence,) = [s for s in scene_markers([], [], 0.6, FormationView(lo, hi)) if s.ns == "geofence"]
    assert fence.kind == Kind.LINE_LIST and len(fence.points) == 24
    corners = {enu((x, y, z)) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])}
    assert set(fence.points) == corners
    segments = {frozenset((fence.points[i], fence.points[i + 1])) for i in range(0, 24, 2)}
    assert len(segments) == 12
    for seg in segments:
        a, b = tuple(seg)
        assert sum(ca != cb for ca, cb in zip(a, b, strict=True)) == 1  # along one axis


def test_leader_path_samples_the_leader_trajectory_ahead() -> None:
    config = load_config(resolve_config("paper_flight"))
    path = leader_path(config.trajectory, 1, 10.0)
    assert len(path) == LOOKAHEAD_POINTS
    for k, t in ((0, 10.0), (LOOKAHEAD_POINTS - 1, 10.0 + LOOKAHEAD_S)):
        want = config.trajectory.sample_agents(t, (1,))[0][0]
        assert np.allclose(path[k], want, atol=1e-9)
    (strip,) = [s for s in scene_markers([], [], 0.6, FormationView((-1, -1, -1), (1, 1, 1), path))
                if s.ns == "leader_path"]
    assert strip.kind == Kind.LINE_STRIP and strip.points == tuple(enu(p) for p in path)


def test_removed_keys_are_those_gone_since_the_last_message() -> None:
    assert removed_keys({("body", 2), ("edge", 2001), ("body", 3)}, {("body", 3)}) == [("body", 2), ("edge", 2001)]
    assert removed_keys(set(), {("body", 3)}) == []
