"""SIGTERM and SIGINT for ROAR's processes: the first signal asks to stop, a second one insists.

Supervisors signal the whole process group (systemd's default KillMode,
docker stop, a terminal's Ctrl-C), often right after starting a service. A
Python process whose handlers are not installed yet dies of the signal
(status −15) instead of stopping cleanly. Hence:

* the entry points install these handlers before they import anything else
  (``roar`` and ``python -m roar``: :mod:`roar.__main__`; ``python -m
  roar.cli``: the top of :mod:`roar.cli`, which runpy imports first), and
  this module imports only what the interpreter has loaded when it starts
  (``_signal`` rather than ``signal``, whose enums alone cost 20 ms under
  load; ``_thread`` rather than ``threading``). What is left unprotected is
  the interpreter's own start: docs/worker.md, *Stopping*, gives its length.
* Once the process exits by itself (``worker --once``, an error, the stop
  after a first signal), Python puts SIGTERM back to its default before it
  tears the interpreter down, which took 1 to 3 s after ``worker --once`` at
  a load of 14: a signal then turned its exit status 0 into −15. The last
  exit handler therefore ignores both signals (Python leaves an ignored one
  alone): the process is ending anyway, with its own status.
* The handler takes no lock. :data:`requested` is not a ``threading.Event``:
  ``Event.set`` takes the event's lock, which the main thread holds for a few
  bytecodes inside ``Event.wait`` -- a signal handled there (it runs in the
  main thread) waited for that lock forever, and the process hung until a
  second signal ended it with 143.

Long-running commands (the worker, the API) watch :data:`requested`; every
other command calls :func:`release` as it starts, which restores the usual
behaviour and honours a signal that came during start-up.
"""

from __future__ import annotations

import _thread
import atexit
import os
import sys

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing (tens of ms under load); mypy knows the name
if TYPE_CHECKING:
    import signal as _signal
    from collections.abc import Callable
    from types import FrameType
else:
    import _signal  # the C module behind `signal`, loaded by the interpreter itself: importing it costs nothing


class Request:
    """A request to stop: set once, from a signal handler or any thread; any thread may wait for it.

    ``threading.Event`` without ``clear`` and without a lock to wait for in
    :meth:`set`: a gate, held from the start, is opened once by ``set``, and
    every waiter that passes it opens it again for the next one.
    """

    def __init__(self) -> None:
        self._set = False
        self._once = _thread.allocate_lock()  # taken by the first set(), never released
        self._gate = _thread.allocate_lock()
        self._gate.acquire()

    def set(self) -> None:
        if self._once.acquire(False):  # never blocks: a second set() from a thread or a handler is a no-op
            self._set = True
            self._gate.release()

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Return True once set, or False after ``timeout`` seconds (None: no limit)."""
        if not self._set and self._gate.acquire(True, -1 if timeout is None else max(timeout, 0.0)):
            self._gate.release()
        return self._set


requested = Request()
_signals: list[int] = []
_on_force: list[Callable[[], None]] = []
_exit_handler: list[Callable[[], None]] = []
_NAMES: dict[int, str] = {_signal.SIGTERM: "SIGTERM", _signal.SIGINT: "SIGINT"}


def _handle(signum: int, frame: FrameType | None) -> None:
    _signals.append(signum)
    if len(_signals) == 1:
        requested.set()
        return
    for action in _on_force:  # e.g. kill the API's worker processes, which would otherwise be orphaned
        action()
    os.write(2, f"second {_NAMES.get(signum, signum)}: exiting now\n".encode())
    os._exit(128 + signum)


def _exiting() -> None:
    """The last exit handler: what follows only tears the interpreter down, and no signal may change the status."""
    for signum in (_signal.SIGTERM, _signal.SIGINT):
        _signal.signal(signum, _signal.SIG_IGN)


def install() -> None:
    """Route SIGTERM and SIGINT here (main thread only, as Python requires), then unblock them.

    Nothing in a process can act before its interpreter has started, but its
    launcher can: a process started with the signals blocked (the mask is
    inherited across exec) keeps one that comes early pending, and it is
    delivered here, to the handler, once that is in place.
    """
    for signum in (_signal.SIGTERM, _signal.SIGINT):
        _signal.signal(signum, _handle)
    if hasattr(_signal, "pthread_sigmask"):  # POSIX
        _signal.pthread_sigmask(_signal.SIG_UNBLOCK, {_signal.SIGTERM, _signal.SIGINT})
    if not _exit_handler:  # registered once, and first: exit handlers run last registered first
        atexit.register(_exiting)
        _exit_handler.append(_exiting)


def on_force(action: Callable[[], None]) -> None:
    """Run ``action`` before a second signal ends the process."""
    _on_force.append(action)


def release() -> None:
    """Back to Python's defaults for a one-shot command; a signal that arrived during start-up ends it now."""
    _signal.signal(_signal.SIGTERM, _signal.SIG_DFL)
    _signal.signal(_signal.SIGINT, _signal.default_int_handler)
    if _signals:
        sys.exit(128 + _signals[0])
