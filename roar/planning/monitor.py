"""The plan-execution monitor of the seed's Figure 3.4: missing objects, replacement via ROAR, re-plan, execute.

Before executing, every object the plan uses is looked up in the scene. For
each missing one, the affordance predicates the plan needs of it (cucumber:
PPobj, cutObj, dropObj) are translated to ROAR cells and asked of ROAR's
replacement service (the :class:`~roar.planning.ports.Replacements` port:
``POST /v1/replacements`` in the product) with the scene's objects as
candidates; the best candidate for which the task can be re-planned replaces
it; the updated plan is executed step by step by the symbolic executor.

The monitor also fails over at execution time (section 2 of the ROAR
report: ROAR is asked when "the plan execution fails"). When a step fails
because its object is unavailable, or because a fact it relies on turns out
false, the monitor writes what it learned back to ROAR (a false affordance is
an observation, through the :class:`~roar.planning.ports.WriteBack` port),
asks the replacement service for the failed role, and repairs the plan from
the current state: the steps done stay done, the rest is planned again with
the replacement, and the repaired rest is executed, so re-validated, step by
step. Steps that succeed are logged without observations: the symbolic
executor checks them against the plan's own knowledge, and storing that as
observed would turn ROAR's predictions into observations by fiat.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from roar.planning.affordances import affordance_predicates, facts_from_roar, roar_facts
from roar.planning.execute import Execution, Scripted, execute
from roar.planning.model import Domain, KnowledgeState, Literal, Problem, Step
from roar.planning.ports import Cell, Knowledge, Observed, ReplacementError, Replacements, WriteBack
from roar.planning.search import PlanningError, ground, plan

__all__ = ["MonitorReport", "Repair", "Replacement", "ReplacementError", "monitor"]


@dataclass
class Replacement:
    missing: str
    chosen: str
    probability: float
    evidence: list[dict]
    required: list[str]  # the predicates the plan needs of the missing object


@dataclass
class Repair:
    """A step that failed at execution time, and how the plan was repaired from the state it left."""

    step: int  # the failed attempt's number in the whole execution (failed attempts count), from 1
    failed: Step
    cause: str  # "banana is unavailable", "cutWith(knife) is false"
    replacement: Replacement | None  # None: re-planned without one (a fact that is no object's role)
    repaired: list[Step]  # the rest of the plan, from the current state
    task: Problem  # the repaired task: the current state as its initial knowledge (validation, PDDL)


@dataclass
class MonitorReport:
    original: list[Step]
    missing: list[str] = field(default_factory=list)
    replacements: list[Replacement] = field(default_factory=list)
    updated: list[Step] = field(default_factory=list)
    execution: Execution | None = None  # the whole execution: every step done, repairs included
    repairs: list[Repair] = field(default_factory=list)


def _hint(answer: Mapping, candidates: Sequence[str], min_confidence: float) -> str:
    """What to do when no candidate qualified: the first of these that applies."""
    unknown = answer.get("unknown_candidates") or []
    if unknown and set(unknown) >= set(candidates):
        return (f"ROAR knows nothing of {_listed(unknown)}: store observations first, or its WordNet categories "
                f"(`roar import wordnet --objects {','.join(unknown)}`, then `roar worker --once`)")
    also = f"; ROAR knows nothing of {_listed(unknown)}" if unknown else ""
    if answer.get("unanswered_cells"):
        return (
            "some of the cells asked about have no answer yet: run the learner (`roar worker --once`) to "
            "predict them" + also
        )
    if min_confidence > 0:
        return "lower --min-confidence, or add observations" + also
    return "add observations of the scene's objects" + also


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
        if step not in by_step:
            continue  # a step of an object the task no longer has (gone before a repair)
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
    script: Sequence[Scripted] = (),
    write_back: WriteBack | None = None,
) -> MonitorReport:
    """Plan, check the plan's objects against ``scene``, replace the missing ones through ROAR, re-plan, execute.

    Affordance facts come from ``knowledge`` (observed, or predicted beyond
    ``threshold``). ``script`` makes the symbolic executor's world fail
    (:mod:`roar.planning.execute`); such a failure is repaired through ROAR
    and, with ``write_back``, what it taught is stored there.
    """
    cells = knowledge.cells()
    facts_for = roar_facts(knowledge, domain, threshold)
    task = facts_for(problem)
    report = MonitorReport(original=plan(domain, task))
    present = set(scene)
    report.missing = [o for o in plan_objects(report.original) if o not in present]
    for missing in report.missing:
        needed = needed_predicates(domain, task, report.original, missing, cells)
        if not needed:
            raise ReplacementError(
                f"{missing} is missing, and ROAR cannot say what replaces it: none of the predicates the plan needs "
                f"of {missing} maps to an (action, role) in roar.predicate. Run `roar seed` (the salad's mapping), "
                "or map them (docs/planning.md)"
            )
        used = set(plan_objects(report.original))
        candidates = [o for o in scene if o not in used]  # objects the plan already uses keep their roles
        if not candidates:
            raise ReplacementError(
                f"nothing in the scene can replace {missing}: every object of the scene already has a role in the "
                f"plan. Missing from --scene: {', '.join(report.missing)}; add objects that could stand in for them"
            )
        answer = replacements.ask(missing, list(needed.values()), candidates, min_confidence)
        if not answer["replacements"]:
            bar = f"with probability ≥ {min_confidence:g}" if min_confidence > 0 else "with any probability above 0"
            raise ReplacementError(
                f"nothing in the scene can replace {missing}: {answer.get('reason')} (asked about "
                f"{_listed(candidates)} for {', '.join(needed)} {bar}; {_hint(answer, candidates, min_confidence)})"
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
    context = _Context(domain, scene, knowledge, replacements, threshold, min_confidence, cells, write_back, task)
    report.execution = _execute_with_repairs(context, task, report, script)
    return report


@dataclass
class _Context:
    domain: Domain
    scene: Sequence[str]
    knowledge: Knowledge
    replacements: Replacements
    threshold: float
    min_confidence: float
    cells: Mapping[str, Cell]
    write_back: WriteBack | None
    start: Problem  # the task as first executed: where a replacement's initial relations come from


def _execute_with_repairs(ctx: _Context, task: Problem, report: MonitorReport, script: Sequence[Scripted]) -> Execution:
    """Execute; on a scripted failure write back, ask for the failed role, repair from the current state, go on."""
    steps, state = list(report.updated), KnowledgeState(frozenset(task.init))
    done: list[Step] = []
    attempts = 0  # steps tried, failed ones included: how the log numbers them
    while True:
        run = execute(ctx.domain, task, steps, script, state, first=len(done) + 1)
        for step in run.done:
            done.append(step)
            attempts += 1
            _log(ctx, task, attempts, step, "done")
        failure = run.unavailable or run.turned_false
        if not failure or len(report.repairs) > len(ctx.scene):  # a plan's own gap, or failures without end
            if run.failed_at is not None:
                run.failed_at = len(done)  # counted over the whole execution, as run.failed is its step
            run.done = done
            return run
        failed = steps[run.failed_at or 0]
        attempts += 1
        causes = [f"{f} is false" for f in run.turned_false] or [f"{run.unavailable} is unavailable"]
        cause = " & ".join(causes)
        _log(ctx, task, attempts, failed, cause, run.turned_false)
        used = {a for s in [*done, *steps] for a in s.args}
        if run.unavailable:  # its replacement starts where it started: it must do what was done with it, too
            fix = _replace_unavailable(ctx, task, run.state, [*done, *steps], run.unavailable, used)
        else:
            fix = _replace_role(ctx, task, run.state, run.turned_false[0], used)
        report.repairs.append(Repair(attempts, failed, cause, fix.replacement, fix.steps, fix.task))
        task, steps, state = fix.task, fix.steps, KnowledgeState(frozenset(fix.task.init))


@dataclass(frozen=True)
class _Fix:
    replacement: Replacement | None
    steps: list[Step]
    task: Problem


def _log(ctx: _Context, task: Problem, number: int, step: Step, observed: str, false: Sequence[Literal] = ()) -> None:
    """The step's account; a fact that turned out false is an observation when it is an affordance (a ROAR cell)."""
    if ctx.write_back is None:
        return
    predicates = affordance_predicates(ctx.domain, ctx.cells)
    rows = tuple(
        {"action": predicates[f.predicate].action, "role": predicates[f.predicate].role, "object": f.args[0],
         "relation": not f.positive}
        for f in false
        if f.predicate in predicates and len(f.args) == 1
    )  # fmt: skip
    table = "action_object" if rows else None
    ctx.write_back.record(Observed(task.name, number, str(step), "done", observed, observed != "done", table, rows))


def _replace_unavailable(
    ctx: _Context, task: Problem, state: KnowledgeState, steps: list[Step], gone: str, used: set[str]
) -> _Fix:
    """Another object for ``gone``, for what the plan's ``steps`` need of it, starting where ``gone`` started."""
    needed = needed_predicates(ctx.domain, task, steps, gone, ctx.cells)
    predicates = affordance_predicates(ctx.domain, ctx.cells)
    start = [lit for lit in ctx.start.init if gone in lit.args and lit.predicate not in predicates]

    def repaired(candidate: str) -> Problem:
        swap = {gone: candidate}
        known = [lit for lit in state.known if gone not in lit.args] + [lit.bind(swap) for lit in start]
        return _with_facts(ctx, task, known, candidate, [o for o in task.objects if o != gone],
                           tuple(g.bind(swap) for g in task.goal))  # fmt: skip

    return _ask(ctx, gone, needed, used | {gone}, repaired)


def _replace_role(ctx: _Context, task: Problem, state: KnowledgeState, false: Literal, used: set[str]) -> _Fix:
    """Another object for the role whose fact turned out false; without a role, just a plan around the fact."""
    predicates = affordance_predicates(ctx.domain, ctx.cells)
    if false.predicate not in predicates or len(false.args) != 1:
        repaired = Problem(task.name, task.objects, tuple(state.known), task.goal, dict(task.certainty))
        try:
            return _Fix(None, plan(ctx.domain, repaired), repaired)
        except PlanningError as exc:
            raise ReplacementError(f"{false} turned out false and no plan goes around it: {exc}") from exc
    holder = false.args[0]
    return _ask(
        ctx, holder, {false.predicate: predicates[false.predicate]}, used,
        lambda candidate: _with_facts(ctx, task, list(state.known), candidate, list(task.objects), task.goal),
    )  # fmt: skip


def _with_facts(
    ctx: _Context, task: Problem, known: list[Literal], candidate: str, objects: list[str], goal: tuple[Literal, ...]
) -> Problem:
    """The repaired task: the current knowledge, and ROAR's affordance facts of the candidate."""
    found = facts_from_roar(ctx.knowledge, ctx.domain, [candidate], ctx.threshold)
    certainty = {**task.certainty, **{lit: p for lit, p in found.items() if p < 1.0}}
    init = tuple(dict.fromkeys([*known, *(lit for lit in found if lit.negated() not in known)]))
    return Problem(task.name, tuple(dict.fromkeys([*objects, candidate])), init, goal, certainty)


def _ask(
    ctx: _Context, failed: str, needed: Mapping[str, Cell], used: set[str], repaired: Callable[[str], Problem]
) -> _Fix:
    """The first candidate ROAR ranks for the failed role with which the rest of the task can be planned."""
    candidates = [o for o in ctx.scene if o not in used]
    answer = ctx.replacements.ask(failed, list(needed.values()), candidates, ctx.min_confidence)
    for candidate in answer["replacements"]:
        task = repaired(candidate["object"])
        try:
            steps = plan(ctx.domain, task)
        except PlanningError:
            continue
        chosen = Replacement(failed, candidate["object"], candidate["probability"], candidate["evidence"], list(needed))
        return _Fix(chosen, steps, task)
    tried = [c["object"] for c in answer["replacements"]]
    raise ReplacementError(
        f"the plan failed at execution and nothing in the scene can take over from {failed} for "
        f"{', '.join(needed)}: {answer.get('reason') or 'no candidate lets the rest be planned'} (asked about "
        f"{_listed(candidates)}; candidates that qualified: {_listed(tried) if tried else 'none'})"
    )


def _listed(names: Sequence[str], most: int = 8) -> str:
    """Names for a message: all of a short list, the first few and a count of a long one."""
    if not names:
        return "no candidate (the scene has no object the plan does not already use)"
    shown = ", ".join(names[:most])
    return shown if len(names) <= most else f"{shown} and {len(names) - most} more"
