"""The monitor on the in-memory ports: no database, no server (the fast tier's monitor tests).

The same monitor runs against the database and the REST API in
test_monitor.py; here its decisions and its messages are checked alone.
"""

from __future__ import annotations

import csv

import pytest

from roar.db.seed import PREDICATES_FILE
from roar.planning.adapters.memory import MemoryKnowledge, MemoryReplacements, MemoryWriteBack
from roar.planning.execute import TurnsFalse, Unavailable
from roar.planning.language import load_domain, load_problem
from roar.planning.model import Literal
from roar.planning.monitor import monitor
from roar.planning.ports import Answer, Cell, ReplacementError
from tests.conftest import REPO

DATA = REPO / "roar" / "planning" / "data"
SCENE = ["carrot", "hand", "table", "board", "knife", "jar", "sand", "bowl", "spoon"]


def salad_knowledge(extra: dict[tuple[str, str, str | None], Answer]) -> MemoryKnowledge:
    """The salad's predicate mapping, the recipe's facts as observations, and ``extra``."""
    with PREDICATES_FILE.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    cells = {r["predicate"]: Cell(r["predicate"], r["action"], r["role"] or None) for r in rows}
    by_name = {name.lower(): cell for name, cell in cells.items()}
    answers = {}
    for fact in load_problem(DATA / "salad.problem").init:
        cell = by_name.get(fact.predicate.lower())
        if cell is not None:
            answers[(fact.args[0], cell.action, cell.role)] = Answer(1.0 if fact.positive else 0.0, "observed")
    return MemoryKnowledge(cells, {**answers, **extra})


def run(scene: list[str], knowledge: MemoryKnowledge, min_confidence: float = 0.5):
    domain, problem = load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")
    return monitor(domain, problem, scene, knowledge, MemoryReplacements(knowledge), 0.9, min_confidence)


CARROT = {
    ("carrot", "pick place", None): Answer(1.0, "observed"),
    ("carrot", "cut", None): Answer(1.0, "observed"),
    ("carrot", "drop", None): Answer(0.3, "predicted"),
}
BANANA = {("banana", action, None): Answer(1.0, "observed") for action in ("pick place", "cut", "drop")}


def test_the_object_that_affords_what_the_plan_needs_replaces_the_missing_one():
    report = run(["banana", *SCENE], salad_knowledge({**CARROT, **BANANA}))
    assert [(r.missing, r.chosen) for r in report.replacements] == [("cucumber", "banana")]
    assert report.execution.ok


def test_when_nothing_qualifies_the_error_names_the_candidates_the_cells_and_the_bar():
    with pytest.raises(ReplacementError) as failure:
        run(SCENE, salad_knowledge(CARROT))
    message = str(failure.value)
    assert "nothing in the scene can replace cucumber" in message
    assert "carrot" in message and "cutObj" in message and "0.5" in message and "--min-confidence" in message


def test_a_lower_bar_lets_the_doubtful_candidate_through_and_the_plan_then_fails_on_its_unknown_fact():
    with pytest.raises(ReplacementError) as failure:
        run(SCENE, salad_knowledge(CARROT), min_confidence=0.2)
    message = str(failure.value)
    assert "no candidate for cucumber lets the task be planned again: carrot" in message and "0.9" in message


# ------------------------------------------------------------------ failures at execution time, repaired
CLEAVER = {("cleaver", "cut", "with"): Answer(1.0, "observed")}


def run_failing(scene, knowledge, script, write_back=None):
    domain, problem = load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")
    return monitor(domain, problem, scene, knowledge, MemoryReplacements(knowledge), 0.9, 0.5, script, write_back)


def test_a_knife_that_does_not_cut_is_replaced_mid_plan_and_the_rest_re_planned_from_the_current_state():
    write_back = MemoryWriteBack()
    knowledge = salad_knowledge({**BANANA, **CLEAVER})
    report = run_failing(["banana", "cleaver", *SCENE], knowledge, [TurnsFalse(Literal("cutWith", ("knife",)))],
                         write_back)  # fmt: skip
    [repair] = report.repairs
    assert (repair.step, str(repair.failed), repair.cause) == (2, "cut(banana,knife,board)", "cutWith(knife) is false")
    assert repair.replacement is not None and repair.replacement.chosen == "cleaver"
    assert repair.replacement.required == ["cutWith"]
    assert str(repair.repaired[0]) == "cut(banana,cleaver,board)"
    assert Literal("on", ("banana", "board")) in repair.task.init  # the step done stays done
    assert Literal("cutWith", ("knife",), False) in repair.task.init  # and what the failure taught is known
    done = [str(s) for s in report.execution.done]
    assert report.execution.ok and done[:2] == ["pick_place(banana,hand,table,board)", "cut(banana,cleaver,board)"]
    failure = write_back.recorded[1]
    assert (failure.step, failure.observed, failure.deviated, failure.table) == (
        2, "cutWith(knife) is false", True, "action_object")  # fmt: skip
    assert failure.rows == ({"action": "cut", "role": "with", "object": "knife", "relation": False},)
    assert [r.observed for r in write_back.recorded].count("done") == len(report.execution.done)


def test_an_object_gone_mid_plan_is_replaced_starting_where_it_started():
    carrot = {("carrot", action, None): Answer(1.0, "observed") for action in ("pick place", "cut", "drop")}
    knowledge = salad_knowledge({**BANANA, **carrot})
    report = run_failing(["banana", *SCENE], knowledge, [Unavailable("banana", at=2)])
    [repair] = report.repairs
    assert repair.cause == "banana is unavailable" and repair.replacement.chosen == "carrot"
    assert sorted(repair.replacement.required) == ["PPobj", "cutObj", "dropObj"]
    assert str(repair.repaired[0]) == "pick_place(carrot,hand,table,board)"
    assert Literal("cut", ("carrot",)) in repair.task.goal and "banana" not in repair.task.objects
    assert report.execution.ok


def test_when_nothing_can_take_over_the_failed_role_the_error_says_so():
    with pytest.raises(ReplacementError, match="nothing in the scene can take over from knife for cutWith"):
        run_failing(["banana", *SCENE], salad_knowledge(BANANA), [TurnsFalse(Literal("cutWith", ("knife",)))])


def test_a_plan_that_fails_on_its_own_gap_is_reported_not_repaired():
    """A fact the plan needs is not known at all: that is the plan's error, not the world's."""
    report = run_failing(["banana", *SCENE], salad_knowledge(BANANA), [])
    assert report.execution.ok and report.repairs == []


def test_without_a_predicate_mapping_the_error_says_to_seed():
    empty = MemoryKnowledge({}, {})
    with pytest.raises(ReplacementError, match=r"cucumber is missing.*roar\.predicate\. Run `roar seed`"):
        run(SCENE, empty)


def test_a_candidate_roar_knows_nothing_of_is_named_as_unknown_not_as_unlikely():
    unknown = r"ROAR knows nothing of mug: store observations first, or its WordNet categories \(`roar import wordnet"
    with pytest.raises(ReplacementError, match=unknown):
        run([*SCENE[1:], "mug"], salad_knowledge({}))  # the carrot gone: the mug is the only spare object


def test_a_scene_without_a_spare_object_says_to_add_one():
    """Named once, with every object of the plan the scene lacks (the message once repeated "no candidate")."""
    with pytest.raises(ReplacementError, match=r"already has a role in the plan\. Missing from --scene: cucumber; "
                                               r"add objects that could stand in for them$"):  # fmt: skip
        run([o for o in SCENE if o != "carrot"], salad_knowledge({}))
