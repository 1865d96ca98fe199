"""Grounding and forward search over knowledge states: A* with the relaxed-plan (FF) heuristic.

Grounding binds each action's parameters by joining its *static*
preconditions (predicates no action changes: affordances, fixed relations)
with the initial state, so a 12-object salad grounds a few dozen actions,
not 12⁴ per operator. The search is A* (f = g + h) with h the length of a
relaxed plan (deletes ignored), ties to the lower h and then to the order
actions were generated in (domain order, then object order), which makes
the result deterministic. With an admissible tie-free problem it returns a
shortest plan; h_FF is not admissible in general, so "shortest" is checked
against an external planner in the tests (pyperplan, same length).

Among plans of the same length the search prefers the one that relies least
on predictions: each step's risk is Σ −ln p over the predicted facts its
preconditions need (``Problem.certainty``; observed facts cost nothing), and
ties in f = g + h go to the lower accumulated risk. So stirring with the
spoon the recipe names beats stirring with a hand ROAR only predicts can stir
(p = 0.92), while a step that only a prediction makes possible is still taken.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

from roar.planning.model import Action, Domain, Effect, KnowledgeState, Literal, Problem, Step


class PlanningError(RuntimeError):
    """No plan: the message says which goal cannot be reached, and why when it can tell."""


@dataclass(frozen=True)
class GroundAction:
    step: Step
    preconds: tuple[Literal, ...]
    effects: tuple[Effect, ...]

    @property
    def adds(self) -> tuple[Literal, ...]:
        return tuple(e.literal for e in self.effects if e.op == "add")

    def risk(self, certainty: Mapping[Literal, float]) -> float:
        """−ln of the probability that every precondition holds, counting only predicted facts."""
        return sum(-math.log(max(certainty[p], 1e-12)) for p in self.preconds if p in certainty)


def ground(domain: Domain, problem: Problem) -> list[GroundAction]:
    static = {a.predicate for a in (lit for act in domain.actions for lit in act.preconds)} - domain.fluents
    init = list(dict.fromkeys(problem.init))
    grounded = []
    for action in domain.actions:
        statics = [p for p in action.preconds if p.predicate in static]
        for binding in _bindings(action, statics, init, problem.objects):
            grounded.append(
                GroundAction(
                    Step(action.name, tuple(binding[p] for p in action.params)),
                    tuple(p.bind(binding) for p in action.preconds),
                    tuple(Effect(e.op, e.literal.bind(binding)) for e in action.effects),
                )
            )
    return grounded


def _bindings(action: Action, statics: list[Literal], init: Sequence[Literal], objects) -> Iterator[dict[str, str]]:
    def extend(binding: dict[str, str], rest: list[Literal]) -> Iterator[dict[str, str]]:
        if not rest:
            free = [p for p in action.params if p not in binding]
            for values in itertools.product(objects, repeat=len(free)):
                yield {**binding, **dict(zip(free, values, strict=True))}
            return
        literal, *others = rest
        for fact in init:
            if fact.predicate != literal.predicate or fact.positive != literal.positive:
                continue
            if len(fact.args) != len(literal.args):
                continue
            trial = dict(binding)
            pairs = zip(literal.args, fact.args, strict=True)
            if all(trial.setdefault(a, v) == v if a.startswith("?") else a == v for a, v in pairs):
                yield from extend(trial, others)

    # Facts are matched in the order the problem states them, and the bindings handed on in object order: a
    # set's order changes with each process's string hashing, and with it which of two equally good plans is found.
    position = {o: k for k, o in enumerate(objects)}
    found: dict[tuple[str, ...], dict[str, str]] = {}
    for binding in extend({}, statics):
        if not set(position).issuperset(binding.values()):
            continue  # a fact about an object the problem does not declare
        found.setdefault(tuple(binding[p] for p in action.params), binding)
    for key in sorted(found, key=lambda values: [position[v] for v in values]):
        yield found[key]


def relaxed_plan_length(
    state: frozenset[Literal], goal: tuple[Literal, ...], actions: list[GroundAction]
) -> int | None:
    """h_FF: actions in a relaxed plan (deletes and forgetting ignored); None if the goal is relaxed-unreachable."""
    level = {fact: 0 for fact in state}
    achiever: dict[Literal, GroundAction] = {}
    remaining = list(actions)
    depth = 0
    while not all(g in level for g in goal):
        depth += 1
        new = {}
        still = []
        for action in remaining:
            if all(p in level for p in action.preconds):
                for fact in action.adds:
                    if fact not in level and fact not in new:
                        new[fact] = action
            else:
                still.append(action)
        if not new:
            return None
        for fact, action in new.items():
            level[fact] = depth
            achiever[fact] = action
        remaining = still
    chosen: set[Step] = set()
    agenda = [g for g in goal if level[g] > 0]
    while agenda:
        fact = agenda.pop()
        action = achiever[fact]
        if action.step in chosen:
            continue
        chosen.add(action.step)
        agenda += [p for p in action.preconds if level[p] > 0]
    return len(chosen)


def plan(domain: Domain, problem: Problem, max_states: int = 200_000) -> list[Step]:
    """The plan A* finds from the problem's known facts to its goal; PlanningError when there is none."""
    actions = ground(domain, problem)
    start = frozenset(problem.init)
    goal = problem.goal
    h0 = relaxed_plan_length(start, goal, actions)
    if h0 is None:
        raise PlanningError(_unreachable(start, goal, actions))
    risks = [action.risk(problem.certainty) for action in actions]
    counter = itertools.count()
    # (estimate, risk so far, heuristic, tie-breaker, state, steps): popped cheapest first, then least risky
    frontier: list[tuple[float, float, float, int, frozenset[Literal], tuple[Step, ...]]]
    frontier = [(h0, 0.0, h0, next(counter), start, ())]
    best = {start: (0, 0.0)}
    expanded = 0
    while frontier:
        _, risk, _, _, state, steps = heapq.heappop(frontier)
        if all(g in state for g in goal):
            return list(steps)
        expanded += 1
        if expanded > max_states:
            raise PlanningError(f"no plan found within {max_states} states")
        g = len(steps) + 1
        for action, step_risk in zip(actions, risks, strict=True):
            if not all(p in state for p in action.preconds):
                continue
            successor = KnowledgeState(state).apply(action.effects).known
            cost = (g, risk + step_risk)
            if best.get(successor, (g + 1, 0.0)) <= cost:
                continue
            h = relaxed_plan_length(successor, goal, actions)
            if h is None:
                continue
            best[successor] = cost
            heapq.heappush(frontier, (g + h, cost[1], h, next(counter), successor, (*steps, action.step)))
    raise PlanningError("the goal is unreachable: every sequence of actions gets stuck " + _goal_text(goal))


def _goal_text(goal) -> str:
    return "(goal: " + " & ".join(f"K({g})" for g in goal) + ")"


def _unreachable(start, goal, actions) -> str:
    """Name the goal facts no action can ever make known, even ignoring deletes."""
    reachable = set(start)
    changed = True
    while changed:
        changed = False
        for action in actions:
            if all(p in reachable for p in action.preconds):
                for fact in action.adds:
                    if fact not in reachable:
                        reachable.add(fact)
                        changed = True
    missing = [g for g in goal if g not in reachable]
    hint = ""
    if not actions:
        hint = "; no action is applicable to these objects at all (are their affordance facts known?)"
    return "the goal is unreachable: nothing can make " + ", ".join(f"K({g})" for g in missing) + " known" + hint
