"""The FastAPI application: connection pool, routers, limits and error mapping.

The API connects as ``roar_client`` only, so even a bug here cannot write a
prediction or touch the learner's tables: PostgreSQL's grants and triggers
enforce it. Database outages become 503 with a short message, never a stack
trace; bodies larger than ``api_max_body_bytes`` are refused with 413 before
they are parsed.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import psycopg
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from psycopg.rows import dict_row
from psycopg_pool import AsyncConnectionPool, ConnectionPool, PoolTimeout

from roar.api.deps import ReadKey
from roar.api.knowledge_cache import KnowledgeCache
from roar.api.routes import health, learning, objects, observations, replacements
from roar.db.connect import DatabaseUnavailable, role_url
from roar.settings import Settings

log = logging.getLogger("roar.api")


class BodyLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes, by Content-Length or while it streams in."""

    def __init__(self, app, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            return await self._refuse(send)
        seen = 0
        too_big = False

        async def limited_receive():
            nonlocal seen, too_big
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    too_big = True
                    raise _TooLarge
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await self._refuse(send)

    async def _refuse(self, send) -> None:
        response = JSONResponse({"detail": f"request body larger than {self.limit} bytes"}, status_code=413)
        await send({"type": "http.response.start", "status": 413, "headers": response.raw_headers})
        await send({"type": "http.response.body", "body": response.body})


class _TooLarge(Exception):
    pass


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        url = role_url(settings, "client")
        pool = AsyncConnectionPool(
            url,
            min_size=1,
            max_size=settings.api_pool_size,
            kwargs={"autocommit": True, "row_factory": dict_row, "prepare_threshold": 1},
            timeout=5.0,
            open=False,
        )
        # bulk writes reuse the (synchronous) importer, in a worker thread, on a small pool of their own
        write_pool = ConnectionPool(url, min_size=0, max_size=2, timeout=5.0, open=False)
        await pool.open(wait=False)  # a database that is down now gives 503s, not a dead server
        write_pool.open(wait=False)
        app.state.pool, app.state.write_pool = pool, write_pool
        app.state.knowledge = KnowledgeCache(pool)
        # The ~100,000 objects of the imported modules live as long as the process; a full garbage
        # collection that traverses them stalls every request in flight for tens of milliseconds.
        # Freezing them leaves the collector only the objects created from here on. With the default
        # threshold (700) the objects of 64 requests in flight alone set off ~140 young collections a
        # second, which promote them and lead to full ones (measured: 18 in 10 s, up to 220 ms); at
        # 10,000 a loaded worker ran 10 s without a single collection.
        gc.collect()
        gc.freeze()
        gc.set_threshold(10_000, 20, 20)
        try:
            yield
        finally:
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
    for router in (objects.router, replacements.router, learning.router):
        app.include_router(router, prefix="/v1", dependencies=reads)

    @app.exception_handler(PoolTimeout)
    @app.exception_handler(psycopg.OperationalError)
    @app.exception_handler(DatabaseUnavailable)
    async def database_down(request: Request, exc: Exception) -> JSONResponse:
        log.warning("database unavailable: %s", str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        return JSONResponse({"detail": "the database is unavailable; try again shortly"}, status_code=503)

    @app.exception_handler(psycopg.DataError)
    async def bad_value(request: Request, exc: psycopg.DataError) -> JSONResponse:
        message = exc.diag.message_primary if exc.diag.message_primary else str(exc).splitlines()[0]
        return JSONResponse({"detail": f"invalid value: {message}"}, status_code=422)

    app.add_middleware(BodyLimit, limit=settings.api_max_body_bytes)
    return app
