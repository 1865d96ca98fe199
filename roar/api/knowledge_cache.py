"""A per-process cache of ROAR's affordance answers, checked against the database on every request.

A replacement query reads the same few thousand ``roar.affordance`` cells
again and again; they change only when somebody writes (an outbox entry in
``roar.change``) or a refit finishes (``roar.refit_job.last_run``). So each
request first reads that version -- one cheap indexed query -- and answers
from memory when it has not moved; any change empties the cache. Every
answer is as fresh as a direct query (read-your-writes holds: a client's
committed write moves the version before its next request), at a fraction
of the cost when reads dominate, and no worse than direct queries when
writes do.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

from psycopg import AsyncConnection

from roar.db import catalog

Cell = tuple[str, str | None]
MAX_OBJECTS = 20_000  # least recently used objects beyond this are dropped


class KnowledgeCache:
    def __init__(self, max_objects: int = MAX_OBJECTS) -> None:
        self.max_objects = max_objects
        self.version: tuple[Any, ...] | None = None
        self.cells: OrderedDict[str, dict[Cell, dict[str, Any]]] = OrderedDict()
        self.objects: set[str] | None = None
        self.roles: dict[str, list[str]] | None = None

    async def sync(self, conn: AsyncConnection) -> None:
        """Read the knowledge version; forget everything if it moved."""
        version = await catalog.knowledge_version(conn)
        if version != self.version:
            # new containers, not clear(): a request still holding the old ones stays consistent
            self.version, self.cells, self.objects, self.roles = version, OrderedDict(), None, None

    async def known_objects(self, conn: AsyncConnection) -> set[str]:
        if self.objects is None:
            self.objects = set(await catalog.all_objects(conn))
        return self.objects

    async def action_roles(self, conn: AsyncConnection) -> dict[str, list[str]]:
        if self.roles is None:
            self.roles = await catalog.all_action_roles(conn)
        return self.roles

    async def cells_of(self, conn: AsyncConnection, objects: list[str]) -> dict[str, dict[Cell, dict[str, Any]]]:
        """Every affordance cell of each object (loaded together for the ones not cached)."""
        store = self.cells  # rows loaded below are never older than the version this store belongs to
        wanted = [o for o in objects if o not in store]
        answer = {o: store[o] for o in objects if o in store}
        if wanted:
            loaded: dict[str, dict[Cell, dict[str, Any]]] = {o: {} for o in wanted}
            for row in await catalog.cells_of_objects(conn, wanted):
                loaded[row["object"]][(row["action"], row["role"])] = row
            store.update(loaded)
            answer.update(loaded)
        for o in objects:
            if o in store:
                store.move_to_end(o)
        while len(store) > self.max_objects:
            store.popitem(last=False)
        return answer
