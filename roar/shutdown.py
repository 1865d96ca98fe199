"""SIGTERM and SIGINT for ROAR's processes: the first signal asks to stop, a second one insists.

Supervisors signal the whole process group (systemd's default KillMode,
docker stop, a terminal's Ctrl-C), often right after starting a service. A
Python process whose handlers are not installed yet dies of the signal
(status −15) instead of stopping cleanly; the `roar` entry point therefore
installs these handlers before it imports anything heavy (see
``roar.__main__``). Long-running commands (the worker, the API) watch
:data:`requested`; every other command calls :func:`release` as it starts,
which restores the usual behaviour and honours a signal that came during
start-up.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType

requested = threading.Event()
_signals: list[int] = []
_on_force: list[Callable[[], None]] = []


def _handle(signum: int, frame: FrameType | None) -> None:
    _signals.append(signum)
    if len(_signals) == 1:
        requested.set()
        return
    for action in _on_force:  # e.g. kill the API's worker processes, which would otherwise be orphaned
        action()
    os.write(2, f"second {signal.Signals(signum).name}: exiting now\n".encode())
    os._exit(128 + signum)


def install() -> None:
    """Route SIGTERM and SIGINT here (main thread only, as Python requires)."""
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, _handle)


def on_force(action: Callable[[], None]) -> None:
    """Run ``action`` before a second signal ends the process."""
    _on_force.append(action)


def release() -> None:
    """Back to Python's defaults for a one-shot command; a signal that arrived during start-up ends it now."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if _signals:
        sys.exit(128 + _signals[0])
