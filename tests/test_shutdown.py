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


# A finaliser of a module global runs after Python has put its handled signals back to their defaults (it does
# so before it destroys the modules): it announces that moment, then holds the process there until stdin closes.
TEARDOWN = """
import os
from roar import shutdown
shutdown.install()

class Teardown:
    def __del__(self, write=os.write, read=os.read):
        write(1, b"tearing down\\n")
        read(0, 1)

teardown = Teardown()
"""


def signal_bits(pid: int, field: str) -> int:
    """A signal-set field of /proc/<pid>/status (SigCgt: the signals a handler catches) as a bit mask."""
    [line] = [line for line in Path(f"/proc/{pid}/status").read_text().splitlines() if line.startswith(f"{field}:")]
    return int(line.split()[1], 16)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads signal masks from /proc (Linux)")
def test_a_signal_to_the_group_while_the_interpreter_tears_down_leaves_the_exit_status_alone():
    """A SIGTERM after the exit handlers, in the 1 to 3 s a loaded machine spends tearing the interpreter down,
    turned `roar worker --once`'s status 0 into -15 (issue 21): without the exit handler that ignores it, so here."""
    child = subprocess.Popen([sys.executable, "-c", TEARDOWN], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             start_new_session=True)  # fmt: skip
    try:
        assert child.stdout is not None and child.stdout.readline() == b"tearing down\n"
        term, intr = 1 << (signal.SIGTERM - 1), 1 << (signal.SIGINT - 1)
        assert not signal_bits(child.pid, "SigCgt") & (term | intr)  # Python's handler is gone: the window is open
        os.killpg(child.pid, signal.SIGTERM)
        os.killpg(child.pid, signal.SIGINT)
        assert child.stdin is not None
        child.stdin.close()
        assert child.wait(timeout=60) == 0
    finally:
        child.kill()
        child.wait()
