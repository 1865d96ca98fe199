"""Serving the API from inside another program (the demo, tests): uvicorn in a thread on a free port."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import uvicorn

from roar.api.app import create_app
from roar.api.protocol import uvicorn_options
from roar.settings import Settings


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@contextmanager
def serving(settings: Settings, host: str = "127.0.0.1", port: int | None = None) -> Iterator[str]:
    """Run the API until the block ends; yields its base URL."""
    port = port or free_port(host)
    options = uvicorn_options(settings)
    config = uvicorn.Config(create_app(settings), host=host, port=port, log_level="warning", **options)
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="roar-api", daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            server.should_exit = True
            raise RuntimeError("the API server did not start")
        time.sleep(0.01)
    try:
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
