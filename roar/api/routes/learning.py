"""The learner's side: active-learning suggestions and model runs."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from roar.api.deps import Conn
from roar.api.schemas import ModelRun, Suggestion
from roar.db import catalog

router = APIRouter(tags=["learning"])
Table = Annotated[str | None, Query(max_length=200, description="e.g. roar.interaction; omitted: every table.")]


@router.get("/suggestions", response_model=list[Suggestion])
async def suggestions(conn: Conn, table: Table = None, n: Annotated[int, Query(ge=1, le=1000)] = 10) -> list:
    """The untried cells the latest run is least sure about: what a robot should try next."""
    return await catalog.suggestions(conn, _qualified(table), n)


@router.get("/models", response_model=list[ModelRun])
async def models(conn: Conn, table: Table = None, limit: Annotated[int, Query(ge=1, le=1000)] = 50) -> list:
    """Learner runs, newest first, with what they trained on, predicted, and how well."""
    return await catalog.model_runs(conn, _qualified(table), limit)


def _qualified(table: str | None) -> str | None:
    if table is None:
        return None
    return table if "." in table else f"roar.{table}"
