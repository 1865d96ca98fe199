"""A worker node stopped in the middle of a write: a clear error, nothing half written; started again, it recovers.

Citus commits a write to several workers in two phases: a node gone before
its PREPARE aborts the whole transaction, the parts on the other nodes
included (those are rolled back, by the coordinator or by its recovery of
prepared transactions). These tests stop a real worker (``pg_ctl -m
immediate``, as a crash would) while a write is open, through SQL and through
the REST API.
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import psycopg
import pytest

from roar.api.serve import serving
from roar.db import apikeys, cluster
from roar.db.connect import connect
from roar.settings import Settings
from tests.citus.conftest import LocalCluster

pytestmark = [pytest.mark.citus, pytest.mark.slow, pytest.mark.xdist_group("citus")]

OBJECTS = [f"crate-{i}" for i in range(40)]  # enough names to land on every worker's shards
DROPS = "INSERT INTO roar.action_object (action, object, relation) SELECT 'drop', o, true FROM unnest(%s::text[]) o"


def _records(action: str = "cut") -> list[dict]:
    return [{"action": action, "object": o, "relation": True} for o in OBJECTS]


def _stored(settings: Settings) -> int:
    with connect(settings, "client") as conn:
        return int(conn.execute("SELECT count(*) FROM roar.action_object WHERE object LIKE 'crate-%'").fetchone()[0])


def _on_both_workers(settings: Settings) -> set[str]:
    """The workers holding the shards of OBJECTS: the write below must span more than one."""
    with connect(settings, "owner") as conn:
        rows = conn.execute(
            "SELECT DISTINCT n.nodename || ':' || n.nodeport FROM unnest(%s::text[]) AS o "
            "JOIN pg_dist_shard s ON s.logicalrelid = 'roar.action_object'::regclass "
            "AND get_shard_id_for_distribution_column('roar.action_object', o) = s.shardid "
            "JOIN pg_dist_placement p ON p.shardid = s.shardid JOIN pg_dist_node n ON n.groupid = p.groupid",
            (OBJECTS,),
        ).fetchall()
    return {r for (r,) in rows}


@pytest.fixture
def one_worker_down(citus_cluster: LocalCluster, citus_db) -> Iterator[tuple[LocalCluster, int]]:
    """The cluster, and a function to stop worker 1 in the middle of a write; it runs again afterwards."""
    made = citus_cluster.refresh().made
    yield citus_cluster, 1  # the tests stop it and start it again; if one fails midway, it is started here
    cluster.start_node(citus_cluster.refresh().made, 1)
    with psycopg.connect(made.url(citus_db.database_name), autocommit=True) as conn:
        conn.execute("SELECT recover_prepared_transactions()")


def test_a_worker_lost_before_commit_aborts_the_whole_write(citus_db, one_worker_down):
    local, worker = one_worker_down
    assert len(_on_both_workers(citus_db)) == 2
    with connect(citus_db, "client") as conn:
        conn.execute("INSERT INTO roar.object (name) SELECT unnest(%s::text[])", (OBJECTS,))  # registered first
        conn.commit()
        conn.execute(DROPS, (OBJECTS,))
        assert cluster.stop_node(local.refresh().made, worker, mode="immediate")
        with pytest.raises(psycopg.Error) as lost:
            conn.commit()
    # the lost node, named: "server closed the connection unexpectedly ... while executing command on localhost:P"
    message = str(lost.value)
    assert "connection" in message and f"localhost:{local.made.nodes[worker].port}" in message, message
    cluster.start_node(local.refresh().made, worker)
    with psycopg.connect(citus_db.database_url, autocommit=True) as owner:
        owner.execute("SELECT recover_prepared_transactions()")
        remaining = owner.execute(
            "SELECT count(*) FROM run_command_on_workers('SELECT count(*) FROM pg_prepared_xacts') "
            "WHERE result::int > 0"
        ).fetchone()
        assert remaining == (0,)
    with connect(citus_db, "client") as conn:
        assert conn.execute("SELECT count(*) FROM roar.action_object WHERE action = 'drop'").fetchone() == (0,)
        assert conn.execute("SELECT count(*) FROM roar.change WHERE keys ->> 'action' = 'drop'").fetchone() == (0,)
    # recovered: the same write goes through, whole
    with connect(citus_db, "client") as conn:
        conn.execute(DROPS, (OBJECTS,))
        conn.commit()
        assert conn.execute("SELECT count(*) FROM roar.action_object WHERE action = 'drop'").fetchone() == (40,)


def test_the_api_answers_503_while_a_worker_is_down_writes_nothing_and_recovers(citus_db, one_worker_down):
    local, worker = one_worker_down
    with connect(citus_db, "owner") as conn:
        key = apikeys.create(conn, "faults")
    body = {"observations": [{"kind": "action_object", **r} for r in _records()]}
    with serving(citus_db) as url, httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=60) as http:
        assert cluster.stop_node(local.refresh().made, worker, mode="immediate")
        answer = http.post("/v1/observations", json=body)
        assert answer.status_code == 503, answer.text
        assert answer.json() == {"detail": "the database is unavailable; try again shortly"}
        cluster.start_node(local.refresh().made, worker)
        assert _stored(citus_db) == 0
        answer = http.post("/v1/observations", json=body)
        assert answer.status_code == 201, answer.text
        assert answer.json() == {"written": {"roar.action_object": len(OBJECTS)}}
    assert _stored(citus_db) == len(OBJECTS)
