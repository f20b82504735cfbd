"""Architecture rules (STYLE.md, "the direction of imports is the design"), checked on the source with ``ast``.

* ``bpe_quadrotor_ros/control`` and ``bpe_quadrotor_ros/sim`` are the pure core: stdlib + numpy (+ each other and
  ``errors.py``). No ROS, no message packages, no MAVLink, no plotting, no YAML, no recording.
* pymavlink is imported only under ``bpe_quadrotor_ros/mavlink`` (the one MAVLink boundary).

Dynamic imports with a literal name (``importlib.import_module("rclpy")``, ``__import__("yaml")``) count as imports.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bpe_quadrotor_ros"
CORE_DIRS = ("control", "sim")
CORE_FORBIDDEN = frozenset(
    {
        "rclpy",
        "geometry_msgs",
        "std_msgs",
        "nav_msgs",
        "diagnostic_msgs",
        "builtin_interfaces",
        "pymavlink",
        "matplotlib",
        "yaml",
        "mcap",
    }
)
# Top-level names the core may import: the standard library (checked via sys.stdlib_module_names), numpy, the package.
CORE_ALLOWED_THIRD_PARTY = frozenset({"numpy", "bpe_quadrotor_ros"})
PACKAGE_MODULES_CORE_MAY_USE = ("bpe_quadrotor_ros.control", "bpe_quadrotor_ros.sim", "bpe_quadrotor_ros.errors")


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


def core_violations(source: str, filename: str = "<string>") -> list[str]:
    """Imports of ``source`` that break the core rule."""
    bad = []
    for line, mod in imported_modules(source, filename):
        if mod.startswith("."):
            continue  # relative: inside the package (the absolute-import check below covers what it may reach)
        t = top(mod)
        if t in CORE_FORBIDDEN:
            bad.append(f"{filename}:{line}: imports {mod} (forbidden in the core)")
        elif t == "bpe_quadrotor_ros":
            if not mod.startswith(PACKAGE_MODULES_CORE_MAY_USE):
                bad.append(f"{filename}:{line}: imports {mod} (the core may use only control, sim and errors)")
        elif t not in sys.stdlib_module_names and t not in CORE_ALLOWED_THIRD_PARTY:
            bad.append(f"{filename}:{line}: imports third-party {mod} (the core is stdlib + numpy)")
    return bad


def _py_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def core_files() -> list[Path]:
    return [p for d in CORE_DIRS for p in _py_files(PACKAGE / d)]


def test_the_scan_sees_the_core() -> None:
    # Guard against a vacuous pass: the core exists and has its known modules.
    names = {p.relative_to(PACKAGE).as_posix() for p in core_files()}
    assert {"control/law.py", "control/geometry.py", "sim/vehicle.py", "sim/simulator.py"} <= names


@pytest.mark.parametrize("path", core_files(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_core_imports_only_stdlib_numpy_and_itself(path: Path) -> None:
    assert core_violations(path.read_text(encoding="utf-8"), str(path)) == []


def test_pymavlink_only_under_mavlink() -> None:
    offenders = []
    for path in _py_files(PACKAGE):
        if path.relative_to(PACKAGE).parts[0] == "mavlink":
            continue
        for line, mod in imported_modules(path.read_text(encoding="utf-8"), str(path)):
            if top(mod) == "pymavlink":
                offenders.append(f"{path.relative_to(PACKAGE)}:{line}: {mod}")
    assert offenders == []


@pytest.mark.parametrize(
    "source",
    [
        "import rclpy",
        "from geometry_msgs.msg import PoseStamped",
        "import std_msgs.msg as m",
        "from nav_msgs.msg import Odometry",
        "import diagnostic_msgs",
        "from builtin_interfaces.msg import Time",
        "from pymavlink import mavutil",
        "import matplotlib.pyplot as plt",
        "import yaml",
        "from mcap.writer import Writer",
        "import scipy",
        "from bpe_quadrotor_ros import ros_io",
        "from bpe_quadrotor_ros.mavlink.px4 import MODES",
        "import importlib\nimportlib.import_module('rclpy')",
        "__import__('yaml')",
        "def f():\n    import rclpy\n",
    ],
)
def test_scanner_catches_forbidden_imports(source: str) -> None:
    # The checker itself must be able to fail: each of these would be a violation inside control/ or sim/.
    assert core_violations(source) != []


@pytest.mark.parametrize(
    "source",
    [
        "import math\nimport numpy as np\nfrom collections.abc import Sequence",
        "from bpe_quadrotor_ros.control.geometry import E3",
        "from bpe_quadrotor_ros.errors import InputError",
        "from bpe_quadrotor_ros.sim import vehicle",
        "from . import law",
    ],
)
def test_scanner_accepts_allowed_imports(source: str) -> None:
    assert core_violations(source) == []


# --- modules that say they are pure --------------------------------------------------------------------------
# A module whose docstring calls it pure (``Mission.step(obs)``, ``MockAutopilot.tick(now)``, the launch plan, ...)
# promises that its decisions are testable without ROS, threads, sockets or a clock: time is passed in. Checked
# here: no ROS, no threads/processes/sockets/signals, and no call that reads the clock or sleeps.
PURE_FORBIDDEN_IMPORTS = frozenset({
    "rclpy", "geometry_msgs", "std_msgs", "nav_msgs", "diagnostic_msgs", "builtin_interfaces", "rcl_interfaces",
    "std_srvs", "rosgraph_msgs", "threading", "_thread", "socket", "select", "selectors", "subprocess", "signal",
    "asyncio", "multiprocessing", "matplotlib", "mcap",
})
CLOCK_READS = frozenset({"time", "time_ns", "monotonic", "monotonic_ns", "perf_counter", "perf_counter_ns", "sleep",
                         "process_time", "now", "utcnow", "today"})
_PURE = re.compile(r"\bpure\b", re.IGNORECASE)


def pure_modules() -> list[Path]:
    """Package modules (outside the core, which has its own stricter rule) whose docstring says ``pure``."""
    out = []
    for path in _py_files(PACKAGE):
        if path.relative_to(PACKAGE).parts[0] in CORE_DIRS:
            continue
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        if _PURE.search(doc):
            out.append(path)
    return out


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


def test_the_scan_sees_the_pure_modules() -> None:
    names = {p.relative_to(PACKAGE).as_posix() for p in pure_modules()}
    assert {"mission.py", "flight/launch_plan.py", "mavlink/px4.py"} <= names, names


@pytest.mark.parametrize("path", pure_modules(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_pure_modules_use_no_ros_threads_sockets_or_clock(path: Path) -> None:
    assert purity_violations(path.read_text(encoding="utf-8"), str(path)) == []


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
