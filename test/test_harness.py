"""The test harness itself (conftest.py, harness.py): wait_for, the domain and port allocator, the reaper, and the
collection rule that every test has a kind. Each is checked against what it must refuse, so that it can fail."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from harness import (
    BLOCK_PORTS,
    DDS_PORT_END,
    DOMAIN_IDS,
    Allocator,
    Reaper,
    blocks_for,
    ephemeral_ports,
    port_window,
    wait_for,
)

from bpe_quadrotor_ros.flight.launch_plan import DOMAIN_ID_MAX, PORT_OFFSET_MAX
from bpe_quadrotor_ros.mavlink.px4 import sitl_ports

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def _block(offset: int, n_vehicles: int) -> range:
    return range(14540 + offset, 14540 + offset + blocks_for(n_vehicles) * BLOCK_PORTS)


# ------------------------------------------------------------------------------------------------------- wait_for


@pytest.mark.unit
def test_wait_for_returns_the_value_and_names_what_timed_out() -> None:
    calls = iter([0, [], "x"])
    assert wait_for(lambda: next(calls), 1.0, "a third poll", poll_s=0.0) == "x"
    t0 = time.monotonic()
    with pytest.raises(AssertionError, match=r"timed out after 0\.05 s waiting for the impossible"):
        wait_for(lambda: False, 0.05, "the impossible")
    assert time.monotonic() - t0 >= 0.05
    with pytest.raises(AssertionError, match="waiting for state 7"):
        wait_for(lambda: False, 0.0, lambda: f"state {3 + 4}")
    pumped: list[float] = []
    with pytest.raises(AssertionError):
        wait_for(lambda: False, 0.05, "x", poll_s=0.01, between=pumped.append)
    assert pumped and all(p == 0.01 for p in pumped)  # the pump ran instead of a sleep
    flaky = iter([KeyError("not yet"), 5])

    def telemetry() -> int:
        v = next(flaky)
        if isinstance(v, Exception):
            raise v
        return v

    assert wait_for(telemetry, 1.0, "telemetry", poll_s=0.0, ignore=(KeyError,)) == 5
    with pytest.raises(ValueError):
        wait_for(lambda: int("x"), 1.0, "a number")  # only the exceptions named in ignore mean "not yet"


# ------------------------------------------------------------------------------------------------------ allocator


@pytest.mark.unit
def test_the_window_and_blocks_respect_dds_the_ephemeral_range_and_the_plan_limits() -> None:
    start, stop = port_window()
    first, last = ephemeral_ports()
    assert stop - start >= BLOCK_PORTS
    assert start >= DDS_PORT_END == 7400 + 250 * 102  # above every Fast DDS port of domains 0..101
    assert start > last or stop <= first  # outside the ephemeral range (the Linux default here)
    assert stop - BLOCK_PORTS - 14540 <= PORT_OFFSET_MAX  # every block's offset passes plan_formation
    assert DOMAIN_IDS[0] == 1 and DOMAIN_IDS[-1] == DOMAIN_ID_MAX == 101  # never 0, the unconfigured default
    assert blocks_for(48) == 1 and blocks_for(60) == 1 and blocks_for(61) == 2 and blocks_for(254) == 2
    with pytest.raises(ValueError):
        blocks_for(0)


@pytest.mark.unit
def test_a_block_holds_every_port_of_its_formation() -> None:
    with Allocator() as a:
        for n in (1, 48, 100):
            o = a.port_offset(n)
            block = _block(o, n)
            ports = [p for k in range(1, n + 1) for p in sitl_ports(k, o)]
            assert all(p in block for p in ports), n
            assert all(sitl_ports(k, o)[1] + 100 in block for k in range(1, n + 1))  # MAVSDK's port
            assert o == a.port_offsets[-1]


@pytest.mark.unit
def test_two_allocators_never_share_a_domain_or_a_port(tmp_path: Path) -> None:
    a, b = Allocator(tmp_path), Allocator(tmp_path)
    try:
        da = {a.domain() for _ in range(5)}
        db = {b.domain() for _ in range(5)}
        assert len(da) == len(db) == 5 and not da & db
        blocks_a = [set(_block(a.port_offset(n), n)) for n in (3, 48, 100)]
        blocks_b = [set(_block(b.port_offset(n), n)) for n in (3, 48, 100)]
        taken: set[int] = set()
        for block in blocks_a + blocks_b:
            assert not block & taken
            taken |= block
        a.close()  # given back: the other one may take them now
        assert min(da) in {b.domain() for _ in range(5)}
    finally:
        a.close()
        b.close()


@pytest.mark.unit
def test_a_bound_port_keeps_its_block_out(tmp_path: Path) -> None:
    start, _ = port_window()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s, Allocator(tmp_path) as a:
        s.bind(("127.0.0.1", start + BLOCK_PORTS + 7))  # someone else's socket in the second block
        offsets = [a.port_offset(3) for _ in range(3)]
        assert start + BLOCK_PORTS - 14540 not in offsets  # its lock was free: the bound port alone kept it out
        assert all(start + BLOCK_PORTS + 7 not in _block(o, 3) for o in offsets)


@pytest.mark.unit
def test_the_runner_and_the_allocator_share_the_domain_locks(tmp_path: Path) -> None:
    from bpe_quadrotor_ros.flight.runner import lock_domain

    with Allocator(tmp_path) as a:
        d = a.domain()
        assert lock_domain(d, tmp_path) is None  # a flight of scripts/fly cannot take a test's domain
        lock = lock_domain(d + 1, tmp_path)
        assert lock is not None
        assert a.domain() == d + 2  # ... nor a test the domain of a flight
        lock.close()


HOLDER = """
import sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from harness import Allocator
a = Allocator(Path(sys.argv[2]))
print(a.domain(), a.domain(), a.port_offset(48), flush=True)
sys.stdin.read()
"""


@pytest.mark.process
def test_a_lease_held_by_another_process_is_never_handed_out(tmp_path: Path, reaper: Reaper) -> None:
    """Two pytest runs side by side: what one holds, the other never gets, until the holder ends."""
    holder = reaper.add(subprocess.Popen([sys.executable, "-c", HOLDER, str(HERE), str(tmp_path)],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
    assert holder.stdout is not None
    d1, d2, offset = (int(v) for v in holder.stdout.readline().split())
    with Allocator(tmp_path) as a:
        mine = {a.domain() for _ in range(3)}
        assert not mine & {d1, d2}
        assert not set(_block(a.port_offset(48), 48)) & set(_block(offset, 48))
    assert holder.stdin is not None
    holder.stdin.close()  # the holder ends: the kernel drops its locks
    assert holder.wait(timeout=20.0) == 0
    with Allocator(tmp_path) as a:
        assert {a.domain(), a.domain()} == {d1, d2}
        assert a.port_offset(48) == offset


# ---------------------------------------------------------------------------------------------------------- reaper

POLITE = "import time; print('ready', flush=True); time.sleep(60)"
DEAF = ("import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, "
        "signal.SIG_IGN); print('ready', flush=True); time.sleep(60)")
PARENT = ("import subprocess, time; p = subprocess.Popen(['sleep', '60']); print(p.pid, flush=True); "
          "time.sleep(60)")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"  # a zombie has exited


@pytest.mark.process
def test_the_reaper_escalates_and_ends_process_groups() -> None:
    r = Reaper(sigint_s=0.5, sigterm_s=0.5)
    quiet = {"stdout": subprocess.PIPE, "stderr": subprocess.DEVNULL, "text": True}  # no KeyboardInterrupt traces
    polite = r.add(subprocess.Popen([sys.executable, "-c", POLITE], **quiet))
    deaf = r.add(subprocess.Popen([sys.executable, "-c", DEAF], **quiet))
    parent = r.add(subprocess.Popen([sys.executable, "-c", PARENT], start_new_session=True, **quiet))
    done = r.add(subprocess.Popen([sys.executable, "-c", "pass"]))
    done.wait(timeout=20.0)
    for p in (polite, deaf):
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"  # handlers in place
    assert parent.stdout is not None
    grandchild = int(parent.stdout.readline())
    stopped = r.reap()
    assert sorted(stopped) == sorted([polite.pid, deaf.pid, parent.pid])  # not the one that had ended
    assert polite.returncode == -signal.SIGINT  # ended by the first signal
    assert deaf.returncode == -signal.SIGKILL  # ignored SIGINT and SIGTERM
    assert parent.returncode == -signal.SIGINT  # its group got SIGINT ...
    wait_for(lambda: not _alive(grandchild), 5.0, "the grandchild's end")  # ... its child with it
    assert all(p.stdout is None or p.stdout.closed for p in (polite, deaf, parent))
    assert r.reap() == []  # nothing left


# ------------------------------------------------------------------------------------------------ collection rule


@pytest.mark.process
@pytest.mark.slow
def test_a_module_with_a_test_of_no_kind_or_two_fails_to_collect(tmp_path: Path) -> None:
    for name in ("conftest.py", "harness.py"):
        shutil.copy(HERE / name, tmp_path / name)
    (tmp_path / "test_kinds.py").write_text(textwrap.dedent("""\
        import pytest

        pytestmark = pytest.mark.unit


        def test_marked() -> None:
            pass
        """))
    (tmp_path / "test_mixed.py").write_text(textwrap.dedent("""\
        import pytest


        @pytest.mark.unit
        def test_marked() -> None:
            pass


        def test_forgotten() -> None:
            pass
        """))
    (tmp_path / "test_bare.py").write_text("def test_nothing() -> None:\n    pass\n")
    (tmp_path / "test_twice.py").write_text(textwrap.dedent("""\
        import pytest

        pytestmark = pytest.mark.unit


        @pytest.mark.process
        def test_both() -> None:
            pass
        """))
    (tmp_path / "test_misspelt.py").write_text("import pytest\n\n\n@pytest.mark.unti\ndef test_x() -> None:\n"
                                               "    pass\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--strict-markers",
                               *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)

    ok = run("test_kinds.py")
    assert ok.returncode == 0, ok.stdout
    bad = run("test_kinds.py", "test_mixed.py", "test_bare.py", "test_twice.py", "test_misspelt.py")
    assert bad.returncode == 2, bad.stdout  # collection errors: nothing runs
    assert "test_mixed.py: no kind marker on test_forgotten" in bad.stdout, bad.stdout
    assert "test_bare.py: the module has no kind marker" in bad.stdout, bad.stdout
    assert "test_twice.py: more than one kind on test_both (process, unit)" in bad.stdout, bad.stdout
    assert "'unti' not found in `markers`" in bad.stdout, bad.stdout
    assert "4 errors" in bad.stdout, bad.stdout
