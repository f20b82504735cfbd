"""Process plumbing shared by the node executables: the id on the command line, stop signals, and the watchdog
that makes a stop signal end the process even when its main thread is stuck."""

from __future__ import annotations

import os
import re
import select
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from types import FrameType, TracebackType
from typing import Any

# After a stop signal, how long the main thread has to begin its own shutdown before the watchdog does it [s]. A
# healthy loop sees the signal within one spin (50 ms) plus one tick (a few ms; a loaded machine: some 100 ms).
STOP_GRACE_S = 1.0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def peek_id(argv: Sequence[str], missing: str = "") -> str:
    """The ``-p id:=k`` value of a command line (for names and messages before parameters are read)."""
    for a in argv:
        m = re.fullmatch(r"id:=(\S+)", a)
        if m:
            return m.group(1)
    return missing


class StartupInterrupted(KeyboardInterrupt):
    """A stop signal arrived while the process was starting (loading its config, building its nodes)."""


class StopSignals:
    """Context manager: SIGINT and SIGTERM are recorded (the spin loop checks them) instead of raising, so that
    the node can make its vehicle safe before the ROS context goes down; the previous handlers come back on exit.

    Inside :meth:`starting` a signal raises :class:`StartupInterrupted` instead: start-up (a slow or stuck config
    load, node construction) commands no vehicle yet, so it is abandoned at once rather than finished first.

    Python runs a signal handler only when the main thread executes bytecode, so a main thread blocked in C would
    not even record the signal. The interpreter's C-level handler also writes the signal number to a wakeup socket
    (``signal.set_wakeup_fd``) at once, whatever the main thread does: :meth:`wait_signal` reads it, for a
    :class:`StopWatchdog` on another thread.
    """

    def __init__(self) -> None:
        self.received: list[int] = []
        self._previous: dict[int, Any] = {}
        self._previous_fd = -1
        self._starting = False
        self._rx: socket.socket | None = None
        self._tx: socket.socket | None = None
        self._seen: list[int] = []  # signals read from the wakeup socket (by the watchdog thread)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signum)
        if self._starting:
            self._starting = False  # raise once: the clean-up after it must not be interrupted again
            raise StartupInterrupted(signal.Signals(signum).name)

    @contextmanager
    def starting(self) -> Iterator[None]:
        """While inside, a stop signal (or one received before) raises :class:`StartupInterrupted`."""
        if self.received:
            raise StartupInterrupted(self.name)
        self._starting = True
        try:
            yield
        finally:
            self._starting = False

    def __enter__(self) -> StopSignals:
        self._previous = {s: signal.signal(s, self._on_signal) for s in STOP_SIGNALS}
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._tx.setblocking(False)
        try:
            self._previous_fd = signal.set_wakeup_fd(self._tx.fileno(), warn_on_full_buffer=False)
        except ValueError:  # not the main thread (in-process tests): the handler still records
            self._previous_fd = -2
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._previous_fd != -2:
            signal.set_wakeup_fd(self._previous_fd)
        for s, h in self._previous.items():
            signal.signal(s, h)
        self.wake()
        for sock in (self._rx, self._tx):
            if sock is not None:
                sock.close()

    def wake(self) -> None:
        """Wake a thread in :meth:`wait_signal` (it then returns False unless a signal came)."""
        try:
            if self._tx is not None:
                self._tx.send(b"\x00")
        except OSError:
            pass

    def wait_signal(self) -> bool:
        """Block until a stop signal arrives (True) or :meth:`wake` is called (False). For one other thread."""
        rx = self._rx
        if rx is None:
            return False
        while True:
            if self._seen or self.received:
                return True
            try:
                select.select([rx], [], [])
                data = rx.recv(64)
            except (BlockingIOError, InterruptedError):
                continue
            except (OSError, ValueError):  # closed by __exit__
                return bool(self._seen or self.received)
            self._seen += [b for b in data if b in STOP_SIGNALS]
            if not data or 0 in data:
                return bool(self._seen or self.received)

    def __bool__(self) -> bool:
        return bool(self.received)

    @property
    def name(self) -> str:
        """Name of the first signal received (``SIGINT``), or ''."""
        first = self.received or self._seen
        return signal.Signals(first[0]).name if first else ""


class StopWatchdog:
    """Makes a stop signal end the process even when the main thread never gets back to its loop.

    The signal handler only records the signal; a main thread stuck in a callback (a starved or blocked control
    tick) would never look. This daemon thread waits for the signal (:meth:`StopSignals.wait_signal`). If the main
    thread has not called :meth:`shutting_down` within ``grace_s`` of the signal, the watchdog runs ``rescue`` itself
    (for a controller: leave every vehicle safe, HOLD or LAND with the hover stream running, as the normal shutdown
    does), writes one line and ends the process with ``os._exit`` and rescue's exit code. If the main thread did
    begin its shutdown but has not called :meth:`done` within ``bound_s`` more (stuck while destroying nodes), the
    process is ended too.

    Args:
        stop: the process's stop signals.
        label: names the process in the line written to stderr.
        rescue: leaves the vehicles safe and returns the exit code; must be safe to call from this thread while
            the main thread is stuck, and never raise.
        bound_s: longest the main thread's own shutdown may take [s].
        grace_s: how long the main thread has to begin its shutdown after a signal [s].
    """

    def __init__(self, stop: StopSignals, label: str, rescue: Callable[[], int], bound_s: Callable[[], float],
                 grace_s: float = STOP_GRACE_S) -> None:
        self._stop = stop
        self._label = label
        self._rescue = rescue
        self._bound_s = bound_s
        self._grace_s = float(grace_s)
        self._shutting_down = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stop-watchdog", daemon=True)

    def start(self) -> StopWatchdog:
        """Start watching; returns self."""
        self._thread.start()
        return self

    def shutting_down(self) -> None:
        """The main thread has left its loop and begins its own shutdown."""
        self._shutting_down.set()

    def done(self) -> None:
        """The main thread has finished; the watchdog ends."""
        self._shutting_down.set()
        self._done.set()
        self._stop.wake()  # the thread ends

    def _run(self) -> None:
        if not self._stop.wait_signal() or self._done.is_set():
            return
        if not self._shutting_down.wait(self._grace_s):
            self._write(f"{self._label}: main loop did not stop within {self._grace_s:g} s of signal "
                        f"{self._stop.name}; leaving the vehicles safe from the watchdog")
            code = 1
            try:
                code = self._rescue()
            finally:
                self._exit(code)
        if not self._done.wait(self._bound_s()):
            self._write(f"{self._label}: shutdown did not end within {self._bound_s():.1f} s; exiting")
            self._exit(1)

    @staticmethod
    def _write(line: str) -> None:
        try:
            print(line, file=sys.stderr, flush=True)
        except Exception:  # noqa: BLE001 - a closed stderr must not stop the exit
            pass

    @staticmethod
    def _exit(code: int) -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001
                pass
        os._exit(code)
