"""Aerodynamic force on a quadrotor: rotor drag linear in airspeed and parasitic drag quadratic in airspeed (pure).

The model is RotorPy's (Folk, Paulos, Kumar 2023, ``rotorpy.vehicles.multirotor.Multirotor.compute_body_wrench``)
for four equal rotors, written in this package's frames (NED world, FRD body) and reduced to what a rate-commanded
vehicle needs, the force:

- rotor drag (the H force of each rotor, acting in the rotor plane, plus the induced-inflow term along the rotor
  axis): ``F_rotor = -s diag(k_xy, k_xy, k_z) a_b`` with ``a_b = R^T (v - w)`` the airspeed in the body frame and
  ``s = sqrt(T / T_ref)`` (RotorPy sums ``omega_i k_d`` over the rotors; four equal rotors of thrust ``T / 4`` turn
  at ``omega = sqrt(T / (4 k_eta))``, so the sum scales with ``sqrt(T)``). ``k_xy`` and ``k_z`` are the coefficients
  at the reference thrust ``T_ref`` (hover): RotorPy's ``k_d`` and ``k_z`` times ``4 omega_hover``.
  Without a thrust ``s`` is 1 (the coefficients at hover).
- parasitic (frame) drag at the centre of mass: ``F_frame = -|a_b| diag(c_x, c_y, c_z) a_b``.

The sum is rotated to the world: ``F = R (F_rotor + F_frame)`` [N, NED]. The rotors' own contribution of the body
rates to their local airspeed (``omega x r_i``) cancels in the sum over four equal rotors placed symmetrically, and the
moments (rotor drag and flapping) are left to the rate loop that the mock models as a first-order response; RotorPy's
translational lift (``k_h``) changes the thrust, which the controllers close a loop on, and is not modelled.

Every function is vectorised over ``n`` vehicles and reads no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.validate import FloatArray
from bpe_quadrotor_ros.errors import InputError


@dataclass(frozen=True)
class AeroParams:
    """Drag coefficients of one vehicle.

    Attributes:
        rotor_xy: rotor drag in the body x-y plane at the reference thrust [N/(m/s)], >= 0 (linear in airspeed).
        rotor_z: rotor induced-inflow drag along the body z axis at the reference thrust [N/(m/s)], >= 0.
        frame: (3,) parasitic drag coefficients along body x, y, z [N/(m/s)^2 = kg/m], >= 0 (quadratic in airspeed).
        thrust_ref: the collective thrust [N] at which ``rotor_xy`` and ``rotor_z`` hold (hover: m g), > 0.
    """

    rotor_xy: float = 0.0
    rotor_z: float = 0.0
    frame: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust_ref: float = 0.410 * GRAVITY

    def __post_init__(self) -> None:
        for name, v in (("rotor_xy", self.rotor_xy), ("rotor_z", self.rotor_z), *(
                (f"frame[{i}]", c) for i, c in enumerate(self.frame))):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise InputError(f"aero {name}: must be a finite number >= 0, got {v!r}")
        if len(self.frame) != 3:
            raise InputError(f"aero frame: 3 coefficients (body x, y, z), got {self.frame!r}")
        if not (math.isfinite(self.thrust_ref) and self.thrust_ref > 0.0):
            raise InputError(f"aero thrust_ref: must be a finite number > 0, got {self.thrust_ref!r}")

    @property
    def active(self) -> bool:
        """True if any coefficient is non-zero."""
        return self.rotor_xy > 0.0 or self.rotor_z > 0.0 or any(c > 0.0 for c in self.frame)

    @classmethod
    def from_rotorpy(cls, k_d: float, k_z: float, k_eta: float, mass: float,
                     c_d: tuple[float, float, float] = (0.0, 0.0, 0.0), rotors: int = 4) -> AeroParams:
        """The coefficients of a RotorPy parameter set (``k_d``, ``k_z`` [kg/rad], ``k_eta`` [N/(rad/s)^2], ``mass``
        [kg], ``c_D{x,y,z}`` [kg/m]) for ``rotors`` equal rotors at hover: ``rotor_xy = k_d rotors omega_h`` with
        ``omega_h = sqrt(m g / (rotors k_eta))``, likewise ``rotor_z``; ``thrust_ref = m g``."""
        t_ref = mass * GRAVITY
        omega_sum = rotors * math.sqrt(t_ref / (rotors * k_eta))
        return cls(rotor_xy=k_d * omega_sum, rotor_z=k_z * omega_sum, frame=c_d, thrust_ref=t_ref)

    def scaled(self, mass_ratio: float) -> AeroParams:
        """The same vehicle design at ``mass_ratio`` times the mass: rotor drag per unit mass kept (``rotor_*`` and
        ``thrust_ref`` times the ratio), frame drag with the frontal area (times ``mass_ratio ** (2/3)``)."""
        area = mass_ratio ** (2.0 / 3.0)
        return AeroParams(self.rotor_xy * mass_ratio, self.rotor_z * mass_ratio,
                          (self.frame[0] * area, self.frame[1] * area, self.frame[2] * area),
                          self.thrust_ref * mass_ratio)


def aero_force(v: FloatArray, R: FloatArray, wind: FloatArray, params: AeroParams,
               thrust: FloatArray | None = None) -> FloatArray:
    """Aerodynamic force on ``n`` vehicles.

    Args:
        v: (n, 3) velocity [m/s, NED].
        R: (n, 3, 3) attitude, body FRD -> world NED.
        wind: (n, 3) air velocity at the vehicles [m/s, NED] (the airspeed is ``v - wind``).
        params: drag coefficients.
        thrust: optional (n,) collective thrust [N]: the rotor drag scales with ``sqrt(thrust / thrust_ref)``
            (negative thrust counts as 0); None: the coefficients as given (hover).

    Returns:
        (n, 3) force [N, NED].
    """
    a_b = np.einsum("nji,nj->ni", R, v - wind)  # R^T (v - w): airspeed in the body frame
    k = np.array([params.rotor_xy, params.rotor_xy, params.rotor_z])
    f_b = -a_b * k
    if thrust is not None:
        f_b *= np.sqrt(np.maximum(thrust, 0.0) / params.thrust_ref)[:, None]
    c = np.asarray(params.frame, dtype=np.float64)
    if c.any():
        f_b -= np.linalg.norm(a_b, axis=1)[:, None] * c * a_b
    out: FloatArray = np.einsum("nij,nj->ni", R, f_b)
    return out


def aero_force_row(v: list[float], R: list[list[float]], wind: list[float], params: AeroParams,
                   thrust: float | None = None) -> tuple[float, float, float]:
    """:func:`aero_force` for one vehicle on plain floats (the mock evaluates it every physics step, where numpy's
    per-call cost exceeds the arithmetic; equal to rounding)."""
    ax, ay, az = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    bx = r00 * ax + r10 * ay + r20 * az
    by = r01 * ax + r11 * ay + r21 * az
    bz = r02 * ax + r12 * ay + r22 * az
    s = 1.0 if thrust is None else math.sqrt(max(thrust, 0.0) / params.thrust_ref)
    kxy, kz = params.rotor_xy * s, params.rotor_z * s
    fx, fy, fz = -kxy * bx, -kxy * by, -kz * bz
    cx, cy, cz = params.frame
    if cx or cy or cz:
        speed = math.sqrt(bx * bx + by * by + bz * bz)
        fx, fy, fz = fx - speed * cx * bx, fy - speed * cy * by, fz - speed * cz * bz
    return (r00 * fx + r01 * fy + r02 * fz, r10 * fx + r11 * fy + r12 * fz, r20 * fx + r21 * fy + r22 * fz)
