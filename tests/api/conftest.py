"""A real uvicorn server on a free loopback port, per test, in front of the test's own database."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest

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


def serve(settings: Settings) -> Iterator[str]:
    """The API on a free loopback port (a generator, so tests write ``for url in serve(db):``)."""
    with serving(settings) as url:
        yield url


@pytest.fixture
def api(db: Settings) -> Iterator[Api]:
    with connect(db, "owner") as conn:
        key = apikeys.create(conn, "tests")
    for url in serve(db):
        yield Api(url, db, key)
