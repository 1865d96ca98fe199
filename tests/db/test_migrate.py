"""Migrations: up from an empty database, idempotent, and `--check`."""

from __future__ import annotations

from typer.testing import CliRunner

from roar.cli import app
from roar.db import migrate

runner = CliRunner()


def test_upgrade_from_empty_then_idempotent(empty_db, env_for):
    url = empty_db.database_url
    env_for(empty_db)
    assert migrate.current_revision(url) is None
    behind = runner.invoke(app, ["migrate", "--check"])
    assert behind.exit_code == 1
    assert "behind" in behind.output or "latest" in behind.output

    first = runner.invoke(app, ["migrate"])
    assert first.exit_code == 0, first.output
    assert migrate.current_revision(url) == migrate.head_revision()

    again = runner.invoke(app, ["migrate"])
    assert again.exit_code == 0 and "already" in again.output
    current = runner.invoke(app, ["migrate", "--check"])
    assert current.exit_code == 0, current.output


def test_commands_refuse_a_database_that_is_behind(empty_db, env_for):
    env_for(empty_db)
    result = runner.invoke(app, ["status"])
    assert result.exit_code == 1
    assert "roar migrate" in result.output


def test_names_stored_before_0014_are_cleaned_by_its_rule_unless_that_would_merge_them(empty_db):
    """Migration 0014 cleans names with NFKC and without invisible characters: stored names follow where that
    renames, with every row of the name, predictions included; a name that would merge into another, or
    vanish, is kept for its owner to decide."""
    from roar.db.connect import connect

    url = empty_db.database_url
    knife = "ＫＮＩＦＥ".lower()  # how 0013 stored it
    migrate.upgrade(url, "0013")
    with connect(empty_db, "client") as conn:
        for name in ("ＫＮＩＦＥ", "cafe\u0301", "caf\u00e9", "\u200b", "ｓｐｏｏｎ"):
            conn.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', %s, true)",
                         (name,))  # fmt: skip
        conn.execute(
            "INSERT INTO roar.object_feature (object, feature, relation) VALUES ('ｓｐｏｏｎ', 'ＳＯＦＴ', false)"
        )
        conn.commit()
    with connect(empty_db, "learner") as learner:
        run = learner.execute("INSERT INTO roar.model_run (table_name, learner) VALUES ('roar.action_object', 't') "
                              "RETURNING id").fetchone()[0]  # fmt: skip
        learner.execute("INSERT INTO roar.action_object (action, role, object, relation, confidence, source, "
                        "model_run) VALUES ('cut', 'with', %s, true, 0.8, 'predicted', %s)", (knife, run))  # fmt: skip
        learner.commit()
    migrate.upgrade(url)
    with connect(empty_db, "client") as conn:
        objects = {name for (name,) in conn.execute("SELECT name FROM roar.object")}
        assert objects == {"knife", "spoon", "cafe\u0301", "caf\u00e9", "\u200b"}
        rows = conn.execute("SELECT object, role, source FROM roar.action_object WHERE object = 'knife' ORDER BY 3")
        assert rows.fetchall() == [("knife", None, "observed"), ("knife", "with", "predicted")]
        assert conn.execute("SELECT object, feature FROM roar.object_feature").fetchall() == [("spoon", "soft")]
        assert {name for (name,) in conn.execute("SELECT name FROM roar.feature")} == {"soft"}


def test_the_citus_migration_goes_down_and_up_again_to_the_same_schema(db):
    """0016 (what Citus refused) undone restores 0015's schema exactly; redone, the same schema as before."""
    from alembic import command

    from roar.db import schema

    url = db.database_url
    before = schema.dump(url)
    config = migrate._config()
    with migrate._engine(url).begin() as conn:
        config.attributes["connection"] = conn
        command.downgrade(config, "0015")
    assert migrate.current_revision(url) == "0015"
    down = schema.dump(url)
    assert "citus_shard_of" not in down and "merge_predicates" not in down
    assert "action_object_pkey PRIMARY KEY (id)" in down
    migrate.upgrade(url)
    assert migrate.current_revision(url) == migrate.head_revision()
    assert schema.dump(url) == before
