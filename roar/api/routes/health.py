"""GET /v1/health: is the database reachable, are migrations current, how fresh are predictions.

A health check must be the cheapest call there is: load balancers and
supervisors poll it. So concurrent checks share one query (the
:class:`~roar.api.knowledge_cache.SharedCheck` of the knowledge cache: each
caller still gets an answer read after it arrived), the query is one round
trip, and the answer is serialised directly rather than validated again.
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from roar.api.schemas import Health
from roar.db import migrate

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
async def health(request: Request) -> JSONResponse:
    """Database reachable (else 503), migrations current, and per table the observations not yet learned from."""
    state = await request.app.state.health()
    current = state["version"] == migrate.head_revision()
    return JSONResponse(
        {
            "status": "ok" if current else "degraded",
            "database": "ok",
            "migrations": "current" if current else "behind",
            "database_id": state["identity"],
            "freshness": state["freshness"],
        }
    )
