"""POST /v1/replacements: which present object can stand in for the missing one?"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import JSONResponse

from roar import ranking
from roar.api.knowledge_cache import KnowledgeCache
from roar.api.schemas import ReplacementAnswer, ReplacementQuery

router = APIRouter(tags=["replacement"])


@router.post("/replacements", response_model=ReplacementAnswer, responses={404: {"description": "Unknown name"}})
async def replacements(query: ReplacementQuery, request: Request) -> JSONResponse:
    """Rank candidates by the probability that they afford every required (action, role).

    ``required`` omitted: the missing object's own observed affordances. For a
    missing tool, ask for its role: ``{"missing": "knife", "required":
    [{"action": "cut", "role": "with"}]}``. Observations beat predictions;
    ties go to the candidate most similar to the missing object.
    """
    cache: KnowledgeCache = request.app.state.knowledge
    await cache.sync()
    asked = ranking.Query(
        missing=query.missing,
        required=None if query.required is None else [(r.action, r.role) for r in query.required],
        candidates=query.candidates,
        min_confidence=query.min_confidence,
    )
    try:
        resolved = ranking.resolve(asked, await cache.clean(ranking.spellings(asked)), await cache.known_objects())
        knowledge = await cache.knowledge_of(ranking.to_load(resolved))
        roles = {} if resolved.required is None else await cache.action_roles()
        # the document is built by roar.ranking alone: validating the response model again would cost more than
        # the ranking itself
        return JSONResponse(ranking.answer(resolved, knowledge, roles))
    except ranking.QueryError as exc:
        raise HTTPException(exc.status, str(exc)) from exc
