"""Ranking stand-ins for a missing object: which candidate has all the affordances the plan needs?

For each candidate and each required (action, role), ROAR's consolidated
answer (``roar.affordance``) gives p_true: an observation's value when there
is one, else the learner's calibrated probability. A candidate's score is the
probability that every requirement holds, treating them as independent
(the product). Unknown cells count as p = 0: ROAR does not guess beyond what
the learner predicted. Ties are broken by the number of requirements backed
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
