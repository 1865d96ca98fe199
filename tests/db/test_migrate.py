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
