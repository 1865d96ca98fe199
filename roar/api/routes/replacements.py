"""POST /v1/replacements: which present object can stand in for the missing one?"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request

from roar.api import ranking
from roar.api.deps import Conn
from roar.api.knowledge_cache import KnowledgeCache
from roar.api.schemas import Replacement, ReplacementAnswer, ReplacementQuery, Requirement
from roar.db.sqltext import norm

router = APIRouter(tags=["replacement"])


@router.post("/replacements", response_model=ReplacementAnswer, responses={404: {"description": "Unknown name"}})
async def replacements(query: ReplacementQuery, conn: Conn, request: Request) -> ReplacementAnswer:
    """Rank candidates by the probability that they afford every required (action, role).

    ``required`` omitted: the missing object's own known affordances. For a
    missing tool, ask for its role: ``{"missing": "knife", "required":
    [{"action": "cut", "role": "with"}]}``. Observations beat predictions;
    ties go to the candidate most similar to the missing object.
    """
    cache: KnowledgeCache = request.app.state.knowledge
    await cache.sync(conn)
    known = await cache.known_objects(conn)
    missing = norm(query.missing)
    if query.required is None and missing not in known:
        raise HTTPException(404, f"unknown object '{missing}'")
    if query.candidates is None:
        names, unknown = sorted(known - {missing}), []
    else:
        names = list(dict.fromkeys(norm(c) for c in query.candidates if norm(c) != missing))
        unknown = [n for n in names if n not in known]
        names = [n for n in names if n in known]
    cells = await cache.cells_of(conn, [missing, *names] if missing in known else names)
    own = cells.pop(missing, {})
    if query.required is None:
        required = list(dict.fromkeys(cell for cell, row in own.items() if row["relation"]))
        if not required:
            return ReplacementAnswer(missing=missing, required=[], replacements=[],
                                     reason=f"ROAR knows no affordance of '{missing}'; pass 'required'")  # fmt: skip
    else:
        required = list(dict.fromkeys((norm(r.action), norm(r.role) if r.role else None) for r in query.required))
        _check_roles(await cache.action_roles(conn), required)
    profile = {cell: float(row["p_true"]) for cell, row in own.items() if row["provenance"] == "observed"}
    qualified, rest = ranking.rank(required, cells, names, profile, query.min_confidence)
    return ReplacementAnswer(
        missing=missing,
        required=[Requirement(action=a, role=r) for a, r in required],
        replacements=[
            Replacement(object=c.object, probability=c.probability, similarity=c.similarity, evidence=c.evidence)
            for c in qualified
        ],
        reason=None if qualified else ranking.reason(required, rest, query.min_confidence),
        unknown_candidates=unknown,
    )


def _check_roles(roles: dict[str, list[str]], required: list[tuple[str, str | None]]) -> None:
    for action, role in required:
        if action not in roles:
            raise HTTPException(404, f"unknown action '{action}'")
        if role is not None and role not in roles[action]:
            declared = ", ".join(roles[action]) or "none"
            raise HTTPException(422, f"action '{action}' has no role '{role}' (declared: {declared})")
