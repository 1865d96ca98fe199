"""Tower planning on stack effects: the seed's Fig. 6 and 7, H relaxed until a plan exists, what is never planned."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from roar.planning import pddl
from roar.planning.ports import EffectAnswer
from roar.planning.search import PlanningError
from roar.planning.towers import Stack, plan_tower, plannable, tower_domain

CUPS = ["cup-xl", "cup-large", "cup-small"]  # widest first


def observed(effect: str) -> EffectAnswer:
    return EffectAnswer(effect, 1.0, "observed")


def cups_and_ball() -> dict[tuple[str, str], EffectAnswer]:
    """A narrower cup goes into a wider one, a wider one piles on a narrower; the ball goes into any cup."""
    answers = {}
    for i, below in enumerate(CUPS):
        for j, above in enumerate(CUPS):
            if i != j:
                answers[(below, above)] = observed("inserted-in" if j > i else "piled-up")
        answers[(below, "ball")] = observed("inserted-in")
        answers[("ball", below)] = observed("tumbled-over")
    return answers


def test_cups_nest_from_the_widest_and_the_ball_goes_last_one_level_high():
    """The seed's Fig. 6: S4, H1."""
    tower = plan_tower(tower_domain(), ["ball", "cup-small", "cup-xl", "cup-large"], plannable(cups_and_ball(), 0.5))
    assert tower.levels == 1 and tower.relaxed == []
    assert [s.above for s in tower.steps] == ["cup-xl", "cup-large", "cup-small", "ball"]
    assert [s.effect for s in tower.steps] == [None, "inserted-in", "inserted-in", "inserted-in"]
    assert [s.levels for s in tower.steps] == [1, 1, 1, 1]


def test_a_solid_object_relaxes_the_height_to_two():
    """The seed's Fig. 7: with a solid object no tower of height 1 exists, so H is relaxed to 2."""
    answers = cups_and_ball()
    for cup in CUPS:
        answers[(cup, "salt")] = observed("inserted-in" if cup != "cup-small" else "piled-up")
        answers[("salt", cup)] = observed("piled-up")
    answers[("salt", "ball")] = observed("piled-up")
    objects = ["ball", "salt", *CUPS]
    tower = plan_tower(tower_domain(), objects, plannable(answers, 0.5))
    assert tower.levels == 2 and tower.relaxed == [1]
    assert sorted(s.above for s in tower.steps) == sorted(objects)
    assert tower.steps[-1].levels == 2


def test_tumbled_over_and_unknown_pairs_are_never_planned():
    """A tower of b on a would rely on a tumble, one with c on anything on pairs ROAR knows nothing of."""
    answers = {("a", "b"): observed("tumbled-over"), ("b", "a"): observed("piled-up")}
    tower = plan_tower(tower_domain(), ["a", "b"], plannable(answers, 0.5))
    assert [str(s.step) for s in tower.steps] == ["place(b,h0,h1)", "pile(b,a,h1,h2)"]
    with pytest.raises(
        PlanningError,
        match=r"no tower holds every object.*releasing b or c onto any other of a, b, c; only one of them can go first",
    ):
        plan_tower(tower_domain(), ["a", "b", "c"], plannable(answers, 0.5))


def test_predictions_below_the_threshold_or_in_observed_only_mode_are_not_facts():
    answers = {("a", "b"): EffectAnswer("inserted-in", 0.6, "predicted"), ("b", "a"): observed("piled-up")}
    assert plan_tower(tower_domain(), ["a", "b"], plannable(answers, 0.5)).levels == 1
    assert plan_tower(tower_domain(), ["a", "b"], plannable(answers, 0.7)).levels == 2
    assert plan_tower(tower_domain(), ["a", "b"], plannable(answers, 0.5, observed_only=True)).levels == 2


def test_among_towers_of_the_same_height_the_one_relying_least_on_predictions_wins():
    """Both orders give height 1; the confident one is chosen whichever object comes first in the list."""
    answers = {("a", "b"): EffectAnswer("inserted-in", 0.55, "predicted"), ("b", "a"): observed("inserted-in")}
    for objects in (["a", "b"], ["b", "a"]):
        tower = plan_tower(tower_domain(), objects, plannable(answers, 0.5))
        assert [s.above for s in tower.steps] == ["b", "a"]
        assert tower.steps[1].reliance() == "inserted-in (pair observed, p = 1.00)"


def test_a_re_plan_starts_from_the_tower_as_it_stands():
    """Two levels already, cup-large on top: the ball goes in, the height stays."""
    answers = cups_and_ball()
    stack = Stack(("box", "cup-large"), 2)
    tower = plan_tower(tower_domain(), ["ball"], plannable(answers, 0.5), stack)
    assert [str(s.step) for s in tower.steps] == ["insert(cup-large,ball)"]
    assert tower.levels == 2 and tower.steps[0].levels == 2
    with pytest.raises(ValueError, match="already in the tower: cup-large"):
        plan_tower(tower_domain(), ["cup-large"], {}, stack)


def test_the_tower_task_is_valid_pddl_for_unified_planning_and_pyperplan_agrees():
    domain = tower_domain()
    tower = plan_tower(domain, ["ball", *CUPS], plannable(cups_and_ball(), 0.5))
    assert tower.task is not None
    text = pddl.domain_pddl(domain, tower.task)
    assert "(:action insert" in text and "(k_inserts ?below ?above)" in text
    check = pddl.check_with_unified_planning(domain, tower.task, [s.step for s in tower.steps])
    assert check.valid, check.reason
    assert check.external_length == len(tower.steps)


PLAN_IN_A_FRESH_PROCESS = """
from roar.planning.ports import EffectAnswer
from roar.planning.towers import plan_tower, plannable, tower_domain
names = ["box-a", "box-b", "box-c", "box-d"]
answers = {(b, a): EffectAnswer("piled-up", 1.0, "observed") for b in names for a in names if a != b}
print([str(s.step) for s in plan_tower(tower_domain(), names, plannable(answers, 0.5)).steps])
"""


def test_the_same_task_gives_the_same_plan_in_every_process():
    """Every order of four boxes is a plan of the same height and risk; which one is found may not depend on the
    process's string hashing (it once did: the grounding walked a set), so a run can be repeated and compared."""
    plans = set()
    for seed in ("0", "1", "2", "3"):
        done = subprocess.run([sys.executable, "-c", PLAN_IN_A_FRESH_PROCESS], capture_output=True, text=True,
                              env={**os.environ, "PYTHONHASHSEED": seed}, check=True)  # fmt: skip
        plans.add(done.stdout.strip())
    assert plans == {"['place(box-a,h0,h1)', 'pile(box-a,box-b,h1,h2)', 'pile(box-b,box-c,h2,h3)', "
                     "'pile(box-c,box-d,h3,h4)']"}  # fmt: skip
