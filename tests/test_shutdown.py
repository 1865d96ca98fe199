"""roar.shutdown: the stop request a signal handler sets, and how early the entry points install it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from roar import shutdown

BIN = Path(sys.executable).parent
# Every way to start the `roar` command: the installed console script and the two -m forms.
ENTRIES = {
    "console script": [str(BIN / "roar")],
    "python -m roar": [sys.executable, "-m", "roar"],
    "python -m roar.cli": [sys.executable, "-m", "roar.cli"],
}
HEAVY = ("typer", "click", "numpy", "pydantic", "psycopg", "rich", "alembic", "sqlalchemy")

# Imported at start-up (PYTHONPATH), before the entry point runs: when the first library the CLI needs is about
# to be imported, report whether SIGTERM has a Python handler by then, and which module imports it.
SITECUSTOMIZE = f"""
import _signal, sys

class Probe:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {HEAVY!r}:
            sys.meta_path.remove(self)
            handler = _signal.getsignal(_signal.SIGTERM)
            print("first heavy import:", name, "SIGTERM handler:", getattr(handler, "__module__", handler),
                  file=sys.stderr, flush=True)
        return None

sys.meta_path.insert(0, Probe())
"""


def test_a_set_request_wakes_every_waiter_at_once_and_for_good():
    request = shutdown.Request()
    assert not request.is_set() and request.wait(0.01) is False and request.wait(0) is False
    woken: list[bool] = []
    waiters = [threading.Thread(target=lambda: woken.append(request.wait())) for _ in range(4)]
    for waiter in waiters:
        waiter.start()
    threading.Thread(target=request.set).start()
    request.set()  # a second set, racing the first, is harmless
    for waiter in waiters:
        waiter.join(timeout=30)
    assert woken == [True] * 4 and request.is_set()
    assert request.wait() is True and request.wait(0) is True  # and it stays set


@pytest.mark.skipif(not (BIN / "roar").exists(), reason="the console script is installed with the package")
@pytest.mark.parametrize("entry", ENTRIES, ids=list(ENTRIES))
def test_every_entry_point_handles_sigterm_before_it_imports_a_library(tmp_path, entry):
    """What precedes the handler is the interpreter's own start: no library import, however slow under load."""
    (tmp_path / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([*ENTRIES[entry], "--help"], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    [probe] = [line for line in done.stderr.splitlines() if line.startswith("first heavy import:")]
    assert probe.endswith("SIGTERM handler: roar.shutdown"), probe


@pytest.mark.slow  # own processes
def test_a_signal_while_the_main_thread_waits_on_the_request_never_hangs():
    """The handler runs in the main thread, maybe inside ``requested.wait``: with a threading.Event, whose set()
    takes the lock wait() holds, 27 of 40 such processes hung until a second signal (exit 143)."""
    script = ("import sys; from roar import shutdown; shutdown.install(); print('up', flush=True)\n"
              "while not shutdown.requested.wait(0): pass\n")  # fmt: skip
    for _ in range(20):
        child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        assert child.stdout is not None and child.stdout.readline() == "up\n"
        child.send_signal(signal.SIGTERM)
        try:
            assert child.wait(timeout=30) == 0
        finally:
            child.kill()
            child.wait()


@pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="signal masks are POSIX")
@pytest.mark.parametrize("entry", ENTRIES, ids=list(ENTRIES))
def test_a_launcher_that_blocks_sigterm_closes_even_the_interpreters_start(db, entry):
    """SIGTERM sent as the process is created, before its interpreter runs: pending until the handler is in."""
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}, "ROAR_DATABASE_URL": db.database_url}
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    try:  # the child inherits the mask across fork and exec
        worker = subprocess.Popen([*ENTRIES[entry], "worker"], env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    os.killpg(worker.pid, signal.SIGTERM)  # deterministic: it is blocked in the child, whatever the child is doing
    _, stderr = worker.communicate(timeout=120)
    assert worker.returncode == 0 and "Traceback" not in stderr and stderr.count('"worker stopped"') == 1, stderr
