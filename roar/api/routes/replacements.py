"""POST /v1/replacements: which present object can stand in for the missing one?"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import JSONResponse

from roar.api import ranking
from roar.api.knowledge_cache import KnowledgeCache
from roar.api.ranking import NOTHING_KNOWN, Cell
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
    known = await cache.known_objects()
    asked = [(r.action, r.role) for r in query.required or ()]
    spelled = [query.missing, *(query.candidates or ()), *(n for cell in asked for n in cell if n)]
    clean = await cache.clean(spelled)

    def name(spelling: str) -> str:
        cleaned = clean[spelling]
        if cleaned is None:  # the schema checks shapes; what counts as blank is the database's rule alone
            raise HTTPException(422, f"{spelling!r} is not a name: it is blank once cleaned")
        return cleaned

    missing = name(query.missing)
    if query.required is None and missing not in known:
        raise HTTPException(404, f"unknown object '{missing}'")
    if query.candidates is None:
        names, unknown = sorted(known - {missing}), []
    else:
        names = [n for n in dict.fromkeys(clean[c] for c in query.candidates) if n is not None and n != missing]
        unknown = [n for n in names if n not in known]
        names = [n for n in names if n in known]
    knowledge = await cache.knowledge_of([missing, *names] if missing in known else names)
    own = knowledge.pop(missing, NOTHING_KNOWN)
    if query.required is None:
        required = list(own.affords)
        if not required:
            return _answer(missing, [], [], f"ROAR knows no affordance of '{missing}'; pass 'required'", unknown)
    else:
        required = list(dict.fromkeys((name(r.action), name(r.role) if r.role else None) for r in query.required))
        _check_roles(await cache.action_roles(), required)
    qualified, rest = ranking.rank(required, knowledge, names, own.observed, query.min_confidence)
    found = [
        {"object": c.object, "probability": c.probability, "similarity": c.similarity, "evidence": c.evidence}
        for c in qualified
    ]
    reason = None if qualified else ranking.reason(required, rest, query.min_confidence)
    return _answer(missing, required, found, reason, unknown)


def _answer(missing: str, required: list[Cell], replacements: list[dict], reason: str | None,
            unknown: list[str]) -> JSONResponse:  # fmt: skip
    """The ReplacementAnswer document, serialised directly: every part of it was built by this module.

    Validating the response model again would cost more than the ranking itself.
    """
    return JSONResponse(
        {
            "missing": missing,
            "required": [{"action": action, "role": role} for action, role in required],
            "replacements": replacements,
            "reason": reason,
            "unknown_candidates": unknown,
        }
    )


def _check_roles(roles: dict[str, list[str]], required: list[tuple[str, str | None]]) -> None:
    for action, role in required:
        if action not in roles:
            raise HTTPException(404, f"unknown action '{action}'")
        if role is not None and role not in roles[action]:
            declared = ", ".join(roles[action]) or "none"
            raise HTTPException(422, f"action '{action}' has no role '{role}' (declared: {declared})")
