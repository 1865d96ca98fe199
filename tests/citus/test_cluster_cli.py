"""`roar db cluster start / status`, `roar db status`, `roar db distribute` and `roar migrate` on the real cluster."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from roar.cli import app
from tests.citus.conftest import LocalCluster

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

runner = CliRunner()


def test_start_again_status_and_the_coordinators_database(citus_cluster: LocalCluster, citus_db, monkeypatch):
    monkeypatch.setenv("ROAR_DATA_DIR", str(citus_cluster.settings.data_dir))
    monkeypatch.delenv("ROAR_DATABASE_URL", raising=False)
    started = runner.invoke(app, ["db", "cluster", "start", "--workers", "2"])
    assert started.exit_code == 0, started.output
    made = citus_cluster.refresh().made
    assert started.output.strip().splitlines()[-1] == made.url("roar")  # the URL last, for ROAR_DATABASE_URL=$(...)
    status = runner.invoke(app, ["db", "cluster", "status"])
    assert status.exit_code == 0, status.output
    for node in made.nodes:
        assert f"│ {node.name}" in status.output and str(node.port) in status.output
    assert "Citus 14" in status.output
    monkeypatch.setenv("ROAR_DATABASE_URL", citus_db.database_url)
    assert "tables placed as planned" in runner.invoke(app, ["db", "status"]).output
    assert runner.invoke(app, ["db", "distribute"]).output.strip() == "already placed as planned"
    assert runner.invoke(app, ["migrate"]).output.strip() == f"already at revision {citus_db_revision()}"
    assert "the shards were balanced already" in runner.invoke(app, ["db", "rebalance"]).output


def citus_db_revision() -> str:
    from roar.db import migrate

    return migrate.head_revision()
