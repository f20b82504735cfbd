"""Thrust curves: collective thrust [N] <-> PX4's normalised collective thrust command [0, 1].

The vehicle link turns the law's Newtons into the [0, 1] value of SET_ATTITUDE_TARGET with
:meth:`ThrustCurve.command`; the mock vehicle turns the [0, 1] value back into Newtons with
:meth:`ThrustCurve.thrust`. Clipping is reported (the second item of ``command``), never silent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.errors import InputError


class ThrustCurve(Protocol):
    """Map between normalised thrust ``u`` in [0, 1] and collective thrust [N]."""

    def thrust(self, u: float) -> float:
        """Collective thrust [N] for a normalised command ``u`` (clipped to [0, 1])."""
        ...

    def command(self, thrust_n: float) -> tuple[float, bool]:
        """Normalised command in [0, 1] for ``thrust_n`` [N], and whether it had to be clipped."""
        ...


def _clip_unit(u: float) -> tuple[float, bool]:
    if not math.isfinite(u):
        return 0.0, True
    if u < 0.0:
        return 0.0, True
    if u > 1.0:
        return 1.0, True
    return u, False


@dataclass(frozen=True)
class LinearThrustCurve:
    """``T = T_hover * u / u_hover``: the hover throttle ``u_hover`` produces the hover thrust ``m g``.

    Attributes:
        hover_throttle: normalised command that hovers the vehicle, in (0, 1).
        mass: vehicle mass [kg] (hover thrust is ``mass * g``).
    """

    hover_throttle: float
    mass: float

    def __post_init__(self) -> None:
        if not 0.0 < self.hover_throttle < 1.0:
            raise InputError(f"hover_throttle: must be in (0, 1), got {self.hover_throttle!r}")
        if not self.mass > 0.0:
            raise InputError(f"mass: must be > 0, got {self.mass!r}")

    def thrust(self, u: float) -> float:
        u, _ = _clip_unit(u)
        return self.mass * GRAVITY * u / self.hover_throttle

    def command(self, thrust_n: float) -> tuple[float, bool]:
        return _clip_unit(thrust_n * self.hover_throttle / (self.mass * GRAVITY))


@dataclass(frozen=True)
class QuadraticThrustCurve:
    """``T = T_max * u^2`` (rotor thrust grows with the square of a throttle proportional to speed).

    Attributes:
        max_thrust_n: thrust at full command [N].
    """

    max_thrust_n: float

    def __post_init__(self) -> None:
        if not self.max_thrust_n > 0.0:
            raise InputError(f"max_thrust_n: must be > 0, got {self.max_thrust_n!r}")

    def thrust(self, u: float) -> float:
        u, _ = _clip_unit(u)
        return self.max_thrust_n * u * u

    def command(self, thrust_n: float) -> tuple[float, bool]:
        if not math.isfinite(thrust_n) or thrust_n < 0.0:
            return 0.0, True
        return _clip_unit(math.sqrt(thrust_n / self.max_thrust_n))


@dataclass(frozen=True)
class ArctanThrustCurve:
    """``T[N] = a atan(b x + c) + d`` with ``x = 100 u`` in percent (the paper's Kopis CineWhoop 3'' fit).

    Defaults are the paper's fit (docs/control.md#scenarios, flight experiment): 0.05 N at 0 %, 15.2 N at 100 %.
    """

    a: float = 12.38808
    b: float = 0.01430
    c: float = -0.54490
    d: float = 6.22994

    def __post_init__(self) -> None:
        if not (self.a > 0.0 and self.b > 0.0):
            raise InputError(f"arctan thrust curve: a and b must be > 0 (monotonic), got a={self.a!r}, b={self.b!r}")

    def thrust(self, u: float) -> float:
        u, _ = _clip_unit(u)
        return self.a * math.atan(self.b * 100.0 * u + self.c) + self.d

    @cached_property
    def _range(self) -> tuple[float, float]:
        """``(thrust(0), thrust(1))`` [N], computed once."""
        return self.thrust(0.0), self.thrust(1.0)

    def command(self, thrust_n: float) -> tuple[float, bool]:
        if not math.isfinite(thrust_n):
            return 0.0, True
        lo, hi = self._range
        if thrust_n <= lo:
            return 0.0, thrust_n < lo
        if thrust_n >= hi:
            return 1.0, thrust_n > hi
        x = (math.tan((thrust_n - self.d) / self.a) - self.c) / self.b
        return _clip_unit(x / 100.0)
