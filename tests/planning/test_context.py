"""Issue 27's planner on the memory ports: context effects where they exist, pair effects elsewhere.

The world is scripted: releasing ``c`` onto ``b`` that lies in ``a`` piles up, though the pair trial of
(b, c) on the bare table says inserted-in (the case pair trials cannot show). The physics of recovery is
tested in tests/test_towers.py.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pytest

from roar.planning.adapters.learned import LearnedContext
from roar.planning.adapters.memory import MemoryEffects, MemoryWriteBack, NoWait
from roar.planning.context import Context, ContextEffects, ContextObservation, context_planner, plan_in_context
from roar.planning.ports import EffectAnswer
from roar.planning.search import PlanningError
from roar.planning.tower_monitor import Released, build_tower
from roar.planning.towers import Stack

PAIRS = {("a", "b"): "inserted-in", ("b", "c"): "inserted-in", ("a", "c"): "inserted-in", ("c", "b"): "tumbled-over"}
IN_CONTEXT = {("a", "b", "c"): "piled-up"}  # (support, top, released) → what the tower does


class ContextWorld:
    """Releases answer from ``IN_CONTEXT`` first, then ``PAIRS``; a tumble leaves the tower as it was."""

    def __init__(self) -> None:
        self.tower: list[str] = []

    def place(self, obj: str) -> Released:
        self.tower = [obj]
        return Released(None, None, 0.1)

    def release(self, obj: str) -> Released:
        support = self.tower[-2] if len(self.tower) > 1 else None
        effect = IN_CONTEXT.get((support, self.tower[-1], obj)) or PAIRS.get((self.tower[-1], obj), "tumbled-over")
        onto = self.tower[-1]
        if effect != "tumbled-over":
            self.tower.append(obj)
        return Released(onto, effect, 0.1 * len(self.tower), {"objects_below": float(len(self.tower) - 1)})

    def unstack(self) -> Released:
        self.tower.pop()
        return Released(self.tower[-1] if self.tower else None, "lifted-off", 0.1 * len(self.tower), {})


def observed(pairs: Mapping[tuple[str, str], str]) -> dict[tuple[str, str], EffectAnswer]:
    return {pair: EffectAnswer(effect, 1.0, "observed") for pair, effect in pairs.items()}


def test_a_re_plan_uses_the_context_effect_just_learned():
    effects = MemoryEffects(observed(PAIRS))
    write_back = MemoryWriteBack(effects)
    planner = context_planner(effects, lambda _: ContextEffects(write_back.context), threshold=0.5)
    run = build_tower(["c", "b", "a"], planner, ContextWorld(), write_back, NoWait(), recover=True)
    first, replan = run.plans
    assert [s.above for s in first.steps] == ["a", "b", "c"] and first.levels == 1  # every pair says inserted-in
    deviation = run.steps[2]
    assert (deviation.expected, deviation.observed, deviation.levels) == ("inserted-in", "piled-up", 2)
    assert run.steps[3].removal and run.steps[3].observed == "lifted-off"
    assert write_back.context[0] == ContextObservation(Context("a", None, 1), "b", "inserted-in")
    assert write_back.context[1] == ContextObservation(Context("b", "a", 1), "c", "piled-up")
    [step] = replan.steps  # c onto b in a: the context observation, not the pair trial that said inserted-in
    assert (step.above, step.effect, step.fact.basis, step.fact.provenance) == ("c", "piled-up", "context",
                                                                                 "observed")  # fmt: skip
    assert step.reliance() == "piled-up (context observed, p = 0.50)"  # one pile against the pair trial's certainty
    assert run.complete and run.replans == 1 and run.stack.levels == 2 and not run.steps[-1].deviated
    assert effects.answers[("b", "c")] == EffectAnswer("inserted-in", 1.0, "observed")  # the pair trial stays


def test_a_tower_of_one_is_planned_on_the_pair_and_a_taller_one_on_the_context():
    contexts = ContextEffects([ContextObservation(Context("b", "a", 1), "c", "piled-up")])
    plan = plan_in_context(["b", "c"], Stack(("a",), 1, (True,)), observed(PAIRS), contexts, 0.5)
    assert [(s.above, s.effect, s.fact.basis) for s in plan.steps] == [("b", "inserted-in", "pair"),
                                                                      ("c", "piled-up", "context")]  # fmt: skip
    assert plan.levels == 2


def test_one_tumble_in_a_context_is_evidence_and_two_make_another_order_win():
    """The pair says c piles onto b with certainty; the tower's release is noisy: tried again after one tumble,
    after two only as a last resort (an order of the same height the context does not doubt goes first)."""
    pairs = observed({("a", "b"): "piled-up", ("b", "c"): "piled-up"})
    tumble = ContextObservation(Context("b", "a", 2), "c", "tumbled-over")
    stack = Stack(("a", "b"), 2, (True, True))
    [step] = plan_in_context(["c"], stack, pairs, ContextEffects([tumble]), 0.5).steps
    assert (step.effect, step.fact.basis, round(step.fact.confidence, 2)) == ("piled-up", "context", 0.5)
    twice = ContextEffects([tumble, tumble])
    assert twice.effect(Context("b", "a", 2), "c", pairs) == EffectAnswer("tumbled-over", 2 / 3, "observed")
    [step] = plan_in_context(["c"], stack, pairs, twice, 0.5).steps  # the only way to get c in: at its odds
    assert (step.fact.basis, step.reliance()) == ("pair", "piled-up (pair predicted, p = 0.33)")
    more = {**pairs, **observed({("b", "d"): "piled-up", ("d", "c"): "piled-up", ("c", "d"): "piled-up"})}
    plan = plan_in_context(["c", "d"], stack, more, twice, 0.5)
    assert [s.above for s in plan.steps] == ["d", "c"] and plan.levels == 4
    with pytest.raises(PlanningError):  # tumbled-over is never planned, whatever the context says
        plan_in_context(["c"], stack, observed({("b", "c"): "tumbled-over"}), ContextEffects([tumble]), 0.5)


class FixedLearner:
    def __init__(self) -> None:
        self.asked: list[int] = []  # releases per call

    def probabilities(self, context: Context, above: str, pair: Mapping[tuple[str, str], EffectAnswer]) -> dict:
        return self.probabilities_many([(context, above)], pair)[0]

    def probabilities_many(self, releases: Sequence[tuple[Context, str]], pair: Mapping) -> list[dict]:
        self.asked.append(len(releases))
        return [{"piled-up": 0.7, "tumbled-over": 0.3} for _ in releases]


def test_a_plan_asks_the_learner_once_for_every_release_its_search_may_meet():
    """One batched call per plan (a call per release cost seconds a plan): a release the search met outside the
    batch would be a second call. From the table, and from a tower already two high (a re-plan)."""
    for free, stack in ((["a", "b", "c", "d"], Stack()), (["c", "d"], Stack(("a", "b"), 2))):
        learner = FixedLearner()
        plan = plan_in_context(free, stack, observed(PAIRS), ContextEffects([], learner), 0.5)
        assert [s.above for s in plan.steps if s.fact is not None and s.fact.basis == "context"]
        assert len(learner.asked) == 1 and learner.asked[0] > 0


def test_a_context_never_seen_is_answered_by_the_learner_and_says_so():
    contexts = ContextEffects([], FixedLearner())
    plan = plan_in_context(["a", "b", "c"], Stack(), observed(PAIRS), contexts, 0.5)
    second = plan.steps[2]
    assert (second.fact.basis, second.fact.provenance, second.effect) == ("context", "predicted", "piled-up")
    assert second.reliance() == "piled-up (context predicted, p = 0.70)"


def test_the_context_learner_learns_from_the_observations_and_the_pair_effect():
    """Piles onto a tall tower tumble; the pair says piled-up: fitted on such releases, it predicts the tumble."""
    features = {name: np.array([float(k)]) for k, name in enumerate("abcdefgh")}
    pair = {(t, o): EffectAnswer("piled-up", 1.0, "observed") for t in features for o in features if t != o}
    seen = []
    for k, (support, top, above) in enumerate([("a", "b", "c"), ("b", "c", "d"), ("c", "d", "e"), ("d", "e", "f")] * 3):
        levels = 1 + k % 4
        seen.append(ContextObservation(Context(top, support, levels), above, "tumbled-over" if levels >= 3 else
                                       "piled-up"))  # fmt: skip
    learned = LearnedContext.fit(seen, pair, features)
    assert learned is not None
    assert learned.predict(Context("g", "f", 4), "h", pair).effect == "tumbled-over"
    assert learned.predict(Context("g", "f", 1), "h", pair).effect == "piled-up"


def test_a_learner_that_cannot_calibrate_is_no_learner_yet():
    """One effect observed: fitted, it would answer it with certainty everywhere; the pairs answer instead."""
    features = {name: np.array([float(k)]) for k, name in enumerate("abcd")}
    pair = {(t, o): EffectAnswer("piled-up", 1.0, "observed") for t in features for o in features if t != o}
    seen = [ContextObservation(Context("b", "a", 2), "c", "tumbled-over")] * 3
    assert LearnedContext.fit(seen, pair, features) is None
