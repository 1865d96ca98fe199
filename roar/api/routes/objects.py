"""Objects, affordances and interactions: what ROAR knows, each answer with its provenance."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query
from pydantic import BeforeValidator

from roar.api.deps import Limit, Offset, ReadConn, SettingsDep, page_size
from roar.api.schemas import Affordance, Interaction, ObjectDetail, ObjectPage, ObjectSummary, valid_text
from roar.db import catalog

router = APIRouter(tags=["knowledge"])

NameQuery = Annotated[str | None, BeforeValidator(valid_text), Query(min_length=1, max_length=200)]


async def ensure_known(conn, registry: str, names: list[str | None]) -> None:
    """404 naming the first unknown object or action."""
    present = [n for n in names if n is not None]
    if present and (unknown := await catalog.unknown_names(conn, registry, present)):
        raise HTTPException(404, f"unknown {registry} '{unknown[0]}'")


@router.get("/objects", response_model=ObjectPage)
async def list_objects(conn: ReadConn, settings: SettingsDep, limit: Limit = 100, offset: Offset = 0) -> ObjectPage:
    """Known objects, by name, with how many affordances and features ROAR holds for each."""
    total, rows = await catalog.list_objects(conn, page_size(limit, settings), offset)
    return ObjectPage(total=total, objects=[ObjectSummary(**row) for row in rows])


@router.get("/objects/{name}", response_model=ObjectDetail, responses={404: {"description": "Unknown object"}})
async def get_object(conn: ReadConn, name: Annotated[str, BeforeValidator(valid_text)]) -> ObjectDetail:
    """One object's features and affordances, each with value, confidence and provenance."""
    found = await catalog.object_detail(conn, name)
    if found is None:
        raise HTTPException(404, f"unknown object '{name}'")
    return ObjectDetail(**found)


@router.get("/affordances", response_model=list[Affordance])
async def list_affordances(
    conn: ReadConn,
    settings: SettingsDep,
    object: NameQuery = None,
    action: NameQuery = None,
    role: NameQuery = None,
    no_role: Annotated[bool, Query(description="only the cells without a role (cut(zucchini), not cut-with)")] = False,
    min_confidence: Annotated[float, Query(ge=0, le=1, allow_inf_nan=False)] = 0.0,
    limit: Limit = 100,
    offset: Offset = 0,
) -> list[Affordance]:
    """Which object affords which action in which role: observed, else predicted (roar.affordance).

    A role is free text, so no value of ``role`` can stand for "no role"; ``no_role=true`` asks for those cells.
    """
    if no_role and role is not None:
        raise HTTPException(422, "give role= or no_role=true, not both")
    await ensure_known(conn, "object", [object])
    await ensure_known(conn, "action", [action])
    rows = await catalog.affordances(conn, object, action, role, no_role, min_confidence, page_size(limit, settings),
                                     offset)  # fmt: skip
    return [Affordance(**r) for r in rows]


@router.get("/interactions", response_model=list[Interaction])
async def list_interactions(
    conn: ReadConn,
    settings: SettingsDep,
    action: NameQuery = None,
    object: NameQuery = None,
    other_object: NameQuery = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> list[Interaction]:
    """Effects of actions (stack: object is the one below, other_object the one released onto it)."""
    await ensure_known(conn, "action", [action])
    await ensure_known(conn, "object", [object, other_object])
    rows = await catalog.interactions(conn, action, object, other_object, page_size(limit, settings), offset)
    return [Interaction(**r) for r in rows]
