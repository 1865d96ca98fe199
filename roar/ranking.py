"""Replacement as a service: which candidate has all the affordances the plan needs?

One home for the question behind ``POST /v1/replacements`` and the
planner's in-process database adapter: both call the same four steps
(:func:`spellings`, :func:`resolve`, :func:`to_load`, :func:`answer`) and do
only their own reads between them (the API from its async knowledge cache,
the planner from its connection). The steps are pure, so the rules -- which
names are refused, which candidates are unknown, what is required by
default, how candidates are ranked and why none qualified -- are defined
once, here, and tested without a server.

For each candidate and each required (action, role), ROAR's consolidated
answer (``roar.affordance``) gives p_true: an observation's value when there
is one, else the learner's calibrated probability. A candidate's score is the
probability that every requirement holds, treating them as independent
(the product). A cell ROAR has no answer for (neither observed nor predicted
yet) counts as p = 0 and is shown as "unknown": ROAR does not guess beyond
what the learner predicted. Ties are broken by the number of requirements backed
by observations (observed beats predicted), then by similarity to the missing
object: agreement on the cells observed for the missing object.

Everything a request needs per object is computed once, when the object's
rows are loaded (:meth:`ObjectKnowledge.from_rows`), so a request only looks
up its few required cells per candidate.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

Cell = tuple[str, str | None]  # (action, role)


def missing_evidence(cell: Cell) -> dict[str, Any]:
    action, role = cell
    return {"action": action, "role": role, "relation": None, "p_true": 0.0, "provenance": "missing",
            "source": None, "model_run": None, "confidence": None}  # fmt: skip


def evidence_for(row: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "action": row["action"],
        "role": row["role"],
        "relation": row["relation"],
        "p_true": float(row["p_true"]),
        "provenance": row["provenance"],
        "source": row["source"],
        "model_run": row["model_run"],
        "confidence": None if row["confidence"] is None else float(row["confidence"]),
    }


@dataclass(frozen=True)
class ObjectKnowledge:
    """One object's answered affordance cells, ready for ranking (never mutated once built)."""

    evidence: Mapping[Cell, dict[str, Any]]  # the evidence item a response shows for each known cell
    p_true: Mapping[Cell, float]  # every known cell
    observed: Mapping[Cell, float]  # the observed cells: the profile a stand-in should agree with
    affords: tuple[Cell, ...]  # the observed cells whose answer is "yes": what a stand-in must afford by default

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping[str, Any]]) -> ObjectKnowledge:
        """Rows of ``roar.affordance`` for one object (p_true not NULL)."""
        evidence = {(row["action"], row["role"]): evidence_for(row) for row in rows}
        p_true = {cell: item["p_true"] for cell, item in evidence.items()}
        observed = {cell: item["p_true"] for cell, item in evidence.items() if item["provenance"] == "observed"}
        # what is known of the object, not what the learner guesses: a guess required of every stand-in would
        # let one doubtful prediction rule out the candidate the plan needs
        affords = tuple(cell for cell, item in evidence.items() if item["relation"] and cell in observed)
        return cls(evidence=evidence, p_true=p_true, observed=observed, affords=affords)


NOTHING_KNOWN = ObjectKnowledge(evidence={}, p_true={}, observed={}, affords=())


@dataclass
class Candidate:
    object: str
    probability: float
    similarity: float
    observed: int
    evidence: list[dict[str, Any]] = field(default_factory=list)


def similarity(profile: Mapping[Cell, float], other: Mapping[Cell, float]) -> float:
    """Mean agreement 1 − |p − q| over the missing object's observed cells (0.5 for an unknown cell)."""
    if not profile:
        return 0.0
    return sum(1.0 - abs(p - other.get(cell, 0.5)) for cell, p in profile.items()) / len(profile)


def rank(
    required: Sequence[Cell],
    knowledge: Mapping[str, ObjectKnowledge],
    candidates: Sequence[str],
    missing_profile: Mapping[Cell, float],
    min_confidence: float,
) -> tuple[list[Candidate], list[Candidate]]:
    """(qualified candidates best first, the rest best first)."""
    absent = [missing_evidence(cell) for cell in required]
    scored = []
    for name in candidates:
        known = knowledge.get(name, NOTHING_KNOWN)
        evidence = [known.evidence.get(cell, blank) for cell, blank in zip(required, absent, strict=True)]
        probability = 1.0
        observed = 0
        for item in evidence:
            probability *= item["p_true"]
            observed += item["provenance"] == "observed"
        scored.append(Candidate(name, probability, similarity(missing_profile, known.p_true), observed, evidence))
    scored.sort(key=lambda c: (-c.probability, -c.observed, -c.similarity, c.object))
    # sorted by probability first, so the qualified ones are a prefix
    cut = next((i for i, c in enumerate(scored) if not (c.probability >= min_confidence and c.probability > 0)),
               len(scored))  # fmt: skip
    return scored[:cut], scored[cut:]


def _lacking(item: Mapping[str, Any]) -> str:
    cell = f"{item['action']}/{item['role'] or 'null'}"
    if item["provenance"] == "missing":
        return f"{cell} (unknown: no observation and no prediction yet)"
    return f"{cell} ({item['provenance']}, p={item['p_true']:.2f})"


def reason(required: Sequence[Cell], rest: Sequence[Candidate], min_confidence: float) -> str:
    """Why no candidate qualified, naming the closest one and what it lacks."""
    wanted = ", ".join(f"{a}/{r or 'null'}" for a, r in required)
    if not rest:
        return "there are no candidate objects to consider"
    best = rest[0]
    lacking = [_lacking(e) for e in best.evidence if e["p_true"] < 0.5]
    bar = "with a probability above 0" if min_confidence <= 0 else f"with probability ≥ {min_confidence:g}"
    closest = "unknown" if best.probability == 0 and all(e["provenance"] == "missing" for e in best.evidence) else (
        f"p={best.probability:.2f}")  # fmt: skip
    return f"no candidate affords all of {wanted} {bar}; closest: {best.object} ({closest}" + (
        f"; lacking {', '.join(lacking)})" if lacking else ")"
    )


def unanswered(rest: Sequence[Candidate]) -> int:
    """How many required cells of the closest candidate have no answer yet (the learner has not filled them)."""
    return sum(e["provenance"] == "missing" for e in rest[0].evidence) if rest else 0


# ------------------------------------------------------------------ the service's steps
class QueryError(ValueError):
    """A replacement query ROAR refuses; ``status`` is its HTTP status (the planner raises its own error)."""

    status = 422


class UnknownName(QueryError):
    status = 404


@dataclass(frozen=True)
class Query:
    """A replacement question as its caller spelled it: names are cleaned by the database's rule first."""

    missing: str
    required: Sequence[Cell] | None = None  # None: the missing object's own observed affordances
    candidates: Sequence[str] | None = None  # None: every known object
    min_confidence: float = 0.5


@dataclass(frozen=True)
class Resolved:
    """A query with cleaned names, its candidates split into known and unknown, and the objects to load."""

    query: Query
    missing: str
    missing_known: bool
    required: list[Cell] | None
    candidates: list[str]
    unknown: list[str]


def spellings(query: Query) -> list[str]:
    """Every name of the query, as spelled: what the caller cleans (``roar.clean_name``) before :func:`resolve`."""
    asked = [n for cell in query.required or () for n in cell if n]
    return [query.missing, *(query.candidates or ()), *asked]


def resolve(query: Query, clean: Mapping[str, str | None], known: set[str]) -> Resolved:
    """Cleaned names, known and unknown candidates; QueryError for a blank name or an unknown missing object."""

    def name(spelling: str) -> str:
        cleaned = clean[spelling]
        if cleaned is None:  # the schema checks shapes; what counts as blank is the database's rule alone
            raise QueryError(f"{spelling!r} is not a name: it is blank once cleaned")
        return cleaned

    missing = name(query.missing)
    if query.required is None and missing not in known:
        raise UnknownName(f"unknown object '{missing}'")
    required = None
    if query.required is not None:
        required = list(dict.fromkeys((name(a), name(r) if r else None) for a, r in query.required))
    if query.candidates is None:
        names, unknown = sorted(known - {missing}), []
    else:
        cleaned = [n for n in dict.fromkeys(clean[c] for c in query.candidates) if n is not None and n != missing]
        unknown = [n for n in cleaned if n not in known]
        names = [n for n in cleaned if n in known]
    return Resolved(query, missing, missing in known, required, names, unknown)


def to_load(resolved: Resolved) -> list[str]:
    """The objects whose knowledge :func:`answer` needs (the missing one's profile, then the candidates)."""
    return [resolved.missing, *resolved.candidates] if resolved.missing_known else list(resolved.candidates)


def check_roles(roles: Mapping[str, Sequence[str]], required: Sequence[Cell]) -> None:
    """Every required action exists and has the role asked for (QueryError / UnknownName otherwise)."""
    for action, role in required:
        if action not in roles:
            raise UnknownName(f"unknown action '{action}'")
        if role is not None and role not in roles[action]:
            declared = ", ".join(roles[action]) or "none"
            raise QueryError(f"action '{action}' has no role '{role}' (declared: {declared})")


def answer(
    resolved: Resolved, knowledge: Mapping[str, ObjectKnowledge], roles: Mapping[str, Sequence[str]]
) -> dict[str, Any]:
    """The ReplacementAnswer document (``POST /v1/replacements``'s body) for a resolved query."""
    knowledge = dict(knowledge)
    own = knowledge.pop(resolved.missing, NOTHING_KNOWN)
    if resolved.required is None:
        required = list(own.affords)
        if not required:
            reason_ = f"ROAR knows no affordance of '{resolved.missing}'; pass 'required'"
            return _document(resolved, [], [], reason_, 0)
    else:
        required = resolved.required
        check_roles(roles, required)
    min_confidence = resolved.query.min_confidence
    qualified, rest = rank(required, knowledge, resolved.candidates, own.observed, min_confidence)
    found = [
        {"object": c.object, "probability": c.probability, "similarity": c.similarity, "evidence": c.evidence}
        for c in qualified
    ]
    why = None if qualified else reason(required, rest, min_confidence)
    return _document(resolved, required, found, why, 0 if qualified else unanswered(rest))


def _document(resolved: Resolved, required: Sequence[Cell], found: list[dict], why: str | None,
              unanswered_cells: int) -> dict[str, Any]:  # fmt: skip
    return {
        "missing": resolved.missing,
        "required": [{"action": action, "role": role} for action, role in required],
        "replacements": found,
        "reason": why,
        "unknown_candidates": resolved.unknown,
        "unanswered_cells": unanswered_cells,
    }
