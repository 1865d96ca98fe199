"""Compact towers planned on ROAR's stack effects (Ugur & Piater's tower building, with ROAR's knowledge).

The task: every object in one stack, as low as possible. The domain
(``data/tower.pks``) has one operator per plannable effect: ``pile`` (adds a
level), ``insert`` and ``cover`` (keep the height: the released object goes
into the top one, or comes down around it, and the two share a level);
tumbled-over has none, so it is never planned. The facts are ROAR's effect
for each ordered pair (below, above): an observed one always, a predicted one
when its calibrated confidence reaches ``threshold``; a pair below it, or one
ROAR knows nothing about, has no fact and is not planned.

Heights are objects ``h0, h1, ...`` linked by static ``next`` facts up to a
bound H, so a plan can never be higher than H. As in the paper, H starts at
its least possible value and is relaxed by one until a plan exists; every
plan has one step per object, so among the plans of the least H the search's
risk rule (Σ −ln p of the predicted facts relied on, ``Problem.certainty``)
picks the one relying least on uncertain predictions.

``covered`` keeps the height: a covering object is open at the bottom and
its rim comes down below the top of the object it covers (that is what the
simulator's classifier calls covered), so the two make one level, as an
insertion does. A tall cover (or a tall inserted object) can still stand out
of the tower in metres: levels count objects on top of each other, not
centimetres, and the executor reports both.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from roar.planning.language import load_domain
from roar.planning.model import Domain, Literal, Problem, Step
from roar.planning.ports import EffectAnswer
from roar.planning.search import PlanningError, plan

DOMAIN_FILE = Path(__file__).resolve().parent / "data" / "tower.pks"
FACTS = {"piled-up": "piles", "inserted-in": "inserts", "covered": "covers"}  # effect → the domain's pair fact
RAISES = {"piled-up"}  # effects that add a level
EFFECTS = {operator: effect for effect, operator in (("piled-up", "pile"), ("inserted-in", "insert"),
                                                     ("covered", "cover"))}  # fmt: skip


def tower_domain() -> Domain:
    return load_domain(DOMAIN_FILE)


@dataclass(frozen=True)
class Fact:
    """A pair effect the planner may rely on: releasing ``above`` onto ``below`` gives ``effect``."""

    below: str
    above: str
    effect: str
    confidence: float
    provenance: str  # observed | predicted
    basis: str = "pair"  # pair: the pair trial's effect; context: what releases onto such a tower did (issue 27)

    @property
    def literal(self) -> Literal:
        return Literal(FACTS[self.effect], (self.below, self.above))


def plannable(
    answers: Mapping[tuple[str, str], EffectAnswer], threshold: float, observed_only: bool = False
) -> dict[tuple[str, str], Fact]:
    """The answers the planner may act on: observed ones, and predicted ones at ``threshold`` or above.

    Tumbled-over is never planned, so it yields no fact, whatever its confidence.
    """
    facts = {}
    for (below, above), answer in answers.items():
        if answer.effect not in FACTS or below == above:
            continue
        if answer.provenance != "observed" and (observed_only or answer.confidence < threshold):
            continue
        facts[(below, above)] = Fact(below, above, answer.effect, answer.confidence, answer.provenance)
    return facts


@dataclass(frozen=True)
class Stack:
    """Where the tower stands: its objects bottom-first (the last one is the top) and its height in levels."""

    objects: tuple[str, ...] = ()
    levels: int = 0
    raises: tuple[bool, ...] = ()  # per object, whether it added a level (what taking it off again gives back)

    @property
    def top(self) -> str | None:
        return self.objects[-1] if self.objects else None

    @property
    def support(self) -> str | None:
        """The object under the top (None: the top stands on the table, or there is no top)."""
        return self.objects[-2] if len(self.objects) > 1 else None

    def adding(self, obj: str, effect: str | None) -> Stack:
        """The stack after ``obj`` joined it with ``effect`` (None: the first object, put on the table)."""
        raised = effect is None or effect in RAISES
        known = self.raises if len(self.raises) == len(self.objects) else (True,) * len(self.objects)
        return Stack((*self.objects, obj), self.levels + int(raised), (*known, raised))

    def removing(self) -> Stack:
        """The stack after its top was taken off: the level the top added (if any) is given back."""
        if not self.objects:
            raise ValueError("an empty stack has no top to take off")
        raised = self.raises[-1] if len(self.raises) == len(self.objects) else True
        return Stack(self.objects[:-1], self.levels - int(raised), self.raises[:-1])


@dataclass(frozen=True)
class PlannedStep:
    """One step of a tower plan and the fact it relies on (none for the first object, put on the table)."""

    step: Step
    above: str
    fact: Fact | None
    levels: int  # the tower's height in levels after this step, as planned

    @property
    def below(self) -> str | None:
        return None if self.fact is None else self.fact.below

    @property
    def effect(self) -> str | None:
        return None if self.fact is None else self.fact.effect

    def reliance(self) -> str:
        """What the step relies on, for a person: the effect, its confidence and where it comes from."""
        if self.fact is None:
            return "on the table"
        return f"{self.fact.effect} ({self.fact.basis} {self.fact.provenance}, p = {self.fact.confidence:.2f})"


@dataclass
class TowerPlan:
    steps: list[PlannedStep]
    levels: int  # the bound H the plan keeps to: the tower's planned final height
    task: Problem | None = None  # the planning task at that bound (PDDL export, validation); None when empty
    relaxed: list[int] = field(default_factory=list)  # bounds tried first, without a plan


def level(k: int) -> str:
    return f"h{k}"


def tower_problem(free: Sequence[str], facts: Mapping[tuple[str, str], Fact], bound: int, stack: Stack) -> Problem:
    """The task: every object of ``free`` onto ``stack``, at most ``bound`` levels high, with the pair facts."""
    levels = [level(k) for k in range(stack.levels, bound + 1)]
    names = [*stack.objects[-1:], *free]
    if clash := sorted(set(names) & set(levels)):
        raise ValueError(f"object names clash with the height objects: {', '.join(clash)}")
    init = [Literal("free", (o,)) for o in free]
    init.append(Literal("height", (levels[0],)))
    init += [Literal("next", (a, b)) for a, b in itertools.pairwise(levels)]
    if stack.top is None:
        init.append(Literal("floor", (levels[0],)))
    else:
        init.append(Literal("top", (stack.top,)))
    used = [f for (below, above), f in sorted(facts.items()) if above in free and below in names]
    init += [f.literal for f in used]
    certainty = {f.literal: f.confidence for f in used if f.provenance != "observed"}
    goal = tuple(Literal("free", (o,), False) for o in free)
    return Problem("tower", (*names, *levels), tuple(init), goal, certainty)


def plan_tower(
    domain: Domain, free: Sequence[str], facts: Mapping[tuple[str, str], Fact], stack: Stack = Stack()
) -> TowerPlan:
    """The lowest tower of ``free`` on ``stack`` the facts allow: H from its least value up until a plan exists."""
    free = list(dict.fromkeys(free))
    if overlap := [o for o in free if o in stack.objects]:
        raise ValueError(f"already in the tower: {', '.join(overlap)}")
    if not free:
        return TowerPlan([], stack.levels)
    relaxed = []
    for bound in range(max(stack.levels, 1), stack.levels + len(free) + 1):
        task = tower_problem(free, facts, bound, stack)
        try:
            steps = plan(domain, task)
        except PlanningError:
            relaxed.append(bound)
            continue
        return TowerPlan(_explained(steps, facts, stack), bound, task, relaxed)
    raise PlanningError(_why_not(free, facts, stack))


def _explained(steps: Sequence[Step], facts: Mapping[tuple[str, str], Fact], stack: Stack) -> list[PlannedStep]:
    planned = []
    levels = stack.levels
    for step in steps:
        if step.action == "place":
            levels += 1
            planned.append(PlannedStep(step, step.args[0], None, levels))
            continue
        below, above = step.args[:2]
        fact = facts[(below, above)]
        levels += int(fact.effect in RAISES)
        planned.append(PlannedStep(step, above, fact, levels))
    return planned


def _why_not(free: Sequence[str], facts: Mapping[tuple[str, str], Fact], stack: Stack) -> str:
    """Which objects nothing known lets onto the tower, or that no order of them works."""
    bases = [*stack.objects[-1:], *free]
    stranded = [o for o in free if not any(b != o and (b, o) in facts for b in bases)]
    if stack.top is None and len(stranded) == 1:
        stranded = []  # it can be the first object, on the table
    if stranded:
        first = "" if stack.top is not None else "; only one of them can go first, on the table"
        return (f"no tower holds every object: ROAR knows no effect but tumbled-over (or none confident enough) "
                f"of releasing {' or '.join(stranded)} onto any other of {', '.join(bases)}{first}")  # fmt: skip
    return f"no order of {', '.join(free)} makes one tower from the effects ROAR knows"
