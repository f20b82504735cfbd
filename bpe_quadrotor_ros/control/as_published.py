"""The law, topology, signs and initial conditions the paper's published simulation figures were made with.

The paper's Figs. 4-7 come from the authors' MATLAB (repository SDoodeman/bpe_quadrotor, ``matlab/``), which runs a
law that differs from the printed one and from the corrected one of ``control/law.py``. docs/control.md#as-published
lists every difference, file and line, beside the printed and the corrected equation. In short, per agent i (NED,
SI units, ``p_ij* = p_j* - p_i*``)::

    u_i     = u_i* + sum_j -k_p P(g_ij) p_ij*  -  k_d (v_i - v_i*)              absolute damping, once per agent
    u_1     = that  - k_p (p_1 - p_1*) - k_d (v_1 - v_1*)                         the leader (N_1 empty): k_d twice
    Omega_i = n [e3]x R_i^T r3*  +  (m_i / T_i) P(e3) R_i^T [r3*]x j_i*          feed-forward with the printed "+"

with ``T_i`` and ``r3*`` as in the corrected law (``f = g e3 - u``: the MATLAB has erratum E3 right), no
saturation, no collision term and no yaw hold. In the second simulation the MATLAB's desired jerk has its z row
copied from its x row; :class:`CodedJerk` reproduces that. The initial conditions are MATLAB's ``rng('default')``
draws (:func:`initial_conditions`).

Pure: numpy only; the offline simulator (``sim/simulator.py``, ``SimOptions.law = "as_published"``) calls the
primitives, ``analysis/simulate.py`` (``--law as_published``) selects them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bpe_quadrotor_ros.control.params import Gains
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import InputError

LAWS = ("corrected", "as_published")
"""The laws the offline simulator can fly: the project's (docs/control.md, errata E1-E5) and the MATLAB's."""

MATLAB_DEFAULT_SEED = 5489
"""MATLAB's ``rng('default')``: Mersenne Twister MT19937 seeded 5489 (MATLAB's "seed 0"), doubles of 53 bits built
from two 32-bit draws, as numpy's legacy ``RandomState.random_sample`` builds them (first draw 0.8147236863931789)."""

GAINS = Gains(kp=1.9, kd=3.0, n=20.0, ko=0.0, k_yaw=0.0)
"""Every agent's gains in both MATLAB runs, the leader's too (``kp = 1.9*ones``, ``kd = 3*ones``, ``n1 = 20``); no
collision term and no yaw hold exist there."""


@dataclass(frozen=True)
class PublishedRun:
    """What one of the MATLAB's two simulations sets besides the law.

    Attributes:
        scenario: the config's trajectory scenario (``paper_s1``, ``paper_s2``).
        script: the MATLAB script and the function it integrates (for the docs and summary.json).
        neighbours: follower id -> neighbour ids (``N{i}``).
        position_spread: the initial positions are ``spread * (rand - 0.5)`` per axis [m] ...
        about_desired: ... added to the desired position at t = 0 (True) or taken as they are (False).
        speed: the formation's speed along y [m/s] (``v``): every agent's initial y velocity, and the followers'
            initial y position is 0.
        velocity_spread: the followers' initial x and z velocities are ``spread * (rand - 0.5)`` [m/s].
        jerk_z_from_x: the desired jerk's z row is its x row (the MATLAB's copy-paste error).
    """

    scenario: str
    script: str
    neighbours: dict[int, tuple[int, ...]]
    position_spread: float
    about_desired: bool
    speed: float
    velocity_spread: float
    jerk_z_from_x: bool


RUNS: dict[str, PublishedRun] = {
    "paper_s1": PublishedRun(
        scenario="paper_s1", script="matlab/Simulation_Square.m, matlab/functions/dv_BPE_Square.m",
        neighbours={2: (1,), 3: (2,), 4: (1, 3)}, position_spread=2.0, about_desired=True, speed=0.2,
        velocity_spread=2.0, jerk_z_from_x=False,
    ),
    "paper_s2": PublishedRun(
        scenario="paper_s2", script="matlab/Simulation_Rescale.m, matlab/functions/dv_BPE_Rescaling.m",
        neighbours={2: (1,), 3: (2,), 4: (3,)}, position_spread=3.0, about_desired=False, speed=0.4,
        velocity_spread=2.0, jerk_z_from_x=True,
    ),
}
"""Scenario -> the MATLAB run that drew its published figures."""


def published_run(scenario: str) -> PublishedRun:
    """The MATLAB run of ``scenario``; InputError naming the two there are otherwise."""
    if scenario not in RUNS:
        raise InputError(f"the published law exists for {' and '.join(RUNS)} only (the paper's two MATLAB "
                         f"simulations), not for {scenario!r}")
    return RUNS[scenario]


def matlab_rand(count: int, state: np.random.RandomState | None = None) -> FloatArray:
    """``count`` uniform draws in (0, 1) as MATLAB's ``rand`` gives them after ``rng('default')``.

    Args:
        count: number of draws, >= 0.
        state: a generator to continue (consecutive ``rand`` calls); None: a fresh ``rng('default')``.
    """
    rs = state if state is not None else np.random.RandomState(MATLAB_DEFAULT_SEED)
    out: FloatArray = rs.random_sample(count)
    return out


def initial_conditions(run: PublishedRun, p_star0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The MATLAB's initial positions and velocities (its scripts, lines 49-61).

    Two ``rand(3, 1, na)`` calls after ``rng('default')``, each filled column-major (agent 1's x, y, z first): the
    positions, then the velocities. The leader starts on its trajectory at ``(0, v, 0)``; the followers start at
    ``y = 0`` with y velocity ``v``.

    Args:
        run: the MATLAB run; p_star0: (n, 3) desired positions at t = 0 [m, NED], row 0 the leader.

    Returns:
        ``(p0, v0)``, each (n, 3) [m, m/s, NED].
    """
    p_star0 = np.asarray(p_star0, dtype=np.float64)
    n = p_star0.shape[0]
    rs = np.random.RandomState(MATLAB_DEFAULT_SEED)
    spread_p = run.position_spread * (matlab_rand(3 * n, rs).reshape(n, 3) - 0.5)
    v0 = run.velocity_spread * (matlab_rand(3 * n, rs).reshape(n, 3) - 0.5)
    p0 = p_star0 + spread_p if run.about_desired else spread_p
    p0[0] = p_star0[0]
    p0[1:, 1] = 0.0
    v0[0] = (0.0, run.speed, 0.0)
    v0[1:, 1] = run.speed
    return p0, v0


class CodedJerk:
    """A formation trajectory whose desired jerk has the z row of its x row, as the MATLAB's S2 codes it
    (``dv_BPE_Rescaling.m`` lines 32-34 and 54-56). Positions, velocities and accelerations are the trajectory's.

    Args:
        trajectory: anything with ``ids``, ``breakpoints`` and ``sample_many(t) -> (p, v, a, j)``, each (k, n, 3).
    """

    def __init__(self, trajectory: object) -> None:
        self._traj = trajectory

    @property
    def ids(self) -> tuple[int, ...]:
        ids: tuple[int, ...] = self._traj.ids  # type: ignore[attr-defined]
        return ids

    @property
    def breakpoints(self) -> tuple[float, ...]:
        bps: tuple[float, ...] = self._traj.breakpoints  # type: ignore[attr-defined]
        return bps

    def sample_many(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(p, v, a, j)`` at times ``t`` (k,) [s], each (k, n, 3) [NED]; ``j[..., 2] = j[..., 0]``."""
        p, v, a, j = self._traj.sample_many(t)  # type: ignore[attr-defined]
        j = np.array(j, dtype=np.float64)
        j[..., 2] = j[..., 0]
        return p, v, a, j


# --------------------------------------------------------------------------------------------------------------------
# The law's primitives (whole arrays; the MATLAB's formation is four agents)
# --------------------------------------------------------------------------------------------------------------------
def bearing_terms(g: FloatArray, p_ij_star: FloatArray, kp: FloatArray) -> FloatArray:
    """Per-edge bearing term ``-k_p P(g_ij) p_ij*`` (``dv_BPE_*.m`` lines 110-118; no velocity term per edge).

    Args:
        g: (E, 3) unit bearings i -> j [NED]; p_ij_star: (E, 3) desired relative positions [m, NED];
        kp: (E,) the follower's k_p [1/s^2].

    Returns:
        (E, 3) [m/s^2, NED], summed over each follower's neighbours.
    """
    gs = np.einsum("ij,ij->i", g, p_ij_star)
    out: FloatArray = -kp[:, None] * (p_ij_star - g * gs[:, None])
    return out


def damping(v: FloatArray, v_star: FloatArray, kd: FloatArray) -> FloatArray:
    """Absolute velocity damping ``-k_d (v_i - v_i*)``, once per agent whatever its neighbours (lines 119-120).

    Args:
        v, v_star: (n, 3) velocities and desired velocities [m/s, NED]; kd: (n,) [1/s].

    Returns:
        (n, 3) [m/s^2, NED].
    """
    out: FloatArray = -kd[:, None] * (v - v_star)
    return out


def body_rates(R: FloatArray, r3_star: FloatArray, thrust: FloatArray, jerk: FloatArray, mass: FloatArray,
               n_gain: FloatArray) -> FloatArray:
    """``Omega = n [e3]x R^T r3* + (m/T) P(e3) R^T [r3*]x j`` (line 136): the printed "+" before the feed-forward
    (erratum E4 corrects it to "-"), the desired jerk for du, no yaw term.

    Args:
        R: (n, 3, 3) attitudes FRD -> NED (rotations); r3_star: (n, 3) desired body z axes [NED]; thrust: (n,) [N];
        jerk: (n, 3) desired jerk [m/s^3, NED]; mass: (n,) [kg]; n_gain: (n,) [1/s].

    Returns:
        (n, 3) body rates [rad/s, FRD]; the z rate is 0.
    """
    bq = np.stack([r3_star, jerk], axis=1) @ R  # (n, 2, 3): rows b = R^T r3*, q = R^T j (body frame)
    b, q = bq[:, 0, :], bq[:, 1, :]
    s = mass / thrust  # R^T [r3*]x j = b x q for a rotation R; its x and y components:
    out = np.zeros_like(r3_star)
    out[:, 0] = -n_gain * b[:, 1] + s * (b[:, 1] * q[:, 2] - b[:, 2] * q[:, 1])
    out[:, 1] = n_gain * b[:, 0] + s * (b[:, 2] * q[:, 0] - b[:, 0] * q[:, 2])
    return out


__all__ = [
    "GAINS", "LAWS", "MATLAB_DEFAULT_SEED", "RUNS", "CodedJerk", "PublishedRun", "bearing_terms", "body_rates",
    "damping", "initial_conditions", "matlab_rand", "published_run",
]
