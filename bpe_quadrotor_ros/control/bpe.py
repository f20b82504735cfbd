"""Bearing persistent excitation (BPE) checker (docs/control.md#bpe).

A formation is BPE if for every follower ``(1/T) int_t^{t+T} sum_{j in N_i} P(g_ij*(tau)) dtau >= mu I``. This evaluates
the smallest eigenvalue of that windowed mean along a desired trajectory and reports, per follower, the worst window.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray, check_array, check_positive
from bpe_quadrotor_ros.errors import InputError


def projector_sum_series(p_star: FloatArray, ids: Sequence[int], i: int, neighbours: Sequence[int]) -> FloatArray:
    """``sum_j P(g_ij*)`` at every sample time.

    Args:
        p_star: (k, n, 3) desired positions [m, NED] at k times; rows ordered as ``ids``.
        ids: agent ids of the n rows; i: follower id; neighbours: its neighbour ids.

    Returns:
        (k, 3, 3) matrices.
    """
    row = {a: r for r, a in enumerate(ids)}
    out = np.zeros((p_star.shape[0], 3, 3))
    for j in neighbours:
        d = p_star[:, row[j]] - p_star[:, row[i]]
        dist = np.linalg.norm(d, axis=-1)
        if (dist < 1e-9).any():
            raise InputError(f"desired trajectory: agents {i} and {j} coincide, the desired bearing is undefined")
        g = d / dist[:, None]
        out += np.eye(3) - g[:, :, None] * g[:, None, :]
    return out


def bpe_mu(
    t: FloatArray,
    p_star: FloatArray,
    ids: Sequence[int],
    neighbours: Mapping[int, Sequence[int]],
    window_s: float,
) -> dict[int, float]:
    """Smallest eigenvalue of the windowed mean of ``sum_j P(g_ij*)`` over all windows, per follower.

    Args:
        t: (k,) uniformly spaced sample times [s].
        p_star: (k, n, 3) desired positions [m, NED] at those times.
        ids: agent ids of the n rows.
        neighbours: follower id -> neighbour ids (the leader is left out).
        window_s: window length T [s]; must be covered by the samples.

    Returns:
        follower id -> mu (0 means not BPE over that horizon: the follower cannot recover its distance).
    """
    t = check_array("t", t, (None,))
    check_array("p_star", p_star, (t.shape[0], len(ids), 3))
    window_s = check_positive("window_s", window_s)
    if t.shape[0] < 2:
        raise InputError("t: need at least two samples")
    dt = float(t[1] - t[0])
    w = max(1, int(round(window_s / dt)))
    if w >= t.shape[0]:
        raise InputError(f"window_s: {window_s} s is longer than the sampled horizon {t[-1] - t[0]:.3g} s")
    out: dict[int, float] = {}
    for i, nbrs in neighbours.items():
        if not nbrs:
            continue
        S = projector_sum_series(p_star, ids, i, nbrs)
        c = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(S, axis=0)])  # prefix sums: windowed means in O(k)
        means = (c[w:] - c[:-w]) / w
        out[i] = float(np.linalg.eigvalsh(means)[:, 0].min())
    return out
