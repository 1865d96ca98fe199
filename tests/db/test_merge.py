"""The set-based write path (migration 0004): the row rules, applied once per batch, and nobody else past them."""

from __future__ import annotations

import psycopg
import pytest

from roar.db.connect import connect


@pytest.fixture
def client(db):
    with connect(db, "client", autocommit=True) as conn:
        yield conn


def merge_affordances(conn, rows: list[tuple]) -> int:
    columns = list(zip(*rows, strict=True))
    return conn.execute(
        "SELECT roar.merge_action_object(%s::text[], %s::text[], %s::text[], %s::boolean[], %s::real[], %s::text[])",
        [list(c) for c in columns],
    ).fetchone()[0]


def counts(conn) -> tuple[int, int, int]:
    return conn.execute(
        "SELECT (SELECT count(*) FROM roar.action_object), (SELECT count(*) FROM roar.change), "
        "(SELECT count(*) FROM roar.object)"
    ).fetchone()


def test_a_batch_is_normalised_registered_recorded_and_idempotent(client):
    rows = [("Cut", "WITH", "  Big  Knife ", True, 0.9, "observed"), ("drop", None, "cup", False, None, "sim")]
    assert merge_affordances(client, rows) == 2
    stored = client.execute(
        "SELECT action, role, object, relation, confidence, source, model_run FROM roar.action_object ORDER BY action"
    ).fetchall()
    assert stored == [("cut", "with", "big knife", True, pytest.approx(0.9), "observed", None),
                      ("drop", None, "cup", False, None, "sim", None)]  # fmt: skip
    keys = client.execute("SELECT keys FROM roar.change ORDER BY id").fetchall()
    assert [k for (k,) in keys] == [{"action": "cut", "role": "with", "object": "big knife"},
                                    {"action": "drop", "role": None, "object": "cup"}]  # fmt: skip
    assert merge_affordances(client, rows) == 0  # unchanged rows are left alone: no new outbox entries
    assert counts(client) == (2, 2, 2)
    assert merge_affordances(client, [("drop", None, "cup", True, None, "sim")]) == 1
    assert client.execute("SELECT relation FROM roar.action_object WHERE object = 'cup'").fetchone() == (True,)


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (("fly", None, "cup", True, None, "observed"), "row 2: unknown action 'fly'"),
        (("cut", "under", "cup", True, None, "observed"), "row 2: action 'cut' has no role 'under'"),
        (("cut", None, "  ", True, None, "observed"), "row 2: object name must be non-empty"),
        # refused by the insert itself (NOT NULL, ON CONFLICT), then named by the rule function (migration 0022)
        (("cut", None, None, True, None, "observed"), "row 2: object name must be non-empty"),
        (("cut", None, " APPLE", False, None, "observed"), "row 2: same cell as row 1"),
        (("cut", None, "cup", True, 0.9, "predicted"), "source 'predicted': a batch holds observations"),
    ],
)
def test_a_bad_row_refuses_the_whole_batch(client, row, message):
    with pytest.raises(psycopg.errors.CheckViolation, match=message):
        merge_affordances(client, [("cut", None, "apple", True, None, "observed"), row])
    assert counts(client) == (0, 0, 0)


def test_confidence_ranges_are_still_the_tables_constraint(client):
    with pytest.raises(psycopg.errors.CheckViolation, match="confidence_in_unit_interval"):
        merge_affordances(client, [("cut", None, "apple", True, 1.5, "observed")])
    assert counts(client) == (0, 0, 0)


def test_arrays_of_different_lengths_are_refused(client):
    with pytest.raises(psycopg.errors.CheckViolation, match="differ in length"):
        client.execute(
            "SELECT roar.merge_action_object('{cut,cut}', '{NULL,NULL}', '{apple,pear}', '{true}', "
            "'{NULL,NULL}', '{observed,observed}')"
        )
    assert counts(client) == (0, 0, 0)


def test_features_keep_their_kind(client):
    merge = (
        "SELECT roar.merge_object_feature(%s::text[], %s::text[], %s::boolean[], %s::float8[], %s::real[], %s::text[])"
    )
    client.execute(merge, (["apple", "pear"], ["Height", "soft"], [None, True], [0.12, None], [None, None],
                           ["observed", "observed"]))  # fmt: skip
    kinds = dict(client.execute("SELECT name, kind FROM roar.feature WHERE name IN ('height', 'soft')").fetchall())
    assert kinds == {"height": "numeric", "soft": "boolean"}
    with pytest.raises(psycopg.errors.CheckViolation, match="row 1: feature 'height' is numeric, set value instead"):
        client.execute(merge, (["melon"], ["height"], [True], [None], [None], ["observed"]))
    with pytest.raises(psycopg.errors.CheckViolation, match="feature 'width' is given both values and relations"):
        client.execute(merge, (["melon", "kiwi"], ["width", "width"], [True, None], [None, 0.1], [None, None],
                               ["observed", "observed"]))  # fmt: skip
    assert client.execute("SELECT count(*) FROM roar.object_feature").fetchone() == (2,)


def test_interactions_check_arity_and_effects(client):
    merge = (
        "SELECT roar.merge_interaction(%s::text[], %s::text[], %s::text[], %s::text[], %s::real[], %s::text[], "
        "%s::jsonb[])"
    )
    client.execute(merge, (["stack"], ["cup"], ["box"], ["inserted-in"], [None], ["sim"], ['{"dz": 0.01}']))
    stored = client.execute("SELECT action, object, other_object, effect, details FROM roar.interaction").fetchall()
    assert stored == [("stack", "cup", "box", "inserted-in", {"dz": 0.01})]
    with pytest.raises(psycopg.errors.CheckViolation, match="acts on a pair: other_object is required"):
        client.execute(merge, (["stack"], ["cup"], [None], [None], [None], ["sim"], [None]))
    with pytest.raises(psycopg.errors.CheckViolation, match="effect 'flew' is not declared for action 'push'"):
        client.execute(merge, (["push"], ["cup"], [None], ["flew"], [None], ["sim"], [None]))
    assert client.execute("SELECT count(*) FROM roar.interaction").fetchone() == (1,)


def test_nobody_can_act_as_the_bulk_writer(client):
    """The row triggers step aside for roar_bulk_writer only; a client cannot become it."""
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("SET ROLE roar_bulk_writer")
    can_login = client.execute("SELECT rolcanlogin FROM pg_roles WHERE rolname = 'roar_bulk_writer'").fetchone()
    assert can_login == (False,)
    members = client.execute(
        "SELECT count(*) FROM pg_auth_members m JOIN pg_roles r ON r.oid = m.roleid "
        "WHERE r.rolname = 'roar_bulk_writer'"
    ).fetchone()
    assert members == (0,)


def test_the_migration_goes_down_and_up_again(db):
    """Downgrading 0004 restores the unconditional row triggers and removes the merge functions."""
    from alembic import command

    from roar.db import migrate

    url = db.database_url
    config = migrate._config()
    with migrate._engine(url).begin() as conn:
        config.attributes["connection"] = conn
        command.downgrade(config, "0003")

    def state() -> tuple[int, str]:
        with psycopg.connect(url) as conn:
            merges = conn.execute("SELECT count(*) FROM pg_proc WHERE proname LIKE 'merge\\_%'").fetchone()[0]
            trigger = conn.execute(
                "SELECT pg_get_triggerdef(oid) FROM pg_trigger WHERE tgname = 'action_object_validate'"
            ).fetchone()[0]
        return merges, trigger

    merges, trigger = state()
    assert merges == 0 and "WHEN" not in trigger
    migrate.upgrade(url)
    merges, trigger = state()
    assert merges == 4 and "roar_bulk_writer" in trigger  # the three of 0004, merge_predicates of 0016


def test_a_cell_given_twice_is_refused_even_when_its_first_copy_is_what_is_stored(db):
    """0022's regression: the upsert refuses a repeated cell only when the first copy changes the row."""
    with connect(db, "client") as conn:
        conn.execute("INSERT INTO roar.action_object (action, role, object, relation) VALUES ('cut', NULL, 'knife', "
                     "false)")  # fmt: skip
        conn.commit()
        with pytest.raises(psycopg.errors.CheckViolation, match="row 2: same cell as row 1"):
            conn.execute("SELECT roar.merge_action_object('{cut,cut}', '{NULL,NULL}', '{knife,knife}', "
                         "'{false,true}', '{NULL,NULL}', '{observed,observed}')")  # fmt: skip
        conn.rollback()
        stored = conn.execute("SELECT relation FROM roar.action_object WHERE object = 'knife' AND action = 'cut' "
                              "AND role IS NULL AND source = 'observed'").fetchall()  # fmt: skip
        assert stored == [(False,)]


def test_a_batch_about_new_objects_checks_its_keys_once_and_they_still_hold(db, client):
    """0026: the plain insert checks the foreign keys for the batch (one call of roar.referenced_rows_locked)
    and skips the per-row check; the keys themselves stay: a referenced object cannot go, a rename cascades."""
    with psycopg.connect(db.database_url, autocommit=True) as su:  # track_functions is the superuser's to set
        assert su.execute(
            "SELECT has_parameter_privilege('roar_bulk_writer', 'session_replication_role', 'SET')"
        ).fetchone() == (True,)
        su.execute("SET track_functions = 'all'")
        before = su.execute("SELECT current_setting('session_replication_role')").fetchone()
        with su.transaction():
            assert merge_affordances(su, [("cut", None, "fresh pear", True, 0.9, "observed"),
                                          ("cut", "with", "fresh knife", True, None, "sim")]) == 2  # fmt: skip
            (calls,) = su.execute(
                "SELECT coalesce(sum(calls), 0) FROM pg_stat_xact_user_functions "
                "WHERE funcname = 'referenced_rows_locked'"
            ).fetchone()
            assert su.execute("SELECT current_setting('session_replication_role')").fetchone() == before
            outbox = su.execute("SELECT sum(rows) FROM roar.change WHERE table_name = 'roar.action_object'").fetchone()
        assert outbox == (2,)  # recorded by the outbox's trigger, enabled always
        assert calls == 1 and before == ("origin",)
        with pytest.raises(psycopg.errors.ForeignKeyViolation):
            su.execute("DELETE FROM roar.object WHERE name = 'fresh pear'")
        su.execute("UPDATE roar.object SET name = 'ripe pear' WHERE name = 'fresh pear'")
    assert client.execute("SELECT object FROM roar.action_object WHERE action = 'cut' AND role IS NULL").fetchall() == [
        ("ripe pear",)
    ]


def test_the_keys_a_batch_relies_on_stay_locked_until_it_commits(db, client):
    """As the per-row check would: an object the uncommitted batch names cannot be deleted meanwhile."""
    client.execute("INSERT INTO roar.object (name) VALUES ('lonely cup')")
    with connect(db, "client") as writer, psycopg.connect(db.database_url, autocommit=True) as other:
        merge_affordances(writer, [("drop", None, "lonely cup", False, None, "sim")])  # not committed yet
        other.execute("SET lock_timeout = '200ms'")
        with pytest.raises(psycopg.errors.LockNotAvailable):
            other.execute("DELETE FROM roar.object WHERE name = 'lonely cup'")
        writer.commit()
        with pytest.raises(psycopg.errors.ForeignKeyViolation):
            other.execute("DELETE FROM roar.object WHERE name = 'lonely cup'")


def test_a_client_can_neither_lock_the_keys_nor_turn_the_checks_off(client):
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("SELECT roar.referenced_rows_locked(ARRAY['cut'], ARRAY['cup'])")
    with pytest.raises(psycopg.errors.InsufficientPrivilege):
        client.execute("SET session_replication_role = replica")


def merge_interactions(conn, rows: list[tuple]) -> int:
    columns = [list(c) for c in zip(*rows, strict=True)]
    return conn.execute(
        "SELECT roar.merge_interaction(%s::text[], %s::text[], %s::text[], %s::text[], %s::real[], %s::text[], "
        "%s::jsonb[])",
        [*columns, [None] * len(rows)],
    ).fetchone()[0]


def test_a_role_cannot_go_while_a_merge_that_uses_it_is_in_flight(db):
    """The attack (0027): a merge checked cut/with, another session removed "with" from cut and committed, and the
    merge then committed a row whose role cut no longer declared. The removal now waits for the merge, then sees
    its row and is refused; a removal made first holds new merges until it commits, which then see the new roles."""
    with connect(db, "client") as merging, connect(db, "client", autocommit=True) as other:
        merge_affordances(merging, [("cut", "with", "race knife", True, None, "observed")])  # not committed yet
        other.execute("SET lock_timeout = '300ms'")
        with pytest.raises(psycopg.errors.LockNotAvailable):  # it waits for the merge ...
            other.execute("UPDATE roar.action SET roles = array_remove(roles, 'with') WHERE name = 'cut'")
        merging.commit()
        with pytest.raises(psycopg.errors.ForeignKeyViolation, match='keeps role "with"'):  # ... then sees its row
            other.execute("UPDATE roar.action SET roles = array_remove(roles, 'with') WHERE name = 'cut'")
        other.execute("SET lock_timeout = 0")
        with other.transaction():  # the other order: the removal first, uncommitted
            other.execute("DELETE FROM roar.action_object WHERE object = 'race knife'")
            other.execute("UPDATE roar.action SET roles = array_remove(roles, 'with') WHERE name = 'cut'")
            merging.execute("SET lock_timeout = '300ms'")
            with pytest.raises(psycopg.errors.LockNotAvailable):  # a merge waits for it
                merge_affordances(merging, [("cut", "with", "race board", True, None, "observed")])
            merging.rollback()
        merging.execute("SET lock_timeout = 0")
        with pytest.raises(psycopg.errors.CheckViolation, match="action 'cut' has no role 'with'"):  # the new roles
            merge_affordances(merging, [("cut", "with", "race board", True, None, "observed")])
        merging.rollback()
        assert merging.execute("SELECT count(*) FROM roar.action_object WHERE object LIKE 'race %'").fetchone() == (0,)


def test_an_effect_cannot_go_while_a_merge_that_uses_it_is_in_flight(db):
    with connect(db, "client") as merging, connect(db, "client", autocommit=True) as other:
        merge_interactions(merging, [("stack", "race cup", "race box", "inserted-in", None, "sim")])
        other.execute("SET lock_timeout = '300ms'")
        with pytest.raises(psycopg.errors.LockNotAvailable):
            other.execute("UPDATE roar.action SET effects = array_remove(effects, 'inserted-in') WHERE name = 'stack'")
        merging.commit()
        with pytest.raises(psycopg.errors.ForeignKeyViolation, match='keeps effect "inserted-in"'):
            other.execute("UPDATE roar.action SET effects = array_remove(effects, 'inserted-in') WHERE name = 'stack'")
