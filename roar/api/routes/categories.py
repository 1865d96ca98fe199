"""The object taxonomy: an object's categories (and those above them), and is-a facts written by clients."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool
from pydantic import BeforeValidator
from starlette.requests import Request

from roar.api.deps import Limit, Offset, ReadConn, SettingsDep, WriteKey, page_size
from roar.api.schemas import CategoryFacts, CategoryOf, Written, valid_text
from roar.db import catalog, categories

router = APIRouter(tags=["taxonomy"])


@router.get("/objects/{name}/categories", response_model=list[CategoryOf],
            responses={404: {"description": "Unknown object"}})  # fmt: skip
async def object_categories(conn: ReadConn, settings: SettingsDep, name: Annotated[str, BeforeValidator(valid_text)],
                            limit: Limit = 1000, offset: Offset = 0) -> list[CategoryOf]:  # fmt: skip
    """Every category of the object, nearest first (roar.object_category_closure): a courgette is a zucchini, a
    squash, a vegetable, produce, food ... The learners take them as side features. Paged like every list
    (``limit`` at most the configured api_page_limit): an object can be put in thousands of categories."""
    if await catalog.unknown_names(conn, "object", [name]):
        raise HTTPException(404, f"unknown object '{name}'")
    rows = await categories.categories_of_async(conn, name, page_size(limit, settings), offset)
    return [CategoryOf(**row) for row in rows]


@router.post("/categories", response_model=Written, status_code=201, dependencies=[WriteKey],
             responses={401: {"description": "No API key"}, 403: {"description": "Invalid API key"}})  # fmt: skip
async def add_categories(facts: CategoryFacts, request: Request) -> Written:
    """Object is-a category facts, in one transaction (new objects are registered); the relation tables learn
    again, with the categories as side features."""
    pool = request.app.state.write_pool

    def write() -> int:
        with pool.connection() as conn:
            return categories.add_facts(conn, [(f.object, f.category, f.source, f.confidence) for f in facts.facts])

    try:
        written = await run_in_threadpool(write)
    except categories.FactRefused as exc:  # the database's rules (blank names, an object its own category)
        raise HTTPException(422, str(exc)) from exc
    return Written(written={"object_category": written})
