"""Towers planned on context effects where ROAR has them and on pair effects elsewhere (issue 27).

A pair trial releases one object onto another on the bare table. In a tower
the release lands on a stack: the context is the tower's top (the object
aimed at), the object under it (``support``) and the height in levels. The
monitor stores every executed step's context beside its pair
(:func:`roar.planning.tower_monitor.context_row`); this module reads it:

* :class:`ContextEffects` — the effects observed for the same release onto
  the same top over the same support, weighed against what was expected
  there (a Dirichlet posterior: one tumble of a noisy release is evidence,
  not a verdict, so a release may be tried again while its planned effect
  stays at least as likely as not);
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

from roar.planning.model import Domain, Step
from roar.planning.ports import EffectAnswer, Effects
from roar.planning.search import PlanningError
from roar.planning.towers import (
    FACTS,
    RAISES,
    Fact,
    PlannedStep,
    Stack,
    TowerPlan,
    level,
    plan_tower,
    plannable,
    tower_problem,
)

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
    """Context effects for releases onto a tower of two or more objects: what was observed there, weighed
    against what was expected there before (the context learner's calibrated probabilities, else the pair's
    effect at its confidence).

    A tower's outcome is noisy (the release lands a few millimetres off each time), so one tumble in a
    context is evidence, not a verdict: the answer is the posterior of a Dirichlet whose prior is the
    expectation, worth ``prior`` observations, updated with the counts observed in that very context.
    With the default (the expectation counts as one observation), a release that was certain on its pair
    and tumbled once is even (p = 0.5); tumbled twice, it is 2:1 to tumble.
    """

    def __init__(
        self, observed: Sequence[ContextObservation], learned: ContextPredictor | None = None, prior: float = 1.0
    ) -> None:
        counts: dict[tuple[str | None, str, str], dict[str, int]] = {}
        for o in observed:
            key = (o.context.support, o.context.top, o.above)
            counts.setdefault(key, {}).setdefault(o.effect, 0)
            counts[key][o.effect] += 1
        self.observed = counts
        self.learned = learned
        self.prior = prior  # how many observations the expectation is worth
        self._asked: dict[tuple[Context, str], tuple[EffectAnswer, ...]] = {}  # one plan asks the same release often

    @property
    def empty(self) -> bool:
        """No context effect anywhere: nothing observed on a tower of two or more, and no learner."""
        return self.learned is None and all(support is None for support, _, _ in self.observed)

    def effect(self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]) -> EffectAnswer | None:
        """The context's most probable effect for releasing ``above``; None where there is none (a tower of one)."""
        answers = self.answers(context, above, pair)
        return answers[0] if answers else None

    def answers(
        self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> tuple[EffectAnswer, ...]:
        """Every effect the context may give, most probable first (ties: the one observed there more often).

        Empty where the context has nothing to say: a tower of one (the pair trial's own situation), or a
        context never observed with no learner. Provenance: observed where releases there were observed.
        """
        if context.support is None:
            return ()
        if (context, above) not in self._asked:
            self.prefetch([(context, above)], pair)
        return self._asked[(context, above)]

    def prefetch(self, releases: Sequence[tuple[Context, str]], pair: Mapping[tuple[str, str], EffectAnswer]) -> None:
        """Answer these releases now, the learner asked once for all of them (:meth:`answers` then looks them up).

        A plan's search meets hundreds of releases; one model call per release cost seconds of per-call overhead
        per plan, one call for all of them milliseconds.
        """
        todo = list(dict.fromkeys(r for r in releases if r[0].support is not None and r not in self._asked))
        if not todo:
            return
        learned = self.learned.probabilities_many(todo, pair) if self.learned is not None else [None] * len(todo)
        for (context, above), expected in zip(todo, learned, strict=True):
            self._asked[(context, above)] = self._answers(context, above, pair, expected)

    def _answers(
        self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer],
        learned: Mapping[str, float] | None,
    ) -> tuple[EffectAnswer, ...]:  # fmt: skip
        seen = self.observed.get((context.support, context.top, above), {})
        if learned is not None:
            expected = dict(learned)
        elif (known := pair.get((context.top, above))) is not None and seen:
            rest = (1.0 - known.confidence) / (len(EFFECTS) - 1)  # its effect at its confidence, the rest shared
            expected = {e: known.confidence if e == known.effect else rest for e in EFFECTS}
        elif seen:
            expected = {}
        else:
            return ()
        weights = {e: self.prior * expected.get(e, 0.0) + seen.get(e, 0) for e in {*expected, *seen}}
        total = sum(weights.values())
        order = sorted(weights, key=lambda e: (-weights[e], -seen.get(e, 0), e))
        provenance = "observed" if seen else "predicted"
        return tuple(EffectAnswer(e, weights[e] / total, provenance) for e in order if weights[e] > 0)


def observation(row: Mapping[str, object]) -> ContextObservation | None:
    """A written-back stack step's row as a context observation (None: no context, or not a stack step)."""
    if row.get("action") != "stack" or row.get("top") is None or row.get("effect") is None:
        return None
    support = row.get("support")
    context = Context(str(row["top"]), None if support is None else str(support), int(str(row.get("levels", 1))))
    return ContextObservation(context, str(row["other_object"]), str(row["effect"]))


class ContextPredictor(Protocol):
    """A context learner (:class:`roar.planning.adapters.learned.LearnedContext`): the effect for any context."""

    def probabilities(
        self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> Mapping[str, float]:
        """The calibrated probability of each effect of releasing ``above`` in ``context``."""
        ...

    def probabilities_many(
        self, releases: Sequence[tuple[Context, str]], pair: Mapping[tuple[str, str], EffectAnswer]
    ) -> Sequence[Mapping[str, float]]:
        """:meth:`probabilities` of each (context, released object), in one call."""
        ...


ContextSource = Callable[[Sequence[str]], ContextEffects]  # objects → their context effects, as of now


def context_planner(
    effects: Effects, contexts: ContextSource, threshold: float, domain: Domain | None = None
) -> Callable[..., TowerPlan]:
    """A monitor's Planner: each (re-)plan reads the pair effects and the context effects as they are now.

    With ``domain``, a (re-)plan for which the knowledge has no context effect at all (nothing observed, no
    calibrated learner) is the pair planner's (:func:`roar.planning.towers.plan_tower`, the PDDL search): the
    same plan as before issue 27 from a database without context, every step's basis ``pair``.
    """

    def planner(free: Sequence[str], stack: Stack) -> TowerPlan:
        names = [*stack.objects, *free]
        pair = effects.stack_effects(names)
        known = contexts(names)
        if domain is not None and known.empty:
            return plan_tower(domain, free, plannable(pair, threshold), stack)
        return plan_in_context(free, stack, pair, known, threshold)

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
    contexts.prefetch(reachable(free, stack), pair)
    _search(free, stack, pair, contexts, threshold, [], 0.0, best)
    if best.steps is None:
        raise PlanningError(f"no order of {', '.join(free)} makes one tower from the pair and context effects ROAR "
                            f"knows (none of them but tumbled-over, or none confident enough)")  # fmt: skip
    levels = best.key[0]
    facts = {(s.fact.below, s.fact.above): s.fact for s in best.steps if s.fact is not None}
    # the task of the facts the plan relies on, at its height: what --validate checks and --pddl-out writes;
    # every order was searched, so no lower bound has a plan
    task = tower_problem(free, facts, levels, stack)
    return TowerPlan(best.steps, levels, task, list(range(max(stack.levels, 1), levels)))


def reachable(free: Sequence[str], stack: Stack) -> list[tuple[Context, str]]:
    """Every release onto a tower of two or more that a search of ``free`` on ``stack`` may meet: the tops, the
    supports and the heights it can reach (an effect adds a level or none), each with every free object above."""
    tops = [*([stack.top] if stack.top is not None else []), *free]
    supports = [*stack.objects[-2:], *free]
    heights = range(max(stack.levels, 1), stack.levels + len(free) + 1)
    return [(Context(top, support, levels), above)
            for top in tops for support in supports if support != top
            for levels in heights for above in free if above not in (top, support)]  # fmt: skip


def _fact(stack: Stack, above: str, pair: Mapping[tuple[str, str], EffectAnswer], contexts: ContextEffects,
          threshold: float) -> Fact | None:  # fmt: skip
    """What releasing ``above`` onto ``stack`` relies on: the context's effect where there is one, else the pair's.

    The context's most probable effect the domain can plan (tumbled-over has no operator), if it reaches
    ``threshold``: the calibrated bar for a prediction, and an observed context is a posterior, not a
    certainty, so it too must reach it. Else the pair's effect (observed, or predicted at ``threshold``),
    at the probability the context gives it where the context has any: the search's risk then says how
    likely the pair's effect is in this tower, and an order whose releases the context doubts loses to one
    it does not, at the same height.
    """
    top = stack.top
    assert top is not None
    answers = contexts.answers(Context(top, stack.support, stack.levels), above, pair)
    fit = [a for a in answers if a.effect in FACTS and a.confidence >= threshold]
    if fit:
        return Fact(top, above, fit[0].effect, fit[0].confidence, fit[0].provenance, "context")
    answer = pair.get((top, above))
    if answer is None or answer.effect not in FACTS:
        return None
    if answer.provenance != "observed" and answer.confidence < threshold:
        return None
    here = next((a.confidence for a in answers if a.effect == answer.effect), None)
    if here is not None:  # the context doubts the pair's effect here: as likely as the context says, at most
        return Fact(top, above, answer.effect, min(answer.confidence, here), "predicted", "pair")
    return Fact(top, above, answer.effect, answer.confidence, answer.provenance, "pair")  # no word on it here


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
        cost = 0.0 if fact.provenance == "observed" and fact.basis == "pair" else -math.log(max(fact.confidence, 1e-9))
        steps.append(PlannedStep(Step(OPERATORS[fact.effect], args), obj, fact, after.levels))
        _search(rest, after, pair, contexts, threshold, steps, risk + cost, best)
        steps.pop()
