"""Thrust curves: ``command()`` inverts ``thrust()``, clipping is reported, the paper's arctan fit hovers 0.410 kg."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bpe_quadrotor_ros.control.geometry import GRAVITY
from bpe_quadrotor_ros.control.thrust_curve import (
    ArctanThrustCurve,
    LinearThrustCurve,
    QuadraticThrustCurve,
    ThrustCurve,
)
from bpe_quadrotor_ros.errors import InputError

pytestmark = pytest.mark.unit

CURVES: dict[str, ThrustCurve] = {
    "linear": LinearThrustCurve(hover_throttle=0.3, mass=0.41),
    "quadratic": QuadraticThrustCurve(max_thrust_n=15.0),
    "arctan": ArctanThrustCurve(),
}


@pytest.mark.parametrize("name", sorted(CURVES))
def test_command_inverts_thrust_without_clipping(name: str) -> None:
    curve = CURVES[name]
    for u in np.linspace(0.01, 0.99, 50):
        cmd, clipped = curve.command(curve.thrust(float(u)))
        assert not clipped
        assert cmd == pytest.approx(u, abs=1e-9)


@pytest.mark.parametrize("name", sorted(CURVES))
def test_thrust_is_monotonic(name: str) -> None:
    curve = CURVES[name]
    t = [curve.thrust(float(u)) for u in np.linspace(0.0, 1.0, 101)]
    assert np.all(np.diff(t) > 0.0)


@pytest.mark.parametrize("name", sorted(CURVES))
def test_clipping_is_reported(name: str) -> None:
    curve = CURVES[name]
    hi = curve.thrust(1.0)
    assert curve.command(hi * 1.5) == (1.0, True)
    assert curve.command(-1.0) == (0.0, True)
    assert curve.command(math.nan) == (0.0, True)
    assert curve.command(math.inf)[1] is True
    u, clipped = curve.command(0.5 * (curve.thrust(0.0) + hi))
    assert 0.0 < u < 1.0 and not clipped


def test_linear_curve_hovers_at_its_hover_throttle() -> None:
    c = LinearThrustCurve(hover_throttle=0.3, mass=0.41)
    assert c.thrust(0.3) == pytest.approx(0.41 * GRAVITY)
    assert c.command(0.41 * GRAVITY) == (pytest.approx(0.3), False)


def test_arctan_curve_is_the_papers_fit_and_hovers_0410_kg_near_25_percent() -> None:
    c = ArctanThrustCurve()
    # T[N] = a atan(b x + c) + d with x in percent (docs/control.md#scenarios, flight experiment)
    x = 60.0
    assert c.thrust(0.6) == pytest.approx(12.38808 * math.atan(0.01430 * x - 0.54490) + 6.22994)
    u_hover, clipped = c.command(0.410 * GRAVITY)
    assert not clipped
    assert u_hover == pytest.approx(0.25, abs=0.02)  # measured 0.255
    assert c.thrust(0.0) == pytest.approx(0.05, abs=0.01)
    assert c.thrust(1.0) == pytest.approx(15.2, abs=0.1)


def test_thrust_input_is_clipped_to_unit_range() -> None:
    c = QuadraticThrustCurve(max_thrust_n=10.0)
    assert c.thrust(2.0) == pytest.approx(10.0)
    assert c.thrust(-1.0) == 0.0


@pytest.mark.parametrize(
    "make",
    [
        lambda: LinearThrustCurve(hover_throttle=0.0, mass=1.0),
        lambda: LinearThrustCurve(hover_throttle=1.0, mass=1.0),
        lambda: LinearThrustCurve(hover_throttle=0.3, mass=0.0),
        lambda: QuadraticThrustCurve(max_thrust_n=0.0),
        lambda: ArctanThrustCurve(a=-1.0),
    ],
)
def test_bad_parameters_are_rejected(make: object) -> None:
    with pytest.raises(InputError):
        make()  # type: ignore[operator]
