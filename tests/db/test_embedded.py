"""The embedded PostgreSQL: start on demand, reuse, stop, concurrent starts."""

from __future__ import annotations

import os
import subprocess
import sys

import psycopg
import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.db import embedded
from roar.settings import Settings

runner = CliRunner()


@pytest.fixture
def own_server(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", database_url=None)
    yield settings
    embedded.stop(settings)


def roar(args, data_dir, **kwargs):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env["ROAR_DATA_DIR"] = str(data_dir)
    return subprocess.Popen(
        [sys.executable, "-m", "roar.cli", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def test_start_reuse_stop(own_server):
    assert not embedded.status(own_server).running
    url = embedded.start(own_server)
    pid = embedded.status(own_server).pid
    with psycopg.connect(url) as conn:
        assert conn.execute("SHOW server_version_num").fetchone()[0] >= "180000"
        conn.execute("CREATE TABLE kept (x int)")
        conn.commit()
    assert embedded.start(own_server) == url  # reused, not restarted
    assert embedded.status(own_server).pid == pid
    assert embedded.stop(own_server) is True
    assert not embedded.status(own_server).running
    assert embedded.stop(own_server) is False
    with psycopg.connect(embedded.start(own_server)) as conn:  # data survives a restart
        assert conn.execute("SELECT to_regclass('kept')").fetchone()[0] == "kept"


def test_two_processes_starting_at_once_share_one_server(own_server):
    procs = [roar(["db", "start"], own_server.data_dir) for _ in range(2)]
    outputs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    urls = {out.strip().splitlines()[-1] for out, _ in outputs}
    assert len(urls) == 1
    with psycopg.connect(urls.pop()) as conn:
        assert conn.execute("SELECT count(*) FROM pg_database WHERE datname = 'roar'").fetchone() == (1,)


def test_with_a_database_url_roar_never_starts_a_server(tmp_path, monkeypatch):
    monkeypatch.setenv("ROAR_DATABASE_URL", "postgresql://nobody@127.0.0.1:1/none")
    monkeypatch.setenv("ROAR_DATA_DIR", str(tmp_path))
    result = runner.invoke(app, ["db", "start"])
    assert result.exit_code == 2 and "never starts one" in result.output
    assert not (tmp_path / "pgdata").exists()
    url = runner.invoke(app, ["db", "url", "--role", "owner"])
    assert url.output.strip() == "postgresql://nobody@127.0.0.1:1/none"


def test_unreachable_database_is_a_clear_error(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env["ROAR_DATABASE_URL"] = "postgresql://nobody@127.0.0.1:1/none"
    done = subprocess.run(
        [sys.executable, "-m", "roar.cli", "status"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode != 0
    assert "Traceback" not in done.stderr
    assert "cannot" in done.stderr.lower() or "connect" in done.stderr.lower()
