"""The learner's side: active-learning suggestions and model runs."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query

from roar.api.deps import ReadConn
from roar.api.schemas import ModelRun, Suggestion
from roar.db import catalog

router = APIRouter(tags=["learning"])
Table = Annotated[str | None, Query(max_length=200, description="e.g. roar.interaction; omitted: every table.")]


UNKNOWN_TABLE: dict[int | str, dict[str, Any]] = {404: {"description": "ROAR does not learn that table"}}


@router.get("/suggestions", response_model=list[Suggestion], responses=UNKNOWN_TABLE)
async def suggestions(conn: ReadConn, table: Table = None, n: Annotated[int, Query(ge=1, le=1000)] = 10) -> list:
    """The untried cells the latest run is least sure about: what a robot should try next."""
    return await catalog.suggestions(conn, await _learned(conn, table), n)


@router.get("/models", response_model=list[ModelRun], responses=UNKNOWN_TABLE)
async def models(conn: ReadConn, table: Table = None, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> list:
    """Learner runs, newest first, with what they trained on, predicted, and how well."""
    return await catalog.model_runs(conn, await _learned(conn, table), limit)


async def _learned(conn, table: str | None) -> str | None:
    """The table's qualified name (roar.* when unqualified); 404 when ROAR does not learn it."""
    if table is None:
        return None
    name = table if "." in table else f"roar.{table}"
    if not await catalog.learns(conn, name):
        raise HTTPException(404, f"ROAR does not learn {name} (GET /v1/health lists the tables it does)")
    return name
