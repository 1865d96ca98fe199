"""The tower's plan-execution monitor: execute, compare, write back, re-plan.

The seed's tower-building paper says its robot "can also monitor the plan
execution, and check whether the observed effect categories are in
accordance with the expected ones; but this feature is not implemented".
This is that feature, with ROAR closing the loop:

1. plan the lowest tower on ROAR's knowledge (:mod:`roar.planning.towers`);
2. execute the plan step by step in a :class:`TowerWorld` (the simulator, in
   the product), which perceives the effect of every release;
3. store what every step observed in ROAR (the :class:`WriteBack` port), so
   ROAR learns from its own use, deviation or not;
4. on a deviation (the observed effect is not the planned one) wait until the
   learning loop has taken the observation in (the :class:`Freshness` port,
   with a timeout), then re-plan from the tower as it now stands: its objects,
   its top, its height in levels, with the objects still free;
5. go on until every object is in the tower, no plan exists, or the release
   budget (three per object) is spent.

With ``recover`` (issue 27), a step that made the tower higher than the plan
said is taken back: the monitor lifts the object off again (``unstack``, the
domain's recovery action), writes that removal back like any step, and
re-plans with the object free. What the failed step showed is stored as a
context observation (the tower's top, the object under it, its height), so a
planner that reads context effects does not plan the same release again.

A release that tumbles is undone by the world (the object is free again), so
a tumble is always a deviation from a plan, which never plans one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from roar.planning.model import Domain, Step
from roar.planning.ports import Effects, Freshness, Observed, WriteBack
from roar.planning.search import PlanningError
from roar.planning.towers import PlannedStep, Stack, TowerPlan, level, plan_tower, plannable

TASK = "tower"
TABLE = "on the table"  # what placing the first object expects and observes
LIFTED = "lifted-off"  # what taking the top off expects: the rest of the tower stays
RELEASES_PER_OBJECT = 3


@dataclass(frozen=True)
class Released:
    """What the world did with one object: the object of the stack it was perceived against, and the effect."""

    onto: str | None  # None: put on the empty table
    effect: str | None  # None for the first object
    height: float  # m, the tower's height afterwards
    details: Mapping[str, float] = field(default_factory=dict)


class TowerWorld(Protocol):
    def place(self, obj: str) -> Released:
        """Put ``obj`` alone on the table: the tower's first object."""
        ...

    def release(self, obj: str) -> Released:
        """Release ``obj`` onto the tower; a release that tumbles over is undone (``obj`` is free again)."""
        ...

    def unstack(self) -> Released:
        """Take the top object off: ``onto`` is the new top (None: the table is empty), effect lifted-off|disturbed."""
        ...


Planner = Callable[[Sequence[str], Stack], TowerPlan]  # (free objects, the tower now) → a plan for the rest
Observer = Callable[["TowerPlan | ExecutedStep"], None]  # told of every plan and every executed step, as they come


def knowledge_planner(domain: Domain, effects: Effects, threshold: float, observed_only: bool = False) -> Planner:
    """Plans on ROAR's stack effects as they are at each (re-)plan: observed, and predicted ≥ ``threshold``."""

    def planner(free: Sequence[str], stack: Stack) -> TowerPlan:
        answers = effects.stack_effects([*stack.objects[-1:], *free])
        return plan_tower(domain, free, plannable(answers, threshold, observed_only), stack)

    return planner


def random_planner(rng: np.random.Generator) -> Planner:
    """A random stacking order, expecting nothing but that each object stays in the tower (the baseline)."""

    def planner(free: Sequence[str], stack: Stack) -> TowerPlan:
        order = [free[i] for i in rng.permutation(len(free))]
        steps, levels = [], stack.levels
        for k, obj in enumerate(order):
            first = k == 0 and stack.top is None
            levels += int(first)
            steps.append(PlannedStep(Step("place" if first else "release", (obj,)), obj, None, levels))
        return TowerPlan(steps, levels)

    return planner


@dataclass
class ExecutedStep:
    """One executed release: what the plan expected, what the world did, the tower afterwards."""

    number: int
    planned: PlannedStep
    onto: str | None
    observed: str | None
    height: float  # m
    levels: int  # the tower's height in levels, counted from the observed effects
    details: Mapping[str, float] = field(default_factory=dict)  # the world's measurements of the release
    fresh: bool | None = None  # after a deviation that is re-planned: the learning loop caught up in time
    waited: float = 0.0  # seconds spent waiting for it

    @property
    def expected(self) -> str | None:
        """The planned effect; ``on the table`` for the first object; None when the plan expected nothing."""
        if self.planned.step.action == "place":
            return TABLE
        if self.removal:
            return LIFTED
        return self.planned.effect

    @property
    def removal(self) -> bool:
        """The monitor took the top object off (recovery), rather than releasing one."""
        return self.planned.step.action == "unstack"

    @property
    def outcome(self) -> str:
        return TABLE if self.observed is None else self.observed

    @property
    def deviated(self) -> bool:
        return self.expected is not None and self.outcome != self.expected

    @property
    def tumbled(self) -> bool:
        return self.observed == "tumbled-over"


@dataclass
class TowerRun:
    objects: list[str]
    plans: list[TowerPlan] = field(default_factory=list)
    steps: list[ExecutedStep] = field(default_factory=list)
    stack: Stack = field(default_factory=Stack)
    left_out: list[str] = field(default_factory=list)
    stopped: str | None = None  # why objects were left out: no plan, or the release budget spent
    replans: int = 0  # times the monitor planned again (a re-plan that finds no plan counts too)

    @property
    def removals(self) -> int:
        """Objects the monitor took off again to recover from a step that went wrong."""
        return sum(s.removal for s in self.steps)

    @property
    def failures(self) -> int:
        """Releases that tumbled over (each undone)."""
        return sum(s.tumbled for s in self.steps)

    @property
    def complete(self) -> bool:
        return not self.left_out

    @property
    def height(self) -> float:
        return self.steps[-1].height if self.steps else 0.0


def build_tower(
    objects: Sequence[str],
    planner: Planner,
    world: TowerWorld,
    write_back: WriteBack,
    freshness: Freshness,
    wait: float = 30.0,
    observer: Observer | None = None,
    recover: bool = False,
) -> TowerRun:
    """Plan, execute and monitor one tower of ``objects``; every step's observation is written back.

    ``recover``: a step that raised the tower above its plan is taken off again and re-planned (issue 27).
    """
    run = TowerRun(list(dict.fromkeys(objects)))
    free = list(run.objects)
    budget = RELEASES_PER_OBJECT * len(free)
    tell = observer or (lambda _: None)
    plan = _plan(run, planner, free, tell)
    while plan is not None and free:
        for planned in plan.steps:
            if len(run.steps) >= budget:
                run.stopped = f"gave up after {budget} releases ({RELEASES_PER_OBJECT} per object)"
                break
            before = run.stack
            step = _execute(run, planned, world)
            if not step.tumbled:
                run.stack = run.stack.adding(planned.above, step.observed)
                free.remove(planned.above)
            _write_back(write_back, step, before)
            taken_off = recover and step.deviated and not step.tumbled and step.levels > planned.levels
            if taken_off:
                tell(step)
                step = _take_off(run, world, write_back)
                free.append(step.planned.above)
            if (step.deviated or taken_off) and free:
                started = time.monotonic()
                step.fresh = freshness.wait(wait)
                step.waited = time.monotonic() - started
            tell(step)
            if step.deviated or taken_off:
                break
        if run.stopped or not free:
            break
        run.replans += 1  # after a deviation, or a plan that expected nothing and left objects out
        plan = _plan(run, planner, free, tell)
    run.left_out = free
    return run


def _plan(run: TowerRun, planner: Planner, free: list[str], tell: Observer) -> TowerPlan | None:
    try:
        plan = planner(list(free), run.stack)
    except PlanningError as exc:
        run.stopped = str(exc)
        return None
    run.plans.append(plan)
    tell(plan)
    return plan


def _execute(run: TowerRun, planned: PlannedStep, world: TowerWorld) -> ExecutedStep:
    act = world.place if planned.step.action == "place" else world.release
    result = act(planned.above)
    stays = result.effect != "tumbled-over"
    levels = run.stack.adding(planned.above, result.effect).levels if stays else run.stack.levels
    step = ExecutedStep(len(run.steps) + 1, planned, result.onto, result.effect, result.height, levels,
                        dict(result.details))  # fmt: skip
    run.steps.append(step)
    return step


def _take_off(run: TowerRun, world: TowerWorld, write_back: WriteBack) -> ExecutedStep:
    """Lift the top off again (the domain's unstack), observe what the rest did, write it back."""
    before = run.stack
    above = before.objects[-1]
    after = before.removing()
    below = after.top or "table"
    step = Step("unstack", (below, above, level(before.levels), level(after.levels)))
    result = world.unstack()
    executed = ExecutedStep(len(run.steps) + 1, PlannedStep(step, above, None, after.levels), result.onto,
                            result.effect, result.height, after.levels, dict(result.details))  # fmt: skip
    run.steps.append(executed)
    run.stack = after
    _write_back(write_back, executed, before)
    return executed


def context_row(step: ExecutedStep, before: Stack) -> dict[str, object]:
    """What a step tells beyond its pair: the tower's top when it was done, the object under that, its height."""
    return {"top": before.top, "support": before.support, "levels": before.levels}


def _write_back(write_back: WriteBack, step: ExecutedStep, before: Stack) -> None:
    rows: tuple[Mapping[str, object], ...] = ()
    table = None
    if step.removal:
        rows = ({"action": "unstack", "object": step.onto, "other_object": step.planned.above,
                 "effect": step.observed, **context_row(step, before), **step.details},)  # fmt: skip
        table = "tower_context"
    elif step.onto is not None:
        rows = ({"action": "stack", "object": step.onto, "other_object": step.planned.above, "effect": step.observed,
                 **context_row(step, before), **step.details},)  # fmt: skip
        table = "interaction"
    write_back.record(
        Observed(TASK, step.number, str(step.planned.step), step.expected, step.outcome, step.deviated, table, rows)
    )
