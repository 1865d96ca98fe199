"""The single-node tests of the main integration paths, run unchanged against a Citus coordinator.

(`env_for`, which some of them use, points the CLI at ``db``: here, the cluster.)

Each test below is imported from its own module and runs here with ``db``
naming a database of its own on the cluster (migrated and distributed as
`roar migrate` does), so "it works as on one node" is checked by the very
assertions that define it on one node: imports, refits and their guarded
writes, corrections and the provenance rules, watched tables, served cells
from the factor tables, the REST API with replacements, the outbox.

One precondition differs, and ``db`` meets it the way a Citus user must: on a
cluster a row written by plain SQL cannot register its object (the row's
trigger runs on a worker's shard, and ``roar.object`` is a reference table,
a write to every node). The objects these tests write by SQL are registered
first; :func:`test_an_unknown_object_written_by_sql_is_refused_with_what_to_do`
shows the refusal itself. Writes through ROAR (``roar import``, the API, the
merges) register their objects, as on one node.
"""

from __future__ import annotations

from collections.abc import Iterator

import psycopg
import pytest

from roar.db import cluster
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.db.seed import load_seed_knowledge
from roar.settings import Settings
from tests.api import test_api as api_tests
from tests.api.conftest import api  # noqa: F401 (a fixture: the tests below use it)
from tests.citus.conftest import LocalCluster, new_database
from tests.cli import test_models as models
from tests.db import test_corrections as corrections
from tests.db import test_importer as importer
from tests.db import test_outbox as outbox
from tests.db.test_corrections import client, zucchini  # noqa: F401 (fixtures)
from tests.db.test_outbox import listener  # noqa: F401 (a fixture)
from tests.planning import test_monitor as monitor
from tests.worker import test_factor_serving as serving
from tests.worker import test_taxonomy as taxonomy
from tests.worker import test_worker as worker
from tests.worker.test_factor_serving import served  # noqa: F401 (a fixture)

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

WRITTEN_BY_SQL = ("zucchini", "cup-a", "cup-b", "cup-c", "box-a", "box-b", "ball-a", "ball-b", "box", "pear",
                  "courgette", "melon", "cup", "ball", "carrot", "banana", "cleaver")
FEATURES_BY_SQL = (("height", "numeric"),)


@pytest.fixture
def db(citus_cluster: LocalCluster) -> Iterator[Settings]:
    """A database of its own on the cluster, with the objects the tests write by plain SQL registered."""
    settings = new_database(citus_cluster)
    with connect(settings, "client", autocommit=True) as conn:
        conn.execute("INSERT INTO roar.object (name) SELECT unnest(%s::text[])", (list(WRITTEN_BY_SQL),))
        conn.execute("INSERT INTO roar.feature (name, kind) SELECT * FROM unnest(%s::text[], %s::text[])",
                     ([f for f, _ in FEATURES_BY_SQL], [k for _, k in FEATURES_BY_SQL]))  # fmt: skip
    yield settings
    cluster.drop_database(citus_cluster.refresh().made, settings.database_name)


def test_an_unknown_object_written_by_sql_is_refused_with_what_to_do(db):
    with connect(db, "client", autocommit=True) as conn:
        with pytest.raises(psycopg.errors.ForeignKeyViolation, match='unknown object "quince"') as refused:
            conn.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'quince', true)")
        assert "INSERT INTO roar.object" in (refused.value.diag.message_hint or "")
        assert conn.execute("SELECT count(*) FROM roar.action_object WHERE object = 'quince'").fetchone() == (0,)
        conn.execute("INSERT INTO roar.object (name) VALUES ('quince')")
        conn.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'quince', true)")
        assert conn.execute("SELECT source FROM roar.action_object WHERE object = 'quince'").fetchone() == ("observed",)


def test_seed_knowledge_loads_and_reloads_without_duplicates(db):
    """tests/db/test_importer.py's test, committing between the loads and the counts (see the next test)."""
    with connect(db, "client", autocommit=True) as conn:
        results = load_seed_knowledge(conn)
        assert [r.rows for r in results] == [10, 51]
        first = importer.snapshot(conn)
        load_seed_knowledge(conn)
        assert importer.snapshot(conn) == first  # idempotent, and unchanged rows record no change
        cutwith = conn.execute("SELECT action, role FROM roar.predicate WHERE name = 'cutWith'").fetchone()
        assert cutwith == ("cut", "with")


def test_in_one_transaction_an_import_then_a_read_of_what_it_wrote_is_refused(db):
    """Under Citus, the merges write as roar_bulk_writer (SECURITY DEFINER), over connections of that role to
    the workers; the caller's own connections cannot see those uncommitted writes, and Citus refuses the read
    rather than answer it wrong. Committing first is the way (docs/scaling.md)."""
    with connect(db, "client") as conn:
        load_seed_knowledge(conn)  # each file in a transaction of its own: committed
        conn.execute("SELECT count(*) FROM roar.object")  # a transaction stays open from here on
        import_records(conn, [{"action": "cut", "object": "quince", "relation": True}], "action_object")
        with pytest.raises(psycopg.errors.ActiveSqlTransaction, match="modified in this transaction by a different"):
            conn.execute("SELECT count(*) FROM roar.action_object")
        conn.rollback()
        assert conn.execute("SELECT count(*) FROM roar.action_object WHERE object = 'quince'").fetchone() == (0,)


def test_the_seed_reports_table_takes_inserts_but_not_updates_or_deletes(db, zucchini):  # noqa: F811
    """public.object_action on Citus: INSERT as on one node. Citus cannot run an UPDATE or DELETE through a view
    over distributed tables (its INSTEAD OF triggers never run): refused, nothing changed (docs/scaling.md)."""
    zucchini.execute("INSERT INTO public.object_action (object, action, preposition, score) VALUES ('pear', 'cut', "
                     "NULL, 0.9)")  # fmt: skip
    assert zucchini.execute("SELECT relation, source FROM roar.action_object WHERE object = 'pear'").fetchone() == (
        True, "observed")  # fmt: skip
    before = corrections.row(zucchini)
    for statement in ("UPDATE public.object_action SET score = 0.1 WHERE object = 'zucchini'",
                      "DELETE FROM public.object_action WHERE object = 'zucchini'"):  # fmt: skip
        with pytest.raises(psycopg.errors.UndefinedTable, match="invalid reference to FROM-clause entry"):
            zucchini.execute(statement)
        assert corrections.row(zucchini) == before
    zucchini.execute(f"UPDATE roar.action_object SET relation = false, confidence = 0.9 WHERE {corrections.ZUCCHINI}")
    assert corrections.affordance(zucchini)[0::2] == (False, "observed")


# the importer: files and records through the merges, whole or not at all
test_a_bad_file_is_rejected_whole_with_line_numbers = importer.test_a_bad_file_is_rejected_whole_with_line_numbers
test_interactions_keep_extra_numeric_columns_as_details = (
    importer.test_interactions_keep_extra_numeric_columns_as_details
)
test_object_features_boolean_and_numeric = importer.test_object_features_boolean_and_numeric

# the outbox: written with the knowledge, in the writer's transaction, on the shard
test_rollback_leaves_no_change_and_no_notification = outbox.test_rollback_leaves_no_change_and_no_notification
test_the_learners_predictions_are_not_news = outbox.test_the_learners_predictions_are_not_news

# the worker: refits, requests filled, an observation committed mid-refit, the learner's privileges
test_a_null_inserted_with_psycopg_is_filled = worker.test_a_null_inserted_with_psycopg_is_filled
test_an_observation_committed_mid_refit_is_never_overwritten = (
    worker.test_an_observation_committed_mid_refit_is_never_overwritten
)
test_the_seed_wide_table_example_is_filled = worker.test_the_seed_wide_table_example_is_filled
test_a_client_cannot_forge_predictions_even_through_the_worker_tables = (
    worker.test_a_client_cannot_forge_predictions_even_through_the_worker_tables
)

# corrections and confirmations: one provenance rule, in SQL and through every write path
test_the_obvious_correction_is_accepted = corrections.test_the_obvious_correction_is_accepted
test_a_confirmation_sets_the_source = corrections.test_a_confirmation_sets_the_source
test_an_update_that_neither_corrects_nor_confirms_is_refused = (
    corrections.test_an_update_that_neither_corrects_nor_confirms_is_refused
)
test_deleting_a_prediction_is_recorded_so_the_cell_is_predicted_again = (
    corrections.test_deleting_a_prediction_is_recorded_so_the_cell_is_predicted_again
)
test_later_refits_never_overwrite_a_correction = corrections.test_later_refits_never_overwrite_a_correction
test_features_and_interactions_follow_the_same_rule = corrections.test_features_and_interactions_follow_the_same_rule
test_watched_tables_follow_the_same_rule = corrections.test_watched_tables_follow_the_same_rule

# served cells: above the prediction cap, an object's factor on its shard answers every cell without a row
test_cells_without_rows_are_answered_from_the_stored_factors_with_the_learners_probability = (
    serving.test_cells_without_rows_are_answered_from_the_stored_factors_with_the_learners_probability
)
test_the_rest_api_answers_from_the_same_store = serving.test_the_rest_api_answers_from_the_same_store
test_a_few_new_observations_rewrite_only_the_factors_they_touch = (
    serving.test_a_few_new_observations_rewrite_only_the_factors_they_touch
)

# `roar status` and `roar models`, and the planner with its monitor on ROAR's knowledge
test_suggestions_and_freshness_are_visible_in_sql_and_the_cli = (
    worker.test_suggestions_and_freshness_are_visible_in_sql_and_the_cli
)
test_roar_models_shows_the_candidates_and_the_chosen_one = (
    models.test_roar_models_shows_the_candidates_and_the_chosen_one
)
test_import_domain_writes_the_problems_affordance_facts = (
    monitor.test_import_domain_writes_the_problems_affordance_facts
)
test_the_monitor_replaces_the_cucumber_with_the_banana_from_observations = (
    monitor.test_the_monitor_replaces_the_cucumber_with_the_banana_from_observations
)
test_the_monitor_replaces_the_cucumber_from_predictions_only = (
    monitor.test_the_monitor_replaces_the_cucumber_from_predictions_only
)
test_roar_plan_cli_prints_figure_3_7_and_validates = monitor.test_roar_plan_cli_prints_figure_3_7_and_validates

# the REST API: reads, replacements, writes and their refusals, models, a correction seen next
test_health_reports_database_migrations_and_freshness = api_tests.test_health_reports_database_migrations_and_freshness
test_objects_list_and_detail_with_provenance = api_tests.test_objects_list_and_detail_with_provenance
test_cucumber_is_replaced_by_banana_and_knife_by_cleaver = (
    api_tests.test_cucumber_is_replaced_by_banana_and_knife_by_cleaver
)
test_ranking_uses_predictions_when_observations_are_missing = (
    api_tests.test_ranking_uses_predictions_when_observations_are_missing
)
test_posting_observations_writes_them_and_they_are_observations = (
    api_tests.test_posting_observations_writes_them_and_they_are_observations
)
test_rows_the_database_rejects_are_reported_by_row_and_nothing_is_written = (
    api_tests.test_rows_the_database_rejects_are_reported_by_row_and_nothing_is_written
)
test_suggestions_and_models = api_tests.test_suggestions_and_models
test_replacements_see_a_write_committed_after_a_cached_answer = (
    api_tests.test_replacements_see_a_write_committed_after_a_cached_answer
)
test_a_correction_in_sql_is_what_the_api_answers_next = api_tests.test_a_correction_in_sql_is_what_the_api_answers_next

# the taxonomy (migration 0015) on the cluster: categories read by the refit as side features, a role's category


@pytest.fixture
def committed_imports(monkeypatch):
    """The taxonomy tests' imports, each committed: on a cluster a session touches what a merge wrote (the registered
    objects) only after it commits (docs/scaling.md, "Differences that remain")."""

    def import_and_commit(conn, *args, **kwargs):
        result = import_records(conn, *args, **kwargs)
        conn.commit()
        return result

    monkeypatch.setattr(taxonomy, "import_records", import_and_commit)


def test_a_courgette_nobody_observed_gets_its_categorys_answer(db, committed_imports):
    taxonomy.test_a_courgette_nobody_observed_gets_its_categorys_answer_with_the_confidence_it_earns(db)


def test_a_role_that_takes_tools_is_predicted_for_tools_only(db, committed_imports):
    taxonomy.test_a_role_that_takes_tools_is_predicted_for_tools_only(db)


def test_a_category_added_on_the_cluster_queues_nothing_and_the_transaction_goes_on(db):
    """Migration 0020: the taxonomy's trigger, as its owner, wrote the distributed outbox from the coordinator, and
    the client's next statement on the knowledge or the outbox in the same transaction was refused ("modified in
    this transaction by a different user"). On the cluster it writes nothing; the knowledge written next queues
    the refit that reads the new category (docs/scaling.md, "Differences that remain")."""
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.object_category (object, category) VALUES ('courgette', 'vegetable')")
        assert conn.execute("SELECT count(*) FROM roar.change WHERE keys ? 'categories'").fetchone() == (0,)
        conn.execute("INSERT INTO roar.action_object (action, object) VALUES ('cut', 'courgette')")
        conn.commit()
        assert conn.execute("SELECT table_name FROM roar.change WHERE object = 'courgette'").fetchall() == [
            ("roar.action_object",)]  # fmt: skip
        assert conn.execute("SELECT category FROM roar.object_category_closure WHERE object = 'courgette'"
                            ).fetchall() == [("vegetable",)]  # fmt: skip
