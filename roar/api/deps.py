"""Request dependencies: a pooled client connection, the settings, and API-key checks."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security
from fastapi.security import APIKeyHeader

from roar.db import apikeys
from roar.db.catalog import DictConnection
from roar.settings import Settings

api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="A key from `roar apikey create`.")


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_connection(request: Request) -> AsyncIterator[DictConnection]:
    """A roar_client connection from the pool (autocommit: every read sees the latest commit)."""
    async with request.app.state.pool.connection() as conn:
        yield conn


SettingsDep = Annotated[Settings, Depends(get_settings)]
Conn = Annotated[DictConnection, Depends(get_connection)]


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
