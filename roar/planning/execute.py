"""A symbolic executor: apply a plan step by step, checking each action's preconditions first.

It can also play a world that disagrees with the plan (a scripted failure
mode, for the monitor's plan repair and its tests): :class:`Unavailable`
makes an object unusable from a given step on (dropped, broken, taken away),
:class:`TurnsFalse` makes a fact the plan relies on false in the world (this
knife does not cut). A step that meets either fails there, as a robot's
would, and the executor reports why; a fact that turned out false is known
false in the state it hands back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from roar.planning.model import Domain, Effect, KnowledgeState, Literal, Problem, Step


@dataclass(frozen=True)
class Unavailable:
    """From step ``at`` on (counted from 1 over the whole execution), ``obj`` cannot be used."""

    obj: str
    at: int = 1


@dataclass(frozen=True)
class TurnsFalse:
    """A fact the plan may rely on is false in the world; the first step that needs it finds out."""

    literal: Literal


Scripted = Unavailable | TurnsFalse


@dataclass
class Execution:
    """What happened: the steps done, and the first failure (its index and step, unmet preconditions) if any.

    ``unavailable`` and ``turned_false`` say what the world did to the failed
    step (scripted failures); ``state`` is the knowledge after the steps done,
    with what the failure taught (the fact known false).
    """

    done: list[Step] = field(default_factory=list)
    failed_at: int | None = None
    failed: Step | None = None
    unmet: list[Literal] = field(default_factory=list)
    goal_reached: bool = False
    unavailable: str | None = None
    turned_false: list[Literal] = field(default_factory=list)
    state: KnowledgeState = field(default_factory=KnowledgeState)

    @property
    def ok(self) -> bool:
        return self.failed_at is None and self.goal_reached


def execute(
    domain: Domain,
    problem: Problem,
    steps: list[Step],
    script: Sequence[Scripted] = (),
    state: KnowledgeState | None = None,
    first: int = 1,
) -> Execution:
    """Run ``steps`` from ``state`` (default: the problem's initial knowledge); ``first`` numbers the first step."""
    state = state if state is not None else KnowledgeState(frozenset(problem.init))
    false = {event.literal for event in script if isinstance(event, TurnsFalse)}
    report = Execution(state=state)
    for index, step in enumerate(steps):
        action = domain.action(step.action)
        if len(step.args) != len(action.params):
            raise ValueError(f"{step}: {action.name} takes {len(action.params)} arguments")
        gone = [e.obj for e in script if isinstance(e, Unavailable) and first + index >= e.at and e.obj in step.args]
        if gone:
            report.failed_at, report.failed, report.unavailable = index, step, gone[0]
            return report
        binding = dict(zip(action.params, step.args, strict=True))
        needed = [p.bind(binding) for p in action.preconds]
        unmet = [p for p in needed if not state.knows(p)]
        if unmet:
            report.failed_at, report.failed, report.unmet = index, step, unmet
            return report
        if found := [p for p in needed if p in false]:
            report.failed_at, report.failed, report.turned_false = index, step, found
            report.state = state.apply(Effect("add", p.negated()) for p in found)
            return report
        state = state.apply(Effect(e.op, e.literal.bind(binding)) for e in action.effects)
        report.done.append(step)
        report.state = state
    report.goal_reached = all(state.knows(g) for g in problem.goal)
    return report
