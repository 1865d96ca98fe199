"""`roar db cluster ...`, `roar db distribute` and `roar db rebalance` where they cannot run: what to do instead.

Running them on a real cluster is the citus tier's (tests/citus/test_cluster_cli.py).
"""

from __future__ import annotations

from typer.testing import CliRunner

from roar.cli import app

runner = CliRunner()


def test_without_the_citus_source_start_says_where_to_get_citus_and_how_to_use_a_coordinator(tmp_path, monkeypatch):
    monkeypatch.setenv("ROAR_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("ROAR_CITUS_VENDOR_DIR", str(tmp_path / "empty"))
    (tmp_path / "empty").mkdir()
    result = runner.invoke(app, ["db", "cluster", "start", "--workers", "2"])
    assert result.exit_code == 1
    said = " ".join(result.output.split())
    assert f"no citus-<version>.tar.gz in {tmp_path / 'empty'}" in said
    assert "citusdata/citus" in said and "ROAR_CITUS_VENDOR_DIR" in said
    assert "ROAR_DATABASE_URL=postgresql://" in said and "roar migrate" in said
    assert not (tmp_path / "data" / "citus").exists()  # nothing made


def test_status_without_a_cluster_says_how_to_make_one(tmp_path, monkeypatch):
    monkeypatch.setenv("ROAR_DATA_DIR", str(tmp_path))
    result = runner.invoke(app, ["db", "cluster", "status"])
    assert result.exit_code == 3 and "`roar db cluster start` makes one" in result.output
    assert runner.invoke(app, ["db", "cluster", "stop"]).output.strip() == "not running"


def test_distribute_and_rebalance_refuse_a_database_without_citus(db, env_for):
    env_for(db)
    for command in ("distribute", "rebalance"):
        result = runner.invoke(app, ["db", command])
        assert result.exit_code == 2, result.output
        assert "no Citus extension" in result.output and "roar db cluster start" in result.output
