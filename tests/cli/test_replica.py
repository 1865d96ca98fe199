"""`roar db replica ...` on the session's embedded server: start, list, stop, remove, and the errors a user meets."""

from __future__ import annotations

import uuid

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools
from roar.db import standby

runner = CliRunner()


@pytest.fixture
def embedded_env(pg_server, monkeypatch):
    """The CLI pointed at the session's embedded server itself (standbys copy a whole server, not a database)."""
    monkeypatch.delenv("ROAR_DATABASE_URL", raising=False)
    monkeypatch.setenv("ROAR_DATA_DIR", str(pg_server.settings.data_dir))
    monkeypatch.setenv("ROAR_DATABASE_NAME", pg_server.settings.database_name)
    monkeypatch.setattr(clitools.out, "width", 200)
    name = f"c_{uuid.uuid4().hex[:8]}"
    yield name
    if name in {s.name for s in standby.standbys(pg_server.settings)}:
        standby.remove(pg_server.settings, name)


def test_start_list_stop_and_remove_a_standby(embedded_env, pg_server):
    name = embedded_env
    started = runner.invoke(app, ["db", "replica", "start", "--name", name, "--delay", "0.25"])
    assert started.exit_code == 0, started.output
    url = started.stdout.strip().splitlines()[-1]
    assert url.startswith("postgresql://roar_client@/") and f"/replicas/{name}" in url  # the last line: the URL
    assert "ROAR_READ_URLS" in started.output

    again = runner.invoke(app, ["db", "replica", "start", "--name", name])
    assert again.exit_code == 1 and "already running" in again.output

    listed = runner.invoke(app, ["db", "replica", "list"])
    assert listed.exit_code == 0, listed.output
    assert name in listed.output and "streaming" in listed.output and "0.25 s" in listed.output
    assert f"{name}: {url}" in listed.output

    assert runner.invoke(app, ["db", "replica", "stop", "--name", name]).exit_code == 0
    stopped = runner.invoke(app, ["db", "replica", "list"])
    assert "stopped" in stopped.output
    assert "was not running" in runner.invoke(app, ["db", "replica", "stop", "--name", name]).output

    removed = runner.invoke(app, ["db", "replica", "remove", "--name", name])
    assert removed.exit_code == 0 and "removed" in removed.output
    assert name not in runner.invoke(app, ["db", "replica", "list"]).output


def test_unknown_names_a_stopped_primary_and_a_server_of_ones_own_are_clear_errors(embedded_env, tmp_path,
                                                                                   monkeypatch):  # fmt: skip
    unknown = runner.invoke(app, ["db", "replica", "stop", "--name", "nope"])
    assert unknown.exit_code == 1 and "no standby named 'nope'" in unknown.output
    bad = runner.invoke(app, ["db", "replica", "remove", "--name", "No/Such"])
    assert bad.exit_code == 1 and "not a standby name" in bad.output
    negative = runner.invoke(app, ["db", "replica", "start", "--name", "x", "--delay", "-1"])
    assert negative.exit_code == 2  # typer refuses it before anything runs
    for huge in ("inf", "1e400", "3000000", "nan"):  # overflowed a timeout, or stayed in postgresql.auto.conf
        refused = runner.invoke(app, ["db", "replica", "start", "--name", "x", "--delay", huge])
        assert refused.exit_code == 2 and "Traceback" not in refused.output, (huge, refused.output)

    monkeypatch.setenv("ROAR_DATA_DIR", str(tmp_path))  # no server here
    down = runner.invoke(app, ["db", "replica", "start", "--name", "r1"])
    assert down.exit_code == 3 and "is not running: start it with `roar db start`" in down.output
    assert "Traceback" not in down.output

    monkeypatch.setenv("ROAR_DATABASE_URL", "postgresql://someone@elsewhere/roar")
    own = runner.invoke(app, ["db", "replica", "list"])
    assert own.exit_code == 2 and "pg_basebackup -R" in own.output


def test_replica_help_explains_the_commands():
    helped = runner.invoke(app, ["db", "replica", "--help"])
    assert helped.exit_code == 0
    for word in ("pg_basebackup", "ROAR_READ_URLS", "start", "stop", "list", "promote", "remove", "slot"):
        assert word in helped.output
    start = runner.invoke(app, ["db", "replica", "start", "--help"])
    assert "recovery_min_apply_delay" in start.output
