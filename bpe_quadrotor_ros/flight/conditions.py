"""Flight conditions as a first-class option of ``fly`` (``--conditions arena``): the environment the experiment flew
in, composed from the mock's knobs and the MAVLink fault relay's, every value with its source (pure).

A condition set is a list of :class:`Part` s, each a physical effect with the mock parameters (for every vehicle) and
the MAVLink fault items (``fly --mavlink-fault`` syntax) that produce it and a :class:`Source` per value.
``--conditions arena`` applies every part of :func:`arena`; ``--conditions arena:aero,link`` only those named, which
is how the error budget flies one condition at a time. Explicit ``--mock-param`` and ``--mavlink-fault`` items come
after the conditions' and override them.

The arena is the paper's (Section "Experimental results"): three Kopis CineWhoop 3" quadrotors in a closed
3 m x 6 m x 2 m arena with an OptiTrack motion-capture system, controlled from a central desktop over WiFi by UDP at
33 Hz through PX4. The paper measures none of these conditions; the values below come from RotorPy's parameter sets,
OptiTrack's published figures and measurements of comparable systems, and several are estimates (marked).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.errors import ConfigError

ParamValue = bool | int | float | str | Sequence[float]

# RotorPy 3.0 (Folk, Paulos, Kumar 2023, arXiv:2306.04485), rotorpy/vehicles/hummingbird_params.py: the AscTec
# Hummingbird, 0.500 kg, the closest of its parameter sets in mass to the paper's 0.410 kg Kopis CineWhoop 3".
HUMMINGBIRD = {"mass": 0.500, "k_eta": 5.57e-06, "k_d": 1.19e-04, "k_z": 2.32e-04,
               "c_Dx": 0.5e-2, "c_Dy": 0.5e-2, "c_Dz": 1e-2, "tau_m": 0.005}
# rotorpy/vehicles/crazyflie_params.py: the Crazyflie 2.0, 0.030 kg (k_d, k_z after Forster 2015; tau_m after
# Eschmann et al. 2024, arXiv:2404.07837), the other end of the size range, for the cross-checks in the docstrings.
CRAZYFLIE = {"mass": 0.030, "k_eta": 2.3e-08, "k_d": 10.2506e-07, "k_z": 7.553e-07, "tau_m": 0.072}


@dataclass(frozen=True)
class Source:
    """Where one value comes from.

    Attributes:
        what: the quantity and its value, with unit.
        source: the reference (paper, datasheet, parameter file).
        estimate: True when the value is this project's estimate rather than a published figure.
    """

    what: str
    source: str
    estimate: bool


@dataclass(frozen=True)
class Part:
    """One physical effect of a condition set.

    Attributes:
        name: short name (``aero``, ``wind``, ``motor``, ``mocap``, ``link``).
        description: one line.
        mock: (name, value) mock parameters for every vehicle.
        link: MAVLink fault items (``[up:|down:]name=value,...``), applied by the relay on the wall clock and by the
            fleet on simulated time in lockstep.
        sources: one per value.
    """

    name: str
    description: str
    mock: tuple[tuple[str, ParamValue], ...] = ()
    link: tuple[str, ...] = ()
    sources: tuple[Source, ...] = ()


@dataclass(frozen=True)
class Conditions:
    """A set of conditions to fly in.

    Attributes:
        name: the set's name (``ideal``, ``arena``, or ``arena:aero,wind`` when not every part).
        parts: the effects applied, in order.
    """

    name: str
    parts: tuple[Part, ...]

    def mock_items(self) -> list[tuple[str, ParamValue]]:
        """Every part's mock parameters, in order (a later part's value wins)."""
        return [item for p in self.parts for item in p.mock]

    def link_items(self) -> list[str]:
        """Every part's MAVLink fault items, in order."""
        return [item for p in self.parts for item in p.link]

    def to_json(self) -> dict[str, object]:
        """The set as summary.json records it."""
        return {"name": self.name, "parts": [p.name for p in self.parts],
                "mock_parameters": {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in self.mock_items()},
                "mavlink_faults": self.link_items()}


def rotor_drag_per_mass(params: dict[str, float]) -> tuple[float, float]:
    """RotorPy's rotor drag of a parameter set at hover, per unit mass [1/s]: ``(k_d, k_z) * 4 omega_h / m`` with
    ``omega_h = sqrt(m g / (4 k_eta))``. Hummingbird: (0.447, 0.871); Crazyflie: (0.244, 0.180)."""
    m = params["mass"]
    omega_sum = 4.0 * math.sqrt(m * GRAVITY / (4.0 * params["k_eta"]))
    return params["k_d"] * omega_sum / m, params["k_z"] * omega_sum / m


def arena_parts(mass: float) -> tuple[Part, ...]:
    """The parts of the paper's arena for vehicles of nominal ``mass`` [kg] (the drag scales with it)."""
    ratio = mass / HUMMINGBIRD["mass"]
    kxy, kz = rotor_drag_per_mass(HUMMINGBIRD)
    area = ratio ** (2.0 / 3.0)
    frame = tuple(round(HUMMINGBIRD[c] * area, 5) for c in ("c_Dx", "c_Dy", "c_Dz"))
    rotor_xy, rotor_z = round(kxy * mass, 4), round(kz * mass, 4)
    rotorpy = "RotorPy 3.0 hummingbird_params.py (k_d 1.19e-4, k_z 2.32e-4, k_eta 5.57e-6 at 0.500 kg)"
    aero = Part(
        "aero", "rotor drag linear and frame drag quadratic in airspeed (sim/aero.py, RotorPy's model)",
        mock=(("drag_rotor_xy", rotor_xy), ("drag_rotor_z", rotor_z), ("drag_frame", list(frame))),
        sources=(
            Source(f"rotor drag in the rotor plane {rotor_xy:g} N/(m/s) at hover ({kxy:.3f} 1/s per unit mass)",
                   f"{rotorpy}, scaled to {mass:g} kg at the same drag per unit mass; RotorPy's Crazyflie set gives "
                   f"{rotor_drag_per_mass(CRAZYFLIE)[0]:.3f} 1/s", True),
            Source(f"rotor induced-inflow drag along the rotor axis {rotor_z:g} N/(m/s) at hover", rotorpy + ", scaled "
                   "likewise", True),
            Source(f"frame drag {frame[0]:g}, {frame[1]:g}, {frame[2]:g} N/(m/s)^2 (body x, y, z)",
                   "RotorPy hummingbird c_D (0.005, 0.005, 0.010 kg/m), scaled with the frontal area, mass^(2/3); the "
                   "Kopis's ducts are not modelled", True),
        ))
    wind = Part(
        "wind", "indoor air movement with gusts (sim/wind.py): 0.3 m/s mean towards the north-east",
        mock=(("wind_velocity", [0.21, 0.21, 0.0]), ("gust_std", [0.15, 0.15, 0.05]), ("gust_tau_s", 2.0)),
        sources=(
            Source("mean air speed 0.3 m/s, horizontal", "estimate: occupied rooms keep air speeds near 0.1-0.25 m/s "
                   "(the draught limits of ISO 7730 and ASHRAE 55), raised for the recirculation three vehicles' "
                   "downwash drives in a closed 3 m x 6 m x 2 m arena", True),
            Source("gusts 0.15 m/s (horizontal), 0.05 m/s (vertical) standard deviation, 2 s correlation time",
                   "estimate; the first-order (Dryden-form) spectrum of MIL-F-8785C in time", True),
        ))
    motor = Part(
        "motor", "motor (thrust) lag; the body-rate loop keeps the mock's PX4-like 20 ms",
        mock=(("thrust_tau", 0.03), ("rate_tau", 0.02)),
        sources=(
            Source("thrust time constant 30 ms", "estimate between RotorPy's hummingbird (tau_m 5 ms) and Crazyflie "
                   "(72 ms, identified by Eschmann et al. 2024) motor constants, for the 3\" brushless motors of a "
                   "CineWhoop (a first-order rotor-speed lag passes to the thrust with the same constant for small "
                   "steps)", True),
            Source("body-rate time constant 20 ms", "the mock's default (docs/px4.md): PX4's rate loop", True),
        ))
    mocap = Part(
        "mocap", "OptiTrack noise and latency",
        mock=(("mocap_pos_std", 0.0005), ("mocap_vel_std", 0.02), ("mocap_latency_s", 0.008)),
        sources=(
            Source("latency 8 ms from exposure to the controller", "OptiTrack documentation, NatNet latency "
                   "measurements: 5.56 ms camera latency at 20-180 Hz (PrimeX 41), plus the solve and the stream; an "
                   "ETH Zurich test of a Qualisys system measured 6-7 ms end to end at 200 Hz; 8 ms with the ROS 2 "
                   "bridge is an estimate", True),
            Source("position noise 0.5 mm standard deviation per axis", "OptiTrack's sub-millimetre rigid-body "
                   "accuracy; Krumpek et al. 2025 (arXiv:2502.21189) measured 0.02-0.07 mm single-marker noise on "
                   "PrimeX 22 cameras at close range; 0.5 mm for an arena-sized volume is an estimate", True),
            Source("velocity noise 0.02 m/s standard deviation per axis", "estimate: 0.5 mm differenced at 100 Hz "
                   "gives 0.07 m/s, a filtered estimate (the bridge's or PX4's) several times less", True),
        ))
    link = Part(
        "link", "WiFi UDP link between the desktop and each vehicle at 33 Hz: delay, jitter, loss, both ways",
        link=("delay_s=0.003,jitter_s=0.012,loss=0.01",),
        sources=(
            Source("one-way delay 3 ms plus a uniform 0-12 ms jitter (mean 9 ms)", "estimate for 802.11 UDP on a "
                   "lab network: Itaya et al. 2004 (ICDCS workshops) measured large intermittent fluctuations of "
                   "UDP latency on 802.11; home Wi-Fi measurements put the 99th percentile of round trips at "
                   "tens of milliseconds", True),
            Source("loss 1 % per datagram each way", "estimate (802.11 retries hide most losses; a shared 2.4 GHz "
                   "channel still drops some)", True),
            Source("33 Hz", "the paper (setpoints over UDP at 33 Hz): the experiment's rates.control_hz", False),
        ))
    return (aero, wind, motor, mocap, link)


CONDITION_NAMES = ("ideal", "arena")


def conditions_for(text: str, mass: float) -> Conditions:
    """The condition set named by ``text``: ``ideal`` (nothing added), ``arena`` (every part of the paper's arena) or
    ``arena:PART,PART`` (those parts only), for vehicles of nominal ``mass`` [kg].

    Raises:
        ConfigError: an unknown set or part (naming the known ones).
    """
    name, sep, wanted = text.strip().partition(":")
    if name == "ideal":
        if sep:
            raise ConfigError(f"--conditions {text!r}: 'ideal' has no parts")
        return Conditions("ideal", ())
    if name != "arena":
        raise ConfigError(f"--conditions {text!r}: one of {', '.join(CONDITION_NAMES)} (optionally arena:PART,...)")
    parts = arena_parts(mass)
    if not sep:
        return Conditions("arena", parts)
    by_name = {p.name: p for p in parts}
    names = [w.strip() for w in wanted.split(",") if w.strip()]
    unknown = [w for w in names if w not in by_name]
    if unknown or not names:
        raise ConfigError(f"--conditions {text!r}: parts of arena are {', '.join(by_name)}; got {unknown or 'none'}")
    chosen = tuple(p for p in parts if p.name in names)
    return Conditions(f"arena:{','.join(p.name for p in chosen)}", chosen)
