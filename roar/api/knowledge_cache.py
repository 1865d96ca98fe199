"""A per-process cache of ROAR's affordance answers, checked against the database before every answer.

A replacement query reads the same few thousand ``roar.affordance`` cells
again and again; they change only when somebody writes (an outbox entry in
``roar.change``) or a refit finishes (``roar.refit_job.last_run``). So before
answering, a request learns that version (:func:`catalog.knowledge_version`,
which also catches a transaction that commits its outbox rows after a later
one) and answers from memory when it has not moved; any change empties the
cache. Transactions that change no knowledge -- the worker's heartbeats,
autovacuum -- leave it alone. On a Citus coordinator no such version can be
read (:func:`catalog.knowledge_version` says why): every check empties it.

The version check is *shared*: requests that arrive while a check is in
flight wait for the next one, and one query then serves all of them
(:class:`SharedCheck`). Every request still gets a version read by a query
that started after it arrived, so read-your-writes holds -- a write committed
before a request was sent is always seen -- while 64 concurrent requests cost
a handful of version queries instead of 64.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from typing import Any, Generic, TypeVar

from psycopg_pool import AsyncConnectionPool

from roar.db import catalog
from roar.ranking import ObjectKnowledge

MAX_OBJECTS = 20_000  # least recently used objects beyond this are dropped
MAX_SPELLINGS = 100_000  # remembered name spellings beyond this are forgotten
T = TypeVar("T")


class SharedCheck(Generic[T]):
    """Run ``read`` on behalf of many callers, each answered by a run that started after it called.

    At most one run is in flight; callers arriving meanwhile join the next
    run, which starts as soon as the current one ends. A failure reaches
    exactly the callers of that run.
    """

    def __init__(self, read: Callable[[], Awaitable[T]]) -> None:
        self._read = read
        self._next: asyncio.Future[T] | None = None
        self._running = False

    async def __call__(self) -> T:
        if self._next is None:
            self._next = asyncio.get_running_loop().create_future()
            self._next.add_done_callback(_consume_exception)  # every waiter may have gone: no "never retrieved"
            if not self._running:
                self._running = True
                asyncio.get_running_loop().create_task(self._drain())
        return await asyncio.shield(self._next)  # a cancelled caller must not cancel the others' answer

    async def _drain(self) -> None:
        try:
            while self._next is not None:
                answer, self._next = self._next, None
                try:
                    answer.set_result(await self._read())
                except Exception as exc:  # handed to the callers, who raise it
                    answer.set_exception(exc)
        finally:
            self._running = False


def _consume_exception(future: asyncio.Future) -> None:
    if not future.cancelled():
        future.exception()


class KnowledgeCache:
    def __init__(self, pool: AsyncConnectionPool[catalog.DictConnection], max_objects: int = MAX_OBJECTS) -> None:
        self.pool = pool
        self.max_objects = max_objects
        self.version: tuple[Any, ...] | None = None
        self.running: tuple[str, ...] = ()
        self.knowledge: OrderedDict[str, ObjectKnowledge] = OrderedDict()
        self.objects: set[str] | None = None
        self.roles: dict[str, list[str]] | None = None
        self.spellings: dict[str, str | None] = {}
        self._check = SharedCheck(self._refresh)

    async def clean(self, names: list[str]) -> dict[str, str | None]:
        """Each name as the database cleans it (``roar.clean_name``: the rule is the database's alone).

        The function is immutable, so a spelling is asked once and then
        remembered across versions; only spellings not seen yet cost a query.
        """
        # the answer is taken from what is remembered now: forgetting below must not lose part of it
        answer = {n: self.spellings[n] for n in dict.fromkeys(names) if n in self.spellings}
        unseen = [n for n in dict.fromkeys(names) if n not in answer]
        if unseen:
            async with self.pool.connection() as conn:
                found = dict(await catalog.clean_names(conn, unseen))
            answer.update(found)
            if len(self.spellings) + len(found) > MAX_SPELLINGS:
                self.spellings = {}
            self.spellings.update(found)
        return answer

    async def _refresh(self) -> None:
        """Read the version (one run at a time, through the shared check); forget everything if it moved."""
        async with self.pool.connection() as conn:
            version = await catalog.knowledge_version(conn, self.running)
        if not version.cacheable or version.committed != self.version or version.late:
            # new containers, not clear(): a request still holding the old ones stays consistent
            self.knowledge, self.objects, self.roles = OrderedDict(), None, None
        self.version, self.running = version.committed, version.running

    async def sync(self) -> None:
        """Return once a version check that started after this call has run (a shared one)."""
        await self._check()

    async def known_objects(self) -> set[str]:
        if self.objects is None:
            async with self.pool.connection() as conn:
                self.objects = set(await catalog.all_objects(conn))
        return self.objects

    async def action_roles(self) -> dict[str, list[str]]:
        if self.roles is None:
            async with self.pool.connection() as conn:
                self.roles = await catalog.all_action_roles(conn)
        return self.roles

    async def knowledge_of(self, objects: list[str]) -> dict[str, ObjectKnowledge]:
        """Each object's answered cells (the ones not cached are loaded together, in one query)."""
        store = self.knowledge  # rows loaded below are never older than the version this store belongs to
        wanted = [o for o in objects if o not in store]
        answer = {o: store[o] for o in objects if o in store}
        if wanted:
            rows: dict[str, list[dict[str, Any]]] = {o: [] for o in wanted}
            async with self.pool.connection() as conn:
                for row in await catalog.cells_of_objects(conn, wanted):
                    rows[row["object"]].append(row)
            loaded = {o: ObjectKnowledge.from_rows(found) for o, found in rows.items()}
            store.update(loaded)
            answer.update(loaded)
        for o in objects:
            if o in store:
                store.move_to_end(o)
        while len(store) > self.max_objects:
            store.popitem(last=False)
        return answer
