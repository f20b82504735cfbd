"""The bearing-based leader-follower control law (docs/control.md), NED/FRD, SI units.

Two layers:

* Vectorised primitives (``bearing_terms``, ``collision_terms``, ``saturate``, ``thrust_and_axis``,
  ``body_rates``) that work on stacked arrays, so the offline simulator evaluates a whole formation per call.
  They trust their inputs.
* ``follower_command`` and ``leader_command``: one agent's full command from only what that agent may know,
  validated at the edge. A follower's signature takes no absolute position: bearings, relative velocities (and,
  for the collision term only, distances), its own attitude, the desired trajectories and gains. They run once per
  control tick, so they compute in plain floats: one row of the primitives, same operations, same order (the tests
  hold the two equal to rounding).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import chain
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from bpe_quadrotor_ros.control.geometry import GRAVITY, Vec3
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.control.validate import FloatArray, check_floats, check_positive
from bpe_quadrotor_ros.errors import InputError

BoolArray = NDArray[np.bool_]
_FLOAT64 = np.dtype(np.float64)  # the native float64 descriptor (a singleton: compared with ``is``)
_chain = chain.from_iterable

# Smallest vertical specific force kept when saturating [m/s^2]: the rotors can only push "up" (along -r3 in NED).
MIN_VERTICAL_SPECIFIC_FORCE = 0.2 * GRAVITY


@dataclass(frozen=True)
class ControlOutput:
    """One agent's command and the terms it was made of.

    Attributes:
        omega: (3,) body-rate command [rad/s, FRD], yaw-hold term included.
        thrust: collective thrust [N].
        u: (3,) virtual acceleration used, after saturation [m/s^2, NED].
        u_b: (3,) bearing term incl. feed-forward u* (leader: PD + feed-forward) [m/s^2, NED].
        u_c: (3,) collision term [m/s^2, NED] (zero for the leader).
        r3_star: (3,) desired body z axis [NED].
        accel_saturated: |u| was limited to ``Limits.max_accel``.
        tilt_saturated: the tilt of r3* was limited to ``Limits.max_tilt_deg`` (or thrust kept pointing up).
        inside_safety_radius: a neighbour was closer than ``r`` (the term was clamped and stays finite).
        min_distance: smallest neighbour distance [m]; ``inf`` if none or unknown.
    """

    omega: FloatArray
    thrust: float
    u: FloatArray
    u_b: FloatArray
    u_c: FloatArray
    r3_star: FloatArray
    accel_saturated: bool
    tilt_saturated: bool
    inside_safety_radius: bool
    min_distance: float


# --------------------------------------------------------------------------------------------------------------------
# Vectorised primitives
# --------------------------------------------------------------------------------------------------------------------
def projector_apply(g: FloatArray, x: FloatArray) -> FloatArray:
    """``P(g) x = x - g (g . x)`` row by row for (E, 3) unit ``g`` and (E, 3) ``x``."""
    out: FloatArray = x - g * (g * x).sum(axis=-1, keepdims=True)
    return out


def bearing_terms(
    g: FloatArray, p_ij_star: FloatArray, vt_ij: FloatArray, kp: FloatArray, kd: FloatArray
) -> FloatArray:
    """Per-edge bearing term ``-k_p P(g_ij) p_ij* + k_d vt_ij`` (docs/control.md#follower; sign of k_d: erratum E1).

    Args:
        g: (E, 3) measured unit bearings i -> j [NED].
        p_ij_star: (E, 3) desired relative positions p_j* - p_i* [m, NED].
        vt_ij: (E, 3) relative velocity errors (v_j - v_i) - (v_j* - v_i*) [m/s, NED].
        kp: (E,) bearing gains; kd: (E,) relative-velocity gains.

    Returns:
        (E, 3) [m/s^2, NED], to be summed over each follower's neighbours and added to u_i*.
    """
    out = []
    for (g0, g1, g2), (s0, s1, s2), (w0, w1, w2), kp_e, kd_e in zip(
        g.tolist(), p_ij_star.tolist(), vt_ij.tolist(), kp.tolist(), kd.tolist(), strict=True
    ):
        gs = g0 * s0 + g1 * s1 + g2 * s2
        # The paper prints "- k_d vt_ij": with vt_ij = v_ij - v_ij* that is positive feedback (docs/control.md#e1).
        out.append((
            kd_e * w0 - kp_e * (s0 - g0 * gs), kd_e * w1 - kp_e * (s1 - g1 * gs), kd_e * w2 - kp_e * (s2 - g2 * gs),
        ))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def gamma(z: FloatArray, eps1: float, eps2: float) -> FloatArray:
    """The collision weight gamma(z) (docs/control.md#collision, with the eps ordering of erratum E2: 0 < eps2 < eps1).

    ``0`` for z > eps1, ``phi(z)/z`` on [eps2, eps1], ``1/z`` on (0, eps2); C^1 on (0, inf). Callers clamp z > 0.
    """
    z = np.asarray(z, dtype=np.float64)
    phi = 0.5 - 0.5 * np.cos(np.pi * (np.clip(z, eps2, eps1) - eps1) / (eps2 - eps1))
    out = np.where(z > eps1, 0.0, np.where(z >= eps2, phi, 1.0) / z)
    return np.asarray(out, dtype=np.float64)


def collision_terms(
    g: FloatArray, v_ij: FloatArray, distance: FloatArray, ko: FloatArray, params: CollisionParams
) -> tuple[FloatArray, BoolArray]:
    """Per-edge collision term ``k_o gamma(d_ij) g g^T v_ij`` with ``d_ij = |p_ij| - r``.

    Args:
        g: (E, 3) unit bearings [NED]; v_ij: (E, 3) relative velocities v_j - v_i [m/s, NED].
        distance: (E,) |p_ij| [m]; ko: (E,) gains.
        params: collision parameters.

    Returns:
        ``(terms (E, 3) [m/s^2, NED], inside (E,) bool)``; ``inside`` marks d_ij <= 0 (inside the safety radius),
        where the margin is clamped to ``z_floor`` so the term stays finite.
    """
    d = distance - params.r
    inside = d <= 0.0
    z = np.maximum(d, params.z_floor)
    w = ko * gamma(z, params.eps1, params.eps2) * np.sum(g * v_ij, axis=-1)
    return w[:, None] * g, inside


def _saturate_row(ux: float, uy: float, uz: float, a_max: float,
                  tan_max: float) -> tuple[float, float, float, bool, bool]:
    """:func:`saturate` of one row: (u_sat x, y, z, accel_saturated, tilt_saturated)."""
    n2 = ux * ux + uy * uy + uz * uz
    acc = n2 > a_max * a_max
    if acc:
        k = a_max / math.sqrt(n2)
        ux, uy, uz = ux * k, uy * k, uz * k
    fz = GRAVITY - uz  # f = g e3 - u; the rotors can only produce f with f_z > 0
    fz_new = max(fz, MIN_VERTICAL_SPECIFIC_FORCE)
    max_xy = fz_new * tan_max
    fxy = math.sqrt(ux * ux + uy * uy)
    tilt = fz < MIN_VERTICAL_SPECIFIC_FORCE or fxy > max_xy
    if tilt:
        k = max_xy / fxy if fxy > max_xy else 1.0
        ux, uy, uz = ux * k, uy * k, GRAVITY - fz_new
    return ux, uy, uz, acc, tilt


def saturate(u: FloatArray, limits: Limits) -> tuple[FloatArray, BoolArray, BoolArray]:
    """Limit |u| and the tilt of the specific force ``f = g e3 - u`` (row by row).

    |u| is scaled down to ``max_accel``; then f is kept pointing up enough (``f_z >= 0.2 g``) and its horizontal part is
    shortened so the tilt of r3* from e3 stays within ``max_tilt_deg``.

    Args:
        u: (n, 3) virtual accelerations [m/s^2, NED].
        limits: saturation limits.

    Returns:
        ``(u_sat (n, 3), accel_saturated (n,) bool, tilt_saturated (n,) bool)``.
    """
    a_max = limits.max_accel
    tan_max = limits.tan_max_tilt
    rows, acc_flags, tilt_flags = [], [], []
    for ux, uy, uz in u.tolist():
        ux, uy, uz, acc, tilt = _saturate_row(ux, uy, uz, a_max, tan_max)
        rows.append((ux, uy, uz))
        acc_flags.append(acc)
        tilt_flags.append(tilt)
    u_sat = np.array(rows, dtype=np.float64).reshape(-1, 3)
    return u_sat, np.array(acc_flags, dtype=bool), np.array(tilt_flags, dtype=bool)


def thrust_and_axis(u: FloatArray, mass: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Thrust and desired body z axis from the virtual acceleration (docs/control.md#thrust, erratum E3).

    ``f = g e3 - u``, ``T = m |f|``, ``r3* = f / |f|`` (at hover r3* = +e3: FRD z points down, rotors push up).
    The paper prints ``r3* = (u - g e3)/|u - g e3|``, which at hover is -e3 (docs/control.md#e3).

    Args:
        u: (n, 3) [m/s^2, NED] (saturated, so f never vanishes); mass: (n,) [kg].

    Returns:
        ``(T (n,) [N], r3_star (n, 3))``.
    """
    T, r3 = [], []
    for (ux, uy, uz), m in zip(u.tolist(), mass.tolist(), strict=True):
        fx, fy, fz = -ux, -uy, GRAVITY - uz
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        T.append(m * fn)
        r3.append((fx / fn, fy / fn, fz / fn))
    return np.array(T, dtype=np.float64), np.array(r3, dtype=np.float64).reshape(-1, 3)


def body_rates(
    R: FloatArray,
    r3_star: FloatArray,
    thrust: FloatArray,
    du: FloatArray,
    mass: FloatArray,
    n_gain: FloatArray,
    k_yaw: FloatArray,
    yaw_error: FloatArray,
) -> FloatArray:
    """Angular-rate command (docs/control.md#rates; feed-forward sign of erratum E4) plus the yaw-hold term.

    ``Omega = n [e3]x R^T r3* - (m/T) P(e3) R^T [r3*]x du``, then ``Omega_z = -k_yaw wrap(psi - psi*)``.

    Args:
        R: (n, 3, 3) attitudes FRD -> NED.
        r3_star: (n, 3) desired body z axes [NED].
        thrust: (n,) [N]; du: (n, 3) derivative of u [m/s^3, NED] (the desired jerk).
        mass: (n,) [kg]; n_gain: (n,) [1/s]; k_yaw: (n,) [1/s]; yaw_error: (n,) wrapped psi - psi* [rad].

    Returns:
        (n, 3) body rates [rad/s, FRD].
    """
    out = []
    for Ri, (r0, r1, r2), T, (d0, d1, d2), m, n, ky, ye in zip(
        R.tolist(), r3_star.tolist(), thrust.tolist(), du.tolist(), mass.tolist(), n_gain.tolist(), k_yaw.tolist(),
        yaw_error.tolist(), strict=True,
    ):
        (a0, a1, a2), (c0, c1, c2), (e0, e1, e2) = Ri
        # body-frame vectors: b = R^T r3* (desired axis), q = R^T du; R^T [r3*]x du = b x q
        b0, b1, b2 = a0 * r0 + c0 * r1 + e0 * r2, a1 * r0 + c1 * r1 + e1 * r2, a2 * r0 + c2 * r1 + e2 * r2
        q0, q1, q2 = a0 * d0 + c0 * d1 + e0 * d2, a1 * d0 + c1 * d1 + e1 * d2, a2 * d0 + c2 * d1 + e2 * d2
        s = m / T
        # n [e3]x b = n (-b_y, b_x, 0). The paper prints "+" before the feed-forward; E4 needs "-" (docs/control.md#e4).
        out.append((-n * b1 - s * (b1 * q2 - b2 * q1), n * b0 - s * (b2 * q0 - b0 * q2), -ky * ye))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def yaw_errors(R: FloatArray, yaw_ref: FloatArray) -> FloatArray:
    """Wrapped yaw errors psi - psi* [rad] of (n, 3, 3) attitudes against (n,) references."""
    pi, two_pi = math.pi, 2.0 * math.pi
    r10, r00 = R[:, 1, 0].tolist(), R[:, 0, 0].tolist()
    refs = yaw_ref.tolist() if np.ndim(yaw_ref) else [float(yaw_ref)] * len(r10)
    out = [(math.atan2(a, b) - ref + pi) % two_pi - pi for a, b, ref in zip(r10, r00, refs, strict=True)]
    return np.array(out, dtype=np.float64)


# --------------------------------------------------------------------------------------------------------------------
# Batched primitives: the same rows as whole-array numpy operations, for large formations
# --------------------------------------------------------------------------------------------------------------------
# The row loops above cost about a microsecond per row and nothing per call; numpy costs about a microsecond per call
# and little per row. The simulator takes these from a formation size on (``sim/vehicle.VECTORISE_FROM``). Each computes
# what the function above computes, with as few numpy calls as it can; the two agree to rounding (test_sim_batched.py).


def _dot3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot products of (m, 3) arrays."""
    out: FloatArray = np.einsum("ij,ij->i", a, b)
    return out


def bearing_terms_batched(
    g: FloatArray, p_ij_star: FloatArray, vt_ij: FloatArray, kp: FloatArray, kd: FloatArray
) -> FloatArray:
    """:func:`bearing_terms` on whole arrays: (E, 3) ``-k_p P(g_ij) p_ij* + k_d vt_ij`` [m/s^2, NED] (erratum E1)."""
    out: FloatArray = kd[:, None] * vt_ij - kp[:, None] * (p_ij_star - g * _dot3(g, p_ij_star)[:, None])
    return out


def collision_terms_batched(
    g: FloatArray, v_ij: FloatArray, distance: FloatArray, ko: FloatArray, params: CollisionParams
) -> tuple[FloatArray, BoolArray]:
    """:func:`collision_terms` on whole arrays, evaluating gamma only on the edges within ``eps1`` of contact (the
    term is zero on every other edge, which in a large formation is most of them)."""
    d = distance - params.r
    inside = d <= 0.0
    near = d <= params.eps1
    out = np.zeros_like(g)
    if near.any():
        z = np.maximum(d[near], params.z_floor)
        w = ko[near] * gamma(z, params.eps1, params.eps2) * _dot3(g[near], v_ij[near])
        out[near] = w[:, None] * g[near]
    return out, inside


def saturate_batched(u: FloatArray, limits: Limits) -> tuple[FloatArray, BoolArray, BoolArray]:
    """:func:`saturate` on whole arrays: ``(u_sat (n, 3), accel_saturated (n,), tilt_saturated (n,))``."""
    a_max = limits.max_accel
    tan_max = limits.tan_max_tilt
    n2 = _dot3(u, u)
    acc = n2 > a_max * a_max
    if acc.any():
        u = u.copy()
        u[acc] *= (a_max / np.sqrt(n2[acc]))[:, None]
    fz = GRAVITY - u[:, 2]  # f = g e3 - u; the rotors can only produce f with f_z > 0
    fz_new = np.maximum(fz, MIN_VERTICAL_SPECIFIC_FORCE)
    max_xy = fz_new * tan_max
    fxy = np.hypot(u[:, 0], u[:, 1])
    over = fxy > max_xy
    tilt = (fz < MIN_VERTICAL_SPECIFIC_FORCE) | over
    if tilt.any():
        u = u.copy()
        u[over, 0:2] *= (max_xy[over] / fxy[over])[:, None]
        u[tilt, 2] = GRAVITY - fz_new[tilt]
    return u, acc, tilt


def thrust_and_axis_batched(u: FloatArray, mass: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`thrust_and_axis` on whole arrays: ``T = m |f|``, ``r3* = f / |f|``, ``f = g e3 - u`` (erratum E3)."""
    f = -u
    f[:, 2] += GRAVITY
    fn = np.sqrt(_dot3(f, f))
    return mass * fn, f / fn[:, None]


def body_rates_batched(
    R: FloatArray,
    r3_star: FloatArray,
    thrust: FloatArray,
    du: FloatArray,
    mass: FloatArray,
    n_gain: FloatArray,
    k_yaw: FloatArray,
    yaw_error: FloatArray,
) -> FloatArray:
    """:func:`body_rates` on whole arrays: (n, 3) ``n [e3]x R^T r3* - (m/T) P(e3) R^T [r3*]x du`` plus the yaw hold
    [rad/s, FRD] (feed-forward sign: erratum E4)."""
    bq = np.stack([r3_star, du], axis=1) @ R  # (n, 2, 3): rows b = R^T r3*, q = R^T du (body frame)
    b, q = bq[:, 0, :], bq[:, 1, :]
    s = mass / thrust
    out = np.empty_like(r3_star)
    out[:, 0] = -n_gain * b[:, 1] - s * (b[:, 1] * q[:, 2] - b[:, 2] * q[:, 1])
    out[:, 1] = n_gain * b[:, 0] - s * (b[:, 2] * q[:, 0] - b[:, 0] * q[:, 2])
    out[:, 2] = -k_yaw * yaw_error
    return out


def yaw_errors_batched(R: FloatArray, yaw_ref: FloatArray) -> FloatArray:
    """:func:`yaw_errors` on whole arrays: wrapped psi - psi* [rad]."""
    out: FloatArray = (np.arctan2(R[:, 1, 0], R[:, 0, 0]) - yaw_ref + math.pi) % (2.0 * math.pi) - math.pi
    return out


def gain_condition(kp: float, kd: float, n_neighbours: int) -> tuple[bool, float]:
    """The paper's sufficient gain condition ``k_d > 1`` and ``0 < k_p < 4/N - 4/(k_d^2 N^3)``.

    Returns:
        ``(holds, kp_bound)``. It is sufficient, not necessary (the paper's flight gains violate it): warn, never
        refuse.
    """
    N = float(n_neighbours)
    bound = 4.0 / N - 4.0 / (kd * kd * N**3)
    return (kd > 1.0 and 0.0 < kp < bound), bound


# --------------------------------------------------------------------------------------------------------------------
# One agent, validated
# --------------------------------------------------------------------------------------------------------------------
def relative_desired(
    i: int, neighbours: Sequence[int], ids: Sequence[int], p_star: FloatArray, v_star: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Desired relative positions and velocities of agent ``i`` to its neighbours.

    Args:
        i: agent id; neighbours: neighbour ids; ids: the ids of the rows of ``p_star``/``v_star``.
        p_star, v_star: (n, 3) desired positions [m] and velocities [m/s] of all agents [NED].

    Returns:
        ``(p_ij_star (k, 3), v_ij_star (k, 3))`` with ``p_ij* = p_j* - p_i*``.
    """
    nbrs, known = tuple(neighbours), tuple(ids)
    key = (i, nbrs, known)
    rows = _RELATIVE_ROWS.get(key)
    if rows is None:
        row = {a: r for r, a in enumerate(known)}
        try:
            rows = row[i], tuple(row[j] for j in nbrs)
        except KeyError as exc:
            raise InputError(f"relative_desired: unknown agent id {exc.args[0]} (known: {list(known)})") from None
        if len(_RELATIVE_ROWS) >= 256:  # a bound for callers with ever new id lists; a node has one
            _RELATIVE_ROWS.clear()
        _RELATIVE_ROWS[key] = rows
    ri, rj = rows
    # Row differences in floats: fancy indexing and two array subtractions cost more than the arithmetic itself.
    P = (p_star if type(p_star) is np.ndarray and p_star.dtype is _FLOAT64 else np.asarray(p_star, dtype=np.float64))
    V = (v_star if type(v_star) is np.ndarray and v_star.dtype is _FLOAT64 else np.asarray(v_star, dtype=np.float64))
    P, V = P.tolist(), V.tolist()
    (pi0, pi1, pi2), (vi0, vi1, vi2) = P[ri], V[ri]
    if not rj:
        return np.zeros((0, 3)), np.zeros((0, 3))
    flat: list[float] = []
    for r in rj:
        a = P[r]
        flat += (a[0] - pi0, a[1] - pi1, a[2] - pi2)
    for r in rj:
        a = V[r]
        flat += (a[0] - vi0, a[1] - vi1, a[2] - vi2)
    both = np.array(flat, dtype=np.float64).reshape(2, len(rj), 3)  # both results cut from one flat array
    return both[0], both[1]


# relative_desired's row indices per (i, neighbours, ids): constant for a node, so its dict is built once.
_RELATIVE_ROWS: dict[tuple[int, tuple[int, ...], tuple[int, ...]], tuple[int, tuple[int, ...]]] = {}


# The one-agent commands run once per control tick (33 Hz per vehicle, two cores for a whole flight): their math is
# plain floats, row by row, because numpy's per-call cost is most of the work on a handful of 3-vectors. Each helper
# below is one row of a vectorised primitive above, with the same operations in the same order; the tests compare
# the two on random inputs (test_control_law.py).


def _gamma1(z: float, eps1: float, eps2: float) -> float:
    """One value of :func:`gamma` (erratum E2 ordering, 0 < eps2 < eps1); ``z`` > 0."""
    if z > eps1:
        return 0.0
    if z >= eps2:
        return (0.5 - 0.5 * math.cos(math.pi * (z - eps1) / (eps2 - eps1))) / z
    return 1.0 / z


def _finish(
    u_b: Vec3,
    u_c: Vec3,
    R: list[list[float]],
    j_star: list[float],
    gains: Gains,
    mass: float,
    limits: Limits,
    yaw_ref: float,
    inside: bool,
    min_distance: float,
) -> ControlOutput:
    """Saturation, thrust, desired axis and body rates of one agent: one row of :func:`saturate`,
    :func:`thrust_and_axis`, :func:`yaw_errors` and :func:`body_rates` (docs/control.md#thrust, #rates; E3, E4).

    Args:
        u_b, u_c: bearing (or leader PD) and collision terms [m/s^2, NED]; R: rows of the attitude FRD -> NED;
        j_star: desired jerk [m/s^3, NED] (used as du); gains, mass [kg], limits, yaw_ref [rad]: as the callers'.
    """
    # saturate, one row: |u| <= max_accel, then f = g e3 - u kept pointing up and within the tilt limit
    ux, uy, uz, acc_sat, tilt_sat = _saturate_row(u_b[0] + u_c[0], u_b[1] + u_c[1], u_b[2] + u_c[2],
                                                  limits.max_accel, limits.tan_max_tilt)
    # thrust_and_axis: f = g e3 - u, T = m |f|, r3* = f / |f| (the paper's (u - g e3) points down: erratum E3)
    fx, fy, fz = -ux, -uy, GRAVITY - uz
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    T = mass * fn
    r0, r1, r2 = fx / fn, fy / fn, fz / fn
    # body_rates, with R^T r3* = b and R^T du = q in the body frame, R^T [r3*]x du = b x q
    (a0, a1, a2), (c0, c1, c2), (e0, e1, e2) = R
    d0, d1, d2 = j_star
    b0, b1, b2 = a0 * r0 + c0 * r1 + e0 * r2, a1 * r0 + c1 * r1 + e1 * r2, a2 * r0 + c2 * r1 + e2 * r2
    q0, q1, q2 = a0 * d0 + c0 * d1 + e0 * d2, a1 * d0 + c1 * d1 + e1 * d2, a2 * d0 + c2 * d1 + e2 * d2
    s = mass / T
    n = gains.n
    yaw_error = (math.atan2(c0, a0) - yaw_ref + math.pi) % (2.0 * math.pi) - math.pi  # yaw_errors: atan2(R10, R00)
    # n [e3]x b = n (-b_y, b_x, 0). The paper prints "+" before the feed-forward; E4 needs "-" (docs/control.md#e4).
    omega = (-n * b1 - s * (b1 * q2 - b2 * q1), n * b0 - s * (b2 * q0 - b0 * q2), -gains.k_yaw * yaw_error)
    # one array cut into five (3,) rows: one numpy call instead of five; the output built without the frozen
    # dataclass's object.__setattr__ per field (most of its construction cost), the same object
    vec = np.array((*omega, ux, uy, uz, *u_b, *u_c, r0, r1, r2), dtype=np.float64)
    out: ControlOutput = object.__new__(ControlOutput)
    out.__dict__.update(
        omega=vec[0:3], thrust=T, u=vec[3:6], u_b=vec[6:9], u_c=vec[9:12], r3_star=vec[12:15],
        accel_saturated=acc_sat, tilt_saturated=tilt_sat, inside_safety_radius=inside, min_distance=min_distance,
    )
    return out


def _check_rotation(R: FloatArray) -> list[list[float]]:
    """Rows of ``R`` after checking it is a finite (3, 3) rotation: ``|R^T R - I| <= 1e-3`` entry-wise, det > 0."""
    return _check_rotation_rows(check_floats("R", R, (3, 3)))


def _check_rotation_rows(rows: list[list[float]]) -> list[list[float]]:
    """:func:`_check_rotation` of ``R``'s rows, known finite."""
    (a, b, c), (d, e, f), (g, h, i) = rows
    dev = max(
        abs(a * a + d * d + g * g - 1.0),
        abs(b * b + e * e + h * h - 1.0),
        abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h),
        abs(a * c + d * f + g * i),
        abs(b * c + e * f + h * i),
    )
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if dev > 1e-3 or det <= 0.0:
        raise InputError("R: not a rotation matrix (R^T R != I or det <= 0)")
    return rows


def _plain_follower_inputs(
    bearings: Any, rel_velocities: Any, distances: Any, R: Any, p_ij_star: Any, v_ij_star: Any, u_star: Any,
    j_star: Any,
) -> tuple[Any, ...] | None:
    """:func:`follower_command`'s arrays as plain floats (``tolist()``) in argument order, when every one is a float64
    ndarray of its shape (k >= 1 neighbours) and every entry is finite; None otherwise, and the checks then run one by
    one and name the bad argument.

    One sum of all the entries proves them finite (a sum of finite numbers is non-finite only by overflow, which
    merely sends the call down the checked path): the per-argument checks' result at a fraction of their cost.
    """
    nd, f64 = np.ndarray, _FLOAT64
    if type(bearings) is not nd or bearings.dtype is not f64 or bearings.ndim != 2:
        return None
    k, three = bearings.shape
    rows = (k, 3)
    if (
        k == 0 or three != 3
        or type(rel_velocities) is not nd or rel_velocities.dtype is not f64 or rel_velocities.shape != rows
        or type(p_ij_star) is not nd or p_ij_star.dtype is not f64 or p_ij_star.shape != rows
        or type(v_ij_star) is not nd or v_ij_star.dtype is not f64 or v_ij_star.shape != rows
        or type(u_star) is not nd or u_star.dtype is not f64 or u_star.shape != (3,)
        or type(j_star) is not nd or j_star.dtype is not f64 or j_star.shape != (3,)
        or type(R) is not nd or R.dtype is not f64 or R.shape != (3, 3)
    ):
        return None
    d = None
    if distances is not None:
        if type(distances) is not nd or distances.dtype is not f64 or distances.shape != (k,):
            return None
        d = distances.tolist()
    g, v, p_s, v_s, u_s, j_s, R_rows = (
        bearings.tolist(), rel_velocities.tolist(), p_ij_star.tolist(), v_ij_star.tolist(), u_star.tolist(),
        j_star.tolist(), R.tolist(),
    )
    if not math.isfinite(sum(_chain((*g, *v, *p_s, *v_s, u_s, j_s, *R_rows, d or ())))):
        return None
    return g, v, p_s, v_s, u_s, j_s, R_rows, d


def follower_command(
    bearings: FloatArray,
    rel_velocities: FloatArray,
    distances: FloatArray | None,
    R: FloatArray,
    p_ij_star: FloatArray,
    v_ij_star: FloatArray,
    u_star: FloatArray,
    j_star: FloatArray,
    gains: Gains,
    mass: float,
    collision: CollisionParams,
    limits: Limits,
    yaw_ref: float = 0.0,
) -> ControlOutput:
    """A follower's full command from bearings and relative velocities to its k neighbours (docs/control.md#follower).

    ``u = u* + sum_j (-k_p P(g_ij) p_ij* + k_d vt_ij) + sum_j k_o gamma(d_ij) g_ij g_ij^T v_ij``, saturated, then
    thrust, desired axis and body rates. No absolute position enters.

    Args:
        bearings: (k, 3) unit bearings g_ij to the neighbours [NED] (re-normalised here).
        rel_velocities: (k, 3) relative velocities v_ij = v_j - v_i [m/s, NED].
        distances: (k,) neighbour distances |p_ij| [m] for the collision term, or None (term off: bearing-only sensing).
        R: (3, 3) own attitude, FRD -> NED.
        p_ij_star, v_ij_star: (k, 3) desired relative positions [m] and velocities [m/s] [NED].
        u_star: (3,) own desired acceleration [m/s^2, NED]; j_star: (3,) own desired jerk [m/s^3, NED] (used as du).
        gains: the agent's gains; mass: [kg] (the controller's model of it).
        collision: collision parameters; limits: saturation limits.
        yaw_ref: desired yaw psi* [rad].

    Raises:
        InputError: wrong shape, non-finite value, zero bearing, no neighbour, not a rotation.
    """
    plain = _plain_follower_inputs(bearings, rel_velocities, distances, R, p_ij_star, v_ij_star, u_star, j_star)
    g_rows: list[list[float]] = plain[0] if plain is not None else check_floats("bearings", bearings, (None, 3))
    k = len(g_rows)
    if k == 0:
        raise InputError("bearings: a follower needs at least one neighbour")
    g: list[Vec3] = []
    for x, y, z in g_rows:
        gn = math.sqrt(x * x + y * y + z * z)
        if gn < 1e-6:
            raise InputError("bearings: a bearing has zero length")
        g.append((x / gn, y / gn, z / gn))
    if plain is not None:  # every array finite and of its shape: only the rotation itself is left to check
        _, v_ij, p_s, v_s, u_s, j_s, R_rows, d_plain = plain
        R_rows = _check_rotation_rows(R_rows)
    else:  # the checks one by one, in argument order: the first bad argument is named
        v_ij = check_floats("rel_velocities", rel_velocities, (k, 3))
        p_s = check_floats("p_ij_star", p_ij_star, (k, 3))
        v_s = check_floats("v_ij_star", v_ij_star, (k, 3))
        u_s = check_floats("u_star", u_star, (3,))
        j_s = check_floats("j_star", j_star, (3,))
        R_rows = _check_rotation(R)
    if not (type(mass) is float and 0.0 < mass < math.inf):
        mass = check_positive("mass", mass)
    if not math.isfinite(yaw_ref):
        raise InputError("yaw_ref: must be finite")
    kp, kd = gains.kp, gains.kd
    # u_b = u* + sum_j (-k_p P(g_ij) p_ij* + k_d vt_ij): bearing_terms row by row, summed in edge order
    bx = by = bz = 0.0
    for e, ((g0, g1, g2), (s0, s1, s2), (w0, w1, w2), (z0, z1, z2)) in enumerate(zip(g, p_s, v_ij, v_s, strict=True)):
        w0, w1, w2 = w0 - z0, w1 - z1, w2 - z2  # vt_ij = v_ij - v_ij*
        gs = g0 * s0 + g1 * s1 + g2 * s2
        # The paper prints "- k_d vt_ij": with vt_ij = v_ij - v_ij* that is positive feedback (docs/control.md#e1).
        t0, t1, t2 = kd * w0 - kp * (s0 - g0 * gs), kd * w1 - kp * (s1 - g1 * gs), kd * w2 - kp * (s2 - g2 * gs)
        bx, by, bz = (t0, t1, t2) if e == 0 else (bx + t0, by + t1, bz + t2)
    u_b = (u_s[0] + bx, u_s[1] + by, u_s[2] + bz)
    inside, dmin = False, math.inf
    u_c: Vec3 = (0.0, 0.0, 0.0)
    if distances is not None:
        d: list[float] = d_plain if plain is not None else check_floats("distances", distances, (k,))
        dmin = min(d)  # finite entries: some is < 0 exactly when the smallest is
        if dmin < 0.0:
            raise InputError("distances: must be >= 0")
        if gains.ko > 0.0:
            # collision_terms row by row: k_o gamma(|p_ij| - r) (g^T v_ij) g, margin clamped to z_floor inside r
            ko, r, zf, eps1, eps2 = gains.ko, collision.r, collision.z_floor, collision.eps1, collision.eps2
            cx = cy = cz = 0.0
            for e, ((g0, g1, g2), (w0, w1, w2), dist) in enumerate(zip(g, v_ij, d, strict=True)):
                margin = dist - r
                inside = inside or margin <= 0.0
                z = max(margin, zf)
                w = ko * (0.0 if z > eps1 else _gamma1(z, eps1, eps2)) * (g0 * w0 + g1 * w1 + g2 * w2)  # 0 far off
                cx, cy, cz = (w * g0, w * g1, w * g2) if e == 0 else (cx + w * g0, cy + w * g1, cz + w * g2)
            u_c = (cx, cy, cz)
        else:
            inside = dmin <= collision.r
    return _finish(u_b, u_c, R_rows, j_s, gains, mass, limits, yaw_ref, inside, dmin)


def leader_command(
    p: FloatArray,
    v: FloatArray,
    R: FloatArray,
    p_star: FloatArray,
    v_star: FloatArray,
    u_star: FloatArray,
    j_star: FloatArray,
    gains: Gains,
    mass: float,
    limits: Limits,
    yaw_ref: float = 0.0,
) -> ControlOutput:
    """The leader's command: ``u_1 = u_1* - k_p (p - p*) - k_d (v - v*)`` (it knows its own position).

    Thrust, desired axis and body rates follow as for a follower.

    Args:
        p, v: (3,) own position [m] and velocity [m/s] [NED]; R: (3, 3) attitude FRD -> NED.
        p_star, v_star, u_star, j_star: (3,) desired position, velocity, acceleration, jerk [NED].
        gains: kp, kd are the leader's PD gains; mass [kg]; limits; yaw_ref [rad].
    """
    p = check_floats("p", p, (3,))
    v = check_floats("v", v, (3,))
    R_rows = _check_rotation(R)
    p_s = check_floats("p_star", p_star, (3,))
    v_s = check_floats("v_star", v_star, (3,))
    u_s = check_floats("u_star", u_star, (3,))
    j_s = check_floats("j_star", j_star, (3,))
    mass = check_positive("mass", mass)
    if not math.isfinite(yaw_ref):
        raise InputError("yaw_ref: must be finite")
    kp, kd = gains.kp, gains.kd
    u_b = (
        u_s[0] - kp * (p[0] - p_s[0]) - kd * (v[0] - v_s[0]),
        u_s[1] - kp * (p[1] - p_s[1]) - kd * (v[1] - v_s[1]),
        u_s[2] - kp * (p[2] - p_s[2]) - kd * (v[2] - v_s[2]),
    )
    return _finish(u_b, (0.0, 0.0, 0.0), R_rows, j_s, gains, mass, limits, yaw_ref, False, math.inf)


# --------------------------------------------------------------------------------------------------------------------
# Many followers at once, validated
# --------------------------------------------------------------------------------------------------------------------
class FollowerInputs(NamedTuple):
    """The arguments of one :func:`follower_command` call, in its order."""

    bearings: FloatArray
    rel_velocities: FloatArray
    distances: FloatArray | None
    R: FloatArray
    p_ij_star: FloatArray
    v_ij_star: FloatArray
    u_star: FloatArray
    j_star: FloatArray
    gains: Gains
    mass: float
    collision: CollisionParams
    limits: Limits
    yaw_ref: float = 0.0


def _batchable(x: FollowerInputs) -> bool:
    """Arguments :func:`follower_commands` takes into its arrays: float64 arrays of the shapes the law expects, finite
    scalars (anything else takes the one-agent path, which gives the error)."""
    g = x.bearings
    if type(g) is not np.ndarray or g.dtype != np.float64 or g.ndim != 2 or g.shape[1] != 3 or g.shape[0] == 0:
        return False
    k = g.shape[0]
    for a, shape in ((x.rel_velocities, (k, 3)), (x.p_ij_star, (k, 3)), (x.v_ij_star, (k, 3)), (x.R, (3, 3)),
                     (x.u_star, (3,)), (x.j_star, (3,))):
        if type(a) is not np.ndarray or a.dtype != np.float64 or a.shape != shape:
            return False
    d = x.distances
    if d is not None and (type(d) is not np.ndarray or d.dtype != np.float64 or d.shape != (k,)):
        return False
    return (isinstance(x.mass, float) and math.isfinite(x.mass) and x.mass > 0.0 and isinstance(x.yaw_ref, float)
            and math.isfinite(x.yaw_ref))


def follower_commands(rows: Sequence[FollowerInputs]) -> list[ControlOutput | InputError]:
    """:func:`follower_command` of many followers in one evaluation over stacked arrays: the same operations in the
    same order, so each result equals the one-agent call's (test_control_law.py holds them equal bit for bit).

    Args:
        rows: each follower's arguments (neighbour counts may differ).

    Returns:
        Per row its :class:`ControlOutput`, or the :class:`InputError` the one-agent call raises for it (a bad row
        never affects the others: rows that fail a check are evaluated alone, by :func:`follower_command`).
    """
    out: list[ControlOutput | InputError | None] = [None] * len(rows)
    take = [i for i, x in enumerate(rows) if _batchable(x)]
    alone = set(range(len(rows))) - set(take)
    if take:
        for i, res in zip(take, _follower_batch([rows[i] for i in take]), strict=True):
            if res is None:
                alone.add(i)
            else:
                out[i] = res
    for i in sorted(alone):
        try:
            out[i] = follower_command(*rows[i])
        except InputError as exc:
            out[i] = exc
    return out  # type: ignore[return-value]  # every row filled above


_PAIRS_P = np.array([0, 1, 2, 0, 0, 1])  # the column pairs of _check_rotation's R^T R entries, in its order
_PAIRS_Q = np.array([0, 1, 2, 1, 2, 2])
_EYE6 = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def _sum3(x: FloatArray) -> FloatArray:
    """``x[..., 0] + x[..., 1] + x[..., 2]``, in that order (as the one-agent path adds)."""
    out: FloatArray = x[..., 0] + x[..., 1] + x[..., 2]
    return out


def _follower_batch(rows: list[FollowerInputs]) -> list[ControlOutput | None]:
    """The batched evaluation of :func:`follower_commands` on batchable rows; None for a row failing a check.

    Every value is computed with the one-agent path's operations in its order (numpy applies each operation
    elementwise with the same IEEE rounding), edges padded to the largest neighbour count with zero terms.
    """
    m = len(rows)
    ks = [x.bearings.shape[0] for x in rows]
    K = max(ks)
    slot = np.arange(K)[None, :] < np.array(ks)[:, None]  # (m, K): real edges
    flat = np.flatnonzero(slot.ravel())

    def padded(arrays: list[FloatArray]) -> FloatArray:
        a = np.zeros((m * K, 3))
        a[flat] = np.concatenate(arrays)
        return a.reshape(m, K, 3)

    G = padded([x.bearings for x in rows])
    V = padded([x.rel_velocities for x in rows])
    S = padded([x.p_ij_star for x in rows])
    VS = padded([x.v_ij_star for x in rows])
    R = np.stack([x.R for x in rows])
    U = np.stack([x.u_star for x in rows])
    J = np.stack([x.j_star for x in rows])
    has_d = np.array([x.distances is not None for x in rows])
    D = np.full(m * K, math.inf)
    if has_d.any():
        D[flat] = np.concatenate([x.distances if x.distances is not None else np.full(k, math.inf)
                                  for x, k in zip(rows, ks, strict=True)])
    D = D.reshape(m, K)
    real_d = slot & has_d[:, None]
    gains = np.array([(x.gains.kp, x.gains.kd, x.gains.n, x.gains.ko, x.gains.k_yaw, x.mass, x.collision.r,
                       x.collision.z_floor, x.collision.eps1, x.limits.max_accel,
                       x.limits.tan_max_tilt) for x in rows])
    kp, kd, n, ko, k_yaw, mass, r_safe, z_floor, eps1, a_max, tan_max = gains.T
    with np.errstate(all="ignore"):  # padding and rows that fail a check; their values are never used
        # the one-agent path's checks: finite inputs (a finite sum proves it), non-zero bearings, a rotation,
        # distances >= 0
        total = (G.sum(axis=(1, 2)) + V.sum(axis=(1, 2)) + S.sum(axis=(1, 2)) + VS.sum(axis=(1, 2))
                 + R.sum(axis=(1, 2)) + U.sum(axis=1) + J.sum(axis=1) + np.where(real_d, D, 0.0).sum(axis=1))
        gn = np.sqrt(_sum3(G * G))
        P = R[:, :, _PAIRS_P] * R[:, :, _PAIRS_Q]
        dev = np.abs(P[:, 0] + P[:, 1] + P[:, 2] - _EYE6).max(axis=1)
        a, b, c = R[:, 0, 0], R[:, 0, 1], R[:, 0, 2]
        d, e, f = R[:, 1, 0], R[:, 1, 1], R[:, 1, 2]
        g, h, i = R[:, 2, 0], R[:, 2, 1], R[:, 2, 2]
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        bad = (~np.isfinite(total) | ((gn < 1e-6) & slot).any(axis=1) | (dev > 1e-3) | (det <= 0.0)
               | ((D < 0.0) & real_d).any(axis=1))
        # bearing terms -k_p P(g) p_ij* + k_d (v_ij - v_ij*), summed in edge order (padding adds zeros)
        Gu = G / gn[..., None]
        gs = _sum3(Gu * S)
        t = kd[:, None, None] * (V - VS) - kp[:, None, None] * (S - Gu * gs[..., None])
        t = np.where(slot[..., None], t, 0.0)
        acc_b = t[:, 0]
        for j in range(1, K):
            acc_b = acc_b + t[:, j]
        u_b = U + acc_b
        # collision terms: gamma only on the edges within eps1 of contact (plain floats, as the one-agent path)
        margin = D - r_safe[:, None]
        inside = ((margin <= 0.0) & real_d).any(axis=1)
        off = real_d & (ko <= 0.0)[:, None]  # collision gain 0: inside means d <= r
        inside = np.where((ko <= 0.0), ((D <= r_safe[:, None]) & off).any(axis=1), inside)
        dmin = np.where(real_d, D, math.inf).min(axis=1)
        u_c = np.zeros((m, 3))
        near = real_d & (np.maximum(margin, z_floor[:, None]) <= eps1[:, None]) & (ko > 0.0)[:, None]
        if near.any():
            dot = _sum3(Gu * V).tolist()
            Gl, M = Gu.tolist(), margin.tolist()
            for r in np.flatnonzero(near.any(axis=1)).tolist():
                col, kor = rows[r].collision, rows[r].gains.ko
                cx = cy = cz = 0.0
                for j in range(ks[r]):
                    w = kor * _gamma1(max(M[r][j], col.z_floor), col.eps1, col.eps2) * dot[r][j]
                    g0, g1, g2 = Gl[r][j]
                    cx, cy, cz = (w * g0, w * g1, w * g2) if j == 0 else (cx + w * g0, cy + w * g1, cz + w * g2)
                u_c[r] = (cx, cy, cz)
        # _finish: saturation, thrust, desired axis, body rates
        u = u_b + u_c
        n2 = _sum3(u * u)
        acc = n2 > a_max * a_max
        u = np.where(acc[:, None], u * (a_max / np.sqrt(n2))[:, None], u)
        uz = u[:, 2]
        fz = GRAVITY - uz
        fz_new = np.where(MIN_VERTICAL_SPECIFIC_FORCE > fz, MIN_VERTICAL_SPECIFIC_FORCE, fz)  # max(fz, MIN)
        max_xy = fz_new * tan_max
        uxy = u[:, :2]
        fxy = np.sqrt(uxy[:, 0] * uxy[:, 0] + uxy[:, 1] * uxy[:, 1])
        over = fxy > max_xy
        tilt = (fz < MIN_VERTICAL_SPECIFIC_FORCE) | over
        uxy = np.where(tilt[:, None], uxy * np.where(over, max_xy / fxy, 1.0)[:, None], uxy)
        u = np.concatenate([uxy, np.where(tilt, GRAVITY - fz_new, uz)[:, None]], axis=1)
        fvec = -u
        fvec[:, 2] = GRAVITY - u[:, 2]
        fn = np.sqrt(_sum3(fvec * fvec))
        T = mass * fn
        r3 = fvec / fn[:, None]
        # b = R^T r3*, q = R^T du: rows of R weighted by the vector's entries, added in _finish's order
        X = np.stack([r3, J], axis=1)  # (m, 2, 3)
        BQ = R[:, None, 0, :] * X[:, :, 0:1] + R[:, None, 1, :] * X[:, :, 1:2] + R[:, None, 2, :] * X[:, :, 2:3]
        b0, b1, b2 = BQ[:, 0, 0], BQ[:, 0, 1], BQ[:, 0, 2]
        q0, q1, q2 = BQ[:, 1, 0], BQ[:, 1, 1], BQ[:, 1, 2]
        s = mass / T
        # yaw error with math.atan2 and Python's float modulo, row by row: exactly the one-agent path's
        yaw_error = np.array([(math.atan2(cc, aa) - x.yaw_ref + math.pi) % (2.0 * math.pi) - math.pi
                              for cc, aa, x in zip(d.tolist(), a.tolist(), rows, strict=True)])
        omega = np.stack([-n * b1 - s * (b1 * q2 - b2 * q1), n * b0 - s * (b2 * q0 - b0 * q2), -k_yaw * yaw_error],
                         axis=1)
    thrust, acc_l, tilt_l, bad_l = T.tolist(), acc.tolist(), tilt.tolist(), bad.tolist()
    inside_l, dmin_l = inside.tolist(), dmin.tolist()
    return [None if bad_l[r] else ControlOutput(
        omega=omega[r], thrust=thrust[r], u=u[r], u_b=u_b[r], u_c=u_c[r], r3_star=r3[r], accel_saturated=acc_l[r],
        tilt_saturated=tilt_l[r], inside_safety_radius=inside_l[r], min_distance=dmin_l[r]) for r in range(m)]
