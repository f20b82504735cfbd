"""Wind with gusts as a seeded, deterministic function of time (pure).

The air velocity at one vehicle is a mean plus, per NED axis, a stationary Gaussian gust process with the first-order
(exponential-correlation) spectrum of the Dryden model's longitudinal component (MIL-F-8785C) written in time rather
than in distance, since an indoor vehicle hovers and flies slower than the turbulence length scale over its airspeed
would need: autocorrelation ``sigma^2 exp(-|dt| / tau)``, one-sided spectrum
``S(w) = sigma^2 (2 tau / pi) / (1 + (w tau)^2)`` [ (m/s)^2 / (rad/s) ]. It is synthesised by the spectral
representation (Shinozuka and Deodatis 1991): ``N`` cosines per axis of equal variance ``sigma^2 / N``, their
frequencies drawn one per equal-probability band of the spectrum (cut off at :data:`MAX_GUST_RAD_S`) and their phases
uniform, all from ``numpy.random.default_rng(seed)``. The result depends on the seed and the time only: the same
seed gives the same gusts at the same time in any process, on any clock, at any step size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import InputError

MAX_GUST_RAD_S = 30.0  # [rad/s] gust components stop here (about 5 Hz): above it the rotors' response filters them
DEFAULT_COMPONENTS = 48  # cosines per axis: enough for a Gaussian-looking sum, cheap at 250 Hz (~10 us a call)


@dataclass(frozen=True)
class WindParams:
    """The wind one vehicle meets.

    Attributes:
        mean: (3,) mean air velocity [m/s, NED] (the direction the air moves to).
        gust_std: (3,) standard deviation of the gusts per NED axis [m/s], >= 0.
        gust_tau_s: correlation time of the gusts [s], > 0.
        components: cosines per axis, >= 1.
    """

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_tau_s: float = 2.0
    components: int = DEFAULT_COMPONENTS

    def __post_init__(self) -> None:
        if len(self.mean) != 3 or not all(math.isfinite(x) for x in self.mean):
            raise InputError(f"wind mean: 3 finite numbers [m/s, NED], got {self.mean!r}")
        if len(self.gust_std) != 3 or not all(math.isfinite(x) and x >= 0.0 for x in self.gust_std):
            raise InputError(f"wind gust_std: 3 finite numbers >= 0 [m/s], got {self.gust_std!r}")
        if not (math.isfinite(self.gust_tau_s) and self.gust_tau_s > 0.0):
            raise InputError(f"wind gust_tau_s: must be a finite number > 0, got {self.gust_tau_s!r}")
        if not (isinstance(self.components, int) and self.components >= 1):
            raise InputError(f"wind components: an integer >= 1, got {self.components!r}")

    @property
    def active(self) -> bool:
        """True if the air moves at all."""
        return any(x != 0.0 for x in self.mean) or any(s > 0.0 for s in self.gust_std)

    @property
    def speed(self) -> float:
        """Mean wind speed [m/s]."""
        return math.sqrt(sum(x * x for x in self.mean))


class Wind:
    """The wind of one vehicle, a function of time.

    Args:
        params: mean and gusts.
        seed: seed of the gusts (e.g. ``[seed, vehicle id, stream]``), anything ``numpy.random.default_rng`` takes.
    """

    def __init__(self, params: WindParams, seed: int | Sequence[int] = 0) -> None:
        self.params = params
        self._mean = np.asarray(params.mean, dtype=np.float64)
        n = params.components
        rng = np.random.default_rng(seed)
        tau = params.gust_tau_s
        # Equal-probability bands of the spectrum's CDF F(w) = (2/pi) atan(w tau), up to the cut-off; one frequency
        # drawn inside each band, so no two runs share a period and the sum does not repeat.
        f_max = (2.0 / math.pi) * math.atan(MAX_GUST_RAD_S * tau)
        u = (np.arange(n)[None, :] + rng.random((3, n))) / n * f_max
        self._omega = np.tan(0.5 * math.pi * u) / tau  # (3, n) [rad/s]
        self._phase = rng.uniform(0.0, 2.0 * math.pi, (3, n))
        self._amp = (np.asarray(params.gust_std, dtype=np.float64) * math.sqrt(2.0 / n))[:, None]  # (3, 1)
        self._gusty = bool(np.any(self._amp > 0.0))

    def velocity(self, t: float) -> FloatArray:
        """(3,) air velocity [m/s, NED] at time ``t`` [s]."""
        if not self._gusty:
            return self._mean.copy()
        out: FloatArray = self._mean + (self._amp * np.cos(self._omega * t + self._phase)).sum(axis=1)
        return out

    def velocity_many(self, t: FloatArray) -> FloatArray:
        """(m, 3) air velocity [m/s, NED] at the (m,) times ``t`` [s]."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        if not self._gusty:
            return np.repeat(self._mean[None, :], t.size, axis=0)
        arg = self._omega[None, :, :] * t[:, None, None] + self._phase[None, :, :]  # (m, 3, n)
        out: FloatArray = self._mean[None, :] + (self._amp[None, :, :] * np.cos(arg)).sum(axis=2)
        return out
