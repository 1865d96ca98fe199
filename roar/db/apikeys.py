"""API keys: created by the owner, stored as SHA-256 digests, checked in constant time.

A key reads ``roar_<id>_<secret>``: the id finds the row, the secret (256
random bits) is compared by digest with :func:`hmac.compare_digest`, so
neither the lookup nor the comparison leaks how much of a guess was right.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import psycopg
from psycopg import AsyncConnection

KEY_PATTERN = re.compile(r"^roar_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")


@dataclass(frozen=True)
class ApiKey:
    id: str
    name: str
    created_at: datetime
    revoked_at: datetime | None


def _digest(secret: str) -> bytes:
    return hashlib.sha256(secret.encode()).digest()


def create(conn: psycopg.Connection, name: str) -> str:
    """Store a new key (owner connection) and return it; it is shown once and never again."""
    if not name.strip():
        raise ValueError("a key needs a non-empty name")
    key_id, secret = secrets.token_hex(6), secrets.token_urlsafe(32)
    conn.execute(
        "INSERT INTO roar.api_key (id, name, secret_sha256) VALUES (%s, %s, %s)",
        (key_id, name.strip(), _digest(secret)),
    )
    conn.commit()
    return f"roar_{key_id}_{secret}"


def list_keys(conn: psycopg.Connection) -> list[ApiKey]:
    rows = conn.execute("SELECT id, name, created_at, revoked_at FROM roar.api_key ORDER BY created_at").fetchall()
    return [ApiKey(*row) for row in rows]


KEY_ID_PATTERN = re.compile(r"^(?:roar_)?([0-9a-f]{12})$")


def key_id_of(given: str) -> tuple[str, str | None] | None:
    """(id, secret or None) of a whole key or of a key id ("roar_" optional); None for anything else."""
    text = given.strip()
    whole = KEY_PATTERN.match(text)
    if whole:
        return whole.group(1), whole.group(2)
    bare = KEY_ID_PATTERN.match(text)
    return (bare.group(1), None) if bare else None


def revoke(conn: psycopg.Connection, key_id: str, secret: str | None = None) -> bool:
    """Revoke a live key by id; given its secret too (a whole key), only when the secret is that key's."""
    done = conn.execute(
        "UPDATE roar.api_key SET revoked_at = now() WHERE id = %s AND revoked_at IS NULL "
        "AND (%s::bytea IS NULL OR secret_sha256 = %s::bytea)",
        (key_id, None if secret is None else _digest(secret), None if secret is None else _digest(secret)),
    ).rowcount
    conn.commit()
    return bool(done)


async def is_valid(conn: AsyncConnection[Any], key: str | None) -> bool:
    """True for a well-formed, live key (client connection: it may only call roar.api_key_digest)."""
    match = KEY_PATTERN.match(key or "")
    if match is None:
        return False
    key_id, secret = match.groups()
    cur = await conn.execute("SELECT roar.api_key_digest(%s)", (key_id,))
    row = await cur.fetchone()
    stored = next(iter(row.values())) if isinstance(row, dict) else (row[0] if row else None)
    return stored is not None and hmac.compare_digest(bytes(stored), _digest(secret))
