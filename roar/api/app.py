"""The FastAPI application: connection pool, routers, limits and error mapping.

The API connects as ``roar_client`` only, so even a bug here cannot write a
prediction or touch the learner's tables: PostgreSQL's grants and triggers
enforce it. Database outages become 503 with a short message, never a stack
trace; bodies larger than ``api_max_body_bytes`` are refused with 413 before
they are parsed.
"""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import psycopg
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from psycopg.rows import dict_row
from psycopg_pool import AsyncConnectionPool, ConnectionPool, PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from roar.api.deps import ReadKey, statement_timeout
from roar.api.knowledge_cache import KnowledgeCache, SharedCheck
from roar.api.replicas import ReadRouter
from roar.api.routes import categories, health, learning, objects, observations, replacements
from roar.api.validation import json_safe, rejection
from roar.db import catalog
from roar.db.connect import DatabaseUnavailable, role_url
from roar.settings import Settings

log = logging.getLogger("roar.api")


class BodyLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes, by Content-Length or by what actually arrives.

    The body is read here, up to the limit, before the application sees it:
    a chunked upload without Content-Length is refused as soon as it passes
    the limit, instead of surfacing as the application's "error parsing the
    body" (400) from an exception raised while it was reading.
    """

    def __init__(self, app, limit: int, timeout: float) -> None:
        self.app, self.limit, self.timeout = app, limit, timeout

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            return await self._refuse(send)
        chunks, size = [], 0
        deadline = asyncio.get_running_loop().time() + self.timeout
        while True:
            try:
                message = await asyncio.wait_for(receive(), deadline - asyncio.get_running_loop().time())
            except TimeoutError:
                return await self._refuse(send, 408, f"the request body did not arrive within {self.timeout:g} s")
            if message["type"] != "http.request":  # the client went away
                return None
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > self.limit:
                return await self._refuse(send)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        delivered = False

        async def replay():
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: wait for the disconnect, as the server would

        await self.app(scope, replay, send)

    async def _refuse(self, send, status: int = 413, detail: str | None = None) -> None:
        detail = detail or f"request body larger than {self.limit} bytes"
        response = JSONResponse({"detail": detail}, status_code=status)
        await send({"type": "http.response.start", "status": status, "headers": response.raw_headers})
        await send({"type": "http.response.body", "body": response.body})


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        url = role_url(settings, "client")
        # check: a connection is tested as it leaves the pool, so after a database restart each stale one is
        # replaced instead of failing a request with a 503 (measured: one round trip, ~0.1 ms)
        pool = AsyncConnectionPool(
            url,
            connection_class=catalog.DictConnection,
            min_size=1,
            max_size=settings.api_pool_size,
            kwargs={"autocommit": True, "row_factory": dict_row, "prepare_threshold": 1,
                    "options": statement_timeout(settings)},
            timeout=5.0,
            open=False,
            check=AsyncConnectionPool.check_connection,
        )
        # bulk writes reuse the (synchronous) importer, in a worker thread, on a small pool of their own
        write_pool = ConnectionPool(url, min_size=0, max_size=2, timeout=5.0, open=False,
                                    check=ConnectionPool.check_connection)  # fmt: skip
        await pool.open(wait=False)  # a database that is down now gives 503s, not a dead server
        write_pool.open(wait=False)
        app.state.pool, app.state.write_pool = pool, write_pool
        app.state.knowledge = KnowledgeCache(pool)  # version checks and loads on the primary (docs/api.md)
        app.state.reads = ReadRouter(pool, settings)  # read-only endpoints: standbys of ROAR_READ_URLS, or pool
        await app.state.reads.open()

        async def read_health():
            async with pool.connection() as conn:
                return await catalog.health(conn)

        app.state.health = SharedCheck(read_health)
        try:
            yield
        finally:
            await app.state.reads.close()
            await pool.close()
            write_pool.close()

    app = FastAPI(
        title="ROAR",
        version="1",
        summary="Repository of objects & attributes with roles: a database that learns what objects afford.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    reads = [ReadKey] if settings.api_read_key_required else []
    app.include_router(health.router, prefix="/v1")
    app.include_router(observations.router, prefix="/v1")
    app.include_router(categories.router, prefix="/v1", dependencies=reads)
    for router in (objects.router, replacements.router, learning.router):
        app.include_router(router, prefix="/v1", dependencies=reads)

    _answer_errors(app)
    app.add_middleware(BodyLimit, limit=settings.api_max_body_bytes, timeout=settings.api_body_timeout)
    return app


def _operator_hint(settings: Settings) -> str:
    """For the log (the operator reads it, not the client): a stopped embedded server says how to start it."""
    if not settings.embedded:
        return ""
    from roar.db import embedded

    return "" if embedded.status(settings).running else "; the embedded PostgreSQL is not running: `roar db start`"


def _answer_errors(app: FastAPI) -> None:
    """Every failure a client can cause or meet is an answer with a status, never a 500 with a traceback."""

    @app.exception_handler(psycopg.errors.QueryCanceled)
    async def too_long(request: Request, exc: Exception) -> JSONResponse:  # before OperationalError, its base
        limit = request.app.state.settings.api_statement_timeout
        return JSONResponse({"detail": f"the query ran longer than {limit:g} s (ROAR_API_STATEMENT_TIMEOUT): narrow "
                                       "it, e.g. with object= or action="}, status_code=422)  # fmt: skip

    @app.exception_handler(PoolTimeout)
    @app.exception_handler(psycopg.OperationalError)
    @app.exception_handler(DatabaseUnavailable)
    async def database_down(request: Request, exc: Exception) -> JSONResponse:
        log.warning("database unavailable: %s%s", str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
                    _operator_hint(request.app.state.settings))  # fmt: skip
        return JSONResponse({"detail": "the database is unavailable; try again shortly"}, status_code=503)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        return rejection(exc.errors())

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"detail": json_safe(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(psycopg.DataError)
    async def bad_value(request: Request, exc: psycopg.DataError) -> JSONResponse:
        message = exc.diag.message_primary if exc.diag.message_primary else str(exc).splitlines()[0]
        return JSONResponse({"detail": f"invalid value: {message}"}, status_code=422)


def serving_app() -> FastAPI:
    """The app as ``roar api`` serves it, in a process of its own (uvicorn's factory).

    The ~100,000 objects of the imported modules live as long as the process; a full garbage collection
    that traverses them stalls every request in flight for tens of milliseconds. Freezing them leaves the
    collector only the objects created from here on. With the default threshold (700) the objects of 64
    requests in flight alone set off ~140 young collections a second, which promote them and lead to full
    ones (measured: 18 in 10 s, up to 220 ms); at 10,000 a loaded worker ran 10 s without a single
    collection. This is the server process's own setting, so it is made here and not by
    :func:`create_app`, which the demo and tests call inside processes of their own.
    """
    app = create_app()
    gc.collect()
    gc.freeze()
    gc.set_threshold(10_000, 20, 20)
    return app
