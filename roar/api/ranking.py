"""Ranking stand-ins for a missing object: which candidate has all the affordances the plan needs?

For each candidate and each required (action, role), ROAR's consolidated
answer (``roar.affordance``) gives p_true: an observation's value when there
is one, else the learner's calibrated probability. A candidate's score is the
probability that every requirement holds, treating them as independent
(the product). Unknown cells count as p = 0: ROAR does not guess beyond what
the learner predicted. Ties are broken by the number of requirements backed
by observations (observed beats predicted), then by similarity to the missing
object: agreement on the cells observed for the missing object.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

Cell = tuple[str, str | None]  # (action, role)


@dataclass
class Candidate:
    object: str
    probability: float
    similarity: float
    observed: int
    evidence: list[dict[str, Any]] = field(default_factory=list)


def evidence_for(cell: Cell, row: Mapping[str, Any] | None) -> dict[str, Any]:
    action, role = cell
    if row is None or row.get("p_true") is None:
        return {"action": action, "role": role, "p_true": 0.0, "provenance": "missing", "source": None,
                "model_run": None, "confidence": None}  # fmt: skip
    return {
        "action": action,
        "role": role,
        "p_true": float(row["p_true"]),
        "provenance": row["provenance"],
        "source": row["source"],
        "model_run": row["model_run"],
        "confidence": None if row["confidence"] is None else float(row["confidence"]),
    }


def similarity(profile: Mapping[Cell, float], other: Mapping[Cell, float]) -> float:
    """Mean agreement 1 − |p − q| over the missing object's observed cells (0.5 for an unknown cell)."""
    if not profile:
        return 0.0
    return sum(1.0 - abs(p - other.get(cell, 0.5)) for cell, p in profile.items()) / len(profile)


def rank(
    required: Sequence[Cell],
    cells: Mapping[str, Mapping[Cell, Mapping[str, Any]]],
    candidates: Sequence[str],
    missing_profile: Mapping[Cell, float],
    min_confidence: float,
) -> tuple[list[Candidate], list[Candidate]]:
    """(qualified candidates best first, the rest best first)."""
    scored = []
    for name in candidates:
        own = cells.get(name, {})
        evidence = [evidence_for(cell, own.get(cell)) for cell in required]
        probability = 1.0
        for item in evidence:
            probability *= item["p_true"]
        profile = {cell: float(r["p_true"]) for cell, r in own.items() if r.get("p_true") is not None}
        scored.append(
            Candidate(
                object=name,
                probability=probability,
                similarity=similarity(missing_profile, profile),
                observed=sum(item["provenance"] == "observed" for item in evidence),
                evidence=evidence,
            )
        )
    scored.sort(key=lambda c: (-c.probability, -c.observed, -c.similarity, c.object))
    qualified = [c for c in scored if c.probability >= min_confidence and c.probability > 0]
    return qualified, [c for c in scored if c not in qualified]


def reason(required: Sequence[Cell], rest: Sequence[Candidate], min_confidence: float) -> str:
    wanted = ", ".join(f"{a}/{r or 'null'}" for a, r in required)
    if not rest:
        return "there are no candidate objects to consider"
    best = rest[0]
    lacking = [f"{e['action']}/{e['role'] or 'null'} ({e['provenance']}, p={e['p_true']:.2f})" for e in best.evidence
               if e["p_true"] < 0.5]  # fmt: skip
    return (
        f"no candidate affords all of {wanted} with probability ≥ {min_confidence:g}; "
        f"closest: {best.object} (p={best.probability:.2f}" + (f"; lacking {', '.join(lacking)})" if lacking else ")")
    )
