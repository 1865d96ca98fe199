"""Affordance facts from ROAR: which planning predicates are ROAR cells, and which facts ROAR makes known.

Which predicates are affordances is data in ROAR (``roar.predicate``: cutWith
= (cut, with)), not code. An observed cell is a fact either way (K(cutWith(knife))
or K(!cutWith(knife))); a predicted one only when its calibrated probability is
beyond the threshold (p > t makes it known true, p < 1 − t known false); in
between, and where ROAR knows nothing, the fact is unknown -- a coin-flip
prediction never becomes knowledge the planner acts on. ROAR is reached
through the :class:`~roar.planning.ports.Knowledge` port.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from roar.planning.model import Domain, Literal, Problem
from roar.planning.ports import Cell, Knowledge


def affordance_predicates(domain: Domain, cells: Mapping[str, Cell]) -> dict[str, Cell]:
    """The domain's predicates that stand for ROAR cells (by the domain's own spelling)."""
    used = {lit.predicate for action in domain.actions for lit in action.preconds}
    return {p: cells[p.lower()] for p in sorted(used) if p.lower() in cells}


def facts_from_roar(
    knowledge: Knowledge, domain: Domain, objects: Iterable[str], threshold: float
) -> dict[Literal, float]:
    """Known affordance facts of ``objects`` with the probability that each holds (1 when observed as such)."""
    predicates = affordance_predicates(domain, knowledge.cells())
    objects = list(dict.fromkeys(objects))
    answers = knowledge.answers(objects, [(c.action, c.role) for c in predicates.values()])
    facts: dict[Literal, float] = {}
    for obj in objects:
        for predicate, cell in predicates.items():
            found = answers.get((obj, cell.action, cell.role))
            if found is None:
                continue
            observed = found.provenance == "observed"
            bar = 0.5 if observed else threshold
            if found.p_true > bar or (observed and found.p_true == bar):
                facts[Literal(predicate, (obj,), True)] = 1.0 if observed else found.p_true
            elif found.p_true < 1 - bar:
                facts[Literal(predicate, (obj,), False)] = 1.0 if observed else 1.0 - found.p_true
    return facts


def with_roar_facts(
    problem: Problem, domain: Domain, facts: Mapping[Literal, float], cells: Mapping[str, Cell]
) -> Problem:
    """The problem with its own affordance facts replaced by ROAR's, each with its probability."""
    predicates = {p.lower() for p in affordance_predicates(domain, cells)}
    kept = [lit for lit in problem.init if lit.predicate.lower() not in predicates]
    return problem.with_init([*kept, *facts], {lit: p for lit, p in facts.items() if p < 1.0})


def roar_facts(knowledge: Knowledge, domain: Domain, threshold: float) -> Callable[[Problem], Problem]:
    """A function giving any task of this domain ROAR's affordance facts for its objects (what the monitor needs)."""
    cells = knowledge.cells()

    def facts_for(task: Problem) -> Problem:
        found = facts_from_roar(knowledge, domain, task.objects, threshold)
        return with_roar_facts(task, domain, found, cells)

    return facts_for
