"""Towers planned on context effects where ROAR has them and on pair effects elsewhere (issue 27).

A pair trial releases one object onto another on the bare table. In a tower
the release lands on a stack: the context is the tower's top (the object
aimed at), the object under it (``support``) and the height in levels. The
monitor stores every executed step's context beside its pair
(:func:`roar.planning.tower_monitor.context_row`); this module reads it:

* :class:`ObservedContext` — the effect observed for the same release onto
  the same top over the same support (the majority, its share as confidence);
* a :class:`ContextPredictor` — a context learner fitted on those
  observations (:mod:`roar.planning.adapters.learned`), for contexts never
  seen (the pair effect is one of its features);
* :func:`context_planner` — the lowest tower over every order of the free
  objects (sets are small: 6 objects, 720 orders, pruned as they fail), each
  step's effect from the context (observed, else learned) when the tower
  below it has two or more objects, from the pair otherwise (a tower of one
  is the pair trial's own situation). Every step's fact says which
  (``basis``: context or pair).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from roar.planning.model import Step
from roar.planning.ports import EffectAnswer, Effects
from roar.planning.search import PlanningError
from roar.planning.towers import FACTS, RAISES, Fact, PlannedStep, Stack, TowerPlan, level

EFFECTS = ("covered", "inserted-in", "piled-up", "tumbled-over")  # the stack effects, in classes_ order
OPERATORS = {"piled-up": "pile", "inserted-in": "insert", "covered": "cover"}


@dataclass(frozen=True)
class Context:
    """Where a release lands: the tower's top, the object under it (None: the table), its height in levels."""

    top: str
    support: str | None
    levels: int


@dataclass(frozen=True)
class ContextObservation:
    """One executed release onto a tower, as the knowledge keeps it beside the pair trial."""

    context: Context
    above: str
    effect: str


class ContextEffects:
    """Observed context effects, then (if given) a learner's, for releases onto a tower of two or more objects."""

    def __init__(
        self, observed: Sequence[ContextObservation], learned: ContextPredictor | None = None, trust: float = 0.6
    ) -> None:
        counts: dict[tuple[str | None, str, str], dict[str, int]] = {}
        for o in observed:
            key = (o.context.support, o.context.top, o.above)
            counts.setdefault(key, {}).setdefault(o.effect, 0)
            counts[key][o.effect] += 1
        self.observed = counts
        self.learned = learned
        self.trust = trust  # the learner's answer stands in for the pair's from this confidence on
        self._asked: dict[tuple[Context, str], EffectAnswer | None] = {}  # one plan asks the same release often

    def effect(self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]) -> EffectAnswer | None:
        """The context's effect for releasing ``above``; None where there is none (a tower of one: the pair's)."""
        if context.support is None:
            return None
        if (context, above) not in self._asked:
            self._asked[(context, above)] = self._effect(context, above, pair)
        return self._asked[(context, above)]

    def _effect(
        self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> EffectAnswer | None:
        seen = self.observed.get((context.support, context.top, above))
        if seen:
            effect = min(seen, key=lambda e: (-seen[e], e))
            return EffectAnswer(effect, seen[effect] / sum(seen.values()), "observed")
        if self.learned is None:
            return None
        guess = self.learned.predict(context, above, pair)
        return guess if guess.confidence >= self.trust else None  # an unsure learner: the pair says more


def observation(row: Mapping[str, object]) -> ContextObservation | None:
    """A written-back stack step's row as a context observation (None: no context, or not a stack step)."""
    if row.get("action") != "stack" or row.get("top") is None or row.get("effect") is None:
        return None
    support = row.get("support")
    context = Context(str(row["top"]), None if support is None else str(support), int(str(row.get("levels", 1))))
    return ContextObservation(context, str(row["other_object"]), str(row["effect"]))


class ContextPredictor(Protocol):
    """A context learner (:class:`roar.planning.adapters.learned.LearnedContext`): the effect for any context."""

    def predict(self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]) -> EffectAnswer:
        """The most probable effect of releasing ``above`` in ``context``, its calibrated confidence, predicted."""
        ...


ContextSource = Callable[[Sequence[str]], ContextEffects]  # objects → their context effects, as of now


def context_planner(effects: Effects, contexts: ContextSource, threshold: float) -> Callable[..., TowerPlan]:
    """A monitor's Planner: each (re-)plan reads the pair effects and the context effects as they are now."""

    def planner(free: Sequence[str], stack: Stack) -> TowerPlan:
        names = [*stack.objects, *free]
        return plan_in_context(free, stack, effects.stack_effects(names), contexts(names), threshold)

    return planner


@dataclass
class _Best:
    steps: list[PlannedStep] | None = None
    key: tuple[int, float] = (10**9, math.inf)


def plan_in_context(
    free: Sequence[str],
    stack: Stack,
    pair: Mapping[tuple[str, str], EffectAnswer],
    contexts: ContextEffects,
    threshold: float,
) -> TowerPlan:
    """The lowest tower (then the least risk, Σ −ln p of predictions) of ``free`` on ``stack``, every order tried."""
    free = list(dict.fromkeys(free))
    if not free:
        return TowerPlan([], stack.levels)
    best = _Best()
    _search(free, stack, pair, contexts, threshold, [], 0.0, best)
    if best.steps is None:
        raise PlanningError(f"no order of {', '.join(free)} makes one tower from the pair and context effects ROAR "
                            f"knows (none of them but tumbled-over, or none confident enough)")  # fmt: skip
    return TowerPlan(best.steps, best.key[0])


def _fact(stack: Stack, above: str, pair: Mapping[tuple[str, str], EffectAnswer], contexts: ContextEffects,
          threshold: float) -> Fact | None:  # fmt: skip
    """What releasing ``above`` onto ``stack`` relies on: the context's effect where there is one, else the pair's."""
    top = stack.top
    assert top is not None
    answer = contexts.effect(Context(top, stack.support, stack.levels), above, pair)
    basis = "context"
    if answer is None:
        answer, basis = pair.get((top, above)), "pair"
    if answer is None or answer.effect not in FACTS:
        return None
    if answer.provenance != "observed" and answer.confidence < threshold:
        return None
    return Fact(top, above, answer.effect, answer.confidence, answer.provenance, basis)


def _search(free: list[str], stack: Stack, pair: Mapping[tuple[str, str], EffectAnswer], contexts: ContextEffects,
            threshold: float, steps: list[PlannedStep], risk: float, best: _Best) -> None:  # fmt: skip
    if (stack.levels, risk) >= best.key:
        return  # levels never go down, nor does the risk: this branch cannot win
    if not free:
        best.steps, best.key = list(steps), (stack.levels, risk)
        return
    for obj in free:
        rest = [o for o in free if o != obj]
        if stack.top is None:
            after = stack.adding(obj, None)
            step = Step("place", (obj, level(stack.levels), level(after.levels)))
            steps.append(PlannedStep(step, obj, None, after.levels))
            _search(rest, after, pair, contexts, threshold, steps, risk, best)
            steps.pop()
            continue
        fact = _fact(stack, obj, pair, contexts, threshold)
        if fact is None:
            continue
        after = stack.adding(obj, fact.effect)
        args = (stack.top, obj, level(stack.levels), level(after.levels)) if fact.effect in RAISES else (stack.top, obj)
        cost = 0.0 if fact.provenance == "observed" else -math.log(max(fact.confidence, 1e-9))
        steps.append(PlannedStep(Step(OPERATORS[fact.effect], args), obj, fact, after.levels))
        _search(rest, after, pair, contexts, threshold, steps, risk + cost, best)
        steps.pop()
