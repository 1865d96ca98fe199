"""POST /v1/replacements: which present object can stand in for the missing one?"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from roar.api import ranking
from roar.api.deps import Conn
from roar.api.routes.objects import ensure_known
from roar.api.schemas import Replacement, ReplacementAnswer, ReplacementQuery, Requirement
from roar.db import catalog
from roar.db.sqltext import norm

router = APIRouter(tags=["replacement"])
MAX_ALL_CANDIDATES = 10_000


@router.post("/replacements", response_model=ReplacementAnswer, responses={404: {"description": "Unknown name"}})
async def replacements(query: ReplacementQuery, conn: Conn) -> ReplacementAnswer:
    """Rank candidates by the probability that they afford every required (action, role).

    ``required`` omitted: the missing object's own known affordances. For a
    missing tool, ask for its role: ``{"missing": "knife", "required":
    [{"action": "cut", "role": "with"}]}``. Observations beat predictions;
    ties go to the candidate most similar to the missing object.
    """
    missing = norm(query.missing)
    if query.required is None:
        await ensure_known(conn, "object", [missing])
        own = await catalog.known_affordances(conn, missing)
        required = list(dict.fromkeys((r["action"], r["role"]) for r in own))
        if not required:
            return ReplacementAnswer(missing=missing, required=[], replacements=[],
                                     reason=f"ROAR knows no affordance of '{missing}'; pass 'required'")  # fmt: skip
    else:
        required = list(dict.fromkeys((norm(r.action), norm(r.role) if r.role else None) for r in query.required))
        await _check_roles(conn, required)
    unknown: list[str] = []
    if query.candidates is None:
        candidates = [o for o in await catalog.all_objects(conn, MAX_ALL_CANDIDATES) if o != missing]
    else:
        names = list(dict.fromkeys(norm(c) for c in query.candidates if norm(c) != missing))
        unknown = await catalog.unknown_names(conn, "object", names)
        candidates = [n for n in names if n not in unknown]
    profile_rows = await catalog.observed_cells(conn, missing)
    profile = {(r["action"], r["role"]): float(r["p_true"]) for r in profile_rows if r["p_true"] is not None}
    cells: dict[str, dict] = {}
    for row in await catalog.affordance_cells(conn, candidates, [*required, *profile]):
        cells.setdefault(row["object"], {})[(row["action"], row["role"])] = row
    qualified, rest = ranking.rank(required, cells, candidates, profile, query.min_confidence)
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


async def _check_roles(conn, required: list[tuple[str, str | None]]) -> None:
    roles = await catalog.action_roles(conn, [a for a, _ in required])
    if unknown := [a for a, _ in required if a not in roles]:
        raise HTTPException(404, f"unknown action '{unknown[0]}'")
    for action, role in required:
        if role is not None and role not in roles[action]:
            declared = ", ".join(roles[action]) or "none"
            raise HTTPException(422, f"action '{action}' has no role '{role}' (declared: {declared})")
