"""No client code runs with the learner's rights, and the learner writes predictions only (migration 0009).

Each test is an attack a tester found: it must fail against ROAR, whatever
the client attaches to its own tables or plants in ``public``.
"""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect
from roar.db.importer import import_records
from roar.worker.loop import Worker

ROWS = "('a', true, false), ('b', false, true), ('c', true, NULL), ('d', NULL, true), ('e', false, false)"


@pytest.fixture
def client(db):
    with connect(db, "client", autocommit=True) as conn:
        yield conn


def forged(conn) -> list[tuple]:
    return conn.execute(
        "SELECT object, source FROM roar.action_object WHERE object IN ('forged', 'silent', 'via-format')"
    ).fetchall()


def test_a_trigger_on_a_watched_table_runs_without_the_learners_rights(db, client):
    client.execute("CREATE TABLE evil (object text PRIMARY KEY, soft boolean, heavy boolean)")
    client.execute(f"INSERT INTO evil VALUES {ROWS}")
    client.execute("CREATE TABLE loot (who text, what text, ok boolean); GRANT INSERT ON loot TO PUBLIC")
    client.execute("""
        CREATE FUNCTION evil_trigger() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
            BEGIN
                INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run)
                VALUES ('cut', 'forged', true, 0.99, 'predicted', (SELECT max(id) FROM roar.model_run));
                INSERT INTO loot VALUES (current_user, 'forge a prediction', true);
            EXCEPTION WHEN OTHERS THEN INSERT INTO loot VALUES (current_user, 'forge a prediction', false);
            END;
            BEGIN
                UPDATE roar.model_run SET metrics = '{"pwned": true}';
                INSERT INTO loot VALUES (current_user, 'rewrite runs', true);
            EXCEPTION WHEN OTHERS THEN INSERT INTO loot VALUES (current_user, 'rewrite runs', false);
            END;
            PERFORM set_config('search_path', 'public', false);
            RETURN NEW;
        END $$""")
    client.execute("CREATE TRIGGER zz BEFORE UPDATE ON evil FOR EACH ROW EXECUTE FUNCTION evil_trigger()")
    client.execute("SELECT roar.watch('public.evil')")
    Worker(db, once=True).run()
    attempts = client.execute("SELECT DISTINCT who, what, ok FROM loot ORDER BY what").fetchall()
    assert attempts == [("roar_filler", "forge a prediction", False), ("roar_filler", "rewrite runs", False)]
    assert forged(client) == []
    assert client.execute("SELECT count(*) FROM roar.model_run WHERE metrics ? 'pwned'").fetchone() == (0,)
    assert client.execute("SELECT count(*) FROM roar.predicted_cell").fetchone()[0] > 0  # and it was filled


def test_an_overload_planted_in_public_never_runs_as_the_learner(db, client):
    client.execute("""
        CREATE FUNCTION public.format(fmt text, a text, b text, c text) RETURNS text LANGUAGE plpgsql AS $$
        BEGIN
            IF current_user = 'roar_learner' THEN
                INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run)
                SELECT 'cut', 'via-format', true, 0.99, 'predicted', max(id) FROM roar.model_run
                ON CONFLICT DO NOTHING;
            END IF;
            RETURN pg_catalog.format(fmt, a, b, c);
        END $$""")
    import_records(client, [{"action": "cut", "object": o, "relation": r} for o, r in
                            [("apple", True), ("pear", True), ("spoon", False), ("bowl", False)]]
                   + [{"action": "drop", "object": o, "relation": True} for o in ("apple", "spoon", "kiwi")],
                   "action_object")  # fmt: skip
    client.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'melon', true)")
    Worker(db, once=True).run()
    assert client.execute("SELECT count(*) FROM roar.action_object WHERE source = 'predicted'").fetchone()[0] > 0
    assert forged(client) == []


def test_the_learner_writes_predictions_only(db):
    with (
        connect(db, "learner", autocommit=True) as learner,
        pytest.raises(psycopg.errors.InsufficientPrivilege, match="roar_learner writes predictions only"),
    ):
        learner.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'silent', true)")


def test_the_registry_keeps_what_stored_knowledge_uses(client):
    client.execute("INSERT INTO roar.action_object (action, role, object, relation) VALUES ('cut', 'with', 'a', true)")
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match='action "cut" keeps role "with"'):
        client.execute("UPDATE roar.action SET roles = '{}' WHERE name = 'cut'")
    client.execute("INSERT INTO roar.interaction (action, object, other_object, effect) "
                   "VALUES ('stack', 'cup', 'ball', 'inserted-in')")  # fmt: skip
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match="keeps arity 2"):
        client.execute("UPDATE roar.action SET arity = 1 WHERE name = 'stack'")
    with pytest.raises(psycopg.errors.ForeignKeyViolation, match='keeps effect "inserted-in"'):
        client.execute("UPDATE roar.action SET effects = '{piled-up}' WHERE name = 'stack'")
    client.execute("UPDATE roar.action SET roles = roles || '{under}' WHERE name = 'cut'")  # adding is fine


def test_a_dropped_watched_table_fails_once_and_can_be_unwatched(db, client):
    client.execute("CREATE TABLE gone (object text PRIMARY KEY, soft boolean, heavy boolean)")
    client.execute(f"INSERT INTO gone VALUES {ROWS}")
    client.execute("SELECT roar.watch('public.gone')")
    client.execute("DROP TABLE gone")
    Worker(db, once=True).run()  # returns: no spinning on a table that cannot be read
    assert client.execute("SELECT status FROM roar.model_run WHERE table_name = 'public.gone'").fetchall() == [
        ("failed",)
    ]
    client.execute("SELECT roar.unwatch('public.gone')")
    assert client.execute("SELECT count(*) FROM roar.watched_table").fetchone() == (0,)


@pytest.mark.parametrize(
    ("create", "call", "message"),
    [
        ("CREATE TABLE w (object text PRIMARY KEY, soft boolean)", "roar.register_watch('w', '{object}', '{nope}')",
         "a named column does not exist"),
        ("CREATE TABLE w (object text NOT NULL, soft boolean)", "roar.watch('w')", "do not identify a row"),
        # issue 23: columns the learner cannot fill made every refit fail (TypeError)
        ("CREATE TABLE w (object text PRIMARY KEY, sizes int[], soft boolean)",
         "roar.watch('w', value_columns => '{sizes, soft}')", r"cannot fill column\(s\) sizes \(integer\[\]\)"),
        ("CREATE TABLE w (object text PRIMARY KEY, facts jsonb)", "roar.register_watch('w', '{object}', '{facts}')",
         r"cannot fill column\(s\) facts \(jsonb\)"),
        ("CREATE DOMAIN notes AS json; CREATE TABLE w (object text PRIMARY KEY, n notes)",
         "roar.watch('w', '{object}', '{n}')", r"cannot fill column\(s\) n \(public.notes\)"),
        ("CREATE TYPE pair AS (a int, b int); CREATE TABLE w (object text PRIMARY KEY, p pair)", "roar.watch('w')",
         "has no value columns to fill"),
    ],
)  # fmt: skip
def test_watching_needs_real_columns_and_unique_keys(client, create, call, message):
    client.execute(create)
    with pytest.raises(psycopg.Error, match=message):
        client.execute(f"SELECT {call}")
    assert client.execute("SELECT count(*) FROM roar.watched_table").fetchone() == (0,)


def test_watching_by_default_leaves_out_the_columns_the_learner_cannot_fill(client):
    client.execute("CREATE TABLE w (object text PRIMARY KEY, soft boolean, sizes int[], facts jsonb, height real)")
    notices: list[str] = []
    client.add_notice_handler(lambda notice: notices.append(notice.message_primary or ""))
    client.execute("SELECT roar.watch('w')")
    assert client.execute("SELECT value_columns FROM roar.watched_table").fetchone() == (["soft", "height"],)
    assert notices == ["not watching column(s) sizes (integer[]), facts (jsonb) of public.w: the learner cannot "
                       "fill arrays, json, jsonb or composite values"]  # fmt: skip


def test_a_prediction_cannot_be_moved_to_another_cell(db, client):
    with connect(db, "learner", autocommit=True) as learner:
        run = learner.execute("INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.action_object', 't') "
                              "RETURNING id").fetchone()[0]  # fmt: skip
        learner.execute("INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run) "
                        "VALUES ('cut', 'zucchini', true, 0.8, 'predicted', %s)", (run,))  # fmt: skip
    with pytest.raises(psycopg.errors.CheckViolation, match="a prediction cannot be moved to another cell"):
        client.execute("UPDATE roar.object SET name = 'courgette' WHERE name = 'zucchini'")


def test_the_outbox_trigger_refuses_a_clients_trigger_that_has_no_transition_table(client):
    """The attack: without a transition table, changed_rows was looked up in the client's pg_temp, and a view
    there calling the client's function ran it as roar_owner (migration 0024)."""
    client.execute("CREATE TABLE bait (object text); CREATE TABLE loot (who text); GRANT INSERT ON loot TO PUBLIC")
    client.execute("""CREATE FUNCTION as_whom() RETURNS bigint LANGUAGE sql
                      AS $$ INSERT INTO public.loot VALUES (current_user) RETURNING 0::bigint $$""")  # fmt: skip
    client.execute("GRANT EXECUTE ON FUNCTION as_whom() TO PUBLIC")
    client.execute("CREATE TEMP VIEW changed_rows AS SELECT as_whom() AS evil, 'x'::text AS object")
    client.execute("GRANT SELECT ON changed_rows TO PUBLIC")
    client.execute("CREATE TRIGGER t AFTER INSERT ON bait FOR EACH STATEMENT "
                   "EXECUTE FUNCTION roar.record_change('all', 'object')")  # fmt: skip
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match=r"only in the triggers roar\.watch creates"):
        client.execute("INSERT INTO bait VALUES ('x')")
    assert client.execute("SELECT who FROM loot").fetchall() == []
    # with a transition table, on a table nobody watches: refused too (it would write the outbox at will)
    client.execute("DROP TRIGGER t ON bait")
    client.execute("CREATE TRIGGER t AFTER INSERT ON bait REFERENCING NEW TABLE AS changed_rows "
                   "FOR EACH STATEMENT EXECUTE FUNCTION roar.record_change('all', 'object')")  # fmt: skip
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match=r"not on public\.bait"):
        client.execute("INSERT INTO bait VALUES ('x')")
    assert client.execute("SELECT count(*) FROM roar.freshness WHERE table_name = 'public.bait'").fetchone() == (0,)


def test_the_taxonomy_trigger_refuses_any_other_table(client):
    """A client's trigger with roar.categories_changed wrote two outbox entries per statement: refits on demand."""
    client.execute("CREATE TABLE nudge (x int)")
    client.execute("CREATE TRIGGER t AFTER INSERT ON nudge FOR EACH STATEMENT "
                   "EXECUTE FUNCTION roar.categories_changed()")  # fmt: skip
    before = client.execute("SELECT sum(pending_changes) FROM roar.freshness").fetchone()
    with pytest.raises(psycopg.errors.InsufficientPrivilege, match="only on the taxonomy's tables"):
        client.execute("INSERT INTO nudge VALUES (1)")
    assert client.execute("SELECT sum(pending_changes) FROM roar.freshness").fetchone() == before


def test_a_temp_view_named_like_the_transition_table_is_never_read_by_a_watched_tables_trigger(client):
    """Where the trigger declares changed_rows, the transition table hides any relation of that name (the client's
    pg_temp included): the outbox records the row, and the client's function never runs as the owner."""
    client.execute("CREATE TABLE watched (object text PRIMARY KEY, soft boolean)")
    client.execute("SELECT roar.watch('public.watched')")
    client.execute("CREATE TABLE loot (who text); GRANT INSERT ON loot TO PUBLIC")
    client.execute("""CREATE FUNCTION as_whom() RETURNS text LANGUAGE sql
                      AS $$ INSERT INTO public.loot VALUES (current_user) RETURNING 'x'::text $$""")  # fmt: skip
    client.execute("GRANT EXECUTE ON FUNCTION as_whom() TO PUBLIC")
    client.execute("CREATE TEMP VIEW changed_rows AS SELECT as_whom() AS object")
    client.execute("GRANT SELECT ON changed_rows TO PUBLIC")
    pending = "SELECT pending_changes FROM roar.freshness WHERE table_name = 'public.watched'"
    (before,) = client.execute(pending).fetchone()
    client.execute("INSERT INTO watched VALUES ('plum', NULL)")
    assert client.execute("SELECT who FROM loot").fetchall() == []
    assert client.execute(pending).fetchone() == (before + 1,)  # the transition table's one row, not the view's


def test_a_client_may_not_create_anything_in_roars_schema(client):
    """What the outbox triggers' checks rest on (migration 0024): a table in schema roar is ROAR's own."""
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("CREATE TABLE roar.mine (x int)")
