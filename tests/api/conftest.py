"""The API in front of each test's own real database.

Most tests call the ASGI app in-process through Starlette's ``TestClient`` (an
httpx client: real requests, real routing, real PostgreSQL, no socket), which
keeps them fast. :func:`seeded_api` serves the same app with uvicorn on a
loopback port, for the tests about what only a real server does (body limits
and timeouts, malformed HTTP, the documented curl examples).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import httpx
import pytest
from starlette.testclient import TestClient

from roar.api.app import create_app
from roar.api.serve import serving
from roar.db import apikeys
from roar.db.connect import connect
from roar.settings import Settings


@dataclass
class Api:
    url: str
    settings: Settings
    key: str

    def client(self, key: str | None = None) -> httpx.Client:
        headers = {"X-API-Key": key} if key else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=30)


@dataclass
class InProcessApi(Api):
    """The same interface as :class:`Api`; each client gets an app of its own, whose lifespan runs in ``with``."""

    def client(self, key: str | None = None) -> httpx.Client:
        headers = {"X-API-Key": key} if key else {}
        return TestClient(create_app(self.settings), base_url=self.url, headers=headers)


@contextmanager
def seeded_api(server) -> Iterator[Api]:
    """A database of its own holding what `roar seed` loads, an API key, and the API in front of it."""
    from roar.seeding import load_shipped_knowledge
    from tests.conftest import create_database, drop_database

    name = create_database(server)
    db = Settings(database_url=server.url(name), data_dir=server.settings.data_dir)
    with connect(db, "client") as conn:
        load_shipped_knowledge(conn)
    with connect(db, "owner") as conn:
        key = apikeys.create(conn, "seeded")
    try:
        with serving(db) as url:
            yield Api(url, db, key)
    finally:
        drop_database(server, name)


def insert_predictions(settings: Settings, obj: str, probabilities: dict[str, float]) -> int:
    """What a refit would write for an object: predicted (action, null) cells of one finished run."""
    with connect(settings, "learner") as conn:
        run = conn.execute(
            "INSERT INTO roar.model_run (table_name, learner, status) VALUES ('roar.action_object', 'test', "
            "'finished') RETURNING id"
        ).fetchone()[0]
        for action, p in probabilities.items():
            conn.execute(
                "INSERT INTO roar.action_object (action, object, relation, confidence, source, model_run) "
                "VALUES (%s, %s, true, %s, 'predicted', %s)",
                (action, obj, p, run),
            )
        conn.commit()
    return run


@pytest.fixture
def api(db: Settings) -> Api:
    with connect(db, "owner") as conn:
        key = apikeys.create(conn, "tests")
    return InProcessApi("http://testserver", db, key)
