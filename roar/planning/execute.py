"""A symbolic executor: apply a plan step by step, checking each action's preconditions first."""

from __future__ import annotations

from dataclasses import dataclass, field

from roar.planning.model import Domain, Effect, KnowledgeState, Literal, Problem, Step


@dataclass
class Execution:
    """What happened: the steps done, and the first failure (step index, unmet preconditions) if any."""

    done: list[Step] = field(default_factory=list)
    failed_at: int | None = None
    unmet: list[Literal] = field(default_factory=list)
    goal_reached: bool = False

    @property
    def ok(self) -> bool:
        return self.failed_at is None and self.goal_reached


def execute(domain: Domain, problem: Problem, steps: list[Step]) -> Execution:
    state = KnowledgeState(frozenset(problem.init))
    report = Execution()
    for index, step in enumerate(steps):
        action = domain.action(step.action)
        if len(step.args) != len(action.params):
            raise ValueError(f"{step}: {action.name} takes {len(action.params)} arguments")
        binding = dict(zip(action.params, step.args, strict=True))
        unmet = [p.bind(binding) for p in action.preconds if not state.knows(p.bind(binding))]
        if unmet:
            report.failed_at, report.unmet = index, unmet
            return report
        state = state.apply(Effect(e.op, e.literal.bind(binding)) for e in action.effects)
        report.done.append(step)
    report.goal_reached = all(state.knows(g) for g in problem.goal)
    return report
