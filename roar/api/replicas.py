"""Which server answers a read: a hot standby from ROAR_READ_URLS when it can be trusted, else the primary.

A standby answers a read only when all of these hold, checked per request in
the one round trip that also tests the pooled connection (the pool's own
check costs the same):

* it is still in recovery -- a promoted standby no longer follows the
  primary, and whatever is written to it afterwards is not ROAR's knowledge;
  it is taken out of use at once and an error is logged;
* it has replayed the caller's own write, when the caller says which
  (the ``X-ROAR-LSN`` header: the WAL position ``POST /v1/observations``
  returned); otherwise this one request goes to the primary;
* it is at most ``read_max_lag`` seconds behind. The bound comes from
  samples of the primary's WAL position taken every ``read_check_interval``
  (:class:`WalClock`): a standby that has replayed the position sampled at
  time *t* holds every commit made before *t*. An idle primary therefore
  does not make a standby look stale, and an unreachable primary makes
  every standby's staleness unknown, so after ``read_max_lag`` reads stop
  being served at all rather than served from a standby that may be hours
  behind.

A standby that fails (stopped, removed, unreachable) is taken out of use and
its reads go to the primary; a watcher task tries it again every
``read_check_interval`` and puts it back once it answers, is in recovery and
has the primary's identity (system identifier and database name). Every
change of state is logged once, not per request.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager, suppress
from dataclasses import dataclass, field
from typing import Literal
from urllib.parse import urlsplit, urlunsplit

import psycopg
from psycopg.rows import dict_row
from psycopg_pool import AsyncConnectionPool, PoolClosed, PoolTimeout

from roar.api.deps import statement_timeout
from roar.db import replication
from roar.db.catalog import DictConnection
from roar.settings import Settings

log = logging.getLogger("roar.api.replicas")

PRIMARY = "primary"
State = Literal["unverified", "in use", "down", "promoted", "foreign"]
CONNECT_TIMEOUT = 2  # seconds: a standby that does not answer this fast is down for now


def safe_url(url: str) -> str:
    """``url`` without its password, for logs."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.netloc.rsplit("@", 1)[-1]
    return urlunsplit(parts._replace(netloc=f"{parts.username}:***@{host}"))


class WalClock:
    """Samples (time, the primary's WAL position): how stale, at most, is a server that has replayed a position."""

    def __init__(self, horizon: float) -> None:
        self.horizon = horizon
        self.samples: deque[tuple[float, int]] = deque()

    def add(self, when: float, position: int) -> None:
        self.samples.append((when, position))
        while len(self.samples) > 1 and self.samples[0][0] < when - self.horizon:
            self.samples.popleft()

    def staleness(self, replayed: int, now: float) -> float:
        """Seconds since the newest sample the position ``replayed`` covers; infinite when it covers none kept."""
        for when, position in reversed(self.samples):
            if position <= replayed:
                return now - when
        return math.inf


@dataclass(eq=False)
class Standby:
    label: str  # "standby 1": its place in ROAR_READ_URLS (responses name it in X-ROAR-Read-From)
    url: str
    state: State = "unverified"
    pool: AsyncConnectionPool[DictConnection] | None = None
    lagging: bool = False
    replayed: int | None = None
    served: int = 0  # reads answered, for the logs and tests
    closing: set[asyncio.Task] = field(default_factory=set)

    @property
    def name(self) -> str:
        return f"{self.label} ({safe_url(self.url)})"


class ReadRouter:
    """Hands out a connection for a read-only request: a usable standby's (round robin), else the primary's."""

    def __init__(self, primary: AsyncConnectionPool[DictConnection], settings: Settings) -> None:
        self.primary = primary
        assert isinstance(primary.conninfo, str), "the API's pool is made from a URL"
        self.primary_url: str = primary.conninfo
        self.standbys = [Standby(f"standby {i}", url) for i, url in enumerate(settings.read_urls, 1)]
        self.max_lag = settings.read_max_lag
        self.interval = settings.read_check_interval
        self.pool_size = settings.api_pool_size
        self.options = statement_timeout(settings)
        self.clock = WalClock(horizon=settings.read_max_lag + 2 * settings.read_check_interval)
        self.identity: str | None = None
        self._sampler: DictConnection | None = None
        self._sampler_failing = False
        self._turn = itertools.count()
        self._watcher: asyncio.Task | None = None

    async def open(self) -> None:
        """Verify the standbys once (bounded: an unreachable one is retried later), then keep watching."""
        if not self.standbys:
            return
        with suppress(TimeoutError):
            await asyncio.wait_for(self.check(), timeout=2 * CONNECT_TIMEOUT + 1)
        self._watcher = asyncio.get_running_loop().create_task(self._watch())

    async def close(self) -> None:
        if self._watcher is not None:
            self._watcher.cancel()
            with suppress(asyncio.CancelledError):
                await self._watcher
        for standby in self.standbys:
            await self._retire(standby)
            if standby.closing:
                await asyncio.gather(*standby.closing, return_exceptions=True)
        if self._sampler is not None:
            await self._sampler.close()

    async def _watch(self) -> None:
        while True:
            await asyncio.sleep(self.interval)
            try:
                await self.check()
            except Exception:  # the watcher must survive anything; the next round tries again
                log.exception("checking the read replicas failed")

    async def check(self) -> None:
        """One round: sample the primary's WAL position; try every standby that is out of use."""
        await self._sample()
        for standby in self.standbys:
            if standby.state != "in use":
                await self._verify(standby)

    async def _sample(self) -> None:
        """The primary's position now, on a connection of its own (a busy pool must not starve the clock)."""
        try:
            if self._sampler is None or self._sampler.closed:
                self._sampler = await psycopg.AsyncConnection.connect(
                    self.primary_url, autocommit=True, row_factory=dict_row, connect_timeout=CONNECT_TIMEOUT
                )
            if self.identity is None:
                self.identity = await replication.identity(self._sampler)
            self.clock.add(time.monotonic(), await replication.primary_position(self._sampler))
        except psycopg.Error as exc:
            if not self._sampler_failing:
                log.warning("cannot read the primary's WAL position (%s): how far the standbys lag is unknown; "
                            "they stop answering reads %g s after the last position read", _first_line(exc),
                            self.max_lag)  # fmt: skip
            self._sampler_failing = True
            if self._sampler is not None:
                await self._sampler.close()
                self._sampler = None
            return
        if self._sampler_failing:
            log.info("the primary's WAL position is readable again")
        self._sampler_failing = False

    async def _verify(self, standby: Standby) -> None:
        """Put a standby (back) into use once it answers, has the primary's identity and is in recovery."""
        if self.identity is None:
            return  # nothing to compare it with until the primary has answered
        try:
            async with await psycopg.AsyncConnection.connect(
                standby.url, autocommit=True, row_factory=dict_row, connect_timeout=CONNECT_TIMEOUT
            ) as conn:
                identity = await replication.identity(conn)
                position = await replication.standby_position(conn)
        except psycopg.Error as exc:
            self._mark(standby, "down", f"cannot be reached: {_first_line(exc)}")
            return
        if identity != self.identity:
            self._mark(standby, "foreign", f"is another database (identity {identity}, the primary's {self.identity})")
            return
        if not position.in_recovery:
            self._mark(standby, "promoted", "is not in recovery (promoted, or not a standby at all)")
            return
        standby.pool = AsyncConnectionPool(
            standby.url,
            connection_class=DictConnection,
            min_size=1,
            max_size=self.pool_size,
            kwargs={"autocommit": True, "row_factory": dict_row, "prepare_threshold": 1,
                    "connect_timeout": CONNECT_TIMEOUT, "options": self.options},
            timeout=CONNECT_TIMEOUT,
            open=False,
            check=None,  # every checkout runs standby_position instead, which tests the connection just as well
        )  # fmt: skip
        await standby.pool.open(wait=False)
        standby.lagging = False
        self._mark(standby, "in use", "answers reads")

    def _mark(self, standby: Standby, state: State, why: str) -> None:
        if state == standby.state:
            return
        standby.state = state
        if state == "in use":
            log.info("%s %s", standby.name, why)
            return
        # a promoted or foreign standby is a configuration to fix; one that is down may come back by itself
        level = logging.ERROR if state in ("promoted", "foreign") else logging.WARNING
        again = "" if state == "foreign" else f" (checked again every {self.interval:g} s)"
        log.log(level, "%s %s: not reading from it; its reads go to the primary%s", standby.name, why, again)
        self._retire_soon(standby)

    def _retire_soon(self, standby: Standby) -> None:
        task = asyncio.get_running_loop().create_task(self._retire(standby))
        standby.closing.add(task)
        task.add_done_callback(standby.closing.discard)

    async def _retire(self, standby: Standby) -> None:
        pool, standby.pool = standby.pool, None
        if pool is not None:
            await pool.close(timeout=1.0)

    def _rotation(self) -> list[Standby]:
        usable = [s for s in self.standbys if s.state == "in use" and s.pool is not None]
        if len(usable) > 1:
            start = next(self._turn) % len(usable)
            usable = usable[start:] + usable[:start]
        return usable

    def _usable(self, standby: Standby, position: replication.StandbyPosition, after: int | None) -> bool:
        """Whether this standby may answer this read (see the module's docstring)."""
        if not position.in_recovery or position.replayed is None:
            self._mark(standby, "promoted", "is no longer in recovery (promoted?)")
            return False
        standby.replayed = position.replayed
        if after is not None and position.replayed < after:
            return False  # not yet replayed the caller's write: this read goes to the primary
        behind = self.clock.staleness(position.replayed, time.monotonic())
        if behind > self.max_lag:
            if not standby.lagging:
                log.warning("%s is more than %g s behind the primary: its reads go to the primary until it catches "
                            "up", standby.name, self.max_lag)  # fmt: skip
            standby.lagging = True
            return False
        if standby.lagging:
            log.info("%s has caught up: answering reads again", standby.name)
        standby.lagging = False
        return True

    @asynccontextmanager
    async def connection(self, after: int | None = None) -> AsyncIterator[tuple[DictConnection, str]]:
        """A connection for one read, and who serves it (``"primary"`` or a standby's label).

        ``after``: a WAL position the answer must include (the caller's own write).
        """
        for standby in self._rotation():
            pool = standby.pool
            assert pool is not None
            try:
                conn = await pool.getconn()
            except (PoolTimeout, PoolClosed):
                continue  # busy or just retired: the next standby, or the primary
            try:
                # bounded: a standby behind a dead network would otherwise hold the request until TCP gives up
                position = await asyncio.wait_for(replication.standby_position(conn), CONNECT_TIMEOUT)
            except (psycopg.Error, TimeoutError) as exc:
                await pool.putconn(conn)
                self._mark(standby, "down", f"failed: {_first_line(exc)}")
                continue
            usable = self._usable(standby, position, after)
            if not usable:
                await pool.putconn(conn)
                continue
            try:
                standby.served += 1
                yield conn, standby.label
            except psycopg.OperationalError as exc:
                if conn.broken:
                    self._mark(standby, "down", f"failed during a read: {_first_line(exc)}")
                raise
            finally:
                await pool.putconn(conn)
            return
        async with self.primary.connection() as conn:
            yield conn, PRIMARY

    def states(self) -> list[tuple[str, State, bool]]:
        """(label, state, lagging) of every standby, for logs and tests."""
        return [(s.label, s.state, s.lagging) for s in self.standbys]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
