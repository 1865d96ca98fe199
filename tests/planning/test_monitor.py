"""The monitor with ROAR: affordances from the database, replacement over real HTTP, `roar import domain`."""

from __future__ import annotations

from typer.testing import CliRunner

from roar.api.serve import serving
from roar.cli import app
from roar.db import execution
from roar.db.connect import connect
from roar.db.importer import import_file
from roar.db.predicates import load_predicates
from roar.db.seed import DATA_DIR, PREDICATES_FILE, import_planner_facts
from roar.planning.adapters.database import DatabaseKnowledge, DatabaseWriteBack
from roar.planning.adapters.http import HttpReplacements
from roar.planning.execute import TurnsFalse
from roar.planning.language import load_domain, load_problem
from roar.planning.model import Literal
from roar.planning.monitor import monitor
from roar.planning.pddl import check_with_unified_planning
from tests.api.conftest import insert_predictions, seeded_api
from tests.conftest import REPO

DATA = REPO / "roar" / "planning" / "data"
SCENE = ["banana", "carrot", "hand", "table", "board", "knife", "jar", "sand", "bowl", "spoon"]
runner = CliRunner()


def prepare(settings, table_3_1: bool = True) -> None:
    """The salad's predicates, the recipe's affordances (roar import domain), and optionally Table 3.1."""
    with connect(settings, "client") as conn:
        load_predicates(conn, PREDICATES_FILE)
        if table_3_1:
            import_file(conn, DATA_DIR / "table_3_1.tsv", "action_object", "planner")
        recipe = load_problem(DATA / "salad.problem")
        import_planner_facts(conn, recipe.name, recipe.init)


def run_monitor(settings, url):
    domain, problem = load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")
    with connect(settings, "client") as conn:
        return monitor(domain, problem, SCENE, DatabaseKnowledge(conn), HttpReplacements(url), 0.9)


def test_import_domain_writes_the_problems_affordance_facts(db, env_for):
    env_for(db)
    with connect(db, "client") as conn:
        load_predicates(conn, PREDICATES_FILE)
    result = runner.invoke(app, ["import", "domain", str(DATA / "salad.problem")])
    assert result.exit_code == 0, result.output
    with connect(db, "client") as conn:
        rows = conn.execute(
            "SELECT object, action, role, relation, source FROM roar.action_object ORDER BY object, action, role"
        ).fetchall()
    assert ("knife", "cut", "with", True, "planner") in rows
    assert ("cucumber", "pick place", None, True, "planner") in rows
    assert ("spoon", "stir", "with", True, "planner") in rows
    assert len(rows) == 14  # the problem's 14 affordance facts, nothing else


def test_the_monitor_replaces_the_cucumber_with_the_banana_from_observations(db):
    prepare(db)
    with serving(db) as url:
        report = run_monitor(db, url)
    assert report.missing == ["cucumber"]
    [replacement] = report.replacements
    assert replacement.chosen == "banana" and replacement.required == ["PPobj", "cutObj", "dropObj"]
    assert {e["provenance"] for e in replacement.evidence} == {"observed"}
    assert [str(s) for s in report.updated][:2] == ["pick_place(banana,hand,table,board)", "cut(banana,knife,board)"]
    assert report.execution.ok


def test_the_monitor_replaces_the_cucumber_from_predictions_only(db):
    """No observation says what the banana affords: only the learner's predictions do."""
    prepare(db, table_3_1=False)
    insert_predictions(db, "banana", {"pick place": 0.97, "cut": 0.93, "drop": 0.95})
    with serving(db) as url:
        report = run_monitor(db, url)
    [replacement] = report.replacements
    assert replacement.chosen == "banana"
    assert {e["provenance"] for e in replacement.evidence} == {"predicted"}
    assert abs(replacement.probability - 0.97 * 0.93 * 0.95) < 1e-3
    assert report.execution.ok


def test_roar_plan_cli_prints_figure_3_7_and_validates(db, env_for):
    env_for(db)
    prepare(db)
    result = runner.invoke(app, ["plan", "salad", "--validate"])
    assert result.exit_code == 0, result.output
    assert "cut(cucumber,knife,board)" in result.output
    assert "unified-planning sequential validator: valid; pyperplan's plan: 5 steps (ours 5)" in result.output


def test_roar_plan_without_roar_knowledge_says_why(db, env_for):
    """The predicates are mapped but ROAR knows no affordance: the file's own facts are not used."""
    env_for(db)
    with connect(db, "client") as conn:
        load_predicates(conn, PREDICATES_FILE)
    result = runner.invoke(app, ["plan", "salad"])
    assert result.exit_code == 1
    assert "goal is unreachable" in result.output
    offline = runner.invoke(app, ["plan", "salad", "--offline"])  # the problem file's facts instead
    assert offline.exit_code == 0 and "stir(bowl,spoon)" in offline.output


def test_a_mid_plan_failure_is_repaired_through_the_rest_api_and_written_back(pg_server):
    """The knife turns out not to cut (a scripted failure of the symbolic executor): ROAR, over real HTTP, proposes
    the cleaver for the failed role; the plan is repaired from the current state, re-validated, and ROAR learns."""
    domain, problem = load_domain(DATA / "salad.pks"), load_problem(DATA / "salad.problem")
    with seeded_api(pg_server) as api, connect(api.settings, "client") as conn:
        write_back = DatabaseWriteBack(conn)
        report = monitor(domain, problem, [*SCENE, "cleaver"], DatabaseKnowledge(conn), HttpReplacements(api.url),
                         0.9, 0.5, [TurnsFalse(Literal("cutWith", ("knife",)))], write_back)  # fmt: skip
        [repair] = report.repairs
        assert repair.replacement is not None and repair.replacement.chosen == "cleaver"
        assert {(e["provenance"], e["source"]) for e in repair.replacement.evidence} == {("observed", "planner")}
        assert str(repair.repaired[0]) == "cut(banana,cleaver,board)"
        assert report.execution.ok
        check = check_with_unified_planning(domain, repair.task, repair.repaired)
        assert check.valid and check.external_length == len(repair.repaired)
        knife = conn.execute(
            "SELECT relation, source FROM roar.action_object "
            "WHERE action = 'cut' AND role = 'with' AND object = 'knife' ORDER BY source"
        ).fetchall()
        steps = execution.steps(conn, write_back.execution)
    assert knife == [(False, "observed"), (True, "planner")]
    assert [(n, observed, deviated) for n, _, _, observed, deviated in steps][:3] == [
        (1, "done", False), (2, "cutWith(knife) is false", True), (3, "done", False)]  # fmt: skip
    assert len(steps) == len(report.execution.done) + 1
