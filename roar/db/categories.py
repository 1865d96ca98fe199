"""SQL of the object taxonomy (migration 0015): is-a facts in, categories and their closure out.

``roar.object_category`` (object is-a category, with provenance),
``roar.category_parent`` (category is-a parent) and their closure
``roar.object_category_closure``. The rules (names cleaned, sources known,
objects registered, the outbox of the relation tables) are the database's;
this module only moves rows.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import psycopg
from psycopg import AsyncConnection
from psycopg.rows import dict_row

from roar.db.catalog import CLEAN_NAMES


class Reading(Protocol):
    """What a lexicon made of a name (roar.lexicon.Reading)."""

    @property
    def name(self) -> str: ...

    @property
    def sense(self) -> str: ...

    @property
    def note(self) -> str: ...

    @property
    def parents(self) -> Sequence[tuple[str, str]]: ...


@dataclass(frozen=True)
class Stored:
    objects: int  # object_category rows written (new or with a new sense/note)
    edges: int  # category_parent rows new


def store(conn: psycopg.Connection, readings: Iterable[Reading], source: str = "wordnet") -> Stored:
    """Each reading's object is-a its sense, and the sense's categories upward; idempotent. The caller commits.

    A name read again with another sense (a new WordNet, a new kitchen context) replaces the old reading of that
    source: the object keeps one sense per source.
    """
    readings = list(readings)
    if not readings:
        return Stored(0, 0)
    names = [r.name for r in readings]
    # registered first, as the merges do: under Citus the row's trigger runs on a worker's shard and cannot
    # register an object there (roar.object is a reference table)
    conn.execute("SELECT roar.register_objects(ARRAY(SELECT roar.clean_name(n) FROM unnest(%s::text[]) AS n))",
                 (names,))  # fmt: skip
    conn.execute(
        "DELETE FROM roar.object_category c USING unnest(%s::text[], %s::text[]) AS r (object, category) "
        "WHERE c.object = roar.clean_name(r.object) AND c.source = %s AND c.category <> roar.clean_name(r.category)",
        (names, [r.sense for r in readings], source),
    )
    objects = conn.execute(
        "INSERT INTO roar.object_category (object, category, source, sense, note) "
        "SELECT * FROM unnest(%s::text[], %s::text[], %s::text[], %s::text[], %s::text[]) "
        "ON CONFLICT (object, category, source) DO UPDATE SET sense = EXCLUDED.sense, note = EXCLUDED.note "
        "WHERE (roar.object_category.sense, roar.object_category.note) "
        "IS DISTINCT FROM (EXCLUDED.sense, EXCLUDED.note)",
        (names, [r.sense for r in readings], [source] * len(readings), [r.sense for r in readings],
         [r.note for r in readings]),
    ).rowcount  # fmt: skip
    edges = sorted({edge for r in readings for edge in r.parents})
    added = 0
    if edges:
        added = conn.execute(
            "INSERT INTO roar.category_parent (category, parent, source) "
            "SELECT c, p, %s FROM unnest(%s::text[], %s::text[]) AS e (c, p) ON CONFLICT DO NOTHING",
            (source, [c for c, _ in edges], [p for _, p in edges]),
        ).rowcount
    return Stored(objects, added)


def object_names(conn: psycopg.Connection) -> list[str]:
    return [name for (name,) in conn.execute("SELECT name FROM roar.object ORDER BY name")]


def cleaned_names(conn: psycopg.Connection, names: Sequence[str]) -> list[str]:
    """``names`` as the database stores them (roar.clean_name: case, width, white space), each once, in order;
    a name that cleans to nothing is left out. "Cup", "cup" and "ｃｕｐ" are one object, and one reading."""
    cleaned: dict[str, str | None] = dict(conn.execute(CLEAN_NAMES, (list(names),)).fetchall())  # the API's query
    return list(dict.fromkeys(c for c in (cleaned[n] for n in names) if c is not None))


def uncategorised(conn: psycopg.Connection, source: str = "wordnet") -> list[str]:
    """Objects with no category of this source yet."""
    return [
        name
        for (name,) in conn.execute(
            "SELECT o.name FROM roar.object o WHERE NOT EXISTS (SELECT 1 FROM roar.object_category c "
            "WHERE c.object = o.name AND c.source = %s) ORDER BY o.name",
            (source,),
        )
    ]


CATEGORIES_OF = (
    "SELECT k.category, k.depth, c.source, c.sense, c.note FROM roar.object_category_closure k "
    "LEFT JOIN roar.object_category c ON c.object = k.object AND c.category = k.category "
    "WHERE k.object = roar.clean_name(%s) ORDER BY k.depth, k.category"
)


def categories_of(conn: psycopg.Connection, name: str) -> list[dict[str, Any]]:
    """Every category of an object, nearest first: (category, depth, and for its own: source, sense, note)."""
    with conn.cursor(row_factory=dict_row) as cur:
        return cur.execute(CATEGORIES_OF, (name,)).fetchall()


async def categories_of_async(conn: AsyncConnection[Any], name: str, limit: int | None = None,
                              offset: int = 0) -> list[dict[str, Any]]:  # fmt: skip
    cur = await conn.execute(CATEGORIES_OF + " LIMIT %s OFFSET %s", (name, limit, offset))
    return list(await cur.fetchall())


def add_fact(conn: psycopg.Connection, obj: str, category: str, source: str = "observed",
             confidence: float | None = None) -> bool:  # fmt: skip
    """Object is-a category, stated by a person or a program; False when it was known. The caller commits."""
    return bool(
        conn.execute(
            "INSERT INTO roar.object_category (object, category, source, confidence) VALUES (%s, %s, %s, %s) "
            "ON CONFLICT (object, category, source) DO NOTHING",
            (obj, category, source, confidence),
        ).rowcount
    )


# what each of the taxonomy's rules means, by its constraint's name (migration 0015): a client is told the rule,
# not the database's text ("new row for relation ... violates check constraint ...")
CONSTRAINT_MESSAGES = {
    "object_category_not_itself": "an object cannot be its own category",
    "object_category_confidence_in_range": "confidence must be between 0 and 1",
    "object_category_source_known": "unknown source (one of roar.observation_sources())",
}


class FactRefused(ValueError):
    """A fact the database's rules refuse, named by its position; nothing of its batch was written."""


def add_facts(conn: psycopg.Connection, facts: Sequence[tuple[str, str, str, float | None]]) -> int:
    """(object, category, source, confidence) facts in one transaction: how many were new. A refused fact rolls
    the whole batch back and raises :class:`FactRefused` naming it ("fact 2: an object cannot be its own
    category")."""
    written = 0
    with conn.transaction():
        for n, (obj, category, source, confidence) in enumerate(facts, start=1):
            try:
                written += add_fact(conn, obj, category, source, confidence)
            except (psycopg.errors.IntegrityError, psycopg.errors.RaiseException, psycopg.errors.DataError) as exc:
                rule = CONSTRAINT_MESSAGES.get(exc.diag.constraint_name or "") or exc.diag.message_primary or str(exc)
                raise FactRefused(f"fact {n} ({obj} is-a {category}): {rule}") from exc
    return written


def set_role_category(conn: psycopg.Connection, action: str, role: str | None, category: str) -> None:
    """The objects that can fill (action, role): those of ``category``. The caller commits."""
    conn.execute(
        "INSERT INTO roar.role_category (action, role, category) VALUES (%s, %s, %s) "
        "ON CONFLICT (action, role) DO UPDATE SET category = EXCLUDED.category",
        (action, role, category),
    )
