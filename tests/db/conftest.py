"""Fixtures of the database layer's tests."""

from __future__ import annotations

import pytest

from roar.db.connect import connect


@pytest.fixture
def owner(db):
    """A connection as the schema's owner, for reading the catalogue."""
    with connect(db, "owner") as conn:
        yield conn
