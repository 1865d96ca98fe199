"""The ``citus`` tier: ROAR on a real Citus cluster (a coordinator and two workers) built from ../shared/vendor.

One cluster per test session (the build is cached per machine; the nodes
start in seconds), in a data directory of its own with ports chosen free.
Each test (or module) gets a database of its own on every node, migrated and
distributed by ``roar.db.migrate.upgrade`` exactly as ``roar migrate`` does
against a coordinator. Where the Citus source is absent the tier is skipped,
with the reason (`.ci/run` says so before the tests start).

Every module here carries ``xdist_group("citus")`` (``--dist loadgroup`` in
pyproject's addopts), so under ``pytest -n 2`` the tier runs in one worker
process against one cluster while the other process runs the rest.
"""

from __future__ import annotations

import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import psycopg
import pytest

from roar.db import cluster, migrate
from roar.settings import Settings

WORKERS = 2


@dataclass(frozen=True)
class LocalCluster:
    settings: Settings  # its data_dir holds the nodes
    made: cluster.Cluster

    def database(self, name: str) -> Settings:
        """Settings of ROAR pointed at database ``name`` on the coordinator."""
        return Settings(database_url=self.made.url(name), data_dir=self.settings.data_dir, database_name=name)

    def refresh(self) -> LocalCluster:
        found = cluster.describe(self.settings)
        assert found is not None
        return LocalCluster(self.settings, found)


def require_source(settings: Settings) -> None:
    """Skip, saying why, where there is no Citus source to build a cluster from (the tier's one precondition)."""
    try:
        cluster.source(settings)
    except cluster.ClusterError as exc:
        shutil.rmtree(settings.data_dir, ignore_errors=True)
        pytest.skip(f"no Citus source to build a cluster from: {exc}")


@pytest.fixture(scope="session")
def citus_cluster() -> Iterator[LocalCluster]:
    settings = Settings(database_url=None, data_dir=Path(tempfile.mkdtemp(prefix="roar-citus-tests-")))
    require_source(settings)
    try:
        made = cluster.start(settings, WORKERS)
        yield LocalCluster(settings, made)
    finally:
        cluster.stop(settings)
        shutil.rmtree(settings.data_dir, ignore_errors=True)


def new_database(local: LocalCluster, migrated: bool = True) -> Settings:
    """A fresh database on every node, registered with the coordinator, migrated and distributed as `roar migrate`."""
    name = f"roar_{uuid.uuid4().hex[:10]}"
    cluster.register(local.refresh().made, name)
    settings = local.database(name)
    if migrated:
        assert settings.database_url is not None
        migrate.upgrade(settings.database_url)
    return settings


@pytest.fixture
def citus_db(citus_cluster: LocalCluster) -> Iterator[Settings]:
    """A migrated, distributed database of its own on the cluster."""
    settings = new_database(citus_cluster)
    yield settings
    cluster.drop_database(citus_cluster.refresh().made, settings.database_name)


@pytest.fixture
def coordinator(citus_db: Settings) -> Callable[..., psycopg.Connection]:
    """Connections to the test's database on the coordinator, as the owner (superuser) unless told otherwise."""
    assert citus_db.database_url is not None
    url = citus_db.database_url

    def open_(user: str = "postgres", **kwargs: object) -> psycopg.Connection:
        from roar.db.connect import with_user

        return psycopg.connect(with_user(url, user), **kwargs)  # type: ignore[arg-type]

    return open_
