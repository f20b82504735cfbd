"""The suite's harness: the kind markers every test module must carry, and the shared fixtures.

Kinds (``pytest -m``): ``unit`` (pure, in-process, no ROS), ``ros`` (in-process rclpy), ``process`` (starts
subprocesses, not a flight), ``flight`` (a real multi-process flight). A module carries one
(``pytestmark = pytest.mark.unit``); a module mixing kinds marks each test instead. A module that leaves a test
without a kind, or gives one two, is a collection error, so a new file must choose. Besides its kind, a test that
is no flight but takes seconds of wall time (real-time missions, processes, fuzz loops) is marked ``slow``.
``scripts/test --fast`` runs ``-m "not flight and not slow"``; ``scripts/test -m "not flight"`` runs everything but
the flights.

Fixtures: ``rng`` (``np.random.default_rng(0)``); ``reaper`` (ends the processes a test registers);
``alloc`` / ``module_alloc`` (ROS domain ids and MAVLink port offsets leased for the test / the module);
``ros_domain`` and ``port_offset`` (one of each, leased for the test). The helpers live in ``harness.py``.

The session leases a domain id of its own and exports it as ``ROS_DOMAIN_ID``, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so that a node nobody gave a domain (a child that inherits the
environment) stays off domain 0 and off the network.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from harness import Allocator, Reaper

KINDS = {
    "unit": "pure, in-process, no ROS",
    "ros": "in-process rclpy (DDS on a leased ROS domain)",
    "process": "starts subprocesses (nodes, scripts), not a flight",
    "flight": "a real multi-process flight (mocks, controllers, DDS, MAVLink UDP)",
}
OTHER_MARKERS = {
    "slow": "no flight, but seconds of wall time: scripts/test --fast leaves it out",
}
_SESSION_LEASE = pytest.StashKey[Allocator]()


def pytest_configure(config: pytest.Config) -> None:
    for name, doc in {**KINDS, **OTHER_MARKERS}.items():
        config.addinivalue_line("markers", f"{name}: {doc}")
    lease = Allocator()
    config.stash[_SESSION_LEASE] = lease
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain())
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def pytest_unconfigure(config: pytest.Config) -> None:
    lease = config.stash.get(_SESSION_LEASE, None)
    if lease is not None:
        lease.close()


def _kinds(obj: object) -> set[str]:
    marks: Any = getattr(obj, "pytestmark", [])
    marks = marks if isinstance(marks, list) else [marks]
    return {m.name for m in marks if getattr(m, "name", None) in KINDS}


def _check_kinds(module: pytest.Module, children: list[Any]) -> tuple[list[str], list[str], int]:
    """The tests of ``module`` with no kind (none at module level, on their class or on themselves), those with more
    than one (a module kind and a test kind of another: ``-m`` would pick them for both), and how many it has."""
    top = _kinds(module.obj)
    missing: dict[str, None] = {}  # ordered, one name per parametrized test
    twice: dict[str, None] = {}
    total = 0

    def check(name: str, kinds: set[str]) -> None:
        nonlocal total
        total += 1
        if not kinds:
            missing[name] = None
        elif len(kinds) > 1:
            twice[f"{name} ({', '.join(sorted(kinds))})"] = None

    for child in children:
        if isinstance(child, pytest.Class):
            for n, f in vars(child.obj).items():
                if n.startswith("test") and callable(f):
                    check(f"{child.name}.{n}", top | _kinds(child.obj) | _kinds(f))
        else:
            check(getattr(child, "originalname", child.name), top | _kinds(getattr(child, "obj", None)))
    return list(missing), list(twice), total


def _some(names: list[str]) -> str:
    return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    """A test module with a test of no kind, or of two, fails to collect (its tests do not run)."""
    report: Any = yield
    if isinstance(collector, pytest.Module) and report.passed:
        missing, twice, total = _check_kinds(collector, list(report.result))
        problems = []
        if missing:
            problems.append("the module has no kind marker" if len(missing) == total else
                            f"no kind marker on {_some(missing)}")
        if twice:
            problems.append(f"more than one kind on {_some(twice)}")
        if problems:
            report.outcome = "failed"
            report.longrepr = (f"{collector.nodeid}: {'; '.join(problems)}: add `pytestmark = pytest.mark.<kind>` "
                               f"(a module mixing kinds marks each test instead), kind one of {', '.join(KINDS)} "
                               f"(test/conftest.py)")
            report.result = []
    return report


# ---------------------------------------------------------------------------------------------------- fixtures


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh seeded generator per test: the same draws whatever ran before."""
    return np.random.default_rng(0)


@pytest.fixture
def reaper() -> Iterator[Reaper]:
    """Register each ``Popen`` the test starts (``reaper.add(Popen(...))``); teardown ends those still running."""
    r = Reaper()
    yield r
    r.reap()


@pytest.fixture
def alloc() -> Iterator[Allocator]:
    """ROS domain ids (``alloc.domain()``) and MAVLink port offsets (``alloc.port_offset(n_vehicles)``) leased
    until the test ends."""
    with Allocator() as a:
        yield a


@pytest.fixture(scope="module")
def module_alloc() -> Iterator[Allocator]:
    """As ``alloc``, leased until the module's last test ends (for module-scoped flights)."""
    with Allocator() as a:
        yield a


@pytest.fixture
def ros_domain(alloc: Allocator) -> int:
    """A ROS domain id of the test's own."""
    return alloc.domain()


@pytest.fixture
def port_offset(alloc: Allocator) -> int:
    """A MAVLink port offset of the test's own (room for 48 vehicles and their MAVSDK ports)."""
    return alloc.port_offset()
