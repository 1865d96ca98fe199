"""The planner on its own: parser round trip, Figure 3.7, clear failures, executor, external validation."""

from __future__ import annotations

import pytest

from roar.planning.execute import execute
from roar.planning.language import PlanningSyntaxError, load_domain, load_problem, parse_domain, parse_problem
from roar.planning.model import Literal, Step
from roar.planning.pddl import check_with_unified_planning
from roar.planning.search import PlanningError, plan
from tests.conftest import REPO

DATA = REPO / "roar" / "planning" / "data"
FIGURE_3_7 = [
    "pick_place(cucumber,hand,table,board)",
    "cut(cucumber,knife,board)",
    "pour(sand,hand,jar,bowl)",
    "drop(cucumber,hand,board,bowl)",
    "stir(bowl,spoon)",
]
FIGURE_3_6_CUT = (
    "action cut(?obj, ?with, ?on){ preconds: K(cutObj(?obj)) & K(on(?obj, ?on)) & K(!cut(?obj)) & "
    "K(cutWith(?with)) & K(cutOn(?on)) effects: add(Kf, cut(?obj)) }"
)


@pytest.fixture(scope="module")
def salad():
    return load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")


def test_the_figure_3_6_operators_round_trip(salad):
    domain, _ = salad
    assert str(parse_domain(FIGURE_3_6_CUT)) == FIGURE_3_6_CUT
    assert parse_domain(str(domain)) == domain
    cut = domain.action("cut")
    assert cut.params == ("?obj", "?with", "?on")
    assert Literal("cut", ("?obj",), False) in cut.preconds
    assert [str(e) for e in domain.action("pick_place").effects] == [
        "add(Kf, !on(?obj, ?from))",
        "add(Kf, on(?obj, ?to))",
    ]


def test_del_effects_parse_and_forget():
    domain = parse_domain("action forget(?x){ preconds: K(seen(?x)) effects: del(Kf, seen(?x)) }")
    assert domain.action("forget").effects[0].op == "del"


def test_syntax_errors_name_the_place():
    with pytest.raises(PlanningSyntaxError, match="line 1, column"):
        parse_domain("action cut(?obj){ preconds: K(cutObj(?obj) effects: add(Kf, cut(?obj)) }")
    with pytest.raises(PlanningSyntaxError, match="undeclared parameter"):
        parse_domain("action cut(?obj){ preconds: K(cutWith(?with)) effects: add(Kf, cut(?obj)) }")


def test_the_planner_finds_the_plan_of_figure_3_7(salad):
    domain, problem = salad
    assert [str(s) for s in plan(domain, problem)] == FIGURE_3_7


def test_unknown_is_not_false(salad):
    """K(!cut(cucumber)) must be known: without the fact, cut is not applicable."""
    domain, problem = salad
    without = problem.with_init([lit for lit in problem.init if lit != Literal("cut", ("cucumber",), False)])
    with pytest.raises(PlanningError, match=r"nothing can make K\(cut\(cucumber\)\) known"):
        plan(domain, without)


def test_an_unreachable_goal_is_a_clear_error(salad):
    domain, problem = salad
    no_knife = problem.with_init([lit for lit in problem.init if lit.predicate != "cutWith"])
    with pytest.raises(PlanningError, match="goal is unreachable"):
        plan(domain, no_knife)


def test_the_executor_checks_preconditions_and_reports_the_first_failure(salad):
    domain, problem = salad
    good = plan(domain, problem)
    assert execute(domain, problem, good).ok
    swapped = [good[1], good[0], *good[2:]]  # cut before the cucumber is on the board
    report = execute(domain, problem, swapped)
    assert report.failed_at == 0 and report.unmet == [Literal("on", ("cucumber", "board"))]
    assert not execute(domain, problem, good[:-1]).goal_reached


def test_unified_planning_validates_our_plan_and_pyperplan_agrees_on_length(salad):
    domain, problem = salad
    steps = plan(domain, problem)
    check = check_with_unified_planning(domain, problem, steps)
    assert check.valid and check.external_length == len(steps)
    broken = check_with_unified_planning(domain, problem, [Step("stir", ("bowl", "knife")), *steps])
    assert not broken.valid


def test_problem_renaming_swaps_an_object_everywhere(salad):
    _, problem = salad
    renamed = problem.renamed("cucumber", "banana")
    assert "cucumber" not in renamed.objects and "banana" in renamed.objects
    assert Literal("on", ("banana", "table")) in renamed.init and Literal("cut", ("banana",)) in renamed.goal


def test_problem_with_variables_is_rejected():
    with pytest.raises(PlanningSyntaxError, match="has variables"):
        parse_problem("problem p { objects: a init: K(on(?x, a)) goal: K(on(a, a)) }")


def test_a_misspelt_object_is_named():
    with pytest.raises(PlanningSyntaxError, match=r"undeclared object.s. cucumbr"):
        parse_problem("problem p { objects: cucumber, table init: K(on(cucumbr, table)) goal: K(on(cucumber, table)) }")


def test_among_equally_short_plans_the_one_relying_least_on_predictions_wins():
    domain, problem = load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")
    hand_stirs = Literal("stirWith", ("hand",))
    believed = problem.with_init([*problem.init, hand_stirs], {hand_stirs: 0.95})  # predicted, above the bar
    steps = [str(step) for step in plan(domain, believed)]
    assert steps == FIGURE_3_7  # the recipe's spoon, not the predicted hand declared before it
    only_the_hand = believed.with_init([lit for lit in believed.init if lit.predicate != "stirWith" or
                                        lit.args != ("spoon",)], {hand_stirs: 0.95})  # fmt: skip
    assert [str(s) for s in plan(domain, only_the_hand)][-1] == "stir(bowl,hand)"  # risk never blocks a plan
