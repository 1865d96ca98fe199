"""The worker on the cluster: woken by NOTIFY on the coordinator when ROAR writes, by its poll when SQL does.

A shard's trigger may not NOTIFY (PostgreSQL refuses to PREPARE a transaction
that did, and a write to two workers commits in two phases), so ROAR's write
paths notify on the coordinator, where the worker listens.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from roar.db.connect import connect
from roar.db.importer import import_records
from roar.db.seed import load_seed_knowledge
from tests.worker.test_worker import wait_until

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

POLL = 600  # seconds between the worker's own checks: far longer than any wake-up below may take


def _pending(settings) -> int:
    with connect(settings, "client") as conn:
        return int(conn.execute("SELECT count(*) FROM roar.change WHERE processed_run IS NULL").fetchone()[0])


def test_an_import_wakes_the_worker_listening_on_the_coordinator(citus_db):
    with connect(citus_db, "client", autocommit=True) as conn:
        load_seed_knowledge(conn)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROAR_")}
    env.update(ROAR_DATABASE_URL=citus_db.database_url or "", ROAR_WORKER_POLL_INTERVAL=str(POLL))
    worker = subprocess.Popen([sys.executable, "-m", "roar.cli", "worker"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        wait_until(lambda: _pending(citus_db) == 0, timeout=120, every=0.2)  # the start-up pass
        with connect(citus_db, "learner", autocommit=True) as listener:
            listener.execute("LISTEN roar_change")
            with connect(citus_db, "client") as conn:
                import_records(conn, [{"action": "cut", "object": "quince", "relation": True}], "action_object")
                conn.commit()
            heard = [n.payload for n in listener.notifies(timeout=10, stop_after=1)]
        assert heard == ["roar.action_object"]
        wait_until(lambda: _pending(citus_db) == 0, timeout=POLL / 4, every=0.1)  # long before the poll
        with connect(citus_db, "client") as conn:
            quince = conn.execute(
                "SELECT count(*) FROM roar.action_object WHERE object = 'quince' AND source = 'predicted'"
            ).fetchone()[0]
        assert quince > 0, "the refit the import woke predicted the new object's other cells"
        assert worker.poll() is None
    finally:
        worker.terminate()
        worker.wait(timeout=30)
