"""The plan-execution monitor of the seed's Figure 3.4: missing objects, replacement via ROAR, re-plan, execute.

Before executing, every object the plan uses is looked up in the scene. For
each missing one, the affordance predicates the plan needs of it (cucumber:
PPobj, cutObj, dropObj) are translated to ROAR cells and asked of ROAR's
replacement service (the :class:`~roar.planning.ports.Replacements` port:
``POST /v1/replacements`` in the product) with the scene's objects as
candidates; the best candidate for which the task can be re-planned replaces
it; the updated plan is executed step by step by the symbolic executor.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from roar.planning.affordances import affordance_predicates, roar_facts
from roar.planning.execute import Execution, execute
from roar.planning.model import Domain, Problem, Step
from roar.planning.ports import Cell, Knowledge, ReplacementError, Replacements
from roar.planning.search import PlanningError, ground, plan

__all__ = ["MonitorReport", "Replacement", "ReplacementError", "monitor"]


@dataclass
class Replacement:
    missing: str
    chosen: str
    probability: float
    evidence: list[dict]
    required: list[str]  # the predicates the plan needs of the missing object


@dataclass
class MonitorReport:
    original: list[Step]
    missing: list[str] = field(default_factory=list)
    replacements: list[Replacement] = field(default_factory=list)
    updated: list[Step] = field(default_factory=list)
    execution: Execution | None = None


def plan_objects(steps: Sequence[Step]) -> list[str]:
    return list(dict.fromkeys(arg for step in steps for arg in step.args))


def needed_predicates(
    domain: Domain, problem: Problem, steps: Sequence[Step], obj: str, cells: Mapping[str, Cell]
) -> dict[str, Cell]:
    """The affordance literals the plan's steps require of ``obj``, e.g. PPobj, cutObj, dropObj for the cucumber."""
    predicates = affordance_predicates(domain, cells)
    by_step = {g.step: g for g in ground(domain, problem)}
    needed: dict[str, Cell] = {}
    for step in steps:
        for literal in by_step[step].preconds:
            if literal.predicate in predicates and literal.args == (obj,) and literal.positive:
                needed.setdefault(literal.predicate, predicates[literal.predicate])
    return needed


def monitor(
    domain: Domain,
    problem: Problem,
    scene: Sequence[str],
    knowledge: Knowledge,
    replacements: Replacements,
    threshold: float = 0.9,
    min_confidence: float = 0.5,
) -> MonitorReport:
    """Plan, check the plan's objects against ``scene``, replace the missing ones through ROAR, re-plan, execute.

    Affordance facts come from ``knowledge`` (observed, or predicted beyond ``threshold``).
    """
    cells = knowledge.cells()
    facts_for = roar_facts(knowledge, domain, threshold)
    task = facts_for(problem)
    report = MonitorReport(original=plan(domain, task))
    present = set(scene)
    report.missing = [o for o in plan_objects(report.original) if o not in present]
    for missing in report.missing:
        needed = needed_predicates(domain, task, report.original, missing, cells)
        used = set(plan_objects(report.original))
        candidates = [o for o in scene if o not in used]  # objects the plan already uses keep their roles
        answer = replacements.ask(missing, list(needed.values()), candidates, min_confidence)
        if not answer["replacements"]:
            raise ReplacementError(
                f"nothing in the scene can replace {missing}: {answer.get('reason')} (asked about "
                f"{_listed(candidates)} for {', '.join(needed)} with probability ≥ {min_confidence}; "
                "lower --min-confidence, or add observations)"
            )
        for candidate in answer["replacements"]:
            trial = facts_for(problem.renamed(missing, candidate["object"]))
            try:
                plan(domain, trial)
            except PlanningError:
                continue  # has the affordances but the task still fails with it: try the next
            problem = problem.renamed(missing, candidate["object"])
            report.replacements.append(
                Replacement(missing, candidate["object"], candidate["probability"], candidate["evidence"], list(needed))
            )
            break
        else:
            tried = [c["object"] for c in answer["replacements"]]
            raise ReplacementError(
                f"no candidate for {missing} lets the task be planned again: {_listed(tried)} afford "
                f"{', '.join(needed)} but the plan still fails with each (a predicted fact needs p > {threshold} "
                "to count; see --threshold)"
            )
    task = facts_for(problem)
    report.updated = plan(domain, task) if report.replacements else report.original
    report.execution = execute(domain, task, report.updated)
    return report


def _listed(names: Sequence[str], most: int = 8) -> str:
    """Names for a message: all of a short list, the first few and a count of a long one."""
    if not names:
        return "no candidate (the scene has no object the plan does not already use)"
    shown = ", ".join(names[:most])
    return shown if len(names) <= most else f"{shown} and {len(names) - most} more"
