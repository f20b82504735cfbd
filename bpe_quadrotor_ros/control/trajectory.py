"""Desired trajectories ``p_i*(t)`` with analytic velocity, acceleration (the paper's ``u_i*``) and jerk.

Everything is NED metres and seconds; time is always an argument (nothing here reads a clock). A
:class:`Trajectory` describes one agent, a :class:`FormationTrajectory` all agents ``1..n``. Both are
vectorised over time (:meth:`Trajectory.sample_many`) because the offline simulator precomputes ~10^4 samples.
A controller tick needs the opposite: a few agents at one time. :meth:`FormationTrajectory.sample_agents` serves it
with plain-float math (numpy's per-call cost dominates on (1, 3) arrays); it agrees with :meth:`sample_many` to
rounding (``math.sin`` and ``np.sin`` may differ in the last bit).

Breakpoints are the times where ``v``, ``a`` or ``j`` is discontinuous (for instance the ``|t - 40|`` kink of
scenario S2). At a breakpoint every sampler returns the right-hand limit, so an integrator that restarts at a
breakpoint starts from the correct values. Breakpoints may lie outside a mission window (e.g. a piecewise-linear
function that holds its first value before its first knot has a breakpoint there): callers filter to their window.

The paper's scenarios (docs/control.md#scenarios) are :func:`paper_s1`, :func:`paper_s2` and
:func:`paper_flight`; they are built from the same building blocks a user can compose in YAML (the experiment
file's ``trajectory`` block, whose schema and builders are in :mod:`bpe_quadrotor_ros.config.trajectory_specs`).
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from itertools import chain

import numpy as np

from bpe_quadrotor_ros.control.geometry import Vec3
from bpe_quadrotor_ros.control.validate import FloatArray, check_array
from bpe_quadrotor_ros.errors import InputError

Samples = tuple[FloatArray, FloatArray, FloatArray, FloatArray]
"""``(p, v, a, j)``: positions [m], velocities [m/s], accelerations [m/s^2], jerks [m/s^3], NED."""

Sample1 = tuple[Vec3, Vec3, Vec3, Vec3]
"""``(p, v, a, j)`` of one agent at one time as plain floats [m, m/s, m/s^2, m/s^3, NED] (the fast path)."""
Scalar1 = tuple[float, float, float, float]
"""``(s, s', s'', s''')`` at one time as plain floats."""

_Z3: Vec3 = (0.0, 0.0, 0.0)
_chain = chain.from_iterable

_CONTINUITY_TOL_M = 1e-9  # a piecewise switch may not move the desired position by more than this


# --------------------------------------------------------------------------------------------------------------
# Scalar functions of time (scale factors, amplitudes, altitudes), with three analytic derivatives.
# --------------------------------------------------------------------------------------------------------------
class ScalarFunction(ABC):
    """A scalar function of time ``s(t)`` with analytic ``s'``, ``s''``, ``s'''``."""

    @abstractmethod
    def eval(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(s, s', s'', s''')`` at times ``t``: each (k,), for ``t`` (k,) [s]. Right-hand limit at a kink."""

    def eval1(self, t: float) -> Scalar1:
        """``(s, s', s'', s''')`` at one finite time ``t`` [s] as floats, unchecked; the values of :meth:`eval`.

        The built-in functions override it with plain-float math; a subclass that does not falls back on :meth:`eval`.
        """
        s0, s1, s2, s3 = self.eval(np.array([t], dtype=np.float64))
        return float(s0[0]), float(s1[0]), float(s2[0]), float(s3[0])

    @property
    @abstractmethod
    def breakpoints(self) -> tuple[float, ...]:
        """Sorted times [s] where a derivative of ``s`` is discontinuous."""


@dataclass(frozen=True)
class ConstantScalar(ScalarFunction):
    """``s(t) = value``."""

    value: float

    def eval(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        z = np.zeros_like(t)
        return np.full_like(t, self.value), z, z, z

    def eval1(self, t: float) -> Scalar1:
        return self.value, 0.0, 0.0, 0.0

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return ()


@dataclass(frozen=True)
class SinusoidScalar(ScalarFunction):
    """``s(t) = mean + amplitude sin(rate t + phase)``; rate [rad/s], phase [rad]."""

    amplitude: float
    rate: float
    mean: float = 0.0
    phase: float = 0.0

    def eval(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        th = self.rate * t + self.phase
        s, c = np.sin(th), np.cos(th)
        w, amp = self.rate, self.amplitude
        return self.mean + amp * s, amp * w * c, -amp * w**2 * s, -amp * w**3 * c

    def eval1(self, t: float) -> Scalar1:
        th = self.rate * t + self.phase
        s, c = math.sin(th), math.cos(th)
        w, amp = self.rate, self.amplitude
        return self.mean + amp * s, amp * w * c, -amp * w**2 * s, -amp * w**3 * c

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return ()


class PiecewiseLinearScalar(ScalarFunction):
    """Linear interpolation through knots ``(times[k], values[k])``.

    Args:
        times: (m,) knot times [s], strictly increasing, m >= 1.
        values: (m,) values at the knots.
        extrapolate: ``"hold"`` keeps the end values outside the knots, ``"linear"`` continues the end slopes.
    """

    def __init__(self, times: Sequence[float], values: Sequence[float], extrapolate: str = "hold") -> None:
        tk = check_array("times", times, (None,))
        vk = check_array("values", values, (tk.shape[0],))
        if tk.shape[0] < 1:
            raise InputError("times: needs at least one knot")
        if np.any(np.diff(tk) <= 0.0):
            raise InputError(f"times: must increase strictly, got {tk.tolist()}")
        if extrapolate not in ("hold", "linear"):
            raise InputError(f"extrapolate: must be 'hold' or 'linear', got {extrapolate!r}")
        if extrapolate == "linear" and tk.shape[0] < 2:
            raise InputError("extrapolate: 'linear' needs at least two knots")
        self.times = tk
        self.values = vk
        self.extrapolate = extrapolate
        inner = np.diff(vk) / np.diff(tk) if tk.shape[0] > 1 else np.zeros(0)
        if extrapolate == "hold":
            left = right = 0.0
        else:
            left, right = float(inner[0]), float(inner[-1])
        # Region r = searchsorted(times, t, 'right'): r = 0 before the first knot, r = m after the last one.
        self._slopes = np.concatenate(([left], inner, [right]))
        self._anchor_t = np.concatenate(([tk[0]], tk))
        self._anchor_v = np.concatenate(([vk[0]], vk))
        jumps = np.abs(np.diff(self._slopes)) > 0.0
        self._breakpoints = tuple(float(x) for x in tk[jumps])
        # Lists for eval1: bisect_right on a list is searchsorted(side='right') without numpy's per-call cost.
        self._times_l: list[float] = tk.tolist()
        self._slopes_l: list[float] = self._slopes.tolist()
        self._anchor_t_l: list[float] = self._anchor_t.tolist()
        self._anchor_v_l: list[float] = self._anchor_v.tolist()

    def eval(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        # side='right' puts a knot into the segment that starts there: the right-hand limit.
        r = np.searchsorted(self.times, t, side="right")
        slope = self._slopes[r]
        z = np.zeros_like(t)
        return self._anchor_v[r] + slope * (t - self._anchor_t[r]), slope, z, z

    def eval1(self, t: float) -> Scalar1:
        r = bisect.bisect_right(self._times_l, t)  # the right-hand limit at a knot, as in eval
        slope = self._slopes_l[r]
        return self._anchor_v_l[r] + slope * (t - self._anchor_t_l[r]), slope, 0.0, 0.0

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return self._breakpoints

    def __repr__(self) -> str:
        return (
            f"PiecewiseLinearScalar(times={self.times.tolist()}, values={self.values.tolist()}, "
            f"extrapolate={self.extrapolate!r})"
        )


# --------------------------------------------------------------------------------------------------------------
# Trajectories of one agent
# --------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectorySample:
    """Desired state of one agent at one time.

    Attributes:
        p: (3,) position [m, NED].
        v: (3,) velocity [m/s, NED].
        a: (3,) acceleration [m/s^2, NED] (the paper's feed-forward ``u_i*``).
        j: (3,) jerk [m/s^3, NED] (used for ``du_i``, docs/control.md#rates).
    """

    p: FloatArray
    v: FloatArray
    a: FloatArray
    j: FloatArray


class Trajectory(ABC):
    """Desired trajectory of one agent with analytic derivatives (NED, SI units)."""

    @abstractmethod
    def _eval(self, t: FloatArray) -> Samples:
        """Unchecked evaluation: ``t`` is a finite float64 (k,) array; returns four (k, 3) arrays."""

    def _eval1(self, t: float) -> Sample1:
        """Unchecked evaluation at one finite time ``t`` [s], as plain floats: the values of :meth:`_eval`.

        The built-in blocks override it with float math that repeats :meth:`_eval` operation by operation, so the
        two agree to the last bit except where ``math.sin``/``math.cos`` and numpy's differ. A subclass that does
        not override it falls back on :meth:`_eval`.
        """
        p, v, a, j = self._eval(np.array([t], dtype=np.float64))
        return _tuple3(p[0]), _tuple3(v[0]), _tuple3(a[0]), _tuple3(j[0])

    @property
    @abstractmethod
    def breakpoints(self) -> tuple[float, ...]:
        """Sorted times [s] where v, a or j is discontinuous; samplers return the right-hand limit there."""

    def sample(self, t: float) -> TrajectorySample:
        """Desired position, velocity, acceleration and jerk at time ``t`` [s] (right-hand limit at a breakpoint)."""
        tt = check_array("t", [t], (1,))
        p, v, a, j = self._eval(tt)
        return TrajectorySample(p=p[0], v=v[0], a=a[0], j=j[0])

    def sample_many(self, t: FloatArray) -> Samples:
        """Vectorised :meth:`sample`.

        Args:
            t: (k,) times [s].

        Returns:
            ``(p, v, a, j)``, each (k, 3) [m, m/s, m/s^2, m/s^3, NED].
        """
        return self._eval(check_array("t", t, (None,)))


def _tuple3(x: FloatArray | Sequence[float]) -> Vec3:
    """A (3,) array or sequence as a tuple of three floats."""
    a, b, c = x.tolist() if isinstance(x, np.ndarray) else x
    return float(a), float(b), float(c)


def _vec(t: FloatArray, x: FloatArray) -> FloatArray:
    """A (3,) vector repeated for each of the (k,) times: (k, 3)."""
    return np.broadcast_to(x, (t.shape[0], 3)).copy()


class StaticPoint(Trajectory):
    """``p = point``: a hover point or a constant offset.

    Args:
        point: (3,) position [m, NED].
    """

    def __init__(self, point: FloatArray | Sequence[float]) -> None:
        self.point = check_array("point", point, (3,))
        self._point1 = _tuple3(self.point)

    def _eval(self, t: FloatArray) -> Samples:
        z = np.zeros((t.shape[0], 3))
        return _vec(t, self.point), z, z.copy(), z.copy()

    def _eval1(self, t: float) -> Sample1:
        return self._point1, _Z3, _Z3, _Z3

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return ()

    def __repr__(self) -> str:
        return f"StaticPoint({self.point.tolist()})"


class LinearMotion(Trajectory):
    """``p = start + velocity t``: translation at constant velocity.

    Args:
        start: (3,) position at t = 0 [m, NED].
        velocity: (3,) velocity [m/s, NED].
    """

    def __init__(self, start: FloatArray | Sequence[float], velocity: FloatArray | Sequence[float]) -> None:
        self.start = check_array("start", start, (3,))
        self.velocity = check_array("velocity", velocity, (3,))
        self._start1, self._velocity1 = _tuple3(self.start), _tuple3(self.velocity)

    def _eval(self, t: FloatArray) -> Samples:
        z = np.zeros((t.shape[0], 3))
        return self.start + t[:, None] * self.velocity, _vec(t, self.velocity), z, z.copy()

    def _eval1(self, t: float) -> Sample1:
        (s0, s1, s2), (w0, w1, w2) = self._start1, self._velocity1
        return (s0 + t * w0, s1 + t * w1, s2 + t * w2), self._velocity1, _Z3, _Z3

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return ()

    def __repr__(self) -> str:
        return f"LinearMotion(start={self.start.tolist()}, velocity={self.velocity.tolist()})"


def _scale_product(s: tuple[FloatArray, FloatArray, FloatArray, FloatArray], f: Samples) -> Samples:
    """Product rule for ``p = s(t) f(t)`` with scalar s (k,) and vector f (k, 3), up to the third derivative."""
    s0, s1, s2, s3 = (x[:, None] for x in s)
    f0, f1, f2, f3 = f
    return (
        s0 * f0,
        s1 * f0 + s0 * f1,
        s2 * f0 + 2.0 * s1 * f1 + s0 * f2,
        s3 * f0 + 3.0 * s2 * f1 + 3.0 * s1 * f2 + s0 * f3,
    )


def _scale_product1(s: Scalar1, f: Sample1) -> Sample1:
    """:func:`_scale_product` at one time, in floats: the same operations in the same order, per axis."""
    s0, s1, s2, s3 = s
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2), (d0, d1, d2) = f
    return (
        (s0 * a0, s0 * a1, s0 * a2),
        (s1 * a0 + s0 * b0, s1 * a1 + s0 * b1, s1 * a2 + s0 * b2),
        (
            s2 * a0 + 2.0 * s1 * b0 + s0 * c0,
            s2 * a1 + 2.0 * s1 * b1 + s0 * c1,
            s2 * a2 + 2.0 * s1 * b2 + s0 * c2,
        ),
        (
            s3 * a0 + 3.0 * s2 * b0 + 3.0 * s1 * c0 + s0 * d0,
            s3 * a1 + 3.0 * s2 * b1 + 3.0 * s1 * c1 + s0 * d1,
            s3 * a2 + 3.0 * s2 * b2 + 3.0 * s1 * c2 + s0 * d2,
        ),
    )


class ScaledOffset(Trajectory):
    """``p = s(t) offset``: an offset whose length varies in time (e.g. S1's breathing agent 2).

    Args:
        offset: (3,) vector [m, NED].
        scale: scalar function of time (dimensionless).
    """

    def __init__(self, offset: FloatArray | Sequence[float], scale: ScalarFunction) -> None:
        self.offset = check_array("offset", offset, (3,))
        self.scale = scale
        self._offset1 = _tuple3(self.offset)

    def _eval(self, t: FloatArray) -> Samples:
        z = np.zeros((t.shape[0], 3))
        return _scale_product(self.scale.eval(t), (_vec(t, self.offset), z, z, z))

    def _eval1(self, t: float) -> Sample1:
        # _scale_product1(self.scale.eval1(t), (offset, 0, 0, 0)) written out: a product with a zero is the same
        # (signed) zero on every axis, so each is formed once
        s0, s1, s2, s3 = self.scale.eval1(t)
        a0, a1, a2 = self._offset1
        z0, z1, z2, z3 = s0 * 0.0, 2.0 * s1 * 0.0, 3.0 * s2 * 0.0, 3.0 * s1 * 0.0
        return (
            (s0 * a0, s0 * a1, s0 * a2),
            (s1 * a0 + z0, s1 * a1 + z0, s1 * a2 + z0),
            (s2 * a0 + z1 + z0, s2 * a1 + z1 + z0, s2 * a2 + z1 + z0),
            (s3 * a0 + z2 + z3 + z0, s3 * a1 + z2 + z3 + z0, s3 * a2 + z2 + z3 + z0),
        )

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return self.scale.breakpoints

    def __repr__(self) -> str:
        return f"ScaledOffset(offset={self.offset.tolist()}, scale={self.scale!r})"


class Rotation(Trajectory):
    """``p = center + s(t) Rot(axis, rate t + phase) offset``: circular motion or a rotating (rescaled) offset.

    ``Rot(k, theta)`` is the right-hand rotation by ``theta`` about the unit axis ``k`` (Rodrigues), so
    ``Rotation(axis=[0, 1, 0], offset=d, rate=0.5)`` is the paper's ``R_y(t/2) d``.

    Args:
        axis: (3,) rotation axis (any non-zero length) [NED].
        offset: (3,) vector from the centre at angle 0 [m, NED].
        rate: angular rate [rad/s].
        phase: angle at t = 0 [rad].
        center: (3,) centre [m, NED].
        scale: scalar function of time multiplying the rotated offset (default 1).
    """

    def __init__(
        self,
        axis: FloatArray | Sequence[float],
        offset: FloatArray | Sequence[float],
        rate: float,
        phase: float = 0.0,
        center: FloatArray | Sequence[float] = (0.0, 0.0, 0.0),
        scale: ScalarFunction | None = None,
    ) -> None:
        ax = check_array("axis", axis, (3,))
        norm = float(np.linalg.norm(ax))
        if norm < 1e-12:
            raise InputError("axis: must be non-zero")
        self.axis = ax / norm
        self.offset = check_array("offset", offset, (3,))
        self.rate = float(check_array("rate", rate, ()))
        self.phase = float(check_array("phase", phase, ()))
        self.center = check_array("center", center, (3,))
        self.scale = scale if scale is not None else ConstantScalar(1.0)
        # Rodrigues: Rot(k, th) r0 = r_par + cos(th) a + sin(th) b with a = r0 - r_par, b = k x a.
        self._par = self.axis * float(self.axis @ self.offset)
        self._a = self.offset - self._par
        self._b = np.cross(self.axis, self._a)
        self._par1, self._a1, self._b1 = _tuple3(self._par), _tuple3(self._a), _tuple3(self._b)
        self._center1 = _tuple3(self.center)
        self._w2, self._w3 = -(self.rate**2), self.rate**3  # _eval1's -w^2 and w^3

    @staticmethod
    def offset_for_radius(axis: FloatArray | Sequence[float], radius: float) -> FloatArray:
        """The angle-0 offset for a given radius: ``radius`` times north projected normal to the axis (east if
        the axis is north). Returns (3,) [m, NED]."""
        ax = check_array("axis", axis, (3,))
        norm = float(np.linalg.norm(ax))
        if norm < 1e-12:
            raise InputError("axis: must be non-zero")
        k = ax / norm
        for ref in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
            perp = ref - k * float(k @ ref)
            if np.linalg.norm(perp) > 1e-6:
                return float(radius) * perp / float(np.linalg.norm(perp))
        raise AssertionError("unreachable: north and east cannot both be parallel to an axis")

    def _eval(self, t: FloatArray) -> Samples:
        th = self.rate * t + self.phase
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        w, a, b = self.rate, self._a, self._b
        f = (
            self._par + c * a + s * b,
            w * (-s * a + c * b),
            -(w**2) * (c * a + s * b),
            w**3 * (s * a - c * b),
        )
        p, v, acc, j = _scale_product(self.scale.eval(t), f)
        return p + self.center, v, acc, j

    def _eval1(self, t: float) -> Sample1:
        th = self.rate * t + self.phase
        c, s = math.cos(th), math.sin(th)
        w, w2, w3 = self.rate, self._w2, self._w3
        (r0, r1, r2), (a0, a1, a2), (b0, b1, b2) = self._par1, self._a1, self._b1
        # per axis, the operations of _eval: par + c a + s b, w (-s a + c b), -w^2 (c a + s b), w^3 (s a - c b),
        # each product formed once
        ns = -s
        ca0, ca1, ca2, sb0, sb1, sb2 = c * a0, c * a1, c * a2, s * b0, s * b1, s * b2
        cb0, cb1, cb2, sa0, sa1, sa2 = c * b0, c * b1, c * b2, s * a0, s * a1, s * a2
        f00, f01, f02 = r0 + ca0 + sb0, r1 + ca1 + sb1, r2 + ca2 + sb2
        f10, f11, f12 = w * (ns * a0 + cb0), w * (ns * a1 + cb1), w * (ns * a2 + cb2)
        f20, f21, f22 = w2 * (ca0 + sb0), w2 * (ca1 + sb1), w2 * (ca2 + sb2)
        f30, f31, f32 = w3 * (sa0 - cb0), w3 * (sa1 - cb1), w3 * (sa2 - cb2)
        # _scale_product1 written out (2 s', 3 s'', 3 s' formed once), then the centre
        s0, s1, s2, s3 = self.scale.eval1(t)
        k1, k2, k3 = 2.0 * s1, 3.0 * s2, 3.0 * s1
        c0, c1, c2 = self._center1
        return (
            (s0 * f00 + c0, s0 * f01 + c1, s0 * f02 + c2),
            (s1 * f00 + s0 * f10, s1 * f01 + s0 * f11, s1 * f02 + s0 * f12),
            (s2 * f00 + k1 * f10 + s0 * f20, s2 * f01 + k1 * f11 + s0 * f21, s2 * f02 + k1 * f12 + s0 * f22),
            (
                s3 * f00 + k2 * f10 + k3 * f20 + s0 * f30,
                s3 * f01 + k2 * f11 + k3 * f21 + s0 * f31,
                s3 * f02 + k2 * f12 + k3 * f22 + s0 * f32,
            ),
        )

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return self.scale.breakpoints

    def __repr__(self) -> str:
        return (
            f"Rotation(axis={self.axis.tolist()}, offset={self.offset.tolist()}, rate={self.rate}, "
            f"phase={self.phase}, center={self.center.tolist()}, scale={self.scale!r})"
        )


class SumTrajectory(Trajectory):
    """``p = sum_k p_k``: composes blocks, e.g. a leader path plus a rotating rescaled offset (scenario S2).

    Args:
        terms: the blocks, at least one.
    """

    def __init__(self, terms: Sequence[Trajectory]) -> None:
        if len(terms) < 1:
            raise InputError("terms: needs at least one block")
        self.terms = tuple(terms)

    def _eval(self, t: FloatArray) -> Samples:
        p, v, a, j = self.terms[0]._eval(t)
        p, v, a, j = p.copy(), v.copy(), a.copy(), j.copy()
        for term in self.terms[1:]:
            dp, dv, da, dj = term._eval(t)
            p += dp
            v += dv
            a += da
            j += dj
        return p, v, a, j

    def _eval1(self, t: float) -> Sample1:
        terms = self.terms
        first = terms[0]._eval1(t)
        if len(terms) == 1:
            return first
        (p0, p1, p2), (v0, v1, v2), (a0, a1, a2), (j0, j1, j2) = first
        if len(terms) == 2:  # the common case (a path plus an offset): one addition per value, no loop
            (q0, q1, q2), (w0, w1, w2), (b0, b1, b2), (k0, k1, k2) = terms[1]._eval1(t)
            return ((p0 + q0, p1 + q1, p2 + q2), (v0 + w0, v1 + w1, v2 + w2), (a0 + b0, a1 + b1, a2 + b2),
                    (j0 + k0, j1 + k1, j2 + k2))
        for term in terms[1:]:  # left to right, as _eval accumulates
            (q0, q1, q2), (w0, w1, w2), (b0, b1, b2), (k0, k1, k2) = term._eval1(t)
            p0, p1, p2, v0, v1, v2 = p0 + q0, p1 + q1, p2 + q2, v0 + w0, v1 + w1, v2 + w2
            a0, a1, a2, j0, j1, j2 = a0 + b0, a1 + b1, a2 + b2, j0 + k0, j1 + k1, j2 + k2
        return (p0, p1, p2), (v0, v1, v2), (a0, a1, a2), (j0, j1, j2)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        return tuple(sorted({b for term in self.terms for b in term.breakpoints}))

    def __repr__(self) -> str:
        return f"SumTrajectory({list(self.terms)!r})"


class PiecewiseTrajectory(Trajectory):
    """Segments in time: segment k is active on ``[starts[k], starts[k+1])``.

    The first segment is also used before its start, the last one forever after its start.

    Args:
        segments: ``(start [s], block)`` pairs with strictly increasing starts.
        relative: True evaluates segment k's block at ``t - starts[k]`` (each segment starts at its own zero);
            False evaluates it at absolute ``t``.

    Raises:
        InputError: starts not increasing, or the desired position jumps at a switch.
    """

    def __init__(self, segments: Sequence[tuple[float, Trajectory]], relative: bool = True) -> None:
        if len(segments) < 1:
            raise InputError("segments: needs at least one segment")
        starts = check_array("segments[].start", [s for s, _ in segments], (None,))
        if np.any(np.diff(starts) <= 0.0):
            raise InputError(f"segments: starts must increase strictly, got {starts.tolist()}")
        self.starts = starts
        self.blocks = tuple(b for _, b in segments)
        self.relative = relative
        self._starts_l: list[float] = starts.tolist()
        for k in range(1, len(self.blocks)):
            tk = np.array([starts[k]])
            before = self.blocks[k - 1]._eval(tk - (starts[k - 1] if relative else 0.0))[0][0]
            after = self.blocks[k]._eval(tk - (starts[k] if relative else 0.0))[0][0]
            jump = float(np.linalg.norm(after - before))
            if jump > _CONTINUITY_TOL_M:
                raise InputError(
                    f"segments[{k}]: the desired position jumps by {jump:.6g} m at t = {starts[k]:g} s "
                    "(segments must join continuously)"
                )

    def _eval(self, t: FloatArray) -> Samples:
        k = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.blocks) - 1)
        out = [np.empty((t.shape[0], 3)) for _ in range(4)]
        for idx in np.unique(k):
            mask = k == idx
            tau = t[mask] - (self.starts[idx] if self.relative else 0.0)
            for dst, src in zip(out, self.blocks[idx]._eval(tau), strict=False):
                dst[mask] = src
        return out[0], out[1], out[2], out[3]

    def _eval1(self, t: float) -> Sample1:
        k = min(max(bisect.bisect_right(self._starts_l, t) - 1, 0), len(self.blocks) - 1)  # as _eval's clip
        return self.blocks[k]._eval1(t - self._starts_l[k] if self.relative else t)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        n = len(self.blocks)
        bps = {float(s) for s in self.starts[1:]}
        for k, block in enumerate(self.blocks):
            lo = -math.inf if k == 0 else float(self.starts[k])
            hi = math.inf if k == n - 1 else float(self.starts[k + 1])
            shift = float(self.starts[k]) if self.relative else 0.0
            bps.update(b + shift for b in block.breakpoints if lo <= b + shift < hi)
        return tuple(sorted(bps))

    def __repr__(self) -> str:
        blocks = list(self.blocks)
        return f"PiecewiseTrajectory(starts={self.starts.tolist()}, blocks={blocks!r}, relative={self.relative})"


# --------------------------------------------------------------------------------------------------------------
# The formation
# --------------------------------------------------------------------------------------------------------------
class FormationTrajectory:
    """Desired trajectories of all agents, ids ``1..n``.

    Args:
        agents: agent id -> trajectory; ids must be exactly 1..n.
    """

    def __init__(self, agents: Mapping[int, Trajectory]) -> None:
        ids = tuple(sorted(agents))
        if not ids or ids != tuple(range(1, len(ids) + 1)):
            raise InputError(f"agents: ids must be exactly 1..n, got {list(ids)}")
        for i in ids:
            if not isinstance(agents[i], Trajectory):
                raise InputError(f"agents[{i}]: not a Trajectory ({type(agents[i]).__name__})")
        self.ids: tuple[int, ...] = ids
        self._trajs = tuple(agents[i] for i in ids)

    @property
    def n(self) -> int:
        """Number of agents."""
        return len(self.ids)

    def __getitem__(self, agent_id: int) -> Trajectory:
        """Trajectory of agent ``agent_id``; InputError naming the known ids if there is none."""
        if isinstance(agent_id, bool) or not isinstance(agent_id, int) or not 1 <= agent_id <= len(self.ids):
            raise InputError(f"agent_id: no trajectory for agent {agent_id!r}; known ids {list(self.ids)}")
        return self._trajs[agent_id - 1]

    def __contains__(self, agent_id: object) -> bool:
        return agent_id in self.ids

    def __iter__(self) -> Iterator[int]:
        return iter(self.ids)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def breakpoints(self) -> tuple[float, ...]:
        """Union over agents of their breakpoints [s], sorted."""
        return tuple(sorted({b for tr in self._trajs for b in tr.breakpoints}))

    def sample(self, t: float) -> Samples:
        """``(p, v, a, j)`` of all agents at time ``t`` [s]: each (n, 3), rows ordered as :attr:`ids`."""
        tt = check_array("t", [t], (1,))
        p, v, a, j = self._stack(tt)
        return p[0], v[0], a[0], j[0]

    def sample_agents(self, t: float, agent_ids: Sequence[int]) -> Samples:
        """``(p, v, a, j)`` of the agents ``agent_ids`` only, at time ``t`` [s]: the controller tick's fast path.

        A follower needs its own row and its neighbours' rows, not the whole formation; this evaluates only those,
        in plain floats (no numpy call per block). The values are :meth:`sample`'s rows to rounding (``math.sin``
        and ``math.cos`` may differ from numpy's in the last bit).

        Args:
            t: time [s], finite.
            agent_ids: ids to evaluate, in the order wanted (repeats allowed), e.g. ``(i, *neighbours)``.

        Returns:
            ``(p, v, a, j)``, each (len(agent_ids), 3) [m, m/s, m/s^2, m/s^3, NED], row r for ``agent_ids[r]``.

        Raises:
            InputError: ``t`` not a finite number, or an unknown agent id (naming the known ids).
        """
        try:
            tf = float(t)
        except (TypeError, ValueError):
            tf = math.nan
        if not math.isfinite(tf):
            check_array("t", [t], (1,))  # raises with the message of sample()
        trajs, n = self._trajs, len(self._trajs)
        # an id 1..n is its row (self[...] checks it, and names an unknown id)
        rows = [(trajs[i - 1] if type(i) is int and 0 < i <= n else self[i])._eval1(tf) for i in agent_ids]
        if not rows:
            z = np.zeros((0, 3))
            return z, z.copy(), z.copy(), z.copy()
        # One flat (4 k 3) array filled from the floats in (quantity, row, axis) order, cut into four contiguous
        # (k, 3) blocks: a flat fill costs less than numpy's nested-sequence conversion.
        k = len(rows)
        out = np.fromiter(_chain(_chain(zip(*rows, strict=True))), np.float64, 12 * k).reshape(4, k, 3)
        return out[0], out[1], out[2], out[3]

    def sample_many(self, t: FloatArray) -> Samples:
        """``(p, v, a, j)`` at times ``t`` (k,) [s]: each (k, n, 3), agent axis ordered as :attr:`ids`."""
        return self._stack(check_array("t", t, (None,)))

    def _stack(self, t: FloatArray) -> Samples:
        per = [tr._eval(t) for tr in self._trajs]
        p, v, a, j = (np.stack([s[q] for s in per], axis=1) for q in range(4))
        return p, v, a, j

    def __repr__(self) -> str:
        return f"FormationTrajectory({dict(zip(self.ids, self._trajs, strict=False))!r})"


# --------------------------------------------------------------------------------------------------------------
# The paper's scenarios (docs/control.md#scenarios)
# --------------------------------------------------------------------------------------------------------------
_NORTH_STEP = (0.0, 0.2, 0.0)  # S1: every agent translates along y at 1/5 m/s


def paper_s1() -> FormationTrajectory:
    """Scenario S1 (time-varying shape, 4 agents): ``p1* = [1, t/5, 1]``,
    ``p2* = [-1 - 0.75 sin t, t/5, 1 + 0.75 sin t]``, ``p3* = [-1, t/5, -1]``, ``p4* = [1, t/5, -1]``."""
    return FormationTrajectory(
        {
            1: LinearMotion([1.0, 0.0, 1.0], _NORTH_STEP),
            2: SumTrajectory(
                [
                    LinearMotion([-1.0, 0.0, 1.0], _NORTH_STEP),
                    ScaledOffset([-0.75, 0.0, 0.75], SinusoidScalar(amplitude=1.0, rate=1.0)),
                ]
            ),
            3: LinearMotion([-1.0, 0.0, -1.0], _NORTH_STEP),
            4: LinearMotion([1.0, 0.0, -1.0], _NORTH_STEP),
        }
    )


S2_KINK_S = 40.0  # S2: the formation is smallest at t = 40 s (the |t - 40| kink, a breakpoint)


def paper_s2() -> FormationTrajectory:
    """Scenario S2 (rotating rigid shape rescaled through a window, 4 agents): ``p1* = [0, 0.4 t, 0]``,
    ``p_i* = p1* + R_y(t/2) d_i``, ``d_2 = (1 + |t - 40|/20) e3``, ``d_3 = R_y(-2pi/3) d_2``,
    ``d_4 = R_y(-4pi/3) d_2``. Breakpoint at 40 s (velocity jumps by 0.1 m/s for agents 2..4)."""
    leader = LinearMotion([0.0, 0.0, 0.0], [0.0, 0.4, 0.0])
    # 1 + |t - 40|/20 for every t: knots 0, 40, 80 with values 3, 1, 3 and linear extrapolation.
    scale = PiecewiseLinearScalar([0.0, S2_KINK_S, 80.0], [3.0, 1.0, 3.0], extrapolate="linear")
    agents: dict[int, Trajectory] = {1: leader}
    for i, phase in ((2, 0.0), (3, -2.0 * math.pi / 3.0), (4, -4.0 * math.pi / 3.0)):
        # R_y(t/2) R_y(phase) d = R_y(t/2 + phase) d
        offset = Rotation(axis=[0.0, 1.0, 0.0], offset=[0.0, 0.0, 1.0], rate=0.5, phase=phase, scale=scale)
        agents[i] = SumTrajectory([leader, offset])
    return FormationTrajectory(agents)


FLIGHT_OMEGA = 2.0 * math.pi * 0.25  # [rad/s] flight experiment circle rate
FLIGHT_KNOTS_S = (0.0, 30.0, 80.0, 130.0)  # t = 0, t1, t2, t3


def paper_flight() -> FormationTrajectory:
    """The flight experiment (3 agents), the published code's formula for index i = 0, 1, 2 (agent id i + 1):
    ``p_i* = [A_i(t) sin(w t - i pi/2), A_i(t) cos(w t - i pi/2), z_i(t)]``, ``w = 2 pi 0.25``.

    Followers: ``A_i`` = 0.75 i until 30 s, linear to 0.25 i at 80 s, back to 0.75 i at 130 s; ``z`` = -0.5 m
    until 30 s, linear to -1.25 m at 80 s and -2.0 m at 130 s. Leader: ``A = 0``, ``z`` linear from -1.0 m to
    -2.1 m over 130 s. End values are held after 130 s. Breakpoints 0 (leader), 30, 80, 130 s.
    """
    agents: dict[int, Trajectory] = {
        1: ScaledOffset([0.0, 0.0, 1.0], PiecewiseLinearScalar([0.0, 130.0], [-1.0, -2.1])),
    }
    z = PiecewiseLinearScalar(FLIGHT_KNOTS_S, [-0.5, -0.5, -1.25, -2.0])
    for i in (1, 2):
        amp = PiecewiseLinearScalar(FLIGHT_KNOTS_S, [0.75 * i, 0.75 * i, 0.25 * i, 0.75 * i])
        # [sin th, cos th, 0] with th = w t - i pi/2 is east [0, 1, 0] rotated by +th about -z (up):
        # Rodrigues with k = -e3, a = e2 gives b = k x a = e1, so cos(th) e2 + sin(th) e1.
        circle = Rotation(
            axis=[0.0, 0.0, -1.0], offset=[0.0, 1.0, 0.0], rate=FLIGHT_OMEGA, phase=-i * math.pi / 2.0, scale=amp
        )
        agents[i + 1] = SumTrajectory([circle, ScaledOffset([0.0, 0.0, 1.0], z)])
    return FormationTrajectory(agents)


SCENARIOS: dict[str, Callable[[], FormationTrajectory]] = {
    "paper_s1": paper_s1,
    "paper_s2": paper_s2,
    "paper_flight": paper_flight,
}
"""Scenario name (the YAML ``trajectory.scenario``) -> constructor."""
