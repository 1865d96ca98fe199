"""An index on the outbox's transaction ids, for the API's knowledge version check.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-13

The REST API caches affordance answers per process and must notice every
commit that changes them. A commit usually moves ``max(roar.change.id)``;
the exception is a transaction that took its outbox ids *before* another one
and commits *after* it. The API used to catch that case by also watching the
snapshot's xmin -- which moves on every transaction anywhere (the worker's
heartbeats, autovacuum, API keys), emptying the cache each time. Now it
remembers which transactions were in progress at its last check and asks
whether any of them has committed outbox rows since: ``txid = ANY(...)``,
which this index answers at once however long the outbox is.
"""

from __future__ import annotations

from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def _execute(sql: str) -> None:
    op.get_bind().connection.driver_connection.execute(sql)


def upgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner; CREATE INDEX change_txid ON roar.change (txid); RESET ROLE;")


def downgrade() -> None:
    _execute("SET LOCAL ROLE roar_owner; DROP INDEX roar.change_txid; RESET ROLE;")
