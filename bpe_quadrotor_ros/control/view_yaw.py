"""Yaw that keeps the neighbours in a camera's view.

The formation law (control/law.py) sets the thrust direction r3* from the bearings and relative velocities alone; yaw
only enters the body-rate command's z component, ``Omega_z = -k_yaw wrap(psi - psi*)`` (docs/control.md#rates), so
the yaw reference is free. With onboard cameras of limited field of view, yaw decides what they see. The policy here
chooses psi*: while every neighbour's last known bearing is inside the reference camera's horizontal view shrunk by
a margin on each side, it holds the current heading (no needless turning); once one is nearer the edge than the
margin (or outside), it points the camera at the circular mean of the neighbours' horizontal bearings. The gain of
the turn is the law's yaw gain (the follower passes the experiment's ``cameras.yaw_gain`` as ``k_yaw``).

When the neighbours span more than the view minus its margins no heading shows them all; the mean then keeps the
middle of them in view and the outer ones at the edges or beyond, which the flight reports (in-view fraction).

Pure: numpy only, NED world, radians.
"""

from __future__ import annotations

import math

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def view_yaw(yaw: float, g: FloatArray, camera_yaw: float, hfov: float, margin: float) -> float:
    """Yaw reference psi* [rad, NED] that keeps the bearings ``g`` in the reference camera's view.

    Args:
        yaw: the vehicle's current yaw psi [rad, NED].
        g: (N, 3) last known unit bearings to the neighbours [NED]; rows that are not finite or have no
            horizontal component are ignored.
        camera_yaw: the reference camera's mount yaw on the body [rad] (0: forward).
        hfov: its full horizontal field of view [rad].
        margin: keep every bearing this far [rad] inside each edge of the view (0 <= margin < hfov / 2).

    Returns:
        ``yaw`` itself while every usable bearing is inside the view minus the margins (or none is usable);
        else the heading that centres the camera on the circular mean of the bearings' azimuths.
    """
    g = np.asarray(g, dtype=np.float64).reshape(-1, 3)
    horizontal = np.hypot(g[:, 0], g[:, 1])
    ok = np.isfinite(g).all(axis=1) & (horizontal > 1e-9)
    if not ok.any():
        return yaw
    az = np.arctan2(g[ok, 1], g[ok, 0])
    heading = yaw + camera_yaw
    off = (az - heading + math.pi) % (2.0 * math.pi) - math.pi
    if np.all(np.abs(off) <= hfov / 2.0 - margin):
        return yaw
    mean = math.atan2(float(np.sin(az).sum()), float(np.cos(az).sum()))
    return _wrap(mean - camera_yaw)
