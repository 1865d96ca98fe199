"""The monitor on the in-memory ports: no database, no server (the fast tier's monitor tests).

The same monitor runs against the database and the REST API in
test_monitor.py; here its decisions and its messages are checked alone.
"""

from __future__ import annotations

import csv

import pytest

from roar.db.seed import PREDICATES_FILE
from roar.planning.adapters.memory import MemoryKnowledge, MemoryReplacements
from roar.planning.language import load_domain, load_problem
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
