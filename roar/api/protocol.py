"""uvicorn's HTTP protocol with a deadline for request headers and a bound on open connections.

uvicorn times out an idle keep-alive connection (``timeout_keep_alive``) and
the API times out a slow body (``roar.api.app.BodyLimit``), but nothing
timed out a request whose line and headers never finished: 2,000 sockets
that sent a request line and one header were all still open 120 s later
(issue 23), each holding a file descriptor and memory, and nothing bounded
how many there were. This protocol

* closes a connection whose request line and headers have not all arrived
  within ``header_timeout`` seconds -- counted from the connection's start,
  and for a keep-alive connection from the first byte of each next request
  -- with a 408 (``Connection: close``);
* answers 503 and closes a new connection while ``max_connections`` are open
  in this process.

Both work below the ASGI application, where headers are still being read.
The class is uvicorn's own (httptools' when it is installed, as uvicorn's
``auto`` picks, else h11's) with these two checks added; both parsers build
a new request cycle exactly when a request's headers are complete, which is
what the deadline watches.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
from typing import Any

from roar.settings import Settings

try:
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol as _Base
except ImportError:  # pragma: no cover - httptools is in the lock; uvicorn falls back to h11 the same way
    from uvicorn.protocols.http.h11_impl import H11Protocol as _Base  # type: ignore[assignment]

log = logging.getLogger("roar.api")


def _answer(status: int, reason: str, detail: str) -> bytes:
    body = json.dumps({"detail": detail}).encode()
    head = (f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\ncontent-length: {len(body)}\r\n"
            "connection: close\r\n\r\n")  # fmt: skip
    return head.encode() + body


class GuardedHTTPProtocol(_Base):
    """uvicorn's HTTP/1.1 protocol, closing slow-header connections and refusing connections over a bound."""

    def __init__(self, *args: Any, header_timeout: float, max_connections: int, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.header_timeout, self.max_connections = header_timeout, max_connections
        self._header_deadline: asyncio.TimerHandle | None = None
        self._cycle_when_armed: object = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.max_connections:
            log.warning("refused a connection: %d are open (ROAR_API_MAX_CONNECTIONS)", self.max_connections)
            transport.write(_answer(503, "Service Unavailable", f"more than {self.max_connections} connections are "
                                    "open; try again shortly"))  # fmt: skip
            transport.close()
            return
        self._arm()

    def data_received(self, data: bytes) -> None:
        if self._header_deadline is None and (self.cycle is None or self.cycle.response_complete):
            self._arm()  # the first bytes of a keep-alive connection's next request
        super().data_received(data)
        if self._header_deadline is not None and self.cycle is not self._cycle_when_armed:
            self._disarm()  # the parser has built the request's cycle: its headers are complete

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm(self) -> None:
        self._cycle_when_armed = self.cycle
        self._header_deadline = self.loop.call_later(self.header_timeout, self._headers_too_slow)

    def _disarm(self) -> None:
        if self._header_deadline is not None:
            self._header_deadline.cancel()
            self._header_deadline = None

    def _headers_too_slow(self) -> None:
        self._header_deadline = None
        if not self.transport.is_closing():
            self.transport.write(_answer(408, "Request Timeout", f"the request's line and headers did not arrive "
                                         f"within {self.header_timeout:g} s"))  # fmt: skip
            self.transport.close()


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """The uvicorn options that bound connections: this protocol with its limits, and the keep-alive timeout.

    A ``functools.partial`` of a module-level class: picklable, so ``roar api --workers N`` hands it to the
    worker processes it spawns.
    """
    protocol = functools.partial(GuardedHTTPProtocol, header_timeout=settings.api_header_timeout,
                                 max_connections=settings.api_max_connections)  # fmt: skip
    return {"http": protocol, "timeout_keep_alive": settings.api_keep_alive_timeout}
