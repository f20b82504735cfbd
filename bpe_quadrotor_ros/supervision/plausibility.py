"""Whether a motion-capture sample is one the vehicle can have produced (pure: numpy only, no clock).

A sample is refused, like a non-finite one, when it implies a speed or an acceleration beyond the experiment file's
``safety.mocap_*`` limits against the last accepted sample of its topic, when its stamp does not move forward (a
replay, another publisher's stream) or lies ahead of the node's clock, or, for the vehicle's own data, when it
disagrees with what PX4 itself estimates (attitude, velocity) beyond a bound. The last good sample is kept; a run of
refused samples makes the data stale (the mission holds, then lands).

What this cannot see: a falsified stream that stays within physics (a slow drift of the pose, say 0.15 m/s) is a
possible motion, and with one source of positions nothing tells it from a real one. PX4's own estimate is fused
from the same motion capture on a real vehicle, so the attitude and velocity cross-check catches a jump or a
glitch, not a drift (docs/security.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray

# What the own-vehicle cross-check compares against: (R (3, 3) FRD -> NED or None, v (3,) [m/s, NED] or None),
# each None when PX4's estimate is missing or too old to compare.
Reference = Callable[[], tuple[FloatArray | None, FloatArray | None]]


@dataclass(frozen=True)
class MocapLimits:
    """Bounds of a plausible motion-capture stream (``safety`` section of the experiment file).

    Attributes:
        max_speed: fastest the vehicle can fly [m/s].
        max_accel: largest acceleration it can have [m/s^2].
        position_slack: noise and jitter allowed on top of ``max_speed * dt`` between two poses [m].
        velocity_slack: noise allowed on top of ``max_accel * dt`` between two twists, and on ``max_speed`` [m/s].
        max_velocity_error: largest |v_mocap - v_PX4| of the own vehicle [m/s].
        max_attitude_error_deg: largest angle between the own motion-capture and PX4 attitudes [deg].
        max_stamp_ahead_s: a stamp further ahead of the node's clock is refused [s].
    """

    max_speed: float = 10.0
    max_accel: float = 40.0
    position_slack: float = 0.05
    velocity_slack: float = 0.5
    max_velocity_error: float = 3.0
    max_attitude_error_deg: float = 60.0
    max_stamp_ahead_s: float = 0.5


def attitude_error_deg(R_a: FloatArray, R_b: FloatArray) -> float:
    """Angle [deg] of the rotation between two attitudes (3, 3)."""
    c = (float(np.vdot(R_a, R_b)) - 1.0) * 0.5  # trace(R_a^T R_b) = sum of the elementwise products
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _dist(a: FloatArray, b: FloatArray) -> float:
    # per tick and topic: a few scalar operations cost less than numpy's norm of a (3,) array
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    return math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)


class _Judge:
    __slots__ = ("limits", "reference", "last", "t_last")

    def __init__(self, limits: MocapLimits) -> None:
        self.limits = limits
        self.reference: Reference | None = None  # set for the vehicle's own topics only
        self.last: FloatArray | None = None
        self.t_last = -math.inf

    def _stamp(self, stamp: float, now: float) -> str | None:
        if not math.isfinite(stamp):
            return "non-finite stamp"
        if stamp > now + self.limits.max_stamp_ahead_s:
            return f"stamp {stamp - now:.2f} s ahead of the clock"
        if stamp <= self.t_last:
            hint = " (unstamped? the motion capture must carry its capture time)" if stamp == 0.0 else ""
            return f"stamp {stamp:.3f} s not after the last accepted one ({self.t_last:.3f} s){hint}"
        return None


class PoseJudge(_Judge):
    """Plausibility of a pose stream (one topic); :meth:`__call__` keeps the accepted sample as its reference."""

    __slots__ = ()

    def __call__(self, p: FloatArray, R: FloatArray, stamp: float, now: float) -> str | None:
        """Why the pose ``p`` (3,) [m, NED], ``R`` (3, 3) stamped ``stamp`` [s] at ``now`` [s] is refused, or None."""
        why = self._stamp(stamp, now)
        if why is not None:
            return why
        lim = self.limits
        if self.last is not None:
            dt = stamp - self.t_last
            jump = _dist(p, self.last)
            if jump > lim.max_speed * dt + lim.position_slack:
                return f"a {jump:.2f} m jump in {dt * 1e3:.0f} ms (more than {lim.max_speed:g} m/s)"
        if self.reference is not None:
            R_px4, _ = self.reference()
            if R_px4 is not None:
                err = attitude_error_deg(R, R_px4)
                if err > lim.max_attitude_error_deg:
                    return f"attitude {err:.0f} deg from PX4's (more than {lim.max_attitude_error_deg:g} deg)"
        self.last, self.t_last = p, stamp
        return None


class TwistJudge(_Judge):
    """Plausibility of a velocity stream (one topic)."""

    __slots__ = ()

    def __call__(self, v: FloatArray, stamp: float, now: float) -> str | None:
        """Why the velocity ``v`` (3,) [m/s, NED] stamped ``stamp`` [s] at ``now`` [s] is refused, or None."""
        why = self._stamp(stamp, now)
        if why is not None:
            return why
        lim = self.limits
        vx, vy, vz = v.tolist()
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if speed > lim.max_speed + lim.velocity_slack:
            return f"speed {speed:.1f} m/s (more than {lim.max_speed:g} m/s)"
        if self.last is not None:
            dt = stamp - self.t_last
            dv = _dist(v, self.last)
            if dv > lim.max_accel * dt + lim.velocity_slack:
                return f"a {dv:.2f} m/s change in {dt * 1e3:.0f} ms (more than {lim.max_accel:g} m/s^2)"
        if self.reference is not None:
            _, v_px4 = self.reference()
            if v_px4 is not None:
                err = _dist(v, v_px4)
                if err > lim.max_velocity_error:
                    return f"velocity {err:.2f} m/s from PX4's (more than {lim.max_velocity_error:g} m/s)"
        self.last, self.t_last = v, stamp
        return None
