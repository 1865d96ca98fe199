"""`roar api --workers N`: N server processes that share the connections evenly.

uvicorn's own ``--workers`` binds one listening socket in the parent and lets
every process accept from it. The kernel then hands a burst of new
connections to whichever process wakes first: with 64 keep-alive clients and
two workers we measured all 64 connections on one worker while the other
idled (the throughput of one core, and queues twice as long). So on Linux
each worker binds its own ``SO_REUSEPORT`` socket on the same address, and the
kernel spreads new connections over the group by their address hash. The
parent only supervises: it restarts a worker that dies and stops them all on
SIGINT/SIGTERM (``roar.shutdown``: the first signal lets the workers finish
the requests in flight, a second kills them and exits). Elsewhere, or with
one worker, uvicorn serves as usual.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import socket
import sys
import time
from multiprocessing import resource_tracker
from multiprocessing.connection import wait
from multiprocessing.process import BaseProcess
from typing import Any

import uvicorn

from roar import shutdown

APP = "roar.api.app:serving_app"
log = logging.getLogger("roar.api")


def balanced_workers_supported() -> bool:
    """Whether the kernel balances connections across SO_REUSEPORT sockets (Linux)."""
    return sys.platform.startswith("linux") and hasattr(socket, "SO_REUSEPORT")


def listener(host: str, port: int, reuse_port: bool) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if reuse_port:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(2048)
    return sock


def _worker(host: str, port: int, options: dict, parent: int) -> None:
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # the parent's to handle: see serve's start()
    _die_with(parent)
    sock = listener(host, port, reuse_port=True)
    uvicorn.Server(uvicorn.Config(**options)).run(sockets=[sock])


def _die_with(parent: int) -> None:
    """Ask the kernel for a SIGTERM when the parent dies (Linux's PR_SET_PDEATHSIG): a parent killed with
    SIGKILL cannot stop its workers, which would otherwise serve on as orphans."""
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # it died before the request was made
        os.kill(os.getpid(), signal.SIGTERM)


def serve(host: str, port: int, workers: int, app: str = APP, factory: bool = True, log_level: str = "info",
          access_log: bool = True, limits: dict[str, Any] | None = None) -> None:  # fmt: skip
    """Serve ``app`` (an import string; by default the ROAR API) until SIGINT/SIGTERM.

    ``limits`` are more uvicorn options, e.g. :func:`roar.api.protocol.uvicorn_options`. Raises OSError when
    the address is taken.
    """
    options: dict[str, Any] = {"app": app, "factory": factory, "log_level": log_level, "access_log": access_log,
                               **(limits or {})}  # fmt: skip
    if workers == 1 or not balanced_workers_supported():
        uvicorn.run(host=host, port=port, workers=workers, **options)
        return
    if port == 0:
        raise ValueError("several workers need a fixed port (each binds it), not port 0")
    # fail fast when anything listens there already: a plain bind fails even against a SO_REUSEPORT
    # group, where a bind with SO_REUSEPORT would silently join it
    listener(host, port, reuse_port=False).close()
    spawn = multiprocessing.get_context("spawn")
    shutdown.install()  # already there under the `roar` entry point; not when called from a script
    processes: list[BaseProcess] = []

    def kill_all() -> None:
        for process in processes:
            if process.is_alive():
                process.kill()

    shutdown.on_force(kill_all)

    def start(index: int) -> BaseProcess:
        """A worker process that never receives SIGINT: a terminal's Ctrl-C reaches the whole group, and the
        parent alone decides (it terminates the workers, which finish their requests); a worker would otherwise
        die with a KeyboardInterrupt traceback, even while still importing.

        The child inherits an ignored SIGINT (a disposition SIG_IGN survives exec) until :func:`_worker`
        blocks it for good (uvicorn installs its own handler). Meanwhile the parent *blocks* SIGINT too: a
        Ctrl-C that came while the parent only ignored it was lost, and the API served on (1 start in 12
        hung so); blocked, it waits and reaches the parent's handler once the child is started."""
        process = spawn.Process(target=_worker, args=(host, port, options, os.getpid()), name=f"roar-api-{index}")
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            process.start()
        finally:
            signal.signal(signal.SIGINT, handler)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        return process

    # the first spawn would start multiprocessing's resource tracker, which unblocks SIGINT on its way out
    resource_tracker.ensure_running()
    processes += [start(i) for i in range(workers)]
    stopping = shutdown.requested
    try:
        while not stopping.is_set():
            wait([p.sentinel for p in processes], timeout=0.5)
            for i, process in enumerate(processes):
                if not process.is_alive() and not stopping.is_set():
                    log.warning("API worker %s exited with %s; starting another", process.name, process.exitcode)
                    time.sleep(0.5)  # a worker that cannot start must not spin
                    processes[i] = start(i)
    finally:
        for process in processes:
            if process.is_alive():
                process.terminate()  # SIGTERM: uvicorn finishes the requests in flight
        for process in processes:
            process.join(timeout=10)
            if process.is_alive():
                process.kill()
