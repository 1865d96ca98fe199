"""GET /v1/health: is the database reachable, are migrations current, how fresh are predictions."""

from __future__ import annotations

from fastapi import APIRouter

from roar.api.deps import Conn
from roar.api.schemas import Health
from roar.db import catalog, migrate

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
async def health(conn: Conn) -> Health:
    """Database reachable (else 503), migrations current, and per table the observations not yet learned from."""
    cur = await conn.execute("SELECT version_num FROM alembic_version")
    row = await cur.fetchone()
    current = row is not None and row["version_num"] == migrate.head_revision()
    fresh = await catalog.freshness(conn)
    return Health(
        status="ok" if current else "degraded",
        database="ok",
        migrations="current" if current else "behind",
        freshness=fresh,
    )
