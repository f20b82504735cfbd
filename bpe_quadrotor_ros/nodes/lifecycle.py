"""Process plumbing shared by the node executables: the id on the command line, and stop signals."""

from __future__ import annotations

import re
import signal
from collections.abc import Sequence
from types import FrameType, TracebackType
from typing import Any


def peek_id(argv: Sequence[str], missing: str = "") -> str:
    """The ``-p id:=k`` value of a command line (for names and messages before parameters are read)."""
    for a in argv:
        m = re.fullmatch(r"id:=(\S+)", a)
        if m:
            return m.group(1)
    return missing


class StopSignals:
    """Context manager: SIGINT and SIGTERM are recorded (the spin loop checks them) instead of raising, so that
    the node can make its vehicle safe before the ROS context goes down; the previous handlers come back on exit.
    """

    def __init__(self) -> None:
        self.received: list[int] = []
        self._previous: dict[int, Any] = {}

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signum)

    def __enter__(self) -> StopSignals:
        self._previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)

    def __bool__(self) -> bool:
        return bool(self.received)

    @property
    def name(self) -> str:
        """Name of the first signal received (``SIGINT``), or ''."""
        return signal.Signals(self.received[0]).name if self.received else ""
