"""Reads from hot standbys (ROAR_READ_URLS), against real standbys of the session's PostgreSQL.

The read-your-writes tests use a standby that applies each commit only
``DELAY`` seconds after the primary made it (recovery_min_apply_delay): a
stale read is then certain, not a race, so a router that sent the caller's
own read to that standby would fail here. That the standby really answers
the other reads is shown twice: by ``X-ROAR-Read-From``, and by the older
answer it gives.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator

import httpx
import psycopg
import pytest

from roar.api.replicas import WalClock, safe_url
from roar.api.serve import serving
from roar.db import apikeys, replication
from roar.db.connect import connect
from roar.settings import Settings
from tests.api.conftest import InProcessApi
from tests.standbys import database_of, primary_position, standby_of, url_on, wait_replayed

DELAY = 2.0  # seconds the delayed standby holds every commit back
READ_FROM, LSN = "X-ROAR-Read-From", "X-ROAR-LSN"
CUT = {"kind": "action_object", "action": "cut", "object": "courgette", "relation": True, "confidence": 0.9}


@pytest.fixture(scope="module")
def delayed(pg_server):
    with standby_of(pg_server, delay=DELAY) as made:
        yield made


def _replicated(db: Settings, made, **settings) -> InProcessApi:
    """The API of the test's database, reading from its copy on ``made`` once the standby has the database."""
    with connect(db, "owner") as conn:
        key = apikeys.create(conn, "tests")
    wait_replayed(made, primary_position_of(db))
    read = Settings(
        database_url=db.database_url,
        data_dir=db.data_dir,
        read_urls=[url_on(made, database_of(db))],
        read_check_interval=0.2,
        **settings,
    )
    return InProcessApi("http://testserver", read, key)


def primary_position_of(db: Settings) -> int:
    with connect(db, "owner", autocommit=True) as conn:
        return replication.wal_position(conn)


def _cells(response: httpx.Response) -> list[tuple]:
    assert response.status_code == 200, response.text
    return [(row["action"], row["relation"], row["provenance"]) for row in response.json()]


def test_a_read_carrying_the_writes_position_sees_it_and_the_standby_answers_the_rest(db, delayed):
    api = _replicated(db, delayed)
    with api.client(api.key) as http:
        assert http.get("/v1/objects").headers[READ_FROM] == "standby 1"
        written = http.post("/v1/observations", json={"observations": [CUT]})
        assert written.status_code == 201, written.text
        position = written.headers[LSN]

        own = http.get("/v1/affordances", params={"object": "courgette"}, headers={LSN: position})
        assert _cells(own) == [("cut", True, "observed")]
        assert own.headers[READ_FROM] == "primary"  # the standby holds the commit back for DELAY seconds

        other = http.get("/v1/affordances", params={"object": "courgette"})  # no position: any server may answer
        assert other.headers[READ_FROM] == "standby 1"
        assert other.status_code == 404, "the delayed standby gives the older answer: it has not applied the write"

        wait_replayed(delayed, replication.lsn_value(position))
        later = http.get("/v1/affordances", params={"object": "courgette"}, headers={LSN: position})
        assert _cells(later) == [("cut", True, "observed")]
        assert later.headers[READ_FROM] == "standby 1"  # replayed now: the standby may answer the caller too


def test_every_read_only_endpoint_goes_to_the_standby_and_the_rest_to_the_primary(db, delayed):
    api = _replicated(db, delayed)
    reads = ["/v1/objects", "/v1/objects/banana", "/v1/affordances", "/v1/interactions", "/v1/suggestions",
             "/v1/models"]  # fmt: skip
    with api.client(api.key) as http:
        http.post("/v1/observations", json={"observations": [{**CUT, "object": "banana"}]}).raise_for_status()
        wait_replayed(delayed, primary_position_of(db))
        for path in reads:
            answer = http.get(path)
            assert answer.status_code == 200, (path, answer.text)
            assert answer.headers[READ_FROM] == "standby 1", path
        # replacements: the knowledge cache checks its version on the primary and loads from it too, so a write is
        # seen at once although the delayed standby has not applied it yet
        http.post("/v1/observations", json={"observations": [CUT]}).raise_for_status()
        found = http.post("/v1/replacements", json={"missing": "knife", "required": [{"action": "cut"}],
                                                    "candidates": ["courgette"]})  # fmt: skip
        assert found.status_code == 200 and [r["object"] for r in found.json()["replacements"]] == ["courgette"]
        assert READ_FROM not in found.headers and READ_FROM not in http.get("/v1/health").headers


LAGGING = 10.0  # seconds a standby holds commits back in the lag test: far past read_max_lag, even under load


def _read_from(http, until: str, deadline: float = 30.0):
    """The courgette's cells, asked again until ``until`` answers them (the router samples lag every 0.2 s)."""
    stop = time.monotonic() + deadline
    while True:
        answer = http.get("/v1/affordances", params={"object": "courgette"})  # no position given
        if answer.headers[READ_FROM] == until or time.monotonic() > stop:
            return answer
        time.sleep(0.05)


def test_a_standby_further_behind_than_read_max_lag_is_skipped_until_it_catches_up(db, pg_server, caplog):
    with standby_of(pg_server, delay=LAGGING) as lagging:
        api = _replicated(db, lagging, read_max_lag=0.5)
        with api.client(api.key) as http, caplog.at_level(logging.INFO, "roar.api.replicas"):
            assert http.get("/v1/objects").headers[READ_FROM] == "standby 1"
            position = http.post("/v1/observations", json={"observations": [CUT]}).headers[LSN]
            late = _read_from(http, "primary")  # once the lag passes 0.5 s; the standby has not replayed it yet
            assert late.headers[READ_FROM] == "primary" and _cells(late) == [("cut", True, "observed")]
            assert "is more than 0.5 s behind the primary" in caplog.text
            wait_replayed(lagging, replication.lsn_value(position), timeout=LAGGING + 60)
            again = _read_from(http, "standby 1")
            assert again.headers[READ_FROM] == "standby 1" and _cells(again) == [("cut", True, "observed")]
            assert "has caught up" in caplog.text


def test_a_url_of_another_database_is_never_read(db, pg_server, delayed, caplog):
    api = _replicated(db, delayed)
    api.settings = api.settings.model_copy(update={"read_urls": [url_on(delayed, pg_server.settings.database_name)]})
    with caplog.at_level(logging.ERROR, "roar.api.replicas"), api.client() as http:
        answer = http.get("/v1/objects")
        assert answer.status_code == 200 and answer.headers[READ_FROM] == "primary"
    assert "is another database" in caplog.text


def test_a_malformed_position_is_refused(db, delayed):
    api = _replicated(db, delayed)
    with api.client() as http:
        answer = http.get("/v1/objects", headers={LSN: "yesterday"})
    assert answer.status_code == 422 and "not a WAL position" in answer.json()["detail"]


@pytest.fixture
def live(pg_server, db) -> Iterator[tuple]:
    """A standby without delay, of its own (the test promotes or stops it), and the API over real HTTP (uvicorn)."""
    with standby_of(pg_server) as made:
        api = _replicated(db, made)
        with serving(api.settings) as url:
            yield made, url, api.key


def _until_the_standby_answers(http: httpx.Client) -> None:
    """A separate API process checks its standby's lag on its own clock: under load, after the first request."""
    deadline = time.monotonic() + 60  # a poll: as fast as the condition, patient under load
    while http.get("/v1/objects").headers[READ_FROM] != "standby 1":
        assert time.monotonic() < deadline, "the standby was never used"
        time.sleep(0.1)


def test_a_promoted_standby_is_never_read_again(pg_server, db, live, caplog):
    from roar.db import standby

    made, url, key = live
    with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=30) as http, caplog.at_level(logging.INFO):
        _until_the_standby_answers(http)
        standby.promote(pg_server.settings, made.name)
        # the promoted server now takes writes of its own, which are not ROAR's knowledge
        with psycopg.connect(url_on(made, database_of(db), "postgres"), autocommit=True) as promoted:
            promoted.execute("INSERT INTO roar.object (name) VALUES ('ghost')")
            promoted.execute("INSERT INTO roar.action_object (action, object, relation) VALUES ('cut', 'ghost', true)")
        http.post("/v1/observations", json={"observations": [CUT]}).raise_for_status()
        for _ in range(5):
            answer = http.get("/v1/affordances")
            assert answer.headers[READ_FROM] == "primary"
            objects = {row["object"] for row in answer.json()}
            assert "courgette" in objects and "ghost" not in objects
        assert http.get("/v1/objects/ghost").status_code == 404
    assert "no longer in recovery (promoted?)" in caplog.text


def test_a_stopped_standby_falls_back_to_the_primary_and_is_used_again_when_it_returns(pg_server, db, live, caplog):
    from roar.db import standby

    made, url, key = live
    with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=30) as http, caplog.at_level(logging.INFO):
        _until_the_standby_answers(http)
        standby.stop(pg_server.settings, made.name)
        position = http.post("/v1/observations", json={"observations": [CUT]}).headers[LSN]
        for _ in range(3):  # no error for the client: the primary answers, and sees the write
            answer = http.get("/v1/objects/courgette")
            assert answer.status_code == 200 and answer.headers[READ_FROM] == "primary"
        assert "its reads go to the primary" in caplog.text
        standby.start(pg_server.settings, made.name)
        deadline = time.monotonic() + 60  # a poll: as fast as the condition, patient under load
        while (answer := http.get("/v1/objects/courgette", headers={LSN: position})).headers[READ_FROM] != "standby 1":
            assert time.monotonic() < deadline, "the standby was not used again"
            time.sleep(0.1)
        assert answer.status_code == 200, "it caught up through its slot: the write made while it was stopped"
        standby.remove(pg_server.settings, made.name)
        answer = http.get("/v1/objects/courgette")
        assert answer.status_code == 200 and answer.headers[READ_FROM] == "primary"


# -- the pure parts ------------------------------------------------------------------------------------------------


def test_the_wal_clock_bounds_staleness_by_the_newest_sample_a_position_covers():
    clock = WalClock(horizon=10)
    for second, position in [(0, 100), (1, 100), (2, 250), (3, 400)]:
        clock.add(second, position)
    assert clock.staleness(400, now=3.5) == 0.5  # has everything: as fresh as the newest sample
    assert clock.staleness(300, now=3.5) == 1.5  # has the position of second 2, not that of second 3
    assert clock.staleness(100, now=3.5) == 2.5  # an idle primary (same position twice): the later sample counts
    assert clock.staleness(99, now=3.5) == math.inf
    clock.add(20, 500)  # samples older than the horizon go, the newest stays
    assert [when for when, _ in clock.samples] == [20]


def test_positions_and_urls():
    assert replication.lsn_value("16/B374D848") == (0x16 << 32) | 0xB374D848
    assert replication.lsn_text(replication.lsn_value("0/3020DF0")) == "0/3020DF0"
    for bad in ("", "0/", "x/1", "0/1/2", "123456789/0"):
        with pytest.raises(ValueError):
            replication.lsn_value(bad)
    assert safe_url("postgresql://u:secret@h:5/db") == "postgresql://u:***@h:5/db"
    assert safe_url("postgresql://u@/db?host=/tmp") == "postgresql://u@/db?host=/tmp"


def test_one_standby_position_replays_past_the_commit_position(pg_server, db, delayed):
    """commit_position after a commit is at or past the commit: a standby that replayed it shows the row."""
    with connect(db, "owner") as conn:
        conn.execute("INSERT INTO roar.object (name) VALUES ('zucchini')")
        conn.commit()
        position = replication.commit_position(conn)
        assert conn.info.transaction_status == psycopg.pq.TransactionStatus.IDLE  # nothing left open in a pool
    wait_replayed(delayed, replication.lsn_value(position))
    with psycopg.connect(url_on(delayed, database_of(db))) as copy:
        assert copy.execute("SELECT count(*) FROM roar.object WHERE name = 'zucchini'").fetchone() == (1,)
    assert primary_position(pg_server) >= replication.lsn_value(position)
