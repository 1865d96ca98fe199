"""A worker added to a cluster that holds ROAR, the shards rebalanced onto it while the API answers: nothing lost.

A cluster of its own (two workers, then three), so that the session's cluster
keeps its shape. Knowledge, predictions, the outbox and the served factors
are loaded first; ``citus_rebalance_start`` then moves shard groups to the
new worker by logical replication while reads and writes go through the REST
API; afterwards every row is still there, the writes made meanwhile too, and
the new worker holds shards.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import psycopg
import pytest

from roar.api.serve import serving
from roar.db import apikeys, cluster, distribution, migrate
from roar.db.connect import connect
from roar.db.importer import import_records
from roar.settings import Settings
from tests.citus.conftest import require_source
from tests.worker.test_factor_serving import planted, run_worker, served_settings

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

TABLES = ("action_object", "object_feature", "interaction", "change", "affordance_object_factor")
CONTENT = {
    "action_object": "SELECT md5(string_agg(format('%s|%s|%s|%s|%s|%s', object, action, role, relation, source, "
    "confidence), ',' ORDER BY object, action, role, source)) FROM roar.action_object",
    "change": "SELECT md5(string_agg(format('%s|%s|%s', id, keys, processed_run), ',' ORDER BY id)) FROM roar.change",
    "affordance_object_factor": "SELECT md5(string_agg(format('%s|%s', object, factor), ',' ORDER BY object)) "
    "FROM roar.affordance_object_factor",
}


@pytest.fixture
def growing() -> Iterator[Settings]:
    """A two-worker cluster of its own; the test grows it."""
    settings = Settings(database_url=None, data_dir=Path(tempfile.mkdtemp(prefix="roar-citus-grow-")))
    require_source(settings)
    try:
        made = cluster.start(settings, 2)
        migrate.upgrade(made.url(settings.database_name))
        yield settings.model_copy(update={"database_url": made.url(settings.database_name)})
    finally:
        cluster.stop(settings)
        shutil.rmtree(settings.data_dir, ignore_errors=True)


def _content(settings: Settings) -> dict[str, object]:
    with connect(settings, "owner") as conn:
        counts = {t: conn.execute(f"SELECT count(*) FROM roar.{t}").fetchone()[0] for t in TABLES}
        return {**counts, **{f"{t} content": conn.execute(q).fetchone()[0] for t, q in CONTENT.items()}}


def _placements(settings: Settings) -> dict[int, int]:
    with connect(settings, "owner") as conn:
        return dict(
            conn.execute(
                "SELECT n.nodeport, count(*) FROM pg_dist_placement p JOIN pg_dist_node n ON n.groupid = p.groupid "
                "JOIN pg_dist_shard s ON s.shardid = p.shardid JOIN pg_dist_partition d ON d.logicalrelid = "
                "s.logicalrelid WHERE d.partmethod = 'h' GROUP BY 1"
            ).fetchall()
        )


def test_a_new_worker_takes_shards_while_the_api_answers_and_nothing_is_lost(growing):
    records, _ = planted(n_objects=60)
    with connect(growing, "client") as conn:
        import_records(conn, records, "action_object", "observed")
        conn.commit()
    run_worker(served_settings(growing))  # predictions, served factors, outbox marked
    before = _content(growing)
    assert before["affordance_object_factor"] > 50 and before["change"] > 0  # the served factors exist
    with connect(growing, "owner") as conn:
        key = apikeys.create(conn, "rebalance")
    with serving(growing) as url, httpx.Client(base_url=url, timeout=60) as http:
        expected = {o: http.get("/v1/affordances", params={"object": o}).json() for o in ("thing1", "thing2", "thing3")}
        made = cluster.start(growing, 3)  # the third worker, registered with ROAR's database
        new_port = made.workers[-1].port
        assert new_port not in _placements(growing)
        answers: list[tuple[int, bool]] = []
        writes: list[int] = []
        done = threading.Event()

        def keep_asking() -> None:
            n = 0
            while not done.is_set():
                n += 1
                o = f"thing{n % 3 + 1}"
                got = http.get("/v1/affordances", params={"object": o})
                answers.append((got.status_code, got.status_code == 200 and got.json() == expected[o]))
                row = {"kind": "action_object", "action": "cut", "object": f"newcomer{n}", "relation": True}
                wrote = http.post("/v1/observations", headers={"X-API-Key": key}, json={"observations": [row]})
                writes.append(wrote.status_code)

        asker = threading.Thread(target=keep_asking)
        asker.start()
        try:
            with psycopg.connect(growing.database_url, autocommit=True) as conn:
                started = time.monotonic()
                moved = distribution.rebalance(conn)
                took = time.monotonic() - started
        finally:
            done.set()
            asker.join(timeout=120)
    assert moved.moves > 0 and moved.state == "finished", moved
    assert _placements(growing).get(new_port, 0) > 0
    assert answers and all(answers), f"{sum(1 for a in answers if a != (200, True))} of {len(answers)} reads failed"
    assert writes and set(writes) == {201}, writes
    after = _content(growing)
    assert after["object_feature"] == before["object_feature"] and after["interaction"] == before["interaction"]
    assert after["affordance_object_factor content"] == before["affordance_object_factor content"]
    with connect(growing, "client") as conn:
        newcomers = conn.execute(
            "SELECT count(*) FROM roar.action_object WHERE object LIKE 'newcomer%%' AND source = 'observed'"
        ).fetchone()[0]
        kept = conn.execute(
            "SELECT count(*) FROM roar.action_object WHERE object NOT LIKE 'newcomer%%'"
        ).fetchone()[0]
    assert newcomers == len(writes) and kept == before["action_object"]
    print(f"rebalance: {moved.moves} moves in {took:.1f} s, {len(answers)} reads and {len(writes)} writes meanwhile")
