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


def _tier(tmp_path, monkeypatch):
    import subprocess
    import sys

    env = {"ROAR_CITUS_VENDOR_DIR": str(tmp_path / "vendor"), "ROAR_CITUS_CACHE_DIR": str(tmp_path / "cache"),
           "ROAR_DATA_DIR": str(tmp_path / "data")}  # fmt: skip
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    done = subprocess.run([sys.executable, "-m", "roar.db.cluster", "--tier"], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    return done.returncode, " ".join(done.stdout.split())


def test_ci_says_plainly_whether_the_citus_tier_runs_and_why_not(tmp_path, monkeypatch):
    """`.ci/run` runs the tier where the source is found and built (exit 0), and otherwise says why not (3)."""
    from roar.db import cluster
    from roar.settings import Settings

    (tmp_path / "vendor").mkdir()
    code, said = _tier(tmp_path, monkeypatch)
    assert code == 3 and said.startswith("citus tier: SKIPPED, no Citus source here") and "citus-<version>" in said
    tarball = tmp_path / "vendor" / "citus-14.0.1.tar.gz"
    tarball.write_bytes(b"not the real source: only its hash keys the cache")
    code, said = _tier(tmp_path, monkeypatch)
    assert code == 3 and "is not built yet: `roar db cluster start` builds it once" in said and str(tarball) in said
    key = cluster.build_key(tarball)
    (tmp_path / "cache" / key).mkdir(parents=True)
    (tmp_path / "cache" / key / "done").touch()
    assert cluster.cached_build(Settings()) is not None
    code, said = _tier(tmp_path, monkeypatch)
    assert code == 0 and said.startswith("citus tier: runs now") and str(tmp_path / "cache" / key) in said
