"""Parameter records of the control law (frozen, validated at construction). The YAML loader builds them.

The fields of :class:`Gains` are the gains everywhere: the experiment file's ``gains`` keys, the ROS parameters of
the follower and leader nodes (``ros/params.py`` generates them from :data:`GAIN_NAMES` and each field's
``metadata``: unit, bound, meaning) and the in-flight updates. A new gain is one new field here.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from functools import cached_property
from typing import Any

from bpe_quadrotor_ros.errors import InputError


def _finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{name}: must be a finite number, got {value!r}")


def _gain(unit: str, positive: bool, meaning: str) -> dict[str, Any]:
    """A gain field's metadata: ``unit``, ``positive`` (True: > 0, False: >= 0) and a one-line ``meaning``."""
    return {"unit": unit, "positive": positive, "meaning": meaning}


@dataclass(frozen=True)
class Gains:
    """Gains of one agent (each field's ``metadata`` holds its unit, bound and meaning).

    Attributes:
        kp: follower: bearing gain k_p of the BPE law [1/s^2]; leader: PD position gain [1/s^2]. > 0.
        kd: follower: relative-velocity gain k_d [1/s]; leader: PD velocity gain [1/s]. > 0.
        n: attitude gain n_i of the angular-rate law [1/s]. > 0.
        ko: collision-avoidance gain k_o (0 switches the term off). >= 0.
        k_yaw: yaw-hold gain [1/s] (docs/control.md#yaw: the law leaves yaw unobserved). >= 0.
    """

    kp: float = field(metadata=_gain("1/s^2", True, "bearing gain k_p; leader: PD position gain"))
    kd: float = field(metadata=_gain("1/s", True, "relative-velocity gain k_d; leader: PD velocity gain"))
    n: float = field(metadata=_gain("1/s", True, "attitude gain n_i of the angular-rate law"))
    ko: float = field(default=0.0, metadata=_gain("", False, "collision-avoidance gain k_o (0 = off)"))
    k_yaw: float = field(default=1.0, metadata=_gain("1/s", False, "yaw-hold gain (docs/control.md#yaw)"))

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            _finite(f.name, value)
            if f.metadata["positive"] and value <= 0.0:
                raise InputError(f"{f.name}: must be > 0, got {value!r}")
            if not f.metadata["positive"] and value < 0.0:
                raise InputError(f"{f.name}: must be >= 0, got {value!r}")


GAIN_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Gains))  # in declaration order
REQUIRED_GAINS: tuple[str, ...] = tuple(f.name for f in fields(Gains) if f.default is MISSING)  # no default


@dataclass(frozen=True)
class CollisionParams:
    """Collision-avoidance term parameters (docs/control.md#collision; erratum E2: 0 < eps2 < eps1).

    Attributes:
        r: safety radius [m]; d_ij = |p_ij| - r.
        eps1: distance margin [m] beyond which the term is zero.
        eps2: distance margin [m] below which gamma = 1/z.
        z_floor: smallest margin [m] used inside the safety radius so the term stays finite (and is reported).
    """

    r: float = 0.10
    eps1: float = 0.5
    eps2: float = 0.1
    z_floor: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("r", "eps1", "eps2", "z_floor"):
            _finite(name, getattr(self, name))
        if self.r < 0.0:
            raise InputError(f"r: must be >= 0, got {self.r!r}")
        if not 0.0 < self.eps2 < self.eps1:
            raise InputError(
                "eps1, eps2: need 0 < eps2 < eps1 (erratum E2, docs/control.md#e2), "
                f"got eps1={self.eps1!r}, eps2={self.eps2!r}"
            )
        if not 0.0 < self.z_floor < self.eps2:
            raise InputError(f"z_floor: need 0 < z_floor < eps2, got {self.z_floor!r}")


@dataclass(frozen=True)
class Limits:
    """Saturation of the virtual acceleration.

    Attributes:
        max_accel: largest |u| [m/s^2].
        max_tilt_deg: largest angle [deg] between the desired thrust axis r3* and the vertical e3.
    """

    max_accel: float = 19.62
    max_tilt_deg: float = 45.0

    def __post_init__(self) -> None:
        _finite("max_accel", self.max_accel)
        _finite("max_tilt_deg", self.max_tilt_deg)
        if self.max_accel <= 0.0:
            raise InputError(f"max_accel: must be > 0, got {self.max_accel!r}")
        if not 0.0 < self.max_tilt_deg < 90.0:
            raise InputError(f"max_tilt_deg: must be in (0, 90), got {self.max_tilt_deg!r}")

    @cached_property
    def tan_max_tilt(self) -> float:
        """``tan(max_tilt_deg)``: the largest ratio of horizontal to vertical specific force (computed once)."""
        return math.tan(math.radians(self.max_tilt_deg))
