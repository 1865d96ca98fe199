"""docs/sql.md: the seed report's SQL session, run through the real psql, prints what the page shows."""

from __future__ import annotations

import re
import shutil
import subprocess

from roar.db import embedded
from roar.db.connect import role_url
from tests.conftest import REPO


def block(text: str, name: str) -> str:
    found = re.search(rf"<!-- {name}:begin -->\n```\w*\n(.*?)\n```\n<!-- {name}:end -->", text, re.S)
    assert found, f"docs/sql.md lacks the {name} block"
    return found.group(1)


def test_sql_session_in_docs_runs_as_documented(db, tmp_path):
    page = (REPO / "docs" / "sql.md").read_text()
    session = tmp_path / "session.sql"
    session.write_text(block(page, "session") + "\n")
    psql = shutil.which("psql", path=str(embedded.bin_dir()))
    assert psql is not None
    done = subprocess.run(
        [psql, "-X", "-q", "-a", "-v", "ON_ERROR_STOP=1", role_url(db, "client"), "-f", str(session)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip("\n") == block(page, "output")
    assert 'relation "object_action" already exists, skipping' in done.stderr


def test_correcting_and_confirming_predictions_as_documented(db, env_for, tmp_path):
    """The documented path: `roar seed`, `roar worker --once`, then the page's corrections through psql."""
    from typer.testing import CliRunner

    from roar.cli import app
    from roar.worker.loop import Worker

    env_for(db)
    assert CliRunner().invoke(app, ["seed"]).exit_code == 0
    Worker(db, once=True).run()
    page = (REPO / "docs" / "sql.md").read_text()
    corrections = tmp_path / "corrections.sql"
    corrections.write_text(block(page, "corrections") + "\n")
    psql = shutil.which("psql", path=str(embedded.bin_dir()))
    done = subprocess.run(
        [psql, "-X", "-q", "-v", "ON_ERROR_STOP=1", role_url(db, "client"), "-f", str(corrections)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout == block(page, "corrections-output") + "\n"


def test_the_watch_example_fills_the_carrots_cell(db, tmp_path):
    """docs/worker.md, "Making any table intelligent": the block through psql, one refit, the cell is filled."""
    import psycopg

    from roar.worker.loop import Worker

    page = (REPO / "docs" / "worker.md").read_text()
    example = tmp_path / "watch.sql"
    example.write_text(block(page, "watch") + "\n")
    psql = shutil.which("psql", path=str(embedded.bin_dir()))
    done = subprocess.run([psql, "-X", "-q", "-v", "ON_ERROR_STOP=1", role_url(db, "client"), "-f", str(example)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    Worker(db, once=True).run()
    with psycopg.connect(role_url(db, "client")) as conn:
        filled = conn.execute("SELECT rollable IS NOT NULL FROM object_object_feature WHERE object = 'carrot'")
        assert filled.fetchone() == (True,)
        cells = conn.execute("SELECT row_key->>'object', column_name FROM roar.predicted_cell").fetchall()
    assert cells == [("carrot", "rollable")]
