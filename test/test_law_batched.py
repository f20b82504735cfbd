"""The batched follower law (control/law.py ``follower_commands``) against the one-agent ``follower_command``.

What is checked: on random formations rows (1 to 4 neighbours, with and without distances, near contact and inside
the safety radius, saturated, tilted, zero collision gain, different gains, collision parameters and limits per row)
every output equals the one-agent call's bit for bit; a row with a bad input (NaN, zero bearing, not a rotation,
negative distance, wrong shape, a list) gets the one-agent call's InputError or result, and never changes the
others' results; the formation host's batched tick hands each vehicle its own result.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest

from bpe_quadrotor_ros.control.geometry import rotmat_from_euler_zyx
from bpe_quadrotor_ros.control.law import ControlOutput, FollowerInputs, follower_command, follower_commands
from bpe_quadrotor_ros.control.params import CollisionParams, Gains, Limits
from bpe_quadrotor_ros.errors import InputError
from bpe_quadrotor_ros.nodes.lockstep_answer import tick_batched

pytestmark = pytest.mark.unit


def _row(rng: np.random.Generator) -> FollowerInputs:
    k = int(rng.integers(1, 5))
    scale = float(10.0 ** rng.integers(-1, 2))  # 10x: saturations and tilt limits
    g = rng.normal(size=(k, 3))
    if rng.random() < 0.3:
        g *= 1e-3  # re-normalised by the law
    d = None if rng.random() < 0.25 else rng.uniform(0.0, 1.2, k)
    gains = Gains(kp=float(rng.uniform(0.5, 6.0)), kd=float(rng.uniform(1.0, 6.0)), n=float(rng.uniform(1.0, 6.0)),
                  ko=0.0 if rng.random() < 0.2 else float(rng.uniform(0.1, 1.0)), k_yaw=float(rng.uniform(0.0, 2.0)))
    collision = CollisionParams(r=float(rng.uniform(0.05, 0.2)), eps1=0.5, eps2=float(rng.uniform(0.05, 0.3)))
    limits = Limits(max_accel=float(rng.uniform(5.0, 25.0)), max_tilt_deg=float(rng.uniform(20.0, 60.0)))
    R = rotmat_from_euler_zyx(*rng.uniform(-math.pi / 2, math.pi / 2, 3))
    return FollowerInputs(g, scale * rng.normal(size=(k, 3)), d, R, scale * rng.normal(size=(k, 3)),
                          scale * rng.normal(size=(k, 3)), scale * rng.normal(size=3), scale * rng.normal(size=3),
                          gains, float(rng.uniform(0.3, 2.0)), collision, limits, float(rng.uniform(-4.0, 4.0)))


def _equal(a: ControlOutput, b: ControlOutput) -> bool:
    arrays = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("omega", "u", "u_b", "u_c", "r3_star"))
    return arrays and (a.thrust, a.accel_saturated, a.tilt_saturated, a.inside_safety_radius, a.min_distance) == (
        b.thrust, b.accel_saturated, b.tilt_saturated, b.inside_safety_radius, b.min_distance)


def _reference(x: FollowerInputs) -> ControlOutput | str:
    try:
        return follower_command(*x)
    except InputError as exc:
        return str(exc)


def _check(rows: list[FollowerInputs]) -> None:
    got = follower_commands(rows)
    assert len(got) == len(rows)
    for r, (x, y) in enumerate(zip(rows, got, strict=True)):
        ref = _reference(x)
        if isinstance(ref, str):
            assert isinstance(y, InputError) and str(y) == ref, r
        else:
            assert isinstance(y, ControlOutput) and _equal(y, ref), (r, y, ref)


def test_batched_law_equals_the_one_agent_law_bit_for_bit(rng: np.random.Generator) -> None:
    for _ in range(200):
        _check([_row(rng) for _ in range(int(rng.integers(1, 30)))])


def test_flags_are_exercised(rng: np.random.Generator) -> None:
    # The random rows reach every branch the law has (else the equality above would prove less).
    outs = [follower_command(*_row(rng)) for _ in range(2000)]
    assert any(o.accel_saturated for o in outs) and any(not o.accel_saturated for o in outs)
    assert any(o.tilt_saturated for o in outs) and any(not o.tilt_saturated for o in outs)
    assert any(o.inside_safety_radius for o in outs) and any(not o.inside_safety_radius for o in outs)
    assert any(np.any(o.u_c != 0.0) for o in outs) and any(math.isinf(o.min_distance) for o in outs)


def test_a_bad_row_gets_its_error_and_leaves_the_others_alone(rng: np.random.Generator) -> None:
    def spoil(x: FollowerInputs, how: int) -> FollowerInputs:
        g = x.bearings.copy()
        if how == 0:
            g[0, 1] = math.nan
            return x._replace(bearings=g)
        if how == 1:
            return x._replace(bearings=np.zeros_like(g))
        if how == 2:
            return x._replace(R=2.0 * x.R)
        if how == 3:
            return x._replace(distances=-np.ones(len(g)))
        if how == 4:
            return x._replace(u_star=np.ones(4))
        if how == 5:
            return x._replace(p_ij_star=x.p_ij_star.tolist())  # a list: the one-agent path takes it
        return x._replace(v_ij_star=np.full_like(x.v_ij_star, math.inf))

    for how in range(7):
        rows = [_row(rng) for _ in range(6)]
        rows[2] = spoil(rows[2], how)
        _check(rows)
    assert follower_commands([]) == []


class _Start(NamedTuple):
    now: float


class _Agent:
    """A controller as ``tick_batched`` sees it: its law inputs, and what its tick finished with."""

    def __init__(self, inputs: FollowerInputs | None, starts: bool = True) -> None:
        self.inputs, self.starts = inputs, starts
        self.finished_with: list[object] = []
        self.taken: list[ControlOutput] = []

    def begin_tick(self) -> _Start | None:
        return _Start(1.5) if self.starts else None

    def law_inputs(self, now: float) -> FollowerInputs | None:
        assert now == 1.5
        return self.inputs

    def take_output(self, out: ControlOutput) -> tuple[ControlOutput | None, str | None]:
        self.taken.append(out)
        return out, None

    def finish_tick(self, start: _Start, computed: tuple[ControlOutput | None, str | None] | None = None) -> None:
        self.finished_with.append(computed)


def test_the_batched_tick_hands_each_vehicle_its_own_result(rng: np.random.Generator) -> None:
    rows = [_row(rng) for _ in range(5)]
    rows[3] = rows[3]._replace(R=2.0 * rows[3].R)  # refused by the law
    agents = [_Agent(x) for x in rows] + [_Agent(None), _Agent(_row(rng), starts=False)]
    tick_batched(agents)  # type: ignore[arg-type]
    for a, x in zip(agents[:5], rows, strict=True):
        ref = _reference(x)
        (got,) = a.finished_with
        if isinstance(ref, str):
            assert got == (None, ref) and not a.taken
        else:
            assert isinstance(got, tuple) and got[1] is None and _equal(got[0], ref) and a.taken == [got[0]]
    assert agents[5].finished_with == [None]  # the leader (no batched inputs): computes its own command
    assert agents[6].finished_with == []  # its tick failed at the start: nothing more this tick
