"""Request dependencies: pooled client connections (the primary's, or a read's), the settings, API-key checks."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Query, Request, Response, Security
from fastapi.security import APIKeyHeader

from roar.db import apikeys, replication
from roar.db.catalog import DictConnection
from roar.settings import Settings

api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="A key from `roar apikey create`.")


Limit = Annotated[int, Query(ge=1, description="Page size (at most the configured api_page_limit).")]
MAX_OFFSET = 100_000  # a page at offset n costs n rows read (the listing walks the objects in order): bounded
Offset = Annotated[int, Query(ge=0, le=MAX_OFFSET, description=f"Rows to skip, at most {MAX_OFFSET:,}: narrow the "
                              "query (object=, action=) to reach further.")]  # fmt: skip


def statement_timeout(settings: Settings) -> str:
    """libpq ``options`` for the API's read connections: no client parameter makes a read run unbounded."""
    return f"-c statement_timeout={int(settings.api_statement_timeout * 1000)}"


def page_size(limit: int, settings: Settings) -> int:
    """``limit``, or a 422 saying the largest page there is: every paged route's one rule."""
    if limit > settings.api_page_limit:
        raise HTTPException(422, f"limit must be at most {settings.api_page_limit}")
    return limit


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_connection(request: Request) -> AsyncIterator[DictConnection]:
    """A roar_client connection from the pool (autocommit: every read sees the latest commit)."""
    async with request.app.state.pool.connection() as conn:
        yield conn


LSN_HEADER = "X-ROAR-LSN"  # writes return it; a read carrying it sees that write (docs/api.md)
READ_FROM_HEADER = "X-ROAR-Read-From"  # which server answered a read: "primary" or "standby N"


async def get_read_connection(
    request: Request,
    response: Response,
    after: Annotated[
        str | None,
        Header(
            alias=LSN_HEADER,
            description=(
                "The WAL position a write returned in its X-ROAR-LSN header: the answer then includes that write "
                "(a standby answers only once it has replayed it, else the primary does)."
            ),
        ),
    ] = None,
) -> AsyncIterator[DictConnection]:
    """A connection for a read-only endpoint: a hot standby's when ROAR_READ_URLS names a usable one, else the
    primary's (roar/api/replicas.py decides)."""
    try:
        position = None if after is None else replication.lsn_value(after.strip())
    except ValueError as exc:
        raise HTTPException(422, f"{LSN_HEADER}: {exc} (send back the header a write returned)") from exc
    async with request.app.state.reads.connection(position) as (conn, served_by):
        response.headers[READ_FROM_HEADER] = served_by
        try:
            yield conn
        except HTTPException as exc:  # a 404 from a standby is an answer too: say whose
            exc.headers = {**(exc.headers or {}), READ_FROM_HEADER: served_by}
            raise


SettingsDep = Annotated[Settings, Depends(get_settings)]
Conn = Annotated[DictConnection, Depends(get_connection)]
"""The primary: writes, API keys, and anything that must see the latest commit."""
ReadConn = Annotated[DictConnection, Depends(get_read_connection)]
"""A read that a hot standby may answer (bounded staleness; read-your-writes with X-ROAR-LSN)."""


async def _check(conn: DictConnection, key: str | None) -> None:
    if key is None:
        raise HTTPException(401, "this endpoint needs an API key in the X-API-Key header (see `roar apikey create`)")
    if not await apikeys.is_valid(conn, key):
        raise HTTPException(403, "the API key is not valid (unknown, malformed or revoked)")


async def require_write_key(conn: Conn, key: Annotated[str | None, Security(api_key_header)]) -> None:
    await _check(conn, key)


async def require_read_key(conn: Conn, key: Annotated[str | None, Security(api_key_header)]) -> None:
    """Attached to the read routers only when api_read_key_required is set, so the schema says so too."""
    await _check(conn, key)


WriteKey = Depends(require_write_key)
ReadKey = Depends(require_read_key)
