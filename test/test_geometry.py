"""Geometry helpers: projector invariants, rotations, quaternions, the ENU/FLU <-> NED/FRD boundary.

Frames: docs/control.md#frames.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.control import geometry as geo

pytestmark = pytest.mark.unit

TOL = 1e-12


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return geo.quat_wxyz_to_rotmat(q)


def test_projector_annihilates_its_vector_and_is_an_orthogonal_projector(rng: np.random.Generator) -> None:
    for _ in range(50):
        g = random_unit(rng)
        P = geo.projector(g)
        assert np.abs(P @ g).max() < TOL  # P(g) g = 0
        assert np.abs(P @ P - P).max() < TOL  # idempotent
        assert np.abs(P - P.T).max() < TOL  # symmetric
        # rank 2: it keeps every vector normal to g
        x = rng.normal(size=3)
        x_perp = x - g * (g @ x)
        assert np.abs(P @ x - x_perp).max() < TOL
        assert np.linalg.eigvalsh(P) == pytest.approx([0.0, 1.0, 1.0], abs=1e-12)


def test_skew_is_the_cross_product(rng: np.random.Generator) -> None:
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert geo.skew(a) @ b == pytest.approx(np.cross(a, b), abs=TOL)
    assert np.abs(geo.skew(a) + geo.skew(a).T).max() == 0.0


def test_bearing_is_unit_and_points_from_i_to_j() -> None:
    g, d = geo.bearing(np.array([0.0, 3.0, 4.0]))
    assert d == pytest.approx(5.0)
    assert g == pytest.approx([0.0, 0.6, 0.8])


def test_quaternion_rotmat_round_trip(rng: np.random.Generator) -> None:
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        R = geo.quat_wxyz_to_rotmat(q)
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        assert geo.rotmat_to_quat_wxyz(R) == pytest.approx(q, abs=1e-9)
    # each branch of Shepperd's method (trace <= 0, largest diagonal x / y / z)
    for R in (geo.rot_x(math.pi), geo.rot_y(math.pi), geo.rot_z(math.pi), geo.rot_x(3.0) @ geo.rot_y(0.2)):
        assert geo.quat_wxyz_to_rotmat(geo.rotmat_to_quat_wxyz(R)) == pytest.approx(R, abs=1e-12)


def test_quaternion_order_is_wxyz() -> None:
    # 90 deg about z: q = (cos 45, 0, 0, sin 45); x -> y
    q = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    R = geo.quat_wxyz_to_rotmat(q)
    assert R @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    assert R == pytest.approx(geo.rot_z(math.pi / 2), abs=1e-12)


def test_euler_zyx_round_trip(rng: np.random.Generator) -> None:
    for _ in range(50):
        roll, pitch, yaw = rng.uniform(-3.0, 3.0), rng.uniform(-1.5, 1.5), rng.uniform(-3.0, 3.0)
        R = geo.rotmat_from_euler_zyx(roll, pitch, yaw)
        assert geo.euler_zyx(R) == pytest.approx((roll, pitch, yaw), abs=1e-9)
        assert geo.yaw_of(R) == pytest.approx(yaw, abs=1e-9)


def test_wrap_angle_crosses_pi() -> None:
    assert geo.wrap_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert geo.wrap_angle(-math.pi - 0.1) == pytest.approx(math.pi - 0.1)
    assert geo.wrap_angle(0.3) == pytest.approx(0.3)
    assert -math.pi <= geo.wrap_angle(math.pi) < math.pi


def test_enu_ned_vector_conversion() -> None:
    # docs/control.md#frames: p_ned = [p_enu.y, p_enu.x, -p_enu.z]
    assert geo.enu_to_ned(np.array([1.0, 2.0, 3.0])) == pytest.approx([2.0, 1.0, -3.0])
    # one metre up in ENU is z = -1 in NED; east (ENU x) is NED y
    assert geo.enu_to_ned(np.array([0.0, 0.0, 1.0])) == pytest.approx([0.0, 0.0, -1.0])
    assert geo.enu_to_ned(np.array([1.0, 0.0, 0.0])) == pytest.approx([0.0, 1.0, 0.0])
    batch = np.arange(12.0).reshape(4, 3)
    assert geo.ned_to_enu(geo.enu_to_ned(batch)) == pytest.approx(batch)


def test_level_north_facing_ned_vehicle_faces_plus_y_in_enu() -> None:
    # The spec's check: R_ned_frd = I (level, nose north) is ENU yaw +90 deg, nose along ENU +y.
    R_enu = geo.rot_ned_frd_to_enu_flu(np.eye(3))
    assert R_enu @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)  # FLU x (nose)
    assert R_enu @ np.array([0.0, 0.0, 1.0]) == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # FLU z is up
    assert math.degrees(math.atan2(R_enu[1, 0], R_enu[0, 0])) == pytest.approx(90.0)
    assert R_enu == pytest.approx(geo.rot_z(math.pi / 2), abs=1e-12)


def test_attitude_conversion_round_trip_and_maps_vectors_consistently(rng: np.random.Generator) -> None:
    for _ in range(50):
        R_ned = random_rotation(rng)
        R_enu = geo.rot_ned_frd_to_enu_flu(R_ned)
        assert np.abs(R_enu.T @ R_enu - np.eye(3)).max() < 1e-12
        assert np.linalg.det(R_enu) == pytest.approx(1.0)
        assert geo.rot_enu_flu_to_ned_frd(R_enu) == pytest.approx(R_ned, abs=1e-12)
        # A body vector, expressed in FLU, rotated to ENU, is the same physical vector as in FRD rotated to NED.
        b_frd = rng.normal(size=3)
        b_flu = geo.FLU_TO_FRD @ b_frd  # the map is its own inverse
        assert geo.enu_to_ned(R_enu @ b_flu) == pytest.approx(R_ned @ b_frd, abs=1e-12)


def test_orthonormalize_returns_the_nearest_rotation(rng: np.random.Generator) -> None:
    R = random_rotation(rng)
    noisy = R + 1e-4 * rng.normal(size=(3, 3))
    out = geo.orthonormalize(noisy)
    assert np.abs(out.T @ out - np.eye(3)).max() < 1e-12
    assert np.linalg.det(out) == pytest.approx(1.0)
    assert np.abs(out - R).max() < 1e-3


def test_bearing_equals_the_numpy_form(rng: np.random.Generator) -> None:
    for _ in range(200):
        p = rng.normal(size=3) * rng.uniform(0.01, 100.0)
        g, d = geo.bearing(p)
        assert d == pytest.approx(float(np.linalg.norm(p)), rel=1e-15)
        np.testing.assert_allclose(g, p / np.linalg.norm(p), rtol=0, atol=1e-15)
    g, d = geo.bearing(np.zeros(3))
    assert d == 0.0 and np.isnan(g).all()  # as 0/0 in numpy; the law rejects it


def test_plain_float_rotation_forms_equal_the_numpy_ones(rng: np.random.Generator) -> None:
    for _ in range(200):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        R = geo.quat_wxyz_to_rotmat(q)
        np.testing.assert_allclose(np.array(geo.quat_wxyz_to_rotmat_rows(*q.tolist())), R, rtol=0, atol=4e-15)
        np.testing.assert_array_equal(
            np.array(geo.rot_rows_enu_flu_to_ned_frd(R.tolist())), geo.rot_enu_flu_to_ned_frd(R)
        )
        np.testing.assert_array_equal(
            np.array(geo.rot_rows_enu_flu_to_ned_frd(R.tolist())), geo.rot_ned_frd_to_enu_flu(R)
        )
        np.testing.assert_array_equal(np.array(geo.rotmat_rows_to_quat_wxyz(R.tolist())), geo.rotmat_to_quat_wxyz(R))
    assert np.isnan(np.array(geo.quat_wxyz_to_rotmat_rows(0.0, 0.0, 0.0, 0.0))).all()
