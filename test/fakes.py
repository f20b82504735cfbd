"""Fakes shared by the tests: the part of an experiment config that the launch plan reads."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FakeAgent:
    id: int
    role: str


@dataclass(frozen=True)
class FakeMission:
    duration_s: float = 120.0


@dataclass(frozen=True)
class FakeRates:
    mocap_hz: float = 50.0


@dataclass(frozen=True)
class FakeTrajectory:
    p0: np.ndarray

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        z = np.zeros_like(self.p0)
        return self.p0 + t, z, z, z


@dataclass(frozen=True)
class FakeConfig:
    agents: tuple[FakeAgent, ...]
    trajectory: FakeTrajectory
    mission: FakeMission = field(default_factory=FakeMission)
    rates: FakeRates = field(default_factory=FakeRates)


def fake_config(n: int = 3, duration_s: float = 120.0) -> FakeConfig:
    """n agents (1 the leader), agent k desired at [k, -k, -1] m NED at t = 0."""
    agents = (FakeAgent(1, "leader"),) + tuple(FakeAgent(k, "follower") for k in range(2, n + 1))
    p0 = np.array([[float(k), -float(k), -1.0] for k in range(1, n + 1)])
    return FakeConfig(agents, FakeTrajectory(p0), FakeMission(duration_s))
