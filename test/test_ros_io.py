"""The ROS boundary's conversions (ros_io): REP 103 ENU/FLU messages <-> NED/FRD, against the numpy forms of
control.geometry (docs/control.md#frames) on random inputs, and round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped

from bpe_quadrotor_ros.control import geometry as geo
from bpe_quadrotor_ros.ros import io as ros_io

pytestmark = pytest.mark.unit

TOL = 1e-15  # the plain-float paths differ from numpy's only in the order a norm is summed


def _pose_msg(p_enu: np.ndarray, q_wxyz: np.ndarray) -> PoseStamped:
    msg = PoseStamped()
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in p_enu)
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = (float(c) for c in q_wxyz)
    return msg


def test_pose_to_ned_equals_the_numpy_reference(rng: np.random.Generator) -> None:
    for _ in range(500):
        p_enu = rng.uniform(-5.0, 5.0, 3)
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)  # not unit: pose_to_ned normalises
        p, R = ros_io.pose_to_ned(_pose_msg(p_enu, q))
        assert p.shape == (3,) and R.shape == (3, 3) and p.dtype == R.dtype == np.float64
        np.testing.assert_array_equal(p, geo.enu_to_ned(p_enu))
        np.testing.assert_allclose(R, geo.rot_enu_flu_to_ned_frd(geo.quat_wxyz_to_rotmat(q)), rtol=0, atol=4 * TOL)


def test_pose_to_ned_is_the_plain_float_row_maps_bit_for_bit(rng: np.random.Generator) -> None:
    # pose_to_ned writes out rot_rows_enu_flu_to_ned_frd(quat_wxyz_to_rotmat_rows(q)): the same floats, signed zeros
    # included (lockstep flights are compared bit for bit)
    for k in range(500):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)
        if k % 5 == 0:
            q[rng.integers(0, 4, 2)] = 0.0  # zero components: the signs of the zero products count
        p_enu = rng.uniform(-5.0, 5.0, 3)
        p, R = ros_io.pose_to_ned(_pose_msg(p_enu, q))
        want = np.array(geo.rot_rows_enu_flu_to_ned_frd(geo.quat_wxyz_to_rotmat_rows(*q.tolist())))
        assert R.tobytes() == want.tobytes(), (q, R, want)
        assert p.tobytes() == np.array([p_enu[1], p_enu[0], -p_enu[2]]).tobytes()


def test_pose_to_ned_level_north_facing(rng: np.random.Generator) -> None:
    # docs/control.md#frames check: R_ned_frd = I is ENU yaw +90 deg, q_enu = (cos 45, 0, 0, sin 45)
    c = math.cos(math.pi / 4)
    p, R = ros_io.pose_to_ned(_pose_msg(np.array([1.0, 2.0, 3.0]), np.array([c, 0.0, 0.0, c])))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    np.testing.assert_array_equal(p, [2.0, 1.0, -3.0])


def test_pose_to_ned_degenerate_quaternion_is_nan_not_an_exception() -> None:
    for q in ([0.0, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0]):
        _, R = ros_io.pose_to_ned(_pose_msg(np.zeros(3), np.array(q)))
        assert np.isnan(R).all()


def test_twist_and_bearing_to_ned_equal_enu_to_ned(rng: np.random.Generator) -> None:
    for _ in range(100):
        x = rng.normal(size=3)
        tw = TwistStamped()
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(c) for c in x)
        b = Vector3Stamped()
        b.vector.x, b.vector.y, b.vector.z = (float(c) for c in x)
        np.testing.assert_array_equal(ros_io.twist_to_ned(tw), geo.enu_to_ned(x))
        np.testing.assert_array_equal(ros_io.bearing_to_ned(b), geo.enu_to_ned(x))


def test_fill_pose_equals_the_numpy_reference_and_round_trips(rng: np.random.Generator) -> None:
    for _ in range(300):
        p_ned = rng.uniform(-5.0, 5.0, 3)
        R_ned = geo.quat_wxyz_to_rotmat(rng.normal(size=4))
        msg = ros_io.fill_pose(PoseStamped(), p_ned, R_ned)
        pos, o = msg.pose.position, msg.pose.orientation
        assert [pos.x, pos.y, pos.z] == geo.ned_to_enu(p_ned).tolist()
        q_ref = geo.rotmat_to_quat_wxyz(geo.rot_ned_frd_to_enu_flu(R_ned))
        np.testing.assert_allclose([o.w, o.x, o.y, o.z], q_ref, rtol=0, atol=4 * TOL)
        assert o.w >= 0.0
        p_back, R_back = ros_io.pose_to_ned(msg)
        np.testing.assert_allclose(p_back, p_ned, atol=1e-15)
        np.testing.assert_allclose(R_back, R_ned, atol=1e-12)
    # each branch of Shepperd's method (trace <= 0, largest diagonal x / y / z) and a list input
    for R in (geo.rot_x(math.pi), geo.rot_y(math.pi), geo.rot_z(math.pi), geo.rot_x(3.0) @ geo.rot_y(0.2)):
        _, R_back = ros_io.pose_to_ned(ros_io.fill_pose(PoseStamped(), [0.0, 0.0, 0.0], R.tolist()))  # type: ignore[arg-type]
        np.testing.assert_allclose(R_back, R, atol=1e-12)


def test_fill_twist_maps_linear_to_enu_and_rates_to_flu(rng: np.random.Generator) -> None:
    for _ in range(50):
        v, w = rng.normal(size=3), rng.normal(size=3)
        msg = ros_io.fill_twist(TwistStamped(), v, w)
        lin, ang = msg.twist.linear, msg.twist.angular
        assert [lin.x, lin.y, lin.z] == geo.ned_to_enu(v).tolist()
        assert [ang.x, ang.y, ang.z] == (geo.FLU_TO_FRD @ w).tolist()
        np.testing.assert_array_equal(ros_io.twist_to_ned(msg), v)


def test_stamps_round_trip() -> None:
    for t in (0.0, 1.5, 1234.000000001, 17.999999999):
        assert ros_io.stamp_to_sec(ros_io.sec_to_stamp(t)) == pytest.approx(t, abs=1e-9)
