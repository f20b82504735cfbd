"""Architecture rules: the direction of imports is the design, checked on the source with ``ast``.

Every folder of the package has one rule in :data:`RULES`: which package folders (or single modules) it may
import, which third-party packages, and whether its modules are pure (no ROS, no threads, sockets or processes, no
clock: time is passed in). A folder without a rule fails, so a new folder must say what it is. Each rule is also
checked against planted violations, so the checker can fail.

Dynamic imports with a literal name (``importlib.import_module("rclpy")``, ``__import__("yaml")``) count as imports.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

PACKAGE = Path(__file__).resolve().parents[1] / "bpe_quadrotor_ros"
ROS = frozenset({"rclpy", "rcl_interfaces", "builtin_interfaces", "geometry_msgs", "std_msgs", "std_srvs",
                 "nav_msgs", "diagnostic_msgs", "rosgraph_msgs", "visualization_msgs", "sensor_msgs",
                 "bpe_quadrotor_interfaces"})
ALL = frozenset({"*"})


@dataclass(frozen=True)
class Rule:
    """What one folder may import.

    Attributes:
        doc: what the folder is (one line).
        package: package folders or modules it may import besides itself (``"mavlink.px4"``: that module only;
            ``"*"``: anything).
        third_party: top-level third-party packages it may import (the standard library is always allowed).
        pure: every module is pure (see :func:`purity_violations`); or the names of the modules that are.
    """

    doc: str
    package: frozenset[str]
    third_party: frozenset[str]
    pure: bool | frozenset[str] = False


def _f(*names: str) -> frozenset[str]:
    return frozenset(names)


RULES: dict[str, Rule] = {
    "": Rule("the package root: the exception hierarchy only", _f(), _f(), pure=True),
    "control": Rule("the law: pure math in NED/FRD", _f("errors"), _f("numpy"), pure=True),
    # The offline simulator reads the clock only to report its own compute time.
    "sim": Rule("the vehicle model and the offline simulator", _f("errors", "control"), _f("numpy"),
                pure=_f("vehicle.py")),
    "supervision": Rule("pure state machines: mission, health, link session",
                        _f("errors", "control", "mavlink.px4", "mavlink.codec"), _f("numpy"), pure=True),
    "config": Rule("experiment files: schema, safe YAML, checks, specs, paths", _f("errors", "control"),
                   _f("numpy", "yaml", "ament_index_python")),
    "mavlink": Rule("the real MAVLink edge; never the mock", _f("errors", "control", "supervision"),
                    _f("numpy", "pymavlink", "serial"), pure=_f("px4.py", "codec.py")),
    # supervision.auth: the formation tags' pure rules, which ros/auth.py applies to messages; supervision.publishers:
    # the pure publisher-sequence latch that ros.polled applies to each taken sample.
    "ros": Rule("the ROS edge shared by every node", _f("errors", "control", "config", "mavlink", "supervision.auth",
                                                         "supervision.publishers"),
                ROS | _f("numpy"), pure=_f("lockstep.py", "marker_scene.py")),
    "nodes": Rule("the controller executables", _f("errors", "control", "config", "mavlink", "supervision", "ros"),
                  ROS | _f("numpy")),
    # flight.fault_model: the fault relay's pure model, which the lockstep fleet applies on its own clock.
    "mock": Rule("everything that pretends to be PX4 and the arena",
                 _f("errors", "control", "config", "sim", "mavlink.px4", "mavlink.codec", "mavlink.signing", "ros",
                    "flight.fault_model"),
                 ROS | _f("numpy", "pymavlink"),
                 pure=_f("model.py", "autopilot.py", "px4_params.py", "vehicle_core.py")),
    "flight": Rule("fly: plan, run, record, report a flight",
                   _f("errors", "control", "config", "sim", "supervision", "mavlink", "ros", "mock", "analysis"),
                   ROS | _f("numpy", "yaml", "mcap", "mcap_ros2", "matplotlib", "foxglove"),
                   pure=_f("launch_plan.py", "fault_model.py", "verdict.py", "conditions.py")),
    "analysis": Rule("offline studies, plots and the docs they regenerate", ALL, ROS | _f("numpy", "matplotlib")),
}


def imported_modules(source: str, filename: str = "<string>") -> list[tuple[int, str]]:
    """(line, dotted name) of every import in ``source`` (``from a import b`` gives ``a.b``; relative: dots kept)."""
    tree = ast.parse(source, filename=filename)
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            # "from pkg import mod" may import a submodule: record pkg.mod for every name.
            base = "." * node.level + (node.module or "")
            sep = "" if base.endswith(".") or not base else "."
            out.extend((node.lineno, base + sep + alias.name) for alias in node.names)
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
                if isinstance(node.args[0].value, str):
                    out.append((node.lineno, node.args[0].value))
    return out


def top(name: str) -> str:
    return name.split(".")[0]


def _package_target_allowed(rule: Rule, folder: str, mod: str) -> bool:
    parts = mod.split(".")[1:]  # without the package name
    if not parts:
        return False
    if parts[0] == folder or "*" in rule.package or parts[0] in rule.package:
        return True
    return len(parts) > 1 and f"{parts[0]}.{parts[1]}" in rule.package


def rule_violations(folder: str, source: str, filename: str = "<string>") -> list[str]:
    """Imports of ``source`` (a module of ``folder``) that break the folder's rule."""
    rule = RULES[folder]
    bad = []
    for line, mod in imported_modules(source, filename):
        if mod.startswith("."):
            bad.append(f"{filename}:{line}: relative import {mod} (write it absolute, so the rule can see it)")
            continue
        t = top(mod)
        if t == "bpe_quadrotor_ros":
            if not _package_target_allowed(rule, folder, mod):
                bad.append(f"{filename}:{line}: imports {mod} ({folder or 'the root'} may use "
                           f"{', '.join(sorted(rule.package)) or 'nothing of the package'})")
        elif t not in sys.stdlib_module_names and t != "__future__" and t not in rule.third_party:
            bad.append(f"{filename}:{line}: imports third-party {mod} (not allowed in {folder or 'the root'})")
    return bad


def _py_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def folder_of(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else ""


def is_pure(path: Path) -> bool:
    pure = RULES[folder_of(path)].pure
    return pure is True or (not isinstance(pure, bool) and path.name in pure)


def test_every_folder_has_a_rule() -> None:
    folders = {folder_of(p) for p in _py_files(PACKAGE)}
    assert folders - set(RULES) == set(), "add a rule for the new folder to RULES"
    assert set(RULES) - folders == set(), "a rule names a folder that does not exist"


def test_pure_module_names_exist() -> None:
    for folder, rule in RULES.items():
        if not isinstance(rule.pure, bool):
            missing = {n for n in rule.pure if not (PACKAGE / folder / n).is_file()}
            assert missing == set(), f"{folder}: {missing}"


@pytest.mark.parametrize("path", _py_files(PACKAGE), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_module_follows_its_folder_rule(path: Path) -> None:
    source = path.read_text(encoding="utf-8")
    bad = rule_violations(folder_of(path), source, str(path.relative_to(PACKAGE)))
    if is_pure(path):
        bad += purity_violations(source, str(path.relative_to(PACKAGE)))
    assert bad == []


@pytest.mark.parametrize(
    ("folder", "source"),
    [
        ("control", "import rclpy"),
        ("control", "from pymavlink import mavutil"),
        ("control", "import matplotlib.pyplot as plt"),
        ("control", "import yaml"),
        ("control", "import scipy"),
        ("control", "from bpe_quadrotor_ros.ros import io as ros_io"),
        ("control", "from bpe_quadrotor_ros.mavlink.px4 import MODES"),
        ("control", "import importlib\nimportlib.import_module('rclpy')"),
        ("control", "__import__('yaml')"),
        ("control", "def f():\n    import rclpy\n"),
        ("control", "from . import law"),
        ("sim", "from bpe_quadrotor_ros.mock.model import MockModel"),
        ("sim", "from geometry_msgs.msg import PoseStamped"),
        ("supervision", "from bpe_quadrotor_ros.mavlink.link import VehicleLink"),
        ("supervision", "import rclpy"),
        ("mavlink", "from bpe_quadrotor_ros.mock.autopilot import MockAutopilot"),
        ("mavlink", "from bpe_quadrotor_ros.mock import udp"),
        ("mavlink", "import rclpy"),
        ("ros", "from bpe_quadrotor_ros.nodes.agent_node import AgentNode"),
        ("ros", "from bpe_quadrotor_ros.mock.fleet_node import main"),
        ("nodes", "from bpe_quadrotor_ros.mock.vehicle_core import MockVehicleCore"),
        ("nodes", "from bpe_quadrotor_ros.flight import runner"),
        ("mock", "from bpe_quadrotor_ros.nodes.agent_node import AgentNode"),
        ("mock", "from bpe_quadrotor_ros.mavlink.link import VehicleLink"),
        ("flight", "from bpe_quadrotor_ros.nodes.agent_node import AgentNode"),
        ("config", "import rclpy"),
        ("", "import numpy"),
    ],
)
def test_planted_violations_are_caught(folder: str, source: str) -> None:
    # The checker must be able to fail: each of these breaks the folder's rule.
    assert rule_violations(folder, source) != []


@pytest.mark.parametrize(
    ("folder", "source"),
    [
        ("control", "import math\nimport numpy as np\nfrom collections.abc import Sequence"),
        ("control", "from bpe_quadrotor_ros.control.geometry import E3"),
        ("control", "from bpe_quadrotor_ros.errors import InputError"),
        ("sim", "from bpe_quadrotor_ros.sim import vehicle"),
        ("supervision", "from bpe_quadrotor_ros.mavlink import px4"),
        ("mavlink", "from bpe_quadrotor_ros.supervision.link_session import LinkSession"),
        ("mock", "from bpe_quadrotor_ros.mavlink.codec import frame_v2"),
        ("mock", "from bpe_quadrotor_ros.ros import io as ros_io"),
        ("flight", "from bpe_quadrotor_ros.mock.px4_params import Px4Params"),
        ("analysis", "from bpe_quadrotor_ros.nodes.formation import PARAMETERS"),
    ],
)
def test_allowed_imports_pass(folder: str, source: str) -> None:
    assert rule_violations(folder, source) == []


def test_the_scan_sees_the_pure_modules() -> None:
    # Guard against a vacuous pass: the known pure modules are checked for purity.
    names = {p.relative_to(PACKAGE).as_posix() for p in _py_files(PACKAGE) if is_pure(p)}
    assert {"control/law.py", "sim/vehicle.py", "supervision/mission.py", "supervision/link_session.py",
            "mock/autopilot.py", "mock/vehicle_core.py", "flight/launch_plan.py", "mavlink/px4.py"} <= names, names


# --- pure modules ----------------------------------------------------------------------------------------------
# A pure module (``Mission.step(obs)``, ``MockAutopilot.tick(now)``, the launch plan, ...) makes decisions that are
# testable without ROS, threads, sockets or a clock: time is passed in. Checked here: no ROS, no
# threads/processes/sockets/signals, and no call that reads the clock or sleeps.
PURE_FORBIDDEN_IMPORTS = frozenset({
    "rclpy", "geometry_msgs", "std_msgs", "nav_msgs", "diagnostic_msgs", "builtin_interfaces", "rcl_interfaces",
    "std_srvs", "rosgraph_msgs", "threading", "_thread", "socket", "select", "selectors", "subprocess", "signal",
    "asyncio", "multiprocessing", "matplotlib", "mcap",
})
CLOCK_READS = frozenset({"time", "time_ns", "monotonic", "monotonic_ns", "perf_counter", "perf_counter_ns", "sleep",
                         "process_time", "now", "utcnow", "today"})


def purity_violations(source: str, filename: str = "<string>") -> list[str]:
    """Imports and calls of ``source`` that break the promise of a pure module."""
    bad = [f"{filename}:{line}: imports {mod}" for line, mod in imported_modules(source, filename)
           if top(mod) in PURE_FORBIDDEN_IMPORTS]
    clock_names: set[str] = set()  # names bound by ``from time import monotonic`` and the like
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.ImportFrom) and node.module in ("time", "datetime"):
            clock_names |= {a.asname or a.name for a in node.names if a.name in CLOCK_READS}
    for node in ast.walk(ast.parse(source, filename=filename)):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr in CLOCK_READS and isinstance(f.value, ast.Name | ast.Attribute):
            base = f.value.id if isinstance(f.value, ast.Name) else f.value.attr
            if base in ("time", "datetime", "date"):
                bad.append(f"{filename}:{node.lineno}: calls {base}.{f.attr}() (reads the clock)")
        elif isinstance(f, ast.Name) and f.id in clock_names:
            bad.append(f"{filename}:{node.lineno}: calls {f.id}() (reads the clock)")
    return bad


@pytest.mark.parametrize(
    "source",
    [
        "import threading", "import socket", "from rclpy.node import Node", "import subprocess",
        "import time\nt = time.monotonic()", "import time\ntime.sleep(0.1)", "from time import monotonic\nmonotonic()",
        "from time import perf_counter as pc\npc()", "import datetime\ndatetime.datetime.now()",
    ],
)
def test_purity_scanner_catches(source: str) -> None:
    assert purity_violations(source) != []


@pytest.mark.parametrize(
    "source",
    [
        "import math\nimport time\ndef f(clock=time.monotonic):\n    return clock()",  # a clock passed in is fine
        "from pymavlink.dialects.v20 import common",
        "from dataclasses import dataclass",
    ],
)
def test_purity_scanner_accepts(source: str) -> None:
    assert purity_violations(source) == []
